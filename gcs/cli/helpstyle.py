"""How ``--help`` names an option's value: ``FLOAT``, ``INT``, ``PATH``, ``TEXT`` (click's
style), nothing for flags and counters.

Typer prints the Python annotation instead (``<bool>`` beside a flag, ``<list[Path]>``,
``<float range>``), which reads as code, not as what to type; :func:`install` replaces that
one display method for the whole application.
"""

from __future__ import annotations

import re
from typing import Any

_NAMES = {"int": "INT", "float": "FLOAT", "str": "TEXT", "path": "PATH", "Path": "PATH",
          "file": "FILE", "directory": "DIR", "bool": "BOOLEAN"}  # fmt: skip


def metavar(typer_label: str | None) -> str | None:
    """``<list[int]>`` → ``INT``, ``<float range>`` → ``FLOAT``, ``<a|b>`` → ``[a|b]``."""
    if typer_label is None:
        return None
    label = typer_label.strip("<>")
    inner = re.fullmatch(r"list\[(.*)\]", label)
    if inner:
        label = inner.group(1)
    label = label.removesuffix(" range")
    if "|" in label:
        return f"[{label}]"
    return _NAMES.get(label, label.upper())


def install() -> None:
    """Use :func:`metavar` for every Typer option and argument (module docstring)."""
    from typer import core

    for cls in (core.TyperOption, core.TyperArgument):
        original = cls.display_type_rich
        if getattr(original, "_gcs", False):
            continue

        def display(self: Any, ctx: Any, _orig: Any = original) -> str | None:
            if getattr(self, "is_flag", False) or getattr(self, "count", False):
                return None
            if getattr(self, "metavar", None) is not None:
                return self.metavar
            return metavar(_orig(self, ctx))

        display._gcs = True  # type: ignore[attr-defined]
        cls.display_type_rich = display  # type: ignore[method-assign]

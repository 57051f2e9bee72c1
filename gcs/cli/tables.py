"""Tables that fit the terminal: plain aligned columns, wrapped onto more lines when narrow.

Every command's table goes through :func:`print_table`.  A table whose columns fit the
console width (80 when stdout is not a terminal, or ``$COLUMNS``) prints one line per row;
a wider one continues each row on further lines, indented under the first column, with a
header line per part (``kubectl``/``ps`` style, no box drawing, so a log file or a pipe
gets plain aligned text); a single cell wider than the width is wrapped.  ``wide=True``
(the commands' ``--wide``) puts every row on one line whatever its length.

Cells are plain strings (printed as they are, brackets included) or :class:`rich.text.Text`
for colour; colour is dropped when stdout is not a terminal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import typer
from rich.console import Console
from rich.text import Text

GAP = 2
"""Spaces between columns."""


@dataclass(frozen=True)
class Col:
    """A column: header text and alignment."""

    header: str
    justify: Literal["left", "right"] = "left"


Cell = str | Text


def _text(c: Cell) -> Text:
    return c.copy() if isinstance(c, Text) else Text(str(c))


def _indent(widths: list[int], width: int | None) -> int:
    """Indent of a row's continuation lines: under the first column if it is narrow (at
    most 14 characters and a third of the width), else 4 (or less on a very narrow one)."""
    limit = 14 if width is None else min(14, width // 3)
    return widths[0] + GAP if widths[0] + GAP <= limit else min(4, limit)


def _groups(widths: list[int], width: int | None) -> list[list[int]]:
    """Column indices per output line: all on one line if they fit ``width``, else packed
    greedily, every line after the first indented (:func:`_indent`)."""
    n = len(widths)
    if width is None or sum(widths) + GAP * (n - 1) <= width:
        return [list(range(n))]
    indent = _indent(widths, width)
    groups: list[list[int]] = [[0]]
    used = widths[0]
    for i in range(1, n):
        if used + GAP + widths[i] <= width:
            groups[-1].append(i)
            used += GAP + widths[i]
        else:
            groups.append([i])
            used = indent + widths[i]
    return groups


def render(
    columns: Sequence[Col | str],
    rows: Sequence[Sequence[Cell]],
    *,
    title: str | None = None,
    width: int | None = 80,
    header: bool = True,
    console: Console | None = None,
) -> list[Text]:
    """The table as lines of at most ``width`` characters (``None``: no limit)."""
    cols = [c if isinstance(c, Col) else Col(c) for c in columns]
    con = console or Console(width=width or 10_000, soft_wrap=True)
    cells = [[_text(c) for c in r] for r in rows]
    widths = [
        max([len(c.header) if header else 0, *(len(r[i].plain) for r in cells)])
        for i, c in enumerate(cols)
    ]
    out: list[Text] = []
    if title:
        t = Text(title, style="bold")
        out.extend(t.wrap(con, width) if width else [t])
    groups = _groups(widths, width)
    indent = _indent(widths, width)
    for gi, g in enumerate(groups):  # a part wider than the width has one column: wrap it
        pad = 0 if gi == 0 else indent
        if width is not None and pad + widths[g[0]] > width and len(g) == 1:
            widths[g[0]] = max(1, width - pad)

    def line(parts: list[Text], gi: int) -> list[Text]:
        g = groups[gi]
        wrapped = []
        for i, p in zip(g, parts, strict=True):
            if len(p.plain) > widths[i]:
                wrapped.append(list(p.wrap(con, widths[i])))
            else:
                wrapped.append([p])
        lines = []
        for k in range(max(len(w) for w in wrapped)):
            t = Text(" " * (0 if gi == 0 else indent))
            for j, (i, w) in enumerate(zip(g, wrapped, strict=True)):
                piece = w[k].copy() if k < len(w) else Text("")
                piece.align(cols[i].justify, widths[i])
                if j:
                    t.append(" " * GAP)
                t.append_text(piece)
            t.rstrip()
            lines.append(t)
        return lines

    if header:
        for gi, g in enumerate(groups):
            out.extend(line([Text(cols[i].header, style="bold") for i in g], gi))
    for r in cells:
        for gi, g in enumerate(groups):
            out.extend(line([r[i] for i in g], gi))
    return out


def table_width(console: Console, wide: bool) -> int | None:
    """The width a table may use on ``console``: its width, or no limit with ``wide``."""
    return None if wide else console.width


def print_table(
    columns: Sequence[Col | str],
    rows: Sequence[Sequence[Cell]],
    *,
    title: str | None = None,
    wide: bool = False,
    header: bool = True,
    console: Console | None = None,
) -> None:
    """Print a table on ``console`` (default: stdout) within its width (module docstring)."""
    from gcs.cli.common import console as stdout

    con = console or stdout
    for t in render(
        columns, rows, title=title, width=table_width(con, wide), header=header, console=con
    ):
        con.print(t, soft_wrap=True, highlight=False)


def key_values(
    pairs: Sequence[tuple[str, Cell]], *, title: str | None = None, console: Console | None = None
) -> None:
    """Print ``name  value`` lines (a summary), aligned, within the console's width."""
    print_table(["", ""], [list(p) for p in pairs], title=title, header=False, console=console)


WideOpt = typer.Option(
    False, "--wide", help="Every column of a row on one line, whatever the terminal width."
)


def print_rich_table(table: Any, *, wide: bool = False, console: Console | None = None) -> None:
    """Print a :class:`rich.table.Table` (columns, header, title, cells as rich markup) the
    way :func:`print_table` prints, within the console's width."""
    from rich.markup import MarkupError

    def cell(c: Any) -> Cell:
        if isinstance(c, Text):
            return c
        try:
            return Text.from_markup(str(c))
        except MarkupError:
            return str(c)

    cols = [Col(str(c.header), "right" if c.justify == "right" else "left") for c in table.columns]
    columns = [list(c.cells) for c in table.columns]
    n = max((len(c) for c in columns), default=0)
    rows = [[cell(c[i]) if i < len(c) else "" for c in columns] for i in range(n)]
    title = table.title if isinstance(table.title, str) else None
    print_table(cols, rows, title=title, wide=wide, header=table.show_header, console=console)

"""The one gate every input file passes: bounded reads, regular files only, nesting limits.

Every file the CLI, the onboard process or the simulator reads (configs, scenarios, camera
calibrations, missions, parameter files, signing keys, images, logs, endpoint files) is read
through this module:

* a size limit per kind of file (:data:`LIMITS`): at most ``limit + 1`` bytes are ever read,
  so ``/dev/zero`` or a runaway file costs one small buffer, not the machine's memory;
* only regular files where a regular file is expected (a FIFO, a device or a folder is refused
  without blocking on it: the file is opened with ``O_NONBLOCK`` and checked with ``fstat``);
* structured text (TOML, JSON, YAML) parsed with a nesting limit (:data:`MAX_DEPTH` levels) and
  a node-count limit (:data:`MAX_NODES`, against YAML alias bombs); YAML errors carry the file,
  line and column.

Every refusal is an :class:`InputError` (a :class:`gcs.errors.DataError`, exit code 2) whose
text is one line, ``FILE: reason``, e.g. ``/dev/zero: not a regular file (a character
device)`` or ``big.toml: 2000000 bytes, larger than the 1 MiB limit for config files``.
Files that are streamed rather than loaded (videos, flight logs read row by row) go through
:func:`check_file` (regular file, size limit) before the streaming reader opens them.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from gcs.errors import DataError

Kind = Literal[
    "config", "camera", "mission", "params", "key", "image", "video", "log", "json", "firmware"
]

KiB, MiB, GiB = 1 << 10, 1 << 20, 1 << 30

LIMITS: dict[str, int] = {
    "config": 1 * MiB,  # vehicle / scenario TOML (the largest shipped is ~10 KiB)
    "camera": 256 * KiB,  # ROS camera_info / OpenCV calibration YAML (~1 KiB)
    "mission": 16 * MiB,  # WPL 110 / planner JSON: 65535 items of ~150 bytes
    "params": 4 * MiB,  # QGC / MAVProxy parameter files, parameter stores
    "key": 4 * KiB,  # MAVLink 2 signing secrets (32 bytes, or 64 hex digits)
    "image": 256 * MiB,  # one camera frame or chessboard image (a 16k x 16k RGB PNG)
    "video": 64 * GiB,  # streamed by OpenCV, never loaded whole
    "log": 16 * GiB,  # CSV / tlog flight logs, streamed row by row
    "json": 16 * MiB,  # endpoint, manifest and report side files
    "firmware": 64 * MiB,  # Intel HEX / .px4 images (gcs.links.firmware.MAX_FILE_BYTES)
}
"""Largest file accepted per kind [bytes]."""

MAX_DEPTH = 32
"""Deepest nesting of arrays/tables/mappings in a TOML, JSON or YAML file (configs use ≤ 5)."""
MAX_NODES = 1_000_000
"""Most values (after YAML alias expansion) in one structured file."""

_FILE_TYPES = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)


class InputError(DataError):
    """An input file refused by the gate (exit code 2); ``str()`` is ``FILE: reason``."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


def _human(n: int) -> str:
    for unit, size in (("GiB", GiB), ("MiB", MiB), ("KiB", KiB)):
        if n >= size and n % size == 0:
            return f"{n // size} {unit}"
    return f"{n} bytes"


def limit_of(kind: str) -> int:
    """The size limit of ``kind`` [bytes] (KeyError for an unknown kind)."""
    return LIMITS[kind]


def _what(mode: int) -> str:
    return next((name for test, name in _FILE_TYPES if test(mode)), "not a regular file")


def _too_big(path: str | Path, size: int, kind: str, at_least: bool = False) -> InputError:
    lim = LIMITS[kind]
    return InputError(
        path,
        f"{size} bytes{' or more' if at_least else ''}, larger than the {_human(lim)} limit "
        f"for {kind} files",
    )


def _os_reason(e: OSError) -> str:
    if isinstance(e, FileNotFoundError):
        return "file not found"
    if isinstance(e, IsADirectoryError):
        return "not a regular file (a folder)"
    if isinstance(e, PermissionError):
        return "permission denied"
    return f"cannot read: {e.strerror or e}"


def check_file(path: str | Path, kind: Kind) -> int:
    """Require ``path`` to be a regular file within the limit of ``kind``; its size [bytes].

    For files a streaming reader opens itself (videos, logs, images handed to OpenCV)."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise InputError(path, _os_reason(e)) from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, f"not a regular file ({_what(st.st_mode)})")
    if st.st_size > LIMITS[kind]:
        raise _too_big(path, st.st_size, kind)
    return st.st_size


def read_bytes(path: str | Path, kind: Kind) -> bytes:
    """The bytes of the regular file ``path``; at most ``LIMITS[kind] + 1`` bytes are read."""
    limit = LIMITS[kind]
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise InputError(path, _os_reason(e)) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(path, f"not a regular file ({_what(st.st_mode)})")
        if st.st_size > limit:
            raise _too_big(path, st.st_size, kind)
        chunks, got = [], 0
        while got <= limit:  # the size may change while reading: trust the bytes, not stat
            b = os.read(fd, min(limit + 1 - got, 1 * MiB))
            if not b:
                break
            chunks.append(b)
            got += len(b)
        if got > limit:
            raise _too_big(path, got, kind, at_least=True)
        return b"".join(chunks)
    except OSError as e:
        raise InputError(path, _os_reason(e)) from None
    finally:
        os.close(fd)


def read_text(path: str | Path, kind: Kind) -> str:
    """The UTF-8 text of ``path`` (bounded as :func:`read_bytes`); a BOM is dropped."""
    data = read_bytes(path, kind)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputError(path, f"line {line}: not UTF-8 text (byte {e.start})") from None


# ------------------------------------------------------------------------------ structure


def check_structure(path: str | Path, doc: Any, max_depth: int = MAX_DEPTH) -> Any:
    """``doc`` unchanged if its nesting is at most ``max_depth`` and it holds at most
    :data:`MAX_NODES` values (shared YAML aliases count each time they appear)."""
    count = 0
    stack: list[tuple[Any, int]] = [(doc, 0)]
    while stack:
        obj, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise InputError(path, f"more than {MAX_NODES} values (YAML aliases expanded)")
        if isinstance(obj, dict):
            children: Any = obj.values()
        elif isinstance(obj, list | tuple):
            children = obj
        else:
            continue
        if depth >= max_depth:
            raise InputError(path, f"nested deeper than {max_depth} levels")
        stack.extend((c, depth + 1) for c in children)
    return doc


def _parse(path: str | Path, fmt: str, parse: Callable[[], Any]) -> Any:
    try:
        doc = parse()
    except RecursionError:
        raise InputError(path, f"nested deeper than {MAX_DEPTH} levels") from None
    return check_structure(path, doc)


def parse_toml(text: str, path: str | Path) -> dict[str, Any]:
    """Parse TOML text read from ``path``; InputError ``FILE: invalid TOML: … (line L, column C)``."""
    import tomllib

    def go() -> dict[str, Any]:
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(path, f"invalid TOML: {e}") from None

    return _parse(path, "TOML", go)


def load_toml(path: str | Path, kind: Kind = "config") -> dict[str, Any]:
    """Read and parse a TOML file through the gate."""
    return parse_toml(read_text(path, kind), path)


def parse_json(text: str, path: str | Path) -> Any:
    """Parse JSON text read from ``path``; InputError ``FILE:LINE:COL: invalid JSON: …``."""

    def go() -> Any:
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}:{e.lineno}:{e.colno}", f"invalid JSON: {e.msg}") from None

    return _parse(path, "JSON", go)


def load_json(path: str | Path, kind: Kind = "json") -> Any:
    """Read and parse a JSON file through the gate."""
    return parse_json(read_text(path, kind), path)


def parse_yaml(text: str, path: str | Path) -> Any:
    """Parse YAML text (safe loader) read from ``path``; errors as one line
    ``FILE:LINE:COL: invalid YAML: problem``."""
    import yaml

    def go() -> Any:
        try:
            return yaml.safe_load(text)
        except yaml.MarkedYAMLError as e:
            mark = e.problem_mark or e.context_mark
            where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else str(path)
            what = " ".join(str(x) for x in (e.context, e.problem) if x)
            raise InputError(where, f"invalid YAML: {what or 'syntax error'}") from None
        except yaml.YAMLError as e:
            raise InputError(path, f"invalid YAML: {' '.join(str(e).split())}") from None

    return _parse(path, "YAML", go)


def load_yaml(path: str | Path, kind: Kind = "camera") -> Any:
    """Read and parse a YAML file through the gate."""
    return parse_yaml(read_text(path, kind), path)

"""Small persistent stores that cannot lie: atomic writes, corrupt files kept aside, no
leftover temporary files.

Used by the onboard parameter store (:mod:`gcs.onboard.params`) and the simulated autopilot's
(:mod:`gcs.sim_vehicle.mavlink_vehicle`):

* :func:`write_atomic` writes ``<file>.<random>.tmp`` in the same folder, fsyncs it, renames
  it over ``<file>`` and fsyncs the folder: a reader (or a process killed at any instant)
  sees the old file or the new one, never a mixture;
* :func:`clean_temps` removes the temporary files of writes that were interrupted (SIGKILL,
  power loss), called when a store opens;
* :func:`quarantine` renames a store that cannot be read or parsed to
  ``<file>.corrupt-<UTC time>`` so that the next save does not destroy the evidence; the
  caller reports it (stderr and STATUSTEXT) and only then falls back to defaults.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import time
from pathlib import Path

TEMP_SUFFIX = ".tmp"


def temp_files(path: Path) -> list[Path]:
    """The temporary files interrupted writes of ``path`` may have left in its folder:
    ``<name>.<random>.tmp`` (:func:`write_atomic`), ``<name><random>.tmp`` and
    ``.<name>.<random>`` (other mkstemp spellings), ``<random>`` being mkstemp's characters —
    never another store's files (``mk1.params`` does not match ``mk1.params.json``'s)."""
    name = re.escape(path.name)
    rx = re.compile(rf"(?:{name}\.?{_RAND}{re.escape(TEMP_SUFFIX)}|\.{name}\.{_RAND})")
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return []
    return sorted(p for p in entries if rx.fullmatch(p.name) and p.is_file())


_RAND = "[a-z0-9_]{8}"  # tempfile.mkstemp: 8 characters


def clean_temps(path: str | Path) -> list[Path]:
    """Remove the leftover temporary files of ``path`` (:func:`temp_files`); the ones removed."""
    removed = []
    for p in temp_files(Path(path)):
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    return removed


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Replace ``path`` by ``data`` atomically and durably; OSError if it cannot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return path


def quarantine(path: str | Path, now: float | None = None) -> Path:
    """Rename the corrupt store ``path`` to ``<path>.corrupt-<YYYYmmddTHHMMSSZ>`` (a counter is
    appended if that exists); the new path.  OSError if the rename fails."""
    path = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    dest = path.with_name(f"{path.name}.corrupt-{stamp}")
    n = 1
    while dest.exists():
        dest = path.with_name(f"{path.name}.corrupt-{stamp}-{n}")
        n += 1
    os.replace(path, dest)
    return dest

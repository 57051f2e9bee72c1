"""Compiled hot loops of the ring detector (numba, ``cache=True`` so a CLI call loads machine code
from ``__pycache__`` instead of compiling), one module per stage of a frame:

- :mod:`.layout`: the per-pixel state buffer, the queue and the index layouts of the parameter,
  statistics, measurement, detection and track vectors; loading a window, relabelling;
- :mod:`.segment`: flood fills, the pattern tests of eqs. (1)-(5), decoy confirmation, the scan;
- :mod:`.edges`: sub-pixel points of the outer and inner boundaries;
- :mod:`.lens`: undistortion and projection (plumb_bob);
- :mod:`.conic`: the conic fit of eq. (6) and small eigen-decompositions;
- :mod:`.pose`: position and normal from the conic (eqs. 6-7);
- :mod:`.code`: ID code sampling and sector decisions;
- :mod:`.pipeline`: measuring the patterns of a frame, one compiled call per step of a frame.

The public API is :mod:`gcs.vision.detector`; this package re-exports every stage's names so
callers write ``kn.measure_all``, ``kn.S_CX``.

Cache: numba checks only a cached function's own source file, so machine code of a stage that
calls (or inlines) another stage's functions would survive a change of the callee's module.
Importing the package therefore compares a hash of all its sources with the one stored beside
the cache and drops the package's cached machine code when they differ.
"""

import hashlib as _hashlib
from pathlib import Path as _Path


def _drop_stale_cache() -> None:
    here = _Path(__file__).parent
    digest = _hashlib.sha256()
    for f in sorted(here.glob("*.py")):
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    cache = here / "__pycache__"
    stamp = cache / "kernels.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(want)
    except OSError:  # a read-only install: its sources and cache do not change
        pass


_drop_stale_cache()

from gcs.vision._kernels.code import *  # noqa: E402, F403
from gcs.vision._kernels.conic import *  # noqa: E402, F403
from gcs.vision._kernels.edges import *  # noqa: E402, F403
from gcs.vision._kernels.layout import *  # noqa: E402, F403
from gcs.vision._kernels.lens import *  # noqa: E402, F403
from gcs.vision._kernels.pipeline import *  # noqa: E402, F403
from gcs.vision._kernels.pose import *  # noqa: E402, F403
from gcs.vision._kernels.segment import *  # noqa: E402, F403

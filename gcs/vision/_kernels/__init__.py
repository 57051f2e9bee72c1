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
"""

from gcs.vision._kernels.code import *  # noqa: F403
from gcs.vision._kernels.conic import *  # noqa: F403
from gcs.vision._kernels.edges import *  # noqa: F403
from gcs.vision._kernels.layout import *  # noqa: F403
from gcs.vision._kernels.lens import *  # noqa: F403
from gcs.vision._kernels.pipeline import *  # noqa: F403
from gcs.vision._kernels.pose import *  # noqa: F403
from gcs.vision._kernels.segment import *  # noqa: F403

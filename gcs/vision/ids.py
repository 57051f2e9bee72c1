"""Reading the ID code of a detected ring pattern (the code itself: :mod:`gcs.vision.pattern`).

Sampling: with the pattern's pose (eq. 7 + chosen normal, see :mod:`gcs.vision.pose`) the code
circle is mapped into the image exactly, through the lens distortion: ``N_SUB`` = 8 sample angles
per code sector, 128 around the ring, each the mean of the bilinearly interpolated grey at three
radii across the code annulus (its middle ``code_mid`` and +-1/4 of its width: the soft value
over the annulus' width).  Samples are normalized with the pattern's core black and white levels.

Soft-decision decoding (:func:`gcs.vision._kernels.code.decode_ml`): the sector boundaries are
unknown (in-plane rotation), so for the two sub-sector phases whose 16 sector values (means of
the 6 central samples) vary most, the values are fitted by ``a + g t`` for every code word at
every cyclic rotation, ``t`` the word's bits blurred into their neighbours by the share ``c``
that the measured edge blur carries over a sector boundary (:func:`gcs.vision._kernels.code.\
sector_leak`).  Offset and gain are free, so blur, a narrow annulus and the pattern's contrast
lower the code's amplitude without biasing the decision (a hard threshold at mid grey fails as
soon as the blurred white cells fall below it: 0 of 200 reads at 2.5 m with blur 1 px).  Each
hypothesis (71 words and "plain ring", the constant fit) gets the log-likelihood
-SS / (2 s^2) of its residual, s^2 the best fit's residual variance; a read is accepted when the
best word leads the second-best hypothesis by ``id_llr`` (default 12; a wrong ID needs at least
4 sectors to fit better than the true word's).  A tracked pattern accumulates these
log-likelihoods over its frames (decayed by ``id_decay``, each frame's clipped), so reads that
are each too weak combine, and its identity, once confirmed, is kept through frames whose read
fails or is skipped (:meth:`gcs.vision.detector.RingDetector.detect`).

Physical limits (0.18 m pattern, standard 50/122 ring, code annulus 0.62-0.78 of the outer
radius R): 16 bits per ring, one per 22.5 deg sector; a sector is 2 pi 0.70 R / 16 = 0.27 R long
at the code's mid radius and the annulus 0.16 R wide.  The read needs a sector of at least
``min_cell_px`` = 1.5 px and an annulus of 0.8 px on the ellipse's minor axis (R >= 5.5 px);
below about 2.5 px per sector (R ~ 9 px, 4.5 m at 640x480 with the Caspa lens) a blur of
sigma = 1.2 px leaves about a third of the code's contrast, and the read depends on combining
frames.  ``gcs bench vision`` measures the read rate over distance, blur and noise.

Angle: ``angle_rad`` is the rotation of the pattern's +x axis about its normal, measured in the
pattern plane from ``ex`` = the camera's x axis projected onto the plane, counter-clockwise about
the normal that points at the camera (so towards ey = n x ex).  :func:`decode_read` is the
hard-decision decoder of 16 read bits (table lookup), kept for bits read by other means.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from gcs.vision.pattern import CODE_CELLS, CODEBOOK, MAX_CORRECTABLE, PatternGeometry

N_SUB = 8
N_ANGLES = N_SUB * CODE_CELLS


@dataclass(frozen=True, slots=True)
class IdRead:
    """Result of reading one code: ``pattern_id`` None when no ID was accepted."""

    pattern_id: int | None
    angle_rad: float | None
    bits: int  # the 16 bits read (bit i = read sector i)
    uncertain: int  # number of uncertain sectors
    reason: str  # "ok", "plain", "small", "contrast", "uncertain", "no-match", "outside"


def _rotations(word: int) -> list[int]:
    mask = (1 << CODE_CELLS) - 1
    return [((word << s) | (word >> (CODE_CELLS - s))) & mask for s in range(CODE_CELLS)]


@functools.cache
def decode_table() -> tuple[np.ndarray, np.ndarray]:
    """(ids, shifts) for every 16-bit read: the same answer as :func:`decode_bits`
    (ids[w] = -1 for "no ID"; shifts[w] = the cyclic shift s, read sector i = code sector i + s)."""
    n = 1 << CODE_CELLS
    ids = np.full(n, -1, dtype=np.int32)
    best = np.full(n, 1 << 30, dtype=np.int64)  # d * 64 + s of the best candidate
    conflict = np.zeros(n, dtype=bool)
    for pid, word in enumerate(CODEBOOK):
        for s, rot in enumerate(_rotations(word)):
            reads = [(rot, 0)]
            if MAX_CORRECTABLE >= 1:
                reads += [(rot ^ (1 << b), 1) for b in range(CODE_CELLS)]
            for r, d in reads:
                if ids[r] == -1 and not conflict[r]:
                    ids[r] = pid
                    best[r] = d * 64 + s
                elif ids[r] != pid:
                    conflict[r] = True
                elif d * 64 + s < best[r]:
                    best[r] = d * 64 + s
    ids[conflict] = -1
    ids[0] = -1
    shifts = np.where(ids >= 0, (-(best % 64)) % CODE_CELLS, 0).astype(np.int32)
    return ids, shifts


def decode_read(bits: int, uncertain: int, phase: int) -> IdRead:
    """Decode sector bits read around the ring (``uncertain``: mask of uncertain sectors,
    ``phase``: sub-sector phase 0..N_SUB-1 of the sector boundaries), see the module doc."""
    n_unc = bin(int(uncertain)).count("1")
    ids, shifts = decode_table()
    if bits == 0 and n_unc == 0:
        return IdRead(None, None, 0, 0, "plain")
    if n_unc > 1:
        return IdRead(None, None, int(bits), n_unc, "uncertain")
    pid = int(ids[bits])
    shift = int(shifts[bits])
    if n_unc == 1 and int(ids[bits ^ int(uncertain)]) != pid:
        return IdRead(None, None, int(bits), n_unc, "uncertain")
    if pid < 0:
        return IdRead(None, None, int(bits), n_unc, "no-match")
    # read sector i (centre 2 pi (i + (phase + 4) / 8) / 16 from ex) is code sector i + shift
    # (centre 2 pi (i + shift + 0.5) / 16 from the pattern's +x axis).
    theta = 2.0 * math.pi * (phase / N_SUB - shift) / CODE_CELLS
    theta = math.atan2(math.sin(theta), math.cos(theta))
    return IdRead(pid, theta, int(bits), n_unc, "ok")


def code_radii(geometry: PatternGeometry) -> np.ndarray:
    """The three sampling radii across the code annulus [m]."""
    assert geometry.code_r0 is not None and geometry.code_r1 is not None
    w = geometry.code_r1 - geometry.code_r0
    r_o = 0.5 * geometry.outer_diameter_m
    return r_o * np.array(
        [geometry.code_mid - 0.25 * w, geometry.code_mid, geometry.code_mid + 0.25 * w]
    )


def read_id(
    gray: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    geometry: PatternGeometry,
    position: np.ndarray,
    normal: np.ndarray,
    black: float,
    white: float,
    minor_axis_px: float,
    *,
    blur_sigma_px: float = 0.7,
    min_cell_px: float = 1.5,
    min_contrast: float = 40.0,
    min_llr: float = 12.0,
    s2_floor: float = 1e-4,
) -> IdRead:
    """Read the code of the pattern at ``position`` [m] with unit ``normal`` (towards the camera)
    in the uint8 image ``gray`` (one frame, soft decisions: the module doc); ``black``/``white``
    are the pattern's grey levels, ``minor_axis_px`` the image ellipse's minor semi-axis [px]
    (eq. 4), ``blur_sigma_px`` the image blur.  The detector does the same inside one compiled
    call (:func:`gcs.vision._kernels.pipeline.measure`) and combines reads over tracked frames."""
    from gcs.vision import _kernels as kn

    assert geometry.code_r0 is not None and geometry.code_r1 is not None
    cell_px = 2.0 * math.pi * geometry.code_mid * minor_axis_px / CODE_CELLS
    if cell_px < min_cell_px or (geometry.code_r1 - geometry.code_r0) * minor_axis_px < 0.8:
        return IdRead(None, None, 0, 0, "small")
    if white - black < min_contrast:
        return IdRead(None, None, 0, 0, "contrast")
    h, w = gray.shape
    ll = np.zeros(len(CODEBOOK) + 1)
    ok, word, rot, phase, margin, _gain = kn.read_code(
        np.ascontiguousarray(gray).reshape(-1),
        w,
        h,
        np.ascontiguousarray(K, dtype=np.float64),
        np.ascontiguousarray(dist, dtype=np.float64),
        np.asarray(position, np.float64),
        np.asarray(normal, np.float64),
        code_radii(geometry),
        N_SUB,
        float(black),
        float(white),
        kn.sector_leak(cell_px, blur_sigma_px, N_SUB),
        s2_floor,
        ll,
    )
    if not ok:
        return IdRead(None, None, 0, 0, "outside")
    if word < 0:
        return IdRead(None, None, 0, 0, "plain" if margin >= min_llr else "uncertain")
    bits = ((CODEBOOK[word] << rot) | (CODEBOOK[word] >> (CODE_CELLS - rot))) & 0xFFFF
    if margin < min_llr:
        return IdRead(None, None, int(bits), 0, "uncertain")
    theta = 2.0 * math.pi * (phase / N_SUB + rot) / CODE_CELLS
    return IdRead(int(word), math.atan2(math.sin(theta), math.cos(theta)), int(bits), 0, "ok")

"""Reading the ID code of a detected ring pattern (the code itself: :mod:`gcs.vision.pattern`).

Sampling (our choice, documented): with the pattern's pose (eq. 7 + chosen normal, see
:mod:`gcs.vision.pose`) the code circle is mapped into the image exactly, through the lens
distortion: ``N_SUB`` = 8 sample angles per code sector, 128 around the ring, each the mean of the
bilinearly interpolated grey at three radii across the code annulus (its middle ``code_mid`` and
+-1/4 of its width).  Samples are normalized with the pattern's own black and white means
(``(g - black) / (white - black)``, 0 = black ring, 1 = white), so the local threshold is 0.5.

The in-plane rotation is unknown, so the sector boundaries are found first: for each of the 8
sub-sector phases the 16 sector values are the means of the 6 central samples of each sector and
the phase with the largest total distance of those values from 0.5 is taken.  A sector whose value
is within ``margin`` of 0.5 is *uncertain*.  Decoding (:func:`gcs.vision.pattern.decode_bits`, by a
precomputed 65536-entry table that gives the same answers) accepts a read within one bit of
exactly one code word; one uncertain sector is accepted only when both of its values decode to the
same ID, more than one uncertain sector gives no ID.  The read is skipped (no ID) when a code sector
is shorter than ``min_cell_px`` pixels along the ring, or the contrast is below the detector's
minimum: "no ID" is preferred to a wrong one.

Angle: ``angle_rad`` is the rotation of the pattern's +x axis about its normal, measured in the
pattern plane from ``ex`` = the camera's x axis projected onto the plane, counter-clockwise about
the normal that points at the camera (so towards ey = n x ex).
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
    min_cell_px: float = 2.5,
    min_contrast: float = 40.0,
    margin: float = 0.2,
) -> IdRead:
    """Read the code of the pattern at ``position`` [m] with unit ``normal`` (towards the camera)
    in the uint8 image ``gray``; ``black``/``white`` are the pattern's mean grey levels and
    ``minor_axis_px`` the image ellipse's minor semi-axis [px] (eq. 4).  The detector does the
    same inside one compiled call (:func:`gcs.vision._kernels.pipeline.measure`)."""
    from gcs.vision import _kernels as kn

    assert geometry.code_r0 is not None and geometry.code_r1 is not None
    cell_px = 2.0 * math.pi * geometry.code_mid * minor_axis_px / CODE_CELLS
    if cell_px < min_cell_px or (geometry.code_r1 - geometry.code_r0) * minor_axis_px < 1.5:
        return IdRead(None, None, 0, 0, "small")
    if white - black < min_contrast:
        return IdRead(None, None, 0, 0, "contrast")
    h, w = gray.shape
    ok, bits, unc, phase = kn.read_code(
        np.ascontiguousarray(gray).reshape(-1),
        w,
        h,
        np.ascontiguousarray(K, dtype=np.float64),
        np.ascontiguousarray(dist, dtype=np.float64),
        np.asarray(position, np.float64),
        np.asarray(normal, np.float64),
        code_radii(geometry),
        N_SUB,
        CODE_CELLS,
        margin,
        float(black),
        float(white),
    )
    if not ok:
        return IdRead(None, None, 0, 0, "outside")
    return decode_read(int(bits), int(unc), int(phase))

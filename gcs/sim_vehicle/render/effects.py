"""Sensor effects that turn a reflectance canvas into a uint8 frame.

Reflectance image (grey levels at illumination 1) -> Gaussian blur (optics, ``blur_sigma`` px,
only around objects when the background is flat) -> times an illumination field (linear
gradient, quadratic vignetting) -> plus Gaussian sensor noise (additive ``noise_std`` and shot
noise ``shot_noise``*I variance) -> rounded to uint8.

Noise comes from a cached bank of standard normals read at a random offset per frame, so a frame
costs one pass instead of drawing 300 000 normals (different frames see different, shifted parts
of a 4M-sample bank; fine for detection statistics, not for cryptography).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from gcs.sim_vehicle.render.scene import RenderOptions
from gcs.vision.camera import CameraModel


@njit(cache=True, error_model="numpy", fastmath=True)
def _finish(canvas, illum, use_illum, bank, offset, sign, sigma2, shot, out):
    """out = clip(round(canvas * illum + noise)); noise ~ N(0, sigma2 + shot * I)."""
    h, w = canvas.shape
    nb = bank.shape[0]
    k = offset
    noisy = sigma2 > 0.0 or shot > 0.0
    sig = sign * math.sqrt(sigma2)
    lut = np.empty(1024)  # noise sigma vs grey level in steps of 1/4
    for j in range(1024):
        lut[j] = sign * math.sqrt(sigma2 + shot * (j + 0.5) * 0.25)
    for v in range(h):
        for u in range(w):
            x = canvas[v, u]
            if use_illum:
                x *= illum[v, u]
            if noisy:
                if shot > 0.0:
                    j = int(x * 4.0)
                    j = 0 if j < 0 else (1023 if j > 1023 else j)
                    x += lut[j] * bank[k]
                else:
                    x += sig * bank[k]
                k += 1
                if k >= nb:
                    k = 0
            x += 0.5
            if x < 0.0:
                x = 0.0
            elif x > 255.0:
                x = 255.0
            out[v, u] = np.uint8(x)


@njit(cache=True, error_model="numpy", fastmath=True)
def _finish_rects(canvas, bank, offset, sign, sigma2, rects, out):
    """:func:`_finish` (illumination 1, no shot noise) on the pixels of ``rects`` (v0, v1, u0,
    u1) only: pixel (v, u) reads the bank at ``(offset + v * w + u) mod len(bank)``, the index
    :func:`_finish` gives it, so the result is the same pixel value."""
    h, w = canvas.shape
    nb = bank.shape[0]
    noisy = sigma2 > 0.0
    sig = sign * math.sqrt(sigma2)
    for r in range(rects.shape[0]):
        v0, v1 = max(rects[r, 0], 0), min(rects[r, 1], h)
        u0, u1 = max(rects[r, 2], 0), min(rects[r, 3], w)
        for v in range(v0, v1):
            k = (offset + v * w + u0) % nb
            for u in range(u0, u1):
                x = canvas[v, u]
                if noisy:
                    x += sig * bank[k]
                    k += 1
                    if k >= nb:
                        k = 0
                x += 0.5
                if x < 0.0:
                    x = 0.0
                elif x > 255.0:
                    x = 255.0
                out[v, u] = np.uint8(x)


_BANK_SIZE = 1 << 22


@functools.lru_cache(maxsize=1)
def _noise_bank() -> np.ndarray:
    return np.random.default_rng(0x5EED).standard_normal(_BANK_SIZE).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _flat_bank(level: float, sigma2: float, sign: float) -> np.ndarray:
    """The finished uint8 value of a flat-background pixel (grey ``level`` at illumination 1,
    additive noise variance ``sigma2``, no shot noise) for every noise-bank index: computed once
    by :func:`_finish` itself, so a background pixel copied from here is the value
    :func:`_finish` would give it (4 MiB per level, noise and sign)."""
    bank = _noise_bank()
    canvas = np.full((1, bank.shape[0]), level, dtype=np.float32)
    out = np.empty((1, bank.shape[0]), dtype=np.uint8)
    _finish(canvas, canvas, False, bank, 0, sign, sigma2, 0.0, out)
    return out.ravel()


@functools.lru_cache(maxsize=16)
def _illumination(
    w: int, h: int, gradient: float, angle: float, vignetting: float
) -> np.ndarray | None:
    if gradient == 0.0 and vignetting == 0.0:
        return None
    uu, vv = np.meshgrid(np.arange(w) - (w - 1) / 2, np.arange(h) - (h - 1) / 2)
    ramp = (uu * math.cos(angle) + vv * math.sin(angle)) / ((w - 1) / 2)
    r2 = (uu**2 + vv**2) / ((w - 1) ** 2 / 4 + (h - 1) ** 2 / 4)
    field = (1.0 + gradient * ramp) * (1.0 - vignetting * r2)
    return np.clip(field, 0.0, None).astype(np.float32)


def _merge_rects(rects: list[list[int]], pad: int) -> list[list[int]]:
    """Merge rects (v0, v1, u0, u1) whose ``pad``-grown versions overlap."""
    rs = [list(r) for r in rects]
    changed = True
    while changed:
        changed = False
        out: list[list[int]] = []
        for r in rs:
            for q in out:
                if (
                    r[0] - pad < q[1] + pad
                    and q[0] - pad < r[1] + pad
                    and r[2] - pad < q[3] + pad
                    and q[2] - pad < r[3] + pad
                ):
                    q[0], q[1] = min(q[0], r[0]), max(q[1], r[1])
                    q[2], q[3] = min(q[2], r[2]), max(q[3], r[3])
                    changed = True
                    break
            else:
                out.append(r)
        rs = out
    return rs


def blur(canvas: np.ndarray, sigma: float, regions: list[list[int]] | None) -> None:
    """Gaussian blur in place (whole image, or only inside ``regions`` grown by 3 sigma)."""
    rad = math.ceil(3.0 * sigma)
    k = 2 * rad + 1
    if regions is None:
        cv2.GaussianBlur(canvas, (k, k), sigma, dst=canvas, borderType=cv2.BORDER_REFLECT)
        return
    h, w = canvas.shape
    grown = [[r[0] - rad, r[1] + rad, r[2] - rad, r[3] + rad] for r in regions]
    for v0, v1, u0, u1 in _merge_rects(grown, rad):
        v0, u0, v1, u1 = max(v0, 0), max(u0, 0), min(v1, h), min(u1, w)
        s0, s1, t0, t1 = max(v0 - rad, 0), min(v1 + rad, h), max(u0 - rad, 0), min(u1 + rad, w)
        src = canvas[s0:s1, t0:t1]
        blurred = cv2.GaussianBlur(src, (k, k), sigma, borderType=cv2.BORDER_REFLECT)
        canvas[v0:v1, u0:u1] = blurred[v0 - s0 : v1 - s0, u0 - t0 : u1 - t0]


def finish_frame(
    camera: CameraModel,
    canvas: np.ndarray,
    options: RenderOptions,
    rng: np.random.Generator | None,
    blur_regions: list[list[int]] | None,
    smears: Sequence[Smear] = (),
) -> np.ndarray:
    """Blur, per-object smear (defocus, motion: :func:`smear`), exposure gain, illumination,
    noise and quantisation (module docstring).

    ``blur_regions``: the rects (v0, v1, u0, u1) drawn on a flat background (None: the whole
    canvas may differ from it).  Flat background, illumination 1 and no shot noise (the
    simulator's camera stream): only the drawn rects (grown by the blur radius) go through
    :func:`_finish`; every other pixel is copied from :func:`_flat_bank` at its bank index —
    the same values at a fraction of the cost (one 300 KB copy instead of a noise pass)."""
    if options.blur_sigma > 0:
        blur(canvas, options.blur_sigma, blur_regions)
    if smears:
        smear(canvas, smears)
        if blur_regions is not None:
            blur_regions = blur_regions + [s.grown() for s in smears]
    if options.exposure_gain != 1.0:
        canvas *= np.float32(options.exposure_gain)
    illum = _illumination(
        camera.width,
        camera.height,
        float(options.gradient),
        float(options.gradient_angle_rad),
        float(options.vignetting),
    )
    noisy = options.noise_std > 0 or options.shot_noise > 0
    bank = _noise_bank() if noisy else np.zeros(1, np.float32)
    offset, sign = 0, 1.0
    if noisy:
        rng = rng if rng is not None else np.random.default_rng()
        offset = int(rng.integers(0, bank.shape[0]))
        sign = 1.0 if rng.random() < 0.5 else -1.0
    out = np.empty((camera.height, camera.width), dtype=np.uint8)
    if blur_regions is not None and illum is None and options.shot_noise == 0:
        sigma2 = float(options.noise_std) ** 2
        rad = math.ceil(3.0 * options.blur_sigma) if options.blur_sigma > 0 else 0
        rects = np.array(blur_regions, dtype=np.int64).reshape(-1, 4) + np.array(
            [-rad, rad, -rad, rad], dtype=np.int64
        )
        flat = out.reshape(-1)
        if noisy:
            level = np.float32(options.background) * np.float32(options.exposure_gain)
            fb = _flat_bank(float(level), sigma2, sign)
            n, nb = flat.shape[0], fb.shape[0]
            first = min(n, nb - offset)
            flat[:first] = fb[offset : offset + first]
            done = first
            while done < n:  # wrap around the bank
                k = min(n - done, nb)
                flat[done : done + k] = fb[:k]
                done += k
        else:
            bg = np.full((1, 1), options.background, dtype=np.float32)
            bg *= np.float32(options.exposure_gain)
            one = np.empty((1, 1), dtype=np.uint8)
            _finish(bg, bg, False, bank, 0, 1.0, 0.0, 0.0, one)
            flat[:] = one[0, 0]
        _finish_rects(canvas, bank, offset, sign, sigma2, rects, out)
        return out
    _finish(
        canvas,
        illum if illum is not None else canvas,
        illum is not None,
        bank,
        offset,
        sign,
        float(options.noise_std) ** 2,
        float(options.shot_noise),
        out,
    )
    return out


@dataclass(frozen=True)
class Smear:
    """One object's extra blur: a Gaussian of ``sigma_px`` (defocus) along the segment
    ``(du_px, dv_px)`` (its image motion during the exposure), applied inside ``rect`` (v0, v1,
    u0, u1: the object's pixels) grown by the kernel's reach."""

    rect: tuple[int, int, int, int]
    sigma_px: float
    du_px: float
    dv_px: float
    depth_m: float = 0.0

    @property
    def reach(self) -> int:
        return (
            math.ceil(
                3.0 * max(self.sigma_px, SMEAR_MIN_SIGMA_PX)
                + 0.5 * math.hypot(self.du_px, self.dv_px)
            )
            + 1
        )

    def grown(self) -> list[int]:
        r = self.reach
        v0, v1, u0, u1 = self.rect
        return [v0 - r, v1 + r, u0 - r, u1 + r]


SMEAR_MIN_SIGMA_PX = 0.25
"""Smallest Gaussian of a smear kernel [px]: a pure motion segment is drawn anti-aliased."""
SMEAR_QUANTUM_PX = 0.05
"""Smear kernels are cached with their parameters rounded to this [px]."""


@functools.lru_cache(maxsize=512)
def _smear_kernel(sigma_q: int, du_q: int, dv_q: int) -> np.ndarray:
    sigma = max(sigma_q * SMEAR_QUANTUM_PX, SMEAR_MIN_SIGMA_PX)
    du, dv = du_q * SMEAR_QUANTUM_PX, dv_q * SMEAR_QUANTUM_PX
    length = math.hypot(du, dv)
    reach = math.ceil(3.0 * sigma + 0.5 * length) + 1
    x = np.arange(-reach, reach + 1, dtype=np.float64)
    n = max(1, math.ceil(4.0 * length))  # midpoints of n equal parts, <= 1/4 px apart
    s = (np.arange(n) + 0.5) / n - 0.5
    gx = np.exp(-0.5 * ((x[None, :] - s[:, None] * du) / sigma) ** 2)  # (n, K)
    gy = np.exp(-0.5 * ((x[None, :] - s[:, None] * dv) / sigma) ** 2)
    k = np.einsum("nv,nu->vu", gy, gx)
    return (k / k.sum()).astype(np.float32)


def smear_kernel(sigma_px: float, du_px: float, dv_px: float) -> np.ndarray:
    """Normalised (2R+1, 2R+1) kernel: a Gaussian of ``sigma_px`` swept uniformly along the
    segment from ``-(du, dv)/2`` to ``+(du, dv)/2`` [px] (rows = v, columns = u)."""
    q = SMEAR_QUANTUM_PX
    return _smear_kernel(round(sigma_px / q), round(du_px / q), round(dv_px / q))


def smear(canvas: np.ndarray, smears: Sequence[Smear]) -> None:
    """Convolve each object's pixels with its :func:`smear_kernel`, farthest object first, in
    place.  Each object's rect grown by the kernel's reach is replaced by the convolution of the
    canvas there (so a moving object's streak spills over its background); where objects
    overlap, a nearer object's kernel also acts on what it covers of a farther one."""
    h, w = canvas.shape
    for s in sorted(smears, key=lambda s: -s.depth_m):
        if s.sigma_px < SMEAR_QUANTUM_PX / 2 and math.hypot(s.du_px, s.dv_px) < SMEAR_QUANTUM_PX:
            continue
        k = smear_kernel(s.sigma_px, s.du_px, s.dv_px)
        r = k.shape[0] // 2
        v0, v1, u0, u1 = s.grown()
        v0, u0, v1, u1 = max(v0, 0), max(u0, 0), min(v1, h), min(u1, w)
        if v0 >= v1 or u0 >= u1:
            continue
        s0, s1, t0, t1 = max(v0 - r, 0), min(v1 + r, h), max(u0 - r, 0), min(u1 + r, w)
        out = cv2.filter2D(canvas[s0:s1, t0:t1], -1, k, borderType=cv2.BORDER_REFLECT)
        canvas[v0:v1, u0:u1] = out[v0 - s0 : v1 - s0, u0 - t0 : u1 - t0]

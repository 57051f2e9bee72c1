"""Ring-pattern detector and tracker (paper Sect. 3, eqs. 1-7; WhyCon, Krajník et al. 2014).

Per frame (:meth:`RingDetector.detect`):

1. For each tracked pattern only a window around its last bounding box (grown by
   ``track_margin``) is loaded into the per-pixel state buffer (that copy is also the reset, see
   :mod:`gcs.vision._kernels.layout`) and scanned, from the last centre pixel with that pattern's
   threshold; the first black pixel met (the ring) starts a flood fill with on-demand thresholding,
   then the tests of :func:`gcs.vision._kernels.segment._examine`: minimum size, away from the image
   border, outer roundness (1) on the filled outer ellipse, black fraction of the disc (allowing
   for up to the ID code's white cells), semi-axes (4) from the covariance (3) and the final test
   (5) with tolerance xi, a flood fill of the inner white disc from the centroid (must stay inside
   the ring), its roundness (2), the area ratio (d_i/d_o)^2, concentricity, and (5) for the inner
   disc; then :func:`gcs.vision._kernels.segment.confirm` (see "Decoys" below).  A tracked pattern
   therefore costs only its own area.  A ring that touches the window's rim (it moved farther)
   is left to step 2.
2. If fewer patterns than ``max_patterns`` were found (or ``max_patterns`` is None: always), the
   whole frame is loaded and searched at the search threshold, every ``row_step``-th row and
   every ``col_step``-th pixel in it (a pattern at least that tall crosses a scanned row with its
   ring, in runs longer than the column step; the fill then takes the whole ring).  Patterns
   found earlier in the frame keep their labels, so the scan skips them.
3. Each pattern: sub-pixel outer boundary -> undistortion -> conic -> position and normal
   (:mod:`gcs.vision.pose`), then its ID (:mod:`gcs.vision.ids`).  Steps 2 and 3 are one
   compiled call (:func:`gcs.vision._kernels.pipeline.search_frame`), each tracking window another.

Adaptive threshold: a found pattern's next threshold is midway between its black and white levels
(WhyCon takes the segments' mean grey levels; blur biases those towards each other on far
patterns, so we take the cores: the mean of the darkest tenth of the ring's pixels and of the
brightest tenth of the disc's pixels; the same levels set the sub-pixel edge level).  The search threshold is the last successful one; after a frame with no
pattern at all it steps through the binary subdivision of the grey range
128, 64, 192, 32, 96, 160, 224, 16, 48, 80, 112, 144, 176, 208, 240, 8, 24, ... (the bit-reversed
order of 1..255, starting again from 128 after every success), interleaved with the last
successful threshold (failed frames 1, 3, 5, ... retry it, so a pattern lost for a frame comes
back at once; frames 2, 4, 6, ... take 128, 64, 192, ...), one threshold per frame as
WhyCon (``extra_thresholds`` more in the same frame if asked; each whole-image scan at another
threshold costs a full scan), so a dark or bright scene is covered in a few frames.

Decoys (the target: zero false positives on clutter, including dark discs with lighter holes of other
ratios).  The area ratio of the pixel counts is the true (d_i/d_o)^2 only when the threshold cuts
both boundaries at half coverage.  A camera on a cluttered scene without patterns goes through
the threshold search, and at a threshold near a decoy's black level its ring shrinks and its hole
grows (the anti-aliased, blurred boundary pixels go to the white side); before a surround darker
than its hole (a dark ring with a light hole on a mid-grey wall) even the mid level takes the
outer boundary pixels as ring.  Both let rings of other ratios pass (12 false positives in
2 x 180 frames of the unit test's clutter stream).  So a candidate that passed every test is
accepted only after :func:`gcs.vision._kernels.segment.confirm`: (a) if the scan's threshold is more
than ``retest_tol`` of its contrast away from its own mid level (the mean of its core black and
white levels: the threshold the tracker would use for it in the next frame anyway), it is
segmented again at that level in a copy of the window around it and must pass all the tests
there (WhyCon's own adaptive threshold, applied before acceptance instead of one frame later);
(b) the area-ratio test is repeated with the outer area measured from the grey levels of its
boundary pixels and their outer neighbours (ring coverage (w_out - g) / (w_out - black) against
the level w_out just outside the ring), which equals the pixel count before the paper white
around a real pattern and removes the outward bias before a darker surround.  (b) is not used for the inner disc: its
pixel count at the mid level is unbiased, and a grey-level sum around it picks up the light of
the ID code cells 0.21 R away on small patterns (measured: up to +58 % on ID patterns at 3-7 m).
The statistics of the first segmentation are kept, so accepted patterns' positions are those of
before.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from gcs.types import Detection
from gcs.vision import _kernels as kn
from gcs.vision.camera import CameraModel
from gcs.vision.ids import code_radii
from gcs.vision.pattern import PatternGeometry


def threshold_sequence() -> list[int]:
    """Search thresholds after failures: binary subdivision of 0..256 (128, 64, 192, 32, ...)."""
    seq: list[int] = []
    step = 128
    while step >= 1:
        seq.extend(range(step, 256, 2 * step))
        step //= 2
    return seq


_SEQ = threshold_sequence()


@dataclass(frozen=True)
class DetectorParams:
    """Detector tolerances (defaults tuned on rendered frames, see docs/BENCHMARKS.md).

    min_size_px: smallest black ring segment [px]; min_inner_px: smallest inner disc [px].
    rho_max: roundness tolerance of eq. (1) (outer ring); 1.2 lets thin diagonal ellipses (aspect
        up to ~4.2:1, tilted patterns in the corners of a wide lens; a pattern at 1 m tilted
        34 deg at pixel (70, 70) of the Caspa lens is 84 x 22 px, rho = 1.02) through, eq. (5)
        with xi does the strict shape test.
    rho_max_inner: roundness tolerance of eq. (2) (inner disc).  The bounding-box roundness of a
        thin ellipse depends on its orientation: a diagonal one of aspect a/b has
        rho = (a^2 + b^2) / (2 a b) - 1 (1.1 at 4:1, the inner disc of a pattern tilted 35 deg
        in a corner of the Caspa lens), so the inner test is looser; eq. (5) on the inner disc
        (xi_inner), the area ratio and concentricity are the strict ones.
    black_frac_tol: relative tolerance of the ring's black fraction of the filled disc
        (1 - (d_i/d_o)^2, minus at most the ID code's white part).
    ratio_tol: relative tolerance of the inner-disc / full-disc area ratio (d_i/d_o)^2:
        accepted within [1 - ratio_tol, 1 + ratio_tol / 2] times the nominal ratio.
    concentricity: largest inner/outer centre distance, fraction of the mean outer semi-axis.
    xi: tolerance of the final test (5) on the filled outer disc; xi_inner: the same for the
        inner disc (small, noisy), both |pi e0 e1 / s - 1|.
    border_px: segments within this distance of the image border are rejected (cut patterns).
    min_contrast: smallest white-mean minus black-mean [grey levels].
    edge_band: fraction of the half-height (half-width) whose rows (columns) give edge points.
    conic_iterations: Sampson re-weightings of the conic fit.
    min_cell_px: smallest length of one code sector along the ring (at the code's mid radius,
        on the ellipse's minor axis) for reading an ID [px]; the code annulus must also be at
        least 0.8 px wide there (the code's physical limits, :mod:`gcs.vision.ids`).
    id_llr: log-likelihood margin of the best code word over the second-best hypothesis (another
        word or a plain ring) with which a single read is accepted, and with which a track's
        accumulated evidence confirms its identity (:mod:`gcs.vision.ids`).
    id_decay: a track's accumulated code evidence is multiplied by this before each new read.
    id_reread: a track whose identity is confirmed with twice ``id_llr`` reads its code only
        every ``id_reread``-th frame (tracked frames in between skip the read), so another
        pattern that takes a tracked pattern's place keeps its identity for up to that many
        frames (1, the default: every frame is read).
    id_s2_floor: floor of the code fit's residual variance (normalized grey levels^2).
    outlier_sigma: outer edge points farther than this many robust sigmas from the fitted conic
        are rejected (an occluder's or merged blob's boundary).
    recover_occluded: a black segment that fails the outer tests is searched for a ring's hole
        (a ring merged with another dark blob; :func:`gcs.vision._kernels.segment.recover`).
    max_occluded: largest share of the outer boundary without support (hidden, merged or
        rejected) a fix is reported with; beyond it the pattern is rejected.
    occlusion_cov: the position covariance's standard deviations grow by a factor
        1 + occlusion_cov * occ / (1 - occ) for the occluded share occ.
    extra_thresholds: after a whole-image scan found nothing, scans with that many more
        thresholds of the search sequence in the same frame (0: one per frame, as WhyCon).
    row_step: the whole-image search scans every row_step-th row (a pattern at least that many
        pixels tall always crosses one; segments crossing none are never classified).
    col_step: ... and every col_step-th pixel of those rows: a pattern is found when one of
        them lies in its black ring.  3 px is below the ring's width at the sensor model's
        reliable range (3.4 px at d = 13.9 px tilted 35 deg; see docs/DESIGN_NOTES.md).
    track_margin: a tracked pattern's search window is its last bounding box grown by this
        fraction of its size (+ 4 px) on each side.
    retest_tol: a candidate found at a threshold more than this fraction of its contrast (core
        white - core black) away from its own mid level is segmented and tested again at the mid
        level before it is accepted (see "Decoys" in the module docstring).
    ratio_grain_corrected: the area-ratio test with the grey-level outer area allows this share
        of the small-disc pixel-grain allowance above the nominal ratio (the pixel-count test
        allows all of it).  Of 894 real patterns detected at 3-5.5 m (plain and ID, backgrounds
        128/150/235) the largest needed 0.78 of it (ID patterns: code light in the boundary
        pixels), plain ones <= 0.34; 0.6 lowered the bench's ID detection at 3-5.5 m to 98.8 %,
        0.8 keeps 99.2 %.  Small decoys need 0.85 and more, except rings of 8-11 px diameter
        (below the sensor model's smallest in-range pattern), of which 0.8 lets some through.
    """

    min_size_px: int = 40
    min_inner_px: int = 8
    rho_max: float = 1.2
    rho_max_inner: float = 1.5
    black_frac_tol: float = 0.12
    ratio_tol: float = 0.22
    concentricity: float = 0.15
    xi: float = 0.02
    xi_inner: float = 0.15
    border_px: int = 5
    min_contrast: float = 20.0
    edge_band: float = 0.75
    conic_iterations: int = 2
    min_cell_px: float = 1.5
    id_llr: float = 12.0
    id_decay: float = 0.9
    id_reread: int = 1
    id_s2_floor: float = 1e-4
    outlier_sigma: float = 3.5
    recover_occluded: bool = True
    max_occluded: float = 0.4
    occlusion_cov: float = 5.0
    extra_thresholds: int = 0
    read_ids: bool = True
    blur_correction: bool = True
    row_step: int = 4
    col_step: int = 3
    track_margin: float = 0.5
    retest_tol: float = 0.1
    ratio_grain_corrected: float = 0.8

    def as_array(self, geometry: PatternGeometry) -> np.ndarray:
        prm = np.zeros(kn.N_PARAMS)
        prm[kn.P_MIN_SIZE] = self.min_size_px
        prm[kn.P_MIN_INNER] = self.min_inner_px
        prm[kn.P_RHO_MAX] = self.rho_max
        prm[kn.P_RHO_MAX_IN] = self.rho_max_inner
        prm[kn.P_AREA_TOL] = self.black_frac_tol
        prm[kn.P_RATIO2] = geometry.ratio**2
        prm[kn.P_WMAX] = max_code_white_fraction(geometry)
        prm[kn.P_CONC_TOL] = self.concentricity
        prm[kn.P_XI] = self.xi
        prm[kn.P_XI_INNER] = self.xi_inner
        prm[kn.P_BORDER] = max(5, self.border_px)
        prm[kn.P_MIN_CONTRAST] = self.min_contrast
        prm[kn.P_RATIO_TOL] = self.ratio_tol
        prm[kn.P_RETEST_TOL] = self.retest_tol
        prm[kn.P_GRAIN_CORR] = self.ratio_grain_corrected
        prm[kn.P_RECOVER] = 1.0 if self.recover_occluded else 0.0
        return prm


def max_code_white_fraction(geometry: PatternGeometry) -> float:
    """Largest fraction of the black ring any ID code prints white."""
    from gcs.vision.pattern import CODEBOOK

    best = 0.0
    for pid in range(len(CODEBOOK)):
        best = max(best, geometry.code_white_fraction(pid))
    return best


_WARM = [False]


def _warm_up() -> None:
    """Run every path once on a drawn 96x96 ring (loads the kernels from the on-disk cache): the
    full search, the tracked frames after it, and a frame that loses the pattern."""
    import cv2

    img = np.full((96, 96), 220, np.uint8)
    cv2.circle(img, (48, 48), 30, 20, -1, cv2.LINE_AA)
    cv2.circle(img, (48, 48), 12, 220, -1, cv2.LINE_AA)
    cam = CameraModel.ideal(96, 96, 1.0, (-0.1, 0.0, 0.0, 0.0, 0.0))
    det = RingDetector(cam, PatternGeometry(0.18), warm_up=False)
    for _ in range(3):
        det.detect(img)
    det.detect(np.full_like(img, 220))


@dataclass
class FrameStats:
    """Diagnostics of the last frame: scans run, pixels touched, rejection counters."""

    scans: int = 0
    touched: int = 0
    thresholds: list[int] = field(default_factory=list)
    reasons: np.ndarray = field(default_factory=lambda: np.zeros(kn.N_REASONS, dtype=np.int64))


class RingDetector:
    """Finds ring patterns in grey frames of one camera and keeps tracking state across frames.

    ``max_patterns``: how many patterns to look for (the scan stops when that many are found);
    None = all patterns in the frame (a whole-image scan every frame).
    ``warm_up``: the first detector of a process runs once on a small synthetic ring so that the
    compiled kernels are loaded from numba's on-disk cache before the first real frame (and its
    ``last_elapsed_ms`` measures detection, not loading).
    """

    def __init__(
        self,
        camera: CameraModel,
        geometry: PatternGeometry,
        params: DetectorParams | None = None,
        max_patterns: int | None = 1,
        warm_up: bool = True,
    ) -> None:
        if max_patterns is not None and max_patterns < 1:
            raise ValueError(f"max_patterns must be >= 1 or None, got {max_patterns}")
        self.camera = camera
        self.geometry = geometry
        self.params = params or DetectorParams()
        self.max_patterns = max_patterns
        self._prm = self.params.as_array(geometry)
        w, h = camera.width, camera.height
        self._st = np.zeros(w * h, dtype=np.uint16)
        self._q = np.zeros(2 * w * h + 8, dtype=np.int32)
        self._cnt = np.zeros(4, dtype=np.int64)
        for a in (self._st, self._q):
            a.fill(0)  # touch the pages now, not during the first frame
        cap = 64 if max_patterns is None else max_patterns
        self._out = np.zeros((cap, kn.N_STATS))
        self._edge = np.zeros((4 * (w + h) + 16, 2))  # outer + inner boundary points
        self._edge_norm = np.zeros_like(self._edge)
        self._K = np.ascontiguousarray(camera.K)
        self._dist = np.ascontiguousarray(camera.dist)
        self._mouts = np.zeros((cap, kn.N_MOUT))  # measure() output per pattern
        self._dv = np.zeros((cap, kn.N_DET))  # detection vectors
        self._tracks = np.zeros((cap, kn.N_TRACK), dtype=np.int64)  # T_* rows
        self._lls = np.zeros((cap, kn.N_WORDS + 1))  # code log-likelihoods per measured row
        self._reads = np.ones(cap, dtype=np.int64)  # per row: read its code (1) or skip (0)
        self._ev = np.zeros((cap, kn.N_WORDS + 1))  # accumulated code evidence per track
        self._ids = [-1] * cap  # confirmed identity per track (-1: none)
        self._strong = [False] * cap  # identity confirmed with twice id_llr (reads skipped)
        self._track_px = np.zeros((cap, 3))  # last pixel centre and major semi-axis per track
        self._frame = 0
        self._n_tracks = 0
        self._res = np.zeros(2, dtype=np.int64)
        geo = geometry
        assert geo.inner_diameter_m is not None and geo.code_r0 is not None
        assert geo.code_r1 is not None
        mp = np.zeros(kn.N_MPARAMS)
        mp[kn.M_BAND] = self.params.edge_band
        mp[kn.M_ITER] = self.params.conic_iterations
        mp[kn.M_R_OUT] = 0.5 * geo.outer_diameter_m
        mp[kn.M_R_IN] = 0.5 * geo.inner_diameter_m
        mp[kn.M_CODE0 : kn.M_CODE2 + 1] = code_radii(geo)
        mp[kn.M_READ] = 1.0 if self.params.read_ids else 0.0
        mp[kn.M_MIN_CELL] = self.params.min_cell_px
        mp[kn.M_ID_CONTRAST] = max(40.0, self.params.min_contrast)
        mp[kn.M_ID_LLR] = self.params.id_llr
        mp[kn.M_S2_FLOOR] = self.params.id_s2_floor
        mp[kn.M_OUTLIER] = self.params.outlier_sigma
        mp[kn.M_MAX_OCC] = self.params.max_occluded
        mp[kn.M_OCC_COV] = self.params.occlusion_cov
        mp[kn.M_RATIO2] = geo.ratio**2
        mp[kn.M_RATIO_TOL] = self.params.ratio_tol
        mp[kn.M_CONC] = self.params.concentricity
        mp[kn.M_CODE_MID] = geo.code_mid
        mp[kn.M_CODE_WIDTH] = geo.code_r1 - geo.code_r0
        mp[kn.M_BLURCORR] = 1.0 if self.params.blur_correction else 0.0
        mp[kn.M_QXI] = self.params.xi
        mp[kn.M_TRACK_MARGIN] = self.params.track_margin
        self._mprm = mp
        self.last_elapsed_ms = 0.0
        self.stats = FrameStats()
        self.reset()
        if not _WARM[0] and warm_up:
            _WARM[0] = True
            _warm_up()

    def reset(self) -> None:
        """Forget tracks and the learned threshold (the next frame is a fresh search)."""
        self._n_tracks = 0
        self._ids = [-1] * len(self._ids)
        self._strong = [False] * len(self._ids)
        self._search_idx = 0
        self._search_thr = _SEQ[0]
        self._search_start = 0
        self._last_good: int | None = None
        self._fails = 0

    @property
    def search_threshold(self) -> int:
        """Threshold of the next whole-image search (grey level)."""
        return int(self._search_thr)

    # ------------------------------------------------------------------------------------------
    def detect(self, gray: np.ndarray) -> list[Detection]:
        """Patterns in ``gray`` (uint8, H x W of the camera), tracked from the previous frame."""
        t0 = time.perf_counter()
        cam = self.camera
        if gray.dtype != np.uint8 or gray.ndim != 2:
            raise ValueError(
                f"expected a uint8 grey image, got {gray.dtype} with shape {gray.shape}"
            )
        if gray.shape != (cam.height, cam.width):
            raise ValueError(
                f"image is {gray.shape[1]}x{gray.shape[0]} but the camera calibration is "
                f"{cam.width}x{cam.height}"
            )
        flat = gray.reshape(-1) if gray.flags.c_contiguous else np.ascontiguousarray(gray).ravel()
        w, h = cam.width, cam.height
        p = self.params
        st = FrameStats()
        reasons = st.reasons
        cnt = self._cnt
        cnt.fill(0)
        out = self._out
        tracks = self._tracks
        want = out.shape[0] if self.max_patterns is None else self.max_patterns
        n = 0  # patterns found so far in this frame: out[0:n]
        src: list[int] = []  # per row found by tracking: its track
        reads = self._reads
        reads.fill(1)
        self._frame += 1
        # 1. tracked patterns: only the window around each last detection is loaded (= reset)
        #    and scanned, from the last centre with that pattern's threshold (one compiled call)
        for j in range(self._n_tracks):
            if n >= want:
                break
            st.scans += 1
            st.thresholds.append(int(tracks[j, kn.T_THR]))
            if kn.track_window(
                flat, self._st, w, h, self._q, cnt, out, n, tracks[j], self._prm, reasons
            ):
                src.append(j)
                reads[n] = self._read_track(j)
                n += 1
        # 2. full search for (more) patterns at the search threshold: the whole frame is loaded
        #    (found patterns keep their labels, so the scan skips them) and, if there are any
        #    patterns then, all are measured in the same compiled call.  One threshold per
        #    frame: after a frame without any pattern the next frame tries the next threshold of
        #    the sequence (``extra_thresholds`` > 0 tries more within the frame).
        n_tracked = n
        attempts = 0
        n_meas = -1  # not measured yet
        res = self._res
        while n < want and attempts <= p.extra_thresholds:
            st.scans += 1
            st.thresholds.append(self._search_thr)
            kn.search_frame(
                flat, self._st, w, h, self._q, cnt, out, n, want, self._search_start,
                self._search_thr, self._prm, reasons, p.row_step, p.col_step, self._K,
                self._dist, self._mprm, self._edge, self._edge_norm, self._mouts, self._dv,
                tracks, self._lls, reads, res,
            )  # fmt: skip
            n += int(res[0])
            attempts += 1
            if n:
                n_meas = int(res[1])
                if n_meas:
                    break
            # nothing found, or only candidates the measurement rejected (a hole whose ring
            # the fit does not confirm): the next threshold of the search
            self._advance_search()
        if n and n_meas < 0:
            n_meas = kn.measure_all(
                flat, self._st, self._q, w, h, out, n, self._K, self._dist, self._mprm,
                self._edge, self._edge_norm, self._mouts, self._dv, tracks, self._lls, reads,
            )  # fmt: skip
        n_meas = max(n_meas, 0)
        dets = self._identify(n, n_tracked, src) if n else []
        if n_meas:
            thr = tracks[:n_meas, kn.T_THR].tolist()
            self._search_thr = round(sum(thr) / n_meas)
            self._last_good = self._search_thr
            self._search_idx = -1  # the sequence restarts at 128 after the next failure
            self._fails = 0
        self._n_tracks = n_meas
        st.touched = int(cnt[2])
        self.stats = st
        self.last_elapsed_ms = (time.perf_counter() - t0) * 1e3
        return dets

    def _read_track(self, j: int) -> int:
        """1 if tracked pattern ``j`` reads its code this frame: always until its identity is
        confirmed with twice ``id_llr``, then every ``id_reread``-th frame."""
        if not self._strong[j]:
            return 1
        return int(self._frame % max(1, self.params.id_reread) == 0)

    def _identify(self, n: int, n_tracked: int, src: list[int]) -> list[Detection]:
        """Detections of the measured rows ``[0:n]`` with their identities: each measured
        pattern inherits the code evidence of its track (a row found in track j's window, or a
        row of the full search within one major semi-axis of a track's last centre that no row
        took; either only while the image's major semi-axis changed by less than 20 %), decayed by ``id_decay`` and plus this frame's code log-likelihoods (each clipped
        at -1.5 ``id_llr``); the identity is the word with the most evidence when it leads every
        other hypothesis (the other words, a plain ring) by ``id_llr``, and a confirmed identity
        is kept while it stays the most likely one (frames whose read fails or is skipped change
        nothing); a read that alone rejects the identity by ``id_llr`` restarts the evidence.  The new tracks take the measured rows' evidence in order (in place: a
        tracked row's track index is never below its new index)."""
        p = self.params
        ev_all = self._ev
        ids = self._ids
        strong = self._strong
        tpx = self._track_px
        n_old = self._n_tracks
        snap: tuple | None = None
        taken = set(src)
        dets: list[Detection] = []
        m = 0
        for k in range(n):
            v = self._dv[k].tolist()
            if not v[kn.D_OK]:
                continue
            if k < n_tracked:
                j = src[k]
                if abs(math.log(max(v[kn.D_AXES], 4.0) / tpx[j, 2])) > 0.2:
                    # not the same pattern (its image changed size by > 20 % in a frame)
                    ids[j] = -1
                    strong[j] = False
                    ev_all[j] = 0.0
                if j != m:
                    ev_all[m] = ev_all[j]
                    ids[m] = ids[j]
                    strong[m] = strong[j]
            else:
                j = -1
                if n_old:
                    if snap is None:
                        snap = (ev_all[:n_old].copy(), ids[:n_old], strong[:n_old], tpx[:n_old])
                        snap = (*snap[:3], snap[3].copy())
                    j = _gate(v[kn.D_PX], v[kn.D_PX + 1], snap[3], taken)
                    if j >= 0 and abs(math.log(max(v[kn.D_AXES], 4.0) / snap[3][j, 2])) > 0.2:
                        j = -1
                if j >= 0:
                    ev_all[m] = snap[0][j]
                    ids[m] = snap[1][j]
                    strong[m] = snap[2][j]
                else:
                    ev_all[m] = 0.0
                    ids[m] = -1
                    strong[m] = False
            read_now = v[kn.D_IDSTAT] == 1.0
            if read_now:
                ev = ev_all[m]
                ll = np.maximum(self._lls[k], -1.5 * p.id_llr)
                if ids[m] >= 0 and ll[ids[m]] <= -p.id_llr:
                    # this frame alone rejects the identity: another pattern took the track's
                    # place; its evidence starts again from this read
                    ev[:] = ll
                    ids[m] = -1
                else:
                    ev *= p.id_decay
                    ev += ll
                best = int(ev.argmax())
                top = ev[best]
                ev[best] = -np.inf
                lead = top - ev.max()
                ev[best] = top
                if best < kn.N_WORDS and lead >= p.id_llr:
                    ids[m] = best
                elif ids[m] >= 0 and best != ids[m]:
                    ids[m] = -1
                strong[m] = ids[m] >= 0 and lead >= 2.0 * p.id_llr
            ident = ids[m]
            tpx[m, 0] = v[kn.D_PX]
            tpx[m, 1] = v[kn.D_PX + 1]
            tpx[m, 2] = max(v[kn.D_AXES], 4.0)
            angle = None
            if read_now and ident >= 0 and int(v[kn.D_WORD]) == ident:
                th = 2.0 * math.pi * (v[kn.D_PHASE] / kn.N_SUB + v[kn.D_ROT]) / kn.CODE_CELLS
                angle = math.atan2(math.sin(th), math.cos(th))
            own = angle is not None and v[kn.D_MARGIN] >= p.id_llr
            dets.append(_detection(v, None if ident < 0 else ident, angle, own))
            m += 1
        return dets

    def _advance_search(self) -> None:
        """Threshold for the next whole-image search after one found nothing: the last
        successful threshold and the binary subdivision sequence in turn (a pattern lost for a
        moment - occluded, out of view, one bad frame - comes back at once)."""
        self._fails += 1
        if self._last_good is not None and self._fails % 2 == 1:
            self._search_thr = self._last_good
        else:
            self._search_idx = (self._search_idx + 1) % len(_SEQ)
            self._search_thr = _SEQ[self._search_idx]

    # ------------------------------------------------------------------------------------------


def _gate(u: float, v: float, px: np.ndarray, taken: set[int]) -> int:
    """The track (row of ``px``: last centre u, v and major semi-axis [px]) nearest to (u, v)
    within its semi-axis and not in ``taken`` (then added to it), or -1."""
    best = -1
    bd = math.inf
    for j in range(px.shape[0]):
        d = math.hypot(px[j, 0] - u, px[j, 1] - v)
        if d <= px[j, 2] and d < bd and j not in taken:
            best = j
            bd = d
    if best >= 0:
        taken.add(best)
    return best


def _detection(v: list[float], pid: int | None, angle: float | None, own: bool) -> Detection:
    """The Detection of a detection vector (D_* of
    :func:`gcs.vision._kernels.pipeline.measure_all`, as a list) with its identity (``own``:
    the frame's own read gave it)."""
    c = v[kn.D_COV : kn.D_COV + 6]
    return Detection(
        (v[1], v[2], v[3]),
        (v[4], v[5], v[6]),
        (v[7], v[8]),
        (v[9], v[10]),
        v[kn.D_ROUND],
        v[kn.D_BW],
        v[kn.D_QUAL],
        pid,
        angle,
        occluded_fraction=v[kn.D_OCC],
        position_cov=((c[0], c[1], c[2]), (c[1], c[3], c[4]), (c[2], c[4], c[5])),
        id_read=own,
    )


def ellipse_angle_rad(det_cov: tuple[float, float, float]) -> float:
    """Orientation of the major axis from covariance (cxx, cxy, cyy) [rad] (for drawing)."""
    cxx, cxy, cyy = det_cov
    return 0.5 * math.atan2(2 * cxy, cxx - cyy)

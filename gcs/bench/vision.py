"""Ring detector benchmark (``gcs bench vision``): renders sequences with
:mod:`gcs.sim_vehicle.render` and times :class:`gcs.vision.detector.RingDetector` on one core
(process CPU time of each ``detect`` call), next to OpenCV's ArUco detector
(``cv2.aruco.ArucoDetector``, DICT_4X4_50, a marker of the same side as the ring's outer
diameter, at the same poses, rendered by the same ray casting through the same lens) with and
without sub-pixel corner refinement.  ArUco's position is the marker centre from
``cv2.solvePnP(SOLVEPNP_IPPE_SQUARE)`` on its four corners; its time is ``detectMarkers`` only
(the ring detector's time includes pose and ID).  :func:`run_vision` returns one dict per case
with the keys of :data:`KEYS`.
"""

from __future__ import annotations

import math
import time

NOTES: list[str] = []

KEYS = (
    "case",
    "detector",
    "resolution",
    "frames",
    "median_ms",
    "p99_ms",
    "detection_rate",
    "false_positives",
    "wrong_ids",
    "ids_read",
    "pos_err_median_m",
    "pos_err_mean_m",
    "pos_err_max_m",
    "pos_err_median_pct",
    "pos_err_mean_pct",
    "pos_err_max_pct",
)


class _Tally:
    """What one bench case counts: per-frame times, position errors against the truth, the
    distances they relate to, detections found, false positives, IDs read and wrong IDs."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.errs: list[float] = []
        self.dists: list[float] = []
        self.found = self.fp = self.wrong = self.ids = 0

    def hit(self, position, truth, pid_read=None, pid_true=None) -> None:
        """A detection at ``position`` of the pattern at ``truth`` (camera frame [m])."""
        import numpy as np

        truth = np.asarray(truth, float)
        self.found += 1
        self.errs.append(float(np.linalg.norm(np.asarray(position, float) - truth)))
        self.dists.append(float(np.linalg.norm(truth)))
        if pid_read is not None:
            self.ids += 1
            self.wrong += pid_read != pid_true

    def stats(self, name: str, detector: str, res: str, n_expected: int) -> dict:
        import numpy as np

        t = np.asarray(self.times)
        e = np.asarray(self.errs, dtype=float)
        d = np.asarray(self.dists, dtype=float)
        pct = 100 * e / d if e.size else e

        def agg(a, f):
            return float(f(a)) if a.size else None

        return {
            "case": name,
            "detector": detector,
            "resolution": res,
            "frames": len(self.times),
            "median_ms": float(np.median(t)),
            "p99_ms": float(np.percentile(t, 99)),
            "detection_rate": (self.found / n_expected) if n_expected else None,
            "false_positives": int(self.fp),
            "wrong_ids": int(self.wrong),
            "ids_read": int(self.ids),
            "pos_err_median_m": agg(e, np.median),
            "pos_err_mean_m": agg(e, np.mean),
            "pos_err_max_m": agg(e, np.max),
            "pos_err_median_pct": agg(pct, np.median),
            "pos_err_mean_pct": agg(pct, np.mean),
            "pos_err_max_pct": agg(pct, np.max),
        }


class _Aruco:
    """ArUco marker rendering (ray casting through the camera's undistortion map) and timing."""

    def __init__(self, camera, side_m: float):
        import cv2
        import numpy as np

        self.cv2 = cv2
        self.camera = camera
        self.side = side_m
        self.dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        marker = cv2.aruco.generateImageMarker(self.dictionary, 7, 240, borderBits=1)
        # texture with a white quiet zone of one marker cell (40 px) around it
        tex = np.full((320, 320), 255, np.uint8)
        tex[40:280, 40:280] = marker
        self.tex = tex.astype(np.float32)
        self.tex_scale = 240 / side_m  # texture px per metre
        from gcs.sim_vehicle.render import undistortion_map

        umap = undistortion_map(camera)
        self.rays = np.dstack([umap.xy, np.ones(umap.xy.shape[:2])]).reshape(-1, 3)

    def render(self, R, t, background, noise, blur, rng):
        import numpy as np

        cv2 = self.cv2
        n = R[:, 2]
        denom = self.rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (n @ t) / denom
        P = self.rays * s[:, None] - t
        loc = P @ R
        tx = loc[:, 0] * self.tex_scale + 160 - 0.5
        ty = -loc[:, 1] * self.tex_scale + 160 - 0.5
        h, w = self.camera.height, self.camera.width
        mapx = tx.reshape(h, w).astype(np.float32)
        mapy = ty.reshape(h, w).astype(np.float32)
        bad = ~(s.reshape(h, w) > 0)
        mapx[bad] = -1e6
        tex = 20 + self.tex * (210 / 255)
        img = cv2.remap(
            tex,
            mapx,
            mapy,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=float(background),
        )
        if blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur)
        img = img + rng.normal(0, noise, img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    def detect(self, img, refine: bool):
        import numpy as np

        cv2 = self.cv2
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = (
            cv2.aruco.CORNER_REFINE_SUBPIX if refine else cv2.aruco.CORNER_REFINE_NONE
        )
        det = cv2.aruco.ArucoDetector(self.dictionary, params)
        t0 = time.process_time_ns()
        corners, ids, _ = det.detectMarkers(img)
        ms = (time.process_time_ns() - t0) * 1e-6
        out = []
        if ids is not None:
            h = self.side / 2
            obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)
            for c, i in zip(corners, ids.ravel(), strict=True):
                ok, _rv, tv = cv2.solvePnP(
                    obj,
                    c.reshape(4, 2).astype(np.float64),
                    self.camera.K,
                    self.camera.dist,
                    flags=cv2.SOLVEPNP_IPPE_SQUARE,
                )
                if ok:
                    out.append((int(i), tv.ravel()))
        return ms, out


def cpu_detect(det, img):
    """``det.detect(img)`` and its process CPU time [ms] (the machine is shared: wall time
    would count the other processes)."""
    t0 = time.process_time_ns()
    d = det.detect(img)
    return d, (time.process_time_ns() - t0) * 1e-6


def _random_pose(rng, cam, dmin, dmax, tilt_deg=35.0, margin_px=12):
    import numpy as np

    from gcs.sim_vehicle.render import facing_rotation

    for _ in range(200):
        D = rng.uniform(dmin, dmax)
        u = rng.uniform(0, cam.width)
        v = rng.uniform(0, cam.height)
        t = cam.pixel_rays(np.array([[u, v]]))[0] * D
        R = facing_rotation(
            rng.uniform(0, 2 * math.pi),
            rng.uniform(0, math.radians(tilt_deg)),
            rng.uniform(0, 2 * math.pi),
        )
        # the whole pattern incl. paper margin (and the ArUco marker's corners) must be inside
        r = 0.09 * 1.3 * math.sqrt(2)
        ring = (
            t
            + (
                R
                @ np.array(
                    [[r * math.cos(a), r * math.sin(a), 0] for a in np.linspace(0, 2 * math.pi, 16)]
                ).T
            ).T
        )
        px = cam.project(ring)
        if (
            np.all(np.isfinite(px))
            and px[:, 0].min() > margin_px
            and px[:, 1].min() > margin_px
            and px[:, 0].max() < cam.width - margin_px
            and px[:, 1].max() < cam.height - margin_px
        ):
            return R, t
    raise RuntimeError("no pose found")


def run_vision(quick: bool = False, seed: int = 1) -> list[dict]:
    import cv2
    import numpy as np

    from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
    from gcs.vision.camera import CameraModel
    from gcs.vision.detector import RingDetector
    from gcs.vision.pattern import PatternGeometry

    cv2.setNumThreads(1)
    from pathlib import Path

    cams = {}
    root = Path(__file__).resolve().parents[2] / "hil_configs" / "cameras"
    for name, (w, h) in {"640x480": (640, 480), "752x480": (752, 480)}.items():
        f = root / f"caspa_{name}.yaml"
        if f.exists():
            cams[name] = CameraModel.load(f)
        else:  # a lens like the Caspa's (k1 ~ -0.3)
            cams[name] = CameraModel.ideal(w, h, math.radians(74), (-0.3, 0.1, 0, 0, -0.014))
    from gcs.sim_vehicle.render import undistortion_map

    for name, cam in list(cams.items()):
        try:
            undistortion_map(cam)
        except ValueError:
            # the renderer cannot invert this calibration over the whole image (k3 bends the
            # radial curve back in the corners): bench the same lens without k3
            d = cam.dist.copy()
            d[4] = 0.0
            cams[name] = CameraModel(cam.width, cam.height, cam.K, d, cam.name + " (k3=0)")
            NOTES.append(f"{name}: renderer cannot invert the calibration; k3 set to 0")
    geo = PatternGeometry(0.18)
    rng = np.random.default_rng(seed)
    results: list[dict] = []
    nf = 60 if quick else 300
    opts = RenderOptions(background=150, noise_std=3.0, blur_sigma=0.6)

    def warm(det, img):
        for _ in range(3):
            det.detect(img)
        det.reset()

    for res, cam in cams.items():
        # 1. tracked moving pattern (with ID)
        det = RingDetector(cam, geo)
        frames = []
        for k in range(nf):
            s = k / nf
            t = np.array(
                [
                    0.6 * math.sin(2 * math.pi * s),
                    0.3 * math.sin(4 * math.pi * s),
                    2.0 + 1.0 * math.sin(2 * math.pi * s * 0.5),
                ]
            )
            R = facing_rotation(0.5 * s * 2 * math.pi, math.radians(20), 2 * math.pi * s)
            frames.append((render(cam, [PatternPose(geo, 3, R, t)], opts, rng=rng), t, 3))
        warm(det, frames[0][0])
        tally = _Tally()
        for img, t, pid in frames:
            d, ms = cpu_detect(det, img)
            tally.times.append(ms)
            if d:
                tally.hit(d[0].position_m, t, d[0].pattern_id, pid)
        results.append(tally.stats("tracked", "ring", res, nf))

        # 2. full search (reset every frame) on bright / mid-grey noisy backgrounds, one pattern;
        #    cluttered backgrounds without patterns; ArUco on the same poses
        aruco = _Aruco(cam, geo.outer_diameter_m)
        for case, ro, with_pattern in (
            ("full-bright", RenderOptions(background=235, noise_std=2.0, blur_sigma=0.6), True),
            (
                "full-midgrey-noisy",
                RenderOptions(background=128, noise_std=8.0, blur_sigma=0.6),
                True,
            ),
            (
                "full-cluttered",
                RenderOptions(background=128, noise_std=5.0, blur_sigma=0.6, clutter=40),
                False,
            ),
        ):
            det = RingDetector(cam, geo, max_patterns=1)
            tally = _Tally()
            a_res = {refine: _Tally() for refine in (False, True)}
            n_case = nf // 2 if case == "full-cluttered" else nf
            for k in range(n_case):
                R, t = _random_pose(rng, cam, 0.7, 4.0)
                pats = [PatternPose(geo, None, R, t)] if with_pattern else []
                img = render(cam, pats, ro, rng=rng)
                if k == 0:
                    warm(det, img)
                det.reset()
                d, ms = cpu_detect(det, img)
                tally.times.append(ms)
                if with_pattern:
                    if d:
                        tally.hit(d[0].position_m, t)
                else:
                    tally.fp += len(d)
                # ArUco at the same pose (or on the same cluttered frame)
                aimg = (
                    aruco.render(R, t, ro.background, ro.noise_std, ro.blur_sigma, rng)
                    if with_pattern
                    else img
                )
                for refine in (False, True):
                    ms, out = aruco.detect(aimg, refine)
                    ar = a_res[refine]
                    ar.times.append(ms)
                    if with_pattern:
                        if out:
                            ar.hit(out[0][1], t)
                    else:
                        ar.fp += len(out)
            exp = n_case if with_pattern else 0
            results.append(tally.stats(case, "ring", res, exp))
            for refine in (False, True):
                name = "aruco-subpix" if refine else "aruco"
                results.append(a_res[refine].stats(case, name, res, exp))

        # 2b. clutter as a camera sees it: the same cluttered scenes as one stream, the detector
        #     never reset, so after each failed frame the threshold search takes the next level
        #     (128, 64, 192, 32, 96, ...): decoys are seen at many thresholds, not only at 128.
        #     Without a pattern (every detection is a false positive) and with one pattern at a
        #     random pose each frame (0.7-4 m, all patterns searched every frame: a detection
        #     farther than 10 % of the distance from it is a false positive)
        ro = RenderOptions(background=128, noise_std=5.0, blur_sigma=0.6, clutter=40)
        srng = np.random.default_rng([seed, 3, len(results)])  # the other cases' scenes unchanged
        for case, with_pattern in (("stream-cluttered", False), ("stream-cluttered-1", True)):
            det = RingDetector(cam, geo, max_patterns=None if with_pattern else 1)
            tally, thrs = _Tally(), set()
            n_case = 3 * nf // 5
            for _k in range(n_case):
                R, t = _random_pose(srng, cam, 0.7, 4.0)
                pats = [PatternPose(geo, None, R, t)] if with_pattern else []
                img = render(cam, pats, ro, rng=srng)
                thrs.add(det.search_threshold)
                d, ms = cpu_detect(det, img)
                tally.times.append(ms)
                hit = False
                for x in d:
                    e = float(np.linalg.norm(np.array(x.position_m) - t))
                    if with_pattern and not hit and e < 0.1 * float(np.linalg.norm(t)):
                        hit = True
                        tally.hit(x.position_m, t)
                    else:
                        tally.fp += 1
            exp = n_case if with_pattern else 0
            results.append(tally.stats(case, "ring", res, exp))
            NOTES.append(f"{res} {case}: {len(thrs)} search thresholds visited")

        # 3. ten patterns per frame (IDs 0..9): tracked with max_patterns=10, and "all"
        for mp, label in ((10, "10-patterns-tracked"), (None, "10-patterns-all")):
            det = RingDetector(cam, geo, max_patterns=mp)
            poses = []
            for i in range(10):
                gx, gy = i % 5, i // 5
                t0 = np.array([(gx - 2) * 0.45, (gy - 0.5) * 0.55, 2.6])
                poses.append((t0, facing_rotation(0.3 * i, math.radians(10), i)))
            tally = _Tally()
            n10 = nf // 3
            imgs = []
            for k in range(n10):
                sh = np.array([0.05 * math.sin(k / 10), 0.03 * math.cos(k / 10), 0])
                pats = [PatternPose(geo, i, R, t + sh) for i, (t, R) in enumerate(poses)]
                imgs.append((render(cam, pats, opts, rng=rng), [p.t for p in pats]))
            warm(det, imgs[0][0])
            for img, ts in imgs:
                d, ms = cpu_detect(det, img)
                tally.times.append(ms)
                for x in d:
                    p = np.array(x.position_m)
                    j = int(np.argmin([np.linalg.norm(p - t) for t in ts]))
                    tally.hit(p, ts[j], x.pattern_id, j)
            results.append(tally.stats(label, "ring", res, 10 * n10))

    # 4. ID reads (640x480): five patterns per frame with random distinct IDs of all 71, each at
    #    0.8-2.5 m, tilted up to 35 deg, randomly rolled, full search for all patterns; counts
    #    every ID read and every wrong one (enough reads to support "wrong < 1/1000")
    cam = cams["640x480"]
    det = RingDetector(cam, geo, max_patterns=None)
    cells = ((0.2, 0.3), (0.5, 0.3), (0.8, 0.3), (0.35, 0.72), (0.65, 0.72))
    nid = 200 if quick else 1200
    tally = _Tally()
    for _ in range(nid):
        pids = rng.choice(71, size=len(cells), replace=False)
        pats = []
        for (fu, fv), pid in zip(cells, pids, strict=True):
            D = rng.uniform(0.8, 2.5)
            t = cam.pixel_rays(np.array([[fu * cam.width, fv * cam.height]]))[0] * D
            R = facing_rotation(
                rng.uniform(0, 2 * math.pi),
                rng.uniform(0, math.radians(35)),
                rng.uniform(0, 2 * math.pi),
            )
            pats.append(PatternPose(geo, int(pid), R, t))
        img = render(cam, pats, opts, rng=rng)
        d, ms = cpu_detect(det, img)
        tally.times.append(ms)
        for x in d:
            p = np.array(x.position_m)
            j = int(np.argmin([np.linalg.norm(p - q.t) for q in pats]))
            tally.hit(p, pats[j].t, x.pattern_id, pats[j].pattern_id)
    results.append(tally.stats("ids-5-patterns-0.8-2.5m", "ring", "640x480", len(cells) * nid))

    # 5. accuracy over random poses through the lens (640x480): plain rings and with IDs,
    #    <= 3 m and 3-5.5 m, off-axis, tilted up to 35 degrees
    cam = cams["640x480"]
    det = RingDetector(cam, geo)
    na = 150 if quick else 600
    for pid_mode in ("plain", "id"):
        # the accuracy targets' bands; the sensor model's 99 % detection range
        # (SensorModel.reliable_range_m) ends at 5.5 m for this camera and pattern
        for lo, hi in ((0.5, 3.0), (3.0, 5.5)):
            tally = _Tally()
            for _ in range(na):
                R, t = _random_pose(rng, cam, lo, hi)
                pid = int(rng.integers(0, 71)) if pid_mode == "id" else None
                img = render(cam, [PatternPose(geo, pid, R, t)], opts, rng=rng)
                d, ms = cpu_detect(det, img)
                tally.times.append(ms)
                if d:
                    tally.hit(d[0].position_m, t, d[0].pattern_id, pid)
            name = f"accuracy-{pid_mode}-{lo:g}-{hi:g}m"
            results.append(tally.stats(name, "ring", "640x480", na))
    return results


def degrade(img, blur_sigma: float, motion_px: float, noise: float, rng, angle: float = 0.0):
    """A rendered frame as a real camera sees it: Gaussian blur ``blur_sigma`` [px], a linear
    motion blur ``motion_px`` long at ``angle`` [rad], additive noise ``noise`` [grey levels]."""
    import cv2
    import numpy as np

    f = img.astype(np.float32)
    if blur_sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), blur_sigma)
    if motion_px > 0:
        n = math.ceil(motion_px) | 1
        k = np.zeros((n * 4 + 1, n * 4 + 1), np.float32)
        c = 2 * n
        for s in np.linspace(-0.5, 0.5, 8 * n + 1):
            x = c + s * motion_px * math.cos(angle)
            y = c + s * motion_px * math.sin(angle)
            x0, y0 = int(x), int(y)
            fx, fy = x - x0, y - y0
            k[y0, x0] += (1 - fx) * (1 - fy)
            k[y0, x0 + 1] += fx * (1 - fy)
            k[y0 + 1, x0] += (1 - fx) * fy
            k[y0 + 1, x0 + 1] += fx * fy
        f = cv2.filter2D(f, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)
    if noise > 0:
        f = f + rng.normal(0.0, noise, f.shape).astype(np.float32)
    return np.clip(np.round(f), 0, 255).astype(np.uint8)


def _bench_camera():
    """The 640x480 Caspa camera of the bench (hil_configs/cameras), k3 dropped when the renderer
    cannot invert it."""
    from pathlib import Path

    from gcs.sim_vehicle.render import undistortion_map
    from gcs.vision.camera import CameraModel

    f = Path(__file__).resolve().parents[2] / "hil_configs" / "cameras" / "caspa_640x480.yaml"
    if f.exists():
        cam = CameraModel.load(f)
    else:
        cam = CameraModel.ideal(640, 480, math.radians(74), (-0.3, 0.1, 0, 0, -0.014))
    try:
        undistortion_map(cam)
    except ValueError:
        d = cam.dist.copy()
        d[4] = 0.0
        cam = CameraModel(cam.width, cam.height, cam.K, d, cam.name + " (k3=0)")
    return cam


def run_ids(
    distances=(1.5, 2.5, 3.0, 3.5, 4.0, 4.5),
    blurs=((0.6, 0.0), (1.2, 0.0), (1.2, 3.0)),
    noise: float = 5.0,
    sequences: int = 6,
    frames: int = 10,
    seed: int = 2,
) -> list[dict]:
    """ID reads of a 0.18 m pattern at 640x480 over a grid of distance x (Gaussian blur, motion
    blur): per cell ``sequences`` tracked sequences of ``frames`` frames (random ID, tilt <= 35
    deg, roll, off-axis direction; the pattern drifts and turns slowly), noise ``noise``.
    Counts per detection: ``single`` = the frame's own read gave the right ID (a fresh
    detector per frame), ``tracked`` = the tracker's identity is the right one, and wrong IDs of
    both (a wrong ID is never acceptable)."""
    import numpy as np

    from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
    from gcs.vision.detector import RingDetector
    from gcs.vision.pattern import PatternGeometry

    cam = _bench_camera()
    geo = PatternGeometry(0.18)
    rng = np.random.default_rng(seed)
    out = []
    sharp = RenderOptions(background=150, noise_std=0.0, blur_sigma=0.0)
    for D in distances:
        for sig, mot in blurs:
            c = dict(det=0, single=0, tracked=0, wrong_single=0, wrong_tracked=0, frames=0)
            for _ in range(sequences):
                pid = int(rng.integers(0, 71))
                trk = RingDetector(cam, geo)
                one = RingDetector(cam, geo, warm_up=False)
                u = rng.uniform(0.25, 0.75) * cam.width
                v = rng.uniform(0.25, 0.75) * cam.height
                ray = cam.pixel_rays(np.array([[u, v]]))[0]
                tilt = rng.uniform(0, math.radians(35))
                az = rng.uniform(0, 2 * math.pi)
                roll0 = rng.uniform(0, 2 * math.pi)
                ang = rng.uniform(0, math.pi)
                for k in range(frames):
                    t = ray * D + np.array([0.004 * k, 0.002 * k, 0.0])
                    R = facing_rotation(roll0 + 0.02 * k, tilt, az)
                    img = render(cam, [PatternPose(geo, pid, R, t)], sharp, rng=rng)
                    img = degrade(img, sig, mot, noise, rng, ang)
                    c["frames"] += 1
                    dt = trk.detect(img)
                    one.reset()
                    ds = one.detect(img)
                    if dt:
                        c["det"] += 1
                        c["tracked"] += dt[0].pattern_id == pid
                        c["wrong_tracked"] += dt[0].pattern_id not in (None, pid)
                    if ds:
                        c["single"] += ds[0].pattern_id == pid
                        c["wrong_single"] += ds[0].pattern_id not in (None, pid)
            n = max(c["det"], 1)
            out.append(
                {
                    "distance_m": D,
                    "blur_sigma_px": sig,
                    "motion_px": mot,
                    "noise": noise,
                    "frames": c["frames"],
                    "detections": c["det"],
                    "read_single": c["single"] / n,
                    "read_tracked": c["tracked"] / n,
                    "wrong_single": c["wrong_single"],
                    "wrong_tracked": c["wrong_tracked"],
                }
            )
    return out


def occluded_scene(cam, geo, rng, distance_m: float, cover: float, level: float, kind: str):
    """A plain pattern at ``distance_m`` (random direction, tilt <= 30 deg) with an occluder 3 cm
    in front of it whose edge cuts the ring where a chord hides about ``cover`` of its outer
    circle: a box (``kind`` "box", a bar or a neighbour's body) or a sphere ("sphere", a
    propeller hub or a leg) of grey ``level``.  Returns (noise-free frame, pattern position,
    measured hidden share of the outer edge: points at 0.97 of the outer radius whose grey the
    occluder changes by more than 25)."""
    import numpy as np

    from gcs.sim_vehicle.render import Box, PatternPose, RenderOptions, Sphere, facing_rotation
    from gcs.sim_vehicle.render import render as render_frame

    R = facing_rotation(rng.uniform(0, 6.3), math.radians(rng.uniform(0, 30)), rng.uniform(0, 6.3))
    px = [rng.uniform(0.3, 0.7) * cam.width, rng.uniform(0.3, 0.7) * cam.height]
    t = cam.pixel_rays(np.array([px]))[0] * distance_m
    r = 0.5 * geo.outer_diameter_m
    phi = rng.uniform(0, 2 * math.pi)
    d_in = r * math.cos(math.pi * cover)
    dirv = R[:, 0] * math.cos(phi) + R[:, 1] * math.sin(phi)
    toward = -0.03 * t / np.linalg.norm(t)
    if kind == "box":
        half = 0.15
        occ = [Box(tuple(t + dirv * (d_in + half) + toward), (half, half, 0.005), R=R, level=level)]
    else:
        rad = 0.06
        occ = [Sphere(tuple(t + dirv * (d_in + rad) + toward), rad, level)]
    ro = RenderOptions(background=150, noise_std=0.0, blur_sigma=0.6)
    pats = [PatternPose(geo, None, R, t)]
    img = render_frame(cam, pats, ro, occluders=occ)
    ref = render_frame(cam, pats, ro)
    a = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    ring = t + 0.97 * r * (np.outer(np.cos(a), R[:, 0]) + np.outer(np.sin(a), R[:, 1]))
    uv = np.round(cam.project(ring)).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    uv = uv[ok]
    diff = np.abs(img[uv[:, 1], uv[:, 0]].astype(int) - ref[uv[:, 1], uv[:, 0]].astype(int))
    return img, t, float(np.mean(diff > 25))


def mahalanobis(det, truth) -> float:
    """Position error of a detection in units of its own covariance (sqrt of e^T C^-1 e)."""
    import numpy as np

    e = np.asarray(det.position_m) - np.asarray(truth)
    C = np.asarray(det.position_cov)
    return float(np.sqrt(e @ np.linalg.solve(C, e)))


def run_occlusion(n: int = 40, seed: int = 3) -> list[dict]:
    """Occluded patterns (:func:`occluded_scene`, 1.5-3.5 m, noise 3, 640x480): per occluder kind
    and grey (dark: merges with the ring; light: cuts into it) and hidden-share band, the share
    found, the largest error in units of the detection's own covariance (target < 3) and the
    median error [%]."""
    import numpy as np

    from gcs.vision.detector import RingDetector
    from gcs.vision.pattern import PatternGeometry

    cam = _bench_camera()
    geo = PatternGeometry(0.18)
    rng = np.random.default_rng(seed)
    det = RingDetector(cam, geo)
    out = []
    for kind in ("sphere", "box"):
        for level in (40.0, 200.0):
            cells: dict[str, list] = {"0-10%": [], "10-20%": [], "20-30%": []}
            for _ in range(n):
                cover = rng.uniform(0.0, 0.3)
                img, t, hidden = occluded_scene(
                    cam, geo, rng, rng.uniform(1.5, 3.5), cover, level, kind
                )
                img = degrade(img, 0.0, 0.0, 3.0, rng)
                det.reset()
                d, _ms = cpu_detect(det, img)
                band = "0-10%" if hidden < 0.1 else "10-20%" if hidden < 0.2 else "20-30%"
                if hidden >= 0.3:
                    continue
                hit = d[0] if d else None
                cells[band].append((hit, t, hidden))
            for band, rows in cells.items():
                found = [(h, t) for h, t, _ in rows if h is not None]
                maha = [mahalanobis(h, t) for h, t in found]
                err = [
                    100 * np.linalg.norm(np.array(h.position_m) - t) / np.linalg.norm(t)
                    for h, t in found
                ]
                out.append(
                    {
                        "occluder": kind,
                        "level": level,
                        "hidden": band,
                        "frames": len(rows),
                        "found": len(found) / max(len(rows), 1),
                        "max_sigma": max(maha) if maha else None,
                        "err_median_pct": float(np.median(err)) if err else None,
                        "occluded_fraction_median": float(
                            np.median([h.occluded_fraction for h, _ in found])
                        )
                        if found
                        else None,
                    }
                )
    return out


WHYCON = {
    "correct": "37/55 (gcs on the same frames: 48/55)",
    "false positives on empty frames": "4",
    "median error <= 3 m": "0.55 %",
    "full search": "1.25 ms",
    "tracked": "0.014-0.017 ms",
}
"""The original WhyCon C++ detector (-O2) on the independently rendered frames of the
comparison that motivated the occlusion, ID and speed work (barrel distortion, tilt <= 35 deg,
clutter; CPU medians on this machine)."""

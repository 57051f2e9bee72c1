"""Each simulated vehicle's camera, rendered from the world and served over TCP (``sim://``).

What a vehicle's camera sees: every *other* vehicle's ring pattern (its config's ``pattern``:
size, ID, position and facing on the body) and the scenario's static patterns, rendered by
:func:`gcs.sim_vehicle.render.render` through the vehicle's calibrated camera model at its mount
(config ``camera.mount``), occluded by the other vehicles' bodies (spheres of
``BODY_RADIUS_M``) and by obstacles (cylinders and polygon prisms as boxes around them).  An
``occlusion`` fault covers the lower part of the image; a ``dropout=camera`` fault stops the
frames during its window.

Imaging.  Each camera images through its config's ``camera.sim`` model
(:mod:`gcs.sim_vehicle.render.camera_model`): by default the realistic one — lens blur and
defocus, vignetting, motion blur from every object's image motion during the exposure (the
snapshot's velocities and attitude rates: the camera's translation and rotation, the other
vehicles' motion), shot + read noise at the exposure's gain, and auto exposure metered on each
delivered frame (in the simulator thread) for the exposures that follow; ``sharp`` is the
flattering camera (no blur, no motion, flat, fixed exposure, additive noise).

Scheduling.  A camera exposes on the grid ``k / fps`` of simulated time (config ``camera.fps``),
at the first physics step at or after each grid time, and only while at least one client
watches it and can take a frame (a client still sending the previous frame is skipped: slow
readers get the newest frames, never a backlog).  The exposure snapshots the world state
(positions and attitudes of all vehicles, ground truth at that step); the frame's header
carries that step's simulated time, the time of the state it shows.  A frame goes to the
kernel straight from its render slot (``sendmsg`` of header and pixels; only what the socket
does not take at once is copied), and a frame still being sent is pushed on at every physics
step (the simulator's select loop wakes only for readable descriptors).  When the streams
close, one line ``gcs sim: camera stats {json}`` (frames rendered, sent, skipped, client
drops, render CPU) goes to stderr, for benchmarks.

Rendering.  With ``render_workers`` > 0 (the default: one worker per core, at most 4) frames
are rendered in worker processes (multiprocessing ``spawn`` context, started and warmed up
before the ports open): the simulator thread only copies the snapshot into a job, and picks
up finished frames from shared-memory slots (two per worker) in its select loop, so physics
and telemetry never wait for rendering.  When every slot is busy, due exposures wait in a short
per-camera queue and are dispatched oldest first (a camera's exposures may render on both
workers at once; a frame that finishes after a newer one of its camera was delivered is
dropped and counted as skipped, so clients get frames in exposure order); an exposure is skipped (counted in ``frames_skipped``) only once it is older
than ``MAX_EXPOSURE_AGE_PERIODS`` frame periods when a slot frees up.  So a render worker
descheduled for a few tens of milliseconds delivers its backlog a little late instead of
losing frames, while under sustained overload the latency stays bounded and each camera keeps
its newest exposures (keeping only a camera's newest due exposure would turn any delay longer
than the time to the next exposure into a skipped frame).  The camera served least recently goes first,
so an overloaded machine lowers every camera's rate evenly.  Each worker runs in a session
of its own (``os.setsid``): with Linux's session autogroups (on here and on most desktops and
CI machines) the CPU is shared between *sessions* first, so workers inside the simulator's
session split that one share with physics and telemetry, while every onboard process (the
launcher starts each in its own session) has a full share — in a 10-process run the
simulator's ~0.9 core of physics + rendering would compete as one process against each
0.06-core onboard, and the cameras would lose frames whenever the onboards and other jobs wake
together.  In their own sessions the workers get a share each, like any other process, and the
simulator thread keeps its own share (``WORKER_NICE`` protects it where workers must share it).  With ``render_workers=0`` frames are
rendered inline in the simulator thread, every due exposure, at the cost of the physics rate.

Determinism.  A frame's pixels are a pure function of (world seed, sysid, exposure index k,
state at the exposure step, exposure): its noise comes from ``default_rng([seed, 0xCA3, sysid,
k])``, so the same exposure renders to the same bytes in any worker or inline.  The exposure
itself (auto exposure) follows the frames delivered before it, so it repeats exactly only where
the delivered frames do (inline rendering).  The world's trajectory
never depends on rendering.  What asynchronous rendering does *not* fix is which exposures are
delivered and when: under load some are skipped, and a frame reaches its client some wall
milliseconds (at ``--speed`` k: k times that in simulated time) after its exposure.  For
bit-reproducible frame sequences use ``render_workers=0`` (``gcs sim --render-workers 0``),
ideally with ``--speed 0``.

Cheap culling before the renderer (which ray-casts every object it is given): patterns and
bodies behind the camera, outside the frustum (planes through the normalized image bounds of
the camera's undistortion map), or whose projection is smaller than ``MIN_OBJECT_PX`` are not
passed to it.

Wire protocol (TCP, one stream per connection; little-endian)::

    client -> server  (optional, any time)  b"vehicle=<sysid>\\n"   switch to another vehicle
    server -> client  per frame: header  struct "<4sIddIHHI"  (36 bytes)
                         magic  b"GCSF"
                         seq        uint32   frame counter of this connection
                         time_s     float64  simulated exposure time [s]
                         wall_s     float64  POSIX time of the exposure (sim clock's epoch + time)
                         sysid      uint32   vehicle whose camera this is
                         width, height  uint16
                         nbytes     uint32   = width * height
                       then nbytes of 8-bit grey pixels, row-major

Vehicle k serves at ``sim://HOST:camera_base_port+k-1``; ``sim://HOST:PORT?vehicle=SYSID``
(a client sending ``vehicle=SYSID``) reaches any vehicle through any of the ports.
:class:`SimCameraClient` is a small reference client (tests, tools).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from gcs.geometry import FACINGS
from gcs.sim_vehicle.endpoints import Endpoint
from gcs.sim_vehicle.world import World

HEADER = struct.Struct("<4sIddIHHI")
MAGIC = b"GCSF"
BODY_RADIUS_M = 0.1
"""Radius of the sphere that stands for a vehicle's central body when it occludes [m]."""
SNDBUF_FRAMES = 2
"""Kernel send buffer per client, in frames: room for the frame being read and the next one,
so a reader that is descheduled for up to a frame period loses nothing, yet a slow reader never
queues more than that (camera semantics: recent frames, not a backlog).  With a buffer smaller
than one frame (the former fixed 256 KiB against 300 KiB frames at 640x480) every frame waited
on the reader and any scheduling delay dropped the next one."""
MIN_OBJECT_PX = 2.0
"""Patterns (outer ring) and bodies projecting smaller than this [px] are not drawn."""
DEFAULT_SUPERSAMPLE = 3
"""Rays per boundary pixel (S x S) of the stream's frames (the renderer's default is 6; 3
keeps the ring centre error well below the detector's, at about half the cost)."""
NOISE_STD = 2.0
"""Additive sensor noise of the stream's frames [grey levels]."""
WORKER_START_TIMEOUT_S = 120.0
SKIP_TIMES_KEPT = 1000
"""The stats keep the exposure times of this many skipped frames (``skipped_at_s``), enough to
tell a benchmark's start-up from its flight."""
MAX_EXPOSURE_AGE_PERIODS = 1.6
"""A due exposure still waiting for a render slot is skipped once it is older than this many
frame periods of its camera (simulated time): 53 ms at 30 fps — a burst of descheduling up to
about that long costs latency, not frames, and no frame is delivered staler than that."""
WORKER_NICE = 5
"""Render workers run this much nicer than the simulator thread where they share its session
(``os.setsid`` refused, or no autogroups), so that physics and telemetry keep their share of
the CPU when rendering cannot keep up (module docstring, scheduling)."""


def default_render_workers() -> int:
    """One render worker per core, at most 4 (the simulator thread shares the cores)."""
    return max(1, min(4, os.cpu_count() or 1))


def rotations_zyx(att: np.ndarray) -> np.ndarray:
    """(N, 3, 3) body FRD -> world NED rotations of (N, 3) roll, pitch, yaw [rad] (the batched
    form of :func:`gcs.geometry.rotation_zyx`)."""
    cr, sr = np.cos(att[:, 0]), np.sin(att[:, 0])
    cp, sp = np.cos(att[:, 1]), np.sin(att[:, 1])
    cy, sy = np.cos(att[:, 2]), np.sin(att[:, 2])
    R = np.empty((att.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


@dataclass
class _CamSpec:
    camera: object  # gcs.vision.camera.CameraModel
    R_body_cam: np.ndarray
    t_body_cam: np.ndarray
    fps: float


@dataclass
class _PatSpec:
    """A carried pattern: its frame (x, y in the printed plane, z = normal out of the face) in
    body FRD is ``gcs.geometry.FACINGS[facing]``, the same construction as a camera's."""

    geometry: object  # gcs.vision.pattern.PatternGeometry
    pattern_id: int | None
    R_body_pat: np.ndarray
    t_body_pat: np.ndarray


def _default_camera():
    from gcs.vision.camera import CameraModel

    return CameraModel.ideal(640, 480, math.radians(70.0))


def camera_model_params(cfg) -> object:
    """The :class:`~gcs.sim_vehicle.render.camera_model.CameraModelParams` of a camera config's
    ``sim`` section (gcs.config.CameraSimConfig)."""
    from gcs.sim_vehicle.render.camera_model import CameraModelParams

    if cfg.model == "sharp":
        return CameraModelParams.sharp(NOISE_STD)
    return CameraModelParams(**{k: v for k, v in cfg.model_dump().items() if k != "model"})


def _visible(
    t: np.ndarray, radius: np.ndarray | float, nrm: np.ndarray, fpx: float, tn: np.ndarray
) -> np.ndarray:
    """(M,) bool for (M, 3) centres ``t`` in a camera frame: in front, large enough, inside the
    frustum (outward side-plane normals ``nrm`` (4, 3), ``tn`` = ``t @ nrm.T``, focal length
    ``fpx`` [px]; see :meth:`CameraRig.frustum`)."""
    z = t[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        big = 2.0 * radius * fpx / np.where(z > 0.05, z, 1.0) >= MIN_OBJECT_PX
    inside = (tn <= np.reshape(radius, (-1, 1))).all(axis=1)
    return (z > 0.05) & big & inside


@dataclass
class CameraRig:
    """Every vehicle's camera and pattern, the static patterns and obstacle boxes: everything a
    frame needs besides the state snapshot.  Picklable (sent once to each render worker)."""

    sysids: list[int]
    seed: int
    cams: list[_CamSpec]
    pats: list[_PatSpec]
    statics: list[tuple[object, object]]  # (PatternGeometry, StaticPatternPose)
    boxes: list[tuple[np.ndarray, np.ndarray]]  # (centre NED, half extents) [m]
    supersample: int = DEFAULT_SUPERSAMPLE
    models: list = field(default_factory=list)  # CameraModelParams per camera (default sharp)
    pos0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    att0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    _frustum: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_world(
        cls,
        world: World,
        vehicle_configs: list | None = None,
        supersample: int | None = None,
        camera_model: str | None = None,
    ) -> CameraRig:
        """The rig of ``world`` (cameras and patterns from ``vehicle_configs``, else defaults);
        ``camera_model`` ("realistic" / "sharp") overrides every camera's ``camera.sim`` model
        (vehicles without a config: sharp unless given)."""
        from gcs.sim_vehicle.render.camera_model import CameraModelParams
        from gcs.vision.camera import CameraModel
        from gcs.vision.pattern import PatternGeometry

        cams: list[_CamSpec] = []
        pats: list[_PatSpec] = []
        models: list[CameraModelParams] = []
        for i in range(world.n):
            vc = vehicle_configs[i] if vehicle_configs else None
            if vc is not None:
                sim = vc.camera.sim
                if camera_model is not None:
                    sim = sim.model_copy(update={"model": camera_model})
                models.append(camera_model_params(sim))
            elif camera_model is not None:
                models.append(CameraModelParams.named(camera_model))
            else:
                models.append(CameraModelParams.sharp(NOISE_STD))
            if vc is not None:
                cam = CameraModel.load(vc.camera.calibration)
                m = vc.camera.mount
                cams.append(
                    _CamSpec(cam, m.R_body_cam, np.array(m.position_m, float), vc.camera.fps)
                )
                p = vc.pattern
                geo = PatternGeometry(p.outer_diameter_m, p.inner_diameter_m)
                pats.append(_PatSpec(geo, p.id, FACINGS[p.facing], np.array(p.position_m, float)))
            else:
                cams.append(
                    _CamSpec(_default_camera(), FACINGS["forward"], np.array([0.1, 0, 0]), 30.0)
                )
                pats.append(
                    _PatSpec(PatternGeometry(0.18), (world.sysids[i] - 1) % 71,
                             FACINGS["backward"], np.array([-0.1, 0.0, -0.05]))
                )  # fmt: skip
        statics = [
            (PatternGeometry(sp.outer_diameter_m, sp.inner_diameter_m), sp)
            for sp in world.static_patterns
        ]
        boxes = []
        ob = world.obstacles
        for n, e, r, h in ob.cylinders:
            boxes.append((np.array([n, e, -h / 2]), np.array([r, r, h / 2])))
        for p in range(ob.poly_height.shape[0]):
            v = ob.vertices[ob.poly_start[p] : ob.poly_start[p + 1]]
            lo, hi = v.min(axis=0), v.max(axis=0)
            h = ob.poly_height[p]
            c = (lo + hi) / 2
            boxes.append((np.array([c[0], c[1], -h / 2]), np.array([*(hi - lo) / 2, h / 2])))
        return cls(
            list(world.sysids), int(world.seed), cams, pats, statics, boxes,
            supersample if supersample is not None else DEFAULT_SUPERSAMPLE, models,
            world.state.pos.copy(), world.state.att.copy(),
        )  # fmt: skip

    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d["_frustum"] = {}
        return d

    @property
    def n(self) -> int:
        return len(self.cams)

    def model(self, i: int):
        """Camera i's :class:`~gcs.sim_vehicle.render.camera_model.CameraModelParams`."""
        from gcs.sim_vehicle.render.camera_model import CameraModelParams

        return self.models[i] if i < len(self.models) else CameraModelParams.sharp(NOISE_STD)

    def options(self, i: int = 0, exposure=None):
        """Camera i's render options for a frame taken with ``exposure`` (None: its initial
        exposure)."""
        from gcs.sim_vehicle.render import RenderOptions

        m = self.model(i)
        base = RenderOptions(supersample=self.supersample)
        return m.options(base, exposure if exposure is not None else m.initial_exposure())

    def frustum(self, i: int) -> tuple[np.ndarray, float]:
        """Outward unit normals (4, 3) of camera i's side planes (through the optical centre,
        bounding the normalized image box of its undistortion map) and its focal length [px]."""
        f = self._frustum.get(i)
        if f is None:
            from gcs.sim_vehicle.render import undistortion_map

            cam = self.cams[i].camera
            x0, x1, y0, y1 = undistortion_map(cam).xy_box
            m = 0.02  # margin in normalized units
            nrm = np.array([[1, 0, -(x1 + m)], [-1, 0, x0 - m], [0, 1, -(y1 + m)], [0, -1, y0 - m]])
            nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
            f = self._frustum[i] = (nrm, float(max(cam.fx, cam.fy)))
        return f

    def _pattern_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Carried patterns as arrays: positions (N, 3) and rotations (N, 3, 3) on the body,
        paper radii (N,) [m]."""
        a = self._frustum.get("pats")
        if a is None:
            t = np.array([p.t_body_pat for p in self.pats], dtype=float).reshape(-1, 3)
            R = np.array([p.R_body_pat for p in self.pats], dtype=float).reshape(-1, 3, 3)
            rp = np.array(
                [(0.5 + p.geometry.margin) * p.geometry.outer_diameter_m for p in self.pats]  # type: ignore[attr-defined]
            )
            a = self._frustum["pats"] = (t, R, rp)
        return a

    def _view(self, i: int, pos: np.ndarray, att: np.ndarray) -> tuple[np.ndarray, ...]:
        """Vehicle i's camera pose and every vehicle's pattern and body centre in its frame:
        (Rwb (N, 3, 3), camera position cw, Rcw, frustum normals, focal length [px],
        pattern centres tp (N, 3), body centres tb (N, 3)) — shared by :meth:`scene` and
        :meth:`scene_packed`."""
        pos = np.asarray(pos, dtype=float)
        Rwb = rotations_zyx(np.asarray(att, dtype=float))
        c = self.cams[i]
        Rwc = Rwb[i] @ c.R_body_cam
        cw = pos[i] + Rwb[i] @ c.t_body_cam
        Rcw = Rwc.T
        nrm, fpx = self.frustum(i)
        t_pat = self._pattern_arrays()[0]
        tp = (pos + np.einsum("nij,nj->ni", Rwb, t_pat) - cw) @ Rcw.T
        tb = (pos - cw) @ Rcw.T
        return Rwb, cw, Rcw, nrm, fpx, tp, tb

    def scene(self, i: int, pos: np.ndarray, att: np.ndarray) -> tuple[list, list]:
        """Patterns and occluders in vehicle i's camera frame (renderer inputs) for the world
        state ``pos`` (N, 3) NED [m], ``att`` (N, 3) roll/pitch/yaw [rad]; culled (see the
        module docstring).  All vehicles' patterns and bodies are transformed at once."""
        from gcs.sim_vehicle.render import Box, PatternPose, Sphere

        Rwb, cw, Rcw, nrm, fpx, tp, tb = self._view(i, pos, att)
        _t_pat, R_pat, r_pat = self._pattern_arrays()

        def visible(t: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
            return _visible(t, radius, nrm, fpx, t @ nrm.T)

        vis_p = visible(tp, r_pat)
        vis_b = (tb[:, 2] > BODY_RADIUS_M) & visible(tb, BODY_RADIUS_M)
        vis_p[i] = vis_b[i] = False
        pats, occ = [], []
        for j in np.flatnonzero(vis_p | vis_b):
            if vis_p[j]:
                pj = self.pats[j]
                pats.append(
                    PatternPose.trusted(pj.geometry, pj.pattern_id, Rcw @ Rwb[j] @ R_pat[j], tp[j])
                )
            if vis_b[j]:
                occ.append(Sphere(tuple(tb[j]), BODY_RADIUS_M))
        for geo, sp in self.statics:
            t = Rcw @ (sp.position_m - cw)  # type: ignore[attr-defined]
            rs = (0.5 + geo.margin) * geo.outer_diameter_m  # type: ignore[attr-defined]
            if visible(t[None, :], rs)[0]:
                pats.append(PatternPose(geo, sp.pattern_id, Rcw @ sp.R, t))  # type: ignore[attr-defined]
        for cb, half in self.boxes:
            tb_ = Rcw @ (cb - cw)
            if tb_[2] + np.linalg.norm(half) > 0.05:
                occ.append(Box(tuple(tb_), tuple(half), Rcw))
        return pats, occ

    def _packed_constants(self) -> tuple:
        """Per-rig constants of :meth:`scene_packed`: carried patterns' geometry rows (N, 7)
        and code words (N,); static patterns' positions (S, 3), rotations (S, 3, 3), paper
        radii (S,), geometry rows (S, 7) and code words (S,); boxes' centres (B, 3), half
        extents (B, 3) and half diagonals (B,)."""
        a = self._frustum.get("packed")
        if a is None:
            from gcs.sim_vehicle.render import geometry_params_of
            from gcs.vision.pattern import code_word

            def params(items: list) -> tuple[np.ndarray, np.ndarray]:
                gp = np.array([geometry_params_of(g) for g, _ in items]).reshape(-1, 7)
                codes = [0 if pid is None else code_word(pid) for _, pid in items]
                return gp, np.array(codes, dtype=np.int64)

            cgp, ccode = params([(p.geometry, p.pattern_id) for p in self.pats])
            st = self.statics
            sgp, scode = params([(g, sp.pattern_id) for g, sp in st])  # type: ignore[attr-defined]
            spos = np.array([sp.position_m for _, sp in st], dtype=float).reshape(-1, 3)  # type: ignore[attr-defined]
            sR = np.array([sp.R for _, sp in st], dtype=float).reshape(-1, 3, 3)  # type: ignore[attr-defined]
            srs = np.array([(0.5 + g.margin) * g.outer_diameter_m for g, _ in st])  # type: ignore[attr-defined]
            bc = np.array([c for c, _ in self.boxes], dtype=float).reshape(-1, 3)
            bh = np.array([h for _, h in self.boxes], dtype=float).reshape(-1, 3)
            bn = np.array([np.linalg.norm(h) for _, h in self.boxes])
            a = self._frustum["packed"] = (cgp, ccode, spos, sR, srs, sgp, scode, bc, bh, bn)
        return a

    def scene_packed(self, i: int, pos: np.ndarray, att: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`scene` as the arrays of :func:`gcs.sim_vehicle.render.render_packed` (see
        :meth:`scene_moving`)."""
        return self.scene_moving(i, pos, att)[0]

    def scene_moving(
        self,
        i: int,
        pos: np.ndarray,
        att: np.ndarray,
        vel: np.ndarray | None = None,
        rate: np.ndarray | None = None,
        exposure_s: float = 0.0,
    ) -> tuple[tuple[np.ndarray, ...], np.ndarray | None]:
        """:meth:`scene` as the arrays of :func:`gcs.sim_vehicle.render.render_packed`
        (pattern centres, rotations, geometry rows, code words; occluder rows and box corners),
        built without per-object Python objects.  Every value is the float operation of
        :meth:`scene` + the renderer's object-to-array step (the same per-object matrix
        products, batched; tests/unit/test_camera_stream.py checks it bit for bit), so the
        pixels are the same.

        With velocities ``vel`` (N, 3) NED [m/s] and Euler angle rates ``rate`` (N, 3) [rad/s]
        also each object's image motion (P + Q, 2) [px] during ``exposure_s`` (the camera's
        translation and rotation, the carried patterns' and bodies' motion; statics and
        obstacles stand still), else None."""
        from gcs.sim_vehicle.render import Sphere, box_rows, sphere_rows
        from gcs.sim_vehicle.render.objects import visible_kernel

        Rwb, cw, Rcw, nrm, fpx, tp, tb = self._view(i, pos, att)
        _t_pat, R_pat, r_pat = self._pattern_arrays()
        cgp, ccode, spos, sR, srs, sgp, scode, bc, bh, bn = self._packed_constants()
        r_body = np.full(tp.shape[0], BODY_RADIUS_M)

        # scene()'s _visible per element (the products t @ nrm.T as there)
        vis_p = visible_kernel(tp, tp @ nrm.T, r_pat, fpx, MIN_OBJECT_PX, 0.05)
        vis_b = visible_kernel(tb, tb @ nrm.T, r_body, fpx, MIN_OBJECT_PX, BODY_RADIUS_M)
        vis_p[i] = vis_b[i] = False
        jp = np.flatnonzero(vis_p)
        pat_t = [tp[jp]]
        pat_R = [(Rcw @ Rwb[jp]) @ R_pat[jp]]
        pat_gp, pat_codes = [cgp[jp]], [ccode[jp]]
        if spos.shape[0]:
            # scene() takes one static at a time: stacked products (the same per-item kernels)
            ts = np.matmul(Rcw, (spos - cw)[:, :, None])[:, :, 0]
            tsn = np.matmul(ts[:, None], nrm.T)[:, 0]
            js = np.flatnonzero(visible_kernel(ts, tsn, srs, fpx, MIN_OBJECT_PX, 0.05))
            pat_t.append(ts[js])
            pat_R.append(Rcw @ sR[js])
            pat_gp.append(sgp[js])
            pat_codes.append(scode[js])
        occ_rows = [sphere_rows(tb[vis_b], BODY_RADIUS_M, Sphere.level)]
        occ_pts = [np.zeros((occ_rows[0].shape[0], 8, 3))]
        if bc.shape[0]:
            tbx = np.matmul(Rcw, (bc - cw)[:, :, None])[:, :, 0]  # per-box Rcw @ v
            kb = tbx[:, 2] + bn > 0.05
            rows, pts = box_rows(tbx[kb], Rcw, bh[kb])
            occ_rows.append(rows)
            occ_pts.append(pts)

        def cat(parts: list[np.ndarray]) -> np.ndarray:
            return parts[0] if len(parts) == 1 else np.concatenate(parts)

        arrays = (
            cat(pat_t), cat(pat_R), cat(pat_gp), cat(pat_codes), cat(occ_rows), cat(occ_pts)
        )  # fmt: skip
        if vel is None or rate is None or exposure_s <= 0.0:
            return arrays, None
        from gcs.sim_vehicle.render.camera_model import body_rates, image_motion_px

        c = self.cams[i]
        w = body_rates(np.asarray(att, float), np.asarray(rate, float))  # (N, 3) body
        vel = np.asarray(vel, float)
        t_pat = self._pattern_arrays()[0]
        v_cam = vel[i] + Rwb[i] @ np.cross(w[i], c.t_body_cam)
        w_cam = c.R_body_cam.T @ w[i]  # the camera's rotation in its own frame
        v_pat = vel + np.einsum("nij,nj->ni", Rwb, np.cross(w, t_pat))
        v_world = [v_pat[jp]]
        if spos.shape[0]:
            v_world.append(np.zeros((js.shape[0], 3)))
        v_world.append(vel[vis_b])
        if bc.shape[0]:
            v_world.append(np.zeros((int(kb.sum()), 3)))
        t_all = np.concatenate([arrays[0], arrays[4][:, 1:4]])
        v_c = (cat(v_world) - v_cam) @ Rcw.T - np.cross(w_cam, t_all)
        cam = c.camera
        return arrays, image_motion_px(t_all, v_c, cam.fx, cam.fy, exposure_s)  # type: ignore[attr-defined]

    def frame_rng(self, i: int, k: int) -> np.random.Generator:
        """The noise generator of vehicle i's exposure k (module docstring, determinism)."""
        return np.random.default_rng([self.seed, 0xCA3, self.sysids[i], k])

    def render(
        self,
        i: int,
        pos: np.ndarray,
        att: np.ndarray,
        k: int,
        occlusion: float = 0.0,
        vel: np.ndarray | None = None,
        rate: np.ndarray | None = None,
        exposure=None,
    ) -> np.ndarray:
        """Vehicle i's exposure k of the state (pos, att; velocities ``vel`` and Euler rates
        ``rate`` for motion blur) with ``exposure`` (an ``Exposure``; None: the camera's
        initial one): an HxW uint8 grey image."""
        from gcs.sim_vehicle.render import render_packed

        m = self.model(i)
        exposure = exposure if exposure is not None else m.initial_exposure()
        t_exp = exposure.exposure_s if m.motion_blur else 0.0
        arrays, motion = self.scene_moving(i, pos, att, vel, rate, t_exp)
        cam = self.cams[i].camera
        opts = self.options(i, exposure)
        img = render_packed(cam, *arrays, opts, self.frame_rng(i, k), motion)
        if occlusion > 0:
            img[round(img.shape[0] * (1 - occlusion)) :, :] = 40
        return img

    def frame_bytes(self) -> int:
        return max(c.camera.width * c.camera.height for c in self.cams)  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------ render workers


def _worker_main(conn, rig: CameraRig, frames, slot_bytes: int, own_session: bool = False) -> None:
    """Render worker: ``(job_id, slot, i, pos, att, k, occlusion, vel, rate, exposure)`` in,
    frame in the slot out.
    ``own_session``: the worker is a process of its own (RenderPool) and moves to a session of
    its own (module docstring, scheduling); else, or if refused, it runs ``WORKER_NICE`` nicer."""
    try:
        if not own_session:
            raise OSError
        os.setsid()
    except OSError:
        with contextlib.suppress(OSError):
            os.nice(WORKER_NICE)
    buf = np.frombuffer(frames, dtype=np.uint8)
    try:
        for i in range(rig.n):  # warm up: JIT cache, undistortion maps
            rig.render(i, rig.pos0, rig.att0, 0)
        conn.send(("ready", None))
        while True:
            job = conn.recv()
            if job is None:
                break
            jid, slot, i, pos, att, k, occl, vel, rate, exposure = job
            c0 = time.process_time()
            try:
                img = rig.render(i, pos, att, k, occl, vel, rate, exposure)
                buf[slot * slot_bytes : slot * slot_bytes + img.size] = img.ravel()
                conn.send((jid, None, time.process_time() - c0))
            except Exception as e:  # report, keep serving
                conn.send((jid, f"{type(e).__name__}: {e}", 0.0))
    except (EOFError, OSError, KeyboardInterrupt):
        pass
    finally:
        conn.close()


class RenderPool:
    """Worker processes rendering frames into shared-memory slots (see the module docstring).

    ``submit(i, pos, att, k, occlusion)`` never blocks (False when every slot is busy);
    ``results()`` returns finished ``(job, frame)`` pairs without blocking, ``frame`` a uint8
    (H, W) view of the slot, valid until ``release()`` gives the slots back.
    """

    SLOTS_PER_WORKER = 2

    def __init__(self, rig: CameraRig, workers: int) -> None:
        ctx = mp.get_context("spawn")
        self.rig = rig
        self.slot_bytes = rig.frame_bytes()
        nslots = workers * self.SLOTS_PER_WORKER
        self._frames = ctx.RawArray("B", nslots * self.slot_bytes)
        self._buf = np.frombuffer(self._frames, dtype=np.uint8)
        self.conns: list = []
        self.procs: list = []
        self._free: list[list[int]] = []  # free slots per worker
        self._jobs: dict[int, tuple] = {}  # job id -> (worker, slot, i, t, k)
        self._next_id = 0
        self._release: list[tuple[int, int]] = []
        self.errors = 0
        self.last_error = ""
        self.render_cpu_s = 0.0
        """CPU time the workers spent on the frames returned so far [s]."""
        try:
            for w in range(workers):
                parent, child = ctx.Pipe(duplex=True)
                p = ctx.Process(
                    target=_worker_main, args=(child, rig, self._frames, self.slot_bytes, True),
                    name=f"gcs-sim-render-{w}", daemon=True,
                )  # fmt: skip
                p.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(p)
                self._free.append(
                    list(range(w * self.SLOTS_PER_WORKER, (w + 1) * self.SLOTS_PER_WORKER))
                )
            deadline = time.monotonic() + WORKER_START_TIMEOUT_S
            for c in self.conns:
                if not c.poll(max(0.0, deadline - time.monotonic())):
                    raise RuntimeError("render worker did not start in time")
                msg = c.recv()
                if msg[0] != "ready":
                    raise RuntimeError(f"render worker failed: {msg}")
        except BaseException:
            self.close()
            raise

    @property
    def workers(self) -> int:
        return len(self.conns)

    def filenos(self) -> list[int]:
        return [c.fileno() for c in self.conns if c is not None]

    def free_slots(self) -> int:
        return sum(len(f) for w, f in enumerate(self._free) if self.conns[w] is not None)

    def submit(
        self, i: int, t: float, pos: np.ndarray, att: np.ndarray, k: int, occl: float,
        vel: np.ndarray | None = None, rate: np.ndarray | None = None, exposure=None,
    ):  # fmt: skip
        best = -1
        for w, f in enumerate(self._free):  # the least busy live worker
            if f and self.conns[w] is not None and (best < 0 or len(f) > len(self._free[best])):
                best = w
        if best < 0:
            return False
        slot = self._free[best].pop()
        jid = self._next_id
        self._next_id += 1
        self._jobs[jid] = (best, slot, i, t, k)
        try:
            self.conns[best].send((jid, slot, i, pos, att, k, occl, vel, rate, exposure))
        except OSError:
            self._worker_died(best)
            return False
        return True

    def _worker_died(self, w: int) -> None:
        with contextlib.suppress(OSError):
            self.conns[w].close()
        self.conns[w] = None
        self.errors += 1
        self.last_error = f"render worker {w} exited"
        for jid in [j for j, v in self._jobs.items() if v[0] == w]:
            del self._jobs[jid]

    def release(self) -> None:
        """Give the slots of the frames returned by :meth:`results` back to the workers."""
        for w, slot in self._release:
            self._free[w].append(slot)
        self._release = []

    def results(self) -> list[tuple[tuple, np.ndarray]]:
        self.release()
        out = []
        for w, c in enumerate(self.conns):
            if c is None:
                continue
            try:
                while c.poll():
                    jid, err, cpu_s = c.recv()
                    job = self._jobs.pop(jid)
                    self.render_cpu_s += cpu_s
                    self._release.append((job[0], job[1]))
                    if err is not None:
                        self.errors += 1
                        self.last_error = err
                        continue
                    cam = self.rig.cams[job[2]].camera
                    h, wd = cam.height, cam.width  # type: ignore[attr-defined]
                    off = job[1] * self.slot_bytes
                    out.append((job, self._buf[off : off + h * wd].reshape(h, wd)))
            except (EOFError, OSError):
                self._worker_died(w)
        return out

    @property
    def alive(self) -> bool:
        return any(c is not None for c in self.conns)

    def close(self) -> None:
        for c in self.conns:
            if c is not None:
                with contextlib.suppress(OSError):
                    c.send(None)
        for p in self.procs:
            p.join(2.0)
            if p.is_alive():
                p.terminate()
                p.join(1.0)
        for c in self.conns:
            if c is not None:
                with contextlib.suppress(OSError):
                    c.close()
        self.conns = [None] * len(self.conns)


# ------------------------------------------------------------------------------ the TCP streams


class _Client:
    def __init__(self, sock: socket.socket, vehicle: int) -> None:
        self.sock = sock
        self.vehicle = vehicle
        self.out = bytearray()
        self.inbuf = b""
        self.seq = 0
        self.dropped = 0


@dataclass
class _Exposure:
    t: float
    k: int
    pos: np.ndarray
    att: np.ndarray
    occlusion: float
    vel: np.ndarray | None = None
    rate: np.ndarray | None = None
    exposure: object = None  # render.camera_model.Exposure


class CameraStreams:
    """TCP servers for all vehicles' cameras (poll from the simulator's loop)."""

    def __init__(
        self,
        world: World,
        host: str,
        base_port: int,
        faults=None,
        vehicle_configs=None,
        *,
        render_workers: int | None = None,
        supersample: int | None = None,
        camera_model: str | None = None,
    ):
        self.world = world
        self.faults = faults
        self.rig = CameraRig.from_world(world, vehicle_configs, supersample, camera_model)
        self.host = host
        self.listeners: list[socket.socket] = []
        self.clients: list[_Client] = []
        self.wall0 = time.time() - world.t
        n = world.n
        self._next_t = np.zeros(n)
        self._pending: list[list[_Exposure]] = [[] for _ in range(n)]  # oldest first
        self._inflight = np.zeros(n, dtype=np.int64)
        self._last_k = [-1] * n  # exposure index of each camera's last delivered frame
        self._served = [-1] * n  # dispatch counter at each camera's last dispatch
        self._dispatches = 0
        self.frames_sent = 0
        self.frames_rendered = 0
        self.frames_skipped = 0
        self.skip_times: list[float] = []  # exposure times [s] of the first skipped frames
        self.render_cpu_s = 0.0
        from gcs.sim_vehicle.render.camera_model import AutoExposure

        self.ae = [AutoExposure(self.rig.model(i)) for i in range(n)]
        self.pool: RenderPool | None = None
        workers = default_render_workers() if render_workers is None else render_workers
        if workers > 0:
            try:
                self.pool = RenderPool(self.rig, workers)
            except Exception as e:  # no worker processes here: render inline (and say so)
                print(f"gcs sim: render workers unavailable ({e}); rendering inline",
                      file=sys.stderr)  # fmt: skip
        if self.pool is None:
            self.rig.render(0, self.rig.pos0, self.rig.att0, 0)  # warm up before the clock runs
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, base_port + i))
                s.listen(4)
                s.setblocking(False)
                self.listeners.append(s)
        except OSError as e:
            self.close()
            from gcs.errors import LinkError

            raise LinkError(
                f"camera stream tcp {host}:{base_port}+: cannot listen: {e.strerror}"
            ) from None
        world.add_step_hook(self._on_step)

    def endpoints(self):
        out = []
        mode = f"{self.pool.workers} render workers" if self.pool else "inline rendering"
        for i, s in enumerate(self.listeners):
            h, p = s.getsockname()
            c = self.rig.cams[i]
            note = f"{c.camera.width}x{c.camera.height} @ {c.fps:g} Hz, {mode}"  # type: ignore[attr-defined]
            out.append(
                Endpoint(
                    self.world.sysids[i], self.world.names[i], "camera", f"sim://{h}:{p}", note
                )
            )
        return out

    def filenos(self) -> list[int]:
        return [s.fileno() for s in self.listeners] + (self.pool.filenos() if self.pool else [])

    def poll(self) -> None:
        for i, ls in enumerate(self.listeners):
            while True:
                try:
                    cs, _ = ls.accept()
                except (BlockingIOError, OSError):
                    break
                cs.setblocking(False)
                cs.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                cs.setsockopt(
                    socket.SOL_SOCKET,
                    socket.SO_SNDBUF,
                    SNDBUF_FRAMES * (HEADER.size + self.rig.frame_bytes()),
                )
                self.clients.append(_Client(cs, i))
        for c in list(self.clients):
            try:
                data = c.sock.recv(4096)
                if data == b"":
                    self._drop(c)
                    continue
                c.inbuf += data
                while b"\n" in c.inbuf:
                    line, c.inbuf = c.inbuf.split(b"\n", 1)
                    self._request(c, line.strip())
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._drop(c)
                continue
            self._flush(c)
        if self.pool is not None:
            self._collect()
            self._dispatch()

    def _request(self, c: _Client, line: bytes) -> None:
        if line.startswith(b"vehicle="):
            with contextlib.suppress(ValueError, KeyError):
                c.vehicle = self.world.index_of(int(line[8:]))

    def _flush(self, c: _Client) -> None:
        if not c.out:
            return
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(c)

    def _drop(self, c: _Client) -> None:
        with contextlib.suppress(OSError):
            c.sock.close()
        if c in self.clients:
            self.clients.remove(c)

    def _on_step(self, world: World) -> None:
        """Step hook: push on the frames still being sent, schedule the exposures that are due
        (module docstring)."""
        if not self.clients:
            return
        for c in self.clients:
            if c.out:  # a frame larger than the reader's window goes out as the reader drains
                self._flush(c)  # it; the simulator's select loop only wakes for readable fds
        t = world.t
        snap: tuple[np.ndarray, np.ndarray] | None = None
        for i in sorted({c.vehicle for c in self.clients}):
            if t + 1e-9 < self._next_t[i]:
                continue
            fps = self.rig.cams[i].fps
            k = math.floor(t * fps + 1e-6)
            self._next_t[i] = (k + 1) / fps
            if t - k / fps >= world.dt - 1e-9:  # not watched at grid time k: wait for k + 1
                continue
            if all(c.out for c in self.clients if c.vehicle == i):
                for c in self.clients:  # every reader of this camera is still busy
                    if c.vehicle == i:
                        c.dropped += 1
                continue
            sysid = world.sysids[i]
            occl = 0.0
            if self.faults is not None and self.faults.faults:
                if not self.faults.sensor_enabled(sysid, "camera", t):
                    continue
                occl = self.faults.occlusion(sysid, t)
            if snap is None:
                st = world.state
                snap = (st.pos.copy(), st.att.copy(), st.vel.copy(), st.rate.copy())
            exposure = self.ae[i].exposure
            if self.pool is None:
                c0 = time.process_time()
                img = self.rig.render(i, snap[0], snap[1], k, occl, snap[2], snap[3], exposure)
                self.render_cpu_s += time.process_time() - c0
                self.frames_rendered += 1
                self._deliver(i, t, img)
                continue
            self._pending[i].append(
                _Exposure(t, k, snap[0], snap[1], occl, snap[2], snap[3], exposure)
            )
        if self.pool is not None:
            self._dispatch()

    def _dispatch(self) -> None:
        pool = self.pool
        assert pool is not None
        t = self.world.t
        for i, q in enumerate(self._pending):  # too old to be worth rendering (module docstring)
            max_age = MAX_EXPOSURE_AGE_PERIODS / self.rig.cams[i].fps
            while q and t - q[0].t > max_age + 1e-9:
                self._skipped(q.pop(0).t)
        while pool.free_slots():
            waiting = [(self._served[i], i) for i, q in enumerate(self._pending) if q]
            if not waiting:
                break
            _, i = min(waiting)  # the camera served least recently first
            e = self._pending[i][0]
            if not pool.submit(i, e.t, e.pos, e.att, e.k, e.occlusion, e.vel, e.rate, e.exposure):
                break
            self._pending[i].pop(0)
            self._inflight[i] += 1
            self._served[i] = self._dispatches
            self._dispatches += 1
        if not pool.alive:  # every worker is gone: carry on inline
            print(f"gcs sim: {pool.last_error}; rendering inline", file=sys.stderr)
            pool.close()
            self.pool = None

    def _collect(self) -> None:
        assert self.pool is not None
        cpu0 = self.pool.render_cpu_s
        for (_w, _slot, i, t, k), img in self.pool.results():
            self._inflight[i] -= 1
            self.frames_rendered += 1
            if k <= self._last_k[i]:  # a newer exposure of this camera overtook it
                self._skipped(t)
                continue
            self._last_k[i] = k
            self._deliver(i, t, img)  # (sent from the slot; only unsent rest copied)
        self.pool.release()
        self.render_cpu_s += self.pool.render_cpu_s - cpu0

    def _deliver(self, i: int, t: float, img: np.ndarray) -> None:
        from gcs.sim_vehicle.render.camera_model import frame_mean_grey

        if self.ae[i].params.auto_exposure:
            self.ae[i].meter(frame_mean_grey(img), t)
        h, w = img.shape[:2]
        sysid = self.world.sysids[i]
        for c in self.clients:
            if c.vehicle != i:
                continue
            if c.out:  # still sending the previous frame: this reader skips this one
                c.dropped += 1
                continue
            head = HEADER.pack(MAGIC, c.seq, t, self.wall0 + t, sysid, w, h, w * h)
            pix = memoryview(img if img.flags.c_contiguous else np.ascontiguousarray(img))
            pix = pix.cast("B")
            c.seq += 1
            self.frames_sent += 1
            # straight from the frame's buffer (a render slot) into the kernel; only what the
            # socket does not take now is copied, to be sent as the reader drains it
            try:
                n = c.sock.sendmsg([head, pix])
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self._drop(c)
                continue
            if n < len(head):
                c.out += head[n:]
                c.out += pix
            elif n < len(head) + len(pix):
                c.out += pix[n - len(head) :]

    def _skipped(self, t: float) -> None:
        self.frames_skipped += 1
        if len(self.skip_times) < SKIP_TIMES_KEPT:
            self.skip_times.append(round(float(t), 3))

    def stats(self) -> dict:
        return {
            "frames_rendered": self.frames_rendered,
            "frames_sent": self.frames_sent,
            "frames_skipped": self.frames_skipped,
            "skipped_at_s": self.skip_times,
            "client_drops": sum(c.dropped for c in self.clients),
            "render_cpu_ms_per_frame": 1e3 * self.render_cpu_s / max(self.frames_rendered, 1),
            "render_cpu_s": self.render_cpu_s,
            "render_workers": self.pool.workers if self.pool else 0,
            "render_errors": self.pool.errors if self.pool else 0,
        }

    def close(self) -> None:
        if self.frames_rendered:  # one line for the run's log (benchmarks read it)
            import json

            print(f"gcs sim: camera stats {json.dumps(self.stats())}", file=sys.stderr)
        for c in list(self.clients):
            self._drop(c)
        for s in self.listeners:
            with contextlib.suppress(OSError):
                s.close()
        self.listeners = []
        if self.pool is not None:
            self.pool.close()
            self.pool = None


class SimCameraClient:
    """Reference client of the protocol above: ``read()`` -> (time_s, sysid, image)."""

    def __init__(self, host: str, port: int, vehicle: int | None = None, timeout_s: float = 5.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        if vehicle is not None:
            self.sock.sendall(f"vehicle={vehicle}\n".encode())
        self.seq = -1

    def _recv_exact(self, n: int) -> bytearray:
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = self.sock.recv_into(view[got:])
            if not k:
                raise ConnectionError("camera stream closed")
            got += k
        return buf

    def read(self) -> tuple[float, int, np.ndarray]:
        magic, seq, t, _wall, sysid, w, h, nbytes = HEADER.unpack(self._recv_exact(HEADER.size))
        if magic != MAGIC or nbytes != w * h:
            raise ValueError("not a gcs sim camera stream")
        self.seq = seq
        img = np.frombuffer(self._recv_exact(nbytes), dtype=np.uint8).reshape(h, w)
        return t, sysid, img

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()

"""The simulator's render queue (robust to short descheduling): while every render
slot is busy, due exposures wait and are rendered in order, one per camera at a time; an
exposure is skipped only once it is older than ``MAX_EXPOSURE_AGE_PERIODS`` frame periods."""

from __future__ import annotations

import socket

import numpy as np

from gcs.experiments.launch import free_port_block
from gcs.sim_vehicle import camera_stream as cs
from gcs.sim_vehicle.world import World


class _Sock:
    def __init__(self) -> None:
        self.times: list[float] = []  # exposure times of the frames sent

    def sendmsg(self, parts):
        self.times.append(cs.HEADER.unpack(bytes(parts[0]))[2])
        return sum(len(p) for p in parts)

    def recv(self, n):
        raise BlockingIOError

    def close(self):
        pass


class _Pool:
    """A render pool whose workers can be 'descheduled' (no frame finishes while blocked)."""

    workers = 2

    def __init__(self, slots: int = 4) -> None:
        self.slots = slots
        self.jobs: list[tuple] = []  # in flight: (w, slot, i, t, k)
        self.submitted: list[tuple[int, int]] = []  # (camera, exposure k)
        self.blocked = False
        self.reverse = False  # finish the jobs in flight newest first
        self.render_cpu_s = 0.0
        self.alive = True
        self.errors = 0

    def free_slots(self) -> int:
        return self.slots - len(self.jobs)

    def submit(self, i, t, pos, att, k, occl, vel=None, rate=None, exposure=None) -> bool:
        if not self.free_slots():
            return False
        self.jobs.append((0, 0, i, t, k))
        self.submitted.append((i, k))
        return True

    def results(self):
        if self.blocked:
            return []
        done, self.jobs = self.jobs, []
        if self.reverse:
            done.reverse()
        return [(j, np.zeros((480, 640), np.uint8)) for j in done]

    def release(self) -> None:
        pass

    def filenos(self):
        return []

    def close(self) -> None:
        pass


def _streams(n: int = 3):
    w = World.simple(n)
    s = cs.CameraStreams(w, "127.0.0.1", free_port_block(n, socket.SOCK_STREAM), render_workers=0)
    s.pool = _Pool()
    for i in range(n):
        s.clients.append(cs._Client(_Sock(), i))
    return w, s


def _run(w, s, seconds: float, blocked=lambda t: False) -> None:
    for _ in range(round(seconds / w.dt)):
        s.pool.blocked = blocked(w.t)
        w.step()
        s.poll()


def test_a_short_stall_costs_latency_not_frames():
    w, s = _streams()
    try:
        # the workers get no CPU for 45 ms twice a second (longer than a frame period)
        _run(w, s, 2.0, blocked=lambda t: (t % 0.5) < 0.045)
        assert s.frames_skipped == 0
        for i in range(3):
            ks = [k for j, k in s.pool.submitted if j == i]
            assert ks == sorted(ks) and len(ks) == len(set(ks))  # in exposure order
            assert ks == list(range(ks[0], ks[0] + len(ks)))  # none missing
            assert len(ks) >= 59
    finally:
        s.close()


def test_a_frame_overtaken_by_a_newer_one_of_its_camera_is_not_sent():
    w, s = _streams(1)
    try:
        s.pool.reverse = True
        # frames finish only every 70 ms: two exposures of the camera render at once
        _run(w, s, 2.0, blocked=lambda t: (t % 0.07) > 0.01)
        times = s.clients[0].sock.times
        assert times == sorted(times) and len(set(times)) == len(times)
        assert s.frames_skipped > 0 and s.frames_sent == len(times)
        assert s.frames_rendered > s.frames_sent  # some rendered frames were overtaken
    finally:
        s.close()


def test_a_long_stall_skips_only_stale_exposures_and_keeps_the_newest():
    w, s = _streams()
    try:
        _run(w, s, 0.5)
        before = len(s.pool.submitted)
        _run(w, s, 0.3, blocked=lambda t: True)  # 300 ms without a finished frame
        _run(w, s, 0.2)
        assert s.frames_skipped > 0
        fps = s.rig.cams[0].fps
        after = s.pool.submitted[before:]
        # what was rendered after the stall is at most MAX_EXPOSURE_AGE_PERIODS old
        for i in range(3):
            ks = [k for j, k in after if j == i]
            assert ks == sorted(ks)
        t_resume = 0.8
        first_after = [k for _i, k in after if k / fps >= 0.5 + 0.3 - 1e-9][:3]
        assert all(
            t_resume - k / fps <= cs.MAX_EXPOSURE_AGE_PERIODS / fps + 0.01 for k in first_after
        )
    finally:
        s.close()

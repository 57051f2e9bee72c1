"""``sim://`` camera source (gcs.onboard.sim_camera) against a scripted TCP peer speaking the
simulator's wire format: frames split into many small segments arrive whole, sequence gaps
count as drops, a corrupt header and a silent stream give one clear error each."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from gcs.clock import WallClock
from gcs.errors import DataError, LinkError
from gcs.experiments.launch import free_port
from gcs.onboard.sim_camera import HEADER, MAGIC, SimCameraSource

pytestmark = pytest.mark.timeout(30)
W, H = 64, 48


def _frame(seq: int, t: float, fill: int) -> bytes:
    img = (np.arange(W * H, dtype=np.uint32) * 7 + fill).astype(np.uint8)
    return HEADER.pack(MAGIC, seq, t, 1.7e9 + t, 2, W, H, W * H) + img.tobytes()


def _serve(port: int, script, ready: threading.Event) -> threading.Thread:
    def run() -> None:
        ls = socket.create_server(("127.0.0.1", port))
        ready.set()
        conn, _ = ls.accept()
        try:
            script(conn)
        finally:
            time.sleep(0.2)
            conn.close()
            ls.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def _open(script, timeout_s: float = 5.0) -> tuple[SimCameraSource, threading.Thread]:
    port, ready = free_port(socket.SOCK_STREAM), threading.Event()
    th = _serve(port, script, ready)
    assert ready.wait(5)
    return SimCameraSource(f"sim://127.0.0.1:{port}", WallClock(), timeout_s=timeout_s), th


def test_frames_in_small_segments_arrive_whole_and_gaps_are_drops():
    def script(conn: socket.socket) -> None:
        for seq in (0, 1, 3):  # frame 2 never sent: one drop
            data = _frame(seq, 0.1 * seq, seq)
            for k in range(0, len(data), 500):  # 500-byte pieces with pauses
                conn.sendall(data[k : k + 500])
                if k % 1500 == 0:
                    time.sleep(0.001)

    cam, th = _open(script)
    try:
        frames = [cam.read() for _ in range(3)]
    finally:
        cam.close()
        th.join(5)
    assert [f.seq for f in frames] == [0, 1, 3]
    for f in frames:
        ref = (np.arange(W * H, dtype=np.uint32) * 7 + f.seq).astype(np.uint8).reshape(H, W)
        np.testing.assert_array_equal(f.gray, ref)
    assert cam.stats.frames == 3 and cam.stats.dropped == 1
    # frame times: exposure time + the smallest clock offset seen so far (never later than
    # the arrival on the reader's clock)
    assert frames[0].time_s < frames[1].time_s < frames[2].time_s


def test_corrupt_header_is_a_data_error():
    def script(conn: socket.socket) -> None:
        conn.sendall(b"JUNK" + bytes(HEADER.size - 4) + bytes(W * H))

    cam, th = _open(script)
    try:
        with pytest.raises(DataError, match="corrupt frame header"):
            cam.read()
    finally:
        cam.close()
        th.join(5)


def test_a_dropout_is_no_frame_and_the_stream_goes_on():
    resume = threading.Event()

    def script(conn: socket.socket) -> None:
        conn.sendall(_frame(0, 0.0, 0))
        resume.wait(5)  # silent until the reader has timed out once
        conn.sendall(_frame(1, 0.1, 1))

    cam, th = _open(script, timeout_s=0.2)
    try:
        assert cam.read().seq == 0
        assert cam.read() is None and cam.timeouts == 1
        resume.set()
        assert cam.read().seq == 1
    finally:
        cam.close()
        th.join(5)
    assert not cam.ended and cam.stats.frames == 2


def test_a_stream_stalled_inside_a_frame_is_a_link_error_with_the_url():
    def script(conn: socket.socket) -> None:
        conn.sendall(_frame(0, 0.0, 0)[: HEADER.size + 100])  # stalls mid-frame
        time.sleep(2.0)

    cam, th = _open(script, timeout_s=0.3)
    try:  # the peer stays silent for 2 s, then closes: the timeout must come first
        with pytest.raises(LinkError, match=r"sim://127\.0\.0\.1:\d+: the stream stalled inside"):
            cam.read()
    finally:
        cam.close()
        th.join(5)


def test_closed_stream_is_a_link_error():
    def script(conn: socket.socket) -> None:
        conn.sendall(struct.pack("<4s", MAGIC))

    cam, th = _open(script)
    try:
        with pytest.raises(LinkError, match="closed the camera stream"):
            cam.read()
    finally:
        cam.close()
        th.join(5)

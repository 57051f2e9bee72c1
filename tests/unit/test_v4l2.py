"""V4L2 source without a device: the URL grammar (hypothesis round trip, one-line errors),
frame conversion per pixel format, driver timestamps, dropped reads, reopening and the error of
a camera that stops — through fake captures with OpenCV's VideoCapture interface."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.clock import WallClock
from gcs.errors import LinkError, UsageError
from gcs.onboard import v4l2
from gcs.onboard.v4l2 import V4l2Options, V4l2Source, fourcc_name, parse_v4l2_url, to_gray

options = st.builds(
    V4l2Options,
    device=st.one_of(
        st.integers(0, 63).map(str), st.integers(0, 63).map(lambda n: f"/dev/video{n}")
    ),
    width=st.none() | st.integers(1, 16384),
    height=st.none() | st.integers(1, 16384),
    fps=st.none() | st.floats(0.5, 1000, allow_nan=False),
    format=st.none() | st.sampled_from(v4l2.FORMATS),
    buffers=st.none() | st.integers(1, 32),
    exposure=st.none() | st.floats(-1e4, 1e4, allow_nan=False),
    auto_exposure=st.none() | st.sampled_from([0.25, 0.75, 1.0, 3.0]),
    gain=st.none() | st.floats(0, 255, allow_nan=False),
    retries=st.integers(0, 100),
)


@given(options)
def test_url_round_trip(o):
    assert parse_v4l2_url(o.url()) == o


def test_the_design_example_parses():
    o = parse_v4l2_url("v4l2:/dev/video0?width=640&height=480&fps=60&format=GREY&buffers=4")
    assert (o.device, o.width, o.height, o.fps, o.format, o.buffers) == (
        "/dev/video0",
        640,
        480,
        60.0,
        "GREY",
        4,
    )
    assert o.target == "/dev/video0" and parse_v4l2_url("v4l2:2").target == 2
    assert parse_v4l2_url("v4l2:0?format=mjpg").format == "MJPG"


@pytest.mark.parametrize(
    ("url", "part"),
    [
        ("v4l2:", "expected v4l2:/dev/videoN"),
        ("v4l2:/dev/video0?format=RGB3", "format=RGB3"),
        ("v4l2:/dev/video0?buffers=0", "buffers=0"),
        ("v4l2:/dev/video0?buffers=33", "buffers=33"),
        ("v4l2:/dev/video0?width=abc", "width=abc"),
        ("v4l2:/dev/video0?fps=0", "fps=0"),
        ("v4l2:/dev/video0?fps=nan", "fps=nan"),
        ("v4l2:/dev/video0?colour=1", "unknown option 'colour'"),
        ("v4l2:/dev/video0?width", "width: needs a value"),
    ],
)
def test_bad_urls_name_the_part(url, part):
    with pytest.raises(UsageError) as e:
        parse_v4l2_url(url)
    msg = str(e.value)
    assert part in msg and "\n" not in msg and msg.startswith(url.split("?")[0])


@given(st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=40))
def test_any_query_parses_or_fails_with_one_line(q):
    try:
        parse_v4l2_url("v4l2:/dev/video0?" + q)
    except UsageError as e:
        assert "\n" not in str(e)


def test_frames_in_every_format_become_grey():
    g = np.arange(48, dtype=np.uint8).reshape(6, 8)
    assert np.array_equal(to_gray(g, 8, 6), g)
    yuyv = np.stack([g, np.full_like(g, 128)], axis=2)
    assert np.array_equal(to_gray(yuyv, 8, 6), g)
    bgr = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    assert np.array_equal(to_gray(bgr, 8, 6), g)
    ok, jpg = cv2.imencode(".jpg", np.full((6, 8), 200, np.uint8))
    assert ok
    out = to_gray(jpg.reshape(1, -1), 8, 6)
    assert out.shape == (6, 8) and abs(int(out.mean()) - 200) <= 2
    assert to_gray(np.zeros((1, 10), np.uint8), 8, 6) is None  # a corrupt MJPG buffer
    assert fourcc_name(cv2.VideoWriter_fourcc(*"GREY")) == "GREY" and fourcc_name(0) == ""


class FakeCapture:
    """OpenCV's VideoCapture interface over a list of frames (None: a failed read), with a
    driver clock: CAP_PROP_POS_MSEC = CLOCK_MONOTONIC of the capture minus ``age_s``."""

    def __init__(self, frames, age_s: float | None = 0.004, opened: bool = True) -> None:
        self.frames = list(frames)
        self.age_s = age_s
        self.opened = opened
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FRAME_WIDTH: 8, cv2.CAP_PROP_FRAME_HEIGHT: 6, cv2.CAP_PROP_FPS: 30.0,
        }  # fmt: skip
        self.stamp = 0.0
        self.released = False

    def isOpened(self) -> bool:
        return self.opened

    def set(self, prop, value) -> bool:
        if prop == cv2.CAP_PROP_GAIN:
            return False  # a control this camera refuses
        self.props[prop] = value
        return True

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamp
        return self.props.get(prop, 0.0)

    def read(self):
        if not self.frames:
            return False, None
        f = self.frames.pop(0)
        if self.age_s is not None:
            self.stamp = 1e3 * (time.monotonic() - self.age_s)
        return (f is not None), f

    def release(self) -> None:
        self.released = True


G = np.full((6, 8), 90, np.uint8)


def _source(caps, url="v4l2:/dev/video9?retries=0&format=GREY&gain=3"):
    it = iter(caps)
    return V4l2Source(url, WallClock(), capture=lambda o: next(it))


def test_driver_timestamps_give_the_frame_time_on_the_clock():
    src = _source([FakeCapture([G, G], age_s=0.004)])
    f = src.read()
    assert f is not None and src.info["timestamps"] == "driver"
    age = src.clock.now() - f.time_s
    assert 0.003 < age < 0.5  # the driver's 4 ms plus the time since the read
    assert src.info["format"] == "GREY" and src.info["width"] == 8


def test_without_driver_timestamps_the_read_time_is_used():
    src = _source([FakeCapture([G, G], age_s=None)])
    f = src.read()
    assert f is not None and src.info["timestamps"] == "read"


def test_a_failed_first_read_is_a_dropped_frame_not_the_end():
    src = _source([FakeCapture([None, G])])
    assert src.read() is None and not src.ended and src.stats.dropped == 1
    f = src.read()
    assert f is not None and f.seq == 1


def test_a_stalled_camera_is_reopened_then_reported_in_one_line():
    first = FakeCapture([G] + [None] * v4l2.STALL_READS)
    again = FakeCapture([G])
    src = _source([first, again])
    assert src.read() is not None
    for _ in range(v4l2.STALL_READS):
        assert src.read() is None
    assert first.released and src.read() is not None  # reopened: frames again
    dead = FakeCapture([None] * v4l2.STALL_READS)
    src = _source([dead, FakeCapture([], opened=False)])
    with pytest.raises(LinkError) as e:
        for _ in range(v4l2.STALL_READS):
            src.read()
    msg = str(e.value)
    assert "stopped delivering frames" in msg and "\n" not in msg


def test_a_device_that_does_not_open_is_one_line():
    with pytest.raises(LinkError) as e:
        _source([FakeCapture([], opened=False)])
    assert "cannot open the V4L2 device" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(LinkError, match="no such device /dev/video-none"):
        V4l2Source("v4l2:/dev/video-none", WallClock())


def test_opencv_warnings_are_off():
    v4l2.quiet_opencv()
    assert cv2.utils.logging.getLogLevel() == cv2.utils.logging.LOG_LEVEL_ERROR

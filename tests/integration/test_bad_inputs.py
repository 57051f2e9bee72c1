"""Every kind of input file x every kind of defect through the real CLI (gcs.inputs, gcs.config,
gcs.vision.camera, gcs.links.missions): exit code 2, exactly one stderr line naming the file,
no traceback, and nothing changed — neither the files nor the vehicle (a pymavlink stand-in
holding a mission and parameters; the file is refused before any link opens).

Kinds: vehicle TOML, scenario TOML, camera YAML, mission (WPL 110 / planner JSON), parameter
file, image, experiment log.  Defects: larger than the kind's limit (a sparse file), /dev/zero,
a FIFO, deep nesting, syntax error, NaN/inf, out of range, wrong type, missing or corrupt
referenced file, empty mission.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from ground_fake import FakeFleet, FakeVehicle, free_udp_port
from helpers import run_cli_inprocess

from gcs.inputs import LIMITS
from gcs.links.missions import MissionItem

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
HIL = ROOT / "hil_configs"
MK1 = (HIL / "vehicles" / "mk1.toml").read_text()
SCEN = (HIL / "scenarios" / "three_in_line.toml").read_text()
CAM = (HIL / "cameras" / "caspa_752x480.yaml").read_text()
GOOD_WPL = "QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t1\t2\t-1.5\t1\n"
DEEP = 5000


def sparse(kind: str, suffix: str) -> Callable[[Path], Path]:
    """A file one byte over the kind's limit (sparse: costs no disk)."""

    def make(d: Path) -> Path:
        p = d / f"big{suffix}"
        with p.open("wb") as f:
            f.truncate(LIMITS[kind] + 1)
        return p

    return make


def text(name: str, body: str | Callable[[], str]) -> Callable[[Path], Path]:
    def make(d: Path) -> Path:
        p = d / name
        p.write_text(body() if callable(body) else body)
        return p

    return make


def fifo(name: str) -> Callable[[Path], Path]:
    def make(d: Path) -> Path:
        p = d / name
        os.mkfifo(p)
        return p

    return make


def dev_zero(_d: Path) -> Path:
    return Path("/dev/zero")


def vehicle(d: Path, edit: Callable[[str], str] = lambda s: s, cam: str = CAM) -> Path:
    (d / "cam.yaml").write_text(cam)
    s = MK1.replace('"../cameras/caspa_752x480.yaml"', '"cam.yaml"')
    p = d / "v.toml"
    p.write_text(edit(s))
    return p


def scenario(d: Path, edit: Callable[[str], str]) -> Path:
    vehicle(d)
    p = d / "s.toml"
    p.write_text(edit(SCEN.replace('"../vehicles/mk1.toml"', '"v.toml"')))
    return p


def sub(old: str, new: str) -> Callable[[str], str]:
    def edit(s: str) -> str:
        assert old in s, old
        return s.replace(old, new, 1)

    return edit


def cam(old: str, new: str) -> str:
    assert old in CAM, old
    return CAM.replace(old, new, 1)


GOOD_IMG = "good.png"
GOOD_CAM = "goodcam.yaml"
SIDE = Path("/nonexistent")
"""The folder of the good side files (a good camera, a good image) of the running case."""


def _detect_image(p: Path) -> list[str]:
    return ["detect", "--camera", str(SIDE / GOOD_CAM), "--outer-diameter", "0.18", str(p)]


def _calibrate(p: Path) -> list[str]:
    return ["camera", "calibrate", str(p), "--square", "0.025", "-o", str(SIDE / "out.yaml")]


def _detect_camera(p: Path) -> list[str]:
    return ["detect", "--camera", str(p), "--outer-diameter", "0.18", str(SIDE / GOOD_IMG)]


CHECK: Callable[[Path], list[str]] = lambda p: ["config", "check", str(p)]  # noqa: E731
SHOW: Callable[[Path], list[str]] = lambda p: ["config", "show", str(p)]  # noqa: E731
ONBOARD: Callable[[Path], list[str]] = lambda p: ["onboard", "run", "--vehicle", str(p)]  # noqa: E731
SIM: Callable[[Path], list[str]] = lambda p: ["sim", str(p), "--duration", "0.1"]  # noqa: E731
UPLOAD: Callable[[Path], list[str]] = lambda p: ["mission", "upload", str(p), "--sysid", "1"]  # noqa: E731
PLOAD: Callable[[Path], list[str]] = lambda p: ["params", "load", str(p), "--sysid", "1"]  # noqa: E731
SYSID: Callable[[Path], list[str]] = lambda p: ["sysid", str(p)]  # noqa: E731

# (case id, file maker, command, text the one stderr line must contain besides the file name)
CASES: list[tuple[str, Callable[[Path], Path], Callable[[Path], list[str]], str]] = [
    # vehicle TOML
    ("vehicle-too-big", sparse("config", ".toml"), CHECK, "limit"),
    ("vehicle-dev-zero", dev_zero, CHECK, "not a regular file"),
    ("vehicle-dev-zero-show", dev_zero, SHOW, "not a regular file"),
    ("vehicle-dev-zero-onboard", dev_zero, ONBOARD, "not a regular file"),
    ("vehicle-fifo", fifo("v.toml"), CHECK, "a FIFO"),
    ("vehicle-deep", text("v.toml", "a = " + "[" * DEEP + "]" * DEEP), CHECK, "nested deeper"),
    ("vehicle-syntax", text("v.toml", "name = = 1\n"), CHECK, "invalid TOML"),
    (
        "vehicle-nan",
        lambda d: vehicle(d, sub("[0.12, 0.0, 0.02]", "[nan, 0.0, 0.02]")),
        CHECK,
        "camera.mount.position_m[0]: nan is not finite",
    ),
    (
        "vehicle-inf",
        lambda d: vehicle(d, sub("fps = 27.0", "fps = inf")),
        ONBOARD,
        "camera.fps: inf is not finite",
    ),
    (
        "vehicle-range",
        lambda d: vehicle(d, sub("[0.12, 0.0, 0.02]", "[1e30, 0.0, 0.02]")),
        CHECK,
        "camera.mount.position_m",
    ),
    ("vehicle-type", lambda d: vehicle(d, sub("sysid = 1", 'sysid = "one"')), CHECK, "sysid"),
    (
        "vehicle-missing-calibration",
        lambda d: vehicle(d, sub('"cam.yaml"', '"nope.yaml"')),
        CHECK,
        "camera.calibration: file not found",
    ),
    (
        "vehicle-corrupt-calibration",
        lambda d: vehicle(d, cam=cam("image_height: 480", "image_height: [480")),
        CHECK,
        "cam.yaml:",
    ),
    (
        "vehicle-absurd-calibration",
        lambda d: vehicle(d, cam=cam("image_width: 752", "image_width: 1000000000")),
        ONBOARD,
        "image_width",
    ),
    # scenario TOML
    ("scenario-dev-zero", dev_zero, SIM, "not a regular file"),
    ("scenario-too-big", sparse("config", ".toml"), SIM, "limit"),
    ("scenario-deep", text("s.toml", "x = " + "[" * DEEP + "]" * DEEP), SIM, "nested deeper"),
    (
        "scenario-nan",
        lambda d: scenario(
            d, sub("initial_position_m = [0.0, 0.0, 0.0]", "initial_position_m = [nan, 0.0, 0.0]")
        ),
        SIM,
        "initial_position_m[0]: nan is not finite",
    ),
    (
        "scenario-range",
        lambda d: scenario(d, sub("duration_s = ", "duration_s = 1e30 #")),
        CHECK,
        "duration_s",
    ),
    (
        "scenario-type",
        lambda d: scenario(d, sub("duration_s = ", 'duration_s = "long" #')),
        SIM,
        "duration_s",
    ),
    (
        "scenario-missing-vehicle",
        lambda d: scenario(d, sub('"v.toml"', '"nope.toml"')),
        CHECK,
        "file not found",
    ),
    # camera YAML
    ("camera-too-big", sparse("camera", ".yaml"), CHECK, "limit"),
    ("camera-dev-zero", dev_zero, _detect_camera, "not a regular file"),
    ("camera-deep", text("c.yaml", "[" * DEEP + "]" * DEEP), CHECK, "nested deeper"),
    (
        "camera-syntax",
        text("c.yaml", cam("image_height: 480", "image_height: [480")),
        CHECK,
        "invalid YAML",
    ),
    (
        "camera-nan",
        text("c.yaml", cam("image_width: 752", "image_width: .nan")),
        CHECK,
        "camera calibration",
    ),
    (
        "camera-range",
        text("c.yaml", cam("image_width: 752", "image_width: 1000000000")),
        _detect_camera,
        "image_width",
    ),
    (
        "camera-type",
        text("c.yaml", cam("image_width: 752", "image_width: wide")),
        CHECK,
        "camera calibration",
    ),
    # mission files (WPL 110 and planner JSON)
    ("mission-too-big", sparse("mission", ".json"), UPLOAD, "limit"),
    ("mission-dev-zero", dev_zero, UPLOAD, "not a regular file"),
    ("mission-deep", text("m.json", "[" * DEEP + "]" * DEEP), UPLOAD, "nested deeper"),
    ("mission-syntax-json", text("m.json", '{"waypoints": [[1, 2, -1]'), UPLOAD, "invalid JSON"),
    (
        "mission-syntax-wpl",
        text("m.waypoints", "QGC WPL 110\n0 1 1 16\n"),
        UPLOAD,
        "expected 12 fields",
    ),
    (
        "mission-nan-json",
        text("m.json", '{"waypoints": [[NaN, 0, -1.5]]}'),
        UPLOAD,
        "finite number",
    ),
    (
        "mission-nan-wpl",
        text("m.waypoints", GOOD_WPL.replace("\t1\t2\t", "\tnan\t2\t")),
        UPLOAD,
        "finite number",
    ),
    (
        "mission-range-json",
        text("m.json", '{"waypoints": [[1e30, 0, -1.5]]}'),
        UPLOAD,
        "outside the workspace",
    ),
    (
        "mission-range-wpl",
        text("m.waypoints", GOOD_WPL.replace("\t1\t2\t", "\t1e30\t2\t")),
        UPLOAD,
        "outside the workspace",
    ),
    (
        "mission-range-wpl-workspace",
        text("m.waypoints", GOOD_WPL.replace("\t1\t2\t", "\t20000\t2\t")),
        UPLOAD,
        "outside the workspace",
    ),
    ("mission-type", text("m.json", '{"waypoints": "north"}'), UPLOAD, "expected a list"),
    ("mission-empty-wpl", text("m.waypoints", "QGC WPL 110\n"), UPLOAD, "--allow-empty"),
    ("mission-empty-json", text("m.json", '{"waypoints": []}'), UPLOAD, "--allow-empty"),
    # parameter files
    ("params-too-big", sparse("params", ".params"), PLOAD, "limit"),
    ("params-dev-zero", dev_zero, PLOAD, "not a regular file"),
    ("params-syntax", text("p.params", "CTL_KP\n"), PLOAD, "p.params:1"),
    ("params-type", text("p.params", "1\t191\tCTL_KP\t0.3\tfloat\n"), PLOAD, "p.params:1"),
    (
        "params-binary",
        lambda d: (d / "p.params").write_bytes(b"\xff\xfe\x00") and d / "p.params",
        PLOAD,
        "not UTF-8",
    ),
    # images
    ("image-too-big", sparse("image", ".png"), _calibrate, "limit"),
    ("image-dev-zero", dev_zero, _calibrate, "not a regular file"),
    ("image-syntax", text("x.png", "not a png"), _detect_image, "not an image"),
    # experiment logs
    ("log-dev-zero", dev_zero, SYSID, "not a regular file"),
    ("log-syntax", text("x.csv", "a,b\n1,2\n"), SYSID, "no t_s column"),
]


@pytest.fixture(scope="module")
def fleet():
    """One stand-in vehicle holding a mission and parameters, on a free loopback port."""
    port = free_udp_port()
    v = FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2)
    v.mission = [MissionItem(x=1.0, y=2.0, z=-1.5)]
    onboard = FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2, compid=191,
                          params={"FS_FENCE_R": (50.0, 9)})  # fmt: skip
    with FakeFleet([v, onboard]):
        yield port, v


def _good_side_files(d: Path) -> None:
    import cv2
    import numpy as np

    global SIDE
    SIDE = d
    (d / GOOD_CAM).write_text(CAM)
    cv2.imwrite(str(d / GOOD_IMG), np.full((48, 64), 128, np.uint8))


def _snapshot(d: Path) -> dict[str, tuple[int, float]]:
    return {p.name: (p.lstat().st_size, p.lstat().st_mtime) for p in d.iterdir()}


@pytest.mark.parametrize(("maker", "argv", "needle"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])  # fmt: skip
def test_bad_input_is_one_line_exit_2_nothing_changed(tmp_path, fleet, maker, argv, needle,
                                                      monkeypatch):  # fmt: skip
    port, v = fleet
    monkeypatch.setenv("GCS_CONNECT", f"udpin:127.0.0.1:{port}")
    _good_side_files(tmp_path)
    path = maker(tmp_path)
    before_files = _snapshot(tmp_path)
    before_mission, before_params = list(v.mission), dict(v.params)
    r = run_cli_inprocess(*argv(path))  # asserts no traceback
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1, r.stderr
    [line] = lines
    assert line.startswith("error: ") and str(path) in line, line
    assert needle in line, line
    assert _snapshot(tmp_path) == before_files  # no file written, moved or left behind
    assert v.mission == before_mission and v.params == before_params


def test_the_json_and_wpl_paths_agree_on_every_coordinate(tmp_path):
    """The same waypoint is accepted or refused by both readers (never clamped)."""
    from gcs.errors import DataError
    from gcs.links.missions import read_mission_file

    for x in (0.0, 9999.0, 1e4, 10000.5, 2e5, 1e30, -1e30, math.nan):
        j, w = tmp_path / "m.json", tmp_path / "m.waypoints"
        j.write_text(json.dumps({"waypoints": [[x, 0, -1.5]]}))
        w.write_text(GOOD_WPL.replace("\t1\t2\t", f"\t{x!r}\t0\t"))
        got = []
        for p in (j, w):
            try:
                [m] = read_mission_file(p)
                got.append(m.items[0].x)
            except DataError:
                got.append(None)
        ok = math.isfinite(x) and abs(x) <= 1e4
        assert got == ([x, x] if ok else [None, None]), (x, got)


def test_allow_empty_uploads_the_empty_mission(tmp_path, fleet, monkeypatch):
    port, v = fleet
    p = tmp_path / "empty.waypoints"
    p.write_text("QGC WPL 110\n")
    r = run_cli_inprocess("mission", "upload", str(p), "--sysid", "1", "-c",
                          f"udpin:127.0.0.1:{port}", "--allow-empty", "--timeout", "0.3")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert v.mission == []
    v.mission = [MissionItem(x=1.0, y=2.0, z=-1.5)]  # the module's vehicle as it was


def test_config_check_names_every_bad_file_once(tmp_path):
    """A scenario whose three vehicles share one file with a corrupt calibration: one line."""
    s = scenario(tmp_path, lambda t: t)
    (tmp_path / "cam.yaml").write_text("image_width: [752\n")
    r = run_cli_inprocess("config", "check", str(s))
    assert r.returncode == 2
    [line] = r.stderr.splitlines()
    assert re.match(rf"error: {re.escape(str(tmp_path / 'v.toml'))}: camera\.calibration: "
                    rf"{re.escape(str(tmp_path / 'cam.yaml'))}:2:1: invalid YAML", line), line  # fmt: skip


def test_a_waypoint_outside_the_onboard_geofence_is_refused_before_upload(tmp_path, fleet):
    port, v = fleet
    before = list(v.mission)
    far, near = tmp_path / "far.json", tmp_path / "near.json"
    far.write_text('{"waypoints": [[10, 0, -1.5], [30, 40.1, -1.5]]}')  # 50.06 m > 50 m
    r = run_cli_inprocess("mission", "upload", str(far), "--sysid", "1", "-c",
                          f"udpin:127.0.0.1:{port}", "--timeout", "0.3")  # fmt: skip
    assert r.returncode == 2, r.stderr
    [line] = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert line == (f"error: {far}: item 1 is 50.1 m from the origin, outside vehicle 1's "
                    "geofence (FS_FENCE_R = 50 m); nothing was uploaded")  # fmt: skip
    assert v.mission == before
    near.write_text('{"waypoints": [[30, 39.9, -1.5]]}')
    r = run_cli_inprocess("mission", "upload", str(near), "--sysid", "1", "-c",
                          f"udpin:127.0.0.1:{port}", "--timeout", "0.3")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert len(v.mission) == 1 and v.mission[0].y == 399000  # MISSION_ITEM_INT: m * 1e4
    v.mission = before  # the module's vehicle as it was

"""The onboard parameter store (gcs.onboard.params): every component-191 name of the table,
both integer encodings, limits from the config fields, live application to the loop's
controller/failsafe/estimator, atomic persistence and restore, PREFLIGHT_STORAGE."""

from __future__ import annotations

import math
import types
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.config import load_vehicle
from gcs.links.mav.params import decode_message
from gcs.onboard.controller import PositionController
from gcs.onboard.estimator import EstimatorParams
from gcs.onboard.failsafe import Failsafe
from gcs.onboard.params import NAMES, OnboardParams, encode_int, param_file
from gcs.onboard.targets import OdometryHover, PatternHold, TargetManager
from gcs.paramdefs import PARAMS, config_to_params

ROOT = Path(__file__).resolve().parents[2]
MK1 = ROOT / "hil_configs" / "vehicles" / "mk1.toml"


class FakeRelay:
    m = mavlink

    def __init__(self) -> None:
        self.sent: list = []
        self.texts: list[str] = []
        self.lost_after_s = 3.0

    def send(self, msg) -> None:
        self.sent.append(msg)

    def statustext(self, text: str, severity: int | None = None) -> None:
        self.texts.append(text)


_gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
_sdk = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)


def wire(msg, mav=_gcs):
    """The message as a receiver sees it (float32 rounding, source ids)."""
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def values(relay: FakeRelay) -> dict[str, object]:
    return {m.param_id: m for m in relay.sent if m.get_type() == "PARAM_VALUE"}


def store(tmp_path: Path, target=None, **kw) -> OnboardParams:
    cfg = load_vehicle(MK1)
    tm = TargetManager(target or OdometryHover())
    return OnboardParams(cfg, tm, param_file(tmp_path, cfg.name), **kw)


def fake_loop(cfg):
    return types.SimpleNamespace(
        cfg=cfg,
        ctl=PositionController(cfg.controller, cfg.model.hover_thrust),
        fs=Failsafe(cfg.failsafe),
        est=types.SimpleNamespace(p=EstimatorParams()),
        relay=None,
    )


def test_serves_every_onboard_name_of_the_table(tmp_path):
    s, r = store(tmp_path), FakeRelay()
    assert s.handle(wire(mavlink.MAVLink_param_request_list_message(1, 191)), r)
    got = values(r)
    table = [p.name for p in PARAMS if p.component == 191]
    assert list(got) == table == list(NAMES)
    assert {m.param_count for m in got.values()} == {len(table)}
    assert [m.param_index for m in got.values()] == list(range(len(table)))
    cfg_vals = config_to_params(s.base_cfg, None)
    assert got["CTL_KP"].param_value == pytest.approx(cfg_vals["CTL_KP"][1])
    assert got["FS_ALT_MAX"].param_value == pytest.approx(cfg_vals["FS_ALT_MAX"][1])
    assert got["PAT_ID"].param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert decode_message(got["PAT_ID"], "bytewise") == cfg_vals["PAT_ID"][1]  # as PX4
    # read by index and by name
    r.sent.clear()
    s.handle(wire(mavlink.MAVLink_param_request_read_message(1, 191, b"", 3)), r)
    s.handle(wire(mavlink.MAVLink_param_request_read_message(1, 191, b"FOLL_OFS_X", -1)), r)
    assert list(values(r)) == [NAMES[3], "FOLL_OFS_X"]


def test_set_checks_the_config_limits_and_echoes(tmp_path):
    s, r = store(tmp_path), FakeRelay()
    s.handle(wire(mavlink.MAVLink_param_set_message(1, 191, b"CTL_KP", 0.42, 9)), r)
    assert values(r)["CTL_KP"].param_value == pytest.approx(0.42)
    assert s.get("CTL_KP") == pytest.approx(0.42)
    r.sent.clear()
    # refused: out of the field's limits (max_tilt_deg <= 45) → echo of the old value + reason
    s.handle(wire(mavlink.MAVLink_param_set_message(1, 191, b"CTL_TILT_MAX", 80.0, 9)), r)
    assert values(r)["CTL_TILT_MAX"].param_value == pytest.approx(
        s.base_cfg.controller.max_tilt_deg
    )
    assert "CTL_TILT_MAX" in r.texts[-1]
    assert s.set("PAT_ID", 71) is not None and s.set("PAT_ID", 2.5) is not None
    assert s.set("FS_DET_HOLD", math.nan) is not None
    assert s.set("NOPE", 1.0) == "no parameter NOPE"
    assert s.set("PAT_ID", -1) is None and s.config.pattern.id is None  # -1 = no pattern
    assert s.set("PAT_D_IN", 0.0) is None and s.config.pattern.inner_diameter_m is None
    # FOLL_* go to the TargetManager (its own checks)
    assert s.set("FOLL_PAT_ID", 7) is None and s.targets.params["FOLL_PAT_ID"] == 7
    assert s.set("FOLL_PAT_ID", 99) is not None
    # an unknown name: PARAM_ERROR DOES_NOT_EXIST (as PX4), no PARAM_VALUE
    r.sent.clear()
    assert s.handle(wire(mavlink.MAVLink_param_set_message(1, 191, b"XYZ", 1.0, 9)), r)
    (err,) = r.sent
    assert err.get_type() == "PARAM_ERROR" and err.param_id == "XYZ"
    assert err.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST


@pytest.mark.parametrize("encoding", ["cast", "bytewise"])
def test_integer_encodings(tmp_path, encoding):
    s, r = store(tmp_path, encoding=encoding), FakeRelay()
    s.handle(wire(mavlink.MAVLink_command_long_message(1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0)), r)
    ack, ver = r.sent
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    bit = (
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        if encoding == "bytewise"
        else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    )
    assert ver.capabilities & bit
    r.sent.clear()
    # a ground that writes in the announced encoding reads the same back, -1 included, and
    # every peer gets the same encoding (as PX4: no per-peer choice)
    for v in (-1, 0, 5, 70):
        f = encode_int(v, encoding)
        s.handle(wire(mavlink.MAVLink_param_set_message(1, 191, b"PAT_ID", f, 6)), r)
        assert s.get("PAT_ID") == v
        echo = wire(r.sent[-1], mavlink.MAVLink(None, 1, 191))
        assert decode_message(echo, encoding) == v
    r.sent.clear()
    s.handle(wire(mavlink.MAVLink_param_request_read_message(1, 191, b"PAT_ID", -1), _sdk), r)
    assert decode_message(wire(r.sent[-1], mavlink.MAVLink(None, 1, 191)), encoding) == 70


def test_refused_value_is_param_error_and_the_old_value(tmp_path):
    s, r = store(tmp_path), FakeRelay()
    old = s.get("FLOW_MIN_Q")
    f = encode_int(1000, "bytewise")  # outside the field's 0..255
    s.handle(wire(mavlink.MAVLink_param_set_message(1, 191, b"FLOW_MIN_Q", f, 6)), r)
    err, echo = r.sent
    assert err.get_type() == "PARAM_ERROR"
    assert err.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert decode_message(wire(echo, mavlink.MAVLink(None, 1, 191)), "bytewise") == old
    assert s.get("FLOW_MIN_Q") == old and "FLOW_MIN_Q" in r.texts[-1]


def test_live_apply_to_the_running_loop(tmp_path):
    s = store(tmp_path)
    loop = fake_loop(s.config)
    relay = FakeRelay()
    s.attach(loop, relay)
    assert s.set("CTL_KP", 0.5) is None and loop.ctl.cfg.kp == pytest.approx(0.5)
    assert s.set("CTL_TILT_MAX", 20.0) is None and loop.ctl.max_tilt == pytest.approx(
        math.radians(20.0)
    )
    assert s.set("FS_ALT_MAX", 4.0) is None and loop.fs.cfg.max_altitude_m == 4.0
    assert loop.cfg.failsafe.max_altitude_m == 4.0
    assert s.set("FS_DET_HOLD", 2.0) is None and loop.est.p.detection_hold_s == 2.0
    assert s.set("FS_GCS_LOST", 9.0) is None and relay.lost_after_s == 9.0
    assert s.set("FLOW_MIN_Q", 120) is None and loop.est.p.min_quality == 120
    # a cross-field rule broken on the way (thrust_min above the current max): stored, applied
    # only once the section is consistent again — configure's one-by-one writes go through
    thr_max = loop.ctl.cfg.thrust_max
    assert s.set("CTL_THR_MIN", 0.9) is None
    assert loop.ctl.cfg.thrust_min != 0.9 and loop.ctl.cfg.thrust_max == thr_max
    assert s.set("CTL_THR_MAX", 0.95) is None
    assert loop.ctl.cfg.thrust_min == pytest.approx(0.9) and loop.ctl.cfg.thrust_max == 0.95
    # restart-only values change the stored config, not the running one
    assert s.set("PAT_D_OUT", 0.3) is None and loop.cfg.pattern.outer_diameter_m != 0.3
    assert s.config.pattern.outer_diameter_m == pytest.approx(0.3)


def test_persist_atomically_and_restore(tmp_path):
    s, r = store(tmp_path), FakeRelay()
    s.set("CTL_KD", 0.5)
    s.set("PAT_ID", -1)
    s.set("FOLL_OFS_X", 3.0)
    s.handle(wire(mavlink.MAVLink_command_long_message(1, 191, 245, 0, 1, 0, 0, 0, 0, 0, 0)), r)
    assert r.sent[-1].result == mavlink.MAV_RESULT_ACCEPTED
    path = param_file(tmp_path, "mk1")
    assert path.exists() and [p.name for p in tmp_path.iterdir()] == ["mk1.params"]  # no temp
    text = path.read_text()
    assert "1\t191\tCTL_KD\t0.5\t9" in text and "PAT_ID\t-1\t6" in text
    # a new process: stored values win over the vehicle file, FOLL_* restored (hover target)
    cfg = load_vehicle(MK1)
    s2 = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert s2.config.controller.kd == pytest.approx(0.5) and s2.config.pattern.id is None
    assert "CTL_KD" in s2.restored and s2.targets.params["FOLL_OFS_X"] == 3.0
    # ... but an explicit pattern start target keeps its own FOLL_* values
    s3 = OnboardParams.open(cfg, TargetManager(PatternHold(4, (2.0, 0, 0))), tmp_path)
    assert s3.targets.params["FOLL_OFS_X"] == 2.0 and s3.config.controller.kd == 0.5
    # reset (2) → the vehicle file's values, read (0) → the stored ones again
    s3.handle(wire(mavlink.MAVLink_command_long_message(1, 191, 245, 0, 2, 0, 0, 0, 0, 0, 0)), r)
    assert s3.get("CTL_KD") == pytest.approx(cfg.controller.kd)
    s3.handle(wire(mavlink.MAVLink_command_long_message(1, 191, 245, 0, 0, 0, 0, 0, 0, 0, 0)), r)
    assert s3.get("CTL_KD") == pytest.approx(0.5)


def test_storage_failure_and_bad_file_are_reported_not_fatal(tmp_path):
    bad_dir = tmp_path / "ro"
    bad_dir.mkdir()
    (bad_dir / "mk1.params").mkdir()  # the file's place is taken: the write must fail
    cfg = load_vehicle(MK1)
    s, r = OnboardParams.open(cfg, TargetManager(OdometryHover()), bad_dir), FakeRelay()
    s.handle(wire(mavlink.MAVLink_command_long_message(1, 191, 245, 0, 1, 0, 0, 0, 0, 0, 0)), r)
    assert r.sent[-1].result == mavlink.MAV_RESULT_FAILED and "storage failed" in r.texts[-1]
    assert [p.name for p in bad_dir.iterdir()] == ["mk1.params"]  # no temporary left behind
    # a malformed file: ignored at start, the vehicle file's values used
    (tmp_path / "mk1.params").write_text("1\t191\tCTL_KP\tabc\t9\n")
    s = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert s.get("CTL_KP") == pytest.approx(cfg.controller.kp) and not s.restored
    # unknown names and out-of-range values in the file are skipped, the rest applies
    (tmp_path / "mk1.params").write_text(
        "1\t191\tCTL_KP\t0.6\t9\n1\t191\tZZZ\t1\t9\n1\t191\tCTL_TILT_MAX\t99\t9\n"
    )
    s = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert s.get("CTL_KP") == pytest.approx(0.6)
    assert s.get("CTL_TILT_MAX") == cfg.controller.max_tilt_deg

"""`gcs vehicle configure` against the onboard parameter store (gcs.onboard.params) over real
UDP: the whole diff → write → read back → persist chain, both integer encodings, a refused and
an unpersisted write reported as failure; and against the real stack — `gcs sim` and a
`gcs onboard run` process started by the launcher."""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import pytest
from helpers import Result, run_cli_inprocess

from gcs.clock import WallClock
from gcs.config import load_vehicle
from gcs.onboard.failsafe import Mode
from gcs.onboard.params import OnboardParams, param_file
from gcs.onboard.relay import GroundRelay
from gcs.onboard.targets import OdometryHover, TargetManager
from gcs.paramdefs import PARAMS

sys.path.insert(0, str(Path(__file__).parent))
from ground_fake import FakeFleet, FakeVehicle, free_udp_port

ROOT = Path(__file__).resolve().parents[2]
PX4 = ROOT / "hil_configs" / "vehicles" / "px4_1.toml"


def run(port: int, *args: str, wait: float = 1.0) -> Result:
    """The real CLI entry point in this process (helpers.run_cli_inprocess)."""
    return run_cli_inprocess(*args, "-c", f"udpin:127.0.0.1:{port}", "--wait", str(wait))


def wanted_toml(tmp_path: Path, sysid: int) -> Path:
    """px4_1.toml with other gains, limits, pattern, flow threshold and a follow target."""
    text = PX4.read_text().replace("../cameras/", str(ROOT / "hil_configs" / "cameras") + "/")
    text = text.replace("sysid = 2", f"sysid = {sysid}").replace("\nid = 2\n", "\nid = 5\n")
    text += """
[controller]
kp = 0.42
kd = 0.31
thrust_min = 0.9      # above the running thrust_max: only consistent with the next line
thrust_max = 0.95
[failsafe]
max_altitude_m = 4.5
detection_hold_s = 6.0   # above the running detection_land_s (5 s) until that one is written
detection_land_s = 9.0
[px4flow]
min_quality = 77
[onboard]
target = "pattern:3@2.0,0,0"
takeoff_height_m = 1.2
"""
    p = tmp_path / "wanted.toml"
    p.write_text(text)
    return p


class OnboardStandIn:
    """The onboard process's ground side only (GroundRelay + OnboardParams), polled in a thread."""

    def __init__(self, port: int, log_dir: Path, encoding: str = "cast") -> None:
        cfg = load_vehicle(PX4).model_copy(update={"sysid": 1})
        self.tm = TargetManager(OdometryHover())
        self.params = OnboardParams.open(cfg, self.tm, log_dir, encoding=encoding)
        self.relay = GroundRelay(
            f"udpout:127.0.0.1:{port}", 1, WallClock(), None, self.tm, params=self.params
        )
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.is_set():
            self.relay.heartbeat(Mode.TRACK)
            self.relay._next_hb = min(self.relay._next_hb, self.relay.clock.now() + 0.2)
            self.relay.poll()
            self.stop.wait(0.005)

    def __enter__(self) -> OnboardStandIn:
        self.th.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.th.join(2)
        self.relay.close()


def _autopilot(port: int) -> FakeFleet:
    ap = {p.name: (0.0, 9) for p in PARAMS if p.component == 1}
    return FakeFleet([FakeVehicle(1, ("127.0.0.1", port), params=ap, hb_period_s=0.2)])


@pytest.mark.timeout(60)
@pytest.mark.parametrize("encoding", ["cast", "bytewise"])
def test_configure_against_the_onboard_store(tmp_path, encoding):
    port = free_udp_port()
    toml = wanted_toml(tmp_path, 1)
    logs = tmp_path / "logs"
    with _autopilot(port), OnboardStandIn(port, logs, encoding) as ob:
        p = run(port, "vehicle", "configure", str(toml))
        assert p.returncode == 2 and "--yes" in p.stderr
        assert "CTL_KP" in p.stdout and "change" in p.stdout  # the diff, before any write
        assert ob.params.get("CTL_KP") == pytest.approx(load_vehicle(PX4).controller.kp)
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--json")
        assert p.returncode == 0, p.stderr
        doc = json.loads(p.stdout)
        assert doc["ok"] and doc["persisted"]
        states = {r["name"]: r["state"] for r in doc["parameters"]}
        assert all(s in ("applied", "verified") for s in states.values()), states
        for n in ("CTL_KP", "CTL_THR_MIN", "FS_DET_HOLD", "PAT_ID", "FLOW_MIN_Q", "FOLL_PAT_ID"):
            assert states[n] == "applied", n
        s = ob.params
        assert s.get("PAT_ID") == 5 and s.get("FLOW_MIN_Q") == 77 and s.get("FOLL_PAT_ID") == 3
        assert s.config.controller.thrust_min == pytest.approx(0.9)  # consistent in the end
        assert s.config.failsafe.detection_hold_s == pytest.approx(6.0)
        text = param_file(logs, "px4_1").read_text()  # persisted by PREFLIGHT_STORAGE
        assert "1\t191\tCTL_KP\t0.42" in text and "1\t191\tPAT_ID\t5\t6" in text
        # the ground read the integers in the encoding the store announced
        p = run(port, "params", "get", "PAT_ID", "FLOW_MIN_Q", "--sysid", "1", "--component",
                "191", "--json")  # fmt: skip
        assert p.returncode == 0, p.stderr
        got = json.loads(p.stdout)["vehicles"]["1"]
        assert got["PAT_ID"]["value"] == 5 and got["FLOW_MIN_Q"]["value"] == 77
        # again: nothing to change, every value verified
        p = run(port, "vehicle", "configure", str(toml), "--yes")
        assert p.returncode == 0 and "0 written" in p.stdout and "0 NOT applied" in p.stdout
    # a restarted onboard process starts from the stored values
    cfg = load_vehicle(PX4).model_copy(update={"sysid": 1})
    again = OnboardParams.open(cfg, TargetManager(OdometryHover()), logs)
    assert again.config.controller.kp == pytest.approx(0.42)
    assert again.config.pattern.id == 5 and again.config.px4flow.min_quality == 77


@pytest.mark.timeout(60)
def test_refused_and_unpersisted_writes_are_failures(tmp_path):
    port = free_udp_port()
    toml = wanted_toml(tmp_path, 1)
    logs = tmp_path / "logs"
    with _autopilot(port), OnboardStandIn(port, logs) as ob:
        real_check = ob.params.check

        def stricter(name, value):  # an onboard build with a tighter K_D limit
            if name == "CTL_KD" and value > 0.3:
                return value, "CTL_KD: above this build's limit 0.3"
            return real_check(name, value)

        ob.params.check = stricter
        p = run(port, "vehicle", "configure", str(toml), "--yes")
        assert p.returncode == 1
        err = p.stderr.replace("\n", " ")
        assert "not applied: CTL_KD = 0.31: vehicle kept" in err
        assert "configuration of vehicle 1 incomplete: 1 of" in err
        assert ob.params.get("CTL_KP") == pytest.approx(0.42)  # the rest did apply
        # storage broken (the file's place taken by a folder): written but NOT persisted
        ob.params.check = real_check
        path = param_file(logs, "px4_1")
        path.unlink()
        path.mkdir()
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--json")
        assert p.returncode == 1
        doc = json.loads(p.stdout)
        assert not doc["ok"] and not doc["persisted"]
        row = next(r for r in doc["parameters"] if r["name"] == "CTL_KD")
        assert row["state"] == "not persisted" and "PREFLIGHT_STORAGE" in row["why"]


@pytest.mark.timeout(90)
def test_configure_against_sim_and_onboard_process(tmp_path):
    """The real stack: `gcs sim` (component 1) and `gcs onboard run` (component 191)."""
    from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch

    port = free_udp_port()
    cfg = load_vehicle(PX4)
    spec = LaunchSpec(
        name="configure",
        vehicles=[VehicleLaunch(cfg, (0.0, 0.0, 0.0), target="hover")],
        ground_url=f"udpout:127.0.0.1:{port}",
        sim_gcs_port=port,
        duration_s=None,
    )
    toml = wanted_toml(tmp_path, cfg.sysid)
    with Launch(spec, run_dir=tmp_path / "run") as launch:
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--json", wait=3.0)
        assert p.returncode == 0, p.stderr
        doc = json.loads(p.stdout)
        assert doc["ok"] and doc["persisted"], doc
        rows = {r["name"]: r for r in doc["parameters"]}
        assert {r["component"] for r in rows.values()} == {1, 191}
        assert rows["CTL_KP"]["state"] == "applied" and rows["CTL_KP"]["got"] == pytest.approx(0.42)
        assert rows["MIS_TAKEOFF_ALT"]["state"] == "applied"  # the simulator's autopilot
        p = run(port, "params", "get", "CTL_KP", "PAT_ID", "--sysid", str(cfg.sysid),
                "--component", "191", "--json")  # fmt: skip
        got = json.loads(p.stdout)["vehicles"][str(cfg.sysid)]
        assert got["CTL_KP"]["value"] == pytest.approx(0.42) and got["PAT_ID"]["value"] == 5
        assert launch.onboards["px4_1"].poll() is None  # still flying
    stored = param_file(tmp_path / "run" / "px4_1", "px4_1").read_text()
    assert f"{cfg.sysid}\t191\tCTL_KP\t0.42" in stored and "FLOW_MIN_Q\t77" in stored
    assert launch.alive_pids() == []

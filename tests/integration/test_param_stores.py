"""Parameter stores that cannot lie (gcs.storage, gcs.onboard.params, the simulator's
ParamStore): a writer SIGKILLed from outside at random instants never leaves a corrupt store,
and the temporary files it leaves are removed when the store opens; a corrupt store is kept
aside as ``<file>.corrupt-<UTC time>``, reported on stderr and in STATUSTEXT, and only then
replaced by the defaults."""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mv

from gcs.config import load_vehicle
from gcs.onboard.params import OnboardParams, param_file
from gcs.onboard.targets import OdometryHover, TargetManager
from gcs.sim_vehicle.mavlink_vehicle import MavlinkVehicle, ParamStore, VehicleOptions
from gcs.sim_vehicle.world import World
from gcs.storage import temp_files

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
MK1 = ROOT / "hil_configs" / "vehicles" / "mk1.toml"

WRITER = r"""
import sys
from pathlib import Path
from gcs.config import load_vehicle
from gcs.onboard.params import OnboardParams
from gcs.onboard.targets import OdometryHover, TargetManager
from gcs.sim_vehicle.mavlink_vehicle import ParamStore

d = Path(sys.argv[1])
onboard = OnboardParams.open(load_vehicle(sys.argv[2]), TargetManager(OdometryHover()), d)
sim = ParamStore({"A": (0.0, 9), "B": (0, 6)}, d / "v1-sysid1.params.json")
sys.stdout.write("ready\n")
sys.stdout.flush()
i = 0
while True:  # as fast as it can: most SIGKILLs land inside a write
    i += 1
    onboard.set("CTL_KP", 0.1 + (i % 100) / 1000)
    onboard.save()
    sim.set("A", float(i))
    sim.save()
"""


def test_sigkill_during_writes_never_corrupts_and_leftovers_are_cleaned(tmp_path):
    rng = random.Random(7)
    cfg = load_vehicle(MK1)
    onboard_file = param_file(tmp_path, cfg.name)
    sim_file = tmp_path / "v1-sysid1.params.json"
    for _ in range(8):
        p = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path), str(MK1)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        )  # fmt: skip
        assert p.stdout is not None and p.stdout.readline() == "ready\n", p.stderr
        deadline = time.monotonic() + 30
        while not (onboard_file.exists() and sim_file.exists()):  # a first write of each
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.2))  # the fault's instant: anywhere in the write loop
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        # whatever the instant, each store is a whole file: the old or the new one
        check = OnboardParams(cfg, TargetManager(OdometryHover()), onboard_file)
        check.load()  # DataError if the file were torn
        assert 0.1 <= check.get("CTL_KP") <= 0.2
        json.loads(sim_file.read_text())
    # opening each store removes what interrupted writes left, nothing else
    onb = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert onb.corrupt is None and 0.1 <= onb.get("CTL_KP") <= 0.2
    sim = ParamStore({"A": (0.0, 9), "B": (0, 6)}, sim_file)
    assert sim.corrupt is None and sim.get("A") >= 1
    assert temp_files(onboard_file) == [] and temp_files(sim_file) == []
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted([onboard_file.name, sim_file.name])


def test_corrupt_onboard_store_is_kept_aside_and_reported(tmp_path, caplog):
    cfg = load_vehicle(MK1)
    path = param_file(tmp_path, cfg.name)
    path.write_text("1\t191\tCTL_KP\t0.9\n")  # 4 columns: malformed
    left = tmp_path / f".{path.name}.abcd1234"
    left.write_text("half a write")
    with caplog.at_level(logging.ERROR, logger="gcs.onboard.params"):
        s = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert s.corrupt is not None and "corrupt" not in path.name
    assert s.get("CTL_KP") == pytest.approx(cfg.controller.kp)  # the defaults, only now
    kept = [f for f in tmp_path.iterdir() if ".corrupt-" in f.name]
    assert len(kept) == 1 and kept[0].read_text() == "1\t191\tCTL_KP\t0.9\n"
    assert not path.exists() and not left.exists()
    assert any("parameter store corrupt" in r.message and str(path) in r.message
               for r in caplog.records)  # fmt: skip
    s.save()  # the next save writes a new store; the evidence stays
    assert path.exists() and kept[0].exists()


def test_corrupt_sim_store_is_kept_aside_and_sent_as_statustext(tmp_path, caplog):
    store = tmp_path / "v1-sysid1.params.json"
    store.write_text('{"MPC_XY_VEL_MAX": 3.0,')  # truncated JSON
    w = World.simple(1)
    sent: list[bytes] = []
    with caplog.at_level(logging.ERROR, logger="gcs.sim_vehicle.px4_params"):
        v = MavlinkVehicle(
            w, 0, VehicleOptions(sysid=1, param_file=store), lambda d, a: sent.append(d),
            [("127.0.0.1", 14550)],
        )  # fmt: skip
    assert v.params.corrupt is not None and "invalid JSON" in v.params.corrupt
    assert any("parameter store corrupt" in r.message for r in caplog.records)
    [kept] = [f for f in tmp_path.iterdir() if ".corrupt-" in f.name]
    assert kept.read_text() == '{"MPC_XY_VEL_MAX": 3.0,' and not store.exists()
    for _ in range(20):
        w.step()
        v.tick()
    texts = [
        m.text
        for d in sent
        for m in mv.MAVLink(None).parse_buffer(d) or []
        if m.get_type() == "STATUSTEXT"
    ]
    assert any("corrupt" in t for t in texts), texts


def test_unreadable_store_in_place_is_reported_not_moved(tmp_path):
    cfg = load_vehicle(MK1)
    path = param_file(tmp_path, cfg.name)
    path.mkdir()  # not a regular file: reported, left alone (nothing to keep aside)
    s = OnboardParams.open(cfg, TargetManager(OdometryHover()), tmp_path)
    assert s.corrupt is not None and "not a regular file" in s.corrupt
    assert path.is_dir() and not [f for f in tmp_path.iterdir() if ".corrupt-" in f.name]
    assert os.listdir(tmp_path) == [path.name]


@pytest.mark.timeout(180)
def test_onboard_process_reports_a_corrupt_store_on_stderr_and_statustext(tmp_path):
    """The real `gcs onboard run` process (launched with `gcs sim`): its stored parameter file
    is torn; it starts on the vehicle file's values, keeps the file aside, says so on stderr
    and sends the STATUSTEXT to the ground."""
    from pymavlink import mavutil

    from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch, free_port

    cfg = load_vehicle(ROOT / "hil_configs" / "vehicles" / "px4_1.toml")
    run_dir = tmp_path / "run"
    store = param_file(run_dir / cfg.name, cfg.name)
    store.parent.mkdir(parents=True)
    store.write_text("1\t191\tCTL_KP\n")  # torn line
    port = free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    spec = LaunchSpec(
        name="corrupt-store",
        vehicles=[VehicleLaunch(cfg, (0.0, 0.0, 0.0), target="hover")],
        ground_url=f"udpout:127.0.0.1:{port}",
        sim_gcs_port=0,  # only the onboard process talks to this ground port
        duration_s=None,
    )
    texts: list[str] = []
    seen, stop = threading.Event(), threading.Event()

    def listen() -> None:  # from before the launch: the text is sent once, at start
        while not stop.is_set():
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcComponent() == 191:
                texts.append(m.text)
                if "corrupt" in m.text:
                    seen.set()

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    try:
        with Launch(spec, run_dir=run_dir) as launch:
            seen.wait(60)  # a bound for a loaded machine
            err = launch.onboards[cfg.name].stderr_tail(20000)
    finally:
        stop.set()
        th.join(5)
        gcs.close()
    assert any("params: stored file corrupt" in t for t in texts), texts
    assert "parameter store corrupt" in err and str(store) in err
    kept = [f for f in store.parent.iterdir() if ".corrupt-" in f.name]
    assert len(kept) == 1 and kept[0].read_text() == "1\t191\tCTL_KP\n"

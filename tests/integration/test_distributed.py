"""Distribution: the simulator, one onboard process and the ground side on
three separate "hosts" — network namespaces joined by veth pairs to a bridge in a fourth — and
a short hover over the real protocols between them.

Hosts (10.77.0.0/24, private, only inside the test's own namespaces)::

    sim 10.77.0.1   gcs sim: MAVLink board on UDP 14580 (answers whoever writes), camera on
                    TCP 15760, a static pattern (ID 0) 2.6 m ahead of the vehicle
    onb 10.77.0.2   gcs onboard run: board udpout:10.77.0.1:14580, camera
                    sim://10.77.0.1:15760, ground udpout:10.77.0.3:14550
    gnd 10.77.0.3   gcs status (autopilot: udpout:10.77.0.1:14580; onboard: udpin 14550), a
                    GroundStation watch until the onboard tracks the pattern, gcs land
                    --component 191

Everything (namespaces, veths, bridge, processes) is created by the test and removed in a
finally block; skipped with the reason where namespaces cannot be created (not root, no ``ip``,
no permission).  Bounded: every step has a timeout; the test as a whole 150 s.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
NET = "10.77.0"
HOSTS = {"sim": f"{NET}.1", "onb": f"{NET}.2", "gnd": f"{NET}.3"}
ENV = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", "TERM": "dumb", "PYTHONUNBUFFERED": "1"}

pytestmark = [pytest.mark.netns, pytest.mark.timeout(150)]


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


def _check(p: subprocess.CompletedProcess, what: str) -> None:
    if p.returncode != 0:
        raise RuntimeError(f"{what}: {p.stderr.strip()}")


class Netns:
    """Four namespaces (hub with a bridge + sim/onb/gnd hosts), removed on exit."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.ns = {r: f"gcst{tag}{r}" for r in ("hub", *HOSTS)}
        self.tag = tag
        self.created: list[str] = []

    def __enter__(self) -> Netns:
        try:
            for ns in self.ns.values():
                _check(_ip("netns", "add", ns), f"ip netns add {ns}")
                self.created.append(ns)
            hub = self.ns["hub"]
            _check(_ip("-n", hub, "link", "add", "br0", "type", "bridge"), "bridge")
            _check(_ip("-n", hub, "link", "set", "br0", "up"), "bridge up")
            for role, addr in HOSTS.items():
                ns, port, dev = self.ns[role], f"b{self.tag}{role}", "eth0"
                _check(_ip("-n", hub, "link", "add", port, "type", "veth", "peer", "name", dev,
                           "netns", ns), f"veth {role}")  # fmt: skip
                _check(_ip("-n", hub, "link", "set", port, "master", "br0", "up"), "port up")
                _check(_ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev), f"addr {role}")
                _check(_ip("-n", ns, "link", "set", dev, "up"), f"{role} up")
                _check(_ip("-n", ns, "link", "set", "lo", "up"), f"{role} lo")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in reversed(self.created):  # deleting a namespace removes its veth ends too
            pids = _ip("netns", "pids", ns).stdout.split()
            for pid in pids:  # only processes of this test can be in these namespaces
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            _ip("netns", "del", ns)
        self.created.clear()

    def argv(self, role: str, *cmd: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[role], *cmd]


def _skip_reason() -> str | None:
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "creating network namespaces (ip netns add) needs root"
    probe = f"gcstprobe{os.getpid()}"
    p = _ip("netns", "add", probe)
    if p.returncode != 0:
        return f"ip netns add not allowed here: {p.stderr.strip()}"
    _ip("netns", "del", probe)
    return None


def _configs(tmp: Path) -> tuple[Path, Path]:
    """(scenario for the sim host, vehicle file for the onboard host)."""
    from gcs.config import BoardProtocol, load_vehicle
    from gcs.experiments.launch import vehicle_dict, write_toml

    base = load_vehicle(ROOT / "hil_configs" / "vehicles" / "mk1.toml")
    sim, gnd = HOSTS["sim"], HOSTS["gnd"]
    cfg = base.model_copy(
        update={
            "name": "mav1",
            "sysid": 1,
            "board": base.board.model_copy(
                update={"protocol": BoardProtocol.MAVLINK, "url": f"udpout:{sim}:14580"}
            ),
            "px4flow": base.px4flow.model_copy(update={"url": ""}),
            "camera": base.camera.model_copy(
                update={
                    "source": f"sim://{sim}:15760",
                    "calibration": ROOT / "hil_configs" / "cameras" / "caspa_640x480.yaml",
                    "fps": 30.0,
                }
            ),
            "pattern": base.pattern.model_copy(
                update={"id": 13, "facing": "backward", "position_m": (0.0, 0.0, -0.25)}
            ),
            "ground": base.ground.model_copy(update={"url": f"udpout:{gnd}:14550"}),
            "onboard": base.onboard.model_copy(
                update={"target": "pattern:0@2.5,0,0", "log_dir": tmp / "onb"}
            ),
        }
    )
    vpath = tmp / "mav1.toml"
    write_toml(vpath, vehicle_dict(cfg))
    scen = tmp / "scenario.toml"
    write_toml(scen, {
        "name": "distributed", "duration_s": 120.0, "seed": 1,
        "vehicles": [{"config": str(vpath), "initial_position_m": [0.0, 0.0, 0.0]}],
        "world": {"static_patterns": [{"id": 0, "position_m": [2.6, 0.0, -1.5],
                                       "yaw_deg": 180.0}]},
    })  # fmt: skip
    return scen, vpath


WATCH = r"""
import json, sys, time
from gcs.links.ground import GroundStation
deadline = time.monotonic() + float(sys.argv[1])
with GroundStation(["udpin:0.0.0.0:14550", "udpout:SIM_HOST:14580"], keys={}) as gs:
    steady = None
    while time.monotonic() < deadline:
        st = gs.vehicles().get(1)
        ok = (st is not None and 191 in st.components and 0 in st.neighbours
              and (st.altitude_m or 0) > 1.2)
        if ok and steady is None:
            steady = time.monotonic()
        if not ok:
            steady = None
        if steady is not None and time.monotonic() - steady > 3.0:
            break
        time.sleep(0.2)
    st = gs.vehicles().get(1)
    print(json.dumps({"steady": steady is not None, "state": st.as_dict() if st else None,
                      "address": st.address if st else None}))
""".replace("SIM_HOST", HOSTS["sim"])


def _stop(p: subprocess.Popen, sig: int = signal.SIGINT, grace: float = 8.0) -> None:
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, sig)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def test_sim_onboard_ground_on_separate_hosts(tmp_path):
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    scen, vpath = _configs(tmp_path)
    procs: list[subprocess.Popen] = []
    with Netns() as net:
        try:

            def start(role: str, *args: str, log: str) -> subprocess.Popen:
                p = subprocess.Popen(
                    net.argv(role, PY, "-m", "gcs.cli.main", *args), cwd=ROOT, env=ENV,
                    stdout=(tmp_path / f"{log}.out").open("w"),
                    stderr=(tmp_path / f"{log}.log").open("w"), start_new_session=True,
                )  # fmt: skip
                procs.append(p)
                return p

            def ground(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
                p = subprocess.run(net.argv("gnd", PY, *args), cwd=ROOT, env=ENV, timeout=timeout,
                                   capture_output=True, text=True)  # fmt: skip
                assert "Traceback" not in p.stderr, p.stderr[-2000:]
                return p

            sim = start("sim", "sim", str(scen), "--host", "0.0.0.0", "--bind-port", "14580",
                        "--api-port", "0", "--gcs-port", "0", "--camera-port", "15760",
                        "--truth-log", str(tmp_path / "truth.csv"), log="sim")  # fmt: skip
            # the ground finds the simulated autopilot on the other host (it writes first)
            p = ground("-m", "gcs.cli.main", "status", "--json", "--expect", "1", "--wait", "40",
                       "-c", f"udpout:{HOSTS['sim']}:14580")  # fmt: skip
            assert p.returncode == 0, p.stderr + (tmp_path / "sim.log").read_text()[-1500:]
            row = json.loads(p.stdout)["vehicles"][0]
            assert row["sysid"] == 1 and row["autopilot"] == 12
            onb = start("onb", "onboard", "run", "--vehicle", str(vpath), "--duration", "90",
                        "--json", log="onboard")  # fmt: skip
            # the onboard (its own host) flies on the sim's camera and board; the ground hears
            # both components and sees the static pattern through the onboard's reports
            p = ground("-c", WATCH, "70", timeout=80)
            assert p.returncode == 0, p.stderr
            watch = json.loads(p.stdout)
            log = (tmp_path / "onboard.log").read_text()[-1500:]
            assert watch["steady"], (watch, log)
            st = watch["state"]
            assert st["components"] == [1, 191] and st["neighbours"] == [0]
            assert 1.2 < st["altitude_m"] < 1.9 and st["detections_per_s"] > 10
            # heard across the bridge, from the other hosts (never a loopback address)
            assert watch["address"].split(":")[0] in (HOSTS["sim"], HOSTS["onb"])
            # land through the onboard computer, from the ground host
            p = ground("-m", "gcs.cli.main", "land", "--sysid", "1", "--component", "191",
                       "--json", "-c", "udpin:0.0.0.0:14550", "--wait", "3")  # fmt: skip
            assert p.returncode == 0, p.stderr
            assert json.loads(p.stdout)["results"][0]["result"] == "ACCEPTED"
            onb.wait(30)  # it exits by itself once landed
            summ = json.loads((tmp_path / "onboard.out").read_text().strip().splitlines()[-1])
            assert summ["final_mode"] == "landed" and summ["frames"] > 150
            assert sim.poll() is None
        finally:
            for p in reversed(procs):
                _stop(p)
    assert all(p.poll() is not None for p in procs)
    assert not any(ns in _ip("netns", "list").stdout for ns in net.ns.values())

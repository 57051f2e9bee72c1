"""The ground CLI (status, vehicle list/configure, commands, params, mission, keys) as a
subprocess against pymavlink stand-in vehicles on loopback: success and failure paths, one
clear error line, non-zero exits, per-vehicle reports with --all."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from ground_fake import FakeFleet, FakeVehicle, default_params, free_udp_port
from helpers import Result, run_cli_inprocess

from gcs.paramdefs import PARAMS

pytestmark = pytest.mark.timeout(90)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _keys_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("GCS_KEYS_DIR", str(tmp_path / "keys"))
    monkeypatch.delenv("GCS_CONNECT", raising=False)


def run(port: int, *args: str, wait: float | None = 0.6) -> Result:
    """The real CLI entry point in this process (helpers.run_cli_inprocess) against the
    stand-in vehicles on ``port`` (they run in threads, the sockets are real)."""
    argv = [*args, "-c", f"udpin:127.0.0.1:{port}"]
    if wait is not None:
        argv += ["--wait", str(wait)]
    return run_cli_inprocess(*argv)


def run_plain(*args: str):
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", *args],
        capture_output=True, text=True, timeout=30, cwd=ROOT, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert "Traceback" not in p.stderr, p.stderr
    return p


def errors(p) -> list[str]:
    return [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]


def mk(n: int, port: int, **kw) -> FakeFleet:
    kw.setdefault("hb_period_s", 0.2)
    return FakeFleet([FakeVehicle(s, ("127.0.0.1", port), **kw) for s in range(1, n + 1)])


# ---- status / vehicle list


def test_status_json_and_table():
    port = free_udp_port()
    with mk(2, port, landing_targets=(5, 255)):
        p = run(port, "status", "--json", "--expect", "2", wait=3)
        assert p.returncode == 0, p.stderr
        doc = json.loads(p.stdout)
        rows = {r["sysid"]: r for r in doc["vehicles"]}
        assert set(rows) == {1, 2}
        assert rows[1]["battery_v"] == pytest.approx(11.8)
        assert rows[1]["altitude_m"] == pytest.approx(1.5)
        assert rows[2]["neighbours"] == [5] and not rows[2]["stale"]
        assert rows[2]["unread_ids"] > 0 and 255 not in rows[1]["neighbours"]
        p = run(port, "status", "--expect", "2", wait=3)
        assert p.returncode == 0 and "2 vehicle(s)" in p.stdout
        assert "5,?" in p.stdout and "255" not in p.stdout
        p = run(port, "vehicle", "list", wait=0.8)
        assert p.returncode == 0
        assert "quadrotor" in p.stdout and "127.0.0.1" in p.stdout


def test_status_nothing_answers_and_wrong_sysid():
    port = free_udp_port()
    p = run(port, "status", wait=0.5)
    assert p.returncode == 1 and p.stdout == ""  # no empty table after the error
    assert errors(p) == [f"error: no vehicle answered within 0.5 s on udpin:127.0.0.1:{port}"]
    for cmd in (["vehicle", "list"], ["params", "list", "--sysid", "1"]):
        p = run(port, *cmd, wait=0.3)
        assert p.returncode == 1 and p.stdout.strip() == "", cmd
    with mk(1, port):
        p = run(port, "status", "--sysid", "7", wait=0.6)
        assert p.returncode == 1
        [e] = errors(p)
        assert "nothing heard from vehicle 7" in e and "heard: 1" in e


def test_status_watch_marks_stale_rows():
    port = free_udp_port()
    with mk(2, port) as f:
        env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", "TERM": "dumb"}
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", "status", "--watch", "--duration", "5",
             "-c", f"udpin:127.0.0.1:{port}"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
        )  # fmt: skip

        def silence_when_seen() -> None:  # the station greets vehicles it has heard
            end = time.monotonic() + 10
            while "HEARTBEAT" not in f[2].received and time.monotonic() < end:
                time.sleep(0.05)
            f[2].drop_out = 1.0

        threading.Thread(target=silence_when_seen, daemon=True).start()
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        # stdout is a pipe: one line per vehicle per second, the last of each tells its state
        lines = {ln.split("sysid=")[1].split()[0]: ln for ln in out.splitlines() if "sysid=" in ln}
        assert "STALE" in lines["2"] and "STALE" not in lines["1"]
        assert all(len(ln) <= 200 for ln in out.splitlines())


# ---- commands


def test_arm_all_and_refused_and_timeout():
    port = free_udp_port()
    vs = [
        FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2),
        FakeVehicle(2, ("127.0.0.1", port), hb_period_s=0.2, refuse={400: 2}),
        FakeVehicle(3, ("127.0.0.1", port), hb_period_s=0.2, silent_commands=True),
    ]
    with FakeFleet(vs) as f:
        p = run(port, "arm", "--all", "--json", "--timeout", "0.2", "--retries", "2")
        assert p.returncode == 1
        res = {r["sysid"]: r for r in json.loads(p.stdout)["results"]}
        assert res[1]["ok"] and f[1].armed
        assert res[2]["result"] == "DENIED" and not res[2]["ok"]
        assert res[3]["result"] == "NO_ACK" and res[3]["attempts"] == 3
        assert errors(p) == [
            "error: arm failed on vehicle 2: refused: DENIED; vehicle 3: no COMMAND_ACK after 3 "
            "attempts (0.2 s each)"
        ]
        p = run(port, "disarm", "--sysid", "1")
        assert p.returncode == 0 and not f[1].armed and "ACCEPTED" in p.stdout
        p = run(port, "hold", wait=0.6)  # several vehicles, none named
        assert p.returncode == 2 and "several vehicles answer (" in errors(p)[0]
        p = run(port, "estop", "--sysid", "1", "--sysid", "9", wait=0.6)
        assert p.returncode == 1
        assert "NOT_HEARD" in p.stdout and "not heard within 0.6 s" in p.stdout
        [e] = errors(p)
        assert e.startswith("error: estop failed on vehicle 9: not heard within 0.6 s on udpin:")
        p = run(port, "arm", "--sysid", "9", wait=0.3)  # the reason, and no table of one failure
        assert p.returncode == 1 and p.stdout == ""
        assert errors(p)[0].startswith("error: arm failed on vehicle 9: not heard within 0.3 s")
        assert f[1].commands[-1][1] == 400


def test_takeoff_land_all_success():
    port = free_udp_port()
    with mk(3, port) as f:
        for cmd in ("takeoff", "land"):
            p = run(port, cmd, "--all", "--json")
            assert p.returncode == 0, p.stderr
            doc = json.loads(p.stdout)
            assert [r["ok"] for r in doc["results"]] == [True] * 3
            assert doc["spread_ms"] < 100
        assert all(f[s].commands[-1][1] == 21 for s in (1, 2, 3))
        assert [c[1] for c in f[1].commands if c[1] in (21, 22)] == [22, 21]
    # land through the onboard computer (component 191): the autopilot gets nothing
    fakes = [FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2),
             FakeVehicle(1, ("127.0.0.1", port), compid=191, hb_period_s=0.2)]  # fmt: skip
    with FakeFleet(fakes) as f:
        p = run(port, "land", "--sysid", "1", "--component", "191", "--json")
        assert p.returncode == 0, p.stderr
        assert [c[1] for c in f[(1, 191)].commands] == [21] and f[(1, 1)].commands == []


def test_unreachable_link_is_one_line():
    p = run(1, "arm", "--sysid", "1", "--wait", "0.3", wait=None)
    assert p.returncode == 1
    assert len(errors(p)) == 1
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "arm", "-c", "bogus://x"],
        capture_output=True, text=True, timeout=30, cwd=ROOT,
    )  # fmt: skip
    assert p.returncode == 2 and "unknown connection string" in p.stderr
    assert "Traceback" not in p.stderr


# ---- params


def test_params_list_get_set_save_diff_load(tmp_path):
    port = free_udp_port()
    with mk(2, port, params=default_params(100)) as f:
        p = run(port, "params", "list", "--all", "--json")
        assert p.returncode == 0, p.stderr
        doc = json.loads(p.stdout)["vehicles"]
        assert len(doc["1"]) == 107 and doc["2"]["SYS_AUTOSTART"] == {
            "value": 4001,
            "type": "INT32",
        }
        p = run(port, "params", "get", "CTL_KP", "NOPE", "--sysid", "1", "--retries", "1",
                "--timeout", "0.1")  # fmt: skip
        assert p.returncode == 1 and "CTL_KP" in p.stdout
        assert errors(p) == [
            "error: vehicle 1: no parameter 'NOPE' (no PARAM_VALUE after 2 requests)"
        ]
        p = run(port, "params", "set", "CTL_KP", "0.55", "--all", "--persist")
        assert p.returncode == 0, p.stderr
        assert f[1].params["CTL_KP"][0] == pytest.approx(0.55) and f[2].stored == 1
        saved = tmp_path / "all.params"
        p = run(port, "params", "save", str(saved), "--all")
        assert p.returncode == 0 and saved.read_text().count("\tCTL_KP\t") == 2
        p = run(port, "params", "diff", str(saved), "--all")
        assert p.returncode == 0 and p.stdout == f"{saved}: no differences on vehicle 1, 2\n"
        p = run(port, "params", "list", "CTL_*", "--sysid", "1")  # within 80 columns, no box
        assert p.returncode == 0 and "CTL_KP" in p.stdout and "│" not in p.stdout
        assert max(map(len, p.stdout.splitlines())) <= 80
        f[2].params["CTL_KI"] = (0.9, 9)
        p = run(port, "params", "diff", str(saved), "--all", "--json")
        assert p.returncode == 1
        [d] = json.loads(p.stdout)["differences"]
        assert (d["sysid"], d["name"], d["vehicle"]) == (2, "CTL_KI", pytest.approx(0.9))
        p = run(port, "params", "load", str(saved), "--all")
        assert p.returncode == 0, p.stderr
        assert f[2].params["CTL_KI"][0] == pytest.approx(0.03)
        bad = tmp_path / "bad.params"
        bad.write_text("1\t1\tCTL_KP\tabc\t9\n")
        p = run(port, "params", "load", str(bad), "--all")
        assert p.returncode == 2
        assert errors(p) == [f"error: {bad}:1: CTL_KP: value must be a number, got 'abc'"]


def test_params_set_refused_is_failure():
    port = free_udp_port()
    with FakeFleet([
        FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2),
        FakeVehicle(2, ("127.0.0.1", port), hb_period_s=0.2, clamp={"CTL_KP": 0.3}),
    ]):  # fmt: skip
        p = run(port, "params", "set", "CTL_KP", "0.7", "--all")
        assert p.returncode == 1
        assert "NOT APPLIED" in p.stdout and "applied" in p.stdout
        [e] = errors(p)
        assert e.startswith("error: vehicle 2: 1 of 1 not applied: CTL_KP")


# ---- missions

WPL = "QGC WPL 110\n0\t1\t1\t22\t0\t0\t0\t0\t0\t0\t-1.5\t1\n1\t0\t1\t16\t0\t0\t0\t0\t2.5\t1\t-1.5\t1\n"


def test_mission_upload_download_clear(tmp_path):
    port = free_udp_port()
    wpl = tmp_path / "m.waypoints"
    wpl.write_text(WPL)
    with mk(2, port, drop_out=0.1, seed=2) as f:
        p = run(port, "mission", "upload", str(wpl), "--all", "--timeout", "0.2",
                "--retries", "10")  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert [len(f[s].mission) for s in (1, 2)] == [2, 2]
        out = tmp_path / "v{sysid}.waypoints"
        p = run(port, "mission", "download", "--all", "-o", str(out), "--timeout", "0.2",
                "--retries", "10")  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert (tmp_path / "v2.waypoints").read_text() == WPL.replace(
            "\t0\t", "\t0.000000\t"
        ).replace("\t0\t0\t0\t0\t", "\t0.000000\t0.000000\t0.000000\t0.000000\t") or (
            tmp_path / "v2.waypoints"
        ).read_text().startswith("QGC WPL 110")
        from gcs.links.missions import parse_wpl

        got = parse_wpl((tmp_path / "v2.waypoints").read_text())
        assert all(a.same_as(b) for a, b in zip(parse_wpl(WPL), got, strict=True))
        plan = tmp_path / "plan.json"
        plan.write_text(json.dumps({"vehicles": [
            {"sysid": 1, "waypoints": [[1, 0, -1]]},
            {"sysid": 2, "waypoints": [[2, 0, -1], [3, 0, -1], [4, 0, -1]]},
        ]}))  # fmt: skip
        p = run(port, "mission", "upload", str(plan), "--timeout", "0.2", "--retries", "10")
        assert p.returncode == 0, p.stderr
        assert [len(f[s].mission) for s in (1, 2)] == [1, 3]
        p = run(port, "mission", "clear", "--all", "--timeout", "0.2", "--retries", "10")
        assert p.returncode == 0 and f[1].mission == [] and f[2].mission == []


def test_mission_bad_files_and_failures(tmp_path):
    port = free_udp_port()
    bad = tmp_path / "bad.waypoints"
    bad.write_text(WPL + "2\t0\t1\t16\t0\t0\t0\n")
    p = run(port, "mission", "upload", str(bad), "--sysid", "1", wait=0.3)
    assert p.returncode == 2
    assert errors(p) == [f"error: {bad}:4: expected 12 fields, got 7"]
    plan = tmp_path / "p.json"
    plan.write_text('{"vehicles": [{"sysid": 4, "waypoints": [[0,0,-1]]}]}')
    p = run(port, "mission", "upload", str(plan), "--sysid", "1", wait=0.3)
    assert p.returncode == 2 and "has no mission for vehicle 1" in errors(p)[0]
    good = tmp_path / "g.waypoints"
    good.write_text(WPL)
    with FakeFleet([
        FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2),
        FakeVehicle(2, ("127.0.0.1", port), hb_period_s=0.2, drop_in=1.0),
    ]):  # fmt: skip
        p = run(port, "mission", "upload", str(good), "--all", "--timeout", "0.1",
                "--retries", "2")  # fmt: skip
        assert p.returncode == 1
        assert "ok 2 items" in p.stdout and "FAILED" in p.stdout
        [e] = errors(p)
        assert e.startswith("error: vehicle 2: mission upload timed out after MISSION_COUNT")


# ---- keys


def test_keys_generate_install_and_signed_traffic(tmp_path):
    port = free_udp_port()
    keys = tmp_path / "keys"
    env_keys = ["--keys", str(keys)]
    p = run_plain("keys", "generate", "--sysid", "1", "--sysid", "2", *env_keys)
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE(os.stat(keys / "1.key").st_mode) == 0o600
    p = run_plain("keys", "generate", "--sysid", "1", *env_keys)
    assert p.returncode == 2 and "exists" in errors(p)[0]
    vs = [
        FakeVehicle(1, ("127.0.0.1", port), hb_period_s=0.2),
        FakeVehicle(2, ("127.0.0.1", port), hb_period_s=0.2, supports_signing=False),
    ]
    with FakeFleet(vs) as f:
        # before install: the keyed vehicles' unsigned traffic is ignored
        p = run(port, "status", "--sysid", "1", *env_keys, wait=0.6)
        assert p.returncode == 1 and "unsigned" in errors(p)[0]
        p = run(port, "keys", "install", "--all", *env_keys, "--timeout", "0.4", "--retries", "1")
        assert p.returncode == 1
        assert "vehicle 1: signing key installed and confirmed" in p.stdout
        [e] = errors(p)
        assert e.startswith("error: vehicle 2: no heartbeat signed with the new key")
        assert f[1].key == (keys / "1.key").read_bytes()
        p = run(port, "arm", "--sysid", "1", *env_keys)
        assert p.returncode == 0 and f[1].armed
        p = run(port, "arm", "--sysid", "1", "--keys", str(tmp_path / "none"), "--retries", "1",
                "--timeout", "0.2")  # fmt: skip
        assert p.returncode == 1 and f[1].rejected_unsigned > 0


# ---- vehicle configure


def _config_fakes(port: int, **onboard_kw):
    ap_names = {p.name for p in PARAMS if p.component == 1}
    ap = {n: (0.0, 9) for n in ap_names}
    ob = {p.name: (0.0 if p.type == 9 else 0, p.type) for p in PARAMS if p.component == 191}
    return FakeFleet([
        FakeVehicle(1, ("127.0.0.1", port), params=ap, hb_period_s=0.2),
        FakeVehicle(1, ("127.0.0.1", port), compid=191, params=ob, hb_period_s=0.2, **onboard_kw),
    ])  # fmt: skip


def test_configure_writes_verifies_persists(tmp_path):
    port = free_udp_port()
    toml = ROOT / "hil_configs" / "vehicles" / "mk1.toml"
    with _config_fakes(port) as f:
        p = run(port, "vehicle", "configure", str(toml), wait=1.0)
        assert p.returncode == 2 and "--yes" in errors(p)[0]
        assert f[(1, 191)].params["CTL_KP"][0] == 0.0  # nothing written
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--json", wait=1.0)
        assert p.returncode == 0, p.stderr
        doc = json.loads(p.stdout)
        assert doc["ok"] and doc["persisted"]
        ob, ap = f[(1, 191)], f[(1, 1)]
        assert ob.params["CTL_KP"][0] == pytest.approx(0.30)
        assert ob.params["PAT_ID"][0] == 1 and ob.params["FS_ALT_MAX"][0] == pytest.approx(6.0)
        assert ap.params["MIS_TAKEOFF_ALT"][0] == pytest.approx(1.5)
        assert ob.stored == 1 and ap.stored == 1
        assert "FOLL_PAT_ID" not in {x["name"] for x in doc["parameters"]}  # target is hover
        # again: nothing to change, all verified
        p = run(port, "vehicle", "configure", str(toml), "--yes", wait=1.0)
        assert p.returncode == 0 and "0 written" in p.stdout and "0 NOT applied" in p.stdout


def test_configure_partial_write_is_failure(tmp_path):
    port = free_udp_port()
    toml = ROOT / "hil_configs" / "vehicles" / "mk1.toml"
    with _config_fakes(port, clamp={"CTL_KD": 0.1}):
        p = run(port, "vehicle", "configure", str(toml), "--yes", wait=1.0)
        assert p.returncode == 1
        assert "not applied: CTL_KD = 0.35: vehicle kept 0.1" in p.stderr.replace("\n", " ")
        assert "configuration of vehicle 1 incomplete: 1 of" in errors(p)[0]
    ap = {p.name: (0.0, 9) for p in PARAMS if p.component == 1}
    with FakeFleet([FakeVehicle(1, ("127.0.0.1", port), params=ap, hb_period_s=0.2)]) as f:
        # no onboard process: one line with the fix, and nothing written to the autopilot
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--no-persist", wait=1.0)
        assert p.returncode == 1 and p.stdout == ""
        [e] = errors(p)
        assert "component 191: no PARAM_VALUE" in e and "not running" in e
        assert "--skip-missing" in e and "not applied:" not in p.stderr
        assert f[1].params["MIS_TAKEOFF_ALT"][0] == 0.0
        p = run(port, "vehicle", "configure", str(toml), "--yes", "--skip-missing", wait=1.0)
        assert p.returncode == 0, p.stderr
        assert f[1].params["MIS_TAKEOFF_ALT"][0] == pytest.approx(1.5)
        assert "skipped" in p.stdout
    p = run(port, "vehicle", "configure", str(tmp_path / "none.toml"), "--yes", wait=0.3)
    assert p.returncode == 2 and "file not found" in p.stderr

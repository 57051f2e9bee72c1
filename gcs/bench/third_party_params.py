"""Parameter fetch of every simulated vehicle by the ground station, MAVSDK and MAVProxy.

One ``gcs sim --vehicles N`` process.  The ground station downloads all vehicles at once over
the shared ground port (:meth:`gcs.links.ground.GroundStation.param_list_many`); MAVSDK
(``Param.get_all_params``) and MAVProxy (its start-up download, the ``mav.parm`` it saves) fetch
one vehicle after the other on each vehicle's own API port.  Each client's time is wall time
for all N vehicles (MAVSDK's includes connecting to each vehicle, MAVProxy's the start of one
MAVProxy process per vehicle); ``equal`` is whether every client's names and values equal the
ground's (values to float32 precision).

MAVProxy runs from a virtual environment of its own (:data:`MAVPROXY_VENV`; MAVProxy pulls in
opencv-python, so it never enters the project's environment), built on first use with pip when
the package index is reachable; otherwise its case is reported skipped with the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

MAVPROXY_VERSION = "1.8.75"
MAVPROXY_VENV = (
    Path(os.environ.get("GCS_TEST_CACHE", Path.home() / ".cache" / "gcs-test")) / "mavproxy"
)
FETCH_TIMEOUT_S = 60.0


def same_values(theirs: dict[str, float], ours: dict[str, float]) -> bool:
    """Same names, and every value equal to float32 precision (a REAL32 travels as float32)."""
    return theirs.keys() == ours.keys() and all(
        math.isclose(float(theirs[n]), float(v), rel_tol=1e-6) for n, v in ours.items()
    )


def mavproxy_exe() -> tuple[Path | None, str]:
    """(MAVProxy's executable, "") — building its venv if needed — or (None, why not)."""
    exe = MAVPROXY_VENV / "bin" / "mavproxy.py"
    if exe.exists():
        return exe, ""
    try:
        MAVPROXY_VENV.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "venv", str(MAVPROXY_VENV)], check=True,
                       capture_output=True, timeout=120)  # fmt: skip
        p = subprocess.run(
            [str(MAVPROXY_VENV / "bin" / "pip"), "install", "-q", f"MAVProxy=={MAVPROXY_VERSION}"],
            capture_output=True, text=True, timeout=900,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"cannot build MAVProxy's venv: {e}"
    if p.returncode != 0 or not exe.exists():
        return None, f"MAVProxy {MAVPROXY_VERSION} not installable: {p.stderr.strip()[-200:]}"
    return exe, ""


def _mavproxy_fetch(exe: Path, port: int, workdir: Path) -> dict[str, float]:
    """MAVProxy's start-up parameter download from the vehicle sending to ``port``."""
    proc = subprocess.Popen(
        [str(exe), f"--master=udpin:127.0.0.1:{port}", "--nowait", f"--state-basedir={workdir}"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=workdir, bufsize=1,
    )  # fmt: skip
    saved: list[str] = []
    done = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            m = re.search(r"Saved \d+ parameters to (\S+)", line)
            if m is not None:
                saved.append(m.group(1))
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        done.wait(FETCH_TIMEOUT_S)
    finally:
        with contextlib.suppress(OSError, ValueError):
            assert proc.stdin is not None
            proc.stdin.write("exit\n")
            proc.stdin.flush()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    if not saved:
        raise RuntimeError(f"MAVProxy saved no parameters from port {port}")
    rows = (ln.split()[:2] for ln in Path(saved[0]).read_text().splitlines() if ln.strip())
    return {n: float(v) for n, v in rows}


async def _mavsdk_fetch(port: int) -> dict[str, float]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=20.0)
        got = await ParamAsync(system).get_all_params()
    return {p.name: p.value for p in got.int_params} | {p.name: p.value for p in got.float_params}


def _case(client: str, n: int, fetch: Any, ours: dict[int, dict[str, float]]) -> dict:
    t0 = time.monotonic()
    theirs = {k: fetch(k) for k in range(1, n + 1)}
    dt = time.monotonic() - t0
    equal = [k for k in theirs if same_values(theirs[k], ours.get(k, {}))]
    return {"case": f"parameter fetch, {n} vehicles: {client}", "vehicles": n,
            "params_total": sum(len(v) for v in theirs.values()), "wall_s": dt,
            "equal_to_ground": len(equal), "ok": len(equal) == n}  # fmt: skip


def third_party_params(n: int = 3) -> list[dict]:
    """The ground's, MAVSDK's and MAVProxy's fetch of all parameters of ``n`` vehicles
    (module docstring); one row per client."""
    from gcs.experiments.launch import free_port_block
    from gcs.links.ground import GroundStation

    base = free_port_block(2 * n + 1)
    api, bind, gcs = base, base + n, base + 2 * n
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="gcs-bench-params-") as tmp:
        sim = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", str(n), "--duration",
             "600", "--bind-port", str(bind), "--api-port", str(api), "--gcs-port", str(gcs),
             "--state-dir", str(Path(tmp) / "state")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            with GroundStation([f"udpin:127.0.0.1:{gcs}"], keys={}) as gs:
                gs.require(list(range(1, n + 1)), 30)
                t0 = time.monotonic()
                got = gs.param_list_many(list(range(1, n + 1)))
                dt = time.monotonic() - t0
            ours = {k: {p: v.value for p, v in ps.items()} for k, ps in got.items()
                    if isinstance(ps, dict)}  # fmt: skip
            rows.append({"case": f"parameter fetch, {n} vehicles: ground", "vehicles": n,
                         "params_total": sum(len(v) for v in ours.values()), "wall_s": dt,
                         "equal_to_ground": len(ours), "ok": len(ours) == n})  # fmt: skip
            try:
                import mavsdk.asyncio  # noqa: F401

                rows.append(_case("MAVSDK", n,
                                  lambda k: asyncio.run(_mavsdk_fetch(api + k - 1)), ours))  # fmt: skip
            except ImportError as e:
                rows.append({"case": f"parameter fetch, {n} vehicles: MAVSDK", "skipped": str(e),
                             "ok": True})  # fmt: skip
            exe, why = mavproxy_exe()
            if exe is None:
                rows.append({"case": f"parameter fetch, {n} vehicles: MAVProxy", "skipped": why,
                             "ok": True})  # fmt: skip
            else:
                work = Path(tmp)
                rows.append(_case("MAVProxy", n,
                                  lambda k: _mavproxy_fetch(exe, api + k - 1, work), ours))  # fmt: skip
        finally:
            sim.terminate()
            try:
                sim.wait(20)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait(10)
    return rows

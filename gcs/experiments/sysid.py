"""The identification flight (paper Sect. 4.2): one vehicle flies an excitation manoeuvre in the
simulator — ``gcs sim`` plus ``gcs onboard run`` as separate processes over the real protocols
(:class:`gcs.experiments.launch.Launch`) — and the model (8) is identified from the onboard's own
log (:func:`gcs.onboard.sysid.identify`: IMU, PX4Flow, altitude and setpoints; no truth), then
compared with the simulated vehicle's true parameters.

The manoeuvre (:data:`EXCITATION_PATH`, frame O, flown at :data:`EXCITATION_SPEED_M_S`): out and
back along north, then east with a climb, a descent, a diagonal — speed reversals on both
horizontal axes (the drag), sharp starts and stops (roll/pitch setpoint steps: the attitude time
constant) and climbs and descents (the thrust).  The camera runs at :data:`CAMERA_FPS` (the path
needs no vision; the control loop keeps its 20 Hz on odometry).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gcs.config import VehicleConfig

EXCITATION_PATH = (
    (0.0, 0.0, -1.5),
    (3.0, 0.0, -1.5),
    (0.0, 0.0, -1.5),
    (0.0, 3.0, -2.3),
    (0.0, 0.0, -1.0),
    (3.0, 3.0, -1.5),
    (0.0, 0.0, -1.5),
)
EXCITATION_SPEED_M_S = 1.2
CAMERA_FPS = 5.0
DURATION_S = 28.0
"""Simulated seconds of flight: level trim, take-off and the path (~18 s at 1.2 m/s)."""
TOLERANCE = 0.05
"""The identified parameters must be within this share of the true ones."""


def excitation_target() -> str:
    """The manoeuvre as an onboard target spec (``path:…@speed``)."""
    pts = ";".join(",".join(f"{x:g}" for x in p) for p in EXCITATION_PATH)
    return f"path:{pts}@{EXCITATION_SPEED_M_S:g}"


def flight_vehicle(base: VehicleConfig) -> VehicleConfig:
    """The vehicle as flown: ``base`` with the excitation target and a slow camera."""
    return base.model_copy(
        update={
            "name": base.name or "sysid",
            "camera": base.camera.model_copy(update={"fps": CAMERA_FPS}),
            "onboard": base.onboard.model_copy(update={"target": excitation_target()}),
        }
    )


def compare(res: Any, model: Any) -> list[dict[str, Any]]:
    """Rows (parameter, true, identified, ci95, error share, within) against the true model."""
    rows = []
    for name, true, est in (
        ("attitude_time_constant_s", model.attitude_time_constant_s, res.attitude_time_constant_s),
        ("max_thrust_n", model.max_thrust_n, res.max_thrust_n(model.mass_kg)),
        ("drag_per_s", model.drag_per_s, res.drag_per_s),
    ):
        err = (est.value - true) / true
        rows.append({"parameter": name, "true": true, "identified": est.value,
                     "ci95": est.ci95, "error": err, "within": abs(err) <= TOLERANCE})  # fmt: skip
    return rows


def run_sysid_flight(
    base: VehicleConfig,
    *,
    run_dir: Path,
    board: str = "mavlink",
    speed: float = 1.0,
    duration_s: float = DURATION_S,
    seed: int = 0,
    **launch_kw: Any,
) -> dict[str, Any]:
    """Fly the manoeuvre, identify the model from the onboard's CSV; returns ``{"run_dir",
    "csv", "result" (SysidResult), "rows" (:func:`compare`), "within"}``.  Raises LaunchError
    when a process fails, InsufficientExcitation when the flight did not excite the model."""
    from gcs.experiments.launch import Launch, LaunchError, LaunchSpec, VehicleLaunch
    from gcs.onboard.sysid import identify

    cfg = flight_vehicle(base)
    spec = LaunchSpec(
        name="sysid",
        vehicles=[VehicleLaunch(cfg, (0.0, 0.0, 0.0), target=cfg.onboard.target, role="sysid")],
        board=board,
        speed=speed,
        duration_s=duration_s,
        seed=seed,
        runs_root=run_dir.parent,
        **launch_kw,
    )
    with Launch(spec, run_dir=run_dir) as run:
        results = run.wait()
    r = results.get(cfg.name, {})
    summ = r.get("summary") or {}
    if r.get("returncode") != 0 or not summ.get("csv"):
        raise LaunchError(
            f"onboard {cfg.name} exited {r.get('returncode')}: "
            f"{(r.get('error') or '').strip()[-300:]} (run dir {run_dir})"
        )
    csv = Path(summ["csv"])
    res = identify([csv])
    rows = compare(res, cfg.model)
    return {"run_dir": run_dir, "csv": csv, "result": res, "rows": rows,
            "within": all(x["within"] for x in rows)}  # fmt: skip

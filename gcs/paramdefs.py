"""Vehicle configuration as MAVLink parameters (what ``gcs vehicle configure`` writes).

Each :class:`ParamDef` maps one field of :class:`gcs.config.VehicleConfig` to a parameter name
(≤ 16 characters), a MAV_PARAM_TYPE and the MAVLink component that serves it:

* component 1 (the autopilot / flight board): PX4 parameter names where PX4 has the same
  quantity (``COM_OF_LOSS_T``, ``MIS_TAKEOFF_ALT``, ``MPC_LAND_SPEED``);
* component 191 (MAV_COMP_ID_ONBOARD_COMPUTER, the ``gcs onboard`` process): the follow target
  (``FOLL_*``, as docs/ONBOARD.md defines them) and the controller gains, limits, failsafes,
  pattern and camera settings (``CTL_*``, ``FS_*``, ``PAT_*``, ``CAM_*``, ``FLOW_*``).

The table is documented in docs/PARAMETERS.md; keep the two in step.  Units are SI, angles in
degrees where the config field says ``_deg``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

REAL32 = 9
INT32 = 6
AUTOPILOT = 1
ONBOARD = 191


@dataclass(frozen=True)
class ParamDef:
    name: str
    field: str
    """Dotted path in VehicleConfig (``controller.kp``), or ``onboard.target:x`` for a part of
    the follow-target spec."""
    type: int
    component: int
    unit: str
    description: str


def _d(name: str, field: str, unit: str, desc: str, ptype: int = REAL32, comp: int = ONBOARD):
    assert len(name) <= 16, name
    return ParamDef(name, field, ptype, comp, unit, desc)


PARAMS: tuple[ParamDef, ...] = (
    # controller, eq. (9)
    _d("CTL_KP", "controller.kp", "rad/m", "K_P: position error → tilt (x, y)"),
    _d("CTL_KI", "controller.ki", "rad/(m s)", "K_I: integral gain (x, y)"),
    _d("CTL_KD", "controller.kd", "rad/(m/s)", "K_D: velocity error → tilt (x, y)"),
    _d("CTL_LP", "controller.lp", "1/m", "L_P: height error → thrust"),
    _d("CTL_LI", "controller.li", "1/(m s)", "L_I: integral gain (z)"),
    _d("CTL_LD", "controller.ld", "1/(m/s)", "L_D: vertical velocity error → thrust"),
    _d("CTL_YAW_KP", "controller.yaw_kp", "(rad/s)/rad", "yaw hold gain"),
    _d("CTL_INT_LIM", "controller.integral_limit_m_s", "m s", "anti-windup clamp"),
    _d("CTL_TILT_MAX", "controller.max_tilt_deg", "deg", "tilt setpoint limit"),
    _d("CTL_THR_MIN", "controller.thrust_min", "1", "thrust setpoint lower limit"),
    _d("CTL_THR_MAX", "controller.thrust_max", "1", "thrust setpoint upper limit"),
    _d("CTL_RATE", "controller.rate_hz", "Hz", "loop rate when not camera-driven"),
    # failsafes
    _d("FS_DET_HOLD", "failsafe.detection_hold_s", "s", "coast on odometry after pattern loss"),
    _d("FS_DET_LAND", "failsafe.detection_land_s", "s", "land after pattern loss"),
    _d("FS_BOARD_SIL", "failsafe.board_silent_s", "s", "flight board silent → stop"),
    _d("FS_GCS_LOST", "failsafe.ground_link_lost_s", "s", "ground link lost → keep the task"),
    _d("FS_GCS_LAND", "failsafe.ground_lost_land_s", "s", "ground link lost this longer → land"),
    _d("FS_CAM_LOST", "failsafe.camera_lost_s", "s", "no camera frame → land"),
    _d("FS_TILT_MAX", "failsafe.max_tilt_deg", "deg", "tilt beyond this → failsafe"),
    _d("FS_ALT_MAX", "failsafe.max_altitude_m", "m", "altitude limit"),
    _d("FS_FENCE_R", "failsafe.geofence_radius_m", "m", "horizontal geofence radius"),
    _d(
        "COM_OF_LOSS_T",
        "failsafe.setpoint_timeout_s",
        "s",
        "board: no setpoint → hover, then land",
        comp=AUTOPILOT,
    ),
    # take-off and landing (autopilot)
    _d("MIS_TAKEOFF_ALT", "onboard.takeoff_height_m", "m", "take-off height", comp=AUTOPILOT),
    _d("MPC_LAND_SPEED", "onboard.land_speed_m_s", "m/s", "landing descent speed", comp=AUTOPILOT),
    # pattern carried, camera, flow
    _d("PAT_ID", "pattern.id", "1", "own pattern ID (-1 = none)", INT32),
    _d("PAT_D_OUT", "pattern.outer_diameter_m", "m", "d_o, outer ring diameter"),
    _d("PAT_D_IN", "pattern.inner_diameter_m", "m", "d_i, inner diameter (0 = d_o·50/122)"),
    _d("CAM_FPS", "camera.fps", "Hz", "expected camera frame rate"),
    _d("FLOW_MIN_Q", "px4flow.min_quality", "1", "ignore flow below this quality", INT32),
    # follow target (docs/ONBOARD.md), from onboard.target = "pattern:ID@X,Y,Z[;height=H][;no-ff]"
    _d("FOLL_PAT_ID", "onboard.target:id", "1", "pattern ID to follow"),
    _d("FOLL_OFS_X", "onboard.target:x", "m", "desired pattern position, frame I, x (forward)"),
    _d("FOLL_OFS_Y", "onboard.target:y", "m", "desired pattern position, frame I, y (right)"),
    _d("FOLL_OFS_Z", "onboard.target:z", "m", "desired pattern position, frame I, z (down)"),
    _d("FOLL_HEIGHT", "onboard.target:height", "m", "hold this height on sonar (0 = use z)"),
    _d("FOLL_VEL_FF", "onboard.target:ff", "1", "neighbour velocity in eq. 9 (0 = off, no-ff)"),
)

BY_NAME = {p.name: p for p in PARAMS}


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def config_to_params(
    cfg: Any, follow: Mapping[str, float] | None
) -> dict[str, tuple[ParamDef, int | float]]:
    """The parameters a VehicleConfig stands for: name → (definition, value).

    ``None`` fields become their documented sentinel (PAT_ID -1, PAT_D_IN 0).  FOLL_* appear
    only with ``follow``, the values of a ``pattern:`` target by the part of their field after
    ``:`` (:func:`gcs.onboard.targets.follow_values` of ``onboard.target``; the target spec is
    the onboard's, so the caller parses it).
    """
    out: dict[str, tuple[ParamDef, int | float]] = {}
    for p in PARAMS:
        if ":" in p.field:
            if follow is None:
                continue
            value: Any = follow[p.field.split(":", 1)[1]]
        else:
            try:
                value = _get(cfg, p.field)
            except AttributeError:
                continue  # a field this config version does not have
            if value is None:
                value = -1 if p.type == INT32 else 0.0
        out[p.name] = (p, int(value) if p.type == INT32 else float(value))
    return out


# --------------------------------------------------------------------------------------------
# parameter files


@dataclass(frozen=True)
class ParamRow:
    """One line of a parameter file (sysid/component/type None when the file omits them)."""

    sysid: int | None
    component: int | None
    name: str
    value: int | float
    type: int | None
    line: int = 0


def format_param_file(rows: list[ParamRow], title: str = "gcs parameters") -> str:
    """QGroundControl's parameter file: ``sysid compid name value type`` tab separated."""
    out = [f"# {title}", "# MAV ID\tCOMPONENT ID\tPARAM NAME\tVALUE\t(TYPE)"]
    for r in rows:
        v = str(int(r.value)) if isinstance(r.value, int) else repr(float(r.value))
        out.append(f"{r.sysid or 1}\t{r.component or 1}\t{r.name}\t{v}\t{r.type or REAL32}")
    return "\n".join(out) + "\n"


def parse_param_file(text: str, source: str = "<params>") -> list[ParamRow]:
    """Read a QGC parameter file (5 columns) or a MAVProxy one (``NAME VALUE``).

    DataError ``source:LINE: what`` for the first bad line.
    """
    import math

    from gcs.errors import DataError

    rows: list[ParamRow] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split() if "\t" not in line else line.split("\t")
        parts = [p.strip() for p in parts if p.strip()]
        where = f"{source}:{n}"
        if len(parts) == 2:
            sysid = comp = ptype = None
            name, value_s = parts
        elif len(parts) == 5:
            try:
                sysid, comp, ptype = int(parts[0]), int(parts[1]), int(parts[4])
            except ValueError:
                raise DataError(
                    f"{where}: expected 'sysid component name value type' (integers), got {line!r}"
                ) from None
            name, value_s = parts[2], parts[3]
            if not 1 <= ptype <= 10:
                raise DataError(f"{where}: unknown parameter type {ptype} (1..10)")
        else:
            raise DataError(
                f"{where}: expected 5 fields (sysid component name value type) or 2 "
                f"(name value), got {len(parts)}"
            )
        if not 1 <= len(name) <= 16:
            raise DataError(f"{where}: parameter name must be 1..16 characters, got {name!r}")
        try:
            value: int | float = float(value_s)
        except ValueError:
            raise DataError(f"{where}: {name}: value must be a number, got {value_s!r}") from None
        if not math.isfinite(value):
            raise DataError(f"{where}: {name}: value must be finite, got {value_s!r}")
        if ptype is not None and ptype <= 8:
            if not float(value).is_integer():
                raise DataError(f"{where}: {name}: integer parameter, got {value_s!r}")
            value = int(value)
        rows.append(ParamRow(sysid, comp, name, value, ptype, n))
    return rows

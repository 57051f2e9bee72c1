"""Parameter metadata (type, range, unit, description) of the project's vehicles.

* :data:`AUTOPILOT` — component 1, the PX4-named parameters of the simulated autopilot (ranges as
  PX4's parameter metadata where PX4 has them, else what the simulator can fly);
* :data:`ONBOARD` — component 191, every parameter of the onboard process (names, units and
  descriptions from :data:`gcs.paramdefs.PARAMS`; ranges inside the config fields' limits —
  a parameter without an explicit range here gets its config field's limits).

:func:`lookup` finds a parameter's metadata and :func:`check` is the one range check that the
vehicles (refusing a PARAM_SET) and the ground (``gcs params set/load``, ``gcs vehicle
configure``, before anything is sent) apply.  A name without metadata (another vehicle's
parameter) is checked only for being a finite float32.
"""

from __future__ import annotations

import math

from gcs.links.mav.params import FLOAT32_MAX, INT32, REAL32, ParamMeta, meta_for
from gcs.paramdefs import PARAMS, ParamDef

_PX4: tuple[tuple[str, int, float, float, str, str], ...] = (
    ("BAT_N_CELLS", INT32, 1, 16, "", "battery cells in series"),
    ("COM_DISARM_LAND", REAL32, -1, 20, "s", "auto-disarm after landing (-1: off)"),
    ("COM_DISARM_PRFLT", REAL32, -1, 1000, "s", "auto-disarm when not taking off (-1: off)"),
    ("COM_OF_LOSS_T", REAL32, 0, 60, "s", "offboard set-point loss → failsafe"),
    ("MAV_SYS_ID", INT32, 1, 250, "", "MAVLink system id"),
    ("MAV_TYPE", INT32, 1, 22, "", "MAV_TYPE sent in HEARTBEAT"),
    ("MIS_TAKEOFF_ALT", REAL32, 0, 100, "m", "take-off altitude above home"),
    ("MPC_LAND_SPEED", REAL32, 0.1, 5, "m/s", "landing descent speed"),
    ("MPC_THR_HOVER", REAL32, 0.05, 0.95, "norm", "hover thrust"),
    ("MPC_TILTMAX_AIR", REAL32, 20, 89, "deg", "maximum tilt in the air"),
    ("MPC_TKO_SPEED", REAL32, 0.1, 5, "m/s", "take-off climb rate"),
    ("MPC_XY_VEL_MAX", REAL32, 0, 20, "m/s", "maximum horizontal velocity"),
    ("MPC_Z_VEL_MAX_DN", REAL32, 0.1, 4, "m/s", "maximum descent velocity"),
    ("MPC_Z_VEL_MAX_UP", REAL32, 0.1, 8, "m/s", "maximum climb velocity"),
    ("NAV_ACC_RAD", REAL32, 0.05, 200, "m", "waypoint acceptance radius"),
    ("RTL_RETURN_ALT", REAL32, 0, 150, "m", "return altitude above home"),
    ("SENS_FLOW_MAXHGT", REAL32, 1, 25, "m", "optical flow: maximum height"),
    ("SENS_FLOW_MINHGT", REAL32, 0, 1, "m", "optical flow: minimum height"),
    ("SIM_FS_HOVER_T", REAL32, 0, 60, "s", "set-point loss: hover this long, then land"),
    ("SYS_AUTOSTART", INT32, 0, 9999999, "", "airframe"),
)
AUTOPILOT: dict[str, ParamMeta] = {n: ParamMeta(n, t, lo, hi, u, d) for n, t, lo, hi, u, d in _PX4}
"""Component 1: the simulated autopilot's parameters."""

_ONBOARD_RANGES: dict[str, tuple[float, float]] = {
    "CTL_KP": (0, 10), "CTL_KI": (0, 10), "CTL_KD": (0, 10), "CTL_LP": (0, 10),
    "CTL_LI": (0, 10), "CTL_LD": (0, 10), "CTL_YAW_KP": (0, 20), "CTL_INT_LIM": (0, 10),
    "CTL_TILT_MAX": (1, 45), "CTL_THR_MIN": (0, 1), "CTL_THR_MAX": (0.01, 1),
    "CTL_RATE": (1, 500),
    "FS_DET_HOLD": (0.05, 60), "FS_DET_LAND": (0.1, 600), "FS_BOARD_SIL": (0.05, 60),
    "FS_GCS_LOST": (0.1, 600), "FS_GCS_LAND": (0.1, 3600), "FS_TILT_MAX": (1, 90), "FS_ALT_MAX": (0.1, 1000),
    "FS_FENCE_R": (0.1, 10000),
    "PAT_ID": (-1, 70), "PAT_D_OUT": (0.01, 5), "PAT_D_IN": (0, 5), "CAM_FPS": (1, 1000),
    "FLOW_MIN_Q": (0, 255),
    "FOLL_PAT_ID": (0, 70), "FOLL_OFS_X": (-100, 100), "FOLL_OFS_Y": (-100, 100),
    "FOLL_OFS_Z": (-100, 100), "FOLL_HEIGHT": (0, 100), "FOLL_VEL_FF": (0, 1),
}  # fmt: skip


def _field_range(field: str) -> tuple[float | None, float | None]:
    """The limits a VehicleConfig field declares (ge/gt/le/lt; None where it has none)."""
    from gcs.config import VehicleConfig

    sec, _, fld = field.partition(".")
    try:
        info = VehicleConfig.model_fields[sec].annotation.model_fields[fld]  # type: ignore[union-attr]
    except (AttributeError, KeyError):
        return None, None
    lo = hi = None
    for c in info.metadata:
        lo = getattr(c, "ge", getattr(c, "gt", lo))
        hi = getattr(c, "le", getattr(c, "lt", hi))
    return lo, hi


def _onboard_meta(p: ParamDef) -> ParamMeta:
    lo, hi = _ONBOARD_RANGES.get(p.name) or _field_range(p.field)
    return meta_for(p.name, p.type, lo, hi, p.unit, p.description)


ONBOARD: dict[str, ParamMeta] = {p.name: _onboard_meta(p) for p in PARAMS if p.component == 191}
"""Component 191: the onboard process's parameters."""

BY_COMPONENT: dict[int, dict[str, ParamMeta]] = {1: AUTOPILOT, 191: ONBOARD}


def lookup(name: str, component: int | None = None) -> ParamMeta | None:
    """The metadata of ``name`` on ``component`` (None: the first component that has it)."""
    if component is not None:
        return BY_COMPONENT.get(component, {}).get(name)
    return ONBOARD.get(name) or AUTOPILOT.get(name)


def check(name: str, value: float | int, component: int | None = None) -> str | None:
    """None if ``value`` may be written to ``name``, else the one-line reason
    (``NAME value outside [min, max] unit``)."""
    meta = lookup(name, component)
    if meta is not None:
        return meta.check(value)
    v = float(value)
    if not math.isfinite(v):
        return f"{name} {value} is not a finite number"
    if abs(v) > FLOAT32_MAX:
        return f"{name} {value:.7g} is too large for a float32"
    return None

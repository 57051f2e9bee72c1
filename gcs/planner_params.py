"""Typed parameters of the planners for the scenario TOML ``[planner.params]`` table.

``gcs.config.PlannerConfig`` validates ``params`` with :func:`validate_params` for the planners
named ``fss``, ``coverage`` and ``formation``; every field has a default, units are in the
names (``_m``, ``_s``, ``_deg``).  Frames: world NED (north, east, down) [m].
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from gcs.units import check_physical

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]
Facing = Literal["forward", "backward", "left", "right", "down", "up"]


class _M(BaseModel):
    """Every float finite and within the physical range of its unit (gcs.units)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _physical(cls, value: Any, info: ValidationInfo) -> Any:
        return check_physical(value, info.field_name or "")


class LocalizationParams(_M):
    """Constraints of the relative localization (gcs/planners/constraints.py)."""

    range_soft_m: float = Field(2.5, gt=0, description="Weaker range limit (paper: 2.5 m).")
    range_hard_m: float = Field(2.8, gt=0, description="Hard range limit, never broken.")
    range_min_m: float = Field(0.0, ge=0)
    safety_inner_m: float = Field(0.6, ge=0, description="Inner safety zone radius [m].")
    safety_outer_m: float = Field(0.9, ge=0, description="Outer safety zone radius [m].")
    max_heading_diff_deg: float = Field(180.0, gt=0, le=180.0, description="180 = no check.")
    fov_check: bool = True
    visibility_check: bool = True
    topology: Literal["all", "connected"] = "all"
    camera_fov_h_deg: float = Field(83.0, gt=0, lt=180, description="Localization camera.")
    camera_fov_v_deg: float = Field(59.0, gt=0, lt=180)
    camera_facings: list[Facing] = Field(
        [], description="Per-vehicle camera facing override; empty = each vehicle's mount."
    )

    @model_validator(mode="after")
    def _order(self) -> LocalizationParams:
        if self.range_hard_m < self.range_soft_m:
            raise ValueError("range_hard_m must be >= range_soft_m")
        if self.safety_outer_m < self.safety_inner_m:
            raise ValueError("safety_outer_m must be >= safety_inner_m")
        if self.safety_outer_m >= self.range_soft_m:
            raise ValueError("safety_outer_m must be smaller than range_soft_m")
        return self


class MotionParams(_M):
    v_max_m_s: float = Field(1.0, gt=0, description="Planning speed limit [m/s].")
    a_max_m_s2: float = Field(1.0, gt=0, description="Planning acceleration limit [m/s^2].")
    dt_s: float = Field(0.05, gt=0, le=0.2, description="Simulation step of planned flights.")


class TransmitterParams(_M):
    position_m: Vec3
    power: float = Field(1.0, gt=0)


class FssScenarioParams(_M):
    """Tangible FSS (Sect. 6.2) and its basic-FSS reference."""

    iterations: int = Field(40, ge=1, le=100000)
    step_ind_init: float = Field(0.08, gt=0, description="Fraction of the search box.")
    step_ind_final: float = Field(0.01, gt=0)
    step_vol_init: float | None = Field(None, gt=0, description="Default 2 x step_ind_init.")
    step_vol_final: float | None = Field(None, gt=0)
    w_scale: float = Field(5000.0, gt=1)
    w_min: float = Field(1.0, gt=0)
    stall_window: int = Field(
        0, ge=0, description="Stagnation stop window [iterations]; 0 = budget only."
    )
    stall_rel_tol: float = Field(1e-3, ge=0, description="Best-cost improvement that counts.")
    stall_weight_tol: float = Field(0.05, ge=0, description="School weight gain per fish/it.")
    stall_min_iterations: int = Field(10, ge=1)
    box_min_m: Vec3 = Field((0.0, 0.0, -4.0), description="Search box corner NED [m].")
    box_max_m: Vec3 = Field((6.5, 6.5, -0.5))
    transmitters: list[TransmitterParams] = Field(
        default_factory=lambda: [
            TransmitterParams(position_m=p)
            for p in [(0.0, 0.0, -0.5), (6.0, 0.5, -2.5), (0.5, 6.0, -1.5), (6.5, 6.5, -3.5)]
        ]
    )
    noise_rel: float = Field(0.01, ge=0, description="Sensor noise, fraction of the value.")
    noise_abs: float = Field(0.0, ge=0)
    rel_noise: float = Field(0.002, ge=0, description="Relative localization noise / dist.")
    face_neighbours: bool = True
    localization: LocalizationParams = LocalizationParams()
    motion: MotionParams = MotionParams()


class AreaParams(_M):
    kind: Literal["polygon", "circle"]
    vertices_m: list[Vec2] = []
    center_m: Vec2 = (0.0, 0.0)
    radius_m: float = Field(0.0, ge=0)
    priority: float = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _shape(self) -> AreaParams:
        if self.kind == "polygon" and len(self.vertices_m) < 3:
            raise ValueError("a polygon area needs at least 3 vertices_m")
        if self.kind == "circle" and self.radius_m <= 0:
            raise ValueError("a circle area needs radius_m > 0")
        return self


class CoverageScenarioParams(_M):
    """PSO coverage (Sect. 6.3, eq. 14)."""

    areas: list[AreaParams] = Field(min_length=1)
    cell_m: float = Field(0.1, gt=0, le=1.0, description="Grid cell (paper: 10 cm).")
    margin_m: float = Field(0.4, ge=0, description="Dilation of no-fly zones / border.")
    h_opt_m: float = Field(1.5, gt=0, description="Optimal altitude of eq. (14).")
    footprint_fov_h_deg: float = Field(60.0, gt=0, lt=180, description="Surveillance camera.")
    footprint_fov_v_deg: float = Field(45.0, gt=0, lt=180)
    alt_min_m: float = Field(0.8, gt=0)
    alt_max_m: float = Field(3.0, gt=0)
    yaw_deg: float = Field(0.0, description="Common heading during the mission [deg].")
    particles: int = Field(24, ge=2, le=1000)
    iterations: int = Field(40, ge=1, le=10000)
    c1: float = Field(2.05, gt=0)
    c2: float = Field(2.05, gt=0)
    v_max_frac: float = Field(0.2, gt=0, le=1)
    init_shape_noise_m: float = Field(0.3, ge=0)
    plan_margin_m: float = Field(0.05, ge=0)
    plan_fov_margin_deg: float = Field(
        6.0, ge=0, lt=30, description="Cameras' FOV narrowed per side in planning [deg]."
    )
    localization: LocalizationParams = LocalizationParams()
    motion: MotionParams = MotionParams()

    @model_validator(mode="after")
    def _alt(self) -> CoverageScenarioParams:
        if self.alt_max_m <= self.alt_min_m:
            raise ValueError("alt_max_m must be greater than alt_min_m")
        if self.c1 + self.c2 <= 4:
            raise ValueError("constriction needs c1 + c2 > 4 (Clerc & Kennedy)")
        return self


class MemberParams(_M):
    p_m: float = Field(0.0, description="Distance behind along the leader's path [m].")
    q_m: float = Field(0.0, description="Offset to the right of the path [m].")
    h_m: float = Field(0.0, description="Elevation above the path [m] (up).")


class FormationScenarioParams(_M):
    """Leader–follower formation (Sect. 6.1, eqs. 10-12)."""

    members: list[MemberParams] = Field(min_length=1)
    leader_start_m: Vec3 = (0.0, 0.0, -1.0)
    leader_yaw_deg: float = 0.0
    targets_m: list[Vec3] = Field(min_length=1, description="Target region centres in turn.")
    target_radius_m: float = Field(0.5, gt=0)
    n_short: int = Field(6, ge=1, le=50)
    n_long: int = Field(4, ge=1, le=50)
    long_samples: int = Field(8, ge=1, le=50, description="Samples per long step in (11).")
    delta_max_s: float = Field(4.0, gt=0, description="Longest long-horizon step [s].")
    alpha: float = Field(1.0, ge=0)
    beta: float = Field(1.0, ge=0)
    r_hull_m: float = Field(0.6, ge=0)
    r_s_m: float = Field(0.5, gt=0)
    r_a_m: float = Field(0.25, ge=0)
    v_max_m_s: float = Field(1.0, gt=0)
    v_min_m_s: float = Field(0.05, ge=0)
    k_max_1_m: float = Field(1.5, gt=0)
    w_max_m_s: float = Field(0.3, ge=0)
    initial_maxiter: int = Field(60, ge=1)
    mpc_maxiter: int = Field(6, ge=1)
    follower_maxiter: int = Field(6, ge=1)
    d_safe_m: float | None = Field(
        None, gt=0, description="Members' safety distance [m]; none = localization.safety_inner_m."
    )
    pair_margin_m: float = Field(0.1, ge=0, description="Kept beyond d_safe by shape changes.")
    sigma_min: float = Field(0.5, gt=0, le=1, description="Smallest lateral shape scale.")
    gamma: float = Field(10.0, ge=0, description="Leader cost per second of full compression.")
    clear_req_m: float | None = Field(
        None, ge=0, description="Hull clearance the shape keeps [m]; none = r_s_m."
    )
    max_time_s: float = Field(200.0, gt=0)
    localization: LocalizationParams = LocalizationParams(topology="connected")

    @model_validator(mode="after")
    def _radii(self) -> FormationScenarioParams:
        if self.r_a_m >= self.r_s_m:
            raise ValueError("r_a_m must be smaller than r_s_m")
        return self


MODELS: dict[str, type[_M]] = {
    "fss": FssScenarioParams,
    "coverage": CoverageScenarioParams,
    "formation": FormationScenarioParams,
}


def validate_params(name: str, params: dict[str, Any]) -> _M | None:
    """Validate ``[planner.params]`` for planner ``name``; ValueError lists the field paths."""
    model = MODELS.get(name)
    if model is None:
        return None
    try:
        return model.model_validate(params)
    except ValidationError as e:
        lines = []
        for err in e.errors():
            loc = ".".join(str(x) for x in err["loc"])
            msg = str(err["msg"]).removeprefix("Value error, ")
            if err["type"] == "finite_number":
                msg = f"{err.get('input')!r} is not finite"
            lines.append(f"params.{loc}: {msg}" if loc else f"params: {msg}")
        raise ValueError("; ".join(lines)) from None

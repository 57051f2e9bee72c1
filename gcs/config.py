"""Typed, validated models of the ``hil_configs`` TOML files (vehicles and scenarios).

Every physical quantity carries its unit in the field name (``_m``, ``_s``, ``_deg``, ``_kg``,
``_n``, ``_hz``) or in the field's description.  Frames: body FRD, world NED (docs/ARCHITECTURE.md).
Relative paths in a file resolve against that file's folder.

Loading never raises a traceback at the user: :func:`load_vehicle`, :func:`load_scenario` and
:func:`load_any` raise :class:`gcs.errors.ConfigError` with one line per problem, each naming
the file, the field path and what was expected, e.g.
``hil_configs/vehicles/mk1.toml: camera.calibration: file not found: ../cameras/x.yaml``.
"""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from gcs.errors import ConfigError, ConfigProblem
from gcs.geometry import FACINGS as _FACING
from gcs.geometry import rotation_zyx
from gcs.planner_params import validate_params
from gcs.units import check_physical

# --------------------------------------------------------------------------------------------
# helpers


def _resolve_existing(value: Path, info: ValidationInfo) -> Path:
    """Resolve ``value`` against the config file's folder and require that it exists."""
    base = Path((info.context or {}).get("base_dir", "."))
    path = value if value.is_absolute() else (base / value)
    if not path.exists():
        raise ValueError(f"file not found: {value}")
    return path.resolve()


def _resolve_path(value: Path, info: ValidationInfo) -> Path:
    """Resolve ``value`` against the config file's folder (it need not exist yet)."""
    base = Path((info.context or {}).get("base_dir", "."))
    return (value if value.is_absolute() else (base / value)).resolve()


ExistingFile = Annotated[Path, AfterValidator(_resolve_existing)]
"""A path that must exist, relative to the config file's folder."""
OutputPath = Annotated[Path, AfterValidator(_resolve_path)]
"""A path (file to be written, e.g. a parameter store), relative to the config file's folder."""

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]
BodyM = Annotated[float, Field(ge=-5.0, le=5.0)]
"""A coordinate on the vehicle, body FRD [m]: within 5 m of its centre."""
BodyVec3 = tuple[BodyM, BodyM, BodyM]


class _Model(BaseModel):
    """Base of every config model: unknown fields refused, values frozen, every float finite
    and within the physical range of its unit (:func:`gcs.units.physical_bound`)."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False
    )

    @field_validator("*", mode="after")
    @classmethod
    def _physical(cls, value: Any, info: ValidationInfo) -> Any:
        return check_physical(value, info.field_name or "")


# --------------------------------------------------------------------------------------------
# vehicle


class BoardProtocol(StrEnum):
    MIKROKOPTER = "mikrokopter"
    MAVLINK = "mavlink"


class MikroKopterScaling(_Model):
    """Mapping of an attitude/thrust setpoint to MikroKopter ExternControl stick units."""

    stick_per_rad: float = Field(
        127.0 / math.radians(30.0),
        gt=0,
        description="Nick/roll stick units per radian of desired tilt (full stick 127 = 30 deg).",
    )
    yaw_stick_per_rad_s: float = Field(
        127.0 / math.radians(120.0), gt=0, description="Yaw stick units per rad/s of yaw rate."
    )
    gas_min: int = Field(0, ge=0, le=255, description="Gas (thrust) stick value at thrust 0.")
    gas_max: int = Field(255, ge=1, le=255, description="Gas stick value at thrust 1.")
    # Signs: stick = sign * scale * angle (aerospace FRD angles).  Defaults follow public
    # MikroKopter clients (nick = -pitch, gier = -yaw rate); check them with `gcs vehicle bench`.
    nick_sign: Literal[-1, 1] = Field(-1, description="Nick stick = nick_sign * pitch * scale.")
    roll_sign: Literal[-1, 1] = Field(1, description="Roll stick = roll_sign * roll * scale.")
    yaw_sign: Literal[-1, 1] = Field(-1, description="Gier stick = yaw_sign * yaw rate * scale.")
    error_feedback: bool = Field(
        True,
        description="Round the sticks with error feedback (each frame's rounding residual "
        "added to the next, so the commands average to the exact set-point); false = plain "
        "rounding.",
    )
    config_bits: int = Field(
        0x03, ge=0, le=255, description="ExternControl Config byte (0x01 valid, 0x02 gas-add)."
    )
    extern_layout: Literal["auto", "legacy", "v2.13"] = Field(
        "auto", description="ExternControl structure: from the version reply, or forced."
    )
    debug_interval_s: float = Field(
        0.05, ge=0.01, le=2.55, description="Debug data ('d') stream interval [s]."
    )
    angle_nick_index: int = Field(0, ge=0, le=31, description="Debug analog: nick angle.")
    angle_roll_index: int = Field(1, ge=0, le=31, description="Debug analog: roll angle.")
    angle_scale_deg: float = Field(0.1, gt=0, description="Debug angle unit [deg] (0.1 deg).")
    altitude_index: int = Field(5, ge=0, le=31, description="Debug analog: altitude.")
    altitude_scale_m: float = Field(0.1, gt=0, description="Debug altitude unit [m].")
    battery_index: int = Field(9, ge=0, le=31, description="Debug analog: battery voltage.")
    battery_scale_v: float = Field(0.1, gt=0, description="Debug voltage unit [V].")

    @model_validator(mode="after")
    def _gas_order(self) -> MikroKopterScaling:
        if self.gas_max <= self.gas_min:
            raise ValueError("gas_max must be greater than gas_min")
        return self


class BoardConfig(_Model):
    """The flight board the onboard computer commands (paper Fig. 6)."""

    protocol: BoardProtocol = Field(description="'mikrokopter' (FlightCtrl serial) or 'mavlink'.")
    url: str = Field(
        min_length=1,
        description="Link URL: a serial device or pyserial URL (mikrokopter), or a pymavlink "
        "connection string (mavlink).",
    )
    baud: int = Field(57600, gt=0, description="Serial baud rate (MikroKopter: 57600).")
    mikrokopter: MikroKopterScaling = MikroKopterScaling()
    keepalive_hz: float = Field(20.0, ge=10.0, description="Setpoint resend rate [Hz].")
    silent_timeout_s: float = Field(
        0.5, gt=0, description="The board counts as silent after this long without data [s]."
    )


class Px4FlowConfig(_Model):
    """The PX4Flow optical-flow + sonar sensor (MAVLink over serial)."""

    url: str = Field("", description="pymavlink connection string; empty = through the board.")
    baud: int = Field(115200, gt=0)
    min_quality: int = Field(
        50, ge=0, le=255, description="Flow samples below this quality are ignored."
    )


class CameraMount(_Model):
    """Where the camera sits on the body and where it looks.

    The camera's rotation is ``R_body_cam = rotation_zyx(roll, pitch, yaw) @ FACING[facing]``:
    start from the named facing, then rotate by the ZYX Euler angles in the body frame.
    """

    position_m: BodyVec3 = Field((0.0, 0.0, 0.0), description="Camera centre in body FRD [m].")
    facing: Literal["forward", "backward", "left", "right", "down", "up"] = "forward"
    rotation_deg: Vec3 = Field(
        (0.0, 0.0, 0.0), description="Extra (roll, pitch, yaw) of the mount in body FRD [deg]."
    )

    @property
    def R_body_cam(self) -> np.ndarray:
        """3x3 rotation taking camera-optical-frame vectors to body FRD."""
        r, p, y = (math.radians(a) for a in self.rotation_deg)
        return rotation_zyx(r, p, y) @ _FACING[self.facing]


class CameraSimConfig(_Model):
    """How ``gcs sim`` images this camera (gcs.sim_vehicle.render.camera_model).  ``model``
    "realistic" (the defaults below: the Caspa camera in an indoor lab) or "sharp" (no blur,
    no motion, flat, fixed exposure, additive noise of 2 grey levels: flatters the detector);
    the other fields tune the realistic model."""

    model: Literal["realistic", "sharp"] = Field("realistic", description="Camera model.")
    optics_blur_sigma_px: float = Field(0.7, ge=0, le=5, description="Lens blur sigma [px].")
    focus_distance_m: float = Field(2.0, gt=0.05, le=1000, description="Focus distance [m].")
    aperture_diameter_m: float = Field(
        1.25e-3, ge=0, le=0.05, description="Lens aperture diameter (defocus; 0 = none) [m]."
    )
    vignetting_corner_fraction: float = Field(
        0.25, ge=0, le=0.9, description="Darkening in the image corners (fraction)."
    )
    motion_blur: bool = Field(True, description="Blur by image motion during the exposure.")
    read_noise_grey: float = Field(
        1.5, ge=0, le=20, description="Read noise at unity gain [grey levels]."
    )
    conversion_gain_grey_per_electron: float = Field(
        0.04, ge=0, le=1, description="Grey levels per photo-electron at unity gain (shot noise)."
    )
    scene_exposure_s: float = Field(
        0.07, gt=0, le=1, description="Exposure at which the scene shows its nominal levels [s]."
    )
    exposure_max_s: float = Field(0.02, gt=0, le=1, description="Longest exposure time [s].")
    gain_max: float = Field(4.0, ge=1, le=64, description="Highest analog gain.")
    auto_exposure: bool = Field(True, description="Auto exposure (else a fixed exposure).")
    ae_target_grey: float = Field(
        110.0, ge=10, le=245, description="Auto exposure's target mean grey level."
    )
    ae_time_constant_s: float = Field(
        0.25, ge=0, le=30, description="Auto exposure's lag (first-order time constant) [s]."
    )


class CameraConfig(_Model):
    source: str = Field(
        min_length=1,
        description="Camera source URL: v4l2:/dev/video0?width=..&height=..&fps=.., a video "
        "file, an image folder, or sim://HOST:PORT.",
    )
    calibration: ExistingFile = Field(description="ROS camera_info or OpenCV YAML file.")
    fps: float = Field(30.0, gt=0, description="Frame rate the loop expects [Hz].")
    mount: CameraMount = CameraMount()
    sim: CameraSimConfig = CameraSimConfig()


class PatternConfig(_Model):
    """The ring pattern this vehicle carries (paper Fig. 1)."""

    outer_diameter_m: float = Field(0.18, gt=0, le=5.0, description="d_o [m] (paper: 0.18).")
    inner_diameter_m: float | None = Field(
        None, gt=0, description="d_i [m]; default d_o * 50/122 (WhyCon)."
    )
    id: int | None = Field(None, ge=0, lt=71, description="ID code (0..70) or none.")
    position_m: BodyVec3 = Field(
        (0.0, 0.0, -0.1), description="Pattern centre in body FRD [m] (default: on top)."
    )
    facing: Literal["forward", "backward", "left", "right", "down", "up"] = Field(
        "up", description="Direction the printed face points, in body FRD."
    )

    @model_validator(mode="after")
    def _inner_smaller(self) -> PatternConfig:
        if self.inner_diameter_m is not None and self.inner_diameter_m >= self.outer_diameter_m:
            raise ValueError("inner_diameter_m must be smaller than outer_diameter_m")
        return self


class ControllerConfig(_Model):
    """Gains and limits of the position controller, eq. (9).

    x/y: K_P [rad/m], K_I [rad/(m s)], K_D [rad/(m/s)] map the position error to pitch/roll;
    z: L_P [1/m], L_I [1/(m s)], L_D [1/(m/s)] map the height error to a thrust fraction
    added to the hover thrust.
    """

    kp: float = Field(0.30, ge=0)
    ki: float = Field(0.03, ge=0)
    kd: float = Field(0.35, ge=0)
    lp: float = Field(0.25, ge=0)
    li: float = Field(0.05, ge=0)
    ld: float = Field(0.30, ge=0)
    yaw_kp: float = Field(1.0, ge=0, description="Yaw hold gain [(rad/s)/rad].")
    integral_limit_m_s: float = Field(
        0.5, ge=0, description="Anti-windup clamp of the error integral [m s]."
    )
    max_tilt_deg: float = Field(15.0, gt=0, le=45.0)
    thrust_min: float = Field(0.15, ge=0, le=1)
    thrust_max: float = Field(0.85, gt=0, le=1)
    rate_hz: float = Field(30.0, gt=0, description="Loop rate when not camera-driven [Hz].")

    @model_validator(mode="after")
    def _thrust_order(self) -> ControllerConfig:
        if self.thrust_max <= self.thrust_min:
            raise ValueError("thrust_max must be greater than thrust_min")
        return self


class FailsafeConfig(_Model):
    """Timeouts and limits of the onboard failsafes."""

    detection_hold_s: float = Field(
        1.0, gt=0, description="Coast on odometry this long after losing the pattern [s]."
    )
    detection_land_s: float = Field(
        5.0, gt=0, description="Land when the pattern is lost longer than this [s]."
    )
    board_silent_s: float = Field(0.5, gt=0, description="Board silent → stop and report [s].")
    ground_link_lost_s: float = Field(
        3.0, gt=0, description="Ground link lost → keep the task, hover at its end [s]."
    )
    ground_lost_land_s: float = Field(
        10.0, gt=0, description="Ground link lost this much longer → land [s]."
    )
    camera_lost_s: float = Field(5.0, gt=0, description="No camera frame this long → land [s].")
    setpoint_timeout_s: float = Field(
        0.5, gt=0, description="Board side: no setpoint this long → hover, then land [s]."
    )
    takeoff_guard_s: float = Field(
        2.0,
        ge=0,
        description="Take-off guard: the height estimate above sonar_min_range_m this long "
        "without a valid sonar sample means it is wrong: re-anchor it on the ground and climb "
        "again (0 = off; docs/ONBOARD.md) [s].",
    )
    takeoff_guard_retries: int = Field(
        5, ge=0, description="Take-off guard re-anchors before the vehicle lands instead."
    )
    sonar_min_range_m: float = Field(
        0.3, ge=0, description="The altitude sensor's minimum range (PX4Flow sonar: 0.3 m) [m]."
    )
    max_tilt_deg: float = Field(35.0, gt=0, le=90.0)
    max_altitude_m: float = Field(10.0, gt=0)
    geofence_radius_m: float = Field(
        50.0, gt=0, description="Horizontal radius around the odometry origin [m]."
    )

    @model_validator(mode="after")
    def _order(self) -> FailsafeConfig:
        if self.detection_land_s < self.detection_hold_s:
            raise ValueError("detection_land_s must be >= detection_hold_s")
        return self


class ModelConfig(_Model):
    """Physical parameters of the MAV model, eq. (8), and its attitude stabilization."""

    mass_kg: float = Field(1.3, gt=0, le=50)
    max_thrust_n: float = Field(30.0, gt=0, description="Collective thrust at thrust = 1 [N].")
    attitude_time_constant_s: float = Field(
        0.12, gt=0, description="First-order roll/pitch response of the board [s]."
    )
    yaw_rate_time_constant_s: float = Field(0.2, gt=0)
    drag_per_s: float = Field(0.35, ge=0, description="Linear drag coefficient / mass [1/s].")
    radius_m: float = Field(0.3, gt=0, description="Collision radius [m].")
    thrust_time_constant_s: float = Field(
        0.05, gt=0, description="Simulator: first-order motor/thrust response [s]."
    )
    crash_speed_m_s: float = Field(
        2.0, gt=0, description="Simulator: touch-down faster than this is a crash [m/s]."
    )

    @property
    def hover_thrust(self) -> float:
        """Thrust fraction that balances gravity."""
        return self.mass_kg * 9.80665 / self.max_thrust_n

    @model_validator(mode="after")
    def _can_hover(self) -> ModelConfig:
        if self.hover_thrust >= 1.0:
            raise ValueError(
                f"max_thrust_n {self.max_thrust_n} N cannot lift mass_kg {self.mass_kg} kg"
            )
        return self


class GroundLinkConfig(_Model):
    url: str = Field(
        "udpout:127.0.0.1:14550", description="pymavlink connection string to the ground."
    )
    signing_key: OutputPath | None = Field(
        None, description="MAVLink 2 signing secret (32 bytes, file mode 0600)."
    )


class OnboardConfig(_Model):
    """The onboard process (gcs/onboard, docs/ONBOARD.md): its target and behaviour."""

    target: str = Field(
        "hover", description="Target spec, e.g. 'pattern:0@2.5,0,0' or 'hover' (docs/ONBOARD.md)."
    )
    takeoff_height_m: float = Field(1.5, gt=0, description="Take-off height above ground [m].")
    land_speed_m_s: float = Field(0.5, gt=0, description="Descent speed when landing [m/s].")
    confirm_frames: int = Field(
        3, ge=1, description="Consecutive detections before a pattern is used (Sect. 3.1)."
    )
    level_trim_s: float = Field(
        0.5,
        ge=0,
        le=10,
        description="Ground level calibration before take-off [s]: the mean IMU roll/pitch "
        "over this time, on the ground at minimum thrust, is the attitude bias removed from "
        "every later sample (0 = off; docs/ONBOARD.md).",
    )
    log_dir: OutputPath = Field(Path("logs"), description="Folder for .tlog and CSV logs.")
    param_encoding: Literal["cast", "bytewise"] = Field(
        "bytewise",
        description="Integer parameter encoding of component 191 for every peer, announced in "
        "AUTOPILOT_VERSION: bytewise as PX4 (PARAMETERS.md); cast for a C-cast-only ground.",
    )


class VehicleConfig(_Model):
    """One vehicle: identity, flight board, sensors, camera, pattern, control, model."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    sysid: int = Field(ge=1, le=250, description="MAVLink system id.")
    board: BoardConfig
    px4flow: Px4FlowConfig = Px4FlowConfig()
    camera: CameraConfig
    pattern: PatternConfig = PatternConfig()
    controller: ControllerConfig = ControllerConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    model: ModelConfig = ModelConfig()
    ground: GroundLinkConfig = GroundLinkConfig()
    onboard: OnboardConfig = OnboardConfig()

    source_file: Path | None = Field(None, exclude=True, description="Set by the loader.")


# --------------------------------------------------------------------------------------------
# scenario


class StaticPattern(_Model):
    """A pattern fixed in the world (e.g. on a wall or a pole)."""

    id: int | None = Field(None, ge=0, lt=71)
    outer_diameter_m: float = Field(0.18, gt=0)
    inner_diameter_m: float | None = Field(None, gt=0)
    position_m: Vec3 = Field(description="Pattern centre, world NED [m].")
    yaw_deg: float = Field(
        180.0, description="Heading the printed face looks towards (0 = north) [deg]."
    )
    pitch_deg: float = Field(
        0.0, ge=-90, le=90, description="Tilt of the face: 0 vertical, 90 = looks up [deg]."
    )


class Obstacle(_Model):
    """A vertical cylinder or a convex polygon prism (no-fly zones use the same shapes)."""

    kind: Literal["cylinder", "polygon"]
    center_m: Vec2 | None = Field(None, description="Cylinder axis (north, east) [m].")
    radius_m: float | None = Field(None, gt=0)
    vertices_m: list[Vec2] | None = Field(None, description="Polygon (north, east) [m].")
    height_m: float = Field(10.0, gt=0, description="Top above ground [m].")

    @model_validator(mode="after")
    def _shape(self) -> Obstacle:
        if self.kind == "cylinder" and (self.center_m is None or self.radius_m is None):
            raise ValueError("a cylinder needs center_m and radius_m")
        if self.kind == "polygon" and (self.vertices_m is None or len(self.vertices_m) < 3):
            raise ValueError("a polygon needs at least 3 vertices_m")
        return self


class WindConfig(_Model):
    mean_m_s: Vec3 = Field((0.0, 0.0, 0.0), description="Constant wind, world NED [m/s].")
    gust_std_m_s: float = Field(0.0, ge=0, description="Gust standard deviation [m/s].")
    gust_time_constant_s: float = Field(2.0, gt=0, description="Gust correlation time [s].")


class FieldTransmitter(_Model):
    position_m: Vec3 = Field(description="Virtual transmitter, world NED [m].")
    power: float = Field(1.0, gt=0, description="Dimensionless power P_j of eq. (13).")


class FieldSensorConfig(_Model):
    """The simulator's field sensor: eq. (13) of virtual transmitters at each vehicle's true
    position, sent as NAMED_VALUE_FLOAT "FIELD" (gcs.sim_vehicle.sensors.FieldSensor)."""

    enabled: bool = True
    transmitters: list[FieldTransmitter] = Field(
        [], description="Empty = the fss planner's [planner.params] transmitters (if any)."
    )
    rate_hz: float = Field(10.0, gt=0, le=1000, description="Sample rate [Hz].")
    noise_rel: float | None = Field(
        None, ge=0, description="Relative noise std; none = the fss planner's noise_rel (or 0)."
    )
    noise_abs: float | None = Field(None, ge=0, description="Additive noise std; none = planner's.")
    delay_s: float = Field(0.0, ge=0, description="Measurement-to-output latency [s].")
    dropout: float = Field(0.0, ge=0, le=1, description="Probability a sample is lost.")


class WorldConfig(_Model):
    static_patterns: list[StaticPattern] = []
    obstacles: list[Obstacle] = []
    no_fly_zones: list[Obstacle] = []
    workspace_m: list[Vec2] | None = Field(
        None, description="Workspace border polygon (north, east) [m]; none = unbounded."
    )
    wind: WindConfig = WindConfig()
    field_sensor: FieldSensorConfig = FieldSensorConfig()
    faults: list[str] = Field(
        [],
        description="Simulator faults, KIND[=VALUE][@SYSIDS][:START-END] "
        "(see gcs.sim_vehicle.faults), e.g. 'loss=20', 'outage@2:10-15'.",
    )


class ScenarioVehicle(_Model):
    """A vehicle taking part in a scenario: its config file and initial state."""

    config: ExistingFile = Field(description="Vehicle TOML file.")
    sysid: int | None = Field(None, ge=1, le=250, description="Override the file's sysid.")
    name: str | None = Field(None, description="Override the file's name.")
    pattern_id: int | None = Field(
        None, ge=0, lt=71, description="Override the ID of the pattern this vehicle carries."
    )
    target: str | None = Field(
        None,
        description="Override the onboard target spec (docs/ONBOARD.md), e.g. "
        "'pattern:1@2.5,0,-0.25;moving' to follow the vehicle carrying pattern 1.",
    )
    initial_position_m: Vec3 = Field((0.0, 0.0, 0.0), description="World NED [m] (z=0 ground).")
    initial_yaw_deg: float = 0.0
    role: str = Field("", description="Free text: leader, follower-1, …")

    vehicle: VehicleConfig | None = Field(None, exclude=True, description="Set by the loader.")


class PlannerConfig(_Model):
    name: Literal["none", "hover", "formation", "fss", "coverage"] = "none"
    params: dict[str, Any] = Field(
        {}, description="Planner parameters; typed per planner in gcs/planner_params.py."
    )

    @model_validator(mode="after")
    def _typed_params(self) -> PlannerConfig:
        validate_params(self.name, self.params)
        return self

    def typed_params(self) -> Any:
        """The validated parameter model of the named planner (None for none/hover)."""
        return validate_params(self.name, self.params)


class ScenarioConfig(_Model):
    name: str = Field(min_length=1)
    description: str = ""
    duration_s: float = Field(60.0, gt=0)
    seed: int = 0
    vehicles: list[ScenarioVehicle] = Field(min_length=1)
    world: WorldConfig = WorldConfig()
    planner: PlannerConfig = PlannerConfig()

    source_file: Path | None = Field(None, exclude=True)

    @property
    def resolved_vehicles(self) -> list[VehicleConfig]:
        """The vehicles with the scenario's sysid/name overrides applied."""
        out = []
        for sv in self.vehicles:
            assert sv.vehicle is not None
            upd: dict[str, Any] = {}
            if sv.sysid is not None:
                upd["sysid"] = sv.sysid
            if sv.name is not None:
                upd["name"] = sv.name
            if sv.pattern_id is not None:
                upd["pattern"] = sv.vehicle.pattern.model_copy(update={"id": sv.pattern_id})
            if sv.target is not None:
                upd["onboard"] = sv.vehicle.onboard.model_copy(update={"target": sv.target})
            out.append(sv.vehicle.model_copy(update=upd))
        return out

    @model_validator(mode="after")
    def _unique(self) -> ScenarioConfig:
        ids = [sv.sysid for sv in self.vehicles if sv.sysid is not None]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"duplicate vehicle sysid {sorted(dup)}")
        return self


# --------------------------------------------------------------------------------------------
# loading


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _describe(err: dict[str, Any]) -> str:
    kind = err["type"]
    given = err.get("input")
    if kind == "missing":
        return "missing required field"
    if kind == "extra_forbidden":
        return "unknown field (check the spelling; see `gcs config show` of an example)"
    msg = str(err["msg"])
    msg = msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")
    if kind == "finite_number":
        return f"{given!r} is not finite"
    if kind == "string_pattern_mismatch":
        return f"expected only letters, digits, '_', '.', '-' (no spaces), got {given!r}"
    if kind in {"literal_error", "enum"}:
        return f"{msg[0].lower()}{msg[1:]}, got {given!r}"
    if isinstance(given, (str, int, float, bool)) and kind != "value_error":
        return f"{msg[0].lower()}{msg[1:]}, got {given!r}"
    return msg[0].lower() + msg[1:] if msg else kind


def _problems(err: ValidationError, file: str, prefix: str = "") -> list[ConfigProblem]:
    probs = []
    for e in err.errors():
        loc = _loc(tuple(e["loc"]))
        field = f"{prefix}.{loc}" if prefix and loc else (prefix or loc)
        probs.append(ConfigProblem(file, field, _describe(dict(e))))
    return probs


def _read_toml(path: Path) -> dict[str, Any]:
    """A TOML file through the input gate (size, regular file, nesting): ConfigError if not."""
    from gcs.inputs import InputError, load_toml

    try:
        return load_toml(path, "config")
    except InputError as e:
        raise ConfigError([ConfigProblem(e.path, "", e.reason)]) from None


def vehicle_from_dict(data: dict[str, Any], path: Path) -> VehicleConfig:
    """Validate a vehicle mapping read from ``path`` (paths resolve against its folder)."""
    try:
        cfg = VehicleConfig.model_validate(data, context={"base_dir": path.parent})
    except ValidationError as e:
        raise ConfigError(_problems(e, str(path))) from None
    return cfg.model_copy(update={"source_file": path})


def _kind(data: dict[str, Any]) -> str | None:
    """'vehicle' or 'scenario' when a TOML mapping is clearly one of them, else None."""
    if "vehicles" in data and "board" not in data:
        return "scenario"
    if "board" in data and "vehicles" not in data:
        return "vehicle"
    return None


def _expect(data: dict[str, Any], path: Path, want: str) -> None:
    """One problem, not one per field, when a file of the other kind is given."""
    got = _kind(data)
    if got is not None and got != want:
        hint = {
            "scenario": "a scenario lists [[vehicles]] with config = VEHICLE.toml "
            "(hil_configs/scenarios/)",
            "vehicle": "a vehicle file has [board], [camera], [pattern] … (hil_configs/vehicles/)",
        }[want]
        raise ConfigError(
            [ConfigProblem(str(path), "", f"a {got} file, not a {want} file; {hint}")]
        )


def check_references(cfg: VehicleConfig) -> None:
    """Read every file a vehicle names through the input gate and check it: the camera
    calibration (a plausible camera, gcs.vision.camera) and the signing key when it exists
    (gcs.links.signing).  ConfigError ``VEHICLE: FIELD: FILE: reason`` for the first bad one."""
    from gcs.errors import DataError
    from gcs.links.signing import read_key
    from gcs.vision.camera import CameraModel

    where = str(cfg.source_file) if cfg.source_file is not None else "vehicle"
    checks: list[tuple[str, Any]] = [
        ("camera.calibration", lambda: CameraModel.load(cfg.camera.calibration))
    ]
    key = cfg.ground.signing_key
    if key is not None and key.exists():
        checks.append(("ground.signing_key", lambda: read_key(key)))
    for field, check in checks:
        try:
            check()
        except DataError as e:
            raise ConfigError([ConfigProblem(where, field, str(e))]) from None


def load_vehicle(path: str | Path) -> VehicleConfig:
    """Load and validate a vehicle TOML file and the files it names (check_references)."""
    path = Path(path)
    data = _read_toml(path)
    _expect(data, path, "vehicle")
    cfg = vehicle_from_dict(data, path)
    check_references(cfg)
    return cfg


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Load a scenario TOML file and every vehicle file it names; all problems at once."""
    path = Path(path)
    data = _read_toml(path)
    _expect(data, path, "scenario")
    try:
        cfg = ScenarioConfig.model_validate(data, context={"base_dir": path.parent})
    except ValidationError as e:
        raise ConfigError(_problems(e, str(path))) from None
    problems: list[ConfigProblem] = []
    vehicles = []
    for sv in cfg.vehicles:
        try:
            v = load_vehicle(sv.config)
        except ConfigError as e:
            problems.extend(e.problems)
            continue
        vehicles.append(sv.model_copy(update={"vehicle": v}))
    if problems:
        raise ConfigError(list(dict.fromkeys(problems)))  # a file named twice: said once
    cfg = cfg.model_copy(update={"vehicles": vehicles, "source_file": path})
    sysids = [v.sysid for v in cfg.resolved_vehicles]
    dup = sorted({i for i in sysids if sysids.count(i) > 1})
    if dup:
        raise ConfigError(
            [
                ConfigProblem(
                    str(path),
                    "vehicles",
                    f"two vehicles share sysid {dup} (set `sysid` per vehicle in the scenario)",
                )
            ]
        )
    return cfg


ConfigKind = Literal["vehicle", "scenario", "camera"]


def detect_kind(path: Path) -> ConfigKind:
    """Guess what a config file is: camera YAML, scenario TOML (has ``vehicles``) or vehicle."""
    if path.suffix.lower() in {".yaml", ".yml"}:
        return "camera"
    data = _read_toml(path)
    return "scenario" if "vehicles" in data else "vehicle"


def load_any(path: str | Path) -> tuple[ConfigKind, Any]:
    """Load a vehicle, scenario or camera file, whichever it is."""
    path = Path(path)
    if not path.exists():
        raise ConfigError([ConfigProblem(str(path), "", "file not found")])
    kind = detect_kind(path)
    if kind == "camera":
        from gcs.errors import DataError
        from gcs.inputs import InputError
        from gcs.vision.camera import CameraModel

        try:
            return kind, CameraModel.load(path)
        except InputError as e:  # its path may carry :LINE:COLUMN
            raise ConfigError([ConfigProblem(e.path, "", e.reason)]) from None
        except DataError as e:
            raise ConfigError([ConfigProblem(str(path), "", str(e).split(": ", 1)[-1])]) from None
    if kind == "scenario":
        return kind, load_scenario(path)
    return kind, load_vehicle(path)

"""Small shared types that cross package boundaries (docs/ARCHITECTURE.md, "Packages").

Frames: camera optical (x right, y down, z forward), body FRD, world/odometry NED.  Units SI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, slots=True)
class Detection:
    """One ring pattern found in one camera frame.

    position_m: pattern centre in the camera optical frame [m] (eq. 7).
    normal: unit normal of the pattern plane in the camera optical frame, pointing towards the
        camera (z component < 0).
    pixel: ellipse centre in distorted image pixels [px].
    axes_px: ellipse semi-axes (major, minor) in distorted image pixels [px] (eq. 4).
    roundness: |rho_out| of eq. (1) (0 for a perfect circle).
    bw_ratio: measured inner-white / outer-black area ratio.
    quality: 0..1, higher is better (final test (5) margin, edge contrast, size).
    pattern_id: the pattern's identity, or None for a plain ring / a code not read yet: confirmed
        by this frame's code read, or kept by tracking from earlier reads (position gating) when
        this frame's read failed or was skipped (:mod:`gcs.vision.ids`).
    angle_rad: in-plane rotation of the ID code (when this frame read it).
    occluded_fraction: share of the outer boundary hidden, merged with another blob or otherwise
        without support in the fit (0..1).
    position_cov: 3x3 covariance of ``position_m`` [m^2] (camera optical frame), None if unknown;
        it grows with ``occluded_fraction``.
    id_read: True when this frame's own code read gave ``pattern_id``.
    """

    position_m: tuple[float, float, float]
    normal: tuple[float, float, float]
    pixel: tuple[float, float]
    axes_px: tuple[float, float]
    roundness: float
    bw_ratio: float
    quality: float
    pattern_id: int | None = None
    angle_rad: float | None = None
    occluded_fraction: float = 0.0
    position_cov: tuple[tuple[float, float, float], ...] | None = None
    id_read: bool = False

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.position_m))


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """What the position controller (eq. 9) sends to a flight board.

    roll_rad, pitch_rad: desired attitude (FRD body, rad), positive roll = right wing down,
        positive pitch = nose up (MAVLink/aerospace convention).
    yaw_rate_rad_s: desired yaw rate (rad/s, positive clockwise seen from above).
    thrust: collective thrust as a fraction 0..1 of the board's maximum.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    thrust: float


@dataclass(frozen=True, slots=True)
class BoardTelemetry:
    """What a flight board reports (the fields a board does not provide are None).

    time_s: the clock time the sample was received [s].
    roll_rad, pitch_rad, yaw_rad: attitude (FRD body w.r.t. NED) [rad].
    altitude_m: height above ground (sonar / barometer) [m], positive up.
    battery_v: battery voltage [V].
    armed: motors armed.
    """

    time_s: float
    roll_rad: float | None = None
    pitch_rad: float | None = None
    yaw_rad: float | None = None
    altitude_m: float | None = None
    battery_v: float | None = None
    armed: bool | None = None
    extra: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class FlightBoard(Protocol):
    """One interface over the MikroKopter FlightCtrl and a MAVLink autopilot (docs/ARCHITECTURE.md, packages).

    Implementations live in ``gcs.links``; the onboard loop only sees this protocol.
    """

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        """Send one attitude/thrust setpoint (the implementation keeps it alive as required)."""
        ...

    def telemetry(self) -> BoardTelemetry | None:
        """The most recent telemetry, or None before the first sample."""
        ...

    def is_alive(self) -> bool:
        """False when the board has been silent for longer than its configured timeout."""
        ...

    def close(self) -> None: ...

"""Rotations and angles shared by every package (one home; docs/ARCHITECTURE.md conventions).

Conventions: aerospace ZYX Euler angles (yaw about z, then pitch about y, then roll about x),
body FRD, world NED, quaternions as (w, x, y, z) in MAVLink's order, angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

FACINGS: dict[str, np.ndarray] = {
    "forward": np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float),
    "backward": np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], dtype=float),
    "right": np.array([[-1, 0, 0], [0, 0, 1], [0, 1, 0]], dtype=float),
    "left": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float),
    # down-looking: image top towards the nose (optical -y = body x)
    "down": np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float),
    "up": np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float),
}
"""Camera optical frame (x right, y down, z forward) in body FRD for each named facing: the
columns are the optical x, y, z axes in body coordinates."""


def rotation_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) @ Ry(pitch) @ Rx(roll): body FRD -> world NED."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    """Quaternion (w, x, y, z) of ZYX Euler angles (the rotation of :func:`rotation_zyx`)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def euler_from_quat(q: list[float] | tuple[float, ...] | np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a quaternion (w, x, y, z); it need not be normalised."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or an array of angles) to [-pi, pi) [rad]."""
    return (a + math.pi) % (2 * math.pi) - math.pi

"""Coordinate frames of the onboard process and the rotations between them (paper Sect. 4.1,
Fig. 4).

Frames (docs/ARCHITECTURE.md): camera optical C (x right, y down, z forward), body B (FRD), the *IMU frame*
I of the paper and the odometry frame O.

* **I (IMU / heading frame)**: the body frame with roll and pitch removed — x forward and
  horizontal, y right and horizontal, z down.  A body vector goes to I by
  ``v_I = Ry(pitch) @ Rx(roll) @ v_B`` (the measured IMU roll ψ and pitch θ, eq. 8 notation).
* **O (odometry frame)**: NED-aligned through the board's yaw, origin where the estimator started
  (PX4Flow odometry).  ``v_O = Rz(yaw) @ v_I = R(roll, pitch, yaw) @ v_B`` with the ZYX rotation
  of :func:`gcs.geometry.rotation_zyx`.

Rotations and angle wrapping come from :mod:`gcs.geometry` (one home for every package).

Angles in radians.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.geometry import rotation_zyx


def R_imu_body(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """3x3 rotation body FRD → IMU/heading frame I: ``Ry(pitch) @ Rx(roll)``."""
    return rotation_zyx(roll_rad, pitch_rad, 0.0)


def R_odom_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """3x3 rotation body FRD → odometry frame O: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    return rotation_zyx(roll_rad, pitch_rad, yaw_rad)


def odom_to_imu(v_O: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Vector(s) in O → I: ``Rz(yaw)^T v`` (only the heading is removed)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    v = np.asarray(v_O, dtype=float)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def imu_to_odom(v_I: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Vector(s) in I → O: ``Rz(yaw) v``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    v = np.asarray(v_I, dtype=float)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

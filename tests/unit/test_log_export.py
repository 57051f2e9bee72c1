"""The NED/FRD → ENU/FLU orientation of the MCAP export: the body's forward and down axes
land where the NED attitude says, whatever the angles."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gcs.onboard.log_export import quaternion_enu_flu

angle = st.floats(-math.pi, math.pi, allow_nan=False)


def _ned_to_enu(v: np.ndarray) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]])


@given(angle, st.floats(-1.5, 1.5), angle)
def test_axes_agree(roll, pitch, yaw):
    r_ned_frd = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    r_enu_flu = Rotation.from_quat(quaternion_enu_flu(roll, pitch, yaw))
    forward_ned = r_ned_frd.apply([1.0, 0.0, 0.0])
    down_ned = r_ned_frd.apply([0.0, 0.0, 1.0])
    # FLU forward is FRD forward; FLU up is FRD's -down
    assert np.allclose(r_enu_flu.apply([1.0, 0.0, 0.0]), _ned_to_enu(forward_ned), atol=1e-9)
    assert np.allclose(r_enu_flu.apply([0.0, 0.0, 1.0]), -_ned_to_enu(down_ned), atol=1e-9)


@given(angle, st.floats(-1.5, 1.5), angle)
def test_same_rotation_as_scipy(roll, pitch, yaw):
    r_ned_frd = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    t = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    want = Rotation.from_matrix(t @ r_ned_frd @ np.diag([1.0, -1, -1]))
    got = Rotation.from_quat(quaternion_enu_flu(roll, pitch, yaw))
    assert (want.inv() * got).magnitude() < 1e-9
    assert quaternion_enu_flu(roll, pitch, yaw)[3] >= 0


def test_north_is_ninety_degrees_in_enu():
    x, y, z, w = quaternion_enu_flu(0.0, 0.0, 0.0)
    assert (x, y) == (0.0, 0.0) and math.isclose(2 * math.atan2(z, w), math.pi / 2)

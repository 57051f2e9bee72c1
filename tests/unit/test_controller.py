"""Eq. (9) controller against a plain transcription, hand-worked cases and a closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.config import ControllerConfig, ModelConfig, rotation_zyx
from gcs.geometry import wrap_angle
from gcs.onboard.controller import PositionController
from gcs.onboard.coords import R_imu_body, R_odom_body, odom_to_imu

CFG = ControllerConfig()
HOVER = ModelConfig().hover_thrust


def plain_eq9(e, de, integ, c=CFG, hover=HOVER):
    """Eq. (9) transcribed literally (FRD signs of the module docstring), no limits."""
    theta = -(c.kp * e[0] + c.kd * de[0] + c.ki * integ[0])
    psi = c.kp * e[1] + c.kd * de[1] + c.ki * integ[1]
    u = hover - (c.lp * e[2] + c.ld * de[2] + c.li * integ[2])
    return psi, theta, u


def test_matches_plain_transcription_without_limits():
    ctl = PositionController(CFG, HOVER, tilt_compensation=False)
    rng = np.random.default_rng(1)
    integ = np.zeros(3)
    t = 0.0
    for k in range(50):
        e = rng.normal(0, 0.1, 3)
        de = rng.normal(0, 0.1, 3)
        dt = 0.0 if k == 0 else 1 / 30
        t += dt
        integ = integ + e * dt
        out = ctl.update(t, e, de)
        roll, pitch, thrust = plain_eq9(e, de, integ)
        assert out.setpoint.roll_rad == pytest.approx(roll, abs=1e-12)
        assert out.setpoint.pitch_rad == pytest.approx(pitch, abs=1e-12)
        assert out.setpoint.thrust == pytest.approx(thrust, abs=1e-12)
        assert not out.saturated


def test_hand_worked_case():
    # kp=0.30 ki=0.03: error 0.2 m forward held for 10 steps of 0.1 s (first step dt=0)
    ctl = PositionController(CFG, HOVER)
    for k in range(10):
        out = ctl.update(0.1 * k, np.array([0.2, 0.0, 0.0]), np.zeros(3))
    assert out.integral_m_s[0] == pytest.approx(0.18)
    assert out.setpoint.pitch_rad == pytest.approx(-(0.3 * 0.2 + 0.03 * 0.18))  # nose down
    assert out.setpoint.roll_rad == 0.0
    # moving right needs right wing down; vehicle moving forward at 1 m/s (de_x = -1) brakes
    ctl.reset()
    out = ctl.update(0.0, np.array([0.0, 0.1, 0.0]), np.array([-0.2, 0.0, 0.0]))
    assert out.setpoint.roll_rad == pytest.approx(0.03)
    assert out.setpoint.pitch_rad == pytest.approx(0.35 * 0.2)  # nose up: brake
    # must climb 0.1 m: thrust above hover by lp * 0.1
    out = ctl.update(0.0, np.array([0.0, 0.0, -0.1]), np.zeros(3))
    assert out.setpoint.thrust == pytest.approx(HOVER + 0.025)


def test_tilt_compensation_divides_by_cos():
    ctl = PositionController(CFG, HOVER)
    out = ctl.update(0.0, np.zeros(3), np.zeros(3), roll_rad=0.2, pitch_rad=0.1)
    assert out.setpoint.thrust == pytest.approx(HOVER / (math.cos(0.2) * math.cos(0.1)))


@settings(max_examples=60, deadline=None)
@given(
    ex=st.floats(-20, 20),
    ey=st.floats(-20, 20),
    ez=st.floats(-20, 20),
    vx=st.floats(-5, 5),
    vy=st.floats(-5, 5),
)
def test_limits_hold_and_direction_is_kept(ex, ey, ez, vx, vy):
    ctl = PositionController(CFG, HOVER)
    out = ctl.update(0.0, np.array([ex, ey, ez]), np.array([vx, vy, 0.0]))
    sp = out.setpoint
    assert math.hypot(sp.roll_rad, sp.pitch_rad) <= math.radians(CFG.max_tilt_deg) + 1e-9
    assert CFG.thrust_min <= sp.thrust <= CFG.thrust_max
    roll, pitch, _ = plain_eq9([ex, ey, ez], [vx, vy, 0.0], [0, 0, 0])
    n = math.hypot(roll, pitch)
    if n > 1e-6:  # scaled, not clipped per axis: same direction
        assert sp.roll_rad * pitch == pytest.approx(sp.pitch_rad * roll, abs=1e-9)


def test_anti_windup_clamps_and_freezes():
    ctl = PositionController(CFG, HOVER)
    for k in range(600):  # 20 s of a 5 m error: output saturated all the time
        out = ctl.update(k / 30, np.array([5.0, 0.0, -5.0]), np.zeros(3))
    assert out.saturated
    assert abs(out.integral_m_s[0]) <= CFG.integral_limit_m_s
    # saturated in the direction of the error -> integral did not grow at all
    assert out.integral_m_s[0] == 0.0
    assert out.integral_m_s[2] == 0.0
    # an unsaturated long error is clamped at the limit
    ctl.reset()
    for k in range(600):
        out = ctl.update(k / 30, np.array([0.1, 0.0, 0.0]), np.zeros(3))
    assert out.integral_m_s[0] == pytest.approx(CFG.integral_limit_m_s)


def test_yaw_hold_wraps():
    ctl = PositionController(CFG, HOVER)
    # the held reference starts at the measured yaw; a disturbance is corrected the short way
    ctl.update(0.0, np.zeros(3), np.zeros(3), yaw_rad=3.1, yaw_des_rad=3.1)
    out = ctl.update(0.0, np.zeros(3), np.zeros(3), yaw_rad=-3.1, yaw_des_rad=3.1)
    assert out.setpoint.yaw_rate_rad_s == pytest.approx(CFG.yaw_kp * wrap_angle(6.2))
    assert out.setpoint.yaw_rate_rad_s < 0  # the short way round
    out = ctl.update(0.0, np.zeros(3), np.zeros(3), yaw_rad=0.0, yaw_des_rad=None)
    assert out.setpoint.yaw_rate_rad_s == 0.0


def test_yaw_setpoint_is_rate_limited_the_short_way():
    slew = math.radians(30.0)
    ctl = PositionController(CFG, HOVER, yaw_slew_rad_s=slew)
    dt = 0.05
    out = ctl.update(0.0, np.zeros(3), np.zeros(3), yaw_rad=3.0, yaw_des_rad=-3.0)
    assert ctl.yaw_ref == pytest.approx(3.0) and out.setpoint.yaw_rate_rad_s == 0.0
    out = ctl.update(dt, np.zeros(3), np.zeros(3), yaw_rad=3.0, yaw_des_rad=-3.0)
    # the reference moved slew*dt towards -3.0 through pi (positive direction), feed-forward
    assert ctl.yaw_ref == pytest.approx(3.0 + slew * dt)
    assert out.setpoint.yaw_rate_rad_s == pytest.approx(slew + CFG.yaw_kp * slew * dt)
    # after long enough the reference sits on the set-point (wrapped) and the rate is only P
    for k in range(2, 40):
        out = ctl.update(k * dt, np.zeros(3), np.zeros(3), yaw_rad=-3.0, yaw_des_rad=-3.0)
    assert ctl.yaw_ref == pytest.approx(-3.0) and out.setpoint.yaw_rate_rad_s == 0.0
    # a large step never commands more than the slew feed-forward + P on the small lag
    ctl.reset()
    rates = []
    yaw = -3.0
    for k in range(200):
        out = ctl.update(k * dt, np.zeros(3), np.zeros(3), yaw_rad=yaw, yaw_des_rad=0.0)
        rates.append(out.setpoint.yaw_rate_rad_s)
        yaw += out.setpoint.yaw_rate_rad_s * dt
    assert max(rates) <= slew * 1.1 and min(rates) >= -0.05  # no reversal beyond a small settle
    assert yaw == pytest.approx(0.0, abs=0.01)


def test_frames_match_config_rotation():
    r, p, y = 0.1, -0.2, 2.0
    assert np.allclose(R_odom_body(r, p, y), rotation_zyx(r, p, y))
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(odom_to_imu(R_odom_body(r, p, y) @ v, y), R_imu_body(r, p) @ v)


def test_closed_loop_on_eq8_converges():
    """Controller + eq. (8) (plain transcription, NED/FRD) with a first-order attitude loop."""
    m = ModelConfig()
    ctl = PositionController(CFG, m.hover_thrust)
    g, dt = 9.80665, 0.005
    pos, vel = np.array([1.0, -0.8, -1.0]), np.zeros(3)
    att = np.zeros(3)  # roll, pitch, yaw
    target = np.array([0.0, 0.0, -1.5])
    sp = None
    for k in range(int(15 / dt)):
        t = k * dt
        if k % 6 == 0:  # ~33 Hz controller
            e = odom_to_imu(target - pos, att[2])
            de = odom_to_imu(-vel, att[2])
            sp = ctl.update(
                t, e, de, roll_rad=att[0], pitch_rad=att[1], yaw_rad=att[2], yaw_des_rad=0.3
            ).setpoint
        a = 1 - math.exp(-dt / m.attitude_time_constant_s)
        att[0] += (sp.roll_rad - att[0]) * a
        att[1] += (sp.pitch_rad - att[1]) * a
        att[2] += sp.yaw_rate_rad_s * dt
        U = sp.thrust * m.max_thrust_n
        R = rotation_zyx(*att)
        acc = R @ np.array([0, 0, -U / m.mass_kg]) + np.array([0, 0, g]) - m.drag_per_s * vel
        vel = vel + acc * dt
        pos = pos + vel * dt
    assert np.linalg.norm(pos - target) < 0.05
    assert np.linalg.norm(vel) < 0.05
    assert att[2] == pytest.approx(0.3, abs=0.01)


def test_pattern_hold_turns_at_the_slew_rate_and_keeps_the_world_offset():
    """eq. (8) + eq. (9) + a pattern target with a yaw set-point: the vehicle turns to 90 deg
    at <= the slew rate and ends with the pattern 2.5 m east of it (offset in the set-point
    heading frame), not swung around during the turn."""
    from gcs.onboard.estimator import Estimate
    from gcs.onboard.targets import PatternHold

    m = ModelConfig()
    slew = math.radians(45.0)
    ctl = PositionController(CFG, m.hover_thrust, yaw_slew_rad_s=slew)
    tgt = PatternHold(0, (2.5, 0.0, 0.0), yaw_deg=90.0)
    pattern = np.array([0.0, 2.5, -1.5])
    g, dt = 9.80665, 0.005
    pos, vel, att = np.array([0.0, 0.0, -1.5]), np.zeros(3), np.zeros(3)
    sp, rates, worst = None, [], 0.0
    for k in range(int(12 / dt)):
        t = k * dt
        if k % 6 == 0:
            est = Estimate(t, pos.copy(), vel.copy(), pattern - pos, np.eye(3), True, 0.0, True,
                           att[2])  # fmt: skip
            ref = tgt.reference(t, est)
            sp = ctl.update(t, ref.error_I, ref.error_rate_I, roll_rad=att[0],
                            pitch_rad=att[1], yaw_rad=att[2],
                            yaw_des_rad=math.radians(tgt.yaw_deg)).setpoint  # fmt: skip
            rates.append(sp.yaw_rate_rad_s)
        a = 1 - math.exp(-dt / m.attitude_time_constant_s)
        att[0] += (sp.roll_rad - att[0]) * a
        att[1] += (sp.pitch_rad - att[1]) * a
        att[2] += sp.yaw_rate_rad_s * dt
        U = sp.thrust * m.max_thrust_n
        acc = rotation_zyx(*att) @ np.array([0, 0, -U / m.mass_kg]) + np.array([0, 0, g])
        vel = vel + (acc - m.drag_per_s * vel) * dt
        pos = pos + vel * dt
        worst = max(worst, float(np.linalg.norm(pos - np.array([0.0, 0.0, -1.5]))))
    assert att[2] == pytest.approx(math.pi / 2, abs=0.01)
    assert max(rates) <= slew * 1.15 and min(rates) >= -0.05
    assert np.allclose(pos, [0.0, 0.0, -1.5], atol=0.05)  # the world offset never changed
    assert worst < 0.1

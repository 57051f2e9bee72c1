"""Estimator: frame chain, N-consecutive rule, gating, coasting, delay replay, fusion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.config import CameraMount, rotation_zyx
from gcs.onboard.estimator import EstimatorParams, FlowSample, RelativeEstimator
from gcs.types import Detection

MOUNT = CameraMount(position_m=(0.12, 0.0, 0.02), facing="forward")


def det(p_cam, pid=0):
    return Detection(
        tuple(p_cam), (0.0, 0.0, -1.0), (320.0, 240.0), (20.0, 20.0), 0.0, 1.0, 1.0, pid
    )


def make(**kw):
    return RelativeEstimator(MOUNT.R_body_cam, MOUNT.position_m, EstimatorParams(**kw), target_id=0)


def plain_r(p_cam, roll, pitch, yaw):
    """r_O = R(roll, pitch, yaw) (R_body_cam p_C + t_cam), written out."""
    return rotation_zyx(roll, pitch, yaw) @ (
        MOUNT.R_body_cam @ np.array(p_cam) + np.array(MOUNT.position_m)
    )


@pytest.mark.parametrize("att", [(0, 0, 0), (0, 0, math.pi / 2), (0.1, -0.15, 0.7)])
def test_vision_frame_chain(att):
    est = make()
    p_cam = (0.3, -0.2, 2.5)
    est.add_attitude(0.0, *att)
    for k in range(3):
        est.add_detections(k / 30, [det(p_cam)])
    e = est.estimate(2 / 30)
    assert np.allclose(e.rel_m, plain_r(p_cam, *att), atol=1e-9)
    assert e.rel_valid


def test_forward_camera_level_hand_worked():
    # pattern 2.5 m on the optical axis of a forward camera 0.12 m ahead, 0.02 m below the
    # centre: 2.62 m ahead; yawed 90 deg (east) it is 2.62 m east
    est = make()
    est.add_attitude(0.0, 0.0, 0.0, math.pi / 2)
    for k in range(3):
        est.add_detections(k / 30, [det((0, 0, 2.5))])
    assert np.allclose(est.estimate(0.1).rel_m, [0.0, 2.62, 0.02], atol=1e-9)


def test_needs_n_consecutive_detections():
    est = make(confirm_frames=3)
    est.add_attitude(0.0, 0, 0, 0)
    assert est.add_detections(0.0, [det((0, 0, 2.5))]) is None
    assert est.add_detections(1 / 30, [det((0, 0, 2.5))]) is None
    assert est.add_detections(2 / 30, []) is None  # gap resets the count
    assert est.add_detections(3 / 30, [det((0, 0, 2.5))]) is None
    assert est.add_detections(4 / 30, [det((0, 0, 2.5))]) is None
    assert not est.estimate(4 / 30).rel_valid
    assert est.add_detections(5 / 30, [det((0, 0, 2.5))]) is not None
    assert est.estimate(5 / 30).rel_valid
    # other IDs don't count for the target
    est2 = make()
    for k in range(5):
        est2.add_detections(k / 30, [det((0, 0, 2.5), pid=7)])
    assert not est2.estimate(0.2).rel_valid
    assert est2.confirmed(7) and not est2.confirmed(0)


def test_outlier_is_gated_and_counted():
    est = make()
    est.add_attitude(0.0, 0, 0, 0)
    for k in range(30):
        est.add_detections(k / 30, [det((0, 0, 2.5))])
    before = est.estimate(1.0).rel_m.copy()
    est.add_detections(1.0, [det((1.0, 0, 2.5))])  # 1 m sideways jump
    assert est.stats["vision_rejected"] == 1
    assert np.allclose(est.estimate(1.0).rel_m, before, atol=1e-6)


def test_coasts_on_odometry_then_invalid():
    est = make(detection_hold_s=1.0)
    est.add_attitude(0.0, 0, 0, 0)
    for k in range(10):
        est.add_detections(k / 30, [det((0, 0, 2.5))])
        est.add_flow(FlowSample(k / 30, 0.0, 0.0, 255))
    t0 = 9 / 30
    r0 = est.estimate(t0).rel_m.copy()
    # vehicle flies forward at 0.4 m/s, pattern not seen
    for k in range(1, 25):
        est.add_flow(FlowSample(t0 + k * 0.05, 0.4, 0.0, 255))
    e = est.estimate(t0 + 1.2)
    assert 0.3 < r0[0] - e.rel_m[0] < 0.5  # ~0.4 m/s * 1.2 s minus the filter's lag
    assert not e.rel_valid
    assert est.estimate(t0 + 0.5).since_detection_s == pytest.approx(0.5)


def test_late_measurement_replay_equals_in_order_processing():
    rng = np.random.default_rng(3)
    events = []
    for k in range(60):
        t = k * 0.01
        events.append((t, "att", (0.02 * math.sin(t), -0.03, 0.1)))
        if k % 5 == 0:
            events.append((t + 0.001, "flow", FlowSample(t + 0.001, 0.1, -0.05, 200)))
        if k % 3 == 0:
            events.append((t + 0.002, "vis", [det((rng.normal(0, 0.01), 0, 2.5 + 0.01 * k))]))
    ordered = make()
    for t, kind, d in sorted(events, key=lambda e: e[0]):
        _feed(ordered, t, kind, d)
    late = make()
    # vision arrives 45 ms after its capture time
    queue = sorted(events, key=lambda e: e[0] + (0.045 if e[1] == "vis" else 0.0))
    for t, kind, d in queue:
        _feed(late, t, kind, d)
    assert late.stats["replays"] > 0
    a, b = ordered.estimate(0.7), late.estimate(0.7)
    assert np.allclose(a.rel_m, b.rel_m, atol=1e-9)
    assert np.allclose(a.vel_m_s, b.vel_m_s, atol=1e-9)
    assert np.allclose(a.rel_cov, b.rel_cov, atol=1e-12)


def _feed(est, t, kind, d):
    if kind == "att":
        est.add_attitude(t, *d)
    elif kind == "flow":
        est.add_flow(d)
    else:
        est.add_detections(t, d)


def test_too_late_is_dropped():
    est = make(history_s=0.2)
    for k in range(30):
        est.add_attitude(k * 0.02, 0, 0, 0)
    est.add_flow(FlowSample(0.1, 0.3, 0.0, 255))  # 0.48 s old, history 0.2 s
    assert est.stats["too_late"] == 1


def test_fusion_reduces_noise_and_sonar_slant():
    rng = np.random.default_rng(0)
    est = make()
    raw, fused = [], []
    for k in range(300):
        t = k / 30
        est.add_attitude(t, 0.0, 0.0, 0.0)
        if k % 2 == 0:
            est.add_flow(FlowSample(t, rng.normal(0, 0.04), rng.normal(0, 0.04), 255))
        z = 2.5 + rng.normal(0, 0.025)
        raw.append(z + 0.12)
        est.add_detections(t, [det((0, 0, z))])
        if k > 60:
            fused.append(est.estimate(t).rel_m[0])
    assert np.std(fused) < 0.6 * np.std(raw[61:])
    assert abs(np.mean(fused) - 2.62) < 0.01
    # slant range of a tilted sonar is projected to the vertical
    est.add_attitude(10.0, 0.2, 0.1, 0.0)
    est.add_altitude(10.0, 2.0, slant=True)
    assert est.estimate(10.0).pos_m[2] == pytest.approx(-2.0 * math.cos(0.2) * math.cos(0.1))
    assert est.estimate(10.0).alt_valid


def test_flow_rotated_by_yaw_and_quality_gate():
    est = make()
    est.add_attitude(0.0, 0.0, 0.0, math.pi / 2)
    for k in range(20):
        est.add_flow(FlowSample(0.05 * k, 0.5, 0.0, 255))
    v = est.estimate(1.0).vel_m_s
    assert v[1] == pytest.approx(0.5, abs=0.05) and abs(v[0]) < 0.05
    est.add_flow(FlowSample(1.05, -3.0, 0.0, 10))  # bad quality: ignored
    assert est.estimate(1.05).vel_m_s[1] == pytest.approx(v[1], abs=0.05)


def test_without_target_id_any_confirmed_id_is_used():
    """target_id None means "any ID" (the class docstring): read IDs are used too, each only
    once its own ID was confirmed in N frames, the one nearest the prediction when several (if
    only unread IDs, pattern_id None, were used, an odometry-hovering vehicle would relay none
    of its neighbours' patterns)."""
    est = RelativeEstimator(MOUNT.R_body_cam, MOUNT.position_m, EstimatorParams(), target_id=None)
    est.add_attitude(0.0, 0, 0, 0)
    used = [est.add_detections(k / 30, [det((0, 0, 2.5), pid=12)]) for k in range(4)]
    assert used[:2] == [None, None] and used[2] is not None and used[2].pattern_id == 12
    assert est.estimate(4 / 30).rel_valid
    np.testing.assert_allclose(est.estimate(4 / 30).rel_m, plain_r((0, 0, 2.5), 0, 0, 0), atol=0.02)
    # a second, newly seen pattern: the one nearest the prediction (12) stays in use
    for k in range(4, 8):
        g = est.add_detections(k / 30, [det((1.0, 0, 2.0), pid=13), det((0.01, 0, 2.5), pid=12)])
        assert g is not None and g.pattern_id == 12
    assert est.confirmed(13)
    # unread IDs still count
    est2 = RelativeEstimator(MOUNT.R_body_cam, MOUNT.position_m, EstimatorParams(), target_id=None)
    est2.add_attitude(0.0, 0, 0, 0)
    got2 = [est2.add_detections(k / 30, [det((0, 0, 2.5), pid=None)]) for k in range(3)]
    assert got2[:2] == [None, None] and got2[2] is not None


def test_flow_is_body_frame_velocity_under_tilt():
    """The PX4Flow's flow_comp_m_x/y is the ground velocity in the tilted sensor (body) frame
    — the simulator gives (R^T v)[:2], as a body-mounted sensor sees it — so the update is
    z = (R(roll, pitch, yaw)^T v)[:2], not the yaw-only rotation (which misread a tilted,
    climbing vehicle's velocity by (1 - cos) of the tilt plus sin(tilt) x the vertical speed:
    here by 0.035 m/s)."""
    roll, pitch, yaw = math.radians(8), math.radians(-12), math.radians(30)
    v = np.array([0.8, 0.3, 0.25])  # NED [m/s], descending
    R = rotation_zyx(roll, pitch, yaw)
    vb = R.T @ v
    est = make(use_attitude_input=False, drag_per_s=0.0)  # a constant-velocity model
    for k in range(60):
        t = 0.05 * k
        est.add_attitude(t, roll, pitch, yaw)
        est.add_altitude(t, 2.0 - v[2] * t)
        est.add_flow(FlowSample(t + 0.001, float(vb[0]), float(vb[1]), 255))
    got = est.estimate(3.0).vel_m_s
    np.testing.assert_allclose(got, v, atol=0.005)


def _on_the_ground_below_hover(est, seconds=1.0, ratio=0.5):
    """A vehicle standing on the ground at ``ratio`` x hover thrust, level, no height sample
    (below the sonar's minimum range) and no usable flow: attitude and thrust at 50 Hz.
    Returns the vertical position of every state and prediction seen [m, NED]."""
    downs = []
    for k in range(int(seconds * 50) + 1):
        t = k / 50
        est.add_attitude(t, 0.0, 0.0, 0.0)
        est.add_thrust(t, ratio * 0.4, 0.4)
        est.add_flow(FlowSample(t, 0.0, 0.0, 0))  # quality 0: ignored
        downs += [float(est.x[2]), float(est.estimate(t + 0.03).pos_m[2])]
    return downs


def test_ground_bound_keeps_the_estimate_on_the_flat_ground():
    """The model has no ground reaction: below hover thrust, with no height sample, the thrust
    model sinks the estimate below the ground (p_z > 0, NED) — here ~2 m in 1 s at half hover
    thrust.  The ground bound keeps every state, every snapshot and every prediction on the
    ground, also after a late sample rolls the filter back and replays (module docstring)."""
    sunk = make(ground_bound=False)
    assert max(_on_the_ground_below_hover(sunk)) > 1.0  # the test would see a missing bound

    est = make()
    downs = _on_the_ground_below_hover(est)
    assert max(downs) <= 0.0
    e = est.estimate(1.2)
    assert e.pos_m[2] == 0.0 and e.vel_m_s[2] <= 0.0
    # late samples (zero thrust from 0.6 s on, an attitude sample): roll back and replay
    replays = est.stats["replays"]
    est.add_thrust(0.6, 0.0, 0.4)
    est.add_attitude(0.85, 0.0, 0.0, 0.0)
    assert est.stats["replays"] == replays + 2 and est.stats["too_late"] == 0
    assert est.x[2] <= 0.0 and max(s.x[2] for _, s in est._hist) <= 0.0
    assert est.estimate(1.0).pos_m[2] <= 0.0 and est.estimate(1.5).pos_m[2] <= 0.0
    # with thrust above hover the estimate may leave the ground: the bound is one-sided
    est.add_thrust(1.0, 0.6, 0.4)
    assert est.estimate(1.5).pos_m[2] < -0.1


def test_reanchor_height_puts_the_estimate_on_the_ground_copy_on_write():
    est = make()
    est.add_attitude(0.0, 0.0, 0.0, 0.0)
    est.add_altitude(0.0, 1.0)
    est.add_flow(FlowSample(0.05, 0.2, 0.0, 255))
    x_before = est.x
    held = x_before.copy()
    est.reanchor_height()
    assert est.x[2] == 0.0 and est.x[5] == 0.0
    np.testing.assert_array_equal(est.x[[0, 1, 3, 4, 6, 7, 8]], held[[0, 1, 3, 4, 6, 7, 8]])
    np.testing.assert_array_equal(x_before, held)  # the history's snapshot is not written

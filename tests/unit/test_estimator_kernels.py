"""The estimator's numba kernels against plain numpy formulas (CPU per frame): the
numpy code below is the filter's algebra as a plain transcription of the module docstring's
model, run side by side with the kernels on
random inputs and through a whole filter run with late samples, re-initialisations and gating.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.config import CameraMount
from gcs.onboard.estimator import (
    EstimatorParams,
    FlowSample,
    RelativeEstimator,
    _predict_kernel,
    _update_kernel,
)
from gcs.types import Detection


def predict_numpy(x, P, dt, a, c, qa_h, qa_z, qt):
    """p' = v, v' = a - c v, r' = -v: exact mean over dt, P' = F P F^T + Q (white accel.)."""
    fv = math.exp(-c * dt)
    gv = (1.0 - fv) / c if c > 0 else dt
    v0 = x[3:6]
    if c > 0:
        v_term = a / c
        v1 = v_term + (v0 - v_term) * fv
        dp = v_term * dt + (v0 - v_term) * gv
    else:
        v1 = v0 + a * dt
        dp = v0 * dt + 0.5 * a * dt * dt
    xn = x.copy()
    xn[0:3] = x[0:3] + dp
    xn[3:6] = v1
    xn[6:9] = x[6:9] - dp
    F = np.eye(9)
    for k in range(3):
        F[k, 3 + k] = gv
        F[3 + k, 3 + k] = fv
        F[6 + k, 3 + k] = -gv
    q3, q2 = dt**3 / 3.0, dt**2 / 2.0
    Q = np.zeros((9, 9))
    for k in range(3):
        qa = qa_z if k == 2 else qa_h
        ip, iv, ir = k, 3 + k, 6 + k
        Q[ip, ip] = qa * q3
        Q[ip, iv] = Q[iv, ip] = qa * q2
        Q[iv, iv] = qa * dt
        Q[ir, ir] = qa * q3 + qt * dt
        Q[ir, iv] = Q[iv, ir] = -qa * q2
        Q[ir, ip] = Q[ip, ir] = -qa * q3
    return xn, F @ P @ F.T + Q


def update_numpy(x, P, z, H, R, gate, only):
    """Gated Kalman update, gain rows outside ``only`` zeroed, Joseph form."""
    nu = z - H @ x
    S = H @ P @ H.T + R
    try:
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return False, x, P
    if gate is not None and float(nu @ Si @ nu) > gate:
        return False, x, P
    K = P @ H.T @ Si
    if only is not None:
        mask = np.zeros(9, dtype=bool)
        mask[only] = True
        K[~mask] = 0.0
    xn = x + K @ nu
    IKH = np.eye(9) - K @ H
    return True, xn, IKH @ P @ IKH.T + K @ R @ K.T


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("seed", range(20))
def test_predict_kernel_equals_numpy(seed):
    rng = np.random.default_rng(seed)
    x, P = rng.normal(size=9), _spd(rng, 9)
    dt = float(rng.uniform(1e-4, 0.2))
    a = rng.normal(size=3)
    c = 0.0 if seed % 5 == 0 else float(rng.uniform(0.1, 1.0))
    xe, Pe = predict_numpy(x, P, dt, a, c, 0.5, 4.0, 0.02)
    xk, Pk = _predict_kernel(x, P, dt, *a, c, 0.5, 4.0, 0.02)
    np.testing.assert_allclose(xk, xe, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Pk, Pe, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(30))
def test_update_kernel_equals_numpy(seed):
    rng = np.random.default_rng(100 + seed)
    m = 1 + seed % 3
    x, P = rng.normal(size=9), _spd(rng, 9)
    H = rng.normal(size=(m, 9))
    R = _spd(rng, m)
    z = H @ x + rng.normal(size=m) * (0.5 if seed % 2 else 5.0)
    gate = None if seed % 4 == 0 else 13.8
    only = slice(6, 9) if seed % 3 == 0 else None
    oke, xe, Pe = update_numpy(x, P, z, H, R, gate, only)
    lo, hi = (0, 9) if only is None else (6, 9)
    okk, xk, Pk = _update_kernel(x, P, z, H, R, -1.0 if gate is None else gate, lo, hi)
    assert okk == oke
    np.testing.assert_allclose(xk, xe, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Pk, Pe, rtol=1e-10, atol=1e-12)
    assert okk or (xk is x and Pk is P)  # a rejected update leaves the state as it was


def test_update_kernel_singular_innovation_is_not_used():
    x, P = np.zeros(9), np.zeros((9, 9))
    H = np.zeros((2, 9))
    ok, xk, Pk = _update_kernel(x, P, np.ones(2), H, np.zeros((2, 2)), -1.0, 0, 9)
    assert not ok and xk is x and Pk is P


class _NumpyEstimator(RelativeEstimator):
    """The filter with the numpy algebra it had before the kernels."""

    def _predict(self, x, P, dt, att):
        if dt <= 0:
            return x, P
        p = self.p
        qt = p.target_noise_moving if self.target_moving else p.target_noise_static
        a = np.array(self._accel_input(att))
        return predict_numpy(x, P, dt, a, p.drag_per_s, p.accel_noise, p.accel_noise_z, qt)

    def _update(self, z, H, R, gate, only=None):
        ok, self.x, self.P = update_numpy(self.x, self.P, np.asarray(z, float), H, R, gate, only)
        return ok


def _run(est, seed=3, n=900):
    """A hover in front of a pattern at 30 fps with 20 Hz attitude, thrust per step, 10 Hz flow
    with sonar; every 7th frame arrives after the telemetry of the next step (a replay), an
    outlier every 97 frames (gated), a detection gap at 10-12 s (re-initialisation)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = k / 30.0
        if k % 3 != 1:
            est.add_attitude(
                t, 0.02 * math.sin(t), -0.03 * math.cos(0.7 * t), 0.1 * math.sin(0.1 * t)
            )
        est.add_thrust(t, 0.5 + 0.02 * math.sin(2 * t), 0.5)
        if k % 3 == 0:
            est.add_flow(
                FlowSample(t - 0.01, 0.05 * math.sin(t) + rng.normal(0, 0.02),
                           rng.normal(0, 0.02), 200 if k % 31 else 10,
                           1.5 + rng.normal(0, 0.01))
            )  # fmt: skip
        if 300 <= k < 360:
            continue  # detection gap
        pos = np.array([0.1 * math.sin(0.3 * t), 0.05, 2.5]) + rng.normal(0, 0.01, 3)
        if k % 97 == 0:
            pos = pos + np.array([0.8, 0.0, 0.0])
        det = Detection(
            tuple(pos), (0.0, 0.0, -1.0), (320.0, 240.0), (20.0, 20.0), 0.0, 1.0, 1.0, 0
        )
        tf = t - 0.04 if k % 7 == 0 else t
        est.add_detections(tf, [det])
        e = est.estimate(t + 0.005)
        out.append(np.concatenate([e.pos_m, e.vel_m_s, e.rel_m, e.rel_cov.ravel()]))
    return np.array(out)


def test_filter_run_with_kernels_equals_numpy_filter():
    mount = CameraMount(position_m=(0.1, 0.0, 0.02), facing="forward")
    kw = dict(params=EstimatorParams(), target_id=0, target_moving=True)
    new = RelativeEstimator(mount.R_body_cam, mount.position_m, **kw)
    old = _NumpyEstimator(mount.R_body_cam, mount.position_m, **kw)
    a, b = _run(new), _run(old)
    assert new.stats == old.stats
    assert new.stats["replays"] > 50 and new.stats["vision_rejected"] > 0
    assert new.stats["reinit"] >= 1 and new.stats["flow_used"] > 200
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(new.P, old.P, rtol=0, atol=1e-9)

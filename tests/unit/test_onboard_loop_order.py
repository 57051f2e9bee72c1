"""The onboard loop hands a step's inputs — the frame's detections, the board telemetry and the
PX4Flow samples that arrived since the last step — to the estimator sorted by their time
stamps: the estimator then takes everything in time order (no roll-back and replay per frame),
and its estimate is the one of in-order processing."""

from __future__ import annotations

import numpy as np
from helpers import minimal_vehicle_cfg

from gcs.clock import SimClock
from gcs.onboard.estimator import EstimatorParams, FlowSample, RelativeEstimator
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target
from gcs.types import AttitudeSetpoint, BoardTelemetry, Detection

PERIOD = 1 / 30


class _Board:
    """One new attitude sample per step, stamped before or after the step's frame."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.k = 0
        self.last: BoardTelemetry | None = None

    def new_sample(self) -> None:
        self.k += 1
        t = self.clock.now() - (0.028 if self.k % 2 else 0.004)  # frame: now - 0.015
        roll = 0.01 * np.sin(9.0 * t)
        self.last = BoardTelemetry(t, roll, -0.5 * roll, 0.0, 1.5)

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        pass

    def telemetry(self) -> BoardTelemetry | None:
        return self.last

    def is_alive(self) -> bool:
        return True

    def close(self) -> None:
        pass


class _Flow:
    """PX4Flow reader stand-in: the samples queued since the last poll."""

    def __init__(self) -> None:
        self.queue: list[FlowSample] = []
        self.raw: list[bytes] = []

    def poll(self) -> list[FlowSample]:
        out, self.queue = self.queue, []
        return out


def test_step_inputs_enter_in_time_order_without_replays_and_match_in_order_processing():
    cfg = minimal_vehicle_cfg()
    clock = SimClock()
    board, flow = _Board(clock), _Flow()
    loop = OnboardLoop(
        cfg, board, None, clock, TargetManager(parse_target("pattern:5@2.5,0,0")),
        flow=flow, start_mode=Mode.TRACK,
    )  # fmt: skip
    # the reference: the same samples handed to a fresh estimator in time order
    ref = RelativeEstimator(
        cfg.camera.mount.R_body_cam, cfg.camera.mount.position_m,
        EstimatorParams(
            confirm_frames=cfg.onboard.confirm_frames,
            detection_hold_s=cfg.failsafe.detection_hold_s,
            drag_per_s=cfg.model.drag_per_s,
            min_quality=cfg.px4flow.min_quality,
        ),
        target_id=5,
    )  # fmt: skip
    for k in range(90):
        clock.advance(PERIOD)
        now = clock.now()
        board.new_sample()
        samples = []
        if k % 3 == 0:  # 10 Hz flow, one before and one after the frame on alternate steps
            ts = now - (0.025 if k % 2 else 0.008)
            samples = [FlowSample(ts, 0.02 * np.sin(k / 4), -0.01, 200, 1.5)]
            flow.queue = list(samples)
        t_frame = now - 0.015
        p = (0.02 * np.sin(k / 5), 0.01 * np.cos(k / 7), 2.5 + 0.01 * (k % 3))
        d = Detection(p, (0.0, 0.0, -1.0), (320.0, 240.0), (20.0, 20.0), 0.0, 1.0, 1.0, 5)
        info = loop.on_detections(t_frame, [d])
        tel = board.last
        assert tel is not None
        inputs = [
            (t_frame, 0, lambda t=t_frame, d=d: ref.add_detections(t, [d])),
            (tel.time_s, 1, lambda m=tel: ref.add_attitude(m.time_s, m.roll_rad, m.pitch_rad, 0.0)),
        ]
        inputs += [(s.time_s, 3, lambda s=s: ref.add_flow(s)) for s in samples]
        for _t, _k, fn in sorted(inputs, key=lambda x: (x[0], x[1])):
            fn()
        if info.setpoint is not None:
            ref.add_thrust(now, info.setpoint.thrust, cfg.model.hover_thrust)
    assert loop.est.stats["vision_used"] > 80 and loop.est.stats["flow_used"] >= 25
    assert loop.est.stats["replays"] == 0
    assert ref.stats["replays"] == 0
    a, b = loop.est.estimate(clock.now()), ref.estimate(clock.now())
    np.testing.assert_allclose(a.rel_m, b.rel_m, atol=1e-12)
    np.testing.assert_allclose(a.vel_m_s, b.vel_m_s, atol=1e-12)
    np.testing.assert_allclose(a.pos_m, b.pos_m, atol=1e-12)

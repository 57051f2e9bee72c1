"""``gcs bench onboard --processes``: the simulator's camera-stream statistics line (written by
CameraStreams.close to gcs sim's stderr) is found and read back from the run's sim.log."""

from __future__ import annotations

import json

from gcs.experiments.hover import sim_camera_stats


def test_camera_stats_line_is_read_back(tmp_path):
    stats = {"frames_rendered": 5400, "frames_sent": 5390, "frames_skipped": 3,
             "client_drops": 7, "render_cpu_ms_per_frame": 1.31, "render_cpu_s": 7.07,
             "render_workers": 2, "render_errors": 0}  # fmt: skip
    log = tmp_path / "sim.log"
    log.write_text(
        "running; Ctrl-C or SIGTERM stops\n"
        f"gcs sim: camera stats {json.dumps(stats)}\n"
        "stopped at t = 48.36 s simulated (1.00x real time, 3 events, 0 crashes)\n"
    )
    assert sim_camera_stats(log) == stats
    log.write_text("running\nstopped\n")
    assert sim_camera_stats(log) is None
    log.write_text("gcs sim: camera stats {broken\n")
    assert sim_camera_stats(log) is None
    assert sim_camera_stats(tmp_path / "missing.log") is None


def test_cpu_summary_per_frame_of_each_part():
    from gcs.bench.onboard import cpu_summary

    r = {
        "sim_cpu_cores": 0.3,
        "onboard_cpu_cores_total": 0.6,
        "sim_render": {"cpu_ms_per_frame": 2.0, "cpu_cores": 0.6},
        "vehicles": [
            {"frames": 600, "cpu_ms_per_frame": 2.4},
            {"frames": 590, "cpu_ms_per_frame": 2.0},
            {"frames": 0, "cpu_ms_per_frame": 9.9},  # no frames: not counted
        ],
    }
    c = cpu_summary(r)
    assert c["sim_main_ms"] == 1.0  # 0.3 cores over the wall time of 0.6 cores of 2 ms frames
    assert (c["onboard_ms_min"], c["onboard_ms_median"], c["onboard_ms_max"]) == (2.0, 2.2, 2.4)
    assert c["cores"]["total"] == 1.5


def test_chain_followers_hold_the_sonar_height_and_follow_the_one_ahead():
    """The benchmark chain: MAV 1 holds the static pattern with a relative z; MAV k follows
    MAV k-1's pattern with its height on the sonar (docs/ONBOARD.md "Chains and height")."""
    from gcs.config import load_vehicle
    from gcs.experiments.hover import HEIGHT_M, chain_setup
    from gcs.onboard.targets import PatternHold, parse_target

    base = load_vehicle("hil_configs/vehicles/mk1.toml")
    vs, static = chain_setup(4, base)
    tg = [parse_target(v.target) for v in vs]
    assert all(isinstance(t, PatternHold) for t in tg)
    assert tg[0].pattern_id == static[0]["id"] and tg[0].height_m is None
    for k in range(1, 4):
        assert tg[k].height_m == HEIGHT_M and tg[k].moving
        assert tg[k].pattern_id == vs[k - 1].cfg.pattern.id


def test_skips_in_flight_count_only_after_every_onboard_was_ready():
    from gcs.experiments.hover import skipped_in_flight

    cams = {"frames_skipped": 4, "skipped_at_s": [8.4, 8.5, 12.0, 15.1]}
    assert skipped_in_flight(cams, 9.55) == 2
    assert skipped_in_flight(cams, 20.0) == 0
    assert skipped_in_flight({"frames_skipped": 0, "skipped_at_s": []}, None) == 0
    assert skipped_in_flight(cams, None) is None
    # more skips than listed: the unlisted ones are later than the last listed one
    assert skipped_in_flight({"frames_skipped": 10, "skipped_at_s": [8.0, 12.0]}, 9.0) == 9
    assert skipped_in_flight({"frames_skipped": 10, "skipped_at_s": [8.0, 8.5]}, 9.0) is None

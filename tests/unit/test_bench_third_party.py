"""The equality `gcs bench ground --third-party` reports (gcs.bench.third_party_params)."""

from __future__ import annotations

import numpy as np

from gcs.bench.third_party_params import same_values


def test_same_values_to_float32_precision():
    ours = {"MPC_XY_VEL_MAX": 2.0, "SYS_AUTOSTART": 4001, "BAT_V_CHARGED": 4.05}
    theirs = {"MPC_XY_VEL_MAX": 2.0, "SYS_AUTOSTART": 4001.0,
              "BAT_V_CHARGED": float(np.float32(4.05))}  # fmt: skip
    assert same_values(theirs, ours)


def test_same_values_refuses_a_misread_integer_or_a_missing_name():
    ours = {"SYS_AUTOSTART": 4001, "MAV_TYPE": 2}
    assert not same_values({"SYS_AUTOSTART": 5.6e-42, "MAV_TYPE": 2}, ours)  # bytewise misread
    assert not same_values({"SYS_AUTOSTART": 4001}, ours)
    assert not same_values({"SYS_AUTOSTART": 4001, "MAV_TYPE": 2, "X": 0.0}, ours)

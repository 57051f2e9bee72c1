"""Parameter metadata: every parameter of the simulated autopilot and of the onboard process
has a range; values outside it (and NaN, ±inf) are refused at the vehicle with the old value
kept (hypothesis, both stores) and by the CLI before anything is sent (one line, exit 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner, Result

from gcs.cli.main import app
from gcs.config import load_vehicle
from gcs.errors import UsageError
from gcs.links.mav import metadata
from gcs.links.mav.params import is_int_type
from gcs.onboard.params import NAMES, OnboardParams, param_file
from gcs.onboard.targets import OdometryHover, TargetManager, follow_values
from gcs.paramdefs import PARAMS, config_to_params
from gcs.sim_vehicle import px4_params

ROOT = Path(__file__).resolve().parents[2]
VEHICLES = sorted((ROOT / "hil_configs" / "vehicles").glob("*.toml"))


def _inside(meta, x: float) -> bool:
    ok = math.isfinite(x) and meta.min <= x <= meta.max
    return ok and (not is_int_type(meta.type) or float(x).is_integer())


def test_every_parameter_has_metadata():
    assert set(metadata.ONBOARD) == set(NAMES)
    assert set(metadata.AUTOPILOT) == set(px4_params.default_params(1, 0.5, 0.5))
    for p in PARAMS:
        meta = metadata.lookup(p.name, p.component)
        assert meta is not None and meta.type == p.type, p.name
        assert meta.min <= meta.max and meta.description


def test_shipped_vehicle_files_are_inside_the_ranges():
    for path in VEHICLES:
        cfg = load_vehicle(path)
        for name, (d, value) in config_to_params(cfg, follow_values(cfg.onboard.target)).items():
            assert metadata.check(name, value, d.component) is None, (path.name, name, value)


_CFG = load_vehicle(VEHICLES[0])
_ONBOARD_NAMES = sorted(n for n in metadata.ONBOARD if not n.startswith("FOLL_"))
_extreme = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e40, -1e40, 3.4e38, -1.0, 0.0, 1e30, -1e30]),
)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_ONBOARD_NAMES + sorted(metadata.AUTOPILOT)), _extreme)
def test_vehicles_refuse_what_the_metadata_refuses(name, x):
    if name in metadata.ONBOARD:
        cfg = load_vehicle(VEHICLES[0])
        store = OnboardParams(
            cfg, TargetManager(OdometryHover()), param_file(Path("/nonexistent"), "x")
        )
        meta = metadata.ONBOARD[name]
        old = store.get(name)
        why = store.set(name, x, apply=False)
    else:
        store = px4_params.ParamStore(px4_params.default_params(1, 0.5, 0.5), None)
        meta = metadata.AUTOPILOT[name]
        old = store.get(name)
        why = store.set(name, x)
    if not _inside(meta, x):
        assert why is not None and store.get(name) == old, (name, x)


def _gcs(*args: str) -> Result:
    return CliRunner().invoke(app, list(args))


def test_cli_refuses_out_of_range_before_sending_and_shows_metadata(tmp_path):
    # gcs.cli.main prints a GcsError as "error: MESSAGE" and exits with its exit_code
    p = _gcs("params", "set", "MPC_XY_VEL_MAX", "1e40", "-c", "udpin:127.0.0.1:9")
    assert isinstance(p.exception, UsageError) and p.exception.exit_code == 2
    assert str(p.exception) == "params set: MPC_XY_VEL_MAX 1e+40 outside [0, 20] m/s"
    f = tmp_path / "bad.params"
    f.write_text("1\t1\tMPC_THR_HOVER\t3.4e38\t9\n")
    p = _gcs("params", "load", str(f), "-c", "udpin:127.0.0.1:9")
    assert isinstance(p.exception, UsageError)
    assert str(p.exception) == f"{f}:1: MPC_THR_HOVER 3.4e+38 outside [0.05, 0.95] norm"
    p = _gcs("params", "show", "MPC_XY_VEL_MAX", "CTL_KP", "--json")
    assert p.exit_code == 0, p.output
    got = {r["name"]: r for r in json.loads(p.stdout)["parameters"]}
    assert got["MPC_XY_VEL_MAX"] == {
        "component": 1, "name": "MPC_XY_VEL_MAX", "type": "REAL32", "min": 0, "max": 20,
        "unit": "m/s", "description": "maximum horizontal velocity",
    }  # fmt: skip
    assert got["CTL_KP"]["component"] == 191 and got["CTL_KP"]["unit"] == "rad/m"

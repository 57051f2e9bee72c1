"""``gcs sysid LOG…``: least-squares fit of the MAV model (eq. 8, paper Sect. 4.2) from the
onboard's own flight logs (CSV written by ``gcs onboard run``); each parameter with a 95 %
confidence interval and a ``[model]`` snippet for the vehicle TOML.  Refuses (exit 1, one line
naming the manoeuvre to fly) when the logs do not excite the model enough
(:mod:`gcs.onboard.sysid`); ``gcs experiment sysid`` flies those manoeuvres in the simulator.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import console, print_json
from gcs.errors import UsageError


def register(root: typer.Typer) -> None:
    root.command(
        "sysid", help="Fit the MAV model (tau, max thrust, drag) to flight logs, with intervals."
    )(sysid)


def result_dict(res: Any, mass_kg: float) -> dict[str, Any]:
    """The ``--json`` document of a :class:`gcs.onboard.sysid.SysidResult`."""

    def p(x: Any) -> dict[str, float]:
        return {"value": x.value, "ci95": x.ci95}

    return {
        "mass_kg": mass_kg,
        "flight_s": res.flight_s,
        "parameters": {
            "attitude_time_constant_s": p(res.attitude_time_constant_s),
            "attitude_delay_s": p(res.attitude_delay_s),
            "thrust_coeff_m_s2": p(res.thrust_coeff_m_s2),
            "max_thrust_n": p(res.max_thrust_n(mass_kg)),
            "drag_per_s": p(res.drag_per_s),
        },
        "hover_thrust": res.hover_thrust,
        "thrust_delay_s": res.thrust_delay_s,
        "velocity_delay_s": res.velocity_delay_s,
        "attitude_offset_rad": list(res.attitude_offset_rad),
        "bias_m_s2": list(res.bias_m_s2),
        "residual_rms": {"attitude_rad": res.attitude_rms_rad, "accel_m_s2": res.accel_rms_m_s2},
        "samples": {"attitude": res.samples_attitude, "accel": res.samples_accel},
        "condition": res.condition,
    }


def print_result(res: Any, mass_kg: float, n_logs: int) -> None:
    """The fit as an aligned text table (fits 80 columns) and the TOML snippet."""
    rows = [
        ("attitude time constant τ [s]", res.attitude_time_constant_s, 4),
        ("setpoint-to-attitude delay [s]", res.attitude_delay_s, 3),
        ("thrust coefficient U_max/m [m/s²]", res.thrust_coeff_m_s2, 3),
        (f"max thrust U_max [N] (m = {mass_kg:g} kg)", res.max_thrust_n(mass_kg), 3),
        ("drag c [1/s]", res.drag_per_s, 3),
    ]
    out = [
        f"# {n_logs} log(s), {res.flight_s:.1f} s in the air; onboard measurements "
        f"({res.samples_attitude} attitude / {res.samples_accel} acceleration samples)",
        f"{'parameter':<40} {'estimate':>10}  95 % interval",
    ]
    for name, prm, nd in rows:
        lo, hi = prm.value - prm.ci95, prm.value + prm.ci95
        out.append(f"{name:<40} {prm.value:>10.{nd}f}  {lo:.{nd}f} … {hi:.{nd}f}")
    out.append(
        f"hover thrust {res.hover_thrust:.3f}; thrust delay {res.thrust_delay_s:.2f} s; "
        f"residuals {math.degrees(res.attitude_rms_rad):.2f} deg, {res.accel_rms_m_s2:.3f} m/s²"
    )
    console.print("\n".join(out), highlight=False, markup=False)
    console.print(res.snippet(mass_kg), highlight=False, markup=False, end="")


def sysid(
    logs: list[Path] = typer.Argument(..., help="Onboard experiment CSV logs.", metavar="LOG..."),
    mass: float | None = typer.Option(
        None, "--mass", help="Vehicle mass [kg] for max_thrust_n (default: from --vehicle, 1.3)."
    ),
    vehicle: Path | None = typer.Option(None, "--vehicle", help="Vehicle TOML (for its mass)."),
    skip: float = typer.Option(0.0, "--skip", help="Ignore the first SKIP seconds of each log."),
    max_ci: float = typer.Option(
        0.1, "--max-ci", help="Refuse a parameter whose 95 % interval exceeds this share of it."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the fit as JSON."),
) -> None:
    """Fit attitude time constant, max thrust and drag by least squares, with intervals."""
    from gcs.onboard.sysid import identify

    if mass is not None and not mass > 0:
        raise UsageError(f"--mass {mass}: must be > 0 kg")
    if not 0 < max_ci <= 1:
        raise UsageError(f"--max-ci {max_ci}: expected a share in (0, 1]")
    m = mass
    if m is None and vehicle is not None:
        from gcs.config import load_vehicle

        m = load_vehicle(vehicle).model.mass_kg
    m = 1.3 if m is None else m
    res = identify(list(logs), skip_s=skip, max_rel_ci=max_ci)
    if json_out:
        print_json(result_dict(res, m))
        return
    print_result(res, m, len(logs))

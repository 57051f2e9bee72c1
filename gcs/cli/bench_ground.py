"""``gcs bench ground``: options and printing; the cases are :mod:`gcs.bench.ground`."""

from __future__ import annotations

import typer

from gcs.bench import ground as bb
from gcs.cli.common import EXIT_FAILURE, console, print_json
from gcs.cli.progress import progress


def register(app: typer.Typer) -> None:
    app.command(
        "ground",
        help="Ground station: status of 20, params of 10, --all spread (--peers: spoofed senders; "
        "--third-party: parameter fetch by MAVSDK and MAVProxy).",
    )(bench_ground)


def bench_ground(
    json_out: bool = typer.Option(False, "--json", help="One JSON object per case."),
    vehicles: int = typer.Option(20, "--vehicles", help="Vehicles for status and commands."),
    param_vehicles: int = typer.Option(10, "--param-vehicles", help="Vehicles for params."),
    peers: bool = typer.Option(
        False, "--peers", help="Spoofed source ports and hostile datagrams against 1 vehicle."
    ),
    spoofed_ports: int = typer.Option(3000, "--spoofed-ports", min=1, help="With --peers."),
    hostile: int = typer.Option(1_000_000, "--hostile", min=1, help="With --peers: datagrams."),
    third_party: bool = typer.Option(
        False, "--third-party", help="Parameter fetch of all vehicles: ground, MAVSDK, MAVProxy."
    ),
    third_party_vehicles: int = typer.Option(
        3, "--third-party-vehicles", min=1, help="With --third-party: vehicles."
    ),
) -> None:
    """Measure the ground-station targets against the simulator."""
    from gcs.bench import peers as bp
    from gcs.bench.third_party_params import third_party_params

    if third_party:
        cases = [("third-party params", lambda: third_party_params(third_party_vehicles))]
    else:
        cases = (
            [("spoofed peers", lambda: bp.spoofed_peers(spoofed_ports)),
             ("hostile datagrams", lambda: bp.hostile_datagrams(hostile))]
            if peers
            else [("status", lambda: bb.status_case(vehicles)),
                  ("params", lambda: bb.params_case(param_vehicles, 100)),
                  ("commands", lambda: bb.command_case(vehicles))]
        )  # fmt: skip
    with progress("bench ground", total=len(cases), enabled=not json_out) as step:
        rows = []
        for name, case in cases:
            step.say(name)
            r = case()
            rows.extend(r if isinstance(r, list) else [r])
            step.advance()
    if json_out:
        for r in rows:
            print_json(r)
    else:
        for r in rows:
            body = ", ".join(
                f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                for k, v in r.items()
                if k != "case"
            )
            console.print(f"[bold]{r['case']}[/]: {body}", highlight=False)
    if not all(r["ok"] for r in rows):
        raise typer.Exit(EXIT_FAILURE)

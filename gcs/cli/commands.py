"""``gcs arm|disarm|takeoff|land|hold|estop``: vehicle commands, for one vehicle or ``--all``.

Top-level commands (as an operator types them).  Every target gets its COMMAND_LONG in one
burst (microseconds apart, not one vehicle after the other); each is retried until its
COMMAND_ACK arrives (``--timeout`` per attempt, ``--retries``).  The result table has one row per
vehicle — a vehicle that did not answer or refused is a row too — and the exit code is 1 if
any vehicle failed.  ``--json`` prints ``{"results": [...], "spread_ms": …}``.

What each command sends (MAVLink common, PX4 conventions):

* ``arm`` / ``disarm``: MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 / 0;
* ``takeoff [--alt M]``: MAV_CMD_NAV_TAKEOFF, param7 = home altitude (HOME_POSITION, AMSL)
  + M; without ``--alt`` (or before HOME_POSITION was heard) param7 = NaN, i.e. the
  vehicle's own take-off height (PX4 MIS_TAKEOFF_ALT);
* ``land [--component 191]``: MAV_CMD_NAV_LAND (to the autopilot, or to the onboard computer,
  which then descends on its own estimate and reports LANDED);
* ``hold``: MAV_CMD_DO_SET_MODE custom mode PX4 AUTO.LOITER (param1 = 1, param2 = 4,
  param3 = 3), as MAVSDK's ``hold()``;
* ``estop``: MAV_CMD_COMPONENT_ARM_DISARM param1 = 0, param2 = 21196 — forced disarm, the
  motors stop at once, also in flight (the vehicle falls).  No confirmation prompt.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from gcs.cli import ground_common as gc
from gcs.cli.common import EXIT_FAILURE, err_console, print_json
from gcs.cli.tables import Col, WideOpt, print_table

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
FORCE_DISARM = 21196


def _run(
    what: str,
    command: int,
    params: list[float],
    connect: list[str],
    sysid: list[int],
    all_: bool,
    wait: float,
    keys: Path | None,
    timeout: float,
    retries: int,
    json_out: bool,
    params_for=None,
    component: int = 1,
    wide: bool = False,
) -> None:
    from gcs.links.ground import CommandResult, spread_s

    with gc.station(connect, keys) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        if params_for is not None:
            results = {}
            # per-vehicle parameters (take-off altitude) still go out in one burst per value
            groups: dict[tuple[float, ...], list[int]] = {}
            for s in targets:
                groups.setdefault(tuple(params_for(gs, s)), []).append(s)
            for p, ss in groups.items():
                results.update(gs.command(ss, command, list(p), timeout_s=timeout, retries=retries))
        else:
            results = gs.command(
                targets, command, params, timeout_s=timeout, retries=retries,
                target_component=component,
            )  # fmt: skip
        for s in missing:
            why = gs.missing_message([s], wait).split(f"vehicle {s}", 1)[-1]
            results[s] = CommandResult(sysid=s, ok=False, message="not heard" + why)
        spread = spread_s(results)
    rows = [results[s] for s in sorted(results)]
    if json_out:
        print_json(
            {
                "command": what,
                "results": [
                    {
                        "sysid": r.sysid,
                        "ok": r.ok,
                        "result": r.result_name,
                        "attempts": r.attempts,
                        "rtt_ms": None if r.rtt_s is None else 1000 * r.rtt_s,
                        "message": r.message,
                    }
                    for r in rows
                ],
                "spread_ms": 1000 * spread,
            }
        )
    elif len(rows) > 1 or all(r.ok for r in rows):  # one failed vehicle: its error says it all
        from rich.text import Text

        cols = [Col("sysid", "right"), Col("result"), Col("tries", "right"),
                Col("rtt ms", "right"), Col("detail")]  # fmt: skip
        print_table(
            cols,
            [
                [
                    str(r.sysid),
                    Text(r.result_name, style="green" if r.ok else "bold red"),
                    str(r.attempts),
                    "—" if r.rtt_s is None else f"{1000 * r.rtt_s:.1f}",
                    r.message,
                ]
                for r in rows
            ],
            title=f"{what}: {sum(r.ok for r in rows)}/{len(rows)} ok",
            wide=wide,
        )
        if len(rows) > 1:
            err_console.print(f"sent to {len(rows)} vehicles within {1000 * spread:.2f} ms")
    failed = [r for r in rows if not r.ok]
    if failed:  # one line, each vehicle with its reason
        why = "; vehicle ".join(f"{r.sysid}: {r.message or r.result_name}" for r in failed)
        err_console.print(f"[bold red]error:[/] {what} failed on vehicle {why}", highlight=False)
        raise typer.Exit(EXIT_FAILURE)


def _fixed(name: str, command: int, params: list[float], doc: str):
    """A command that sends one COMMAND_LONG with fixed parameters to the chosen vehicles."""

    def run(
        connect: list[str] = gc.ConnectOpt,
        sysid: list[int] = gc.SysidOpt,
        all_: bool = gc.AllOpt,
        wait: float = gc.WaitOpt,
        keys: Path | None = gc.KeysOpt,
        timeout: float = gc.TimeoutOpt,
        retries: int = gc.RetriesOpt,
        json_out: bool = gc.JsonOpt,
        wide: bool = WideOpt,
    ) -> None:
        _run(name, command, params, connect, sysid, all_, wait, keys, timeout, retries, json_out,
             wide=wide)  # fmt: skip

    run.__name__ = run.__qualname__ = name
    run.__doc__ = doc
    return run


arm = _fixed(
    "arm", MAV_CMD_COMPONENT_ARM_DISARM, [1], "Arm the motors (MAV_CMD_COMPONENT_ARM_DISARM 1)."
)
disarm = _fixed(
    "disarm",
    MAV_CMD_COMPONENT_ARM_DISARM,
    [0],
    "Disarm the motors (refused by vehicles that are flying).",
)
hold = _fixed(
    "hold", MAV_CMD_DO_SET_MODE, [1, 4, 3], "Hold position (DO_SET_MODE PX4 AUTO.LOITER)."
)
estop = _fixed(
    "estop",
    MAV_CMD_COMPONENT_ARM_DISARM,
    [0, FORCE_DISARM],
    "EMERGENCY STOP: force-disarm now, also in flight (motors off, the vehicle falls).",
)


def takeoff(
    alt: float | None = typer.Option(
        None, "--alt", min=0.1, max=100, help="Take-off height above home [m] (default: vehicle's)."
    ),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
    wide: bool = WideOpt,
) -> None:
    """Take off (MAV_CMD_NAV_TAKEOFF); arm first."""

    def params_for(gs, s: int) -> list[float]:
        st = gs.vehicles().get(s)
        home = None if st is None else st.home_alt_amsl_m
        if alt is not None and home is None:  # HOME_POSITION is slow (0.2 Hz): ask for it
            gs.request_message(s, 242, "HOME_POSITION", timeout_s=1.0)
            home = st.home_alt_amsl_m if st is not None else None
        p7 = math.nan if alt is None or home is None else home + alt
        if alt is not None and home is None:
            err_console.print(
                f"vehicle {s}: no HOME_POSITION heard; it takes off to its own default height"
            )
        return [0, 0, 0, math.nan, math.nan, math.nan, p7]

    _run("takeoff", MAV_CMD_NAV_TAKEOFF, [], connect, sysid, all_, wait, keys, timeout,
         retries, json_out, params_for=params_for, wide=wide)  # fmt: skip


def land(
    component: int = typer.Option(
        1, "--component", min=0, max=255, help="1 autopilot; 191 onboard computer (own estimate)."
    ),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
    wide: bool = WideOpt,
) -> None:
    """Land where the vehicle is (MAV_CMD_NAV_LAND)."""
    _run("land", MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan], connect,
         sysid, all_, wait, keys, timeout, retries, json_out, component=component,
         wide=wide)  # fmt: skip


def register(root: typer.Typer) -> None:
    for fn in (arm, disarm, takeoff, land, hold, estop):
        root.command(fn.__name__, rich_help_panel="Vehicle commands")(fn)

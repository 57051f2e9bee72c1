"""``gcs status [--watch] [--json]``: one row per vehicle — mode, armed, battery, attitude,
altitude, flow quality, detections per second and neighbour pattern IDs seen, link loss and
latency, last heard.  Rows of vehicles not heard for 3 s are marked STALE (red).

Without ``--watch`` the command listens ``--wait`` seconds (or until ``--expect N`` vehicles
answered, plus up to 0.5 s for their telemetry) and prints one table (or, with ``--json``, one JSON object ``{"vehicles": [...]}``);
with ``--watch`` a live table refreshes until Ctrl-C (or ``--duration``); when stdout is not
a terminal, ``--watch`` prints one line per vehicle each second (``t=… sysid=1 mode=…``).
Rows wider than the terminal continue on a second line (``--wide``: one line each).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import typer
from rich.text import Text

from gcs.cli import ground_common as gc
from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.cli.tables import Cell, Col, WideOpt, print_table, render, table_width

_COLS = [
    Col("sysid", "right"),
    Col("mode"),
    Col("armed"),
    Col("batt V/%", "right"),
    Col("r/p/y °", "right"),
    Col("alt m", "right"),
    Col("flow q", "right"),
    Col("det/s", "right"),
    Col("sees"),
    Col("loss %", "right"),
    Col("lat ms", "right"),
    Col("heard", "right"),
]
"""The columns; ``sees``: neighbour pattern IDs detected (``?``: a pattern without ID)."""


def _rows(states: dict[int, Any]) -> list[list[Cell]]:
    now = time.monotonic()
    rows: list[list[Cell]] = []
    for sysid, st in sorted(states.items()):
        stale = st.is_stale(now)
        age = st.age_s(now)

        def deg(x: float | None) -> str:
            return "—" if x is None else str(round(math.degrees(x)))

        batt = "—"
        if st.battery_v is not None or st.battery_pct is not None:
            batt = f"{gc.fmt(st.battery_v, 1)}/{gc.fmt(st.battery_pct, 0)}"
        armed: Cell = (
            Text("ARMED", style="bold yellow") if st.armed else ("—" if st.armed is None else "no")
        )
        heard = ("STALE " if stale else "") + ("—" if age is None else f"{age:.1f} s")
        row: list[Cell] = [
            str(sysid),
            st.mode,
            armed,
            batt,
            f"{deg(st.roll_rad)}/{deg(st.pitch_rad)}/{deg(st.yaw_rad)}",
            gc.fmt(st.altitude_m, 2),
            gc.fmt(st.flow_quality),
            f"{st.detections_per_s:.1f}",
            ",".join([*map(str, st.neighbours), *(["?"] if st.unread_ids else [])]) or "—",
            f"{st.link_loss_pct:.1f}",
            "—" if st.latency_s is None else f"{1000 * st.latency_s:.1f}",
            Text(heard, style="bold red") if stale else heard,
        ]
        rows.append([Text(c.plain if isinstance(c, Text) else c, style="red") if stale else c
                     for c in row])  # fmt: skip
    return rows


def _title(states: dict[int, Any], urls: list[str]) -> str:
    return f"{len(states)} vehicle(s) on {', '.join(urls)}"


def _line(sysid: int, st: Any, t: float) -> str:
    """One vehicle's state as one log line (the live view when stdout is not a terminal)."""
    now = time.monotonic()
    row = _rows({sysid: st})[0]
    plain = [c.plain if isinstance(c, Text) else c for c in row]
    pairs = [
        f"{c.header.replace(' ', '_')}={v.replace(' ', '')}"
        for c, v in zip(_COLS, plain, strict=True)
    ]
    return f"t={t:.1f} s " + " ".join(pairs[:-1]) + (" STALE" if st.is_stale(now) else "")


def status(
    watch: bool = typer.Option(False, "--watch", help="Live table until Ctrl-C."),
    duration: float | None = typer.Option(
        None, "--duration", min=0.1, help="With --watch: stop after this many seconds."
    ),
    expect: int | None = typer.Option(
        None, "--expect", min=1, help="Stop listening as soon as this many vehicles answered."
    ),
    sysid: list[int] = gc.SysidOpt,
    connect: list[str] = gc.ConnectOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    json_out: bool = gc.JsonOpt,
    refresh_hz: float = typer.Option(4.0, "--refresh", min=0.5, max=30, help="Redraw rate [Hz]."),
    wide: bool = WideOpt,
) -> None:
    """Live status of every vehicle: one row each, stale rows marked."""
    with gc.station(connect, keys) as gs:

        def current() -> dict[int, Any]:
            vs = gs.vehicles()
            return {k: v for k, v in vs.items() if not sysid or k in sysid}

        if watch and not json_out and console.is_terminal:
            from rich.console import Group
            from rich.live import Live

            def view() -> Group:
                st = current()
                return Group(*render(_COLS, _rows(st), title=_title(st, gs.urls),
                                     width=table_width(console, wide), console=console))  # fmt: skip

            end = None if duration is None else time.monotonic() + duration
            with Live(view(), console=console, refresh_per_second=refresh_hz) as live:
                try:
                    while end is None or time.monotonic() < end:
                        time.sleep(1.0 / refresh_hz)
                        live.update(view())
                except KeyboardInterrupt:
                    pass
            return
        if watch and not json_out:  # not a terminal: one line per vehicle per second
            t0 = time.monotonic()
            end = None if duration is None else t0 + duration
            try:
                while end is None or time.monotonic() < end:
                    time.sleep(min(1.0, max(0.0, (end or math.inf) - time.monotonic())))
                    for s, st in sorted(current().items()):
                        console.print(_line(s, st, time.monotonic() - t0), highlight=False)
            except KeyboardInterrupt:
                pass
            return
        if watch and json_out:  # JSON lines, one snapshot per refresh
            end = None if duration is None else time.monotonic() + duration
            try:
                while end is None or time.monotonic() < end:
                    time.sleep(1.0 / refresh_hz)
                    now = time.monotonic()
                    print_json({"vehicles": [s.as_dict(now) for s in current().values()]})
            except KeyboardInterrupt:
                pass
            return
        want = sysid or None
        t0 = time.monotonic()
        gs.wait_for(want, wait, count=None if want else expect)
        # heartbeats come first; give the other telemetry (1–20 Hz) a moment to fill the row
        time.sleep(max(0.0, min(0.5, t0 + wait - time.monotonic())))
        states = current()
        if json_out:
            now = time.monotonic()
            print_json({"vehicles": [s.as_dict(now) for s in states.values()]})
        elif states:
            print_table(_COLS, _rows(states), title=_title(states, gs.urls), wide=wide)
        missing = [s for s in sysid if s not in states]
        if not states or missing:
            msg = (
                gs.missing_message(missing, wait)
                if missing
                else f"no vehicle answered within {wait:g} s on {', '.join(gs.urls)}"
            )
            err_console.print(f"[bold red]error:[/] {msg}", highlight=False)
            raise typer.Exit(EXIT_FAILURE)


def register(root: typer.Typer) -> None:
    root.command("status", rich_help_panel="Ground station")(status)

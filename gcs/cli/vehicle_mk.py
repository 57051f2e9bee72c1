"""``gcs vehicle info | telemetry | bench`` for a MikroKopter FlightCtrl (``--link mikrokopter:…``).

The link is ``mikrokopter:`` + a serial device (``/dev/ttyUSB0``), a pty path, ``socket://host:port``
or ``loop://``, optionally ``?baud=N`` (default 57600).  ``--sim-file FILE --vehicle NAME``
picks the pty of a simulated vehicle from the file ``gcs sim --board mikrokopter`` writes.

- ``info``: firmware and protocol version, ExternControl layout, hardware error flags
  (``--labels``: the 32 debug analog labels).
- ``telemetry``: live attitude [deg], altitude [m], battery [V] and link counters; ``--json``
  prints one snapshot (JSON object) and exits.
- ``bench``: sends small attitude steps (|angle| <= 5 deg, thrust <= 0.2) for a props-off bench
  check of the stick signs and scaling -- it reports the measured angles and whether the right
  motor sped up (debug analog 12-15 = motors 1-4: front, rear, right, left of a "+" quadro;
  check against your frame); refuses to run without ``--props-off``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer

from gcs.cli.common import err_console, print_json
from gcs.errors import LinkError, UsageError

MAX_BENCH_ANGLE_DEG = 5.0
MAX_BENCH_THRUST = 0.2

_NAVI_HELP = "The port is a NaviCtrl's: redirect it to the FlightCtrl first (and back after)."
_LINK_HELP = "mikrokopter:/dev/ttyUSB0 (or a pty path, socket://host:port, loop://; ?baud=N)."


def _resolve_link(link: str | None, sim_file: Path | None, vehicle: str | None) -> str:
    if link:
        if not link.startswith("mikrokopter:"):
            raise UsageError(
                f"--link {link}: these commands speak the MikroKopter protocol; "
                "write the link as mikrokopter:/dev/ttyUSB0"
            )
        return link
    if sim_file is None:
        raise UsageError("give --link mikrokopter:PORT (or --sim-file FILE --vehicle NAME)")
    from gcs.inputs import InputError, load_json

    if not sim_file.exists():
        raise UsageError(f"{sim_file}: file not found (is `gcs sim --board mikrokopter` running?)")
    try:
        doc = load_json(sim_file, "json")
    except InputError as e:
        raise UsageError(f"{e.path}: not a simulator endpoint file ({e.reason})") from None
    entries = _sim_entries(doc)
    if entries is None:
        raise UsageError(f"{sim_file}: not a simulator endpoint file (no vehicles listed)")
    names = [str(e.get("name")) for e in entries]
    if vehicle is None and len(entries) == 1:
        entry = entries[0]
    else:
        match = [e for e in entries if vehicle in (str(e.get("name")), str(e.get("sysid")))]
        if not match:
            have = ", ".join(names) or "none"
            raise UsageError(f"{sim_file}: no vehicle {vehicle!r} (have: {have}); use --vehicle")
        entry = match[0]
    if "flightctrl" not in entry:
        raise UsageError(f"{sim_file}: vehicle {entry.get('name')} has no FlightCtrl endpoint")
    return "mikrokopter:" + str(entry["flightctrl"])


def _sim_entries(doc) -> list[dict] | None:
    """Vehicles of an endpoint file: ``{"vehicles": [{name, sysid, flightctrl, px4flow}]}``
    (:func:`gcs.sim_vehicle.flightctrl.announce`) or rows ``{sysid, name, kind, url}`` (a list,
    or under ``"endpoints"``), as the simulator's endpoint table."""
    if isinstance(doc, dict) and isinstance(doc.get("vehicles"), list):
        rows = doc["vehicles"]
        if all(isinstance(r, dict) and "kind" not in r for r in rows):
            return rows
    rows = (doc.get("endpoints") or doc.get("vehicles")) if isinstance(doc, dict) else doc
    if not isinstance(rows, list):
        return None
    by: dict[str, dict] = {}
    for r in rows:
        if not isinstance(r, dict) or "kind" not in r or "url" not in r:
            continue
        e = by.setdefault(
            str(r.get("name", r.get("sysid"))), {"name": r.get("name"), "sysid": r.get("sysid")}
        )
        e[str(r["kind"]).lower()] = r["url"]
    return list(by.values())


def _open(link: str, timeout_s: float, debug: bool = True, via_navictrl: bool = False):
    from gcs.clock import WallClock
    from gcs.links.mk_board import MikroKopterBoard

    board = MikroKopterBoard.open(link, WallClock(), via_navictrl=via_navictrl)
    try:
        board.connect(timeout_s=timeout_s, debug=debug)
    except BaseException:
        board.close(release=False)
        raise
    return board


def _version_dict(board) -> dict:
    v = board.version
    return {
        "link": board.transport.url,
        "firmware": v.firmware,
        "protocol": v.protocol,
        "extern_control_layout": str(board.layout),
        "hardware_error_bytes": list(v.tail),
        "hardware_errors": v.hardware_errors,
    }


def _snapshot(board) -> dict:
    t = board.telemetry()
    st = board.stats
    out: dict = {
        "alive": board.is_alive(),
        "roll_deg": None,
        "pitch_deg": None,
        "altitude_m": None,
        "battery_v": None,
        "debug_frames": st.debug_frames,
        "frames_ok": st.parser.frames_ok,
        "frames_dropped": st.parser.frames_dropped,
        "bytes_dropped": st.parser.bytes_dropped,
    }
    if t is not None:
        out.update(
            roll_deg=math.degrees(t.roll_rad) if t.roll_rad is not None else None,
            pitch_deg=math.degrees(t.pitch_rad) if t.pitch_rad is not None else None,
            altitude_m=t.altitude_m,
            battery_v=t.battery_v,
        )
    return out


def info(
    link: str = typer.Option(None, "--link", "-l", help=_LINK_HELP),
    sim_file: Path = typer.Option(None, "--sim-file", help="Endpoint file of `gcs sim`."),
    vehicle: str = typer.Option(None, "--vehicle", help="Vehicle name or sysid in --sim-file."),
    via_navictrl: bool = typer.Option(False, "--via-navictrl", help=_NAVI_HELP),
    labels: bool = typer.Option(False, "--labels", help="Also read the 32 debug analog labels."),
    timeout: float = typer.Option(3.0, "--timeout", help="Seconds to wait for the board."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Firmware/protocol version of a MikroKopter FlightCtrl."""
    board = _open(_resolve_link(link, sim_file, vehicle), timeout, False, via_navictrl)
    try:
        out = _version_dict(board)
        if labels:
            out["analog_labels"] = {str(k): v for k, v in board.analog_labels().items()}
    finally:
        board.close(release=False)
    if as_json:
        print_json(out)
        return
    from rich.table import Table

    from gcs.cli.tables import print_rich_table

    tab = Table(title=f"FlightCtrl on {out['link']}", show_header=False)
    tab.add_row("firmware", out["firmware"])
    tab.add_row("serial protocol", out["protocol"])
    tab.add_row("ExternControl layout", out["extern_control_layout"])
    tab.add_row("hardware errors", "yes" if out["hardware_errors"] else "none")
    for k, v in out.get("analog_labels", {}).items():
        tab.add_row(f"analog {k}", v)
    print_rich_table(tab)


def telemetry(
    link: str = typer.Option(None, "--link", "-l", help=_LINK_HELP),
    sim_file: Path = typer.Option(None, "--sim-file", help="Endpoint file of `gcs sim`."),
    vehicle: str = typer.Option(None, "--vehicle", help="Vehicle name or sysid in --sim-file."),
    via_navictrl: bool = typer.Option(False, "--via-navictrl", help=_NAVI_HELP),
    duration: float = typer.Option(0.0, "--duration", help="Stop after this many s (0: Ctrl-C)."),
    timeout: float = typer.Option(3.0, "--timeout", help="Seconds to wait for the board."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON snapshot and exit."),
) -> None:
    """Live attitude (deg), altitude (m) and battery (V) from the FlightCtrl debug stream."""
    board = _open(_resolve_link(link, sim_file, vehicle), timeout, True, via_navictrl)
    try:
        deadline = time.monotonic() + timeout
        while board.telemetry() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if board.telemetry() is None:
            raise LinkError(f"{board.transport.url}: no debug data within {timeout:g} s")
        if as_json:
            print_json({**_version_dict(board), **_snapshot(board)})
            return
        _live(board, duration)
    finally:
        board.close(release=False)


def _live(board, duration: float) -> None:
    from rich.live import Live
    from rich.table import Table

    def render() -> Table:
        s = _snapshot(board)
        tab = Table(title=f"FlightCtrl {board.version.firmware} on {board.transport.url}")
        for col in ("roll °", "pitch °", "altitude m", "battery V", "link", "frames ok/dropped"):
            tab.add_column(col, justify="right")

        def f(v, fmt):
            return "-" if v is None else format(v, fmt)

        tab.add_row(
            f(s["roll_deg"], "+.1f"),
            f(s["pitch_deg"], "+.1f"),
            f(s["altitude_m"], ".2f"),
            f(s["battery_v"], ".1f"),
            "[green]alive[/]" if s["alive"] else "[red]silent[/]",
            f"{s['frames_ok']}/{s['frames_dropped']}",
        )
        return tab

    end = time.monotonic() + duration if duration > 0 else math.inf
    if not err_console.is_terminal:  # a log: one line a second
        from rich.text import Text

        try:
            while time.monotonic() < end:
                t = render()
                pairs = [f"{c.header}={Text.from_markup(str(next(iter(c.cells)))).plain}"
                         for c in t.columns]  # fmt: skip
                err_console.print("  ".join(pairs), highlight=False, soft_wrap=True)
                time.sleep(min(1.0, max(0.0, end - time.monotonic())))
        except KeyboardInterrupt:
            pass
        return
    try:
        with Live(render(), console=err_console, refresh_per_second=10) as live:
            while time.monotonic() < end:
                time.sleep(0.1)
                live.update(render())
    except KeyboardInterrupt:
        pass


MOTOR_INDICES = (12, 13, 14, 15)
"""Debug analog indices of motors 1..4 (front, rear, right, left of a "+" quadro frame)."""


def _motor_check(step: str, motors: list[float] | None) -> str:
    """Did the expected motor speed up?  roll + (right wing down) -> left faster than right;
    pitch + (nose up) -> front faster than rear."""
    if not motors or not any(motors):
        return "no motor data"
    front, rear, right, left = motors
    diff = {"roll +": left - right, "roll -": right - left, "pitch +": front - rear,
            "pitch -": rear - front}[step]  # fmt: skip
    if abs(diff) < 1.0:
        return "no response"
    return "ok" if diff > 0 else "WRONG SIGN"


def bench(
    link: str = typer.Option(None, "--link", "-l", help=_LINK_HELP),
    sim_file: Path = typer.Option(None, "--sim-file", help="Endpoint file of `gcs sim`."),
    vehicle: str = typer.Option(None, "--vehicle", help="Vehicle name or sysid in --sim-file."),
    via_navictrl: bool = typer.Option(False, "--via-navictrl", help=_NAVI_HELP),
    props_off: bool = typer.Option(
        False, "--props-off", help="Confirm that the propellers are removed (required)."
    ),
    angle_deg: float = typer.Option(3.0, "--angle-deg", help="Step size (<= 5 deg)."),
    thrust: float = typer.Option(0.1, "--thrust", help="Thrust fraction during steps (<= 0.2)."),
    step_s: float = typer.Option(1.0, "--step-s", help="Duration of each step [s]."),
    timeout: float = typer.Option(3.0, "--timeout", help="Seconds to wait for the board."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Props-off bench test: small roll/pitch steps; reports the measured response per step."""
    if not props_off:
        raise UsageError(
            "bench sends motor commands: remove the propellers and pass --props-off to confirm"
        )
    if not 0 < angle_deg <= MAX_BENCH_ANGLE_DEG:
        raise UsageError(f"--angle-deg must be in (0, {MAX_BENCH_ANGLE_DEG}], got {angle_deg}")
    if not 0 <= thrust <= MAX_BENCH_THRUST:
        raise UsageError(f"--thrust must be in [0, {MAX_BENCH_THRUST}], got {thrust}")
    if not 0.2 <= step_s <= 10:
        raise UsageError(f"--step-s must be in [0.2, 10], got {step_s}")
    from gcs.types import AttitudeSetpoint

    board = _open(_resolve_link(link, sim_file, vehicle), timeout, True, via_navictrl)
    a = math.radians(angle_deg)
    steps = [("roll +", a, 0.0), ("roll -", -a, 0.0), ("pitch +", 0.0, a), ("pitch -", 0.0, -a)]
    rows = []
    try:
        for name, r, p in steps:
            board.send_setpoint(AttitudeSetpoint(r, p, 0.0, thrust))
            acks0 = board.stats.acks
            rs, ps, ms = [], [], []
            t_end = time.monotonic() + step_s
            while time.monotonic() < t_end:
                time.sleep(0.02)
                t = board.telemetry()
                d = board.last_debug
                if d is not None:  # motors: the whole step (the response may be transient)
                    ms.append([d.analog[k] for k in MOTOR_INDICES])
                if t is not None and time.monotonic() > t_end - step_s / 2:  # angles: settled
                    rs.append(t.roll_rad)
                    ps.append(t.pitch_rad)
            mean = lambda xs: math.degrees(sum(xs) / len(xs)) if xs else None  # noqa: E731
            motors = [sum(c) / len(c) for c in zip(*ms, strict=True)] if ms else None
            rows.append(
                {
                    "step": name,
                    "roll_cmd_deg": math.degrees(r),
                    "pitch_cmd_deg": math.degrees(p),
                    "roll_meas_deg": mean(rs),
                    "pitch_meas_deg": mean(ps),
                    "motors": motors,
                    "motor_check": _motor_check(name, motors),
                    "acks": board.stats.acks - acks0,
                }
            )
    finally:
        board.close(release=True)
    result = {"link": board.transport.url, "thrust": thrust, "steps": rows}
    if as_json:
        print_json(result)
        return
    from rich.table import Table

    from gcs.cli.tables import print_rich_table

    tab = Table(title=f"bench test (props off) on {result['link']}")
    cols = ("step", "cmd roll °", "cmd pitch °", "meas roll °", "meas pitch °", "motors", "acks")
    for col in cols:
        tab.add_column(col, justify="right")
    for row in rows:
        tab.add_row(
            row["step"],
            f"{row['roll_cmd_deg']:+.1f}",
            f"{row['pitch_cmd_deg']:+.1f}",
            "-" if row["roll_meas_deg"] is None else f"{row['roll_meas_deg']:+.1f}",
            "-" if row["pitch_meas_deg"] is None else f"{row['pitch_meas_deg']:+.1f}",
            row["motor_check"],
            str(row["acks"]),
        )
    print_rich_table(tab)

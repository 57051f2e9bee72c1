"""``gcs vehicle flash FIRMWARE --port URL``: upload firmware through a board's bootloader.

* Intel HEX (``.hex``) → MikroKopter FlightCtrl / BL-Ctrl over MKBL (``gcs.links.bootloader_mk``);
  the board is reset into its bootloader with the normal protocol's reset command, and the
  bootloader's device code says which board it is.
* ``.px4`` → PX4-bootloader boards (PX4Flow, Pixhawk; ``gcs.links.bootloader_px4``); a running
  PX4 is asked over MAVLink to reboot into its bootloader.

The file is validated and checked against the detected board *before* anything is erased.  The
command shows what goes where, asks for confirmation (unless ``--yes``), shows a progress bar on
stderr, and ends with one ``verified:``/``failed:`` line.  Exit codes: 0 verified, 1 link or upload
failure (the board stays in its bootloader: running the command again recovers it), 2 bad file,
wrong board or bad arguments.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.errors import DataError, GcsError, UsageError


class FlashBoard(StrEnum):
    flightctrl = "flightctrl"
    blctrl = "blctrl"
    px4 = "px4"


def _progress_bar():
    from rich.progress import (
        BarColumn,
        DownloadColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
        TransferSpeedColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description:<8}"),
        BarColumn(),
        DownloadColumn(),
        TransferSpeedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    )


class _ProgressSink:
    """Adapts the bootloaders' ``progress(phase, done, total)`` to rich tasks."""

    def __init__(self, progress) -> None:
        self.progress = progress
        self.tasks: dict[str, int] = {}

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase not in self.tasks:
            self.tasks[phase] = self.progress.add_task(phase, total=max(total, 1))
        tid = self.tasks[phase]
        self.progress.update(tid, completed=done, total=max(total, 1))


def _fmt_version(v: tuple[int, int, int] | None) -> str:
    return "unknown" if v is None else ".".join(str(x) for x in v)


def flash(
    firmware: Path = typer.Argument(
        ..., help="Firmware file: Intel HEX (.hex, MikroKopter) or .px4 (PX4 bootloader boards)."
    ),
    port: str = typer.Option(
        ...,
        "--port",
        "-p",
        help="Board's serial device or pyserial URL (/dev/ttyUSB0, socket://…).",
    ),
    board: FlashBoard | None = typer.Option(
        None, "--board", "-b", help="Expected board; default: detected from the bootloader."
    ),
    yes: bool = typer.Option(False, "--yes", "-y", help="Do not ask for confirmation."),
    baud: int | None = typer.Option(
        None, "--baud", help="Serial speed in bit/s; default 57600 (MikroKopter), 115200 (PX4)."
    ),
    retries: int = typer.Option(
        2, "--retries", min=0, help="Extra upload attempts after a failure (erase included)."
    ),
    timeout: float = typer.Option(
        1.0, "--timeout", min=0.05, help="Seconds to wait for each bootloader reply."
    ),
    connect_timeout: float = typer.Option(
        2.0, "--connect-timeout", min=0.1, help="Seconds to look for the bootloader."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
) -> None:
    """Upload FIRMWARE to a MikroKopter FlightCtrl/BL-Ctrl or a PX4-bootloader board."""
    from gcs.links import bootloader_mk as mk
    from gcs.links import bootloader_px4 as px4
    from gcs.links.firmware import firmware_kind, read_hex, read_px4
    from gcs.links.transport import open_transport

    kind = firmware_kind(firmware)
    if board is FlashBoard.px4 and kind != "px4":
        raise UsageError(f"{firmware}: --board px4 needs a .px4 file, this is Intel HEX")
    if board in (FlashBoard.flightctrl, FlashBoard.blctrl) and kind != "hex":
        raise UsageError(f"{firmware}: --board {board.value} needs an Intel HEX file, this is .px4")
    fw = read_hex(firmware) if kind == "hex" else read_px4(firmware)

    t = open_transport(port, baudrate=baud or (57600 if kind == "hex" else 115200), timeout=0.1)
    try:
        if kind == "hex":
            _flash_mk(t, port, fw, board, yes, retries, timeout, connect_timeout, json_out, mk)
        else:
            _flash_px4(t, port, fw, yes, retries, timeout, connect_timeout, json_out, px4)
    finally:
        t.close()


def _confirm(yes: bool, plan: str, json_out: bool = False) -> bool:
    (err_console if json_out else console).print(plan, highlight=False, soft_wrap=True)
    if yes:
        return True
    return typer.confirm("Erase the board and write this firmware?", default=False, err=True)


def _failed(message: str, *, in_bootloader: bool, json_out: bool) -> None:
    if json_out:
        print_json({"ok": False, "error": message, "in_bootloader": in_bootloader})
    err_console.print(f"[bold red]failed:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_FAILURE)


def _write(flash: Callable[[_ProgressSink], Any], failed: type[Exception], json_out: bool) -> Any:
    """Run the erase/program/verify call ``flash`` under a progress bar; a failure, an error of
    the link or Ctrl-C ends the command with one line (and says the board is left in its
    bootloader when it is)."""
    try:
        with _progress_bar() as progress:
            return flash(_ProgressSink(progress))
    except KeyboardInterrupt:
        _interrupted(json_out)
    except failed as e:
        _failed(str(e), in_bootloader=getattr(e, "in_bootloader", True), json_out=json_out)
    except GcsError as e:
        _failed(
            f"{e}; the board stays in its bootloader — run the same command again to recover it",
            in_bootloader=True,
            json_out=json_out,
        )


def _interrupted(json_out: bool) -> None:
    msg = (
        "interrupted during the upload; the board stays in its bootloader — "
        "run the same command again to recover it"
    )
    if json_out:
        print_json({"ok": False, "error": msg, "in_bootloader": True})
    err_console.print(f"[bold red]failed:[/] {msg}", highlight=False, soft_wrap=True)
    raise typer.Exit(130)


def _verified(result, port: str, version: str, json_out: bool, extra: dict) -> None:
    rate = result.bytes_written / max(result.seconds, 1e-9) / 1000.0
    retry = f", {result.attempts} attempts" if result.attempts > 1 else ""
    line = (
        f"verified: {result.bytes_written} bytes written to {result.board} on {port} "
        f"in {result.seconds:.1f} s ({rate:.1f} kB/s{retry}); board now runs version {version}"
    )
    if json_out:
        print_json(
            {
                "ok": True,
                "board": result.board,
                "port": port,
                "bytes": result.bytes_written,
                "seconds": result.seconds,
                "attempts": result.attempts,
                "version": version,
                **extra,
            }
        )
        err_console.print(line, highlight=False, soft_wrap=True)
    else:
        console.print(line, highlight=False, soft_wrap=True)


def _flash_mk(t, port, fw, board, yes, retries, timeout, connect_timeout, json_out, mk) -> None:
    bl = mk.MkBootloader(t, name=port, timeout_s=timeout, connect_window_s=connect_timeout)
    with err_console.status(f"looking for a MikroKopter bootloader on {port} …"):
        bl.enter(reset=True)
        info = bl.identify()
    want = board.value if board is not None else None
    try:
        mk.check_mk_image(fw, info, want)
    except DataError:
        bl.exit()  # nothing erased: let the old firmware run again
        raise
    plan = (
        f"{fw.path}: {fw.size} bytes at {fw.base_address:#06x} → {info.label} on {port} "
        f"(bootloader {info.bl_version}, {info.device.app_size} bytes application flash, "
        f"block {info.buffer_size} bytes)"
    )
    if not _confirm(yes, plan, json_out):
        bl.exit()
        err_console.print("aborted: nothing was written", highlight=False)
        raise typer.Exit(EXIT_FAILURE)
    result = _write(
        lambda sink: mk.flash_mk(bl, fw, board=want, retries=retries, progress=sink),
        mk.FlashFailed,
        json_out,
    )
    v = mk.query_version(t, info.board, timeout_s=min(3.0, 3 * timeout))
    version = v.firmware if v is not None else "unknown (no version reply)"
    _verified(result, port, version, json_out, {"processor": info.processor})


def _flash_px4(t, port, fw, yes, retries, timeout, connect_timeout, json_out, px4) -> None:
    bl = px4.Px4Bootloader(t, name=port, timeout_s=timeout, sync_window_s=connect_timeout)
    with err_console.status(f"looking for a PX4 bootloader on {port} …"):
        info = px4.connect_px4(bl, reboot_wait_s=max(connect_timeout, 2.0))
    try:
        px4.check_px4_image(fw, info)
    except DataError:
        _try(bl.reboot)  # nothing erased: boot the old application again
        raise
    ver = f", version {fw.version}" if fw.version else ""
    plan = (
        f"{fw.path}: {fw.size} bytes for board id {fw.board_id}{ver} → {info.name} on {port} "
        f"(board id {info.board_id} rev {info.board_rev}, bootloader rev {info.bl_rev}, "
        f"{info.flash_size} bytes flash)"
    )
    if not _confirm(yes, plan, json_out):
        _try(bl.reboot)
        err_console.print("aborted: nothing was written", highlight=False)
        raise typer.Exit(EXIT_FAILURE)
    result = _write(
        lambda sink: px4.flash_px4(bl, fw, retries=retries, progress=sink),
        px4.FlashFailed,
        json_out,
    )
    v = px4.wait_autopilot_version(t, timeout_s=min(3.0, 3 * timeout))
    version = _fmt_version(v) if v is not None else "unknown (no MAVLink AUTOPILOT_VERSION)"
    _verified(result, port, version, json_out, {"crc": f"{result.crc:#010x}"})


def _try(fn) -> None:
    with contextlib.suppress(GcsError):
        fn()


def sim_bootloader(
    kind: str,
    flash_file: Path | None,
    faults: list[str],
    duration_s: float | None,
    json_out: bool,
) -> None:
    """``gcs sim --bootloader KIND``: serve one simulated board on a pty until Ctrl-C/SIGTERM
    (or ``duration_s`` wall seconds).  The board runs the image already in ``flash_file``
    (default ``$TMPDIR/gcs-sim-KIND.flash``) or, when that is blank, waits in its bootloader."""
    import signal
    import tempfile
    import threading

    from gcs.sim_vehicle.bootloaders import BOARD_KINDS, parse_faults, serve_bootloader

    if kind not in (*BOARD_KINDS, "px4"):
        raise UsageError(f"--bootloader {kind!r}: choose flightctrl, blctrl or px4")
    path = flash_file or Path(tempfile.gettempdir()) / f"gcs-sim-{kind}.flash"
    srv = serve_bootloader(kind, path, faults=parse_faults(faults), start_in_bootloader=False)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        mode = "app" if srv.engine.mode == "app" else "bootloader"
        info = {"kind": kind, "port": srv.port, "flash_file": str(path), "mode": mode}
        if json_out:
            print_json(info)
        else:
            console.print(
                f"simulated {kind} on [bold]{srv.port}[/] ({mode}; flash in {path})",
                highlight=False,
            )
            err_console.print(f"flash it with: gcs vehicle flash FIRMWARE --port {srv.port}")
            err_console.print("running; Ctrl-C or SIGTERM stops")
        stop.wait(duration_s)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        srv.close()

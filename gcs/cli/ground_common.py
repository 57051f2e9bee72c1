"""Options and helpers shared by the ground-station commands (status, params, commands, …).

Every ground command takes ``--connect URL`` (repeatable; default ``udpin:0.0.0.0:14550``, or
``$GCS_CONNECT``), ``--keys DIR`` (signing keys, default ``$GCS_KEYS_DIR`` or
``~/.config/gcs/keys``) and ``--wait S`` (how long to listen for heartbeats, or ``$GCS_WAIT``).  Vehicles are
chosen with ``--sysid N`` (repeatable) or ``--all`` (every vehicle that answered within
``--wait``); with neither, the one vehicle that answers is used (an error if several do).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from gcs.errors import LinkError, UsageError

if TYPE_CHECKING:
    from gcs.links.ground import GroundStation

DEFAULT_URL = "udpin:0.0.0.0:14550"

ConnectOpt = typer.Option(
    [DEFAULT_URL],
    "--connect",
    "-c",
    envvar="GCS_CONNECT",
    help="MAVLink link (repeatable): udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
    "/dev/ttyUSB0[,BAUD].",
)
SysidOpt = typer.Option([], "--sysid", "-s", help="Vehicle system id (repeatable).")
AllOpt = typer.Option(False, "--all", "-a", help="Every vehicle that answers within --wait.")
WaitOpt = typer.Option(
    2.0, "--wait", "-w", min=0.1, envvar="GCS_WAIT", help="Listen this long for vehicles [s]."
)
KeysOpt = typer.Option(
    None,
    "--keys",
    envvar="GCS_KEYS_DIR",
    help="Folder of signing keys SYSID.key (default ~/.config/gcs/keys).",
)
JsonOpt = typer.Option(False, "--json", help="Print JSON on stdout instead of a table.")
TimeoutOpt = typer.Option(0.5, "--timeout", min=0.05, help="Per-attempt reply timeout [s].")
RetriesOpt = typer.Option(3, "--retries", min=0, help="Resend a lost request this many times.")


@contextmanager
def station(connect: list[str], keys: Path | None, **kw: Any) -> Iterator[GroundStation]:
    """An open GroundStation on ``connect`` with the keys in ``keys`` (closed on exit)."""
    from gcs.links.ground import GroundStation
    from gcs.links.signing import KeyStore

    store = KeyStore(keys)
    gs = GroundStation(connect or [DEFAULT_URL], keys=store, **kw)
    gs.start()
    try:
        yield gs
    finally:
        gs.close()


def choose(
    gs: GroundStation, sysids: list[int], all_: bool, wait: float, *, strict: bool = True
) -> tuple[list[int], list[int]]:
    """Resolve the target vehicles: (answering sysids, missing sysids).

    ``strict``: raise LinkError if any named vehicle is missing (single-vehicle commands);
    otherwise the caller reports the missing ones per vehicle.
    """
    if all_ and sysids:
        raise UsageError("give either --sysid or --all, not both")
    for s in sysids:
        if not 1 <= s <= 255:
            raise UsageError(f"--sysid must be in 1..255, got {s}")
    if all_:
        heard = sorted(gs.wait_for(None, wait))
        if not heard:
            raise LinkError(_nothing(gs, wait))
        return heard, []
    if sysids:
        want = sorted(set(sysids))
        heard = gs.wait_for(want, wait)
        missing = [s for s in want if s not in heard]
        if missing and strict:
            raise LinkError(gs.missing_message(missing, wait))
        return [s for s in want if s in heard], missing
    heard_ids = sorted(gs.wait_for(None, wait, count=2) if wait else gs.vehicles())
    if not heard_ids:
        raise LinkError(_nothing(gs, wait))
    if len(heard_ids) > 1:
        raise UsageError(
            f"several vehicles answer ({', '.join(map(str, heard_ids))}): say which with "
            "--sysid N or --all"
        )
    return heard_ids, []


def _nothing(gs: GroundStation, wait: float) -> str:
    rej = gs.rejected()
    msg = f"no vehicle answered within {wait:g} s on {', '.join(gs.urls)}"
    if rej:
        msg += (
            f" (dropped unsigned/badly signed messages from "
            f"{', '.join(map(str, sorted(rej)))}: install their keys with gcs keys install)"
        )
    return msg


def fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)

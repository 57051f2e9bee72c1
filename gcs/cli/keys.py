"""``gcs keys generate|install|list``: MAVLink 2 signing keys, one per vehicle.

Keys live in ``--keys DIR`` (default ``$GCS_KEYS_DIR`` or ``~/.config/gcs/keys``), one file
``<sysid>.key`` of 32 random bytes, mode 0600.  Once a vehicle has a key there, every ground
command signs what it sends to that vehicle and ignores its unsigned traffic.

``install`` sends SETUP_SIGNING (listening to the vehicle's unsigned traffic meanwhile) and
succeeds only when every component heard (autopilot, onboard computer) sends a heartbeat signed
with the new key.  The simulator takes the same
folder: ``gcs sim --signing-keys DIR``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli import ground_common as gc
from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="MAVLink 2 signing keys: generate, install, list.")


@app.command("generate")
def generate(
    sysid: list[int] = typer.Option(..., "--sysid", "-s", help="Vehicle system id (repeatable)."),
    keys: Path | None = gc.KeysOpt,
    force: bool = typer.Option(False, "--force", help="Replace an existing key."),
) -> None:
    """Create a new random key per vehicle (0600)."""
    from gcs.links.signing import KeyStore

    store = KeyStore(keys)
    for s in sysid:
        path = store.generate(s, overwrite=force)
        console.print(f"vehicle {s}: key written to {path}", highlight=False)


@app.command("list")
def list_(keys: Path | None = gc.KeysOpt, json_out: bool = gc.JsonOpt) -> None:
    """Show which vehicles have keys."""
    from gcs.links.signing import KeyStore

    store = KeyStore(keys)
    ids = store.sysids()
    if json_out:
        print_json({"dir": str(store.dir), "sysids": ids})
        return
    console.print(f"{store.dir}: " + (", ".join(map(str, ids)) or "no keys"), highlight=False)


@app.command("install")
def install(
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = typer.Option(1.5, "--timeout", min=0.1, help="Wait per attempt [s]."),
    retries: int = gc.RetriesOpt,
) -> None:
    """Install each vehicle's key on it (SETUP_SIGNING), confirmed by a signed heartbeat."""
    from concurrent.futures import ThreadPoolExecutor

    from gcs.errors import LinkError
    from gcs.links.ground import GroundStation
    from gcs.links.signing import KeyStore

    store = KeyStore(keys)
    have = store.all()
    if sysid:
        lacking = [s for s in sysid if s not in have]
        if lacking:
            raise UsageError(
                f"no key for vehicle {', '.join(map(str, lacking))} in {store.dir} "
                "(run: gcs keys generate --sysid N)"
            )
    if not have:
        raise UsageError(f"no keys in {store.dir} (run: gcs keys generate --sysid N)")
    # listen to unsigned traffic of the vehicles being keyed (they do not have the key yet)
    with GroundStation(connect, keys=have, accept_unsigned=list(have)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        no_key = [s for s in targets if s not in have]
        targets = [s for s in targets if s in have]

        def one(s: int) -> str | None:
            try:
                gs.install_key(s, have[s], timeout_s=timeout, retries=retries)
            except LinkError as e:
                return str(e).split(": ", 1)[-1]
            return None

        with ThreadPoolExecutor(max_workers=max(1, min(32, len(targets)))) as ex:
            res = dict(zip(targets, ex.map(one, targets), strict=True))
    failed = {s: e for s, e in res.items() if e is not None}
    failed.update({s: f"nothing heard within {wait:g} s" for s in missing})
    failed.update({s: f"no key in {store.dir}" for s in no_key})
    for s in sorted(res):
        if res[s] is None:
            console.print(f"vehicle {s}: signing key installed and confirmed", highlight=False)
    for s, e in sorted(failed.items()):
        err_console.print(f"[bold red]error:[/] vehicle {s}: {e}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILURE)

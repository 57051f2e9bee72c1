"""``gcs vehicle list`` and ``gcs vehicle configure VEHICLE.toml``: the ground side of a vehicle.

``configure`` turns a vehicle file into parameters (the table in docs/PARAMETERS.md,
:mod:`gcs.paramdefs`: autopilot parameters on component 1, the onboard computer's on 191),
downloads the current values, shows the difference, asks (unless ``--yes``), writes what
differs, reads every value back, persists with MAV_CMD_PREFLIGHT_STORAGE, and reports each
parameter as applied or not.  It writes nothing unless every component answers and has every
parameter of the file: a component that does not answer (the onboard computer, 191, when
``gcs onboard run`` is not running) or a parameter the vehicle lacks is one error line with
the fix, exit 1; ``--skip-missing`` writes the rest and skips those.  It exits 0 only if every
value written is on the vehicle and persisted.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from gcs.cli import ground_common as gc
from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.cli.tables import Col, WideOpt, print_table
from gcs.errors import UsageError

_MAV_TYPES = {1: "fixed wing", 2: "quadrotor", 6: "GCS", 13: "hexarotor", 18: "onboard", 27: "ADSB"}
_AUTOPILOTS = {0: "generic", 3: "ArduPilot", 8: "—", 12: "PX4"}


def list_vehicles(
    connect: list[str] = gc.ConnectOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    json_out: bool = gc.JsonOpt,
    wide: bool = WideOpt,
) -> None:
    """List the vehicles that answer (heartbeats within --wait)."""
    import time

    with gc.station(connect, keys) as gs:
        states = gs.wait_for(None, wait)
        rejected = gs.rejected()
        now = time.monotonic()
        if json_out:
            print_json(
                {
                    "vehicles": [s.as_dict(now) for s in states.values()],
                    "rejected_unsigned": {str(k): v for k, v in rejected.items()},
                }
            )
        elif states:
            rows = []
            for s, st in states.items():
                comps = ", ".join(
                    f"{c} ({_MAV_TYPES.get(ty, ty)})" for c, ty in sorted(st.components.items())
                )
                rows.append([
                    str(s), comps, _AUTOPILOTS.get(st.autopilot, str(st.autopilot)), st.mode,
                    gc.fmt(st.armed), f"{st.link} ← {st.address}", "yes" if st.signed else "no",
                    f"{st.age_s(now):.1f} s ago",
                ])  # fmt: skip
            cols = [Col("sysid", "right"), "components", "autopilot", "mode", "armed", "link",
                    "signed", "heard"]  # fmt: skip
            print_table(cols, rows, title=f"{len(states)} vehicle(s) on {', '.join(gs.urls)}",
                        wide=wide)  # fmt: skip
        for s, n in sorted(rejected.items()):
            err_console.print(
                f"vehicle {s}: ignored {n} unsigned or badly signed messages (key mismatch?)"
            )
    if not states:
        err_console.print(
            f"[bold red]error:[/] no vehicle answered within {wait:g} s on {', '.join(connect)}",
            highlight=False,
        )
        raise typer.Exit(EXIT_FAILURE)


def _show(v: Any) -> str:
    if v is None:
        return "—"
    return str(v) if isinstance(v, int) else f"{v:.6g}"


_COMPONENTS = {1: "the autopilot", 191: "the onboard computer (gcs onboard run)"}


def _refuse_incomplete(
    file: Path,
    target: int,
    rows: dict[str, dict[str, Any]],
    comp_err: dict[int, str],
    skip_missing: bool,
    json_out: bool,
) -> None:
    """Exit 1 before anything is written if a component does not answer or lacks parameters
    of the file (unless ``--skip-missing``): one line per component, with the fix."""
    if skip_missing:
        return
    lines = []
    for c, why in sorted(comp_err.items()):
        n = sum(r["component"] == c for r in rows.values())
        lines.append(
            f"vehicle {target} component {c}: {why}: {_COMPONENTS.get(c, 'it')} is not "
            f"running or not reachable; start it, or give --skip-missing to write the rest "
            f"and skip its {n} parameters"
        )
    missing: dict[int, list[str]] = {}
    for r in rows.values():
        if r["state"] == "missing":
            missing.setdefault(r["component"], []).append(r["name"])
    for c, names in sorted(missing.items()):
        lines.append(
            f"vehicle {target} component {c} has no {', '.join(names)} (a different firmware?); "
            "--skip-missing writes the rest"
        )
    if not lines:
        return
    if json_out:
        print_json({"sysid": target, "ok": False, "written": 0, "errors": lines})
    for ln in lines:
        err_console.print(f"[bold red]error:[/] {ln}", highlight=False)
    err_console.print(f"nothing written to vehicle {target} ({file} not applied)", highlight=False)
    raise typer.Exit(EXIT_FAILURE)


def configure(
    vehicle_file: Path = typer.Argument(..., help="Vehicle TOML (hil_configs/vehicles/…)."),
    sysid: int | None = typer.Option(None, "--sysid", "-s", help="Override the file's sysid."),
    yes: bool = typer.Option(False, "--yes", "-y", help="Write without asking."),
    skip_missing: bool = typer.Option(
        False, "--skip-missing", help="Parameters the vehicle lacks are skipped, not failures."
    ),
    persist: bool = typer.Option(True, "--persist/--no-persist", help="MAV_CMD_PREFLIGHT_STORAGE."),
    connect: list[str] = gc.ConnectOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Write a vehicle file's configuration as parameters: diff, write, verify, persist."""
    from rich.text import Text

    from gcs.config import load_vehicle
    from gcs.errors import LinkError
    from gcs.links.mav.params import same_value as _same_value
    from gcs.onboard.targets import follow_values
    from gcs.paramdefs import config_to_params

    cfg = load_vehicle(vehicle_file)
    target = sysid if sysid is not None else cfg.sysid
    wanted = config_to_params(cfg, follow_values(cfg.onboard.target))
    from gcs.links.mav import metadata

    for name, (d, value) in wanted.items():  # refused before anything is sent
        why = metadata.check(name, value, d.component)
        if why is not None:
            raise UsageError(f"{vehicle_file}: {why}")
    comps = sorted({d.component for d, _ in wanted.values()})
    rows: dict[str, dict[str, Any]] = {}
    with gc.station(connect, keys) as gs:
        gs.require([target], wait)
        current: dict[int, dict[str, Any]] = {}
        comp_err: dict[int, str] = {}
        for c in comps:
            try:
                current[c] = gs.param_list(target, component=c)
            except LinkError as e:
                comp_err[c] = str(e).split(": ", 1)[-1]
        for name, (d, value) in wanted.items():
            p = current.get(d.component, {}).get(name)
            row = {"name": name, "component": d.component, "unit": d.unit, "new": value}
            row["old"] = None if p is None else p.value
            row["type"] = None if p is None else p.type
            if d.component in comp_err:
                row["state"] = "unreachable"
                row["why"] = f"component {d.component}: {comp_err[d.component]}"
            elif p is None:
                row["state"] = "missing"
                row["why"] = f"vehicle {target} component {d.component} has no {name}"
            elif _same_value(p.value, value, p.type):
                row["state"] = "same"
            else:
                row["state"] = "change"
            rows[name] = row
        _refuse_incomplete(vehicle_file, target, rows, comp_err, skip_missing, json_out)
        changes = [r for r in rows.values() if r["state"] == "change"]
        marks = {
            "change": Text("change", style="yellow"),
            "same": "same",
            "missing": Text("not on vehicle", style="red"),
            "unreachable": Text("skipped", style="red"),
        }
        print_table(
            ["parameter", Col("comp", "right"), Col("vehicle has", "right"),
             Col("file wants", "right"), "unit", ""],
            [[r["name"], str(r["component"]), _show(r["old"]), _show(r["new"]), r["unit"],
              marks[r["state"]]] for r in rows.values()],
            title=f"{vehicle_file} → vehicle {target}",
            console=err_console if json_out else console,
        )  # fmt: skip
        if changes and not yes:
            if not sys.stdin.isatty():
                raise UsageError(
                    f"{len(changes)} parameter(s) would change: confirm with --yes "
                    "(stdin is not a terminal)"
                )
            if not typer.confirm(f"write {len(changes)} parameter(s) to vehicle {target}?"):
                err_console.print("nothing written")
                raise typer.Exit(EXIT_FAILURE)
        written_comps: set[int] = set()
        for r in changes:
            res = gs.param_set(
                target,
                r["name"],
                r["new"],
                ptype=r["type"],
                component=r["component"],
                timeout_s=timeout,
                retries=retries,
                verify=False,
            )
            r["got"] = res.got
            if res.ok:
                written_comps.add(r["component"])
            else:
                r["state"], r["why"] = "failed", res.message
        # verify every value (changed or not) by reading it back
        for r in rows.values():
            if r["state"] not in ("change", "same"):
                continue
            try:
                back = gs.param_get(
                    target, r["name"], component=r["component"], timeout_s=timeout, retries=retries
                )
            except LinkError as e:
                r["state"], r["why"] = "failed", f"read back: {str(e).split(': ', 1)[-1]}"
                continue
            r["got"] = back.value
            if not _same_value(back.value, r["new"], back.type):
                r["state"], r["why"] = "failed", f"reads back {_show(back.value)}"
            else:
                r["state"] = "applied" if r["state"] == "change" else "verified"
        persist_err: dict[int, str] = {}
        if persist:
            for c in sorted(written_comps):
                res = gs.storage_write(
                    target, component=c, timeout_s=max(1.0, timeout), retries=retries
                )
                if not res.ok:
                    persist_err[c] = f"MAV_CMD_PREFLIGHT_STORAGE on component {c}: {res.message}"
        for r in rows.values():
            if r["state"] == "applied" and r["component"] in persist_err:
                r["state"], r["why"] = "not persisted", persist_err[r["component"]]
    bad_states = {"failed", "not persisted"} | (
        set() if skip_missing else {"missing", "unreachable"}
    )
    bad = [r for r in rows.values() if r["state"] in bad_states]
    applied = [r for r in rows.values() if r["state"] == "applied"]
    if json_out:
        print_json(
            {
                "sysid": target,
                "ok": not bad,
                "persisted": persist and not persist_err,
                "parameters": [
                    {
                        k: r.get(k)
                        for k in ("name", "component", "old", "new", "got", "state", "why")
                    }
                    for r in rows.values()
                ],
            }
        )
    else:
        console.print(
            f"vehicle {target}: {len(applied)} written, "
            f"{sum(r['state'] == 'verified' for r in rows.values())} already right, "
            f"{len(bad)} NOT applied"
            + (
                f", {sum(r['state'] in ('missing', 'unreachable') for r in rows.values())} "
                "skipped (not on the vehicle, or its component not answering)"
                if skip_missing
                else ""
            ),
            highlight=False,
        )
    for r in bad:
        err_console.print(
            f"[bold red]not applied:[/] {r['name']} = {_show(r['new'])}: {r.get('why', r['state'])}",
            highlight=False,
        )
    if bad:
        err_console.print(
            f"[bold red]error:[/] configuration of vehicle {target} incomplete: "
            f"{len(bad)} of {len(rows)} parameters not applied",
            highlight=False,
        )
        raise typer.Exit(EXIT_FAILURE)

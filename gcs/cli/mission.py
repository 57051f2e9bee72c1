"""``gcs mission upload|download|clear``: missions in QGroundControl WPL 110 or planner JSON.

``upload FILE``: a WPL file, or a planner JSON file with one mission, goes to the chosen
vehicle(s); a planner JSON file with one mission per sysid (``{"vehicles": [{"sysid": 1, …}]}``)
sends each vehicle its own mission (``--all`` = every vehicle the file names).  Uploads to
several vehicles run concurrently; each is reported, and the exit code is 1 if any failed.
``download -o FILE`` writes WPL 110 (``.json``: planner JSON).  ``clear`` removes the mission.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import typer

from gcs.cli import ground_common as gc
from gcs.cli import mission_run
from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.cli.tables import print_rich_table
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="Missions: upload, download, clear (WPL 110 / JSON).")
app.add_typer(mission_run.run_app, name="run")


def _report(what: str, results: dict[int, str | None], json_out: bool, extra: dict | None = None):
    if json_out:
        print_json(
            {
                "results": [
                    {"sysid": s, "ok": e is None, "message": e or "ok", **(extra or {}).get(s, {})}
                    for s, e in sorted(results.items())
                ]
            }
        )
    else:
        from rich.table import Table

        t = Table(
            title=f"mission {what}: {sum(e is None for e in results.values())}/{len(results)} ok"
        )
        t.add_column("sysid", justify="right")
        t.add_column("result")
        for s, e in sorted(results.items()):
            t.add_row(
                str(s),
                "[green]ok[/]" + (f" {extra[s]['note']}" if extra and s in extra else "")
                if e is None
                else f"[bold red]FAILED[/] {e}",
            )
        print_rich_table(t)
    failed = {s: e for s, e in results.items() if e is not None}
    for s, e in sorted(failed.items()):
        err_console.print(f"[bold red]error:[/] vehicle {s}: {e}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILURE)


def _each(gs: Any, targets: list[int], fn) -> dict[int, str | None]:
    from gcs.errors import LinkError

    def one(s: int) -> str | None:
        try:
            fn(s)
        except LinkError as e:
            return str(e).split(": ", 1)[-1] if str(e).startswith(f"vehicle {s}") else str(e)
        return None

    if not targets:
        return {}
    with ThreadPoolExecutor(max_workers=min(32, len(targets))) as ex:
        return dict(zip(targets, ex.map(one, targets), strict=True))


def _check_fences(gs: Any, file: Path, plan: dict[int, list[Any]]) -> None:
    """UsageError naming the file, the vehicle and the item when a local-frame item lies
    outside the geofence the vehicle's onboard process holds (FS_FENCE_R, component 191); a
    vehicle without an onboard process that answers is checked against the workspace only."""
    from gcs.errors import LinkError
    from gcs.links.missions import outside_fence
    from gcs.paramdefs import ONBOARD

    def fence(s: int) -> float | None:
        try:
            return float(
                gs.param_get(s, "FS_FENCE_R", component=ONBOARD, timeout_s=0.3, retries=1).value
            )
        except LinkError:
            return None

    targets = sorted(plan)
    if not targets:
        return
    with ThreadPoolExecutor(max_workers=min(32, len(targets))) as ex:
        fences = dict(zip(targets, ex.map(fence, targets), strict=True))
    for s in targets:
        r = fences[s]
        out = None if r is None else outside_fence(plan[s], r)
        if out is not None:
            i, d = out
            raise UsageError(
                f"{file}: item {i} is {d:.1f} m from the origin, outside vehicle {s}'s "
                f"geofence (FS_FENCE_R = {r:g} m); nothing was uploaded"
            )


@app.command("upload")
def upload(
    file: Path = typer.Argument(..., help="WPL 110 (.waypoints/.txt) or planner JSON file."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = typer.Option(1.0, "--timeout", min=0.05, help="Per-step timeout [s]."),
    retries: int = gc.RetriesOpt,
    allow_empty: bool = typer.Option(
        False,
        "--allow-empty",
        help="Accept a file without mission items (the upload clears the vehicle's mission).",
    ),
    json_out: bool = gc.JsonOpt,
) -> None:
    """Upload a mission to one vehicle, several, or each vehicle named in a planner file.

    Every item must lie inside the workspace (local frames: |north|, |east|, |down| <= 10 km)
    or on the globe, and inside the geofence of each vehicle whose onboard process answers
    (FS_FENCE_R); nothing is clamped.  A file without items is refused unless
    ``--allow-empty``."""
    from gcs.links.missions import read_mission_file

    # malformed, empty or out-of-range file: one clear line, exit 2, before any link opens
    missions = read_mission_file(file, allow_empty=allow_empty)
    per_vehicle = {m.sysid: m for m in missions if m.sysid is not None}
    anonymous = [m for m in missions if m.sysid is None]
    with gc.station(connect, keys) as gs:
        if per_vehicle and not anonymous:
            want = sorted(per_vehicle) if (all_ or not sysid) else sorted(set(sysid))
            unknown = [s for s in want if s not in per_vehicle]
            if unknown:
                raise UsageError(
                    f"{file}: has no mission for vehicle {', '.join(map(str, unknown))} "
                    f"(it has {', '.join(map(str, sorted(per_vehicle)))})"
                )
            targets, missing = gc.choose(gs, want, False, wait, strict=False)
            plan = {s: per_vehicle[s].items for s in targets}
        else:
            if len(missions) != 1:
                raise UsageError(
                    f"{file}: {len(missions)} missions without sysids; give each a sysid"
                )
            targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
            plan = {s: missions[0].items for s in targets}
        _check_fences(gs, file, plan)  # before anything is sent: exit 2, no vehicle changed
        results = _each(
            gs, targets, lambda s: gs.mission_upload(s, plan[s], timeout_s=timeout, retries=retries)
        )
    for s in missing:
        results[s] = f"nothing heard within {wait:g} s"
    extra = {
        s: {"items": len(plan.get(s, [])), "note": f"{len(plan.get(s, []))} items"} for s in results
    }
    _report("upload", results, json_out, extra)


@app.command("download")
def download(
    out: Path | None = typer.Option(
        None,
        "--out",
        "-o",
        help="Write here (.json → planner JSON, else WPL 110); '{sysid}' allowed.",
    ),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = typer.Option(1.0, "--timeout", min=0.05, help="Per-step timeout [s]."),
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Download the mission(s); WPL 110 on stdout unless --out is given."""
    from gcs.links.missions import Mission, format_plan_json, format_wpl

    got: dict[int, Any] = {}
    with gc.station(connect, keys) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)

        def fetch(s: int) -> None:
            got[s] = gs.mission_download(s, timeout_s=timeout, retries=retries)

        results = _each(gs, targets, fetch)
    for s in missing:
        results[s] = f"nothing heard within {wait:g} s"
    ok = sorted(s for s in got if results.get(s) is None)
    if out is not None and len(ok) > 1 and "{sysid}" not in str(out) and out.suffix != ".json":
        raise UsageError(f"{out}: several vehicles: put '{{sysid}}' in the name or use .json")
    if json_out and out is None:
        print_json({"vehicles": [{"sysid": s, "items": len(got[s])} for s in ok]})
    if out is None and not json_out:
        for s in ok:
            if len(ok) > 1:
                console.print(f"# vehicle {s}", highlight=False)
            console.print(format_wpl(got[s]), end="", highlight=False, soft_wrap=True)
    elif out is not None:
        if out.suffix == ".json" and "{sysid}" not in str(out):
            out.write_text(format_plan_json([Mission(got[s], s) for s in ok]), encoding="utf-8")
            err_console.print(f"wrote {out}")
        else:
            for s in ok:
                p = Path(str(out).replace("{sysid}", str(s)))
                text = (
                    format_plan_json([Mission(got[s], s)])
                    if p.suffix == ".json"
                    else format_wpl(got[s])
                )
                p.write_text(text, encoding="utf-8")
                err_console.print(f"vehicle {s}: {len(got[s])} items → {p}")
    failed = {s: e for s, e in results.items() if e is not None}
    for s, e in sorted(failed.items()):
        err_console.print(f"[bold red]error:[/] vehicle {s}: {e}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILURE)


@app.command("clear")
def clear(
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    timeout: float = typer.Option(1.0, "--timeout", min=0.05, help="Per-attempt timeout [s]."),
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Remove the mission from the vehicle(s)."""
    with gc.station(connect, keys) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        results = _each(
            gs, targets, lambda s: gs.mission_clear(s, timeout_s=timeout, retries=retries)
        )
    for s in missing:
        results[s] = f"nothing heard within {wait:g} s"
    _report("clear", results, json_out)

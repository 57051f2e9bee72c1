"""``gcs params list|get|set|diff|save|load|show``: vehicle parameters, per vehicle or ``--all``.

Downloads from several vehicles run concurrently.  Every write is verified by its echo and a
read back; ``--persist`` then sends MAV_CMD_PREFLIGHT_STORAGE.  Files are QGroundControl
parameter files (``sysid compid name value type``, tab separated; ``save --all`` writes every
vehicle into one file) or MAVProxy files (``NAME VALUE``) when reading.

Values are checked against the parameter's metadata (:mod:`gcs.links.mav.metadata`: range,
finite, float32) before anything is sent; ``show`` prints that metadata.

Exit codes: 0 ok; 1 a vehicle failed (any vehicle, with ``--all``; each is reported); for
``diff``, 1 also when differences were found (as diff(1)); 2 bad input.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path
from typing import Any

import typer

from gcs.cli import ground_common as gc
from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.cli.tables import Col, WideOpt, print_table
from gcs.errors import DataError, UsageError

app = typer.Typer(
    no_args_is_help=True, help="Vehicle parameters: list, get, set, diff, save, load, show."
)

ComponentOpt = typer.Option(
    1, "--component", min=0, max=255, help="MAVLink component (1 autopilot, 191 onboard)."
)
EncodingOpt = typer.Option(
    None,
    "--param-encoding",
    help="Integer parameter encoding: cast | bytewise (default: ask the vehicle).",
)


def _enc(encoding: str | None) -> Any:
    if encoding not in (None, "cast", "bytewise"):
        raise UsageError(f"--param-encoding must be cast or bytewise, got {encoding!r}")
    return encoding


def _fail_if(failed: dict[int, str], what: str) -> None:
    for s, msg in sorted(failed.items()):
        err_console.print(f"[bold red]error:[/] vehicle {s}: {msg}", highlight=False)
    if failed:
        raise typer.Exit(EXIT_FAILURE)


def _download(gs: Any, targets: list[int], component: int, timeout: float) -> tuple[dict, dict]:
    from gcs.errors import LinkError

    got = gs.param_list_many(targets, component=component, timeout_s=max(5.0, timeout))
    ok = {s: v for s, v in got.items() if not isinstance(v, LinkError)}
    failed = {s: str(v).split(": ", 1)[-1] for s, v in got.items() if isinstance(v, LinkError)}
    return ok, failed


def _missing(gs: Any, missing: list[int], wait: float) -> dict[int, str]:
    return {s: f"nothing heard within {wait:g} s" for s in missing}


@app.command("list")
def list_(
    pattern: str = typer.Argument("*", help="Only names matching this glob (e.g. 'MPC_*')."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
    timeout: float = typer.Option(5.0, "--timeout", min=0.5, help="Whole download limit [s]."),
    json_out: bool = gc.JsonOpt,
    wide: bool = WideOpt,
) -> None:
    """Download and show every parameter."""
    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        ok, failed = _download(gs, targets, component, timeout)
        failed.update(_missing(gs, missing, wait))
    pat = pattern.upper()
    if json_out:
        print_json(
            {
                "vehicles": {
                    str(s): {
                        n: {"value": p.value, "type": p.type_name}
                        for n, p in ps.items()
                        if fnmatch.fnmatchcase(n, pat)
                    }
                    for s, ps in sorted(ok.items())
                },
                "failed": {str(s): m for s, m in failed.items()},
            }
        )
    elif ok:
        rows = [
            [str(s), n, _show(p.value), p.type_name]
            for s, ps in sorted(ok.items())
            for n, p in sorted(ps.items())
            if fnmatch.fnmatchcase(n, pat)
        ]
        print_table([Col("sysid", "right"), "name", Col("value", "right"), "type"], rows,
                    title=f"parameters of vehicle {', '.join(map(str, sorted(ok)))}",
                    wide=wide)  # fmt: skip
        err_console.print(
            ", ".join(f"vehicle {s}: {len(ps)} parameters" for s, ps in sorted(ok.items()))
        )
    _fail_if(failed, "list")


def _show(v: Any) -> str:
    return str(v) if isinstance(v, int) else f"{v:.7g}"


@app.command("get")
def get(
    names: list[str] = typer.Argument(..., help="Parameter names."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Read parameters by name."""
    from concurrent.futures import ThreadPoolExecutor

    from gcs.errors import LinkError

    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        failed = _missing(gs, missing, wait)

        def one(s: int) -> tuple[int, dict[str, Any], list[str]]:
            vals, errs = {}, []
            for n in names:
                try:
                    vals[n] = gs.param_get(
                        s, n, component=component, timeout_s=timeout, retries=retries
                    )
                except LinkError as e:
                    errs.append(str(e).split(": ", 1)[-1])
            return s, vals, errs

        with ThreadPoolExecutor(max_workers=max(1, min(32, len(targets)))) as ex:
            res = list(ex.map(one, targets))
    for s, _, errs in res:
        if errs:
            failed[s] = "; ".join(errs)
    if json_out:
        print_json(
            {
                "vehicles": {
                    str(s): {n: {"value": p.value, "type": p.type_name} for n, p in v.items()}
                    for s, v, _ in res
                },
                "failed": {str(s): m for s, m in failed.items()},
            }
        )
    else:
        for s, v, _ in res:
            for n, p in v.items():
                console.print(f"{s}\t{n}\t{_show(p.value)}\t{p.type_name}", highlight=False)
    _fail_if(failed, "get")


def _parse_value(text: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"value must be a number, got {text!r}") from None


def _check_values(where: str, values: list[tuple[str, float]], component: int) -> None:
    """UsageError ``where: NAME value outside [min, max] unit`` for the first refused value."""
    from gcs.links.mav import metadata

    comp = component if component in metadata.BY_COMPONENT else None
    for name, value in values:
        why = metadata.check(name, value, comp)
        if why is not None:
            raise UsageError(f"{where}: {why}")


def _write(
    gs: Any,
    s: int,
    values: dict[str, tuple[Any, int | None]],
    component: int,
    timeout: float,
    retries: int,
    persist: bool,
) -> tuple[list[Any], str | None]:
    results = gs.param_set_many(s, values, component=component, timeout_s=timeout, retries=retries)
    perr = None
    if persist and results and all(r.ok for r in results):
        c = gs.storage_write(s, component=component, timeout_s=max(timeout, 1.0), retries=retries)
        if not c.ok:
            perr = f"written but not persisted: MAV_CMD_PREFLIGHT_STORAGE {c.message}"
    return results, perr


def _report_writes(per_vehicle: dict[int, tuple[list[Any], str | None]], json_out: bool) -> dict:
    failed: dict[int, str] = {}
    rows = []
    for s, (results, perr) in sorted(per_vehicle.items()):
        bad = [r for r in results if not r.ok]
        if bad:
            failed[s] = f"{len(bad)} of {len(results)} not applied: " + "; ".join(
                f"{r.name} ({r.message})" for r in bad
            )
        elif perr:
            failed[s] = perr
        for r in results:
            rows.append((s, r))
    if json_out:
        print_json(
            {
                "results": [
                    {
                        "sysid": s,
                        "name": r.name,
                        "ok": r.ok,
                        "wanted": r.wanted,
                        "got": r.got,
                        "message": r.message,
                    }
                    for s, r in rows
                ],
                "failed": {str(s): m for s, m in failed.items()},
            }
        )
    elif rows:
        from rich.text import Text

        print_table(
            [Col("sysid", "right"), "name", Col("wanted", "right"), Col("vehicle has", "right"),
             "result"],
            [
                [str(s), r.name, _show(r.wanted), "—" if r.got is None else _show(r.got),
                 Text("applied", style="green") if r.ok
                 else Text.assemble(("NOT APPLIED", "bold red"), f" {r.message}")]
                for s, r in rows
            ],
            title="parameter writes",
        )  # fmt: skip
    return failed


@app.command("set")
def set_(
    name: str = typer.Argument(..., help="Parameter name."),
    value: str = typer.Argument(..., help="New value."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    persist: bool = typer.Option(False, "--persist", help="Then MAV_CMD_PREFLIGHT_STORAGE."),
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Set one parameter (verified by reading it back)."""
    from concurrent.futures import ThreadPoolExecutor

    val = _parse_value(value)
    _check_values("params set", [(name, val)], component)
    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        with ThreadPoolExecutor(max_workers=max(1, min(32, len(targets)))) as ex:
            res = dict(
                zip(
                    targets,
                    ex.map(
                        lambda s: _write(
                            gs, s, {name: (val, None)}, component, timeout, retries, persist
                        ),
                        targets,
                    ),
                    strict=True,
                )
            )
    failed = _report_writes(res, json_out)
    failed.update(_missing(None, missing, wait))
    _fail_if(failed, "set")


def _read_file(path: Path) -> list[Any]:
    from gcs.inputs import read_text
    from gcs.paramdefs import parse_param_file

    rows = parse_param_file(read_text(path, "params"), str(path))
    if not rows:
        raise DataError(f"{path}: no parameters in the file")
    return rows


def _rows_for(rows: list[Any], s: int, component: int) -> list[Any]:
    ids = {r.sysid for r in rows if r.sysid is not None}
    # a one-vehicle file applies to whichever vehicle is chosen
    sel = rows if len(ids) <= 1 else [r for r in rows if r.sysid == s]
    return [r for r in sel if r.component in (None, component)]


@app.command("save")
def save(
    out: Path = typer.Argument(..., help="Parameter file to write (QGC format)."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
) -> None:
    """Download parameters into a file (all chosen vehicles in one file)."""
    from gcs.paramdefs import ParamRow, format_param_file

    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        ok, failed = _download(gs, targets, component, 5.0)
        failed.update(_missing(gs, missing, wait))
    rows = [
        ParamRow(s, component, n, p.value, p.type)
        for s, ps in sorted(ok.items())
        for n, p in sorted(ps.items())
    ]
    if rows:
        out.write_text(
            format_param_file(rows, f"vehicle {', '.join(map(str, sorted(ok)))}"), encoding="utf-8"
        )
        err_console.print(f"wrote {len(rows)} parameters of {len(ok)} vehicle(s) to {out}")
    _fail_if(failed, "save")


@app.command("diff")
def diff(
    file: Path = typer.Argument(..., help="Parameter file to compare with."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Compare the vehicles' parameters with a file (exit 1 if they differ)."""
    from gcs.links.mav.params import same_value as _same_value

    rows = _read_file(file)
    for r in rows:
        if r.component in (None, component):
            _check_values(f"{file}:{r.line}", [(r.name, r.value)], component)
    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        ok, failed = _download(gs, targets, component, 5.0)
        failed.update(_missing(gs, missing, wait))
    diffs = []
    for s, ps in sorted(ok.items()):
        for r in _rows_for(rows, s, component):
            p = ps.get(r.name)
            if p is None:
                diffs.append((s, r.name, r.value, None, "not on the vehicle"))
            elif not _same_value(p.value, r.value, p.type):
                diffs.append((s, r.name, r.value, p.value, "differs"))
    if json_out:
        print_json(
            {
                "differences": [
                    {"sysid": s, "name": n, "file": fv, "vehicle": vv, "what": w}
                    for s, n, fv, vv, w in diffs
                ],
                "failed": {str(s): m for s, m in failed.items()},
            }
        )
    elif diffs:
        print_table(
            [Col("sysid", "right"), "name", Col("file", "right"), Col("vehicle", "right"), ""],
            [[str(s), n, _show(fv), "—" if vv is None else _show(vv), w]
             for s, n, fv, vv, w in diffs],
            title=f"{file} vs vehicle(s): {len(diffs)} difference(s)",
        )  # fmt: skip
    elif ok:
        console.print(
            f"{file}: no differences on vehicle {', '.join(map(str, sorted(ok)))}", highlight=False
        )
    _fail_if(failed, "diff")
    if diffs:
        raise typer.Exit(EXIT_FAILURE)


@app.command("load")
def load(
    file: Path = typer.Argument(..., help="Parameter file to write to the vehicles."),
    connect: list[str] = gc.ConnectOpt,
    sysid: list[int] = gc.SysidOpt,
    all_: bool = gc.AllOpt,
    component: int = ComponentOpt,
    persist: bool = typer.Option(True, "--persist/--no-persist", help="MAV_CMD_PREFLIGHT_STORAGE."),
    wait: float = gc.WaitOpt,
    keys: Path | None = gc.KeysOpt,
    encoding: str | None = EncodingOpt,
    timeout: float = gc.TimeoutOpt,
    retries: int = gc.RetriesOpt,
    json_out: bool = gc.JsonOpt,
) -> None:
    """Write the file's values (only those that differ), verify each, persist."""
    from concurrent.futures import ThreadPoolExecutor

    from gcs.links.mav.params import same_value as _same_value

    rows = _read_file(file)
    for r in rows:
        if r.component in (None, component):
            _check_values(f"{file}:{r.line}", [(r.name, r.value)], component)
    with gc.station(connect, keys, param_encoding=_enc(encoding)) as gs:
        targets, missing = gc.choose(gs, sysid, all_, wait, strict=False)
        ok, failed = _download(gs, targets, component, 5.0)
        failed.update(_missing(gs, missing, wait))

        def one(s: int) -> tuple[list[Any], str | None]:
            ps = ok[s]
            todo: dict[str, tuple[Any, int | None]] = {}
            for r in _rows_for(rows, s, component):
                p = ps.get(r.name)
                if p is None or not _same_value(p.value, r.value, p.type):
                    todo[r.name] = (r.value, None if p is None else p.type)
            if not todo:
                return [], None
            return _write(gs, s, todo, component, timeout, retries, persist)

        with ThreadPoolExecutor(max_workers=max(1, min(32, len(ok)))) as ex:
            res = dict(zip(sorted(ok), ex.map(one, sorted(ok)), strict=True))
    failed.update(_report_writes(res, json_out))
    for s, (results, _) in res.items():
        if not results and s not in failed:
            err_console.print(f"vehicle {s}: already matches {file}")
    _fail_if(failed, "load")


@app.command("show")
def show(
    names: list[str] = typer.Argument(..., help="Parameter names (or patterns: 'MPC_*')."),
    component: int | None = typer.Option(
        None, "--component", min=0, max=255, help="Only this component (1 autopilot, 191 onboard)."
    ),
    json_out: bool = gc.JsonOpt,
) -> None:
    """Print parameters' metadata: component, type, range, unit, description (no vehicle)."""
    from gcs.links.mav import metadata

    comps = [component] if component is not None else sorted(metadata.BY_COMPONENT)
    found: list[tuple[int, Any]] = []
    for want in names:
        hits = [
            (c, m)
            for c in comps
            for n, m in sorted(metadata.BY_COMPONENT.get(c, {}).items())
            if fnmatch.fnmatchcase(n, want.upper())
        ]
        if not hits:
            raise UsageError(f"params show: no metadata for {want} (gcs params show '*' lists all)")
        found += [h for h in hits if h not in found]
    if json_out:
        print_json({"parameters": [{"component": c, **m.as_dict()} for c, m in found]})
        return
    for c, m in found:
        console.print(
            f"{m.name} (component {c}, {m.type_name}): {m.range_text()}  {m.description}",
            highlight=False,
            soft_wrap=True,
        )

"""``gcs pattern make``: printable ring patterns at true scale."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli.common import console, print_json
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="Printable localization patterns.")


def _parse_id(text: str | None) -> int | None:
    if text is None or text.strip().lower() in ("", "none", "plain", "-"):
        return None
    try:
        return int(text)
    except ValueError:
        raise UsageError(f"--id: expected an integer or 'none', got {text!r}") from None


@app.command("make")
def make(
    out: Path = typer.Option(..., "--out", "-o", help="Output file: .svg, .pdf or .png."),
    pattern_id: str = typer.Option(
        None, "--id", help="Pattern ID to print in the code ring; omit or 'none' for a plain ring."
    ),
    outer_diameter: float = typer.Option(
        0.18, "--outer-diameter", help="Outer diameter d_o of the black ring [m]."
    ),
    inner_diameter: float = typer.Option(
        None,
        "--inner-diameter",
        help="Diameter d_i of the white inner disc [m] (default d_o*50/122).",
    ),
    margin: float = typer.Option(
        0.15, "--margin", help="White paper around the ring, as a fraction of d_o on each side."
    ),
    dpi: float = typer.Option(300.0, "--dpi", help="Resolution of a PNG [dots per inch]."),
    json_out: bool = typer.Option(False, "--json", help="Print {file, id, d_o_m, d_i_m, ...}."),
) -> None:
    """Write a printable pattern at true physical scale, with a scale bar and its ID."""
    from gcs.vision.pattern import CODEBOOK, PatternGeometry
    from gcs.vision.pattern_print import layout, write_pattern

    pid = _parse_id(pattern_id)
    if pid is not None and not 0 <= pid < len(CODEBOOK):
        raise UsageError(f"--id: must be 0..{len(CODEBOOK) - 1} or 'none', got {pid}")
    if not 0 < dpi <= 2400:
        raise UsageError(f"--dpi: must be in (0, 2400], got {dpi}")
    try:
        geom = PatternGeometry(outer_diameter, inner_diameter, margin=margin)
    except ValueError as e:
        raise UsageError(f"--outer-diameter/--inner-diameter: {e}") from None
    if not 0 <= margin <= 2:
        raise UsageError(f"--margin: must be in [0, 2], got {margin}")
    try:
        path = write_pattern(out, geom, pid, dpi=dpi)
    except OSError as e:
        raise UsageError(f"{out}: cannot write: {e.strerror}") from None
    lay = layout(geom)
    info = {
        "file": str(path),
        "id": pid,
        "d_o_m": geom.outer_diameter_m,
        "d_i_m": geom.inner_diameter_m,
        "sheet_mm": [round(lay.width_mm, 3), round(lay.height_mm, 3)],
    }
    if json_out:
        print_json(info)
    else:
        ident = f"ID {pid}" if pid is not None else "plain ring"
        w, h = sorted((lay.width_mm, lay.height_mm))
        paper = "A4" if w <= 210 and h <= 297 else "A3" if w <= 297 and h <= 420 else "A2+"
        console.print(
            f"wrote {path}: {ident}, d_o = {1000 * geom.outer_diameter_m:.1f} mm, "
            f"sheet {lay.width_mm:.0f} x {lay.height_mm:.0f} mm, fits {paper} (print at 100 %)"
        )

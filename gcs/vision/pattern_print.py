"""Printable ring patterns at true physical scale.

The sheet shows the pattern exactly as :mod:`gcs.sim_vehicle.render` renders it and the
detector expects it: a white paper disc of radius ``(1/2 + margin) d_o`` (its outline drawn as a
thin, light dashed cutting line outside the white margin), the black ring between ``d_i/2`` and
``d_o/2``, the white inner disc and, for an ID, the white code sectors
(``gcs.vision.pattern.code_bits``) between ``code_r0`` and ``code_r1`` of the outer radius.
Looking at the printed face, the pattern's +x axis points right and +y up, so code sector i
spans the angles ``[2 pi i/16, 2 pi (i+1)/16)`` counter-clockwise from the right.
Below the pattern: a 50 mm (or 100 mm, for large patterns) scale bar with 10 mm ticks to check
the printer's scaling, and the ID and diameters in text.

SVG is written directly (1 user unit = 1 mm, ``width``/``height`` in mm); PDF and PNG go through
matplotlib with the figure size in inches equal to the sheet size, so 100 % printing gives the
true size.  Runs of adjacent white sectors are drawn as one shape (no hairline seams).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from gcs.errors import UsageError
from gcs.vision.pattern import CODE_CELLS, PatternGeometry, code_bits

FORMATS = ("svg", "pdf", "png")


@dataclass(frozen=True)
class SheetLayout:
    """Sheet geometry in millimetres (origin top-left, y down as in SVG)."""

    width_mm: float
    height_mm: float
    cx_mm: float
    cy_mm: float
    paper_r_mm: float
    outer_r_mm: float
    inner_r_mm: float
    code_r0_mm: float
    code_r1_mm: float
    bar_mm: float
    bar_x_mm: float
    bar_y_mm: float
    text_y_mm: float


def layout(geometry: PatternGeometry, page_margin_mm: float = 8.0) -> SheetLayout:
    """Where everything goes on the sheet for ``geometry``."""
    assert geometry.inner_diameter_m is not None
    assert geometry.code_r0 is not None and geometry.code_r1 is not None
    ro = 500.0 * geometry.outer_diameter_m
    rp = (0.5 + geometry.margin) * 1000.0 * geometry.outer_diameter_m
    bar = 100.0 if 2 * rp >= 130.0 else 50.0
    width = max(2 * rp, bar + 20.0) + 2 * page_margin_mm
    cx = width / 2
    cy = page_margin_mm + rp
    bar_y = cy + rp + 8.0
    text_y = bar_y + 12.0
    height = text_y + 4.0 + page_margin_mm
    return SheetLayout(
        width_mm=width,
        height_mm=height,
        cx_mm=cx,
        cy_mm=cy,
        paper_r_mm=rp,
        outer_r_mm=ro,
        inner_r_mm=500.0 * geometry.inner_diameter_m,
        code_r0_mm=geometry.code_r0 * ro,
        code_r1_mm=geometry.code_r1 * ro,
        bar_mm=bar,
        bar_x_mm=cx - bar / 2,
        bar_y_mm=bar_y,
        text_y_mm=text_y,
    )


def white_runs(pattern_id: int | None) -> list[tuple[int, int]]:
    """Runs of adjacent white code sectors as (first sector, count), wrapping around."""
    if pattern_id is None:
        return []
    bits = [bool(b) for b in code_bits(pattern_id)]
    n = CODE_CELLS
    if all(bits):
        return [(0, n)]
    start = next(i for i in range(n) if not bits[i])  # begin after a black sector
    runs: list[tuple[int, int]] = []
    i = 0
    while i < n:
        k = (start + i) % n
        if bits[k]:
            j = i
            while j < n and bits[(start + j) % n]:
                j += 1
            runs.append((k, j - i))
            i = j
        else:
            i += 1
    return runs


def caption(geometry: PatternGeometry, pattern_id: int | None) -> str:
    assert geometry.inner_diameter_m is not None
    ident = f"ID {pattern_id}" if pattern_id is not None else "plain ring (no ID)"
    return (
        f"{ident}   d_o = {1000 * geometry.outer_diameter_m:.1f} mm   "
        f"d_i = {1000 * geometry.inner_diameter_m:.1f} mm   print at 100 %"
    )


def _f(x: float) -> str:
    return f"{x:.4f}".rstrip("0").rstrip(".")


def _sector_path(lay: SheetLayout, first: int, count: int) -> str:
    a0 = 2 * math.pi * first / CODE_CELLS
    a1 = 2 * math.pi * (first + count) / CODE_CELLS
    r0, r1 = lay.code_r0_mm, lay.code_r1_mm

    def pt(r: float, a: float) -> str:  # pattern +y is up on the sheet (SVG y is down)
        return f"{_f(lay.cx_mm + r * math.cos(a))},{_f(lay.cy_mm - r * math.sin(a))}"

    large = 1 if a1 - a0 > math.pi else 0
    return (
        f"M {pt(r1, a0)} A {_f(r1)},{_f(r1)} 0 {large} 0 {pt(r1, a1)} "
        f"L {pt(r0, a1)} A {_f(r0)},{_f(r0)} 0 {large} 1 {pt(r0, a0)} Z"
    )


def svg_text(geometry: PatternGeometry, pattern_id: int | None) -> str:
    """The SVG document (1 unit = 1 mm)."""
    lay = layout(geometry)
    cx, cy = _f(lay.cx_mm), _f(lay.cy_mm)
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{_f(lay.width_mm)}mm" '
        f'height="{_f(lay.height_mm)}mm" viewBox="0 0 {_f(lay.width_mm)} {_f(lay.height_mm)}">',
        f"<title>{caption(geometry, pattern_id)}</title>",
        f'<rect x="0" y="0" width="{_f(lay.width_mm)}" height="{_f(lay.height_mm)}" '
        'fill="#ffffff"/>',
        f'<circle id="paper" cx="{cx}" cy="{cy}" r="{_f(lay.paper_r_mm)}" fill="#ffffff" '
        'stroke="#bbbbbb" stroke-width="0.2" stroke-dasharray="2,2"/>',
        f'<circle id="ring" cx="{cx}" cy="{cy}" r="{_f(lay.outer_r_mm)}" fill="#000000"/>',
        f'<circle id="inner" cx="{cx}" cy="{cy}" r="{_f(lay.inner_r_mm)}" fill="#ffffff"/>',
    ]
    for first, count in white_runs(pattern_id):
        if count == CODE_CELLS:
            parts.append(
                f'<circle class="code" cx="{cx}" cy="{cy}" r="{_f(lay.code_r1_mm)}" '
                f'fill="#ffffff"/><circle cx="{cx}" cy="{cy}" r="{_f(lay.code_r0_mm)}" '
                'fill="#000000"/>'
            )
        else:
            parts.append(
                f'<path class="code" d="{_sector_path(lay, first, count)}" fill="#ffffff"/>'
            )
    # scale bar with 10 mm ticks
    x0, y0, bar = lay.bar_x_mm, lay.bar_y_mm, lay.bar_mm
    parts.append(
        f'<rect id="scalebar" x="{_f(x0)}" y="{_f(y0)}" width="{_f(bar)}" height="1.5" '
        'fill="#000000"/>'
    )
    for k in range(int(bar // 10) + 1):
        x = x0 + 10 * k
        parts.append(
            f'<rect x="{_f(x - 0.15)}" y="{_f(y0 - 2)}" width="0.3" height="3.5" fill="#000000"/>'
        )
    parts.append(
        f'<text x="{_f(x0 + bar / 2)}" y="{_f(y0 + 6)}" font-family="sans-serif" '
        f'font-size="3.5" text-anchor="middle">{int(bar)} mm</text>'
    )
    parts.append(
        f'<text id="caption" x="{_f(lay.cx_mm)}" y="{_f(lay.text_y_mm)}" '
        'font-family="sans-serif" font-size="4" text-anchor="middle">'
        f"{caption(geometry, pattern_id)}</text>"
    )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _matplotlib_figure(geometry: PatternGeometry, pattern_id: int | None):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle, Wedge

    lay = layout(geometry)
    fig = Figure(figsize=(lay.width_mm / 25.4, lay.height_mm / 25.4))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, lay.width_mm)
    ax.set_ylim(lay.height_mm, 0)  # y down, like the SVG
    ax.set_aspect("equal")
    ax.axis("off")
    c = (lay.cx_mm, lay.cy_mm)
    lw_pt = 0.2 / 25.4 * 72
    ax.add_patch(Circle(c, lay.paper_r_mm, fc="white", ec="#bbbbbb", lw=lw_pt, ls=(0, (5, 5))))
    ax.add_patch(Circle(c, lay.outer_r_mm, fc="black", ec="none"))
    ax.add_patch(Circle(c, lay.inner_r_mm, fc="white", ec="none"))
    for first, count in white_runs(pattern_id):
        # the axes' y is flipped, so pattern angle a appears at -a: draw the wedge at -a
        t1 = -360.0 * (first + count) / CODE_CELLS
        t2 = -360.0 * first / CODE_CELLS
        ax.add_patch(
            Wedge(c, lay.code_r1_mm, t1, t2, width=lay.code_r1_mm - lay.code_r0_mm, fc="white",
                  ec="none")
        )  # fmt: skip
    x0, y0, bar = lay.bar_x_mm, lay.bar_y_mm, lay.bar_mm
    ax.add_patch(Rectangle((x0, y0), bar, 1.5, fc="black", ec="none"))
    for k in range(int(bar // 10) + 1):
        ax.add_patch(Rectangle((x0 + 10 * k - 0.15, y0 - 2), 0.3, 3.5, fc="black", ec="none"))
    pt_per_mm = 72 / 25.4
    ax.text(x0 + bar / 2, y0 + 6, f"{int(bar)} mm", ha="center", va="baseline",
            fontsize=3.5 * pt_per_mm, family="sans-serif")  # fmt: skip
    ax.text(lay.cx_mm, lay.text_y_mm, caption(geometry, pattern_id), ha="center",
            va="baseline", fontsize=4 * pt_per_mm, family="sans-serif")  # fmt: skip
    return fig


def write_pattern(
    path: str | Path,
    geometry: PatternGeometry,
    pattern_id: int | None,
    dpi: float = 300.0,
) -> Path:
    """Write the printable sheet; the format comes from the suffix (.svg, .pdf, .png)."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise UsageError(f"{path}: unknown format {path.suffix!r}; use .svg, .pdf or .png")
    if pattern_id is not None:
        code_bits(pattern_id)  # raises ValueError for an unknown ID
    if fmt == "svg":
        path.write_text(svg_text(geometry, pattern_id))
        return path
    fig = _matplotlib_figure(geometry, pattern_id)
    if fmt == "png":
        fig.savefig(path, dpi=dpi, facecolor="white")
    else:
        fig.savefig(path, facecolor="white")
    return path

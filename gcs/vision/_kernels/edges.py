"""Sub-pixel boundary points of the outer ring and the inner disc, measured across the edge
at the mid level of the pattern's core grey levels."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def _crossing(v0, v1, level):
    """Fraction t in [0, 1] where the line from v0 (at 0) to v1 (at 1) crosses ``level``."""
    d = v0 - v1
    if d == 0.0:
        return 0.5
    return (v0 - level) / d


@njit(cache=True)
def _spread(flat, i0, step, blur):
    """Second moment [px^2] of the 6 grey differences from flat[i0] in steps of ``step`` (from
    4 px outside to 2 px inside the boundary pixel; negative differences, i.e. the paper
    margin's own outer edge or code cells, count as 0), added to blur[0]; blur[1] += 1."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for k in range(6):
        d = float(flat[i0 + k * step]) - float(flat[i0 + (k + 1) * step])
        if d < 0.0:  # the paper margin's own outer edge (or noise): not part of this edge
            d = 0.0
        s0 += d
        s1 += d * k
        s2 += d * k * k
    if s0 > 0.0:
        m = s1 / s0
        blur[0] += s2 / s0 - m * m
        blur[1] += 1.0


@njit(cache=True)
def edge_points(
    flat, buf, width, label, xmin, xmax, ymin, ymax, cx, cy, band, white, black, out, blur
):
    """Sub-pixel points of the outer boundary of black segment ``label`` [px].

    Rows within ``band`` * half-height of the centre give a left and a right point, columns within
    ``band`` * half-width a top and a bottom point (so each point is measured across the edge,
    never along it).  Along the row (column) the grey profile from 2 px outside to 1 px inside the
    boundary pixel is searched for the crossing of the mid level between ``white`` (the paper
    white, measured in the middle of the inner disc: the paper margin outside the ring is too
    narrow on distant patterns to show its true white under blur) and ``black`` (the ring's
    black: mean of its darker half, free of the blurred edges), linearly interpolated.  Returns the number of
    points in ``out``.

    ``blur`` (2,) accumulates the edge spread: for rows (columns) within 0.4 of the half-height
    (half-width) of the centre, where the edge is nearly perpendicular to the profile, the
    second moment of the grey differences across the edge (sum of moments, count).
    """
    n = 0
    hh = 0.5 * (ymax - ymin)
    hw = 0.5 * (xmax - xmin)
    for y in range(ymin, ymax + 1):
        if abs(y - cy) > band * hh:
            continue
        row = y * width
        lo = xmin
        while lo < xmax and buf[row + lo] != label:
            lo += 1
        hi = xmax
        while hi > xmin and buf[row + hi] != label:
            hi -= 1
        if buf[row + lo] != label or hi < lo:
            continue
        # left edge: outside at lo-2 .. inside at lo+1
        if abs(y - cy) <= 0.4 * hh:
            _spread(flat, row + lo - 4, 1, blur)
            _spread(flat, row + hi + 4, -1, blur)
        vo = white
        vi = black
        level = 0.5 * (vo + vi)
        if vo - vi > 8.0:
            for xx in range(lo - 2, lo + 1):
                a = float(flat[row + xx])
                b = float(flat[row + xx + 1])
                if a >= level and b < level:
                    out[n, 0] = xx + _crossing(a, b, level)
                    out[n, 1] = y
                    n += 1
                    break
        vo = white
        vi = black
        level = 0.5 * (vo + vi)
        if vo - vi > 8.0:
            for xx in range(hi + 2, hi - 1, -1):
                a = float(flat[row + xx])
                b = float(flat[row + xx - 1])
                if a >= level and b < level:
                    out[n, 0] = xx - _crossing(a, b, level)
                    out[n, 1] = y
                    n += 1
                    break
    for x in range(xmin, xmax + 1):
        if abs(x - cx) > band * hw:
            continue
        lo = ymin
        while lo < ymax and buf[lo * width + x] != label:
            lo += 1
        hi = ymax
        while hi > ymin and buf[hi * width + x] != label:
            hi -= 1
        if buf[lo * width + x] != label or hi < lo:
            continue
        if abs(x - cx) <= 0.4 * hw:
            _spread(flat, (lo - 4) * width + x, width, blur)
            _spread(flat, (hi + 4) * width + x, -width, blur)
        vo = white
        vi = black
        level = 0.5 * (vo + vi)
        if vo - vi > 8.0:
            for yy in range(lo - 2, lo + 1):
                a = float(flat[yy * width + x])
                b = float(flat[(yy + 1) * width + x])
                if a >= level and b < level:
                    out[n, 0] = x
                    out[n, 1] = yy + _crossing(a, b, level)
                    n += 1
                    break
        vo = white
        vi = black
        level = 0.5 * (vo + vi)
        if vo - vi > 8.0:
            for yy in range(hi + 2, hi - 1, -1):
                a = float(flat[yy * width + x])
                b = float(flat[(yy - 1) * width + x])
                if a >= level and b < level:
                    out[n, 0] = x
                    out[n, 1] = yy - _crossing(a, b, level)
                    n += 1
                    break
    return n


@njit(cache=True)
def inner_edge_points(
    flat, st, width, wlabel, xmin, xmax, ymin, ymax, cx, cy, band, white, black, out
):
    """Sub-pixel points of the boundary of the inner white disc (state ``wlabel``, bounding box
    [xmin, xmax] x [ymin, ymax], centroid (cx, cy)) [px], measured across the edge as
    :func:`edge_points` does for the outer boundary (rows near the left/right sides, columns near
    the top/bottom; mid-level crossing between ``white`` and ``black``).  Returns the count."""
    n = 0
    level = 0.5 * (white + black)
    if white - black <= 8.0:
        return 0
    hh = 0.5 * (ymax - ymin)
    hw = 0.5 * (xmax - xmin)
    for y in range(ymin, ymax + 1):
        if abs(y - cy) > band * hh:
            continue
        row = y * width
        lo = xmin
        while lo < xmax and st[row + lo] != wlabel:
            lo += 1
        hi = xmax
        while hi > xmin and st[row + hi] != wlabel:
            hi -= 1
        if st[row + lo] != wlabel or hi < lo:
            continue
        for xx in range(lo + 1, lo - 2, -1):  # inside (white) at xx, outside at xx - 1
            a = float(flat[row + xx])
            b = float(flat[row + xx - 1])
            if a >= level and b < level:
                out[n, 0] = xx - _crossing(a, b, level)
                out[n, 1] = y
                n += 1
                break
        for xx in range(hi - 1, hi + 2):
            a = float(flat[row + xx])
            b = float(flat[row + xx + 1])
            if a >= level and b < level:
                out[n, 0] = xx + _crossing(a, b, level)
                out[n, 1] = y
                n += 1
                break
    for x in range(xmin, xmax + 1):
        if abs(x - cx) > band * hw:
            continue
        lo = ymin
        while lo < ymax and st[lo * width + x] != wlabel:
            lo += 1
        hi = ymax
        while hi > ymin and st[hi * width + x] != wlabel:
            hi -= 1
        if st[lo * width + x] != wlabel or hi < lo:
            continue
        for yy in range(lo + 1, lo - 2, -1):
            a = float(flat[yy * width + x])
            b = float(flat[(yy - 1) * width + x])
            if a >= level and b < level:
                out[n, 0] = x
                out[n, 1] = yy - _crossing(a, b, level)
                n += 1
                break
        for yy in range(hi - 1, hi + 2):
            a = float(flat[yy * width + x])
            b = float(flat[(yy + 1) * width + x])
            if a >= level and b < level:
                out[n, 0] = x
                out[n, 1] = yy + _crossing(a, b, level)
                n += 1
                break
    return n

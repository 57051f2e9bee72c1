"""The demo's live view within 80 and 200 columns, and its line-per-event output for a
stdout that is not a terminal (a mode change, a status text, each once)."""

from __future__ import annotations

import io
from types import SimpleNamespace

from rich.console import Console

from gcs.cli import demo


class _Mon:
    def __init__(self, snap):
        self.snap = snap

    def snapshot(self):
        return self.snap


def _setup():
    vehicles = demo.demo_vehicles(40.0)
    st = {c.sysid: SimpleNamespace(altitude_m=1.5, position_ned_m=(0.2 * c.sysid, 0.0, -1.5))
          for c, *_ in vehicles}  # fmt: skip
    gs = SimpleNamespace(vehicles=lambda: st)
    snap = {
        1: {"mode": "track", "seen": {0: 4.1}, "err_m": 0.05, "text": ""},
        2: {"mode": "track", "seen": {1: 2.49}, "err_m": 0.12,
            "text": "following pattern 1 at 2.50 m; the estimator converged after 3.2 s"},
        3: {"mode": "coast", "seen": {}, "err_m": None, "text": ""},
    }  # fmt: skip
    return gs, _Mon(snap), vehicles


def _printed(width: int) -> list[str]:
    gs, mon, vehicles = _setup()
    buf = io.StringIO()
    con = Console(file=buf, width=width)
    con.print(demo._view(gs, mon, vehicles, 12.3, 40.0, width))
    return buf.getvalue().splitlines()


def test_view_fits_80_and_keeps_every_vehicle():
    lines = _printed(80)
    assert max(map(len, lines)) <= 80
    text = "\n".join(lines)
    for role in ("leader", "follower-1", "follower-2"):
        assert role in text
    assert "2.49" in text and "coast" in text and "top view" in lines[-1]
    assert "following pattern 1 at 2.50 m" in text  # the message, on its own line


def test_view_at_200_columns_one_line_per_vehicle():
    lines = _printed(200)
    rows = [ln for ln in lines if ln.split() and ln.split()[0] in {"1", "2", "3"}]
    assert len(rows) == 3 and "following pattern" in rows[1]


def test_events_are_printed_once():
    _gs, mon, vehicles = _setup()
    seen: dict = {}
    first = demo._events(mon, vehicles, seen, 1.0)
    assert "t=  1.0 s  leader: mode — → track" in first
    assert any("follower1: following pattern 1" in e for e in first)
    assert demo._events(mon, vehicles, seen, 2.0) == []  # nothing changed
    mon.snap[3]["mode"] = "track"
    assert demo._events(mon, vehicles, seen, 3.0) == ["t=  3.0 s  follower2: mode coast → track"]


def test_progress_lines_fit_80():
    gs, mon, vehicles = _setup()
    lines = demo._progress(gs, mon, vehicles, 12.0)
    assert len(lines) == 3 and max(map(len, lines)) <= 80
    assert lines[1] == "t= 12.0 s  follower1: track, h 1.50 m, pattern 2.49 m ahead"

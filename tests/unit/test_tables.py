"""Tables within the terminal width: at 80 and 200 columns, and on a stdout that is not a
terminal (plain aligned text, no box drawing, no colour codes), every cell still there."""

from __future__ import annotations

import io

from hypothesis import given
from hypothesis import strategies as st
from rich.console import Console
from rich.text import Text

from gcs.cli.tables import Col, print_table, render

COLS = [Col("sysid", "right"), "mode", "armed", Col("batt V/%", "right"), Col("r/p/y °", "right"),
        Col("alt m", "right"), Col("flow q", "right"), Col("det/s", "right"), "sees",
        Col("loss %", "right"), Col("lat ms", "right"), Col("heard", "right")]  # fmt: skip
ROWS = [
    ["1", "AUTO.LOITER", Text("ARMED", style="bold yellow"), "12.1/96", "0/-1/178", "1.52",
     "255", "29.9", "2,3", "0.0", "1.2", "0.1 s"],
    ["12", "MANUAL", "no", "—", "—", "—", "—", "0.0", "—", "12.0", "—", "STALE 12.3 s"],
]  # fmt: skip


def _printed(width: int, terminal: bool, wide: bool = False) -> str:
    buf = io.StringIO()
    con = Console(file=buf, width=width, force_terminal=terminal,
                  color_system="standard" if terminal else "auto")  # fmt: skip
    print_table(COLS, ROWS, title="2 vehicle(s) on udpin:0.0.0.0:14550", wide=wide, console=con)
    return buf.getvalue()


def _cells_present(out: str) -> None:
    for r in ROWS:
        for c in r:
            assert (c.plain if isinstance(c, Text) else c) in out


def test_80_columns_two_lines_per_row():
    out = _printed(80, terminal=False)
    lines = out.splitlines()
    assert max(map(len, lines)) <= 80
    _cells_present(out)
    assert len(lines) == 1 + 2 + 2 * len(ROWS)  # title, two header lines, two per vehicle
    assert lines[3].split()[:2] == ["1", "AUTO.LOITER"]
    assert "\x1b[" not in out and "│" not in out and "…" not in out


def test_200_columns_one_line_per_row():
    out = _printed(200, terminal=False)
    lines = out.splitlines()
    assert len(lines) == 1 + 1 + len(ROWS)
    assert lines[2].split()[0] == "1" and lines[2].rstrip().endswith("0.1 s")
    _cells_present(out)


def test_terminal_keeps_colour_and_width():
    out = _printed(80, terminal=True)
    assert "\x1b[" in out  # styled
    import re

    plain = re.sub(r"\x1b\[[0-9;]*m", "", out)
    assert max(map(len, plain.splitlines())) <= 80
    _cells_present(plain)


def test_wide_ignores_the_width():
    lines = _printed(80, terminal=False, wide=True).splitlines()
    assert len(lines) == 1 + 1 + len(ROWS) and max(map(len, lines)) > 80


def test_a_cell_wider_than_the_terminal_wraps():
    long = "x" * 150
    lines = [t.plain for t in render(["sysid", "detail"], [["1", long]], width=80)]
    assert max(map(len, lines)) <= 80 and "".join(lines).count("x") == 150


def test_brackets_are_text_not_markup():
    lines = [t.plain for t in render(["a"], [["[Errno 111] refused [ms]"]], width=80)]
    assert lines[1] == "[Errno 111] refused [ms]"


_CELL = st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=40)


@given(st.lists(_CELL, min_size=2, max_size=12), st.integers(20, 200))
def test_any_table_fits_and_keeps_its_cells(cells, width):
    cols = [f"c{i}" for i in range(len(cells))]
    lines = [t.plain for t in render(cols, [cells], width=width)]
    assert max(map(len, lines)) <= width
    joined = "".join(lines).replace(" ", "")
    for c in cells:
        assert c in joined


def test_a_rich_table_prints_the_same_way():
    from rich.table import Table

    from gcs.cli.tables import print_rich_table

    t = Table(title="Table 1")
    t.add_column("d_o [m]", justify="right")
    t.add_column("result")
    t.add_row("0.18", "[green]ok[/]")
    t.add_row("0.5", "[bold red]FAILED[/] no ACK")
    buf = io.StringIO()
    print_rich_table(t, console=Console(file=buf, width=80))
    assert buf.getvalue().splitlines() == [
        "Table 1",
        "d_o [m]  result",
        "   0.18  ok",
        "    0.5  FAILED no ACK",
    ]

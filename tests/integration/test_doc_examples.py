"""The commands in README.md and docs/*.md, checked against the CLI so that docs and tools
cannot drift apart.

* Every ``gcs …`` the docs mention (fenced examples, indented blocks and inline code, prose
  synopses such as ``gcs sim --vehicles N`` included) names a real command, and every
  ``--option`` it shows exists on that command (:func:`test_every_documented_command_exists`).
* The fenced examples are run: GROUND.md's operator session against ``gcs sim --vehicles 3``
  in a fresh folder, each command's exit code asserted (:func:`test_ground_md_session`); the
  long ones (planning, benchmarks, experiments) and the concrete benchmark commands of
  BENCHMARKS.md behind ``-m slow``; those that need hardware or data a test cannot make are
  skipped with the reason (:data:`NEEDS`).
"""

from __future__ import annotations

import functools
import json
import os
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from helpers import run_cli_inprocess

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@dataclass(frozen=True)
class DocCommand:
    file: str
    line: int
    fenced: bool
    text: str

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}: {self.text}"


def _split(cmd: str) -> list[str]:
    """One shell line → its ``gcs …`` commands (``&&`` chains split, ``&`` and comments off)."""
    cmd = re.sub(r"\s+#.*$", "", cmd).strip().removesuffix("&").strip()
    return [c.strip() for c in cmd.split("&&") if c.strip().startswith("gcs ")]


@functools.cache
def doc_commands() -> tuple[DocCommand, ...]:
    out: list[DocCommand] = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        fenced_spans = []
        for m in re.finditer(r"(?ms)^```[^\n]*\n(.*?)^```", text):
            fenced_spans.append(m.span())
            for k, raw in enumerate(m.group(1).splitlines()):
                line = text.count("\n", 0, m.start(1)) + k + 1
                for c in _split(raw.strip()):
                    out.append(DocCommand(path.name, line, True, c))
        for m in re.finditer(r"(?m)^    (gcs .*)$", text):  # indented code blocks
            line = text.count("\n", 0, m.start()) + 1
            for c in _split(m.group(1)):
                out.append(DocCommand(path.name, line, True, c))
        for m in re.finditer(r"`(gcs [^`]+)`", text):
            if any(a <= m.start() < b for a, b in fenced_spans):
                continue
            line = text.count("\n", 0, m.start()) + 1
            out.append(DocCommand(path.name, line, False, " ".join(m.group(1).split())))
    return tuple(out)


# ------------------------------------------------------------------ every command exists


def _alternatives(text: str) -> Iterator[list[str]]:
    """Word lists of a synopsis: ``a\\|b`` and ``a|b`` alternatives expanded, ``[…]``
    brackets opened (their content is shown as optional, still checked)."""
    words = text.replace("\\|", "|").replace("[", " ").replace("]", " ").split()
    if not words:
        return
    head, *rest = words
    choices = head.split("|") if "|" in head and not head.startswith("-") else [head]
    tails = list(_alternatives(" ".join(rest))) or [[]]
    for c in choices:
        for t in tails:
            yield [c, *t]


@functools.cache
def _root() -> Any:
    import typer.main

    from gcs.cli.main import app

    return typer.main.get_command(app)


def _check(words: list[str]) -> str | None:
    """None if ``gcs WORDS`` resolves to a command with every option shown, else why not."""
    cmd = _root()
    path = ["gcs"]
    words = words[1:]
    while words and hasattr(cmd, "commands"):
        w = words[0]
        if w.startswith("-") or not re.fullmatch(r"[a-z][a-z0-9-]*", w):
            break  # an option, or a placeholder (GROUP, FILE…, …)
        if w not in cmd.commands:
            return f"{' '.join(path)}: no command {w!r} (has {', '.join(sorted(cmd.commands))})"
        cmd = cmd.commands[w]
        path.append(w)
        words = words[1:]
    opts = {"--help"}
    for p in getattr(cmd, "params", []):
        opts.update(o for o in [*p.opts, *p.secondary_opts] if o.startswith("-"))
    for w in words:
        opt = w.split("=", 1)[0]
        if re.fullmatch(r"--?[a-zA-Z][a-zA-Z0-9-]*", opt) and opt not in opts:
            return f"{' '.join(path)}: no option {opt}"
    return None


def test_every_documented_command_exists():
    cmds = doc_commands()
    assert len(cmds) > 150  # the extraction finds the docs' commands
    problems = []
    for c in cmds:
        for words in _alternatives(c.text):
            why = _check(words)
            if why:
                problems.append(f"{c.where}: {why}")
    assert not problems, "\n".join(problems)


def test_the_check_finds_drift():
    assert _check(["gcs", "status", "--watch"]) is None
    assert "no option --nope" in _check(["gcs", "status", "--nope"])
    assert "no command 'nope'" in _check(["gcs", "vehicle", "nope"])
    assert [w for w in _alternatives("gcs arm\\|disarm [--all]")] == [
        ["gcs", "arm", "--all"],
        ["gcs", "disarm", "--all"],
    ]


# ------------------------------------------------------------------ running the examples

NEEDS: dict[str, str] = {
    "gcs onboard run --vehicle hil_configs/vehicles/mk1.toml": (
        "a MikroKopter FlightCtrl on /dev/ttyUSB0 (mk1.toml's board); the simulated one is "
        "flown by tests/integration/test_mk_pty.py"
    ),
    "gcs onboard run --vehicle hil_configs/vehicles/px4_1.toml": (
        "a PX4 autopilot and camera at px4_1.toml's URLs; gcs sim SCENARIO serves them in "
        "tests/integration/test_onboard_launch.py"
    ),
    "gcs sysid logs/": "flight logs of a real mk1 in logs/ (sysid is tested on its own logs)",
}
"""Fenced examples a test cannot run, by the start of the command: what they need."""

SLOW = ("gcs plan ", "gcs bench ", "gcs experiment ", "gcs demo", "gcs mission run ")
"""Examples that run for minutes: run with ``-m slow``."""

EXIT: dict[str, int] = {
    # against a plain gcs sim the onboard computer (component 191) does not answer: one
    # error line with the fix, nothing written, exit 1
    "gcs vehicle configure hil_configs/vehicles/mk1.toml --sysid 1 --yes": 1,
}
EXTRA: dict[str, list[str]] = {"gcs status --watch": ["--duration", "1"]}
"""Arguments a test adds to an example that otherwise runs until Ctrl-C."""

SURVEY = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t-1.5\t1
1\t0\t1\t16\t0\t0.3\t0\t0\t1.0\t0\t-1.5\t1
"""
"""The operator's own survey.waypoints that GROUND.md uploads."""


def _fenced(file: str) -> list[DocCommand]:
    return [c for c in doc_commands() if c.file == file and c.fenced]


def _needs(c: DocCommand) -> str | None:
    return next((why for k, why in NEEDS.items() if c.text.startswith(k)), None)


@pytest.fixture
def sim_session(tmp_path, monkeypatch):
    """``gcs sim --vehicles 3`` (GROUND.md's first line) on free ports, the ground commands
    pointed at it through $GCS_CONNECT, in a fresh folder with hil_configs/ and a run."""
    from ground_fake import free_udp_port

    port = free_udp_port()
    eps = tmp_path / "endpoints.json"
    sim = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "3", "--gcs-port",
         str(port), "--bind-port", "0", "--api-port", "0", "--endpoints-file", str(eps)],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        end = time.monotonic() + 60
        while not eps.exists():
            assert sim.poll() is None, sim.stderr.read() if sim.stderr else ""
            assert time.monotonic() < end, "gcs sim did not write its endpoints"
            time.sleep(0.05)
        (tmp_path / "hil_configs").symlink_to(ROOT / "hil_configs")
        (tmp_path / "survey.waypoints").write_text(SURVEY)
        from test_logs_cli import _run

        _run(tmp_path / "runs" / "20250101-120000-demo")
        monkeypatch.chdir(tmp_path)
        monkeypatch.setenv("GCS_CONNECT", f"udpin:127.0.0.1:{port}")
        monkeypatch.setenv("GCS_KEYS_DIR", str(tmp_path / "keys"))
        monkeypatch.setenv("GCS_WAIT", "1.5")  # heartbeats at 1 Hz: every vehicle heard
        yield tmp_path
    finally:
        sim.terminate()
        sim.wait(20)


def _run_example(c: DocCommand) -> None:
    argv = [*shlex.split(c.text)[1:], *EXTRA.get(c.text, [])]
    r = run_cli_inprocess(*argv)
    want = EXIT.get(c.text, 0)
    assert r.returncode == want, f"{c.where}: exit {r.returncode}, expected {want}\n{r.stderr}"
    if want:
        assert len([ln for ln in r.stderr.splitlines() if ln.startswith("error:")]) == 1


@pytest.mark.timeout(240)
def test_ground_md_session(sim_session):
    cmds = _fenced("GROUND.md")
    assert cmds[0].text.startswith("gcs sim --vehicles 3")  # the fixture runs it
    ran = []
    for c in cmds[1:]:
        if c.text.startswith(SLOW) or c.text == "gcs mission upload plan.json":
            continue  # needs the formation plan: test_ground_md_planned_upload
        _run_example(c)
        ran.append(c.text)
    assert "gcs arm --all" in ran and "gcs logs export latest --format mcap" in ran
    assert (sim_session / "m3.waypoints").read_text().startswith("QGC WPL 110")
    assert (sim_session / "runs/20250101-120000-demo/export/leader.mcap").is_file()
    assert json.loads((sim_session / "endpoints.json").read_text())


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ground_md_planned_upload(sim_session):
    cmds = [c for c in _fenced("GROUND.md")
            if c.text.startswith("gcs plan ") or c.text == "gcs mission upload plan.json"]  # fmt: skip
    assert len(cmds) == 2
    for c in cmds:
        _run_example(c)


def _complete(text: str) -> bool:
    """A whole command, not a prose reference: no placeholder (``FILE``, ``S``, ``…``,
    alternatives), its required arguments given (click parses it) and its scenario files
    there."""
    from typer._click import ClickException  # typer's bundled click: its parse errors

    if re.search(r"[…|\[{<]|\b[A-Z][A-Z_]*\b", text):
        return False
    words = shlex.split(text)[1:]
    if any(w.endswith(".toml") and not (ROOT / w).is_file() for w in words):
        return False
    cmd, rest = _root(), list(words)
    while rest and hasattr(cmd, "commands") and rest[0] in cmd.commands:
        cmd = cmd.commands[rest.pop(0)]
    try:
        cmd.make_context("gcs", rest, resilient_parsing=False)
    except ClickException:
        return False
    return not hasattr(cmd, "commands")


def _slow_examples() -> list[DocCommand]:
    out = []
    for c in doc_commands():
        example = c.fenced or (c.file == "BENCHMARKS.md" and _complete(c.text))
        if example and c.text.startswith(SLOW) and c.file != "GROUND.md":
            out.append(c)
    seen: dict[str, DocCommand] = {}
    for c in out:
        seen.setdefault(c.text, c)
    return list(seen.values())


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("c", _slow_examples(), ids=lambda c: c.text[:60])
def test_long_examples(c, tmp_path, monkeypatch):
    (tmp_path / "hil_configs").symlink_to(ROOT / "hil_configs")
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "GCS_KEYS_DIR": str(tmp_path / "keys")}
    p = subprocess.run([sys.executable, "-m", "gcs.cli.main", *shlex.split(c.text)[1:]],
                       cwd=tmp_path, env=env, capture_output=True, text=True,
                       stdin=subprocess.DEVNULL)  # fmt: skip
    assert p.returncode == 0, f"{c.where}: exit {p.returncode}\n{p.stderr[-2000:]}"


@pytest.mark.parametrize(
    "c", [c for c in doc_commands() if c.fenced and _needs(c)], ids=lambda c: c.text[:60]
)
def test_hardware_examples(c):
    pytest.skip(f"{c.where}: needs {_needs(c)}")


def test_every_fenced_example_is_run_or_skipped_with_a_reason():
    for c in doc_commands():
        if not c.fenced:
            continue
        covered = (
            c.file == "GROUND.md"
            or _needs(c) is not None
            or c.text in {s.text for s in _slow_examples()}
        )
        assert covered, f"{c.where}: a fenced example no test runs"

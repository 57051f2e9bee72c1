"""Firmware upload end to end: real bootloader clients and ``gcs vehicle flash`` against the
simulated MikroKopter (MKBL) and PX4 bootloaders, over real ptys."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from gcs.errors import DataError
from gcs.links import bootloader_mk as mk
from gcs.links import bootloader_px4 as px4
from gcs.links.firmware import read_hex, read_px4, write_hex, write_px4
from gcs.links.transport import open_transport
from gcs.sim_vehicle.bootloaders import (
    MK_BOARDS,
    PX4_BOARDS,
    PtyServer,
    find_version,
    parse_faults,
    sample_image,
    serve_bootloader,
)

pytestmark = pytest.mark.timeout(60)

OLD = (0, 1, 0)
NEW = (2, 13, 1)


@contextmanager
def board(
    tmp_path: Path,
    kind: str,
    *,
    old: bytes | None = None,
    faults: list[str] = (),  # type: ignore[assignment]
    in_bootloader: bool = False,
) -> Iterator[tuple[PtyServer, Path]]:
    """A simulated board on a pty whose flash file already holds ``old`` (its running app)."""
    flash = tmp_path / f"{kind}.flash"
    if old is not None:
        flash.write_bytes(old)
    srv = serve_bootloader(
        kind, flash, faults=parse_faults(list(faults)), start_in_bootloader=in_bootloader
    )
    try:
        yield srv, flash
    finally:
        srv.close()


def flash_bytes(path: Path, n: int) -> bytes:
    return path.read_bytes()[:n]


def run_cli(*args: str, stdin: str | None = None, timeout: float = 40.0):
    env = dict(os.environ, COLUMNS="120", TERM="dumb")
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "vehicle", "flash", *args],
        capture_output=True,
        text=True,
        input=stdin,
        timeout=timeout,
        env=env,
    )


class Silent:
    """An engine that never answers: a port with something attached that is no bootloader."""

    def __init__(self) -> None:
        self.received = 0

    def feed(self, data: bytes) -> bytes:
        self.received += len(data)
        return b""

    def tick(self) -> bytes:
        return b""

    def close(self) -> None:
        return None


@pytest.fixture
def px4_files(tmp_path: Path) -> dict[str, Path]:
    img = sample_image(30_001, NEW, seed=3)  # not a multiple of 4: padding exercised
    good = tmp_path / "px4flow.px4"
    write_px4(good, img, board_id=6, version="2.13.1")
    other = tmp_path / "pixhawk.px4"
    write_px4(other, img, board_id=9)
    corrupt = tmp_path / "corrupt.px4"
    doc = json.loads(good.read_text())
    doc["image"] = doc["image"][:-40]
    corrupt.write_text(json.dumps(doc))
    return {"good": good, "other": other, "corrupt": corrupt}


@pytest.fixture
def mk_files(tmp_path: Path) -> dict[str, Path]:
    img = sample_image(20_001, NEW, seed=4)
    good = tmp_path / "Flight-Ctrl_MEGA644p_V2_13b.hex"
    write_hex(good, img)
    bl = tmp_path / "BL-Ctrl_V2_MEGA8.hex"
    write_hex(bl, sample_image(5_000, (1, 8, 0), seed=5))
    big = tmp_path / "Flight-Ctrl_big.hex"
    write_hex(big, sample_image(MK_BOARDS["flightctrl"].app_size + 2, NEW))
    corrupt = tmp_path / "Flight-Ctrl_corrupt.hex"
    lines = good.read_text().splitlines()
    corrupt.write_text("\n".join(lines[: len(lines) // 2]) + "\n")  # truncated
    return {"good": good, "blctrl": bl, "big": big, "corrupt": corrupt}


# ------------------------------------------------------------------------------ PX4


def test_px4_flash_from_running_app_verified_byte_for_byte(tmp_path, px4_files) -> None:
    fw = read_px4(px4_files["good"])
    with board(tmp_path, "px4flow", old=sample_image(10_000, OLD)) as (srv, flash):
        assert srv.engine.mode == "app"
        t = open_transport(srv.port, 115200)
        try:
            bl = px4.Px4Bootloader(t, sync_window_s=0.5)
            info = px4.connect_px4(bl)  # via MAVLink reboot-to-bootloader
            assert (info.board_id, info.flash_size) == (6, PX4_BOARDS["px4flow"].flash_size)
            result = px4.flash_px4(bl, fw)
            assert result.attempts == 1
            assert px4.wait_autopilot_version(t, 3.0) == NEW
        finally:
            t.close()
        got = flash.read_bytes()
        assert got[: fw.size] == fw.data
        assert got[fw.size :] == b"\xff" * (len(got) - fw.size)  # old image fully erased
        assert result.crc == px4.expected_crc(fw.data, info.flash_size)


@pytest.mark.parametrize("fault", ["drop@9000", "reset@15000"])
def test_px4_fault_mid_upload_is_retried(tmp_path, px4_files, fault) -> None:
    fw = read_px4(px4_files["good"])
    with board(tmp_path, "px4flow", faults=[fault], in_bootloader=True) as (srv, flash):
        t = open_transport(srv.port, 115200)
        try:
            bl = px4.Px4Bootloader(t, timeout_s=0.3)
            px4.connect_px4(bl, try_mavlink_reboot=False)
            result = px4.flash_px4(bl, fw)
        finally:
            t.close()
        assert srv.engine.faults.fired == {fault.split("@")[0]}
        assert result.attempts == 2
        assert flash_bytes(flash, fw.size) == fw.data
        assert find_version(flash.read_bytes()) == NEW


def test_px4_wrong_board_refused_before_erase(tmp_path, px4_files) -> None:
    old = sample_image(10_000, OLD)
    with board(tmp_path, "px4flow", old=old, in_bootloader=True) as (srv, flash):
        t = open_transport(srv.port, 115200)
        try:
            bl = px4.Px4Bootloader(t)
            px4.connect_px4(bl, try_mavlink_reboot=False)
            with pytest.raises(DataError, match=r"board id 9.*nothing was erased"):
                px4.flash_px4(bl, read_px4(px4_files["other"]))
        finally:
            t.close()
        assert flash_bytes(flash, len(old)) == old


# ------------------------------------------------------------------------------ MikroKopter


@pytest.mark.parametrize("kind", ["flightctrl", "blctrl"])
def test_mk_flash_via_reset_verified_byte_for_byte(tmp_path, mk_files, kind) -> None:
    fw = read_hex(mk_files["good" if kind == "flightctrl" else "blctrl"])
    want = find_version(fw.data)
    with board(tmp_path, kind, old=sample_image(3000, OLD)) as (srv, flash):
        assert srv.engine.mode == "app"
        t = open_transport(srv.port, 57600)
        try:
            before = mk.query_version(t, kind, 2.0)  # the old application answers 'v'
            assert before is not None and (before.sw_major, before.sw_minor) == OLD[:2]
            bl = mk.MkBootloader(t)
            bl.enter(reset=True)
            info = bl.identify()
            assert info.board == kind
            result = mk.flash_mk(bl, fw)
            assert result.attempts == 1
            after = mk.query_version(t, kind, 3.0)
        finally:
            t.close()
        assert after is not None
        assert (after.sw_major, after.sw_minor, after.sw_patch) == want
        padded = fw.data + b"\xff" * (len(fw.data) % 2)
        got = flash.read_bytes()
        assert got[: len(padded)] == padded
        assert got[len(padded) :] == b"\xff" * (len(got) - len(padded))


@pytest.mark.parametrize("fault", ["drop@6000", "reset@12000"])
def test_mk_fault_mid_upload_is_retried(tmp_path, mk_files, fault) -> None:
    fw = read_hex(mk_files["good"])
    with board(tmp_path, "flightctrl", faults=[fault], in_bootloader=True) as (srv, flash):
        t = open_transport(srv.port, 57600)
        try:
            bl = mk.MkBootloader(t, timeout_s=0.3)
            bl.enter()
            bl.identify()
            result = mk.flash_mk(bl, fw)
        finally:
            t.close()
        assert srv.engine.faults.fired == {fault.split("@")[0]}
        assert result.attempts == 2
        assert flash_bytes(flash, fw.size) == fw.data


@pytest.mark.parametrize(
    ("which", "reason"),
    [("blctrl", "firmware for BL-Ctrl"), ("big", "beyond the 61440 bytes")],
)
def test_mk_wrong_board_or_too_large_refused_before_erase(tmp_path, mk_files, which, reason):
    old = sample_image(3000, OLD)
    with board(tmp_path, "flightctrl", old=old) as (srv, flash):
        t = open_transport(srv.port, 57600)
        try:
            bl = mk.MkBootloader(t)
            bl.enter()
            bl.identify()
            with pytest.raises(DataError, match=reason) as e:
                mk.flash_mk(bl, read_hex(mk_files[which]))
            assert str(mk_files[which]) in str(e.value)
        finally:
            t.close()
        assert flash_bytes(flash, len(old)) == old


# ------------------------------------------------------------------------------ CLI


def test_cli_px4_verified_line_and_json(tmp_path, px4_files) -> None:
    with board(tmp_path, "px4flow", old=sample_image(10_000, OLD)) as (srv, flash):
        r = run_cli(str(px4_files["good"]), "--port", srv.port, "--yes", "--connect-timeout", "0.5")
        assert r.returncode == 0, r.stderr
        assert "PX4Flow v1" in r.stdout
        assert "verified: 30004 bytes written to PX4Flow v1" in r.stdout
        assert "board now runs version 2.13.1" in r.stdout
        assert "program" in r.stderr  # the progress bar
        r2 = run_cli(str(px4_files["good"]), "--port", srv.port, "--yes", "--json")
        assert r2.returncode == 0, r2.stderr
        doc = json.loads(r2.stdout)  # stdout holds only the JSON document
        assert doc["ok"] is True and doc["version"] == "2.13.1" and doc["bytes"] == 30004
        assert flash_bytes(flash, 30004) == read_px4(px4_files["good"]).data


def test_cli_mk_verified_line(tmp_path, mk_files) -> None:
    with board(tmp_path, "flightctrl", old=sample_image(3000, OLD)) as (srv, flash):
        r = run_cli(str(mk_files["good"]), "--port", srv.port, "--yes", "--board", "flightctrl")
        assert r.returncode == 0, r.stderr
        assert "→ FlightCtrl (ATmega644p)" in r.stdout
        assert "verified: 20002 bytes written to FlightCtrl (ATmega644p)" in r.stdout
        assert "board now runs version 2.13b" in r.stdout
        assert flash_bytes(flash, 20001) == read_hex(mk_files["good"]).data


@pytest.mark.parametrize(
    ("kind", "file", "extra", "reason"),
    [
        ("px4flow", "other", [], "built for Pixhawk"),
        ("px4flow", "corrupt", [], "corrupt.px4: truncated image"),
        ("flightctrl", "blctrl", [], "firmware for BL-Ctrl"),
        ("flightctrl", "corrupt", [], "truncated Intel HEX"),
        ("flightctrl", "good", ["--board", "px4"], "--board px4 needs a .px4 file"),
    ],
)
def test_cli_refuses_bad_files_without_erasing(
    tmp_path, px4_files, mk_files, kind, file, extra, reason
):
    files = px4_files if kind == "px4flow" else mk_files
    old = sample_image(3000, OLD)
    with board(tmp_path, kind, old=old) as (srv, flash):
        r = run_cli(str(files[file]), "--port", srv.port, "--yes", *extra)
        assert r.returncode == 2, r.stderr
        assert reason in r.stderr
        assert "Traceback" not in r.stderr
        assert flash_bytes(flash, len(old)) == old
        if file in ("corrupt",) or extra:
            assert srv.bytes_in == 0  # refused before the port was touched


def test_cli_interrupted_upload_recovered_by_second_run(tmp_path, px4_files, mk_files) -> None:
    """A stall longer than the retry budget fails the first run (board left in its bootloader,
    the command says so); running the same command again flashes and verifies."""
    fast = ["--yes", "--timeout", "0.3", "--connect-timeout", "0.5", "--retries", "1"]
    for kind, fw_path, n in (
        ("px4flow", px4_files["good"], 30004),
        ("flightctrl", mk_files["good"], 20002),
    ):
        fw = read_px4(fw_path) if kind == "px4flow" else read_hex(fw_path)
        with board(tmp_path, kind, old=sample_image(3000, OLD), faults=["stall@8192:3"]) as (
            srv,
            flash,
        ):
            r1 = run_cli(str(fw_path), "--port", srv.port, *fast)
            assert r1.returncode == 1, r1.stdout + r1.stderr
            assert "failed:" in r1.stderr
            assert "run the same command again to recover it" in r1.stderr
            assert flash_bytes(flash, fw.size) != fw.data
            time.sleep(max(0.0, srv.engine.stall_until - time.monotonic()))
            r2 = run_cli(str(fw_path), "--port", srv.port, *fast)
            assert r2.returncode == 0, r2.stderr
            assert f"verified: {n} bytes" in r2.stdout
            assert flash_bytes(flash, fw.size) == fw.data


@pytest.mark.parametrize(("file", "message"), [("px4", "not a PX4 bootloader"), ("hex", "not a MikroKopter bootloader")])  # fmt: skip
def test_cli_port_without_bootloader(tmp_path, px4_files, mk_files, file, message) -> None:
    path = px4_files["good"] if file == "px4" else mk_files["good"]
    silent = Silent()
    srv = PtyServer(silent)  # type: ignore[arg-type]
    try:
        r = run_cli(str(path), "--port", srv.port, "--yes", "--connect-timeout", "0.5")
    finally:
        srv.close()
    assert r.returncode == 1
    assert message in r.stderr and "nothing was written" in r.stderr
    assert silent.received > 0  # it did try


def test_cli_confirmation_declined_writes_nothing(tmp_path, mk_files) -> None:
    old = sample_image(3000, OLD)
    with board(tmp_path, "flightctrl", old=old) as (srv, flash):
        r = run_cli(str(mk_files["good"]), "--port", srv.port, stdin="n\n")
        assert r.returncode == 1
        assert "FlightCtrl (ATmega644p)" in r.stdout  # the plan was shown
        assert "aborted: nothing was written" in r.stderr
        assert flash_bytes(flash, len(old)) == old
        deadline = time.monotonic() + 2.0
        while srv.engine.mode != "app" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert srv.engine.mode == "app"  # 'E' sent: the old firmware runs again


def test_gcs_sim_bootloader_then_flash(tmp_path, mk_files) -> None:
    """``gcs sim --bootloader blctrl`` in its own process; ``gcs vehicle flash`` against it."""
    flash = tmp_path / "bl.flash"
    sim = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "sim", "--bootloader", "blctrl",
         "--flash-file", str(flash), "--json", "--duration", "40"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sim.stdout is not None
        info = json.loads(sim.stdout.readline())
        assert info["kind"] == "blctrl" and info["mode"] == "bootloader"  # blank flash
        r = run_cli(str(mk_files["blctrl"]), "--port", info["port"], "--yes")
        assert r.returncode == 0, r.stderr
        assert "verified: 5000 bytes written to BL-Ctrl (ATmega8)" in r.stdout
        assert "board now runs version 1.08a" in r.stdout
    finally:
        sim.terminate()
        sim.wait(timeout=10)
    assert sim.returncode == 0
    assert flash.read_bytes()[:5000] == read_hex(mk_files["blctrl"]).data

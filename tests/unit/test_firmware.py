"""Firmware readers (Intel HEX, .px4), the PX4 CRC, and the simulated bootloaders' byte engines."""

from __future__ import annotations

import base64
import json
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.errors import DataError, UsageError
from gcs.links.bootloader_px4 import expected_crc, px4_crc32
from gcs.links.firmware import (
    firmware_kind,
    load_firmware,
    mk_device_hint,
    read_hex,
    read_px4,
    write_hex,
    write_px4,
)
from gcs.sim_vehicle.bootloaders import (
    MK_BOARDS,
    PX4_BOARDS,
    SimMkBoard,
    SimPx4Board,
    find_version,
    parse_faults,
    sample_image,
)

SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

images = st.binary(min_size=1, max_size=3000)
bases = st.integers(min_value=0, max_value=0x1_0000)


def _ref_crc32(data: bytes, state: int = 0) -> int:
    """Plain bitwise transcription of the reflected 0xEDB88320 CRC, init ``state``, no final XOR."""
    for byte in data:
        state ^= byte
        for _ in range(8):
            state = (state >> 1) ^ (0xEDB88320 if state & 1 else 0)
    return state


# ------------------------------------------------------------------------------ Intel HEX


@SETTINGS
@given(data=images, base=bases)
def test_hex_roundtrip(tmp_path: Path, data: bytes, base: int) -> None:
    p = tmp_path / "fw.hex"
    write_hex(p, data, base)
    fw = read_hex(p)
    assert fw.kind == "hex"
    assert fw.data == data
    assert fw.base_address == base
    assert fw.end_address == base + len(data)


@SETTINGS
@given(a=st.binary(min_size=1, max_size=300), b=st.binary(min_size=1, max_size=300),
       gap=st.integers(min_value=1, max_value=500))  # fmt: skip
def test_hex_gaps_are_filled_with_erased_bytes(
    tmp_path: Path, a: bytes, b: bytes, gap: int
) -> None:
    from intelhex import IntelHex

    ih = IntelHex()
    ih.frombytes(a, offset=0)
    ih.frombytes(b, offset=len(a) + gap)
    p = tmp_path / "gaps.hex"
    with open(p, "w") as f:
        ih.write_hex_file(f)
    fw = read_hex(p)
    assert fw.data == a + b"\xff" * gap + b


@SETTINGS
@given(data=st.binary(min_size=1, max_size=600), pos=st.integers(min_value=0), digit=st.sampled_from("0123456789ABCDEF"))  # fmt: skip
def test_hex_any_changed_digit_is_refused(
    tmp_path: Path, data: bytes, pos: int, digit: str
) -> None:
    p = tmp_path / "fw.hex"
    write_hex(p, data)
    text = p.read_text()
    digits = [i for i, ch in enumerate(text) if ch not in ":\n"]
    i = digits[pos % len(digits)]
    if text[i] == digit:
        digit = "0" if digit != "0" else "1"
    bad = tmp_path / "bad.hex"
    bad.write_text(text[:i] + digit + text[i + 1 :])
    with pytest.raises(DataError) as e:
        read_hex(bad)
    assert str(bad) in str(e.value)


@SETTINGS
@given(data=st.binary(min_size=1, max_size=600), cut=st.integers(min_value=0))
def test_hex_truncated_anywhere_is_refused(tmp_path: Path, data: bytes, cut: int) -> None:
    p = tmp_path / "fw.hex"
    write_hex(p, data)
    text = p.read_text().rstrip("\n")
    short = tmp_path / "short.hex"
    short.write_text(text[: cut % len(text)])
    with pytest.raises(DataError) as e:
        read_hex(short)
    assert str(short) in str(e.value)


def test_hex_refusals_name_the_reason(tmp_path: Path) -> None:
    p = tmp_path / "fw.hex"
    write_hex(p, bytes(100))
    with pytest.raises(DataError, match="more than the 64 allowed"):
        read_hex(p, max_size=64)
    empty = tmp_path / "empty.hex"
    empty.write_text("")
    with pytest.raises(DataError, match="empty"):
        read_hex(empty)
    only_eof = tmp_path / "eof.hex"
    only_eof.write_text(":00000001FF\n")
    with pytest.raises(DataError, match="no data records"):
        read_hex(only_eof)
    after = tmp_path / "after.hex"
    after.write_text(p.read_text() + ":0100000000FF\n")
    with pytest.raises(DataError, match="after the end-of-file"):
        read_hex(after)
    binary = tmp_path / "bin.hex"
    binary.write_bytes(b"\x00\xff\x10")
    with pytest.raises(DataError, match="not an Intel HEX"):
        read_hex(binary)
    with pytest.raises(DataError, match="file not found"):
        read_hex(tmp_path / "missing.hex")


def test_mk_file_name_hints() -> None:
    assert mk_device_hint("Flight-Ctrl_MEGA644p_V2_08a.hex") == ("flightctrl", "atmega644")
    assert mk_device_hint("/x/BL-Ctrl_V2_0_MEGA8.hex") == ("blctrl", "atmega8")
    assert mk_device_hint("FC_MEGA1284_V2_13.hex") == ("flightctrl", "atmega1284p")
    assert mk_device_hint("firmware.hex") == (None, None)


# ------------------------------------------------------------------------------ .px4


@SETTINGS
@given(data=images, board=st.integers(0, 2**31), rev=st.integers(0, 255))
def test_px4_roundtrip(tmp_path: Path, data: bytes, board: int, rev: int) -> None:
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=board, board_revision=rev, version="1.2.3")
    fw = read_px4(p, board_id=board)
    assert fw.kind == "px4"
    assert fw.board_id == board and fw.board_revision == rev
    assert fw.version == "1.2.3"
    assert fw.size % 4 == 0
    assert fw.data == data + b"\xff" * ((-len(data)) % 4)


@SETTINGS
@given(data=images, board=st.integers(0, 1000), other=st.integers(0, 1000))
def test_px4_wrong_board_is_refused(tmp_path: Path, data: bytes, board: int, other: int) -> None:
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=board)
    if other == board:
        other += 1
    with pytest.raises(DataError, match=f"board id {board}") as e:
        read_px4(p, board_id=other)
    assert str(p) in str(e.value)


@SETTINGS
@given(data=images, cut=st.integers(min_value=0))
def test_px4_truncated_anywhere_is_refused(tmp_path: Path, data: bytes, cut: int) -> None:
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=6)
    text = p.read_text().rstrip()
    short = tmp_path / "short.px4"
    short.write_text(text[: cut % len(text)])
    with pytest.raises(DataError) as e:
        read_px4(short)
    assert str(short) in str(e.value)


@SETTINGS
@given(data=images, pos=st.integers(min_value=0), junk=st.sampled_from("!*-_ .#"))
def test_px4_non_base64_image_is_refused(tmp_path: Path, data: bytes, pos: int, junk: str) -> None:
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=6)
    doc = json.loads(p.read_text())
    img = doc["image"]
    i = pos % len(img)
    doc["image"] = img[:i] + junk + img[i + 1 :]
    p.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="base64"):
        read_px4(p)


@SETTINGS
@given(data=st.binary(min_size=64, max_size=3000), delta=st.integers(min_value=1, max_value=100))
def test_px4_size_mismatch_is_refused(tmp_path: Path, data: bytes, delta: int) -> None:
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=6)
    for size in (len(data) + delta, len(data) - min(delta, len(data) - 1)):
        doc = json.loads(p.read_text())
        doc["image_size"] = size
        p.write_text(json.dumps(doc))
        with pytest.raises(DataError, match="image"):
            read_px4(p)


def test_px4_refusals_name_the_reason(tmp_path: Path) -> None:
    data = sample_image(4000)
    p = tmp_path / "fw.px4"
    write_px4(p, data, board_id=6)
    with pytest.raises(DataError, match="larger than the 1000 bytes"):
        read_px4(p, max_size=1000)
    doc = json.loads(p.read_text())
    comp = bytearray(base64.b64decode(doc["image"]))
    # corrupt the deflate stream
    comp[len(comp) // 2] ^= 0xFF
    doc2 = dict(doc, image=base64.b64encode(bytes(comp)).decode())
    (tmp_path / "z.px4").write_text(json.dumps(doc2))
    with pytest.raises(DataError, match=r"corrupt|truncated"):
        read_px4(tmp_path / "z.px4")
    # cut the compressed stream
    short = base64.b64encode(zlib.compress(data)[:-20]).decode()
    (tmp_path / "t.px4").write_text(json.dumps(dict(doc, image=short)))
    with pytest.raises(DataError, match=r"truncated|corrupt"):
        read_px4(tmp_path / "t.px4")
    for key in ("image", "image_size", "board_id"):
        d = dict(doc)
        del d[key]
        (tmp_path / "m.px4").write_text(json.dumps(d))
        with pytest.raises(DataError, match=f"missing field '{key}'"):
            read_px4(tmp_path / "m.px4")
    (tmp_path / "magic.px4").write_text(json.dumps(dict(doc, magic="ELFv1")))
    with pytest.raises(DataError, match="magic"):
        read_px4(tmp_path / "magic.px4")
    for magic in ("FLOWv1", "APJFWv1"):  # PX4Flow's own images, ArduPilot .apj
        (tmp_path / "flow.px4").write_text(json.dumps(dict(doc, magic=magic)))
        assert read_px4(tmp_path / "flow.px4").data[:4000] == data
    (tmp_path / "max.px4").write_text(json.dumps(dict(doc, image_maxsize=100)))
    with pytest.raises(DataError, match="image_maxsize"):
        read_px4(tmp_path / "max.px4")
    (tmp_path / "neg.px4").write_text(json.dumps(dict(doc, board_id="six")))
    with pytest.raises(DataError, match="board_id"):
        read_px4(tmp_path / "neg.px4")
    (tmp_path / "list.px4").write_text("[1, 2]")
    with pytest.raises(DataError, match="not an object"):
        read_px4(tmp_path / "list.px4")


def test_kind_detection(tmp_path: Path) -> None:
    write_hex(tmp_path / "a.bin", b"abc")
    write_px4(tmp_path / "b.dat", b"abcd", board_id=6)
    assert firmware_kind(tmp_path / "a.bin") == "hex"
    assert firmware_kind(tmp_path / "b.dat") == "px4"
    assert load_firmware(tmp_path / "b.dat").board_id == 6
    (tmp_path / "c.bin").write_bytes(b"\x7fELF")
    with pytest.raises(DataError, match="unknown firmware format"):
        firmware_kind(tmp_path / "c.bin")


def test_committed_samples_are_valid() -> None:
    data_dir = Path(__file__).resolve().parents[1] / "data"
    hexfw = read_hex(data_dir / "Flight-Ctrl_MEGA644p_sample.hex")
    px4fw = read_px4(data_dir / "px4flow_sample.px4")
    assert find_version(hexfw.data) is not None
    assert px4fw.board_id == 6 and find_version(px4fw.data) is not None


# ------------------------------------------------------------------------------ CRC


@SETTINGS
@given(data=st.binary(max_size=2000), state=st.integers(0, 2**32 - 1))
def test_px4_crc_matches_bitwise_reference(data: bytes, state: int) -> None:
    assert px4_crc32(data, state) == _ref_crc32(data, state)


@SETTINGS
@given(data=st.binary(min_size=1, max_size=2000), extra=st.integers(0, 3000))
def test_expected_crc_is_crc_of_padded_flash(data: bytes, extra: int) -> None:
    padded = data + b"\xff" * ((-len(data)) % 4)
    flash = len(padded) + extra
    assert expected_crc(data, flash) == _ref_crc32(padded + b"\xff" * extra)


# ------------------------------------------------------------------------------ sim engines


@SETTINGS
@given(size=st.integers(30, 5000), v=st.tuples(*(st.integers(0, 255),) * 3), seed=st.integers())
def test_sample_image_version_roundtrip(size: int, v: tuple[int, int, int], seed: int) -> None:
    img = sample_image(size, v, seed)
    assert len(img) == size
    assert find_version(img) == v


def test_parse_faults() -> None:
    f = parse_faults(["drop@2048", "stall@0x1000:1.5", "reset@7"])
    assert (f.drop_at, f.stall_at, f.stall_s, f.reset_at) == (2048, 4096, 1.5, 7)
    assert f.hit("drop", 2047) is False
    assert f.hit("drop", 2050) is True
    assert f.hit("drop", 3000) is False  # one-shot
    for bad in ("drop", "stall@x", "reset@1:2", "melt@3"):
        with pytest.raises(UsageError):
            parse_faults([bad])


def test_sim_px4_engine_replies(tmp_path: Path) -> None:
    spec = PX4_BOARDS["px4flow"]
    b = SimPx4Board(tmp_path / "f.bin", spec)
    assert b.feed(bytes((0x21, 0x20))) == b"\x12\x10"
    assert b.feed(bytes((0x21, 0x00))) == b"\x12\x13"  # missing EOC -> INVALID
    assert b.feed(bytes((0x22, 2, 0x20))) == struct.pack("<I", spec.board_id) + b"\x12\x10"
    assert b.feed(bytes((0x22, 4, 0x20))) == struct.pack("<I", spec.flash_size) + b"\x12\x10"
    assert b.feed(bytes((0x23, 0x20))) == b"\x12\x10"
    assert b.feed(bytes((0x27, 3, 1, 2, 3, 0x20))) == b"\x12\x13"  # not a multiple of 4
    assert b.feed(bytes((0x27, 8)) + bytes(range(8)) + b"\x20") == b"\x12\x10"
    # first word deferred until REBOOT; the CRC already counts it
    assert b.flash.read(0, 8) == b"\xff\xff\xff\xff" + bytes(range(4, 8))
    crc = b.feed(bytes((0x29, 0x20)))
    assert crc[4:] == b"\x12\x10"
    assert struct.unpack("<I", crc[:4])[0] == expected_crc(bytes(range(8)), spec.flash_size)
    b.close()


def test_sim_mk_engine_replies(tmp_path: Path) -> None:
    spec = MK_BOARDS["blctrl"]
    b = SimMkBoard(tmp_path / "f.bin", spec, start_in_bootloader=True)
    assert b.feed(b"t") == b""  # not connected yet: ignored
    assert b.feed(b"\x1b\xaa") == b"MKBL"
    assert b.feed(b"t") == bytes((0x76, 0))
    assert b.feed(bytes((ord("T"), 0x76))) == b"\r"
    assert b.feed(b"b") == b"Y" + struct.pack(">H", spec.buffer_size)
    assert b.feed(b"e") == b"\r"
    assert b.feed(b"A\x00\x02") == b"\r"  # word address 2 = byte 4
    assert b.feed(b"B\x00\x04F" + b"\x01\x02\x03\x04") == b"\r"
    assert b.flash.read(0, 8) == b"\xff" * 4 + b"\x01\x02\x03\x04"
    assert b.feed(b"A\x00\x02") == b"\r"
    assert b.feed(b"g\x00\x04F") == b"\x01\x02\x03\x04"
    assert b.feed(b"B\x00\x03F" + b"abc") == b"?"  # odd flash block
    assert b.feed(b"Z") == b"?"
    b.close()

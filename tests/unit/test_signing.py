"""MAVLink 2 signing keys: storage with 0600, signing and checking with pymavlink."""

from __future__ import annotations

import os
import stat

import pytest

from gcs.errors import DataError, UsageError
from gcs.links import signing as sg

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_keystore_writes_0600_in_0700_folder(tmp_path):
    store = sg.KeyStore(tmp_path / "keys")
    old = os.umask(0o000)  # even with a permissive umask
    try:
        p = store.generate(3)
    finally:
        os.umask(old)
    assert p == tmp_path / "keys" / "3.key"
    assert _mode(p) == 0o600
    assert _mode(p.parent) == 0o700
    key = store.get(3)
    assert key is not None and len(key) == 32
    assert store.get(4) is None
    assert store.sysids() == [3]
    with pytest.raises(UsageError, match="exists"):
        store.generate(3)
    store.generate(3, overwrite=True)
    assert store.get(3) != key  # a new random key
    assert sorted(os.listdir(p.parent)) == ["3.key"]  # no temporary files left


def test_read_key_refuses_open_permissions_and_bad_length(tmp_path):
    p = tmp_path / "1.key"
    p.write_bytes(b"\x01" * 32)
    p.chmod(0o644)
    with pytest.raises(DataError, match="too open"):
        sg.read_key(p)
    p.chmod(0o600)
    assert sg.read_key(p) == b"\x01" * 32
    p.write_text("ab" * 32 + "\n")
    assert sg.read_key(p) == b"\xab" * 32
    p.write_bytes(b"short")
    with pytest.raises(DataError, match="not a signing key"):
        sg.read_key(p)
    with pytest.raises(DataError, match="not found"):
        sg.read_key(tmp_path / "nope.key")


def test_default_dir_from_env(monkeypatch, tmp_path):
    monkeypatch.setenv("GCS_KEYS_DIR", str(tmp_path / "k"))
    assert sg.default_keys_dir() == tmp_path / "k"
    monkeypatch.delenv("GCS_KEYS_DIR")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    assert sg.default_keys_dir() == tmp_path / "cfg" / "gcs" / "keys"


def test_timestamp_epoch():
    assert sg.signing_timestamp(sg.EPOCH_2015_S) == 0
    assert sg.signing_timestamp(sg.EPOCH_2015_S + 1.0) == 100_000  # 10 us units


def _parse(buf: bytes):
    p = mavlink.MAVLink(None)
    [m] = p.parse_buffer(bytearray(buf))
    return m


def test_sign_and_check_with_pymavlink():
    key, other = b"k" * 32, b"o" * 32
    tx = sg.make_packer(mavlink, 7, 1, key)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    signed = _parse(hb.pack(tx))
    assert sg.is_signed(signed)
    assert sg.check_signed(sg.make_packer(mavlink, 255, 190, key), signed)
    assert not sg.check_signed(sg.make_packer(mavlink, 255, 190, other), signed)
    plain = _parse(hb.pack(sg.make_packer(mavlink, 7, 1)))
    assert not sg.is_signed(plain)
    assert not sg.check_signed(sg.make_packer(mavlink, 255, 190, key), plain)
    # replay: the same frame twice is refused the second time
    checker = sg.make_packer(mavlink, 255, 190, key)
    assert sg.check_signed(checker, signed)
    assert not sg.check_signed(checker, signed)


def test_setup_signing_message_carries_key():
    key = bytes(range(32))
    m = sg.setup_signing_message(mavlink, 5, key)
    back = _parse(m.pack(sg.make_packer(mavlink, 255, 190)))
    assert back.get_type() == "SETUP_SIGNING"
    assert bytes(back.secret_key) == key and back.target_system == 5
    with pytest.raises(DataError):
        sg.setup_signing_message(mavlink, 5, b"x")


# ---- Signer: the spec's acceptance rules ----------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

KEY = bytes(range(32))
NOW_S = 1.766e9  # a fixed Unix time: tests do not depend on the wall clock


def _signed_frame(key=KEY, *, ts=None, link_id=0, sysid=7, compid=1, value=1.0) -> bytes:
    """One signed NAMED_VALUE_FLOAT frame, packed and signed by pymavlink."""
    signer = sg.Signer(key, link_id=link_id, clock=lambda: NOW_S if ts is None else 0.0)
    if ts is not None:
        signer.timestamp = ts
    mav = signer.attach(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid))
    return bytes(mavlink.MAVLink_named_value_float_message(0, b"X", value).pack(mav))


def _receiver(key=KEY, clock_s=NOW_S):
    signer = sg.Signer(key, clock=lambda: clock_s)
    return signer, signer.attach(mavlink.MAVLink(None))


def _accepts(parser, frame: bytes) -> bool:
    parser.robust_parsing = True
    msgs = parser.parse_buffer(bytearray(frame)) or []
    return any(m.get_type() == "NAMED_VALUE_FLOAT" for m in msgs)


def test_replay_is_rejected_by_every_parser_sharing_the_signer():
    """Streams are (link id, system, component): a second parser (another peer address) of the
    same endpoint refuses a frame the first one accepted."""
    signer, first = _receiver()
    frame = _signed_frame()
    assert _accepts(first, frame)
    for _ in range(3):  # "new ports": new parsers, one signer
        assert not _accepts(signer.attach(mavlink.MAVLink(None)), frame)
    assert signer.rejected["replay"] == 3 and signer.accepted == 1
    # the sender's next frame is fine
    assert _accepts(first, _signed_frame(ts=sg.signing_timestamp(NOW_S) + 10))


def test_forged_future_timestamp_does_not_lock_the_sender_out():
    """A frame with a wrong signature and a far-future timestamp is refused without being
    recorded (pymavlink's own check_signature records it first and then refuses the real
    sender's frames)."""
    now = sg.signing_timestamp(NOW_S)
    good = _signed_frame(ts=now + 100)
    forged = bytearray(_signed_frame(ts=now + 10**11, key=b"\x01" * 32))
    # same stream as the real sender
    signer, parser = _receiver()
    assert not _accepts(parser, bytes(forged))
    assert signer.rejected["bad_signature"] == 1 and not signer.stream_timestamps
    assert _accepts(parser, good)
    # pymavlink alone: the forged timestamp is recorded and the real frame refused
    raw = mavlink.MAVLink(None)
    raw.signing.secret_key = KEY
    raw.signing.timestamp = now
    assert not _accepts(raw, bytes(forged))
    assert not _accepts(raw, good)


def test_new_stream_window_and_wrong_key():
    now = sg.signing_timestamp(NOW_S)
    signer, parser = _receiver()
    assert not _accepts(parser, _signed_frame(ts=now - sg.NEW_STREAM_WINDOW - 100))
    assert signer.rejected["stale"] == 1
    assert _accepts(parser, _signed_frame(ts=now - sg.NEW_STREAM_WINDOW + 100, link_id=3))
    assert not _accepts(parser, _signed_frame(key=b"w" * 32, link_id=4))
    assert signer.rejected["bad_signature"] == 1
    # unsigned: refused (RADIO_STATUS excepted)
    plain = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    assert not _accepts(
        parser, bytes(mavlink.MAVLink_named_value_float_message(0, b"X", 1).pack(plain))
    )
    assert signer.rejected["unsigned"] == 1
    radio = mavlink.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(plain)
    assert [m.get_type() for m in parser.parse_buffer(bytearray(radio))] == ["RADIO_STATUS"]


def test_local_timestamp_follows_clock_sends_and_accepted_frames():
    t = [NOW_S]
    signer = sg.Signer(KEY, clock=lambda: t[0])
    mav = signer.attach(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    stamps = []
    for _ in range(3):
        buf = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
        stamps.append(int.from_bytes(buf[-12:-6], "little"))
    assert stamps[0] == sg.signing_timestamp(NOW_S) and stamps == sorted(set(stamps))
    t[0] += 100.0  # the wall clock moved on: so does the timestamp
    assert signer.timestamp == sg.signing_timestamp(t[0])
    far = sg.signing_timestamp(t[0]) + 10**9
    assert signer.check(_signed_frame(ts=far, sysid=9), 9, 1)
    assert signer.timestamp == far + 0  # follows the newest accepted frame


def test_set_key_none_and_length():
    signer = sg.Signer(None)
    assert not signer.sign_outgoing and not signer.check(_signed_frame(), 7, 1)
    with pytest.raises(DataError):
        sg.Signer(b"short")


@settings(max_examples=60, deadline=None)
@given(
    value=st.floats(allow_nan=False, width=32),
    link_id=st.integers(0, 255),
    sysid=st.integers(1, 255),
    pos=st.integers(0, 10_000),
    bit=st.integers(0, 7),
)
def test_any_changed_bit_is_rejected(value, link_id, sysid, pos, bit):
    """A frame signed with the key is accepted; the same frame with any one bit flipped
    (header, payload, CRC, link id, timestamp or signature) is not."""
    frame = _signed_frame(link_id=link_id, sysid=sysid, value=value)
    signer, _ = _receiver()
    bad = bytearray(frame)
    bad[pos % len(bad)] ^= 1 << bit
    hdr_sys = bad[5]
    assert not sg.Signer(KEY, clock=lambda: NOW_S).check(bad, hdr_sys, bad[6])
    assert signer.check(frame, sysid, 1)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.integers(-(10**7), 10**7)), max_size=30))
def test_streams_accept_only_growing_timestamps(frames):
    """Model check: per (link id, system, component) stream a frame is accepted iff its
    timestamp is above the stream's last accepted one (or, for the stream's first frame, not
    more than the window behind the local timestamp)."""
    now = sg.signing_timestamp(NOW_S)
    signer = sg.Signer(KEY, clock=lambda: NOW_S)
    last: dict[int, int] = {}
    local = now
    for link, dt in frames:
        ts = now + dt
        want = ts > last[link] if link in last else ts + sg.NEW_STREAM_WINDOW >= local
        got = signer.check(_signed_frame(ts=ts, link_id=link), 7, 1)
        assert got == want
        if got:
            last[link] = ts
            local = max(local, ts)


def test_vehicle_key_setup_signing_rules_and_storage(tmp_path):
    """SETUP_SIGNING: only for this system and component (or 0); installs and keeps the key
    (0600); zeros switch signing off and forget the file; a stored key wins at start."""
    stored = tmp_path / "k" / "v.signing.key"
    vk = sg.VehicleKey(3, 191, None, stored=stored)
    assert vk.key is None and not vk.signer.sign_outgoing
    assert not vk.handle_setup(sg.setup_signing_message(mavlink, 4, KEY))  # other system
    assert not vk.handle_setup(sg.setup_signing_message(mavlink, 3, KEY, target_component=1))
    assert vk.key is None and not stored.exists()
    ts = sg.signing_timestamp(NOW_S) + 10**9
    msg = mavlink.MAVLink_setup_signing_message(3, 0, list(KEY), ts)
    assert vk.handle_setup(msg) and vk.key == KEY and vk.signer.sign_outgoing
    assert vk.signer.timestamp >= ts  # initial_timestamp raises the local one
    assert stored.read_bytes() == KEY and _mode(stored) == 0o600
    assert sg.VehicleKey(3, 191, b"\x05" * 32, stored=stored).key == KEY  # stored wins
    assert vk.handle_setup(sg.setup_signing_message(mavlink, 3, b"o" * 32, target_component=191))
    assert vk.key == b"o" * 32 and stored.read_bytes() == b"o" * 32
    zeros = mavlink.MAVLink_setup_signing_message(3, 191, [0] * 32, 0)
    assert vk.handle_setup(zeros) and vk.key is None and not stored.exists()
    assert sg.VehicleKey(3, 191, b"\x05" * 32, stored=stored).key == b"\x05" * 32

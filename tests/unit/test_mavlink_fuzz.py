"""Robustness of the simulated vehicle's MAVLink input (in process, simulated time).

Random bytes, truncated frames, bit-flipped valid frames and valid frames with absurd values
never crash the vehicle; its heartbeat continues, bad frames are counted, and a valid command
right after is obeyed.  On a signed link a forged (unsigned / wrongly signed / replayed) arm
command is refused and counted.
"""

from __future__ import annotations

import math
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mv

from gcs.sim_vehicle.mavlink_vehicle import (
    MavlinkVehicle,
    VehicleOptions,
)
from gcs.sim_vehicle.world import World

KEY = bytes(range(32))


class Harness:
    def __init__(self, key: bytes | None = None) -> None:
        self.world = World.simple(1, seed=2)
        self.sent: list[bytes] = []
        self.v = MavlinkVehicle(
            self.world, 0, VehicleOptions(sysid=1), lambda d, a: self.sent.append(d), ["gcs"]
        )
        if key is not None:
            self.v.enable_signing(key)
        self.gcs = mv.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            self.gcs.signing.secret_key = key
            self.gcs.signing.sign_outgoing = True
            self.gcs.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.rx = mv.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            self.rx.signing.secret_key = key

    def frame(self, msg) -> bytes:
        return msg.pack(self.gcs)

    def feed(self, data: bytes) -> None:
        self.v.receive(data, "gcs")

    def run(self, seconds: float) -> list:
        """Step ``seconds``; return everything the vehicle sent since the previous run()."""
        for _ in range(round(seconds / self.world.dt)):
            self.world.step()
            self.v.tick()
        out = []
        for d in self.sent:
            out += self.rx.parse_buffer(d) or []
        self.sent.clear()
        return out

    def arm_frame(self, arm: bool = True) -> bytes:
        return self.frame(self.gcs.command_long_encode(1, 1, 400, 0, float(arm), 0, 0, 0, 0, 0, 0))

    def heartbeats(self, msgs) -> list:
        return [m for m in msgs if m.get_type() == "HEARTBEAT"]


H = Harness()
H.run(0.1)


def _check_alive_and_obeys(h: Harness) -> None:
    armed_before = h.v.ap.armed
    h.feed(h.arm_frame(not armed_before))
    msgs = h.run(1.05)
    hb = h.heartbeats(msgs)
    assert hb, "heartbeat stopped"
    assert bool(hb[-1].base_mode & mv.MAV_MODE_FLAG_SAFETY_ARMED) == (not armed_before)
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == 400]
    assert acks and acks[-1].result == mv.MAV_RESULT_ACCEPTED


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=0, max_size=600))
def test_random_bytes_never_crash(data):
    H.feed(data)
    H.feed(b"\xfd" + data[:40])  # a start marker followed by junk
    assert H.v.counters["rx_frames"] >= 0


def test_random_bytes_then_valid_command_obeyed():
    h = Harness()
    for i in range(200):
        h.feed(bytes((i * 37 + k * 11) % 256 for k in range(i % 97)))
    _check_alive_and_obeys(h)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 40))
def test_bit_flips_and_truncation_are_counted_not_obeyed(bit, cut):
    h = Harness()
    good = bytearray(h.arm_frame(True))
    flipped = bytearray(good)
    pos = bit % (len(flipped) * 8)
    flipped[pos // 8] ^= 1 << (pos % 8)
    before = h.v.counters["rx_bad_frames"] + h.v.counters["rx_unknown"]
    h.feed(bytes(flipped))
    h.feed(bytes(good[: max(1, len(good) - cut)]))
    h.feed(b"\x00" * 300)  # flush a truncated frame out of the parser
    h.run(0.05)
    # a flipped bit either breaks the CRC (counted) or changes a header field so the frame
    # is not a valid arm command for us; either way the vehicle must not arm
    counted = h.v.counters["rx_bad_frames"] + h.v.counters["rx_unknown"] > before
    assert counted or not h.v.ap.armed or pos // 8 in (4, 5, 6)  # seq/sysid/compid bytes
    _ = h.run(0.0)


def test_bit_flips_then_valid_command_obeyed():
    h = Harness()
    good = h.arm_frame(True)
    for pos in range(0, len(good) * 8, 3):
        b = bytearray(good)
        b[pos // 8] ^= 1 << (pos % 8)
        if pos // 8 in (2, 3, 4, 5, 6):  # header bytes that may still give a valid frame
            continue
        h.feed(bytes(b))
    assert not h.v.ap.armed
    assert h.v.counters["rx_bad_crc"] > 10
    _check_alive_and_obeys(h)


ABSURD = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -1.0, 1e-45])


@settings(max_examples=80, deadline=None)
@given(ABSURD, ABSURD, ABSURD, st.integers(0, 255), st.integers(-(2**15), 2**15 - 1))
def test_absurd_values_never_crash(a, b, c, mask, idx):
    h = H
    m = h.gcs
    frames = [
        m.set_attitude_target_encode(0, 1, 1, mask, [a, b, c, a], b, c, a, b),
        m.set_position_target_local_ned_encode(0, 1, 1, 1, mask, a, b, c, a, b, c, 0, 0, 0, a, b),
        m.command_long_encode(1, 1, 400, 0, a, b, c, a, b, c, a),
        m.command_long_encode(1, 1, 176, 0, a, b, c, 0, 0, 0, 0),
        m.command_long_encode(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, a),
        m.command_long_encode(1, 1, 511, 0, a, b, 0, 0, 0, 0, 0),
        m.command_long_encode(1, 1, 512, 0, a, 0, 0, 0, 0, 0, 0),
        m.command_int_encode(1, 1, 0, 300, 0, 0, a, b, c, a, idx, idx, c),
        m.param_request_read_encode(1, 1, b"\xff\xfe", idx),
        m.param_set_encode(1, 1, b"SYS_AUTOSTART", a, mv.MAV_PARAM_TYPE_INT32),
        m.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", a, mv.MAV_PARAM_TYPE_REAL32),
        m.mission_count_encode(1, 1, idx & 0xFFFF, 0),
        m.mission_item_int_encode(1, 1, idx & 0xFFFF, 1, 16, 0, 1, a, b, c, a, idx, idx, c, 0),
        m.mission_request_int_encode(1, 1, idx & 0xFFFF, 0),
        m.mission_set_current_encode(1, 1, idx & 0xFFFF),
        m.file_transfer_protocol_encode(0, 1, 1, [mask] * 251),
    ]
    for msg in frames:
        h.feed(msg.pack(m))
    h.run(0.02)
    w = h.world.state
    assert math.isfinite(float(w.pos[0, 2])) and math.isfinite(float(h.world.cmd.thrust[0]))
    assert math.isfinite(h.v.params.get("MIS_TAKEOFF_ALT"))


def test_absurd_values_counted_then_valid_command_obeyed():
    h = Harness()
    m = h.gcs
    n0 = h.v.counters["rx_bad_values"]
    h.feed(m.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.nan).pack(m))
    h.feed(m.param_request_read_encode(1, 1, b"", 30000).pack(m))
    h.feed(m.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, 9).pack(m))
    assert h.v.counters["rx_bad_values"] == n0 + 3
    _check_alive_and_obeys(h)


def test_every_command_gets_an_ack_unsupported_ones_as_such():
    h = Harness()
    m = h.gcs
    for cmd in (400, 176, 512, 511, 510, 245, 31000, 42424, 3):
        h.feed(m.command_long_encode(1, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0).pack(m))
    msgs = h.run(0.05)
    acks = {a.command: a.result for a in msgs if a.get_type() == "COMMAND_ACK"}
    assert set(acks) == {400, 176, 512, 511, 510, 245, 31000, 42424, 3}
    assert acks[31000] == acks[42424] == mv.MAV_RESULT_UNSUPPORTED
    assert acks[245] == mv.MAV_RESULT_ACCEPTED
    # a command for another component is not ours to answer
    h.feed(m.command_long_encode(1, 100, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))
    assert not [a for a in h.run(0.05) if a.get_type() == "COMMAND_ACK"]


def test_ftp_answered_with_nak():
    h = Harness()
    m = h.gcs
    req = bytearray(251)
    req[0:2] = (7).to_bytes(2, "little")
    req[3] = 4  # OpenFileRO
    h.feed(m.file_transfer_protocol_encode(0, 1, 1, list(req)).pack(m))
    ftp = [x for x in h.run(0.02) if x.get_type() == "FILE_TRANSFER_PROTOCOL"]
    assert len(ftp) == 1
    p = bytes(ftp[0].payload)
    assert p[3] == 129 and p[5] == 4 and p[4] == 1 and p[12] == 10  # NAK, FileNotFound
    assert int.from_bytes(p[0:2], "little") == 8


def test_signed_link_refuses_forged_arm():
    h = Harness(KEY)
    # unsigned arm
    plain = mv.MAVLink(None, srcSystem=255, srcComponent=190)
    h.feed(plain.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(plain))
    # wrongly signed arm (another key)
    bad = mv.MAVLink(None, srcSystem=255, srcComponent=190)
    bad.signing.secret_key = bytes(32)
    bad.signing.sign_outgoing = True
    bad.signing.timestamp = h.gcs.signing.timestamp + 10**9  # a far-future timestamp, too
    h.feed(bad.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(bad))
    h.run(0.05)
    assert not h.v.ap.armed
    c = h.v.counters
    assert c["rx_rejected_unsigned"] == 1 and c["rx_rejected_bad_signature"] == 1
    # a correctly signed disarm is accepted (the forged far-future frame did not poison the
    # stream), and replaying it later is refused
    disarm = h.arm_frame(False)
    h.feed(disarm)
    assert c["rx_frames"] >= 1
    h.feed(h.arm_frame(True))
    h.run(0.05)
    assert h.v.ap.armed
    h.feed(h.arm_frame(False))
    h.run(0.05)
    assert not h.v.ap.armed
    arm_again = h.arm_frame(True)
    h.feed(arm_again)
    h.run(0.05)
    assert h.v.ap.armed
    h.feed(h.arm_frame(False))
    h.run(0.05)
    h.feed(arm_again)  # replay of a frame the vehicle already accepted
    h.run(0.05)
    assert not h.v.ap.armed
    assert c["rx_rejected_replay"] == 1
    # the vehicle's own frames are signed with the key
    msgs = h.run(1.05)
    assert h.heartbeats(msgs) and all(getattr(x, "_signed", False) for x in msgs)

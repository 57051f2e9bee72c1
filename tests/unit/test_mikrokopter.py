"""MikroKopter serial codec: known frames, round trips, streaming parser (hypothesis)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.links import mikrokopter as mk


# ----------------------------------------------------------------------------- known frames
def test_version_request_is_the_documented_frame():
    # '#'=35 + 'b'=98 + 'v'=118 = 251 -> '=' + 3 = '@', '=' + 59 = 'x'
    assert mk.version_request_frame() == b"#bv@x\r"
    assert mk.VersionRequest().frame().encode() == b"#bv@x\r"


def test_reset_frame_any_address():
    # 35 + 97 + 82 = 214 -> '@' (3), 'S' (22)
    assert mk.reset_frame() == b"#aR@S\r"


def test_navictrl_redirect_frame():
    # one zero byte -> "====" ; 35 + 99 + 117 + 4*61 = 495 -> 7, 47 -> 'D', 'l'
    assert mk.RedirectUart().frame().encode() == b"#cu====Dl\r"
    assert mk.NAVICTRL_RETURN_SEQUENCE == b"\x1b\x1b\x55\xaa\x00"


def test_base64_known_groups():
    assert mk.encode_base64(b"\x00\x00\x00") == b"===="
    assert mk.encode_base64(b"\xff\xff\xff") == b"||||"  # '=' + 63 = '|'
    assert mk.encode_base64(b"\x01") == b"=M=="  # 0x01 -> a>>2=0, (1&3)<<4=16 -> 'M'
    assert mk.decode_base64(b"=M==") == b"\x01\x00\x00"


def test_checksum_mod_4096():
    data = b"#b" + b"|" * 40  # large sum wraps
    crc = sum(data) % 4096
    assert mk.checksum(data) == bytes((61 + crc // 64, 61 + crc % 64))


def test_decode_frame_errors_name_the_problem():
    with pytest.raises(mk.FrameError, match="CRC"):
        mk.decode_frame(b"#bv@y\r")
    with pytest.raises(mk.FrameError, match="too short"):
        mk.decode_frame(b"#b\r")
    with pytest.raises(mk.FrameError, match="multiple of 4"):
        body = b"#bv=="
        mk.decode_frame(body + mk.checksum(body) + b"\r")


def test_encode_frame_rejects_bad_arguments():
    with pytest.raises(ValueError):
        mk.encode_frame(26, "v")
    with pytest.raises(ValueError):
        mk.encode_frame(1, "vv")


# ----------------------------------------------------------------------------- typed messages
def test_version_info_layout_and_strings():
    v = mk.VersionInfo(2, 13, 11, 0, 0)
    assert v.firmware == "2.13a"
    assert v.protocol == "11.0"
    assert v.extern_layout is mk.ExternLayout.V2_13
    old = mk.VersionInfo(0, 86, 11, 0, 3)
    assert old.firmware == "0.86d"
    assert old.extern_layout is mk.ExternLayout.LEGACY
    assert mk.VersionInfo(2, 12, 11, 0, 0).extern_layout is mk.ExternLayout.LEGACY
    assert mk.VersionInfo(3, 0, 11, 0, 0).extern_layout is mk.ExternLayout.V2_13
    f = mk.decode_frame(v.frame().encode())
    assert mk.decode_message(f) == v


def test_version_short_payload_rejected():
    with pytest.raises(mk.FrameError, match="need 10"):
        mk.VersionInfo.decode(b"\x02\x0d")


def test_extern_control_layouts_differ():
    ec = mk.ExternControl(nick=-5, roll=7, yaw=-1, gas=100, frame_id=9, config=mk.EC_VALID)
    legacy = ec.payload(mk.ExternLayout.LEGACY)
    new = ec.payload(mk.ExternLayout.V2_13)
    assert len(legacy) == 11 and len(new) == 9
    # legacy: Digital[2], RemoteButtons, Nick, Roll, Gier, Gas, Height, free, Frame, Config
    assert legacy[3] == 256 - 5 and legacy[4] == 7 and legacy[6] == 100
    assert legacy[9] == 9 and legacy[10] == mk.EC_VALID
    # 2.13: Nick, Roll, Gier, Gas, Frame, Config, Switches, Free1, Free2
    assert new[0] == 256 - 5 and new[3] == 100 and new[4] == 9 and new[5] == mk.EC_VALID


def test_extern_control_clamps_to_stick_range():
    ec = mk.ExternControl(nick=500, roll=-500, gas=300)
    back = mk.ExternControl.decode(ec.payload(mk.ExternLayout.LEGACY), mk.ExternLayout.LEGACY)
    assert (back.nick, back.roll, back.gas) == (127, -128, 255)
    back = mk.ExternControl.decode(ec.payload(mk.ExternLayout.V2_13), mk.ExternLayout.V2_13)
    assert back.gas == 127  # signed in the 2.13 layout


def test_extern_control_wrong_length_rejected():
    with pytest.raises(mk.FrameError, match="ExternControl"):
        mk.ExternControl.decode(bytes(9), mk.ExternLayout.LEGACY)


def test_debug_data_roundtrip_and_signedness():
    analog = tuple(range(-16, 16))
    d = mk.DebugData((1, 2), analog)
    f = mk.decode_frame(d.frame().encode())
    assert f.command == "D" and f.address == mk.Address.FLIGHTCTRL
    back = mk.decode_message(f)
    assert isinstance(back, mk.DebugData)
    assert back.analog == analog and back.status == (1, 2)
    with pytest.raises(ValueError):
        mk.DebugData((0, 0), (0,) * 31)


def test_debug_request_interval_units():
    r = mk.DebugRequest.every(0.05)
    assert r.interval_10ms == 5 and r.interval_s == pytest.approx(0.05)
    assert mk.DebugRequest.every(10.0).interval_10ms == 255
    assert mk.DebugRequest.every(0.0).interval_10ms == 1
    assert r.frame().payload == b"\x05"


def test_analog_label_roundtrip():
    lab = mk.AnalogLabel(9, "Voltage [0.1V]")
    back = mk.decode_message(mk.decode_frame(lab.frame().encode()))
    assert isinstance(back, mk.AnalogLabel)
    assert back.index == 9 and back.text == "Voltage [0.1V]" and len(back.label) == 16


def test_ack_and_unknown_command():
    ack = mk.decode_message(mk.decode_frame(mk.ExternControlAck(42).frame().encode()))
    assert ack == mk.ExternControlAck(42)
    raw = mk.MkFrame(1, "z", b"\x01\x02")
    assert mk.decode_message(mk.decode_frame(raw.encode())).command == "z"


# ----------------------------------------------------------------------------- hypothesis
payloads = st.binary(min_size=0, max_size=150)
commands = st.sampled_from(list("abcdvVBDAaRtuzKG0!~"))
addresses = st.integers(0, 25)


@given(payloads)
def test_base64_roundtrip_with_padding(data):
    enc = mk.encode_base64(data)
    assert len(enc) == 4 * ((len(data) + 2) // 3)
    assert all(61 <= c <= 124 for c in enc)
    dec = mk.decode_base64(enc)
    assert dec[: len(data)] == data
    assert dec[len(data) :] == bytes(len(dec) - len(data))


def _firmware_encode64(data: bytes) -> bytes:
    """The firmware's encoding written out bit by bit (the module docstring's rule)."""
    out = bytearray()
    for i in range(0, len(data), 3):
        a, b, c = (data[i : i + 3] + bytes(2))[:3]
        out += bytes(
            (
                61 + (a >> 2),
                61 + ((a & 3) << 4 | b >> 4),
                61 + ((b & 15) << 2 | c >> 6),
                61 + (c & 63),
            )
        )
    return bytes(out)


@given(payloads)
def test_base64_is_the_firmware_rule(data):
    assert mk.encode_base64(data) == _firmware_encode64(data)


@given(st.binary(min_size=1, max_size=40).map(lambda b: b[: len(b) // 4 * 4]).filter(bool))
def test_base64_decode_refuses_foreign_characters(chars):
    valid = all(61 <= c <= 124 for c in chars)
    try:
        mk.decode_base64(chars)
    except mk.FrameError as e:
        assert not valid and "invalid base64 character" in str(e)
    else:
        assert valid


@given(addresses, commands, payloads)
def test_frame_roundtrip(addr, cmd, data):
    raw = mk.encode_frame(addr, cmd, data)
    assert raw[0:1] == b"#" and raw[-1:] == b"\r"
    assert b"\r" not in raw[:-1] and b"#" not in raw[1:]
    f = mk.decode_frame(raw)
    assert (f.address, f.command) == (addr, cmd)
    assert f.payload[: len(data)] == data


@given(
    st.integers(-128, 127),
    st.integers(-128, 127),
    st.integers(-128, 127),
    st.integers(0, 127),
    st.integers(0, 255),
    st.integers(0, 255),
    st.sampled_from(list(mk.ExternLayout)),
)
def test_extern_control_roundtrip(nick, roll, yaw, gas, frame_id, cfg, layout):
    ec = mk.ExternControl(nick, roll, yaw, gas, frame_id, cfg)
    f = mk.decode_frame(ec.frame(layout).encode())
    assert mk.decode_message(f, layout) == ec


# A stream: valid frames, garbage, corrupted frames, cut anywhere into chunks.
_frame_st = st.tuples(addresses, commands, st.binary(max_size=60)).map(lambda t: mk.MkFrame(*t))
_item = st.one_of(
    st.tuples(st.just("ok"), _frame_st),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=30)),
    st.tuples(st.just("badcrc"), _frame_st),
    st.tuples(st.just("cut"), _frame_st),
)


def _garbage_safe(g: bytes) -> bytes:
    # garbage may contain '#'; make sure it cannot complete into a valid frame by ending it
    # with a byte that aborts a frame in progress ('!' is < '=' and not '#' or '\r').
    return g.replace(b"\r", b"") + b"!"


@settings(max_examples=200, deadline=None)
@given(st.lists(_item, max_size=25), st.data())
def test_stream_with_garbage_split_reads_and_bad_crcs(items, data):
    stream = bytearray()
    expected: list[mk.MkFrame] = []
    n_bad = 0
    for kind, obj in items:
        if kind == "ok":
            raw = obj.encode()
            stream += raw
            f = mk.decode_frame(raw)
            expected.append(f)
        elif kind == "garbage":
            stream += _garbage_safe(obj)
        elif kind == "badcrc":
            raw = bytearray(obj.encode())
            raw[-2] = 61 + ((raw[-2] - 61 + 1) % 64)  # change the second CRC character
            stream += raw
            n_bad += 1
        else:  # frame cut short, followed by a byte that cannot be inside a frame
            raw = obj.encode()
            stream += raw[: max(1, len(raw) // 2)] + b"!"
            n_bad += 1
    # split into random chunks
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    parser = mk.FrameParser()
    got: list[mk.MkFrame] = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += parser.feed(bytes(stream[prev:c]))
        prev = c
    assert got == expected
    assert parser.stats.frames_ok == len(expected)
    assert parser.stats.frames_dropped >= n_bad
    accepted = sum(len(f.encode()) for f in expected)
    assert parser.stats.bytes_dropped == len(stream) - accepted


def test_parser_resyncs_on_hash_inside_frame():
    p = mk.FrameParser()
    good = mk.version_request_frame()
    frames = p.feed(b"#bD==" + good + b"noise\r\n" + good)
    assert len(frames) == 2
    assert p.stats.truncated == 1
    assert p.stats.bytes_dropped == 5 + 7


def test_parser_drops_overlong_frames():
    p = mk.FrameParser(max_frame_len=40)
    long = mk.encode_frame(1, "D", bytes(60))
    assert p.feed(long + mk.version_request_frame()) == [mk.decode_frame(b"#bv@x\r")]
    assert p.stats.length_errors == 1


def test_parser_wrong_data_length_counted():
    p = mk.FrameParser()
    body = b"#bd==="  # 3 data chars: not a multiple of 4
    assert p.feed(body + mk.checksum(body) + b"\r") == []
    assert p.stats.length_errors == 1 and p.stats.frames_dropped == 1


# ----------------------------------------------------------------------------- host mapping
from gcs.clock import SimClock  # noqa: E402
from gcs.config import MikroKopterScaling  # noqa: E402
from gcs.links.mk_board import (  # noqa: E402
    MikroKopterBoard,
    StickRounding,
    debug_to_telemetry,
    extern_to_setpoint,
    parse_link,
    setpoint_to_extern,
    telemetry_to_debug,
)
from gcs.links.transport import memory_pair  # noqa: E402
from gcs.types import AttitudeSetpoint  # noqa: E402

_angle = st.floats(-0.5, 0.5)


@given(
    _angle,
    _angle,
    st.floats(-2.0, 2.0),
    st.floats(0.0, 1.0),
    st.sampled_from(list(mk.ExternLayout)),
)
def test_setpoint_stick_mapping_roundtrip(roll, pitch, yaw_rate, thrust, layout):
    sc = MikroKopterScaling()
    ec = setpoint_to_extern(AttitudeSetpoint(roll, pitch, yaw_rate, thrust), sc, layout, 7)
    assert -127 <= ec.nick <= 127 and -127 <= ec.roll <= 127 and ec.frame_id == 7
    back = extern_to_setpoint(mk.ExternControl.decode(ec.payload(layout), layout), sc, layout)
    q = 0.5 / sc.stick_per_rad + 1e-9  # half a stick unit
    if abs(roll) * sc.stick_per_rad < 127:
        assert back.roll_rad == pytest.approx(roll, abs=q)
    if abs(pitch) * sc.stick_per_rad < 127:
        assert back.pitch_rad == pytest.approx(pitch, abs=q)
    if abs(yaw_rate) * sc.yaw_stick_per_rad_s < 127:
        assert back.yaw_rate_rad_s == pytest.approx(
            yaw_rate, abs=0.5 / sc.yaw_stick_per_rad_s + 1e-9
        )
    top = 255 if layout == mk.ExternLayout.LEGACY else 127
    assert back.thrust == pytest.approx(thrust, abs=0.5 / top + 1e-9)


def test_stick_signs_and_saturation():
    sc = MikroKopterScaling()  # nick = -pitch, roll = +roll, gier = -yaw rate
    ec = setpoint_to_extern(AttitudeSetpoint(0.1, 0.1, 0.5, 1.0), sc, mk.ExternLayout.LEGACY)
    assert ec.roll > 0 and ec.nick < 0 and ec.yaw < 0 and ec.gas == 255
    assert ec.config == mk.EC_VALID | mk.EC_GAS_ADD
    big = setpoint_to_extern(AttitudeSetpoint(2.0, -2.0, 0, 0), sc, mk.ExternLayout.V2_13)
    assert (big.roll, big.nick, big.gas) == (127, 127, 0)
    with pytest.raises(Exception, match="non-finite"):
        setpoint_to_extern(AttitudeSetpoint(float("nan"), 0, 0, 0), sc, mk.ExternLayout.LEGACY)


@given(st.floats(-0.2, 0.2), st.floats(0.2, 0.7), st.sampled_from(list(mk.ExternLayout)))
def test_error_feedback_rounding_averages_to_the_setpoint(pitch, thrust, layout):
    """Over n frames the sent sticks sum to n x the exact value within one step (plain
    rounding is off by n x its rounding error), and each frame is within one step."""
    sc = MikroKopterScaling()
    rnd = StickRounding()
    sp = AttitudeSetpoint(0.0, pitch, 0.0, thrust)
    n = 200
    ecs = [setpoint_to_extern(sp, sc, layout, rounding=rnd) for _ in range(n)]
    lo, hi = 0, (255 if layout == mk.ExternLayout.LEGACY else 127)
    gas_exact = lo + thrust * (hi - lo)
    nick_exact = sc.nick_sign * sc.stick_per_rad * pitch
    assert abs(sum(e.gas for e in ecs) - n * gas_exact) <= 1.0
    assert abs(sum(e.nick for e in ecs) - n * nick_exact) <= 1.0
    assert all(abs(e.gas - gas_exact) < 1.0 and abs(e.nick - nick_exact) < 1.0 for e in ecs)
    plain = setpoint_to_extern(sp, sc, layout)
    assert plain.gas == round(gas_exact) and plain.nick == round(nick_exact)


def test_error_feedback_rounding_resets_at_the_limits():
    sc = MikroKopterScaling()
    rnd = StickRounding()
    for _ in range(50):  # far beyond full stick: clamped, no residual builds up
        ec = setpoint_to_extern(
            AttitudeSetpoint(0, 1.0, 0, 1.5), sc, mk.ExternLayout.LEGACY, rounding=rnd
        )
        assert (ec.nick, ec.gas) == (-127, 255)
    assert rnd.residual[0] == 0.0 and rnd.residual[3] == 0.0
    ec = setpoint_to_extern(
        AttitudeSetpoint(0, 0.0, 0, 0.5), sc, mk.ExternLayout.LEGACY, rounding=rnd
    )
    assert ec.nick == 0 and ec.gas in (127, 128)


def test_debug_telemetry_mapping_roundtrip():
    sc = MikroKopterScaling()
    dd = telemetry_to_debug(sc, roll_rad=0.2, pitch_rad=-0.1, altitude_m=1.23, battery_v=15.7)
    assert dd.analog[1] == round(math.degrees(0.2) * 10)  # roll in 0.1 deg
    assert dd.analog[0] == round(-math.degrees(-0.1) * 10)  # nick = -pitch
    assert dd.analog[5] == 12 and dd.analog[9] == 157
    t = debug_to_telemetry(mk.DebugData.decode(dd.payload()), sc, 3.0)
    assert t.time_s == 3.0
    assert t.roll_rad == pytest.approx(0.2, abs=math.radians(0.05))
    assert t.pitch_rad == pytest.approx(-0.1, abs=math.radians(0.05))
    assert t.altitude_m == pytest.approx(1.2) and t.battery_v == pytest.approx(15.7)


def test_parse_link():
    assert parse_link("mikrokopter:/dev/ttyUSB0") == ("/dev/ttyUSB0", 57600)
    assert parse_link("mikrokopter:/dev/ttyS1?baud=38400") == ("/dev/ttyS1", 38400)
    assert parse_link("mikrokopter:socket://127.0.0.1:5000") == ("socket://127.0.0.1:5000", 57600)
    with pytest.raises(Exception, match="not a MikroKopter link"):
        parse_link("udpin:0.0.0.0:14550")
    with pytest.raises(Exception, match="baud must be an integer"):
        parse_link("mikrokopter:/dev/x?baud=fast")


class _FakeBoardSide:
    """The FlightCtrl end of a memory pair: parses what the host sends, can answer."""

    def __init__(self, end):
        self.end = end
        self.parser = mk.FrameParser()
        self.frames: list[mk.MkFrame] = []

    def pump(self):
        while data := self.end.read(4096, timeout=0):
            self.frames += self.parser.feed(data)
        return self.frames


def test_board_keepalive_rate_and_silence_on_sim_clock():
    clock = SimClock()
    host, fc = memory_pair()
    board = MikroKopterBoard(host, clock, keepalive_hz=20, silent_timeout_s=0.5, start=False)
    side = _FakeBoardSide(fc)
    assert not board.is_alive()  # nothing heard yet
    board.send_setpoint(AttitudeSetpoint(0.0, 0.0, 0.0, 0.3))
    for _ in range(100):  # 1 s of simulated time in 10 ms steps
        clock.advance(0.01)
        board.service()
    bs = [f for f in side.pump() if f.command == "b"]
    assert 20 <= len(bs) <= 22  # 1 immediate + 20 Hz keep-alive
    ids = [mk.ExternControl.decode(f.payload, mk.ExternLayout.LEGACY).frame_id for f in bs]
    assert 0 not in ids and ids == sorted(ids)  # counter 1, 2, ... never 0
    # the board answers once: alive; then silent for 0.6 s -> not alive
    fc.write(mk.ExternControlAck(ids[-1]).frame().encode())
    board.service()
    assert board.is_alive() and board.stats.acks == 1
    assert 0.0 <= board.stats.last_ack_latency_s <= 0.05  # sent within the last period
    clock.advance(0.6)
    assert not board.is_alive()
    # debug renewal: request and count 'd' frames over 3 s
    board.request_debug(0.1)
    side.frames.clear()
    for _ in range(300):
        clock.advance(0.01)
        board.service()
    ds = [f for f in side.pump() if f.command == "d"]
    assert len(ds) == 3 and all(f.payload[0] == 10 for f in ds)
    board.close()
    last = side.pump()[-2:]
    assert last[0].command == "b" and last[0].payload[10] == 0  # released: Config = 0
    assert last[1].command == "d" and last[1].payload[0] == 0  # debug stream stopped


# ----------------------------------------------------------------------------- sim logic
from gcs.sim_vehicle.flightctrl import (  # noqa: E402
    AirframeSample,
    FlightCtrlSettings,
    FlightCtrlSim,
    Mode,
)


class _Frozen:
    """Airframe stand-in that records commands; 1 m up, still."""

    hover_thrust = 0.45

    def __init__(self, clock):
        self.clock = clock
        self.cmds = []
        self.motors = False
        self.on_ground = False

    def command(self, *a):
        self.cmds.append(a)

    def set_motors(self, on):
        self.motors = on

    def sample(self):
        return AirframeSample(self.clock.now(), 0, 0, 0, 1.0, (0, 0, 0), self.on_ground)


def _frames(data):
    return mk.FrameParser().feed(data)


def test_sim_debug_interval_and_expiry_exact():
    clock = SimClock()
    sim = FlightCtrlSim(_Frozen(clock), clock)
    sim.receive(mk.DebugRequest(5).frame().encode())  # 50 ms
    out = b""
    for _ in range(100):
        out += sim.tick()
        clock.advance(0.01)
    d = [f for f in _frames(out) if f.command == "D"]
    assert len(d) == 20
    # not renewed: the subscription expires 4 s after the request
    out = b""
    for _ in range(400):
        out += sim.tick()
        clock.advance(0.01)
    assert 55 <= len([f for f in _frames(out) if f.command == "D"]) <= 61
    assert sim.tick() == b""


def test_sim_command_timeout_hover_then_land():
    clock = SimClock()
    af = _Frozen(clock)
    sim = FlightCtrlSim(af, clock, settings=FlightCtrlSettings(hover_s=2.0))
    ec = mk.ExternControl(roll=24, gas=100, frame_id=3, config=mk.EC_VALID | mk.EC_GAS_ADD)
    sim.receive(ec.frame(mk.ExternLayout.V2_13).encode())
    replies = _frames(sim.tick())
    assert [(f.command, f.payload[0]) for f in replies] == [("B", 3)]
    assert sim.mode == Mode.EXTERNAL and af.motors
    assert af.cmds[-1][0] == pytest.approx(24 / 242.5, abs=1e-3)
    clock.advance(0.49)
    sim.tick()
    assert sim.mode == Mode.EXTERNAL
    clock.advance(0.02)
    sim.tick()
    assert sim.mode == Mode.HOVER and af.cmds[-1][:3] == (0.0, 0.0, 0.0)
    assert af.cmds[-1][3] == pytest.approx(0.45)
    clock.advance(2.01)
    sim.tick()
    assert sim.mode == Mode.LANDING and af.cmds[-1][3] < 0.45  # sink from 0 to -0.5 m/s
    af.on_ground = True
    sim.tick()
    assert sim.mode == Mode.LANDED and not af.motors
    # a valid command resumes external control
    sim.receive(ec.frame(mk.ExternLayout.V2_13).encode())
    sim.tick()
    assert sim.mode == Mode.EXTERNAL


def test_sim_ignores_invalid_and_answers_version_and_labels():
    clock = SimClock()
    sim = FlightCtrlSim(_Frozen(clock), clock)
    sim.receive(
        mk.ExternControl(roll=50, frame_id=0, config=0).frame(mk.ExternLayout.V2_13).encode()
    )
    sim.receive(b"garbage" + mk.version_request_frame() + mk.AnalogLabelRequest(9).frame().encode())
    sim.receive(mk.MkFrame(2, "v").encode())  # NaviCtrl address: not for us
    out = [mk.decode_message(f) for f in _frames(sim.tick())]
    assert sim.mode == Mode.IDLE
    assert out == [mk.VersionInfo(2, 13, 11, 0, 0), mk.AnalogLabel(9, "Voltage [0.1V]".ljust(16))]
    sim.receive(mk.reset_frame())
    assert sim.reset_count == 1


def test_board_is_a_flightboard_and_redirects_a_navictrl():
    from gcs.types import FlightBoard

    clock = SimClock()
    host, fc = memory_pair()
    board = MikroKopterBoard(host, clock, via_navictrl=True, start=False)
    assert isinstance(board, FlightBoard)
    side = _FakeBoardSide(fc)
    # answer the version request as the FlightCtrl behind the NaviCtrl would
    fc.write(mk.VersionInfo(0, 90, 11, 0, 2).frame().encode())
    v = board.connect(timeout_s=1.0, debug=False)
    assert v.firmware == "0.90c" and board.layout is mk.ExternLayout.LEGACY
    sent = side.pump()
    assert (sent[0].address, sent[0].command, sent[0].payload[:1]) == (2, "u", b"\x00")
    assert sent[1].command == "v"
    board.close()
    raw = b""
    while chunk := fc.read(4096, timeout=0):
        raw += chunk
    assert raw.endswith(mk.NAVICTRL_RETURN_SEQUENCE)

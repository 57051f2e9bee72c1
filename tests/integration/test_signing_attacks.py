"""Attacks on MAVLink 2 signing, from sockets of their own (loopback UDP): a signed simulated
vehicle (in process, real sockets) and a signed ground station refuse replays from fresh ports,
frames signed with another key and forged far-future timestamps, and keep talking to the real
peer afterwards."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from gcs.experiments.launch import free_port_block
from gcs.links import signing as sg
from gcs.links.ground import GroundStation
from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

pytestmark = pytest.mark.timeout(90)

from pymavlink.dialects.v20 import common as mv  # noqa: E402

KEY = bytes(range(7, 39))
OTHER = bytes(range(100, 132))
ARM = mv.MAV_CMD_COMPONENT_ARM_DISARM


def _wait(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


class Attacker:
    """A UDP socket on a fresh port that sends frames to ``dest``."""

    def __init__(self, dest: tuple[str, int]) -> None:
        self.dest = dest
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.dest)

    def close(self) -> None:
        self.sock.close()


def _packer(key: bytes | None, sysid: int = 255, compid: int = 190, ts: int | None = None):
    signer = sg.Signer(key, clock=(lambda: 0.0) if ts is not None else time.time)
    if ts is not None:
        signer.timestamp = ts
    return signer.attach(mv.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def _arm(packer, arm: bool) -> bytes:
    msg = mv.MAVLink_command_long_message(1, 1, ARM, 0, float(arm), 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(packer))


@pytest.fixture(scope="module")
def signed_sim() -> Iterator[tuple[SimServer, int, int]]:
    """One signed simulated vehicle; (server, its UDP port, the ground port it sends to)."""
    base = free_port_block(3)
    world, _ = build_world(1, seed=0)
    cfg = SimConfig(speed=1.0, bind_base_port=base, api_base_port=0, gcs_port=base + 1,
                    signing_keys={1: KEY})  # fmt: skip
    srv = SimServer(world, cfg)
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    try:
        yield srv, base, base + 1
    finally:
        srv.stop()
        th.join(5.0)
        srv.close()


def test_vehicle_refuses_replays_wrong_keys_and_forged_timestamps(signed_sim):
    srv, port, _ = signed_sim
    v = srv.boards.vehicles[0]
    ground = _packer(KEY)
    real = Attacker(("127.0.0.1", port))  # the real ground's socket
    attackers = [Attacker(("127.0.0.1", port)) for _ in range(5)]
    try:
        arm_frame = _arm(ground, True)
        real.send(arm_frame)
        assert _wait(lambda: v.ap.armed), "a signed arm was not obeyed"
        real.send(_arm(ground, False))
        assert _wait(lambda: not v.ap.armed)
        # the captured arm, replayed from 3 fresh ports
        for a in attackers[:3]:
            a.send(arm_frame)
        assert _wait(lambda: v.counters["rx_rejected_replay"] >= 3)
        assert not v.ap.armed
        # another key; a forged far-future timestamp on the real ground's stream
        attackers[3].send(_arm(_packer(OTHER), True))
        far = sg.signing_timestamp() + 10**11
        attackers[4].send(_arm(_packer(OTHER, ts=far), True))
        assert _wait(lambda: v.counters["rx_rejected_bad_signature"] >= 2)
        assert not v.ap.armed
        # unsigned
        attackers[0].send(_arm(mv.MAVLink(None, srcSystem=255, srcComponent=190), True))
        assert _wait(lambda: v.counters["rx_rejected_unsigned"] >= 1)
        assert not v.ap.armed
        # the real ground is not locked out by any of it
        real.send(_arm(ground, True))
        assert _wait(lambda: v.ap.armed)
        real.send(_arm(ground, False))
        assert _wait(lambda: not v.ap.armed)
    finally:
        for a in (real, *attackers):
            a.close()


def test_ground_refuses_forged_future_timestamp_and_replay(signed_sim):
    """A forged HEARTBEAT (wrong key, far-future timestamp) in the vehicle's name does not lock
    the ground out of the vehicle; a captured vehicle frame replayed from a new port is
    dropped; commands keep working."""
    srv, _, gport = signed_sim
    v = srv.boards.vehicles[0]
    with contextlib.ExitStack() as stack:
        gs = stack.enter_context(GroundStation([f"udpin:127.0.0.1:{gport}"], keys={1: KEY}))
        gs.require([1], 15.0)
        # one of the vehicle's signed frames that the ground accepted
        with gs.subscribe(["SYS_STATUS"], [1]) as q:
            _, got = q.get(timeout=10.0)
        captured = bytes(got.get_msgbuf())
        assert captured[2] & sg.IFLAG_SIGNED
        attacker = Attacker(("127.0.0.1", gport))
        stack.callback(attacker.close)
        far = sg.signing_timestamp() + 10**11
        hb = mv.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
        for link_id in (0, 1):
            forged = _packer(OTHER, sysid=1, compid=1, ts=far)
            forged.signing.link_id = link_id
            attacker.send(bytes(hb.pack(forged)))
        attacker.send(captured)  # replay from a new port
        assert _wait(lambda: gs.rejected().get(1, 0) >= 3)
        before = gs.vehicles()[1].messages
        assert _wait(lambda: gs.vehicles()[1].messages > before + 20)  # still hearing it
        r = gs.command([1], ARM, [1], timeout_s=0.5, retries=5)[1]
        assert r.ok, r.message
        assert _wait(lambda: v.ap.armed)
        assert gs.command([1], ARM, [0], timeout_s=0.5, retries=5)[1].ok


@contextlib.contextmanager
def _sim(state_dir, signing_keys=None) -> Iterator[tuple[SimServer, int, int]]:
    base = free_port_block(2)
    world, _ = build_world(1, seed=0)
    cfg = SimConfig(speed=1.0, bind_base_port=base, api_base_port=0, gcs_port=base + 1,
                    state_dir=state_dir, signing_keys=signing_keys or {})  # fmt: skip
    srv = SimServer(world, cfg)
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    try:
        yield srv, base, base + 1
    finally:
        srv.stop()
        th.join(5.0)
        srv.close()


def test_keys_install_on_the_simulator_survives_a_restart(tmp_path):
    """`gcs keys install` against `gcs sim`'s vehicle (SETUP_SIGNING): confirmed by a signed
    heartbeat, the key kept in the state folder (0600); after a restart on that folder (no
    keys given) the vehicle signs with it and refuses unsigned commands."""
    import os
    import stat
    import subprocess
    import sys

    keys, state = tmp_path / "keys", tmp_path / "state"
    sg.KeyStore(keys).generate(1)
    key = sg.KeyStore(keys).get(1)
    env = {**os.environ, "COLUMNS": "200"}
    with _sim(state) as (srv, _port, gport):
        p = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "keys", "install", "--connect",
             f"udpin:127.0.0.1:{gport}", "--sysid", "1", "--keys", str(keys), "--wait", "10"],
            capture_output=True, text=True, timeout=60, env=env,
        )  # fmt: skip
        assert p.returncode == 0, p.stderr
        assert "vehicle 1: signing key installed and confirmed" in p.stdout
        assert srv.boards.vehicles[0].keys.key == key
    [kf] = state.glob("*.signing.key")
    assert kf.read_bytes() == key and stat.S_IMODE(kf.stat().st_mode) == 0o600
    with _sim(state) as (srv, port, gport):
        v = srv.boards.vehicles[0]
        assert v.signing and v.keys.key == key
        spy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            spy.bind(("127.0.0.1", gport))
            spy.settimeout(10.0)
            frame, _ = spy.recvfrom(2048)
            assert sg.Signer(key).check(frame, 1, 1)  # signed with the installed key
            plain = mv.MAVLink(None, srcSystem=255, srcComponent=190)
            spy.sendto(_arm(plain, True), ("127.0.0.1", port))
            assert _wait(lambda: v.counters["rx_rejected_unsigned"] >= 1)
            spy.sendto(_arm(_packer(key), True), ("127.0.0.1", port))
            assert _wait(lambda: v.ap.armed)
        finally:
            spy.close()


def test_signed_onboard_refuses_unsigned_commands_and_takes_a_new_key(tmp_path):
    """The onboard process's ground link (component 191) with the vehicle's key: it signs what
    it sends; unsigned PARAM_SET / DO_FOLLOW / NAV_LAND / SETUP_SIGNING from another socket do
    nothing; signed ones are obeyed; a signed SETUP_SIGNING installs a new key, kept on disk
    and handed on (to the MAVLink board)."""
    from gcs.clock import SimClock
    from gcs.experiments.launch import free_port
    from gcs.onboard.relay import COMPID, GroundRelay
    from gcs.onboard.targets import OdometryHover, TargetManager

    port = free_port()
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", port))
    ground.settimeout(5.0)
    keys = sg.VehicleKey(7, COMPID, KEY, stored=tmp_path / "ob.signing.key")
    handed: list[bytes | None] = []
    tm = TargetManager(OdometryHover())
    relay = GroundRelay(f"udpout:127.0.0.1:{port}", 7, SimClock(), None, tm, keys=keys,
                        on_key=handed.append)  # fmt: skip
    attacker = None
    try:
        relay.statustext("hello")
        frame, addr = ground.recvfrom(2048)
        assert sg.Signer(KEY).check(frame, 7, COMPID)  # signed with the vehicle's key
        attacker = Attacker(addr)
        plain = mv.MAVLink(None, srcSystem=255, srcComponent=190)
        unsigned = [
            mv.MAVLink_param_set_message(7, COMPID, b"FOLL_PAT_ID", 3.0, 9),
            mv.MAVLink_command_long_message(7, COMPID, 32, 0, 1, 0, 0, 0, 0, 0, 0),
            mv.MAVLink_command_long_message(7, COMPID, 21, 0, 0, 0, 0, 0, 0, 0, 0),
            sg.setup_signing_message(mv, 7, OTHER),
        ]
        for m in unsigned:
            attacker.send(bytes(m.pack(plain)))
        assert _wait(lambda: (relay.poll(), keys.signer.rejected["unsigned"])[1] >= 4)
        assert not relay.land_requested and isinstance(tm.target, OdometryHover)
        assert tm.params["FOLL_PAT_ID"] != 3.0 and keys.key == KEY
        # the same, signed with another key: refused too
        for m in unsigned:
            attacker.send(bytes(m.pack(_packer(OTHER))))
        assert _wait(lambda: (relay.poll(), keys.signer.rejected["bad_signature"])[1] >= 4)
        assert not relay.land_requested and keys.key == KEY
        # signed with the key: obeyed
        signed = _packer(KEY)
        ground.sendto(bytes(unsigned[2].pack(signed)), addr)
        assert _wait(lambda: (relay.poll(), relay.land_requested)[1])
        ground.sendto(bytes(sg.setup_signing_message(mv, 7, OTHER).pack(signed)), addr)
        assert _wait(lambda: (relay.poll(), keys.key == OTHER)[1])
        assert handed == [OTHER] and (tmp_path / "ob.signing.key").read_bytes() == OTHER
        assert sg.VehicleKey(7, COMPID, KEY, stored=tmp_path / "ob.signing.key").key == OTHER
    finally:
        relay.close()
        ground.close()
        if attacker is not None:
            attacker.close()


def test_onboard_board_commands_a_signed_autopilot(signed_sim):
    """MavlinkBoard (the onboard process's link to its autopilot) with the vehicle's key: the
    acknowledged OFFBOARD + arm start of a companion computer works on a signed vehicle; with
    another key nothing is acknowledged."""
    from gcs.errors import LinkError
    from gcs.links.mavlink import MavlinkBoard

    srv, port, _ = signed_sim
    v = srv.boards.vehicles[0]
    board = MavlinkBoard(f"udpout:127.0.0.1:{port}", 1, signing_key=KEY, source_system=1,
                         source_component=191, heartbeat_hz=5.0)  # fmt: skip
    try:
        board.start_offboard(timeout_s=10.0)
        assert _wait(lambda: v.ap.armed)
        assert board.telemetry() is not None
        board.command(ARM, 0.0)
        assert _wait(lambda: not v.ap.armed)
    finally:
        board.close()
    wrong = MavlinkBoard(f"udpout:127.0.0.1:{port}", 1, signing_key=OTHER, source_system=1,
                         source_component=191, heartbeat_hz=5.0)  # fmt: skip
    try:
        with pytest.raises(LinkError):
            wrong.start_offboard(timeout_s=1.0)
        assert not v.ap.armed
    finally:
        wrong.close()


def test_keys_install_keys_autopilot_and_onboard_together(tmp_path):
    """SETUP_SIGNING from the ground reaches the simulated autopilot and the onboard process's
    ground link (component 191, its own socket); install_key returns once both sent a heartbeat
    signed with the new key; both keep it on disk; signed commands then reach the onboard and
    unsigned ones no longer do."""
    from gcs.clock import WallClock
    from gcs.onboard.failsafe import Mode
    from gcs.onboard.relay import COMPID, GroundRelay
    from gcs.onboard.targets import OdometryHover, TargetManager

    key = bytes(range(50, 82))
    with _sim(tmp_path / "state") as (srv, _port, gport):
        gs = GroundStation([f"udpin:127.0.0.1:{gport}"], keys={1: key}, accept_unsigned=[1])
        obkeys = sg.VehicleKey(1, COMPID, None, stored=tmp_path / "ob" / "mav1.signing.key")
        relay = GroundRelay(f"udpout:127.0.0.1:{gport}", 1, WallClock(), None,
                            TargetManager(OdometryHover()), keys=obkeys)  # fmt: skip
        stop = threading.Event()

        def onboard() -> None:
            while not stop.is_set():
                relay.heartbeat(Mode.TRACK)
                relay.poll()
                stop.wait(0.02)

        th = threading.Thread(target=onboard, daemon=True)
        try:
            gs.start()
            th.start()

            def heard() -> set[int]:
                st = gs.vehicles().get(1)
                return set(st.components) if st is not None else set()

            assert _wait(lambda: {1, COMPID} <= heard(), 15)
            gs.install_key(1, key, timeout_s=1.0, retries=3)
            assert obkeys.key == key and srv.boards.vehicles[0].keys.key == key
            assert (tmp_path / "ob" / "mav1.signing.key").read_bytes() == key
            assert list((tmp_path / "state").glob("*.signing.key"))
            r = gs.command([1], 21, [0] * 7, target_component=COMPID, timeout_s=0.5, retries=5)
            assert r[1].ok and _wait(lambda: relay.land_requested)
            relay.land_requested = False
            before = obkeys.signer.rejected["unsigned"]
            plain = mv.MAVLink(None, srcSystem=255, srcComponent=190)
            land = mv.MAVLink_command_long_message(1, COMPID, 21, 0, 0, 0, 0, 0, 0, 0, 0)
            a = Attacker(relay.endpoint.link.sock.getsockname())
            try:
                a.send(bytes(land.pack(plain)))
                assert _wait(lambda: obkeys.signer.rejected["unsigned"] > before)
                assert not relay.land_requested
            finally:
                a.close()
        finally:
            stop.set()
            th.join(2.0)
            relay.close()
            gs.close()


def test_keys_install_names_a_component_that_did_not_take_the_key(tmp_path):
    """An onboard computer without signing (it ignores SETUP_SIGNING): the autopilot's signed
    heartbeat alone does not confirm the install; the error names component 191."""
    from gcs.clock import WallClock
    from gcs.errors import LinkError
    from gcs.onboard.failsafe import Mode
    from gcs.onboard.relay import COMPID, GroundRelay
    from gcs.onboard.targets import OdometryHover, TargetManager

    key = bytes(range(60, 92))
    with _sim(None) as (srv, _port, gport):
        gs = GroundStation([f"udpin:127.0.0.1:{gport}"], keys={1: key}, accept_unsigned=[1])
        relay = GroundRelay(f"udpout:127.0.0.1:{gport}", 1, WallClock(), None,
                            TargetManager(OdometryHover()))  # fmt: skip
        stop = threading.Event()

        def onboard() -> None:
            while not stop.is_set():
                relay.heartbeat(Mode.TRACK)
                relay.poll()
                stop.wait(0.02)

        th = threading.Thread(target=onboard, daemon=True)
        try:
            gs.start()
            th.start()

            def heard() -> set[int]:
                st = gs.vehicles().get(1)
                return set(st.components) if st is not None else set()

            assert _wait(lambda: {1, COMPID} <= heard(), 15)
            with pytest.raises(LinkError, match=r"from component 191 after 2 SETUP_SIGNING"):
                gs.install_key(1, key, timeout_s=1.2, retries=1)
            assert srv.boards.vehicles[0].keys.key == key  # the autopilot took it
            assert gs.vehicles()[1].signed  # and the ground follows it
        finally:
            stop.set()
            th.join(2.0)
            relay.close()
            gs.close()

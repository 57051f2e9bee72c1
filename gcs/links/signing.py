"""MAVLink 2 message signing: per-vehicle secret keys, their storage, signing and verification.

A key is 32 random bytes (the MAVLink 2 ``secret_key``).  The ground station keeps one key per
vehicle system id in a key folder, one file per vehicle, ``<folder>/<sysid>.key``, holding the
32 raw bytes (files holding 64 hexadecimal digits are read too).  Files are created with mode
0600 inside a 0700 folder, and a key file readable by group or others is refused, as ssh does.

The folder is ``$GCS_KEYS_DIR`` if set, else ``$XDG_CONFIG_HOME/gcs/keys`` (``~/.config/gcs/keys``).

Signing and verification follow the MAVLink 2 signing spec (mavlink.io, "Message Signing"):

* a :class:`Signer` is one endpoint's signing state for one key: the outgoing link id and
  timestamp, and the accepted *streams*, keyed by (link id, system id, component id) of the
  sender — never by its address, so a frame replayed from any address or port is a replay;
* :meth:`Signer.attach` puts it into pymavlink ``MAVLink`` objects: pymavlink frames, packs
  and signs (``msg.pack(mav)``), parses and calls the signer's :meth:`Signer.check` for every
  signed frame, and applies the unsigned-frame policy (``allow_unsigned_callback``).  One
  signer shared by the parsers of all peers of a link is what keys streams by sender, not by
  address;
* :meth:`Signer.check` checks the 48-bit signature (SHA-256 of key, header, payload, CRC, link
  id and timestamp) *before* it looks at or records the timestamp (pymavlink's own
  ``check_signature`` records the stream timestamp first, so one forged frame with a far-future
  timestamp would lock the real sender out); then a known stream's timestamp must grow, and a
  new stream's must be at most :data:`NEW_STREAM_WINDOW` behind the local timestamp;
* the local timestamp is at least the wall clock, grows by one per frame sent, and follows
  the newest accepted frame (the spec's timestamp rules).

Timestamps are MAVLink's: units of 10 µs since 2015-01-01 00:00:00 UTC.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20.common import MAVLinkSigning

from gcs.errors import DataError, UsageError

KEY_LEN = 32
"""Bytes in a MAVLink 2 signing secret."""
EPOCH_2015_S = 1420070400
"""Unix time of the MAVLink signing epoch, 2015-01-01T00:00:00Z [s]."""
IFLAG_SIGNED = 0x01
"""MAVLINK_IFLAG_SIGNED: the incompat-flags bit of a signed MAVLink 2 frame."""
SIGNATURE_LEN = 13
"""Bytes of the signature block: link id (1), timestamp (6), signature (6)."""
NEW_STREAM_WINDOW = 6_000_000
"""A new stream's first timestamp may be this far behind the local one (1 minute, 10 µs units)."""
RADIO_STATUS_ID = 109
"""MAVLINK_MSG_ID_RADIO_STATUS: the one message a radio injects unsigned (spec: accepted)."""


def signing_timestamp(unix_time_s: float | None = None) -> int:
    """MAVLink signing timestamp (10 µs units since 2015-01-01 UTC) for a Unix time [s]."""
    t = time.time() if unix_time_s is None else unix_time_s
    return max(0, int((t - EPOCH_2015_S) * 100_000))


def default_keys_dir() -> Path:
    """``$GCS_KEYS_DIR``, else ``$XDG_CONFIG_HOME/gcs/keys`` (default ``~/.config/gcs/keys``)."""
    env = os.environ.get("GCS_KEYS_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "gcs" / "keys"


def generate_key() -> bytes:
    """32 bytes from the operating system's CSPRNG."""
    return secrets.token_bytes(KEY_LEN)


def write_key(path: str | Path, key: bytes, *, overwrite: bool = False) -> Path:
    """Write ``key`` to ``path`` with mode 0600 (folder created 0700); never follows a race.

    Raises UsageError if the file exists and ``overwrite`` is false.
    """
    if len(key) != KEY_LEN:
        raise DataError(f"{path}: a signing key must be {KEY_LEN} bytes, got {len(key)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    if path.exists() and not overwrite:
        raise UsageError(f"{path}: key exists (use --force to replace it)")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)  # regardless of umask
        os.write(fd, key)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path


def read_key(path: str | Path) -> bytes:
    """Read a key file (32 raw bytes or 64 hex digits); refuse one others can read."""
    path = Path(path)
    from gcs.inputs import read_bytes

    data = read_bytes(path, "key")  # a regular file of at most 4 KiB: InputError names it
    try:
        st = path.stat()
    except OSError as e:
        raise DataError(f"{path}: cannot read key: {e.strerror}") from None
    if stat.S_IMODE(st.st_mode) & 0o077:
        raise DataError(
            f"{path}: key file permissions {stat.S_IMODE(st.st_mode):04o} are too open "
            f"(run: chmod 600 {path})"
        )
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    raise DataError(
        f"{path}: not a signing key (expected {KEY_LEN} bytes or {2 * KEY_LEN} hex digits, "
        f"got {len(data)} bytes)"
    )


class KeyStore:
    """Per-vehicle keys in one folder: ``<dir>/<sysid>.key``."""

    def __init__(self, directory: str | Path | None = None):
        self.dir = Path(directory) if directory is not None else default_keys_dir()

    def path_for(self, sysid: int) -> Path:
        return self.dir / f"{int(sysid)}.key"

    def get(self, sysid: int) -> bytes | None:
        """The vehicle's key, or None if none is stored."""
        p = self.path_for(sysid)
        if not p.exists():
            return None
        return read_key(p)

    def generate(self, sysid: int, *, overwrite: bool = False) -> Path:
        if not 1 <= sysid <= 255:
            raise UsageError(f"sysid must be in 1..255, got {sysid}")
        return write_key(self.path_for(sysid), generate_key(), overwrite=overwrite)

    def sysids(self) -> list[int]:
        """System ids that have a key file."""
        if not self.dir.is_dir():
            return []
        out = []
        for p in self.dir.glob("*.key"):
            if p.stem.isdigit():
                out.append(int(p.stem))
        return sorted(out)

    def all(self) -> dict[int, bytes]:
        return {s: k for s in self.sysids() if (k := self.get(s)) is not None}


class Signer(MAVLinkSigning):
    """One endpoint's MAVLink 2 signing state for one key (module docstring).

    ``key``: the 32-byte secret (None: not signing; every frame is accepted as pymavlink
    accepts it).  ``link_id``: the link id put into the frames sent.  ``clock``: Unix time [s]
    (the local timestamp never falls behind it).  ``accept_unsigned``: message ids accepted
    without a (valid) signature (default RADIO_STATUS only, as the spec suggests).

    Counters: ``accepted`` signed frames, and the rejected ones by reason in ``rejected``
    (``bad_signature``, ``replay`` = a known stream's old timestamp, ``stale`` = a new stream
    older than the window, ``unsigned``).
    """

    def __init__(
        self,
        key: bytes | None,
        *,
        link_id: int = 0,
        clock: Callable[[], float] = time.time,
        accept_unsigned: Iterable[int] = (RADIO_STATUS_ID,),
    ) -> None:
        self._ts = 0
        self._clock = clock
        super().__init__()
        self.accept_unsigned = frozenset(accept_unsigned)
        self.accepted = 0
        self._failed = False
        self.rejected = {"bad_signature": 0, "replay": 0, "stale": 0, "unsigned": 0}
        self.link_id = link_id & 0xFF
        self.allow_unsigned_callback = self._allow_unsigned
        self.set_key(key)

    # pymavlink reads ``timestamp`` when it signs (then adds 1) and when a new stream appears
    @property  # type: ignore[override]
    def timestamp(self) -> int:
        """The local timestamp: at least the wall clock's (10 µs units since 2015)."""
        return max(self._ts, signing_timestamp(self._clock()))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._ts = max(self._ts, int(value))

    def set_key(self, key: bytes | None) -> None:
        """Sign with (and require) ``key`` from now on; None switches signing off.  A new key
        forgets the streams seen under the old one."""
        if key is not None and len(key) != KEY_LEN:
            raise DataError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
        self.secret_key = None if key is None else bytes(key)
        self.sign_outgoing = key is not None
        self.stream_timestamps = {}

    @property
    def key(self) -> bytes | None:
        return self.secret_key

    def attach(self, mav: Any) -> Any:
        """Make pymavlink ``MAVLink`` object ``mav`` sign with, and check against, this signer
        (shared state: any number of parsers and packers may use one signer).  Returns it."""
        mav.signing = self
        mav.check_signature = self.check
        return mav

    def _allow_unsigned(self, _mav: Any, msgid: int) -> bool:
        # pymavlink asks for unsigned frames and for signed ones that failed check()
        ok = msgid in self.accept_unsigned
        if not ok and not self._failed:
            self.rejected["unsigned"] += 1
        self._failed = False
        return ok

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] += 1
        self._failed = True
        return False

    def check(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> bool:
        """Is the signed frame ``msgbuf`` (complete, signature block at its end) from
        ``(src_system, src_component)`` good?  Records its stream's timestamp only if so."""
        self._failed = False
        key = self.secret_key
        if key is None or len(msgbuf) < SIGNATURE_LEN + 12:
            return self._reject("bad_signature")
        want = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(want, bytes(msgbuf[-6:])):
            return self._reject("bad_signature")
        link_id = msgbuf[-SIGNATURE_LEN]
        ts = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = self.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            return self._reject("replay")
        if last is None and ts + NEW_STREAM_WINDOW < self.timestamp:
            return self._reject("stale")
        self.stream_timestamps[stream] = ts
        self.timestamp = ts  # the setter keeps the larger
        self.accepted += 1
        return True

    def verify(self, msg: Any) -> bool:
        """:meth:`check` for a message pymavlink parsed without a key (False if unsigned)."""
        if not is_signed(msg):
            return False
        hdr = msg._header
        return self.check(bytes(msg.get_msgbuf()), hdr.srcSystem, hdr.srcComponent)


def make_packer(
    mavlink: Any,
    src_system: int,
    src_component: int,
    key: bytes | None = None,
    link_id: int = 0,
) -> Any:
    """A pymavlink ``MAVLink`` object for packing (and checking) one peer's traffic.

    ``mavlink`` is a pymavlink dialect module (MAVLink 2).  With ``key`` set, every message
    packed with it is signed (link id ``link_id``, timestamp from the wall clock).
    """
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    if key is not None:
        Signer(key, link_id=link_id).attach(mav)
    return mav


def is_signed(msg: Any) -> bool:
    """True if a parsed message arrived as a signed MAVLink 2 frame."""
    hdr = getattr(msg, "_header", None)
    return bool(hdr is not None and hdr.incompat_flags & IFLAG_SIGNED)


def check_signed(checker: Any, msg: Any) -> bool:
    """Does ``msg`` carry a valid signature for the key held by ``checker`` (a
    :class:`Signer`, or a ``MAVLink`` object from :func:`make_packer`)?

    Unsigned frames, wrong signatures and replayed (old) timestamps all give False.
    """
    signer = checker if isinstance(checker, Signer) else checker.signing
    return isinstance(signer, Signer) and signer.verify(msg)


def setup_signing_message(mavlink: Any, target_system: int, key: bytes, target_component: int = 0):
    """The SETUP_SIGNING message that installs ``key`` on a vehicle (timestamp = now)."""
    if len(key) != KEY_LEN:
        raise DataError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    return mavlink.MAVLink_setup_signing_message(
        target_system, target_component, list(key), signing_timestamp()
    )


def is_zero_key(key: bytes) -> bool:
    """An all-zero SETUP_SIGNING key: switch signing off (as ArduPilot and PX4 do)."""
    return not any(key)


class VehicleKey:
    """The vehicle side of signing for one component: its :class:`Signer` and SETUP_SIGNING.

    ``stored``: the file that keeps an installed key across restarts (None: not kept); a key
    found there at start wins over ``key`` (the configured one), as the vehicle's stored
    parameters win over its configuration.  A SETUP_SIGNING for this system and component
    (or component 0) installs its key: accepted unsigned while the component has no key, and
    only signed with the current key once it has one (the signer's parsers drop anything
    else before it gets here); an all-zero key switches signing off and forgets the stored
    one.  The spec's ``initial_timestamp`` raises the local timestamp.
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        key: bytes | None = None,
        *,
        stored: str | Path | None = None,
        link_id: int = 0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.sysid, self.compid = sysid, compid
        self.stored = Path(stored) if stored is not None else None
        if self.stored is not None and self.stored.exists():
            key = read_key(self.stored)
        self.signer = Signer(key, link_id=link_id, clock=clock)
        self.installs = 0

    @property
    def key(self) -> bytes | None:
        return self.signer.secret_key

    def handle_setup(self, msg: Any) -> bool:
        """Act on a parsed SETUP_SIGNING; True if it was for this component (and applied)."""
        if msg.target_system != self.sysid or msg.target_component not in (0, self.compid):
            return False
        key = bytes(msg.secret_key)
        if len(key) != KEY_LEN:
            return False
        if is_zero_key(key):
            self.signer.set_key(None)
            if self.stored is not None:
                self.stored.unlink(missing_ok=True)
        else:
            self.signer.set_key(key)
            self.signer.timestamp = int(msg.initial_timestamp)
            if self.stored is not None:
                write_key(self.stored, key, overwrite=True)
        self.installs += 1
        return True

"""Byte transports: serial ports and pyserial URLs, ptys, and an in-memory pair for tests.

Endpoints are written as pyserial understands them (docs/ARCHITECTURE.md, "Endpoints are URLs"):

- a device path: ``/dev/ttyUSB0``, ``/dev/ttyACM0``, a pty slave such as ``/dev/pts/7``;
- ``socket://host:port`` (raw TCP), ``rfc2217://host:port``;
- ``loop://`` (everything written is read back; for tests).

MAVLink endpoints are pymavlink connection strings, parsed by :func:`parse_mavlink_url` and
opened by :func:`open_link` as a :class:`PacketLink` (datagrams with their source address, or
a byte stream): ``udpin:HOST:PORT`` (``udp:`` is the same), ``udpout:HOST:PORT``,
``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial device ``/dev/ttyUSB0[,BAUD]`` or
``serial:/dev/ttyUSB0:BAUD``.

Every failure raises :class:`gcs.errors.LinkError` with the URL in the message.  Reads take a
timeout in seconds and return what arrived (possibly ``b""``); they never block forever.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections import deque
from typing import Any, Protocol, runtime_checkable

from gcs.errors import LinkError, UsageError


@runtime_checkable
class ByteTransport(Protocol):
    """What protocol code needs from a link: bytes in, bytes out, close."""

    url: str

    def read(self, max_bytes: int = 4096, timeout: float | None = None) -> bytes:
        """Up to ``max_bytes``: returns as soon as some bytes are there, or ``b""`` after
        ``timeout`` seconds (None: the transport's default)."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class SerialTransport:
    """A pyserial port (``serial.serial_for_url``) with LinkError messages naming the URL.

    baudrate: bits/s (ignored by ``socket://`` and ptys).  timeout: default read timeout [s].
    write_timeout: [s] before a blocked write raises.
    """

    def __init__(
        self,
        url: str,
        baudrate: int = 57600,
        timeout: float = 0.1,
        write_timeout: float = 1.0,
    ) -> None:
        import serial  # pyserial

        self.url = url
        self.timeout = float(timeout)
        self._lock = threading.Lock()
        try:
            self._port = serial.serial_for_url(
                url,
                baudrate=baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=self.timeout,
                write_timeout=write_timeout,
            )
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(f"{url}: cannot open: {_reason(e)}") from e
        self._closed = False

    def read(self, max_bytes: int = 4096, timeout: float | None = None) -> bytes:
        import serial

        if self._closed:
            raise LinkError(f"{self.url}: read on a closed link")
        t = self.timeout if timeout is None else max(0.0, float(timeout))
        try:
            if self._port.timeout != t:
                self._port.timeout = t
            first = self._port.read(1)
            if not first:
                return b""
            waiting = self._port.in_waiting
            rest = (
                self._port.read(min(waiting, max_bytes - 1)) if waiting and max_bytes > 1 else b""
            )
            return first + rest
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"{self.url}: read failed: {_reason(e)}") from e

    def write(self, data: bytes) -> None:
        import serial

        if self._closed:
            raise LinkError(f"{self.url}: write on a closed link")
        try:
            with self._lock:
                self._port.write(bytes(data))
        except serial.SerialTimeoutException as e:
            raise LinkError(f"{self.url}: write timed out") from e
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"{self.url}: write failed: {_reason(e)}") from e

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            with contextlib.suppress(Exception):  # closing a dead port must not raise
                self._port.close()

    def __enter__(self) -> SerialTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _reason(e: BaseException) -> str:
    msg = str(e) or type(e).__name__
    # pyserial wraps errno messages as "[Errno 2] could not open port ...: [Errno 2] ..."
    return msg.splitlines()[0]


def open_transport(url: str, baudrate: int = 57600, timeout: float = 0.1) -> SerialTransport:
    """Open ``url`` (device path, ``socket://``, ``loop://``, pty path) as a byte transport."""
    if not url:
        raise LinkError("empty link URL")
    return SerialTransport(url, baudrate=baudrate, timeout=timeout)


class MemoryTransport:
    """One end of an in-memory byte pipe (see :func:`memory_pair`); thread-safe.

    Reads wait on a condition variable (real time, bounded by the timeout) -- this is I/O
    waiting, not a control-loop sleep.
    """

    def __init__(self, url: str, timeout: float = 0.1) -> None:
        self.url = url
        self.timeout = timeout
        self._rx: deque[bytes] = deque()
        self._cond = threading.Condition()
        self.peer: MemoryTransport | None = None
        self.closed = False

    def _deliver(self, data: bytes) -> None:
        with self._cond:
            self._rx.append(data)
            self._cond.notify_all()

    def read(self, max_bytes: int = 4096, timeout: float | None = None) -> bytes:
        t = self.timeout if timeout is None else max(0.0, float(timeout))
        deadline = time.monotonic() + t
        with self._cond:
            while not self._rx:
                if self.closed:
                    raise LinkError(f"{self.url}: read on a closed link")
                left = deadline - time.monotonic()
                if left <= 0:
                    return b""
                self._cond.wait(left)
            out = bytearray()
            while self._rx and len(out) < max_bytes:
                chunk = self._rx.popleft()
                take = max_bytes - len(out)
                out += chunk[:take]
                if len(chunk) > take:
                    self._rx.appendleft(chunk[take:])
            return bytes(out)

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError(f"{self.url}: write on a closed link")
        if self.peer is not None and not self.peer.closed and data:
            self.peer._deliver(bytes(data))

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


def memory_pair(name: str = "mem") -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory transports (``mem://name/a`` <-> ``mem://name/b``)."""
    a = MemoryTransport(f"mem://{name}/a")
    b = MemoryTransport(f"mem://{name}/b")
    a.peer, b.peer = b, a
    return a, b


# ---------------------------------------------------------------- MAVLink packet links


def parse_mavlink_url(url: str) -> tuple[str, str, int, int]:
    """Split a connection string into (kind, host-or-device, port, baud).

    Kinds: ``udpin`` (``udp:`` is the same), ``udpout``, ``tcp``, ``tcpin``, ``serial``.
    Serial: ``/dev/ttyUSB0``, ``/dev/ttyUSB0,57600``, ``serial:/dev/ttyUSB0:57600``.
    """
    u = url.strip()
    if not u:
        raise UsageError("empty connection URL")
    scheme, sep, rest = u.partition(":")
    scheme = scheme.lower().rstrip("/")
    if sep and scheme in {"udp", "udpin", "udpout", "tcp", "tcpin"}:
        rest = rest.lstrip("/")
        host, sep2, port_s = rest.rpartition(":")
        if not sep2 or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
            raise UsageError(f"{url}: expected {scheme}:HOST:PORT")
        kind = "udpin" if scheme == "udp" else scheme
        return kind, host, int(port_s), 0
    if scheme == "serial" and sep:
        dev, _, baud = rest.rpartition(":")
        if not dev or not baud.isdigit():
            dev, baud = rest, "57600"
        return "serial", dev, 0, int(baud)
    if u.startswith(("/", "COM", "com")) or os.path.exists(u.split(",")[0]):
        dev, _, baud = u.partition(",")
        if baud and not baud.isdigit():
            raise UsageError(f"{url}: baud rate must be a number")
        return "serial", dev, 0, int(baud or 57600)
    raise UsageError(
        f"{url}: unknown connection string (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:HOST:PORT or a serial device[,BAUD])"
    )


class PacketLink:
    """A byte link: datagrams with a source address (UDP) or a byte stream (addr None)."""

    url: str
    default_dest: Any = None

    def fileno(self) -> int:
        raise NotImplementedError

    def recv(self) -> list[tuple[bytes, Any]]:
        raise NotImplementedError

    def send(self, buf: bytes, addr: Any = None) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class UdpLink(PacketLink):
    def __init__(self, url: str, kind: str, host: str, port: int):
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            if kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((host, port))
            else:
                self.default_dest = (socket.gethostbyname(host), port)
                self.sock.bind(("0.0.0.0", 0))
        except OSError as e:
            self.sock.close()
            raise LinkError(f"{url}: cannot open: {e.strerror}") from None
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self) -> list[tuple[bytes, Any]]:
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP port unreachable from a previous send
                continue
            except OSError:
                break
            out.append((data, addr))
        return out

    def send(self, buf: bytes, addr: Any = None) -> None:
        dest = addr or self.default_dest
        if dest is None:
            return
        with contextlib.suppress(OSError):  # unreachable peer: the retry logic reports it
            self.sock.sendto(buf, dest)

    def close(self) -> None:
        self.sock.close()


class StreamLink(PacketLink):
    """TCP or serial through pymavlink's mavutil (raw bytes; we parse them ourselves)."""

    def __init__(self, url: str, kind: str, host: str, port: int, baud: int):
        from pymavlink import mavutil

        self.url = url
        self.default_dest = "stream"
        try:
            if kind == "serial":
                self.conn = mavutil.mavserial(host, baud=baud, autoreconnect=False)
            elif kind == "tcp":
                self.conn = mavutil.mavtcp(f"{host}:{port}", autoreconnect=False, retries=1)
            else:
                self.conn = mavutil.mavtcpin(f"{host}:{port}")
        except Exception as e:  # mavutil raises assorted types (SerialException, OSError)
            raise LinkError(f"{url}: cannot open: {e}") from None

    def fileno(self) -> int:
        return self.conn.fd if self.conn.fd is not None else self.conn.port.fileno()

    def recv(self) -> list[tuple[bytes, Any]]:
        try:
            data = self.conn.recv(4096)
        except Exception:
            return []
        return [(bytes(data), None)] if data else []

    def send(self, buf: bytes, addr: Any = None) -> None:
        with contextlib.suppress(Exception):
            self.conn.write(buf)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()


def open_link(url: str) -> PacketLink:
    kind, host, port, baud = parse_mavlink_url(url)
    if kind in {"udpin", "udpout"}:
        return UdpLink(url, kind, host, port)
    return StreamLink(url, kind, host, port, baud)

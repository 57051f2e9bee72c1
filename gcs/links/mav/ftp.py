"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) for a vehicle without files: every request is NAKed.

MAVProxy first asks for ``@PARAM/param.pck`` over MAVFTP and waits ~11 s for an answer before it
falls back to PARAM_REQUEST_LIST; a NAK makes it fall back at once.  A NAK (opcode 129) has size
1 and ``data[0]`` = the error: FileNotFound (10) for the opcodes that name a file (open for
reading or writing, create, write, remove, burst read), UnknownCommand (7) for the rest;
``req_opcode`` echoes the request's opcode and the sequence number is the request's plus one.
"""

from __future__ import annotations

import struct

NAK = 129
PAYLOAD_LEN = 251
HEADER_LEN = 12
_FILE_OPS = frozenset({4, 6, 7, 8, 11, 15})  # OpenFileRO, Create, Write, Remove, OpenFileWO, Burst
ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 7, 10


def nak_reply(request: bytes) -> bytes | None:
    """The 251-byte FTP payload answering ``request`` with a NAK; None if it is too short."""
    if len(request) < HEADER_LEN:
        return None
    seq = struct.unpack_from("<H", request, 0)[0]
    session, opcode = request[2], request[3]
    err = ERR_FILE_NOT_FOUND if opcode in _FILE_OPS else ERR_UNKNOWN_COMMAND
    payload = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, NAK, 1, opcode, 0, 0, 0)
    return payload + bytes([err]) + bytes(PAYLOAD_LEN - HEADER_LEN - 1)

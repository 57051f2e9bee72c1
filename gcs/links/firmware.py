"""Firmware files for the boards' bootloaders: Intel HEX (MikroKopter) and ``.px4`` (PX4 bootloader).

Every reader validates the whole file before anything talks to a board, so a corrupt, truncated,
foreign or oversized file is refused with a :class:`~gcs.errors.DataError` naming the file and the
reason *before* a bootloader is asked to erase.

Formats (verified against public sources; no code copied):

* **Intel HEX** is parsed by the ``intelhex`` library.  ``intelhex`` accepts a file that simply
  stops after a complete data record; we additionally require exactly one end-of-file record
  (type 01) as the last record, so a file cut at a line boundary is reported as truncated.  The
  image is the span ``[min address, max address]``; gaps are filled with ``0xFF`` (erased flash).
* **``.px4``** is the JSON object written by PX4's ``px_mkfw.py`` and read by its
  ``Tools/px_uploader.py`` (PX4/PX4-Flow, PX4/PX4-Autopilot): ``image`` holds the firmware binary,
  zlib-compressed and then base64-encoded; ``image_size`` is its uncompressed length in bytes;
  ``board_id`` is the board type the bootloader must report; ``board_revision`` is informational.
  Optional fields we read when present: ``magic`` (one of :data:`KNOWN_MAGICS`; the PX4Flow's
  prototype file uses ``FLOWv1``, not ``PX4FWv1``), ``image_maxsize``,
  ``version``, ``description``, ``summary``, ``git_identity``, ``build_time``.
  Like ``px_uploader.py`` we pad the image to a multiple of 4 bytes with ``0xFF`` (the bootloader
  programs 32-bit words).

MikroKopter HEX files carry no board identification, so :func:`mk_device_hint` reads the board
and processor from the file *name* the way MikroKopter names its releases (``Flight-Ctrl_MEGA644p_
V2_08.hex``, ``BL-Ctrl_V2_0_MEGA8.hex``) — our choice; the bootloader's device code is the real check.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from gcs.errors import DataError

PX4_MAGIC = "PX4FWv1"
"""``magic`` written by PX4's ``px_mkfw.py`` (and by :func:`write_px4`)."""

KNOWN_MAGICS = frozenset({PX4_MAGIC, "FLOWv1", "APJFWv1"})
"""Accepted values of the optional ``magic`` field: PX4 firmware, the PX4Flow's own image
(``Images/px4flow-v2.prototype`` in PX4/PX4-Flow says ``FLOWv1``), ArduPilot's ``.apj`` (same
JSON layout, same bootloader)."""

MAX_FILE_BYTES = 64 * 1024 * 1024
"""Refuse firmware files larger than this (no board has that much flash; protects memory)."""

ERASED = 0xFF
"""Value of erased flash bytes (AVR and STM32), used to fill gaps and padding."""


@dataclass(frozen=True)
class FirmwareImage:
    """A validated firmware image, ready for a bootloader.

    ``data`` is the contiguous binary to write starting at ``base_address`` (bytes; flash
    addresses are byte addresses).  ``board_id``/``board_revision`` come from ``.px4`` files;
    ``device_hint`` ("atmega644", …) and ``board_hint`` ("flightctrl"/"blctrl") from MikroKopter
    file names.  ``meta`` keeps the remaining ``.px4`` metadata fields (strings/ints only).
    """

    path: str
    kind: Literal["hex", "px4"]
    data: bytes
    base_address: int = 0
    board_id: int | None = None
    board_revision: int | None = None
    version: str | None = None
    description: str | None = None
    board_hint: str | None = None
    device_hint: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def size(self) -> int:
        """Image length in bytes."""
        return len(self.data)

    @property
    def end_address(self) -> int:
        """One past the last byte address written."""
        return self.base_address + len(self.data)


def _fail(path: str | Path, reason: str) -> DataError:
    return DataError(f"{path}: {reason}")


def _read_bytes(path: str | Path) -> bytes:
    """The firmware file through the input gate (gcs.inputs: a regular file of at most
    MAX_FILE_BYTES, never more read); DataError ``FILE: reason``."""
    from gcs.inputs import read_bytes

    return read_bytes(path, "firmware")


# --------------------------------------------------------------------------------------------
# Intel HEX


_DEVICE_PATTERNS: list[tuple[str, str]] = [
    (r"mega1284", "atmega1284p"),
    (r"mega644", "atmega644"),
    (r"mega168", "atmega168"),
    (r"mega8(?!\d)", "atmega8"),
]


def mk_device_hint(path: str | Path) -> tuple[str | None, str | None]:
    """(board, device) guessed from a MikroKopter firmware file name, either may be None.

    Board: ``"blctrl"`` if the name contains ``BL-Ctrl``/``BL_Ctrl``/``blctrl``, ``"flightctrl"``
    for ``Flight-Ctrl``/``FlightCtrl``/``FC``; device: ``atmega644``/``atmega1284p``/``atmega8``/
    ``atmega168`` from ``MEGA644``, ``MEGA1284``, …  (Our convention, after MikroKopter's release
    file names; HEX files themselves say nothing about the board.)
    """
    name = Path(path).name.lower()
    board = None
    if re.search(r"bl[-_ ]?ctrl", name):
        board = "blctrl"
    elif re.search(r"flight[-_ ]?ctrl|(^|[^a-z])fc([^a-z]|$)", name):
        board = "flightctrl"
    device = None
    for pattern, dev in _DEVICE_PATTERNS:
        if re.search(pattern, name):
            device = dev
            break
    return board, device


def _check_hex_records(path: str | Path, text: str) -> None:
    """Require every line to look like a record and exactly one EOF record, last."""
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise _fail(path, "empty file, not Intel HEX")
    if not lines[0].startswith(":"):
        raise _fail(path, "not an Intel HEX file (first line does not start with ':')")
    eof_lines = [i for i, ln in enumerate(lines) if len(ln) >= 9 and ln[7:9] == "01"]
    if not eof_lines:
        raise _fail(path, "truncated Intel HEX: no end-of-file record")
    if eof_lines[0] != len(lines) - 1:
        raise _fail(
            path,
            f"corrupt Intel HEX: records after the end-of-file record (line {eof_lines[0] + 2})",
        )


def read_hex(path: str | Path, *, max_size: int | None = None) -> FirmwareImage:
    """Read and validate an Intel HEX firmware file.

    Raises DataError (naming the file) for: unreadable/empty file, a malformed record or bad
    checksum (reported by ``intelhex`` with its line number), overlapping data, a missing or
    misplaced end-of-file record, no data records, or an image longer than ``max_size`` bytes.
    """
    from intelhex import IntelHex, IntelHexError

    raw = _read_bytes(path)
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise _fail(path, "not an Intel HEX file (contains non-ASCII bytes)") from None
    _check_hex_records(path, text)
    ih = IntelHex()
    try:
        ih.loadhex(io.StringIO(text))
    except IntelHexError as e:
        raise _fail(path, f"corrupt Intel HEX: {e}") from None
    except ValueError as e:  # non-hex digits in a record slip through as ValueError
        raise _fail(path, f"corrupt Intel HEX: {e}") from None
    segments = ih.segments()
    if not segments:
        raise _fail(path, "Intel HEX file has no data records")
    start, stop = ih.minaddr(), ih.maxaddr() + 1
    size = stop - start
    if max_size is not None and size > max_size:
        raise _fail(path, f"image spans {size} bytes, more than the {max_size} allowed")
    if size > MAX_FILE_BYTES:
        raise _fail(path, f"image spans {size} bytes (addresses {start:#x}..{stop:#x}), too large")
    ih.padding = ERASED
    data = bytes(ih.tobinarray(start=start, size=size))
    board, device = mk_device_hint(path)
    return FirmwareImage(
        path=str(path),
        kind="hex",
        data=data,
        base_address=start,
        board_hint=board,
        device_hint=device,
        meta={"segments": len(segments)},
    )


def write_hex(path: str | Path, data: bytes, base_address: int = 0) -> None:
    """Write ``data`` at ``base_address`` as an Intel HEX file (for tests and the simulator)."""
    from intelhex import IntelHex

    ih = IntelHex()
    ih.frombytes(data, offset=base_address)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        ih.write_hex_file(f)


# --------------------------------------------------------------------------------------------
# .px4


def _int_field(path: str | Path, doc: dict[str, Any], key: str, *, required: bool) -> int | None:
    if key not in doc:
        if required:
            raise _fail(path, f"not a .px4 firmware file: missing field '{key}'")
        return None
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise _fail(path, f"field '{key}' must be a non-negative integer, got {value!r}")
    return value


def read_px4(
    path: str | Path, *, board_id: int | None = None, max_size: int | None = None
) -> FirmwareImage:
    """Read and validate a ``.px4`` firmware file (JSON; zlib + base64 image; board metadata).

    Checks, each a DataError naming the file: valid JSON object; ``magic`` (if present) is
    known (:data:`KNOWN_MAGICS`); ``image``, ``image_size``, ``board_id`` present and well
    typed; ``image`` is valid base64 of a valid zlib stream; the decompressed length equals ``image_size``; ``image_size``
    does not exceed ``image_maxsize`` (if present) or ``max_size``; ``board_id`` equals the given
    ``board_id`` (if any).  The image is padded to a multiple of 4 bytes with 0xFF.
    """
    raw = _read_bytes(path)
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise _fail(path, "not a .px4 firmware file (not UTF-8 JSON)") from None
    except json.JSONDecodeError as e:
        raise _fail(
            path, f"not a .px4 firmware file (invalid JSON: {e.msg} at offset {e.pos})"
        ) from None
    if not isinstance(doc, dict):
        raise _fail(path, "not a .px4 firmware file (JSON is not an object)")
    magic = doc.get("magic")
    if magic is not None and magic not in KNOWN_MAGICS:
        known = ", ".join(sorted(KNOWN_MAGICS))
        raise _fail(path, f"not a .px4 firmware file (magic {magic!r}, expected one of {known})")
    if "image" not in doc:
        raise _fail(path, "not a .px4 firmware file: missing field 'image'")
    image_size = _int_field(path, doc, "image_size", required=True)
    file_board = _int_field(path, doc, "board_id", required=True)
    board_rev = _int_field(path, doc, "board_revision", required=False)
    image_maxsize = _int_field(path, doc, "image_maxsize", required=False)
    assert image_size is not None and file_board is not None
    if board_id is not None and file_board != board_id:
        raise _fail(path, f"built for board id {file_board}, not for this board (id {board_id})")
    if image_maxsize is not None and image_size > image_maxsize:
        raise _fail(
            path, f"image_size {image_size} exceeds the file's image_maxsize {image_maxsize}"
        )
    if max_size is not None and image_size > max_size:
        raise _fail(path, f"image is {image_size} bytes, larger than the {max_size} bytes of flash")
    if image_size > MAX_FILE_BYTES:
        raise _fail(path, f"image_size {image_size} is implausibly large")
    b64 = doc["image"]
    if not isinstance(b64, str):
        raise _fail(path, "field 'image' must be a base64 string")
    try:
        compressed = base64.b64decode(b64, validate=True)
    except (binascii.Error, ValueError):
        raise _fail(path, "corrupt image: field 'image' is not valid base64") from None
    try:
        dec = zlib.decompressobj()
        data = dec.decompress(compressed, image_size + 1)
        if not dec.eof:
            if len(data) > image_size:
                raise _fail(
                    path, f"corrupt image: decompresses to more than image_size {image_size}"
                )
            raise _fail(path, "truncated image: zlib stream ends early")
        if dec.unused_data:
            raise _fail(path, "corrupt image: trailing bytes after the zlib stream")
    except zlib.error as e:
        raise _fail(path, f"corrupt image: zlib data is invalid ({e})") from None
    if len(data) != image_size:
        raise _fail(
            path, f"corrupt image: decompresses to {len(data)} bytes, image_size says {image_size}"
        )
    if not data:
        raise _fail(path, "image is empty")
    pad = (-len(data)) % 4
    data = data + bytes([ERASED]) * pad
    meta = {
        k: v
        for k, v in doc.items()
        if k not in ("image",) and isinstance(v, (str, int, float)) and not isinstance(v, bool)
    }
    version = doc.get("version")
    desc = doc.get("description") or doc.get("summary")
    return FirmwareImage(
        path=str(path),
        kind="px4",
        data=data,
        board_id=file_board,
        board_revision=board_rev,
        version=str(version) if version is not None else None,
        description=str(desc) if desc is not None else None,
        meta=meta,
    )


def write_px4(
    path: str | Path,
    image: bytes,
    *,
    board_id: int,
    board_revision: int = 0,
    version: str = "",
    description: str = "",
    image_maxsize: int | None = None,
) -> None:
    """Write a ``.px4`` file with the fields PX4's uploader reads (for tests and the simulator)."""
    doc: dict[str, Any] = {
        "magic": PX4_MAGIC,
        "board_id": board_id,
        "board_revision": board_revision,
        "description": description,
        "version": version,
        "image_size": len(image),
        "image": base64.b64encode(zlib.compress(image, 9)).decode("ascii"),
    }
    if image_maxsize is not None:
        doc["image_maxsize"] = image_maxsize
    Path(path).write_text(json.dumps(doc, indent=2), encoding="utf-8")


# --------------------------------------------------------------------------------------------


def firmware_kind(path: str | Path) -> Literal["hex", "px4"]:
    """``"hex"`` or ``"px4"`` by file extension, else by the first non-blank character."""
    suffix = Path(path).suffix.lower()
    if suffix in (".hex", ".ihx", ".ihex"):
        return "hex"
    if suffix == ".px4":
        return "px4"
    head = _read_bytes(path)[:64].lstrip()
    if head.startswith(b":"):
        return "hex"
    if head.startswith(b"{"):
        return "px4"
    raise _fail(path, "unknown firmware format (expected Intel HEX .hex or PX4 .px4)")


def load_firmware(path: str | Path) -> FirmwareImage:
    """Read a firmware file of either kind (see :func:`firmware_kind`), validated."""
    return read_hex(path) if firmware_kind(path) == "hex" else read_px4(path)

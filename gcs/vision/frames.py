"""Reading images, image folders and videos as one sequence of grey frames.

:func:`iter_frames` yields, in the order given, a :class:`ImageFrame` per decoded frame or a
:class:`BadInput` (with a one-line message naming the file and, for videos, the frame) per input
that cannot be read, so a caller can report it and carry on with the next good frame.
Folders are read in sorted file-name order (image files only); a folder without images is a
:class:`BadInput`.  Colour images are converted to grey, 16-bit images scaled to 8 bits.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".webp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"}


@dataclass(frozen=True)
class ImageFrame:
    """One grey frame: ``source`` (file path), ``index`` (frame number within a video, else 0)."""

    source: str
    index: int
    gray: np.ndarray


@dataclass(frozen=True)
class BadInput:
    """An input that could not be read; ``message`` is one line starting with the file name."""

    source: str
    index: int
    message: str


def to_gray(img: np.ndarray) -> np.ndarray:
    """Any OpenCV image (grey, BGR, BGRA; 8 or 16 bit) -> uint8 grey."""
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        else:
            img = img[:, :, 0]
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


MAX_IMAGE_PIXELS = 16384 * 16384
"""Largest image (width x height) decoded [px]: a header claiming more is refused before
OpenCV allocates it."""


def image_header_problem(data: bytes) -> str | None:
    """Why the encoded image ``data`` must not be decoded (its header claims more than
    MAX_IMAGE_PIXELS), or None.  Formats Pillow cannot identify are left to OpenCV."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            w, h = im.size
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None
    except Image.DecompressionBombError:
        return "image header claims a decompression bomb"
    if w * h > MAX_IMAGE_PIXELS:
        return f"{w}x{h} px image, larger than {MAX_IMAGE_PIXELS} px"
    return None


def decode_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read and decode one image file through the input gate (regular file, size limit,
    header size check); DataError ``FILE: reason`` if it cannot be read or decoded."""
    from gcs.errors import DataError
    from gcs.inputs import read_bytes

    data = read_bytes(path, "image")
    why = image_header_problem(data)
    if why is not None:
        raise DataError(f"{path}: {why}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise DataError(f"{path}: not an image (cannot decode)")
    return img


def read_image(path: Path) -> ImageFrame | BadInput:
    """One image file."""
    from gcs.errors import DataError

    try:
        img = decode_image(path)
    except DataError as e:
        return BadInput(str(path), 0, str(e))
    return ImageFrame(str(path), 0, to_gray(img))


def read_video(path: Path) -> Iterator[ImageFrame | BadInput]:
    """Frames of a video file; an undecodable frame gives a BadInput and reading goes on."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            yield BadInput(str(path), 0, f"{path}: cannot open as a video")
            return
        expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        index = 0
        misses = 0
        got_any = False
        while True:
            ok, img = cap.read()
            if ok and img is not None:
                got_any = True
                misses = 0
                yield ImageFrame(str(path), index, to_gray(img))
                index += 1
                continue
            if expected and index < expected and misses < 3:
                yield BadInput(str(path), index, f"{path}: frame {index}: cannot decode")
                index += 1
                misses += 1
                continue
            break
        if not got_any:
            yield BadInput(str(path), 0, f"{path}: no decodable video frames")
    finally:
        cap.release()


def expand(paths: Iterable[str | Path]) -> Iterator[Path | BadInput]:
    """Files in order; folders expanded to their image and video files (sorted)."""
    for p in paths:
        path = Path(p)
        if path.is_dir():
            files = sorted(
                f
                for f in path.iterdir()
                if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES | VIDEO_SUFFIXES
            )
            if not files:
                yield BadInput(str(path), 0, f"{path}: folder contains no images or videos")
            yield from files
        else:
            yield path


def iter_frames(paths: Iterable[str | Path]) -> Iterator[ImageFrame | BadInput]:
    """All frames of ``paths`` (images, folders, videos) as one sequence."""
    for item in expand(paths):
        if isinstance(item, BadInput):
            yield item
        elif item.suffix.lower() in VIDEO_SUFFIXES:
            from gcs.inputs import InputError, check_file

            try:
                check_file(item, "video")
            except InputError as e:
                yield BadInput(str(item), 0, str(e))
            else:
                yield from read_video(item)
        else:
            yield read_image(item)

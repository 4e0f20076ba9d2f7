"""Reading images from files: one strict reader for every command and the app.

OpenCV decodes a truncated JPEG or PNG into a partly grey picture without an error (libjpeg only prints
"Corrupt JPEG data" on stderr), and ``cv2.imread`` answers an unreadable file with ``None``: all become a
clear :class:`InputError` naming the file. The pixel count is read from the header (PNG, JPEG, BMP, TIFF,
PNM) and checked against :data:`core.io.limits.MAX_IMAGE_PIXELS` before anything is decoded. Any depth and
channel count (16-bit, grey, RGBA) is returned as 8-bit BGR.
"""

from __future__ import annotations

import contextlib
import os
import stat
import struct
import sys
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.io.atomic import os_reason
from core.io.limits import check_image_pixels

#: what the decoders print on stderr (and not in an error) when the data is damaged
_CORRUPTION_MESSAGES = (b"Corrupt JPEG data", b"Premature end of JPEG", b"libpng error", b"IDAT: CRC error")
#: bytes read to find a header's size (a JPEG's EXIF block before its frame header may be 64 KB)
_HEADER_BYTES = 1 << 20
_STDERR_LOCK = threading.Lock()


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) from the first SOFn frame header of a JPEG, skipping the segments before it."""
    k = 2
    while k + 9 < len(data):
        if data[k] != 0xFF:
            return None
        marker = data[k + 1]
        if marker == 0xFF:  # fill byte
            k += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD9)):  # no length
            k += 2
            continue
        length = struct.unpack(">H", data[k + 2:k + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[k + 5:k + 9])
            return w, h
        k += 2 + length
    return None


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) from the first IFD of a classic TIFF (tags 256 ImageWidth and 257 ImageLength)."""
    order = "<" if data[:2] == b"II" else ">"
    try:
        (offset,) = struct.unpack(order + "I", data[4:8])
        (count,) = struct.unpack(order + "H", data[offset:offset + 2])
        size = {}
        for e in range(count):
            entry = data[offset + 2 + 12 * e: offset + 14 + 12 * e]
            tag, kind = struct.unpack(order + "HH", entry[:4])
            if tag in (256, 257):
                size[tag] = struct.unpack(order + ("H" if kind == 3 else "I"), entry[8:10 if kind == 3 else 12])[0]
        return (size[256], size[257]) if len(size) == 2 else None
    except (struct.error, KeyError):
        return None


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) from a PBM/PGM/PPM header (magic, width, height; # comments skipped)."""
    tokens = []
    for line in data[:4096].split(b"\n"):
        tokens += line.split(b"#", 1)[0].split()
        if len(tokens) >= 3:
            break
    try:
        return int(tokens[1]), int(tokens[2])
    except (IndexError, ValueError):
        return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """(W, H) in px of an image from the first bytes of its file (PNG, JPEG, BMP, TIFF, PNM), without
    decoding it; None for another format or a header that cannot be read."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
            return struct.unpack(">II", data[16:24])
        if data[:2] == b"\xff\xd8":
            return _jpeg_size(data)
        if data[:2] == b"BM":
            w, h = struct.unpack("<ii", data[18:26])
            return abs(w), abs(h)
        if data[:4] in (b"II*\0", b"MM\0*"):
            return _tiff_size(data)
        if data[:1] == b"P" and data[1:2] in b"123456" and len(data) > 2:
            return _pnm_size(data)
    except struct.error:
        return None
    return None


def image_file_size(path: str | Path) -> tuple[int, int] | None:
    """(W, H) in px of the image file at ``path`` from its header (see :func:`header_size`); None when the
    format's header is not read here. InputError if the file cannot be read."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return header_size(f.read(_HEADER_BYTES))
    except OSError as exc:
        raise InputError(f"image {path}: cannot be read: {os_reason(exc)}") from None


@contextlib.contextmanager
def decoder_messages(out: list[bytes]):
    """Collect what C decoders print on the process's stderr (file descriptor 2) while the block runs."""
    with _STDERR_LOCK, tempfile.TemporaryFile() as tmp:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read())


def read_image(path: str | Path) -> np.ndarray:
    """The image at ``path`` as (H, W, 3) uint8 BGR.

    Raises InputError naming the file if it is missing, unreadable, truncated, decodes with corrupt data,
    or has more pixels than :data:`core.io.limits.MAX_IMAGE_PIXELS` (checked from the header first)."""
    path = Path(path)
    try:
        if not stat.S_ISREG(path.stat().st_mode):
            raise InputError(f"image {path}: not found (not a regular file)")
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"image {path}: not found") from None
    except OSError as exc:  # a symbolic-link loop, a name too long, no permission
        raise InputError(f"image {path}: cannot be read: {os_reason(exc)}") from None
    if data[:2] == b"\xff\xd8" and data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda"):
        raise InputError(f"image {path}: truncated JPEG (no end-of-image marker after the last scan)")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in data[-16:]:
        raise InputError(f"image {path}: truncated PNG (no IEND chunk)")
    size = header_size(data)
    if size is not None:
        check_image_pixels(size[0], size[1], f"image {path}")
    messages: list[bytes] = []
    try:
        with decoder_messages(messages):
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    except cv2.error:
        img = None
    corrupt = [m for m in _CORRUPTION_MESSAGES if m in messages[0]]
    if messages[0] and not corrupt:
        os.write(2, messages[0])  # not ours to judge: passed on
    if corrupt:
        raise InputError(f"image {path}: corrupt image data (the decoder reports "
                         f"'{corrupt[0].decode()}'; the file is damaged or truncated)")
    if img is None:
        raise InputError(f"image {path}: not a readable image")
    if size is None:
        check_image_pixels(img.shape[1], img.shape[0], f"image {path}")
    return img


def read_image_or_none(path: str | Path) -> np.ndarray | None:
    """Like :func:`read_image`, but ``None`` where the image cannot be had (for optional uses: colours)."""
    try:
        return read_image(path)
    except InputError:
        return None

"""Reading images from files: one strict reader for every command and the app.

OpenCV decodes a truncated JPEG or PNG into a partly grey picture without an error, and
``cv2.imread`` answers an unreadable file with ``None``: both become a clear :class:`InputError`
naming the file. Any depth and channel count (16-bit, grey, RGBA) is returned as 8-bit BGR.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError


def read_image(path: str | Path) -> np.ndarray:
    """The image at ``path`` as (H, W, 3) uint8 BGR; InputError if missing, unreadable or truncated."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image {path}: not found")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"image {path}: cannot be read: {exc.strerror or exc}") from None
    if data[:2] == b"\xff\xd8" and data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda"):
        raise InputError(f"image {path}: truncated JPEG (no end-of-image marker after the last scan)")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in data[-16:]:
        raise InputError(f"image {path}: truncated PNG (no IEND chunk)")
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    except cv2.error:
        img = None
    if img is None:
        raise InputError(f"image {path}: not a readable image")
    return img


def read_image_or_none(path: str | Path) -> np.ndarray | None:
    """Like :func:`read_image`, but ``None`` where the image cannot be had (for optional uses: colours)."""
    try:
        return read_image(path)
    except InputError:
        return None

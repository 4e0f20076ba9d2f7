"""Reading video files frame by frame (OpenCV's FFmpeg back end) and writing frames as image files.

A video is recognised by its suffix (:data:`VIDEO_SUFFIXES`) and opened with ``cv2.VideoCapture``; a file
that FFmpeg cannot open, or that yields no frame, is a clear :class:`InputError` naming it (what FFmpeg
printed about it is kept out of the terminal and quoted in the message). The frame size is checked against
:data:`core.io.limits.MAX_IMAGE_PIXELS` from the first frame, before more are decoded. Frames are streamed:
only the frames the caller keeps stay in memory.
"""

from __future__ import annotations

import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from core.errors import InputError
from core.io.atomic import atomic_write, os_reason
from core.io.images import decoder_messages
from core.io.limits import check_image_pixels

#: the suffixes (lower case) of the video files ``omnisfm reconstruct`` and the app take
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".ts", ".mts",
                  ".3gp", ".flv")
#: JPEG quality of the frames written into a project
FRAME_JPEG_QUALITY = 95


def is_video_path(path: str | Path) -> bool:
    """Whether ``path`` names a video by its suffix (:data:`VIDEO_SUFFIXES`, any case) and is no folder."""
    path = Path(path)
    return path.suffix.lower() in VIDEO_SUFFIXES and not path.is_dir()


@dataclass(frozen=True)
class VideoInfo:
    """A video's file, frame size (W, H) px, frame rate (frames/s, 0 when the container does not say) and
    frame count as the container states it (0 when unknown; the decoded count may differ)."""

    path: Path
    size: tuple[int, int]
    fps: float
    frame_count: int


def _ffmpeg_words(messages: bytes) -> str:
    """The last line FFmpeg or OpenCV printed, shortened, for an error message ('' if none)."""
    lines = [ln.strip() for ln in messages.decode("utf-8", "replace").splitlines() if ln.strip()]
    return lines[-1][:160] if lines else ""


class VideoReader:
    """An open video: ``info`` (:class:`VideoInfo`) and :meth:`frames`; ``close()`` (or ``with``) releases it.

    Raises InputError naming the file if it is missing, no regular file, cannot be opened by FFmpeg, has no
    decodable frame, or has frames above :data:`core.io.limits.MAX_IMAGE_PIXELS`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        what = f"video {self.path}"
        try:
            if not stat.S_ISREG(self.path.stat().st_mode):
                raise InputError(f"{what}: not found (not a regular file)")
        except FileNotFoundError:
            raise InputError(f"{what}: not found") from None
        except OSError as exc:
            raise InputError(f"{what}: cannot be read: {os_reason(exc)}") from None
        messages: list[bytes] = []
        with decoder_messages(messages):
            cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
            ok, first = cap.read() if cap.isOpened() else (False, None)
        said = _ffmpeg_words(messages[0])
        if not ok or first is None or first.size == 0:
            reason = "FFmpeg cannot open it" if not cap.isOpened() else "it has no decodable frame"
            cap.release()
            raise InputError(f"{what}: not a readable video ({reason}" + (f": {said})" if said else ")"))
        h, w = first.shape[:2]
        try:
            check_image_pixels(w, h, f"{what}: frame")
        except InputError:
            cap.release()
            raise
        count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.info = VideoInfo(self.path, (int(w), int(h)), float(fps) if np.isfinite(fps) and fps > 0 else 0.0,
                              int(count) if np.isfinite(count) and count > 0 else 0)
        self._cap = cap
        self._first: np.ndarray | None = first

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """(index, frame (H, W, 3) uint8 BGR) of every decodable frame, from 0, once. Decoding ends at the
        first frame FFmpeg cannot decode (a truncated file ends early); a frame of another size is an
        InputError naming its index."""
        if self._first is None:
            raise InputError(f"video {self.path}: its frames were already read (open it again)")
        frame, self._first = self._first, None
        index = 0
        while True:
            if frame.ndim == 2:
                frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
            if (frame.shape[1], frame.shape[0]) != self.info.size:
                raise InputError(f"video {self.path}: frame {index} is {frame.shape[1]} x {frame.shape[0]} px, "
                                 f"the first was {self.info.size[0]} x {self.info.size[1]}")
            yield index, frame
            ok, frame = self._cap.read()
            if not ok or frame is None:
                return
            index += 1

    def close(self) -> None:
        self._cap.release()

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def frame_file_name(index: int) -> str:
    """The file name of frame ``index`` in a project: ``frame_000123.jpg`` (natural order = time order)."""
    return f"frame_{int(index):06d}.jpg"


def write_frame(path: str | Path, frame: np.ndarray, quality: int = FRAME_JPEG_QUALITY) -> None:
    """Write ``frame`` (H, W, 3) uint8 BGR as a JPEG at ``path`` atomically (complete or absent)."""
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError(f"frame {path}: cannot be encoded as JPEG")
    atomic_write(path, lambda f: f.write(data.tobytes()), binary=True)


def write_video(path: str | Path, frames, fps: float = 30.0, fourcc: str = "mp4v") -> int:
    """Encode ``frames`` (an iterable of (H, W, 3) uint8 BGR, all of one size) as a video at ``path``
    (``cv2.VideoWriter``; MPEG-4 part 2 by default, which every OpenCV wheel can write); returns the number
    of frames. The file is written beside ``path`` and renamed onto it when complete."""
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    writer = None
    count = 0
    try:
        for frame in frames:
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
                if not writer.isOpened():
                    raise InputError(f"video {path}: cannot be written with the codec {fourcc!r}")
            writer.write(frame)
            count += 1
        if writer is None:
            raise InputError(f"video {path}: no frames to write")
        writer.release()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            writer.release()
        tmp.unlink(missing_ok=True)
    return count

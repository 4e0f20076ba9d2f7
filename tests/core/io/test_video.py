"""Reading videos: frames, sizes, and clear errors for a missing, corrupt or truncated file."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.io.video import VideoReader, is_video_path, write_video


def _frames(n, size=(96, 64)):
    w, h = size
    for k in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[:, : (k * 7) % w] = 200          # a bar that grows: frames differ
        yield img


def test_frames_come_back_in_order_with_their_size(tmp_path):
    path = write_video_file(tmp_path / "bars.avi", 12)
    with VideoReader(path) as reader:
        assert reader.info.size == (96, 64)
        assert reader.info.frame_count == 12
        frames = list(reader.frames())
    assert [k for k, _ in frames] == list(range(12))
    # the bar's width is readable in every decoded frame (MJPEG is lossy, but not that lossy)
    widths = [int((f[32, :, 1] > 100).sum()) for _, f in frames]
    assert widths == [(k * 7) % 96 for k in range(12)]


def write_video_file(path, n):
    write_video(path, _frames(n), fps=10, fourcc="MJPG")
    return path


def test_missing_video_is_named(tmp_path):
    with pytest.raises(InputError, match=r"video .*nothere\.mp4: not found"):
        VideoReader(tmp_path / "nothere.mp4")


@pytest.mark.parametrize("content", [b"", b"not a video at all " * 50])
def test_corrupt_video_is_named(tmp_path, content):
    path = tmp_path / "broken.mp4"
    path.write_bytes(content)
    with pytest.raises(InputError, match=r"video .*broken\.mp4: not a readable video"):
        VideoReader(path)


def test_truncated_mp4_without_its_index_is_refused(tmp_path):
    path = tmp_path / "cut.mp4"
    write_video(path, _frames(20), fps=10)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])   # mp4v writes its index (moov) last: gone
    with pytest.raises(InputError, match=r"cut\.mp4: not a readable video"):
        VideoReader(path)


def test_video_suffixes():
    assert is_video_path("walk.MP4") and is_video_path("a/b.mov") and is_video_path("x.avi")
    assert not is_video_path("img.jpg") and not is_video_path("project")

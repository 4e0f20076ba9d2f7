"""``omnisfm reconstruct VIDEO``: the keyframes of a video become a project folder of images, reconstructed.

Bad videos and folders are one ``error:`` line (exit 2); Ctrl+C while the frames are chosen is exit 130 and
leaves no frame behind."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.io.images import read_image
from core.io.project import load_project
from core.io.video import write_video
from tests.cli_helpers import one_error_line, run_omnisfm
from tests.video_samples import write_sample_video


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return write_sample_video(tmp_path_factory.mktemp("cli_video") / "walk.mp4")


def test_a_video_becomes_a_reconstructed_project_beside_it(video, tmp_path):
    clip = tmp_path / "walk.mp4"
    clip.write_bytes(video.read_bytes())
    out = tmp_path / "result.json"
    proc = run_omnisfm("reconstruct", clip, "--every", "10", "--no-lines", "--out", out, timeout=600)
    assert proc.returncode in (0, 3), proc.stderr          # 3: a verdict may refuse four tiny frames
    folder = tmp_path / "walk"                              # the video's name without its suffix
    frames = sorted(p.name for p in folder.glob("frame_*.jpg"))
    assert frames == ["frame_000000.jpg", "frame_000010.jpg", "frame_000020.jpg", "frame_000030.jpg"]
    assert read_image(folder / frames[0]).shape == (240, 320, 3)
    assert "4 keyframes of 40 frames" in proc.stderr
    doc = json.loads(out.read_text())
    assert [p["image"] for p in doc["poses"]] == frames
    if proc.returncode == 0:
        project = load_project(folder)
        assert [im.path for im in project.images] == frames and project.reconstruction is not None


def test_save_project_puts_the_frames_where_asked_and_refuses_a_folder_of_images(video, tmp_path):
    target = tmp_path / "p"
    target.mkdir()
    (target / "old.jpg").write_bytes(b"\xff\xd8")
    proc = run_omnisfm("reconstruct", video, "--save-project", target)
    assert proc.returncode == 2
    assert "already holds old.jpg" in one_error_line(proc) and "--save-project" in proc.stderr
    assert sorted(p.name for p in target.iterdir()) == ["old.jpg"]


def test_missing_video(tmp_path):
    proc = run_omnisfm("reconstruct", tmp_path / "gone.mp4")
    assert proc.returncode == 2
    assert one_error_line(proc, alone=True) == f"error: video {tmp_path / 'gone.mp4'}: not found"
    assert not (tmp_path / "gone").exists()


def test_corrupt_video(tmp_path):
    bad = tmp_path / "bad.mov"
    bad.write_bytes(b"\x00\x00\x00\x18ftypqt  " + bytes(range(256)) * 20)
    proc = run_omnisfm("reconstruct", bad)
    assert proc.returncode == 2
    line = one_error_line(proc, alone=True)
    assert line.startswith(f"error: video {bad}: not a readable video")
    assert not (tmp_path / "bad").exists()


def test_a_still_video_has_one_keyframe_and_leaves_nothing(tmp_path):
    rng = np.random.default_rng(0)
    still = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    clip = tmp_path / "still.avi"
    write_video(clip, [still] * 12, fps=10, fourcc="MJPG")
    proc = run_omnisfm("reconstruct", clip, "--quiet")
    assert proc.returncode == 2
    assert "1 keyframe(s) of 12 frames, 2 needed" in one_error_line(proc)
    assert not (tmp_path / "still").exists()


@pytest.mark.parametrize("option", [["--every", "3"], ["--keyframes"], ["--save-project", "x"]])
def test_video_options_need_a_video(tmp_path, option):
    proc = run_omnisfm("reconstruct", tmp_path, *option)
    assert proc.returncode == 2
    assert "applies to a video input only" in one_error_line(proc, alone=True)


def test_every_and_keyframes_exclude_each_other(video):
    proc = run_omnisfm("reconstruct", video, "--every", "3", "--keyframes")
    assert proc.returncode == 2 and "not allowed with argument" in one_error_line(proc, alone=True)


def test_ctrl_c_while_choosing_frames_is_130_and_leaves_no_frame(video, tmp_path, monkeypatch, capsys):
    import core.pipeline.keyframes as keyframes
    from app.cli import main

    calls = []
    real = keyframes.sharpness_of

    def interrupted_at_frame_20(grey, mask):
        calls.append(1)
        if len(calls) == 20:
            raise KeyboardInterrupt
        return real(grey, mask)

    monkeypatch.setattr(keyframes, "sharpness_of", interrupted_at_frame_20)
    folder = tmp_path / "frames"
    assert main(["reconstruct", str(video), "--save-project", str(folder)]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "error: interrupted"
    assert not folder.exists()
    assert len(calls) == 20                              # it stopped while the frames were chosen


def test_every_must_be_positive(video, tmp_path):
    proc = run_omnisfm("reconstruct", video, "--every", "0", "--save-project", tmp_path / "p")
    assert proc.returncode == 2
    assert one_error_line(proc, alone=True) == "error: --every must be an integer >= 1, got 0"
    assert not (tmp_path / "p").exists()

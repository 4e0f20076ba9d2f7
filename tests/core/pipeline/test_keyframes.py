"""Keyframes of a rendered video: sharp, with parallax against each other, none from turning on the spot.

The video (tests/video_samples.py) walks, turns on the spot, walks and turns again; its truth gives the
parallax between any two frames without tracking anything."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.rotations import random_rotations
from core.io.video import VideoReader
from core.jobs import Cancelled, RecordingReporter
from core.pipeline.keyframes import (KeyframeOptions, rotation_compensated_parallax, select_keyframes,
                                     video_keyframes_to_folder)
from tests.video_samples import BLURRED, sample_camera, sample_poses, true_parallax_deg, write_sample_video


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return write_sample_video(tmp_path_factory.mktemp("video") / "walk.mp4")


def _select(video, **kw):
    camera = kw.pop("camera", None)
    with VideoReader(video) as reader:
        return select_keyframes(reader.frames(), KeyframeOptions(**kw), camera=camera)


@pytest.fixture(scope="module")
def selection(video):
    return _select(video)


def test_no_two_keyframes_within_the_parallax_threshold(selection):
    assert len(selection.indices) >= 4
    threshold = KeyframeOptions().min_parallax_deg
    for i, j in itertools.combinations(selection.indices, 2):
        assert true_parallax_deg(i, j) >= threshold, (i, j)


def test_blurred_frames_are_refused_and_sharp_ones_kept(selection):
    assert set(BLURRED) <= set(selection.blurred)
    assert len(set(selection.blurred) - set(BLURRED)) <= 1        # hardly a sharp frame refused
    assert not set(selection.indices) & set(BLURRED)
    assert selection.n_frames == 40


def test_turning_on_the_spot_gives_no_keyframe(selection):
    _, turns = sample_poses()
    for turn in turns:
        # the turn's first frame shares its centre with the frame before: it may end the walk's parallax
        assert not [k for k in selection.indices if turn.start < k < turn.stop], (turn, selection.indices)
    # ... while every walk (frames between the turns) gets one
    for lo, hi in ((0, 10), (20, 30)):
        assert any(lo < k <= hi + 1 for k in selection.indices), selection.indices


def test_the_true_camera_gives_the_same_choice_property(video):
    known = _select(video, camera=sample_camera())
    _, turns = sample_poses()
    assert not [k for t in turns for k in known.indices if t.start < k < t.stop]
    for i, j in itertools.combinations(known.indices, 2):
        assert true_parallax_deg(i, j) >= KeyframeOptions().min_parallax_deg


def test_frames_tracked_at_a_smaller_size_give_the_same_properties(video, monkeypatch):
    """Large frames are tracked in smaller grey images (1080p at 640 x 360): corners and rays must be mapped
    between the two sizes. Here the 320 x 240 frames are tracked at 200 x 150."""
    import core.pipeline.keyframes as keyframes

    monkeypatch.setattr(keyframes, "ANALYSIS_SIDE_PX", 200)
    small = _select(video)
    _, turns = sample_poses()
    assert len(small.indices) >= 4
    assert not [k for t in turns for k in small.indices if t.start < k < t.stop]
    for i, j in itertools.combinations(small.indices, 2):
        assert true_parallax_deg(i, j) >= KeyframeOptions().min_parallax_deg


def test_every_nth_takes_the_first_sharp_frame_of_each_run(video):
    sel = _select(video, every=5)
    expected = [next(k for k in range(b, b + 5) if k not in BLURRED) for b in range(0, 40, 5)]
    assert list(sel.indices) == expected


def test_parallax_of_a_pure_rotation_is_zero_and_of_a_translation_not():
    rng = np.random.default_rng(3)
    X = rng.uniform(-3, 3, (200, 3))
    rays = X / np.linalg.norm(X, axis=1, keepdims=True)
    R = random_rotations(1, rng)[0]
    degrees, R_fit = rotation_compensated_parallax(rays, rays @ R.T)
    assert degrees < 1e-6 and np.allclose(R_fit, R, atol=1e-9)
    moved = X - np.array([0.3, 0.0, 0.0])                 # the centre moved 0.3 m; points 0.5-5 m away
    rays2 = moved / np.linalg.norm(moved, axis=1, keepdims=True)
    assert rotation_compensated_parallax(rays, rays2 @ R.T)[0] > 2.0


def test_cancel_removes_the_frames_written(video, tmp_path):
    folder = tmp_path / "project"
    with pytest.raises(Cancelled):
        video_keyframes_to_folder(video, folder, reporter=RecordingReporter(cancel_after=3))
    assert not folder.exists()


def test_frames_are_written_as_images_of_the_video(video, tmp_path):
    from core.io.images import read_image

    paths, sel = video_keyframes_to_folder(video, tmp_path / "p")
    assert [p.name for p in paths] == [f"frame_{k:06d}.jpg" for k in sel.indices]
    assert read_image(paths[0]).shape == (240, 320, 3)


def test_a_folder_with_images_is_refused(video, tmp_path):
    (tmp_path / "old.png").write_bytes(b"x")
    with pytest.raises(InputError, match=r"already holds old\.png"):
        video_keyframes_to_folder(video, tmp_path)


@pytest.mark.parametrize("bad", [dict(every=0), dict(min_parallax_deg=0.0), dict(sharpness_ratio=1.5)])
def test_options_refuse_bad_values(bad):
    with pytest.raises(InputError, match=next(iter(bad))):
        KeyframeOptions(**bad)

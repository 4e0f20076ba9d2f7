"""Defects a first day on the two real mirror sets left (session 18b, offscreen): each test fails on the code of
commit f1a2ae4 and passes after."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from app.walkthrough import _describe_multi_view
from core.geometry.transforms import Rigid3
from core.scene.tracks import Tracks
from tests.gui.sequence_samples import lens

pytestmark = pytest.mark.gui


def _sequence_result(poses):
    """A multi-view result of len(poses) views and no points: what the Multi-view row's words are made from."""
    cam = lens()
    tracks = Tracks(np.zeros((0, 4)))
    return SimpleNamespace(
        n_images=len(poses), camera=cam, cameras=[cam] * len(poses), poses=list(poses), points3d=np.zeros((0, 3)),
        tracks=tracks, point_track_ids=np.zeros(0, np.int64), observation_inlier=np.zeros(0, bool),
        rms_reprojection_px=0.4, closed=False, gaps={}, structure="incremental", pairs=[], warnings=(),
        averaged=SimpleNamespace(summary=lambda: {"pairs_used": 1, "spread": {}}))


def test_multi_view_camera_centres_have_no_negative_zero():
    """A coordinate that rounds to zero is printed "0.000": a -1e-5 was printed "-0.000" (fisheye190's views)."""
    rotated = Rigid3(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), np.array([1e-5, 0.0, -0.2]))
    result = _sequence_result([Rigid3(np.eye(3), np.zeros(3)), rotated])
    text = _describe_multi_view(dict(key="multi_view", title="Multi-view", options={}, seconds=0.0),
                                SimpleNamespace(sequence=(result, None))).message
    centres = [line for line in text.splitlines() if "camera centre" in line]
    assert len(centres) == 2, text
    assert "-0.000" not in text and centres[0].endswith("camera centre (0.000, 0.000, 0.000)"), centres
    assert centres[1].endswith("camera centre (-0.200, 0.000, 0.000)"), centres     # -R^T t of the second view

"""The line stage (core/pipeline/lines/multi_view_lines.py) on the rendered room samples, with the renderer's true
camera and poses (so the segments are in the truth's world frame), and its place in a project (save -> load)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench.lines_reconstruct import edge_errors, room_truth
from core.cameras.registry import camera_from_dict
from core.geometry.transforms import Rigid3
from core.io.images import read_image
from core.io.project import load_project, save_project
from core.pipeline.lines.multi_view_lines import (LineStageOptions, _tracks_from_matches, _ViewArcs,
                                                  ray_line_meeting, reconstruct_lines, reconstruct_project_lines)
from core.scene.project import Reconstruction
from core.scene.tracks import LineTracks

SAMPLES = Path(__file__).resolve().parents[4] / "sample_projects"


def test_ray_line_meeting_finds_the_crossing_point():
    """A ray through a known point of a line meets the line there, at the known distance along both."""
    rng = np.random.default_rng(3)
    origin, direction = rng.normal(size=3), rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    u_true = 1.7
    hit = origin + u_true * direction
    centre = rng.normal(size=3) * 4
    ray = (hit - centre) / np.linalg.norm(hit - centre)
    s, u, sin2 = ray_line_meeting(centre, ray, origin, direction)
    assert u == pytest.approx(u_true, abs=1e-9)
    assert s == pytest.approx(np.linalg.norm(hit - centre), abs=1e-9)
    assert 0 < sin2 <= 1
    s_back, _, _ = ray_line_meeting(centre, -ray, origin, direction)
    assert s_back < 0                                    # the line is behind the opposite ray


def _parallel_line_views() -> list[_ViewArcs]:
    """Three views (identity rotations, centres apart) of two parallel 3D lines 0.3 m apart at 5 m (arc 0: the
    line y = 0, arc 1: y = 0.3), their arcs exact."""
    lines = [(np.array([-1.0, 0.0, 5.0]), np.array([1.0, 0.0, 5.0])), (np.array([-1.0, 0.3, 5.0]),
                                                                      np.array([1.0, 0.3, 5.0]))]
    views = []
    for centre in ([-0.5, 0.0, 0.0], [0.0, 0.4, 0.0], [0.5, -0.2, 0.3]):
        t = -np.array(centre)
        ends = [((a + t) / np.linalg.norm(a + t), (b + t) / np.linalg.norm(b + t)) for a, b in lines]
        first, last = np.array([e[0] for e in ends]), np.array([e[1] for e in ends])
        normals = np.cross(first, last)
        views.append(_ViewArcs(normals / np.linalg.norm(normals, axis=1, keepdims=True), first, last,
                               [np.zeros((50, 2))] * 2, np.eye(3), t))
    return views


def test_a_wrong_match_between_parallel_lines_does_not_chain_them():
    """Two parallel lines (a board's neighbouring grid lines) matched right in every pair but once wrongly, the
    wrong match the most alike of all: the tracks of three views hold one line each, the wrong pair stays a
    track of two views; with the right matches only, each line is one track over the three views."""
    views = _parallel_line_views()
    right = {(0, 1): np.array([[0, 0], [1, 1]]), (1, 2): np.array([[0, 0], [1, 1]])}
    scores = {(0, 1): np.array([5.0, 5.0]), (1, 2): np.array([5.0, 5.0]), (0, 2): np.array([1.0])}
    tolerances = np.full(3, np.sin(np.radians(0.5)))
    tracks = _tracks_from_matches(views, {**right, (0, 2): np.array([[0, 1]])}, scores, tolerances)
    assert {0: 0, 2: 1} in tracks
    assert all(len(set(track.values())) == 1 for track in tracks if len(track) >= 3), tracks
    clean = _tracks_from_matches(views, {**right, (0, 2): np.array([[0, 0], [1, 1]])},
                                 {**scores, (0, 2): np.array([5.0, 5.0])}, tolerances)
    assert sorted(sorted(t.items()) for t in clean) == [[(0, 0), (1, 0), (2, 0)], [(0, 1), (1, 1), (2, 1)]]


def _posed_sample(folder: Path) -> tuple[list, list, np.ndarray, np.ndarray]:
    """(images, cameras, R, t) of a rendered sample with its renderer's true camera and poses."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    images = [read_image(folder / p["image"]) for p in gt["poses"]]
    return (images, [camera_from_dict(gt["camera"])] * len(images), np.array([p["R"] for p in gt["poses"]]),
            np.array([p["t"] for p in gt["poses"]]))


@pytest.fixture(scope="module", params=["fisheye190_room", "paracatadioptric_room"])
def sample_lines(request):
    folder = SAMPLES / request.param
    return folder, reconstruct_lines(*_posed_sample(folder), LineStageOptions())


def test_lines_on_worker_processes_equal_those_of_one_process():
    """``omnisfm reconstruct --jobs 2`` finds the lines of ``--jobs 1``: with the arcs and the pair matching as tasks
    of two worker processes, the segments, tracks and residuals are those of the run in this process, to the bit."""
    from core.parallel import ProcessExecutor

    posed = _posed_sample(SAMPLES / "fisheye190_room")
    serial = reconstruct_lines(*posed, LineStageOptions())
    with ProcessExecutor(2) as executor:
        parallel = reconstruct_lines(*posed, LineStageOptions(), executor=executor)
    assert len(serial) > 0
    np.testing.assert_array_equal(parallel.segments, serial.segments)
    np.testing.assert_array_equal(parallel.tracks.obs, serial.tracks.obs)
    np.testing.assert_array_equal(parallel.rms_px, serial.rms_px)
    assert parallel.pair_matches == serial.pair_matches


def test_room_edges_come_out_along_the_true_edges(sample_lines):
    """Straight room edges (walls, door, window, table) seen by both views are reconstructed along the true
    edges: the truth comes from the room's geometry, not from the detector."""
    folder, result = sample_lines
    errors = edge_errors(result.segments, room_truth(folder))
    found = [e for e in errors if e["angle_deg"] is not None]
    assert len(found) >= 0.3 * len(errors), errors
    angles = np.array([e["angle_deg"] for e in found])
    assert np.median(angles) < 1.5, angles
    assert np.mean(angles < 1.0) >= 0.3, angles
    ends = np.array([e["endpoint"] for e in found])
    assert np.mean(ends <= 0.02) >= 0.3, ends


def test_line_residuals_are_those_of_edge_pixels(sample_lines):
    """Rendered edges carry the renderer's sub-pixel blur and JPEG: the line residual is a fraction of a pixel,
    every kept line within the rejection bound, and every kept line seen in two views."""
    _, result = sample_lines
    assert len(result) >= 20
    assert 0.1 < result.overall_rms_px < 0.8
    assert np.all(result.rms_px <= LineStageOptions().max_residual_px)
    assert np.all(result.n_views >= 2)
    assert len(result.tracks) == int(result.n_views.sum())
    assert set(result.rejected) == {"residual", "weak_geometry", "behind_camera", "contradicted"}


def test_segments_lie_in_front_of_both_cameras(sample_lines):
    """The segments' end points are inside the room (6 x 3 x 5 m around the origin, 10 % margin), but for a few
    wrong matches between parallel edges (two views cannot tell them apart by geometry)."""
    _, result = sample_lines
    inside = np.all(np.abs(result.segments.reshape(-1, 2, 3)) <= np.array([3.0, 1.5, 2.5]) * 1.1, axis=(1, 2))
    assert np.mean(inside) >= 0.9, result.segments[~inside]


def test_project_lines_round_trip(tmp_path):
    """The line stage on a project posed with the true poses: its 3D segments and line tracks are saved into the
    side file and read back unchanged; the points and poses are untouched."""
    folder = SAMPLES / "paracatadioptric_room"
    gt = json.loads((folder / "ground_truth.json").read_text())
    project = load_project(folder)
    poses = tuple(Rigid3(np.array(p["R"]), np.array(p["t"])) for p in gt["poses"])
    points = np.array(gt["points3d"])
    project = replace(project, calibration=camera_from_dict(gt["camera"]),
                      reconstruction=Reconstruction(poses, np.ones(2, bool), points3d=points,
                                                    point_colors=np.full((len(points), 3), 200, np.uint8),
                                                    point_track_ids=np.array(gt["track_ids"])))
    updated, result = reconstruct_project_lines(project)
    assert len(result) > 0
    saved = save_project(updated, tmp_path / "copy")
    loaded = load_project(saved.folder)
    rec = loaded.reconstruction
    np.testing.assert_array_equal(rec.lines3d, result.segments)
    np.testing.assert_array_equal(rec.line_track_ids, result.track_ids)
    np.testing.assert_array_equal(loaded.lines.obs, result.tracks.obs)
    np.testing.assert_array_equal(rec.points3d, points)
    assert set(loaded.lines.track_ids) == set(result.track_ids)
    # a hand-drawn line track survives the stage; the automatic tracks of this run are replaced, not repeated
    hand = np.array([[0, 0, 100.0, 100.0, 150.0, 120.0], [0, 1, 110.0, 100.0, 160.0, 125.0]])
    earlier = np.column_stack([updated.lines.obs[:, 0] + 1, updated.lines.obs[:, 1:]])   # ids after the hand's
    # (a project of format version 6: no automatic tracks recorded, the earlier ones recognised by their end pixels)
    again, second = reconstruct_project_lines(replace(updated, lines=LineTracks(np.vstack([hand, earlier])),
                                                      automatic_line_tracks=frozenset()))
    assert len(again.lines) == len(hand) + len(second.tracks)
    np.testing.assert_array_equal(again.lines.obs[:2], hand)
    assert 0 not in set(second.track_ids)


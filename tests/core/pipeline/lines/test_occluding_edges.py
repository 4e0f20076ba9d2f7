"""The pair matching's second round for occluding edges (core/pipeline/lines/multi_view_lines.py, step 2,
``LineStageOptions.occluding_colour_difference``), on the rendered paracatadioptric_room with its renderer's true
camera and poses: an edge whose far side shows different surfaces in the two views (parallax) differs on that
side, so the two-sided test refuses it; matched by its near side, it is matched to the same true edge, and the
matches of the first round stay as they were."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.lines_reconstruct import (DIRECTION_DEG, ENDPOINT_FRACTION, ON_LINE_FRACTION, edge_errors, room_truth,
                                     room_view_truths)
from core.cameras.registry import camera_from_dict
from core.errors import InputError
from core.io.images import read_image
from core.pipeline.lines.multi_view_lines import (ArcTracks, LineStageOptions, _tracks_from_matches, lines_of_tracks,
                                                  posed_view_arcs, scored_view_pair)

FOLDER = Path(__file__).resolve().parents[4] / "sample_projects" / "paracatadioptric_room"


def _edge_of(labels: np.ndarray) -> int:
    """The true edge most of an arc's pixels lie on (-1: none), as the bench names it."""
    values, counts = np.unique(labels, return_counts=True)
    best = int(np.argmax(counts))
    return int(values[best]) if values[best] >= 0 and counts[best] >= ON_LINE_FRACTION * len(labels) else -1


@pytest.fixture(scope="module")
def pair():
    gt = json.loads((FOLDER / "ground_truth.json").read_text())
    camera = camera_from_dict(gt["camera"])
    images = [read_image(FOLDER / p["image"]) for p in gt["poses"][:2]]
    options = LineStageOptions()
    views = [posed_view_arcs(im, camera, np.array(p["R"]), np.array(p["t"]), options)
             for im, p in zip(images, gt["poses"][:2])]
    truths, _ = room_view_truths(FOLDER, np.arange(2))
    edges = [np.array([_edge_of(tr.label(px)) for px in v.pixels]) for v, tr in zip(views, truths)]
    return images, camera, views, edges, np.array([p["R"] for p in gt["poses"][:2]]), \
        np.array([p["t"] for p in gt["poses"][:2]])


def test_an_occluding_edge_is_matched_by_its_near_side_to_the_same_true_edge(pair):
    images, camera, views, edges, R, t = pair
    run = {bound: scored_view_pair(images[0], camera, views[0], images[1], camera, views[1],
                                   LineStageOptions(occluding_colour_difference=bound)) for bound in (0.0, 8.0)}
    two_sided, scores_two = run[0.0]
    both, scores = run[8.0]
    assert len(two_sided) > 10
    # the first round is untouched: its matches are all there, with their scores; the whole is ascending
    first = {(int(a), int(b)): sc for (a, b), sc in zip(two_sided, scores_two)}
    again = {(int(a), int(b)): sc for (a, b), sc in zip(both, scores)}
    assert all(again.get(ab) == sc for ab, sc in first.items())
    assert np.all(np.diff(scores) >= 0)
    added = np.array([ab for ab in again if ab not in first], np.int64).reshape(-1, 2)
    assert len(added) > 0
    # each one a candidate the first round refused: its far side differs by more than the two-sided bound
    assert all(again[(int(a), int(b))] > LineStageOptions().max_colour_difference for a, b in added)
    # the second round takes only arcs the first left free, and never pairs the arcs of two different true edges
    # (an arc that runs on along its circle beyond an edge names no edge: -1)
    assert not set(added[:, 0]) & set(two_sided[:, 0]) and not set(added[:, 1]) & set(two_sided[:, 1])
    on_edges = [(edges[0][a], edges[1][b]) for a, b in added if edges[0][a] >= 0 and edges[1][b] >= 0]
    assert all(ea == eb for ea, eb in on_edges), on_edges
    # and the lines of its matches reconstruct true edges the two-sided matches do not: the room's true edges
    # (renderer's geometry) within the bounds, direction 1 deg and end points 2 % of the room
    good = {}
    for bound, (m, sc) in run.items():
        tracks = _tracks_from_matches(views, {(0, 1): m}, {(0, 1): sc}, np.full(2, 1.0))
        lines = lines_of_tracks(ArcTracks(views, {(0, 1): m}, tracks), [camera, camera], R, t, LineStageOptions())
        good[bound] = {e["edge"] for e in edge_errors(lines.segments, room_truth(FOLDER), "any view")
                       if e["angle_deg"] is not None and e["angle_deg"] <= DIRECTION_DEG
                       and e["endpoint"] <= ENDPOINT_FRACTION}
    assert good[8.0] > good[0.0], good


def test_the_occluding_bound_is_validated():
    with pytest.raises(InputError, match="occluding_colour_difference"):
        LineStageOptions(occluding_colour_difference=-1.0)
    with pytest.raises(InputError, match="occluding_colour_difference"):
        LineStageOptions(max_colour_difference=20.0, occluding_colour_difference=30.0)

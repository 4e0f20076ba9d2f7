"""The other pieces of a line in a view join its observation (core/pipeline/lines/multi_view_lines.py, step 4,
:func:`join_line_pieces`): an edge broken by a patch is detected as two arcs, a track holds one, the other joins
it; the rectangle's other edges do not."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.lines import plucker_from_points
from core.pipeline.lines.multi_view_lines import LineStageOptions, join_line_pieces, posed_view_arcs
from tests.core.sphere_line_scenes import fisheye_camera, rectangle_image

#: a bright rectangle x in [-1, 1], y in [0.3, 1.0] on the plane z = 2 m (camera frame = world frame); its top
#: edge y = 0.3 is broken at x in [-0.6, 0.6] by a patch of the background's grey 5 cm high (about 33 deg along the
#: circle: more than the detector's own merge_gap_deg joins), whose lower side is a parallel edge about 7 px away
X0, X1, Y_EDGE, Y_LOW, DEPTH, HOLE = -1.0, 1.0, 0.3, 1.0, 2.0, (-0.6, 0.6)


def _image(camera) -> np.ndarray:
    return rectangle_image(camera, (X0, X1), (Y_EDGE, Y_LOW), DEPTH, HOLE, (Y_EDGE, Y_EDGE + 0.05), 200.0, 60.0)


def _x_on_plane(rays: np.ndarray) -> np.ndarray:
    return rays[..., 0] * DEPTH / rays[..., 2]


def test_the_other_piece_of_a_broken_edge_joins_its_observation_and_other_edges_do_not():
    camera, options = fisheye_camera(), LineStageOptions()
    view = posed_view_arcs(_image(camera), camera, np.eye(3), np.zeros(3), options)
    top = plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH]))
    bottom = plucker_from_points(np.array([X0, Y_LOW, DEPTH]), np.array([X1, Y_LOW, DEPTH]))
    mid_y = [np.mean(np.stack([f, l])[:, 1] * DEPTH / np.stack([f, l])[:, 2]) for f, l in zip(view.first, view.last)]
    xs = [np.sort(_x_on_plane(np.stack([f, l]))) for f, l in zip(view.first, view.last)]
    on_top = [k for k in range(len(view.normals)) if abs(mid_y[k] - Y_EDGE) < 0.02]
    left = [k for k in on_top if xs[k][1] < HOLE[0] + 0.02]
    right = [k for k in on_top if xs[k][0] > HOLE[1] - 0.02]
    assert len(left) == 1 and len(right) == 1, "the patch breaks the top edge into two arcs"
    on_bottom = [k for k in range(len(view.normals)) if abs(mid_y[k] - Y_LOW) < 0.02]
    assert on_bottom
    # a track holds the left piece of the top edge, another the bottom edge's first arc
    tracks = [{0: left[0]}, {0: on_bottom[0]}]
    views, joined_tracks, joined = join_line_pieces([view], tracks, np.array([top, bottom]) /
                                                    np.linalg.norm([top, bottom], axis=1, keepdims=True),
                                                    [camera], options)
    arc = joined_tracks[0][0]
    x = np.sort(_x_on_plane(np.stack([views[0].first[arc], views[0].last[arc]])))
    # the top edge's observation now spans both pieces, to the rectangle's corners (the arcs' ends: a few px)
    assert x[0] < X0 + 0.1 and x[1] > X1 - 0.1
    # its great circle still lies on the edge's interpretation plane (the refit over both pieces)
    n_true = top[:3] / np.linalg.norm(top[:3])
    assert np.degrees(np.arcsin(min(1.0, np.linalg.norm(np.cross(views[0].normals[arc], n_true))))) < 0.05
    # only the right piece joined: not the patch's lower side 5 cm (7 px) off the top edge, nor the side edges
    assert joined == 1
    assert joined_tracks[1] == tracks[1]


def test_an_extended_track_takes_the_line_in_a_view_it_lacks():
    """A second view (here the same image from the same place) whose arcs no pair match holds: with ``extend`` the
    track of the top edge gains that view, its observation spanning both pieces on the edge's plane, and the bottom
    edge's track gains its own arc there; without it, neither track changes views."""
    camera, options = fisheye_camera(), LineStageOptions()
    view = posed_view_arcs(_image(camera), camera, np.eye(3), np.zeros(3), options)
    top = plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH]))
    bottom = plucker_from_points(np.array([X0, Y_LOW, DEPTH]), np.array([X1, Y_LOW, DEPTH]))
    mid_y = [np.mean(np.stack([f, l])[:, 1] * DEPTH / np.stack([f, l])[:, 2]) for f, l in zip(view.first, view.last)]
    left = [k for k in range(len(view.normals)) if abs(mid_y[k] - Y_EDGE) < 0.02
            and np.sort(_x_on_plane(np.stack([view.first[k], view.last[k]])))[1] < HOLE[0] + 0.02]
    low = [k for k in range(len(view.normals)) if abs(mid_y[k] - Y_LOW) < 0.02]
    tracks = [{0: left[0]}, {0: low[0]}]
    lines = np.array([top, bottom]) / np.linalg.norm([top, bottom], axis=1, keepdims=True)
    _, kept, _ = join_line_pieces([view, view], tracks, lines, [camera, camera], options)
    assert [sorted(t) for t in kept] == [[0], [0]]
    views, extended, _ = join_line_pieces([view, view], tracks, lines, [camera, camera], options, extend=True)
    assert [sorted(t) for t in extended] == [[0, 1], [0, 1]]
    arc = extended[0][1]
    x = np.sort(_x_on_plane(np.stack([views[1].first[arc], views[1].last[arc]])))
    assert x[0] < X0 + 0.1 and x[1] > X1 - 0.1
    for m, line in enumerate((top, bottom)):
        n_true = line[:3] / np.linalg.norm(line[:3])
        n = views[1].normals[extended[m][1]]
        assert np.degrees(np.arcsin(min(1.0, np.linalg.norm(np.cross(n, n_true))))) < 0.05


def test_without_free_arcs_nothing_changes():
    """Every arc in a track: the views and tracks come back as they were."""
    camera, options = fisheye_camera(), LineStageOptions()
    view = posed_view_arcs(_image(camera), camera, np.eye(3), np.zeros(3), options)
    tracks = [{0: k} for k in range(len(view.normals))]
    lines = np.tile(plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH])),
                    (len(tracks), 1))
    views, same, joined = join_line_pieces([view], tracks, lines, [camera], options)
    assert joined == 0 and same == tracks and views[0] is view


def test_an_unknown_join_is_refused_by_name():
    with pytest.raises(InputError, match="join_pieces"):
        LineStageOptions(join_pieces="all")

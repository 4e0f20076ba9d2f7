"""The guided support of the line stage (core/pipeline/lines/multi_view_lines.py, step 6): a 3D line's segment grown
along its image over the edge the detector missed, and stopped at a corner with another line."""

from __future__ import annotations

import numpy as np
import pytest

from core.features.curved_segments import edge_map
from core.features.points import view_field_mask
from core.geometry.lines import plucker_from_points
from core.pipeline.lines.multi_view_lines import (LineStageOptions, _ViewArcs, corner_bounds, guided_extent,
                                                  ray_line_meeting)
from tests.core.sphere_line_scenes import fisheye_camera, rectangle_image

#: the bright rectangle x in [-1, 1], y in [0.3, 1.0] on the plane z = 2 m (camera frame = world frame); its top
#: edge y = 0.3 is the line under test, broken at x in [0.40, 0.43] by a patch of the background's grey
X0, X1, Y_EDGE, DEPTH, HOLE = -1.0, 1.0, 0.3, 2.0, (0.40, 0.43)


def _image(camera, contrast: float) -> np.ndarray:
    return rectangle_image(camera, (X0, X1), (Y_EDGE, 1.0), DEPTH, HOLE, None, 100.0 + contrast, 100.0)


def _view(camera, image, options, x_from: float, x_to: float) -> _ViewArcs:
    """A view at the origin whose only arc covers the edge's part x in [x_from, x_to]."""
    ends = np.array([[x_from, Y_EDGE, DEPTH], [x_to, Y_EDGE, DEPTH]])
    ends /= np.linalg.norm(ends, axis=1, keepdims=True)
    n = np.cross(ends[0], ends[1])
    edges = edge_map(image, camera.view_field, options.detection)
    inside = view_field_mask(edges.edges.shape, camera.view_field, options.detection.margin_px) > 0
    return _ViewArcs((n / np.linalg.norm(n))[None], ends[:1], ends[1:], [np.zeros((50, 2))], np.eye(3),
                     np.zeros(3), np.where(inside, edges.magnitude, np.float32(0.0)), edges)


def _extent_x(line, view, camera, options) -> np.ndarray:
    rays, _ = guided_extent(line, view, 0, camera, options)
    _, u, _ = ray_line_meeting(np.zeros(3), rays, np.array([0.0, Y_EDGE, DEPTH]), np.array([1.0, 0.0, 0.0]))
    return np.sort(u)


@pytest.mark.parametrize("contrast", [30.0, 120.0])
def test_a_segment_grows_over_the_whole_edge_and_no_further(contrast):
    """An arc found on the middle fifth of a step edge (faint or strong, broken by a 3 cm patch, 4-5 px) grows
    to the edge's two corners, to within 3 px (2.4 cm there), and not over the uniform background beyond them."""
    camera, options = fisheye_camera(), LineStageOptions(guided_gap_px=12.0)
    line = plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH]))
    view = _view(camera, _image(camera, contrast), options, -0.2, 0.2)
    lo, hi = _extent_x(line, view, camera, options)
    # 3 px at the corners' distance: the blur (1 px) and the 3 x 3 gradient mix the corner's two edges there
    tol = 3 * np.radians(camera.fov_deg()) / 2 / camera.r_max * np.linalg.norm([X1, Y_EDGE, DEPTH])
    assert lo == pytest.approx(X0, abs=tol)
    assert hi == pytest.approx(X1, abs=tol)
    # without growth (gap 0) the segment is the arc's
    lo, hi = _extent_x(line, view, camera, LineStageOptions(guided_gap_px=0.0))
    assert (lo, hi) == (pytest.approx(-0.2, abs=1e-6), pytest.approx(0.2, abs=1e-6))


def test_no_edge_in_the_image_leaves_the_arc_as_it_is():
    """A uniform image: nothing supports the line beyond its arc."""
    camera, options = fisheye_camera(), LineStageOptions(guided_gap_px=12.0)
    line = plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH]))
    view = _view(camera, _image(camera, 0.0), options, -0.2, 0.2)
    lo, hi = _extent_x(line, view, camera, options)
    assert (lo, hi) == (pytest.approx(-0.2, abs=1e-6), pytest.approx(0.2, abs=1e-6))


def test_corners_stop_the_growth_where_another_line_ends_on_it():
    """Line 0 along x (arcs on x in [-0.5, 0.5], grown to [-2, 2]); line 1 along y ending on it at x = 1 (a corner),
    line 2 along z passing 0.1 m from it at x = -1 (no corner at a 1 cm tolerance), line 3 parallel to it: line 0
    stops at x = 1 above and is not bounded below."""
    origins = np.array([[0.0, 0.0, 3.0], [1.0, -1.0, 3.0], [-1.0, 0.1, 2.0], [0.0, 0.5, 3.0]])
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    extents = np.array([[-2.0, 2.0], [0.0, 1.0], [0.0, 2.0], [-2.0, 2.0]])
    arcs = np.array([[-0.5, 0.5], [0.2, 0.8], [0.5, 1.5], [-0.5, 0.5]])
    lo, hi = corner_bounds(origins, directions, extents, arcs, np.ones(4, bool), np.full(4, 0.01))
    assert hi[0] == pytest.approx(1.0, abs=1e-9)
    assert lo[0] == -np.inf
    assert lo[3] == -np.inf and hi[3] == np.inf
    # line 1 meets line 0 at its own end (u = 1 on line 1, inside its arcs' extent + growth), above its arcs
    assert hi[1] == pytest.approx(1.0, abs=1e-9)
    # a line that is not usable (rejected) bounds nothing
    lo, hi = corner_bounds(origins, directions, extents, arcs, np.array([True, False, True, True]),
                           np.full(4, 0.01))
    assert hi[0] == np.inf

"""A line's 3D segment spans what its views see (core/pipeline/lines/multi_view_lines.py, step 6,
:func:`segment_extent`): the part one view alone sees beyond the other's arc is the edge's too."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.features.curved_segments import edge_map
from core.features.points import view_field_mask
from core.geometry.lines import plucker_from_points
from core.pipeline.lines.multi_view_lines import (LineStageOptions, _line_points, _ViewArcs, contradicts, corner_ends,
                                                  segment_extent, triangulate_line_tracks)
from tests.core.sphere_line_scenes import fisheye_camera, rectangle_image

#: a 2 m edge 2.5 m in front of the first camera; the second camera 0.8 m to the side and 0.5 m below it
A, B = np.array([-1.0, -0.4, 2.5]), np.array([1.0, 0.3, 2.5])
R2, T2 = np.eye(3), np.array([-0.8, 0.5, 0.0])


def test_the_union_spans_the_parts_that_share_the_seen_twice_part():
    intervals = np.array([[0.0, 1.0], [0.5, 3.0], [5.0, 6.0]])      # the third shares nothing with the others
    assert segment_extent(intervals, "seen_twice") == (0.5, 1.0)
    assert segment_extent(intervals, "union") == (0.0, 3.0)
    lo, hi = segment_extent(np.array([[0.0, 1.0], [2.0, 3.0]]), "union")
    assert not hi > lo                                                # no part seen twice: no segment
    with pytest.raises(InputError, match="segment_extent"):
        LineStageOptions(segment_extent="intersection")


def test_an_end_another_view_contradicts_falls_back_to_the_shared_part():
    """Three views' parts, shared [2, 6]: the longest runs on to 0 and 10; the second view contradicts the stretch
    below its part, so the segment starts where the shared part does; nothing contradicts the upper end."""
    intervals = np.array([[0.0, 10.0], [2.0, 6.0], [2.5, 5.0]])
    calls = []

    def contradicted(p, a, b):
        calls.append((p, a, b))
        return p == 1 and b <= 2.0

    assert segment_extent(intervals, "supported", contradicted) == (2.0, 10.0)
    assert (1, 0.0, 2.0) in calls and (1, 6.0, 10.0) in calls and (2, 6.0, 10.0) in calls
    assert segment_extent(intervals, "supported", lambda p, a, b: True) == (2.0, 6.0)     # the shared part
    assert segment_extent(intervals, "supported") == (0.0, 10.0)                       # nothing to check: union


#: a bright rectangle x in [-1, 1], y in [0.3, 1.0] on the plane z = 2 m in front of a camera at the origin
X0, X1, Y_EDGE, DEPTH = -1.0, 1.0, 0.3, 2.0


def _rectangle_view(camera, level: float) -> _ViewArcs:
    image = rectangle_image(camera, (X0, X1), (Y_EDGE, 1.0), DEPTH, (5.0, 5.1), None, 100.0 + level, 100.0)
    options = LineStageOptions()
    edges = edge_map(image, camera.view_field, options.detection)
    inside = view_field_mask(edges.edges.shape, camera.view_field, options.detection.margin_px) > 0
    ray = np.array([0.0, Y_EDGE, DEPTH]) / np.linalg.norm([0.0, Y_EDGE, DEPTH])
    return _ViewArcs(np.array([[0.0, DEPTH, -Y_EDGE]]) / np.hypot(DEPTH, Y_EDGE), ray[None], ray[None],
                     [np.zeros((50, 2))], np.eye(3), np.zeros(3), np.where(inside, edges.magnitude, np.float32(0.0)),
                     edges)


@pytest.mark.parametrize("level", [30.0, 120.0])
def test_a_view_contradicts_the_stretch_beyond_the_edge_and_not_the_edge(level):
    """The rectangle's top edge (a faint or a strong step): its image supports the stretch x in [-0.8, -0.3] and
    contradicts x in [1.1, 1.5] beyond the corner (uniform background); a view without an image contradicts
    nothing."""
    camera = fisheye_camera()
    line = plucker_from_points(np.array([X0, Y_EDGE, DEPTH]), np.array([X1, Y_EDGE, DEPTH]))
    origin, direction = _line_points(line)
    view = _rectangle_view(camera, level)

    def part(x0, x1):
        return tuple(sorted(((np.array([x0, x1]) - origin[0]) / direction[0]).tolist()))

    assert not contradicts(line, view, camera, *part(-0.8, -0.3), LineStageOptions())
    assert contradicts(line, view, camera, *part(1.1, 1.5), LineStageOptions())
    drawn = _ViewArcs(view.normals, view.first, view.last, view.pixels, view.R, view.t)
    assert not contradicts(line, drawn, camera, *part(1.1, 1.5), LineStageOptions())


def _drawn(camera, R, t, X0, X1) -> np.ndarray:
    px, visible = camera.rays_to_pixels(np.array([X0, X1]) @ R.T + t)
    assert np.all(visible)
    return np.asarray(px, float).reshape(4)


@pytest.mark.parametrize("extent, expected", [("supported", (A, B)), ("union", (A, B)),
                                              ("seen_twice", (A, 0.5 * (A + B)))])
def test_a_segment_reaches_the_end_only_one_view_sees(extent, expected):
    """The first view sees the whole edge, the second its first half (its arc breaks off in the middle): the
    segment spans the whole edge with the union (to 1 mm: the drawn end points are exact; drawn arcs have no image
    to contradict them, so "supported" is the union), the half both see with ``seen_twice``."""
    camera = fisheye_camera()
    R, t = np.stack([np.eye(3), R2]), np.stack([np.zeros(3), T2])
    track = {0: _drawn(camera, R[0], t[0], A, B), 1: _drawn(camera, R[1], t[1], A, 0.5 * (A + B))}
    result = triangulate_line_tracks([camera, camera], R, t, [track], LineStageOptions(segment_extent=extent))
    assert len(result) == 1, result.rejected
    ends = result.segments[0].reshape(2, 3)
    if ends[0] @ (B - A) > ends[1] @ (B - A):
        ends = ends[::-1]
    np.testing.assert_allclose(ends, np.array(expected), atol=1e-3)


def test_two_lines_that_end_near_their_corner_end_at_it():
    """An L junction: line 0 along x and line 1 along y meet at the origin, their segments stop 0.2 and 0.1 m short
    of it (the arcs' detection stops before a room's corner): both end at the corner. A third line crossing line 0
    in its middle (x = 1.5, a grid's X junction) and a fourth stopping short of it there (a T junction) move
    nothing, and a line 2 cm off the corner (beyond the tolerance) does not join it."""
    origins = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, 0.02]])
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    lo = np.array([0.2, 0.1, -1.0, 0.1, -2.0])
    hi = np.array([3.0, 2.0, 1.0, 1.0, -0.1])
    usable, tolerance, gap = np.array([True, True, True, False, False]), np.full(5, 0.01), np.full(5, 0.3)
    new_lo, new_hi = corner_ends(origins, directions, lo, hi, usable, tolerance, gap)
    assert new_lo[0] == pytest.approx(0.0, abs=1e-12) and new_lo[1] == pytest.approx(0.0, abs=1e-12)
    assert new_hi[0] == 3.0 and new_hi[1] == 2.0                  # the far ends meet no line that ends there
    assert (new_lo[2], new_hi[2]) == (-1.0, 1.0)                  # crosses line 0 in its middle: X junction
    # the T junction (line 3 usable): line 3 stops 0.1 m short of line 0, which runs on (its ends 1.3 and 1.5 m
    # away): neither moves
    usable[3] = True
    new_lo, new_hi = corner_ends(origins, directions, lo, hi, usable, tolerance, gap)
    assert new_lo[0] == pytest.approx(0.0, abs=1e-12) and new_hi[0] == 3.0 and new_lo[3] == 0.1
    # line 4 passes 2 cm from the corner, beyond the 1 cm tolerance: it moves nothing and is not moved
    usable[4] = True
    new_lo, new_hi = corner_ends(origins, directions, lo, hi, usable, tolerance, gap)
    assert new_hi[4] == -0.1 and new_lo[1] == pytest.approx(0.0, abs=1e-12)
    # ends farther than their gap from the corner stay
    new_lo, _ = corner_ends(origins, directions, lo, hi, usable, tolerance, np.full(5, 0.05))
    assert new_lo[0] == 0.2 and new_lo[1] == 0.1

"""Tracks of one 3D line joined over all their views (core/pipeline/lines/multi_view_lines.py, step 4,
:func:`merge_line_tracks`): an edge broken into two pieces in one view gives two tracks that share no arc; they
become one track over the views of both, the second piece of the broken view released, and a parallel edge 3 cm
away (about 4 px in the images: within the search, so the joined line's residuals decide) stays a line of its own."""

from __future__ import annotations

import numpy as np

from core.geometry.lines import plucker_from_points
from core.optim.sphere_line_ba import ray_pixel_jacobians
from core.pipeline.lines.multi_view_lines import merge_line_tracks
from core.solvers.sphere_line_triangulation import RayObservations, triangulate_lines_from_rays
from tests.core.sphere_line_scenes import fisheye_camera

#: camera centres (m, world = camera orientation), displaced across the lines (along x) so that their planes cut
CENTRES = np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.0], [0.2, -0.1, 0.4], [-0.3, 0.2, 0.2]])
DEPTH, Y_EDGE, Y_PARALLEL, SIGMA_PX = 2.0, 0.3, 0.33, 0.2


def _piece(camera, centre, y, x0, x1, rng):
    """Noisy pixels (40, 2) of the part x in [x0, x1] of the line (x, y, DEPTH) seen from ``centre``."""
    X = np.stack([np.linspace(x0, x1, 40), np.full(40, y), np.full(40, DEPTH)], axis=1)
    px, vis = camera.rays_to_pixels(X - centre)
    assert np.all(vis)
    return np.asarray(px, float) + rng.normal(0.0, SIGMA_PX, (40, 2))


def _scene():
    rng = np.random.default_rng(3)
    camera = fisheye_camera()
    R, t = np.repeat(np.eye(3)[None], len(CENTRES), axis=0), -CENTRES
    # arcs per view: the edge's left piece x in [-1, -0.2], its right piece [0.2, 1] (views 0 and 3), the parallel
    # edge's whole length
    arcs = {(0, 0): (Y_EDGE, -1.0, -0.2), (0, 1): (Y_EDGE, 0.2, 1.0), (1, 0): (Y_EDGE, -1.0, -0.2),
            (2, 0): (Y_EDGE, -1.0, -0.2), (3, 0): (Y_EDGE, 0.2, 1.0),
            (0, 2): (Y_PARALLEL, -1.0, 1.0), (1, 1): (Y_PARALLEL, -1.0, 1.0), (3, 1): (Y_PARALLEL, -1.0, 1.0)}
    cache = {}
    for (v, k), (y, x0, x1) in arcs.items():
        px = _piece(camera, CENTRES[v], y, x0, x1, rng)
        q, J = ray_pixel_jacobians(camera, px)
        cache[(v, k)] = (px, q, J)
    tracks = [{0: 0, 1: 0, 2: 0}, {0: 1, 3: 0}, {0: 2, 1: 1, 3: 1}]
    lines = []
    for track in tracks:                 # each track's own line, as step 4 triangulates it
        q = np.concatenate([cache[(v, k)][1] for v, k in track.items()])
        J = np.concatenate([cache[(v, k)][2] for v, k in track.items()])
        view = np.concatenate([np.full(len(cache[(v, k)][1]), v) for v, k in track.items()])
        obs = RayObservations(np.zeros(len(q), np.int64), view, q, J)
        lines.append(triangulate_lines_from_rays(R, t, obs, "qlin2").lines[0])
    return tracks, np.array(lines), R, t, cache


def test_two_tracks_of_a_broken_edge_become_one_over_all_their_views_and_a_parallel_edge_stays_apart():
    tracks, lines, R, t, cache = _scene()
    groups, released = merge_line_tracks(tracks, lines, R, t, cache, max_residual_px=1.5)
    assert [merged for merged, _ in groups] == [{0: 0, 1: 0, 2: 0, 3: 0}, {0: 2, 1: 1, 3: 1}]
    assert [first for _, first in groups] == [0, 2]
    assert released == {(0, 1)}, "the broken view's second piece is freed to join the merged line as a piece"


def test_no_track_is_joined_under_a_residual_bound_below_the_pixel_noise():
    """The same tracks with a bound of 0.05 px, under the pixels' noise of 0.2 px: the broken edge's pieces do not
    lie on each other's line within it, so nothing is joined (while each piece's own line is the edge's)."""
    tracks, lines, R, t, cache = _scene()
    groups, released = merge_line_tracks(tracks, lines, R, t, cache, max_residual_px=0.05)
    assert [merged for merged, _ in groups] == tracks and released == set()
    true = plucker_from_points(np.array([-1.0, Y_EDGE, DEPTH]), np.array([1.0, Y_EDGE, DEPTH]))
    for line in lines[:2]:
        cos = abs(line[3:] @ true[3:]) / np.linalg.norm(line[3:]) / np.linalg.norm(true[3:])
        assert np.degrees(np.arccos(min(1.0, cos))) < 1.0

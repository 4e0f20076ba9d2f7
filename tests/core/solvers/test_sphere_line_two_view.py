"""The two-view start of QLIN2 on rays (core/solvers/sphere_line_triangulation.py, _best_two_view): every line's
best meet of two view planes, found over the pairs of views that see it, is the one a plain loop over all view
pairs finds (the definition), also when lines are seen by different subsets of the views."""

from __future__ import annotations

import numpy as np

from core.geometry.lines import plucker_from_planes
from core.geometry.sphere_lines import moment_matrix, pixel_distances
from core.solvers.sphere_line_triangulation import RayObservations, _best_two_view, view_planes
from tests.core.sphere_line_scenes import fisheye_camera, make_scene


def _brute_force(R, t, obs):
    """Per line and per pair of views with 3 rays each: the meet of the two planes, its pixel error over all the
    line's rays; the lowest per line (lines (M, 6) with a positive first nonzero entry, errors (M,))."""
    planes, ok = view_planes(R, t, obs)
    M, V = ok.shape
    best, best_err = np.zeros((M, 6)), np.full(M, np.inf)
    B = moment_matrix(R, t)
    for m in range(M):
        rows = obs.line == m
        for i in range(V):
            for j in range(i + 1, V):
                if not (ok[m, i] and ok[m, j]):
                    continue
                line = plucker_from_planes(planes[m, i][None], planes[m, j][None])[0]
                line /= np.linalg.norm(line)
                a = np.einsum("nij,j->ni", B[obs.view[rows]], line)
                n = a / np.linalg.norm(a, axis=1, keepdims=True)
                err = float(np.sum(pixel_distances(obs.rays[rows], obs.ray_jacobians[rows], n) ** 2))
                if err < best_err[m]:
                    best[m], best_err[m] = line, err
    return best, best_err


def test_best_two_view_meet_is_the_brute_force_one_on_ragged_views():
    scene = make_scene(fisheye_camera(), sigma=0.5, seed=2)
    o = scene.obs
    rng = np.random.default_rng(0)
    # every line loses one or two of its views at random (each line keeps at least two)
    keep = np.ones(len(o.line), bool)
    for m in range(o.n_lines):
        views = np.unique(o.view[o.line == m])
        for v in rng.choice(views, size=min(len(views) - 2, int(rng.integers(1, 3))), replace=False):
            keep &= ~((o.line == m) & (o.view == v))
    obs = RayObservations(o.line[keep], o.view[keep], o.rays[keep], o.ray_jacobians[keep])
    lines, errors = _best_two_view(scene.R, scene.t, obs, "pixel", obs.n_lines)
    ref_lines, ref_errors = _brute_force(scene.R, scene.t, obs)
    assert np.all(np.isfinite(ref_errors))
    np.testing.assert_allclose(errors, ref_errors, rtol=1e-9)
    np.testing.assert_allclose(lines, ref_lines, atol=1e-12)

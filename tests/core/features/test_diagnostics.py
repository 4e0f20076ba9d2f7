"""Match diagnostics: ring membership, coverage cells, inliers of the first model on synthetic matches."""

import math

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.features.diagnostics import (DiagnosticsOptions, coverage_cells, match_diagnostics, ring_index,
                                       visible_cells)
from core.geometry.rotations import so3_exp
from core.viewfield.precalibration import ViewField

VF = ViewField((400.0, 300.0), (300.0, 270.0), 20.0)
CAMERA = Camera(make_model("equiangular", theta_max=math.radians(95.0), r_max=VF.r_max), [], VF)


def test_rings_have_equal_areas_and_follow_the_precalibrated_radius():
    rng = np.random.default_rng(0)
    # uniform in the precalibrated disk -> a third in each ring (3 sigma of a binomial: 0.02)
    r = VF.r_max * np.sqrt(rng.uniform(size=30000))
    a = rng.uniform(0, 2 * np.pi, size=r.size)
    pix = VF.from_precalibrated(np.stack([r * np.cos(a), r * np.sin(a)], axis=1))
    counts = np.bincount(ring_index(pix, VF), minlength=3) / r.size
    np.testing.assert_allclose(counts, 1 / 3, atol=0.02)
    # just inside / outside the boundaries r_max/sqrt(3) and r_max*sqrt(2/3)
    radii = VF.r_max * np.array([1 / math.sqrt(3) - 1e-6, 1 / math.sqrt(3) + 1e-6,
                                 math.sqrt(2 / 3) - 1e-6, math.sqrt(2 / 3) + 1e-6, 1.2])
    pix = VF.from_precalibrated(np.stack([radii * math.cos(0.3), radii * math.sin(0.3)], axis=1))
    np.testing.assert_array_equal(ring_index(pix, VF), [0, 1, 1, 2, 2])
    cells = coverage_cells(pix, VF, 4)
    assert cells.shape == (3, 4) and cells.sum() == 5 and cells[:, 0].tolist() == [1, 2, 2]


def test_cells_outside_a_clipped_image_are_not_visible():
    vf = ViewField.circle(386.0, 240.0, 400.0)  # a circle clipped hard at top and bottom
    vis = visible_cells(vf, (748, 480), 8)
    assert vis[0].all() and vis[1].all()
    # the outer ring (r from 327 to 400 px) leaves the 480 px high image above and below the centre:
    # sectors 1-2 (below, y down) and 5-6 (above); left and right it is still inside the 748 px width
    np.testing.assert_array_equal(vis[2], [True, False, False, True, True, False, False, True])


def test_inliers_of_the_first_model_are_the_true_ones():
    rng = np.random.default_rng(1)
    R, t = so3_exp(np.array([0.05, 0.4, -0.1])), np.array([0.9, 0.0, 0.43])
    t /= np.linalg.norm(t)
    d = rng.normal(size=(4000, 3))
    X = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(3, 8, size=(4000, 1))
    p1, v1 = CAMERA.rays_to_pixels(X)
    p2, v2 = CAMERA.rays_to_pixels(X @ R.T + t)
    both = v1 & v2
    p1, p2 = p1[both][:300], p2[both][:300]
    sigma = 0.3  # px; at ~3.6 px/deg (300 px for 95 deg) far below the 0.3 deg threshold
    p1 = p1 + sigma * rng.normal(size=p1.shape)
    p2 = p2 + sigma * rng.normal(size=p2.shape)
    n_out = 200
    out1 = VF.from_precalibrated(rng.uniform(-180, 180, size=(n_out, 2)))
    out2 = VF.from_precalibrated(rng.uniform(-180, 180, size=(n_out, 2)))
    xy = np.concatenate([np.concatenate([p1, p2], 1), np.concatenate([out1, out2], 1)])
    truth = np.arange(len(xy)) < len(p1)
    d = match_diagnostics(xy, CAMERA, VF, (800, 600), options=DiagnosticsOptions(seed=3))
    assert d.n_tentative == 500
    recall = (d.inlier_mask & truth).sum() / truth.sum()
    false_rate = (d.inlier_mask & ~truth).sum() / n_out
    assert recall > 0.97 and false_rate < 0.08  # random pairs fall near an epipolar curve rarely
    assert abs(d.inlier_ratio - d.n_inliers / 500) < 1e-12
    np.testing.assert_array_equal(d.ring_inliers, np.bincount(ring_index(xy[d.inlier_mask, :2], VF),
                                                              minlength=3))
    assert d.all_rings_covered and d.ring_coverage.min() > 0.5


def test_too_few_matches_give_no_model_and_no_inliers():
    xy = np.array([[400.0, 300.0, 410.0, 300.0]] * 5)
    d = match_diagnostics(xy, CAMERA, VF, (800, 600))
    assert d.E is None and d.n_inliers == 0 and not d.all_rings_covered

"""The RANSAC adapters of the autocalibration solvers, alone and inside core.robust's loop."""

from __future__ import annotations

import math

import numpy as np

from core.cameras.registry import make_model
from core.robust.estimator import Estimator
from core.robust.ransac import RansacOptions, ransac
from core.robust.estimators import ParacatadioptricEstimator, RadialQepEstimator
from core.solvers.radial_qep import RadialProblem
from tests.core.solver_scenes import crb_std, essential_distance, make_camera, two_view

R_MAX = 600.0


def _outliers(s, n_out, rng):
    """Replace the last n_out matches of image 2 by random points of the view field."""
    u2 = s.u2.copy()
    ang = rng.uniform(0, 2 * np.pi, n_out)
    rad = R_MAX * np.sqrt(rng.uniform(0, 1, n_out))
    u2[-n_out:] = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return u2


def test_radial_estimator_residuals_separate_inliers_from_outliers():
    rng = np.random.default_rng(0)
    th = math.radians(98.0)
    constants = {"theta_max": th, "r_max": R_MAX}
    cam = make_camera("fisheye_rational_1p", [0.07 / R_MAX ** 2], R_MAX, constants=constants)
    s = two_view(cam, 60, rng)
    u2 = _outliers(s, 10, rng)
    prob = RadialProblem.for_model(make_model("fisheye_rational_1p", **constants), R_MAX, th)
    est = RadialQepEstimator(prob, s.u1, u2)
    assert isinstance(est, Estimator) and est.sample_size == 9
    models = est.generate_models(np.arange(9))
    res = est.residuals_batch(models)
    assert res.shape == (len(models), 60)
    best = models[int(np.argmin(np.median(res, axis=1)))]
    assert abs(best.params[0] - cam.params[0]) < 1e-6 * abs(cam.params[0])
    r = est.residuals(best)
    assert np.all(r[:50] < 1e-6) and np.all(r[50:] > 1e-3)
    # a degenerate sample: rejected before solving, and no models if solved anyway
    dup = np.array([0, 1, 2, 3, 4, 5, 6, 7, 7])
    assert not est.is_sample_valid(dup)
    assert est.generate_models(dup) == []


def test_refine_on_noisy_inliers_is_within_the_noise_bound():
    rng = np.random.default_rng(1)
    sigma = 0.5
    th = math.radians(96.0)
    constants = {"theta_max": th, "r_max": R_MAX}
    cam = make_camera("fisheye_rational_1p", [-0.06 / R_MAX ** 2], R_MAX, constants=constants)
    s = two_view(cam, 200, rng)
    std = crb_std(cam, s, s.u1, s.u2, sigma, free=(0,))[0]
    u1 = s.u1 + sigma * rng.normal(size=s.u1.shape)
    u2 = s.u2 + sigma * rng.normal(size=s.u2.shape)
    prob = RadialProblem.for_model(make_model("fisheye_rational_1p", **constants), R_MAX, th)
    est = RadialQepEstimator(prob, u1, u2)
    start = est.generate_models(np.arange(9))
    assert start
    refined = est.refine(start[0], np.ones(200, bool))
    assert refined is not None
    assert abs(refined.params[0] - cam.params[0]) < 5 * std
    assert essential_distance(refined.E, s.E) < 0.01
    assert est.refine(start[0], np.arange(200) < 5) is None      # too few inliers


def test_ransac_with_the_paracatadioptric_estimator_finds_the_inliers():
    rng = np.random.default_rng(2)
    sigma = 0.5
    a = R_MAX / math.tan(0.5 * math.radians(104.0))
    cam = make_camera("paracatadioptric", [a], R_MAX)
    s = two_view(cam, 150, rng)
    u1 = s.u1 + sigma * rng.normal(size=s.u1.shape)
    u2 = _outliers(s, 30, rng) + sigma * rng.normal(size=s.u2.shape)
    est = ParacatadioptricEstimator(u1, u2, R_MAX)
    # threshold: 4 sigma of the angular residual, sigma_angle ~ sigma_px * dtheta/dr at the rim
    threshold = 4 * sigma * 2 * a / (a * a + R_MAX ** 2) * math.sqrt(2)
    result = ransac(est, 150, RansacOptions(threshold=threshold, seed=3, max_iterations=300))
    truth = np.arange(150) < 120
    found = result.inlier_mask
    assert np.sum(found & truth) >= 0.95 * 120
    assert np.sum(found & ~truth) <= 2
    assert abs(result.model.params[0] - a) < 0.01 * a

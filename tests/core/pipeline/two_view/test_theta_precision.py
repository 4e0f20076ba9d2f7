"""The two-view standard error of θ(r) (core.pipeline.two_view.influence): the block jackknife over parts of the image
beside the adjustment's own, and the warning that two views do not determine θ(r) to the issue's 0.5 deg."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_optimal
from core.pipeline.multi_view.lens_uncertainty import two_view_theta_deviation
from core.pipeline.two_view.influence import (THETA_GOAL_DEG, precision_radii, spatial_blocks, theta_precision,
                                              theta_precision_warning)
from core.pipeline.two_view.judges import lens_determined
from core.pipeline.two_view.lens_choice import adjust_candidate
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

R_MAX = 480.0
VF = ViewField((640.0, 512.0), (R_MAX, R_MAX), 0.0)
SCENE = box_room(seed=1, n_surface=4000, n_clutter=800)


def equisolid() -> Camera:
    model = make_model("equisolid")
    return Camera(model, model.initial_params(R_MAX, math.radians(100.0)), VF)


def _adjusted(n_inliers: int, sigma: float, shared_px: float = 0.0):
    """The ML two-view adjustment (equisolid 200 deg, clean inliers at ``sigma`` px, started at the truth) and its
    precision; ``shared_px``: besides, every part of image 2 (the cells of the block jackknife) shifted by one
    random offset of that standard deviation, an error its matches share."""
    cam = equisolid()
    data = make_two_view(cam, SCENE, kind="general", sigma=sigma, outlier_fraction=0.0, n_inliers=n_inliers, seed=5)
    m = data.matches.copy()
    if shared_px:
        cells = spatial_blocks(cam, m[:, 2:])
        m[:, 2:] += np.random.default_rng(3).normal(0.0, shared_px, (cells.max() + 1, 2))[cells]
    tri = triangulate_optimal(cam.pixels_to_rays(m[:, :2]), cam.pixels_to_rays(m[:, 2:]), Rigid3(data.R, data.t), 0.2)
    m = m[tri.valid_mask]
    best = adjust_candidate("equisolid", cam, (), data.R, data.t, tri.points[tri.valid_mask], m[:, :2], m[:, 2:])
    precision = theta_precision(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:])
    error_deg = np.degrees(np.abs(best.camera.theta_of_r(precision.radii) - cam.theta_of_r(precision.radii)))
    return precision, error_deg, (best, m)


def test_the_block_standard_error_follows_the_adjustments_under_independent_noise():
    precision, _, _ = _adjusted(500, 0.5)
    assert precision.n_blocks >= 15
    ratio = precision.blocks_std[-1] / precision.model_std[-1]
    assert 0.5 < ratio < 2.0
    assert np.all(precision.theta_std >= precision.model_std)


def test_an_error_shared_by_parts_of_the_image_widens_the_standard_error_to_cover_it():
    precision, error_deg, _ = _adjusted(500, 0.2, shared_px=0.5)
    model, reported = np.degrees(precision.model_std[-1]), np.degrees(precision.theta_std[-1])
    # the adjustment's own standard error does not cover the error at the rim; the reported one does
    assert error_deg[-1] > 3.0 * model
    assert error_deg[-1] < 3.0 * reported
    assert reported > 1.3 * model


@pytest.mark.parametrize("n_inliers, sigma", [(100, 0.5), (300, 0.5), (500, 0.25)])
def test_the_warning_and_the_verdict_say_when_two_views_do_not_determine_theta(n_inliers, sigma):
    """The warning: 3 deviations over 0.5 deg somewhere up to 0.95 r_max (the two-view goal); the verdict: over 1 deg
    up to 0.85 r_max (the many-view goal), so a doubtful verdict always comes with the warning."""
    precision, _, (best, m) = _adjusted(n_inliers, sigma)
    deviation = two_view_theta_deviation(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:],
                                         precision_radii(best.camera))
    # the refinement's covariance is the influence's own; the sandwich over parts of the image its block jackknife
    assert np.allclose(deviation.covariance_deg, np.degrees(precision.model_std), rtol=1e-3)
    assert np.allclose(deviation.images_deg, np.degrees(precision.blocks_std), rtol=0.25)
    r_max = best.camera.r_max
    warned = bool(np.any(3.0 * deviation.std_deg > THETA_GOAL_DEG))
    doubted = bool(np.any(3.0 * deviation.std_deg[deviation.r_px <= 0.85 * r_max + 1e-9] > 1.0))
    assert (n_inliers, warned, doubted) in ((100, True, True), (300, True, False), (500, False, False))
    warning = theta_precision_warning(deviation, r_max)
    verdict = lens_determined(deviation, r_max)
    assert (warning is not None) is warned
    assert (verdict.status == "doubtful") is doubted
    if warned:
        assert warning.startswith(f"two views do not determine θ(r) to {THETA_GOAL_DEG:g} deg")
        assert f"at {precision.radii[-1]:.0f} px" in warning
    if doubted:
        assert verdict.reasons[0].startswith("the calibration is not trustworthy: the views do not determine the lens")
        assert "1 deg a calibration of a real camera is to reach" in verdict.reasons[0]

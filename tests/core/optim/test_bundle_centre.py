"""The view-field centre refined in the point bundle adjustment with a prior (core/optim/bundle.py, CentrePrior):
synthetic fish-eye sequences whose detected centre is deliberately offset from the rendering camera's."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.optim.blocks import ParameterBlock
from core.optim.bundle import BundleError, BundleEvaluator, BundleOptions, BundleProblem, CentrePrior, bundle_adjust
from core.optim.lm import LMOptions, levenberg_marquardt
from core.synthetic import box_room, observe, sequence
from tests.core.bundle_scenes import Truth, make_truth, perturb_poses, registry_camera, rms_bound
from tests.core.optim.test_bundle_jacobians import numeric_jacobian

SIGMA = 0.5
OFFSET = np.array([12.0, -9.0])          # 15 px: the detected centre is this far from the lens's


def _offset_start(truth, seed=3):
    """The truth's problem started from a camera whose centre is OFFSET px off (the lens parameters true), poses
    and points perturbed."""
    rng = np.random.default_rng(seed)
    full = truth.camera.full_params.copy()
    full[-2:] += OFFSET
    start = truth.camera.with_full_params(full)
    points = truth.points + rng.normal(scale=0.02, size=truth.points.shape)
    return start, perturb_poses(truth.poses, rng, 0.5, 0.02), points


@pytest.fixture(scope="module")
def sequence_truth():
    """10 views of the box room on a random walk, each turned by up to 60 degrees: views that look different
    ways fix the centre to about 0.1 px (with up to 10 degrees it is 0.3-0.4 px, an almost common rotation)."""
    cam = registry_camera()
    rng = np.random.default_rng(5)
    scene = box_room(rng, n_surface=600, n_clutter=120)
    poses = sequence(10, "random", length=2.0, seed=rng, max_rotation_deg=60.0)
    obs = observe(cam, poses, scene.points, SIGMA, rng)
    keep = obs.visible.sum(axis=0) >= 2
    img, pt = np.nonzero(obs.visible[:, keep])
    observations = np.column_stack([img, pt, obs.pixels[:, keep][img, pt]])
    return Truth(cam, poses, scene.points[keep], observations, obs.pixels_true[:, keep][img, pt], SIGMA)


def _theta_error_deg(cam, truth_cam):
    r = np.linspace(0.0, truth_cam.r_max, 60)
    return float(np.degrees(np.abs(cam.theta_of_r(r) - truth_cam.theta_of_r(r))).max())


def test_an_offset_centre_is_recovered_and_the_lens_no_longer_absorbs_it(sequence_truth):
    """A 15 px centre error, the prior about the wrong detection with sigma 20 px: the centre comes back to within
    0.5 px (and within 4 of its reported standard deviations), the residual RMS reaches the ML bound of a model
    with the centre free, and theta(r) is better than with the wrong centre kept fixed."""
    truth = sequence_truth
    start, poses, points = _offset_start(truth)
    prior = CentrePrior([start.view_field.center], 20.0, SIGMA)
    free = bundle_adjust(BundleProblem(start, poses, points, truth.observations, centre_prior=prior))
    fixed = bundle_adjust(BundleProblem(start, poses, points, truth.observations),
                          BundleOptions(freeze_intrinsics=("centre",)))
    err = np.subtract(free.camera.view_field.center, truth.camera.view_field.center)
    assert np.hypot(*err) < 0.5, err
    assert np.all(np.abs(err) < 4 * free.intrinsics_std[0][-2:])
    assert np.all(free.intrinsics_std[0][-2:] > 0)
    N = 2 * len(truth.observations)
    d = 3 * len(truth.points) + 6 * len(truth.poses) - 7 + len(truth.camera.params) + 2
    assert abs(free.rms_px - rms_bound(SIGMA, N, d)) <= 0.05 * rms_bound(SIGMA, N, d)
    assert fixed.rms_px > 1.05 * free.rms_px                    # the wrong centre shows in the residuals
    assert _theta_error_deg(free.camera, truth.camera) < 0.1
    assert _theta_error_deg(free.camera, truth.camera) < 0.5 * _theta_error_deg(fixed.camera, truth.camera)


def test_the_prior_weighs_as_its_standard_deviation_says(sequence_truth):
    """The centre from the data alone (c_d, std s_d) combined with a prior (c_p, std s_p) lands where two Gaussian
    measurements combine, per coordinate (c_d / s_d² + c_p / s_p²) / (1 / s_d² + 1 / s_p²), with a standard
    deviation below both; a prior as wide as the data's own uncertainty pulls the centre about half-way."""
    truth = sequence_truth
    start, poses, points = _offset_start(truth, seed=4)
    data = bundle_adjust(BundleProblem(start, poses, points, truth.observations), BundleOptions(loss="linear"))
    c_d, s_d = np.array(data.camera.view_field.center), data.intrinsics_std[0][-2:]
    c_p = c_d + 3.0 * s_d * np.array([1.0, -1.0])               # a prior 3 sigma away in both coordinates
    prior = CentrePrior([c_p], s_d, data.sigma)
    both = bundle_adjust(BundleProblem(start, poses, points, truth.observations, centre_prior=prior),
                         BundleOptions(loss="linear"))
    expected = (c_d / s_d ** 2 + c_p / s_d ** 2) / (2 / s_d ** 2)
    moved = np.array(both.camera.view_field.center) - c_d
    # the marginal combination ignores the centre's correlations with the lens and the poses: within 25 %
    assert np.all(np.abs(moved - (expected - c_d)) <= 0.25 * np.abs(expected - c_d)), (moved, expected - c_d)
    s_both = both.intrinsics_std[0][-2:]
    assert np.all(s_both < s_d) and np.all(s_both > 0.5 * s_d)    # about s_d / sqrt(2)


def test_a_tight_prior_holds_the_centre_and_a_frozen_centre_ignores_it(sequence_truth):
    truth = sequence_truth
    start, poses, points = _offset_start(truth)
    tight = CentrePrior([start.view_field.center], 1e-3, SIGMA)
    held = bundle_adjust(BundleProblem(start, poses, points, truth.observations, centre_prior=tight))
    assert np.hypot(*np.subtract(held.camera.view_field.center, start.view_field.center)) < 0.01
    # the prior's 1e-3 px in units of the observations' noise as the adjustment estimates it (sigma-hat)
    assert np.all(held.intrinsics_std[0][-2:] <= 1.01e-3 * held.sigma / SIGMA)
    # frozen: the same adjustment as without any prior, to the last bit
    frozen = BundleOptions(freeze_intrinsics=("centre",), max_iterations=5)
    a = bundle_adjust(BundleProblem(start, poses, points, truth.observations, centre_prior=tight), frozen)
    b = bundle_adjust(BundleProblem(start, poses, points, truth.observations), frozen)
    assert a.final_cost == b.final_cost and np.array_equal(a.camera.full_params, b.camera.full_params)
    assert a.residuals.shape == (len(truth.observations), 2) and a.n_residuals == b.n_residuals


def test_one_lens_with_a_centre_per_image_each_held_by_its_prior(sequence_truth):
    """share_model: one lens, a centre per image group; each keeps its own prior (the second group's detection
    10 px off comes back to the truth, the first stays where it was right)."""
    from core.cameras.base import Camera
    truth = sequence_truth
    cam = truth.camera
    full = cam.full_params.copy()
    full[-2:] += [-8.0, 6.0]
    cams = [cam, cam.with_full_params(full)]
    index = np.array([0] * 5 + [1] * 5)
    obs = truth.observations
    prior = CentrePrior([c.view_field.center for c in cams], 15.0, SIGMA)
    res = bundle_adjust(BundleProblem(cams, truth.poses, truth.points, obs, camera_index=index, share_model=True,
                                      centre_prior=prior))
    for est in res.cameras:
        assert np.hypot(*np.subtract(est.view_field.center, cam.view_field.center)) < 0.5
    assert isinstance(res.cameras[1], Camera)


@pytest.mark.parametrize("residual", ["pixel", "angular"])
@pytest.mark.parametrize("shared", [False, True])
def test_prior_jacobians_match_central_differences(residual, shared):
    cam = registry_camera("fisheye_asin", 190.0)
    truth = make_truth(3, sigma=0.5, n_points=40, seed=2, camera=cam)
    full = cam.full_params.copy()
    full[-2:] += [4.0, -3.0]
    if shared:
        cams = [cam, cam.with_full_params(full)]
        problem = BundleProblem(cams, truth.poses, truth.points, truth.observations, camera_index=np.array([0, 1, 1]),
                                share_model=True, centre_prior=CentrePrior([[510.0, 512.0], [525.0, 500.0]],
                                                                           [[2.0, 3.0], [5.0, 1.5]], 0.7))
        blocks = ("model", "centre_0", "centre_1")
    else:
        problem = BundleProblem(cam.with_full_params(full), truth.poses, truth.points, truth.observations,
                                centre_prior=CentrePrior([[510.0, 512.0]], [2.0, 3.0], 0.7))
        blocks = ("camera_0",)
    ev = BundleEvaluator(problem, residual)
    values = ev.initial_values()
    r, jac = ev(values)
    M = len(truth.observations)
    assert r.shape == (2 * M + 2 * len(problem.cameras),)
    # the prior rows are sigma_px (c - c_prior) / sigma_c
    c0 = np.array(problem.cameras[-1].view_field.center)
    assert np.allclose(r[-2:], 0.7 * (c0 - problem.centre_prior.centres_px[-1]) / problem.centre_prior.std_px[-1])
    for block in blocks:
        dense = jac[block].to_sparse(r.size, 1).toarray()
        num = numeric_jacobian(ev, values, block)
        assert np.all(np.abs(dense - num).max(axis=0) <= 1e-5 * np.maximum(np.abs(num).max(axis=0), 1e-6)), block
    assert not jac["poses"].to_sparse(r.size, 3).toarray()[2 * M:].any()


def test_the_loss_leaves_the_prior_rows_squared():
    """robust_rows: a Cauchy loss on the data rows only. One unknown x, one datum at 10 (robust) and one prior
    at 0 with weight 0.5 (squared), scale 1: the prior is not cut off, so x sits near the prior; with the loss on
    both rows the prior is the one cut off and x stays near the datum."""
    def residuals(values):
        x = values["x"][0, 0]
        return np.array([x - 10.0, 0.5 * x]), {"x": np.array([[1.0], [0.5]])}

    both = levenberg_marquardt(residuals, [ParameterBlock("x", np.array([[10.0]]))],
                               LMOptions(loss="cauchy", loss_scale=1.0))
    data_only = levenberg_marquardt(residuals, [ParameterBlock("x", np.array([[10.0]]))],
                                    LMOptions(loss="cauchy", loss_scale=1.0, robust_rows=1))
    assert abs(both.values["x"][0, 0] - 10.0) < 1.0          # everything robust: the prior is cut off
    assert abs(data_only.values["x"][0, 0]) < 1.0             # the prior squared: it wins over the outlier
    with pytest.raises(InputError, match="robust_rows"):
        LMOptions(robust_rows=-1)


def test_bad_priors_are_clear_errors():
    cam = registry_camera()
    truth = make_truth(2, SIGMA, n_points=60, seed=1, camera=cam)
    with pytest.raises(BundleError, match="std_px"):
        CentrePrior([[1.0, 2.0]], 0.0)
    with pytest.raises(BundleError, match="centres_px"):
        CentrePrior([[1.0, np.nan]], 1.0)
    with pytest.raises(BundleError, match="pixel_sigma_px"):
        CentrePrior([[1.0, 2.0]], 1.0, -1.0)
    with pytest.raises(BundleError, match="2 centres for 1 cameras"):
        BundleProblem(cam, truth.poses, truth.points, truth.observations,
                      centre_prior=CentrePrior([[1.0, 2.0], [3.0, 4.0]], 1.0))

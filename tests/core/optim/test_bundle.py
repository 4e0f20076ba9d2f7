"""Point bundle adjustment (core/optim/bundle.py) on synthetic fish-eye scenes with known ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations, so3_exp, so3_log
from core.geometry.transforms import relative_pose
from core.jobs import Cancelled, RecordingReporter
from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust
from core.synthetic import random_pixels_in_view_field
from tests.core.bundle_scenes import (make_truth, perturb_camera, perturb_poses, registry_camera,
                                      rms_bound)

SIGMA = 0.5


def _n_free(truth, n_intrinsics):
    """d = 3 P + 6 V - 7 (similarity gauge) + free intrinsics, counted independently of the code."""
    return 3 * len(truth.points) + 6 * len(truth.poses) - 7 + n_intrinsics


def _perturbed_problem(truth, seed, camera=None):
    rng = np.random.default_rng(seed)
    cam = camera or perturb_camera(truth.camera, rng)
    poses = perturb_poses(truth.poses, rng)
    points = truth.points + rng.normal(scale=0.03, size=truth.points.shape)
    return truth.problem(camera=cam, poses=poses, points=points)


@pytest.mark.parametrize("n_views,n_points", [(2, 700), (10, 300)])
def test_rms_reaches_the_ml_bound_from_a_perturbed_start(n_views, n_points):
    truth = make_truth(n_views, SIGMA, n_points=n_points, seed=11)
    res = bundle_adjust(_perturbed_problem(truth, 1))
    N = 2 * len(truth.observations)
    bound = rms_bound(SIGMA, N, _n_free(truth, 4))
    assert res.termination in ("cost_tol", "step_tol", "gradient_tol")
    assert abs(res.rms_px - bound) <= 0.05 * bound, (res.rms_px, bound)
    assert res.rms_px < 0.2 * np.sqrt(2 * res.initial_cost / N)        # it did move from a bad start
    assert res.n_residuals == N and res.n_free == _n_free(truth, 4)
    # the camera is recovered: theta(r) over the view field within a fraction of a degree
    r = np.linspace(0, truth.camera.r_max, 50)
    err_deg = np.degrees(np.abs(res.camera.theta_of_r(r) - truth.camera.theta_of_r(r)))
    # within 4 predicted standard deviations (checked against a Monte-Carlo spread in its own test)
    assert np.all(np.abs(res.camera.full_params - truth.camera.full_params) < 4 * res.intrinsics_std[0])
    assert err_deg.max() < 0.3
    # relative rotations are recovered (the scale of the start is kept by the gauge; rotations do not care)
    for est, true in zip(res.poses, truth.poses):
        assert np.degrees(angle_between_rotations(est.R, true.R)) < 0.1


def test_gauge_keeps_first_pose_and_one_baseline_coordinate():
    truth = make_truth(3, SIGMA, n_points=200, seed=12)
    problem = _perturbed_problem(truth, 2)
    res = bundle_adjust(problem)
    p0, p1 = problem.poses[0], problem.poses[1]
    assert np.array_equal(res.poses[0].R, p0.R) and np.array_equal(res.poses[0].t, p0.t)
    k = int(np.argmax(np.abs(p1.t - p1.R @ p0.R.T @ p0.t)))
    assert res.poses[1].t[k] == p1.t[k]
    assert np.abs(res.poses[1].t - p1.t).max() > 1e-4       # the others did move


@pytest.mark.parametrize("groups,changed", [(("scale",), (1, 2, 3)), (("centre",), (0, 1)),
                                            (("scale", "distortion"), (2, 3)), (("all",), ())])
def test_frozen_groups_stay_exactly_unchanged(groups, changed):
    truth = make_truth(2, SIGMA, n_points=300, seed=13)
    start = perturb_camera(truth.camera, np.random.default_rng(3), fraction=0.02)
    res = bundle_adjust(_perturbed_problem(truth, 3, camera=start), BundleOptions(freeze_intrinsics=groups))
    frozen = [i for i in range(4) if i not in changed]
    assert np.array_equal(res.camera.full_params[frozen], start.full_params[frozen])
    assert np.all(np.abs(res.camera.full_params[list(changed)] - start.full_params[list(changed)]) > 1e-6)
    assert np.all(res.intrinsics_std[0][frozen] == 0)


def _with_outliers(truth, fraction, seed):
    rng = np.random.default_rng(seed)
    obs = truth.observations.copy()
    bad = rng.random(len(obs)) < fraction
    obs[bad, 2:] = random_pixels_in_view_field(truth.camera.view_field, int(bad.sum()), rng)
    return obs, bad


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_loss_recovers_with_ten_percent_gross_outliers(loss):
    truth = make_truth(4, SIGMA, n_points=800, seed=14)
    obs, bad = _with_outliers(truth, 0.10, 5)
    start = _perturbed_problem(truth, 4)
    problem = BundleProblem(start.cameras, start.poses, start.points3d, obs)
    res = bundle_adjust(problem, BundleOptions(loss=loss, loss_scale_px=1.0))
    r = np.linspace(0, truth.camera.r_max, 50)
    err = np.degrees(np.abs(res.camera.theta_of_r(r) - truth.camera.theta_of_r(r))).max()
    assert err < 0.25
    # the ideal classification: within 3 px of the true pixel, and the point keeps two such observations
    pt = obs[:, 1].astype(int)
    near = np.linalg.norm(obs[:, 2:] - truth.pixels_true, axis=1) <= 3.0
    ideal = near & (np.bincount(pt[near], minlength=len(truth.points)) >= 2)[pt]
    assert not np.any(res.inlier_mask & ~near)                 # no gross outlier accepted
    # a point with two observations, one of them gross, cannot tell which one is right: a few are lost
    assert np.mean(~res.inlier_mask[ideal]) < 0.05
    # the RMS over the inliers is the ML value of the inlier problem
    n_pts = int(np.sum(np.bincount(pt[res.inlier_mask], minlength=len(truth.points)) >= 2))
    N = 2 * int(res.inlier_mask.sum())
    bound = rms_bound(SIGMA, N, 3 * n_pts + 6 * 4 - 7 + 4)
    assert abs(res.rms_px - bound) < 0.05 * bound, (res.rms_px, bound)
    # the same data with the linear loss is ruined (the test can tell the difference)
    plain = bundle_adjust(problem, BundleOptions(loss="linear", max_iterations=30))
    assert np.degrees(np.abs(plain.camera.theta_of_r(r) - truth.camera.theta_of_r(r))).max() > 10 * err


def test_angular_residuals_converge_and_agree_with_pixels():
    truth = make_truth(3, SIGMA, n_points=300, seed=15)
    problem = _perturbed_problem(truth, 6)
    ang = bundle_adjust(problem, BundleOptions(residual="angular"))
    pix = bundle_adjust(problem)
    r = np.linspace(0, truth.camera.r_max, 50)
    assert np.degrees(np.abs(ang.camera.theta_of_r(r) - truth.camera.theta_of_r(r))).max() < 0.2
    # near-ML in either metric: the angular fit's pixel RMS is within a few percent of the pixel fit's
    assert pix.rms_px <= ang.rms_px <= 1.05 * pix.rms_px
    assert ang.rms_angular_deg <= pix.rms_angular_deg * 1.0000001 or \
        ang.rms_angular_deg <= 1.02 * pix.rms_angular_deg
    assert ang.residuals.shape == (len(truth.observations), 2)
    assert np.abs(ang.residuals).max() < np.radians(1.0)       # radians, not pixels


def test_per_image_cameras_of_different_models():
    fish = registry_camera("fisheye_asin", 190.0)
    para = registry_camera("paracatadioptric", 210.0)
    truth_f = make_truth(2, SIGMA, n_points=500, seed=16, camera=fish)
    # the same poses and points seen by a paracatadioptric camera in image 1
    px_para, vis = para.rays_to_pixels(truth_f.poses[1].apply(truth_f.points))
    rng = np.random.default_rng(7)
    obs = truth_f.observations.copy()
    in1 = obs[:, 0] == 1
    pt1 = obs[in1, 1].astype(int)
    ok = vis[pt1] & para.view_field.contains(px_para[pt1], margin=2.0)
    obs[np.flatnonzero(in1), 2:] = px_para[pt1] + SIGMA * rng.normal(size=(len(pt1), 2))
    keep = ~in1 | np.isin(np.arange(len(obs)), np.flatnonzero(in1)[ok])
    obs = obs[keep]
    seen = np.bincount(obs[:, 1].astype(int), minlength=len(truth_f.points))
    obs = obs[seen[obs[:, 1].astype(int)] >= 2]
    starts = [perturb_camera(fish, rng, 0.03), perturb_camera(para, rng, 0.03)]
    problem = BundleProblem(starts, perturb_poses(truth_f.poses, rng), truth_f.points, obs)
    res = bundle_adjust(problem)
    r = np.linspace(0, fish.r_max, 50)
    for est, true in zip(res.cameras, (fish, para)):
        assert est.model.name == true.model.name
        assert np.degrees(np.abs(est.theta_of_r(r) - true.theta_of_r(r))).max() < 0.3
    assert abs(res.rms_px - SIGMA * np.sqrt(0.25)) < 0.1 * SIGMA


@pytest.mark.slow
def test_standard_deviations_agree_with_monte_carlo_spread():
    truth = make_truth(3, SIGMA, n_points=150, seed=17)
    estimates, predicted, pose2, pose2_std = [], [], [], []
    rng = np.random.default_rng(8)
    R2 = truth.poses[2].R
    for _ in range(40):
        obs = truth.observations.copy()
        obs[:, 2:] = truth.pixels_true + SIGMA * rng.normal(size=truth.pixels_true.shape)
        res = bundle_adjust(truth.problem(observations=obs), BundleOptions(cost_tol=1e-12))
        estimates.append(res.camera.full_params)
        predicted.append(res.intrinsics_std[0])
        # pose 2 in the local coordinates of the update R <- exp([w]x) R (the gauge is the same every run)
        pose2.append(np.concatenate([so3_log(res.poses[2].R @ R2.T), res.poses[2].t]))
        pose2_std.append(res.pose_std[2])
    ratio = np.mean(predicted, axis=0) / np.std(estimates, axis=0, ddof=1)
    assert np.all((ratio > 1 / 1.3) & (ratio < 1.3)), ratio
    ratio = np.mean(pose2_std, axis=0) / np.std(pose2, axis=0, ddof=1)
    assert np.all((ratio > 1 / 1.3) & (ratio < 1.3)), ratio


def test_progress_and_cancel_go_through_the_reporter():
    truth = make_truth(2, SIGMA, n_points=200, seed=18)
    problem = _perturbed_problem(truth, 9)
    rec = RecordingReporter()
    bundle_adjust(problem, reporter=rec)
    assert len(rec.updates) >= 2 and rec.updates[-1][0] == 1.0
    with pytest.raises(Cancelled):
        bundle_adjust(problem, reporter=RecordingReporter(cancel_after=1))


def test_bad_options_and_problems_are_clear_errors():
    truth = make_truth(2, SIGMA, n_points=100, seed=19)
    for kwargs in ({"loss": "l1"}, {"loss_scale_px": 0.0}, {"residual": "plane"}, {"max_iterations": -1},
                   {"linear_solver": "qr"}, {"inlier_threshold_px": -1.0}, {"initial_lambda": 0.0}):
        with pytest.raises(BundleError):
            BundleOptions(**kwargs)
    with pytest.raises(BundleError, match="group"):
        bundle_adjust(truth.problem(), BundleOptions(freeze_intrinsics=("focal",)))
    obs = truth.observations.copy()
    obs[0, 1] = len(truth.points)
    with pytest.raises(BundleError, match="point indices"):
        truth.problem(observations=obs)
    with pytest.raises(BundleError, match="fewer than twice"):
        bundle_adjust(truth.problem(observations=truth.observations[1:]))
    with pytest.raises(BundleError, match="baseline"):
        bundle_adjust(truth.problem(poses=[truth.poses[0], truth.poses[0]]))
    # a point behind a perspective camera cannot be reprojected: asked to use the angular residual
    persp = registry_camera("perspective", 100.0)
    points = truth.points.copy()
    front = int(np.argmax(truth.poses[0].apply(points)[:, 2]))
    points[front] = 2 * truth.poses[0].center - points[front]     # mirrored through camera 0: behind it
    with pytest.raises(BundleError, match="angular"):
        bundle_adjust(truth.problem(camera=persp, points=points))


def test_two_view_constructor_and_unit_baseline_pose():
    truth = make_truth(2, SIGMA, n_points=400, seed=20)
    p0, p1 = truth.poses
    cam1_from_cam0 = relative_pose(p0, p1)
    R, t = cam1_from_cam0.R, cam1_from_cam0.t
    pts_cam1 = p0.apply(truth.points) / np.linalg.norm(t)
    img, pt = truth.observations[:, 0].astype(int), truth.observations[:, 1].astype(int)
    both = np.intersect1d(pt[img == 0], pt[img == 1])
    lookup = {(i, j): k for k, (i, j) in enumerate(zip(img, pt))}
    matches = np.array([np.r_[truth.observations[lookup[0, j], 2:], truth.observations[lookup[1, j], 2:]]
                        for j in both])
    rng = np.random.default_rng(10)
    problem = BundleProblem.two_view(perturb_camera(truth.camera, rng, 0.03), R @ so3_exp(rng.normal(size=3) * 0.01),
                                     t / np.linalg.norm(t) * 1.04, pts_cam1[both] * 1.04, matches)
    res = bundle_adjust(problem)
    R_est, t_est, pts = res.two_view_pose()
    assert np.isclose(np.linalg.norm(t_est), 1.0)
    assert np.degrees(angle_between_rotations(R_est, R)) < 0.1
    assert np.degrees(np.arccos(np.clip(t_est @ t / np.linalg.norm(t), -1, 1))) < 0.5
    # points in camera 1 scaled like t: their median distance error is a small fraction of the baseline
    assert np.median(np.linalg.norm(pts - pts_cam1[both], axis=1)) < 0.05


def test_shared_lens_with_a_view_field_per_image():
    """One lens, two images with their own view-field fits: one set of model parameters, two centres."""
    from core.cameras.base import Camera
    from core.viewfield.precalibration import ViewField
    cam1 = registry_camera("fisheye_asin", 190.0)
    truth = make_truth(2, SIGMA, n_points=600, seed=22, camera=cam1)
    cam2 = Camera(cam1.model, cam1.params, ViewField((521.0, 503.5), (480.0, 474.0), 15.0))   # shifted centre
    px2, vis2 = cam2.rays_to_pixels(truth.poses[1].apply(truth.points))
    rng = np.random.default_rng(11)
    obs = truth.observations.copy()
    in2 = obs[:, 0] == 1
    obs[in2, 2:] = px2[obs[in2, 1].astype(int)] + SIGMA * rng.normal(size=(int(in2.sum()), 2))
    assert np.all(vis2[obs[in2, 1].astype(int)])
    starts = [perturb_camera(cam1, rng, 0.03), perturb_camera(cam2, rng, 0.0, centre_px=3.0)]
    problem = BundleProblem(starts, perturb_poses(truth.poses, rng), truth.points, obs, share_model=True)
    res = bundle_adjust(problem)
    assert np.array_equal(res.cameras[0].params, res.cameras[1].params)
    r = np.linspace(0, cam1.r_max, 50)
    assert np.degrees(np.abs(res.camera.theta_of_r(r) - cam1.theta_of_r(r))).max() < 0.3
    for est, true, std in zip(res.cameras, (cam1, cam2), res.intrinsics_std):
        assert np.all(np.abs(np.subtract(est.view_field.center, true.view_field.center)) < 4 * std[2:])
    N = 2 * len(obs)
    bound = rms_bound(SIGMA, N, 3 * len(truth.points) + 6 * 2 - 7 + 2 + 4)
    assert abs(res.rms_px - bound) <= 0.05 * bound
    with pytest.raises(BundleError, match="share_model"):
        BundleProblem([cam1, registry_camera("equisolid", 185.0)], truth.poses, truth.points, obs,
                      share_model=True)

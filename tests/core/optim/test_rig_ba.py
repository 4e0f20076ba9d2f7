"""The rig bundle adjustment (core/optim/rig_ba.py): its Jacobians against central differences through the
rig's own updates, the rig recovered from a disturbed start on the synthetic stereo rig, the reported standard
deviations against the errors, and the gauge (sensor 0 the identity, the baseline's length kept)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import angle_between_rotations, so3_exp
from core.geometry.transforms import Rigid3
from core.optim.bundle import BundleOptions, CentrePrior
from core.optim.rig_ba import (RigBundleError, RigBundleEvaluator, RigBundleProblem, fixed_length_plus,
                               rig_bundle_adjust, sensor_std)
from core.synthetic.matches import observe
from core.synthetic.rig_scene import rig_scene
from core.viewfield.precalibration import ViewField


def observations_of(scene, n_points: int, seed: int = 0, lenses=None) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, 3), observations (M, 5)) of ``n_points`` random room points seen in at least 2 images: the
    scene's own observations, or those through ``lenses`` (one camera per sensor) on the scene's rig, 0.5 px noise."""
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(len(scene.points), n_points, replace=False))
    rows = []
    for k, sensor in enumerate(scene.sensor_from_rig):
        if lenses is None:
            visible, pixels = scene.observations[k].visible[:, chosen], scene.observations[k].pixels[:, chosen]
        else:
            seen = observe(lenses[k], [sensor @ p for p in scene.rig_from_world], scene.points[chosen], 0.5, rng)
            visible, pixels = seen.visible, seen.pixels
        f, j = np.nonzero(visible)
        rows.append(np.column_stack([f, np.full(len(f), k), j, pixels[f, j]]))
    rows = np.concatenate(rows)
    seen_by = np.bincount(rows[:, 2].astype(int), minlength=n_points)
    used = np.flatnonzero(seen_by >= 2)
    rows = rows[seen_by[rows[:, 2].astype(int)] >= 2]
    rows[:, 2] = np.searchsorted(used, rows[:, 2])
    return scene.points[chosen[used]], rows


def disturbed(pose: Rigid3, rng, angle_deg: float, shift: float) -> Rigid3:
    w = rng.normal(size=3)
    return Rigid3(so3_exp(math.radians(angle_deg) * w / np.linalg.norm(w)) @ pose.R, pose.t + shift * rng.normal(size=3))


@pytest.fixture(scope="module")
def stereo():
    return rig_scene("stereo", n_frames=10, seed=3)


def test_jacobians_match_central_differences_through_the_rig_updates(stereo):
    # three sensors, so that the "sensors" block (6 local parameters) is checked as well as the fixed-length one
    rng = np.random.default_rng(1)
    points, obs = observations_of(stereo, 40)
    third = disturbed(stereo.sensor_from_rig[1], rng, 5.0, 0.05)
    extra = obs[obs[:, 1] == 1].copy()
    extra[:, 1] = 2
    problem = RigBundleProblem(stereo.cameras + (stereo.cameras[1],), stereo.sensor_from_rig + (third,),
                               stereo.rig_from_world, points, np.concatenate([obs, extra]))
    ev = RigBundleEvaluator(problem)
    values = ev.initial_values()
    r0, jac = ev(values)
    finite = np.isfinite(r0)
    from core.optim.bundle import pose_plus
    plus = {"frames": pose_plus, "baseline": fixed_length_plus, "sensors": pose_plus}
    h = 1e-6
    # the camera blocks are the image evaluator's own (tests/core/optim/test_bundle_jacobians.py)
    for name in ("frames", "baseline", "sensors", "points"):
        J = jac[name].to_sparse(len(r0), values[name].shape[0] * jac[name].blocks.shape[2]).toarray()
        local = jac[name].blocks.shape[2]
        for item in (0, values[name].shape[0] - 1):
            for c in range(local):
                d = np.zeros((values[name].shape[0], local))
                d[item, c] = h
                fn = plus.get(name, lambda v, dd: v + dd)
                rp, _ = ev({**values, name: fn(values[name], d)})
                rm, _ = ev({**values, name: fn(values[name], -d)})
                numeric = (rp - rm) / (2 * h)
                col = J[:, item * local + c]
                scale = max(1.0, np.abs(numeric[finite]).max())
                assert np.abs(col[finite] - numeric[finite]).max() < 1e-4 * scale, (name, item, c)


def test_the_rig_is_recovered_from_a_disturbed_start_within_its_standard_deviations(stereo):
    rng = np.random.default_rng(2)
    points, obs = observations_of(stereo, 250)
    truth = stereo.sensor_from_rig[1]
    start_sensor = disturbed(truth, rng, 1.0, 0.0)
    start_sensor = Rigid3(start_sensor.R, truth.t + 0.01 * rng.normal(size=3))
    start_sensor = Rigid3(start_sensor.R, start_sensor.t * np.linalg.norm(truth.t) / np.linalg.norm(start_sensor.t))
    frames = [stereo.rig_from_world[0]] + [disturbed(p, rng, 0.5, 0.02) for p in stereo.rig_from_world[1:]]
    start_points = points + 0.03 * rng.normal(size=points.shape)
    cams = [c.with_params(c.params * (1 + 0.01 * rng.normal(size=len(c.params)))) for c in stereo.cameras]
    problem = RigBundleProblem(cams, (Rigid3.identity(), start_sensor), frames, start_points, obs)
    result = rig_bundle_adjust(problem, BundleOptions(loss="cauchy", loss_scale_px=1.0, freeze_intrinsics=("centre",)))
    # the gauge: sensor 0 the identity, the baseline's length (the true 12 cm given as the start's) kept
    assert np.allclose(result.sensor_from_rig[0].R, np.eye(3)) and np.allclose(result.sensor_from_rig[0].t, 0)
    assert abs(np.linalg.norm(result.sensor_from_rig[1].t) - 0.12) < 1e-12
    # sigma 0.5 px: the residual RMS is at the noise, not at the start's disturbance
    assert 0.4 < result.rms_px < 0.55
    est = result.sensor_from_rig[1]
    rot_err = math.degrees(float(angle_between_rotations(est.R, truth.R)))
    cos = float(est.center @ truth.center) / (np.linalg.norm(est.center) * np.linalg.norm(truth.center))
    dir_err = math.degrees(math.acos(min(1.0, cos)))
    std = sensor_std(est, result.sensor_covariance[1])
    # the 1 deg disturbed rotation comes back to a few hundredths, and the errors are within 4 reported deviations
    assert rot_err < 0.05
    assert rot_err < 4 * std["rotation_deg"] and dir_err < 4 * std["baseline_direction_deg"]
    # the deviations are those of a determined rig, not of a guess (a 1 deg error could not hide below them)
    assert std["rotation_deg"] < 0.05 and std["baseline_direction_deg"] < 1.0
    assert std["baseline_length"] < 1e-9                      # the length is the gauge
    theta_err = max(float(np.degrees(np.abs(c.theta_of_r(np.linspace(0, c.r_max, 50))
                                            - t.theta_of_r(np.linspace(0, t.r_max, 50)))).max())
                    for c, t in zip(result.cameras, stereo.cameras))
    assert theta_err < 0.1


def test_an_undetermined_rig_transform_has_infinite_deviations_not_nan():
    """A singular adjustment leaves the covariance infinite (RigBundleResult): every deviation of the rig transform
    is then inf, which the verdict calls weakly determined and RESULT.json writes as null, never NaN (which would
    print as "nan deg" and pass no comparison)."""
    sensor = Rigid3(so3_exp(np.radians([0.5, -1.4, 0.6])), np.array([-0.12, 0.0, 0.0]))
    std = sensor_std(sensor, np.full((6, 6), np.inf))
    assert set(std) == {"rotation_deg", "baseline_direction_deg", "baseline_length"}
    assert all(v == math.inf for v in std.values())
    finite = sensor_std(sensor, np.diag([1e-6] * 3 + [1e-8] * 3))
    assert all(0 < v < 1 for v in finite.values())


def test_a_rig_whose_sensor_0_is_not_the_reference_is_refused(stereo):
    points, obs = observations_of(stereo, 30)
    with pytest.raises(RigBundleError, match="sensor 0"):
        RigBundleProblem(stereo.cameras, (stereo.sensor_from_rig[1], stereo.sensor_from_rig[1]),
                         stereo.rig_from_world, points, obs)
    with pytest.raises(RigBundleError, match="no baseline"):
        RigBundleProblem(stereo.cameras, (Rigid3.identity(), Rigid3.identity()), stereo.rig_from_world, points, obs)


def one_make_lenses(r_max=(400.0, 404.0)) -> tuple:
    """Two 200-degree Kannala-Brandt lenses of one design (r = f (theta - 0.02 theta^3)) whose focal lengths differ
    by 1 %, so their view-field circles do (the rim at 100 deg in both), centres a little off, as on a stereo module."""
    theta_max = math.radians(100.0)
    cams = []
    for r, (cx, cy) in zip(r_max, ((413.8, 406.4), (407.8, 411.1))):
        f = r / (theta_max - 0.02 * theta_max ** 3)
        cams.append(Camera(make_model("kannala_brandt"), np.array([f, -0.02, 0.0, 0.0, 0.0]), ViewField.circle(cx, cy, r)))
    return tuple(cams)


def test_the_shared_lens_blocks_match_central_differences(stereo):
    lenses = one_make_lenses()
    points, obs = observations_of(stereo, 40, 5, lenses)
    prior = CentrePrior([c.view_field.center for c in lenses], [[4.0, 4.0], [4.0, 4.0]], 0.5)
    problem = RigBundleProblem(lenses, stereo.sensor_from_rig, stereo.rig_from_world, points, obs, prior,
                               share_model=True)
    ev = RigBundleEvaluator(problem)
    values = ev.initial_values()
    assert set(values) >= {"model", "centre_0", "centre_1"} and "camera_0" not in values
    r0, jac = ev(values)
    finite = np.isfinite(r0)
    for name in ("model", "centre_0", "centre_1"):
        J = jac[name].to_sparse(len(r0), values[name].shape[1]).toarray()
        for c in range(values[name].shape[1]):
            h = 1e-6 * max(1.0, abs(values[name][0, c]))
            d = np.zeros_like(values[name])
            d[0, c] = h
            numeric = (ev({**values, name: values[name] + d})[0] - ev({**values, name: values[name] - d})[0]) / (2 * h)
            scale = max(1.0, np.abs(numeric[finite]).max())
            assert np.abs(J[finite, c] - numeric[finite]).max() < 1e-4 * scale, (name, c)


def test_lenses_of_one_make_share_one_theta_and_fix_the_baseline_direction_better(stereo):
    # two lenses of one design whose circles differ by 1 % (their focal lengths do) seen through the synthetic rig:
    # sharing theta(r / r_max) leaves P fewer free parameters, both lenses end on one theta at the same fraction of
    # their radius, and the baseline direction, which separately fitted lenses trade off against, is better determined
    rng = np.random.default_rng(4)
    lenses = one_make_lenses()
    points, rows = observations_of(stereo, 250, 4, lenses)
    # the start: each lens a little off the truth, differently
    starts = [c.with_params(c.params * (1 + 0.01 * rng.normal(size=len(c.params)))) for c in lenses]
    options = BundleOptions(loss="cauchy", loss_scale_px=1.0, freeze_intrinsics=("centre",))
    results = {share: rig_bundle_adjust(RigBundleProblem(starts, stereo.sensor_from_rig, stereo.rig_from_world,
                                                         points, rows, share_model=share), options)
               for share in (False, True)}
    shared, apart = results[True], results[False]
    P = len(lenses[0].params)
    assert shared.n_free == apart.n_free - P
    rho = np.linspace(0.0, 1.0, 50)
    np.testing.assert_allclose(shared.cameras[1].theta_of_r(rho * shared.cameras[1].r_max),
                               shared.cameras[0].theta_of_r(rho * shared.cameras[0].r_max), atol=1e-12)
    for cam, truth in zip(shared.cameras, lenses):                 # each keeps its own view field
        assert cam.view_field.center == truth.view_field.center
        r = rho * truth.r_max
        assert np.degrees(np.abs(cam.theta_of_r(r) - truth.theta_of_r(r))).max() < 0.1
    # one shared lens: lens 1's covariance is lens 0's scaled by the ratio of their radii at the focal length
    ratio = lenses[1].r_max / lenses[0].r_max
    np.testing.assert_allclose(shared.intrinsics_covariance[1][0, 0], ratio ** 2 * shared.intrinsics_covariance[0][0, 0])
    np.testing.assert_allclose(shared.intrinsics_covariance[1][1:P, 1:P], shared.intrinsics_covariance[0][1:P, 1:P])
    assert np.all(np.isfinite(shared.intrinsics_covariance[0][:P, :P]))
    std = {share: sensor_std(r.sensor_from_rig[1], r.sensor_covariance[1]) for share, r in results.items()}
    assert std[True]["baseline_direction_deg"] < std[False]["baseline_direction_deg"]
    est, truth = shared.sensor_from_rig[1], stereo.sensor_from_rig[1]
    cos = float(est.center @ truth.center) / (np.linalg.norm(est.center) * np.linalg.norm(truth.center))
    assert math.degrees(math.acos(min(1.0, cos))) < 4 * std[True]["baseline_direction_deg"]


def test_lenses_whose_theta_does_not_scale_with_the_radius_cannot_share_it(stereo):
    # eq. (15)'s rational lens theta = a r / (1 + b r^2) has no single parameter that r scales: refused by name
    points, obs = observations_of(stereo, 30)
    with pytest.raises(RigBundleError, match="fisheye_rational"):
        RigBundleProblem(stereo.cameras, stereo.sensor_from_rig, stereo.rig_from_world, points, obs, share_model=True)


def test_the_frames_deviation_holds_an_error_a_frame_shares_and_equals_the_covariance_without_one(stereo):
    """The frames' cluster-robust covariance (RigBundleResult.frames_sensor_covariance) against the covariance
    σ̂² (JᵀJ)⁻¹, on the synthetic stereo rig's 10 frames with 0.5 px independent noise, then with each frame's
    observations in each lens moved by one offset of 0.5 px more (as a frame's blur or compression shifts its
    keypoints together). Independent noise: the two agree within the spread of a variance summed over 10 frames (the
    rotation's sums 3 coordinates: sqrt(χ²_27 / 27) is within 0.62-1.39 at 1 % either side). Shared offsets: the lens's
    offset in a frame moves the rig rotation as a whole frame's worth of matches would, ~ 0.5 px / sqrt(10 frames),
    many times the covariance's share of ~ 0.5 px / sqrt(the observations); the rig's error is within 3 of the
    frames' deviations, as a user reading the reported deviation expects."""
    points, obs = observations_of(stereo, 250)
    offsets = 0.5 * np.random.default_rng(7).standard_normal((stereo.n_frames, 2, 2))
    shared = obs.copy()
    shared[:, 3:5] += offsets[obs[:, 0].astype(int), obs[:, 1].astype(int)]
    options = BundleOptions(loss="cauchy", loss_scale_px=1.0, freeze_intrinsics=("centre",))
    truth = stereo.sensor_from_rig[1]
    ratio = {}
    for name, rows in (("independent", obs), ("shared", shared)):
        result = rig_bundle_adjust(RigBundleProblem(stereo.cameras, stereo.sensor_from_rig, stereo.rig_from_world,
                                                    points, rows), options)
        est = result.sensor_from_rig[1]
        covariance = sensor_std(est, result.sensor_covariance[1])
        frames = sensor_std(est, result.frames_sensor_covariance[1])
        ratio[name] = frames["rotation_deg"] / covariance["rotation_deg"]
        rot_err = math.degrees(float(angle_between_rotations(est.R, truth.R)))
        assert rot_err < 3 * frames["rotation_deg"], (name, rot_err, frames)
    assert 0.62 < ratio["independent"] < 1.39, ratio
    assert ratio["shared"] > 2.0, ratio


def test_the_leverage_corrected_frames_deviation_is_the_refitted_delete_one_frame_jackknife(stereo):
    """frames_covariance with row_point (CR3: each frame's score corrected for its leverage, one Gauss-Newton step of
    the frame-deleted problem) against the jackknife that refits the adjustment without each frame in turn, on the
    synthetic stereo rig's 10 frames with each frame's observations in each lens shifted by one 0.5 px offset. The
    one step and the refit differ only by the second order of steps of ~0.05 deg: the rotation's deviations within
    2 % and the baseline direction's within 7 % (the plain infinitesimal sandwich is 5 % and 11 % short here)."""
    points, obs = observations_of(stereo, 120)
    offsets = 0.5 * np.random.default_rng(7).standard_normal((stereo.n_frames, 2, 2))
    obs[:, 3:5] += offsets[obs[:, 0].astype(int), obs[:, 1].astype(int)]
    options = BundleOptions(loss="cauchy", loss_scale_px=1.0, freeze_intrinsics=("centre",))
    full = rig_bundle_adjust(RigBundleProblem(stereo.cameras, stereo.sensor_from_rig, stereo.rig_from_world, points,
                                              obs), options, frames_leverage=True)
    est = full.sensor_from_rig[1]
    rotations, directions = [], []
    for g in range(stereo.n_frames):
        keep = obs[:, 0] != g
        seen = np.bincount(obs[keep, 2].astype(int), minlength=len(points))
        keep &= seen[obs[:, 2].astype(int)] >= 2
        used = np.unique(obs[keep, 2].astype(int))
        rows = obs[keep].copy()
        rows[:, 2] = np.searchsorted(used, rows[:, 2])
        rows[:, 0] -= rows[:, 0] > g
        left_out = rig_bundle_adjust(RigBundleProblem(
            full.cameras, full.sensor_from_rig, [p for f, p in enumerate(full.rig_from_world) if f != g],
            full.points3d[used], rows), options).sensor_from_rig[1]
        rotations.append(math.degrees(float(angle_between_rotations(left_out.R, est.R))))
        c, c0 = left_out.center, est.center
        directions.append(math.degrees(math.acos(min(1.0, float(c @ c0) / np.linalg.norm(c) / np.linalg.norm(c0)))))
    G = stereo.n_frames
    jackknife = [math.sqrt((G - 1) / G * np.sum(np.square(v))) for v in (rotations, directions)]
    cr3 = sensor_std(est, full.frames_sensor_covariance[1])
    assert cr3["rotation_deg"] == pytest.approx(jackknife[0], rel=0.02), (cr3, jackknife)
    assert cr3["baseline_direction_deg"] == pytest.approx(jackknife[1], rel=0.07), (cr3, jackknife)

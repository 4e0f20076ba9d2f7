"""The rig bundle adjustment (core/optim/rig_ba.py): its Jacobians against central differences through the
rig's own updates, the rig recovered from a disturbed start on the synthetic stereo rig, the reported standard
deviations against the errors, and the gauge (sensor 0 the identity, the baseline's length kept)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations, so3_exp
from core.geometry.transforms import Rigid3
from core.optim.bundle import BundleOptions
from core.optim.rig_ba import (RigBundleError, RigBundleEvaluator, RigBundleProblem, fixed_length_plus,
                               rig_bundle_adjust, sensor_std)
from core.synthetic.rig_scene import rig_scene


def observations_of(scene, n_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, 3), observations (M, 5)) of ``n_points`` random room points seen in at least 2 images."""
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(len(scene.points), n_points, replace=False))
    rows = []
    for k, obs in enumerate(scene.observations):
        f, j = np.nonzero(obs.visible[:, chosen])
        rows.append(np.column_stack([f, np.full(len(f), k), j, obs.pixels[f, chosen[j]]]))
    rows = np.concatenate(rows)
    seen = np.bincount(rows[:, 2].astype(int), minlength=n_points)
    used = np.flatnonzero(seen >= 2)
    rows = rows[seen[rows[:, 2].astype(int)] >= 2]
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


def test_a_rig_whose_sensor_0_is_not_the_reference_is_refused(stereo):
    points, obs = observations_of(stereo, 30)
    with pytest.raises(RigBundleError, match="sensor 0"):
        RigBundleProblem(stereo.cameras, (stereo.sensor_from_rig[1], stereo.sensor_from_rig[1]),
                         stereo.rig_from_world, points, obs)
    with pytest.raises(RigBundleError, match="no baseline"):
        RigBundleProblem(stereo.cameras, (Rigid3.identity(), Rigid3.identity()), stereo.rig_from_world, points, obs)

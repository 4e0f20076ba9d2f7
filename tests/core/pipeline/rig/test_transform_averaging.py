"""The rig transform from two lenses' own reconstructions (core/pipeline/rig/transform_averaging.py): the
rotation means, the rig recovered from poses in two different worlds and scales, and the measures of degenerate
motion that the rig's verdict reads."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations, random_rotations, so3_exp, so3_log
from core.geometry.transforms import Rigid3
from core.pipeline.rig.calibrate import rig_verdict
from core.pipeline.rig.transform_averaging import RigTransformError, rig_transform, rotation_mean
from core.synthetic.rig_scene import rig_scene


def test_rotation_mean_of_a_symmetric_spread_is_its_centre():
    rng = np.random.default_rng(0)
    centre = random_rotations(1, rng)[0]
    w = np.radians(20.0) * rng.normal(size=(6, 3))
    Rs = np.concatenate([centre @ so3_exp(w), centre @ so3_exp(-w)])      # pairs of opposite geodesic offsets
    assert math.degrees(float(angle_between_rotations(rotation_mean(Rs), centre))) < 1e-9


def test_rotation_mean_zeroes_the_mean_geodesic_offset():
    # the geodesic L2 mean's first-order condition: the offsets log(R^T R_n) average to zero (the chordal mean
    # of such a skewed set does not satisfy it)
    rng = np.random.default_rng(1)
    Rs = so3_exp(np.radians(40.0) * np.abs(rng.normal(size=(9, 3))))
    mean = rotation_mean(Rs)
    assert np.linalg.norm(so3_log(mean.T[None] @ Rs).mean(axis=0)) < 1e-10


@pytest.mark.parametrize("name", ["stereo", "dual"])
def test_the_rig_comes_back_from_poses_in_two_worlds_and_scales(name):
    scene = rig_scene(name, n_frames=10, seed=4)
    rng = np.random.default_rng(2)
    # lens 0's world: the true one at scale 2.5; lens 1's: rotated, shifted and at scale 0.3
    P0 = [Rigid3(p.R, 2.5 * p.t) for p in (scene.cam_from_world(0, f) for f in range(scene.n_frames))]
    W = Rigid3(random_rotations(1, rng)[0], rng.normal(size=3))          # world_from_world1
    P1 = [(lambda q: Rigid3(q.R, 0.3 * q.t))(scene.cam_from_world(1, f) @ W) for f in range(scene.n_frames)]
    found = rig_transform(P0, P1)
    truth = scene.sensor_from_rig[1]
    assert math.degrees(float(angle_between_rotations(found.R, truth.R))) < 1e-9
    assert np.allclose(found.t / 2.5, truth.t, atol=1e-9)               # in lens 0's unit
    assert found.mu == pytest.approx(2.5 / 0.3, rel=1e-9)
    assert found.rotation_residual_deg.max() < 1e-9
    assert rig_verdict([found]).status == "good"


def test_noisy_lens_poses_give_the_rig_within_their_noise():
    scene = rig_scene("stereo", n_frames=10, seed=5)
    rng = np.random.default_rng(3)

    def noisy(p):
        return Rigid3(so3_exp(np.radians(0.05) * rng.normal(size=3)) @ p.R, p.t + 0.002 * rng.normal(size=3))

    P0 = [noisy(scene.cam_from_world(0, f)) for f in range(scene.n_frames)]
    P1 = [noisy(scene.cam_from_world(1, f)) for f in range(scene.n_frames)]
    found = rig_transform(P0, P1)
    truth = scene.sensor_from_rig[1]
    # 0.05 deg per axis on each pose: one frame's R_1 R_w^T R_0^T is off by about 0.12 deg (two poses, three axes);
    # averaged over 10 frames, with R_w estimated from them too, about 0.05 deg: 0.15 deg is three times that
    assert math.degrees(float(angle_between_rotations(found.R, truth.R))) < 0.15
    # 2 mm of noise per position against the 12 cm baseline: its direction within a few degrees, its length 1 cm
    cos = found.cam1_from_cam0.center @ truth.center / (np.linalg.norm(found.t) * np.linalg.norm(truth.t))
    assert math.degrees(math.acos(min(1.0, cos))) < 5.0
    assert abs(np.linalg.norm(found.t) - 0.12) < 0.01


def test_frames_turning_about_one_axis_or_not_at_all_are_called_so():
    rng = np.random.default_rng(4)
    X = Rigid3(so3_exp([0.0, 0.02, 0.0]), [-0.12, 0.0, 0.0])
    yaw = [Rigid3(so3_exp([0.0, a, 0.0]), rng.normal(size=3)) for a in np.radians([0, 15, 30, 45, 60])]
    found = rig_transform(yaw, [X @ p for p in yaw])
    assert found.axis_spread < 1e-6
    verdict = rig_verdict([found])
    assert verdict.status == "doubtful" and "one axis" in verdict.reasons[0]
    small = [Rigid3(so3_exp(np.radians(0.5) * rng.normal(size=3)), rng.normal(size=3)) for _ in range(5)]
    assert "barely rotate" in rig_verdict([rig_transform(small, [X @ p for p in small])]).reasons[0]
    still = [Rigid3(np.eye(3), rng.normal(size=3)) for _ in range(4)]
    with pytest.raises(RigTransformError, match="did not rotate"):
        rig_transform(still, [X @ p for p in still])

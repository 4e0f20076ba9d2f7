"""Guided matching of the pairs of a reconstruction (core.pipeline.multi_view.posed_matching): a synthetic three-view scene
of repeated texture, whose pairs two views alone cannot match."""

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.features.guided import GuidedOptions, match_two_views
from core.features.points import FeatureOptions, Features
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3, relative_pose
from core.pipeline.multi_view.posed_matching import has_baseline, match_posed_pairs, posed_pairs
from core.scene.project import Reconstruction
from core.viewfield.precalibration import ViewField

VF = ViewField.circle(400.0, 300.0, 300.0)
CAMERA = Camera(make_model("equiangular", theta_max=math.radians(95.0), r_max=VF.r_max), [], VF)
OPTIONS = GuidedOptions(features=FeatureOptions(ratio=0.8), first_threshold_rad=math.radians(0.3))


def _poses(n=3, seed=0):
    """n cam_from_world Rigid3 poses, the centres about 1 apart."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = so3_exp(rng.normal(scale=0.4, size=3))
        C = rng.normal(scale=0.6, size=3)
        out.append(Rigid3(R, -R @ C))
    return out


def _scene(poses, seed=0, n_unique=12, n_groups=100, group_size=4, noise=0.02):
    """Points seen by every view, most of them in groups that share a descriptor (a checkerboard's corners);
    per view its Features (listed in a random order) and the truth: row k of view v is point truth[v][k]."""
    rng = np.random.default_rng(seed)
    n = n_unique + n_groups * group_size
    found = []
    while sum(len(f) for f in found) < n:
        d = rng.normal(size=(4 * n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X = d * rng.uniform(3.0, 8.0, size=(4 * n, 1))
        seen = np.ones(len(X), bool)
        for P in poses:
            seen &= CAMERA.rays_to_pixels(X @ P.R.T + P.t)[1]
        found.append(X[seen])
    X = np.concatenate(found)[:n]
    owner = np.concatenate([np.arange(n_unique), n_unique + np.repeat(np.arange(n_groups), group_size)])
    desc = rng.normal(size=(n_unique + n_groups, 128))[owner]
    feats, truth = [], []
    for P in poses:
        px, _ = CAMERA.rays_to_pixels(X @ P.R.T + P.t)
        d = np.abs(desc + noise * rng.normal(size=desc.shape)).astype(np.float32)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        perm = rng.permutation(n)
        feats.append(Features(px[perm], d[perm], np.ones(n), "sift"))
        truth.append(perm)
    return feats, truth


def test_relative_pose_of_two_views_maps_points_of_one_camera_into_the_other():
    poses = _poses(4, seed=1)
    rec = Reconstruction(poses, np.ones(4, bool))
    X = np.random.default_rng(2).normal(size=(10, 3))
    cam3_from_cam1 = relative_pose(rec.cam_from_world(1), rec.cam_from_world(3))
    Xi = X @ poses[1].R.T + poses[1].t
    Xj = X @ poses[3].R.T + poses[3].t
    np.testing.assert_allclose(Xi @ cam3_from_cam1.R.T + cam3_from_cam1.t, Xj, atol=1e-12)


def test_posed_pairs_leave_out_unposed_views_and_pure_rotations():
    poses = _poses(4, seed=3)
    # view 3 turns in place at view 0's centre: no baseline, no epipolar geometry
    R3 = so3_exp(np.array([0.0, 0.5, 0.0]))
    poses[3] = Rigid3(R3, R3 @ poses[0].R.T @ poses[0].t)
    valid = np.array([True, True, False, True])
    rec = Reconstruction(poses, valid)
    assert posed_pairs(rec) == [(0, 1), (1, 3)]
    assert [has_baseline(rec, i, j) for i, j in ((0, 1), (1, 3), (0, 3), (0, 2))] == [True, True, False, False]


def test_every_pair_of_a_reconstruction_is_matched_where_two_views_alone_fail():
    poses = _poses(3, seed=4)
    feats, truth = _scene(poses, seed=5)
    rec = Reconstruction(poses, np.ones(3, bool))
    cams = [CAMERA] * 3
    alone = match_two_views(None, None, VF, CAMERA, options=OPTIONS, features=(feats[0], feats[1]))
    assert not alone.guided  # too few distinctive tentative matches for a first E
    found = match_posed_pairs(feats, cams, rec, options=OPTIONS)
    assert sorted(found) == [(0, 1), (0, 2), (1, 2)]
    n = len(truth[0])
    for (i, j), res in found.items():
        point_i, point_j = truth[i][res.matches.index1], truth[j][res.matches.index2]
        assert res.guided and len(res.matches.xy) >= 0.8 * n, (i, j)
        assert np.mean(point_i == point_j) > 0.95, (i, j)


def test_match_posed_pairs_checks_its_inputs_and_reports_progress():
    poses = _poses(3, seed=6)
    feats, _ = _scene(poses, seed=7, n_groups=10)
    rec = Reconstruction(poses, np.ones(3, bool))
    with pytest.raises(InputError, match="2 feature sets and 3 cameras for a reconstruction of 3 views"):
        match_posed_pairs(feats[:2], [CAMERA] * 3, rec)

    class Recorder:
        def __init__(self):
            self.messages = []

        def update(self, fraction, message=""):
            self.messages.append((fraction, message))

        def check_cancelled(self):
            pass

    rep = Recorder()
    found = match_posed_pairs(feats, [CAMERA] * 3, rec, pairs=[(0, 2)], options=OPTIONS, reporter=rep)
    assert list(found) == [(0, 2)]
    assert rep.messages[-1] == (1.0, "1 pair matched through the reconstruction")
    assert "images 0 and 2" in rep.messages[0][1]

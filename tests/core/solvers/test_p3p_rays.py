"""P3P on unit rays (core/solvers/p3p_rays.py) and its RANSAC adapter
(core/robust/estimators/absolute_pose_on_rays.py): exact poses from minimal samples whose rays point anywhere
(also behind the camera's image plane), degenerate samples refused, and a pose found among outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations, random_rotations
from core.robust.estimators.absolute_pose_on_rays import AbsolutePoseOnRaysEstimator
from core.robust.ransac import RansacOptions, ransac
from core.solvers.errors import SolverError
from core.solvers.p3p_rays import p3p_rays


def scene(rng, n):
    """A random cam_from_world (R, t) and n world points all around the camera (rays in every direction)."""
    R = random_rotations(1, rng)[0]
    t = rng.normal(size=3)
    X = rng.normal(size=(n, 3)) * 4.0
    P = X @ R.T + t
    return R, t, X, P / np.linalg.norm(P, axis=1, keepdims=True)


def test_one_candidate_is_the_true_pose_for_100_random_samples():
    rng = np.random.default_rng(0)
    behind = 0
    for _ in range(100):
        R, t, X, f = scene(rng, 3)
        behind += int(np.any(f[:, 2] < 0))
        candidates = p3p_rays(f, X)
        assert 1 <= len(candidates) <= 4
        err = min(float(np.degrees(angle_between_rotations(Rc, R))) + float(np.linalg.norm(tc - t))
                  for Rc, tc in candidates)
        assert err < 1e-5
    assert behind > 30          # the samples really used rays beyond 90 degrees off-axis


def test_degenerate_samples_give_no_candidate_and_bad_input_is_an_error():
    rng = np.random.default_rng(1)
    R, t, X, f = scene(rng, 3)
    line = np.array([[0.0, 0, 5], [1, 0, 5], [2, 0, 5]])          # collinear world points
    assert p3p_rays(f, line) == []
    assert p3p_rays(np.array([f[0], f[0], f[1]]), X) == []          # two equal rays
    with pytest.raises(SolverError, match="rays"):
        p3p_rays(f[:2], X[:2])
    with pytest.raises(SolverError, match="finite"):
        p3p_rays(np.full((3, 3), np.nan), X)


def test_ransac_finds_the_pose_among_40_percent_outliers():
    rng = np.random.default_rng(2)
    R, t, X, f = scene(rng, 400)
    sigma = math.radians(0.05)
    f = f + rng.normal(size=f.shape) * sigma
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    outlier = rng.random(len(f)) < 0.4
    f[outlier] = rng.normal(size=(int(outlier.sum()), 3))
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    found = ransac(AbsolutePoseOnRaysEstimator(f, X), len(f), RansacOptions(threshold=6 * sigma, seed=0))
    assert found.found
    assert np.sum(found.inlier_mask & ~outlier) >= 0.99 * np.sum(~outlier)
    assert np.sum(found.inlier_mask & outlier) <= 2               # random rays within 0.3 deg of their point
    # 240 rays of 0.05 deg noise: the pose is good to a small fraction of that
    assert math.degrees(angle_between_rotations(found.model[0], R)) < 0.02
    assert np.linalg.norm(found.model[1] - t) < 0.01

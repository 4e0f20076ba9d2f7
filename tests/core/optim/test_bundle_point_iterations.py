"""Bundle adjustment of a many-view chain with low-parallax points (core/optim/bundle.py ``point_iterations``,
core/optim/lm.py ``eliminate_iterations``): the global adjustment of a real sequence (bench/fisheye2_sequence.py)
crawled for hundreds of iterations because the far, two-view points held the damping of the joint step up."""

from __future__ import annotations

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.optim.bundle import BundleError, BundleEvaluator, BundleOptions, BundleProblem, bundle_adjust
from core.optim.lm import LMOptions, robust_rho
from core.pipeline.multi_view import sequence
from core.synthetic import box_room, observe
from core.synthetic import sequence as pose_sequence
from tests.core.bundle_scenes import VF, perturb_poses

SIGMA = 0.5
LOSS_SCALE = 1.0


def _chain(seed: int):
    """12 views on a random walk (Kannala-Brandt fish-eye, 190 deg); the room points seen in 2-3 consecutive
    views only (short tracks, as in a real sequence), 60 far points (40-150 m, parallax well under 1 deg) in two
    consecutive views, 5 % outliers (15 px). Returns (start problem, ground-truth problem)."""
    rng = np.random.default_rng(seed)
    model = make_model("kannala_brandt")
    f = model.initial_params(VF.r_max, np.radians(95.0))[0]
    camera = Camera(model, np.array([f, -0.02, -0.008, 0.001, -0.0005]), VF)
    n_views, n_far = 12, 60
    room = box_room(rng, n_surface=700, n_clutter=100).points
    far = rng.normal(size=(n_far, 3))
    far *= rng.uniform(40, 150, size=(n_far, 1)) / np.linalg.norm(far, axis=1, keepdims=True)
    points = np.vstack([room, far])
    poses = pose_sequence(n_views, "random", length=3.0, seed=rng)
    obs = observe(camera, poses, points, SIGMA, rng)
    first = rng.integers(0, n_views - 1, size=len(points))
    width = np.where(np.arange(len(points)) >= len(room), 2, rng.integers(2, 4, size=len(points)))
    view = np.arange(n_views)[:, None]
    visible = obs.visible & (view >= first) & (view < first + width)
    keep = visible.sum(axis=0) >= 2
    img, pt = np.nonzero(visible[:, keep])
    pixels = obs.pixels[:, keep][img, pt].copy()
    bad = rng.random(len(pixels)) < 0.05
    pixels[bad] += rng.normal(scale=15.0, size=(int(bad.sum()), 2))
    observations = np.column_stack([img, pt, pixels])
    X = points[keep]
    start_points = X + 0.02 * np.linalg.norm(X, axis=1, keepdims=True) * rng.normal(size=X.shape)
    start_camera = Camera(model, np.array([1.03 * f, -0.03, 0.0, 0.0, 0.0]), VF)      # f 3 % off, one k
    start = BundleProblem(start_camera, perturb_poses(poses, rng, 1.0, 0.03), start_points, observations)
    return start, BundleProblem(camera, poses, X, observations)


def _cauchy_cost(problem: BundleProblem) -> float:
    evaluator = BundleEvaluator(problem)
    r, _ = evaluator(evaluator.initial_values())
    return 0.5 * float(robust_rho(r * r, "cauchy", LOSS_SCALE)[0].sum())


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_chain_with_far_points_converges_below_the_cost_of_the_truth(seed):
    start, truth = _chain(seed)
    options = BundleOptions(loss="cauchy", loss_scale_px=LOSS_SCALE, freeze_intrinsics=("centre",),
                            max_iterations=50, pose_std=False, refit_inliers=False,
                            point_iterations=sequence.SEQUENCE_POINT_ITERATIONS)
    res = bundle_adjust(start, options)
    # the minimum of the robust cost is at most its value at the ground truth; an adjustment that stalls on
    # the far points stops above it (seed 0: 899 vs 587 without point iterations, 501 with)
    assert res.termination in ("cost_tol", "step_tol", "gradient_tol"), res.termination
    assert res.final_cost <= _cauchy_cost(truth), (res.final_cost, _cauchy_cost(truth))
    assert res.iterations <= 50


def test_sequence_adjustments_use_point_iterations():
    assert isinstance(sequence.SEQUENCE_POINT_ITERATIONS, int) and sequence.SEQUENCE_POINT_ITERATIONS > 0


def test_point_iteration_options_validate_themselves():
    for bad in (-1, 1.5, True):
        with pytest.raises(BundleError):
            BundleOptions(point_iterations=bad)
        with pytest.raises(InputError):
            LMOptions(eliminate_iterations=bad)

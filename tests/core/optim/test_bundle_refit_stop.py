"""The squared-loss refits on the inliers stop once a step is far below the estimate's noise
(``BundleOptions.refit_std_tol``, :func:`core.optim.bundle.refit_on_inliers`), and the normal equations leave out the
rows of weight 0 even where they are not finite, and refuse a weight that is NaN (issue 17)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.optim.blocks import ParameterBlock
from core.optim.bundle import (BundleError, BundleEvaluator, BundleOptions, bundle_adjust, gauge_frozen_poses,
                               pose_plus)
from core.optim.schur import NormalEquations
from tests.core.bundle_scenes import make_truth
from tests.core.optim.test_bundle_point_iterations import LOSS_SCALE, _chain


def test_the_refit_stops_early_with_the_lens_within_a_fraction_of_its_deviation():
    # 12 views with 60 far points (parallax well under 1 deg), whose depths crawl towards infinity in the squared
    # refit, lowering the cost by ever smaller steps
    start, _ = _chain(1)
    runs = {}
    for tol in (0.0, 0.1):
        options = BundleOptions(loss="cauchy", loss_scale_px=LOSS_SCALE, freeze_intrinsics=("centre",),
                                max_iterations=100, pose_std=False, point_iterations=3, refit_std_tol=tol)
        runs[tol] = bundle_adjust(start, options)
    full, early = runs[0.0], runs[0.1]
    assert early.iterations < full.iterations, (early.iterations, full.iterations)
    # every step it leaves out moves the lens by under 0.1 of its standard deviation; their geometric tail stays
    # well under a third of it
    std = full.intrinsics_std[0]
    free = std > 0
    moved = np.abs(early.camera.full_params - full.camera.full_params)[free] / std[free]
    assert np.all(moved < 0.3), moved
    # the same fit to the user: same inliers, the same residual RMS to a small part of the noise
    assert np.array_equal(early.inlier_mask, full.inlier_mask)
    assert abs(early.rms_px - full.rms_px) < 0.01 * full.sigma


def test_a_negative_refit_tolerance_is_refused():
    with pytest.raises(BundleError, match="refit_std_tol"):
        BundleOptions(refit_std_tol=-0.1)


def _system_parts():
    """The blocks, Jacobians and residuals of a two-view bundle at its noisy truth."""
    truth = make_truth(n_views=2, n_points=150, seed=3)
    problem = truth.problem()
    evaluator = BundleEvaluator(problem)
    values = evaluator.initial_values()
    blocks = [ParameterBlock("poses", values["poses"], local_size=6, plus=pose_plus,
                             frozen=gauge_frozen_poses(problem, BundleOptions())),
              ParameterBlock("camera_0", values["camera_0"]),
              ParameterBlock("points", values["points"])]
    r, jac = evaluator(values)
    return blocks, jac, r, evaluator.n_obs


def test_a_row_of_weight_zero_takes_no_part_even_where_it_is_not_finite():
    blocks, jac, r, n_obs = _system_parts()
    weights = np.ones(r.size)
    weights[[10, 11]] = 0.0                                   # observation 5 left out (an outlier)
    damping = np.full(sum(int(b.free_mask().sum()) for b in blocks), 1e-3)
    system, g, _ = NormalEquations(blocks, "points")(jac, r, weights)
    reference = system.solve(damping, g)
    # the same observation outside the lens's domain: an infinite residual, a Jacobian that is not finite
    r_bad = r.copy()
    r_bad[[10, 11]] = np.inf
    jac_bad = dict(jac)
    blocks_bad = jac["points"].blocks.copy()
    blocks_bad[5] = np.nan
    jac_bad["points"] = type(jac["points"])(jac["points"].rows, jac["points"].items, blocks_bad)
    with np.errstate(all="raise"):                     # no 0 * inf on the way
        system_bad, g_bad, diag_bad = NormalEquations(blocks, "points")(jac_bad, r_bad, weights)
    assert np.all(np.isfinite(g_bad)) and np.all(np.isfinite(diag_bad))
    np.testing.assert_allclose(system_bad.solve(damping, g_bad), reference, rtol=1e-9, atol=1e-12)


def test_a_nan_weight_or_an_unfinite_row_that_takes_part_is_refused():
    blocks, jac, r, _ = _system_parts()
    weights = np.ones(r.size)
    weights[7] = np.nan
    with pytest.raises(InputError, match="row weights must be finite"):
        NormalEquations(blocks, "points")(jac, r, weights)
    r_bad = r.copy()
    r_bad[4] = np.inf
    with pytest.raises(InputError, match="not finite"):
        NormalEquations(blocks, "points")(jac, r_bad, np.ones(r.size))

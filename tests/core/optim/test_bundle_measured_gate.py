"""The squared refit's inlier gate measured from the noise (``BundleOptions.inlier_sigmas``, core/optim/bundle.py):
a gate from an assumed 1 px noise lets observations a few pixels off into the refit, where they bias the lens."""

from __future__ import annotations

import numpy as np
import pytest

from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust, measured_noise_px
from core.pipeline.multi_view.sequence import SequenceInputError, SequenceOptions
from tests.core.bundle_scenes import make_truth, perturb_camera, perturb_poses

SIGMA = 0.3                       # px, the keypoint noise measured on the rendered zoo lenses


def _rim_outliers(truth, fraction: float, seed: int):
    """``fraction`` of the observations beyond 0.6 r_max moved 3-5 px outwards along their radius (a wrong match
    of a repeated texture at the rim, as the zoo's carpet): a systematic pull on theta(r)."""
    rng = np.random.default_rng(seed)
    obs = truth.observations.copy()
    centre = np.asarray(truth.camera.view_field.center)
    radial = obs[:, 2:] - centre
    radius = np.linalg.norm(radial, axis=1)
    bad = (radius > 0.6 * truth.camera.r_max) & (rng.random(len(obs)) < fraction / 0.4)
    obs[bad, 2:] += radial[bad] / radius[bad, None] * rng.uniform(3.0, 5.0, int(bad.sum()))[:, None]
    return obs, bad


@pytest.fixture(scope="module")
def adjusted():
    """One scene with 0.3 px noise and about 5 % observations 3-5 px off, adjusted with the Cauchy scale and the
    gate of an assumed 1 px noise (2 px and 6 px, as the many-view global adjustments), the gate fixed or measured;
    and the same start on the observations without the offsets (the noise's own lens error, for reference)."""
    truth = make_truth(4, SIGMA, n_points=500, seed=21)
    obs, bad = _rim_outliers(truth, 0.05, 3)
    rng = np.random.default_rng(4)
    start = BundleProblem(perturb_camera(truth.camera, rng, fraction=0.02), perturb_poses(truth.poses, rng, 0.5, 0.02),
                          truth.points + rng.normal(scale=0.01, size=truth.points.shape), obs)
    assumed = dict(loss="cauchy", loss_scale_px=2.0, pose_std=False)
    fixed = bundle_adjust(start, BundleOptions(**assumed))
    measured = bundle_adjust(start, BundleOptions(**assumed, inlier_sigmas=3.72))
    clean = bundle_adjust(BundleProblem(start.cameras, start.poses, start.points3d, truth.observations),
                          BundleOptions(**assumed, inlier_sigmas=3.72))
    return truth, bad, fixed, measured, clean


def _theta_deviation_deg(camera, other) -> float:
    r = np.linspace(0.0, other.r_max, 60)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - other.theta_of_r(r))).max())


def test_the_measured_gate_keeps_the_offset_observations_out_and_the_lens_unbiased(adjusted):
    truth, bad, fixed, measured, clean = adjusted
    assert fixed.inlier_gate_px == 6.0 and fixed.measured_noise_px is None
    # the noise is measured as the one added (within the spread of a median over ~1000 norms and the dof guess)
    assert 0.8 * SIGMA < measured.measured_noise_px < 1.3 * SIGMA
    assert measured.inlier_gate_px == pytest.approx(max(1.0, 3.72 * measured.measured_noise_px))
    # the fixed gate takes every offset observation into the squared refit; the measured one most of them not (the
    # others' offset lies along their epipolar line, where their point absorbs it)
    assert fixed.inlier_mask[bad].mean() > 0.9
    assert measured.inlier_mask[bad].mean() < 0.5
    # and loses few good ones: 99.9 % of 2-D Gaussian errors are within 3.72 sigma (a point seen twice with one
    # bad observation loses its other one as well)
    assert np.mean(measured.inlier_mask[~bad]) > 0.95
    # theta(r) of the offset-free data: the fixed gate is pulled away from it, the measured one hardly
    bias_fixed = _theta_deviation_deg(fixed.camera, clean.camera)
    bias_measured = _theta_deviation_deg(measured.camera, clean.camera)
    assert bias_fixed > 4 * bias_measured, (bias_fixed, bias_measured)
    # the measured gate's lens is within 4 of its own standard deviations of the truth (noise only, no bias)
    assert np.all(np.abs(measured.camera.full_params - truth.camera.full_params) < 4 * measured.intrinsics_std[0])


def test_the_measured_gate_never_widens_the_configured_one_nor_drops_below_the_floor():
    norms = np.random.default_rng(0).rayleigh(5.0, 2000)              # a noise of 5 px
    sigma = measured_noise_px(norms, 0)
    assert sigma == pytest.approx(5.0, rel=0.05)
    assert measured_noise_px(norms, 4000) == float("inf")              # nothing left to measure with
    # the absorbed parameters make the residuals smaller than the noise: the estimate is scaled back up
    assert measured_noise_px(norms, 2000) == pytest.approx(np.sqrt(2.0) * sigma)
    truth = make_truth(2, 0.05, n_points=150, seed=22)
    tight = bundle_adjust(truth.problem(), BundleOptions(loss="cauchy", loss_scale_px=0.5, inlier_sigmas=3.72,
                                                         inlier_floor_px=0.4, pose_std=False))
    assert tight.inlier_gate_px == 0.4                                 # 3.72 x ~0.05 px is under the floor
    wide = bundle_adjust(truth.problem(), BundleOptions(loss="cauchy", loss_scale_px=0.1, inlier_sigmas=100.0,
                                                        pose_std=False))
    assert wide.inlier_gate_px == pytest.approx(0.3)                   # the configured 3 Cauchy scales


@pytest.mark.parametrize("kwargs", [dict(inlier_sigmas=0.0), dict(inlier_sigmas=float("nan")),
                                    dict(inlier_floor_px=-1.0)])
def test_bad_gate_options_are_clear_errors(kwargs):
    with pytest.raises(BundleError, match=next(iter(kwargs))):
        BundleOptions(**kwargs)


def test_the_sequence_option_validates_itself():
    with pytest.raises(SequenceInputError, match="inlier_sigmas"):
        SequenceOptions(inlier_sigmas=-3.0)

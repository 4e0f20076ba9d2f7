"""The measured heavy-tailed noise model of the final adjustments (``BundleOptions.noise_model="student_t"``,
core/optim/bundle.py): the residual coordinates' Student-t fitted after the robust pass, its maximum likelihood (a
Cauchy loss of scale sqrt(ν) s) instead of a squared refit on a gate from an assumed noise."""

from __future__ import annotations

import numpy as np
import pytest

from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust, measured_student_t
from core.pipeline.multi_view.sequence import SequenceInputError, SequenceOptions
from tests.core.bundle_scenes import make_truth, perturb_camera, perturb_poses

ASSUMED = dict(loss="cauchy", loss_scale_px=2.0, pose_std=False)     # σ 1 px assumed: Cauchy 2 px, gate 6 px


def test_the_t_of_the_residuals_is_measured():
    rng = np.random.default_rng(5)
    heavy = measured_student_t(0.12 * rng.standard_t(1.7, size=(3000, 2)), 0)
    assert 1.2 < heavy.dof < 2.4 and heavy.scale_px == pytest.approx(0.12, rel=0.1)
    gaussian = measured_student_t(rng.normal(scale=0.5, size=(3000, 2)), 0)
    assert gaussian.dof > 15 and gaussian.scale_px == pytest.approx(0.5, rel=0.08)
    assert measured_student_t(np.ones((10, 2)), 20) is None            # no redundancy: nothing measured


def _heavy_noise_and_rim_offsets(truth, seed: int):
    """The true pixels with the zoo's measured noise (a Student-t of ν 1.7 and scale 0.15 px per coordinate, issue
    #16), and 5 % of the observations beyond 0.6 r_max moved 3-5 px outwards along their radius (wrong matches of a
    repeated texture at the rim, as the zoo's carpet): (observations without and with the offsets, offset mask)."""
    rng = np.random.default_rng(seed)
    cam = truth.camera
    radial = truth.pixels_true - np.asarray(cam.view_field.center)
    radius = np.linalg.norm(radial, axis=1)
    clean = truth.observations.copy()
    clean[:, 2:] = truth.pixels_true + 0.15 * rng.standard_t(1.7, size=radial.shape)
    rim = radius > 0.6 * cam.r_max
    bad = rim & (rng.random(len(radius)) < 0.05 / np.mean(rim))
    offset = clean.copy()
    offset[bad, 2:] += radial[bad] / radius[bad, None] * rng.uniform(3.0, 5.0, int(bad.sum()))[:, None]
    return clean, offset, bad


def _theta_deviation_deg(camera, other) -> float:
    r = np.linspace(0.0, 0.95 * other.r_max, 60)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - other.theta_of_r(r))).max())


def test_the_t_model_is_not_pulled_by_rim_offsets_the_assumed_gate_lets_in():
    truth = make_truth(4, 0.0, n_points=500, seed=21)
    clean, offset, bad = _heavy_noise_and_rim_offsets(truth, 3)
    rng = np.random.default_rng(4)
    start = (perturb_camera(truth.camera, rng, fraction=0.02), perturb_poses(truth.poses, rng, 0.5, 0.02),
             truth.points + rng.normal(scale=0.01, size=truth.points.shape))

    def adjusted(observations, **options):
        return bundle_adjust(BundleProblem(*start, observations), BundleOptions(**ASSUMED, **options))

    fixed, t_model = adjusted(offset), adjusted(offset, noise_model="student_t")
    assert fixed.noise_dof is None and fixed.measured_noise_px is None
    # the tail is measured as heavy (a Gaussian's ν would be at the grid's top, 64), its scale near the noise's
    # (0.15 px; scaled up for the ~half of the residual dimensions the points absorb)
    assert t_model.noise_dof < 4 and 0.1 < t_model.measured_noise_px < 0.4
    assert fixed.inlier_mask[bad].mean() > 0.9                      # the 6 px gate refits on the offsets
    # each estimator against itself on the same noise without the offsets: what the offsets pulled
    bias_fixed = _theta_deviation_deg(fixed.camera, adjusted(clean).camera)
    bias_t = _theta_deviation_deg(t_model.camera, adjusted(clean, noise_model="student_t").camera)
    assert bias_fixed > 3 * bias_t, (bias_fixed, bias_t)


def test_bad_noise_model_options_are_clear_errors():
    with pytest.raises(BundleError, match="noise_model"):
        BundleOptions(noise_model="gauss")
    with pytest.raises(BundleError, match="inlier_sigmas"):
        BundleOptions(noise_model="student_t", inlier_sigmas=3.72)
    with pytest.raises(SequenceInputError, match="noise_model"):
        SequenceOptions(noise_model="laplace")

"""The public structure steps of the two-view pipeline (core/pipeline/two_view/structure.py): triangulation of the
inliers and the two-view bundle adjustment, on a synthetic fish-eye pair with outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.geometry.rotations import skew
from core.pipeline.two_view.state import TwoViewState
from core.pipeline.two_view.structure import (BundleStepOptions, TriangulationOptions, bundle_step,
                                     reprojection_errors_px, triangulation_step)
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((400.0, 380.0), (360.0, 360.0), 0.0)
SIGMA = 0.5


@pytest.fixture(scope="module")
def pair():
    cam = Camera(make_model("equisolid"), np.array([360.0 / (2 * math.sin(math.radians(95) / 2))]), VF)
    data = make_two_view(cam, box_room(np.random.default_rng(1)), sigma=SIGMA, outlier_fraction=0.2,
                         n_inliers=250, seed=2)
    return cam, data


def _state(cam, data, params_scale=1.0):
    """A state as the hierarchy leaves it: the camera (scaled focal), the true pose, the true inliers."""
    start = Camera(cam.model, cam.params * params_scale, VF)
    return TwoViewState(data.matches, VF, VF, 190.0, sigma_px=SIGMA, camera=start, R=data.R, t=data.t,
                        E=skew(data.t) @ data.R, inlier_mask=data.inlier_mask.copy())


def test_triangulation_step_recovers_the_true_points(pair):
    cam, data = pair
    state = triangulation_step(_state(cam, data), TriangulationOptions(0.2))
    true_of_match = dict(zip(np.flatnonzero(data.inlier_mask), data.points3d))
    truth = np.array([true_of_match[i] for i in state.point_inliers])
    assert len(state.point_inliers) >= 0.9 * data.inlier_mask.sum()
    # 0.5 px noise at ~0.005 rad/px gives a few mrad per ray: relative point errors of a few per cent
    rel = np.linalg.norm(state.points3d - truth, axis=1) / np.linalg.norm(truth, axis=1)
    assert np.median(rel) < 0.05
    d1, d2, visible = reprojection_errors_px(state, state.camera, state.R, state.t, state.points3d,
                                             state.point_inliers)
    assert visible.all() and np.sqrt(np.mean(np.r_[d1, d2] ** 2)) < 2 * SIGMA
    assert state.steps[-1]["points"] == len(state.point_inliers)


def test_bundle_step_corrects_a_wrong_focal_and_reclassifies(pair):
    cam, data = pair
    state = triangulation_step(_state(cam, data, params_scale=1.05))
    out = bundle_step(state, BundleStepOptions(max_iterations=100))
    rec = out.steps[-1]
    # the 5 % focal error is removed down to the noise level (250 points, 0.5 px)
    assert abs(out.camera.params[0] / cam.params[0] - 1) < 0.01
    assert rec["rms_px"] < SIGMA and 0 < rec["intrinsics_std"]["f"] < 0.01 * cam.params[0]
    assert np.linalg.norm(out.t) == pytest.approx(1.0)
    # the re-classification keeps the true inliers and drops almost all outliers
    assert (out.inlier_mask & data.inlier_mask).sum() >= 0.97 * data.inlier_mask.sum()
    assert (out.inlier_mask & ~data.inlier_mask).sum() <= 0.05 * (~data.inlier_mask).sum()
    fixed = bundle_step(state, BundleStepOptions(max_iterations=100, threshold_px=100.0))
    assert fixed.steps[-1]["threshold_px"] == 100.0 and fixed.inlier_mask.sum() > out.inlier_mask.sum()


def test_structure_options_and_states_are_checked(pair):
    cam, data = pair
    with pytest.raises(InputError, match="min_parallax_deg"):
        TriangulationOptions(60.0)
    with pytest.raises(InputError, match="threshold_px"):
        BundleStepOptions(threshold_px=-1.0)
    with pytest.raises(InputError, match="3D points"):
        bundle_step(_state(cam, data))

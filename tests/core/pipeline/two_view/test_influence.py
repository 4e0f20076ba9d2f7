"""The influence of single matches on theta(r) (core.pipeline.two_view.influence) and the influence check after the
lens-model choice (core.pipeline.two_view.autocalibrate): the first-order prediction against really removing a match, the
standard error against the bundle adjustment's own covariance, and the seeded end-to-end case the check
fixed (an equisolid 200 deg lens, 50 % outliers: three false matches within the noise of their epipolar
curves kept theta(r) 0.43 deg off; the issue's goal is 0.2 deg)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_optimal
from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust
from core.pipeline.two_view.influence import INFLUENCE_LIMIT, theta_influence
from core.pipeline.two_view.lens_choice import adjust_candidate
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

R_MAX = 480.0
VF = ViewField((640.0, 512.0), (R_MAX, R_MAX), 0.0)
SCENE = box_room(seed=1, n_surface=4000, n_clutter=800)


def equisolid(fov_deg: float) -> Camera:
    model = make_model("equisolid")
    return Camera(model, model.initial_params(R_MAX, math.radians(fov_deg / 2)), VF)


def _ml_solution(n_inliers: int):
    """The maximum-likelihood two-view adjustment (equisolid lens, clean inliers at 0.5 px, started at the truth)."""
    cam = equisolid(200.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=0.5, outlier_fraction=0.0, n_inliers=n_inliers, seed=5)
    tri = triangulate_optimal(cam.pixels_to_rays(data.matches[:, :2]), cam.pixels_to_rays(data.matches[:, 2:]),
                              Rigid3(data.R, data.t), 0.2)
    m = data.matches[tri.valid_mask]
    best = adjust_candidate("equisolid", cam, (), data.R, data.t, tri.points[tri.valid_mask], m[:, :2], m[:, 2:])
    return best, m


@pytest.fixture(scope="module")
def ml_solution():
    return _ml_solution(200)


@pytest.fixture(scope="module")
def ml_solution_500():
    return _ml_solution(500)


def test_predicted_change_matches_removing_the_match(ml_solution):
    """For the most influential match, the first-order change of theta(r) agrees with adjusting again without
    it (within 25 %: the prediction omits the match's own leverage term 1 / (1 - h), a few per cent here),
    and it is far larger than the median match's."""
    best, m = ml_solution
    inf = theta_influence(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:])
    k = int(np.argmax(inf.z))
    keep = np.ones(len(m), bool)
    keep[k] = False
    again = adjust_candidate("equisolid", best.camera, (), best.R, best.t, best.points[keep], m[keep, :2],
                             m[keep, 2:])
    actual = again.camera.theta_of_r(inf.radii) - best.camera.theta_of_r(inf.radii)
    predicted = inf.delta_theta[k]
    assert np.abs(actual).max() > 0
    assert np.abs(actual - predicted).max() <= 0.25 * np.abs(actual).max()
    assert inf.z[k] > 3 * np.median(inf.z)


def test_standard_error_agrees_with_the_bundle_adjustment(ml_solution_500):
    """SE(theta(r)) = |dtheta/df| std(f) with std(f) from core.optim.bundle's covariance (its own Jacobian and
    gauge), within 2 %; and 500 clean inliers (the benchmark's number) have no match above the influence limit
    (the largest z of 500 clean matches was 0.31-0.32 for seeds 3, 5, 7; with 200 one rim match reaches 1.1,
    which the check would drop: it costs variance, not bias)."""
    best, m = ml_solution_500
    inf = theta_influence(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:])
    K = len(m)
    obs = np.concatenate([np.column_stack([np.zeros(K), np.arange(K), m[:, :2]]),
                          np.column_stack([np.ones(K), np.arange(K), m[:, 2:]])])
    ba = bundle_adjust(BundleProblem((best.camera,), [Rigid3.identity(), Rigid3(best.R, best.t)], best.points, obs),
                       BundleOptions(freeze_intrinsics=("centre",), max_iterations=0, pose_std=False))
    std_f = float(ba.intrinsics_std[0][0])
    _, _, dth_dp = best.camera.model.theta_derivatives(inf.radii, best.camera.params)
    expected = np.abs(dth_dp[:, 0]) * std_f
    assert np.allclose(inf.theta_std, expected, rtol=0.02)
    assert inf.z.max() <= INFLUENCE_LIMIT


@pytest.mark.slow
def test_influence_check_fixes_the_seeded_equisolid_case():
    """Equisolid 200 deg, 500 inliers + 500 outliers at 0.5 px (bench/autocal.py's case, seed 3): before the
    check three false matches within the noise of their epipolar curves stayed among the inliers and theta(r)
    was 0.43 deg off; now the check drops at least one match, theta(r) is within the issue's 0.2 deg for
    r <= 0.95 r_max and the inlier F1 stays >= 0.97."""
    cam = equisolid(200.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=0.5, outlier_fraction=0.5, n_inliers=500, seed=3)
    res = autocalibrate_two_view(data.matches, (1280, 1024), VF, fov_deg=200.0, camera="auto", seed=0,
                                 options=TwoViewOptions(sigma_px=0.5))
    r = np.linspace(0.0, 0.95 * R_MAX, 200)
    err = float(np.degrees(np.abs(res.camera.theta_of_r(r) - cam.theta_of_r(r)).max()))
    choice = [rec for rec in res.steps if "bic" in rec and not rec["name"].startswith("(not chosen)")][-1]
    tp = int(np.sum(res.inlier_mask & data.inlier_mask))
    f1 = 2 * tp / (res.inlier_mask.sum() + data.inlier_mask.sum())
    assert choice["influence_rejected"] >= 1
    assert err <= 0.2, err
    assert f1 >= 0.97

"""The final lens-model choice (core.pipeline.two_view.lens_choice): every ladder model adjusted by maximum
likelihood, the lowest BIC kept; the fixed-parameter option of the bundle adjustment it relies on; and the
seeded end-to-end case the choice fixed (a stereographic 190 deg lens: before, a free Kannala-Brandt
polynomial was kept and theta(r) was 1.8 deg off, the rotation 0.54 deg)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry import angle_between_rotations
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_optimal
from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust
from core.pipeline.two_view.lens_choice import select_lens_model, start_camera
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

R_MAX = 480.0
VF = ViewField((640.0, 512.0), (R_MAX, R_MAX), 0.0)
SCENE = box_room(seed=1, n_surface=4000, n_clutter=800)
SIGMA = 0.5


def lens(name: str, fov_deg: float) -> Camera:
    model = make_model(name)
    return Camera(model, model.initial_params(R_MAX, math.radians(fov_deg / 2)), VF)


def theta_error_deg(camera: Camera, truth: Camera) -> float:
    r = np.linspace(0.0, 0.95 * R_MAX, 200)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - truth.theta_of_r(r)).max()))


@pytest.fixture(scope="module")
def stereographic_inliers():
    """500 noisy inlier matches of a stereographic 190 deg lens, the true pose, optimal triangulation."""
    cam = lens("stereographic", 190.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=SIGMA, outlier_fraction=0.0, n_inliers=500, seed=3)
    rays1, rays2 = cam.pixels_to_rays(data.matches[:, :2]), cam.pixels_to_rays(data.matches[:, 2:])
    tri = triangulate_optimal(rays1, rays2, Rigid3(data.R, data.t), 0.2)
    keep = tri.valid_mask
    return cam, data, tri.points[keep], data.matches[keep]


def test_ladder_keeps_the_lens_and_reaches_the_ml_bound(stereographic_inliers):
    """Started from eq. 15 fitted to the lens (0.37 deg off: what the hierarchy delivers), the ladder keeps the
    one-parameter stereographic model (a free polynomial scatters by more than a degree from two views), its
    theta(r) within 0.2 deg for r <= 0.95 r_max, the rotation within 0.05 deg (the issue's goals), and its
    residual RMS at the maximum-likelihood bound sigma sqrt((N - d) / N), N = 4 K coordinates, d = 3 K + 5 + 1
    (the chi-square(N - d) spread is sqrt(2 / (N - d)) = 6 %: 15 % allowed)."""
    cam, data, points, matches = stereographic_inliers
    start, err = start_camera(cam, "fisheye_asin")
    assert 0.2 < err < 1.0                                      # the start really is off
    best, rec = select_lens_model(start, data.R, data.t, points, matches[:, :2], matches[:, 2:])
    assert best.label == "stereographic" and rec["label"] == "stereographic"
    assert rec["bic"]["stereographic"] == min(rec["bic"].values())
    assert {"fisheye_asin", "kannala_brandt"} <= set(rec["bic"])
    assert theta_error_deg(best.camera, cam) < 0.2
    assert float(np.degrees(angle_between_rotations(best.R, data.R))) < 0.05
    K = len(points)
    n, d = 4 * K, 3 * K + 5 + 1
    bound = SIGMA * math.sqrt((n - d) / n)
    assert abs(math.sqrt(best.chi2 / best.n_observations) / bound - 1.0) < 0.15
    assert abs(np.linalg.norm(best.t) - 1.0) < 1e-9


def test_lower_order_polynomial_start_and_frozen_parameters(stereographic_inliers):
    """Kannala-Brandt (f, k1, k2): the start fit and the adjustment keep k3 = k4 = 0 exactly while f, k1, k2
    move; a frozen index beyond the parameters is a clear error."""
    cam, data, points, matches = stereographic_inliers
    start, err = start_camera(cam, "kannala_brandt", (3, 4))
    assert start.params[3] == 0.0 and start.params[4] == 0.0 and err < 0.1
    problem = BundleProblem.two_view(start, data.R, data.t, points, matches)
    res = bundle_adjust(problem, BundleOptions(freeze_intrinsics=("centre",), freeze_params=(3, 4),
                                               pose_std=False, max_iterations=30))
    p = res.cameras[0].params
    assert p[3] == 0.0 and p[4] == 0.0
    assert not np.allclose(p[:3], start.params[:3])
    with pytest.raises(BundleError, match="freeze_params"):
        bundle_adjust(problem, BundleOptions(freeze_params=(9,)))
    with pytest.raises(BundleError, match="freeze_params"):
        BundleOptions(freeze_params=(-1,))


@pytest.mark.slow
def test_stereographic_190_end_to_end():
    """The seeded case of bench/autocal.py that missed the goals (theta 1.78 deg, rotation 0.54 deg): 1000
    tentative matches, 50 % outliers, sigma 0.5 px. Now theta(r) within the issue's 0.2 deg, the rotation
    within 0.1 deg (the ML estimate from the true inliers alone is 0.04 deg off), F1 >= 0.97."""
    cam = lens("stereographic", 190.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=SIGMA, outlier_fraction=0.5, n_inliers=500, seed=3)
    res = autocalibrate_two_view(data.matches, (1280, 1024), VF, fov_deg=190.0, camera="auto", seed=0,
                                 options=TwoViewOptions(sigma_px=SIGMA))
    assert res.camera.model.name == "stereographic"
    assert theta_error_deg(res.camera, cam) < 0.2
    assert float(np.degrees(angle_between_rotations(res.R, data.R))) < 0.1
    tp = np.sum(res.inlier_mask & data.inlier_mask)
    assert 2 * tp / (res.inlier_mask.sum() + data.inlier_mask.sum()) >= 0.97
    assert any(s["name"].startswith("lens model choice") for s in res.steps)


def test_the_ladder_on_worker_processes_chooses_what_this_process_chooses(stereographic_inliers):
    """The rungs as tasks of two worker processes (core/parallel.py): the same model kept, every rung's BIC and
    the kept camera, pose and points bit for bit as adjusted here, the rungs in the ladder's order, the rungs left
    out with the same reasons."""
    from core.parallel import ProcessExecutor

    cam, data, points, matches = stereographic_inliers
    start, _ = start_camera(cam, "fisheye_asin")
    here, rec_here = select_lens_model(start, data.R, data.t, points, matches[:, :2], matches[:, 2:])
    with ProcessExecutor(2) as executor:
        there, rec_there = select_lens_model(start, data.R, data.t, points, matches[:, :2], matches[:, 2:],
                                             executor=executor)
    assert there.label == here.label == "stereographic"
    assert list(rec_there["bic"]) == list(rec_here["bic"]) and rec_there["bic"] == rec_here["bic"]
    assert rec_there["skipped"] == rec_here["skipped"]
    assert np.array_equal(there.camera.params, here.camera.params)
    assert np.array_equal(there.R, here.R) and np.array_equal(there.points, here.points)

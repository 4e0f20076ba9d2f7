"""The parts of the two-view pipeline: state validation, pixel-to-angle scales, GRIC, degeneracy checks,
the local refinement, and the zero-parameter step on an exactly equi-angular camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.geometry import angle_between_rotations
from core.geometry.rotations import so3_exp
from core.pipeline.two_view.degeneracy import check_motion, eq23_residuals
from core.pipeline.two_view.family_choice import gric
from core.optim.camera_pose import refine_camera_and_pose
from core.pipeline.two_view.state import TwoViewState
from core.pipeline.two_view.steps import StepOptions, zero_parameter_step
from core.cameras.angle_scale import angle_per_pixel, match_scales
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((400.0, 380.0), (360.0, 360.0), 0.0)


def equiangular_camera(fov_deg: float = 190.0) -> Camera:
    model = make_model("equiangular", theta_max=math.radians(fov_deg / 2), r_max=VF.r_max)
    return Camera(model, np.zeros(0), VF)


def test_state_rejects_bad_input():
    m = np.random.default_rng(0).uniform(0, 700, (40, 4))
    with pytest.raises(InputError, match="too few matches"):
        TwoViewState(m[:5], VF, VF, 190.0)
    bad = m.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        TwoViewState(bad, VF, VF, 190.0)
    with pytest.raises(InputError, match="fov_deg"):
        TwoViewState(m, VF, VF, 5.0)
    with pytest.raises(InputError, match="scores"):
        TwoViewState(m, VF, VF, 190.0, scores=np.ones(3))


def test_angle_per_pixel_of_equiangular_and_equisolid():
    """Equi-angular: radial and tangential scales agree only at the centre; s(r) from the formulas."""
    cam = equiangular_camera(180.0)
    slope = math.radians(90.0) / VF.r_max
    r = np.array([1e-3, 100.0, 300.0])
    px = np.column_stack([VF.center[0] + r, np.full(3, VF.center[1])])
    expected = np.sqrt(0.5 * (slope ** 2 + (np.sin(slope * r) / r) ** 2))
    np.testing.assert_allclose(angle_per_pixel(cam, px), expected, rtol=1e-9)
    # equisolid: dtheta/dr = 1 / (f cos(theta/2)), at r -> 0 both scales are 1/f
    f = 200.0
    es = Camera(make_model("equisolid"), np.array([f]), VF)
    np.testing.assert_allclose(angle_per_pixel(es, np.array([VF.center])), [1.0 / f], rtol=1e-6)
    assert match_scales(es, es, np.array([[*VF.center, *VF.center]]))[0] == pytest.approx(1.0 / f, rel=1e-6)


def test_gric_formula_and_preference():
    """Torr's GRIC on hand-made residuals: sum of min(e²/σ², 2) + 3 n log 4 + k log 4n."""
    e = np.array([0.0, 1.0, 2.0, 100.0])
    value = gric(e, 1.0, 5)
    assert value == pytest.approx((0 + 1 + 2 + 2) + 3 * 4 * math.log(4) + 5 * math.log(16))
    # same residuals: the model with more parameters scores worse; better residuals win
    rng = np.random.default_rng(1)
    small = np.abs(rng.normal(0, 0.5, 500))
    assert gric(small, 0.5, 6) > gric(small, 0.5, 5)
    assert gric(small * 2.0, 0.5, 5) > gric(small, 0.5, 6)


def test_eq23_and_motion_classes():
    rng = np.random.default_rng(2)
    u1 = rng.uniform(-300, 300, (200, 2))
    u2 = u1 + rng.normal(0, 20, (200, 2))
    t = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(eq23_residuals(u1, u2, t),
                               u2[:, 0] * t[1] + u2[:, 1] * t[0] - u1[:, 0] * t[1] - u1[:, 1] * t[0])
    forward = check_motion(np.array([0.02, -0.03, 1.0]), u1, u2, 360.0)
    assert forward.forward and not forward.sideways
    assert any("forward" in w for w in forward.warnings)
    side = check_motion(np.array([1.0, 0.05, 0.1]), u1, u2, 360.0)
    assert side.sideways and not side.forward and side.warnings == ()
    # sideways along x with v2 = v1 everywhere: eq. (23) holds, a warning
    flat = u1.copy()
    flat[:, 0] += 15.0
    assert check_motion(np.array([1.0, 0.0, 0.1]), u1, flat, 360.0).warnings


def _scene_data(camera: Camera, outliers: float, seed: int = 4, kind: str = "general"):
    scene = box_room(seed=1, n_surface=2500, n_clutter=500)
    return make_two_view(camera, scene, kind=kind, sigma=0.5, outlier_fraction=outliers,
                         n_inliers=300, seed=seed)


def test_refinement_recovers_perturbed_parameters():
    """From a 3 % wrong scale and a 1 deg wrong rotation the refinement on the true inliers returns to
    the truth within the noise: theta error << the perturbation (0.03 * 95 deg = 2.9 deg)."""
    cam = Camera(make_model("fisheye_linear"), np.array([math.radians(95.0) / VF.r_max]), VF)
    data = _scene_data(cam, 0.0)
    state = TwoViewState(data.matches, VF, VF, 190.0)
    R_start = so3_exp(np.radians([1.0, 0.0, 0.0])) @ data.R
    scales = match_scales(cam, cam, data.matches)
    ref = refine_camera_and_pose(cam.model, cam.params * 1.03, R_start, data.t, state.u1, state.u2, scales,
                                 VF.r_max, f_scale_px=1.5, max_nfev=100)
    assert ref.success
    r = np.linspace(0, VF.r_max, 50)
    err = np.degrees(np.abs(cam.model.theta(r, ref.params) - cam.theta_of_r(r)).max())
    assert err < 0.5
    assert float(np.degrees(angle_between_rotations(ref.R, data.R))) < 0.2


def test_zero_parameter_step_on_an_equiangular_camera():
    """The exact zero-parameter model: 50 % random outliers are rejected (F1 >= 0.97) and the rotation
    is found within 0.2 deg (0.5 px noise over ~360 px ≈ 0.13 deg per match, averaged over 300)."""
    cam = equiangular_camera(190.0)
    data = _scene_data(cam, 0.5)
    state = TwoViewState(data.matches, VF, VF, 190.0, sigma_px=0.5)
    out = zero_parameter_step(state, StepOptions(seed=1))
    assert out is not state and state.camera is None         # a new state, the old one untouched
    mask = out.inlier_mask
    tp = np.sum(mask & data.inlier_mask)
    f1 = 2 * tp / (mask.sum() + data.inlier_mask.sum())
    assert f1 >= 0.97
    assert float(np.degrees(angle_between_rotations(out.R, data.R))) < 0.2
    assert math.degrees(math.acos(min(1.0, float(out.t @ data.t)))) < 1.5
    rec = out.steps[-1]
    assert rec["model"] == "equiangular" and rec["inliers"] == int(mask.sum()) and rec["seconds"] > 0


def test_view_fields_of_one_lens_are_merged():
    from core.viewfield.precalibration import shared_view_fields

    a = ViewField((400.0, 300.0), (286.0, 286.0), 0.0)
    b = ViewField((401.6, 298.4), (287.0, 287.0), 0.0)
    m1, m2 = shared_view_fields([a, b])
    assert m1 == m2 and m1.center == pytest.approx((400.8, 299.2)) and m1.r_max == pytest.approx(286.5)
    far = ViewField((430.0, 300.0), (286.0, 286.0), 0.0)       # 30 px apart: two different fits
    assert shared_view_fields([a, far]) == [a, far]


def test_view_fields_of_many_images_of_one_lens_are_merged_and_a_stray_fit_kept():
    """Fifteen noisy detections of one lens (1.5 px scatter) and one of another lens: the fifteen share
    their mean, nearer the truth than a typical single detection; the stray one keeps its own."""
    from core.viewfield.precalibration import shared_view_fields

    rng = np.random.default_rng(4)
    truth = np.array([385.8, 241.0])
    dets = [ViewField(tuple(truth + rng.normal(0, 1.5, 2)), (286.0 + rng.normal(0, 1.0),) * 2, 0.0)
            for _ in range(15)]
    stray = ViewField((300.0, 241.0), (200.0, 200.0), 0.0)
    out = shared_view_fields(dets + [stray])
    assert out[-1] == stray and all(v == out[0] for v in out[:15])
    err = np.hypot(*(np.array(out[0].center) - truth))
    single = np.median([np.hypot(*(np.array(v.center) - truth)) for v in dets])
    assert err < 0.6 < single and err < single / 2
    assert shared_view_fields([stray]) == [stray]

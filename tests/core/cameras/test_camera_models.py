"""Every registered camera model: round trips over the whole view field (also beyond 90 deg),
invisibility, Jacobians against central differences, Theorem 1 of Mičušík–Pajdla (eq. 7), the
theta(r) table, and one independent physical or mathematical fact per model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras import Camera, CameraModelError, camera_from_dict, make_model, model_names
from core.viewfield.precalibration import ViewField

R_MAX = 500.0
VF = ViewField((640.3, 480.7), (R_MAX, 470.0), 30.0)  # a rotated, slightly elliptic view field
TH97 = math.radians(97.0)  # half of a 194 deg field of view
NARROW = {"perspective", "division"}  # ordinary cameras: test them below 90 deg
RNG_SEED = 20061

# (constants, params) with a field of view of 190-200 deg (perspective / division: 120 deg).
# Chosen by hand from each model's formula, not from the code.
CASES = {
    "equiangular": (dict(theta_max=math.radians(98.0), r_max=R_MAX), []),
    "fisheye_linear": ({}, [TH97 / R_MAX]),
    "fisheye_linear_inv": ({}, [R_MAX / TH97]),
    "fisheye_rational_1p": (dict(theta_max=TH97, r_max=R_MAX), [3e-7]),
    "fisheye_asin_1p": (dict(theta_max=TH97, r_max=R_MAX), [0.4]),
    "fisheye_rational": ({}, [3.5e-3, 2e-7]),           # theta(500) = 1.75 / 1.05 rad = 95.5 deg
    "fisheye_asin": ({}, [300.0, 0.3]),                 # asin(0.5) / 0.3 rad = 100 deg
    "equisolid": ({}, [334.0]),                         # 2 asin(500 / 668) = 96.9 deg
    "stereographic": ({}, [221.0]),                     # 2 atan(500 / 442) = 97.0 deg
    "kannala_brandt": ({}, [300.0, -0.02, 0.003, -1e-4, 1e-5]),  # ~98.7 deg
    "paracatadioptric": ({}, [442.0]),                  # 2 atan(500 / 442) = 97.0 deg
    "hyperbolic": ({}, [0.8, 342.0]),                   # ~97 deg
    "hyperbolic_1p": (dict(theta_max=TH97, r_max=R_MAX), [0.8]),
    "spherical": ({}, [668.0]),                         # 2 asin(500 / 668) = 96.9 deg
    "perspective": ({}, [288.7]),                       # atan(500 / 288.7) = 60 deg
    "division": ({}, [400.0, -1e-6]),                   # atan2(500, 300) = 59 deg
}

# further parameter regimes, for the derivative tests
EXTRA_CASES = {
    "fisheye_asin b<0": ("fisheye_asin", {}, [300.0, -0.3]),
    "fisheye_asin b=-2e-3": ("fisheye_asin", {}, [300.0, -2e-3]),  # series branch
    "fisheye_asin b=0.02": ("fisheye_asin", {}, [300.0, 0.02]),    # series / closed-form boundary
    "fisheye_asin_1p b<0": ("fisheye_asin_1p", dict(theta_max=TH97, r_max=R_MAX), [-0.4]),
    "fisheye_asin_1p b=3e-3": ("fisheye_asin_1p", dict(theta_max=TH97, r_max=R_MAX), [3e-3]),
    "fisheye_rational b<0": ("fisheye_rational", {}, [3.2e-3, -1e-7]),
    "fisheye_rational_1p b<0": ("fisheye_rational_1p", dict(theta_max=TH97, r_max=R_MAX), [-5e-7]),
    "division k>0": ("division", {}, [400.0, 5e-7]),
    "hyperbolic xi=1": ("hyperbolic", {}, [1.0, 442.0]),
    "hyperbolic_1p xi=0.6 at 230 deg": ("hyperbolic_1p", dict(theta_max=math.radians(115.0), r_max=R_MAX), [0.6]),
}

# Theorem 1 (eq. 7): scaling the image by rho is absorbed by these parameter (and constant) changes,
# derived by substituting r' = rho r into each formula.
SCALING = {
    "equiangular": lambda c, p, rho: ({**c, "r_max": rho * c["r_max"]}, p),
    "fisheye_linear": lambda c, p, rho: (c, [p[0] / rho]),
    "fisheye_linear_inv": lambda c, p, rho: (c, [p[0] * rho]),
    "fisheye_rational_1p": lambda c, p, rho: ({**c, "r_max": rho * c["r_max"]}, [p[0] / rho ** 2]),
    "fisheye_asin_1p": lambda c, p, rho: ({**c, "r_max": rho * c["r_max"]}, [p[0]]),
    "fisheye_rational": lambda c, p, rho: (c, [p[0] / rho, p[1] / rho ** 2]),
    "fisheye_asin": lambda c, p, rho: (c, [p[0] * rho, p[1]]),
    "equisolid": lambda c, p, rho: (c, [p[0] * rho]),
    "stereographic": lambda c, p, rho: (c, [p[0] * rho]),
    "kannala_brandt": lambda c, p, rho: (c, [p[0] * rho, *p[1:]]),
    "paracatadioptric": lambda c, p, rho: (c, [p[0] * rho]),
    "hyperbolic": lambda c, p, rho: (c, [p[0], p[1] * rho]),
    "hyperbolic_1p": lambda c, p, rho: ({**c, "r_max": rho * c["r_max"]}, [p[0]]),
    "spherical": lambda c, p, rho: (c, [p[0] * rho]),
    "perspective": lambda c, p, rho: (c, [p[0] * rho]),
    "division": lambda c, p, rho: (c, [p[0] * rho, p[1] / rho ** 2]),
}


def case(name):
    """(constants, params) of a model; a model without a hand-made case uses its initial_params."""
    if name in CASES:
        return CASES[name]
    model = make_model(name)
    return {}, list(model.initial_params(R_MAX, math.radians(60.0 if name in NARROW else 97.0)))


def camera(name, vf=VF):
    constants, params = case(name)
    return Camera(make_model(name, **constants), np.array(params, float), vf)


def all_cases():
    out = [(n, n, *case(n)) for n in model_names()]
    out += [(k, *v) for k, v in EXTRA_CASES.items()]
    return pytest.mark.parametrize("name, constants, params", [c[1:] for c in out],
                                   ids=[c[0] for c in out])


def unit(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


def angle_between(a, b):
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def view_field_pixels(vf=VF, n_r=41, n_phi=36):
    """Pixels on a polar grid of the precalibrated disk, rim included, plus random interior pixels."""
    r = np.linspace(0.0, vf.r_max, n_r)
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    u = np.stack([np.outer(r, np.cos(phi)).ravel(), np.outer(r, np.sin(phi)).ravel()], axis=1)
    rng = np.random.default_rng(RNG_SEED)
    rr = vf.r_max * np.sqrt(rng.uniform(0, 1, 300))
    pp = rng.uniform(0, 2 * np.pi, 300)
    u = np.concatenate([u, np.stack([rr * np.cos(pp), rr * np.sin(pp)], axis=1)])
    return vf.from_precalibrated(u)


# ---- the registry -----------------------------------------------------------------------------
def test_registry_holds_every_model_of_the_brief():
    expected = {"equiangular", "fisheye_linear", "fisheye_linear_inv", "fisheye_rational_1p",
                "fisheye_asin_1p", "fisheye_rational", "fisheye_asin", "equisolid", "stereographic",
                "kannala_brandt", "paracatadioptric", "hyperbolic", "spherical", "perspective",
                "division"}
    assert expected <= set(model_names())


@pytest.mark.parametrize("name", model_names())
def test_model_declares_groups_and_theorem1_rule(name):
    model = make_model(name, **case(name)[0])
    covered = sorted(i for g in ("scale", "distortion") for i in model.groups[g])
    assert covered == list(range(len(model.param_names)))
    assert name in SCALING, "add the Theorem 1 parameter rule of the new model to SCALING"


@pytest.mark.parametrize("name", model_names())
def test_case_has_the_intended_field_of_view(name):
    fov = camera(name).fov_deg()
    if name in NARROW:
        assert 100.0 < fov < 180.0
    else:
        assert 190.0 <= fov <= 200.0 + 1e-9


# ---- round trips --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", model_names())
def test_pixel_ray_pixel_round_trip_over_the_whole_view_field(name):
    cam = camera(name)
    px = view_field_pixels()
    rays = cam.pixels_to_rays(px)
    assert np.all(np.isfinite(rays))
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    theta = np.arccos(np.clip(rays[:, 2], -1, 1))
    if name not in NARROW:
        assert theta.max() > math.radians(95.0)  # the round trip covers rays behind the camera
    back, visible = cam.rays_to_pixels(rays)
    assert visible.all()
    assert np.abs(back - px).max() < 1e-6


@pytest.mark.parametrize("name", model_names())
def test_ray_pixel_ray_round_trip(name):
    cam = camera(name)
    rng = np.random.default_rng(RNG_SEED + 1)
    theta_edge = cam.theta_of_r(np.array([cam.r_max]))[0]
    theta = np.concatenate([[0.0, 1e-7, theta_edge * (1 - 1e-10)], rng.uniform(0, theta_edge, 500)])
    rays = unit(theta, rng.uniform(0, 2 * np.pi, len(theta)))
    px, visible = cam.rays_to_pixels(rays)
    assert visible.all()
    assert VF.contains(px, margin=-1e-6).all()
    assert angle_between(cam.pixels_to_rays(px), rays).max() < 1e-9


@pytest.mark.parametrize("name", model_names())
def test_ray_scale_does_not_change_the_pixel(name):
    cam = camera(name)
    rng = np.random.default_rng(RNG_SEED + 2)
    theta_edge = cam.theta_of_r(np.array([cam.r_max]))[0]
    rays = unit(rng.uniform(0, theta_edge, 100), rng.uniform(0, 2 * np.pi, 100))
    px, vis = cam.rays_to_pixels(rays)
    for factor in (1e-3, 2.5, 1e4):
        px2, vis2 = cam.rays_to_pixels(rays * factor)
        assert np.array_equal(vis, vis2)
        assert np.abs(px2 - px).max() < 1e-9


@pytest.mark.parametrize("name", model_names())
def test_rays_beyond_the_view_field_are_invisible_and_finite(name):
    cam = camera(name)
    theta_edge = cam.theta_of_r(np.array([cam.r_max]))[0]
    theta = np.linspace(theta_edge + math.radians(0.5), math.pi, 60)
    rays = np.concatenate([unit(theta, np.linspace(0, 6, 60)), [[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]])
    px, visible = cam.rays_to_pixels(rays)
    assert not visible.any()
    assert np.all(np.isfinite(px))
    pixels, vis, J_point, J_params = cam.project_with_jacobians(rays)
    assert not vis.any()
    assert all(np.all(np.isfinite(a)) for a in (pixels, J_point, J_params))


def test_perspective_never_sees_behind_ninety_degrees_even_with_a_huge_view_field():
    cam = Camera(make_model("perspective"), [300.0], ViewField.circle(0, 0, 1e9))
    rays = unit(np.radians([89.0, 90.0, 91.0, 135.0]), np.zeros(4))
    _, visible = cam.rays_to_pixels(rays)
    assert visible.tolist() == [True, False, False, False]


def test_hyperbolic_sees_only_inside_the_asymptotic_cone():
    xi = 0.8  # visible iff cos(theta) > -xi, i.e. theta < 143.13 deg
    cam = Camera(make_model("hyperbolic"), [xi, 300.0], ViewField.circle(0, 0, 1e12))
    rays = unit(np.radians([140.0, 143.0, 143.3, 170.0]), np.zeros(4))
    px, visible = cam.rays_to_pixels(rays)
    assert visible.tolist() == [True, True, False, False]
    assert np.all(np.isfinite(px))


# ---- derivatives ----------------------------------------------------------------------------------
def _step(max_abs_derivative):
    """A step that changes the output by about 1e-6 (rad or px); the analytic value only sets the scale."""
    return 1e-6 / max_abs_derivative if max_abs_derivative > 0 else 1e-6


@all_cases()
def test_theta_derivatives_match_central_differences(name, constants, params):
    model = make_model(name, **constants)
    p = np.array(params, float)
    r = np.concatenate([[1.0, 37.0], np.linspace(0.05, 1.0, 25) * R_MAX * 0.999])
    theta, th_r, th_p = model.theta_derivatives(r, p)
    h = 1e-3
    num_r = (model.theta(r + h, p) - model.theta(r - h, p)) / (2 * h)
    assert np.allclose(th_r, num_r, rtol=1e-6, atol=1e-12)
    assert th_p.shape == (len(r), len(p))
    for j in range(len(p)):
        hj = _step(np.abs(th_p[:, j]).max())
        dp = np.zeros_like(p)
        dp[j] = hj
        num = (model.theta(r, p + dp) - model.theta(r, p - dp)) / (2 * hj)
        scale = max(np.abs(num).max(), 1e-300)
        assert np.allclose(th_p[:, j], num, rtol=1e-5, atol=1e-6 * scale), model.param_names[j]
    if name not in NARROW:
        assert theta.max() > math.pi / 2  # derivatives are checked beyond 90 deg too


@all_cases()
def test_derivatives_at_a_known_angle_are_those_of_its_radius(name, constants, params):
    """The projection's shortcut (derivatives at the angle r_of_theta was given) equals theta_derivatives of r."""
    model = make_model(name, **constants)
    p = np.array(params, float)
    theta = model.theta(np.linspace(0.0, 0.999 * R_MAX, 30), p)
    r, valid = model.r_of_theta(theta, p, r_hint=R_MAX)
    assert valid.all()
    _, th_r, th_p = model.theta_derivatives(r, p)
    at_r, at_p = model.derivatives_at(theta, r, p)
    np.testing.assert_allclose(at_r, th_r, rtol=1e-9)
    np.testing.assert_allclose(at_p, th_p, rtol=1e-9, atol=1e-12 * np.abs(th_p).max(initial=1.0))


@all_cases()
def test_project_with_jacobians_matches_central_differences(name, constants, params):
    cam = Camera(make_model(name, **constants), np.array(params, float), VF)
    rng = np.random.default_rng(RNG_SEED + 3)
    theta_edge = cam.theta_of_r(np.array([cam.r_max]))[0]
    theta = np.concatenate([[1e-3, 0.5 * math.pi + 0.05], rng.uniform(0.02, 0.98, 18) * theta_edge])
    theta = theta[theta < 0.99 * theta_edge]
    X = unit(theta, rng.uniform(0, 2 * np.pi, len(theta))) * rng.uniform(0.5, 20, (len(theta), 1))
    px, visible, J_point, J_params = cam.project_with_jacobians(X)
    assert visible.all()
    assert np.abs(px - cam.rays_to_pixels(X)[0]).max() < 1e-9
    for k in range(3):
        h = 1e-6 * np.linalg.norm(X, axis=1)
        dX = np.zeros_like(X)
        dX[:, k] = h
        num = (cam.rays_to_pixels(X + dX)[0] - cam.rays_to_pixels(X - dX)[0]) / (2 * h[:, None])
        assert np.allclose(J_point[:, :, k], num, rtol=1e-5, atol=1e-5 * np.abs(num).max())
    full = cam.full_params
    assert J_params.shape == (len(X), 2, len(full))
    for j in range(len(full)):
        hj = _step(np.abs(J_params[:, :, j]).max())
        dp = np.zeros_like(full)
        dp[j] = hj

        def proj(q):
            return cam.with_full_params(q).rays_to_pixels(X)[0]

        try:
            num = (proj(full + dp) - proj(full - dp)) / (2 * hj)
        except CameraModelError:  # at a closed upper bound (xi = 1): one-sided, second order
            num = (3 * px - 4 * proj(full - dp) + proj(full - 2 * dp)) / (2 * hj)
        assert np.allclose(J_params[:, :, j], num, rtol=1e-5, atol=1e-6 * max(np.abs(num).max(), 1e-12))


# ---- Theorem 1 --------------------------------------------------------------------------------------
@pytest.mark.parametrize("rho", [0.37, 2.9])
@pytest.mark.parametrize("name", model_names())
def test_theorem1_image_scaling_is_absorbed_by_the_parameters(name, rho):
    constants, params = case(name)
    cam = camera(name)
    c2, p2 = SCALING[name](constants, list(params), rho)
    scaled = Camera(make_model(name, **c2), np.array(p2, float), VF.scaled(rho))
    px = view_field_pixels(n_r=11, n_phi=12)
    assert np.abs(scaled.pixels_to_rays(rho * px) - cam.pixels_to_rays(px)).max() < 1e-9


# ---- theta(r) table, initial parameters, validation, serialisation -----------------------------------
@pytest.mark.parametrize("name", model_names())
def test_theta_of_r_table(name):
    table = camera(name).theta_of_r_table()
    assert table.shape == (64, 2)
    assert table[0, 0] == 0.0 and table[-1, 0] == pytest.approx(R_MAX)
    assert table[0, 1] == 0.0
    assert np.all(np.diff(table[:, 1]) > 0)


@pytest.mark.parametrize("name", model_names())
def test_initial_params_reach_theta_max_at_r_max(name):
    theta_max = math.radians(60.0 if name in NARROW else 97.0)
    constants = {}
    if "theta_max" in case(name)[0]:
        constants = dict(theta_max=theta_max, r_max=R_MAX)
    model = make_model(name, **constants)
    p = model.initial_params(R_MAX, theta_max)
    model.validate_params(p)
    assert model.theta(np.array([R_MAX]), p)[0] == pytest.approx(theta_max, abs=1e-9)
    assert model.r_limit(p) >= R_MAX


@pytest.mark.parametrize("name, params", [
    ("fisheye_linear", [-0.003]), ("fisheye_linear_inv", [0.0]), ("hyperbolic", [1.2, 300.0]),
    ("hyperbolic", [0.0, 300.0]), ("equisolid", [float("nan")]), ("fisheye_asin", [-300.0, 0.2]),
    ("kannala_brandt", [300.0, 0.0, 0.0]), ("perspective", [-1.0]), ("spherical", [0.0])])
def test_invalid_parameters_raise_a_clear_error(name, params):
    with pytest.raises(CameraModelError, match=name):
        Camera(make_model(name), np.array(params, float), VF)


def test_bad_constants_raise_a_clear_error():
    with pytest.raises(CameraModelError, match="equiangular"):
        make_model("equiangular")
    with pytest.raises(CameraModelError, match="theta_max"):
        make_model("fisheye_asin_1p", theta_max=-1.0, r_max=500.0)
    with pytest.raises(CameraModelError, match="domain"):  # b theta_max beyond pi/2: asin's end
        Camera(make_model("fisheye_asin_1p", theta_max=TH97, r_max=R_MAX), [1.0], VF)
    with pytest.raises(CameraModelError):
        make_model("perspective").initial_params(R_MAX, math.radians(95.0))


@pytest.mark.parametrize("name", model_names())
def test_to_dict_round_trip_keeps_the_rays(name):
    cam = camera(name)
    again = camera_from_dict(cam.to_dict())
    px = view_field_pixels(n_r=6, n_phi=6)
    assert np.array_equal(again.pixels_to_rays(px), cam.pixels_to_rays(px))


# ---- independent facts, one or more per model -------------------------------------------------------------
def _theta(name, params, r, **constants):
    return make_model(name, **constants).theta(np.asarray(r, float), np.asarray(params, float))


R_GRID = np.linspace(0.0, 900.0, 91)


def test_equiangular_is_linear_through_theta_max():
    th = _theta("equiangular", [], [0.0, 250.0, 500.0], theta_max=math.radians(98.0), r_max=500.0)
    assert np.allclose(th, np.radians([0.0, 49.0, 98.0]), atol=1e-15)


def test_fisheye_linear_models_are_reciprocal():
    r = np.linspace(0, 780, 40)  # up to theta = 179 deg
    assert np.allclose(_theta("fisheye_linear", [0.004], r), r / 250.0, atol=1e-15)
    assert np.allclose(_theta("fisheye_linear_inv", [250.0], r), r / 250.0, atol=1e-15)


def test_rational_model_reduces_to_linear_and_to_its_one_parameter_form():
    r = np.linspace(0, 700, 50)
    assert np.allclose(_theta("fisheye_rational", [0.004, 0.0], r), 0.004 * r, atol=1e-15)
    # eq. 17 is eq. 15 with a = (1 + b R^2) theta_max / R, and passes through (R, theta_max) for every b
    for b in (-5e-7, 0.0, 3e-7):
        a = (1 + b * R_MAX ** 2) * TH97 / R_MAX
        one = _theta("fisheye_rational_1p", [b], r, theta_max=TH97, r_max=R_MAX)
        assert np.allclose(one, a * r / (1 + b * r * r), rtol=1e-14, atol=1e-15)
        assert _theta("fisheye_rational_1p", [b], [R_MAX], theta_max=TH97, r_max=R_MAX)[0] == \
            pytest.approx(TH97, rel=1e-14)


def test_asin_model_matches_the_paper_and_its_continuations():
    r = np.linspace(0, 500, 41)
    a = 300.0
    assert np.allclose(_theta("fisheye_asin", [a, 0.3], r), np.arcsin(0.3 * r / a) / 0.3, rtol=1e-14)
    assert np.allclose(_theta("fisheye_asin", [a, -0.3], r), np.arcsinh(0.3 * r / a) / 0.3, rtol=1e-14)
    for b in (0.0, 1e-12, -1e-12, 1e-5):  # b -> 0 is eq. 16 second, theta = r / a
        assert np.allclose(_theta("fisheye_asin", [a, b], r), r / a, rtol=1e-9, atol=0)
    # eq. 17 second passes through (R, theta_max) and equals eq. 15 with a = R b / sin(b theta_max)
    for b in (-0.4, 1e-9, 0.4):
        one = _theta("fisheye_asin_1p", [b], r, theta_max=TH97, r_max=R_MAX)
        a_b = R_MAX * b / math.sin(b * TH97) if b > 0 else R_MAX * abs(b) / math.sinh(abs(b) * TH97)
        assert np.allclose(one, _theta("fisheye_asin", [a_b, b], r), rtol=1e-12)
        assert one[-1] == pytest.approx(TH97, rel=1e-13)


def test_asin_models_are_smooth_through_zero_distortion():
    # near b = 0: theta = y + b|b| y^3 / 6 + O(b^4), so dtheta/db = |b| y^3 / 3 (y = r / a);
    # for eq. 17 (t = r theta_max / R): dtheta/db = |b| t (t^2 - theta_max^2) / 3
    r = np.linspace(0, 500, 11)
    asin = make_model("fisheye_asin")
    one = make_model("fisheye_asin_1p", theta_max=TH97, r_max=R_MAX)
    for b in (0.0, 1e-12, -1e-12, 1e-7, -1e-7, 1e-5):
        th, th_r, th_p = asin.theta_derivatives(r, np.array([300.0, b]))
        y = r / 300.0
        assert np.allclose(th, y + b * abs(b) * y ** 3 / 6, rtol=1e-15, atol=0)
        assert np.allclose(th_r, 1 / 300.0 + b * abs(b) * y ** 2 / 600.0, rtol=1e-14)
        assert np.allclose(th_p[:, 1], abs(b) * y ** 3 / 3, rtol=1e-6, atol=1e-30)
        th, _, th_p = one.theta_derivatives(r, np.array([b]))
        t = r * TH97 / R_MAX
        assert np.allclose(th_p[:, 0], abs(b) * t * (t * t - TH97 ** 2) / 3, rtol=1e-6, atol=1e-20)
        assert np.all(np.isfinite(th))


def test_equisolid_image_area_is_proportional_to_solid_angle():
    f = 334.0
    r = np.linspace(0, 2 * f * 0.999, 60)
    th = _theta("equisolid", [f], r)
    # disc of radius r has area pi r^2; the cone of half-angle theta has solid angle 2 pi (1 - cos theta)
    assert np.allclose(np.pi * r ** 2 / f ** 2, 2 * np.pi * (1 - np.cos(th)), rtol=1e-12, atol=1e-15)


def test_stereographic_equals_paracatadioptric_with_a_twice_f():
    f = 221.0
    assert np.allclose(_theta("stereographic", [f], R_GRID), _theta("paracatadioptric", [2 * f], R_GRID),
                       rtol=1e-14, atol=0)
    assert _theta("stereographic", [f], [2 * f])[0] == pytest.approx(math.pi / 2, rel=1e-15)


def test_kannala_brandt_with_zero_k_is_the_linear_inverse_model():
    f = 300.0
    r = np.linspace(0, math.pi * f * 0.999, 80)
    assert np.allclose(_theta("kannala_brandt", [f, 0, 0, 0, 0], r), _theta("fisheye_linear_inv", [f], r),
                       rtol=1e-13, atol=1e-15)


def test_kannala_brandt_inverts_its_polynomial():
    k = np.array([-0.02, 0.003, -1e-4, 1e-5])
    th = np.linspace(0, 1.75, 40)
    r = 300.0 * th * (1 + k[0] * th ** 2 + k[1] * th ** 4 + k[2] * th ** 6 + k[3] * th ** 8)
    assert np.allclose(_theta("kannala_brandt", [300.0, *k], r), th, atol=1e-13)


def test_paracatadioptric_follows_the_mirror_of_section_4_1_1():
    a = 442.0
    assert _theta("paracatadioptric", [a], [a])[0] == pytest.approx(math.pi / 2, rel=1e-15)
    cam = Camera(make_model("paracatadioptric"), [a], ViewField.circle(0.0, 0.0, 800.0))
    u = np.stack([np.linspace(-790, 790, 33), np.linspace(300, -300, 33)], axis=1)
    p = np.column_stack([u, (a * a - np.sum(u * u, axis=1)) / (2 * a)])  # the paper's ray, no flip
    assert angle_between(cam.pixels_to_rays(u), p).max() < 1e-12


def test_hyperbolic_limits_are_paracatadioptric_and_perspective():
    gamma = 342.0
    # xi = 1: r = gamma sin / (cos + 1) = gamma tan(theta / 2), the parabolic mirror z = (a^2 - r^2)/(2a)
    # with a = gamma: both put theta = 90 deg at r = a = gamma. (a = 2h with h = a/2 the parabola's focal
    # length; "a = 2 gamma" would confuse gamma with h.)
    assert np.allclose(_theta("hyperbolic", [1.0, gamma], R_GRID),
                       _theta("paracatadioptric", [gamma], R_GRID), rtol=1e-13, atol=1e-15)
    # xi -> 0: projection from the sphere centre, the pinhole with f = gamma
    r = np.linspace(0, 900, 50)
    assert np.allclose(_theta("hyperbolic", [1e-13, gamma], r), np.arctan(r / gamma), rtol=1e-11, atol=1e-15)


def test_hyperbolic_is_the_projection_of_the_unit_sphere_from_minus_xi():
    xi, gamma = 0.8, 342.0
    cam = Camera(make_model("hyperbolic"), [xi, gamma], ViewField.circle(0.0, 0.0, 1e5))
    rays = unit(np.radians(np.linspace(0, 140, 30)), np.linspace(0, 5, 30))
    px, visible = cam.rays_to_pixels(rays * 3.7)
    expected = gamma * rays[:, :2] / (rays[:, 2:] + xi)
    assert visible.all() and np.abs(px - expected).max() < 1e-9


def test_hyperbolic_model_matches_a_ray_traced_hyperboloidal_mirror():
    # Mirror: the hyperboloid sheet |M - F2| - |M - F1| = 2 h with foci F1 = 0 (the viewpoint) and
    # F2 = (0, 0, -d) (a pinhole camera of focal fc looking up +z). Theory (Baker-Nayar, Geyer-Daniilidis):
    # unified model with xi = 4 h d / (d^2 + 4 h^2), gamma = fc (d^2 - 4 h^2) / (d^2 + 4 h^2), theta
    # measured from the axis towards the camera (-z) and no mirror flip (our frame is x, y, -z).
    h, d, fc = 20.0, 60.0, 800.0
    F2 = np.array([0.0, 0.0, -d])
    rng = np.random.default_rng(RNG_SEED + 5)
    theta = rng.uniform(0.01, math.radians(100.0), 200)
    phi = rng.uniform(0, 2 * np.pi, 200)
    ray_ours = unit(theta, phi)
    dir_world = ray_ours * np.array([1.0, 1.0, -1.0])
    # the mirror point on the ray from F1: solve |lam q - F2| - lam = 2 h for lam
    cos_w = dir_world[:, 2]
    lam = (d * d - 4 * h * h) / (4 * h - 2 * d * cos_w)
    M = lam[:, None] * dir_world
    assert np.allclose(np.linalg.norm(M - F2, axis=1) - np.linalg.norm(M, axis=1), 2 * h)
    # reflection law at M: the camera's viewing ray, reflected about the surface normal, leaves along F1 -> M
    v = (M - F2) / np.linalg.norm(M - F2, axis=1, keepdims=True)
    n = v - M / np.linalg.norm(M, axis=1, keepdims=True)  # gradient of |M - F2| - |M - F1|
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    reflected = v - 2 * np.sum(v * n, axis=1, keepdims=True) * n
    assert angle_between(reflected, dir_world).max() < 1e-12
    u_traced = fc * M[:, :2] / (M[:, 2:] - F2[2])  # the pinhole image of M
    xi = 4 * h * d / (d * d + 4 * h * h)
    gamma = fc * (d * d - 4 * h * h) / (d * d + 4 * h * h)
    cam = Camera(make_model("hyperbolic"), [xi, gamma], ViewField.circle(0.0, 0.0, 1e5))
    px, visible = cam.rays_to_pixels(ray_ours)
    assert visible.all() and np.abs(px - u_traced).max() < 1e-8


def test_spherical_mirror_matches_a_reflected_orthographic_ray():
    R = 668.0
    cam = Camera(make_model("spherical"), [R], ViewField.circle(0.0, 0.0, 660.0))
    rng = np.random.default_rng(RNG_SEED + 4)
    rr = 660.0 * np.sqrt(rng.uniform(0, 1, 200))
    ph = rng.uniform(0, 2 * np.pi, 200)
    u = np.stack([rr * np.cos(ph), rr * np.sin(ph)], axis=1)
    # ray trace: a viewing ray along -z hits the sphere at height sqrt(R^2 - r^2) and is reflected
    n = np.column_stack([u, np.sqrt(R * R - rr * rr)]) / R
    d = np.array([0.0, 0.0, -1.0])
    reflected = d - 2 * (n @ d)[:, None] * n
    assert angle_between(cam.pixels_to_rays(u), reflected).max() < 1e-12


def test_perspective_and_division_rays_hit_the_image_plane():
    f, k = 400.0, -1e-6
    u = np.stack([np.linspace(-300, 300, 21), np.linspace(200, -100, 21)], axis=1)
    vf = ViewField.circle(0.0, 0.0, 400.0)
    rays = Camera(make_model("perspective"), [f], vf).pixels_to_rays(u)
    assert np.allclose(rays[:, :2] * f / rays[:, 2:], u, atol=1e-9)
    # division: the ray through u meets z = f at the undistorted point u / (1 + k r^2)
    rays = Camera(make_model("division"), [f, k], vf).pixels_to_rays(u)
    undist = u / (1 + k * np.sum(u * u, axis=1))[:, None]
    assert np.allclose(rays[:, :2] * f / rays[:, 2:], undist, atol=1e-9)
    assert np.allclose(_theta("division", [f, 0.0], R_GRID), _theta("perspective", [f], R_GRID), rtol=1e-15)


def test_division_with_strong_barrel_distortion_goes_past_ninety_degrees():
    f, k = 300.0, -4e-6  # 1 + k r^2 = 0 at r = 500
    assert _theta("division", [f, k], [500.0])[0] == pytest.approx(math.pi / 2, rel=1e-14)
    cam = Camera(make_model("division"), [f, k], ViewField.circle(0.0, 0.0, 700.0))
    px = view_field_pixels(ViewField.circle(0.0, 0.0, 700.0), n_r=21, n_phi=12)
    back, vis = cam.rays_to_pixels(cam.pixels_to_rays(px))
    assert vis.all() and np.abs(back - px).max() < 1e-6

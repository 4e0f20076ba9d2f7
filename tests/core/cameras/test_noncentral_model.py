"""The noncentral lens + mirror model of eq. (24) and the iterative projection of §5.2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras import Camera, make_model
from core.cameras.noncentral import (
    MIRROR_FROM_CENTRAL,
    NoncentralCatadioptric,
    NoncentralModelError,
    central_approximation,
    make_mirror,
    params_from_central,
    pose_from_central,
    project,
    viewpoint_spread,
)
from core.viewfield.precalibration import ViewField

A = 0.016                                   # parabolic mirror parameter (m)
RIM = A * math.tan(math.radians(52.5))       # 210 deg view field


def ideal_telecentric():
    model = NoncentralCatadioptric("parabolic", "telecentric", RIM)
    return model, model.make_params(700.0 / RIM, (760.0, 750.0), (A,), lens_centre=(0.0, 0.0, 0.3))


def slightly_noncentral():
    """Non-telecentric lens 0.1 m away, tilted by 2 deg, offset by (5, -5) mm (Fig. 14)."""
    model = NoncentralCatadioptric("parabolic", "perspective", RIM)
    tilt = math.radians(2.0)
    return model, model.make_params(700.0 * 0.1 / RIM, (760.0, 750.0), (A,), lens_rotvec=(0.8 * tilt, 0.6 * tilt, 0),
                                    lens_centre=(0.005, -0.005, 0.1))


def other_configurations():
    hyp = make_mirror("hyperbolic", (0.02, 0.015))
    m_h = NoncentralCatadioptric("hyperbolic", "perspective", 0.03)
    p_h = m_h.make_params(900.0, (640.0, 480.0), (0.02, 0.015), lens_rotvec=(0.01, -0.02, 0.0),
                          lens_centre=(0.002, 0.001, 2 * hyp.e + 0.004))
    m_s = NoncentralCatadioptric("spherical", "perspective", 0.025)
    p_s = m_s.make_params(3000.0, (640.0, 480.0), (0.03,), lens_centre=(0.0, 0.0, 0.25))
    m_t = NoncentralCatadioptric("parabolic", "telecentric", RIM)
    p_t = m_t.make_params(700.0 / RIM, (760.0, 750.0), (A,), lens_rotvec=(0.03, 0.0, 0.0), lens_centre=(0.004, 0, 0.3))
    return [("hyperbolic", m_h, p_h), ("spherical", m_s, p_s), ("tilted telecentric", m_t, p_t)]


def _pixels_in_view(model, params, rng, n):
    vf = model.view_field(params)
    r = vf.r_max * np.sqrt(rng.uniform(0.04, 0.98, n))
    phi = rng.uniform(0, 2 * math.pi, n)
    return np.asarray(vf.center) + np.column_stack([r * np.cos(phi), r * np.sin(phi)])


def test_ideal_telecentric_parabolic_camera_is_central_and_agrees_with_the_registry_model():
    model, params = ideal_telecentric()
    rng = np.random.default_rng(0)
    pixels = _pixels_in_view(model, params, rng, 2000)
    rays = model.backproject(pixels, params)
    assert rays.valid.all()
    centre, rms, worst = viewpoint_spread(rays.points, rays.directions)
    assert worst < 1e-15 and np.linalg.norm(centre) < 1e-15          # every ray through F
    # the central para-catadioptric model with a_px = (px per metre) * a, centred at the principal point
    camera = Camera(make_model("paracatadioptric"), [params[0] * A], ViewField.circle(760.0, 750.0, 700.0))
    central = camera.pixels_to_rays(pixels) @ MIRROR_FROM_CENTRAL
    np.testing.assert_allclose(rays.directions, central, atol=1e-13)
    # the view field of the mirror rim is the 700 px circle, 105 deg off the axis
    vf = model.view_field(params)
    assert vf.center == pytest.approx((760.0, 750.0), abs=1e-9) and vf.r_max == pytest.approx(700.0, rel=1e-12)
    fit = central_approximation(model, params)
    assert fit.params[0] == pytest.approx(params[0] * A, rel=1e-9)


def test_slightly_noncentral_configuration_has_a_caustic():
    model, params = slightly_noncentral()
    rng = np.random.default_rng(1)
    rays = model.backproject(_pixels_in_view(model, params, rng, 3000), params)
    assert rays.valid.mean() > 0.95          # the tilted rim is not exactly the view-field circle
    _, rms, worst = viewpoint_spread(rays.points[rays.valid], rays.directions[rays.valid])
    # the lens 0.1 m away sees the 21 mm rim under ~12 deg: the reflected rays miss any single point by mm
    assert 2e-4 < rms < 0.02 and worst > 1e-3
    # the telecentric rig with the same tilt is noncentral too, far less so than with the near lens
    _, m_t, p_t = other_configurations()[2]
    rays_t = m_t.backproject(_pixels_in_view(m_t, p_t, rng, 3000), p_t)
    rms_t = viewpoint_spread(rays_t.points[rays_t.valid], rays_t.directions[rays_t.valid])[1]
    assert 1e-6 < rms_t < rms


def test_rays_leave_the_mirror_towards_the_scene_and_obey_the_reflection_law():
    model, params = slightly_noncentral()
    rng = np.random.default_rng(2)
    pixels = _pixels_in_view(model, params, rng, 500)
    pixels = pixels[model.backproject(pixels, params).valid]
    rays = model.backproject(pixels, params)
    mirror = model.mirror_surface(params)
    o, d = model.lens_rays(pixels, params)
    # the points lie on the mirror and on the lens rays; the lens re-projects them to the pixels
    assert np.abs(mirror.implicit(rays.points)).max() < 1e-15
    np.testing.assert_allclose(np.linalg.norm(np.cross(rays.points - o, d), axis=1), 0, atol=1e-16)
    np.testing.assert_allclose(model.lens_project(rays.points, params), pixels, atol=1e-8)
    n = mirror.normal(rays.points)
    np.testing.assert_allclose(np.sum(-d * n, axis=1), np.sum(rays.directions * n, axis=1), atol=1e-13)
    # world frame of a view: x_w = R^T (x - t), p_w = R^T p
    R = make_rotation(0.3, 0.2, -0.1)
    t = np.array([0.4, -0.2, 0.1])
    w = rays.transformed(R, t)
    np.testing.assert_allclose(w.points @ R.T + t, rays.points, atol=1e-15)
    np.testing.assert_allclose(w.directions @ R.T, rays.directions, atol=1e-15)


def make_rotation(*rotvec):
    from core.geometry.rotations import so3_exp

    return so3_exp(np.array(rotvec, float))


@pytest.mark.parametrize("case", ["slightly noncentral", "hyperbolic", "spherical", "tilted telecentric"])
def test_iterative_projection_inverts_the_back_projection(case):
    """pixel -> ray -> point on the ray -> pixel, from the central approximation, < 1e-6 px."""
    if case == "slightly noncentral":
        model, params = slightly_noncentral()
    else:
        model, params = {name: (m, p) for name, m, p in other_configurations()}[case]
    rng = np.random.default_rng(3)
    pixels = _pixels_in_view(model, params, rng, 400)
    rays = model.backproject(pixels, params)
    pixels, rays = pixels[rays.valid], type(rays)(rays.points[rays.valid], rays.directions[rays.valid],
                                                  rays.valid[rays.valid])
    depth = rng.uniform(0.5, 8.0, len(pixels))
    X = rays.points + depth[:, None] * rays.directions
    pr = project(model, params, X)
    assert pr.converged.all() and pr.visible.all()
    assert np.abs(pr.pixels - pixels).max() < 1e-6
    assert pr.distance.max() < 1e-12
    assert pr.iterations < 30


def test_projection_flags_points_it_cannot_see():
    model, params = slightly_noncentral()
    # straight up the axis (hidden behind the lens: central pixel) is seen; a point right under the mirror
    # (theta = 180 deg, beyond the 210 deg view field) is not
    X = np.array([[0.0, 0.0, -3.0], [3.0, 0.0, 0.0]])
    pr = project(model, params, X)
    assert pr.visible.tolist() == [False, True]
    assert np.all(np.isfinite(pr.pixels))


def test_parameter_vector_groups_and_validation():
    model, params = slightly_noncentral()
    assert model.param_names[-1] == "a" and model.n_params == 12
    groups = model.groups
    assert groups["focal"] == (0,) and groups["centre"] == (3, 4) and groups["mirror"] == (11,)
    covered = sorted(i for g in groups.values() for i in g)
    assert covered == list(range(model.n_params))
    assert "lens_roll" in model.default_frozen_groups() and "aspect_skew" in model.default_frozen_groups()
    assert "lens_distance" in NoncentralCatadioptric("parabolic", "telecentric").default_frozen_groups()
    K = model.K(params)
    assert K[1, 0] == 0 and K[2, 2] == 1 and K[0, 0] == K[1, 1]
    with pytest.raises(NoncentralModelError, match="takes 12 parameters"):
        model.backproject(np.zeros((1, 2)), params[:-1])
    with pytest.raises(NoncentralModelError, match="not finite"):
        model.backproject(np.zeros((1, 2)), np.where(np.arange(12) == 3, np.nan, params))
    with pytest.raises(NoncentralModelError, match="unknown lens"):
        NoncentralCatadioptric("parabolic", "fisheye")
    with pytest.raises(NoncentralModelError, match="unknown mirror"):
        NoncentralCatadioptric("conical")
    bad = params.copy()
    bad[11] = -1.0
    with pytest.raises(NoncentralModelError, match="parabolic"):
        model.backproject(np.zeros((1, 2)), bad)


def test_pixels_outside_the_image_are_invalid():
    model = NoncentralCatadioptric("parabolic", "telecentric", RIM, image_size=(1000, 900))
    params = model.make_params(700.0 / RIM, (500.0, 450.0), (A,), lens_centre=(0, 0, 0.3))
    rays = model.backproject(np.array([[500.0, 450.0], [500.0, 920.0], [1100.0, 450.0], [500.0, 1.0]]), params)
    assert rays.valid.tolist() == [True, False, False, True]


def test_initialisation_from_a_central_camera():
    """params_from_central reproduces a central para-catadioptric camera with the telecentric rig, and gives
    the near-lens rig the central camera's scale."""
    camera = Camera(make_model("paracatadioptric"), [600.0], ViewField.circle(700.0, 650.0, 600.0 * math.tan(
        math.radians(52.5))))
    tele = NoncentralCatadioptric("parabolic", "telecentric", RIM)
    params = params_from_central(tele, camera, (A,), 0.3)
    assert params[0] * A == pytest.approx(600.0, rel=1e-12)
    rng = np.random.default_rng(7)
    pixels = _pixels_in_view(tele, params, rng, 300)
    np.testing.assert_allclose(tele.backproject(pixels, params).directions,
                               camera.pixels_to_rays(pixels) @ MIRROR_FROM_CENTRAL, atol=1e-12)
    near = NoncentralCatadioptric("parabolic", "perspective", RIM)
    p_near = params_from_central(near, camera, (A,), 0.1)
    rays = near.backproject(pixels, p_near)
    cos = np.sum(rays.directions * (camera.pixels_to_rays(pixels) @ MIRROR_FROM_CENTRAL), axis=1)
    # the viewing rays of the near lens leave its axis by up to atan(rim / 0.1 m) ~ 12 deg, the reflected rays
    # differ from the telecentric ones by no more than that; with the fitted scale the mean is far below it
    error_deg = np.degrees(np.arccos(np.clip(cos[rays.valid], -1, 1)))
    lens_half_angle = np.degrees(math.atan(RIM / 0.1))
    assert error_deg.max() < lens_half_angle and error_deg.mean() < lens_half_angle / 3
    # a central relative pose -> mirror frames: X2 = R X1 + t holds for the reflected coordinates
    R = make_rotation(0.1, -0.3, 0.2)
    t = np.array([0.3, 0.5, -0.1])
    R_m, t_m = pose_from_central(R, t)
    X1 = rng.normal(size=(10, 3))
    np.testing.assert_allclose((X1 @ MIRROR_FROM_CENTRAL) @ R_m.T + t_m, (X1 @ R.T + t) @ MIRROR_FROM_CENTRAL,
                               atol=1e-14)
    assert np.linalg.det(R_m) == pytest.approx(1.0)
    with pytest.raises(NoncentralModelError, match="lens_distance"):
        params_from_central(near, camera, (A,), 0.0)

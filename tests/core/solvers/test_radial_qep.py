"""The linearised 9-point and 15-point QEPs (Mičušík–Pajdla eqs. 19–21) for registry radial models,
on synthetic scenes made through the Camera API (rays in all directions, FOV 180..220 deg)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.registry import make_model
from core.solvers.errors import DegenerateSampleError, SolverError
from core.solvers.radial_qep import (RadialProblem, RadialQepOptions, _unit_rays_and_slopes,
                                     solve_radial_qep, solve_radial_qep_batch)
from tests.core.solver_scenes import crb_std, essential_distance, make_camera, two_view

R_MAX = 600.0


def _truth(name, rng):
    """(camera, problem) with a random true camera (half FOV 90..110 deg) and the problem
    linearised at model.initial_params for a nominal FOV within 5 deg of the true one (the
    manufacturer's figure, §4.2.1)."""
    th = math.radians(rng.uniform(90.0, 110.0))
    th_nom = th + math.radians(rng.uniform(-5.0, 5.0))
    free, constants, params0 = None, {}, None
    if name == "fisheye_linear":
        params = [th / R_MAX]
    elif name == "fisheye_linear_inv":
        params = [R_MAX / th]
    elif name == "paracatadioptric":
        params = [R_MAX / math.tan(0.5 * th)]
    elif name == "fisheye_rational_1p":
        constants = {"theta_max": th, "r_max": R_MAX}
        params = [rng.uniform(-0.2, 0.2) / R_MAX ** 2]
    elif name == "fisheye_asin_1p":
        constants = {"theta_max": th, "r_max": R_MAX}
        params = [rng.uniform(-0.3, 0.3)]
    elif name == "fisheye_rational":
        b = rng.uniform(-0.1, 0.1) / R_MAX ** 2
        params = [th * (1 + b * R_MAX ** 2) / R_MAX, b]
    elif name == "fisheye_asin":
        # away from b = 0, where theta is even in b to first order (a double root: Newton
        # converges only linearly there and b is not identifiable to first order)
        b = rng.uniform(0.05, 0.2)
        params = [R_MAX * b / math.sin(b * th), b]
    elif name in ("hyperbolic", "hyperbolic_xi"):
        xi = rng.uniform(0.8, 0.97)     # below the parabolic bound xi = 1 of the model's domain
        xi = max(xi, -math.cos(th) + 0.1)
        params = [xi, R_MAX * (math.cos(th) + xi) / math.sin(th)]
        if name == "hyperbolic_xi":     # xi free, gamma known (fixed at its true value)
            free = (0,)
            params0 = [min(1.0, max(0.9, -math.cos(th_nom) + 0.05)), params[1]]
    else:
        raise AssertionError(name)
    model_name = "hyperbolic" if name == "hyperbolic_xi" else name
    cam = make_camera(model_name, params, R_MAX, ellipse=rng.random() < 0.5, constants=constants)
    model = make_model(model_name, **constants)
    prob = RadialProblem.for_model(model, R_MAX, th_nom, free=free, params0=params0)
    return cam, prob


NINE = ["fisheye_linear", "fisheye_linear_inv", "paracatadioptric", "fisheye_rational_1p",
        "fisheye_asin_1p", "hyperbolic_xi"]
FIFTEEN = ["fisheye_rational", "fisheye_asin", "hyperbolic"]


def _recall(name, n_samples, seed):
    rng = np.random.default_rng(seed)
    misses = []
    for k in range(n_samples):
        cam, prob = _truth(name, rng)
        s = two_view(cam, prob.sample_size, rng)
        cands = solve_radial_qep(prob, s.u1, s.u2)
        assert all(np.all(np.isfinite(c.params)) and np.all(np.isfinite(c.E)) for c in cands)
        # relative error; a parameter near zero (a distortion b) is compared with the magnitude
        # of the model's starting value instead
        scale = np.maximum(np.abs(cam.params), np.abs(prob.params0))
        hit = [c for c in cands if np.all(np.abs(c.params - cam.params) < 1e-6 * scale)
               and essential_distance(c.E, s.E) < 1e-6]
        if not hit:
            misses.append(k)
    return misses


@pytest.mark.slow
@pytest.mark.parametrize("name", NINE)
def test_9_point_recovers_the_truth_on_100_minimal_samples(name):
    assert _recall(name, 100, seed=10) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", FIFTEEN)
def test_15_point_recovers_the_truth_on_100_minimal_samples(name):
    assert _recall(name, 100, seed=20) == []


@pytest.mark.parametrize("name", ["fisheye_rational", "hyperbolic", "fisheye_asin_1p"])
def test_slopes_match_central_differences(name):
    """s_k = -theta_k / sin theta is the derivative of the third ray component at fixed |p|."""
    rng = np.random.default_rng(1)
    cam, prob = _truth(name, rng)
    prob = RadialProblem.for_model(cam.model, R_MAX, 1.0, free=prob.free, params0=cam.params)
    u = rng.uniform(-420, 420, size=(40, 2))
    x, s = _unit_rays_and_slopes(prob, u, cam.params)
    r = np.linalg.norm(u, axis=1)
    for j, k in enumerate(prob.free):
        h = 1e-6 * max(abs(cam.params[k]), 1e-3 / R_MAX ** 2 if abs(cam.params[k]) < 1e-3 else 0)
        num = []
        for sign in (1, -1):
            p = cam.params.copy()
            p[k] += sign * h
            th = cam.model.theta(r, p)
            num.append(r / np.tan(th) * np.sin(cam.model.theta(r, cam.params)) / r)   # g sin(theta0) / r
        fd = (num[0] - num[1]) / (2 * h)
        np.testing.assert_allclose(s[:, j], fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("name,n_check", [("fisheye_rational_1p", 1), ("fisheye_rational", 2),
                                          ("hyperbolic_xi", 1)])
def test_least_squares_with_noise_is_within_the_noise_bound(name, n_check):
    """N = 200, sigma = 0.5 px (circular view field): each free parameter within 5 first-order
    ML standard deviations of the truth."""
    rng = np.random.default_rng(7)
    sigma = 0.5
    for _ in range(2):
        cam, prob = _truth(name, rng)
        while cam.view_field.semi_axes[0] != cam.view_field.semi_axes[1]:
            cam, prob = _truth(name, rng)
        s = two_view(cam, 200, rng)
        std = crb_std(cam, s, s.u1, s.u2, sigma, free=prob.free)
        u1 = s.u1 + sigma * rng.normal(size=s.u1.shape)
        u2 = s.u2 + sigma * rng.normal(size=s.u2.shape)
        best = solve_radial_qep(prob, u1, u2)[0]
        err = np.abs(best.params[list(prob.free)] - cam.params[list(prob.free)])
        assert np.all(err < 5 * std), (err / std)
        assert essential_distance(best.E, s.E) < 0.01


@pytest.mark.parametrize("kind", ["radial_line", "duplicated", "centre", "one_circle"])
def test_degenerate_samples_are_rejected_with_a_reason(kind):
    rng = np.random.default_rng(5)
    cam, prob = _truth("fisheye_rational", rng)
    s = two_view(cam, prob.sample_size, rng)
    n = prob.sample_size
    u1, u2 = s.u1.copy(), s.u2.copy()
    if kind == "radial_line":
        u2 = np.outer(np.linspace(50, 550, n), [0.6, -0.8])
        match = "radial line"
    elif kind == "duplicated":
        u1[3], u2[3] = u1[5], u2[5]
        match = "duplicated"
    elif kind == "centre":
        u1[:], u2[:] = 0.0, 0.0
        match = "centre"
    else:
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        u1 = 300 * np.column_stack([np.cos(ang), np.sin(ang)])
        u2 = 300 * np.column_stack([np.cos(ang + 0.3), np.sin(ang + 0.3)])
        match = "circle"
    with pytest.raises(DegenerateSampleError, match=match):
        solve_radial_qep(prob, u1, u2)
    batch = solve_radial_qep_batch(prob, np.stack([s.u1, u1]), np.stack([s.u2, u2]))
    assert isinstance(batch[1], str) and match in batch[1]
    assert isinstance(batch[0], list) and batch[0]


def test_bad_input_is_a_clear_error():
    model = make_model("fisheye_linear")
    prob = RadialProblem.for_model(model, R_MAX, math.radians(95))
    assert prob.sample_size == 9
    with pytest.raises(SolverError, match="at least 9"):
        solve_radial_qep(prob, np.zeros((8, 2)), np.zeros((8, 2)))
    with pytest.raises(SolverError, match="free"):
        RadialProblem.for_model(model, R_MAX, 1.6, free=(0, 1))
    with pytest.raises(SolverError, match="linearisation point"):
        RadialProblem(model, R_MAX, np.array([-1.0]), (0,))
    with pytest.raises(SolverError, match="iterations"):
        RadialQepOptions(iterations=-1)
    with pytest.raises(SolverError, match="start_angles_deg"):
        RadialQepOptions(start_angles_deg=(0.0,))

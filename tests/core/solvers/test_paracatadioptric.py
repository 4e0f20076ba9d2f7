"""The para-catadioptric 9-point PEP (Mičušík–Pajdla eqs. 12–14, no mirror flip) on synthetic scenes
made with the registry's "paracatadioptric" camera (theta = 2 atan(r / a))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.solvers.errors import DegenerateSampleError, SolverError
from core.solvers.paracatadioptric_9pt import (ParacatadioptricOptions, design_rows, even_form,
                                               solve_paracatadioptric_9pt,
                                               solve_paracatadioptric_9pt_batch)
from core.solvers.pep import evaluate
from tests.core.solver_scenes import crb_std, essential_distance, make_camera, two_view

R_MAX = 700.0


def _camera(rng, ellipse=False):
    """A random para-catadioptric camera with a field of view of 180..220 deg."""
    theta_max = math.radians(rng.uniform(90.0, 110.0))
    a = R_MAX / math.tan(0.5 * theta_max)
    return make_camera("paracatadioptric", [a], R_MAX, ellipse=ellipse)


def _p_scaled(a, u):
    """p' = 2a (u, (a² - r²)/(2a)) written out directly from eq. 12 (without the flip)."""
    r2 = np.sum(u * u, axis=1)
    return np.column_stack([2 * a * u, a * a - r2])


def test_rows_equal_the_expanded_epipolar_constraint():
    """P(a) f = p'2ᵀ E p'1 for random E, a and points: the re-derived rows of eq. 14."""
    rng = np.random.default_rng(0)
    u1, u2 = rng.normal(size=(7, 2)), rng.normal(size=(7, 2))
    E = rng.normal(size=(3, 3))
    D = design_rows(u1, u2)
    for a in (0.3, 1.0, 2.7):
        direct = np.einsum("ni,ij,nj->n", _p_scaled(a, u2), E, _p_scaled(a, u1))
        np.testing.assert_allclose(evaluate(D[None], a)[0] @ E.reshape(-1), direct, rtol=1e-12, atol=1e-12)


def test_even_form_is_the_same_polynomial_in_a_squared():
    """Q(a²) g = P(a) f with g = f except g13, g23, g31, g32 = a E13, ... (the 6 x 6 reduction)."""
    rng = np.random.default_rng(6)
    D = design_rows(rng.normal(size=(9, 2)), rng.normal(size=(9, 2)))
    f = rng.normal(size=9)
    for a in (0.4, 1.3):
        g = f.copy()
        g[[2, 5, 6, 7]] *= a
        np.testing.assert_allclose(evaluate(even_form(D)[None], a * a)[0] @ g,
                                   evaluate(D[None], a)[0] @ f, rtol=1e-12, atol=1e-12)


def test_rows_vanish_at_the_true_a_on_exact_data():
    rng = np.random.default_rng(1)
    cam = _camera(rng)
    s = two_view(cam, 30, rng)
    D = design_rows(s.u1 / R_MAX, s.u2 / R_MAX)
    a = cam.params[0] / R_MAX
    res = evaluate(D[None], a)[0] @ s.E.reshape(-1)
    scale = np.abs(evaluate(D[None], a)[0]).max(axis=1)
    assert np.all(np.abs(res) < 1e-12 * scale)
    assert np.all(np.abs(evaluate(D[None], 1.05 * a)[0] @ s.E.reshape(-1)) > 0) and \
        np.linalg.norm(evaluate(D[None], 1.05 * a)[0] @ s.E.reshape(-1)) > 1e-4 * np.linalg.norm(scale)


def test_100_minimal_samples_recover_the_truth():
    rng = np.random.default_rng(2)
    misses = []
    for k in range(100):
        cam = _camera(rng, ellipse=(k % 2 == 1))
        s = two_view(cam, 9, rng)
        cands = solve_paracatadioptric_9pt(s.u1, s.u2, R_MAX)
        assert all(np.all(np.isfinite(c.params)) and np.all(np.isfinite(c.E)) for c in cands)
        hit = [c for c in cands if abs(c.params[0] - cam.params[0]) < 1e-6 * cam.params[0]
               and essential_distance(c.E, s.E) < 1e-6]
        if not hit:
            misses.append(k)
    assert misses == []


def _brute_force_roots(u1, u2, a_lo, a_hi, n=20000):
    """Roots of sigma_min(Q(a)) = 0 by a scan over a, Q rows kron(q2, q1) of unit rays (N = 9)."""
    a = np.linspace(a_lo, a_hi, n)

    def smin(a):
        a = np.atleast_1d(a)
        g1 = (a[:, None] ** 2 - np.sum(u1 * u1, 1)) / (2 * a[:, None])
        g2 = (a[:, None] ** 2 - np.sum(u2 * u2, 1)) / (2 * a[:, None])
        p1 = np.concatenate([np.broadcast_to(u1, g1.shape + (2,)), g1[..., None]], axis=2)
        p2 = np.concatenate([np.broadcast_to(u2, g2.shape + (2,)), g2[..., None]], axis=2)
        p1 /= np.linalg.norm(p1, axis=2, keepdims=True)
        p2 /= np.linalg.norm(p2, axis=2, keepdims=True)
        Q = (p2[..., :, None] * p1[..., None, :]).reshape(len(a), len(u1), 9)
        return np.linalg.svd(Q, compute_uv=False)[:, -1]

    s = smin(a)
    idx = np.flatnonzero((s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:])) + 1
    roots = []
    for i in idx:
        lo, hi = a[i - 1], a[i + 1]
        for _ in range(80):                       # golden-section refinement
            m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
            if smin(m1)[0] < smin(m2)[0]:
                hi = m2
            else:
                lo = m1
        r = 0.5 * (lo + hi)
        if smin(r)[0] < 1e-7:
            roots.append(r)
    return np.array(roots), smin


def test_candidates_agree_with_a_brute_force_scan():
    rng = np.random.default_rng(3)
    opts = ParacatadioptricOptions(max_candidates=12)
    lo_t, hi_t = opts.theta_range
    for _ in range(5):
        cam = _camera(rng)
        s = two_view(cam, 9, rng)
        a_lo, a_hi = R_MAX / math.tan(0.5 * hi_t), R_MAX / math.tan(0.5 * lo_t)
        roots, smin = _brute_force_roots(s.u1, s.u2, a_lo, a_hi)
        cand_a = np.array([c.params[0] for c in solve_paracatadioptric_9pt(s.u1, s.u2, R_MAX, opts)])
        assert np.any(np.abs(roots - cam.params[0]) < 1e-4 * cam.params[0])
        for r in roots:            # every root the scan finds is a candidate ...
            assert np.min(np.abs(cand_a - r)) < 1e-5 * r
        for a in cand_a:           # ... and every candidate is a root
            assert smin(a)[0] < 1e-9


def test_least_squares_with_noise_is_within_the_noise_bound():
    """N = 200, sigma = 0.5 px: |a - a_true| within 5 first-order ML standard deviations."""
    rng = np.random.default_rng(4)
    sigma = 0.5
    for _ in range(3):
        cam = _camera(rng)
        s = two_view(cam, 200, rng)
        std = crb_std(cam, s, s.u1, s.u2, sigma, free=(0,))[0]
        u1 = s.u1 + sigma * rng.normal(size=s.u1.shape)
        u2 = s.u2 + sigma * rng.normal(size=s.u2.shape)
        best = solve_paracatadioptric_9pt(u1, u2, R_MAX)[0]
        assert abs(best.params[0] - cam.params[0]) < 5 * std, (best.params[0], cam.params[0], std)
        assert essential_distance(best.E, s.E) < 0.01


@pytest.mark.parametrize("kind", ["radial_line", "duplicated", "centre", "one_circle"])
def test_degenerate_samples_are_rejected_with_a_reason(kind):
    rng = np.random.default_rng(5)
    cam = _camera(rng)
    s = two_view(cam, 9, rng)
    u1, u2 = s.u1.copy(), s.u2.copy()
    if kind == "radial_line":
        u1 = np.outer(np.linspace(50, 600, 9), [0.6, 0.8])
        match = "radial line"
    elif kind == "duplicated":
        u1[3], u2[3] = u1[5], u2[5]
        match = "duplicated"
    elif kind == "centre":
        u1[:], u2[:] = 0.0, 0.0
        match = "centre"
    else:
        ang = np.linspace(0, 2 * np.pi, 9, endpoint=False)
        u1 = 300 * np.column_stack([np.cos(ang), np.sin(ang)])
        u2 = 300 * np.column_stack([np.cos(ang + 0.3), np.sin(ang + 0.3)])
        match = "circle"
    with pytest.raises(DegenerateSampleError, match=match):
        solve_paracatadioptric_9pt(u1, u2, R_MAX)
    batch = solve_paracatadioptric_9pt_batch(np.stack([s.u1, u1]), np.stack([s.u2, u2]), R_MAX)
    assert isinstance(batch[1], str) and match in batch[1]
    assert isinstance(batch[0], list) and batch[0]


def test_duplicates_in_a_large_set_are_not_degenerate():
    rng = np.random.default_rng(8)
    cam = _camera(rng)
    s = two_view(cam, 30, rng)
    u1, u2 = s.u1.copy(), s.u2.copy()
    u1[:3], u2[:3] = u1[3:6], u2[3:6]
    best = solve_paracatadioptric_9pt(u1, u2, R_MAX)[0]
    assert abs(best.params[0] - cam.params[0]) < 1e-6 * cam.params[0]


def test_bad_input_is_a_clear_error():
    with pytest.raises(SolverError, match="at least 9"):
        solve_paracatadioptric_9pt(np.zeros((8, 2)), np.zeros((8, 2)), R_MAX)
    with pytest.raises(SolverError, match="non-finite"):
        solve_paracatadioptric_9pt(np.full((9, 2), np.nan), np.zeros((9, 2)), R_MAX)
    with pytest.raises(SolverError, match="r_max"):
        solve_paracatadioptric_9pt(np.ones((9, 2)), np.ones((9, 2)), -1.0)
    with pytest.raises(SolverError, match="theta_max"):
        ParacatadioptricOptions(theta_max=4.0)

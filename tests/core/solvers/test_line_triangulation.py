"""Plücker correction (Table 2), LIN / QLIN1 / QLIN2 (§4) and their ordering on the simulated set-up of §6.1."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from core.errors import InputError
from core.geometry.lines import klein_constraint
from core.optim.line_ba import refine_lines
from core.solvers.line_triangulation import (METHODS, TriangulationOptions, best_two_view_lines,
                                             plucker_correction, triangulate_lines)
from core.synthetic.lines import LineSceneOptions, perturb_cameras, simulate_line_scene


def _brute_force_correction(L: np.ndarray) -> np.ndarray:
    """min ||X - L||² s.t. a·b = 0 by SLSQP from several starts (independent of Table 2)."""
    best = None
    starts = [L, L * np.r_[np.ones(3), -np.ones(3)], np.r_[L[:3], np.zeros(3)], np.r_[np.zeros(3), L[3:]]]
    for x0 in starts:
        res = minimize(lambda x: np.sum((x - L) ** 2), x0, jac=lambda x: 2 * (x - L), method="SLSQP",
                       constraints=[{"type": "eq", "fun": lambda x: x[:3] @ x[3:],
                                     "jac": lambda x: np.r_[x[3:], x[:3]]}],
                       options={"ftol": 1e-14, "maxiter": 500})
        if abs(res.x[:3] @ res.x[3:]) < 1e-9 and (best is None or res.fun < best.fun):
            best = res
    return best.x


def test_plucker_correction_is_the_closest_valid_vector():
    rng = np.random.default_rng(0)
    L = rng.normal(size=(40, 6))
    corrected = plucker_correction(L)
    assert np.allclose(klein_constraint(corrected), 0, atol=1e-12)
    for v, c in zip(L, corrected):
        ref = _brute_force_correction(v)
        d_ours, d_ref = np.sum((c - v) ** 2), np.sum((ref - v) ** 2)
        assert d_ours <= d_ref + 1e-9
        assert np.allclose(c, ref, atol=1e-5)
    # valid Plücker vectors are left unchanged
    assert np.allclose(plucker_correction(corrected), corrected, atol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_exact_recovery_without_noise(method):
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=4, noise_px=0.0, seed=3))
    res = triangulate_lines(scene.P, scene.segments, scene.visible, method)
    truth = scene.lines / np.linalg.norm(scene.lines, axis=1, keepdims=True)
    assert np.allclose(np.abs(np.einsum("mi,mi->m", res.lines, truth)), 1, atol=1e-10)
    assert res.rms_px.max() < 1e-6


def test_two_view_lines_are_exact_without_noise():
    scene = simulate_line_scene(LineSceneOptions(n_lines=10, n_views=3, noise_px=0.0, seed=4))
    lines, err = best_two_view_lines(scene.P, scene.segments, scene.visible)
    truth = scene.lines / np.linalg.norm(scene.lines, axis=1, keepdims=True)
    assert np.allclose(np.abs(np.einsum("mi,mi->m", lines, truth)), 1, atol=1e-9)
    assert err.max() < 1e-12


def test_missing_views_are_ignored():
    scene = simulate_line_scene(LineSceneOptions(n_lines=12, n_views=4, noise_px=0.0, seed=5))
    visible = scene.visible.copy()
    visible[::2, 1] = False
    segments = scene.segments.copy()
    segments[~visible] = 1e9   # garbage where unseen must not matter
    res = triangulate_lines(scene.P, segments, visible, "qlin2")
    assert res.rms_px.max() < 1e-6


def _ensemble(noise, n_lines=20, n_views=3, seeds=range(6)):
    """RMS over several seeded scenes of every method's reprojection error, and QLIN2's iterations."""
    sums = {m: 0.0 for m in (*METHODS, "nlin")}
    count, iterations = 0, []
    for seed in seeds:
        sc = simulate_line_scene(LineSceneOptions(n_lines=n_lines, n_views=n_views, noise_px=noise, seed=seed))
        n_res = 2 * sc.visible.sum()
        for m in METHODS:
            r = triangulate_lines(sc.P, sc.segments, sc.visible, m)
            sums[m] += np.sum(r.rms_px ** 2 * 2 * sc.visible.sum(axis=1))
            if m == "qlin2":
                iterations.append(r.iterations)
                sums["nlin"] += refine_lines(sc.P, sc.segments, sc.visible, r.lines).rms_px ** 2 * n_res
        count += n_res
    return {m: np.sqrt(v / count) for m, v in sums.items()}, np.concatenate(iterations)


def test_paper_ordering_at_one_pixel():
    rms, iterations = _ensemble(1.0)
    # LIN >= QLIN1 (QLIN1 never increases LIN's error) > QLIN2 (clearly: the biased methods are far off)
    assert rms["lin"] >= rms["qlin1"] - 1e-12
    assert rms["qlin1"] > 1.5 * rms["qlin2"]
    # QLIN2 and NLIN are indistinguishable (paper §6.1): within 1 %
    assert abs(rms["qlin2"] - rms["nlin"]) <= 0.01 * rms["nlin"]
    # ML with 4 parameters per line, N = 2 x 3 x 20 = 120 residuals per scene: bound sigma sqrt((N - d) / N).
    # 6 scenes give 6 x 40 = 240 degrees of freedom, relative std of the RMS about sqrt(1 / (2 * 240)) = 4.6 %
    bound = np.sqrt((120 - 80) / 120)
    assert abs(rms["nlin"] - bound) < 3 * 0.046 * bound
    # quasi-linear convergence within 5 iterations (paper §6.1)
    assert iterations.max() <= 5


def test_qlin2_converges_within_five_iterations_on_the_paper_setup():
    """§6.1 set-up with the perturbed cameras of the benchmark (sigma_cam = sigma): noise 0.5-2 px, 20-60 lines,
    3-12 views, 4 seeds each. Every line converges within 5 iterations (the paper's observation)."""
    iterations = []
    for n_lines, n_views, noise in ((20, 3, 0.5), (20, 3, 2.0), (60, 3, 1.0), (20, 6, 1.0), (20, 12, 1.0)):
        for seed in range(4):
            sc = simulate_line_scene(LineSceneOptions(n_lines=n_lines, n_views=n_views, noise_px=noise, seed=seed))
            P0 = perturb_cameras(sc.P, sc.endpoints.reshape(-1, 3), noise, seed=seed + 1000)
            iterations.append(triangulate_lines(P0, sc.segments, sc.visible, "qlin2").iterations)
    iterations = np.concatenate(iterations)
    assert iterations.min() >= 1 and iterations.max() <= 5


def test_stopping_rule_ends_the_crawl_of_a_short_line_without_losing_accuracy():
    """A line imaged 2.9 px long in one view (§6.1 set-up, 60 lines, 1 px, seed 23, line 11): its full
    quasi-linear step raises the error after 3 iterations; halved steps then crawl (6+ iterations). The
    default rule stops there; over the whole scene the error stays within 0.2 % of the crawling run's."""
    sc = simulate_line_scene(LineSceneOptions(n_lines=60, n_views=3, noise_px=1.0, seed=23))
    P0 = perturb_cameras(sc.P, sc.endpoints.reshape(-1, 3), 1.0, seed=1023)
    crawl = triangulate_lines(P0, sc.segments, sc.visible, "qlin2",
                              TriangulationOptions(error_tol=1e-3, stop_on_halving=False))
    default = triangulate_lines(P0, sc.segments, sc.visible, "qlin2")
    assert crawl.iterations[11] >= 6 and default.iterations.max() <= 5
    rms = [np.sqrt(np.mean(r.rms_px ** 2)) for r in (crawl, default)]
    assert rms[1] <= rms[0] * 1.002


def test_errors_scale_with_the_noise():
    low, _ = _ensemble(0.25, seeds=range(3))
    high, _ = _ensemble(1.0, seeds=range(3))
    assert 3.0 < high["qlin2"] / low["qlin2"] < 5.0


def test_bad_input_is_rejected():
    scene = simulate_line_scene(LineSceneOptions(n_lines=5, n_views=3, noise_px=0.0))
    with pytest.raises(InputError, match="method"):
        triangulate_lines(scene.P, scene.segments, scene.visible, "svd")
    visible = scene.visible.copy()
    visible[0, 1:] = False
    with pytest.raises(InputError, match="line 0"):
        triangulate_lines(scene.P, scene.segments, visible)
    with pytest.raises(InputError, match="shape"):
        triangulate_lines(scene.P[:2], scene.segments, scene.visible)
    with pytest.raises(InputError):
        TriangulationOptions(max_iterations=0)

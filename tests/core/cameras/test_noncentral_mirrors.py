"""Mirror surfaces: closed-form ray-surface intersections, normals and the law of reflection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.noncentral import (
    HyperbolicMirror,
    MirrorError,
    ParabolicMirror,
    SphericalMirror,
    make_mirror,
    viewpoint_spread,
)

MIRRORS = [ParabolicMirror((0.016,), 0.03), HyperbolicMirror((0.02, 0.015), 0.03), SphericalMirror((0.03,), 0.025)]


def _rays_from_above(rng, n, spread=0.3, height=0.2):
    """Rays from points around (0, 0, height) aimed down at the mirror region."""
    o = np.column_stack([rng.uniform(-0.01, 0.01, (n, 2)), np.full(n, height)])
    target = np.column_stack([rng.uniform(-0.02, 0.02, (n, 2)), np.zeros(n)])
    d = target - o + np.column_stack([rng.normal(0, spread * 0.01, (n, 2)), np.zeros(n)])
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("mirror", MIRRORS, ids=lambda m: m.kind)
def test_intersection_is_on_the_surface_and_the_ray(mirror):
    rng = np.random.default_rng(1)
    o, d = _rays_from_above(rng, 500)
    x, lam, hit = mirror.intersect(o, d)
    assert hit.mean() > 0.5
    size = max(mirror.params)
    # on the surface: S(x) / |grad S| is the distance to the surface to first order
    dist = np.abs(mirror.implicit(x[hit])) / np.linalg.norm(mirror.gradient(x[hit]), axis=1)
    assert dist.max() < 1e-14 * size / 1e-2
    # on the ray, in front of its origin, inside the rim
    np.testing.assert_allclose(x[hit], o[hit] + lam[hit, None] * d[hit], atol=1e-15)
    assert np.all(lam[hit] > 0)
    assert np.all(np.hypot(x[hit, 0], x[hit, 1]) <= mirror.rim_radius)


@pytest.mark.parametrize("mirror", MIRRORS, ids=lambda m: m.kind)
def test_first_hit_has_no_earlier_crossing(mirror):
    """Sample each ray densely before the hit: the physical sheet is never crossed earlier."""
    rng = np.random.default_rng(2)
    o, d = _rays_from_above(rng, 200)
    x, lam, hit = mirror.intersect(o, d)
    s = np.linspace(0.0, 1.0, 2001)[None, :, None] * lam[hit, None, None]
    pts = (o[hit, None, :] + s * d[hit, None, :]).reshape(-1, 3)
    S = mirror.implicit(pts).reshape(hit.sum(), -1)[:, :-5]
    on_sheet = mirror._on_sheet(pts).reshape(hit.sum(), -1)[:, :-5]
    sign = np.sign(S)
    crossed = (sign[:, 1:] != sign[:, :-1]) & on_sheet[:, 1:] & on_sheet[:, :-1]
    assert not crossed.any()
    # and the sampled S does change sign right at the hit
    after = mirror.implicit(o[hit] + 1.001 * lam[hit, None] * d[hit])
    before = mirror.implicit(o[hit] + 0.999 * lam[hit, None] * d[hit])
    assert np.all(np.sign(after) != np.sign(before))


@pytest.mark.parametrize("mirror", MIRRORS, ids=lambda m: m.kind)
def test_law_of_reflection(mirror):
    """Angle of incidence = angle of reflection, and d, n, p coplanar, to 1e-12."""
    rng = np.random.default_rng(3)
    o, d = _rays_from_above(rng, 500)
    x, _, hit = mirror.intersect(o, d)
    x, d = x[hit], d[hit]
    p = mirror.reflect(x, d)
    n = mirror.normal(x)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-14)
    incidence = np.arccos(np.clip(np.sum(-d * n, axis=1), -1, 1))
    reflection = np.arccos(np.clip(np.sum(p * n, axis=1), -1, 1))
    np.testing.assert_allclose(incidence, reflection, atol=1e-12)
    assert np.abs(np.einsum("ni,ni->n", np.cross(d, n), p)).max() < 1e-12
    # the normal is perpendicular to the surface: tangent directions from the implicit gradient
    t = np.cross(n, rng.normal(size=(len(n), 3)))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    h = 1e-7
    dS = (mirror.implicit(x + h * t) - mirror.implicit(x - h * t)) / (2 * h)
    assert np.abs(dS).max() < 1e-7 * np.abs(mirror.gradient(x)).max()
    # the normal faces the lens side (+z)
    assert np.all(n[:, 2] > 0)


def test_parallel_rays_on_a_paraboloid_reflect_through_the_focus():
    """§4.1.1: rays parallel to the axis reflect into rays through F (the origin)."""
    mirror = ParabolicMirror((0.016,))
    rng = np.random.default_rng(4)
    o = np.column_stack([rng.uniform(-0.02, 0.02, (300, 2)), np.full(300, 0.5)])
    d = np.broadcast_to([0.0, 0.0, -1.0], o.shape)
    x, _, hit = mirror.intersect(o, d)
    assert hit.all()
    p = mirror.reflect(x, d)
    # the line x + s p passes through 0: |x cross p| = 0, and p points away from F
    assert np.linalg.norm(np.cross(x, p), axis=1).max() < 1e-15   # metres, |x| ~ 0.03
    assert np.all(np.sum(x * p, axis=1) > 0)
    # known closed form: x = (u, v, (a^2 - rho^2) / (2a))
    a = 0.016
    np.testing.assert_allclose(x[:, 2], (a * a - x[:, 0] ** 2 - x[:, 1] ** 2) / (2 * a), atol=1e-17)


def test_rays_through_the_second_focus_reflect_through_the_first():
    """A hyperbolic mirror with the lens at F' = (0, 0, 2e) is central with its viewpoint at F."""
    mirror = HyperbolicMirror((0.02, 0.015))
    assert mirror.e == pytest.approx(0.025)
    rng = np.random.default_rng(5)
    target = np.column_stack([rng.uniform(-0.03, 0.03, (300, 2)), np.zeros(300)])
    o = np.broadcast_to(mirror.second_focus, target.shape)
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x, _, hit = mirror.intersect(o, d)
    p = mirror.reflect(x[hit], d[hit])
    assert hit.mean() > 0.9
    # x lies on the lower sheet (z < e) and the reflected line passes through F = 0
    assert np.all(x[hit, 2] < mirror.e)
    assert np.linalg.norm(np.cross(x[hit], p), axis=1).max() < 1e-15
    _, rms, _ = viewpoint_spread(x[hit], p)
    assert rms < 1e-15


def test_spherical_mirror_has_no_single_viewpoint():
    """Fig. 12b: parallel rays on a sphere form a caustic of size comparable to the radius."""
    mirror = SphericalMirror((0.03,))
    rng = np.random.default_rng(6)
    o = np.column_stack([rng.uniform(-0.025, 0.025, (300, 2)), np.full(300, 1.0)])
    d = np.broadcast_to([0.0, 0.0, -1.0], o.shape)
    x, _, hit = mirror.intersect(o, d)
    p = mirror.reflect(x[hit], d[hit])
    _, rms, worst = viewpoint_spread(x[hit], p)
    # paraxial focus at R/2 and marginal rays far from it: a spread of millimetres for R = 30 mm
    assert rms > 1e-3 and worst < 0.03


def test_misses_and_the_rim():
    mirror = ParabolicMirror((0.016,), rim_radius=0.02)
    o = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2], [0.025, 0.0, 0.2], [0.0, 0.0, 0.2]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    x, lam, hit = mirror.intersect(o, d)
    assert hit.tolist() == [True, False, False, False]
    assert np.isclose(x[0, 2], 0.008)
    # unbounded: the rim is ignored
    _, _, hit_unbounded = mirror.intersect(o, d, bounded=False)
    assert hit_unbounded.tolist() == [True, False, True, False]
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(lam))


def test_bad_mirror_parameters_are_clear_errors():
    with pytest.raises(MirrorError, match="parabolic"):
        make_mirror("parabolic", (-1.0,))
    with pytest.raises(MirrorError, match="unknown mirror kind"):
        make_mirror("elliptic", (1.0,))
    with pytest.raises(MirrorError, match=r"\('A', 'B'\)"):
        make_mirror("hyperbolic", (1.0,))
    with pytest.raises(MirrorError, match="rim_radius"):
        make_mirror("spherical", (1.0,), rim_radius=0.0)
    assert math.isinf(make_mirror("spherical", (1.0,)).rim_radius)

"""The great-circle helpers of core.geometry.sphere_lines: a circle through two rays, sampling a circle from
its normal and back, the arc between two rays (also past 90 degrees off-axis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry import so3_exp
from core.geometry.errors import GeometryError
from core.geometry.sphere_lines import (fit_great_circle, great_circle_angles, great_circle_arcs,
                                        great_circle_points, great_circle_through)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_points_of_a_circle_from_its_normal_and_their_angles():
    normal = _unit([0.3, -0.5, 0.8])
    angles = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    pts = great_circle_points(normal, angles)
    assert pts.shape == (360, 3)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pts @ normal, 0.0, atol=1e-12)
    # evenly spaced: one degree between neighbours, all the way round
    steps = np.arccos(np.clip(np.sum(pts * np.roll(pts, -1, axis=0), axis=1), -1, 1))
    np.testing.assert_allclose(steps, math.radians(1.0), atol=1e-9)
    # counter-clockwise about the normal
    assert np.all(np.cross(pts, np.roll(pts, -1, axis=0)) @ normal > 0)
    # from a start direction: angle 0 is the start projected into the plane, and the angles invert the points
    start = np.array([0.0, 0.0, 1.0])
    pts = great_circle_points(normal, angles, start)
    np.testing.assert_allclose(pts[0], _unit(start - normal * (normal @ start)), atol=1e-12)
    back = great_circle_angles(normal, pts, start)
    np.testing.assert_allclose(np.mod(back, 2 * np.pi), angles, atol=1e-9)
    with pytest.raises(GeometryError, match="along the circle's normal"):
        great_circle_points(normal, angles, start=2.0 * normal)


def test_points_and_angles_broadcast_over_circles():
    normals = _unit(np.random.default_rng(0).normal(size=(5, 3)))
    starts = np.cross(normals, [1.0, 0.0, 0.0])
    half = np.linspace(0.1, 1.5, 5)
    middle = great_circle_points(normals, half, starts)          # (5, 3): one point per circle
    assert middle.shape == (5, 3)
    np.testing.assert_allclose(np.sum(middle * normals, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.arccos(np.sum(middle * _unit(starts), axis=1)), half, atol=1e-9)
    # every circle's angles of every point: (5, 5)
    table = great_circle_angles(normals[:, None], middle[None], starts[:, None])
    np.testing.assert_allclose(np.diag(table), half, atol=1e-9)


def test_circle_through_two_directions():
    rng = np.random.default_rng(1)
    d0, d1 = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    n, valid = great_circle_through(d0, d1)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n * d0, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(n * d1, axis=1), 0.0, atol=1e-12)
    # points (not unit) and their unit rays give the same circle; the fit of many rays on it agrees
    n_unit, _ = great_circle_through(_unit(d0), _unit(d1))
    np.testing.assert_allclose(n, n_unit, atol=1e-12)
    on_circle = great_circle_points(n[0], np.linspace(0, 3, 20))
    fit = fit_great_circle(on_circle)
    assert abs(abs(fit @ n[0]) - 1.0) < 1e-12
    # rays closer than the minimum angle have no circle
    close = _unit(d0[0] + 1e-3 * d1[0])
    n_close, ok = great_circle_through(np.stack([_unit(d0[0]), _unit(d0[0])]), np.stack([close, -_unit(d0[0])]),
                                       math.radians(0.5))
    assert not ok.any() and np.all(n_close == 0)


@pytest.mark.parametrize("angle_deg", [20.0, 120.0, 175.0])
def test_arc_between_two_rays_also_through_the_back_hemisphere(angle_deg):
    """The arc from a ray 95 degrees off-axis to one rotated by up to 175 degrees: on their circle, evenly
    spaced, the end points included."""
    a = _unit([math.sin(math.radians(95.0)), 0.0, math.cos(math.radians(95.0))])
    axis = _unit([0.2, 1.0, 0.3])
    axis = _unit(axis - a * (axis @ a))                          # rotate about an axis orthogonal to a
    b = so3_exp(axis * math.radians(angle_deg)) @ a
    arcs = great_circle_arcs(a[None], b[None], 33)
    assert arcs.shape == (1, 33, 3)
    arc = arcs[0]
    np.testing.assert_allclose(arc[0], a, atol=1e-12)
    np.testing.assert_allclose(arc[-1], b, atol=1e-12)
    np.testing.assert_allclose(arc @ axis, 0.0, atol=1e-12)     # on the great circle through a and b
    steps = np.arccos(np.clip(np.sum(arc[1:] * arc[:-1], axis=1), -1, 1))
    np.testing.assert_allclose(steps, math.radians(angle_deg) / 32, atol=1e-9)
    with pytest.raises(GeometryError, match="n >= 2"):
        great_circle_arcs(a[None], b[None], 1)

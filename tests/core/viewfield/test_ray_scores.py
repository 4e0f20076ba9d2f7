"""The coarse stage's circle scores (core.viewfield.detect._ray_scores) against a brute force over every edge."""

from __future__ import annotations

import numpy as np

from core.viewfield.detect import _Edges, _ray_scores


def test_ray_scores_count_the_rays_a_brute_force_counts():
    """Per circle, the number of rays with an available edge of the circle's polarity within the tolerance:
    random edges (some absent, both polarities), circles through some of them, counted by plain loops."""
    rng = np.random.default_rng(11)
    n_rays, k = 90, 6
    ang = np.arange(n_rays) * 2 * np.pi / n_rays
    radius = rng.choice([150.0, 200.0, 240.0], size=(n_rays, k)) + rng.normal(0, 3.0, (n_rays, k))
    centre = np.array([320.0, 240.0])
    pts = centre + radius[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)[:, None, :]
    sign = rng.choice([-1, 1], size=(n_rays, k))
    c = centre + rng.normal(0, 4.0, (700, 2))                      # > 512: more than one block of circles
    r = rng.choice([150.0, 200.0, 240.0], 700) + rng.normal(0, 2.0, 700)
    sg = rng.choice([-1, 1], 700)
    tol = (1.5, 0.008)
    # an edge within 1e-4 px of a circle's tolerance is decided by rounding alone: such edges are left out
    d_all = np.abs(np.hypot(pts[..., 0, None] - c[:, 0], pts[..., 1, None] - c[:, 1]) - r)
    on_tolerance = (np.abs(d_all - np.maximum(tol[0], tol[1] * r)) < 1e-4).any(axis=-1)
    absent = (rng.random((n_rays, k)) < 0.2) | on_tolerance
    pts[absent], sign[absent] = np.nan, 0
    edges = _Edges(pts, sign, np.where(absent, 0.0, 1.0), np.where(absent, 0.0, 1.0))
    available = (sign != 0) & (rng.random((n_rays, k)) < 0.9)
    rays = rng.choice(n_rays, 40, replace=False)
    expected = np.zeros(len(r), int)
    for h in range(len(r)):
        t = max(tol[0], tol[1] * r[h])
        for ray in rays:
            for e in range(k):
                if available[ray, e] and sign[ray, e] == sg[h]:
                    d = abs(np.hypot(*(pts[ray, e] - c[h])) - r[h])
                    if d < t:
                        expected[h] += 1
                        break
    got = _ray_scores(edges, available, rays, c, r, sg, tol)
    assert got.max() >= 10                                          # the test counts something
    np.testing.assert_array_equal(got, expected)

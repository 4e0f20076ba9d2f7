"""How noncentral a set of rays is: the spread of the rays around their best common viewpoint.

For a central camera all reflected rays pass through one point (F); for a noncentral one they are tangent
to the caustic (Fig. 12, 14b) and no such point exists. The best viewpoint c minimises Σ |(I − p pᵀ)(c − x)|²
(a 3×3 linear system); the RMS and the maximum distance of the rays from c measure the caustic's extent.
"""

from __future__ import annotations

import numpy as np

from core.errors import InputError


def viewpoint_spread(points: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Best common point c (3,) of the lines x + λ p (points, unit directions (N, 3)), and the RMS and max
    distance of the lines from c (scene units)."""
    x = np.atleast_2d(np.asarray(points, float))
    p = np.atleast_2d(np.asarray(directions, float))
    if len(x) < 2 or x.shape != p.shape:
        raise InputError(f"viewpoint_spread needs >= 2 rays with matching shapes, got {x.shape}, {p.shape}")
    P = np.eye(3)[None] - p[:, :, None] * p[:, None, :]           # (N, 3, 3) projectors
    A = P.sum(axis=0)
    b = np.einsum("nij,nj->i", P, x)
    c = np.linalg.lstsq(A, b, rcond=None)[0]
    d = np.linalg.norm(np.einsum("nij,nj->ni", P, c - x), axis=1)
    return c, float(np.sqrt(np.mean(d * d))), float(d.max())

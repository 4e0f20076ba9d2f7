"""The PROSAC order of tentative matches: how many other matches agree with each one.

A correct match has neighbours (among the tentative matches) in image 1 whose partners are also near
its partner in image 2 -- the scene and the motion are locally smooth, and a wide-angle image is
distorted smoothly -- while a wrong match pairs two unrelated places, so its neighbourhoods agree only
by chance (the motion-coherence argument of GMS, Bian et al. CVPR 2017, and the "semi-local
constraints" of Schmid & Mohr 1997). Two criteria count that agreement:

* :func:`neighbourhood_consensus` -- c_i = |N1_k(i) ∩ N2_k(i)|, the matches among the k nearest
  neighbours of match i in image 1 that are also among its k nearest in image 2 (k = 8; uniform random
  outliers get c > 0 with probability ≈ k² / N). It needs no scale: the two-view steps use it on
  matches of any source (:mod:`core.pipeline.two_view.steps`).
* :func:`neighbourhood_support` -- the matches starting within a radius of match i in image 1 and
  ending within a radius of its partner in image 2; the radii follow the view fields
  (:func:`core.features.guided.support_order`, the multi-view graph's pair check).

:func:`prosac_scores` turns either count into the one PROSAC order key: the count first, ties broken
by the matcher's score. The key only orders the samples (PROSAC draws the best first,
:class:`core.robust.samplers.ProsacSampler`); it rejects nothing.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from core.errors import InputError

K_NEIGHBOURS = 8


def neighbourhood_consensus(matches: np.ndarray, k: int = K_NEIGHBOURS) -> np.ndarray:
    """c_i (N,) int for matches (N, 4) [x1, y1, x2, y2] px: how many of the k nearest neighbours of
    match i in image 1 are also among its k nearest in image 2 (module docstring)."""
    m = np.asarray(matches, float)
    n = len(m)
    k = int(min(k, n - 1))
    if k < 1:
        return np.zeros(n, int)
    _, n1 = cKDTree(m[:, :2]).query(m[:, :2], k + 1)
    _, n2 = cKDTree(m[:, 2:]).query(m[:, 2:], k + 1)
    n1, n2 = n1[:, 1:], n2[:, 1:]
    return (n1[:, :, None] == n2[:, None, :]).sum(axis=(1, 2))


def neighbourhood_support(xy: np.ndarray, radius1_px: float, radius2_px: float) -> np.ndarray:
    """(M,) int for matches xy (M, 4) px: how many other matches start within ``radius1_px`` of its
    image-1 point and end within ``radius2_px`` of its image-2 point (module docstring).

    The candidates are the pairs of matches whose image-1 points a k-d tree finds within a slightly larger radius;
    each is then judged by the squared distances in both images, computed as a direct (M, M) comparison computes
    them, so the counts are those of that comparison to the last pair, at a cost of the matches times their
    neighbours instead of M² (the coherent counts of the 569 pairs of 100 walk views: 33.8 CPU s before)."""
    xy = np.asarray(xy, float).reshape(-1, 4)
    m = len(xy)
    out = np.zeros(m, dtype=int)
    if m < 2:
        return out
    r1, r2 = float(radius1_px) ** 2, float(radius2_px) ** 2
    reach = float(radius1_px) * (1.0 + 1e-9) + 1e-9        # a superset of the pairs within radius1_px
    pairs = cKDTree(xy[:, :2]).query_pairs(reach, output_type="ndarray")
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        d = xy[a] - xy[b]
        near = ((d[:, 0] ** 2 + d[:, 1] ** 2 <= r1) & (d[:, 2] ** 2 + d[:, 3] ** 2 <= r2))
        out += np.bincount(a[near], minlength=m) + np.bincount(b[near], minlength=m)
    return out


def prosac_scores(matches: np.ndarray, match_scores: np.ndarray | None = None,
                  support: Callable[[np.ndarray], np.ndarray] | None = neighbourhood_consensus) -> np.ndarray:
    """The PROSAC order key (N,) of matches (N, 4) px, higher first.

    Parameters
    ----------
    matches : ndarray (N, 4)
        [x1, y1, x2, y2] px.
    match_scores : ndarray (N,), optional
        The matcher's scores (higher is better). They break ties of the counts, scaled into [0, 0.5] so
        that they never outweigh one count.
    support : callable or None
        The criterion: ``support(matches) -> (N,)`` counts of the matches agreeing with each one,
        :func:`neighbourhood_consensus` (default) or :func:`neighbourhood_support` with its radii bound
        (``functools.partial``). None: the order of ``match_scores`` alone (returned as they are).
    """
    m = np.asarray(matches, float).reshape(-1, 4)
    if support is None:
        if match_scores is None:
            raise InputError("prosac_scores: without a support criterion the matches need scores")
        return np.asarray(match_scores, float)
    c = np.asarray(support(m), float)
    if match_scores is None or len(m) == 0:
        return c
    s = np.asarray(match_scores, float)
    if s.shape != c.shape:
        raise InputError(f"prosac_scores: {len(s)} scores for {len(c)} matches")
    span = float(s.max() - s.min())
    return c + (0.5 * (s - s.min()) / span if span > 0 else 0.0)

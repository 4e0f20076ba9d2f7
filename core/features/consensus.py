"""Neighbourhood consensus of tentative matches: an ordering for PROSAC when outliers dominate.

A correct match i has image-1 neighbours (among the tentative matches) whose partners are also near
its partner in image 2 (the scene and the motion are locally smooth); a wrong match pairs two
unrelated places, so its neighbourhoods agree only by chance. The score of match i is

    c_i = |N1_k(i) ∩ N2_k(i)|,

the number of matches among its k nearest neighbours in image 1 that are also among its k nearest
in image 2 (k = 8; the same idea as GMS, Bian et al. CVPR 2017, and the "semi-local constraints" of
Schmid & Mohr 1997). Uniform random outliers get c > 0 with probability ≈ k² / N. The score only
orders the samples (PROSAC draws the best first); it rejects nothing.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

K_NEIGHBOURS = 8


def neighbourhood_consensus(matches: np.ndarray, k: int = K_NEIGHBOURS) -> np.ndarray:
    """c_i (N,) int for matches (N, 4) [x1, y1, x2, y2] (module docstring)."""
    m = np.asarray(matches, float)
    n = len(m)
    k = int(min(k, n - 1))
    if k < 1:
        return np.zeros(n, int)
    _, n1 = cKDTree(m[:, :2]).query(m[:, :2], k + 1)
    _, n2 = cKDTree(m[:, 2:]).query(m[:, 2:], k + 1)
    n1, n2 = n1[:, 1:], n2[:, 1:]
    return (n1[:, :, None] == n2[:, None, :]).sum(axis=(1, 2))


def prosac_scores(matches: np.ndarray, match_scores: np.ndarray | None = None) -> np.ndarray:
    """The PROSAC order key (N,): the consensus count, ties broken by the matcher's score (scaled
    into [0, 0.5]) when the matches carry one."""
    c = neighbourhood_consensus(matches).astype(float)
    if match_scores is None:
        return c
    s = np.asarray(match_scores, float)
    span = float(s.max() - s.min())
    return c + (0.5 * (s - s.min()) / span if span > 0 else 0.0)

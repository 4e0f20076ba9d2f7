"""The view graph of an unordered image set: which images match, in which order to chain them.

A pair's weight is its "coherent count": the tentative matches with at least :data:`MIN_NEIGHBOURS` other
matches starting within :data:`SUPPORT_RADIUS` r_max of them in image 1 and ending within the same radius
in image 2 (:func:`core.features.guided.neighbourhood_support`, the motion-coherence argument of GMS): a
wide-angle image is distorted smoothly, so right matches move with their neighbours and wrong ones do not.
The sequence reconstruction (Mičušík–Pajdla §4.1.3, chained pairs (k, k+1)) needs a path through all the
images; the order used is the path with the largest sum of coherent counts of consecutive images
(:func:`best_path`), a travelling-salesman path problem. The record of a project's view graph
(:func:`view_graph_step`): the pairs matched and why (:mod:`core.pipeline.multi_view.pair_selection`) and the
pairs the sequence chained.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from core.features.guided import neighbourhood_support
from core.pipeline.multi_view.pair_selection import PairSelection
from core.viewfield.precalibration import ViewField

#: neighbours a tentative match needs to count as coherent
MIN_NEIGHBOURS = 2
#: the neighbourhood radius, in units of each image's r_max
SUPPORT_RADIUS = 0.15
#: largest image count solved exactly (Held–Karp, O(2^n n^2)); above it greedy paths + 2-opt
EXACT_MAX_IMAGES = 13
#: coherent matches every consecutive link of the given order (and the closing pair) needs for the order to be
#: kept (measured on the 15 real images of ocamcalib_fisheye2: file order links 61..299 with 6 below 100, the
#: chains of 13 "unknown scale" warnings; the best path's links 101..365; the closing pairs 46 and 40)
KEEP_ORDER_MIN_SUPPORT = 100
#: coherent matches a (k, k+2) pair of the chosen order needs to be used (extra tracks)
EXTRA_MIN_SUPPORT = 150


class ViewGraphError(ValueError):
    """Bad input to the view graph (the message names the value)."""


def coherent_counts(matches: Mapping[tuple[int, int], np.ndarray],
                    view_fields: ViewField | Sequence[ViewField], n_images: int | None = None) -> np.ndarray:
    """(n, n) symmetric int matrix: for each matched pair (i, j) -> xy (M, 4) [xi, yi, xj, yj] the count of
    matches with >= MIN_NEIGHBOURS coherent neighbours (radius SUPPORT_RADIUS r_max of image i resp. j);
    0 for pairs not given and on the diagonal. view_fields: one per image (n = their count) or one for all
    (then n = n_images, or the largest index + 1)."""
    if isinstance(view_fields, ViewField):
        n = int(n_images) if n_images is not None else 1 + max((max(k) for k in matches), default=0)
        vfs = [view_fields] * n
    else:
        vfs = list(view_fields)
        n = len(vfs)
    S = np.zeros((n, n), int)
    for (i, j), xy in matches.items():
        if not (0 <= i < n and 0 <= j < n and i != j):
            raise ViewGraphError(f"matches: ({i}, {j}) is not a pair of distinct images of {n}")
        xy = np.asarray(xy, float).reshape(-1, 4)
        if len(xy):
            support = neighbourhood_support(xy, SUPPORT_RADIUS * vfs[i].r_max, SUPPORT_RADIUS * vfs[j].r_max)
            S[i, j] = S[j, i] = int(np.sum(support >= MIN_NEIGHBOURS))
    return S


def _as_weights(S) -> np.ndarray:
    S = np.asarray(S, float)
    if S.ndim != 2 or S.shape[0] != S.shape[1] or len(S) == 0 or not np.all(np.isfinite(S)):
        raise ViewGraphError(f"S must be a finite square (n, n) matrix, got shape {S.shape}")
    return S


def path_score(S, order: Sequence[int]) -> float:
    """Sum of S over the consecutive images of ``order``."""
    S = _as_weights(S)
    o = np.asarray(order, int)
    return float(S[o[:-1], o[1:]].sum())


def _held_karp(S: np.ndarray) -> list[int]:
    """Exact best path (dynamic programming over subsets, vectorised over the last image)."""
    n = len(S)
    full = 1 << n
    dp = np.full((full, n), -np.inf)
    parent = np.full((full, n), -1, np.int64)
    dp[1 << np.arange(n), np.arange(n)] = 0.0
    bits = 1 << np.arange(n)
    for mask in range(1, full):
        row = dp[mask]
        free = (mask & bits) == 0
        if not free.any() or not np.isfinite(row).any():
            continue
        cand = row[:, None] + S                       # (last, next)
        best_last = np.argmax(cand, axis=0)
        best = cand[best_last, np.arange(n)]
        nxt = np.flatnonzero(free)
        m2 = mask | bits[nxt]
        better = best[nxt] > dp[m2, nxt]
        dp[m2[better], nxt[better]] = best[nxt][better]
        parent[m2[better], nxt[better]] = best_last[nxt][better]
    last = int(np.argmax(dp[full - 1]))
    order, mask = [], full - 1
    while last >= 0:
        order.append(last)
        prev = int(parent[mask, last])
        mask &= ~(1 << last)
        last = prev
    return order[::-1]


def _greedy(S: np.ndarray, start: int) -> list[int]:
    """Nearest-neighbour path from ``start`` (always the strongest link to an unvisited image)."""
    n = len(S)
    order, free = [start], np.ones(n, bool)
    free[start] = False
    while free.any():
        w = np.where(free, S[order[-1]], -np.inf)
        nxt = int(np.argmax(w))
        order.append(nxt)
        free[nxt] = False
    return order


def _two_opt(S: np.ndarray, order: list[int]) -> list[int]:
    """2-opt for a path: reverse the segment a..b while that raises the score (all (a, b) gains at once;
    a segment touching an end changes one link only)."""
    o = np.asarray(order, int)
    n = len(o)
    pad = np.zeros((n + 2, n + 2))
    pad[1:-1, 1:-1] = S                                # index 0 / n+1: virtual ends with weight 0
    a, b = np.triu_indices(n, 1)
    while True:
        p = np.concatenate([[-1], o, [n]]) + 1         # positions 0..n+1 in pad indices
        before, first, last, after = p[a], p[a + 1], p[b + 1], p[b + 2]
        gain = pad[before, last] + pad[first, after] - pad[before, first] - pad[last, after]
        k = int(np.argmax(gain))
        if gain[k] <= 1e-9:
            return o.tolist()
        o[a[k]:b[k] + 1] = o[a[k]:b[k] + 1][::-1]


def best_path(S) -> list[int]:
    """The order of all n images maximising the sum of S (n, n) over consecutive images. Exact (Held–Karp)
    for n <= EXACT_MAX_IMAGES; above, the best of the greedy paths from every start, each improved by 2-opt
    segment reversals (a local optimum, not guaranteed the best)."""
    S = _as_weights(S)
    S = 0.5 * (S + S.T)
    n = len(S)
    if n <= 2:
        return list(range(n))
    if n <= EXACT_MAX_IMAGES:
        return _held_karp(S)
    paths = [_two_opt(S, _greedy(S, s)) for s in range(n)]
    scores = [path_score(S, p) for p in paths]
    return paths[int(np.argmax(scores))]


@dataclass(frozen=True)
class PairChoice:
    """keep_order_min_support: coherent matches each consecutive link of the given order needs for it to be
    kept, and the closing pair for the loop; extra_min_support: of a (k, k+2) pair to be added; closing:
    whether a closing pair may be added (sequences of 4 images or more)."""

    keep_order_min_support: int = KEEP_ORDER_MIN_SUPPORT
    extra_min_support: int = EXTRA_MIN_SUPPORT
    closing: bool = True

    def __post_init__(self) -> None:
        for name in ("keep_order_min_support", "extra_min_support"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 0):
                raise ViewGraphError(f"PairChoice.{name} must be an integer >= 0, got {v!r}")


def choose_pairs(S, choice: PairChoice = PairChoice()) -> tuple[list[int], list[tuple[int, int]]]:
    """(order, pairs) from coherent counts S (n, n): order = the given one 0..n-1 when all its consecutive
    links reach ``keep_order_min_support``, else :func:`best_path`; pairs = chain positions (a, b) (images
    order[a], order[b]): every (k, k+1), each (k, k+2) reaching ``extra_min_support`` (n >= 4) and, for n >= 4, the
    closing (n-1, 0) when it reaches ``keep_order_min_support``."""
    S = _as_weights(S)
    n = len(S)
    given = list(range(n))
    keep = n < 2 or bool(np.all(S[np.arange(n - 1), np.arange(1, n)] >= choice.keep_order_min_support))
    order = given if keep else best_path(S)
    o = np.asarray(order, int)
    pairs = [(k, k + 1) for k in range(n - 1)]
    if n >= 4:  # of 3 images, (0, 2) is the closing pair
        pairs += [(k, k + 2) for k in range(n - 2) if S[o[k], o[k + 2]] >= choice.extra_min_support]
    if choice.closing and n >= 4 and S[o[-1], o[0]] >= choice.keep_order_min_support:
        pairs.append((n - 1, 0))
    return order, pairs


def pair_xy(matches: Mapping[tuple[int, int], np.ndarray], i: int, j: int) -> np.ndarray:
    """The matches (M, 4) [x_i, y_i, x_j, y_j] of images i and j from ``matches`` keyed by (i, j) or (j, i)
    (then swapped); (0, 4) when the pair was not matched."""
    if (i, j) in matches:
        return np.asarray(matches[(i, j)], float).reshape(-1, 4)
    return np.asarray(matches.get((j, i), np.zeros((0, 4))), float).reshape(-1, 4)[:, [2, 3, 0, 1]]


#: the name of the step record of the view graph (:func:`view_graph_step`)
VIEW_GRAPH_STEP = "view graph (pairs matched)"


def view_graph_step(selection: PairSelection, model_name: str,
                    chained: Sequence[tuple[int, int]] | None = None) -> dict:
    """The step record of a project's view graph: ``message`` the pairs matched and why
    (:meth:`~core.pipeline.multi_view.pair_selection.PairSelection.summary`, with the number chained),
    ``pair_selection`` (:meth:`~core.pipeline.multi_view.pair_selection.PairSelection.to_json`) and
    ``chained_pairs`` [[i, j], ...] the image pairs the sequence was reconstructed from (None: the incremental
    structure, which uses every pair matched)."""
    message = selection.summary() + ("" if chained is None else f"; {len(chained)} of them chained")
    return {"name": VIEW_GRAPH_STEP, "model": model_name, "inliers": 0, "seconds": 0.0, "message": message,
            "pair_selection": selection.to_json(),
            "chained_pairs": None if chained is None else [[int(i), int(j)] for i, j in chained]}

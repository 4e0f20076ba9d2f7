"""Tracks across image pairs: union-find over (image, pixel) observations.

Every match of a pair (i, j) links the observation (i, p_i) to (j, p_j); observations are the same node when
their image agrees and their pixels agree to ``decimals`` decimal places (features detected once per image
reappear bit for bit in every pair they belong to). The connected components of this graph are the tracks
(scipy's ``connected_components``, no Python loop per match). A component that would hold two different pixels
in one image (a wrong match chaining two scene points) is a *conflict*: the whole component is dropped, since
no single observation of it can be trusted more than the other, and the number of dropped components is
reported; or, with ``split_conflicts``, it is split by a greedy union of its matches in the order of their
scores that never joins two pixels of one image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from core.errors import InputError
from core.scene.tracks import Tracks


class TrackBuildError(InputError):
    """Pairs that cannot be turned into tracks (bad image index or shape; the message names the pair)."""


@dataclass(frozen=True, eq=False)
class PairTracks:
    """tracks: observations (M, 4) [track id, image, x, y], ids 0..T-1, at most one per image and track;
    match_track: per pair (N_p,) the track id of each match, -1 when unused (masked out or conflicting);
    n_conflicting: components dropped because they held two different pixels in one image."""

    tracks: Tracks
    match_track: tuple[np.ndarray, ...]
    n_conflicting: int

    @property
    def n_tracks(self) -> int:
        return self.tracks.n_tracks

    def table(self, n_images: int) -> np.ndarray:
        """(T, n_images) row index into ``tracks.obs`` of each track's observation in each image, -1 if none."""
        obs = self.tracks.obs
        out = np.full((self.n_tracks, n_images), -1, np.int64)
        out[obs[:, 0].astype(np.int64), obs[:, 1].astype(np.int64)] = np.arange(len(obs))
        return out


def _conflict_free_components(a: np.ndarray, b: np.ndarray, weight: np.ndarray, node_image: np.ndarray,
                               comp: np.ndarray) -> np.ndarray:
    """Component labels (n_nodes,) after splitting the conflicting components: their edges (a[k], b[k]) are
    taken in the order of decreasing ``weight`` and joined by union-find only when the two sides hold no
    image in common, so no component gets two pixels of one image; a skipped edge is a match that
    contradicts stronger ones. Labels of nodes outside conflicting components are unchanged; new labels
    follow comp.max()."""
    parent = np.arange(len(comp))
    images: dict[int, set] = {}

    def find(x: int) -> int:
        root = x
        while parent[root] != root:
            root = parent[root]
        while parent[x] != root:
            parent[x], x = root, parent[x]
        return root

    for k in np.argsort(-weight, kind="stable"):
        ra, rb = find(int(a[k])), find(int(b[k]))
        if ra == rb:
            continue
        ia = images.setdefault(ra, {int(node_image[ra])})
        ib = images.setdefault(rb, {int(node_image[rb])})
        if ia & ib:
            continue
        if len(ia) < len(ib):
            ra, rb, ia, ib = rb, ra, ib, ia
        parent[rb] = ra
        ia |= ib
        del images[rb]
    out = comp.copy()
    nodes = np.unique(np.concatenate([a, b]))
    roots = np.array([find(int(x)) for x in nodes], np.int64)
    _, label = np.unique(roots, return_inverse=True)
    out[nodes] = comp.max() + 1 + label.reshape(-1)
    return out


def _flat_keys(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 of the integer rows (N, 3) [image, qx, qy], equal exactly when the rows are: a mixed-radix number
    over the columns' ranges, so that one 1-D sort finds the nodes (sorting the rows themselves, np.unique with
    axis=0, took 60 % of build_tracks: 2.2 million keys, 56 of 130 s in its argsort). Rows too wide for 63 bits
    keep a row sort."""
    low = keys.min(axis=0)
    span = keys.max(axis=0) - low + 1
    if float(np.prod(span.astype(float))) >= 2.0 ** 62:
        return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)
    shifted = keys - low
    return (shifted[:, 0] * span[1] + shifted[:, 1]) * span[2] + shifted[:, 2]


def build_tracks(pairs: Sequence[tuple[int, int, np.ndarray]], n_images: int,
                 masks: Sequence[np.ndarray] | None = None, decimals: int = 2,
                 split_conflicts: bool = False, scores: Sequence[np.ndarray] | None = None) -> PairTracks:
    """Tracks from pairs [(i, j, matches (N, 4) [xi, yi, xj, yj]), ...] of ``n_images`` images.

    masks: per pair (N,) bool, the matches to link (e.g. the inliers of the pair's two-view estimate);
    default all. split_conflicts: a conflicting component is split rather than dropped
    (:func:`_conflict_free_components`, the matches taken by decreasing ``scores``, per pair (N,), default
    all equal: in the order given); for many pairs of one set (every pair guided by a reconstruction), where
    one wrong match in any pair would otherwise drop a whole component. n_conflicting then counts the
    components that were split. Returns :class:`PairTracks`.
    """
    keys, pix, edges, owners, weights = [], [], [], [], []
    offset = 0
    for p, (i, j, m) in enumerate(pairs):
        m = np.asarray(m, float)
        if m.ndim != 2 or m.shape[1] != 4 or not np.all(np.isfinite(m)):
            raise TrackBuildError(f"pair {p} ({i}, {j}): matches must be finite (N, 4), got shape {m.shape}")
        if not (0 <= i < n_images and 0 <= j < n_images and i != j):
            raise TrackBuildError(f"pair {p}: ({i}, {j}) is not a pair of distinct images of {n_images}")
        use = np.ones(len(m), bool) if masks is None else np.asarray(masks[p], bool)
        if use.shape != (len(m),):
            raise TrackBuildError(f"pair {p} ({i}, {j}): mask must have {len(m)} entries, got {use.shape}")
        n = len(m)
        for img, xy in ((i, m[:, :2]), (j, m[:, 2:])):
            q = np.round(xy * 10.0 ** decimals).astype(np.int64)
            keys.append(np.column_stack([np.full(n, img, np.int64), q]))
            pix.append(xy)
        rows = np.arange(n)
        edges.append(np.column_stack([offset + rows, offset + n + rows])[use])
        weights.append((np.zeros(n) if scores is None else np.asarray(scores[p], float).reshape(n))[use])
        owners.append((offset, n, use))
        offset += 2 * n
    if offset == 0:
        empty = Tracks.empty()
        return PairTracks(empty, tuple(np.zeros(0, np.int64) for _ in pairs), 0)
    keys_all = np.concatenate(keys)
    pix_all = np.concatenate(pix)
    _, first, node_of = np.unique(_flat_keys(keys_all), return_index=True, return_inverse=True)
    node_of = node_of.reshape(-1)
    n_nodes = len(first)
    e = np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)
    a, b = node_of[e[:, 0]], node_of[e[:, 1]]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_nodes, n_nodes))
    _, comp = connected_components(graph, directed=False)
    linked = np.zeros(n_nodes, bool)
    linked[a] = linked[b] = True
    node_image = keys_all[first, 0]
    # a conflict: two distinct nodes (pixels) of one component in one image
    comp_image, count = np.unique(comp[linked].astype(np.int64) * n_images + node_image[linked], return_counts=True)
    bad_comp = np.unique(comp_image[count > 1] // n_images)
    n_conflicting = len(bad_comp)
    if split_conflicts and n_conflicting:
        in_bad = np.isin(comp[a], bad_comp)
        comp = _conflict_free_components(a[in_bad], b[in_bad], np.concatenate(weights)[in_bad], node_image, comp)
        linked = np.zeros(n_nodes, bool)
        joined = comp[a] == comp[b]  # the edges a split skipped link nothing
        linked[a[joined]] = linked[b[joined]] = True
        bad_comp = np.zeros(0, np.int64)
    good = linked & ~np.isin(comp, bad_comp)
    labels = np.unique(comp[good])
    track_of_comp = np.full(comp.max() + 1, -1, np.int64)
    track_of_comp[labels] = np.arange(len(labels))
    nodes = np.flatnonzero(good)
    obs = np.column_stack([track_of_comp[comp[nodes]], node_image[nodes], pix_all[first[nodes]]]).astype(float)
    obs = obs[np.lexsort((obs[:, 1], obs[:, 0]))]
    node_track = np.where(good, track_of_comp[comp], -1)
    match_track = []
    for off, n, use in owners:
        t = node_track[node_of[off:off + n]]
        same = t == node_track[node_of[off + n:off + 2 * n]]  # a match skipped by a split joins no track
        match_track.append(np.where(use & same, t, -1))
    return PairTracks(Tracks(obs), tuple(match_track), int(n_conflicting))

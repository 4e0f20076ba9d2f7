"""Tracks across image pairs: union-find over (image, pixel) observations.

Every match of a pair (i, j) links the observation (i, p_i) to (j, p_j); observations are the same node when
their image agrees and their pixels agree to ``decimals`` decimal places (features detected once per image
reappear bit for bit in every pair they belong to). The connected components of this graph are the tracks
(scipy's ``connected_components``, no Python loop per match). A component that would hold two different pixels
in one image (a wrong match chaining two scene points) is a *conflict*: the whole component is dropped, since
no single observation of it can be trusted more than the other, and the number of dropped components is
reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from core.errors import InputError
from core.io.tracks import Tracks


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


def build_tracks(pairs: Sequence[tuple[int, int, np.ndarray]], n_images: int,
                 masks: Sequence[np.ndarray] | None = None, decimals: int = 2) -> PairTracks:
    """Tracks from pairs [(i, j, matches (N, 4) [xi, yi, xj, yj]), ...] of ``n_images`` images.

    masks: per pair (N,) bool, the matches to link (e.g. the inliers of the pair's two-view estimate);
    default all. Returns :class:`PairTracks`.
    """
    keys, pix, edges, owners = [], [], [], []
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
        owners.append((offset, n, use))
        offset += 2 * n
    if offset == 0:
        empty = Tracks.empty()
        return PairTracks(empty, tuple(np.zeros(0, np.int64) for _ in pairs), 0)
    keys_all = np.concatenate(keys)
    pix_all = np.concatenate(pix)
    _, first, node_of = np.unique(keys_all, axis=0, return_index=True, return_inverse=True)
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
    ci = np.unique(np.column_stack([comp[linked], node_image[linked]]), axis=0, return_counts=True)
    bad_comp = np.unique(ci[0][ci[1] > 1, 0])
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
        match_track.append(np.where(use, t, -1))
    return PairTracks(Tracks(obs), tuple(match_track), int(len(bad_comp)))

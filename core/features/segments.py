"""Straight line segments in perspective images: LSD, merging of collinear pieces, length filter,
and the "overlap along the line" measure that maps segments onto reference segments.

Detection: OpenCV's LSD (von Gioi et al., PAMI 2010) gives short pieces along an edge; pieces that are
nearly collinear (angle below ``merge_angle_deg``, perpendicular offsets below ``merge_offset_px``) and
overlap or leave a gap below ``merge_gap_px`` along the common line are merged (connected components
of that relation, refitted by total least squares weighted by piece length). Segments shorter than
``min_length_px`` are dropped. Segments are rows ``[x0, y0, x1, y1]`` in pixels (contract frame).

Overlap (docs/segments.md): a segment d covers a part of a reference segment g when the angle between
them is below ``angle_deg`` and d's points over the part of g it spans lie within ``distance_px`` of
g's line; the covered part is d's orthogonal projection onto g, clipped to g.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from core.errors import InputError
from core.features.points import to_gray8, view_field_mask
from core.viewfield.precalibration import ViewField


@dataclass(frozen=True)
class SegmentOptions:
    """LSD, merging and filtering options (validated)."""

    min_length_px: float = 15.0
    merge_angle_deg: float = 2.0
    merge_offset_px: float = 1.5
    merge_gap_px: float = 6.0
    lsd_scale: float = 0.8  # LSD's image scale (OpenCV default 0.8)
    lsd_quant: float = 2.0  # LSD's gradient quantisation error bound (OpenCV default 2.0)
    margin_px: float = 4.0  # with a view field: keep segments this far inside its boundary

    def __post_init__(self) -> None:
        if self.min_length_px < 0:
            raise InputError(f"min_length_px must be >= 0, got {self.min_length_px}")
        if not 0.0 <= self.merge_angle_deg < 45.0:
            raise InputError(f"merge_angle_deg must be in [0, 45), got {self.merge_angle_deg}")
        if self.merge_offset_px < 0 or self.merge_gap_px < 0:
            raise InputError("merge_offset_px and merge_gap_px must be >= 0")
        if not 0.1 <= self.lsd_scale <= 1.0:
            raise InputError(f"lsd_scale must be in [0.1, 1], got {self.lsd_scale}")
        if self.lsd_quant <= 0:
            raise InputError(f"lsd_quant must be > 0, got {self.lsd_quant}")
        if self.margin_px < 0:
            raise InputError(f"margin_px must be >= 0, got {self.margin_px}")


def segment_lengths(segments: np.ndarray) -> np.ndarray:
    """(N, 4) -> (N,) lengths in pixels."""
    s = np.asarray(segments, float).reshape(-1, 4)
    return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])


def lsd_segments(gray: np.ndarray, options: SegmentOptions = SegmentOptions()) -> np.ndarray:
    """Raw LSD pieces (N, 4) of a uint8 grey image (H, W)."""
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, options.lsd_scale, 0.6, options.lsd_quant)
    lines = lsd.detect(gray)[0]
    if lines is None:
        return np.zeros((0, 4))
    return lines.reshape(-1, 4).astype(float)


def _frame(segments: np.ndarray):
    """Midpoints (N, 2), unit directions (N, 2), unit normals (N, 2), lengths (N,)."""
    p0, p1 = segments[:, :2], segments[:, 2:]
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-12)[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    return 0.5 * (p0 + p1), u, n, length


def _components(adjacent: np.ndarray) -> np.ndarray:
    """Connected-component label (N,) of a symmetric boolean adjacency (N, N)."""
    return connected_components(csr_matrix(adjacent), directed=False)[1]


def merge_collinear(segments: np.ndarray, angle_deg: float = 2.0, offset_px: float = 1.5,
                    gap_px: float = 6.0) -> np.ndarray:
    """Merge nearly collinear pieces (N, 4) that overlap or nearly touch -> segments (M, 4), M <= N.

    Two pieces are linked when their directions differ by less than ``angle_deg``, each one's endpoints
    lie within ``offset_px`` of the other's line, and the gap between their projections onto the
    longer one's line is below ``gap_px``. Each connected component is replaced by the total least
    squares line through its endpoints (weighted by piece length), spanning the projections of all
    of them; a component whose endpoints lie farther than 2 * ``offset_px`` from the fit is kept apart.
    """
    s = np.asarray(segments, float).reshape(-1, 4)
    if len(s) < 2:
        return s.copy()
    mid, u, n, length = _frame(s)
    cos_ang = np.abs(u @ u.T)
    ends = np.stack([s[:, :2], s[:, 2:]], axis=1)  # (N, 2, 2)
    # perpendicular offset of j's endpoints from i's line: (N_i, N_j, 2)
    rel = ends[None, :, :, :] - mid[:, None, None, :]
    off = np.abs(np.einsum("ijkc,ic->ijk", rel, n))
    along = np.einsum("ijkc,ic->ijk", rel, u)
    lo, hi = along.min(axis=2), along.max(axis=2)
    half = 0.5 * length[:, None]
    gap = np.maximum(lo - half, -half - hi)  # > 0: gap between j's projection and i's extent
    longer = length[:, None] >= length[None, :]
    link = (cos_ang > np.cos(np.radians(angle_deg))) & (off.max(axis=2) < offset_px) & (gap < gap_px) & longer
    link |= link.T
    np.fill_diagonal(link, False)
    labels = _components(link)
    out = []
    for lab in np.unique(labels):
        idx = np.flatnonzero(labels == lab)
        if len(idx) == 1:
            out.append(s[idx[0]])
            continue
        merged = _fit_component(ends[idx].reshape(-1, 2), np.repeat(length[idx], 2))
        if merged is None or _max_offset(merged, ends[idx].reshape(-1, 2)) > 2 * offset_px:
            out.extend(s[idx])
        else:
            out.append(merged)
    return np.array(out).reshape(-1, 4)


def _fit_component(points: np.ndarray, weights: np.ndarray) -> np.ndarray | None:
    """Weighted TLS line through points (K, 2), spanning their projections -> segment (4,)."""
    w = weights / weights.sum()
    c = w @ points
    q = points - c
    cov = (q * w[:, None]).T @ q
    evals, evecs = np.linalg.eigh(cov)
    u = evecs[:, 1]
    t = q @ u
    if not np.all(np.isfinite(t)):
        return None
    return np.concatenate([c + t.min() * u, c + t.max() * u])


def _max_offset(segment: np.ndarray, points: np.ndarray) -> float:
    mid, _, n, _ = _frame(segment[None])
    return float(np.max(np.abs((points - mid) @ n[0])))


def detect_segments(image: np.ndarray, options: SegmentOptions = SegmentOptions(),
                    view_field: ViewField | None = None) -> np.ndarray:
    """Straight segments (N, 4) of an image: LSD -> merge collinear pieces -> length filter.

    With a ``view_field``, segments with an endpoint outside it (shrunk by ``margin_px``) are dropped.
    Rows are sorted by decreasing length.
    """
    gray = to_gray8(image)
    pieces = lsd_segments(gray, options)
    segs = merge_collinear(pieces, options.merge_angle_deg, options.merge_offset_px, options.merge_gap_px)
    if view_field is not None:
        mask = view_field_mask(gray.shape, view_field, options.margin_px) > 0
        h, w = gray.shape
        inside = np.ones(len(segs), bool)
        for k in (0, 2):
            ij = np.rint(segs[:, k:k + 2]).astype(int)
            ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
            inside &= ok
            inside[ok] &= mask[ij[ok, 1], ij[ok, 0]]
        segs = segs[inside]
    segs = segs[segment_lengths(segs) >= options.min_length_px]
    return segs[np.argsort(-segment_lengths(segs), kind="stable")]


def covered_intervals(reference: np.ndarray, segments: np.ndarray, angle_deg: float = 2.5,
                      distance_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Parts of each reference segment (G, 4) covered by each segment (D, 4).

    Returns (t0, t1), each (G, D): the covered interval of reference g by segment d in pixels along g
    (0 = g's first endpoint), t1 <= t0 where d does not cover g (angle >= ``angle_deg``, or d's
    points over the spanned part farther than ``distance_px`` from g's line, or no overlap).
    """
    g = np.asarray(reference, float).reshape(-1, 4)
    d = np.asarray(segments, float).reshape(-1, 4)
    if len(g) == 0 or len(d) == 0:
        z = np.zeros((len(g), len(d)))
        return z, z
    _, ug, ng, lg = _frame(g)
    _, ud, _, _ = _frame(d)
    origin = g[:, :2]
    a0 = np.einsum("gdc,gc->gd", d[None, :, :2] - origin[:, None], ug)  # along g, (G, D)
    a1 = np.einsum("gdc,gc->gd", d[None, :, 2:] - origin[:, None], ug)
    o0 = np.einsum("gdc,gc->gd", d[None, :, :2] - origin[:, None], ng)  # signed offsets from g's line
    o1 = np.einsum("gdc,gc->gd", d[None, :, 2:] - origin[:, None], ng)
    lo, hi = np.minimum(a0, a1), np.maximum(a0, a1)
    t0 = np.maximum(lo, 0.0)
    t1 = np.minimum(hi, lg[:, None])
    # offsets of d at the clipped interval's ends (d is linear in its own projection onto g)
    span = np.where(np.abs(a1 - a0) > 1e-9, a1 - a0, 1e-9)
    off_t0 = o0 + (t0 - a0) / span * (o1 - o0)
    off_t1 = o0 + (t1 - a0) / span * (o1 - o0)
    close = (np.abs(off_t0) < distance_px) & (np.abs(off_t1) < distance_px)
    parallel = np.abs(ug @ ud.T) > np.cos(np.radians(angle_deg))
    ok = close & parallel & (t1 > t0)
    return np.where(ok, t0, 0.0), np.where(ok, t1, 0.0)


def _union_length(t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """Length (G,) of the union of intervals [t0, t1] per row (G, D); empty where t1 <= t0."""
    order = np.argsort(t0, axis=1)
    a = np.take_along_axis(t0, order, axis=1)
    b = np.take_along_axis(t1, order, axis=1)
    b = np.where(b > a, b, a)  # empty intervals contribute nothing
    reach = np.maximum.accumulate(b, axis=1)
    prev = np.concatenate([np.full((len(a), 1), -np.inf), reach[:, :-1]], axis=1)
    start = np.maximum(a, prev)
    return np.sum(np.maximum(b - start, 0.0), axis=1)


def coverage(reference: np.ndarray, segments: np.ndarray, angle_deg: float = 2.5,
             distance_px: float = 2.0) -> np.ndarray:
    """Fraction (G,) of each reference segment's length covered by the union of ``segments``."""
    g = np.asarray(reference, float).reshape(-1, 4)
    if len(g) == 0:
        return np.zeros(0)
    t0, t1 = covered_intervals(g, segments, angle_deg, distance_px)
    if t0.shape[1] == 0:
        return np.zeros(len(g))
    return _union_length(t0, t1) / np.maximum(segment_lengths(g), 1e-12)


def assign_to_reference(segments: np.ndarray, reference: np.ndarray, angle_deg: float = 2.5,
                        distance_px: float = 2.0, min_overlap: float = 0.5) -> np.ndarray:
    """For each segment (D, 4) the reference row (G, 4) it overlaps most, or -1.

    A segment is assigned when the overlap is at least ``min_overlap`` of the shorter of the two.
    """
    d = np.asarray(segments, float).reshape(-1, 4)
    g = np.asarray(reference, float).reshape(-1, 4)
    if len(d) == 0 or len(g) == 0:
        return np.full(len(d), -1)
    t0, t1 = covered_intervals(g, d, angle_deg, distance_px)
    overlap = np.maximum(t1 - t0, 0.0)  # (G, D)
    shorter = np.minimum(segment_lengths(g)[:, None], segment_lengths(d)[None, :])
    frac = overlap / np.maximum(shorter, 1e-12)
    best = np.argmax(frac, axis=0)
    return np.where(frac[best, np.arange(len(d))] >= min_overlap, best, -1)


def collinear_with(reference: np.ndarray, segments: np.ndarray, angle_deg: float = 2.5,
                   distance_px: float = 2.0) -> np.ndarray:
    """(G, D) True where segment d (D, 4) lies on the infinite line of reference g (G, 4): angle below
    ``angle_deg`` and both endpoints within ``distance_px`` of the line (extents are ignored)."""
    g = np.asarray(reference, float).reshape(-1, 4)
    d = np.asarray(segments, float).reshape(-1, 4)
    if len(g) == 0 or len(d) == 0:
        return np.zeros((len(g), len(d)), bool)
    _, ug, ng, _ = _frame(g)
    _, ud, _, _ = _frame(d)
    o0 = np.einsum("gdc,gc->gd", d[None, :, :2] - g[:, None, :2], ng)
    o1 = np.einsum("gdc,gc->gd", d[None, :, 2:] - g[:, None, :2], ng)
    parallel = np.abs(ug @ ud.T) > np.cos(np.radians(angle_deg))
    return parallel & (np.abs(o0) < distance_px) & (np.abs(o1) < distance_px)

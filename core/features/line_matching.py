"""Line-segment matching: a band descriptor, epipolar / point-match candidate filters, mutual best
with a ratio test, and a score per match.

Band descriptor (after Wang et al.'s mean-standard-deviation line descriptor, MSLD, and LBD): the
segment's neighbourhood is cut into ``2 * n_strips`` strips parallel to it, ``strip_width_px`` wide,
sampled at ``n_samples`` positions along the segment. In every strip: mean and standard deviation of
the intensity, of the gradient across the line (g_n) and along it (g_u), the gradient taken in the
segment's own frame (rotation normalised). The segment's direction is chosen so that the mean g_n on
the line is positive (the brighter side on the same side in every view). Intensities are normalised
by the band's mean and standard deviation, gradients by the band's RMS gradient (gain/offset
invariance); each half of the vector is L2-normalised.

Candidate filters: with a fundamental matrix F (x2^T F x1 = 0; for calibrated views F = K2^-T E K1^-1)
a pair is a candidate when the epipolar lines of each segment's endpoints cut the other segment's line
in an interval that overlaps the other segment (both directions); with tentative point matches, when
at least ``min_support`` matches lie near both segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError
from core.features.points import to_gray8
from core.features.segments import segment_lengths
from core.geometry.rotations import skew


@dataclass(frozen=True)
class LineMatchOptions:
    """Descriptor, filter and matching options (validated)."""

    n_samples: int = 24
    n_strips: int = 4  # strips per side of the segment
    strip_width_px: float = 3.0
    sub_samples: int = 3  # samples across one strip
    ratio: float = 0.9  # accept when best / second-best distance < ratio
    mutual: bool = True
    max_distance: float = 0.8  # absolute bound on the descriptor distance (unit vectors: in [0, 2])
    min_epipolar_overlap: float = 0.3  # fraction of the shorter interval
    support_radius_px: float = 15.0
    min_support: int = 2
    max_transfer_px: float = 0.0  # > 0: bound on transfer_distance (point matches), 0: off

    def __post_init__(self) -> None:
        if self.n_samples < 2 or self.n_strips < 1 or self.sub_samples < 1:
            raise InputError("n_samples must be >= 2, n_strips and sub_samples >= 1")
        if self.strip_width_px <= 0:
            raise InputError(f"strip_width_px must be > 0, got {self.strip_width_px}")
        if not 0.0 < self.ratio <= 1.0:
            raise InputError(f"ratio must be in (0, 1], got {self.ratio}")
        if not 0.0 < self.max_distance <= 2.0:
            raise InputError(f"max_distance must be in (0, 2], got {self.max_distance}")
        if not 0.0 <= self.min_epipolar_overlap <= 1.0:
            raise InputError(f"min_epipolar_overlap must be in [0, 1], got {self.min_epipolar_overlap}")
        if self.support_radius_px <= 0 or self.min_support < 1:
            raise InputError("support_radius_px must be > 0 and min_support >= 1")


@dataclass
class LineMatches:
    """index1 (M,), index2 (M,) rows of the two segment arrays; scores (M,) in (0, 1] (1 - ratio);
    distances (M,) descriptor distances. Sorted by decreasing score."""

    index1: np.ndarray
    index2: np.ndarray
    scores: np.ndarray
    distances: np.ndarray


def band_descriptors(image: np.ndarray, segments: np.ndarray,
                     options: LineMatchOptions = LineMatchOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Band descriptors (N, 12 * n_strips) float64 of segments (N, 4) in an image, and the oriented
    segments (N, 4) (endpoints swapped where needed so that g_n > 0 on the line)."""
    seg = np.asarray(segments, float).reshape(-1, 4)
    S, K, Q = options.n_strips, options.n_samples, options.sub_samples
    dim = 12 * S
    if len(seg) == 0:
        return np.zeros((0, dim)), seg.copy()
    gray = to_gray8(image).astype(np.float32)
    gray = cv2.GaussianBlur(gray, (0, 0), 1.0)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    stack = np.dstack([gray, gx, gy])
    p0, p1 = seg[:, :2], seg[:, 2:]
    d = p1 - p0
    u = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    t = (np.arange(K) + 0.5) / K  # (K,)
    off = (np.arange(-S * Q, S * Q) + 0.5) * (options.strip_width_px / Q)  # (2SQ,)
    pts = (p0[:, None, None, :] + t[None, :, None, None] * d[:, None, None, :]
           + off[None, None, :, None] * n[:, None, None, :])  # (N, K, 2SQ, 2)
    maps = pts.reshape(-1, 2 * S * Q, 2).astype(np.float32)
    samples = cv2.remap(stack, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    samples = samples.reshape(len(seg), K, 2 * S * Q, 3).astype(float)
    inten = samples[..., 0]
    g_n = samples[..., 1] * n[:, None, None, 0] + samples[..., 2] * n[:, None, None, 1]
    g_u = samples[..., 1] * u[:, None, None, 0] + samples[..., 2] * u[:, None, None, 1]
    centre = slice(S * Q - Q, S * Q + Q)
    flip = g_n[:, :, centre].mean(axis=(1, 2)) < 0
    inten[flip] = inten[flip][:, ::-1, ::-1]
    g_n[flip] = -g_n[flip][:, ::-1, ::-1]
    g_u[flip] = -g_u[flip][:, ::-1, ::-1]
    oriented = seg.copy()
    oriented[flip] = seg[flip][:, [2, 3, 0, 1]]
    N = len(seg)
    inten = (inten - inten.mean(axis=(1, 2), keepdims=True)) / (inten.std(axis=(1, 2), keepdims=True) + 1e-6)
    g_rms = np.sqrt(np.mean(g_n ** 2 + g_u ** 2, axis=(1, 2), keepdims=True)) + 1e-6
    g_n, g_u = g_n / g_rms, g_u / g_rms

    def strip_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xs = x.reshape(N, K, 2 * S, Q)
        return xs.mean(axis=(1, 3)), xs.std(axis=(1, 3))  # (N, 2S) each

    mi, si = strip_stats(inten)
    mn, sn = strip_stats(g_n)
    mu, su = strip_stats(g_u)
    intensity = np.concatenate([mi, si], axis=1)
    gradient = np.concatenate([mn, sn, mu, su], axis=1)
    intensity /= np.linalg.norm(intensity, axis=1, keepdims=True) + 1e-12
    gradient /= np.linalg.norm(gradient, axis=1, keepdims=True) + 1e-12
    return np.concatenate([intensity, gradient], axis=1) / np.sqrt(2.0), oriented


def fundamental_from_cameras(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """F (3, 3) with x2^T F x1 = 0 from two 3x4 cameras (HZ eq. 9.1: F = [e2]_x P2 P1^+)."""
    P1, P2 = np.asarray(P1, float), np.asarray(P2, float)
    centre = np.linalg.svd(P1)[2][-1]  # null vector of P1
    e2 = P2 @ centre
    F = skew(e2) @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def _transfer_overlap(F: np.ndarray, segs1: np.ndarray, segs2: np.ndarray) -> np.ndarray:
    """(N1, N2) overlap of seg1's epipolar interval on seg2's line with seg2, as a fraction of the
    shorter of the two intervals (0 where the epipolar lines are parallel to seg2's line)."""
    h = lambda p: np.concatenate([p, np.ones((len(p), 1))], axis=1)  # noqa: E731
    la, lb = h(segs1[:, :2]) @ F.T, h(segs1[:, 2:]) @ F.T  # epipolar lines in image 2, (N1, 3)
    q0, q1 = h(segs2[:, :2]), h(segs2[:, 2:])
    m2 = np.cross(q0, q1)  # (N2, 3)
    L2 = segment_lengths(segs2)
    u2 = (segs2[:, 2:] - segs2[:, :2]) / np.maximum(L2, 1e-12)[:, None]

    def param(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.cross(lines[:, None, :], m2[None, :, :])  # (N1, N2, 3)
        w = x[..., 2]
        ok = np.abs(w) > 1e-12 * np.linalg.norm(x, axis=2)
        pt = x[..., :2] / np.where(ok, w, 1.0)[..., None]
        return np.einsum("ijc,jc->ij", pt - segs2[None, :, :2], u2), ok

    ta, oka = param(la)
    tb, okb = param(lb)
    lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
    inter = np.clip(np.minimum(hi, L2[None]) - np.maximum(lo, 0.0), 0.0, None)
    shorter = np.minimum(hi - lo, L2[None])
    frac = np.where(shorter > 1e-9, inter / np.maximum(shorter, 1e-9), 0.0)
    return np.where(oka & okb, frac, 0.0)


def epipolar_overlap(F: np.ndarray, segs1: np.ndarray, segs2: np.ndarray) -> np.ndarray:
    """(N1, N2) symmetric epipolar overlap in [0, 1]: the smaller of the two transfer overlaps."""
    s1 = np.asarray(segs1, float).reshape(-1, 4)
    s2 = np.asarray(segs2, float).reshape(-1, 4)
    if len(s1) == 0 or len(s2) == 0:
        return np.zeros((len(s1), len(s2)))
    F = np.asarray(F, float)
    return np.minimum(_transfer_overlap(F, s1, s2), _transfer_overlap(F.T, s2, s1).T)


def _near_segment(points: np.ndarray, segs: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(P, N) True where point p is within ``radius`` of segment n, and (P, N) its signed offset from
    the segment's line (positive on the left of x0 -> x1 with y down, i.e. along (-u_y, u_x))."""
    a, b = segs[:, :2], segs[:, 2:]
    ab = b - a
    rel = points[:, None, :] - a[None]
    t = np.einsum("pnc,nc->pn", rel, ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    near = np.sum((points[:, None, :] - closest) ** 2, axis=2) <= radius * radius
    normal = np.stack([-ab[:, 1], ab[:, 0]], axis=1) / np.maximum(np.linalg.norm(ab, axis=1), 1e-12)[:, None]
    return near, np.einsum("pnc,nc->pn", rel, normal)


def point_support(point_matches: np.ndarray, segs1: np.ndarray, segs2: np.ndarray, radius_px: float) -> np.ndarray:
    """(N1, N2) net support of point matches (M, 4) [x1, y1, x2, y2] for segment pairs.

    A match near segment 1 in image 1 and near segment 2 in image 2 (within ``radius_px``) supports the
    pair when it lies on the same side of both (oriented) segments and contradicts it otherwise (a
    point on a line, within 0.5 px, does neither). Net support = supporting - contradicting.
    """
    pm = np.asarray(point_matches, float).reshape(-1, 4)
    near1, off1 = _near_segment(pm[:, :2], np.asarray(segs1, float).reshape(-1, 4), radius_px)
    near2, off2 = _near_segment(pm[:, 2:], np.asarray(segs2, float).reshape(-1, 4), radius_px)
    side1 = (near1 * np.sign(off1) * (np.abs(off1) > 0.5)).astype(np.int32)  # (M, N1) in {-1, 0, 1}
    side2 = (near2 * np.sign(off2) * (np.abs(off2) > 0.5)).astype(np.int32)
    return side1.T @ side2


def local_displacements(point_matches: np.ndarray, segs1: np.ndarray,
                        radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Median displacement x2 - x1 (N1, 2) of the point matches (M, 4) within ``radius_px`` of each
    segment of image 1, and whether any match was near (N1,)."""
    pm = np.asarray(point_matches, float).reshape(-1, 4)
    s1 = np.asarray(segs1, float).reshape(-1, 4)
    near, _ = _near_segment(pm[:, :2], s1, radius_px)  # (M, N1)
    found = near.any(axis=0)
    disp = pm[:, 2:] - pm[:, :2]  # (M, 2)
    out = np.zeros((len(s1), 2))
    if found.any():
        for c in range(2):
            vals = np.where(near[:, found], disp[:, c:c + 1], np.nan)
            out[found, c] = np.nanmedian(vals, axis=0)
    return out, found


def transfer_distance(point_matches: np.ndarray, segs1: np.ndarray, segs2: np.ndarray,
                      radius_px: float) -> np.ndarray:
    """(N1, N2) largest distance of segment 2's endpoints from segment 1's line moved by the local
    displacement of nearby point matches (inf where no match is near segment 1)."""
    s1 = np.asarray(segs1, float).reshape(-1, 4)
    s2 = np.asarray(segs2, float).reshape(-1, 4)
    disp, found = local_displacements(point_matches, s1, radius_px)
    a = s1[:, :2] + disp
    d = s1[:, 2:] - s1[:, :2]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    e0 = np.abs(np.einsum("ijc,ic->ij", s2[None, :, :2] - a[:, None], n))
    e1 = np.abs(np.einsum("ijc,ic->ij", s2[None, :, 2:] - a[:, None], n))
    return np.where(found[:, None], np.maximum(e0, e1), np.inf)


def match_descriptors(desc1: np.ndarray, desc2: np.ndarray, allowed: np.ndarray | None = None,
                      options: LineMatchOptions = LineMatchOptions()) -> LineMatches:
    """Mutual best matches with a ratio test among ``allowed`` pairs (N1, N2) (all when None).

    The second-best distance is taken over the allowed candidates; a segment with a single allowed
    candidate passes the ratio test against ``max_distance``. Score = 1 - d1 / d2.
    """
    n1, n2 = len(desc1), len(desc2)
    empty = LineMatches(np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0))
    if n1 == 0 or n2 == 0:
        return empty
    dist = np.sqrt(np.maximum(np.sum(desc1 ** 2, 1)[:, None] + np.sum(desc2 ** 2, 1)[None] - 2 * desc1 @ desc2.T, 0))
    if allowed is not None:
        dist = np.where(allowed, dist, np.inf)
    i = np.arange(n1)
    order = np.argsort(dist, axis=1)
    j = order[:, 0]
    d1 = dist[i, j]
    d2 = np.minimum(dist[i, order[:, 1]] if n2 > 1 else np.full(n1, np.inf), options.max_distance / options.ratio)
    keep = np.isfinite(d1) & (d1 <= options.max_distance)
    ratio = np.where(d2 > 0, d1 / np.maximum(d2, 1e-12), 1.0)
    keep &= ratio < options.ratio
    if options.mutual:
        keep &= np.argmin(dist, axis=0)[j] == i
    i, j, ratio, d1 = i[keep], j[keep], ratio[keep], d1[keep]
    scores = np.clip(1.0 - ratio, 1e-6, 1.0)
    srt = np.argsort(-scores, kind="stable")
    return LineMatches(i[srt], j[srt], scores[srt], d1[srt])


def match_segments(image1: np.ndarray, segs1: np.ndarray, image2: np.ndarray, segs2: np.ndarray,
                   options: LineMatchOptions = LineMatchOptions(), fundamental: np.ndarray | None = None,
                   point_matches: np.ndarray | None = None) -> LineMatches:
    """Match segments (N1, 4) of image 1 with segments (N2, 4) of image 2.

    Candidates: all pairs, restricted by the epipolar overlap when ``fundamental`` (x2^T F x1 = 0) is
    given and by the point-match support when ``point_matches`` (M, 4) are given.
    """
    s1 = np.asarray(segs1, float).reshape(-1, 4)
    s2 = np.asarray(segs2, float).reshape(-1, 4)
    desc1, oriented1 = band_descriptors(image1, s1, options)
    desc2, oriented2 = band_descriptors(image2, s2, options)
    allowed = np.ones((len(s1), len(s2)), bool)
    if fundamental is not None:
        F = np.asarray(fundamental, float)
        if F.shape != (3, 3) or not np.all(np.isfinite(F)):
            raise InputError(f"fundamental matrix must be a finite 3x3 array, got shape {F.shape}")
        allowed &= epipolar_overlap(F, s1, s2) >= options.min_epipolar_overlap
    if point_matches is not None:
        allowed &= point_support(point_matches, oriented1, oriented2, options.support_radius_px) >= options.min_support
        if options.max_transfer_px > 0:
            allowed &= transfer_distance(point_matches, s1, s2, options.support_radius_px) <= options.max_transfer_px
    return match_descriptors(desc1, desc2, allowed, options)

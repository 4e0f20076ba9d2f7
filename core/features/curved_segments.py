"""Images of straight 3D lines in calibrated fish-eye / catadioptric images: great-circle arcs.

A central camera sees a 3D line on the great circle of the unit ray sphere cut by the line's
interpretation plane (the plane through the camera centre and the line), normal n: every ray r of
the line satisfies n . r = 0 (Mičušík & Pajdla 2006 and Bartoli & Sturm: lines through their
interpretation planes). The image curve is a conic arc for the para-catadioptric and hyperbolic
models and a more general curve for fish-eye lenses, but on the sphere it is always a great circle.

Pipeline: Canny edges inside the view field -> junction pixels (more than two edge neighbours)
removed, so edges fall apart into simple chains (8-connected components) -> every chain's pixels
back-projected with ``Camera.pixels_to_rays`` -> RANSAC great circles per chain (two rays give
n = r1 x r2, the residual is the angle asin|n . r|), refitted by total least squares (the smallest
right singular vector of the inlier rays), split at gaps along the circle -> arcs of different
chains merged when their normals agree and they are adjacent along the common circle, refitted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.features.points import to_gray8, view_field_mask


@dataclass(frozen=True)
class CurvedSegmentOptions:
    """Edge, chain, fit and merge options (validated). Angles in degrees on the ray sphere."""

    blur_sigma: float = 1.0
    canny_low: float = 40.0
    canny_high: float = 100.0
    margin_px: float = 6.0
    min_chain_px: int = 15
    inlier_deg: float = 0.2
    min_piece_deg: float = 2.0
    split_gap_deg: float = 1.0
    merge_angle_deg: float = 0.6
    merge_gap_deg: float = 6.0
    min_arc_deg: float = 6.0
    hypotheses: int = 48
    max_pieces_per_chain: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if self.blur_sigma < 0:
            raise InputError(f"blur_sigma must be >= 0, got {self.blur_sigma}")
        if not 0 < self.canny_low <= self.canny_high:
            raise InputError(f"need 0 < canny_low <= canny_high, got {self.canny_low}, {self.canny_high}")
        if self.margin_px < 0 or self.min_chain_px < 3:
            raise InputError("margin_px must be >= 0 and min_chain_px >= 3")
        for name in ("inlier_deg", "min_piece_deg", "split_gap_deg", "merge_angle_deg", "merge_gap_deg",
                     "min_arc_deg"):
            v = getattr(self, name)
            if not 0 < v < 90:
                raise InputError(f"{name} must be in (0, 90) degrees, got {v}")
        if self.hypotheses < 1 or self.max_pieces_per_chain < 1:
            raise InputError("hypotheses and max_pieces_per_chain must be >= 1")


@dataclass
class GreatCircleArcs:
    """K arcs: normals (K, 3) unit interpretation-plane normals, first/last rays (K, 3) of the arc
    (counter-clockwise about the normal), arc_deg (K,) span, covered_deg (K,) the part with edge
    pixels, rms_deg (K,) RMS angle of the pixels' rays from the circle, pixels: K arrays (n_k, 2)."""

    normals: np.ndarray
    first_rays: np.ndarray
    last_rays: np.ndarray
    arc_deg: np.ndarray
    covered_deg: np.ndarray
    rms_deg: np.ndarray
    pixels: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.normals)


def edge_chains(image: np.ndarray, camera: Camera, options: CurvedSegmentOptions = CurvedSegmentOptions()
                ) -> list[np.ndarray]:
    """Simple edge chains inside the view field: a list of pixel arrays (n, 2) (x, y), n >= min_chain_px."""
    gray = to_gray8(image)
    if options.blur_sigma > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), options.blur_sigma)
    edges = cv2.Canny(gray, options.canny_low, options.canny_high, L2gradient=True) > 0
    edges &= view_field_mask(gray.shape, camera.view_field, options.margin_px) > 0
    e8 = edges.astype(np.uint8)
    neighbours = cv2.filter2D(e8, cv2.CV_16S, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT) - e8
    simple = (edges & (neighbours <= 2)).astype(np.uint8)
    count, labels = cv2.connectedComponents(simple, connectivity=8)
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    order = np.argsort(lab, kind="stable")
    lab, xs, ys = lab[order], xs[order], ys[order]
    starts = np.searchsorted(lab, np.arange(1, count + 1))
    sizes = np.diff(starts)
    pts = np.stack([xs, ys], axis=1).astype(float)
    return [pts[starts[k]:starts[k + 1]] for k in np.flatnonzero(sizes >= options.min_chain_px)]


def _plane_fit(rays: np.ndarray) -> np.ndarray:
    """Unit normal (3,) minimising sum (n . r)^2 over rays (n, 3)."""
    return np.linalg.svd(rays, full_matrices=False)[2][-1]


def _arc_params(normal: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle (n,) of each ray along the circle of ``normal`` from the rays' mean direction, and the basis e1."""
    m = rays.mean(axis=0)
    e1 = m - normal * (normal @ m)
    e1 /= max(np.linalg.norm(e1), 1e-12)
    e2 = np.cross(normal, e1)
    return np.arctan2(rays @ e2, rays @ e1), e1


def _runs(phi: np.ndarray, gap: float, min_span: float, min_count: int) -> list[np.ndarray]:
    """Index sets of the runs of sorted angles ``phi`` without gaps over ``gap`` that span >= min_span."""
    order = np.argsort(phi)
    p = phi[order]
    cuts = np.flatnonzero(np.diff(p) > gap) + 1
    out = []
    for idx in np.split(order, cuts):
        if len(idx) >= min_count and phi[idx].max() - phi[idx].min() >= min_span:
            out.append(idx)
    return out


def fit_chain(rays: np.ndarray, options: CurvedSegmentOptions, rng: np.random.Generator) -> list[np.ndarray]:
    """Great-circle pieces of one chain's rays (n, 3): a list of index arrays into ``rays``."""
    sin_tol = np.sin(np.radians(options.inlier_deg))
    remaining = np.arange(len(rays))
    pieces: list[np.ndarray] = []
    for _ in range(options.max_pieces_per_chain):
        if len(remaining) < options.min_chain_px:
            break
        r = rays[remaining]
        i = rng.integers(0, len(r), options.hypotheses)
        j = rng.integers(0, len(r), options.hypotheses)
        n = np.cross(r[i], r[j])  # (H, 3), eq. n . r = 0 through two rays
        norm = np.linalg.norm(n, axis=1)
        ok = norm > np.sin(np.radians(0.5))  # rays at least 0.5 deg apart
        if not ok.any():
            break
        n = n[ok] / norm[ok, None]
        support = np.sum(np.abs(r @ n.T) < sin_tol, axis=0)
        best = n[np.argmax(support)]
        inl = np.abs(r @ best) < sin_tol
        if inl.sum() < options.min_chain_px:
            break
        best = _plane_fit(r[inl])
        inl = np.abs(r @ best) < sin_tol
        if inl.sum() < options.min_chain_px:
            break
        phi, _ = _arc_params(best, r[inl])
        runs = _runs(phi, np.radians(options.split_gap_deg), np.radians(options.min_piece_deg), options.min_chain_px)
        inlier_idx = np.flatnonzero(inl)
        for run in runs:
            pieces.append(remaining[inlier_idx[run]])
        remaining = remaining[~inl]
        if not runs:
            break
    return pieces


def _describe(normal: np.ndarray, rays: np.ndarray, gap: float) -> tuple:
    """(normal, first ray, last ray, arc span, covered span, rms) of one arc's rays (n, 3)."""
    phi, e1 = _arc_params(normal, rays)
    e2 = np.cross(normal, e1)
    p = np.sort(phi)
    steps = np.diff(p)
    covered = float(np.sum(steps[steps <= gap]))
    lo, hi = p[0], p[-1]
    first = np.cos(lo) * e1 + np.sin(lo) * e2
    last = np.cos(hi) * e1 + np.sin(hi) * e2
    rms = float(np.degrees(np.sqrt(np.mean(np.arcsin(np.clip(rays @ normal, -1, 1)) ** 2))))
    return normal, first, last, float(np.degrees(hi - lo)), float(np.degrees(covered)), rms


def _merge_links(normals: np.ndarray, first: np.ndarray, last: np.ndarray, arc: np.ndarray,
                 angle_deg: float, gap_deg: float) -> np.ndarray:
    """(K, K) links: normals within ``angle_deg`` (either sign) and arcs within ``gap_deg`` along the circle."""
    close = np.abs(normals @ normals.T) > np.cos(np.radians(angle_deg))
    e1 = first
    e2 = np.cross(normals, first)
    ends = np.stack([first, last], axis=1)  # (K, 2, 3)
    # angles of arc j's ends along arc i's circle, measured from i's first ray
    phi = np.arctan2(np.einsum("jec,ic->ije", ends, e2), np.einsum("jec,ic->ije", ends, e1))  # (K, K, 2)
    lo, hi = phi.min(axis=2), phi.max(axis=2)
    span = np.radians(arc)[:, None]
    gap = np.maximum(lo - span, -hi)  # <= 0 where j overlaps i
    link = close & (gap < np.radians(gap_deg)) & (hi - lo < np.pi)
    link &= link.T
    np.fill_diagonal(link, False)
    return link


def detect_great_circles(image: np.ndarray, camera: Camera,
                         options: CurvedSegmentOptions = CurvedSegmentOptions()) -> GreatCircleArcs:
    """Great-circle arcs (images of straight 3D lines) in an image of a calibrated central camera.

    Arcs covering less than ``min_arc_deg`` are dropped; arcs are sorted by decreasing covered span.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(options.seed)
    chains = edge_chains(image, camera, options)
    gap = np.radians(options.split_gap_deg)
    piece_px, piece_rays = [], []
    for px in chains:
        rays = camera.pixels_to_rays(px)
        for idx in fit_chain(rays, options, rng):
            piece_px.append(px[idx])
            piece_rays.append(rays[idx])
    empty = GreatCircleArcs(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0),
                            np.zeros(0), [])
    if not piece_rays:
        return empty
    desc = [_describe(_plane_fit(r), r, gap) for r in piece_rays]
    normals = np.array([d[0] for d in desc])
    first = np.array([d[1] for d in desc])
    last = np.array([d[2] for d in desc])
    arc = np.array([d[3] for d in desc])
    link = _merge_links(normals, first, last, arc, options.merge_angle_deg, options.merge_gap_deg)
    labels = connected_components(csr_matrix(link), directed=False)[1]
    sin_tol = np.sin(np.radians(options.inlier_deg))
    out = []
    for lab in np.unique(labels):
        members = np.flatnonzero(labels == lab)
        rays = np.concatenate([piece_rays[k] for k in members])
        n = _plane_fit(rays)
        if len(members) > 1 and np.mean(np.abs(rays @ n) < sin_tol) < 0.9:
            groups = [[k] for k in members]  # the merged circle does not fit: keep the pieces
        else:
            groups = [list(members)]
        for g in groups:
            r = np.concatenate([piece_rays[k] for k in g])
            p = np.concatenate([piece_px[k] for k in g])
            d = _describe(_plane_fit(r), r, gap)
            if d[4] >= options.min_arc_deg:
                out.append((d, p))
    if not out:
        return empty
    out.sort(key=lambda item: -item[0][4])
    return GreatCircleArcs(np.array([o[0][0] for o in out]), np.array([o[0][1] for o in out]),
                           np.array([o[0][2] for o in out]), np.array([o[0][3] for o in out]),
                           np.array([o[0][4] for o in out]), np.array([o[0][5] for o in out]),
                           [o[1] for o in out])


def interpretation_normals(points0: np.ndarray, points1: np.ndarray) -> np.ndarray:
    """Unit normals (L, 3) of the planes through the camera centre (origin) and segments with
    endpoints points0, points1 (L, 3) in the camera frame."""
    n = np.cross(points0, points1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

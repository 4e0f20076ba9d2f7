"""Images of straight 3D lines in calibrated fish-eye / catadioptric images: great-circle arcs.

A central camera sees a 3D line on the great circle of the unit ray sphere cut by the line's
interpretation plane (the plane through the camera centre and the line), normal n: every ray r of
the line satisfies n . r = 0 (Mičušík & Pajdla 2006 and Bartoli & Sturm: lines through their
interpretation planes). The image curve is a conic arc for the para-catadioptric and hyperbolic
models and a more general curve for fish-eye lenses, but on the sphere it is always a great circle.

Pipeline: Canny edges inside the view field (on colour: at each pixel the channel of the largest
gradient, so a step between two colours of one brightness counts) -> junction pixels (more than two
edge neighbours) removed, so edges fall apart into simple chains (8-connected components) -> every
chain's pixels back-projected with ``Camera.pixels_to_rays`` -> RANSAC great circles per chain (two
rays give n = r1 x r2, the residual is the angle asin|n . r|), refitted by total least squares (the
smallest right singular vector of the inlier rays), split at gaps along the circle -> arcs of
different chains merged when their normals agree and they are adjacent along the common circle,
refitted -> each arc grown along its great circle over all the edge pixels (junctions included)
that lie within ``grow_px`` pixels of it with their edge along it, across gaps up to
``grow_gap_px`` pixels (tolerances in pixels, turned into angles at each pixel through the camera:
a mirror's or a fish-eye's pixel covers very different angles from centre to rim) -> merged again
-> each arc's pixels moved along the gradient to its maximum (sub-pixel) and its circle refitted.
Texture crossing a line, a junction or a chequerboard's corner breaks its chain; the growth joins
it again.

Before calibration (no Camera yet) :func:`detect_conic_arcs` fits conics to the same chains in the
image: for central catadioptric cameras the image of a line is a conic (Geyer & Daniilidis; a circle
for the para-catadioptric model in precalibrated coordinates), for fish-eye lenses a conic is a close
local approximation. RANSAC over five-pixel samples, Sampson distance in pixels, refit by normalised
algebraic least squares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from core.cameras.base import Camera
from core.errors import InputError
from core.features.points import to_gray8, view_field_mask
from core.geometry.sphere_lines import (fit_great_circle, great_circle_angles, great_circle_points,
                                        great_circle_through)
from core.viewfield.precalibration import ViewField


@dataclass(frozen=True)
class CurvedSegmentOptions:
    """Edge, chain, fit, merge and growth options (validated). Angles in degrees on the ray sphere; the growth's
    ``grow_px`` (distance from the arc's circle), ``grow_gap_px`` (largest gap along it) in pixels of the image
    at each edge pixel (module docstring), ``grow_orientation_deg`` the largest angle between an edge pixel's
    edge direction and the circle's image there. ``contrast_gain_max`` > 1: Canny's thresholds relative to the
    local contrast (:func:`contrast_gain`, over a Gaussian window of ``contrast_window_px``), a faint edge on a
    plain surface amplified up to that factor; 1 (default): the global thresholds alone."""

    blur_sigma: float = 1.0
    canny_low: float = 40.0
    canny_high: float = 100.0
    margin_px: float = 6.0
    min_chain_px: int = 15
    inlier_deg: float = 0.2
    min_piece_deg: float = 2.0
    split_gap_deg: float = 1.0
    merge_angle_deg: float = 0.4
    merge_gap_deg: float = 20.0
    min_arc_deg: float = 6.0
    hypotheses: int = 48
    max_pieces_per_chain: int = 4
    grow_px: float = 1.0
    grow_gap_px: float = 8.0
    grow_orientation_deg: float = 20.0
    contrast_gain_max: float = 1.0
    contrast_window_px: float = 8.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.grow_px < 0 or self.grow_gap_px < 0:
            raise InputError(f"grow_px and grow_gap_px must be >= 0 (0: arcs not grown), got {self.grow_px}, "
                             f"{self.grow_gap_px}")
        if not 0 < self.grow_orientation_deg < 90:
            raise InputError(f"grow_orientation_deg must be in (0, 90) degrees, got {self.grow_orientation_deg}")
        if self.contrast_gain_max < 1 or self.contrast_window_px <= 0:
            raise InputError(f"need contrast_gain_max >= 1 (1: global thresholds) and contrast_window_px > 0, got "
                             f"{self.contrast_gain_max}, {self.contrast_window_px}")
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
    """K arcs: normals (K, 3) unit interpretation-plane normals (sign arbitrary), first/last rays (K, 3) of the arc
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


def colour8(image: np.ndarray) -> np.ndarray:
    """The image as Canny's edges see it: uint8 BGR (H, W, 3) for a colour image (BGR or BGRA, any depth, scaled
    as :func:`core.features.points.to_gray8` scales grey), uint8 grey (H, W) otherwise. On colour, OpenCV's Canny
    takes at each pixel the gradient of the channel where it is largest, so an edge between two surfaces of one
    brightness but different colours (a grey floor against a beige wall) is found."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        return to_gray8(img)
    img = img[:, :, :3]
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    # one scaling for the three channels (to_gray8's percentiles over all of them), so colours keep their ratios
    return to_gray8(img.reshape(img.shape[0], -1)).reshape(img.shape)


def _crossing_number(edges: np.ndarray) -> np.ndarray:
    """(H, W) number of background -> edge transitions around each pixel's 8-neighbour ring; a pixel
    where three or more edge branches meet has 3 or more (a staircase step of a thin curve has 2)."""
    e = np.pad(edges.astype(np.int8), 1)
    h, w = edges.shape
    ring = [(0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0), (0, 0)]  # N, NE, E, SE, S, SW, W, NW
    nb = [e[r:r + h, c:c + w] for r, c in ring]
    return sum(((nb[k] == 0) & (nb[(k + 1) % 8] == 1)).astype(np.int8) for k in range(8))


@dataclass(frozen=True, eq=False)
class EdgeMap:
    """Canny's edge pixels inside the view field: edges (H, W) bool, the unit gradient direction (H, W, 2)
    [gx, gy] of the blurred image there and its magnitude (H, W) (of the channel where the gradient is
    largest)."""

    edges: np.ndarray
    gradient: np.ndarray
    magnitude: np.ndarray

    def subpixel(self, pixels: np.ndarray) -> np.ndarray:
        """Edge pixels (n, 2) (x, y) moved along their gradient direction to the maximum of the gradient
        magnitude: the parabola through the magnitudes one pixel before, at and after the pixel (bilinear),
        its vertex at most half a pixel away (Canny's pixel grid puts a step edge half a pixel to one side;
        two views of one line see it on different sides, which tilts the triangulated line)."""
        px = np.asarray(pixels, float).reshape(-1, 2)
        ij = np.rint(px).astype(np.int64)
        g = self.gradient[ij[:, 1], ij[:, 0]].astype(float)
        samples = np.concatenate([px - g, px, px + g]).astype(np.float32)
        cols = 4096                           # cv2.remap's maps are under 32767 columns: rows of 4096 samples
        padded = np.full((-(-len(samples) // cols) * cols, 2), -1.0, np.float32)
        padded[:len(samples)] = samples
        m = cv2.remap(self.magnitude, padded[:, 0].reshape(-1, cols), padded[:, 1].reshape(-1, cols),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)[:len(samples)]
        m = m.reshape(3, -1).astype(float)
        curvature = m[0] - 2.0 * m[1] + m[2]
        safe = np.where(curvature < 0, curvature, -1.0)
        offset = np.where(curvature < 0, np.clip(0.5 * (m[0] - m[2]) / safe, -0.5, 0.5), 0.0)
        return px + offset[:, None] * g


def edge_map(image: np.ndarray, view_field: ViewField, options: CurvedSegmentOptions = CurvedSegmentOptions()) -> EdgeMap:
    """Canny edges (on colour, :func:`colour8`) of the blurred image inside the view field shrunk by
    ``margin_px``, with their gradient directions."""
    levels = colour8(image)
    if options.blur_sigma > 0:
        levels = cv2.GaussianBlur(levels, (0, 0), options.blur_sigma)
    chan = levels.reshape(levels.shape[0], levels.shape[1], -1).astype(np.float32)
    gx = np.dstack([cv2.Sobel(chan[:, :, c], cv2.CV_32F, 1, 0, ksize=3) for c in range(chan.shape[2])])
    gy = np.dstack([cv2.Sobel(chan[:, :, c], cv2.CV_32F, 0, 1, ksize=3) for c in range(chan.shape[2])])
    strongest = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
    g = np.concatenate([np.take_along_axis(gx, strongest, 2), np.take_along_axis(gy, strongest, 2)], axis=2)
    if options.contrast_gain_max > 1:
        scaled = g * contrast_gain(chan, strongest[..., 0], options)[..., None]
        d = np.clip(np.rint(scaled), -32767, 32767).astype(np.int16)
        edges = cv2.Canny(np.ascontiguousarray(d[..., 0]), np.ascontiguousarray(d[..., 1]), options.canny_low,
                          options.canny_high, L2gradient=True) > 0
    else:
        edges = cv2.Canny(levels, options.canny_low, options.canny_high, L2gradient=True) > 0
    edges &= view_field_mask(levels.shape[:2], view_field, options.margin_px) > 0
    magnitude = np.linalg.norm(g, axis=2)
    g /= np.maximum(magnitude, 1e-6)[..., None]
    return EdgeMap(edges, g, magnitude.astype(np.float32))


#: a step edge of contrast C, blurred by sigma 1 px, has a 3 x 3 Sobel gradient of about 2.73 C at its centre and
#: a local standard deviation of C / 2 there (half of a wide window on either side): gradient / std = 5.46
STEP_SOBEL_PER_STD = 5.46


def contrast_gain(channels: np.ndarray, strongest: np.ndarray, options: CurvedSegmentOptions) -> np.ndarray:
    """(H, W) the factor on the gradient that Canny's thresholds see: the local standard deviation σ of the
    channel of the largest gradient (``strongest`` (H, W) indices into ``channels`` (H, W, C)), over a Gaussian
    window of ``contrast_window_px``, against the σ of a step edge that reaches twice ``canny_high``
    (2 canny_high / :data:`STEP_SOBEL_PER_STD`): (that σ) / σ, clipped to [1, ``contrast_gain_max``]. A step edge
    on plain surfaces then passes the thresholds down to 1 / contrast_gain_max of the contrast the global
    thresholds need, with a margin of 2 wherever the factor is not clipped; in texture (σ large) and on strong
    edges the factor is 1, the global thresholds'."""
    w = options.contrast_window_px
    mean = cv2.GaussianBlur(channels, (0, 0), w)
    square = cv2.GaussianBlur(channels * channels, (0, 0), w)
    mean, square = mean.reshape(channels.shape), square.reshape(channels.shape)
    std = np.sqrt(np.maximum(np.take_along_axis(square - mean * mean, strongest[..., None], 2)[..., 0], 0.0))
    reference = 2.0 * options.canny_high / STEP_SOBEL_PER_STD
    return np.clip(reference / np.maximum(std, 1e-6), 1.0, options.contrast_gain_max).astype(np.float32)


def edge_chains(image: np.ndarray, view_field: ViewField,
                options: CurvedSegmentOptions = CurvedSegmentOptions()) -> list[np.ndarray]:
    """Simple edge chains inside the view field: a list of pixel arrays (n, 2) (x, y), n >= min_chain_px."""
    return _chains(edge_map(image, view_field, options).edges, options.min_chain_px)


def _chains(edges: np.ndarray, min_chain_px: int) -> list[np.ndarray]:
    """The simple chains (junction pixels removed, 8-connected components) of an edge map (H, W) bool of at
    least ``min_chain_px`` pixels (n, 2) (x, y)."""
    simple = (edges & (_crossing_number(edges) <= 2)).astype(np.uint8)
    count, labels = cv2.connectedComponents(simple, connectivity=8)
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    order = np.argsort(lab, kind="stable")
    lab, xs, ys = lab[order], xs[order], ys[order]
    starts = np.searchsorted(lab, np.arange(1, count + 1))
    sizes = np.diff(starts)
    pts = np.stack([xs, ys], axis=1).astype(float)
    return [pts[starts[k]:starts[k + 1]] for k in np.flatnonzero(sizes >= min_chain_px)]


def _arc_angles(normal: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Angle (n,) rad of each ray along the circle of ``normal`` from the rays' mean direction."""
    return great_circle_angles(normal, rays, rays.mean(axis=0))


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
        n, ok = great_circle_through(r[i], r[j], np.radians(0.5))  # (H, 3): rays at least 0.5 deg apart
        if not ok.any():
            break
        n = n[ok]
        support = np.sum(np.abs(r @ n.T) < sin_tol, axis=0)
        best = n[np.argmax(support)]
        inl = np.abs(r @ best) < sin_tol
        if inl.sum() < options.min_chain_px:
            break
        best = fit_great_circle(r[inl])
        inl = np.abs(r @ best) < sin_tol
        if inl.sum() < options.min_chain_px:
            break
        phi = _arc_angles(best, r[inl])
        runs = _runs(phi, np.radians(options.split_gap_deg), np.radians(options.min_piece_deg), options.min_chain_px)
        inlier_idx = np.flatnonzero(inl)
        for run in runs:
            pieces.append(remaining[inlier_idx[run]])
        remaining = remaining[~inl]
        if not runs:
            break
    return pieces


def _describe(normals: np.ndarray, rays: list[np.ndarray], gap: float) -> tuple:
    """(normals, first rays, last rays (K, 3), arc spans, covered spans (K,) deg, rms (K,) deg) of K arcs with unit
    normals (K, 3) and rays (K arrays (n_k, 3)): the rays' angles along each circle from their mean direction, the
    span between the extreme ones, the part covered by steps of at most ``gap`` rad, the RMS angle off the circle;
    all arcs in one pass."""
    K = len(rays)
    sizes = np.array([len(r) for r in rays], np.int64)
    arc = np.repeat(np.arange(K), sizes)
    q = np.concatenate(rays)
    starts = np.array([r.mean(axis=0) for r in rays])
    phi = great_circle_angles(normals[arc], q, starts[arc])
    order = np.lexsort((phi, arc))
    p, sorted_arc = phi[order], arc[order]
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    lo, hi = p[bounds[:-1]], p[bounds[1:] - 1]
    steps = np.diff(p)
    steps = np.where((sorted_arc[1:] == sorted_arc[:-1]) & (steps <= gap), steps, 0.0)
    covered = np.bincount(sorted_arc[1:], weights=steps, minlength=K)
    ends = great_circle_points(normals[:, None], np.stack([lo, hi], axis=1), starts[:, None])
    sines = np.arcsin(np.clip(np.sum(q * normals[arc], axis=1), -1, 1))
    rms = np.degrees(np.sqrt(np.bincount(arc, weights=sines * sines, minlength=K) / sizes))
    return normals, ends[:, 0], ends[:, 1], np.degrees(hi - lo), np.degrees(covered), rms


def _merge_links(normals: np.ndarray, first: np.ndarray, last: np.ndarray, arc: np.ndarray,
                 angle_deg: float, gap_deg: float) -> np.ndarray:
    """(K, K) links between arcs: the shorter arc's end rays lie within ``angle_deg`` of the longer
    arc's circle, and the two arcs are within ``gap_deg`` of each other along that circle."""
    ends = np.stack([first, last], axis=1)  # (K, 2, 3)
    off = np.abs(np.einsum("jec,ic->ije", ends, normals)).max(axis=2)  # (K_i, K_j): j's ends from circle i
    half = 0.5 * np.radians(arc)
    middle = great_circle_points(normals, half, first)  # (K, 3): arc i's middle ray
    # angles of arc j's ends along arc i's circle, measured from i's middle: i spans [-half, half]
    phi = great_circle_angles(normals[:, None, None], ends[None], middle[:, None, None])  # (K, K, 2)
    lo, hi = phi.min(axis=2), phi.max(axis=2)
    gap = np.maximum(lo - half[:, None], -half[:, None] - hi)  # <= 0 where j overlaps i
    longer = arc[:, None] >= arc[None, :]
    link = longer & (off < np.sin(np.radians(angle_deg))) & (gap < np.radians(gap_deg)) & (hi - lo < np.pi)
    link |= link.T
    np.fill_diagonal(link, False)
    return link


def _merged(piece_px: list, piece_rays: list, options: CurvedSegmentOptions) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arcs (pixels (n, 2), rays (n, 3)) of pieces merged along common circles (:func:`_merge_links`); a
    connected group whose common circle does not fit 90 % of its rays within ``inlier_deg`` is split into groups
    grown from its longest piece: a piece joins when 90 % of its rays fit the group's circle, refitted."""
    if not piece_rays:
        return []
    gap = np.radians(options.split_gap_deg)
    normals, first, last, arc, _, _ = _describe(np.array([fit_great_circle(r) for r in piece_rays]), piece_rays, gap)
    link = _merge_links(normals, first, last, arc, options.merge_angle_deg, options.merge_gap_deg)
    labels = connected_components(csr_matrix(link), directed=False)[1]
    sin_tol = np.sin(np.radians(options.inlier_deg))
    out = []
    for lab in np.unique(labels):
        members = np.flatnonzero(labels == lab)
        rays = np.concatenate([piece_rays[k] for k in members]) if len(members) > 1 else None
        if rays is None or np.mean(np.abs(rays @ fit_great_circle(rays)) < sin_tol) >= 0.9:
            groups = [list(members)]
        else:                                 # the common circle does not fit: grow groups from the longest piece
            groups, left = [], sorted(members, key=lambda k: -len(piece_rays[k]))
            while left:
                group, n = [left[0]], fit_great_circle(piece_rays[left[0]])
                for k in left[1:]:
                    if np.mean(np.abs(piece_rays[k] @ n) < sin_tol) >= 0.9:
                        group.append(k)
                        n = fit_great_circle(np.concatenate([piece_rays[m] for m in group]))
                left = [k for k in left if k not in group]
                groups.append(group)
        for g in groups:
            p, r = np.concatenate([piece_px[k] for k in g]), np.concatenate([piece_rays[k] for k in g])
            if len(g) > 1:                    # grown arcs overlap: one pixel once
                p, keep = _unique_pixels(p)
                r = r[keep]
            out.append((p, r))
    return out


def _unique_pixels(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(pixels, axis=0, return_index=True)`` of whole-pixel coordinates (n, 2) (x, y >= 0, below 2^20):
    the distinct rows in (x, y) order and the index of each one's first occurrence, through one number per pixel
    (x 2^20 + y, exact in float64) instead of the rows' structured sort."""
    key = pixels[:, 0] * float(1 << 20) + pixels[:, 1]
    _, first = np.unique(key, return_index=True)
    return pixels[first], first


def _distinct(arcs: list[tuple[np.ndarray, np.ndarray]], shape: tuple[int, int],
              max_shared: float = 0.5) -> list[tuple[np.ndarray, np.ndarray]]:
    """The arcs (pixels (n, 2), rays (n, 3)), longest first, without those more than ``max_shared`` of whose
    pixels a longer arc already holds (two pieces of one edge grown into the same arc)."""
    taken = np.zeros(shape, bool)
    out = []
    for p, r in sorted(arcs, key=lambda a: -len(a[0])):
        ij = p.astype(np.int64)
        if np.mean(taken[ij[:, 1], ij[:, 0]]) > max_shared:
            continue
        taken[ij[:, 1], ij[:, 0]] = True
        out.append((p, r))
    return out


@dataclass(frozen=True, eq=False)
class _EdgeRays:
    """Every edge pixel of an image on the sphere: pixels (N, 2), rays (N, 3), along (N, 3) the change of the ray
    over one pixel along the edge (perpendicular to the gradient) and along_len (N,) its length (rad), across
    (N,) the angle (rad) of one pixel across it."""

    pixels: np.ndarray
    rays: np.ndarray
    along: np.ndarray
    along_len: np.ndarray
    across: np.ndarray


def _edge_rays(edges: EdgeMap, camera: Camera) -> _EdgeRays:
    ys, xs = np.nonzero(edges.edges)
    px = np.stack([xs, ys], axis=1).astype(float)
    g = edges.gradient[ys, xs].astype(float)
    tangent = np.stack([-g[:, 1], g[:, 0]], axis=1)
    q = camera.pixels_to_rays(px)
    along = camera.pixels_to_rays(px + tangent) - q
    across = np.linalg.norm(camera.pixels_to_rays(px + g) - q, axis=1)
    ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(along), axis=1) & np.isfinite(across) \
        & (np.linalg.norm(along, axis=1) > 0)
    return _EdgeRays(px[ok], q[ok], along[ok], np.linalg.norm(along[ok], axis=1), across[ok])


def _grown(arcs: list[tuple[np.ndarray, np.ndarray]], pool: _EdgeRays, options: CurvedSegmentOptions,
           rounds: int = 2, chunk: int = 64) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arcs (pixels (n, 2), rays (n, 3)) grown along their great circles over the image's edge pixels ``pool``:
    those within ``grow_px`` pixels of the circle whose edge runs within ``grow_orientation_deg`` of it, taken
    outwards from the arc's ends while no gap along the circle exceeds ``grow_gap_px`` pixels (and those inside
    its extent), kept when 90 % of the pixels taken stay within ``grow_px`` of the refitted circle; the growth
    repeated ``rounds`` times. A line's edge broken by texture
    crossing it, a junction or a corner of a chequerboard joins again; the pixels of edges that cross it are
    not taken (their edge direction is across the circle)."""
    sin_turn = np.sin(np.radians(options.grow_orientation_deg))
    arcs = list(arcs)
    active = np.arange(len(arcs))
    for _ in range(rounds):
        if len(active) == 0:
            break
        normals = np.array([fit_great_circle(arcs[a][1]) for a in active])
        grew = []
        for c0 in range(0, len(active), chunk):
            n = normals[c0:c0 + chunk]
            pix, which = np.nonzero(np.abs(pool.rays @ n.T) < options.grow_px * pool.across[:, None])
            along = np.abs(np.sum(pool.along[pix] * n[which], axis=1)) < sin_turn * pool.along_len[pix]
            pix, which = pix[along], which[along]
            order = np.argsort(which, kind="stable")
            pix, which = pix[order], which[order]
            bounds = np.searchsorted(which, np.arange(len(n) + 1))
            for w in range(len(n)):
                idx = pix[bounds[w]:bounds[w + 1]]
                a = int(active[c0 + w])
                if len(idx) == 0:
                    continue
                pixels, rays = arcs[a]
                start = rays.mean(axis=0)
                phi_arc, phi = np.split(great_circle_angles(n[w], np.concatenate([rays, pool.rays[idx]]), start),
                                        [len(rays)])
                gap = options.grow_gap_px * pool.along_len[idx]
                lo, hi = phi_arc.min(), phi_arc.max()
                take = (phi >= lo) & (phi <= hi)
                for side, end in ((1.0, hi), (-1.0, lo)):     # outwards from each end to the first gap too wide
                    out = np.flatnonzero(side * phi > side * end)
                    out = out[np.argsort(side * phi[out])]
                    wide = np.abs(np.diff(np.concatenate([[end], phi[out]]))) > gap[out]
                    take[out[:int(np.argmax(wide)) if wide.any() else len(out)]] = True
                new_px, first = _unique_pixels(np.concatenate([pixels, pool.pixels[idx[take]]]))
                new_rays = np.concatenate([rays, pool.rays[idx[take]]])[first]
                added = idx[take]
                if len(new_px) > len(pixels) and np.mean(np.abs(pool.rays[added] @ fit_great_circle(new_rays))
                                                          < options.grow_px * pool.across[added]) >= 0.9:
                    arcs[a] = (new_px, new_rays)
                    grew.append(a)
        active = np.array(grew, np.int64)
    return arcs


def detect_great_circles(image: np.ndarray, camera: Camera,
                         options: CurvedSegmentOptions = CurvedSegmentOptions(),
                         edges: EdgeMap | None = None) -> GreatCircleArcs:
    """Great-circle arcs (images of straight 3D lines) in an image of a calibrated central camera.

    Chains' pieces merged along common circles, then (``grow_px`` > 0) grown along their circles over all the
    image's edge pixels (:func:`_grown`), merged again and an arc most of whose pixels a longer one holds
    dropped; the arcs' pixels then moved to the gradient's maximum across the edge (:meth:`EdgeMap.subpixel`)
    and their circles refitted. Arcs covering less than ``min_arc_deg`` are dropped;
    arcs are sorted by decreasing covered span. ``edges``: the image's :func:`edge_map` with ``options`` when the
    caller already holds it (None: computed here).
    """
    rng = np.random.default_rng(options.seed)
    edges = edge_map(image, camera.view_field, options) if edges is None else edges
    chains = _chains(edges.edges, options.min_chain_px)
    gap = np.radians(options.split_gap_deg)
    piece_px, piece_rays = [], []
    if not chains:
        chain_rays = []
    else:
        all_rays = camera.pixels_to_rays(np.concatenate(chains))
        chain_rays = np.split(all_rays, np.cumsum([len(c) for c in chains])[:-1])
    for px, rays in zip(chains, chain_rays):
        for idx in fit_chain(rays, options, rng):
            piece_px.append(px[idx])
            piece_rays.append(rays[idx])
    arcs = _merged(piece_px, piece_rays, options)
    if arcs and options.grow_px > 0:
        pool = _edge_rays(edges, camera)
        arcs = _grown(arcs, pool, options)
        arcs = _distinct(_merged([a[0] for a in arcs], [a[1] for a in arcs], options), edges.edges.shape)
    out = []
    if arcs:                                  # all arcs' pixels moved and back-projected in one call each
        sizes = np.cumsum([len(p) for p, _ in arcs])[:-1]
        moved = edges.subpixel(np.concatenate([p for p, _ in arcs]))
        arcs = list(zip(np.split(moved, sizes), np.split(camera.pixels_to_rays(moved), sizes)))
    kept = []
    for p, r in arcs:
        inside = np.all(np.isfinite(r), axis=1)
        if inside.sum() >= 2:
            kept.append((p[inside], r[inside]))
    if kept:
        normals, first, last, span, covered, rms = _describe(np.array([fit_great_circle(r) for _, r in kept]),
                                                              [r for _, r in kept], gap)
        out = [k for k in np.argsort(-covered, kind="stable") if covered[k] >= options.min_arc_deg]
    if not out:
        return GreatCircleArcs(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0),
                               np.zeros(0), [])
    return GreatCircleArcs(normals[out], first[out], last[out], span[out], covered[out], rms[out],
                           [kept[k][0] for k in out])


@dataclass(frozen=True)
class ConicOptions:
    """Conic-arc fitting options (validated); chains come from :func:`edge_chains` with ``chains``."""

    chains: CurvedSegmentOptions = CurvedSegmentOptions()
    inlier_px: float = 0.8
    min_pixels: int = 40
    hypotheses: int = 64
    max_arcs_per_chain: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.inlier_px <= 0:
            raise InputError(f"inlier_px must be > 0, got {self.inlier_px}")
        if self.min_pixels < 6 or self.hypotheses < 1 or self.max_arcs_per_chain < 1:
            raise InputError("min_pixels must be >= 6, hypotheses and max_arcs_per_chain >= 1")


@dataclass
class ConicArcs:
    """K conic arcs: conics (K, 3, 3) symmetric, unit Frobenius norm, x^T C x = 0 for pixels
    x = (u, v, 1); rms_px (K,) RMS Sampson distance of the arc's pixels; pixels: K arrays (n_k, 2)."""

    conics: np.ndarray
    rms_px: np.ndarray
    pixels: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.conics)


def _normaliser(pixels: np.ndarray) -> np.ndarray:
    """Similarity T (3, 3) moving the pixels' centroid to 0 and their RMS radius to sqrt(2)."""
    c = pixels.mean(axis=0)
    s = np.sqrt(2.0) / max(np.sqrt(np.mean(np.sum((pixels - c) ** 2, axis=1))), 1e-12)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _design(xy: np.ndarray) -> np.ndarray:
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)


def _conic_matrix(c: np.ndarray) -> np.ndarray:
    """(..., 6) coefficients [a, b, c, d, e, f] of a x^2 + b xy + c y^2 + d x + e y + f -> (..., 3, 3)."""
    a, b, cc, d, e, f = np.moveaxis(c, -1, 0)
    return np.stack([np.stack([a, b / 2, d / 2], -1), np.stack([b / 2, cc, e / 2], -1),
                     np.stack([d / 2, e / 2, f], -1)], axis=-2)


def fit_conic(pixels: np.ndarray) -> np.ndarray:
    """Least-squares conic (3, 3) through pixels (n, 2), n >= 5 (algebraic distance after Hartley
    normalisation, then mapped back: C = T^T C' T), unit Frobenius norm."""
    T = _normaliser(pixels)
    q = pixels @ T[:2, :2].T + T[:2, 2]
    coeffs = np.linalg.svd(_design(q), full_matrices=False)[2][-1]
    C = T.T @ _conic_matrix(coeffs) @ T
    return C / np.linalg.norm(C)


def conic_distance(conics: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Sampson distance (n, K) in pixels of pixels (n, 2) from conics (K, 3, 3):
    |x^T C x| / (2 |(C x)_{1,2}|)."""
    C = np.asarray(conics, float).reshape(-1, 3, 3)
    x = np.concatenate([pixels, np.ones((len(pixels), 1))], axis=1)
    Cx = np.einsum("kij,nj->nki", C, x)  # (n, K, 3)
    alg = np.einsum("ni,nki->nk", x, Cx)
    grad = 2.0 * np.linalg.norm(Cx[..., :2], axis=2)
    return np.abs(alg) / np.maximum(grad, 1e-12)


def _largest_run(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mask (n,) of the largest group of the pixels (n, 2) selected by ``mask``, pixels up to 2 px
    apart counting as connected (a few pixels of a chain may miss the inlier bound)."""
    if not mask.any():
        return mask
    ij = np.rint(pixels[mask]).astype(int)
    ij -= ij.min(axis=0) - 2
    grid = np.zeros(ij.max(axis=0)[::-1] + 3, np.uint8)
    grid[ij[:, 1], ij[:, 0]] = 1
    grid = cv2.dilate(grid, np.ones((3, 3), np.uint8))
    labels = cv2.connectedComponents(grid, connectivity=8)[1][ij[:, 1], ij[:, 0]]
    out = np.zeros_like(mask)
    out[np.flatnonzero(mask)] = labels == np.bincount(labels).argmax()
    return out


def detect_conic_arcs(image: np.ndarray, view_field: ViewField, options: ConicOptions = ConicOptions()) -> ConicArcs:
    """Conic arcs in an uncalibrated image: per edge chain, RANSAC conics (five-pixel samples, inliers
    within ``inlier_px`` Sampson distance), refitted; arcs of at least ``min_pixels`` pixels, longest first."""
    rng = np.random.default_rng(options.seed)
    found = []
    for px in edge_chains(image, view_field, options.chains):
        remaining = px
        for _ in range(options.max_arcs_per_chain):
            if len(remaining) < options.min_pixels:
                break
            T = _normaliser(remaining)
            q = remaining @ T[:2, :2].T + T[:2, 2]
            sample = np.stack([rng.choice(len(q), 5, replace=False) for _ in range(options.hypotheses)])
            coeffs = np.linalg.svd(_design(q[sample]))[2][:, -1]  # (H, 6): the conic through 5 pixels
            conics = np.einsum("ji,hjk,kl->hil", T, _conic_matrix(coeffs), T)
            support = np.sum(conic_distance(conics, remaining) < options.inlier_px, axis=0)
            inl = conic_distance(conics[np.argmax(support)], remaining)[:, 0] < options.inlier_px
            if inl.sum() < options.min_pixels:
                break
            inl = _largest_run(remaining, inl)  # one connected piece: a conic can bend onto a second curve
            C = fit_conic(remaining[inl])
            d = conic_distance(C, remaining)[:, 0]
            inl = _largest_run(remaining, d < options.inlier_px)
            if inl.sum() < options.min_pixels:
                break
            found.append((C, float(np.sqrt(np.mean(d[inl] ** 2))), remaining[inl]))
            remaining = remaining[~inl]
    found.sort(key=lambda f: -len(f[2]))
    if not found:
        return ConicArcs(np.zeros((0, 3, 3)), np.zeros(0), [])
    return ConicArcs(np.array([f[0] for f in found]), np.array([f[1] for f in found]), [f[2] for f in found])

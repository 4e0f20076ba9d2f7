"""Automatic detection of the view-field ellipse in a fish-eye or catadioptric image.

Mičušík–Pajdla §3.2 need the view-field ellipse (Fig. 6b) to precalibrate the image (eq. 4). The
detection works on radial intensity profiles:

1. Coarse stage on a copy downscaled to at most ``coarse_max_side`` px (bounded memory for any input
   size): the radial derivative of the Gaussian-smoothed image is sampled along ``n_rays`` rays from a
   centre guess (first the image centre, then the first pass's result); its strongest local extrema
   per ray, localised to sub-pixel by parabolic interpolation, are the edge candidates. Only samples
   inside the image and at least ``border_margin_px`` away from its border are used, so a circle clipped
   by the sensor edge contributes just its visible arcs.
2. Sequential RANSAC extracts concentric-ish circles (3-point samples from well separated rays, support
   counted in distinct rays with one edge polarity), each refined to an ellipse (``fit_ellipse``).
3. Choice of the boundary among the candidates (``prefer``): "auto" takes the outermost candidate whose
   support is close to the best one, then moves inwards across a dark ring (a mirror mount: the view
   field ends at the ring's inner edge); "outermost", "innermost" or the candidate closest to
   ``radius_hint``.
4. Refinement at full resolution: short profiles across the chosen ellipse (averaged over three
   parallel lines) give one sub-pixel edge per ray with the chosen polarity; an iteratively trimmed
   orthogonal-distance ellipse fit gives the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER
from core.viewfield.fit import ellipse_distances, fit_circle, fit_ellipse
from core.viewfield.precalibration import ViewField

_PREFER = ("auto", "outermost", "innermost")


@dataclass(frozen=True)
class DetectOptions:
    """Options of :func:`detect_view_field` (lengths in full-resolution pixels unless noted)."""

    prefer: str = "auto"                 #: "auto", "outermost" or "innermost" boundary candidate
    radius_hint: float | None = None     #: nominal radius (px): take the candidate closest to it
    radius_hint_tolerance: float = 0.2   #: relative distance to the hint still accepted
    border_margin_px: float = 3.0        #: edge points closer than this to the image border are unused
    coarse_max_side: int = 800           #: longest side of the downscaled copy for the coarse stage
    n_rays: int = 360                    #: rays of the coarse stage
    n_refine_rays: int = 720             #: rays of the full-resolution refinement
    edges_per_ray: int = 8               #: edge candidates kept per ray (half strongest, half outermost)
    min_radius_fraction: float = 0.25    #: candidates smaller than this x half the shorter side are ignored
    min_support: float = 0.15            #: minimal fraction of all rays supporting a candidate
    ransac_iterations: int = 6000
    shape: str = "auto"                  #: "ellipse", "circle", or "auto" (the ellipse if clearly better)
    max_axis_ratio: float = 1.25         #: a / b of acceptable view-field ellipses
    centre_slack: float = 0.0            #: the centre may lie this fraction of the image size outside it
    inlier_tolerance: float = 1.5        #: coarse-stage inlier distance (coarse px) ...
    relative_tolerance: float = 0.008    #: ... or this fraction of the radius if larger (soft rims)
    max_candidates: int = 6
    refine: bool = True                  #: refine at full resolution
    edge_sigma_px: float = 1.0           #: profile smoothing of the refinement (at least 0.5 coarse px)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.shape not in ("auto", "ellipse", "circle"):
            raise InputError(f"DetectOptions.shape must be 'auto', 'ellipse' or 'circle', got {self.shape!r}")
        if self.prefer not in _PREFER:
            raise InputError(f"DetectOptions.prefer must be one of {_PREFER}, got {self.prefer!r}")
        if self.radius_hint is not None and not (isinstance(self.radius_hint, (int, float))
                                                 and math.isfinite(self.radius_hint) and self.radius_hint > 0):
            raise InputError(f"DetectOptions.radius_hint must be a positive number, got {self.radius_hint!r}")
        checks = (("radius_hint_tolerance", self.radius_hint_tolerance, 0.0, 1.0),
                  ("border_margin_px", self.border_margin_px, 0.0, math.inf),
                  ("min_radius_fraction", self.min_radius_fraction, 0.0, 10.0),
                  ("min_support", self.min_support, 0.0, 1.0),
                  ("inlier_tolerance", self.inlier_tolerance, 0.0, math.inf),
                  ("relative_tolerance", self.relative_tolerance, 0.0, 0.1),
                  ("edge_sigma_px", self.edge_sigma_px, 0.3, 50.0),
                  ("max_axis_ratio", self.max_axis_ratio, 1.0, 10.0),
                  ("centre_slack", self.centre_slack, 0.0, 10.0))
        for name, v, lo, hi in checks:
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"DetectOptions.{name} must lie in [{lo}, {hi}], got {v!r}")
        if self.inlier_tolerance <= 0 or self.radius_hint_tolerance <= 0:
            raise InputError("DetectOptions tolerances must be positive")
        for name, v, lo in (("coarse_max_side", self.coarse_max_side, 64), ("n_rays", self.n_rays, 36),
                            ("n_refine_rays", self.n_refine_rays, 36), ("edges_per_ray", self.edges_per_ray, 1),
                            ("ransac_iterations", self.ransac_iterations, 10),
                            ("max_candidates", self.max_candidates, 1), ("seed", self.seed, 0)):
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise InputError(f"DetectOptions.{name} must be an integer >= {lo}, got {v!r}")


@dataclass(frozen=True)
class DetectionResult:
    """The detected view field and how it was found.

    boundary_points (N, 2): full-resolution edge points of the final fit (pixels);
    inlier_fraction: fraction of the rays whose boundary crossing is visible that gave an inlier edge;
    coverage: fraction of the boundary (by angle) that lies inside the image;
    confidence in [0, 1]: inlier_fraction x min(1, coverage / 0.5) x min(1, 1 px / rms_px);
    candidates: every boundary candidate of the coarse stage (full-resolution pixels), largest first.
    """

    view_field: ViewField
    boundary_points: np.ndarray
    inlier_fraction: float
    coverage: float
    rms_px: float
    confidence: float
    method: str
    messages: tuple[str, ...] = ()
    candidates: tuple[ViewField, ...] = field(default_factory=tuple)


#: below this confidence a detection is doubtful. Measured: the real fish-eye and catadioptric images of
#: the shared real images (docs/viewfield/) score 0.42-0.95; cut-outs of their interiors (no boundary in view) score 0.10-0.24
LOW_CONFIDENCE = 0.3


def low_confidence_warning(result: DetectionResult, what: str) -> str | None:
    """A warning naming ``what`` (e.g. "image 1") when ``result`` is doubtful (:data:`LOW_CONFIDENCE`)."""
    if result.confidence >= LOW_CONFIDENCE:
        return None
    vf = result.view_field
    return (f"the view field of {what} was found with low confidence ({result.confidence:.2f} < {LOW_CONFIDENCE}: "
            f"centre ({vf.center[0]:.0f}, {vf.center[1]:.0f}), radius {vf.r_max:.0f} px): the image may not show "
            f"the circular boundary of a fish-eye or mirror view; check it in the app's View field step")


# -- image handling ------------------------------------------------------------------------
def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise InputError(f"the image must have shape (H, W) or (H, W, 3), got {img.shape}")
    if img.shape[0] < 16 or img.shape[1] < 16:
        raise InputError(f"the image is too small for a view-field detection: {img.shape[:2]}")
    if max(img.shape[:2]) >= 32767:
        raise InputError(f"the image is too large (OpenCV limit 32767 px per side): {img.shape[:2]}")
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise InputError(f"the image must be uint8, uint16 or float, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img


def _to_grey(img: np.ndarray) -> np.ndarray:
    """(H, W[, 3]) -> (H, W) float32 (BGR luminance weights)."""
    if img.ndim == 3:
        w = np.array([0.114, 0.587, 0.299], dtype=np.float32)
        return (img.astype(np.float32) @ w).astype(np.float32)
    return img.astype(np.float32)


def _sample(img: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear samples of img at (xs, ys) (any equal shapes) as grey float32 of that shape."""
    shape = xs.shape
    n = xs.size
    cols = 4096  # cv2.remap needs maps narrower than 32767
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n], my[:n] = xs.reshape(-1), ys.reshape(-1)
    out = cv2.remap(img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    out = out.reshape(rows * cols, -1)[:n].astype(np.float32)
    grey = out @ np.array([0.114, 0.587, 0.299], np.float32) if out.shape[1] == 3 else out[:, 0]
    return grey.reshape(shape)


def _in_image(x, y, w, h, margin):
    return (x >= margin) & (x <= w - 1 - margin) & (y >= margin) & (y <= h - 1 - margin)


def _coverage(vf: ViewField, w: int, h: int, margin: float, n: int = 720) -> float:
    b = vf.boundary(n)
    return float(np.mean(_in_image(b[:, 0], b[:, 1], w, h, margin)))


# -- coarse stage: edge candidates along rays --------------------------------------------------
@dataclass
class _Edges:
    pts: np.ndarray        # (R, K, 2) coarse px, NaN where absent
    sign: np.ndarray       # (R, K) +1 brighter outwards, -1 darker outwards, 0 absent
    strength: np.ndarray   # (R, K)
    weight: np.ndarray     # (R, K) sampling weight: sqrt(strength), doubled for the two outermost edges


def _ray_edges(grey: np.ndarray, centre: np.ndarray, opts: DetectOptions, margin: float) -> _Edges:
    h, w = grey.shape
    blur = cv2.GaussianBlur(grey, (0, 0), 1.2)
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    n = opts.n_rays
    ang = np.arange(n) * (2 * np.pi / n)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    length = int(np.ceil(np.max(np.linalg.norm(corners - centre, axis=1)))) + 1
    s = np.arange(length, dtype=float)
    xs = centre[0] + dirs[:, :1] * s[None, :]
    ys = centre[1] + dirs[:, 1:] * s[None, :]
    valid = _in_image(xs, ys, w, h, margin)
    gr = (_sample(gx, xs, ys) * dirs[:, :1] + _sample(gy, xs, ys) * dirs[:, 1:]).astype(float)
    gr[~valid] = 0.0
    a = np.abs(gr)
    noise = 1.4826 * np.median(a[valid]) + 1e-9 * (np.max(a) + 1e-12)
    thresh = max(4.0 * noise, 0.02 * float(np.percentile(a[valid], 99.5)))
    peak = np.zeros_like(valid)
    peak[:, 1:-1] = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] > a[:, 2:]) & (a[:, 1:-1] > thresh)
    peak &= valid
    peak[:, 1:-1] &= valid[:, :-2] & valid[:, 2:]
    k = opts.edges_per_ray
    # keep the strongest and the outermost peaks: a soft, vignetted boundary can be weaker than the
    # texture inside, but it is (one of) the outermost edges along the ray
    score = np.where(peak, a, -1.0)
    strong = np.argsort(-score, axis=1)[:, : (k + 1) // 2]
    outer_key = np.where(peak, np.arange(length)[None, :], -1)
    outer = np.argsort(-outer_key, axis=1)[:, : k - (k + 1) // 2]
    idx = np.concatenate([strong, outer], axis=1)
    idx = np.sort(idx, axis=1)
    dup = np.zeros(idx.shape, bool)
    dup[:, 1:] = idx[:, 1:] == idx[:, :-1]
    rows = np.arange(n)[:, None]
    score_k = np.where(dup, -1.0, score[rows, idx])
    outer_rank = np.argsort(np.argsort(-np.where(score_k > 0, idx, -1), axis=1), axis=1)
    ok = score_k > 0
    i0 = np.clip(idx, 1, length - 2)
    am, a0, ap = a[rows, i0 - 1], a[rows, i0], a[rows, i0 + 1]
    den = am - 2 * a0 + ap
    off = np.where(np.abs(den) > 1e-12, 0.5 * (am - ap) / np.where(den == 0, 1, den), 0.0)
    rad = i0 + np.clip(off, -0.5, 0.5)
    pts = centre[None, None, :] + rad[..., None] * dirs[:, None, :]
    pts[~ok] = np.nan
    sign = np.where(ok, np.sign(gr[rows, i0]), 0).astype(int)
    weight = np.where(ok, np.sqrt(a0) * np.where(outer_rank < 2, 2.0, 1.0), 0.0)
    return _Edges(pts, sign, np.where(ok, a0, 0.0), weight)


@dataclass
class _Candidate:
    vf: ViewField
    sign: int
    support: float           # fraction of all rays with an inlier edge
    mask: np.ndarray         # (R, K) inlier edges
    score: float             # support / max(coverage, 0.6): completeness of the visible part


def _circle_from_3(p1, p2, p3):
    """Circles (H,) through three points (H, 2) each -> centres (H, 2), radii (H,) (NaN if collinear)."""
    ax, ay = p1[:, 0], p1[:, 1]
    bx, by = p2[:, 0], p2[:, 1]
    cx, cy = p3[:, 0], p3[:, 1]
    d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
    r = np.hypot(ax - ux, ay - uy)
    bad = np.abs(d) < 1e-9
    ux[bad] = uy[bad] = r[bad] = np.nan
    return np.stack([ux, uy], axis=1), r


def _support(vf_or_circle, edges: _Edges, sign: int, tol: float, available: np.ndarray):
    if isinstance(vf_or_circle, ViewField):
        flat = edges.pts.reshape(-1, 2)
        good = np.isfinite(flat[:, 0])
        d = np.full(len(flat), np.inf)
        d[good] = np.abs(ellipse_distances(vf_or_circle, flat[good]))
        d = d.reshape(edges.sign.shape)
    else:
        c, r = vf_or_circle
        d = np.abs(np.hypot(edges.pts[..., 0] - c[0], edges.pts[..., 1] - c[1]) - r)
    with np.errstate(invalid="ignore"):
        mask = (d < tol) & (edges.sign == sign) & available
    return mask


def _centre_ok(c: np.ndarray, image_size: tuple[int, int], opts: DetectOptions) -> np.ndarray:
    """Mask (H,) of centres (H, 2) inside the image enlarged by centre_slack x its size on each side."""
    w, h = image_size
    sx, sy = opts.centre_slack * w, opts.centre_slack * h
    with np.errstate(invalid="ignore"):
        return (c[:, 0] >= -sx) & (c[:, 0] <= w - 1 + sx) & (c[:, 1] >= -sy) & (c[:, 1] <= h - 1 + sy)


def _ray_scores(edges: _Edges, available: np.ndarray, rays: np.ndarray, c: np.ndarray, r: np.ndarray,
                sg: np.ndarray, tol: float) -> np.ndarray:
    """Number of the given rays (M,) with an available edge of sign sg within tol of each circle (H,).

    The circles of each sign are scored on the available edges of that sign alone (the others can never count),
    512 circles at a time."""
    out = np.zeros(len(r), int)
    for sign in (-1, 1):
        circles = np.flatnonzero(sg == sign)
        usable = (edges.sign[rays] == sign) & available[rays]          # (M, K)
        ray_of, edge_of = np.nonzero(usable)                            # ray-major: each ray's edges together
        if len(circles) == 0 or len(ray_of) == 0:
            continue
        pts = edges.pts[rays[ray_of], edge_of].astype(np.float32)      # (P, 2)
        ray_starts = np.flatnonzero(np.r_[True, ray_of[1:] != ray_of[:-1]])
        for start in range(0, len(circles), 512):
            h = circles[start:start + 512]
            cc, rr = c[h].astype(np.float32), r[h].astype(np.float32)
            tt = np.maximum(tol[0], tol[1] * rr)
            d = np.abs(np.hypot(pts[None, :, 0] - cc[:, :1], pts[None, :, 1] - cc[:, 1:]) - rr[:, None])
            near = (d < tt[:, None]).view(np.uint8)                    # (h, P)
            out[h] = (np.maximum.reduceat(near, ray_starts, axis=1) > 0).sum(axis=1)
    return out


def _extract_candidates(edges: _Edges, r_min: float, r_max: float, image_size: tuple[int, int],
                        opts: DetectOptions, rng: np.random.Generator, seeds=()) -> list[_Candidate]:
    n, k = edges.sign.shape
    available = edges.sign != 0
    tol = (opts.inlier_tolerance, opts.relative_tolerance)
    cands: list[_Candidate] = []
    for _ in range(opts.max_candidates):
        ray_ok = np.flatnonzero(available.any(axis=1))
        if len(ray_ok) < 3:
            break
        hyp = opts.ransac_iterations
        # three rays with well separated angles, one available edge on each
        r0 = rng.integers(0, n, hyp)
        r1 = (r0 + rng.integers(n // 6, n // 2, hyp)) % n
        r2 = (r1 + rng.integers(n // 6, n // 2, hyp)) % n
        rays = np.stack([r0, r1, r2], axis=1)
        counts = available.sum(axis=1)
        has = (counts[rays] > 0).all(axis=1)
        rays = rays[has]
        if len(rays) == 0:
            break
        # pick an available edge on each sampled ray with probability proportional to its strength
        cum = np.cumsum(np.where(available, edges.weight, 0.0), axis=1)  # (R, K)
        u = rng.random(rays.shape) * cum[rays, -1]
        kk = np.minimum((cum[rays] <= u[..., None]).sum(axis=2), k - 1)
        pts = edges.pts[rays, kk]                       # (H, 3, 2)
        sg = edges.sign[rays, kk]
        same = (sg[:, 0] == sg[:, 1]) & (sg[:, 1] == sg[:, 2])
        c, r = _circle_from_3(pts[:, 0], pts[:, 1], pts[:, 2])
        good = same & np.isfinite(r) & (r >= r_min) & (r <= r_max) & _centre_ok(c, image_size, opts)
        c, r, sg = c[good], r[good], sg[good, 0]
        if seeds:
            c = np.concatenate([c, np.array([sd[0] for sd in seeds], float).reshape(-1, 2)])
            r = np.concatenate([r, np.array([sd[1] for sd in seeds], float)])
            sg = np.concatenate([sg, np.array([sd[2] for sd in seeds], int)])
        if len(r) == 0:
            break
        # preemptive scoring: all hypotheses on a quarter of the rays, the best 64 on all rays
        sub = rng.choice(n, size=max(8, n // 4), replace=False)
        score_sub = _ray_scores(edges, available, sub, c, r, sg, tol)
        top = np.argsort(-score_sub)[:64]
        score = _ray_scores(edges, available, np.arange(n), c[top], r[top], sg[top], tol)
        best, best_score = int(top[np.argmax(score)]), int(np.max(score))
        if best < 0 or best_score < max(5, opts.min_support * n):
            break
        tol_px = max(tol[0], tol[1] * r[best])
        seeds = [sd for sd in seeds if abs(sd[1] - r[best]) > 3 * tol_px]
        sign = int(sg[best])
        model = (c[best], r[best])
        mask = _support(model, edges, sign, tol_px, available)
        vf = None
        for _it in range(3):
            pts_in = _one_per_ray(edges, mask)
            if len(pts_in) < 6:
                break
            try:
                vf = fit_ellipse(pts_in, max_relative_rms=None)
            except InputError:
                vf = None
                break
            if not (r_min <= vf.semi_axes[1] and vf.semi_axes[0] <= r_max
                    and vf.semi_axes[0] <= opts.max_axis_ratio * vf.semi_axes[1]
                    and _centre_ok(np.array([vf.center]), image_size, opts)[0]):
                vf = None
                break
            fitted_mask, mask = mask, _support(vf, edges, sign, tol_px, available)
            if np.array_equal(mask, fitted_mask):   # the same edges again: the same fit, a fixed point
                break
        available &= ~_support(model, edges, sign, 2 * tol_px, available)
        if vf is None:
            continue
        available &= ~mask
        cands.append(_make_candidate(vf, sign, mask, image_size, opts))
    return _merge_duplicates(cands, edges, image_size, opts)


def _make_candidate(vf: ViewField, sign: int, mask: np.ndarray, image_size, opts: DetectOptions) -> _Candidate:
    support = float(mask.any(axis=1).mean())
    cov = _coverage(vf, image_size[0], image_size[1], 2.0, 360)
    return _Candidate(vf, sign, support, mask, support / max(cov, 0.6))


def _merge_duplicates(cands: list[_Candidate], edges: _Edges, image_size, opts: DetectOptions) -> list[_Candidate]:
    """Merge candidates of one sign that describe the same boundary (a soft rim split in two)."""
    out: list[_Candidate] = []
    for c in sorted(cands, key=lambda c: -c.support):
        for i, o in enumerate(out):
            close = 0.03 * o.vf.r_max
            if (o.sign == c.sign and abs(o.vf.r_max - c.vf.r_max) < close
                    and np.hypot(*np.subtract(o.vf.center, c.vf.center)) < close):
                mask = o.mask | c.mask
                try:
                    vf = fit_ellipse(_one_per_ray(edges, mask), max_relative_rms=None)
                except InputError:
                    break
                out[i] = _make_candidate(vf, o.sign, mask, image_size, opts)
                break
        else:
            out.append(c)
    return out


def _one_per_ray(edges: _Edges, mask: np.ndarray) -> np.ndarray:
    """The strongest masked edge of each ray (M, 2)."""
    s = np.where(mask, edges.strength, -1.0)
    j = np.argmax(s, axis=1)
    rows = np.flatnonzero(s[np.arange(len(j)), j] > 0)
    return edges.pts[rows, j[rows]]


def _band_mean(grey: np.ndarray, vf: ViewField, r0: float, r1: float, n: int = 180) -> float:
    """Mean grey level between precalibrated radii r0 < r1 of vf's frame (sampled, coarse image)."""
    h, w = grey.shape
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = np.linspace(r0, r1, 5)
    u = np.stack([np.cos(t)[:, None] * rr[None, :], np.sin(t)[:, None] * rr[None, :]], axis=-1).reshape(-1, 2)
    p = vf.from_precalibrated(u)
    ok = _in_image(p[:, 0], p[:, 1], w, h, 1.0)
    if ok.sum() < 10:
        return float("nan")
    return float(np.mean(_sample(grey, p[ok, 0], p[ok, 1])))


def _crosses(a: ViewField, b: ViewField, margin: float = 3.0) -> bool:
    """True when ellipse a runs both clearly inside and clearly outside ellipse b."""
    d = ellipse_distances(b, a.boundary(180))
    return bool(np.mean(d < -margin) > 0.05 and np.mean(d > margin) > 0.05)


def _choose(cands: list[_Candidate], grey: np.ndarray, opts: DetectOptions, scale: float,
            messages: list[str]) -> tuple[_Candidate, str]:
    by_size = sorted(cands, key=lambda c: -c.vf.semi_axes[0])
    if opts.radius_hint is not None:
        hint = opts.radius_hint * scale
        best = min(by_size, key=lambda c: abs(c.vf.r_max - hint))
        if abs(best.vf.r_max - hint) > opts.radius_hint_tolerance * hint:
            raise EstimationError(f"no view-field boundary within {100 * opts.radius_hint_tolerance:.0f}% "
                                  f"of the radius hint {opts.radius_hint:g} px")
        return best, "radius hint"
    top = max(c.score for c in by_size)
    strong = [c for c in by_size if c.score >= 0.6 * top]
    # a candidate crossing a better supported one mixes different edges: drop it
    strong = [c for c in strong if not any(o.score > c.score and _crosses(c.vf, o.vf) for o in strong)]
    if opts.prefer == "outermost":
        return strong[0], "outermost edge"
    if opts.prefer == "innermost":
        return strong[-1], "innermost edge"
    chosen, how = strong[0], "outermost strong edge"
    # A dark ring (mirror mount) just inside the outermost boundary: the view field is its inner edge.
    for inner in by_size:
        r_out, r_in = chosen.vf.r_max, inner.vf.r_max
        if not (0.7 * r_out < r_in < r_out - 3) or inner.score < 0.25 * top:
            continue
        if np.hypot(*np.subtract(inner.vf.center, chosen.vf.center)) > 0.05 * r_out:
            continue
        gap = r_out - r_in
        ring = _band_mean(grey, inner.vf, r_in + 0.25 * gap, r_in + 0.75 * gap)
        inside = _band_mean(grey, inner.vf, r_in - min(0.1 * r_in, 2 * gap), r_in - 1.5)
        outside = _band_mean(grey, chosen.vf, r_out + 1.5, r_out + min(0.1 * r_out, 2 * gap))
        if np.isfinite(ring) and np.isfinite(inside) and np.isfinite(outside) and \
                ring < 0.5 * inside and ring < 0.5 * outside:
            messages.append(f"dark ring between radii {r_in / scale:.1f} and {r_out / scale:.1f} px: "
                            "the view field is its inner edge")
            chosen, how = inner, "inner edge of a dark ring"
            break
    return chosen, how


# -- full-resolution refinement ---------------------------------------------------------------
def _refine_full(img: np.ndarray, vf: ViewField, sign: int, scale: float, opts: DetectOptions):
    """One sub-pixel edge per ray across vf at full resolution: the extremum of the smoothed radial
    derivative with the given sign (0: either sign) -> points (n, 2), usable mask (n,), visible rays."""
    h, w = img.shape[:2]
    n = opts.n_refine_rays
    step = 0.5
    sigma = max(opts.edge_sigma_px, 0.5 / scale) / step       # profile smoothing, in samples
    # +-window around the coarse boundary (full-res px): its uncertainty plus the smoothing support
    half = 2.5 / scale + 4.0 + 3 * sigma * step
    s = np.arange(-half, half + step / 2, step)
    t = np.arange(n) * (2 * np.pi / n)
    base = vf.from_precalibrated(vf.r_max * np.stack([np.cos(t), np.sin(t)], axis=1))
    radial = base - np.asarray(vf.center)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    tang = np.stack([-radial[:, 1], radial[:, 0]], axis=1)
    prof = np.zeros((n, len(s)))
    offsets = (-1.0, 0.0, 1.0)
    for o in offsets:
        xs = base[:, :1] + radial[:, :1] * s[None, :] + o * tang[:, :1]
        ys = base[:, 1:] + radial[:, 1:] * s[None, :] + o * tang[:, 1:]
        prof += _sample(img, xs, ys)
    prof /= len(offsets)
    xs_all = base[:, :1] + radial[:, :1] * s[None, :]
    ys_all = base[:, 1:] + radial[:, 1:] * s[None, :]
    visible = _in_image(xs_all, ys_all, w, h, opts.border_margin_px + 1.0).all(axis=1)
    prof = gaussian_filter1d(prof, sigma, axis=1, mode="nearest")
    g = np.gradient(prof, axis=1) / step
    g = np.abs(g) if sign == 0 else g * sign
    guard = int(np.ceil(3 * sigma))
    # the outermost local maximum of at least half the window's maximum: beyond the view field the
    # image is flat (background, mount, wall), inside it content edges near the rim may be stronger
    valid = np.zeros(g.shape, bool)
    valid[:, guard:len(s) - guard] = True
    gmax = np.max(np.where(valid, g, -np.inf), axis=1)
    peak = np.zeros(g.shape, bool)
    peak[:, 1:-1] = (g[:, 1:-1] >= g[:, :-2]) & (g[:, 1:-1] >= g[:, 2:])
    peak &= valid & (g >= 0.5 * gmax[:, None])
    idx_all = np.arange(len(s))[None, :]
    j = np.where(peak.any(axis=1), np.where(peak, idx_all, -1).max(axis=1),
                 guard + np.argmax(g[:, guard:len(s) - guard], axis=1))
    rows = np.arange(n)
    g0 = g[rows, j]
    # sub-pixel position: centroid of the derivative above half its maximum, around the maximum. For a
    # blurred step this is the peak; for a wide linear ramp (soft, vignetted rims) it is the ramp's middle.
    idx = np.arange(len(s))[None, :]
    below = g < 0.5 * g0[:, None]
    left = np.where(below & (idx < j[:, None]), idx, -1).max(axis=1) + 1
    right = np.where(below & (idx > j[:, None]), idx, len(s)).min(axis=1) - 1
    inside = (idx >= left[:, None]) & (idx <= right[:, None])
    wgt = np.where(inside, g - 0.5 * g0[:, None], 0.0)
    wsum = wgt.sum(axis=1)
    pos = np.where(wsum > 0, (wgt * s[None, :]).sum(axis=1) / np.where(wsum > 0, wsum, 1.0), s[j])
    pts = base + radial * pos[:, None]
    strength = g0
    ok = visible & np.isfinite(strength) & (strength > 0)
    if ok.sum() >= 8:
        ok &= strength > 0.25 * np.median(strength[ok])
    return pts, ok, int(visible.sum())


def _ransac_circle_inliers(pts: np.ndarray, near: ViewField, tol: float, rng: np.random.Generator,
                           hypotheses: int = 400) -> np.ndarray:
    """Inlier mask (N,) of the circle through 3 of the points (N, 2) that most points lie within tol of,
    among circles within 5 % of ``near`` (centre and radius)."""
    n = len(pts)
    i = rng.integers(0, n, (hypotheses, 3))
    c, r = _circle_from_3(pts[i[:, 0]], pts[i[:, 1]], pts[i[:, 2]])
    with np.errstate(invalid="ignore"):
        good = (np.isfinite(r) & (np.abs(r - near.r_max) < 0.05 * near.r_max)
                & (np.hypot(c[:, 0] - near.center[0], c[:, 1] - near.center[1]) < 0.05 * near.r_max))
    c, r = c[good], r[good]
    if len(r) == 0:
        return np.ones(n, bool)
    d = np.abs(np.hypot(pts[None, :, 0] - c[:, :1], pts[None, :, 1] - c[:, 1:]) - r[:, None])
    best = int(np.argmax((d < tol).sum(axis=1)))
    keep = d[best] < tol
    return keep if keep.sum() >= 6 else np.ones(n, bool)


def _trimmed_fit(pts: np.ndarray, shape: str, coverage: float, messages: list[str],
                 seed: int = 0) -> tuple[ViewField, np.ndarray]:
    """Robust fit to edge points (N, 2) -> (view field, inlier mask): the inliers of a RANSAC circle
    (1.5 px), then an iteratively trimmed (3 MAD) orthogonal-distance fit.

    shape "auto" keeps the ellipse only when at least 80 % of the boundary is visible and the ellipse
    explains the points clearly better than a circle (RMS at most 0.8 x the circle's): on a clipped
    boundary the axis ratio is poorly determined (Mičušík–Pajdla §3.2: the ellipse is usually very
    close to a circle).
    """
    def fit(p):
        if shape == "circle":
            return fit_circle(p, max_relative_rms=None)
        try:
            return fit_ellipse(p, max_relative_rms=None)
        except InputError as exc:  # edge points on a hyperbola or parabola: no lens boundary, not bad input
            raise EstimationError(f"the boundary's edge points are no ellipse: {exc}") from exc

    first = fit_circle(pts, max_relative_rms=None)
    d = ellipse_distances(first, pts)
    noise = 1.4826 * np.median(np.abs(d - np.median(d)))
    keep = _ransac_circle_inliers(pts, first, tol=float(np.clip(2.5 * noise, 1.0, 4.0)),
                                  rng=np.random.default_rng(seed))
    vf = fit(pts[keep])
    for _ in range(5):
        d = ellipse_distances(vf, pts)
        med = np.median(d[keep])
        mad = 1.4826 * np.median(np.abs(d[keep] - med))
        new = np.abs(d - med) < max(3.0 * mad, 0.5)
        if new.sum() < 6 or np.array_equal(new, keep):
            break
        keep = new
        vf = fit(pts[keep])
    if shape == "auto":
        circle = fit_circle(pts[keep], max_relative_rms=None)
        rms_e = float(np.sqrt(np.mean(ellipse_distances(vf, pts[keep]) ** 2)))
        rms_c = float(np.sqrt(np.mean(ellipse_distances(circle, pts[keep]) ** 2)))
        if coverage < 0.8:
            messages.append(f"circle fitted: only {100 * coverage:.0f}% of the boundary is visible")
            vf = circle
        elif rms_e > 0.8 * rms_c:
            messages.append(f"circle kept: the ellipse (a/b = {vf.semi_axes[0] / vf.semi_axes[1]:.4f}) lowers "
                            f"the RMS only from {rms_c:.2f} to {rms_e:.2f} px")
            vf = circle
    return vf, keep


# -- the entry point -------------------------------------------------------------------------------
def detect_view_field(image, options: DetectOptions = DetectOptions(), reporter=NULL_REPORTER) -> DetectionResult:
    """Detect the view-field ellipse (the boundary of the image of a wide-angle lens or mirror).

    Parameters
    ----------
    image : ndarray (H, W) or (H, W, 3)
        Grey or BGR, uint8, uint16 or float.
    options : DetectOptions
    reporter : progress and cancellation (:mod:`core.jobs`)

    Returns
    -------
    DetectionResult
        ``view_field`` (:class:`~core.viewfield.precalibration.ViewField`: centre px, semi-axes px, angle
        deg), the boundary points (N, 2) px of the fit, its RMS (px) and a ``confidence`` in [0, 1].

    Raises InputError for an unusable image and EstimationError when no boundary is found.
    """
    img = _check_image(image)
    h, w = img.shape[:2]
    scale = min(1.0, options.coarse_max_side / max(h, w))
    if scale < 1.0:
        small = cv2.resize(img, (max(16, round(w * scale)), max(16, round(h * scale))),
                           interpolation=cv2.INTER_AREA)
    else:
        small = img
    grey = _to_grey(small)
    sh, sw = grey.shape
    scale_x, scale_y = sw / w, sh / h
    scale = 0.5 * (scale_x + scale_y)
    lo, hi = np.percentile(grey, [0.5, 99.5])
    if not hi > lo:
        raise EstimationError("no view-field boundary found: the image has no contrast")
    grey = ((grey - lo) / (hi - lo)).astype(np.float32)
    margin = max(1.0, (options.border_margin_px + 1.0) * scale)
    r_min = options.min_radius_fraction * 0.5 * min(sh, sw)
    r_max = float(np.hypot(sh, sw))
    rng = np.random.default_rng(options.seed)
    messages: list[str] = []

    centre = np.array([(sw - 1) / 2.0, (sh - 1) / 2.0])
    chosen = None
    cands: list[_Candidate] = []
    for pass_no in range(2):
        reporter.check_cancelled()
        reporter.update(0.1 + 0.35 * pass_no, f"view field: edge candidates (pass {pass_no + 1})")
        edges = _ray_edges(grey, centre, options, margin)
        seeds = [(cd.vf.center, cd.vf.r_max, cd.sign) for cd in cands]
        found = _extract_candidates(edges, r_min, r_max, (sw, sh), options, rng, seeds)
        if not found:
            if chosen is not None:
                break
            raise EstimationError("no view-field boundary found: no circular edge with enough support")
        cands, chosen_edges = found, edges
        chosen, how = _choose(cands, grey, options, scale, messages if pass_no == 1 else [])
        centre = np.asarray(chosen.vf.center)
    edges = chosen_edges
    reporter.check_cancelled()
    method = f"radial edges + RANSAC ellipse ({how})"

    def to_full(vf: ViewField) -> ViewField:
        # pixel centres: x_full = (x_small + 0.5) / scale_x - 0.5
        return ViewField(((vf.center[0] + 0.5) / scale_x - 0.5, (vf.center[1] + 0.5) / scale_y - 0.5),
                         (vf.semi_axes[0] / scale, vf.semi_axes[1] / scale), vf.angle_deg)

    coarse_vf = to_full(chosen.vf)
    all_cands = tuple(to_full(c.vf) for c in sorted(cands, key=lambda c: -c.vf.semi_axes[0]))
    if options.refine:
        reporter.update(0.8, "view field: full-resolution refinement")
        # polarity: a mirror edge may be darker outside on one side and brighter on the other
        tol_px = max(options.inlier_tolerance, options.relative_tolerance * chosen.vf.r_max)
        opposite = _support(chosen.vf, edges, -chosen.sign, tol_px, edges.sign != 0).any(axis=1).sum()
        mixed = opposite >= 0.25 * chosen.mask.any(axis=1).sum()
        if mixed:
            messages.append("the boundary changes polarity (brighter outside on some arcs, darker on others)")
        pts, ok, n_visible = _refine_full(img, coarse_vf, 0 if mixed else chosen.sign, scale, options)
        if ok.sum() < 6:
            raise EstimationError(f"view-field refinement found only {int(ok.sum())} boundary edge points")
        vf, keep = _trimmed_fit(pts[ok], options.shape, _coverage(coarse_vf, w, h, options.border_margin_px),
                                messages, options.seed)
        used = pts[ok][keep]
        inlier_fraction = float(len(used) / max(n_visible, 1))
        method += ", refined at full resolution"
    else:
        vf = coarse_vf
        pts_small = edges.pts[chosen.mask]
        used = np.stack([(pts_small[:, 0] + 0.5) / scale_x - 0.5, (pts_small[:, 1] + 0.5) / scale_y - 0.5], axis=1)
        n_visible = max(1.0, _coverage(chosen.vf, sw, sh, margin, options.n_rays) * options.n_rays)
        inlier_fraction = float(min(1.0, chosen.mask.any(axis=1).sum() / n_visible))
    d = ellipse_distances(vf, used)
    rms = float(np.sqrt(np.mean(d**2)))
    coverage = _coverage(vf, w, h, options.border_margin_px)
    confidence = float(np.clip(inlier_fraction, 0, 1) * min(1.0, coverage / 0.5) * min(1.0, 1.0 / max(rms, 1e-9)))
    if coverage < 0.999:
        messages.append(f"{100 * (1 - coverage):.0f}% of the boundary lies outside the image")
    reporter.update(1.0, "view field: done")
    return DetectionResult(vf, used, inlier_fraction, coverage, rms, confidence, method, tuple(messages), all_cands)

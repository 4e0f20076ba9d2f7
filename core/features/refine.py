"""Sub-pixel least-squares matching of point matches (Gruen 1985; an affine Lucas–Kanade per match).

SIFT finds each keypoint independently in each image, at the scale-space extremum of that image's own
(differently distorted) view of the surface; the two positions of a match are then not images of quite
the same surface point (a few tenths of a pixel apart). This module keeps the image-1 point and moves
the image-2 point so that the patch around it matches the patch around the image-1 point.

Estimated per match, by Levenberg–Marquardt on the grey levels (all matches at once, one batched linear
solve per iteration; a step is kept only if it lowers that patch's cost, else it is undone and the damping
raised): the affine warp W(u) = x2 + d + A u from offsets u (pixels of image 1, around x1) to
image 2 -- A (2, 2) and the translation d (2,) -- and a gain g and offset b, minimising

    sum_u w(u) (g I2(W(u)) + b - I1(x1 + u))^2,     w a Gaussian window over the patch.

The refined image-2 point is W(0) = x2 + d. A starts from the SIFT pair (scale ratio size2 / size1 and
the orientation difference, when the keypoint angles are known) or from the identity. Patches have a
radius max(min_radius_px, radius_factor x keypoint size of image 1), at most max_radius_px, sampled on a
fixed grid (bilinear, cv2.remap) so all matches share one array shape.

Plain Gauss–Newton (before) oscillated between two states or drifted along flat valleys on most real
fish-eye matches with small keypoints: on the guided matches of ocamcalib_fisheye2 1-5 it settled 147 of
708 in 30 iterations; with the cost check 210 settle in 60 iterations, at the same epipolar precision
under OCamCalib's calibration.

A match is flagged (``converged_mask`` False) when the iterations do not settle (the last kept step moved
no patch sample by ``tolerance_px``, or no step lowers the cost any more), the point moves more
than ``max_shift_px``, the final normalised cross-correlation (NCC) of the patches is below ``min_ncc``,
the template is flat (its grey-level spread below ``min_template_std`` or the translation's standard
error above ``max_translation_std_px``), the warp degenerates, or the patch leaves either image (or
view field). The caller decides what to do with flagged matches; their returned position is the input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError
from core.viewfield.precalibration import ViewField

#: a rejected step that raises a patch's cost by less than this fraction ends its iterations (a flat minimum)
_FLAT_COST = 1e-3
#: most rows of one cv2.remap map (OpenCV limits map dimensions to SHRT_MAX)
_REMAP_ROWS = 16384


@dataclass(frozen=True)
class RefineOptions:
    """Options of :func:`refine_matches` (validated).

    grid: samples per patch side (odd); min_radius_px / radius_factor / max_radius_px: patch radius
    (image-1 pixels) = clip(radius_factor * keypoint size, min_radius_px, max_radius_px);
    window_sigma: Gaussian weight over the patch, as a fraction of its radius; blur_sigma_px: Gaussian
    smoothing of both images before sampling (0: none); max_iterations, tolerance_px: a match settles
    when a kept step moves no patch corner by more than this; lm_lambda: the starting damping (relative to
    the normal matrix's diagonal); max_shift_px, min_ncc,
    min_template_std, max_translation_std_px: the flags (module docstring); affine: estimate A (else only
    the translation, A kept at its start); photometric: estimate gain and offset."""

    grid: int = 15
    min_radius_px: float = 5.0
    radius_factor: float = 1.5
    max_radius_px: float = 15.0
    window_sigma: float = 0.6
    blur_sigma_px: float = 0.7
    max_iterations: int = 30
    tolerance_px: float = 0.01
    max_shift_px: float = 1.5
    min_ncc: float = 0.8
    min_template_std: float = 2.0
    max_translation_std_px: float = 0.2
    affine: bool = True
    photometric: bool = True
    lm_lambda: float = 1e-3

    def __post_init__(self) -> None:
        if not (isinstance(self.grid, int) and self.grid >= 5 and self.grid % 2 == 1):
            raise InputError(f"grid must be an odd integer >= 5, got {self.grid!r}")
        if not (0.5 <= self.min_radius_px <= self.max_radius_px <= 200.0):
            raise InputError(f"need 0.5 <= min_radius_px <= max_radius_px <= 200, got "
                             f"{self.min_radius_px!r}, {self.max_radius_px!r}")
        if not (math.isfinite(self.radius_factor) and self.radius_factor >= 0):
            raise InputError(f"radius_factor must be >= 0, got {self.radius_factor!r}")
        if not (0.1 <= self.window_sigma <= 10.0):
            raise InputError(f"window_sigma must be in [0.1, 10], got {self.window_sigma!r}")
        if not (0.0 <= self.blur_sigma_px <= 10.0):
            raise InputError(f"blur_sigma_px must be in [0, 10], got {self.blur_sigma_px!r}")
        if not (isinstance(self.max_iterations, int) and 1 <= self.max_iterations <= 200):
            raise InputError(f"max_iterations must be an integer in 1..200, got {self.max_iterations!r}")
        for name in ("tolerance_px", "max_shift_px", "max_translation_std_px", "lm_lambda"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be > 0, got {v!r}")
        if not (-1.0 <= self.min_ncc <= 1.0):
            raise InputError(f"min_ncc must be in [-1, 1], got {self.min_ncc!r}")
        if not (math.isfinite(self.min_template_std) and self.min_template_std >= 0):
            raise InputError(f"min_template_std must be >= 0, got {self.min_template_std!r}")


@dataclass(frozen=True, eq=False)
class RefinedMatches:
    """matches (N, 4): x1, y1 unchanged, x2, y2 refined (the input where not converged); ncc (N,) final
    NCC of the patches (of the start for matches that could not be sampled: -1); converged_mask (N,);
    shift_px (N,) how far the image-2 point moved; translation_std_px (N,) its standard error from the
    Gauss–Newton normal matrix and the residual; affine (N, 2, 2) the final A; iterations."""

    matches: np.ndarray
    ncc: np.ndarray
    converged_mask: np.ndarray
    shift_px: np.ndarray
    translation_std_px: np.ndarray
    affine: np.ndarray
    iterations: int


def start_affine(sizes1, sizes2, angles1_deg=None, angles2_deg=None) -> np.ndarray:
    """(N, 2, 2) start of A from a SIFT pair: scale size2 / size1 times the rotation by the orientation
    difference (OpenCV keypoint angles in degrees; measured: a patch turned from +x towards +y in pixel
    coordinates has its angle increased by as much); without angles a pure scale."""
    s = np.asarray(sizes2, float) / np.maximum(np.asarray(sizes1, float), 1e-9)
    if angles1_deg is None or angles2_deg is None:
        c, sn = np.ones_like(s), np.zeros_like(s)
    else:
        d = np.radians(np.asarray(angles2_deg, float) - np.asarray(angles1_deg, float))
        c, sn = np.cos(d), np.sin(d)
    return s[:, None, None] * np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)


def _prepare(gray: np.ndarray, blur_sigma: float) -> np.ndarray:
    """(H, W, 3) float32: a grey image (H, W) smoothed by ``blur_sigma``, its d/dx and d/dy."""
    img = np.asarray(gray)
    if img.ndim != 2:
        raise InputError(f"grey images (H, W) are required, got shape {img.shape}")
    f = img.astype(np.float32)
    if blur_sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), blur_sigma)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # central differences
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    return np.dstack([f, gx, gy])


def _sample(image: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, P[, C]) float32 of an image (H, W[, C]) at mx, my (N, P), 0 outside (cv2.remap;
    measured: within 2e-4 of exact bilinear interpolation of a unit-variance image, 8x faster than numpy)."""
    mx, my = mx.astype(np.float32), my.astype(np.float32)
    out = np.empty(mx.shape + image.shape[2:], np.float32)
    for r0 in range(0, len(mx), _REMAP_ROWS):
        sl = slice(r0, r0 + _REMAP_ROWS)
        out[sl] = cv2.remap(image, mx[sl], my[sl], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0).reshape(out[sl].shape)
    return out


def _inside(shape, mx, my, view_field: ViewField | None) -> np.ndarray:
    """(N,) every sample of a patch is inside the image (and the view field). A patch is the affine image
    of a square and both regions are convex: its four corners (the grid's first, last samples of the
    first and last rows; maps (N, P)) decide."""
    h, w = shape
    corners = [0, int(round(math.sqrt(mx.shape[1]))) - 1, mx.shape[1] - int(round(math.sqrt(mx.shape[1]))),
               mx.shape[1] - 1]
    cx, cy = mx[:, corners], my[:, corners]
    ok = np.all((cx >= 0) & (cx <= w - 1) & (cy >= 0) & (cy <= h - 1), axis=1)
    if view_field is not None:
        ok &= view_field.contains(np.column_stack([cx.ravel(), cy.ravel()]), 1.0).reshape(cx.shape).all(axis=1)
    return ok


def _weighted_ncc(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """NCC (N,) of rows of a, b (N, P) under weights w (P,) summing to 1."""
    da = a - (a @ w)[:, None]
    db = b - (b @ w)[:, None]
    num = (da * db) @ w
    den = np.sqrt(((da * da) @ w) * ((db * db) @ w))
    return np.where(den > 1e-9, num / np.maximum(den, 1e-12), -1.0)


def _apply(step: np.ndarray, d, A, gain, offset, idx: np.ndarray, o) -> None:
    """Add a parameter step (K, n_par) [d, A (row-major, if affine), gain, offset (if photometric)] to the
    matches idx (K,) in place."""
    if len(idx) == 0:
        return
    d[idx] += step[:, :2]
    if o.affine:
        A[idx] += step[:, 2:6].reshape(-1, 2, 2)
    if o.photometric:
        gain[idx] += step[:, -2]
        offset[idx] += step[:, -1]


def _corner_move(step: np.ndarray, radius: np.ndarray, o) -> np.ndarray:
    """(K,) bound on how far a step (K, n_par) moves any sample of a patch of ``radius`` (K,) (pixels)."""
    move = np.linalg.norm(step[:, :2], axis=1)
    if o.affine:
        move = move + np.abs(step[:, 2:6]).sum(axis=1) * radius
    return move


def refine_matches(gray1: np.ndarray, gray2: np.ndarray, matches: np.ndarray, sizes1=None, sizes2=None,
                   angles1_deg=None, angles2_deg=None, options: RefineOptions = RefineOptions(),
                   view_field1: ViewField | None = None, view_field2: ViewField | None = None,
                   start: np.ndarray | None = None) -> RefinedMatches:
    """Least-squares matching of ``matches`` (N, 4) [x1, y1, x2, y2] between grey images (H, W):
    moves each image-2 point so its patch matches the image-1 patch (module docstring).

    sizes1, sizes2 (N,): keypoint sizes (patch radius; scale of the start affine), angles (N,) degrees:
    orientation of the start affine; ``start`` (N, 2, 2) overrides the start affine. View fields, when
    given, flag patches leaving them (the black rim is the same in both images and would hold the point)."""
    m = np.asarray(matches, float)
    if m.ndim != 2 or m.shape[1] != 4:
        raise InputError(f"matches must be (N, 4), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError("matches must be finite")
    n, o = len(m), options
    if n == 0:
        z = np.zeros(0)
        return RefinedMatches(m.copy(), z, np.zeros(0, bool), z, z, np.zeros((0, 2, 2)), 0)
    s1 = np.full(n, 0.0) if sizes1 is None else np.asarray(sizes1, float)
    s2 = s1 if sizes2 is None else np.asarray(sizes2, float)
    if s1.shape != (n,) or s2.shape != (n,):
        raise InputError(f"sizes must be (N,) with N = {n}")
    if start is not None:
        A = np.array(start, float).reshape(n, 2, 2)
    elif sizes1 is not None and sizes2 is not None:
        A = start_affine(s1, s2, angles1_deg, angles2_deg)
    else:
        A = np.tile(np.eye(2), (n, 1, 1))
    I1 = np.ascontiguousarray(_prepare(gray1, o.blur_sigma_px)[:, :, 0])
    I2 = _prepare(gray2, o.blur_sigma_px)  # (H, W, 3): grey, d/dx, d/dy

    g = np.linspace(-1.0, 1.0, o.grid)
    gx, gy = (v.ravel() for v in np.meshgrid(g, g))  # (P,) unit grid
    radius = np.clip(o.radius_factor * s1, o.min_radius_px, o.max_radius_px)  # (N,)
    ux, uy = radius[:, None] * gx, radius[:, None] * gy  # (N, P) offsets in image 1
    w = np.exp(-(gx * gx + gy * gy) / (2.0 * o.window_sigma ** 2))
    w /= w.sum()
    mx1, my1 = m[:, 0:1] + ux, m[:, 1:2] + uy
    ok = _inside(I1.shape, mx1, my1, view_field1)
    T = _sample(I1, mx1, my1)
    w32 = w.astype(np.float32)
    t_std = np.sqrt(np.maximum(((T - (T @ w32)[:, None]) ** 2) @ w32, 0.0))
    ok &= t_std >= max(o.min_template_std, 1e-6)

    d = np.zeros((n, 2))
    gain, offset = np.ones(n), np.zeros(n)
    A0 = A.copy()
    n_par = 2 + 4 * o.affine + 2 * o.photometric
    eye = np.eye(n_par)
    H_acc = np.tile(eye, (n, 1, 1))  # normal equations at the accepted parameters
    g_acc = np.zeros((n, n_par))
    cost = np.full(n, np.inf)  # weighted SSD at the accepted parameters
    lam = np.full(n, o.lm_lambda)
    pending = np.zeros((n, n_par))  # the step being tried (applied to d, A, gain, offset)
    active = ok.copy()
    settled = np.zeros(n, bool)
    iterations = 0
    for it in range(o.max_iterations):
        idx = np.flatnonzero(active & ~settled)
        if len(idx) == 0:
            break
        iterations = it + 1
        a, ui, vi = A[idx], ux[idx], uy[idx]
        mx = m[idx, 2:3] + d[idx, 0:1] + a[:, 0, 0:1] * ui + a[:, 0, 1:2] * vi
        my = m[idx, 3:4] + d[idx, 1:2] + a[:, 1, 0:1] * ui + a[:, 1, 1:2] * vi
        inside = _inside(I2.shape[:2], mx, my, view_field2)
        smp = _sample(I2, mx, my)  # (K, P, 3)
        S = smp[:, :, 0]
        gi = gain[idx].astype(np.float32)[:, None]
        r = T[idx] - (gi * S + offset[idx].astype(np.float32)[:, None])  # (K, P)
        c_new = np.where(inside, (r * r) @ w32, np.inf).astype(np.float64)
        # Levenberg–Marquardt: keep a step only if it lowers the patch's cost, else undo it and damp more
        better = c_new < cost[idx]
        worse = idx[~better]
        _apply(-pending[worse], d, A, gain, offset, worse, o)
        lam[worse] *= 4.0
        acc = idx[better]
        small = (_corner_move(pending[acc], radius[acc], o) < o.tolerance_px) & np.isfinite(cost[acc])
        cost[acc] = c_new[better]
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-12)
        settled[acc[small]] = True
        # at a minimum: the step that failed to lower the cost was below the tolerance or changed the cost by
        # under 0.1 % (the model's linearisation error then decides), or no step lowers it any more
        move = _corner_move(pending[worse], radius[worse], o)
        barely = c_new[~better] <= (1.0 + _FLAT_COST) * cost[worse]
        flat = (move < o.tolerance_px) | ((move < 10.0 * o.tolerance_px) & barely)
        settled[worse[(flat & np.isfinite(cost[worse])) | (lam[worse] > 1e6)]] = True
        active[idx[~better & ~np.isfinite(cost[idx])]] = False  # the start itself left the image
        pending[idx] = 0.0
        if np.any(better):
            k = np.flatnonzero(better)
            J = np.empty((len(k), S.shape[1], n_par), np.float32)  # (K', P, n_par)
            gk = gi[k]
            J[:, :, 0], J[:, :, 1] = gk * smp[k, :, 1], gk * smp[k, :, 2]
            if o.affine:
                u32, v32 = ui[k].astype(np.float32), vi[k].astype(np.float32)
                J[:, :, 2], J[:, :, 3] = J[:, :, 0] * u32, J[:, :, 0] * v32
                J[:, :, 4], J[:, :, 5] = J[:, :, 1] * u32, J[:, :, 1] * v32
            if o.photometric:
                J[:, :, -2], J[:, :, -1] = S[k], 1.0
            JwT = (J * w32[None, :, None]).transpose(0, 2, 1)  # (K', n_par, P)
            H_acc[acc] = np.matmul(JwT, J).astype(np.float64)
            g_acc[acc] = np.matmul(JwT, r[k][:, :, None])[:, :, 0].astype(np.float64)
        go = idx[~settled[idx] & active[idx]]
        if len(go) == 0:
            continue
        H = H_acc[go]
        diag = np.einsum("kii->ki", H)
        damp = lam[go][:, None] * np.maximum(diag, 1e-9 * diag.sum(axis=1, keepdims=True) + 1e-12)
        step = np.linalg.solve(H + damp[:, :, None] * eye, g_acc[go][..., None])[..., 0]
        step = np.where(np.all(np.isfinite(step), axis=1)[:, None], step, 0.0)
        # limit a step to one pixel of translation (far from the minimum the linearisation does not hold)
        big = np.linalg.norm(step[:, :2], axis=1)
        step *= np.minimum(1.0, 1.0 / np.maximum(big, 1e-12))[:, None]
        pending[go] = step
        _apply(step, d, A, gain, offset, go, o)
    _apply(-pending, d, A, gain, offset, np.arange(n), o)  # the last steps were never evaluated
    H_last = H_acc

    # final samples, NCC, residual and the translation's standard error
    mx = m[:, 2:3] + d[:, 0:1] + A[:, 0, 0:1] * ux + A[:, 0, 1:2] * uy
    my = m[:, 3:4] + d[:, 1:2] + A[:, 1, 0:1] * ux + A[:, 1, 1:2] * uy
    inside = _inside(I2.shape[:2], mx, my, view_field2)
    S = _sample(np.ascontiguousarray(I2[:, :, 0]), mx, my).astype(np.float64)
    T = T.astype(np.float64)
    ncc = _weighted_ncc(T, S, w)
    res = T - (gain[:, None] * S + offset[:, None])
    p_eff = 1.0 / np.sum(w * w)  # effective number of samples of the window
    sigma2 = (res * res) @ w * p_eff / max(p_eff - n_par, 1.0)
    with np.errstate(all="ignore"):
        cov = np.linalg.pinv(H_last * p_eff)  # H is of the normalised weights: scale to sample counts
    t_std_px = np.sqrt(np.maximum(sigma2 * np.maximum(cov[:, 0, 0], cov[:, 1, 1]), 0.0))
    shift = np.linalg.norm(d, axis=1)
    sv = np.linalg.svd(A, compute_uv=False)  # (N, 2)
    sv0 = np.linalg.svd(A0, compute_uv=False)
    sane = (sv[:, 1] > 0.25 * sv0[:, 1]) & (sv[:, 0] < 4.0 * sv0[:, 0]) & (gain > 0.2) & (gain < 5.0)
    converged = (ok & active & settled & inside & sane & (shift <= o.max_shift_px) & (ncc >= o.min_ncc)
                 & np.isfinite(t_std_px) & (t_std_px <= o.max_translation_std_px))
    out = m.copy()
    out[converged, 2:] += d[converged]
    ncc = np.where(np.isfinite(ncc), ncc, -1.0)
    return RefinedMatches(out, ncc, converged, np.where(np.isfinite(shift), shift, math.inf),
                          np.where(np.isfinite(t_std_px), t_std_px, math.inf), A, iterations)

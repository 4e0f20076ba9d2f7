"""Does an observation's pixel noise grow with its keypoint's scale? (issue #16, docs/noise_model.md)

Two measurements per case, each as a table of equal-count bins of the SIFT keypoint size s (px, full resolution,
``Features.sizes``):

* ``truth`` (zoo cases only): the product's tentative matches against the rendering truth (bench/lens_zoo.py's
  :func:`true_matches`: image i's pixel cast along the true ray to the room, projected into image j through its true
  pose); e = the distance of image j's pixel from that projection, of variance 2 (σ_i² + σ_j²) for the two
  keypoints' per-coordinate σ. Matches within ``--gate`` px of the truth only (the wrong matches are a different
  population). Per bin of pairs whose two sizes fall in the same bin: σ = RMS(e) / 2; and per bin of the two
  pixels' difference in radius (of r_max), the change of the lens's local magnification between the views.
* ``final``: the final global adjustment of ``omnisfm reconstruct``'s program (reconstruct_project, as
  bench/lens_zoo.py --reconstruct ... product) on the same images: the inlier observations' reprojection
  residuals against the final model (points, poses, lens), per coordinate; σ = RMS per bin. And whether the tail
  (|r| > 3.72 σ_med, σ_med = median |r| / 1.1774) is single observations or whole tracks: the share of its
  observations whose track holds another tail observation, against that share were the tail independent of the
  track (1 - (1 - q)^(n - 1) for a track of n observations, q the tail's share).

Then the model σ(s) = a s^p, fitted by maximum likelihood of Gaussian residuals (a grid over p, a in closed form),
and the residuals' shape before and after normalising by it: the excess kurtosis of the coordinates (0 for a
Gaussian, 3 for a Laplacian, infinite for a t of ν <= 4) and the share beyond 3 standard deviations (0.27 % for a
Gaussian; the standard deviation measured as 1.4826 MAD, robust to the tail it is to count).

With ``--refit-exponents P ...``: the final adjustment run again from its end for each p with σ_o ∝ s_o^p (and once
without the tracks of two or more tail observations), θ(r) against the truth (:func:`refits`).

With ``--suspects`` (zoo cases, kpscale17b): the final adjustment from the truth, the rung's floor against the true
θ(r) and the adjustment on the true pixels of the same tracks (:func:`suspects`; docs/noise_model.md section 5).

With ``--errors`` (zoo cases, kpbias18): each inlier observation of the product's tracks against its true pixel
(:func:`track_truth`), radial and tangential, cut by image, ring, SIFT size and octave, the lens's magnification,
the texture's scale, track length and radius spread (:func:`error_table`; docs/noise_model.md section 6);
``--render-supersample k`` / ``--face-supersample n`` render the case anew with k x k rays per pixel / n per face
pixel (the renderer's sampling as a suspect).

Run: .venv/bin/python bench/keypoint_scale.py [--cases 'circle inside' 'clipped top/bottom, carpet at the rim'
fisheye2] [--width 480] [--views 8] [--refit-exponents 0 0.1 0.5 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import lens_zoo as zoo_bench  # noqa: E402

LOW_NOISE_PX = 0.2   # the suspects' second noise level, px per coordinate
RINGS = ((0.0, 0.5), (0.5, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 1.01))   # r / r_max bands of the suspects' tables
P_GRID = np.round(np.arange(-0.5, 2.01, 0.05), 2)


def sizes_at(features, pixels: np.ndarray) -> np.ndarray:
    """The keypoint size (N,) of each pixel (N, 2) of one image's ``features`` (the pixels are the keypoints', bit for
    bit: tracks and matches copy them); NaN where no keypoint lies within 1e-3 px."""
    from scipy.spatial import cKDTree

    d, k = cKDTree(features.xy).query(pixels)
    return np.where(d < 1e-3, features.sizes[k], np.nan)


def fit_power(scale_sq: np.ndarray, sq: np.ndarray, per: np.ndarray) -> tuple[float, float]:
    """(a, p) of σ² = a² g(s) maximising the Gaussian likelihood of residual coordinates: ``sq`` (N,) the squared
    residual norms over ``per`` (N,) coordinates each, and scale_sq(p) -> (N,) g of each residual (its variance
    per coordinate over a²). a² = Σ sq / g / Σ per for each p of the grid."""
    best = None
    for p in P_GRID:
        g = scale_sq(p)
        a2 = np.sum(sq / g) / np.sum(per)
        nll = 0.5 * np.sum(per * np.log(a2 * g)) + 0.5 * np.sum(sq / (a2 * g))
        if best is None or nll < best[0]:
            best = (nll, float(np.sqrt(a2)), float(p))
    return best[1], best[2]


def shape(coords: np.ndarray) -> str:
    """Excess kurtosis and the share beyond 3 robust standard deviations of residual coordinates (N,)."""
    x = coords - np.median(coords)
    sd = 1.4826 * np.median(np.abs(x))
    kurt = float(np.mean(x ** 4) / np.mean(x ** 2) ** 2 - 3.0)
    return f"kurtosis {kurt:.1f}, beyond 3 sd {100 * np.mean(np.abs(x) > 3 * sd):.2f} %"


def bins_of(sizes: np.ndarray, n_bins: int) -> np.ndarray:
    return np.unique(np.quantile(sizes, np.linspace(0, 1, n_bins + 1)))


def truth_table(case, width: int, views: int, gate: float, n_bins: int, images=None) -> None:
    from core.parallel import SerialExecutor
    from core.pipeline.multi_view.sequence_project import detect_all

    images = zoo_bench.zoo_images(case, width, views) if images is None else images
    feats = detect_all(images, [case.camera.view_field] * views, executor=SerialExecutor())
    _poses, pairs = zoo_bench.true_matches(case, width, views, images)
    e_all = np.concatenate([e[visible] for _i, _j, _m, _X, e, _out, visible in pairs])
    out_all = np.concatenate([out[visible] for _i, _j, _m, _X, _e, out, visible in pairs])
    near = e_all < gate
    out_near = out_all[near]
    print(f"\n{case.name}, {width} px: {len(e_all)} tentative matches against the truth: e < 0.5 / 1 / 2 / {gate:g} "
          f"px: {' / '.join(f'{100 * np.mean(e_all < g):.1f}' for g in (0.5, 1.0, 2.0, gate))} %; within {gate:g} px: "
          f"median e {np.median(e_all[near]):.3f} px, outward component median / mean {np.median(out_near):+.3f} / "
          f"{out_near.mean():+.3f} ± {out_near.std() / np.sqrt(near.sum()):.3f} px")
    si, sj, err, dr = [], [], [], []
    vf = case.camera.view_field
    for i, j, m, _X, e, _out, visible in pairs:
        ok = visible & (e < gate)
        si.append(sizes_at(feats[i], m[ok, :2]))
        sj.append(sizes_at(feats[j], m[ok, 2:]))
        err.append(e[ok])
        dr.append(np.abs(vf.precalibrated_radius(m[ok, :2]) - vf.precalibrated_radius(m[ok, 2:])) / case.camera.r_max)
    si, sj, err, dr = np.concatenate(si), np.concatenate(sj), np.concatenate(err), np.concatenate(dr)
    known = np.isfinite(si) & np.isfinite(sj)
    si, sj, err, dr = si[known], sj[known], err[known], dr[known]
    edges = bins_of(np.concatenate([si, sj]), n_bins)
    bi = np.clip(np.searchsorted(edges, si, side="right") - 1, 0, len(edges) - 2)
    bj = np.clip(np.searchsorted(edges, sj, side="right") - 1, 0, len(edges) - 2)
    print(f"\n{case.name}, {width} px, truth: {len(err)} matches within {gate:g} px of the truth "
          f"(sizes of {known.mean():.3f} found)")
    print("| size bin px | pairs (both in the bin) | median size | σ = RMS(e)/2 px | median e px |")
    print("|---|---|---|---|---|")
    for b in range(len(edges) - 1):
        sel = (bi == b) & (bj == b)
        if sel.sum() < 5:
            continue
        print(f"| {edges[b]:.1f}-{edges[b + 1]:.1f} | {sel.sum()} | {np.median(si[sel]):.1f} "
              f"| {np.sqrt(np.mean(err[sel] ** 2)) / 2:.3f} | {np.median(err[sel]):.3f} |")
    print("| the two views' radii apart, of r_max | matches | σ = RMS(e)/2 px | median e px | beyond 3.72 flat σ |")
    print("|---|---|---|---|---|")
    flat = np.sqrt(np.mean(err ** 2) / 2)
    dedges = bins_of(dr, 4)
    for k in range(len(dedges) - 1):
        sel = (dr >= dedges[k]) & (dr <= dedges[k + 1])
        print(f"| {dedges[k]:.2f}-{dedges[k + 1]:.2f} | {sel.sum()} | {np.sqrt(np.mean(err[sel] ** 2)) / 2:.3f} "
              f"| {np.median(err[sel]):.3f} | {100 * np.mean(err[sel] / flat > 3.72):.2f} % |")
    a, p = fit_power(lambda p: si ** (2 * p) + sj ** (2 * p), err ** 2, np.full(len(err), 2.0))
    sigma_pair = a * np.sqrt(si ** (2 * p) + sj ** (2 * p))
    # |e| / σ_pair (σ_pair the per-coordinate σ of e) of a 2-D Gaussian is Rayleigh: 0.1 % beyond 3.72
    print(f"fit σ(s) = {a:.4f} s^{p:.2f}; |e| / its σ: share beyond 3.72 (0.1 % for a Gaussian): flat σ "
          f"{100 * np.mean(err / flat > 3.72):.2f} %, per-size σ {100 * np.mean(err / sigma_pair > 3.72):.2f} %")


def refits(result, rows_with_point, point_of_track, variants, truth) -> None:
    """Would other weights move the lens? The final adjustment run again from the product's final state (its
    options: :func:`core.pipeline.multi_view.sequence.global_bundle`'s) on the observations ``rows_with_point`` of
    ``result.tracks.obs``, once per variant (label, keep (n,) bool: the rows taken, weights (n,): each kept
    observation's residual and Jacobian rows multiplied by it, i.e. its σ divided by it). The inlier gate stays in
    pixels. One line per variant: θ(r) error (median / max deg) against ``truth`` = (θ of pixels (N, 2) -> rad,
    the centre (2,) and the radius (px) of the compared disc), RMS, inliers, CPU."""
    from core.optim import bundle as ba
    from core.optim.blocks import BlockJacobian
    from core.pipeline.multi_view.sequence import SEQUENCE_POINT_ITERATIONS, SEQUENCE_REFIT_STD_TOL

    cams = list(result.cameras)
    same = all(c.view_field == cams[0].view_field for c in cams)
    options = ba.BundleOptions(loss="cauchy", loss_scale_px=2.0, freeze_intrinsics=("centre",), pose_std=False,
                               point_iterations=SEQUENCE_POINT_ITERATIONS, refit_std_tol=SEQUENCE_REFIT_STD_TOL)
    plain_call = ba.BundleEvaluator.__call__
    truth_theta, centre, reach = truth
    px = zoo_bench.compared_pixels(np.asarray(centre, float), reach)
    print("| refit | θ err median / max deg | RMS px | inliers | CPU s |")
    print("|---|---|---|---|---|")
    for label, keep, w_all in variants:
        obs = result.tracks.obs[rows_with_point[keep]]
        point = point_of_track[obs[:, 0].astype(np.int64)]
        used, renumbered = np.unique(point, return_inverse=True)
        ba_obs = np.column_stack([obs[:, 1], renumbered.reshape(-1), obs[:, 2:]])
        points = result.points3d[used]
        problem = (ba.BundleProblem(cams[0], list(result.poses), points, ba_obs) if same else
                   ba.BundleProblem(cams, list(result.poses), points, ba_obs, share_model=True))
        w = np.asarray(w_all, float)[keep]

        def weighted(self, values, w=w):
            r, jac = plain_call(self, values)
            if not jac:
                return r, jac
            M = self.n_obs
            r = r.copy()
            r[:2 * M] *= np.repeat(w, 2)
            for key, J in list(jac.items()):
                f = np.where(J.rows < 2 * M, w[np.minimum(J.rows // 2, M - 1)], 1.0)
                jac[key] = BlockJacobian(J.rows, J.items, J.blocks * f[:, None, None])
            return r, jac

        ba.BundleEvaluator.__call__ = weighted
        t0 = time.process_time()
        try:
            res = ba.bundle_adjust(problem, options)
        finally:
            ba.BundleEvaluator.__call__ = plain_call
        cam = res.cameras[0]
        err = np.degrees(np.abs(np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1.0, 1.0)) - truth_theta(px)))
        print(f"| {label} | {np.median(err):.3f} / {err.max():.3f} | {res.rms_px:.3f} | {int(res.inlier_mask.sum())} "
              f"| {time.process_time() - t0:.0f} |")


def fit_rung_to_truth(model, params0, view_field, true_camera, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The parameters of ``model`` (the product's rung) on ``view_field`` that fit the true lens's θ of the
    compared pixels (:func:`lens_zoo.compared_pixels`, within ``reach`` px of the true centre) best in least
    squares, from ``params0`` (the product's); no images. Returns (params, θ error deg of the compared pixels)."""
    from scipy.optimize import least_squares

    from core.cameras.base import Camera

    px = zoo_bench.compared_pixels(np.asarray(true_camera.view_field.center, float), reach)
    truth = np.arccos(np.clip(true_camera.pixels_to_rays(px)[:, 2], -1.0, 1.0))

    def theta_residual(p):
        try:
            cam = Camera(model, p, view_field)
        except ValueError:                       # parameters the model refuses: a large, finite residual
            return np.full(len(px), 10.0)
        return np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1.0, 1.0)) - truth

    fit = least_squares(theta_residual, np.asarray(params0, float), x_scale="jac")
    return fit.x, np.degrees(np.abs(theta_residual(fit.x)))


def track_truth(result, rows_with_point, point_of_track, truth_cam, true_poses) -> dict:
    """The true pixel of each observation ``rows_with_point`` of the product's tracks: the track's point
    triangulated (least squares, :func:`triangulate_midpoint_n`) from its detected pixels' TRUE rays and the true
    poses, projected by the truth. Returns obs (n, 4) rows of ``result.tracks.obs``, img (n,), point (n,) the
    renumbered point of each row, X_true (P, 3), true_px (n, 2) (NaN where not visible) and seen (n,): visible and
    its point seen at least twice."""
    from core.geometry.triangulation import triangulate_midpoint_n

    obs = result.tracks.obs[rows_with_point]
    img = obs[:, 1].astype(np.int64)
    point = point_of_track[obs[:, 0].astype(np.int64)]
    used, renumbered = np.unique(point, return_inverse=True)
    renumbered = renumbered.reshape(-1)
    centres = np.array([-(p.R.T @ p.t) for p in true_poses])
    dirs = np.empty((len(obs), 3))
    for k in np.unique(img):
        sel = img == k
        dirs[sel] = truth_cam.pixels_to_rays(obs[sel, 2:]) @ true_poses[k].R     # R^T ray, row-wise
    X_true = np.empty((len(used), 3))
    count = np.bincount(renumbered, minlength=len(used))
    order = np.argsort(renumbered, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)])
    for m in np.unique(count):
        pts = np.flatnonzero(count == m)
        rows = order[start[pts][:, None] + np.arange(m)]
        X_true[pts] = triangulate_midpoint_n(centres[img[rows]], dirs[rows]).points
    true_px = np.full((len(obs), 2), np.nan)
    for k in np.unique(img):
        sel = img == k
        px, vis = truth_cam.rays_to_pixels(true_poses[k].apply(X_true[renumbered[sel]]))
        true_px[sel] = np.where(vis[:, None], px, np.nan)
    seen = np.isfinite(true_px).all(axis=1)
    seen &= np.bincount(renumbered[seen], minlength=len(used))[renumbered] >= 2     # points seen twice at least
    return dict(obs=obs, img=img, point=renumbered, used=used, X_true=X_true, true_px=true_px, seen=seen,
                depth=np.linalg.norm(X_true[renumbered] - centres[img], axis=1))


def sift_octave(sizes: np.ndarray) -> np.ndarray:
    """The pyramid octave (N,) int of SIFT keypoints of full-resolution ``sizes`` (N,) px (-1: the doubled first
    octave): OpenCV's size is 2 σ0 2^((l + ξ) / L) 2^o with σ0 = 1.6, L = 3 layers, l in 1..L, |ξ| <= 1/2."""
    octave = np.floor(np.log2(np.asarray(sizes, float) / 3.2) - 0.5 / 3).astype(int)
    return np.maximum(octave, -1)      # sizes just below 2 σ0 2^(1/2L - 1): the first octave's smallest


def local_magnification(camera, radius_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lens's local scale at ``radius_px`` (N,) px: radial dr/dθ and tangential r / sin θ, px per radian
    (eq. 18's θ(r) by central differences)."""
    r = np.asarray(radius_px, float)
    h = 0.5
    radial = 2 * h / np.maximum(camera.theta_of_r(r + h) - camera.theta_of_r(np.maximum(r - h, 0.0)), 1e-12)
    theta = camera.theta_of_r(r)
    tangential = r / np.maximum(np.sin(theta), 1e-9)
    return radial, tangential


def robust_sd(values: np.ndarray) -> float:
    """1.4826 MAD of ``values`` (N,): the standard deviation of a Gaussian core, blind to the tail."""
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def quantile_groups(value: np.ndarray, n: int = 4) -> list[tuple[str, np.ndarray]]:
    """(label "lo-hi", mask (N,)) of the ``n`` equal-count bins of ``value`` (N,) (NaN in none)."""
    edges = np.unique(np.nanquantile(value, np.linspace(0, 1, n + 1)))
    return [(f"{edges[b]:.2f}-{edges[b + 1]:.2f}", (value >= edges[b]) & (value <= edges[b + 1]))
            for b in range(len(edges) - 1)]


def _error_rows(label: str, groups, radial: np.ndarray, tangential: np.ndarray) -> None:
    """One table row per (name, mask) of ``groups``: the detected - true error's radial and tangential parts."""
    norm = np.hypot(radial, tangential)
    for name, sel in groups:
        n = int(sel.sum())
        if n < 5:
            continue
        rad, tan = radial[sel], tangential[sel]
        print(f"| {label} {name} | {n} | {np.median(norm[sel]):.2f} | {100 * np.mean(norm[sel] >= 1):.1f} "
              f"| {np.median(rad):+.3f} / {rad.mean():+.3f} ± {rad.std() / np.sqrt(n):.3f} "
              f"| {np.median(tan):+.3f} / {tan.mean():+.3f} ± {tan.std() / np.sqrt(n):.3f} "
              f"| {robust_sd(rad):.2f} / {robust_sd(tan):.2f} "
              f"| {100 * np.mean(np.abs(rad) >= 1):.1f} / {100 * np.mean(np.abs(tan) >= 1):.1f} |")


def error_table(tt: dict, truth_cam, feats, name: str) -> dict:
    """Task 1 of kpbias18: per observation of the product's tracks (``tt`` of :func:`track_truth`), the error
    e = detected - true pixel split into its radial part (along the true pixel's direction from the true centre,
    outward positive: what biases θ(r)) and its tangential part, cut by image, ring of r / r_max, SIFT size and
    octave, the lens's local magnification (dr/dθ, r / sin θ and their ratio), track length and the spread of the
    track's radii. Columns: observations, median |e| px, share |e| >= 1 px, radial median / mean ± standard error,
    tangential the same, robust sd (1.4826 MAD) radial / tangential, share |radial| >= 1 / |tangential| >= 1 px.
    Returns the per-observation arrays (seen rows only)."""
    seen = tt["seen"]
    obs, img, point = tt["obs"][seen], tt["img"][seen], tt["point"][seen]
    true_px = tt["true_px"][seen]
    e = obs[:, 2:] - true_px
    centre = np.asarray(truth_cam.view_field.center, float)
    outward = true_px - centre
    r_px = np.linalg.norm(outward, axis=1)
    outward /= np.maximum(r_px[:, None], 1e-12)
    radial = np.sum(e * outward, axis=1)
    tangential = outward[:, 0] * e[:, 1] - outward[:, 1] * e[:, 0]
    ring = truth_cam.view_field.precalibrated_radius(true_px) / truth_cam.r_max
    sizes = np.full(len(obs), np.nan)
    for k in np.unique(img):
        sel = img == k
        sizes[sel] = sizes_at(feats[k], obs[sel, 2:])
    octave = sift_octave(np.where(np.isfinite(sizes), sizes, 3.2))
    mag_r, mag_t = local_magnification(truth_cam, r_px)
    length = np.bincount(point)[point]
    r_lo = np.full(point.max() + 1, np.inf)
    r_hi = np.full(point.max() + 1, -np.inf)
    np.minimum.at(r_lo, point, ring)
    np.maximum.at(r_hi, point, ring)
    spread = np.maximum(ring - r_lo[point], r_hi[point] - ring)     # farthest radius of the same track, of r_max
    norm = np.hypot(radial, tangential)
    q = np.quantile(norm, [0.5, 0.8, 0.9, 0.95, 0.99])
    print(f"\n{name}: detected - true pixel of {len(obs)} observations ({len(np.unique(point))} tracks); |e| "
          f"quantiles 50/80/90/95/99 %: {' / '.join(f'{v:.2f}' for v in q)} px; |e| >= 1 px: "
          f"{100 * np.mean(norm >= 1):.1f} %, >= 3 px: {100 * np.mean(norm >= 3):.1f} %")
    print("| cut | obs | median |e| px | |e| >= 1 px % | radial median / mean px | tangential median / mean px "
          "| robust sd radial / tangential px | |radial| / |tangential| >= 1 px % |")
    print("|---|---|---|---|---|---|---|---|")
    _error_rows("all", [("", np.ones(len(obs), bool))], radial, tangential)
    _error_rows("image", [(str(k), img == k) for k in np.unique(img)], radial, tangential)
    _error_rows("r/r_max", [(f"{lo:.2f}-{hi:.2f}", (ring >= lo) & (ring < hi)) for lo, hi in RINGS], radial, tangential)
    ok = np.isfinite(sizes)
    _error_rows("size", [(name, ok & sel) for name, sel in quantile_groups(np.where(ok, sizes, np.nan), 6)],
                radial, tangential)
    _error_rows("octave", [(str(o), ok & (octave == o)) for o in np.unique(octave[ok])], radial, tangential)
    for label, value in (("dr/dθ px/rad", mag_r), ("r/sinθ px/rad", mag_t), ("(r/sinθ)/(dr/dθ)", mag_t / mag_r)):
        if np.ptp(value) < 1e-3 * np.max(value):
            print(f"| {label}: {np.max(value):.2f} everywhere (constant) | | | | | | | |")
            continue
        _error_rows(label, quantile_groups(value), radial, tangential)
    # the room's texture as this view samples it: image px per texel across the ray (foreshortening left out)
    from core.synthetic.lens_zoo import TEXELS_PER_METRE
    px_per_texel = np.sqrt(mag_r * mag_t) / (TEXELS_PER_METRE * tt["depth"][seen])
    _error_rows("image px per texel", quantile_groups(px_per_texel), radial, tangential)
    lo = np.full(point.max() + 1, np.inf)
    hi = np.full(point.max() + 1, -np.inf)
    np.minimum.at(lo, point, px_per_texel)
    np.maximum.at(hi, point, px_per_texel)
    change = np.maximum(px_per_texel / lo[point], hi[point] / px_per_texel)   # the track's largest scale change
    _error_rows("scale change to the track's other views", quantile_groups(change), radial, tangential)
    _error_rows("track length", [(f"{a}-{b}", (length >= a) & (length <= b))
                                 for a, b in ((2, 2), (3, 3), (4, 5), (6, 99))], radial, tangential)
    _error_rows("farthest radius in the track, of r_max", quantile_groups(spread), radial, tangential)
    # a pose-like error of a whole image: the small rotation ω (deg; z = roll about the optical axis) taking the
    # true rays to the detected ones in least squares over the observations within 3 px of their true pixels
    rays_det = truth_cam.pixels_to_rays(obs[:, 2:])
    rays_true = truth_cam.pixels_to_rays(true_px)
    parts = []
    for k in np.unique(img):
        sel = (img == k) & (norm < 3.0)
        if sel.sum() < 10:
            continue
        a = rays_true[sel]
        skew = np.zeros((len(a), 3, 3))      # d_det - d_true ≈ ω × d_true = -[d_true]x ω
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = a[:, 2], -a[:, 1], a[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -a[:, 2], a[:, 1], -a[:, 0]
        omega = np.linalg.lstsq(skew.reshape(-1, 3), (rays_det[sel] - a).reshape(-1), rcond=None)[0]
        parts.append(f"{k}: ({', '.join(f'{v:+.3f}' for v in np.degrees(omega))})")
    print("per image, the rotation (deg, x y z) from the true to the detected rays: " + "; ".join(parts))
    return dict(radial=radial, tangential=tangential, ring=ring, sizes=sizes, img=img, point=point, length=length)


def suspects(result, rows_with_point, point_of_track, case, true_poses, seed: int = zoo_bench.SEED) -> None:
    """kpscale17b: the start, the model or the data? The product's final adjustment (its options, as
    :func:`refits`) on the product's tracks, from the product's final state or from the truth (the true poses; the
    rung's parameters fitted to the true θ(r), :func:`fit_rung_to_truth`; each track's point triangulated from its
    observations by the true lens and poses), on the detected pixels or on the true ones (each track's true point
    projected by the truth, plus 1 px Gaussian noise per coordinate). The view field the product fixed (its centre
    is frozen) and the true one. Plus the detected pixels' offsets from the true ones per ring of r / r_max."""
    from core.cameras.base import Camera
    from core.optim import bundle as ba
    from core.pipeline.multi_view.sequence import SEQUENCE_POINT_ITERATIONS, SEQUENCE_REFIT_STD_TOL

    cams = list(result.cameras)
    if not all(c.view_field == cams[0].view_field and c.model.name == cams[0].model.name for c in cams):
        print("suspects skipped: the product's cameras differ between images")
        return
    product = cams[0]
    truth_cam = case.camera
    reach = 0.95 * truth_cam.r_max
    options = ba.BundleOptions(loss="cauchy", loss_scale_px=2.0, freeze_intrinsics=("centre",), pose_std=False,
                               point_iterations=SEQUENCE_POINT_ITERATIONS, refit_std_tol=SEQUENCE_REFIT_STD_TOL)
    tt = track_truth(result, rows_with_point, point_of_track, truth_cam, true_poses)
    obs, img, renumbered, used = tt["obs"], tt["img"], tt["point"], tt["used"]
    X_true, true_px, seen = tt["X_true"], tt["true_px"], tt["seen"]
    unit_noise = np.random.default_rng(seed).normal(0.0, 1.0, true_px.shape)
    noisy_px = true_px + unit_noise                      # 1 px per coordinate (the product's assumed σ)
    low_noise_px = true_px + LOW_NOISE_PX * unit_noise   # about the final residuals' σ_med on the zoo

    ring = truth_cam.view_field.precalibrated_radius(obs[:, 2:]) / truth_cam.r_max
    offset = obs[:, 2:] - true_px
    outward = obs[:, 2:] - np.asarray(truth_cam.view_field.center, float)
    outward /= np.maximum(np.linalg.norm(outward, axis=1, keepdims=True), 1e-12)
    radial = np.sum(offset * outward, axis=1)
    dist = np.linalg.norm(offset, axis=1)
    print(f"detected - true pixel (the track's true point projected by the truth), {int(seen.sum())} observations:")
    print("| r / r_max | observations | median distance px | median / mean radial (outward) px | median dx, dy px "
          "| within 1 px |")
    print("|---|---|---|---|---|---|")
    for lo, hi in RINGS:
        sel = seen & (ring >= lo) & (ring < hi)
        if sel.sum() > 1:
            print(f"| {lo:.2f}-{hi:.2f} | {sel.sum()} | {np.median(dist[sel]):.3f} "
                  f"| {np.median(radial[sel]):+.3f} / {radial[sel].mean():+.3f} "
                  f"± {radial[sel].std() / np.sqrt(sel.sum()):.3f} "
                  f"| {np.median(offset[sel, 0]):+.3f}, {np.median(offset[sel, 1]):+.3f} "
                  f"| {np.mean(dist[sel] < 1.0):.2f} |")

    c_err = float(np.hypot(*np.subtract(product.view_field.center, truth_cam.view_field.center)))
    print(f"{case.name}: rung {product.model.name} (truth {truth_cam.model.name}); the product's view field: centre "
          f"{c_err:.2f} px off, r_max {product.r_max:.2f} px (truth {truth_cam.r_max:.2f})")
    print("| experiment | view field | θ err median / max deg | RMS px | inliers | CPU s |")
    print("|---|---|---|---|---|---|")
    px_cmp = zoo_bench.compared_pixels(np.asarray(truth_cam.view_field.center, float), reach)
    truth_theta = np.arccos(np.clip(truth_cam.pixels_to_rays(px_cmp)[:, 2], -1.0, 1.0))

    def theta_err(cam):
        return np.degrees(np.abs(np.arccos(np.clip(cam.pixels_to_rays(px_cmp)[:, 2], -1.0, 1.0)) - truth_theta))

    def adjust(label, vf_label, camera, poses, points, pixels, keep):
        kept, index = np.unique(renumbered[keep], return_inverse=True)
        ba_obs = np.column_stack([img[keep], index.reshape(-1), pixels[keep]])
        t0 = time.process_time()
        res = ba.bundle_adjust(ba.BundleProblem(camera, list(poses), points[kept], ba_obs), options)
        e = theta_err(res.cameras[0])
        print(f"| {label} | {vf_label} | {np.median(e):.3f} / {e.max():.3f} | {res.rms_px:.3f} "
              f"| {int(res.inlier_mask.sum())} / {int(keep.sum())} | {time.process_time() - t0:.0f} |")

    e = theta_err(product)
    print(f"| the product's final lens ({np.round(product.params, 5).tolist()}) | product | {np.median(e):.3f} / "
          f"{e.max():.3f} | – | – | – |")
    every = np.ones(len(obs), bool)
    adjust("final adjustment from the product's end, detected pixels", "product", product, result.poses,
           result.points3d[used], obs[:, 2:], every)
    for vf_label, vf in (("product", product.view_field), ("true", truth_cam.view_field)):
        params, floor = fit_rung_to_truth(product.model, product.params, vf, truth_cam, reach)
        print(f"| 2. the rung fitted to the true θ(r) alone ({np.round(params, 5).tolist()}) | {vf_label} "
              f"| {np.median(floor):.3f} / {floor.max():.3f} | – | – | – |")
        start_cam = Camera(product.model, params, vf)
        adjust("1. from the truth, detected pixels", vf_label, start_cam, true_poses, X_true, obs[:, 2:], every)
        adjust("3. from the truth, true pixels + 1 px noise", vf_label, start_cam, true_poses, X_true, noisy_px, seen)
        if vf_label == "product":
            adjust("3'. from the product's end, true pixels + 1 px noise", vf_label, product, result.poses,
                   result.points3d[used], noisy_px, seen)
            adjust(f"3. from the truth, true pixels + {LOW_NOISE_PX:g} px noise", vf_label, start_cam, true_poses,
                   X_true, low_noise_px, seen)
            near = seen & (dist < 1.0)    # the core against the tail of the detected pixels' error
            for label, part in (("within 1 px of", near), ("1 px or more from", seen & ~near)):
                adjust(f"3''. from the truth, the {int(part.sum())} detected pixels {label} their true ones only, "
                       f"true + {LOW_NOISE_PX:g} px elsewhere", vf_label, start_cam, true_poses, X_true,
                       np.where(part[:, None], obs[:, 2:], low_noise_px), seen)
            for k in np.unique(img):     # which image carries it (kpbias18)
                adjust(f"3''. from the truth, detected pixels of image {k} only, true + {LOW_NOISE_PX:g} px elsewhere",
                       vf_label, start_cam, true_poses, X_true,
                       np.where((img == k)[:, None], obs[:, 2:], low_noise_px), seen)
            length = np.bincount(renumbered)[renumbered]
            for label, part in (("tracks of two", length == 2), ("tracks of three or more", length >= 3)):
                adjust(f"3''. from the truth, detected pixels of the {label} only, true + {LOW_NOISE_PX:g} px "
                       f"elsewhere", vf_label, start_cam, true_poses, X_true,
                       np.where(part[:, None], obs[:, 2:], low_noise_px), seen)
            adjust("1'. from the truth, detected pixels, the tracks of three or more only (two-view tracks left "
                   "out)", vf_label, start_cam, true_poses, X_true, obs[:, 2:], length >= 3)
            adjust("1'. from the product's end, the same", vf_label, product, result.poses, result.points3d[used],
                   obs[:, 2:], length >= 3)
            for lo, hi in RINGS:    # which rings carry it: the detected pixels in one ring, true + noise elsewhere
                band = (ring >= lo) & (ring < hi)
                adjust(f"3''. from the truth, detected pixels at r / r_max {lo:.2f}-{hi:.2f}, true + "
                       f"{LOW_NOISE_PX:g} px elsewhere", vf_label, start_cam, true_poses, X_true,
                       np.where(band[:, None], obs[:, 2:], low_noise_px), seen)


def sphere_dot_faces(size: int, direction: np.ndarray, sigma_rad: float, amplitude: float = 200.0,
                     base: float = 60.0) -> np.ndarray:
    """Grey cube-map faces (6, S, S) float32 (core/synthetic/render.py's convention) of a Gaussian dot of angular
    ``sigma_rad`` on the sphere at the unit ``direction`` (3,) over a uniform ``base``."""
    from core.synthetic.render import FACE_FROM_CUBE

    f, c = size / 2.0, (size - 1) / 2.0
    gx, gy = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float), indexing="xy")
    q = np.stack([(gx - c) / f, (gy - c) / f, np.ones_like(gx)], axis=-1).reshape(-1, 3)
    faces = np.empty((6, size, size), np.float32)
    for k in range(6):
        d = q @ FACE_FROM_CUBE[k]
        angle = np.arccos(np.clip(d @ direction / np.linalg.norm(d, axis=1), -1.0, 1.0))
        faces[k] = (base + amplitude * np.exp(-0.5 * (angle / sigma_rad) ** 2)).reshape(size, size)
    return faces


def renderer_checks(case, sigma_px: float = 1.5) -> None:
    """kpbias18 (b): where the renderer puts a known ray, and where SIFT finds it. A dot (``sigma_px`` along the
    radius) at the ray of a pixel off the grid, rendered through ``case``'s lens with 1 and 4 x 4 rays per pixel:
    its intensity centroid and the nearest keypoint of the product's detector, radial / tangential px from
    ``camera.rays_to_pixels`` of the ray."""
    from core.features.points import detect_features
    from core.synthetic.lens_zoo import cubemap_face_size
    from core.synthetic.render import resample_cubemap

    cam, (W, H) = case.camera, case.image_size
    S = cubemap_face_size(cam)
    print(f"\n{case.name}: a dot of {sigma_px:g} px at a known ray (face {S} px)")
    print("| r / r_max | azimuth deg | θ deg | rays per pixel | centroid − truth radial, tangential px "
          "| SIFT − truth radial, tangential px (size) |")
    print("|---|---|---|---|---|---|")
    for ring in (0.1, 0.5, 0.8, 0.9):
        for phi in (0.0, 90.0):
            u = np.array([np.cos(np.radians(phi)), np.sin(np.radians(phi))])
            px0 = np.asarray(cam.view_field.center, float) + ring * cam.r_max * u + np.array([0.37, -0.21])
            h = int(8 * sigma_px + 3)
            if not (h < px0[0] < W - h - 1 and h < px0[1] < H - h - 1):
                continue
            ray = cam.pixels_to_rays(px0[None])[0]
            truth = cam.rays_to_pixels(ray[None])[0][0]
            r = float(np.hypot(*(px0 - cam.view_field.center)))
            sigma_rad = sigma_px * float(np.diff(cam.theta_of_r(np.array([r - 0.5, r + 0.5])))[0])
            faces = sphere_dot_faces(S, ray, sigma_rad)
            tangent = np.array([-u[1], u[0]])
            for k in (1, 4):
                img = resample_cubemap(faces, cam, (W, H), supersample=k).image.astype(float)
                x0, y0 = np.rint(px0).astype(int)
                win = np.clip(img[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1] - 60.0, 0.0, None)
                wy, wx = np.mgrid[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1]
                e = np.array([np.sum(win * wx), np.sum(win * wy)]) / np.sum(win) - truth
                feats = detect_features(cv2.cvtColor(np.clip(np.rint(img), 0, 255).astype(np.uint8),
                                                     cv2.COLOR_GRAY2BGR), cam.view_field)
                d = np.linalg.norm(feats.xy - truth, axis=1) if len(feats.xy) else np.zeros(0)
                if len(d) and d.min() < 3.0:
                    es = feats.xy[np.argmin(d)] - truth
                    sift = f"{es @ u:+.3f}, {es @ tangent:+.3f} ({feats.sizes[np.argmin(d)]:.1f})"
                else:
                    sift = "none within 3 px"
                print(f"| {ring:.2f} | {phi:.0f} | {np.degrees(np.arccos(ray[2])):.1f} | {k} x {k} "
                      f"| {e @ u:+.3f}, {e @ tangent:+.3f} | {sift} |")


def stretched_blob_check(draws: int = 20, seed: int = 0) -> None:
    """kpbias18 (c): SIFT's location (the product's detector) of a Gaussian blob stretched along x by the ratio a
    (the lens's (r / sin θ) / (dr/dθ) is 1-1.7 on the zoo), at a random sub-pixel position, 3 grey levels of noise,
    ``draws`` draws: the nearest keypoint's error along and across the stretch, mean ± sd px."""
    from core.features.points import detect_features
    from core.viewfield.precalibration import ViewField

    rng = np.random.default_rng(seed)
    n = 128
    gx, gy = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    vf = ViewField.circle(63.5, 63.5, 200.0)
    print("\n| blob σ px | stretch a | found | error along the stretch mean ± sd px | across | median size |")
    print("|---|---|---|---|---|---|")
    for sigma in (1.5, 3.0):
        for a in (1.0, 1.3, 1.7, 2.5):
            errors, sizes = [], []
            for _ in range(draws):
                c = 63.5 + rng.uniform(-0.5, 0.5, 2)
                img = 60 + 150 * np.exp(-0.5 * (((gx - c[0]) / (a * sigma)) ** 2 + ((gy - c[1]) / sigma) ** 2))
                img = np.clip(np.rint(img + rng.normal(0, 3, img.shape)), 0, 255).astype(np.uint8)
                feats = detect_features(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), vf)
                if len(feats.xy):
                    d = np.linalg.norm(feats.xy - c, axis=1)
                    if d.min() < 3 * a * sigma + 3:
                        errors.append(feats.xy[np.argmin(d)] - c)
                        sizes.append(feats.sizes[np.argmin(d)])
            e = np.array(errors).reshape(-1, 2)
            cells = (f"{e[:, 0].mean():+.3f} ± {e[:, 0].std():.3f} | {e[:, 1].mean():+.3f} ± {e[:, 1].std():.3f} "
                     f"| {np.median(sizes):.1f}") if len(e) else "– | – | –"
            print(f"| {sigma:g} | {a:g} | {len(e)}/{draws} | {cells} |")


def sampling_check(case, views, seed: int = zoo_bench.SEED) -> None:
    """kpbias18 (a): one zoo view of ``case`` rendered as render_lens_views does (no sensor noise) with k x k rays
    per image pixel, k = 1, 2, 3, against the converged k = 8 render of the same faces: the grey RMS and the
    product's SIFT keypoints' displacement (each keypoint to the nearest of the k = 8 render within 3 px)."""
    from scipy.spatial import cKDTree

    from core.features.points import detect_features
    from core.synthetic.lens_zoo import (GLARE_GREY, cubemap_face_size, room_cubemap, room_textures,
                                         vignetting_gain, zoo_poses)
    from core.synthetic.render import resample_cubemap
    from core.synthetic.scenes import RoomGeometry

    room = RoomGeometry()
    cam, (W, H) = case.camera, case.image_size
    S = cubemap_face_size(cam)
    textures = room_textures(room, seed)
    poses = zoo_poses(8, seed, room)
    gain = vignetting_gain(cam.view_field, (W, H), case.vignetting)
    print(f"\n{case.name}: rays per pixel against a converged render (face {S} px)")
    print("| view | k | grey RMS vs k = 8 | keypoints | with a counterpart within 3 px "
          "| displacement median / 90 % px | >= 1 px |")
    print("|---|---|---|---|---|---|---|")
    for v in views:
        centre, R = poses[v]
        faces = room_cubemap(room, textures, centre, S)
        renders = {}
        for k in (8, 1, 2, 3):
            img = resample_cubemap(faces, cam, (W, H), cube_from_cam=R, supersample=k).image.astype(np.float32)
            img = cv2.GaussianBlur(img, (0, 0), 0.7) * gain[..., None] + GLARE_GREY
            renders[k] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        tree = cKDTree(detect_features(renders[8], cam.view_field).xy)
        for k in (1, 2, 3):
            rms = np.sqrt(np.mean((renders[k].astype(float) - renders[8]) ** 2))
            d, _ = tree.query(detect_features(renders[k], cam.view_field).xy)
            m = d < 3.0
            print(f"| {v} | {k} | {rms:.2f} | {len(d)} | {100 * m.mean():.0f} % | {np.median(d[m]):.3f} / "
                  f"{np.quantile(d[m], 0.9):.3f} | {100 * np.mean(d[m] >= 1):.1f} % |")


def final_table(name: str, images, family: str, fov_deg, n_bins: int, exponents=(), truth=None,
                true_setup=None, run_suspects: bool = True, run_errors: bool = False) -> None:
    from core.pipeline.multi_view import sequence_project
    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.two_view.context import TwoViewOptions, default_sigma_px

    captured = {}
    detect_all = sequence_project.detect_all

    def capturing(*args, **kwargs):
        captured["features"] = detect_all(*args, **kwargs)
        return captured["features"]

    from core.pipeline.multi_view import sequence as sequence_module
    global_adjustments = []          # (observations, iterations, max_iterations, termination) of each global_bundle
    plain_adjust = sequence_module.bundle_adjust

    def recording(problem, options, *args, **kwargs):
        res = plain_adjust(problem, options, *args, **kwargs)
        global_adjustments.append((len(problem.observations), res.iterations, options.max_iterations, res.termination))
        return res

    sequence_project.detect_all = capturing
    sequence_module.bundle_adjust = recording
    t0 = time.process_time()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            project = zoo_bench.write_project(tmp, images, fov_deg)
            options = SequenceOptions(camera=family, two_view=TwoViewOptions(sigma_px=default_sigma_px(True)))
            result, _done = sequence_project.reconstruct_project(project, options)
    finally:
        sequence_project.detect_all = detect_all
        sequence_module.bundle_adjust = plain_adjust
    print("the product's global adjustments (observations, iterations / max, termination): "
          + "; ".join(f"{n}, {it} / {mx}, {term}" for n, it, mx, term in global_adjustments))
    feats = captured["features"]
    obs = result.tracks.obs
    point_of_track = np.full(result.tracks.n_tracks, -1, np.int64)
    point_of_track[result.point_track_ids] = np.arange(len(result.point_track_ids))
    rows = np.flatnonzero(result.observation_inlier & (point_of_track[obs[:, 0].astype(np.int64)] >= 0))
    img = obs[rows, 1].astype(np.int64)
    res = np.full((len(rows), 2), np.nan)
    sizes = np.full(len(rows), np.nan)
    for k in np.unique(img):
        sel = img == k
        X = result.points3d[point_of_track[obs[rows[sel], 0].astype(np.int64)]]
        px, _vis = result.cameras[k].rays_to_pixels(result.poses[k].apply(X))
        res[sel] = px - obs[rows[sel], 2:]
        sizes[sel] = sizes_at(feats[k], obs[rows[sel], 2:])
    ok = np.isfinite(sizes) & np.isfinite(res).all(axis=1)
    res, sizes = res[ok], sizes[ok]
    edges = bins_of(sizes, n_bins)
    b = np.clip(np.searchsorted(edges, sizes, side="right") - 1, 0, len(edges) - 2)
    print(f"\n{name}, final adjustment: {len(res)} inlier observations (sizes of {ok.mean():.3f} found), verdict "
          f"{result.verdict.status}, RMS {result.rms_reprojection_px:.3f} px, CPU {time.process_time() - t0:.0f} s")
    print("| size bin px | observations | median size | σ = RMS per coordinate px | σ_med = median|r|/1.1774 px |")
    print("|---|---|---|---|---|")
    norm = np.linalg.norm(res, axis=1)
    for k in range(len(edges) - 1):
        sel = b == k
        print(f"| {edges[k]:.1f}-{edges[k + 1]:.1f} | {sel.sum()} | {np.median(sizes[sel]):.1f} "
              f"| {np.sqrt(np.mean(res[sel] ** 2)):.3f} | {np.median(norm[sel]) / 1.1774:.3f} |")
    a, p = fit_power(lambda p: sizes ** (2 * p), norm ** 2, np.full(len(norm), 2.0))
    print(f"fit σ(s) = {a:.4f} s^{p:.2f}; residual coordinates: flat: {shape(res.reshape(-1))}; "
          f"over σ(s): {shape((res / (a * sizes[:, None] ** p)).reshape(-1))}")
    tail = norm > 3.72 * np.median(norm) / 1.1774
    track = obs[rows[ok], 0].astype(np.int64)
    tail_in_track = np.bincount(track, weights=tail.astype(float), minlength=result.tracks.n_tracks)[track]
    length = np.bincount(track, minlength=result.tracks.n_tracks)[track]
    # under independence, another observation of a tail observation's track is in the tail with the tail's share
    others = length[tail] - 1
    print(f"tail (|r| > 3.72 σ_med): {100 * tail.mean():.1f} % of the observations; of its observations "
          f"{100 * np.mean(tail_in_track[tail] >= 2):.1f} % share their track with another tail observation "
          f"({100 * np.mean(1 - (1 - tail.mean()) ** others):.1f} % if independent); median track length "
          f"{np.median(length[tail]):.0f} (tail) / {np.median(length[~tail]):.0f} (the others)")
    core = norm < 3.0 * np.median(norm) / 1.1774
    a_c, p_c = fit_power(lambda p: sizes[core] ** (2 * p), norm[core] ** 2, np.full(int(core.sum()), 2.0))
    print(f"the same fit on the core (|r| < 3 σ_med): σ(s) = {a_c:.4f} s^{p_c:.2f}")
    if true_setup is not None and run_errors:
        case, true_poses = true_setup
        px_cmp = zoo_bench.compared_pixels(np.asarray(case.camera.view_field.center, float), 0.95 * case.camera.r_max)
        err = np.degrees(np.abs(np.arccos(np.clip(result.cameras[0].pixels_to_rays(px_cmp)[:, 2], -1.0, 1.0))
                                - np.arccos(np.clip(case.camera.pixels_to_rays(px_cmp)[:, 2], -1.0, 1.0))))
        print(f"the product's θ(r) error within 0.95 r_max: {np.median(err):.3f} / {err.max():.3f} deg (median / max)")
        # the inlier observations only: an outlier of a track would pull its triangulated true point
        tt = track_truth(result, rows, point_of_track, case.camera, true_poses)
        error_table(tt, case.camera, feats, name)
    if true_setup is not None and run_suspects:
        suspects(result, np.flatnonzero(point_of_track[obs[:, 0].astype(np.int64)] >= 0), point_of_track,
                 *true_setup)
    if len(exponents):
        with_point = np.flatnonzero(point_of_track[obs[:, 0].astype(np.int64)] >= 0)
        every = np.full(len(with_point), np.nan)
        for k in np.unique(obs[with_point, 1].astype(np.int64)):
            sel = obs[with_point, 1] == k
            every[sel] = sizes_at(feats[k], obs[with_point[sel], 2:])
        if np.isnan(every).any():
            print(f"weighted refits skipped: {int(np.isnan(every).sum())} observations without a keypoint size")
            return
        rel = every / np.median(every)
        all_rows = np.ones(len(with_point), bool)
        variants = [(f"σ ∝ s^{p:g}", all_rows, rel ** (-float(p))) for p in exponents]
        # the tracks holding two or more tail observations of the final residuals, left out whole
        tail_tracks = np.unique(track[tail & (tail_in_track >= 2)])
        off = np.isin(obs[with_point, 0].astype(np.int64), tail_tracks)
        variants.append((f"without the {len(tail_tracks)} tracks of two or more tail observations "
                         f"({int(off.sum())} observations)", ~off, np.ones(len(with_point))))
        refits(result, with_point, point_of_track, variants, truth)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["clipped top/bottom, carpet at the rim", "circle inside",
                                                    "fisheye2"])
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--gate", type=float, default=3.0, help="px: the truth table's matches within this of the truth")
    ap.add_argument("--bins", type=int, default=6)
    ap.add_argument("--no-final", action="store_true", help="the truth tables only")
    ap.add_argument("--refit-exponents", type=float, nargs="*", default=[],
                    help="the final adjustment again from its end, weighted by σ ∝ s^p for each p (0: unweighted)")
    ap.add_argument("--suspects", action="store_true",
                    help="zoo cases: the final adjustment from the truth, the rung's floor, the true pixels")
    ap.add_argument("--no-truth-table", action="store_true", help="skip the truth tables")
    ap.add_argument("--render-supersample", type=int, default=1,
                    help="zoo cases: render k x k rays per pixel, averaged (1: the zoo's cached images)")
    ap.add_argument("--face-supersample", type=int, default=1, help="zoo cases: the cube faces' rays per pixel")
    ap.add_argument("--renderer-checks", action="store_true",
                    help="zoo cases: a dot at a known ray through the renderer and SIFT, stretched blobs, and the "
                         "keypoints' displacement by the rays per pixel (views --sampling-views)")
    ap.add_argument("--sampling-views", type=int, nargs="*", default=[1, 5])
    ap.add_argument("--errors", action="store_true",
                    help="zoo cases: each track observation's detected - true pixel, radial and tangential, by cut")
    args = ap.parse_args()
    from core.io.ocamcalib import read_ocamcalib
    from core.synthetic.lens_zoo import lens_zoo

    zoo = {c.name: c for c in lens_zoo(args.width)}
    if args.renderer_checks:
        stretched_blob_check()
    for name in args.cases:
        if name == "fisheye2":
            images = [cv2.imread(str(zoo_bench.OMNI / "ocamcalib_fisheye2" / f"Fisheye2_{k}.jpg"), cv2.IMREAD_UNCHANGED)
                      for k in range(1, 16)]
            if not args.no_final:
                ocam = read_ocamcalib(zoo_bench.FISHEYE2_CALIB)
                row_c, col_c = ocam.center_rc
                truth = (lambda px: np.arccos(np.clip(ocam.pixels_to_rays(px)[:, 2], -1.0, 1.0)), (col_c, row_c), 250.0)
                final_table("fisheye2 15", images, "fisheye", 180.0, args.bins, args.refit_exponents, truth)
            continue
        case = zoo[name]
        if args.renderer_checks:
            renderer_checks(case)
            sampling_check(case, args.sampling_views)
            continue
        if args.render_supersample == 1 and args.face_supersample == 1:
            images = zoo_bench.zoo_images(case, args.width, args.views)
        else:
            from core.synthetic.lens_zoo import render_lens_views
            images = render_lens_views(case, args.views, seed=zoo_bench.SEED, supersample=args.render_supersample,
                                       face_supersample=args.face_supersample)
        if not args.no_truth_table:
            truth_table(case, args.width, args.views, args.gate, args.bins, images)
        true_setup = None
        if args.suspects or args.errors:
            from core.geometry.transforms import Rigid3
            from core.synthetic.lens_zoo import zoo_poses
            true_setup = (case, [Rigid3(R.T, -R.T @ c) for c, R in zoo_poses(args.views, zoo_bench.SEED)])
        if not args.no_final:
            final_table(f"{name}, {args.width} px", images,
                        case.camera.model.family, None, args.bins, args.refit_exponents,
                        (lambda px, c=case.camera: np.arccos(np.clip(c.pixels_to_rays(px)[:, 2], -1.0, 1.0)),
                         case.camera.view_field.center, 0.95 * case.camera.r_max), true_setup, args.suspects,
                        args.errors)


if __name__ == "__main__":
    main()

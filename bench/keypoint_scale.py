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

Run: .venv/bin/python bench/keypoint_scale.py [--cases 'circle inside' 'clipped top/bottom, carpet at the rim'
fisheye2] [--width 480] [--views 8] [--refit-exponents 0 0.1 0.5 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import lens_zoo as zoo_bench  # noqa: E402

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


def truth_table(case, width: int, views: int, gate: float, n_bins: int) -> None:
    from core.parallel import SerialExecutor
    from core.pipeline.multi_view.sequence_project import detect_all

    images = zoo_bench.zoo_images(case, width, views)
    feats = detect_all(images, [case.camera.view_field] * views, executor=SerialExecutor())
    _poses, pairs = zoo_bench.true_matches(case, width, views)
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


def final_table(name: str, images, family: str, fov_deg, n_bins: int, exponents=(), truth=None) -> None:
    from core.io.project import new_project
    from core.pipeline.multi_view import sequence_project
    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.two_view.context import TwoViewOptions, default_sigma_px

    captured = {}
    detect_all = sequence_project.detect_all

    def capturing(*args, **kwargs):
        captured["features"] = detect_all(*args, **kwargs)
        return captured["features"]

    sequence_project.detect_all = capturing
    t0 = time.process_time()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            paths = []
            for k, img in enumerate(images):
                paths.append(Path(tmp) / f"view_{k}.png")
                cv2.imwrite(str(paths[-1]), img)
            project = replace(new_project(tmp, paths), fov_deg=fov_deg)
            options = SequenceOptions(camera=family, two_view=TwoViewOptions(sigma_px=default_sigma_px(True)))
            result, _done = sequence_project.reconstruct_project(project, options)
    finally:
        sequence_project.detect_all = detect_all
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
    args = ap.parse_args()
    from core.io.ocamcalib import read_ocamcalib
    from core.synthetic.lens_zoo import lens_zoo

    zoo = {c.name: c for c in lens_zoo(args.width)}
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
        truth_table(case, args.width, args.views, args.gate, args.bins)
        if not args.no_final:
            final_table(f"{name}, {args.width} px", zoo_bench.zoo_images(case, args.width, args.views),
                        case.camera.model.family, None, args.bins, args.refit_exponents,
                        (lambda px, c=case.camera: np.arccos(np.clip(c.pixels_to_rays(px)[:, 2], -1.0, 1.0)),
                         case.camera.view_field.center, 0.95 * case.camera.r_max))


if __name__ == "__main__":
    main()

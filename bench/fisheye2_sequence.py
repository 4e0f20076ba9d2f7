"""Many-view self-calibration of the real fish-eye of ../shared/data/omni/ocamcalib_fisheye2 against its
OCamCalib calibration (issue 3: do many views land on OCamCalib's theta(r)?).

Fully automatic from the 15 images: view fields detected (one mean view field when all agree within
:data:`core.viewfield.precalibration.MERGE_TOLERANCE`), features detected once per image and matched for all 105
pairs with the product's matcher (:data:`core.features.guided.STRONG_FEATURES`, as in ``autocalibrate_images``).
A pair "matches" by the matcher's own coherence count: tentative matches with at least 2 neighbours moving with
them (:func:`core.pipeline.multi_view.view_graph.coherent_counts`, radius 0.15 r_max). The image order is the path
through all images with the largest total count (:func:`core.pipeline.multi_view.view_graph.best_path`); the pairs are the
consecutive ones plus every (k, k+2) with at least :data:`EXTRA_MIN_SUPPORT` coherent matches (extra tracks).
Then :func:`core.pipeline.multi_view.sequence.reconstruct_sequence` (fish-eye, sigma 1 px, open), and the global bundle
adjustment again from its result for each lens model of the two-view ladder (equisolid, Kannala–Brandt
(f, k1), (f, k1, k2), the full polynomial) on the final inlier observations, compared by BIC
(:mod:`core.pipeline.two_view.lens_choice`'s definition).

Run: .venv/bin/python bench/fisheye2_sequence.py [--images 1,2,3 (file numbers, a subset)] [--refine-centre] [--no-lens-choice]
     [--max-iterations 400]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.autocal import FISHEYE2, ladder_label, ocamcalib_theta  # noqa: E402
from core.cameras.base import Camera  # noqa: E402
from core.io.images import read_image  # noqa: E402
from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust  # noqa: E402
from core.pipeline.two_view.lens_choice import FISHEYE_LADDER, start_camera  # noqa: E402
from core.pipeline.multi_view.sequence import SequenceOptions, SequenceResult, reconstruct_sequence  # noqa: E402
from core.pipeline.multi_view.sequence_project import match_all_pairs  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions  # noqa: E402
from core.pipeline.multi_view.view_graph import (EXTRA_MIN_SUPPORT, MIN_NEIGHBOURS, SUPPORT_RADIUS,  # noqa: E402
                                      PairChoice, choose_pairs, coherent_counts, pair_xy)
from core.viewfield.detect import detect_view_field  # noqa: E402
from core.viewfield.precalibration import ViewField, shared_view_fields  # noqa: E402

CALIB = FISHEYE2 / "calib_results.txt"
IMAGE_SIZE = (748, 480)
#: the lens models compared in the global adjustment (labels of FISHEYE_LADDER)
MODELS = ("equisolid", "kannala_brandt(f, k1)", "kannala_brandt(f, k1, k2)", "kannala_brandt")


def common_view_field(vfs: list[ViewField]) -> ViewField | list[ViewField]:
    """The merged view field when the product merges all detections into one
    (:func:`core.viewfield.precalibration.shared_view_fields`), else the list."""
    merged = shared_view_fields(vfs)
    return merged[0] if all(v == merged[0] for v in merged) else merged


def theta_errors_deg(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """Signed theta(pixel) - OCamCalib theta(pixel) in degrees, (N,)."""
    rays = camera.pixels_to_rays(pixels)
    return np.degrees(np.arccos(np.clip(rays[:, 2], -1, 1)) - ocamcalib_theta(pixels, CALIB))


def disk_pixels(vf: ViewField, fraction: float = 0.95, step: float = 4.0) -> np.ndarray:
    """Pixels (N, 2) of the image on a grid with precalibrated radius <= fraction r_max."""
    xs, ys = np.meshgrid(np.arange(0, IMAGE_SIZE[0], step), np.arange(0, IMAGE_SIZE[1], step))
    px = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    r = np.linalg.norm(vf.to_precalibrated(px), axis=1)
    return px[r <= fraction * vf.r_max]


def stats(err: np.ndarray) -> str:
    a = np.abs(err)
    return f"median {np.median(a):5.2f}  max {a.max():5.2f}  (signed median {np.median(err):+5.2f})"


def refit_models(result: SequenceResult, max_iterations: int) -> list[dict]:
    """The global adjustment again from the final poses and points, squared loss on the final inlier
    observations, for each lens model of MODELS (centre fixed); BIC = chi2 / s2 + k ln(n) with s2 of the
    richest model."""
    tracks = result.tracks
    obs = tracks.obs[result.observation_inlier]
    point_of_track = np.full(tracks.n_tracks, -1, np.int64)
    point_of_track[result.point_track_ids] = np.arange(len(result.point_track_ids))
    p = point_of_track[obs[:, 0].astype(np.int64)]
    obs, p = obs[p >= 0], p[p >= 0]
    seen_twice = np.bincount(p, minlength=len(result.points3d)) >= 2
    obs, p = obs[seen_twice[p]], p[seen_twice[p]]
    keep = np.flatnonzero(seen_twice)
    new_index = np.full(len(result.points3d), -1, np.int64)
    new_index[keep] = np.arange(len(keep))
    points = result.points3d[keep]
    ba_obs = np.column_stack([obs[:, 1], new_index[p], obs[:, 2:]])
    ladder = {label: (name, zero) for label, name, zero in FISHEYE_LADDER}
    rows = []
    for label in MODELS:
        name, zero = ladder[label]
        t0 = time.perf_counter()
        start, start_err = start_camera(result.camera, name, zero)
        # observations the start camera cannot project (a lower-order start near the rim) are left out
        visible = np.zeros(len(ba_obs), bool)
        for v, pose in enumerate(result.poses):
            sel = np.flatnonzero(ba_obs[:, 0] == v)
            X = points[ba_obs[sel, 1].astype(np.int64)] @ pose.R.T + pose.t
            visible[sel] = start.rays_to_pixels(X / np.linalg.norm(X, axis=1, keepdims=True))[1]
        use = ba_obs[visible]
        counts = np.bincount(use[:, 1].astype(np.int64), minlength=len(points))
        use = use[counts[use[:, 1].astype(np.int64)] >= 2]
        kept = np.unique(use[:, 1].astype(np.int64))
        remap = np.full(len(points), -1, np.int64)
        remap[kept] = np.arange(len(kept))
        use = np.column_stack([use[:, 0], remap[use[:, 1].astype(np.int64)], use[:, 2:]])
        problem = BundleProblem(start, list(result.poses), points[kept], use)
        res = bundle_adjust(problem, BundleOptions(loss="linear", freeze_intrinsics=("centre",), freeze_params=zero,
                                                   max_iterations=max_iterations, pose_std=False, refit_inliers=False))
        e = res.residuals[np.isfinite(res.residuals).all(axis=1)]
        rows.append({"label": label, "camera": res.cameras[0], "points": len(kept), "chi2": float(np.sum(e * e)),
                     "n": int(e.size),
                     "k": len(start.params) - len(zero), "rms": float(np.sqrt(np.mean(e * e))),
                     "iterations": res.iterations, "termination": res.termination,
                     "seconds": time.perf_counter() - t0, "start_err": start_err})
    richest = max(rows, key=lambda r: r["k"])
    dof = richest["n"] - (3 * richest["points"] + 6 * (len(result.poses) - 1) - 1 + richest["k"])
    s2 = richest["chi2"] / max(dof, 1)
    for r in rows:
        r["bic"] = r["chi2"] / s2 + r["k"] * math.log(r["n"])
    return rows


def run(file_numbers: list[int], refine_centre: bool = False, max_iterations: int = 400,
        lens_choice: bool = True) -> SequenceResult:
    t_start = time.perf_counter()
    n = len(file_numbers)
    images = [read_image(FISHEYE2 / f"Fisheye2_{k}.jpg") for k in file_numbers]
    vfs = [detect_view_field(im).view_field for im in images]
    vf = common_view_field(vfs)
    vf0 = vf if isinstance(vf, ViewField) else vf[0]
    per_image = [vf] * n if isinstance(vf, ViewField) else list(vf)
    matches = match_all_pairs(images, per_image, n)
    S = coherent_counts(matches, per_image)
    t_match = time.perf_counter() - t_start
    print(f"view field: {'one mean' if isinstance(vf, ViewField) else 'per image'}, centre "
          f"({vf0.center[0]:.1f}, {vf0.center[1]:.1f}), r_max {vf0.r_max:.1f} px; {len(matches)} pairs "
          f"matched in {t_match:.1f} s (features of the product's matcher, once per image)")
    iu = np.triu_indices(n, 1)
    ranked = sorted(zip(S[iu], iu[0], iu[1]))
    print(f"coherent matches per pair (>= {MIN_NEIGHBOURS} neighbours within {SUPPORT_RADIUS} r_max): "
          f"min {ranked[0][0]}, median {int(np.median(S[iu]))}, max {ranked[-1][0]}")
    weak = ranked[:min(18, len(ranked))]
    print("  weakest pairs (files): " + ", ".join(f"{file_numbers[i]}-{file_numbers[j]}:{s}" for s, i, j in weak))
    # always the best path (never the file order), open
    order, chosen = choose_pairs(S, PairChoice(keep_order_min_support=int(S.max()) + 1, closing=False))
    links = [int(S[a, b]) for a, b in zip(order[:-1], order[1:])]
    print(f"image order (files): {[file_numbers[k] for k in order]}; coherent matches of the consecutive pairs "
          f"{links}")
    seq_pairs = [(a, b, pair_xy(matches, order[a], order[b])) for a, b in chosen]
    print(f"pairs: {n - 1} consecutive + {len(seq_pairs) - (n - 1)} (k, k+2) with >= {EXTRA_MIN_SUPPORT} "
          f"coherent")
    seq_vf = vf if isinstance(vf, ViewField) else [vf[k] for k in order]
    options = SequenceOptions(camera="fisheye", two_view=TwoViewOptions(sigma_px=1.0), closed=False,
                              refine_centre=refine_centre, max_iterations=max_iterations, lens_choice=lens_choice)
    t0 = time.perf_counter()
    result = reconstruct_sequence(seq_pairs, n, seq_vf, IMAGE_SIZE, 180.0, options)
    t_seq = time.perf_counter() - t0

    print("\nper pair (two-view lens; theta - OCamCalib in deg over its inlier pixels of the first image; "
          "vs BA: median of theta - theta of the final many-view lens over the same pixels)")
    print(f"{'pair (files)':>13s} {'tent.':>5s} {'inl.':>5s} {'lens':26s} {'f':>7s} {'k1':>8s} {'rms px':>6s} "
          f"{'|err| med':>9s} {'|err| max':>9s} {'signed med':>10s} {'vs BA':>6s}")
    vs_ba = []
    for s in result.pairs:
        label = f"{file_numbers[order[s.i]]}-{file_numbers[order[s.j]]}"
        if s.two_view is None:
            print(f"{label:>13s} FAILED: {s.error}")
            continue
        tv = s.two_view
        err = theta_errors_deg(tv.camera, tv.matches[tv.inlier_mask, :2])
        ba_err = theta_errors_deg(result.camera, tv.matches[tv.inlier_mask, :2])
        k1 = tv.camera.params[1] if len(tv.camera.params) > 1 else float("nan")
        print(f"{label:>13s} {len(s.matches):5d} {int(tv.inlier_mask.sum()):5d} {ladder_label(tv):26s} "
              f"{tv.camera.params[0]:7.2f} {k1:8.4f} {tv.rms_reprojection_px:6.3f} {np.median(np.abs(err)):9.2f} "
              f"{np.abs(err).max():9.2f} {np.median(err):+10.2f} {np.median(err - ba_err):+6.2f}")
        vs_ba.append(float(np.median(err - ba_err)))
    print(f"  two-view lenses around the many-view one: signed medians {min(vs_ba):+.2f}..{max(vs_ba):+.2f} deg, "
          f"RMS {math.sqrt(np.mean(np.square(vs_ba))):.2f}, median |.| {np.median(np.abs(vs_ba)):.2f} "
          f"({len(vs_ba)} pairs)")
    avg = result.averaged
    grid = disk_pixels(result.camera.view_field)
    print(f"\naveraged lens: {avg.camera.model.name} {np.round(avg.camera.params, 4).tolist()} "
          f"({int(avg.used_mask.sum())} of {len(avg.used_mask)} pairs; theta(r_max) spread "
          f"{avg.theta_max_spread_deg:.2f} deg); theta error over r <= 0.95 r_max: "
          f"{stats(theta_errors_deg(avg.camera, grid))}")

    cam = result.camera
    obs = result.tracks.obs[result.observation_inlier]
    first = obs[obs[:, 1] == 0, 2:]
    ba = [st for st in result.steps if st["name"].startswith("global bundle adjustment")][-1]
    print(f"\nFINAL global BA: centre ({cam.view_field.center[0]:.2f}, {cam.view_field.center[1]:.2f}) "
          f"{'free' if refine_centre else 'fixed'}; {cam.model.name} {np.round(cam.params, 5).tolist()} "
          f"({ba['iterations']} iterations, {ba['termination']})")
    print(f"  views {result.n_images}, tracks {result.tracks.n_tracks}, points {len(result.points3d)}, "
          f"observations {len(result.tracks.obs)} ({int(result.observation_inlier.sum())} inliers), RMS "
          f"reprojection {result.rms_reprojection_px:.3f} px; sequence {t_seq:.1f} s, total "
          f"{time.perf_counter() - t_start:.1f} s")
    print(f"  theta - OCamCalib over the track pixels of image 1 of the order (file "
          f"{file_numbers[order[0]]}, {len(first)}): {stats(theta_errors_deg(cam, first))}")
    print(f"  over all inlier track pixels ({len(obs)}): {stats(theta_errors_deg(cam, obs[:, 2:]))}")
    print(f"  over r <= 0.95 r_max (grid, {len(grid)} pixels): {stats(theta_errors_deg(cam, grid))}")
    inner = disk_pixels(cam.view_field, 0.85)
    print(f"  over r <= 0.85 r_max (grid, {len(inner)} pixels): {stats(theta_errors_deg(cam, inner))}")
    if 1 in file_numbers:
        k1 = order.index(file_numbers.index(1))
        own = obs[obs[:, 1] == k1, 2:]
        print(f"  over the track pixels of file Fisheye2_1 (view {k1}, {len(own)}): "
              f"{stats(theta_errors_deg(cam, own))}")
    for st in result.steps:
        if st["name"].startswith("lens model choice, all views"):
            best = min(st["bic"].values())
            print(f"  many-view lens choice: {st['message']}; BIC - min "
                  + ", ".join(f"{k} {v - best:.1f}" for k, v in st["bic"].items())
                  + f"; added coefficients' |value| / std {st['added_sigmas']}")
    for w in result.warnings:
        print(f"  warning: {w}")
    print("\ntheta(r) - OCamCalib (deg) by precalibrated radius, final camera (grid pixels; OCamCalib is "
          "not radially symmetric about our centre, so min..max per ring)")
    r_grid = np.linalg.norm(cam.view_field.to_precalibrated(grid), axis=1)
    err_grid = theta_errors_deg(cam, grid)
    edges = np.linspace(0.0, 0.95 * cam.r_max, 11)
    print(f"{'r px':>11s} {'theta deg':>9s} {'err med':>8s} {'min':>7s} {'max':>7s}")
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (r_grid >= lo) & (r_grid < hi)
        if not sel.any():
            continue
        th = math.degrees(float(cam.theta_of_r(np.array([0.5 * (lo + hi)]))[0]))
        print(f"{lo:5.0f}-{hi:<5.0f} {th:9.1f} {np.median(err_grid[sel]):+8.2f} {err_grid[sel].min():+7.2f} "
              f"{err_grid[sel].max():+7.2f}")

    print("\nlens models in the global adjustment (squared loss on the final inliers, centre fixed)")
    print(f"{'model':26s} {'k':>2s} {'params':44s} {'rms px':>7s} {'BIC - min':>10s} {'|err| med':>9s} "
          f"{'|err| max':>9s} {'n':>6s} {'it':>3s} {'s':>5s} termination")
    rows = refit_models(result, 2 * max_iterations)
    best = min(r["bic"] for r in rows)
    for r in rows:
        e = theta_errors_deg(r["camera"], grid)
        print(f"{r['label']:26s} {r['k']:2d} {str(np.round(r['camera'].params, 4).tolist()):44s} {r['rms']:7.4f} "
              f"{r['bic'] - best:10.1f} {np.median(np.abs(e)):9.2f} {np.abs(e).max():9.2f} {r['n']:6d} "
              f"{r['iterations']:3d} {r['seconds']:5.1f} {r['termination']}")
    print(f"  (n: residuals used; BIC prefers {min(rows, key=lambda r: r['bic'])['label']})")
    return result


def main() -> None:
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", default=",".join(str(k) for k in range(1, 16)),
                    help="file numbers of the images to use (default all 15)")
    ap.add_argument("--refine-centre", action="store_true", help="free view-field centre in the global adjustment")
    ap.add_argument("--no-lens-choice", action="store_true",
                    help="keep the averaged lens model (SequenceOptions.lens_choice=False: the baseline)")
    ap.add_argument("--max-iterations", type=int, default=400,
                    help="of each global adjustment (SequenceOptions.max_iterations); the model refits get twice")
    args = ap.parse_args()
    run([int(v) for v in args.images.split(",")], args.refine_centre, args.max_iterations, not args.no_lens_choice)


if __name__ == "__main__":
    main()

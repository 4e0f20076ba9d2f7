"""Benchmark: point matching on the real fish-eye images of ../shared/data/omni/ocamcalib_fisheye2.

For each image pair it runs, in the same process, the baseline (plain SIFT inside the view field,
ratio 0.8, mutual check: ``FeatureOptions()``) and the strong matcher (CLAHE, low contrast
threshold, RootSIFT, ratio 0.9, then guided matching along the epipolar curves of a first E:
:func:`core.features.guided.match_two_views`), and judges both against the OCamCalib calibration
shipped with the images: rays from ``calib_results.txt``, E by RANSAC (EssentialOnRaysEstimator),
inliers at sqrt(eq. 11) <= 0.3 deg, inliers per bucketing ring. Prints a markdown table and the
ratios strong / baseline.

    .venv/bin/python bench/matching.py [--rectified] [--approx-fov-deg F] [--pairs 1-2,1-9,...]

--rectified detects on perspective cut-outs (core.features.rectify) through the equi-angular camera
of the nominal field of view; --approx-fov-deg runs guided matching through that approximate camera
instead of the calibration (thresholds 2 / 1.5 deg), as before autocalibration.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.features.diagnostics import match_diagnostics  # noqa: E402
from core.features.guided import STRONG_FEATURES, GuidedOptions, match_two_views  # noqa: E402
from core.features.points import FeatureOptions, detect_features, match_features  # noqa: E402
from core.geometry.essential import pose_from_essential  # noqa: E402
from core.geometry.rotations import rotation_angle  # noqa: E402
from core.features.rectify import detect_rectified, rectified_views  # noqa: E402
from core.io.ocamcalib import read_ocamcalib  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
#: The view field of these images: core.viewfield.detect gives circles of radius 283-286 px centred
#: within 2 px of (386.5, 240); the OCamCalib centre is (385.8, 241.0).
VIEW_FIELD = ViewField.circle(386.5, 240.0, 284.0)
IMAGE_SIZE = (748, 480)
TRIPLETS = ((1, 2, 3), (4, 5, 6), (7, 8, 9), (13, 14, 15), (1, 9, 12))
DEFAULT_PAIRS = ((1, 2), (2, 3), (4, 5), (5, 6), (7, 8), (8, 9), (10, 11), (11, 12), (13, 14),
                 (14, 15), (1, 9), (3, 12), (2, 10), (6, 14))


def load_images() -> dict[int, np.ndarray]:
    imgs = {}
    for k in range(1, 16):
        img = cv2.imread(str(DATA / f"Fisheye2_{k}.jpg"), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"cannot read {DATA / f'Fisheye2_{k}.jpg'}")
        imgs[k] = img
    return imgs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rectified", action="store_true")
    ap.add_argument("--approx-fov-deg", type=float, default=None)
    ap.add_argument("--nominal-fov-deg", type=float, default=185.0)
    ap.add_argument("--pairs", default=None)
    args = ap.parse_args(argv)
    pairs = DEFAULT_PAIRS if args.pairs is None else tuple(
        tuple(int(v) for v in p.split("-")) for p in args.pairs.split(","))
    cv2.setNumThreads(1)
    imgs = load_images()
    ocam = read_ocamcalib(DATA / "calib_results.txt")
    vf = VIEW_FIELD
    nominal = Camera(make_model("equiangular", theta_max=math.radians(args.nominal_fov_deg / 2),
                                r_max=vf.r_max), [], vf)
    guide_camera, gopt = ocam, GuidedOptions()
    if args.approx_fov_deg is not None:
        guide_camera = Camera(make_model("equiangular", theta_max=math.radians(args.approx_fov_deg / 2),
                                         r_max=vf.r_max), [], vf)
        gopt = GuidedOptions(first_threshold_rad=math.radians(2.0),
                             guided_threshold_rad=math.radians(1.5),
                             final_threshold_rad=math.radians(1.5))
    views = rectified_views(nominal, vf, margin_px=STRONG_FEATURES.margin_px) if args.rectified else None
    base_opt = FeatureOptions()

    def detect(img):
        if views is not None:
            return detect_rectified(img, nominal, vf, STRONG_FEATURES, views=views)
        return detect_features(img, vf, STRONG_FEATURES)

    print(f"| pair | baseline tentative | baseline inliers | tentative (first) | first inliers | "
          f"guided tentative | guided inliers | inlier ratio | inliers per ring | cells covered | "
          f"wall s | cpu s |")
    print("|" + "---|" * 12)
    totals = []
    for i, j in pairs:
        b = match_features(detect_features(imgs[i], vf, base_opt), detect_features(imgs[j], vf, base_opt),
                           base_opt)
        db = match_diagnostics(b.xy, ocam, vf, IMAGE_SIZE, scores=b.scores)
        t0, c0 = time.perf_counter(), time.process_time()
        res = match_two_views(imgs[i], imgs[j], vf, guide_camera, options=gopt,
                              features=(detect(imgs[i]), detect(imgs[j])))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        d0 = match_diagnostics(res.tentative.xy, ocam, vf, IMAGE_SIZE, scores=res.tentative.scores)
        d = match_diagnostics(res.matches.xy, ocam, vf, IMAGE_SIZE, scores=res.matches.scores)
        rings = "/".join(str(int(v)) for v in d.ring_inliers)
        cover = "/".join(f"{v:.2f}" for v in d.ring_coverage)
        print(f"| {i}-{j} | {db.n_tentative} | {db.n_inliers} | {d0.n_tentative} | {d0.n_inliers} | "
              f"{d.n_tentative} | {d.n_inliers} | {d.inlier_ratio:.2f} | {rings} | {cover} | "
              f"{wall:.2f} | {cpu:.2f} |", flush=True)
        totals.append((db.n_inliers, d0.n_inliers, d.n_tentative, d.n_inliers, d.inlier_ratio, wall, cpu,
                       int(d.ring_inliers.min())))
    t = np.array(totals, dtype=float)
    print()
    print(f"pairs: {len(t)}; guided tentative min {t[:, 2].min():.0f} median {np.median(t[:, 2]):.0f}; "
          f"inlier ratio min {t[:, 4].min():.2f}; fewest inliers in a ring {t[:, 7].min():.0f}; "
          f"wall s median {np.median(t[:, 5]):.2f} max {t[:, 5].max():.2f}; "
          f"cpu s median {np.median(t[:, 6]):.2f} max {t[:, 6].max():.2f}")
    if args.pairs is None:
        print()
        print("Independent check of the final models (guided matching could follow a wrong first E): "
              "rotations from the final E of three pairs must compose, R_ik = R_jk R_ij.")
        print("| triplet | rotation i->k (deg) | composition error, strong (deg) | baseline (deg) | "
              "inliers ij/jk/ik strong | baseline |")
        print("|---|---|---|---|---|---|")

        def rotation(xy, scores):
            dm = match_diagnostics(xy, ocam, vf, IMAGE_SIZE, scores=scores)
            if dm.E is None:
                return np.full((3, 3), np.nan), 0
            inl = xy[dm.inlier_mask]
            return pose_from_essential(dm.E, ocam.pixels_to_rays(inl[:, :2]),
                                       ocam.pixels_to_rays(inl[:, 2:]))[0], dm.n_inliers

        for i, j, k in TRIPLETS:
            Rs, Rb, ns, nb = {}, {}, [], []
            for a, c in ((i, j), (j, k), (i, k)):
                m = match_two_views(imgs[a], imgs[c], vf, guide_camera, options=gopt,
                                    features=(detect(imgs[a]), detect(imgs[c])))
                Rs[(a, c)], n = rotation(m.matches.xy, m.matches.scores)
                ns.append(n)
                b = match_features(detect_features(imgs[a], vf, base_opt),
                                   detect_features(imgs[c], vf, base_opt), base_opt)
                Rb[(a, c)], n = rotation(b.xy, b.scores)
                nb.append(n)
            err = [math.degrees(rotation_angle(R[(i, k)].T @ R[(j, k)] @ R[(i, j)])) for R in (Rs, Rb)]
            print(f"| {i}-{j}-{k} | {math.degrees(rotation_angle(Rs[(i, k)])):.1f} | {err[0]:.2f} | "
                  f"{err[1]:.2f} | {'/'.join(map(str, ns))} | {'/'.join(map(str, nb))} |", flush=True)
    print(f"inliers, median over pairs of the ratio: guided / baseline "
          f"{np.median(t[:, 3] / np.maximum(t[:, 0], 1)):.1f}x, guided / first tentative "
          f"{np.median(t[:, 3] / np.maximum(t[:, 1], 1)):.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

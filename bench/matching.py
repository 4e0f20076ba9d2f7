"""Benchmark: point matching on the real fish-eye images of ../shared/data/omni/ocamcalib_fisheye2.

For each image pair it runs, in the same process, the baseline (plain SIFT inside the view field,
ratio 0.8, mutual check: ``FeatureOptions()``) and the strong matcher (CLAHE, low contrast
threshold, RootSIFT, ratio 0.9, then guided matching along the epipolar curves of a first E:
:func:`core.features.guided.match_two_views`), and judges both against the OCamCalib calibration
shipped with the images: rays from ``calib_results.txt``, E by RANSAC (EssentialOnRaysEstimator),
inliers at sqrt(eq. 11) <= 0.3 deg, inliers per bucketing ring. Prints a markdown table and the
ratios strong / baseline.

    .venv/bin/python bench/matching.py [--rectified] [--approx-fov-deg F] [--pairs all|chosen|1-2,1-9,...]
                                       [--in-set] [--pipeline] [--huge] [--huge-size 12000x9000] [--guided-ratio R]

Pairs: by default all 105 pairs of the 15 images (the camera moves between every two shots, so
every pair is a genuine two-view case; some overlap little). ``chosen`` is the 14 pairs the first
version of this benchmark measured (consecutive shots and four far-apart pairs, picked by hand).
A pair "meets" issue 6 when its final matches number >= 300 with >= 50 % inliers under the final
model and every bucketing ring holds inliers; the summary counts those, the pairs where guided
matching adds >= 30 % inliers, and those done in <= 1.5 s wall. Features are detected once per
image; the time of a pair (wall and CPU) is the detection time of both images plus
``match_two_views``; CPU time does not depend on the other processes of the machine, wall time does.
The counts cannot tell a right model from a wrong one: guided matching along the epipolar curves of a
wrong first E also gives hundreds of matches that this E explains. So each pair's relative rotation (from
the OCamCalib E of its final matches) is also compared with the rotation given by the checkerboard
(:mod:`bench.board_reference`, independent of the matches). The summary says how many of the pairs that
meet are within 5 deg of it.

--huge measures, in a child process each, the peak memory (VmHWM; for the CLI the peak RSS of its
process) and time of
``match_images`` and of ``omnisfm autocalibrate`` on two synthesised 12000x9000 images
(Fisheye2_2/3 padded to 4:3 with the black surround and upscaled, written to a temporary folder).

--pipeline runs the product's path instead (``core.pipeline.two_view.autocalibrate.autocalibrate_images``: view
field given, strong detection, autocalibration, guided matching through the autocalibrated
camera, autocalibration again) and compares the inlier ratio under its own final model with the
inlier ratio of the same matches under the OCamCalib calibration (default pairs: ``chosen``).

--in-set is the product's path for a set of images: the 15 images are reconstructed together (``omnisfm
reconstruct`` of a new project in a temporary folder), then every pair is guided along the epipolar curves of
the reconstruction's relative pose (:func:`core.features.guided.match_with_pose`) instead of a first E from its
own tentative matches; the reconstruction's time is shared out over the 105 pairs in the time columns.

--nearest times the tentative matching alone (:func:`core.features.points.match_features` with STRONG_FEATURES
on every pair of the 15 images, features detected once) in CPU seconds, and the same with the whole distance
matrix of a pair held at once (the baseline, ``MAX_DISTANCE_BLOCK`` raised to hold it), the two alternated pair by
pair, and checks that both give the same matches and scores.

--rectified detects on perspective cut-outs (core.features.rectify) through the equi-angular camera
of the nominal field of view; --approx-fov-deg runs guided matching through that approximate camera
instead of the calibration (thresholds 2 / 1.5 deg), as before autocalibration.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from bench.board_reference import WRONG_POSE_DEG, rotation_error_deg  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
#: The view field of these images: core.viewfield.detect gives circles of radius 283-286 px centred
#: within 2 px of (386.5, 240); the OCamCalib centre is (385.8, 241.0).
VIEW_FIELD = ViewField.circle(386.5, 240.0, 284.0)
IMAGE_SIZE = (748, 480)
TRIPLETS = ((1, 2, 3), (4, 5, 6), (7, 8, 9), (13, 14, 15), (1, 9, 12))
CHOSEN_PAIRS = ((1, 2), (2, 3), (4, 5), (5, 6), (7, 8), (8, 9), (10, 11), (11, 12), (13, 14),
                 (14, 15), (1, 9), (3, 12), (2, 10), (6, 14))
ALL_PAIRS = tuple((i, j) for i in range(1, 16) for j in range(i + 1, 16))
MIN_MATCHES, MIN_INLIER_RATIO, MAX_SECONDS = 300, 0.5, 1.5


def load_images() -> dict[int, np.ndarray]:
    imgs = {}
    for k in range(1, 16):
        img = cv2.imread(str(DATA / f"Fisheye2_{k}.jpg"), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"cannot read {DATA / f'Fisheye2_{k}.jpg'}")
        imgs[k] = img
    return imgs


def write_huge_images(folder: Path, size: tuple[int, int]) -> list[Path]:
    """Fisheye2_2 and _3 padded to the aspect of ``size`` with black, upscaled (cubic), JPEG."""
    w, h = size
    out = []
    for k in (2, 3):
        img = cv2.imread(str(DATA / f"Fisheye2_{k}.jpg"))
        ih, iw = img.shape[:2]
        ph = max(0, round(iw * h / w) - ih)
        img = cv2.copyMakeBorder(img, ph // 2, ph - ph // 2, 0, 0, cv2.BORDER_CONSTANT, value=0)
        path = folder / f"huge_{k}.jpg"
        cv2.imwrite(str(path), cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC),
                    [cv2.IMWRITE_JPEG_QUALITY, 90])
        out.append(path)
    return out


_CHILD_MATCH = """
import sys, time
sys.path.insert(0, {repo!r})
from core.io.images import read_image
from core.features.points import match_images
from core.features.guided import STRONG_FEATURES
from core.viewfield.detect import detect_view_field
t = time.perf_counter()
imgs = [read_image(p) for p in {paths!r}]
vfs = [detect_view_field(img).view_field for img in imgs]
m = match_images(imgs[0], imgs[1], vfs[0], vfs[1], STRONG_FEATURES)
hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]
print(len(m.xy), time.perf_counter() - t, int(hwm) / 1e6, vfs[0].r_max)
"""


def measure_huge(size: tuple[int, int]) -> None:
    """Peak memory and time of match_images and of the CLI on two huge images (child processes)."""
    import json
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="omnisfm-huge-") as tmp:
        paths = [str(p) for p in write_huge_images(Path(tmp), size)]
        print(f"\n## Huge images: {size[0]}x{size[1]} (Fisheye2_2/3 upscaled)\n")
        print("| what | matches | view-field radius px | wall s | peak RSS GiB |")
        print("|---|---|---|---|---|")
        code = _CHILD_MATCH.format(repo=str(REPO), paths=paths)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        n, secs, gb, rmax = r.stdout.split()
        print(f"| read + detect_view_field + match_images (STRONG_FEATURES) | {n} | {float(rmax):.0f} | "
              f"{float(secs):.1f} | {float(gb) * 1e6 / 2**20:.2f} |", flush=True)
        out = Path(tmp) / "result.json"
        omnisfm = Path(sys.executable).with_name("omnisfm")
        # a fresh parent whose only child is the CLI: its RUSAGE_CHILDREN peak is the CLI's
        wrapper = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
                   "rc = subprocess.run(sys.argv[1:], capture_output=True).returncode; "
                   "print(rc, time.perf_counter() - t, "
                   "resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20)")
        r = subprocess.run([sys.executable, "-c", wrapper, str(omnisfm), "autocalibrate", *paths,
                            "--out", str(out), "--quiet"], capture_output=True, text=True, env=dict(os.environ))
        rc, secs, gb = r.stdout.split()
        n = len(json.loads(out.read_text())["inliers"]) if rc == "0" else 0
        print(f"| omnisfm autocalibrate (exit {rc}; inliers) | {n} | | {float(secs):.1f} | {float(gb):.2f} |",
              flush=True)


def measure_pipeline(pairs, imgs, ocam) -> None:
    """The two-view pipeline on each pair: matches, inliers under its final model and under OCamCalib."""
    from core.errors import EstimationError
    from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_images

    vf = VIEW_FIELD
    print("| pair | model | final matches | inliers (final model) | ratio | inliers (OCamCalib E) | ratio | "
          "rings (OCamCalib) | wall s | meets |")
    print("|" + "---|" * 10)
    met = 0
    for i, j in pairs:
        t0 = time.perf_counter()
        try:
            res = autocalibrate_images(imgs[i], imgs[j], view_field=vf, seed=0,
                                       options=TwoViewOptions(sigma_px=0.5))  # as measured in docs/matching.md
        except EstimationError as exc:
            print(f"| {i}-{j} | failed: {exc} | | | | | | | {time.perf_counter() - t0:.1f} | no |", flush=True)
            continue
        wall = time.perf_counter() - t0
        n, k = len(res.matches), int(res.inlier_mask.sum())
        d = match_diagnostics(res.matches, ocam, vf, IMAGE_SIZE, scores=res.scores)
        meets = n >= MIN_MATCHES and k >= MIN_INLIER_RATIO * n and d.all_rings_covered
        met += meets
        print(f"| {i}-{j} | {res.camera.model.name} | {n} | {k} | {k / max(n, 1):.2f} | {d.n_inliers} | "
              f"{d.inlier_ratio:.2f} | {'/'.join(str(int(v)) for v in d.ring_inliers)} | {wall:.1f} | "
              f"{'yes' if meets else 'no'} |", flush=True)
    print(f"\npairs: {len(pairs)}; meet issue 6 through the pipeline (inliers of its own final model): {met}")


@dataclasses.dataclass
class InSet:
    """The product's path for a set of images: ``omnisfm reconstruct`` of the 15 images (a new project in a
    temporary folder: view fields, matching of every pair, autocalibration, global BA), then each pair guided
    along the epipolar curves of the reconstruction's relative pose (core.pipeline.multi_view.posed_matching)."""

    cameras: dict
    reconstruction: object
    wall: float
    cpu: float

    @classmethod
    def reconstruct(cls, imgs) -> "InSet":
        import shutil
        import tempfile

        from core.io.project import images_in_folder, new_project
        from core.pipeline.multi_view.sequence_project import reconstruct_project

        with tempfile.TemporaryDirectory() as tmp:
            for k in imgs:
                shutil.copy(DATA / f"Fisheye2_{k}.jpg", tmp)
            t0, c0 = time.perf_counter(), time.process_time()
            result, project = reconstruct_project(new_project(Path(tmp), images_in_folder(Path(tmp))))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            number = [int(Path(im.path).stem.split("_")[-1]) for im in project.images]
        print(f"set reconstruction: {len(number)} views, {len(result.points3d)} points, "
              f"{result.camera.model.name}, RMS {result.rms_reprojection_px:.3f} px, {wall:.1f} s wall, "
              f"{cpu:.1f} s CPU\n")
        if number != list(range(1, 16)):  # natural name order: project index = image number - 1
            raise SystemExit(f"unexpected image order in the set: {number}")
        return cls(dict(zip(number, result.cameras)), project.reconstruction, wall, cpu)

    def match(self, i: int, j: int, strong, options):
        from core.features.guided import match_with_pose
        from core.geometry.transforms import relative_pose
        from core.pipeline.multi_view.posed_matching import has_baseline

        tentative = match_features(strong[i], strong[j], options.features)
        if not has_baseline(self.reconstruction, i - 1, j - 1):  # a rotation only: as two views alone
            return match_two_views(None, None, VIEW_FIELD, self.cameras[i], VIEW_FIELD, self.cameras[j],
                                   options, features=(strong[i], strong[j]), tentative=tentative)
        rec = self.reconstruction
        pose = relative_pose(rec.cam_from_world(i - 1), rec.cam_from_world(j - 1))
        return match_with_pose((strong[i], strong[j]), self.cameras[i], (pose.R, pose.t), self.cameras[j], options,
                               tentative=tentative)


def measure_nearest() -> None:
    """CPU seconds of the tentative matching of all pairs (features detected once), the distance matrix in blocks
    of rows (the product's) against the whole matrix at once, alternated pair by pair (so a changing load on the
    machine falls on both alike), and whether both give the same matches."""
    import core.features.points as points

    imgs = load_images()
    feats = {k: detect_features(imgs[k], VIEW_FIELD, STRONG_FEATURES) for k in sorted(imgs)}
    print(f"features per image: {min(len(f.xy) for f in feats.values())}-{max(len(f.xy) for f in feats.values())}")
    blocked = points.MAX_DISTANCE_BLOCK
    runs = {"whole matrix (baseline)": max(len(f.xy) for f in feats.values()) ** 2, "blocks": blocked}
    cpu = dict.fromkeys(runs, 0.0)
    found: dict[str, list] = {label: [] for label in runs}
    try:
        for n, (i, j) in enumerate(ALL_PAIRS):
            for label in (list(runs) if n % 2 == 0 else list(runs)[::-1]):
                points.MAX_DISTANCE_BLOCK = runs[label]
                c0 = time.process_time()
                found[label].append(match_features(feats[i], feats[j], STRONG_FEATURES))
                cpu[label] += time.process_time() - c0
    finally:
        points.MAX_DISTANCE_BLOCK = blocked
    for label in runs:
        print(f"| {label} | {len(ALL_PAIRS)} pairs | {sum(len(m.xy) for m in found[label])} matches | "
              f"{cpu[label]:.2f} CPU s |")
    same = all(np.array_equal(a.index1, b.index1) and np.array_equal(a.index2, b.index2)
               and np.array_equal(a.scores, b.scores) for a, b in zip(*found.values()))
    print(f"blocks / whole matrix: {cpu['blocks'] / cpu['whole matrix (baseline)']:.2f}; same matches and scores: {same}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rectified", action="store_true")
    ap.add_argument("--approx-fov-deg", type=float, default=None)
    ap.add_argument("--nominal-fov-deg", type=float, default=185.0)
    ap.add_argument("--pairs", default="all")
    ap.add_argument("--huge", action="store_true", help="only the huge-image measurement")
    ap.add_argument("--pipeline", action="store_true", help="the two-view pipeline's matching instead")
    ap.add_argument("--huge-size", default="12000x9000")
    ap.add_argument("--in-set", action="store_true",
                    help="guide each pair by the poses of a reconstruction of all 15 images (omnisfm reconstruct)")
    ap.add_argument("--guided-ratio", type=float, default=None,
                    help="GuidedOptions.guided_ratio (default: GuidedOptions' own)")
    ap.add_argument("--nearest", action="store_true",
                    help="only the tentative matching's CPU time, blocked against the whole distance matrix")
    args = ap.parse_args(argv)
    if args.nearest:
        measure_nearest()
        return 0
    if args.huge:
        measure_huge(tuple(int(v) for v in args.huge_size.lower().split("x")))
        return 0
    if args.pipeline and args.pairs == "all":
        args.pairs = "chosen"
    pairs = {"all": ALL_PAIRS, "chosen": CHOSEN_PAIRS}.get(args.pairs) or tuple(
        tuple(int(v) for v in p.split("-")) for p in args.pairs.split(","))
    imgs = load_images()
    ocam = read_ocamcalib(DATA / "calib_results.txt")
    if args.pipeline:
        measure_pipeline(pairs, imgs, ocam)
        return 0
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
    if args.guided_ratio is not None:
        gopt = dataclasses.replace(gopt, guided_ratio=args.guided_ratio)
    views = rectified_views(nominal, vf, margin_px=STRONG_FEATURES.margin_px) if args.rectified else None
    base_opt = FeatureOptions()

    def detect(img):
        if views is not None:
            return detect_rectified(img, nominal, vf, STRONG_FEATURES, views=views)
        return detect_features(img, vf, STRONG_FEATURES)

    used = sorted({k for p in pairs for k in p})
    in_set = InSet.reconstruct(imgs) if args.in_set else None
    # the set's reconstruction (matching of all pairs, autocalibration, BA) shared out over the pairs
    share_s, share_cpu = ((in_set.wall / len(ALL_PAIRS), in_set.cpu / len(ALL_PAIRS)) if in_set is not None
                          else (0.0, 0.0))
    strong, base, detect_s, detect_cpu = {}, {}, {}, {}
    for k in used:
        t0, c0 = time.perf_counter(), time.process_time()
        strong[k] = detect(imgs[k])
        detect_s[k], detect_cpu[k] = time.perf_counter() - t0, time.process_time() - c0
        base[k] = detect_features(imgs[k], vf, base_opt)

    print(f"| pair | baseline tentative | baseline inliers | tentative (first) | first inliers | "
          f"guided tentative | guided inliers | inlier ratio | inliers per ring | cells covered | "
          f"wall s | cpu s | rotation vs board (deg) | meets |")
    print("|" + "---|" * 14)
    totals, rotations = [], {}
    for i, j in pairs:
        b = match_features(base[i], base[j], base_opt)
        db = match_diagnostics(b.xy, ocam, vf, IMAGE_SIZE, scores=b.scores)
        t0, c0 = time.perf_counter(), time.process_time()
        if in_set is None:
            res = match_two_views(imgs[i], imgs[j], vf, guide_camera, options=gopt, features=(strong[i], strong[j]))
        else:
            res = in_set.match(i, j, strong, gopt)
        wall = time.perf_counter() - t0 + detect_s[i] + detect_s[j] + share_s
        cpu = time.process_time() - c0 + detect_cpu[i] + detect_cpu[j] + share_cpu
        d0 = match_diagnostics(res.tentative.xy, ocam, vf, IMAGE_SIZE, scores=res.tentative.scores)
        d = match_diagnostics(res.matches.xy, ocam, vf, IMAGE_SIZE, scores=res.matches.scores)
        meets = (d.n_tentative >= MIN_MATCHES and d.inlier_ratio >= MIN_INLIER_RATIO and d.all_rings_covered)
        rings = "/".join(str(int(v)) for v in d.ring_inliers)
        cover = "/".join(f"{v:.2f}" for v in d.ring_coverage)
        for key, xy, dm in (((i, j, "strong"), res.matches.xy, d), ((i, j, "base"), b.xy, db)):
            if dm.E is None:
                rotations[key] = (np.full((3, 3), np.nan), 0)
            else:
                inl = xy[dm.inlier_mask]
                rotations[key] = (pose_from_essential(dm.E, ocam.pixels_to_rays(inl[:, :2]),
                                                      ocam.pixels_to_rays(inl[:, 2:]))[0], dm.n_inliers)
        board_err = rotation_error_deg(rotations[(i, j, "strong")][0], i, j)
        print(f"| {i}-{j} | {db.n_tentative} | {db.n_inliers} | {d0.n_tentative} | {d0.n_inliers} | "
              f"{d.n_tentative} | {d.n_inliers} | {d.inlier_ratio:.2f} | {rings} | {cover} | "
              f"{wall:.2f} | {cpu:.2f} | {board_err:.1f} | {'yes' if meets else 'no'} |", flush=True)
        totals.append((db.n_inliers, d0.n_inliers, d.n_tentative, d.n_inliers, d.inlier_ratio, wall, cpu,
                       int(d.ring_inliers.min()), meets, res.guided, board_err))
    t = np.array(totals, dtype=float)
    gain = t[:, 3] >= 1.3 * t[:, 1]
    print()
    print(f"pairs: {len(t)}; meet issue 6 (>= {MIN_MATCHES} matches, >= {MIN_INLIER_RATIO:.0%} inliers, "
          f"every ring): {int(t[:, 8].sum())} of {len(t)}; guided: {int(t[:, 9].sum())}; guided adds >= 30 % "
          f"inliers: {int(gain.sum())}; <= {MAX_SECONDS} s wall: {int((t[:, 5] <= MAX_SECONDS).sum())}; "
          f"both: {int((t[:, 8].astype(bool) & (t[:, 5] <= MAX_SECONDS)).sum())}")
    checked = t[:, 8].astype(bool) & np.isfinite(t[:, 10])
    right = checked & (t[:, 10] <= WRONG_POSE_DEG)
    print(f"of the {int(t[:, 8].sum())} that meet, {int(checked.sum())} have a board reference (not image 5): "
          f"{int(right.sum())} with the relative rotation within {WRONG_POSE_DEG:g} deg of the board's "
          f"(bench/board_reference.py), {int((checked & ~right).sum())} further (a wrong model that the counts "
          f"do not show: " + ", ".join(f"{int(p[0])}-{int(p[1])} {e:.0f}" for p, e, w in zip(pairs, t[:, 10], checked & ~right)
                                       if w) + ")")
    print(f"guided tentative min {t[:, 2].min():.0f} median {np.median(t[:, 2]):.0f}; "
          f"inlier ratio min {t[:, 4].min():.2f} median {np.median(t[:, 4]):.2f}; "
          f"wall s median {np.median(t[:, 5]):.2f} max {t[:, 5].max():.2f}; "
          f"cpu s median {np.median(t[:, 6]):.2f} max {t[:, 6].max():.2f} (detection: median "
          f"{np.median(list(detect_s.values())):.2f} s per image)")
    print(f"inliers, median over pairs of the ratio: guided / baseline "
          f"{np.median(t[:, 3] / np.maximum(t[:, 0], 1)):.1f}x, guided / first tentative "
          f"{np.median(t[:, 3] / np.maximum(t[:, 1], 1)):.1f}x")
    def composition_error(i, j, k, kind):
        (Rij, _), (Rjk, _), (Rik, _) = (rotations[(a, c, kind)] for a, c in ((i, j), (j, k), (i, k)))
        if not np.all(np.isfinite(Rij @ Rjk @ Rik)):
            return float("nan")
        return math.degrees(rotation_angle(Rik.T @ Rjk @ Rij))

    def have(tr):
        return all((a, c, "strong") in rotations for a, c in ((tr[0], tr[1]), (tr[1], tr[2]), (tr[0], tr[2])))

    met = {(int(p[0]), int(p[1])) for p, row in zip(pairs, totals) if row[8]}
    every = [tr for tr in ((i, j, k) for i in range(1, 16) for j in range(i + 1, 16) for k in range(j + 1, 16))
             if have(tr) and {(tr[0], tr[1]), (tr[1], tr[2]), (tr[0], tr[2])} <= met]
    if every:
        errs = np.array([composition_error(*tr, "strong") for tr in every])
        per_pair = {}
        for tr, e in zip(every, errs):
            for pr in ((tr[0], tr[1]), (tr[1], tr[2]), (tr[0], tr[2])):
                per_pair.setdefault(pr, []).append(e)
        consistent = sum(np.median(v) < 5.0 for v in per_pair.values())
        print(f"\nTriplets whose three pairs all meet: {len(every)}; rotation composition error "
              f"|R_ik^T R_jk R_ij| median {np.median(errs):.2f} deg, under 5 deg: {np.mean(errs < 5):.0%}; "
              f"met pairs in such triplets: {len(per_pair)}, with a median error under 5 deg: {consistent}")
    triplets = [tr for tr in TRIPLETS if have(tr)]
    if triplets:
        print()
        print("Independent check of the final models (guided matching could follow a wrong first E): "
              "rotations from the final E of three pairs must compose, R_ik = R_jk R_ij.")
        print("| triplet | rotation i->k (deg) | composition error, strong (deg) | baseline (deg) | "
              "inliers ij/jk/ik strong | baseline |")
        print("|---|---|---|---|---|---|")
        for i, j, k in triplets:
            err = [composition_error(i, j, k, kind) for kind in ("strong", "base")]
            counts = ["/".join(str(rotations[(a, c, kind)][1]) for a, c in ((i, j), (j, k), (i, k)))
                      for kind in ("strong", "base")]
            print(f"| {i}-{j}-{k} | {math.degrees(rotation_angle(rotations[(i, k, 'strong')][0])):.1f} | "
                  f"{err[0]:.2f} | {err[1]:.2f} | {counts[0]} | {counts[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

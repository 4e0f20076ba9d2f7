"""Benchmark of the two-view autocalibration (issue "Two-view autocalibration engine", the numbers).

Prints, per synthetic case (core.synthetic make_two_view, sigma = 0.5 px, 1000 tentative matches, view-field
radius 480 px; fish-eye lenses that are not exactly one of the paper's models, and the mirrors: hyperbolic
(the unified model) of several xi, spherical, with sideways, forward and oblique motions): the theta(r) error
for r <= 0.95 r_max, the rotation and translation-direction errors, the inlier F1, the chosen model, wall and
CPU seconds, the true translation's angle to the optical axis and whether the degenerate-motion warning fired
(a false alarm beyond 30 deg), and whether the issue's goals are met. Then the whole command (``omnisfm autocalibrate --matches``) on 1000
matches with 50 % outliers, and the real pairs of ../shared/data/omni/ocamcalib_fisheye2 against the
OCamCalib calibration (an independent reader of calib_results.txt below).

Run: .venv/bin/python bench/autocal.py [--quick] [--real-only] [--no-real] [--mirrors-only | --fisheyes-only] [--more | --all] [--seeds N]
[--refine guided|off|drop|keep]

``--seeds N`` runs every real pair with the seeds 0..N-1 (RANSAC sampling, nothing else changes) and prints
theta(r) of each run at eight radii next to OCamCalib's: how repeatable the two-view calibration of a pair is.
``--refine`` chooses the least-squares refinement of the real pairs' matches
(:class:`core.pipeline.two_view.autocalibrate.MatchRefinement`): ``guided`` (the product's default and the best measured),
``off``, or the tentative matches as well (``drop`` / ``keep`` the flagged ones).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.geometry import angle_between_rotations  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_images, autocalibrate_two_view  # noqa: E402
from core.pipeline.two_view.degeneracy import MOTION_WARNING_PREFIXES  # noqa: E402
from core.pipeline.two_view.family_choice import RIVAL_FIT_WARNING  # noqa: E402
from core.pipeline.two_view.hierarchy import RIVAL_LENS_DEG  # noqa: E402
from core.pipeline.two_view.steps import StepOptions  # noqa: E402
from core.synthetic import box_room, make_two_view, write_matches_json  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

R_MAX = 480.0
VF = ViewField((640.0, 512.0), (R_MAX, R_MAX), 0.0)
FISHEYE2 = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"


def lens(name: str, fov_deg: float) -> Camera:
    """A ground-truth lens with theta(R_MAX) = fov/2: equisolid, stereographic or Kannala–Brandt (k1 = 0.05,
    k2 = -0.01, f solved by bisection)."""
    tm = math.radians(fov_deg / 2)
    if name == "kannala_brandt":
        model = make_model("kannala_brandt")
        k = [0.05, -0.01, 0.0, 0.0]
        lo, hi = 50.0, 3000.0
        for _ in range(100):
            f = 0.5 * (lo + hi)
            th = model.theta(np.array([R_MAX]), np.array([f, *k]))[0]
            lo, hi = (lo, f) if th < tm else (f, hi)
        return Camera(model, np.array([0.5 * (lo + hi), *k]), VF)
    model = make_model(name)
    return Camera(model, model.initial_params(R_MAX, tm), VF)


def mirror(name: str, fov_deg: float, xi: float | None = None) -> Camera:
    """A ground-truth mirror with theta(R_MAX) = fov/2: hyperbolic (the unified model of mirror parameter xi,
    gamma from the field of view) or spherical (R from it)."""
    tm = math.radians(fov_deg / 2)
    model = make_model(name)
    if name == "hyperbolic":
        return Camera(model, np.array([xi, R_MAX * (math.cos(tm) + xi) / math.sin(tm)]), VF)
    return Camera(model, model.initial_params(R_MAX, tm), VF)


#: the mirror cases (family, xi, fov, motion), fixed before measuring: xi 0.6-0.9, 200-230 deg; "general" is an
#: oblique translation in a random direction (47-88 deg from the axis for the seeds 3 and 11)
MIRROR_CASES = [("hyperbolic", 0.6, 200.0, "sideways"), ("hyperbolic", 0.6, 230.0, "sideways"),
                ("hyperbolic", 0.75, 215.0, "sideways"), ("hyperbolic", 0.9, 200.0, "sideways"),
                ("hyperbolic", 0.9, 230.0, "sideways"), ("hyperbolic", 0.6, 215.0, "forward"),
                ("hyperbolic", 0.9, 215.0, "forward"), ("hyperbolic", 0.75, 200.0, "general"),
                ("hyperbolic", 0.6, 230.0, "general"), ("hyperbolic", 0.9, 220.0, "general"),
                ("spherical", None, 200.0, "general"), ("spherical", None, 220.0, "sideways"),
                ("spherical", None, 230.0, "forward")]


#: what the images of a case show of the camera (``family_evidence``): a spherical mirror's image holds the
#: camera's own reflection (the inner boundary that makes the evidence "mirror"); without it its central theta(r)
#: is the equisolid fish-eye's and is calibrated as that (rows identical to the equisolid lens's)
MIRROR_EVIDENCE = {"spherical": "mirror"}


#: the synthetic cases' RANSAC bounded by its iteration counts alone (StepOptions.max_iterations,
#: pep_max_iterations): the product's wall-clock limits (30 s, 20 s per RANSAC) cut the mirror rows' 9- and 15-point
#: searches short on a loaded machine (measured 20-70 s wall for 3-7 s CPU at a load average of 24 on 2 cores), so
#: the rows would depend on the load
ITERATION_BOUND = StepOptions(time_limit_seconds=1e9, pep_time_limit_seconds=1e9)


def synthetic_case(name: str, fov: float, outliers: float, seed: int, camera: str = "auto",
                   xi: float | None = None, motion: str = "general") -> dict:
    cam = mirror(name, fov, xi) if name in ("hyperbolic", "spherical") else lens(name, fov)
    scene = box_room(seed=1, n_surface=4000, n_clutter=800)
    data = make_two_view(cam, scene, kind=motion, sigma=0.5, outlier_fraction=outliers,
                         n_inliers=int(round(1000 * (1 - outliers))), seed=seed)
    t0, c0 = time.perf_counter(), time.process_time()
    res = autocalibrate_two_view(data.matches, (1280, 1024), VF, fov_deg=fov, camera=camera, seed=0,
                                 options=TwoViewOptions(sigma_px=0.5, steps=ITERATION_BOUND),
                                 family_evidence=MIRROR_EVIDENCE.get(name))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = np.linspace(0.0, 0.95 * R_MAX, 200)
    th_err = np.degrees(np.abs(res.camera.theta_of_r(r) - cam.theta_of_r(r)))
    th, worst = float(th_err.max()), int(np.argmax(th_err))
    std = theta_std_at_radii(res, r)
    rot = float(np.degrees(angle_between_rotations(res.R, data.R)))
    tdir = math.degrees(math.acos(min(1.0, abs(float(res.t @ data.t)))))
    tp = int(np.sum(res.inlier_mask & data.inlier_mask))
    f1 = 2 * tp / (res.inlier_mask.sum() + data.inlier_mask.sum())
    motion_warned = any(w.startswith(MOTION_WARNING_PREFIXES) for w in res.warnings)
    rival_warned = any(w.startswith(RIVAL_FIT_WARNING) for w in res.warnings)
    label = name if xi is None else f"{name} {xi:g}"
    floor = ml_floor(cam, data, fov) if name in ("hyperbolic", "spherical") else {}
    return {**floor, "lens": label, "motion": motion, "t_axis_deg": math.degrees(math.acos(min(1.0, abs(float(data.t[2]))))),
            "motion_warned": motion_warned, "rival_warned": rival_warned, "fov": fov, "outliers": outliers, "seed": seed, "matches": len(data.matches),
            "model": res.camera.model.name, "theta_err_deg": th, "rot_err_deg": rot, "t_err_deg": tdir,
            "f1": f1, "wall_s": wall, "cpu_s": cpu, "rms_px": res.rms_reprojection_px,
            "theta_std_at_worst_deg": float(std[worst]), "theta_std_max_deg": float(np.nanmax(std))}


def ml_floor(cam: Camera, data, fov: float) -> dict:
    """What two views of these matches can give at best: the true model adjusted by maximum likelihood
    (core.pipeline.two_view.lens_choice.adjust_candidate, squared loss) on the TRUE inliers, started from the truth
    (camera, pose, points): its theta(r) error (deg, r <= 0.95 r_max) and rotation error (deg), free (every
    parameter of the truth's model) and, for the unified model, at the field of view (``hyperbolic_1p``, xi alone,
    theta(r_max) = fov / 2 as in the data). NaN when an adjustment fails."""
    from core.pipeline.two_view.lens_choice import adjust_candidate

    m = data.matches[data.inlier_mask]
    r = np.linspace(0.0, 0.95 * R_MAX, 200)
    starts = {"free": cam}
    if cam.model.name == "hyperbolic":
        starts["fov"] = Camera(make_model("hyperbolic_1p", theta_max=math.radians(fov / 2), r_max=R_MAX),
                               cam.params[:1], VF)
    out = {"floor_theta_fov_deg": math.nan, "floor_rot_fov_deg": math.nan}
    for key, start in starts.items():
        try:
            c = adjust_candidate(key, start, (), data.R, data.t, data.points3d, m[:, :2], m[:, 2:])
        except Exception:  # a benchmark reports failures and goes on
            out[f"floor_theta_{key}_deg"] = out[f"floor_rot_{key}_deg"] = math.nan
            continue
        out[f"floor_theta_{key}_deg"] = float(np.degrees(np.abs(c.camera.theta_of_r(r) - cam.theta_of_r(r)).max()))
        out[f"floor_rot_{key}_deg"] = float(np.degrees(angle_between_rotations(c.R, data.R)))
    return out


def goals(row: dict) -> str:
    """The issue's goals of a row: at 80 % outliers F1 >= 0.95 within 10 s of CPU (the wall time follows the
    machine's load), else theta <= 0.2 deg, R <= 0.05 deg, t <= 0.5 deg and F1 >= 0.97."""
    if row["outliers"] >= 0.8:
        ok = row["f1"] >= 0.95 and row["cpu_s"] <= 10.0
    else:
        ok = (row["theta_err_deg"] <= 0.2 and row["rot_err_deg"] <= 0.05 and row["t_err_deg"] <= 0.5
              and row["f1"] >= 0.97)
    return "met" if ok else "NOT met"


def _floor(row: dict, what: str, digits: int) -> str:
    """The floor columns 'free / fov' of a row ('-' for a fish-eye)."""
    if f"floor_{what}_free_deg" not in row:
        return "-"
    return f"{row[f'floor_{what}_free_deg']:.{digits}f} / {row[f'floor_{what}_fov_deg']:.{digits}f}"


def run_synthetic(quick: bool, mirrors_only: bool = False, fisheyes_only: bool = False) -> None:
    cases = [("equisolid", None, 200.0, "general"), ("stereographic", None, 190.0, "general"),
             ("stereographic", None, 220.0, "general"), ("kannala_brandt", None, 180.0, "general"),
             ("kannala_brandt", None, 200.0, "general"), ("equisolid", None, 220.0, "general")]
    seeds = (3,) if quick else (3, 11)
    print("synthetic: sigma 0.5 px, 1000 tentative matches, r_max 480 px, --camera auto")
    print(f"{'lens':15s} {'motion':8s} {'fov':>5s} {'out':>4s} {'seed':>4s} {'model':18s} {'theta°':>7s} {'rot°':>7s} "
          f"{'t°':>6s} {'F1':>6s} {'rms px':>6s} {'wall s':>6s} {'cpu s':>6s} {'std@worst':>9s} {'std max':>7s} "
          f"{'t∠axis':>6s} {'warn':>4s} {'rival':>5s} {'floor θ° free/fov':>17s} {'floor rot° free/fov':>19s}  goals")
    print("  std@worst: the standard error of theta (deg) from the final adjustment's covariance at the radius of "
          "the largest theta error; std max: its largest value over r <= 0.95 r_max (the two views' own limit); "
          "t∠axis: the true translation's angle to the optical axis (deg); warn: the degenerate-motion warning "
          "fired (a false alarm when t∠axis > 30); rival: the family choice warned that another family's fit "
          "explains the matches about as well with a theta(r) more than 16 deg away (due when theta° > 16); floor (mirrors): the theta and rotation errors of the true "
          "model adjusted by maximum likelihood on the TRUE inliers from the truth, free and (unified model) at the "
          "field of view: what two views of these matches allow at best")
    rows = []
    for outliers in (0.5, 0.8):
        fisheyes = [] if mirrors_only else (cases if outliers == 0.5 else cases[:3])
        mirrors = [] if fisheyes_only else (MIRROR_CASES if outliers == 0.5 else MIRROR_CASES[1:2] + MIRROR_CASES[8:9])
        for name, xi, fov, motion in fisheyes + mirrors:
            for seed in seeds:
                label = name if xi is None else f"{name} {xi:g}"
                try:
                    row = synthetic_case(name, fov, outliers, seed, xi=xi, motion=motion)
                except Exception as exc:  # a benchmark reports failures and goes on
                    print(f"{label:15s} {motion:8s} {fov:5.0f} {outliers:4.1f} {seed:4d} FAILED: {type(exc).__name__}: {exc}")
                    continue
                rows.append(row)
                print(f"{row['lens']:15s} {row['motion']:8s} {row['fov']:5.0f} {row['outliers']:4.1f} {row['seed']:4d} "
                      f"{row['model']:18s} {row['theta_err_deg']:7.3f} {row['rot_err_deg']:7.4f} "
                      f"{row['t_err_deg']:6.3f} {row['f1']:6.4f} {row['rms_px']:6.3f} {row['wall_s']:6.2f} "
                      f"{row['cpu_s']:6.2f} {row['theta_std_at_worst_deg']:9.3f} {row['theta_std_max_deg']:7.3f} "
                      f"{row['t_axis_deg']:6.1f} {'yes' if row['motion_warned'] else 'no':>4s} "
                      f"{'yes' if row['rival_warned'] else 'no':>5s} "
                      f"{_floor(row, 'theta', 3):>17s} {_floor(row, 'rot', 4):>19s}  {goals(row)}", flush=True)
    far = [r for r in rows if r["t_axis_deg"] > 30.0]
    near = [r for r in rows if r["t_axis_deg"] <= 15.0]
    print(f"degenerate-motion warning: {sum(r['motion_warned'] for r in far)} false alarms in {len(far)} cases with the "
          f"translation > 30 deg from the axis; fired in {sum(r['motion_warned'] for r in near)} of {len(near)} cases "
          f"within 15 deg of it")
    wrong = [r for r in rows if r["theta_err_deg"] > RIVAL_LENS_DEG]
    print(f"rival-fit warning: fired in {sum(r['rival_warned'] for r in wrong)} of {len(wrong)} cases more than "
          f"{RIVAL_LENS_DEG:g} deg off, in {sum(r['rival_warned'] for r in rows if r['theta_err_deg'] <= RIVAL_LENS_DEG)} "
          f"of {len(rows) - len(wrong)} others")


def run_command(runs: int = 3) -> None:
    """The speed goals of the issue: the eigen-solve stage of the 9- and 15-point solvers against a plain
    scipy.linalg.eig on the unreduced companion pencil (bench/solvers.py, same run), then the whole
    command on 1000 matches with 50 % outliers (goal <= 3 s wall on 2 cores; best of ``runs``, with the
    load average, since other jobs on the machine stretch the wall time but not the CPU time)."""
    from bench.solvers import eigen_stage, print_eigen_stage

    print()
    print_eigen_stage(eigen_stage(400, 7), 400, 7)
    cam = lens("equisolid", 200.0)
    data = make_two_view(cam, box_room(seed=1, n_surface=4000, n_clutter=800), kind="general", sigma=0.5,
                         outlier_fraction=0.5, n_inliers=500, seed=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_matches_json(Path(tmp) / "MATCHES.json", data.matches, (1280, 1024), VF, 200.0)
        out = Path(tmp) / "RESULT.json"
        cmd = [str(REPO / ".venv" / "bin" / "omnisfm"), "autocalibrate", "--matches", str(path), "--out",
               str(out), "--quiet"]
        walls, cpus = [], []
        for _ in range(runs):
            t0 = time.perf_counter()
            before = os.times()
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
            after = os.times()
            walls.append(time.perf_counter() - t0)
            cpus.append((after.children_user - before.children_user)
                        + (after.children_system - before.children_system))
            if proc.returncode != 0:
                break
        ok = proc.returncode == 0 and out.exists()
        model = json.loads(out.read_text())["camera"]["model"] if ok else proc.stderr.strip()[-200:]
    load = os.getloadavg()[0]
    print(f"\ncommand: {' '.join(['omnisfm', 'autocalibrate', '--matches', 'MATCHES.json (1000, 50 % outliers)'])}"
          f" -> exit {proc.returncode}, {model}, best of {len(walls)}: wall {min(walls):.2f} s, cpu {min(cpus):.2f} s "
          f"(goal <= 3 s wall; load average {load:.1f} on {os.cpu_count()} cores)")


def ocamcalib_lines(calib: Path) -> list[str]:
    """The non-comment, non-empty lines of calib_results.txt (polynomial, inverse polynomial, centre
    (row, col), affine c d e, image size)."""
    return [ln.strip() for ln in calib.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def ocamcalib_centre(calib: Path) -> tuple[float, float]:
    """OCamCalib's centre (row, col) in pixels."""
    row_c, col_c = (float(v) for v in ocamcalib_lines(calib)[2].split())
    return row_c, col_c


def ocamcalib_theta(pixels: np.ndarray, calib: Path) -> np.ndarray:
    """Angle from the optical axis (rad) of pixels (N, 2) [x, y] under calib_results.txt (Scaramuzza's
    cam2world: affine [c d; e 1] about the centre (row, col), DIRECT polynomial f, theta = atan2(rho, -f))."""
    lines = ocamcalib_lines(calib)
    ss = np.array([float(v) for v in lines[0].split()[1:]])
    row_c, col_c = ocamcalib_centre(calib)
    c, d, e = (float(v) for v in lines[3].split())
    row, col = pixels[:, 1] - row_c, pixels[:, 0] - col_c
    inv = 1.0 / (c - d * e)
    xp = inv * (row - d * col)
    yp = inv * (-e * row + c * col)
    rho = np.hypot(xp, yp)
    return np.arctan2(rho, -np.polyval(ss[::-1], rho))


def ladder_label(res) -> str:
    """The lens model of the final choice (e.g. ``kannala_brandt(f, k1, k2)``), else the model name."""
    labels = [rec["label"] for rec in res.steps if "bic" in rec and not rec["name"].startswith("(not chosen)")]
    return labels[-1] if labels else res.camera.model.name


def theta_std_at_radii(res, radii: np.ndarray) -> np.ndarray:
    """Standard error (deg) of theta at precalibrated radii (R,) px from the covariance of the final two-view
    bundle adjustment (:func:`core.pipeline.two_view.influence.theta_influence`, the ladder model's fixed parameters
    held fixed): what two views with this noise can pin theta(r) to, whatever the estimator."""
    from core.pipeline.two_view.influence import theta_influence
    from core.pipeline.two_view.lens_choice import FISHEYE_LADDER

    fixed = dict((label, z) for label, _, z in FISHEYE_LADDER).get(ladder_label(res), ())
    m = res.matches[res.point_match_index]
    try:
        inf = theta_influence(res.camera, res.R, res.t, res.points3d, m[:, :2], m[:, 2:], fixed, res.camera2(),
                              radii=np.maximum(np.asarray(radii, float), 1e-6))
    except (ValueError, np.linalg.LinAlgError):
        return np.full(len(radii), np.nan)
    return np.degrees(inf.theta_std)


def theta_std_deg(res, pixels: np.ndarray) -> np.ndarray:
    """:func:`theta_std_at_radii` at ``pixels`` (N, 2) of image 1 (the view-field centre fixed, as in the
    adjustment)."""
    return theta_std_at_radii(res, np.linalg.norm(res.camera.view_field.to_precalibrated(pixels), axis=1))


#: the pairs of the issue, then more pairs of the 15 images (``--more``), fixed before measuring
ISSUE_PAIRS = [(7, 15), (5, 11), (3, 9), (3, 4), (8, 15), (6, 15), (4, 9), (11, 13), (2, 3), (1, 5)]
MORE_PAIRS = [(1, 2), (4, 5), (9, 10), (12, 13), (13, 14), (10, 12), (2, 6), (14, 15)]


def _real_run(im1, im2, seed: int, refine=None):
    """One fully automatic run on two real images: (result or the exception, wall seconds)."""
    t0 = time.perf_counter()
    try:
        res = autocalibrate_images(im1, im2, fov_deg=180.0, camera="fisheye", seed=seed,
                                   options=TwoViewOptions(sigma_px=1.0, seed=seed), refine=refine)
    except Exception as exc:  # a benchmark reports failures and goes on
        return exc, time.perf_counter() - t0
    return res, time.perf_counter() - t0


def run_real(pairs, seeds: int = 1, refine=None) -> None:
    import cv2

    calib = FISHEYE2 / "calib_results.txt"
    row_c, col_c = ocamcalib_centre(calib)
    board_rho = board_support_radius(calib)
    print("\nreal: ocamcalib_fisheye2, fully automatic from the two images (view field, SIFT, hierarchy, BA), "
          "--camera fisheye, fov 180, sigma 1 px")
    print("  SIFT: tentative matches of the matcher; guided: matches of the matcher's two-view search "
          "(match_two_views) through the first calibration (the final run's input, so its inliers are counted "
          "among them); θ std: standard error "
          "from the final adjustment's covariance, z = |θ err| / θ std (medians over the inlier pixels); "
          f"'max ≤ board': the largest θ error over the inlier pixels within {board_rho:.0f} px of OCamCalib's "
          "centre, the farthest checkerboard corner of the 15 images (beyond it OCamCalib extrapolates; the "
          "goal is judged on all inlier pixels)")
    print(f"  matches refined by least-squares matching (core.features.refine): {refine}")
    if seeds > 1:
        r_frac = np.arange(1, 9) / 8.0
        print(f"  seeds 0..{seeds - 1} per pair; θ(r) in degrees at r = {', '.join(f'{v:.3g}' for v in r_frac)} r_max; "
              f"OCamCalib (r_max 286 px): {' '.join(f'{v:5.1f}' for v in np.degrees(ocamcalib_theta_at_radii(r_frac * 286.0, calib)))}")
    print(f"{'pair':>6s} {'seed':>4s} {'SIFT':>5s} {'guid.':>5s} {'inl.':>5s} {'lens model':26s} {'rms px':>6s} "
          f"{'θ err med°':>10s} {'θ err max°':>10s} {'max≤board':>9s} {'θ std°':>6s} {'z med':>6s} {'wall s':>6s}  goals (>=150 inliers, "
          f"rms <= 0.6, theta <= 1.5)")
    n_met = 0
    for i, j in pairs:
        im1 = cv2.imread(str(FISHEYE2 / f"Fisheye2_{i}.jpg"))
        im2 = cv2.imread(str(FISHEYE2 / f"Fisheye2_{j}.jpg"))
        for seed in range(seeds):
            res, wall = _real_run(im1, im2, seed, refine)
            if isinstance(res, Exception):
                print(f"{i:>2d}-{j:<3d} {seed:4d} FAILED: {type(res).__name__}: {res}")
                continue
            px = res.matches[res.inlier_mask, :2]
            rays = res.camera.pixels_to_rays(px)
            err = np.degrees(np.abs(np.arccos(np.clip(rays[:, 2], -1, 1)) - ocamcalib_theta(px, calib)))
            std = theta_std_deg(res, px)
            near = np.hypot(px[:, 0] - col_c, px[:, 1] - row_c) <= board_rho
            err_board = float(err[near].max()) if near.any() else float("nan")
            guided = [rec for rec in res.steps if rec["name"].startswith("guided matching")]
            sift = guided[0]["tentative"] if guided else len(res.matches)
            n_guided = f"{len(res.matches):5d}" if guided else f"{'-':>5s}"
            n_in = int(res.inlier_mask.sum())
            ok = n_in >= 150 and res.rms_reprojection_px <= 0.6 and err.max() <= 1.5
            n_met += ok and seed == 0
            line = (f"{i:>2d}-{j:<3d} {seed:4d} {sift:5d} {n_guided} {n_in:5d} {ladder_label(res):26s} "
                    f"{res.rms_reprojection_px:6.3f} {np.median(err):10.2f} {err.max():10.2f} {err_board:9.2f} {np.median(std):6.2f} "
                    f"{np.median(err / np.maximum(std, 1e-9)):6.1f} {wall:6.1f}  {'met' if ok else 'NOT met'}")
            if seeds > 1:
                theta = np.degrees(res.camera.theta_of_r(r_frac * res.camera.r_max))
                line += "  θ(r) " + " ".join(f"{v:5.1f}" for v in theta)
            print(line, flush=True)
    print(f"{n_met} of {len(pairs)} pairs meet all three goals with seed 0 (the issue needs >= 5)")


def board_support_radius(calib: Path) -> float:
    """Largest distance (px) from OCamCalib's centre of the checkerboard corners in the 15 images
    (``cv2.findChessboardCornersSB``): how far out OCamCalib's polynomial rests on data (beyond it, it
    extrapolates)."""
    import cv2

    from bench.board_reference import board_corners

    row_c, col_c = ocamcalib_centre(calib)
    far = 0.0
    for k in range(1, 16):
        corners = board_corners(cv2.imread(str(FISHEYE2 / f"Fisheye2_{k}.jpg"), cv2.IMREAD_GRAYSCALE))
        if corners is not None:
            far = max(far, float(np.hypot(corners[:, 0] - col_c, corners[:, 1] - row_c).max()))
    return far


def ocamcalib_theta_at_radii(rho: np.ndarray, calib: Path) -> np.ndarray:
    """OCamCalib's theta (rad) at distances rho (N,) from its centre along its column axis (the affine
    correction is ~1e-3 off a rotation, so this is theta(rho) up to that)."""
    row_c, col_c = ocamcalib_centre(calib)
    return ocamcalib_theta(np.column_stack([col_c + np.asarray(rho, float), np.full(len(rho), row_c)]), calib)


def main() -> None:
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed per case")
    ap.add_argument("--real-only", action="store_true")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--mirrors-only", action="store_true", help="only the synthetic mirror cases")
    ap.add_argument("--fisheyes-only", action="store_true", help="only the synthetic fish-eye cases (no command run)")
    ap.add_argument("--more", action="store_true", help=f"also the pairs {MORE_PAIRS} of the real images")
    ap.add_argument("--all", action="store_true", help="every pair of the 15 real images (105 pairs)")
    ap.add_argument("--seeds", type=int, default=1, help="run every real pair with the seeds 0..N-1 (repeatability)")
    ap.add_argument("--refine", choices=("off", "guided", "drop", "keep"), default="guided",
                    help="least-squares refinement of the real pairs' matches (core.features.refine): guided (the "
                         "product's default): the guided matches only, flagged ones dropped; off: none; "
                         "drop / keep: the tentative and the guided matches, the flagged ones dropped or kept at "
                         "their SIFT positions")
    args = ap.parse_args()
    if not args.real_only:
        run_synthetic(args.quick, args.mirrors_only, args.fisheyes_only)
        if not (args.mirrors_only or args.fisheyes_only):
            run_command()
    if not args.no_real:
        refine = None
        if args.refine != "off":
            from core.pipeline.two_view.autocalibrate import MatchRefinement
            refine = MatchRefinement(drop_flagged=args.refine != "keep", tentative=args.refine != "guided")
        pairs = ISSUE_PAIRS + (MORE_PAIRS if args.more else [])
        if args.all:
            pairs = [(i, j) for i in range(1, 16) for j in range(i + 1, 16)]
        run_real(pairs, max(1, args.seeds), refine)


if __name__ == "__main__":
    main()

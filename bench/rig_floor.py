"""The floor of rig autocalibration on rendered rig images: what the real matcher's keypoints allow (issue 21).

For the rendered side-by-side stereo (:func:`core.synthetic.rig_render.stereo_rig`) at each ``--lens-width`` (PNG
frames, no compression), issue 21's module proxy (:func:`core.synthetic.rig_render.module_rig`, JPEG) at each
``--module-width`` and, with ``--sample``, for ``sample_projects/stereo_rig_room`` (the same rig at 480 px per
lens, JPEG frames), the real matcher's matches (:func:`core.pipeline.rig.rig_project.match_rig` on the view fields
detected, :func:`core.viewfield.multi.detect_rig_view_fields`) are linked into tracks checked against the TRUTH
(true cameras, rig and frame poses: :func:`core.pipeline.rig.calibrate._rig_tracks`), and the rig adjustment of the
pipeline (:func:`core.optim.rig_ba.rig_bundle_adjust`, Cauchy loss, the lenses sharing one theta(r / r_max) of the
truth's family, Kannala-Brandt (f, k1), centres fixed) is started at the truth:

* "real keypoints, lens free": where the data put the rig and theta(r) when no start error is left;
* "real keypoints, true lenses": the lenses held at the truth;
* "truth + noise": the same observations moved to the truth's projections of the adjusted points plus independent
  Gaussian noise of the σ̂ the real keypoints left (``--seeds``): the estimator's error from noise alone.

Also per rig: the view fields' error against the truth, the matches' epipolar error (true geometry), and the mean
radial residual of the keypoints against the true lenses and poses (the points adjusted alone), by ring of r /
r_max (+ outward, px). Errors: rig rotation and baseline direction (deg), theta max (deg) over the true view field.

With ``--jackknife`` also the delete-one-frame jackknife of theta(r_max) and of the baseline direction, for the real
keypoints and for seed 0's noise alone, next to the covariance's, the frames' sandwich and its leverage-corrected
(CR3) deviations (:func:`core.pipeline.rig.calibrate.adjustment_std`): whether the reported deviations state the
error the keypoints hold.

Run: .venv/bin/python bench/rig_floor.py [--lens-width 320,960] [--module-width 640] [--sample] [--seeds 2] [--jackknife]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.rig_calibration import rig_errors  # noqa: E402
from bench.rig_rendered import epipolar_errors_deg, off_axis_deg, view_field_pixels  # noqa: E402
from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust  # noqa: E402
from core.optim.rig_ba import RigBundleProblem, rig_bundle_adjust  # noqa: E402
from core.pipeline.rig.calibrate import _rig_problem, _rig_tracks, adjustment_std  # noqa: E402
from core.pipeline.rig.rig_project import image_rig_options, match_rig  # noqa: E402
from core.pipeline.two_view.lens_choice import FISHEYE_LADDER  # noqa: E402
from core.scene.rig import sensor_images  # noqa: E402
from core.synthetic.rig_render import cached_rendered_rig, module_rig, rendered_rig, rig_poses, stereo_rig  # noqa: E402
from core.viewfield.multi import detect_rig_view_fields, view_field_errors_px  # noqa: E402

#: the truth's lens family on the fish-eye ladder (the fixed parameter indices of Kannala-Brandt (f, k1))
TRUE_RUNG = next(zero for label, _, zero in FISHEYE_LADDER if label == "kannala_brandt(f, k1)")
#: the pipeline's options (the command line's for images: sigma 1 px, Cauchy scale 2 sigma; bench/rig_rendered.py's)
SEQUENCE = image_rig_options().sequence
RINGS = np.linspace(0.0, 1.0001, 6)


def adjust(problem: RigBundleProblem, lenses_fixed: bool = False, leverage: bool = False):
    """The pipeline's rig adjustment of ``problem`` on the truth's lens family (lenses fixed: only poses, rig, points;
    ``leverage``: the frames' covariance leverage-corrected)."""
    return rig_bundle_adjust(problem, BundleOptions(
        loss="cauchy", loss_scale_px=SEQUENCE.loss_scale_sigmas * SEQUENCE.two_view.sigma_px,
        freeze_intrinsics=("all",) if lenses_fixed else ("centre",), freeze_params=TRUE_RUNG,
        max_iterations=SEQUENCE.max_iterations, pose_std=False, point_iterations=0), frames_leverage=leverage)


def describe(label: str, ba, truth) -> None:
    rot, direction = rig_errors(ba.sensor_from_rig[1], truth.sensors[1].sensor_from_rig)
    _, std, frames = adjustment_std(ba, 1)
    theta = [float(np.abs(off_axis_deg(c, view_field_pixels(t.camera)) - off_axis_deg(t.camera, view_field_pixels(
        t.camera))).max()) for c, t in zip(ba.cameras, truth.sensors)]
    rim = adjustment_std(ba, 0)[1]["theta_rim_deg"]
    print(f"    {label}: rotation {rot:.4f} deg (std {std['rotation_deg']:.4f}, frames' {frames['rotation_deg']:.4f}), "
          f"direction {direction:.3f} deg (std {std['baseline_direction_deg']:.3f}, frames' "
          f"{frames['baseline_direction_deg']:.3f}), theta max {theta[0]:.3f} / {theta[1]:.3f} deg (rim std {rim:.3f}); "
          f"sigma {ba.sigma:.3f} px, {int(ba.inlier_mask.sum())} of {len(ba.inlier_mask)} observations inliers",
          flush=True)


def frame_jackknife(ba, problem: RigBundleProblem, truth) -> str:
    """The delete-one-frame jackknife (Efron & Tibshirani 1993, §11) of lens 0's theta(r_max) and of the baseline
    direction, next to the adjustment's covariance, the frames' sandwich and its leverage-corrected form
    (:func:`core.optim.cluster_covariance.frames_covariance` with ``row_point``, CR3): each frame f left out in turn (the frames
    renumbered, the first one left the gauge), the adjustment ``ba`` of ``problem`` refitted from its own result,
    SE² = (G - 1) / G Σ_g (v_g - v)² about the full estimate v, as CR3 is."""
    t0 = time.process_time()
    obs = problem.observations
    r_max = np.array([ba.cameras[0].r_max])
    theta_full = math.degrees(float(ba.cameras[0].theta_of_r(r_max)[0]))
    thetas, directions = [], []
    for g in range(problem.n_frames):
        keep = obs[:, 0] != g
        seen = np.bincount(obs[keep, 2].astype(np.int64), minlength=len(ba.points3d))
        keep &= seen[obs[:, 2].astype(np.int64)] >= 2
        points = np.unique(obs[keep, 2].astype(np.int64))
        renumber = np.full(len(ba.points3d), -1)
        renumber[points] = np.arange(len(points))
        o = obs[keep].copy()
        o[:, 2] = renumber[o[:, 2].astype(np.int64)]
        o[:, 0] -= o[:, 0] > g
        frames = [p for f, p in enumerate(ba.rig_from_world) if f != g]
        left_out = adjust(RigBundleProblem(ba.cameras, ba.sensor_from_rig, frames, ba.points3d[points], o, None, True))
        thetas.append(math.degrees(float(left_out.cameras[0].theta_of_r(r_max)[0])))
        directions.append(rig_errors(left_out.sensor_from_rig[1], ba.sensor_from_rig[1])[1])
    G = len(thetas)
    se_theta = math.sqrt((G - 1) / G * np.sum((np.array(thetas) - theta_full) ** 2))
    se_direction = math.sqrt((G - 1) / G * np.sum(np.square(directions)))
    jackknife_s = time.process_time() - t0
    t0 = time.process_time()
    corrected = adjust(RigBundleProblem(ba.cameras, ba.sensor_from_rig, ba.rig_from_world, ba.points3d, obs, None,
                                        True), leverage=True)
    lev_s = time.process_time() - t0
    _, covariance, frames = adjustment_std(ba, 0)
    _, covariance1, frames1 = adjustment_std(ba, 1)
    cr3, cr3_1 = adjustment_std(corrected, 0)[2], adjustment_std(corrected, 1)[2]
    direction_off = rig_errors(ba.sensor_from_rig[1], truth.sensors[1].sensor_from_rig)[1]
    off = math.degrees(float(ba.cameras[0].theta_of_r(r_max)[0] - truth.sensors[0].camera.theta_of_r(r_max)[0]))
    return (f"theta(r_max) {off:+.3f} deg off: rim std of the covariance {covariance['theta_rim_deg']:.3f}, frames' "
            f"sandwich {frames['theta_rim_deg']:.3f}, leverage-corrected (CR3) {cr3['theta_rim_deg']:.3f}, "
            f"delete-one-frame jackknife {se_theta:.3f} deg; direction {direction_off:.3f} deg off: std of the "
            f"covariance {covariance1['baseline_direction_deg']:.3f}, frames' sandwich "
            f"{frames1['baseline_direction_deg']:.3f}, CR3 {cr3_1['baseline_direction_deg']:.3f}, jackknife "
            f"{se_direction:.3f} deg; rotation: sandwich {frames1['rotation_deg']:.4f}, CR3 {cr3_1['rotation_deg']:.4f} "
            f"deg (jackknife CPU {jackknife_s:.0f} s, the adjustment with CR3 from the optimum {lev_s:.0f} s)")


def radial_residuals(problem: RigBundleProblem, truth, frames) -> str:
    """Mean radial residual (keypoint - true projection, px, + outward) and RMS by ring of r / r_max, the points
    adjusted alone with the true lenses and poses."""
    K = problem.n_sensors
    obs = problem.observations
    cams = [s.camera for s in truth.sensors]
    poses = [s.sensor_from_rig @ p for p in frames for s in truth.sensors]
    image = (obs[:, 0] * K + obs[:, 1]).astype(np.int64)
    ba = bundle_adjust(BundleProblem(cams, poses, problem.points3d, np.column_stack([image, obs[:, 2:]]),
                                     camera_index=np.tile(np.arange(K), len(frames))),
                       BundleOptions(loss="cauchy", loss_scale_px=2.0, freeze_intrinsics=("all",), freeze_poses=True))
    res, radial, rr = np.zeros((len(obs), 2)), np.zeros(len(obs)), np.zeros(len(obs))
    for v, pose in enumerate(poses):
        sel = image == v
        cam = cams[v % K]
        X = ba.points3d[obs[sel, 2].astype(np.int64)]
        res[sel] = obs[sel, 3:5] - cam.rays_to_pixels(X @ pose.R.T + pose.t)[0]
        d = obs[sel, 3:5] - cam.view_field.center
        radial[sel] = np.sum(res[sel] * d, axis=1) / np.linalg.norm(d, axis=1)
        rr[sel] = np.linalg.norm(d, axis=1) / cam.r_max
    ok = np.linalg.norm(res, axis=1) < 3.0
    rings = [ok & (rr >= a) & (rr < b) for a, b in zip(RINGS[:-1], RINGS[1:])]
    return ("mean radial residual by fifth of r_max (px, + outward): " + " ".join(f"{radial[m].mean():+.3f}" for m in rings)
            + "; RMS: " + " ".join(f"{math.sqrt(np.mean(res[m] ** 2)):.2f}" for m in rings))


def floor(name: str, frames_bgr, truth, seeds: int, jackknife: bool) -> None:
    t0 = time.process_time()
    found = detect_rig_view_fields(list(frames_bgr), "side-by-side")
    errs = [view_field_errors_px(s.view_field, t.view_field) for s, t in zip(found.rig.sensors, truth.sensors)]
    lens_matches, cross = match_rig(found.rig, sensor_images(found.rig, frames_bgr))
    F, K = len(frames_bgr), len(truth.sensors)
    frames = [p @ rig_poses(F)[0].inverse() for p in rig_poses(F)]          # frame 0's rig frame is the world
    cams = [s.camera for s in truth.sensors]
    sensors = [s.sensor_from_rig for s in truth.sensors]
    cross_err = np.concatenate([epipolar_errors_deg(cams[0], cams[1], sensors[1], m) for m in cross.values() if len(m)])
    print(f"{name}: view fields off by (centre, semi-axes) {[tuple(round(v, 3) for v in e) for e in errs]} px; "
          f"cross-lens matches' epipolar error median {np.median(cross_err):.3f} deg; matching CPU "
          f"{time.process_time() - t0:.0f} s", flush=True)
    tracks, points, valid, counts, _ = _rig_tracks(cams, lambda f, k: sensors[k] @ frames[f], lens_matches, cross, K,
                                                   F, SEQUENCE)
    problem = _rig_problem(cams, sensors, frames, tracks, points, valid, K, None, True)[0]
    print(f"  {tracks.n_tracks} tracks checked against the truth (lens matches kept {counts['lens']}, cross "
          f"{counts['cross']}); {radial_residuals(problem, truth, frames)}", flush=True)
    t0 = time.process_time()
    ba = adjust(problem)
    describe("real keypoints, lens free, started at the truth", ba, truth)
    if jackknife:
        print(f"      {frame_jackknife(ba, problem, truth)}", flush=True)
    describe("real keypoints, true lenses", adjust(problem, lenses_fixed=True), truth)
    obs = problem.observations
    ideal = np.empty((len(obs), 2))
    for f in range(F):
        for k in range(K):
            sel = (obs[:, 0] == f) & (obs[:, 1] == k)
            pose = sensors[k] @ frames[f]
            ideal[sel] = cams[k].rays_to_pixels(ba.points3d[obs[sel, 2].astype(np.int64)] @ pose.R.T + pose.t)[0]
    for seed in range(seeds):
        noisy = obs.copy()
        noisy[:, 3:5] = ideal + ba.sigma * np.random.default_rng(seed).standard_normal(ideal.shape)
        noisy_problem = RigBundleProblem(cams, sensors, frames, ba.points3d, noisy, None, True)
        noise_only = adjust(noisy_problem)
        describe(f"truth + N(0, {ba.sigma:.2f} px) seed {seed}, lens free", noise_only, truth)
        if jackknife and seed == 0:
            print(f"      {frame_jackknife(noise_only, noisy_problem, truth)}", flush=True)
    print(f"  adjustments CPU {time.process_time() - t0:.0f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lens-width", default="320", help="stereo lens widths (px), comma separated; '' for none")
    ap.add_argument("--sample", action="store_true", help="also sample_projects/stereo_rig_room (JPEG, 480 px)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--module-width", default="", help="issue 21's module proxy (stereo-module, JPEG) at these lens "
                    "widths (px), comma separated")
    ap.add_argument("--jackknife", action="store_true", help="also the delete-one-frame jackknife (10 refits each)")
    args = ap.parse_args()
    import core.parallel as parallel

    parallel._DEFAULT["local"] = parallel.SerialExecutor()          # --jobs 1: one process
    print(f"load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    for width in [int(w) for w in args.lens_width.split(",") if w]:
        floor(f"stereo {2 * width} x {round(0.75 * width)} (PNG)", rendered_rig("stereo", 10, width).frames,
              stereo_rig(width), args.seeds, args.jackknife)
    for width in [int(w) for w in args.module_width.split(",") if w]:
        floor(f"stereo-module {2 * width} x {round(0.75 * width)} (JPEG)",
              cached_rendered_rig("stereo-module", 10, width).frames, module_rig(width), args.seeds, args.jackknife)
    if args.sample:
        from core.io.images import read_image
        from core.io.project import load_project

        folder = REPO / "sample_projects" / "stereo_rig_room"
        project = load_project(folder)
        floor("sample stereo_rig_room 960 x 360 (JPEG)", [read_image(folder / f.files[0]) for f in project.rig_frames],
              stereo_rig(480), args.seeds, args.jackknife)


if __name__ == "__main__":
    main()

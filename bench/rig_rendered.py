"""Rig autocalibration on rendered rig IMAGES through the real matcher, against the truth (issue 21).

The rendered side-by-side stereo (two 200 deg lenses 12 cm apart), the back-to-back dual 200 deg rig and the proxy of
issue 21's real module (``stereo-module``: two 200 deg lenses 12.5 cm apart side by side, their circles clipped top
and bottom, the zoo's sensor and JPEG) of :mod:`core.synthetic.rig_render`, 10 frames at :data:`LENS_WIDTH` px per
lens (stereo frames 1920 x 720, dual 1920 x 960, module 1280 x 480 px: 640 x 480 per lens, half the real one's size;
cached in ~/.cache/omnisfm by :func:`core.synthetic.rig_render.cached_rendered_rig`), go the command line's way
(``omnisfm reconstruct FOLDER --rig ...``, :func:`core.pipeline.rig.rig_project.calibrate_project_rig`) step by
step: view fields detected (:func:`core.viewfield.multi.detect_rig_view_fields`), features matched by the real
matcher (:func:`core.pipeline.rig.rig_project.match_rig`), the rig calibrated by
:func:`core.pipeline.rig.calibrate.calibrate_rig` with the command line's options (sigma 1 px for images, camera
auto, seed 0) and the baseline given; then once more up to scale (no baseline) on the same matches.

Per rig: the view-field error (centre distance / largest semi-axis difference, px), the matches' epipolar error
against the truth (true cameras and poses; median deg and the share within 0.1 deg), the rig rotation and baseline
direction errors (deg) of the lenses' poses alone (hand-eye start) and after the rig adjustment, the reported
standard deviations, the theta error per lens (|off-axis angle of the found camera - the truth's| at the same
pixel, deg, median / max) over the pixels with matches and over the whole true view field, of each lens's own
calibration ("alone") and after the rig adjustment, the verdict and the time. Goals: rotation <= 0.05 deg,
baseline direction <= 0.5 deg, theta <= 0.1 deg.

With ``--sample`` also ``sample_projects/stereo_rig_room`` (JPEG frames of the stereo rig at 480 px per lens) by
the command line's route, against its truth (theta over the view field only: its matches are not kept).

Run: .venv/bin/python bench/rig_rendered.py [--rigs stereo,dual-fisheye,stereo-module] [--lens-width W] [--rerender] [--sample]
[--jobs 1] (times: CPU seconds of the calibration, this process; --jobs 1 the default)
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.rig_calibration import GOALS, rig_errors  # noqa: E402
from core.pipeline.rig.calibrate import RigSensorInput, calibrate_rig  # noqa: E402
from core.pipeline.rig.rig_project import image_rig_options, lenses_of_one_make, match_rig  # noqa: E402
from core.scene.rig import sensor_images  # noqa: E402
from core.synthetic.rig_render import cached_rendered_rig  # noqa: E402
from core.viewfield.multi import detect_rig_view_fields, view_field_errors_px  # noqa: E402

#: the lens width (px) of each rig's case (``--lens-width`` sets all)
LENS_WIDTH = {"stereo": 960, "dual-fisheye": 960, "stereo-module": 640}


def off_axis_deg(camera, pixels: np.ndarray) -> np.ndarray:
    """The angle (deg) of each pixel's ray (N, 2) px from the camera's optical axis."""
    rays = camera.pixels_to_rays(pixels)
    return np.degrees(np.arccos(np.clip(rays[:, 2], -1.0, 1.0)))


def theta_errors(camera, truth, pixels: np.ndarray) -> tuple[float, float]:
    """(median, max) |theta_found - theta_true| (deg) at ``pixels`` (N, 2)."""
    e = np.abs(off_axis_deg(camera, pixels) - off_axis_deg(truth, pixels))
    return float(np.median(e)), float(e.max())


def view_field_pixels(truth, step: float = 4.0) -> np.ndarray:
    """A grid of pixels (N, 2) inside the true view field, ``step`` px apart."""
    (cx, cy), r = truth.view_field.center, truth.r_max
    g = np.arange(-r, r + step, step)
    xy = np.stack(np.meshgrid(cx + g, cy + g), -1).reshape(-1, 2)
    return xy[truth.view_field.contains(xy, margin=1.0)]


def epipolar_errors_deg(cam_a, cam_b, b_from_a, m: np.ndarray) -> np.ndarray:
    """The angle (deg) of each match's ray b off the epipolar plane of its ray a (truth cameras and pose)."""
    ra, rb = cam_a.pixels_to_rays(m[:, :2]), cam_b.pixels_to_rays(m[:, 2:4])
    t = b_from_a.t / np.linalg.norm(b_from_a.t)
    n = np.cross(t, ra @ b_from_a.R.T)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.degrees(np.abs(np.arcsin(np.clip(np.sum(n * rb, axis=1), -1.0, 1.0))))


def match_quality(rendered, lens_matches, cross) -> list[str]:
    """One sentence per lens (and for the cross-lens matches): count, median epipolar error, share within 0.1 deg
    and beyond 1 deg (the outliers)."""
    rig = rendered.rig
    words = []
    for k, matches in enumerate(lens_matches):
        cam = rig.sensors[k].camera
        errs = np.concatenate([epipolar_errors_deg(cam, cam, rendered.sensor_from_world(k, j)
                                                   @ rendered.sensor_from_world(k, i).inverse(), m)
                               for (i, j), m in matches.items() if len(m)])
        words.append(_sentence(f"lens {k}", errs, cam))
    errs = [epipolar_errors_deg(rig.sensors[0].camera, rig.sensors[b].camera,
                                rig.sensors[b].sensor_from_rig @ rig.sensors[0].sensor_from_rig.inverse(), m)
            for (f, a, b), m in cross.items() if len(m)]
    if errs:
        words.append(_sentence("cross", np.concatenate(errs), rig.sensors[0].camera))
    return words


def _sentence(what: str, errs: np.ndarray, cam) -> str:
    px_per_deg = math.radians(1.0) * float(cam.params[0])           # Kannala-Brandt f: dr/dtheta at the centre
    good = errs[errs < 1.0]
    return (f"{what}: {len(errs)} matches, epipolar median {np.median(errs):.3f} deg ({np.median(errs) * px_per_deg:.2f}"
            f" px), within 0.1 deg {np.mean(errs < 0.1):.0%}, beyond 1 deg {np.mean(errs >= 1.0):.0%}; RMS of those "
            f"within 1 deg {np.sqrt(np.mean(good ** 2)):.3f} deg ({np.sqrt(np.mean(good ** 2)) * px_per_deg:.2f} px)")


def calibrate(rendered, rig, lens_matches, cross, baseline):
    """calibrate_rig with the command line's options (:func:`core.pipeline.rig.rig_project.image_rig_options`, the
    baseline given) on the detected rig's sensors."""
    inputs = [RigSensorInput(s.view_field, s.size, "auto", None, s.name) for s in rig.sensors]
    options = replace(image_rig_options(baseline=baseline), one_make=lenses_of_one_make(rig.layout))
    t0 = time.process_time()
    cal = calibrate_rig(inputs, lens_matches, len(rendered.frames), cross, options)
    return cal, time.process_time() - t0


def step_of(cal, prefix: str) -> dict:
    """The calibration's first step record whose name starts with ``prefix`` ({} if none)."""
    return next((s for s in cal.steps if s["name"].startswith(prefix)), {})


def report(name: str, truth_rig, cal, seconds: float, lens_pixels) -> dict:
    """Print and return the errors of ``cal`` against ``truth_rig`` (:class:`core.scene.rig.Rig` with the true
    cameras and sensor_from_rig); ``lens_pixels`` per lens the matched pixels (N, 2)."""
    start = rig_errors(cal.start[1], truth_rig.sensors[1].sensor_from_rig)
    final = rig_errors(cal.sensors[1].sensor_from_rig, truth_rig.sensors[1].sensor_from_rig)
    std = cal.sensors[1].std
    ba = step_of(cal, "rig bundle adjustment")
    choice = step_of(cal, "rig lens model")
    centres = np.array([p.center for p in cal.rig_from_world])
    reach = (np.linalg.norm(cal.points3d - centres.mean(axis=0), axis=1).max() if len(cal.points3d) else 0.0)
    print(f"  {name}: rotation start {start[0]:.4f} -> rig {final[0]:.4f} deg (std {std['rotation_deg']:.4f}), "
          f"baseline direction start {start[1]:.3f} -> rig {final[1]:.3f} deg (std "
          f"{std['baseline_direction_deg']:.3f}: adjustment {std['adjustment']['baseline_direction_deg']:.3f}, lens "
          f"model {std['lens_model']['baseline_direction_deg']:.3f}), baseline length "
          f"{np.linalg.norm(cal.sensors[1].sensor_from_rig.center):.4f}"
          f" (true {np.linalg.norm(truth_rig.sensors[1].sensor_from_rig.center):.4f}), RMS "
          f"{cal.rms_reprojection_px:.3f} px, {len(cal.points3d)} points ({ba.get('points_dropped_low_parallax')} "
          f"without parallax dropped; the farthest {reach:.3g} rig units from the path's centre), verdict "
          f"{cal.verdict.status}, {seconds:.0f} CPU s")
    for part in ("covariance", "frames"):
        print(f"    the adjustment's {part} deviations: rotation {std[part]['rotation_deg']:.4f}, direction "
              f"{std[part]['baseline_direction_deg']:.3f}, theta at the rim per lens "
              f"{[round(s.std[part]['theta_rim_deg'], 4) for s in cal.sensors]} deg")
    print(f"    lens model of the rig: {choice.get('model')} (one make {choice.get('one_make')}; BIC "
          f"{ {k: (None if v is None else round(v, 1)) for k, v in (choice.get('bic') or {}).items()} }; not told apart "
          f"{choice.get('not_told_apart')})")
    print(f"    one theta(r) shared by the lenses: {ba.get('shared_lens')}; rounds {ba.get('rounds')}; theta std at the "
          f"rim (deg) per lens: {[round(s.std['theta_rim_deg'], 3) for s in cal.sensors]} (adjustment "
          f"{[round(s.std['adjustment']['theta_rim_deg'], 3) for s in cal.sensors]}, lens models "
          f"{[round(s.std['lens_model']['theta_rim_deg'], 3) for s in cal.sensors]})")
    print(f"    verdict: {' | '.join(cal.verdict.reasons)}", flush=True)
    thetas = []
    for k, (s, t) in enumerate(zip(cal.sensors, truth_rig.sensors)):
        grid = view_field_pixels(t.camera)
        rows = {w: (theta_errors(c, t.camera, lens_pixels[k]), theta_errors(c, t.camera, grid))
                for w, c in (("alone", s.lens.camera), ("rig", s.camera))}
        thetas.append(rows["rig"])
        print(f"    lens {k} ({s.lens.camera.model.name} alone, {s.camera.model.name} in the rig): theta error "
              f"median/max (deg) over matched pixels: alone "
              f"{rows['alone'][0][0]:.4f}/{rows['alone'][0][1]:.4f} -> rig {rows['rig'][0][0]:.4f}/"
              f"{rows['rig'][0][1]:.4f}; over the view field: alone {rows['alone'][1][0]:.4f}/"
              f"{rows['alone'][1][1]:.4f} -> rig {rows['rig'][1][0]:.4f}/{rows['rig'][1][1]:.4f}")
    return {"rot": final[0], "dir": final[1], "theta_matched": max(t[0][1] for t in thetas),
            "theta_field": max(t[1][1] for t in thetas), "sensor_from_rig": cal.sensors[1].sensor_from_rig,
            "verdict": cal.verdict.status, "seconds": seconds, "std_dir": std["baseline_direction_deg"],
            "std_rot": std["rotation_deg"], "std_rim": [s.std["theta_rim_deg"] for s in cal.sensors],
            "theta_per_lens": [t[0][1] for t in thetas]}


def matched_pixels(lens_matches) -> list[np.ndarray]:
    """Per lens the pixels (N, 2) of its frame-to-frame matches."""
    return [np.concatenate([np.concatenate([m[:, :2], m[:, 2:4]]) for m in d.values() if len(m)])
            for d in lens_matches]


def bench_sample() -> dict:
    """sample_projects/stereo_rig_room through :func:`core.pipeline.rig.rig_project.calibrate_project_rig` (the
    command line's route: its JPEG frames, the project's rig, image_rig_options: auto camera, sigma 1 px, baseline
    0.12 m) against
    its truth (the rig of :func:`core.synthetic.rig_render.stereo_rig` at 480 px per lens that made it)."""
    from core.io.project import load_project
    from core.pipeline.rig.rig_project import calibrate_project_rig
    from core.synthetic.rig_render import stereo_rig

    project = load_project(REPO / "sample_projects" / "stereo_rig_room")
    truth = stereo_rig(480)
    print(f"sample stereo_rig_room: {len(project.rig_frames)} frames", flush=True)
    t0 = time.process_time()
    run = calibrate_project_rig(project, "side-by-side", None, image_rig_options(baseline=0.12))
    seconds = time.process_time() - t0
    cal = run.calibration
    return report("sample", truth, cal, seconds, [view_field_pixels(s.camera) for s in truth.sensors])


def bench_rig(kind: str, lens_width: int, rerender: bool, up_to_scale: bool) -> dict:
    t0 = time.perf_counter()
    rendered = cached_rendered_rig(kind, 10, lens_width, rerender=rerender)
    W, H = rendered.frame_size
    print(f"{kind}: {len(rendered.frames)} frames {W} x {H} px ({time.perf_counter() - t0:.0f} s to load/render)",
          flush=True)
    t0 = time.perf_counter()
    found = detect_rig_view_fields(list(rendered.frames), rendered.rig.layout)
    t_vf = time.perf_counter() - t0
    if found.rig is None or any(s.view_field is None for s in found.rig.sensors):
        raise SystemExit(f"{kind}: view fields not found: {found.message}")
    for k, (s, t) in enumerate(zip(found.rig.sensors, rendered.rig.sensors)):
        dc, da = view_field_errors_px(s.view_field, t.view_field)
        print(f"  view field lens {k}: centre {dc:.2f} px, semi-axes {da:.2f} px (goal 2 px)")
    print(f"  view fields {t_vf:.0f} s", flush=True)
    t0 = time.perf_counter()
    lens_matches, cross = match_rig(found.rig, sensor_images(found.rig, rendered.frames))
    print(f"  matching {time.perf_counter() - t0:.0f} s", flush=True)
    for line in match_quality(rendered, lens_matches, cross):
        print("  " + line)
    baseline = float(np.linalg.norm(rendered.rig.sensors[1].sensor_from_rig.center))
    cal, seconds = calibrate(rendered, found.rig, lens_matches, cross, baseline)
    row = report("baseline given", rendered.rig, cal, seconds, matched_pixels(lens_matches))
    if up_to_scale:
        cal0, seconds0 = calibrate(rendered, found.rig, lens_matches, cross, None)
        row0 = report("up to scale", rendered.rig, cal0, seconds0, matched_pixels(lens_matches))
        a, b = row["sensor_from_rig"], row0["sensor_from_rig"]
        rot, direction = rig_errors(b, a)
        print(f"  up to scale vs baseline given: rotation {rot:.5f} deg, baseline direction {direction:.5f} deg apart")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rigs", default="stereo,dual-fisheye,stereo-module")
    ap.add_argument("--lens-width", type=int, default=None, help="px per lens, all rigs (default: LENS_WIDTH's)")
    ap.add_argument("--up-to-scale", default="stereo", help="rigs also run without the baseline")
    ap.add_argument("--rerender", action="store_true")
    ap.add_argument("--sample", action="store_true", help="also sample_projects/stereo_rig_room (its truth known)")
    ap.add_argument("--jobs", type=int, default=1, help="processes for the matching and the lenses (1: this one)")
    args = ap.parse_args()
    if args.jobs == 1:
        import core.parallel as parallel

        parallel._DEFAULT["local"] = parallel.SerialExecutor()          # one process: its CPU time is the run's
    print(f"load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; goals: rotation "
          f"{GOALS['rotation_deg']} deg, baseline direction {GOALS['direction_deg']} deg, theta {GOALS['theta_deg']} deg")
    rows = {}
    for kind in [k for k in args.rigs.split(",") if k]:
        rows[kind] = bench_rig(kind, args.lens_width or LENS_WIDTH[kind], args.rerender,
                               kind in args.up_to_scale.split(","))
    if args.sample:
        rows["sample"] = bench_sample()
    print()
    for kind, r in rows.items():
        print(f"{kind}: rotation {r['rot']:.4f} deg, baseline direction {r['dir']:.3f} deg, theta max over matched "
              f"pixels {r['theta_matched']:.4f} deg, over the view field {r['theta_field']:.4f} deg; reported direction std "
              f"{r['std_dir']:.3f} deg; rotation std {r['std_rot']:.4f} deg; theta max per lens (matched pixels) "
              f"{[round(v, 4) for v in r['theta_per_lens']]} deg, rim std {[round(v, 4) for v in r['std_rim']]} deg; "
              f"verdict {r['verdict']}, {r['seconds']:.0f} CPU s (calibration)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

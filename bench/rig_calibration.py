"""Rig autocalibration against the truth (issue 21): the synthetic side-by-side stereo rig (two 200 deg lenses
12 cm apart) and the back-to-back dual 200 deg 360 camera (3 cm), 10 frames, sigma 0.5 px, 15 % outliers
(:func:`core.synthetic.rig_scene.rig_scene`), over several seeds, through
:func:`core.pipeline.rig.calibrate.calibrate_rig` (per-lens incremental many-view runs, the rig transform, the rig
bundle adjustment, the baseline given).

Per run: the rig rotation error (deg) and the baseline direction error (deg) of sensor 1, of the rig transform of
the lenses' poses alone (step 2, "start") and after the rig adjustment ("rig"), the reported standard deviations,
the theta(r) error of each lens (max over r in [0, r_max], deg) of its own many-view calibration ("lens alone",
the baseline this bench compares with) and after the rig adjustment, and the time. Goals: rotation <= 0.05 deg,
baseline direction <= 0.5 deg, theta <= 0.1 deg.

Run: .venv/bin/python bench/rig_calibration.py [--seeds 0,1,2] [--rigs stereo,dual] [--frames 10]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.geometry.rotations import angle_between_rotations  # noqa: E402
from core.geometry.transforms import Rigid3  # noqa: E402
from core.pipeline.multi_view.sequence import SequenceOptions  # noqa: E402
from core.pipeline.rig.calibrate import RigOptions, RigSensorInput, calibrate_rig  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions  # noqa: E402
from core.synthetic.rig_scene import rig_scene  # noqa: E402

GOALS = {"rotation_deg": 0.05, "direction_deg": 0.5, "theta_deg": 0.1}


def rig_errors(found: Rigid3, truth: Rigid3) -> tuple[float, float]:
    """(rotation error, baseline direction error) in degrees of a sensor_from_rig."""
    rot = math.degrees(float(angle_between_rotations(found.R, truth.R)))
    c, t = found.center, truth.center
    cos = float(c @ t) / (np.linalg.norm(c) * np.linalg.norm(t))
    return rot, math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def theta_error_deg(camera, truth) -> float:
    r = np.linspace(0.0, truth.r_max, 400)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - truth.theta_of_r(r))).max())


def run(name: str, seed: int, frames: int) -> dict:
    scene = rig_scene(name, n_frames=frames, seed=seed)
    sensors = [RigSensorInput(c.view_field, scene.image_size, "fisheye") for c in scene.cameras]
    options = RigOptions(SequenceOptions(structure="incremental", two_view=TwoViewOptions(sigma_px=0.5)),
                         baseline=scene.baseline_m)
    t0 = time.perf_counter()
    cal = calibrate_rig(sensors, scene.lens_matches, scene.n_frames, scene.cross_matches, options)
    seconds = time.perf_counter() - t0
    truth = scene.sensor_from_rig[1]
    start = rig_errors(cal.start[1], truth)
    final = rig_errors(cal.sensors[1].sensor_from_rig, truth)
    return {"rig": name, "seed": seed, "seconds": seconds, "verdict": cal.verdict.status,
            "start_rot": start[0], "start_dir": start[1], "rot": final[0], "dir": final[1],
            "std_rot": cal.sensors[1].std["rotation_deg"], "std_dir": cal.sensors[1].std["baseline_direction_deg"],
            "lens_models": [s.camera.model.name for s in cal.sensors],
            "theta_alone": [theta_error_deg(s.lens.camera, c) for s, c in zip(cal.sensors, scene.cameras)],
            "theta_rig": [theta_error_deg(s.camera, c) for s, c in zip(cal.sensors, scene.cameras)],
            "rms_px": cal.rms_reprojection_px}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--rigs", default="stereo,dual")
    ap.add_argument("--frames", type=int, default=10)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    print(f"{'rig':7s} {'seed':>4s} {'rot start':>9s} {'rot rig':>8s} {'std':>7s} {'dir start':>9s} {'dir rig':>8s} "
          f"{'std':>6s} {'theta alone (deg)':>18s} {'theta rig (deg)':>16s} {'ratio':>11s} {'RMS px':>6s} {'s':>5s} "
          f"verdict  models")
    for name in args.rigs.split(","):
        for seed in seeds:
            r = run(name, seed, args.frames)
            rows.append(r)
            ratio = [b / a if a > 0 else math.inf for a, b in zip(r["theta_alone"], r["theta_rig"])]
            print(f"{r['rig']:7s} {seed:4d} {r['start_rot']:9.4f} {r['rot']:8.4f} {r['std_rot']:7.4f} "
                  f"{r['start_dir']:9.3f} {r['dir']:8.3f} {r['std_dir']:6.3f} "
                  f"{r['theta_alone'][0]:8.4f} {r['theta_alone'][1]:8.4f}  {r['theta_rig'][0]:7.4f} "
                  f"{r['theta_rig'][1]:7.4f}  {ratio[0]:5.2f} {ratio[1]:5.2f} {r['rms_px']:6.3f} {r['seconds']:5.0f} "
                  f"{r['verdict']:8s} {','.join(r['lens_models'])}", flush=True)
    print()
    for name in args.rigs.split(","):
        sub = [r for r in rows if r["rig"] == name]
        rot = [r["rot"] for r in sub]
        dirs = [r["dir"] for r in sub]
        th_rig = [v for r in sub for v in r["theta_rig"]]
        th_alone = [v for r in sub for v in r["theta_alone"]]
        print(f"{name}: rotation max {max(rot):.4f} deg (goal {GOALS['rotation_deg']}), baseline direction max "
              f"{max(dirs):.3f} deg (goal {GOALS['direction_deg']}), theta max {max(th_rig):.4f} deg (goal "
              f"{GOALS['theta_deg']}); theta median lens alone {np.median(th_alone):.4f} -> rig {np.median(th_rig):.4f} "
              f"deg (ratio {np.median(th_rig) / np.median(th_alone):.2f}); time median "
              f"{np.median([r['seconds'] for r in sub]):.0f} s")


if __name__ == "__main__":
    main()

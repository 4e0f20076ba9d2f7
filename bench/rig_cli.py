"""Rendered rigs through the console script, as a user runs it (issue 21): ``omnisfm reconstruct FOLDER --rig
LAYOUT --baseline-m B --jobs 1`` on a folder of the rig's frame files, its RESULT.json read back against the truth.

The rigs of :mod:`core.synthetic.rig_render` (``stereo``, ``dual-fisheye``, ``stereo-module``: the proxy of issue
21's real module, its circles clipped top and bottom, the zoo's sensor and JPEG 90), 10 frames at ``--lens-width``
px per lens (cached in ~/.cache/omnisfm), are written as lossless PNG frame files (the decoded frames
:mod:`bench.rig_rendered` calibrates: the module's JPEG is not compressed twice; with ``--as-files`` one file per
lens and frame, ``--rig files:cam{sensor}_*.png``); with ``--sample`` also a copy of
``sample_projects/stereo_rig_room`` (its JPEG frames, the rig recorded in its project.json). Per run:

* the contract of RESULT.json's ``"rig"`` (README "Camera rigs"; ``docs/conventions.md``): every entry's keys,
  sensor 0 the reference (R = I, t = 0), R a rotation, sensor 1's baseline |c| = |-R^T t| the length given;
* against the truth, read with X_sensor = R X_rig + t: the rig rotation and the baseline direction errors (deg),
  each lens's view field (centre distance, largest semi-axis difference, px; goal 2 px), each lens's theta error
  (|off-axis angle of RESULT.json's camera - the truth's| at the same pixel, deg, median / max) over the pixels of
  its true view field inside its region (the frame's clipped parts have no matches), the reported deviations;
* the verdict, the RMS and the CPU seconds of the command (user + sys of the child, ``--jobs 1``).

Goals (issue 21, 10 frames): rotation <= 0.05 deg, baseline direction <= 0.5 deg, theta <= 0.1 deg, view fields
within 2 px; the real module's: 0.5 deg, 3 deg, 1 deg.

Run: .venv/bin/python bench/rig_cli.py [--rigs stereo-module] [--lens-width W] [--as-files] [--sample] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.rig_calibration import GOALS, rig_errors  # noqa: E402
from bench.rig_rendered import LENS_WIDTH, theta_errors  # noqa: E402
from core.cameras.registry import camera_from_dict  # noqa: E402
from core.geometry.transforms import Rigid3  # noqa: E402
from core.viewfield.multi import view_field_errors_px  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

#: the keys every entry of RESULT.json's "rig" list carries (README "Camera rigs")
RIG_ENTRY_KEYS = ("sensor", "R", "t", "view_field", "camera", "theta_of_r", "std")
#: the view-field goal of issue 21 (px)
VIEW_FIELD_GOAL_PX = 2.0


def _num(v, digits: int = 4) -> str:
    """A deviation of RESULT.json (null where undetermined) as text."""
    return "undetermined" if v is None else f"{v:.{digits}f}"


def omnisfm(*args) -> tuple[subprocess.CompletedProcess, float]:
    """``omnisfm ARGS`` of this repository (a subprocess, offscreen Qt) and its CPU seconds (user + sys)."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONPATH=str(REPO))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "omnisfm"), *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return proc, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def contract_problems(rig: list, baseline: float | None) -> list[str]:
    """What RESULT.json's ``"rig"`` list breaks of its contract (module docstring); [] when it holds."""
    problems = []
    for k, entry in enumerate(rig):
        missing = [key for key in RIG_ENTRY_KEYS if key not in entry]
        if missing or entry.get("sensor") != k:
            problems.append(f"entry {k}: sensor {entry.get('sensor')!r}, missing {missing}")
            continue
        R, t = np.array(entry["R"], float), np.array(entry["t"], float)
        if R.shape != (3, 3) or t.shape != (3,) or abs(np.linalg.det(R) - 1) > 1e-9 or \
                np.abs(R.T @ R - np.eye(3)).max() > 1e-9:
            problems.append(f"entry {k}: R is not a rotation or t not 3 numbers")
        if k == 0 and (np.abs(R - np.eye(3)).max() > 1e-12 or np.abs(t).max() > 1e-12):
            problems.append("sensor 0 is not the reference (R = I, t = 0)")
        if k == 1 and baseline is not None and abs(np.linalg.norm(-R.T @ t) - baseline) > 1e-9 * baseline:
            problems.append(f"sensor 1's baseline {np.linalg.norm(t):.6g} is not the {baseline:g} given")
        table = np.array(entry["theta_of_r"], float)
        if table.ndim != 2 or table.shape[1] != 2 or np.any(np.diff(table[:, 1]) <= 0):
            problems.append(f"entry {k}: theta_of_r is not an increasing [r, theta] table")
    return problems


def in_region_view_field_pixels(camera, size: tuple[int, int], step: float = 4.0) -> np.ndarray:
    """Pixels (N, 2), ``step`` px apart, inside the true view field of ``camera`` and inside its region of
    ``size`` (W, H) px."""
    (cx, cy), r = camera.view_field.center, camera.r_max
    g = np.arange(-r, r + step, step)
    xy = np.stack(np.meshgrid(cx + g, cy + g), -1).reshape(-1, 2)
    inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] <= size[0] - 1) & (xy[:, 1] <= size[1] - 1)
    xy = xy[inside]
    return xy[camera.view_field.contains(xy, margin=1.0)]


def evaluate(name: str, doc: dict, truth_rig, baseline: float | None, seconds: float) -> dict:
    """Print and return RESULT.json ``doc``'s rig against ``truth_rig`` (:class:`core.scene.rig.Rig` with the
    true cameras and sensor_from_rig)."""
    rig = doc["rig"]
    problems = contract_problems(rig, baseline)
    found = Rigid3(np.array(rig[1]["R"], float), np.array(rig[1]["t"], float))
    rot, direction = rig_errors(found, truth_rig.sensors[1].sensor_from_rig)
    std = rig[1]["std"]
    row = {"rot": rot, "dir": direction, "std_rot": std["rotation_deg"], "std_dir": std["baseline_direction_deg"],
           "verdict": doc["verdict"]["status"], "seconds": seconds, "problems": problems, "vf": [], "theta": [],
           "rim_std": []}
    print(f"  {name}: contract {'holds' if not problems else 'BROKEN: ' + '; '.join(problems)}; rotation "
          f"{rot:.4f} deg (std {std['rotation_deg']}), baseline direction {direction:.3f} deg (std "
          f"{std['baseline_direction_deg']}), RMS {doc['rms_reprojection_px']:.3f} px, {doc['points3d']} points, "
          f"verdict {doc['verdict']['status']}, {seconds:.0f} CPU s")
    for k, (entry, sensor) in enumerate(zip(rig, truth_rig.sensors)):
        dc, da = view_field_errors_px(ViewField.from_dict(entry["view_field"]), sensor.view_field)
        camera = camera_from_dict(entry["camera"])
        med, worst = theta_errors(camera, sensor.camera, in_region_view_field_pixels(sensor.camera, sensor.size))
        row["vf"].append(max(dc, da))
        row["theta"].append(worst)
        row["rim_std"].append(entry["std"]["theta_rim_deg"])
        print(f"    lens {k} ({camera.model.name}): view field centre {dc:.2f} px, semi-axes {da:.2f} px; theta "
              f"error over its in-frame view field median {med:.4f} / max {worst:.4f} deg (rim std "
              f"{entry['std']['theta_rim_deg']})")
    print(f"    verdict: {' | '.join(doc['verdict']['reasons'])}", flush=True)
    return row


#: the ``files:PATTERN`` of :func:`run_rendered`'s one file per lens (``--as-files``)
FILES_PATTERN = "cam{sensor}_*.png"


def run_rendered(kind: str, lens_width: int, work: Path, as_files: bool = False) -> dict:
    """The rendered rig ``kind`` written as PNG frames into ``work/kind``, then ``omnisfm reconstruct --rig``; with
    ``as_files`` each lens's region of every frame as its own file (``cam<index><lens>_<frame>.png``) and ``--rig
    files:cam{sensor}_*.png`` (each lens its own make: the layout does not say one)."""
    from core.scene.rig import sensor_image
    from core.synthetic.rig_render import cached_rendered_rig

    rendered = cached_rendered_rig(kind, 10, lens_width)
    folder = work / f"{kind}_{lens_width}{'_files' if as_files else ''}" / "frames"
    folder.mkdir(parents=True)
    for k, frame in enumerate(rendered.frames):
        if as_files:
            for n, sensor in enumerate(rendered.rig.sensors):      # named <index><name>: sorted in sensor order
                cv2.imwrite(str(folder / f"cam{n}{sensor.name}_{k:02d}.png"), sensor_image(frame, sensor))
        else:
            cv2.imwrite(str(folder / f"frame_{k:02d}.png"), frame)
    W, H = rendered.frame_size
    layout = f"files:{FILES_PATTERN}" if as_files else rendered.rig.layout
    baseline = float(np.linalg.norm(rendered.rig.sensors[1].sensor_from_rig.center))
    print(f"{kind}: 10 frames of {W} x {H} px as PNG{' files per lens' if as_files else ''} in {folder}; omnisfm "
          f"reconstruct --rig {layout} --baseline-m {baseline:g} --jobs 1", flush=True)
    out = folder.parent / "RESULT.json"
    proc, seconds = omnisfm("reconstruct", folder, "--rig", layout, "--baseline-m", baseline,
                            "--jobs", "1", "--save-project", folder.parent / "project", "--out", out, "--quiet")
    if proc.returncode not in (0, 3) or not out.is_file():
        raise SystemExit(f"{kind}: exit {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return evaluate(kind, json.loads(out.read_text()), rendered.rig, baseline, seconds)


def run_sample(work: Path) -> dict:
    """A copy of sample_projects/stereo_rig_room through ``omnisfm reconstruct COPY --rig side-by-side
    --baseline-m 0.12``, against its truth (:func:`core.synthetic.rig_render.stereo_rig` at 480 px per lens)."""
    from core.synthetic.rig_render import STEREO_BASELINE_M, stereo_rig

    copy = work / "stereo_rig_room"
    shutil.copytree(REPO / "sample_projects" / "stereo_rig_room", copy)
    print(f"sample: omnisfm reconstruct {copy} --rig side-by-side --baseline-m {STEREO_BASELINE_M:g} --jobs 1",
          flush=True)
    out = work / "sample_RESULT.json"
    proc, seconds = omnisfm("reconstruct", copy, "--rig", "side-by-side", "--baseline-m", STEREO_BASELINE_M,
                            "--jobs", "1", "--out", out, "--quiet")
    if proc.returncode not in (0, 3) or not out.is_file():
        raise SystemExit(f"sample: exit {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return evaluate("sample", json.loads(out.read_text()), stereo_rig(480), STEREO_BASELINE_M, seconds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rigs", default="stereo-module", help="rendered rigs, comma-separated ('' for none)")
    ap.add_argument("--lens-width", type=int, default=None, help="px per lens, all rigs (default: rig_rendered's)")
    ap.add_argument("--as-files", action="store_true", help="each lens's image its own file (--rig files:PATTERN)")
    ap.add_argument("--sample", action="store_true", help="also a copy of sample_projects/stereo_rig_room")
    ap.add_argument("--keep", type=Path, default=None, help="work in this new folder and keep it (default: a "
                                                               "temporary folder, removed)")
    args = ap.parse_args()
    print(f"load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; goals: rotation "
          f"{GOALS['rotation_deg']} deg, baseline direction {GOALS['direction_deg']} deg, theta {GOALS['theta_deg']} "
          f"deg, view fields {VIEW_FIELD_GOAL_PX:g} px", flush=True)
    if args.keep is not None:
        args.keep.mkdir(parents=True)
    work = args.keep or Path(tempfile.mkdtemp(prefix="rig-cli-"))
    rows = {}
    try:
        for kind in [k for k in args.rigs.split(",") if k]:
            rows[kind] = run_rendered(kind, args.lens_width or LENS_WIDTH[kind], work, args.as_files)
        if args.sample:
            rows["sample"] = run_sample(work)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print()
    for name, r in rows.items():
        print(f"{name}: rotation {r['rot']:.4f} deg (std {_num(r['std_rot'])}), baseline direction {r['dir']:.3f} "
              f"deg (std {_num(r['std_dir'], 3)}), theta max per lens {[round(v, 4) for v in r['theta']]} deg (rim "
              f"std {[_num(v) for v in r['rim_std']]}), view fields within {max(r['vf']):.2f} px, contract "
              f"{'holds' if not r['problems'] else 'broken'}, verdict {r['verdict']}, {r['seconds']:.0f} CPU s")
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

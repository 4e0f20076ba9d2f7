"""Issue 16's held-back camera, rendered at its own size, through the product exactly as a user runs it.

The lens zoo's cases (core/synthetic/lens_zoo.py; by default "clipped top/bottom, carpet at the rim": 200 deg, the
image circle of radius 560 px clipped by the 960 px frame height, the grey carpet up to the rim) at 1280 x 960 px
with ``--views`` (25) of the zoo's poses (seed 16, as bench/lens_zoo.py), written as a folder of plain PNG images
(no view fields, no project.json), then ``omnisfm reconstruct FOLDER --out R.json --jobs 2`` (app.cli.main, the
``omnisfm`` command of this worktree, under ``nice -n 19``; ``--no-lines`` with the option). ``--carpet-grey`` and
``--glare`` change the zoo's CARPET_GREY (40) and GLARE_GREY (8) for the render only (a darker, lower-contrast
rim), never the zoo's defaults. Renders are cached in ~/.cache/omnisfm/holdback/ (never in git), keyed as
bench/lens_zoo.py's cache (case, rendering code) plus the sensor constants.

Printed per run: the exit code, the verdict and every warning; the joint view field (the step "view field (all
images)") and the final camera's centre and r_max against the truth; theta(r) error median / max over a grid of
pixels within 0.95 r_max of the true centre (bench/lens_zoo.compared_pixels) and, of those, the ones inside the
frame; the relative rotations and translation directions of every pair against the true poses (median / max);
CPU seconds (the command's process tree, sampled from /proc at each progress line) per stage
(bench/walk_scaling.PHASES, by the progress messages) and in all (the last sample, or getrusage of the waited children if larger: user + sys),
and the largest process's peak RSS.
Run: .venv/bin/python bench/holdback_render.py [--case NAME] [--views 25] [--carpet-grey 40] [--glare 8]
[--no-lines] [--jobs 2]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import core.synthetic.lens_zoo as zoo  # noqa: E402
from core.cameras.registry import camera_from_dict  # noqa: E402
from core.geometry.transforms import Rigid3  # noqa: E402
from lens_zoo import (SEED, compared_pixels, relative_direction_errors_deg,  # noqa: E402
                      relative_rotation_errors_deg, render_fingerprint)
from walk_scaling import PHASES  # noqa: E402

CACHE = Path.home() / ".cache" / "omnisfm" / "holdback"
#: the held-back camera's frame (issue 16)
SIZE = (1280, 960)
DEFAULT_CASE = "clipped top/bottom, carpet at the rim"


def find_case(name: str):
    cases = {c.name: c for c in zoo.lens_zoo(SIZE[0])}
    matches = [c for n, c in cases.items() if n.startswith(name)]
    if len(matches) != 1:
        raise SystemExit(f"--case {name!r}: give the start of one of {sorted(cases)}")
    return matches[0]


def rendered_views(case, views: int, carpet_grey: float, glare: float) -> list[Path]:
    """The PNG paths of ``views`` renders of ``case`` with the sensor constants given (rendered on the first call).
    The zoo's poses and noise are drawn in sequence, so the first k of n views are the k views of a shorter run."""
    key = hashlib.sha1(f"{render_fingerprint(case)} {float(carpet_grey):g} {float(glare):g}".encode()).hexdigest()[:8]
    stem = case.name.replace(" ", "_").replace("/", "-").replace(",", "")
    folder = CACHE / f"{stem}_{SIZE[0]}_{views}v_seed{SEED}_carpet{carpet_grey:g}_glare{glare:g}_{key}"
    paths = [folder / f"view_{k:02d}.png" for k in range(views)]
    if all(p.is_file() for p in paths):
        return paths
    for longer in sorted(CACHE.glob(folder.name.replace(f"_{views}v_", "_*v_"))):
        if int(longer.name.split("v_seed")[0].rsplit("_", 1)[1]) > views:    # its first ``views`` views are these
            return [longer / p.name for p in paths]
    saved = zoo.CARPET_GREY, zoo.GLARE_GREY
    zoo.CARPET_GREY, zoo.GLARE_GREY = carpet_grey, glare
    try:
        t0 = time.process_time()
        images = zoo.render_lens_views(case, views, seed=SEED)
    finally:
        zoo.CARPET_GREY, zoo.GLARE_GREY = saved
    folder.mkdir(parents=True, exist_ok=True)
    for p, img in zip(paths, images):
        cv2.imwrite(str(p), img)
    print(f"rendered {views} views in {time.process_time() - t0:.0f} CPU s -> {folder}", file=sys.stderr)
    return paths


def _tree_cpu(root: int) -> float:
    """CPU seconds (user + sys) of process ``root`` and its live descendants, plus its waited-for children."""
    tick = os.sysconf("SC_CLK_TCK")
    stats = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            stats[int(d.name)] = (int(fields[1]), sum(int(v) for v in fields[11:15]))   # ppid; u, s, cu, cs
    tree, frontier = {root}, [root]
    while frontier:
        p = frontier.pop()
        kids = [q for q, (pp, _) in stats.items() if pp == p and q not in tree]
        tree.update(kids)
        frontier += kids
    return sum(stats[p][1] for p in tree if p in stats) / tick


def run_product(paths: list[Path], out_json: Path, jobs: int, no_lines: bool) -> dict:
    """Copy ``paths`` into a new folder and run ``omnisfm reconstruct`` (this worktree's) on it."""
    folder = out_json.parent / "images"
    folder.mkdir()
    for p in paths:
        (folder / p.name).write_bytes(p.read_bytes())
    cmd = ["nice", "-n", "19", sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())",
           "reconstruct", str(folder), "--out", str(out_json),
           "--jobs", str(jobs)] + (["--no-lines"] if no_lines else [])
    env = dict(os.environ, PYTHONPATH=str(REPO), QT_QPA_PLATFORM="offscreen")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    stdout = open(out_json.parent / "stdout.txt", "w")
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=stdout, text=True, env=env, cwd=REPO)
    phase, last_cpu, cpu_by_phase, lines, last_sample = "setup", 0.0, {}, [], 0.0
    log = open(out_json.parent / "stderr.txt", "w")          # written as it comes: a cut-off run leaves its stages
    for line in proc.stderr:
        last_sample = max(last_sample, _tree_cpu(proc.pid))
        lines.append(f"[{time.perf_counter() - t0:7.1f} s, CPU {last_sample:7.1f} s] {line.rstrip()}")
        print(lines[-1], file=log, flush=True)
        new = next((name for key, name in PHASES if key in line), phase)
        if new != phase:
            cpu = _tree_cpu(proc.pid)
            cpu_by_phase[phase] = cpu_by_phase.get(phase, 0.0) + cpu - last_cpu
            phase, last_cpu = new, cpu
    proc.wait()
    stdout.close()
    log.close()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the forkserver's workers are not waited for by the command: their CPU is only in the /proc samples
    total = max((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), last_sample)
    cpu_by_phase[phase] = cpu_by_phase.get(phase, 0.0) + max(0.0, total - last_cpu)
    return {"rc": proc.returncode, "stderr": lines, "cpu": total, "cpu_by_phase": cpu_by_phase,
            "wall": time.perf_counter() - t0, "peak_mb": after.ru_maxrss / 1024.0}


def report(case, views: int, run: dict, doc: dict | None) -> None:
    truth = case.camera
    tc, tr = np.array(truth.view_field.center), truth.r_max
    print(f"exit code {run['rc']}; CPU {run['cpu']:.0f} s (wall {run['wall']:.0f} s), largest process peak "
          f"{run['peak_mb']:.0f} MB")
    print("CPU s per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in run["cpu_by_phase"].items()))
    if doc is None:
        print("no RESULT.json; the last lines of stderr:")
        print("\n".join("    " + s for s in run["stderr"][-15:]))
        return
    verdict = doc.get("verdict", {})
    print(f"verdict: {json.dumps(verdict)[:600]}")
    warnings = doc.get("warnings", [])
    print(f"{len(warnings)} warnings; 'not trustworthy' among them: "
          f"{'yes' if any('not trustworthy' in w for w in warnings) else 'no'}")
    for w in warnings:
        print(f"  - {w}")
    for step in doc.get("steps", []):
        if str(step.get("name", step.get("step", ""))).startswith("view field"):
            print(f"step {json.dumps(step)[:700]}")
    cam = camera_from_dict(doc["camera"])
    vf = cam.view_field
    print(f"final camera {cam.model.name} {np.round(cam.params, 5).tolist()}: centre ({vf.center[0]:.1f}, "
          f"{vf.center[1]:.1f}) err {np.hypot(*(np.array(vf.center) - tc)):.2f} px, r_max {cam.r_max:.1f} "
          f"(true {tr:.1f}, err {cam.r_max - tr:+.1f} px); truth centre ({tc[0]:.1f}, {tc[1]:.1f})")
    px = compared_pixels(tc, 0.95 * tr)
    err = np.degrees(np.abs(np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1, 1))
                            - np.arccos(np.clip(truth.pixels_to_rays(px)[:, 2], -1, 1))))
    inside = (px[:, 0] >= 0) & (px[:, 0] <= SIZE[0] - 1) & (px[:, 1] >= 0) & (px[:, 1] <= SIZE[1] - 1)
    print(f"theta(r) err within 0.95 r_max: median {np.median(err):.3f} / max {err.max():.3f} deg; of those in the "
          f"frame {np.median(err[inside]):.3f} / {err[inside].max():.3f} deg")
    names = [p["image"] for p in doc["poses"]]
    poses = [Rigid3(np.array(p["R"]), np.array(p["t"])) for p in doc["poses"]]
    all_true = [Rigid3(R.T, -R.T @ c) for c, R in zoo.zoo_poses(views, SEED)]
    index = [int(Path(n).stem.split("_")[-1]) for n in names]
    true_poses = [all_true[k] for k in index]
    rot = relative_rotation_errors_deg(poses, true_poses)
    dirs = relative_direction_errors_deg(poses, true_poses)
    print(f"{len(poses)} of {views} views posed, {doc.get('points3d')} points, RMS {doc.get('rms_reprojection_px'):.3f}"
          f" px; relative rotations err median / max {np.median(rot):.3f} / {rot.max():.3f} deg, translation "
          f"directions {np.median(dirs):.2f} / {dirs.max():.2f} deg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=DEFAULT_CASE, help="the start of a zoo case's name")
    ap.add_argument("--views", type=int, default=25)
    ap.add_argument("--carpet-grey", type=float, default=zoo.CARPET_GREY)
    ap.add_argument("--glare", type=float, default=zoo.GLARE_GREY)
    ap.add_argument("--no-lines", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--keep", type=Path, help="keep the folder and R.json here (a new folder)")
    args = ap.parse_args()
    case = find_case(args.case)
    paths = rendered_views(case, args.views, args.carpet_grey, args.glare)
    if args.render_only:
        return
    print(f"## {case.name}, {SIZE[0]} x {SIZE[1]} px, {args.views} views, carpet grey {args.carpet_grey:g}, glare "
          f"{args.glare:g}, {'--no-lines' if args.no_lines else 'with lines'}, --jobs {args.jobs}")
    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        work = args.keep if args.keep is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        out = work / "R.json"
        run = run_product(paths, out, args.jobs, args.no_lines)
        doc = json.loads(out.read_text()) if out.is_file() else None
        report(case, args.views, run, doc)


if __name__ == "__main__":
    main()

"""Scaling of ``omnisfm reconstruct`` with the number of views: the first 25, 50, 100 and 200 views of the
rendered 190-degree walk with loops (:mod:`core.synthetic.walk`), ground truth known (issue 17).

The walk is rendered once and cached under ``~/.cache/omnisfm/walk-<W>x<H>-<views>`` (never in git). Each size
runs in its own process (a fresh peak memory), as ``omnisfm reconstruct`` of a new project of those images runs
it (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`, the CLI's defaults, ``--jobs``
processes). Printed per size: wall time, peak memory (the run's process and its worker processes, getrusage
maxrss), the views registered, the pairs matched and why, the rotation error of every view against the truth
(relative to view 0), the θ(r) error over r <= 0.95 r_max against the true lens, and where the time went (feature
detection, pair matching, the per-pair two-view runs, the rest: averaging, chaining, bundle adjustments,
densification); then the growth factor of the time per doubling of the views (goal <= 2.3) and the goals of
issue 17 for 200 views (all registered, rotations within 0.2 deg, θ within 0.1 deg, <= 10 min, <= 4 GB).

    python bench/walk_scaling.py                     # 25, 50, 100, 200 views
    python bench/walk_scaling.py --views 25 50 --jobs 2 --timeout 1800
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.synthetic.walk import LAPS, VIEWS_PER_LAP, WALK_SIZE, render_walk, walk_camera, walk_poses  # noqa: E402

CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "omnisfm"
#: phases of the run, by the first words of the progress messages (core.parallel labels, sequence.py's steps)
PHASES = (("features", "detect"), ("pairs matched", "match"), ("two-view autocalibration", "two-view"))


def walk_folder(n_total: int = VIEWS_PER_LAP * LAPS, size=WALK_SIZE) -> Path:
    """The cached frames walk_000.png ... of the whole walk (rendered on the first call)."""
    folder = CACHE / f"walk-{size[0]}x{size[1]}-{n_total}"
    done = folder / "complete"
    if not done.exists():
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        for k, frame in enumerate(render_walk(n_total, size)):
            cv2.imwrite(str(folder / f"walk_{k:03d}.png"), frame)
        done.write_text(f"rendered in {time.perf_counter() - t0:.0f} s\n")
    return folder


class PhaseClock:
    """A reporter that adds the wall time between two progress messages to the phase of the first."""

    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.phase = "setup"
        self.seconds: dict[str, float] = {}

    def update(self, fraction: float, message: str = "") -> None:
        now = time.perf_counter()
        self.seconds[self.phase] = self.seconds.get(self.phase, 0.0) + now - self.t
        self.t = now
        self.phase = next((name for key, name in PHASES if key in message), "rest")

    def check_cancelled(self) -> None:
        pass


def _rotation_errors_deg(poses, truth) -> np.ndarray:
    """(n,) angle (deg) of each view's rotation relative to view 0 against the true one."""
    out = []
    for p, q in zip(poses, truth):
        est = p.R @ poses[0].R.T
        true = q.R @ truth[0].R.T
        c = (np.trace(est @ true.T) - 1) / 2
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.array(out)


def run_one(n: int, jobs: int | None, structure: str) -> dict:
    """Reconstruct the first ``n`` views in a fresh project (this process) and measure it."""
    from core.io.project import new_project
    from core.parallel import make_executor
    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.multi_view.sequence_project import reconstruct_project
    from core.pipeline.multi_view.view_graph import VIEW_GRAPH_STEP

    source = walk_folder()
    truth_camera = walk_camera()
    truth = walk_poses(n)
    with tempfile.TemporaryDirectory() as tmp:
        names = []
        for k in range(n):
            name = f"walk_{k:03d}.png"
            try:
                os.link(source / name, Path(tmp) / name)
            except OSError:
                shutil.copy(source / name, Path(tmp) / name)
            names.append(name)
        project = new_project(tmp, names)
        clock = PhaseClock()
        t0 = time.perf_counter()
        out: dict = {"views": n}
        with make_executor(jobs) as executor:
            try:
                result, _ = reconstruct_project(project, SequenceOptions(structure=structure), clock, executor)
            except Exception as exc:          # the failure is a measurement too
                out["error"] = f"{type(exc).__name__}: {exc}"
                result = None
        clock.update(1.0, "end")
        out["seconds"] = time.perf_counter() - t0
        out["phases"] = {k: round(v, 1) for k, v in clock.seconds.items()}
    if result is not None:
        out["registered"] = len(result.poses)
        rot = _rotation_errors_deg(result.poses, truth)
        out["rotation_deg"] = {"median": float(np.median(rot)), "max": float(np.max(rot))}
        r = np.linspace(0.0, 0.95 * truth_camera.r_max, 60)[1:]
        dth = np.degrees(np.abs(result.camera.theta_of_r(r) - truth_camera.theta_of_r(r)))
        out["theta_deg"] = {"median": float(np.median(dth)), "max": float(np.max(dth))}
        step = next((s for s in result.steps if s["name"] == VIEW_GRAPH_STEP), None)
        out["pairs"] = None if step is None else step["message"]
        out["warnings"] = len(result.warnings)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out["peak_mb"] = {"process": self_kb / 1024, "largest_worker": children_kb / 1024}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    ap.add_argument("--structure", default="pairwise", choices=("pairwise", "incremental"))
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per size before it is stopped")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)      # internal: one size in this process
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(run_one(args.one, args.jobs, args.structure)))
        return 0
    t0 = time.perf_counter()
    folder = walk_folder()
    print(f"walk: {VIEWS_PER_LAP * LAPS} views {WALK_SIZE[0]}x{WALK_SIZE[1]} in {folder} "
          f"({(folder / 'complete').read_text().strip()}; this call {time.perf_counter() - t0:.0f} s)")
    rows = []
    for n in args.views:
        cmd = [sys.executable, __file__, "--one", str(n), "--structure", args.structure]
        if args.jobs is not None:
            cmd += ["--jobs", str(args.jobs)]
        t = time.perf_counter()
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
            row = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else {
                "views": n, "error": done.stderr.strip().splitlines()[-1:]}
        except subprocess.TimeoutExpired:
            row = {"views": n, "error": f"stopped after {args.timeout:.0f} s", "seconds": time.perf_counter() - t}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\n{'views':>5} {'wall s':>8} {'growth':>6} {'peak MB':>8} {'reg':>4} {'rot med/max deg':>16} "
          f"{'theta med/max deg':>18}  where the time went (s)")
    prev = None
    for row in rows:
        growth = ("" if prev is None or "seconds" not in prev or "seconds" not in row else
                  f"{row['seconds'] / prev['seconds']:.2f}")
        peak = row.get("peak_mb", {})
        rot, th = (("" if v is None else "{median:.3f}/{max:.3f}".format(**v))
                   for v in (row.get("rotation_deg"), row.get("theta_deg")))
        print(f"{row['views']:>5} {row.get('seconds', float('nan')):>8.1f} {growth:>6} "
              f"{peak.get('process', 0) + peak.get('largest_worker', 0):>8.0f} {row.get('registered', 0):>4} "
              f"{rot:>16} {th:>18}  {row.get('phases', row.get('error'))}")
        prev = row
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

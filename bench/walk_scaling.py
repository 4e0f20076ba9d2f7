"""Scaling of ``omnisfm reconstruct`` with the number of views: the first 25, 50, 100 and 200 views of the
rendered 190-degree walk with loops (:mod:`core.synthetic.walk`), ground truth known (issue 17).

The walk is rendered once and cached under ``~/.cache/omnisfm/walk-<W>x<H>-<views>`` (never in git). Each size
runs in its own process (a fresh peak memory), as ``omnisfm reconstruct`` of a new project of those images runs
it (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`, the CLI's defaults, ``--jobs``
processes). Printed per size: wall time, peak memory (the run's process and its worker processes, getrusage
maxrss, /proc VmHWM of the workers), CPU seconds (the run's process, its workers: the measure that holds on a
shared machine), the views registered, the pairs matched and why, the rotation error of every view against the truth
(relative to view 0), the θ(r) error over r <= 0.95 r_max against the true lens, and where the time went (feature
detection, pair matching, the per-pair two-view runs, the rest: averaging, chaining, bundle adjustments,
densification); then the growth factor of the time per doubling of the views (goal <= 2.3) and the goals of
issue 17 for 200 views (all registered, rotations within 0.2 deg, θ within 0.1 deg, <= 10 min, <= 4 GB).

``--stage matching`` times only the part that pair selection and the executor change (features, selection,
matching, with the true view field) and counts the retrieval pairs whose true centres are within 0.5 m.

    python bench/walk_scaling.py                     # 25, 50, 100, 200 views
    python bench/walk_scaling.py --views 25 50 --jobs 2 --timeout 1800
    python bench/walk_scaling.py --stage matching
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
    """A reporter that adds the wall time (and this process's CPU time) between two progress messages to the
    phase of the first; the messages also go to stderr with their time."""

    def __init__(self) -> None:
        self.t, self.cpu = time.perf_counter(), time.process_time()
        self.start = self.t
        self.phase = "setup"
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}
        self.last = ""

    def update(self, fraction: float, message: str = "") -> None:
        now, cpu = time.perf_counter(), time.process_time()
        self.seconds[self.phase] = self.seconds.get(self.phase, 0.0) + now - self.t
        self.cpu_seconds[self.phase] = self.cpu_seconds.get(self.phase, 0.0) + cpu - self.cpu
        self.t, self.cpu = now, cpu
        self.phase = next((name for key, name in PHASES if key in message), "rest")
        if message.split(":")[0] != self.last:
            print(f"[{now - self.start:7.1f} s] {message}", file=sys.stderr, flush=True)
            self.last = message.split(":")[0]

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


#: a retrieval pair is "near" when its true camera centres are closer than this (m; neighbours in order are 0.14 m
#: apart)
NEAR_M = 0.5


def match_one(n: int, jobs: int | None) -> dict:
    """The matching stage only (this change's part) of the first ``n`` views: features, pair selection and pair
    matching with the true view field, timed; and how many retrieval pairs are near in truth (NEAR_M)."""
    from core.io.images import read_image
    from core.parallel import make_executor
    from core.pipeline.multi_view.pair_selection import RETRIEVAL
    from core.pipeline.multi_view.sequence_project import detect_all, match_all_pairs, pairs_to_match

    source = walk_folder()
    images = [read_image(source / f"walk_{k:03d}.png") for k in range(n)]
    vfs = [walk_camera().view_field] * n
    centres = np.array([p.center for p in walk_poses(n)])
    clock = PhaseClock()
    t0, c0 = time.perf_counter(), time.process_time()
    with make_executor(jobs) as executor:
        features = detect_all(images, vfs, clock, executor)
        t_select = time.perf_counter()
        selection = pairs_to_match(n, features)
        t_select = time.perf_counter() - t_select
        matches = match_all_pairs(images, vfs, n, clock, features=features, selection=selection, executor=executor)
        workers = [_worker_usage(pid) for pid in getattr(executor, "worker_pids", list)()]
    clock.update(1.0, "end")
    retrieved = [(p.i, p.j) for p in selection.pairs if p.reason == RETRIEVAL]
    near = [np.linalg.norm(centres[i] - centres[j]) < NEAR_M for i, j in retrieved]
    closures = [k for k, (i, j) in zip(near, retrieved) if j - i > 10]
    return {"views": n, "seconds": time.perf_counter() - t0, "select_seconds": round(t_select, 2),
            "phases": {k: round(v, 1) for k, v in clock.seconds.items()},
            "cpu_seconds": {"process": round(time.process_time() - c0, 1),
                            "workers": round(sum(w[0] for w in workers), 1)},
            "pairs": selection.summary(), "matches_per_pair": float(np.mean([len(m) for m in matches.values()])),
            "retrieval_near": f"{sum(near)} of {len(near)}",
            "loop_closures_near": f"{sum(closures)} of {len(closures)} retrieval pairs more than 10 views apart",
            "peak_mb": {"process": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
                        "workers": round(sum(w[1] for w in workers) / 1024)}}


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
            workers = [_worker_usage(pid) for pid in getattr(executor, "worker_pids", list)()]
        clock.update(1.0, "end")
        out["seconds"] = time.perf_counter() - t0
        out["phases"] = {k: round(v, 1) for k, v in clock.seconds.items()}
        out["cpu_phases"] = {k: round(v, 1) for k, v in clock.cpu_seconds.items()}
        out["cpu_seconds"] = {"process": round(time.process_time(), 1),
                              "workers": round(sum(w[0] for w in workers), 1)}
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
    out["peak_mb"] = {"process": round(self_kb / 1024), "workers": round(sum(w[1] for w in workers) / 1024)}
    return out


def _worker_usage(pid: int) -> tuple[float, float]:
    """(CPU seconds, peak resident kB) of a worker process so far (Linux /proc; zeros elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        hwm = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                   if line.startswith("VmHWM:"))
        return cpu, float(hwm)
    except (OSError, StopIteration, IndexError, ValueError):
        return 0.0, 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    ap.add_argument("--structure", default="pairwise", choices=("pairwise", "incremental"))
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per size before it is stopped")
    ap.add_argument("--stage", default="all", choices=("all", "matching"),
                    help="all: the whole reconstruction; matching: features, pair selection and matching only")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)      # internal: one size in this process
    args = ap.parse_args(argv)
    if args.one is not None:
        row = match_one(args.one, args.jobs) if args.stage == "matching" else run_one(args.one, args.jobs,
                                                                                       args.structure)
        print(json.dumps(row))
        return 0
    t0 = time.perf_counter()
    folder = walk_folder()
    print(f"walk: {VIEWS_PER_LAP * LAPS} views {WALK_SIZE[0]}x{WALK_SIZE[1]} in {folder} "
          f"({(folder / 'complete').read_text().strip()}; this call {time.perf_counter() - t0:.0f} s)")
    rows = []
    for n in args.views:
        cmd = [sys.executable, __file__, "--one", str(n), "--structure", args.structure, "--stage", args.stage]
        if args.jobs is not None:
            cmd += ["--jobs", str(args.jobs)]
        t = time.perf_counter()
        try:         # the run's progress lines pass through to stderr
            done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=args.timeout)
            row = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else {
                "views": n, "error": f"exit {done.returncode}"}
        except subprocess.TimeoutExpired:
            row = {"views": n, "error": f"stopped after {args.timeout:.0f} s", "seconds": time.perf_counter() - t}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\n{'views':>5} {'wall s':>8} {'growth':>6} {'CPU s':>8} {'growth':>6} {'peak MB':>8} {'reg':>4} "
          f"{'rot med/max deg':>16} {'theta med/max deg':>18}  where the wall time went (s)")
    prev = None
    for row in rows:
        cpu = sum(row.get("cpu_seconds", {}).values()) or float("nan")
        growth, cpu_growth = ("" if prev is None or not (key(prev) > 0 and key(row) > 0) else
                              f"{key(row) / key(prev):.2f}"
                              for key in (lambda r: r.get("seconds", 0.0),
                                          lambda r: sum(r.get("cpu_seconds", {}).values())))
        peak = row.get("peak_mb", {})
        rot, th = (("" if v is None else "{median:.3f}/{max:.3f}".format(**v))
                   for v in (row.get("rotation_deg"), row.get("theta_deg")))
        print(f"{row['views']:>5} {row.get('seconds', float('nan')):>8.1f} {growth:>6} {cpu:>8.1f} {cpu_growth:>6} "
              f"{peak.get('process', 0) + peak.get('workers', 0):>8.0f} {row.get('registered', 0):>4} "
              f"{rot:>16} {th:>18}  {row.get('phases', row.get('error'))}")
        prev = row
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

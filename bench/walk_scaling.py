"""Scaling of ``omnisfm reconstruct`` with the number of views: the first 25, 50, 100 and 200 views of the
rendered 190-degree walk with loops (:mod:`core.synthetic.walk`), ground truth known (issue 17).

The walk is rendered once and cached under ``~/.cache/omnisfm/walk-<W>x<H>-<views>`` (never in git). Each size
runs in its own process (a fresh peak memory), as ``omnisfm reconstruct`` of a new project of those images runs
it (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`, the CLI's defaults, ``--jobs``
processes). Printed per size (one JSON row, then a table): wall time, peak memory (the run's process and its worker processes,
getrusage maxrss, /proc VmHWM of the workers, summed), CPU seconds (the run's process and its workers: the measure
that holds on a shared machine) in all and per stage (view field, features, matching, the initial pair's two-view
autocalibration, the verification of the pairs, the registration loop with its intermediate global
adjustments, the final global adjustment; :data:`PHASES`), the structure that ran (the incremental default falls
back to the pairwise one when it cannot register an image), the views registered, the pairs matched and why, the
rotation error of every view against the truth (relative to view 0), the θ(r) error over r <= 0.95 r_max against
the true lens; then the growth factor of the CPU time per doubling of the views (goal <= 2.3) and the goals of
issue 17 for 200 views (all registered, rotations within 0.2 deg, θ within 0.1 deg, <= 10 min on 2 cores, taken
as <= 1200 CPU s, <= 4 GB).

Measured (incremental default, --jobs 2, 2 shared cores; CPU s of the process and its workers):

    views pairs  view field features matching init.pair verification registration final BA  CPU s  growth peak MB
       25   143        18.6      6.1     40.1       3.7          5.4         15.5     30.4  121.4           738
       50   288        40.7     12.6     93.2       6.4         10.9         36.5     58.8  260.9   2.15    971
      100   567        81.3     26.4    189.6       3.9         34.5        139.5    224.1  701.7   2.69   1586
    every view registered; rotation error max 0.096 / 0.071 / 0.071 deg, θ error max 0.054 / 0.013 / 0.038 deg;
    from 50 to 100 the adjustments grow 3.8 times (registration with its intermediate ones, final), the rest 2.0-2.1
    session 17, --jobs 1, load 13-15, at c605a47: 25 views 59.6 CPU s (381 MB), 50 views 128.4 (growth 2.15, 612 MB)
    and after the session's changes: 25 views 42.5 CPU s (327 MB), 50 views 103.9 (growth 2.44, 503 MB), same errors

Session 18, --views 100 200 --jobs 2 under nice 19, load 10-15 (100 views at f69206a; 200 views with the final
adjustment's reduced system by blocks of the next commit, core/optim/schur.py, made while it ran):

    views pairs  view field features matching init.pair verification registration final BA  CPU s  growth peak MB
      100   567        33.6     15.3     25.1       3.1          8.8         22.4     56.1  166.3          876+1653
      200  1183        66.6     34.9     66.6       2.9         19.5         43.8    101.9  339.7   2.04  1404+3135
    every view registered (incremental structure, no fall-back), rotation error max 0.071 / 0.105 deg, θ error max
    0.038 / 0.058 deg, 10209 / 13058 points, wall 391 / 1287 s at that load. Goals of issue 17 at 200 views: all
    registered, rotations, θ and CPU (340 s <= 1200) met; peak memory not: 4539 MB summed, the run's process 1404 MB
    and its two workers' high-water marks 3135 MB (peak MB = process + workers), 1.6 GB each already within the
    joint view-field detection (core/viewfield/joint.py: its envelope and pooled refits are tasks holding all the
    images). Then 25, 50, 100 views at 8058356 (the block-sparse reduced system), same options, load 12-15:

    views pairs  view field features matching init.pair verification registration final BA  CPU s  growth peak MB
       25   143         7.2      4.2      6.2       2.9          2.1          3.4     11.1   38.3            895
       50   288        16.4      7.6     13.8       3.6          3.8          6.4     22.4   75.3   1.97   1373
      100   567        26.9     13.8     24.5       2.9          8.1         18.6     45.5  142.0   1.89    862+1651
      200  (the row above)                                                                 339.7   2.39
    the same errors as before at 100 (rotation 0.071, θ 0.038 deg); 25 / 50: rotation 0.096 / 0.071, θ 0.054 /
    0.013 deg. From 100 to 200 the growth is 2.39 (goal 2.3), but those two runs are 40 min apart at different
    loads: the features, one task per image, grew 2.53 times and the view field 2.48 (the final BA 2.24)

``--stage mapping`` times the incremental mapping alone on cached matches (:func:`map_one`). Session 17 (one process,
load 13-15; before = c605a47, after = the k-d tree coherent counts and W by rows past 20 images):

    views  coherent   intermediate  final BA (it)      rest         CPU s          growth  peak MB     rot    θ
      25   6.9 -> 0.3   4.4 -> 3.6  10.7 -> 12.1 (39)  7.0 -> 8.4   29.0 -> 24.4           277 -> 263  0.076  0.065
      50  13.9 -> 0.5   7.4 -> 7.2  30.4 -> 28.1 (45) 10.1 -> 9.8   61.8 -> 45.5   1.86    467 -> 347  0.062  0.015
     100  33.8 -> 2.1  34.0 -> 24.1 78.4 -> 59.9 (36) 21.5 -> 20.8 167.7 -> 106.9  2.35    972 -> 545  0.069  0.037
    every view registered; rotation and θ errors the same before and after (to 1e-9 deg); growth after, per doubling

``--stage matching`` times only the part that pair selection and the executor change (features, selection,
matching, with the true view field) and counts the retrieval pairs whose true centres are within 0.5 m.

    python bench/walk_scaling.py                     # 25, 50, 100, 200 views
    python bench/walk_scaling.py --views 25 50 --jobs 2 --timeout 1800 > rows.txt
    python bench/walk_scaling.py --table rows.txt    # the table of rows printed before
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.parallel import one_numeric_thread_per_process  # noqa: E402

one_numeric_thread_per_process()   # before numpy loads: the linear algebra as the command line runs it

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from core.synthetic.walk import LAPS, VIEWS_PER_LAP, WALK_SIZE, render_walk, walk_camera, walk_poses  # noqa: E402

CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "omnisfm"
#: stages of the run, by words of the progress messages that start them (core.parallel's labels, the steps of
#: sequence_project.py, incremental.py and sequence.py), the first that a message contains; a message with none of
#: them (an LM iteration, "done") leaves the stage as it was
PHASES = (("view field", "view field"), ("features", "features"), ("pairs matched", "matching"),
          ("initial pair", "initial pair"), ("two-view autocalibration", "two-view"),
          ("verif", "verification"), ("registered", "registration"), ("global bundle adjustment", "final BA"),
          ("densif", "densification"), ("posed pairs", "densification"))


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
    """A reporter that adds the wall time and the CPU time (this process's and, through ``worker_cpu``, its worker
    processes') between two progress messages to the stage of the first (:data:`PHASES`); the messages that
    change the stage also go to stderr with their time."""

    def __init__(self, worker_cpu=lambda: 0.0) -> None:
        self.worker_cpu = worker_cpu
        self.t, self.cpu = time.perf_counter(), time.process_time() + worker_cpu()
        self.start = self.t
        self.phase = "setup"
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    def update(self, fraction: float, message: str = "") -> None:
        phase = next((name for key, name in PHASES if key in message), self.phase)
        if phase == self.phase and message != "end":
            return
        now, cpu = time.perf_counter(), time.process_time() + self.worker_cpu()
        self.seconds[self.phase] = self.seconds.get(self.phase, 0.0) + now - self.t
        self.cpu_seconds[self.phase] = self.cpu_seconds.get(self.phase, 0.0) + cpu - self.cpu
        self.t, self.cpu = now, cpu
        self.phase = phase
        print(f"[{now - self.start:7.1f} s, CPU {cpu:7.1f} s] {message}", file=sys.stderr, flush=True)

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
        t0 = time.perf_counter()
        out: dict = {"views": n}
        with make_executor(jobs) as executor:
            pids = getattr(executor, "worker_pids", list)
            clock = PhaseClock(lambda: sum(_worker_usage(pid)[0] for pid in pids()))
            try:
                result, _ = reconstruct_project(project, SequenceOptions(structure=structure), clock, executor)
            except Exception as exc:          # the failure is a measurement too
                out["error"] = f"{type(exc).__name__}: {exc}"
                result = None
            clock.update(1.0, "end")
            workers = [_worker_usage(pid) for pid in pids()]
        out["seconds"] = time.perf_counter() - t0
        out["phases"] = {k: round(v, 1) for k, v in clock.seconds.items()}
        out["cpu_phases"] = {k: round(v, 1) for k, v in clock.cpu_seconds.items()}
        out["cpu_seconds"] = {"process": round(time.process_time(), 1),
                              "workers": round(sum(w[0] for w in workers), 1)}
    if result is not None:
        out["structure"] = result.structure
        fell_back = [w for w in result.warnings if "incremental reconstruction stopped" in w]
        if fell_back:
            out["fell_back"] = fell_back[0]
        out["registered"] = len(result.poses) if result.structure == structure else 0
        rot = _rotation_errors_deg(result.poses, truth)
        out["rotation_deg"] = {"median": float(np.median(rot)), "max": float(np.max(rot))}
        r = np.linspace(0.0, 0.95 * truth_camera.r_max, 60)[1:]
        dth = np.degrees(np.abs(result.camera.theta_of_r(r) - truth_camera.theta_of_r(r)))
        out["theta_deg"] = {"median": float(np.median(dth)), "max": float(np.max(dth))}
        step = next((s for s in result.steps if s["name"] == VIEW_GRAPH_STEP), None)
        out["pairs"] = None if step is None else step["message"]
        out["points"] = int(len(result.points3d))
        kinds = {"intermediate BA": "intermediate global bundle",
                 "final BA": "global bundle adjustment", "initial pair": "(initial pair)"}
        # the final BA: the last global adjustment and its re-adjustments after the final filter
        # (core.pipeline.multi_view.sequence.refiltered_bundle), not the intermediate ones
        out["step_seconds"] = {kind: round(sum(s["seconds"] for s in result.steps if words in s["name"]
                                               and (kind != "final BA" or s["name"].startswith(words))), 1)
                               for kind, words in kinds.items()}
        out["warnings"] = len(result.warnings)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out["peak_mb"] = {"process": round(self_kb / 1024), "workers": round(sum(w[1] for w in workers) / 1024)}
    return out


def _cached_matches(n: int) -> dict:
    """The tentative matches {(i, j): (M, 4)} of the first ``n`` views as ``--stage matching`` makes them (true view
    field, the default pair selection, this process), computed once and cached beside the walk's frames."""
    from core.io.images import read_image
    from core.parallel import SerialExecutor
    from core.pipeline.multi_view.sequence_project import detect_all, match_all_pairs, pairs_to_match

    source = walk_folder()
    path = source.parent / f"{source.name}-matches" / f"first{n}.npz"
    if path.is_file():
        with np.load(path) as z:
            return {tuple(int(v) for v in key.split("_")): z[key] for key in z.files}
    images = [read_image(source / f"walk_{k:03d}.png") for k in range(n)]
    vfs = [walk_camera().view_field] * n
    executor = SerialExecutor()
    features = detect_all(images, vfs, executor=executor)
    matches = match_all_pairs(images, vfs, n, features=features, selection=pairs_to_match(n, features),
                              executor=executor)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{f"{i}_{j}": xy for (i, j), xy in matches.items()})
    return matches


def map_one(n: int, profile: Path | None = None) -> dict:
    """The incremental mapping alone (:func:`core.pipeline.multi_view.incremental.reconstruct_incremental`, one
    process, --jobs 1) on the cached matches of the first ``n`` views (:func:`_cached_matches`) with the true view
    field: CPU seconds of its parts (the pairs' coherent counts, the intermediate and the final global adjustments,
    the local ones, by wrapping the functions the mapper calls; the rest), the adjustments' iterations, and the
    errors against the truth. ``profile``: a cProfile of the mapping written there."""
    import core.pipeline.multi_view.incremental as incremental
    from core.pipeline.multi_view.sequence import SequenceOptions

    matches = _cached_matches(n)
    truth_camera, truth = walk_camera(), walk_poses(n)
    cpu: dict[str, float] = {}
    calls: dict[str, int] = {}

    def timed(name, fn, kind=lambda *a, **k: None):
        def wrapper(*args, **kwargs):
            label = kind(*args, **kwargs) or name
            c0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                cpu[label] = cpu.get(label, 0.0) + time.process_time() - c0
                calls[label] = calls.get(label, 0) + 1
        return wrapper

    # the final adjustment is the one without a refit tolerance of 0 (incremental.py's intermediate ones pass 0.0)
    final_or_not = lambda *a, **k: "intermediate BA" if k.get("refit_std_tol") == 0.0 else "final BA"  # noqa: E731
    originals = {name: getattr(incremental, name) for name in ("global_bundle", "coherent_counts", "local_bundle")}
    incremental.global_bundle = timed("global BA", originals["global_bundle"], final_or_not)
    incremental.coherent_counts = timed("coherent counts", originals["coherent_counts"])
    incremental.local_bundle = timed("local BA", originals["local_bundle"])
    profiler = None
    if profile is not None:
        import cProfile
        profiler = cProfile.Profile()
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        if profiler is not None:
            profiler.enable()
        result = incremental.reconstruct_incremental(matches, n, [truth_camera.view_field] * n, WALK_SIZE,
                                                     options=SequenceOptions())
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(str(profile))
        for name, fn in originals.items():
            setattr(incremental, name, fn)
    total = time.process_time() - c0
    rot = _rotation_errors_deg(result.poses, truth)
    r = np.linspace(0.0, 0.95 * truth_camera.r_max, 60)[1:]
    dth = np.degrees(np.abs(result.camera.theta_of_r(r) - truth_camera.theta_of_r(r)))
    iterations = {kind: [int(s["iterations"]) for s in result.steps if words in s["name"] and "iterations" in s]
                  for kind, words in (("intermediate BA", "intermediate global"), ("final BA", "global bundle adj"))}
    iterations["final BA"] = iterations["final BA"][-1:]
    return {"views": n, "stage": "mapping", "pairs": len(matches), "seconds": round(time.perf_counter() - t0, 1),
            "cpu_total": round(total, 1), "cpu_parts": {k: round(v, 1) for k, v in cpu.items()},
            "cpu_rest": round(total - sum(cpu.values()), 1), "calls": calls, "iterations": iterations,
            "registered": len(result.poses), "points": int(len(result.points3d)),
            "rotation_deg": {"median": float(np.median(rot)), "max": float(np.max(rot))},
            "theta_deg": {"median": float(np.median(dth)), "max": float(np.max(dth))},
            "peak_mb": {"process": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024), "workers": 0}}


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


STAGES = ("view field", "features", "matching", "initial pair", "verification", "registration", "final BA")


def _pairs_matched(row: dict) -> str:
    """The pair count of the view graph's message "pairs matched: 143 of 300 (...)"."""
    message = row.get("pairs") or ""
    return message.split(":", 1)[1].split("(")[0].strip().split(" ")[0] if ":" in message else ""


def print_table(rows: list[dict]) -> None:
    """The table of issue 17: per size the pairs, the CPU seconds per stage (this process and its workers), their
    total, the wall time (not comparable on a shared machine), the peak memory, the views registered, the largest
    rotation and θ errors, and the growth of the CPU time per doubling of the views; then the goals."""
    head = " ".join(f"{name[:9]:>9}" for name in STAGES)
    print(f"\nCPU seconds (process + workers) per stage; wall seconds depend on the machine's load\n"
          f"{'views':>5} {'pairs':>5} {head} {'other':>7} {'CPU s':>8} {'growth':>6} {'wall s':>8} {'peak MB':>8} "
          f"{'reg':>4} {'rot max':>8} {'θ max':>7}")
    prev = None
    for row in rows:
        cpu = sum(row.get("cpu_seconds", {}).values())
        phases = row.get("cpu_phases", {})
        other = sum(v for k, v in phases.items() if k not in STAGES)
        growth = f"{cpu / prev:.2f}" if prev and cpu else ""
        peak = row.get("peak_mb", {})
        rot, th = (row.get(key, {}).get("max", float("nan")) for key in ("rotation_deg", "theta_deg"))
        stages = " ".join(f"{phases.get(name, 0.0):>9.1f}" for name in STAGES)
        print(f"{row['views']:>5} {_pairs_matched(row):>5} {stages} {other:>7.1f} {cpu:>8.1f} {growth:>6} "
              f"{row.get('seconds', float('nan')):>8.1f} {peak.get('process', 0) + peak.get('workers', 0):>8.0f} "
              f"{row.get('registered', 0):>4} {rot:>8.3f} {th:>7.3f}" + (f"  {row['error']}" if "error" in row else ""))
        prev = cpu if cpu else None
    last = rows[-1]
    if last.get("views") == VIEWS_PER_LAP * LAPS:
        cpu = sum(last.get("cpu_seconds", {}).values())
        peak = sum(last.get("peak_mb", {}).values())
        print(f"goals at {last['views']} views: all registered {last.get('registered') == last['views']}, rotations "
              f"<= 0.2 deg {last.get('rotation_deg', {}).get('max', 1e9) <= 0.2}, θ <= 0.1 deg "
              f"{last.get('theta_deg', {}).get('max', 1e9) <= 0.1}, CPU <= 2 cores x 10 min {cpu <= 1200}, peak "
              f"<= 4 GB {peak <= 4096}")


MAPPING_PARTS = ("coherent counts", "intermediate BA", "local BA", "final BA")


def print_mapping_table(rows: list[dict]) -> None:
    """The table of ``--stage mapping``: per size the CPU seconds of the mapping's parts (:func:`map_one`), the rest
    (initial pair, verification, registration, triangulation), the total and its growth per doubling, the final
    adjustment's iterations, the views registered and the largest rotation and θ errors."""
    head = " ".join(f"{name:>15}" for name in MAPPING_PARTS)
    print(f"\nCPU seconds of the incremental mapping alone (one process)\n{'views':>5} {'pairs':>5} {head} {'rest':>7} "
          f"{'CPU s':>7} {'growth':>6} {'final it':>8} {'peak MB':>7} {'reg':>4} {'rot max':>8} {'θ max':>7}")
    prev = None
    for row in rows:
        if "error" in row:
            print(f"{row['views']:>5} {row['error']}")
            continue
        parts = " ".join(f"{row['cpu_parts'].get(name, 0.0):>15.1f}" for name in MAPPING_PARTS)
        cpu = row["cpu_total"]
        growth = f"{cpu / prev:.2f}" if prev else ""
        final_it = ",".join(map(str, row["iterations"]["final BA"]))
        print(f"{row['views']:>5} {row['pairs']:>5} {parts} {row['cpu_rest']:>7.1f} {cpu:>7.1f} {growth:>6} "
              f"{final_it:>8} {row['peak_mb']['process']:>7} {row['registered']:>4} "
              f"{row['rotation_deg']['max']:>8.3f} {row['theta_deg']['max']:>7.3f}")
        prev = cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, nargs="+", default=[25, 50, 100, 200])
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    ap.add_argument("--structure", default="incremental", choices=("pairwise", "incremental"))
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per size before it is stopped")
    ap.add_argument("--stage", default="all", choices=("all", "matching", "mapping"),
                    help="all: the whole reconstruction; matching: features, pair selection and matching only; "
                         "mapping: the incremental mapping alone on cached matches (one process)")
    ap.add_argument("--profile", type=Path, help="with --stage mapping: write a cProfile of each size to "
                                                 "PROFILE.<views>")
    ap.add_argument("--table", type=Path, help="print the table of the JSON rows (one a line) of earlier runs")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)      # internal: one size in this process
    args = ap.parse_args(argv)
    if args.table is not None:
        rows = [json.loads(line) for line in args.table.read_text().splitlines() if line.startswith("{")]
        rows = sorted(rows, key=lambda r: r["views"])
        (print_mapping_table if rows and rows[0].get("stage") == "mapping" else print_table)(rows)
        return 0
    if args.one is not None:
        if args.stage == "mapping":
            row = map_one(args.one, None if args.profile is None else Path(f"{args.profile}.{args.one}"))
        elif args.stage == "matching":
            row = match_one(args.one, args.jobs)
        else:
            row = run_one(args.one, args.jobs, args.structure)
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
        if args.profile is not None:
            cmd += ["--profile", str(args.profile)]
        t = time.perf_counter()
        try:         # the run's progress lines pass through to stderr
            done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=args.timeout)
            row = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else {
                "views": n, "error": f"exit {done.returncode}"}
        except subprocess.TimeoutExpired:
            row = {"views": n, "error": f"stopped after {args.timeout:.0f} s", "seconds": time.perf_counter() - t}
        rows.append(row)
        print(json.dumps(row), flush=True)
    (print_mapping_table if args.stage == "mapping" else print_table)(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

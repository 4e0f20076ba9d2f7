"""COLMAP (pycolmap, the optional extra ``bench``) and ``omnisfm reconstruct`` on the same images, in one run.

For each image set (the 15 images of ../shared/data/omni/ocamcalib_fisheye2 and the four-image subset of
tests/test_cli_reconstruct.py, files 6, 13, 14, 15) it prints wall time, images registered, 3D points and the
θ error against OCamCalib's ``calib_results.txt``: |θ(pixel) - θ_OCamCalib(pixel)| over every integer pixel
within 0.85 r_max of OCamCalib's centre (r_max = :data:`R_MAX_PX`), median and maximum in degrees.

COLMAP runs three ways, each from scratch (SIFT extraction, exhaustive matching, incremental mapping; one
shared camera of the OPENCV_FISHEYE model, all cores):

* ``defaults``: no camera parameters given;
* ``focal prior``: f = r_max / (185° / 2) in radians (the nominal field of view of the lens, equidistant), the
  principal point at the image centre, no distortion, given as a prior;
* ``prior + principal point``: the same and ``ba_refine_principal_point``.

``omnisfm reconstruct FOLDER --seed 1 --out RESULT.json`` runs as a user runs it (a subprocess on a fresh
copy of the images, no prior), once per ``--ours`` option string (default: one run with no extra options).
Speed is the ratio of the wall times of one run: ours / COLMAP's best (the prior + principal point row). A run with
``--jobs 1`` among its options also gives its CPU seconds (user + system of the subprocess, which then does all the
work itself; the workers of a process pool start from a fork server whose children's CPU time no ``getrusage`` of
this process counts).

``--stage-cpu`` adds one more row per ``--ours`` option string: the same reconstruction in this process on one core
(``--jobs 1``), with the CPU seconds (``time.process_time``) of each stage: the view fields
(:func:`core.viewfield.joint.lens_view_fields`), the features (:func:`~core.pipeline.multi_view.sequence_project.detect_all`),
the matching of the pairs (:func:`~core.pipeline.multi_view.sequence_project.match_all_pairs`), the initial pair's
two-view autocalibration, the verification of the other pairs, the intermediate, the local (when its
:class:`~core.pipeline.multi_view.incremental.BundleSchedule` has them) and the final bundle adjustments
(:mod:`core.pipeline.multi_view.incremental`), and the rest (tracks, registration, reading, writing).

    .venv/bin/python bench/colmap_side_by_side.py [--sets 15,4] [--ours ""] [--ours "--structure pairwise"]
                                                  [--no-colmap] [--seed 1] [--stage-cpu]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.parallel import one_numeric_thread_per_process  # noqa: E402

# before numpy: the in-process rows then run on one BLAS thread, as the CLI does; OpenMP (which only COLMAP's own
# libgomp reads, when pycolmap loads) keeps the user's setting, so COLMAP runs on all cores as before
_USER_OMP = os.environ.get("OMP_NUM_THREADS")
one_numeric_thread_per_process()
if _USER_OMP is None:
    os.environ.pop("OMP_NUM_THREADS", None)

import numpy as np  # noqa: E402

from core.cameras.registry import camera_from_dict  # noqa: E402
from core.io.ocamcalib import read_ocamcalib  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
CALIB = DATA / "calib_results.txt"
#: OCamCalib's view-field radius of this lens (px): the θ error is judged within 0.85 of it
R_MAX_PX = 289.0
#: fraction of R_MAX_PX within which the θ error is judged (OCamCalib's board corners reach 0.89)
JUDGED_FRACTION = 0.85
#: the lens's nominal field of view (deg), the only prior COLMAP is given
NOMINAL_FOV_DEG = 185.0
SETS = {"15": tuple(range(1, 16)), "4": (6, 13, 14, 15)}
COLMAP_RUNS = (("defaults", False, False), ("focal prior", True, False),
               ("prior + principal point", True, True))
BEST_COLMAP = "prior + principal point"


@dataclass
class Row:
    """One run: label, images registered (of n), points, θ error median / max (deg, NaN without a camera),
    wall seconds, a note."""

    label: str
    registered: int
    n_images: int
    points: int
    theta_median: float
    theta_max: float
    seconds: float
    note: str = ""
    cpu_seconds: float = math.nan


def judged_pixels(ocam) -> np.ndarray:
    """Every integer pixel (N, 2) [x, y] of the image within JUDGED_FRACTION * R_MAX_PX of OCamCalib's centre."""
    w, h = ocam.image_size
    xs, ys = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    px = np.column_stack([xs.ravel(), ys.ravel()])
    row_c, col_c = ocam.center_rc
    return px[np.hypot(px[:, 0] - col_c, px[:, 1] - row_c) <= JUDGED_FRACTION * R_MAX_PX]


def theta_deg(rays: np.ndarray) -> np.ndarray:
    """Angle from the optical axis (deg) of rays (N, 3)."""
    return np.degrees(np.arccos(np.clip(rays[:, 2] / np.linalg.norm(rays, axis=1), -1.0, 1.0)))


def error_stats(theta: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    err = np.abs(theta - reference)
    if not np.all(np.isfinite(err)):
        return math.nan, math.nan
    return float(np.median(err)), float(err.max())


def copy_images(numbers, folder: Path) -> None:
    folder.mkdir(parents=True)
    for k in numbers:
        shutil.copy(DATA / f"Fisheye2_{k}.jpg", folder / f"Fisheye2_{k}.jpg")


# ---- COLMAP ------------------------------------------------------------------------------------------------
def colmap_theta_deg(camera, pixels: np.ndarray) -> np.ndarray:
    """θ (deg) of our pixels (N, 2) under a pycolmap camera: COLMAP's pixel centres are at +0.5 of ours, and
    ``cam_from_img`` gives the point on the z = 1 plane (fine within 0.85 r_max: θ < 90°)."""
    xy = np.asarray(camera.cam_from_img(pixels + 0.5), float)
    return np.degrees(np.arctan(np.linalg.norm(xy, axis=1)))


def run_colmap(numbers, work: Path, label: str, prior: bool, refine_pp: bool, reference: np.ndarray,
               pixels: np.ndarray) -> Row:
    import pycolmap

    images = work / "images"
    copy_images(numbers, images)
    database = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "OPENCV_FISHEYE"
    if prior:
        w, h = read_ocamcalib(CALIB).image_size
        f = R_MAX_PX / math.radians(NOMINAL_FOV_DEG / 2)
        reader.camera_params = ", ".join(f"{v:g}" for v in (f, f, w / 2, h / 2, 0, 0, 0, 0))
    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_principal_point = refine_pp
    pycolmap.set_random_seed(0)
    t0 = time.perf_counter()
    pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader)
    pycolmap.match_exhaustive(database)
    models = pycolmap.incremental_mapping(database, images, work / "sparse", options)
    seconds = time.perf_counter() - t0
    if not models:
        return Row(f"COLMAP, {label}", 0, len(numbers), 0, math.nan, math.nan, seconds, "no model")
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    camera = next(iter(rec.cameras.values()))
    theta = colmap_theta_deg(camera, pixels)
    med, mx = error_stats(theta, reference)
    params = ", ".join(f"{v:.4g}" for v in camera.params)
    undefined = int(np.sum(~np.isfinite(theta)))
    folded = f"; θ undefined at {undefined} of {len(theta)} judged pixels (the model folds back)" if undefined else ""
    return Row(f"COLMAP, {label}", rec.num_reg_images(), len(numbers), rec.num_points3D(), med, mx, seconds,
               f"{len(models)} model(s); {camera.model.name} ({params}){folded}")


# ---- ours --------------------------------------------------------------------------------------------------
def children_cpu_seconds() -> float:
    """User + system CPU seconds of the children of this process that have ended (and of those they waited for)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def ours_command(folder: Path, out: Path, seed: int, extra: str) -> list[str]:
    """The arguments of ``omnisfm reconstruct`` after the program name, as a user runs it."""
    return ["reconstruct", str(folder), "--seed", str(seed), "--out", str(out), "--quiet", *shlex.split(extra)]


def result_row(label: str, numbers, out: Path, reference: np.ndarray, pixels: np.ndarray, seconds: float,
               note: str, cpu_seconds: float = math.nan) -> Row:
    """The row of one RESULT.json ``out`` of ours."""
    doc = json.loads(out.read_text())
    camera = camera_from_dict(doc["camera"])
    med, mx = error_stats(theta_deg(camera.pixels_to_rays(pixels)), reference)
    note = note or f"stages (wall s) {stage_seconds(doc)}"
    trust = "yes" if any(w.startswith("the calibration is not trustworthy") for w in doc["warnings"]) else "no"
    return Row(label, len(doc["poses"]), len(numbers), int(doc["points3d"]), med, mx, seconds,
               f"{camera.model.name}; verdict {doc['verdict']['status']}; not-trustworthy warning {trust}; {note}",
               cpu_seconds)


def run_ours(numbers, work: Path, extra: str, reference: np.ndarray, pixels: np.ndarray, seed: int) -> Row:
    folder = work / "images"
    copy_images(numbers, folder)
    out = work / "RESULT.json"
    command = [str(REPO / ".venv" / "bin" / "omnisfm"), *ours_command(folder, out, seed, extra)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cpu0, t0 = children_cpu_seconds(), time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    seconds, cpu = time.perf_counter() - t0, children_cpu_seconds() - cpu0
    peak = f"peak RSS of its largest process {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024:.0f} MB"
    if "--jobs 1" not in " ".join(shlex.split(extra)):
        cpu = math.nan
    label = "omnisfm reconstruct" + (f" {extra}" if extra else "")
    if done.returncode != 0 or not out.exists():
        last = (done.stderr.strip().splitlines() or ["?"])[-1]
        return Row(label, 0, len(numbers), 0, math.nan, math.nan, seconds, f"exit {done.returncode}: {last}", cpu)
    row = result_row(label, numbers, out, reference, pixels, seconds, "", cpu)
    return replace(row, note=f"{row.note}; {peak} (of this bench's children so far)")


#: the stages whose CPU seconds ``--stage-cpu`` reports: (name, module, function); the global adjustments of the
#: incremental structure are one function, its last call the final adjustment and the others the intermediate ones
STAGES = (("view fields", "core.viewfield.joint", "lens_view_fields"),
          ("features", "core.pipeline.multi_view.sequence_project", "detect_all"),
          ("matching", "core.pipeline.multi_view.sequence_project", "match_all_pairs"),
          ("initial pair", "core.pipeline.multi_view.incremental", "_two_view_with_retries"),
          ("verification", "core.pipeline.multi_view.incremental", "_pair_inliers"),
          ("intermediate BAs", "core.pipeline.multi_view.incremental", "global_bundle"),
          ("local BAs", "core.pipeline.multi_view.incremental", "local_bundle"),
          ("pose check", "core.pipeline.multi_view.pose_consistency", "pair_motions"))


def run_ours_stages(numbers, work: Path, extra: str, reference: np.ndarray, pixels: np.ndarray, seed: int) -> Row:
    """``omnisfm reconstruct`` in this process with ``--jobs 1``, each of STAGES timed in CPU seconds (the module
    attributes are wrapped for the run and restored after it)."""
    import importlib

    from app.cli import main as cli_main

    folder = work / "images"
    copy_images(numbers, folder)
    out = work / "RESULT.json"
    spent: dict[str, float] = {name: 0.0 for name, _, _ in STAGES}
    spent["final BA"] = 0.0
    saved = []

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.process_time() - t
                if name == "intermediate BAs":   # the last call is the final one
                    spent["final BA"] = time.process_time() - t
        return wrapper

    for name, module_name, attribute in STAGES:
        module = importlib.import_module(module_name)
        saved.append((module, attribute, getattr(module, attribute)))
        setattr(module, attribute, timed(name, getattr(module, attribute)))
    cpu0, t0 = time.process_time(), time.perf_counter()
    try:
        code = cli_main(ours_command(folder, out, seed, extra + " --jobs 1"))
    finally:
        for module, attribute, fn in saved:
            setattr(module, attribute, fn)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    spent["intermediate BAs"] -= spent["final BA"]
    spent["rest"] = cpu - sum(spent.values())
    label = "omnisfm reconstruct" + (f" {extra}" if extra else "") + " --jobs 1, in this process"
    if code != 0 or not out.exists():
        return Row(label, 0, len(numbers), 0, math.nan, math.nan, seconds, f"exit {code}", cpu)
    stages = ", ".join(f"{k} {v:.1f}" for k, v in spent.items())
    return result_row(label, numbers, out, reference, pixels, seconds, f"stages (CPU s) {stages}", cpu)


#: the parts of one run that ``--account`` times, wall and CPU, (name, module, function), outermost first; a part
#: called inside another is shown under it, and each part's "other" row is its time outside the parts under it
ACCOUNT_PARTS = (
    ("command (after imports)", "app.commands.reconstruct", "run"),
    ("new project of the folder", "app.commands.reconstruct", "_project_or_images"),
    ("reconstruct_project", "core.pipeline.multi_view.sequence_project", "reconstruct_project"),
    ("reading the images", "core.pipeline.multi_view.sequence_project", "_read"),
    ("image digests (cache keys)", "core.io.image_cache", "image_digest"),
    ("view fields", "core.viewfield.joint", "lens_view_fields"),
    ("features", "core.pipeline.multi_view.sequence_project", "detect_all"),
    ("pair selection", "core.pipeline.multi_view.sequence_project", "pairs_to_match"),
    ("matching", "core.pipeline.multi_view.sequence_project", "match_all_pairs"),
    ("incremental structure", "core.pipeline.multi_view.incremental", "reconstruct_incremental"),
    ("tracks", "core.pipeline.multi_view.incremental", "build_tracks"),
    ("two-view of the initial pair", "core.pipeline.multi_view.incremental", "_two_view_with_retries"),
    ("lens ladders (rungs on the workers)", "core.pipeline.two_view.lens_choice", "ladder_candidates"),
    ("global BAs", "core.pipeline.multi_view.incremental", "global_bundle"),
    ("absolute pose RANSAC", "core.pipeline.multi_view.incremental", "ransac"),
    ("pose check", "core.pipeline.multi_view.sequence_project", "_own_motions"),
    ("final covariances", "core.pipeline.multi_view.sequence_project", "_final_covariances"),
    ("lines", "core.pipeline.lines.multi_view_lines", "add_project_lines"),
    ("lines: reading the images", "core.pipeline.lines.multi_view_lines", "read_image"),
    ("lines: detect, match, triangulate", "core.pipeline.lines.multi_view_lines", "reconstruct_lines"),
    ("lines: arcs and pair matching (tasks)", "core.pipeline.lines.multi_view_lines", "match_arcs"),
    ("lines: triangulation, rejection, segments", "core.pipeline.lines.multi_view_lines", "lines_of_tracks"),
    ("lines: joint adjustment", "core.pipeline.lines.multi_view_lines", "adjust_with_points"),
    ("result to JSON", "core.pipeline.multi_view.sequence", "sequence_result_to_json"),
    ("writing RESULT.json and the project", "app.cli_io", "finish_result"),
)


def _tree_cpu_seconds(root: int, seen: dict[int, float]) -> float:
    """User + system CPU seconds of process ``root`` and of all its descendants (from /proc: the workers of the
    executor are children of its fork server, a child of ``root``), those that ended included: ``seen`` keeps
    each process's last reading and is updated."""
    tick = os.sysconf("SC_CLK_TCK")
    parents, cpu = {}, {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(entry)] = int(fields[1])
        cpu[int(entry)] = (int(fields[11]) + int(fields[12])) / tick
    tree, grew = {root}, True
    while grew:
        more = {p for p, pp in parents.items() if pp in tree} - tree
        grew, tree = bool(more), tree | more
    for p in tree:
        seen[p] = max(seen.get(p, 0.0), cpu.get(p, 0.0))
    return sum(seen.values())


class _TreeSampler:
    """CPU seconds of this process's tree, sampled every ``period`` s in a thread (a worker that ends loses at
    most its last period: its last reading stays counted)."""

    def __init__(self, period: float = 0.05) -> None:
        import threading

        self.samples: list[tuple[float, float]] = []
        self._seen: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, args=(period,), daemon=True)

    def _loop(self, period: float) -> None:
        while not self._stop.is_set():
            self.samples.append((time.perf_counter(), _tree_cpu_seconds(os.getpid(), self._seen)))
            self._stop.wait(period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def cpu_between(self, t0: float, t1: float) -> float:
        """The tree's CPU seconds between wall times t0 and t1 (the nearest samples)."""
        times = np.array([t for t, _ in self.samples])
        values = np.array([c for _, c in self.samples])
        return float(np.interp(t1, times, values) - np.interp(t0, times, values))


def run_ours_account(numbers, work: Path, extra: str, seed: int, reference: np.ndarray, pixels: np.ndarray) -> Row:
    """``omnisfm reconstruct`` in this process as a user runs it (``--jobs`` default: all cores), printing each part
    of :data:`ACCOUNT_PARTS` with its calls, wall seconds, this process's CPU seconds and the CPU seconds of the
    whole process tree (the executor's workers too) over its wall: the cores busy = tree CPU / wall. Returns the
    run's row (its CPU seconds those of the whole tree), printed after the table."""
    import importlib

    from app.cli import main as cli_main

    folder = work / "images"
    copy_images(numbers, folder)
    out = work / "RESULT.json"
    intervals = []      # (name, depth, wall0, wall1, cpu0, cpu1)
    depth = [0]
    saved = []

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            level = depth[0]
            depth[0] += 1
            w, c = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= 1
                intervals.append((name, level, w, time.perf_counter(), c, time.process_time()))
        return wrapper

    for name, module_name, attribute in ACCOUNT_PARTS:
        module = importlib.import_module(module_name)
        saved.append((module, attribute, getattr(module, attribute)))
        setattr(module, attribute, timed(name, getattr(module, attribute)))
    with _TreeSampler() as sampler:
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            code = cli_main(ours_command(folder, out, seed, extra))
        finally:
            for module, attribute, fn in reversed(saved):
                setattr(module, attribute, fn)
        w1, c1 = time.perf_counter(), time.process_time()
    print(f"\n#### where the wall goes: omnisfm reconstruct {extra} (exit {code}), in this process, --jobs default\n")
    print("| part | calls | wall s | CPU s, this process | CPU s, with the workers | cores busy |")
    print("|---|---|---|---|---|---|")

    def row(label, calls, wall, cpu, tree):
        print(f"| {label} | {calls} | {wall:.2f} | {cpu:.2f} | {tree:.2f} | {tree / wall if wall > 0 else 0:.2f} |")

    def show(spans, level, indent):
        """The parts at ``level`` inside ``spans`` (wall intervals of their parent), each with its own parts under it
        and a row for the parent's time outside them."""
        kids = [iv for iv in intervals if iv[1] == level and any(a <= iv[2] and iv[3] <= b for a, b in spans)]
        covered = [0.0, 0.0, 0.0]
        for name in dict.fromkeys(iv[0] for iv in kids):
            mine = [iv for iv in kids if iv[0] == name]
            spent = [sum(iv[3] - iv[2] for iv in mine), sum(iv[5] - iv[4] for iv in mine),
                     sum(sampler.cpu_between(iv[2], iv[3]) for iv in mine)]
            row(indent + name, len(mine), *spent)
            inner = show([(iv[2], iv[3]) for iv in mine], level + 1, indent + "· ")
            if any(inner):
                row(indent + "· other", "", *(t - c for t, c in zip(spent, inner)))
            covered = [a + b for a, b in zip(covered, spent)]
        return covered

    total = (w1 - w0, c1 - c0, sampler.cpu_between(w0, w1))
    row("whole run (the CLI's main)", 1, *total)
    covered = show([(w0, w1)], 0, "")
    row("other (argument parsing, imports inside the run)", "", *(t - c for t, c in zip(total, covered)))
    label = "omnisfm reconstruct" + (f" {extra}" if extra else "") + ", in this process (CPU s: with the workers)"
    if code != 0 or not out.exists():
        return Row(label, 0, len(numbers), 0, math.nan, math.nan, total[0], f"exit {code}", total[2])
    return result_row(label, numbers, out, reference, pixels, total[0], "", total[2])


def stage_seconds(doc: dict) -> str:
    """The wall seconds of the steps of RESULT.json ``doc`` (the pipeline's own records), summed per stage: the
    two-view runs, the registrations, each global or densified adjustment, the lines, in their order."""
    stages: dict[str, float] = {}
    for step in doc["steps"]:
        name = step["name"]
        key = ("two-view" if "two-view autocalibration" in name else "registration" if " registered (" in name
               else name.split(" (")[0])
        stages[key] = stages.get(key, 0.0) + float(step["seconds"])
    if "lines" in doc and "seconds" in doc["lines"]:
        stages["lines"] = float(doc["lines"]["seconds"])
    return ", ".join(f"{k} {v:.1f}" for k, v in stages.items() if v >= 0.05)


def print_header(name: str) -> None:
    print(f"\n### {name}\n")
    print("| run | images registered | points | θ error, median / max (deg) | wall s | CPU s | wall / COLMAP best | "
          "note |")
    print("|---|---|---|---|---|---|---|---|", flush=True)


def print_row(r: Row, best: Row | None) -> None:
    """One row of the table, as soon as its run is done (``best``: COLMAP's best run of the set, or None)."""
    ratio = f"{r.seconds / best.seconds:.2f}" if best is not None and best.registered else "–"
    theta = "–" if math.isnan(r.theta_median) else f"{r.theta_median:.3f} / {r.theta_max:.3f}"
    cpu = "–" if math.isnan(r.cpu_seconds) else f"{r.cpu_seconds:.1f}"
    print(f"| {r.label} | {r.registered} / {r.n_images} | {r.points} | {theta} | {r.seconds:.1f} | {cpu} | {ratio} | "
          f"{r.note} |", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="15,4", help=f"image sets to run, of {', '.join(SETS)}")
    ap.add_argument("--ours", action="append", default=None, metavar="OPTIONS",
                    help="extra options of one omnisfm reconstruct run (repeatable; default one run without)")
    ap.add_argument("--seed", type=int, default=1, help="omnisfm reconstruct --seed")
    ap.add_argument("--no-colmap", action="store_true", help="only omnisfm (no ratio)")
    ap.add_argument("--no-ours", action="store_true", help="only COLMAP")
    ap.add_argument("--account", action="store_true",
                    help="each --ours run in this process as a user runs it (--jobs default; instead of the subprocess), with "
                         "the wall and CPU seconds of each part and the cores busy during it")
    ap.add_argument("--stage-cpu", action="store_true",
                    help="also each --ours run in this process on one core, with the CPU seconds of each stage")
    args = ap.parse_args()
    ours = [] if args.no_ours else args.ours if args.ours is not None else [""]
    ocam = read_ocamcalib(CALIB)
    pixels = judged_pixels(ocam)
    reference = theta_deg(ocam.pixels_to_rays(pixels))
    print(f"θ judged over {len(pixels)} pixels within {JUDGED_FRACTION} x {R_MAX_PX:g} px of OCamCalib's centre "
          f"(row, col) = ({ocam.center_rc[0]:.1f}, {ocam.center_rc[1]:.1f})")
    for name in args.sets.split(","):
        if name not in SETS:
            raise SystemExit(f"unknown set {name!r}; choose of {', '.join(SETS)}")
        numbers = SETS[name]
        print_header(f"{len(numbers)} images (files {', '.join(map(str, numbers))})")
        best = None
        with tempfile.TemporaryDirectory() as tmp:
            if not args.no_colmap:
                for k, (label, prior, refine_pp) in enumerate(COLMAP_RUNS):
                    row = run_colmap(numbers, Path(tmp) / f"colmap{k}", label, prior, refine_pp, reference, pixels)
                    best = row if label == BEST_COLMAP else best
                    print_row(row, best)
            for k, extra in enumerate(ours):
                if not args.account:
                    print_row(run_ours(numbers, Path(tmp) / f"ours{k}", extra, reference, pixels, args.seed), best)
                else:
                    row = run_ours_account(numbers, Path(tmp) / f"account{k}", extra, args.seed, reference, pixels)
                    print()
                    print_header(f"{len(numbers)} images, the run accounted above")
                    print_row(row, best)
                if args.stage_cpu:
                    print_row(run_ours_stages(numbers, Path(tmp) / f"stages{k}", extra, reference, pixels, args.seed),
                              best)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

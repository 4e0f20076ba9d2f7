"""Reliability under bad input, faults and long use (issue 8): the big counts of tests/reliability.

Prints: (1) 1000 hypothesis-mutated MATCHES.json documents through the reader and ``omnisfm autocalibrate
--matches`` (in-process): the outcome counts, which must all be exit 0/2/3 (an unhandled exception
stops the run); (1b) 100 more mutating the whole valid document, so most mutants run the whole
pipeline; (2) 10 000 mutated project.json files (tests/core/io/test_project_fuzz.py): all load or raise
ProjectError; (3) 200 SIGKILLs of a process saving a project: the folder always loads as the last or
the next version; (4) 100 consecutive autocalibrations in one process: the growth of the resident
memory (< 50 MB) and that every result equals the first (same seed).

(5) a real full disk: a tiny tmpfs (needs root and mount; else it says so and uses the simulated full
disk of tests/reliability/faults.py), filled to leave 0..N bytes free, then: saving a project in place and
"save as" (with its images), ``autocalibrate --out`` and ``--save-project``, ``export --ply/--obj``:
each must succeed, or fail with an ``error:`` naming the file and leave the previous files intact, no
temporary, no half image, no stray side file; (6) the time each command takes to refuse an output in
a missing folder, against the time of the work it no longer does first.

(7) --huge (only this): the desktop app on two 12000 x 9000 JPEGs (tests/reliability/app_memory.py, a
child process): open the project in the MainWindow offscreen, wait until the image is shown, press
"Auto-match points" and wait for the job; its peak resident memory (VmHWM, goal < 4 GB) and the times.

Run: .venv/bin/python bench/reliability.py [--quick] [--huge [--huge-size 12000x9000]]
     (--quick: a tenth of every count)
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from core.synthetic import write_matches_json  # noqa: E402
from tests.reliability import conftest as rc  # noqa: E402


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _matches_doc(folder: Path):
    data, _ = rc.synthetic_pair()
    path = write_matches_json(folder / "MATCHES.json", data.matches, rc.IMAGE_SIZE, rc.VF, 200.0)
    return Path(path), json.loads(Path(path).read_text())


def fuzz_matches(folder: Path, n: int, full: bool = False) -> None:
    """``full``: mutate the whole valid document (75 matches; most mutants then run the whole pipeline,
    ~2 s each) instead of the test's quick 24-row base."""
    from tests.reliability.test_fuzz_matches import check_document, fuzz_base, mutated_text

    doc = _matches_doc(folder)
    base = doc[1] if full else fuzz_base(doc)
    counts = collections.Counter()
    work = folder / ("fuzz_full" if full else "fuzz")
    work.mkdir()

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def one(data):
        counts[check_document(work / "MATCHES.json", mutated_text(data, base))] += 1

    t0 = time.perf_counter()
    one()
    total = sum(counts.values())
    print(f"[1{'b' if full else ''}] MATCHES.json fuzz{' (full document)' if full else ''}: {total} documents (hypothesis runs; asked {n}) in "
          f"{time.perf_counter() - t0:.1f} s, no unhandled exception; outcomes (reader/exit code): "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))


def fuzz_projects(folder: Path, n: int) -> None:
    from core.cameras import registry
    from tests.core import test_project_fuzz
    from tests.core.project_samples import EquidistantTestModel

    registry._load_all()
    registry._REGISTRY[EquidistantTestModel.name] = EquidistantTestModel

    class _Factory:  # what the test uses of pytest's tmp_path_factory
        def getbasetemp(self):
            return folder

    inner = test_project_fuzz.test_mutated_project_json_loads_or_fails_cleanly.hypothesis.inner_test
    counter = {"n": 0}

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def one(data):
        counter["n"] += 1
        inner(_Factory(), EquidistantTestModel, data)

    t0 = time.perf_counter()
    one()
    print(f"[2] project.json fuzz: {counter['n']} files (asked {n}) in {time.perf_counter() - t0:.1f} s, "
          f"each loaded or refused with ProjectError '<file>: <field>: <what>'")


def kills(folder: Path, n: int) -> None:
    from tests.reliability.test_kill_during_save import kill_loop

    t0 = time.perf_counter()
    out = kill_loop(folder / "killed", n, seed=1)
    v = out["versions"]
    print(f"[3] kill during save: {n} SIGKILLs in {time.perf_counter() - t0:.1f} s, the folder loaded intact "
          f"every time (last or next version); {v[-1]} saves in all; {out['leftover_tmp']} kills landed "
          f"inside an atomic write (a .tmp file was left beside the intact project)")


def repeats(folder: Path, n: int) -> None:
    from tests.reliability.test_repeat_runs import autocalibrate_text

    path, _ = _matches_doc(folder)
    first = autocalibrate_text(path, folder / "R.json", seed=4)
    for _ in range(2):  # warm-up: imports, caches of the first runs
        autocalibrate_text(path, folder / "R.json", seed=4)
    rss0, max0 = _rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    differ = 0
    for k in range(n):
        differ += autocalibrate_text(path, folder / "R.json", seed=4) != first
    rss1, max1 = _rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    growth = rss1 - rss0
    print(f"[4] {n} autocalibrations in one process ({(time.perf_counter() - t0) / n:.2f} s each): resident "
          f"memory {rss0:.1f} -> {rss1:.1f} MB (growth {growth:+.1f} MB, goal < 50), peak {max0:.1f} -> "
          f"{max1:.1f} MB; results differing from the first: {differ} (goal 0) -> "
          f"{'PASS' if growth < 50 and differ == 0 else 'FAIL'}")


def _fill(mount: Path, free: int) -> Path:
    """Fill the file system at ``mount`` until it is full, then give back ``free`` bytes."""
    filler = mount / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    written = 0
    try:
        while True:
            written += os.write(fd, b"\0" * 4096)
    except OSError:
        pass
    finally:
        os.close(fd)
    os.truncate(filler, max(0, written - free))
    return filler


def _files(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def full_disk(folder: Path, quick: bool) -> None:
    import shutil
    import subprocess
    from dataclasses import replace

    from core.io.project import ProjectError, load_project, save_project
    from tests.reliability.faults import temporaries

    mount = folder / "tmpfs"
    mount.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True).returncode == 0
    if not mounted:
        print("[5] full disk: mount of a tmpfs not permitted here; the tests' simulated full disk "
              "(tests/reliability/test_full_disk.py) is what covers it")
        return
    sample = REPO / "sample_projects" / "fisheye190_room"
    matches = sample / "MATCHES.json"
    counts = collections.Counter()
    bad: list[str] = []

    def check(name, ok, problem):
        counts[f"{name} {'ok' if ok else 'refused'}"] += 1
        if problem:
            bad.append(f"{name}: {problem}")

    try:
        step = 64 * 1024 if quick else 16 * 1024
        t0 = time.perf_counter()
        for free in range(0, 720 * 1024, step):  # save as: images (600 kB) + side file + project.json
            for p in mount.iterdir():
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            proj = mount / "p"
            shutil.copytree(sample, proj)
            before = _files(proj)
            project = load_project(proj)
            filler = _fill(mount, free)
            try:  # in place, with a change
                save_project(replace(project, name="changed"))
                check("save", True, None if load_project(proj).name == "changed" else "saved but not loadable")
            except ProjectError as exc:
                msg = str(exc)
                check("save", False, None if (str(proj) in msg and _files(proj) == before
                                              and not temporaries(proj)) else f"free {free}: {msg}")
            filler.unlink()
            filler = _fill(mount, free)
            target = mount / "copy"
            try:  # save as: copies the images
                save_project(project, target)
                check("save as", True, None if len(load_project(target).images) == 2 else "incomplete copy")
            except ProjectError as exc:
                half = [k for k, v in _files(target).items() if k != "project.json"
                        and (sample / k).is_file() and (sample / k).read_bytes() != v] if target.exists() else []
                tmp = temporaries(target) if target.exists() else []
                check("save as", False, f"free {free}: half files {half + tmp}" if half or tmp
                      or str(target) not in str(exc) else None)
            filler.unlink()
        t_save = time.perf_counter() - t0
        reconstructed = folder / "reconstructed"  # a project with a reconstruction to export (normal disk)
        assert rc.run_cli("autocalibrate", "--matches", matches, "--save-project", reconstructed, "--quiet",
                          "--max-iterations", "300").code == 0
        t0 = time.perf_counter()
        for free in ([0, 8 * 1024] if quick else [0, 4 * 1024, 16 * 1024, 64 * 1024, 256 * 1024]):
            for p in mount.iterdir():
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            out = mount / "R.json"
            out.write_text('{"previous": true}')
            proj = mount / "proj"
            shutil.copytree(reconstructed, proj)
            ply = mount / "points.ply"
            assert rc.run_cli("export", proj, "--ply", ply).code == 0
            previous_ply = ply.read_bytes()
            filler = _fill(mount, free)
            for name, args, what in (
                    ("--out", ("autocalibrate", "--matches", matches, "--out", out, "--quiet", "--max-iterations",
                               "300"), out),
                    ("--save-project", ("autocalibrate", "--matches", matches, "--save-project", mount / "sp",
                                        "--quiet", "--max-iterations", "300"), mount / "sp"),
                    ("export --ply", ("export", proj, "--ply", ply), ply),
                    ("export --obj", ("export", proj, "--obj", mount / "s.obj"), mount / "s.obj")):
                run = rc.run_cli(*args)
                if run.code == 0:
                    check(name, True, None)
                    continue
                line = run.stderr.strip().splitlines()[-1] if run.stderr.strip() else ""
                problems = []
                if run.code != 2 or not line.startswith("error:") or str(what) not in line or "Traceback" in run.stderr:
                    problems.append(f"exit {run.code}, {line!r}")
                if name == "--out" and out.read_text() != '{"previous": true}':
                    problems.append("previous RESULT.json changed")
                if name == "--save-project" and (mount / "sp").exists():
                    problems.append("half project folder left")
                if name == "export --ply" and ply.read_bytes() != previous_ply:
                    problems.append("previous PLY changed")
                if temporaries(mount):
                    problems.append(f"temporaries {temporaries(mount)}")
                check(name, False, f"free {free}: {'; '.join(problems)}" if problems else None)
            filler.unlink()
        t_cli = time.perf_counter() - t0
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
    print(f"[5] full disk (4 MB tmpfs, real ENOSPC): saves {t_save:.1f} s, commands {t_cli:.1f} s; outcomes: "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
          + f"; problems (goal 0): {len(bad)}" + "".join(f"\n      {b}" for b in bad[:10]))


def refuse_early(folder: Path) -> None:
    """Seconds until a missing output folder is refused, and the work a late refusal would waste."""
    out = folder / "no" / "such" / "R.json"
    sample = REPO / "sample_projects" / "fisheye190_room"
    proj = folder / "proj"
    import shutil
    shutil.copytree(sample, proj)
    rows = []
    for name, args in (("autocalibrate --matches", ("autocalibrate", "--matches", sample / "MATCHES.json", "--quiet")),
                       ("reconstruct PROJECT_DIR", ("reconstruct", proj, "--quiet"))):
        t0 = time.perf_counter()
        run = rc.run_cli(*args, "--out", out)
        refuse = time.perf_counter() - t0
        assert run.code == 2 and str(out) in run.stderr, run.stderr
        t0 = time.perf_counter()
        work = rc.run_cli(*args, "--out", folder / "R.json")
        rows.append(f"{name}: refused in {1000 * refuse:.0f} ms (exit {run.code}); the work alone "
                    f"{time.perf_counter() - t0:.1f} s (exit {work.code})")
    print("[6] output into a missing folder, refused before the work: " + "; ".join(rows))


def huge_app(folder: Path, size: tuple[int, int]) -> None:
    from tests.reliability.app_memory import make_huge_project, measure

    w, h = size
    t0 = time.perf_counter()
    project = make_huge_project(folder, w, h)
    t_make = time.perf_counter() - t0
    r = measure(project)
    n = (r["observations"] - r["observations_before"]) // 2
    gib = r["vm_hwm_mib"] / 1024
    print(f"[7] the app on two {w} x {h} JPEGs (made in {t_make:.1f} s): shown at "
          f"{r['shown_size'][0]} x {r['shown_size'][1]} (painted level {r['painted_size'][0]} x "
          f"{r['painted_size'][1]}) {r['show_s']:.1f} s after the window was created, auto-match "
          f"{r['match_s']:.1f} s ({n} matches); peak resident memory (VmHWM) {r['baseline_mib']:.0f} MiB "
          f"with the app imported, {r['shown_vm_hwm_mib']:.0f} MiB once shown, {r['vm_hwm_mib']:.0f} MiB "
          f"= {gib:.2f} GiB after matching (goal < 4 GB) -> {'PASS' if gib * 2**30 < 4e9 else 'FAIL'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of every count")
    parser.add_argument("--huge", action="store_true", help="only the app on two huge images")
    parser.add_argument("--huge-size", default="12000x9000", help="W x H of the huge images")
    args = parser.parse_args()
    if args.huge:
        w, h = (int(v) for v in args.huge_size.lower().split("x"))
        with tempfile.TemporaryDirectory(prefix="omnisfm_reliability_huge_") as tmp:
            huge_app(Path(tmp), (w, h))
        return 0
    scale = 10 if args.quick else 1
    with tempfile.TemporaryDirectory(prefix="omnisfm_reliability_") as tmp:
        tmp = Path(tmp)
        for name in ("m", "p", "k", "r", "d", "e"):
            (tmp / name).mkdir()
        fuzz_matches(tmp / "m", 1000 // scale)
        fuzz_matches(tmp / "m", 100 // scale, full=True)
        fuzz_projects(tmp / "p", 10000 // scale)
        kills(tmp / "k", 200 // scale)
        repeats(tmp / "r", 100 // scale)
        full_disk(tmp / "d", args.quick)
        refuse_early(tmp / "e")
    return 0


if __name__ == "__main__":
    sys.exit(main())

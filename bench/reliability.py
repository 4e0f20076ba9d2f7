"""Reliability under bad input, faults and long use (issue 8): the big counts of tests/reliability.

Prints: (1) 1000 hypothesis-mutated MATCHES.json documents through the reader and ``omnisfm autocalibrate
--matches`` (in-process): the outcome counts, which must all be exit 0/2/3 (an unhandled exception
stops the run); (1b) 100 more mutating the whole valid document, so most mutants run the whole
pipeline; (2) 10 000 mutated project.json files (tests/core/test_project_fuzz.py): all load or raise
ProjectError; (3) 200 SIGKILLs of a process saving a project: the folder always loads as the last or
the next version; (4) 100 consecutive autocalibrations in one process: the growth of the resident
memory (< 50 MB) and that every result equals the first (same seed).

Run: .venv/bin/python bench/reliability.py [--quick]   (--quick: a tenth of every count)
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of every count")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    with tempfile.TemporaryDirectory(prefix="omnisfm_reliability_") as tmp:
        tmp = Path(tmp)
        for name in ("m", "p", "k", "r"):
            (tmp / name).mkdir()
        fuzz_matches(tmp / "m", 1000 // scale)
        fuzz_matches(tmp / "m", 100 // scale, full=True)
        fuzz_projects(tmp / "p", 10000 // scale)
        kills(tmp / "k", 200 // scale)
        repeats(tmp / "r", 100 // scale)
    return 0


if __name__ == "__main__":
    sys.exit(main())

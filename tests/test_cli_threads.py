"""The command line runs its linear algebra on one thread per process (core.parallel.one_numeric_thread_per_process):
the entry point sets the BLAS thread counts before numpy is first imported, and a user's own setting wins."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROBE = ("import os, sys; import app.cli; loaded = 'numpy' in sys.modules; app.cli.main(['--version']); "
         "import numpy; print(loaded, os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")


def _run(**extra: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env.update(extra, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=120,
                         cwd=REPO)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()[-3:]


def test_entry_point_sets_one_blas_thread_before_numpy_loads():
    loaded, openblas, omp = _run()
    assert loaded == "False"      # importing the command line must not load numpy (else the setting comes too late)
    assert (openblas, omp) == ("1", "1")


def test_a_users_thread_count_is_kept():
    _, openblas, omp = _run(OPENBLAS_NUM_THREADS="2")
    assert (openblas, omp) == ("2", "1")

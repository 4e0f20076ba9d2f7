"""Running the installed ``omnisfm`` command in the command-line tests (a real subprocess, as users run it)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OMNISFM = REPO / ".venv" / "bin" / "omnisfm"


def run_omnisfm(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    """``omnisfm ARGS`` from the repository root (offscreen Qt), output captured as text."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    return subprocess.run([str(OMNISFM), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, env=env)


def one_error_line(proc, alone: bool = False) -> str:
    """The contract's failure output: exactly one ``error:`` line, the last one, and no traceback (progress
    lines may precede it unless ``alone``)."""
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    if alone:
        assert len(lines) == 1, proc.stderr
    return errors[0]


def autocalibrate_json(*args, timeout: float = 600) -> dict:
    """RESULT.json of ``omnisfm autocalibrate ARGS --seed 0 --quiet --out RESULT.json`` (a temporary file)."""
    import json
    import tempfile

    with tempfile.TemporaryDirectory(prefix="omnisfm-cli-") as tmp:
        out = Path(tmp) / "result.json"
        proc = run_omnisfm("autocalibrate", *args, "--seed", "0", "--quiet", "--out", out, timeout=timeout)
        assert proc.returncode == 0, proc.stderr
        return json.loads(out.read_text())


def assert_same_as_cli(result, doc: dict) -> None:
    """A two-view result (core.pipeline.two_view.context.TwoViewResult) is the calibration of RESULT.json ``doc``:
    model, parameters, R and t to 1e-9, the same matches and the same inliers."""
    import numpy as np

    assert result.camera.model.name == doc["camera"]["model"]
    params = doc["camera"]["params"]
    params = [params[k] for k in result.camera.model.param_names] if isinstance(params, dict) else params
    np.testing.assert_allclose(result.camera.params, params, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.R, doc["R"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.t, doc["t"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.matches, doc["matches"], rtol=0, atol=1e-9)
    assert [int(i) for i in result.inliers] == doc["inliers"]


def reconstructed_copies(tmp_path_factory, sample: Path, variants: dict) -> dict:
    """Per variant name, a copy of the project ``sample`` after ``omnisfm reconstruct COPY --out RESULT.json --quiet
    EXTRA`` (``variants``: name -> extra arguments): (the copy's folder, RESULT.json)."""
    import json
    import shutil

    out = {}
    for name, extra in variants.items():
        folder = tmp_path_factory.mktemp(name) / "project"
        shutil.copytree(sample, folder)
        proc = run_omnisfm("reconstruct", folder, "--out", folder.parent / "RESULT.json", "--quiet", *extra,
                           timeout=600)
        assert proc.returncode == 0, proc.stderr
        out[name] = (folder, json.loads((folder.parent / "RESULT.json").read_text()))
    return out

"""Repeated autocalibrations in one process give identical results for the same seed (no state leaks
between runs: caches, global random generators); bench/reliability.py runs 100 and measures memory."""

from __future__ import annotations

import json

import pytest

from tests.reliability.conftest import run_cli


def strip_timing(doc):
    """The result without its wall-clock fields (``seconds`` anywhere)."""
    if isinstance(doc, dict):
        return {k: strip_timing(v) for k, v in doc.items() if k != "seconds"}
    if isinstance(doc, list):
        return [strip_timing(v) for v in doc]
    return doc


def autocalibrate_text(matches_path, out, seed: int) -> str:
    run = run_cli("autocalibrate", "--matches", matches_path, "--out", out, "--quiet", "--seed", str(seed))
    assert run.code == 0, run.stderr
    return json.dumps(strip_timing(json.loads(out.read_text())), sort_keys=True)


@pytest.mark.slow
def test_five_runs_with_one_seed_are_identical(matches_doc, tmp_path):
    path, _ = matches_doc
    texts = [autocalibrate_text(path, tmp_path / f"R{k}.json", seed=4) for k in range(5)]
    assert all(t == texts[0] for t in texts[1:])
    doc = json.loads(texts[0])
    assert len(doc["inliers"]) >= 50 and doc["rms_reprojection_px"] < 1.0  # a real calibration, not a failure

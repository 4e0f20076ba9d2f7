"""bench/generalisation.py's bookkeeping on fake rows (no real run): the compare table marks what changed, and the
JSON written row by row survives an interruption and resumes without redoing what it holds."""

import json
import sys

import pytest

from bench.generalisation import Run, _zoo_rows, render, run_bench

TABLE = "| case | model | theta err median / max deg | s |\\n|---|---|---|---|\\n| {case} | {model} | {theta} | 9 |"


def fake_run(key: str, case: str, model: str = "fisheye_asin", theta: str = "0.30 / 0.33", prepare=None) -> Run:
    """A run whose child prints one row of a lens_zoo-like table."""
    code = f"print('{TABLE.format(case=case, model=model, theta=theta)}')"
    return Run(key, 4, "zoo480", ["-c", code], _zoo_rows, shown=f"fake {key}", prepare=prepare)


def record(key: str, commit: str, cells: dict, cpu: float) -> dict:
    return {"key": key, "group": 4, "table": "zoo480", "command": f"fake {key}", "commit": commit, "cpu_s": cpu,
            "load": 9.0, "rc": 0, "rows": [{"label": key, "cells": cells}]}


def test_compare_marks_the_changed_row_only():
    same = {"model": "fisheye_asin", "theta err": "0.30 / 0.33"}
    before = {"label": "A", "records": [record("circle", "aaaaaaa", same, 30.0),
                                        record("mirror", "aaaaaaa", {"model": "hyperbolic", "theta err": "0.06 / 0.07"}, 11.0)]}
    after = {"label": "B", "records": [record("circle", "bbbbbbb", same, 55.0),    # only the machine's cells differ
                                       record("mirror", "bbbbbbb", {"model": "paracatadioptric", "theta err": "0.06 / 0.07"}, 11.0)]}
    table = render([before, after])
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    changed = [line for line in lines if "(changed)" in line]
    assert len(changed) == 1 and "**paracatadioptric**" in changed[0]
    assert "**0.06 / 0.07**" not in table and "**bbbbbbb**" not in table and "**55.0" not in table
    assert "1 rows changed" in table


def test_the_json_survives_an_interruption_and_resumes(tmp_path):
    ctx = {"repo": tmp_path, "python": sys.executable, "commit": "fake"}
    path = tmp_path / "col.json"
    done = []

    def interrupt(run, ctx):
        raise KeyboardInterrupt

    runs = [fake_run("one", "circle inside"), fake_run("two", "clipped", prepare=interrupt)]
    with pytest.raises(KeyboardInterrupt):
        run_bench(runs, path, "col", ctx, resume=False)
    kept = json.loads(path.read_text())
    assert [r["key"] for r in kept["records"]] == ["one"]
    assert kept["records"][0]["rows"][0]["cells"]["model"] == "fisheye_asin"
    with pytest.raises(SystemExit):                      # never overwritten without --resume
        run_bench(runs, path, "col", ctx, resume=False)

    def count(run, ctx):
        done.append(run.key)

    runs = [fake_run("one", "circle inside", prepare=count), fake_run("two", "clipped", model="x", prepare=count)]
    data = run_bench(runs, path, "col", ctx, resume=True)
    assert done == ["two"]                               # the run already there is not done again
    assert [r["rows"][0]["cells"]["model"] for r in data["records"]] == ["fisheye_asin", "x"]
    assert json.loads(path.read_text()) == data

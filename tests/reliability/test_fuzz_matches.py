"""Fuzzing MATCHES.json: any mutation (dropped keys, wrong types, NaN, huge numbers, wrong lengths,
truncation) is read or refused with :class:`InputError` by the reader, and ``omnisfm autocalibrate
--matches`` ends with exit 0, 2 or 3 (one ``error:`` line for 2 and 3), never an unhandled exception.
bench/reliability.py runs the same with 1000 examples."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.commands.autocalibrate import read_matches_file
from core.errors import InputError
from tests.json_mutation import json_paths, mutate
from tests.reliability.conftest import run_cli

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**30), 10**30), st.sampled_from([10**400, -1, 0, 2**63, 1e308]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
    st.lists(st.floats(-1e6, 1e6), max_size=6), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def mutated_text(data, base: dict) -> str:
    """One to three mutations of ``base`` (drop, replace, duplicate, shorten a list), maybe truncated."""
    doc = json.loads(json.dumps(base))
    for _ in range(data.draw(st.integers(1, 3), label="n")):
        path = data.draw(st.sampled_from(list(json_paths(doc, max_items=6))), label="path")  # first rows for all
        op = data.draw(st.sampled_from(["drop", "replace", "replace", "duplicate", "shorten"]), label="op")
        junk = data.draw(JUNK, label="junk")
        keep = data.draw(st.integers(0, 999), label="keep") / 1000
        doc = mutate(doc, path, op, junk, keep)
    text = json.dumps(doc)  # NaN / Infinity literals may appear: they must be refused
    if data.draw(st.integers(0, 4), label="truncate") == 0:
        text = text[: data.draw(st.integers(0, max(0, len(text) - 1)), label="cut")]
    return text


def check_document(path: Path, text: str) -> str:
    """Write ``text`` to ``path``, read it and run the command on it; returns 'read' or 'refused' and
    the exit code, e.g. 'read/3'. Fails on anything the contract does not allow."""
    path.write_text(text)
    try:
        matches, scores, size, vf, fov = read_matches_file(path)
    except InputError as exc:
        assert str(path) in str(exc), str(exc)
        outcome = "refused"
    else:
        assert matches.ndim == 2 and matches.shape[1] == 4 and np.all(np.isfinite(matches))
        assert scores is None or np.all(np.isfinite(scores))
        assert fov is None or math.isfinite(fov)
        outcome = "read"
    out = path.with_name("RESULT.json")
    out.unlink(missing_ok=True)
    run = run_cli("autocalibrate", "--matches", path, "--out", out, "--quiet", "--max-iterations", "30",
                  "--camera", "fisheye")
    assert run.code in (0, 2, 3), (run.code, run.stderr)
    if run.code == 0:
        json.loads(out.read_text())
    else:
        run.error_line()
        # no output, except a result refused by its verdict (exit 3): then RESULT.json is complete and says so
        assert not out.exists() or (run.code == 3 and json.loads(out.read_text())["verdict"]["status"] == "failed")
    if outcome == "refused":
        assert run.code == 2, run.stderr
    return f"{outcome}/{run.code}"


def fuzz_base(matches_doc) -> dict:
    """The valid document cut to 24 rows: quick to run (RANSAC ends early) with every key present."""
    _, doc = matches_doc
    return dict(doc, matches=[row + [1.0 - 0.01 * i] for i, row in enumerate(doc["matches"][:24])])


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_matches_are_read_or_refused_cleanly(tmp_path_factory, matches_doc, data):
    folder = tmp_path_factory.getbasetemp() / "fuzz_matches"
    folder.mkdir(exist_ok=True)
    check_document(folder / "MATCHES.json", mutated_text(data, fuzz_base(matches_doc)))


def test_the_unmutated_base_is_read(tmp_path, matches_doc):
    """The fuzz base itself reads (so the mutations start from a valid document)."""
    assert check_document(tmp_path / "MATCHES.json", json.dumps(fuzz_base(matches_doc))).startswith("read/")

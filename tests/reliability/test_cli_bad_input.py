"""Bad input on the command line (``cli-contract.md``, exit codes): exit 2 with exactly one ``error:``
line naming the file or value, no traceback, and no output file; inputs are never overwritten."""

from __future__ import annotations

import json
import os

import pytest

from core.io import atomic
from core.io.project import save_project
from tests.core.project_samples import full_project, test_model  # noqa: F401
from tests.reliability.conftest import refused, run_cli


def write(tmp_path, name, doc=None, raw=None):
    path = tmp_path / name
    path.write_text(raw if raw is not None else json.dumps(doc))
    return path


def test_non_finite_and_string_values_in_matches(tmp_path, matches_doc):
    _, doc = matches_doc
    raw = json.dumps(doc)
    value = json.dumps(doc["matches"][3][1])
    for literal in ("NaN", "Infinity", "-Infinity", "1e999"):
        path = write(tmp_path, "bad.json", raw=raw.replace(value, literal, 1))
        out = tmp_path / "R.json"
        refused(run_cli("autocalibrate", "--matches", path, "--out", out, "--quiet"), path)
        assert not out.exists()
    bad = json.loads(raw)
    bad["matches"][2][0] = "12"
    path = write(tmp_path, "str.json", bad)
    assert "matches[2]" in refused(run_cli("autocalibrate", "--matches", path, "--quiet"), path)


@pytest.mark.parametrize("rows", [0, 7, 15])
def test_fewer_matches_than_the_solvers_need(tmp_path, matches_doc, rows):
    _, doc = matches_doc
    path = write(tmp_path, "few.json", dict(doc, matches=doc["matches"][:rows]))
    line = refused(run_cli("autocalibrate", "--matches", path, "--quiet"))
    assert ("empty" in line) if rows == 0 else (f"{rows}" in line and "too few" in line)


def test_duplicate_matches_only_are_too_few(tmp_path, matches_doc):
    _, doc = matches_doc
    for rows in ([doc["matches"][0]] * 60, doc["matches"][:5] * 12):
        path = write(tmp_path, "dup.json", dict(doc, matches=rows))
        out = tmp_path / "R.json"
        line = refused(run_cli("autocalibrate", "--matches", path, "--out", out, "--quiet"))
        assert "too few distinct matches" in line and "of 60" in line
        assert not out.exists()


@pytest.mark.parametrize("center", [[2000.0, 235.0], [250.0, -40.0]])
def test_view_field_outside_the_image(tmp_path, matches_doc, center):
    _, doc = matches_doc
    path = write(tmp_path, "vf.json", dict(doc, view_field=dict(doc["view_field"], center=center)))
    assert "view_field" in refused(run_cli("autocalibrate", "--matches", path, "--quiet"), path)


def test_missing_matches_file_and_unknown_option(tmp_path, matches_doc):
    path, _ = matches_doc
    missing = tmp_path / "nothere.json"
    refused(run_cli("autocalibrate", "--matches", missing), missing)
    refused(run_cli("autocalibrate", "--matches", path, "--frobnicate"), "--frobnicate")
    refused(run_cli("autocalibrate", "--matches", path, "--seed", "many"), "many")


def test_output_in_a_missing_folder_is_refused_before_the_work(tmp_path, matches_doc):
    path, _ = matches_doc
    out = tmp_path / "no" / "such" / "R.json"
    run = run_cli("autocalibrate", "--matches", path, "--out", out)
    refused(run, out)
    assert not out.parent.exists()
    assert "[" not in run.stderr  # no progress line: nothing was computed first


def test_out_equal_to_the_input_leaves_it_untouched(matches_doc):
    path, _ = matches_doc
    before = path.read_bytes()
    refused(run_cli("autocalibrate", "--matches", path, "--out", path), path)
    assert path.read_bytes() == before


def test_read_only_output_folder(tmp_path, matches_doc, monkeypatch):
    """The folder is made read-only; as root (where modes do not stop writes) the file system's
    refusal is simulated at the same call (the temporary file of the atomic write)."""
    path, _ = matches_doc
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:
        def denied(*args, **kwargs):
            raise PermissionError(13, "Permission denied", str(folder))
        monkeypatch.setattr(atomic.tempfile, "mkstemp", denied)
    out = folder / "R.json"
    try:
        refused(run_cli("autocalibrate", "--matches", path, "--out", out, "--quiet", "--max-iterations", "300"), out)
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


def _project(tmp_path, edit):
    folder = tmp_path / "project"
    save_project(full_project(folder))
    doc = json.loads((folder / "project.json").read_text())
    (folder / "project.json").write_text(edit(doc))
    return folder


@pytest.mark.parametrize("edit, word", [
    (lambda d: json.dumps(dict(d, format_version=99)), "99"),
    (lambda d: json.dumps(d)[:-40], "project.json"),
    (lambda d: json.dumps(dict(d, images="a.png")), "images"),
    (lambda d: "[]", "project.json"),
])
def test_malformed_or_future_project(tmp_path, test_model, edit, word):  # noqa: F811
    folder = _project(tmp_path, edit)
    before = sorted(p.name for p in folder.iterdir())
    ply = tmp_path / "out.ply"
    refused(run_cli("export", folder, "--ply", ply), word)
    assert not ply.exists()
    out = tmp_path / "R.json"
    refused(run_cli("reconstruct", folder, "--out", out), word)
    assert not out.exists() and sorted(p.name for p in folder.iterdir()) == before


def test_a_huge_integer_in_pairs_json_is_bad_input_not_a_crash(tmp_path):
    """10**400 is valid JSON but no float: reconstruct reads PAIRS.json with the same checks as autocalibrate."""
    doc = {"n_images": 2, "image_size": [100, 100],
           "view_field": {"center": [50, 50], "semi_axes": [40, 40], "angle_deg": 0},
           "pairs": [{"i": 0, "j": 1, "matches": [[10 ** 400, 2, 3, 4]]}]}
    path = tmp_path / "PAIRS.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "RESULT.json"
    run = run_cli("reconstruct", "--pairs", str(path), "--out", str(out))
    assert run.code == 2 and "pairs[0].matches[0]" in run.error_line()
    assert not out.exists()

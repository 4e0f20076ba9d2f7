"""Every command's output path is checked BEFORE the work starts (``cli-contract.md``: exit 2, one
``error:`` line naming the path): a missing folder, a folder where a file is wanted, a file where a
folder is wanted. The work is replaced by a function that fails the test if it is ever called."""

from __future__ import annotations

import json

import pytest

from core.io.project import save_project
from tests.core.project_samples import full_project, test_model  # noqa: F401
from tests.reliability.conftest import run_cli


def _never(*args, **kwargs):
    raise AssertionError("the work started before the output path was checked")


@pytest.fixture
def no_work(monkeypatch):
    import core.io.vgg
    import core.pipeline.multi_view.sequence
    import core.pipeline.multi_view.sequence_project
    import core.pipeline.two_view.autocalibrate

    for module, name in ((core.pipeline.two_view.autocalibrate, "autocalibrate_two_view"),
                         (core.pipeline.two_view.autocalibrate, "autocalibrate_images"),
                         (core.pipeline.multi_view.sequence, "reconstruct_sequence"),
                         (core.pipeline.multi_view.sequence_project, "reconstruct_project"),
                         (core.io.vgg, "read_vgg_lines")):
        monkeypatch.setattr(module, name, _never)


def refused(run, path) -> str:
    assert run.code == 2, run.stderr
    line = run.error_line()
    assert str(path) in line, line
    return line


@pytest.fixture
def project(tmp_path, test_model):  # noqa: F811
    folder = tmp_path / "project"
    save_project(full_project(folder))
    return folder


@pytest.fixture
def pairs(tmp_path, matches_doc):
    _, doc = matches_doc
    path = tmp_path / "PAIRS.json"
    path.write_text(json.dumps({"n_images": 2, "image_size": doc["image_size"], "view_field": doc["view_field"],
                                "pairs": [{"i": 0, "j": 1, "matches": doc["matches"]}]}))
    return path


def test_autocalibrate_out_and_save_project(tmp_path, matches_doc, no_work):
    path, _ = matches_doc
    missing = tmp_path / "no" / "R.json"
    assert "does not exist" in refused(run_cli("autocalibrate", "--matches", path, "--out", missing), missing)
    assert "is a folder" in refused(run_cli("autocalibrate", "--matches", path, "--out", tmp_path), tmp_path)
    deep = tmp_path / "no" / "such" / "project"
    line = refused(run_cli("autocalibrate", "--matches", path, "--save-project", deep), deep)
    assert "--save-project" in line and "does not exist" in line
    a_file = tmp_path / "file.txt"
    a_file.write_text("not a folder")
    assert "is a file" in refused(run_cli("autocalibrate", "--matches", path, "--save-project", a_file), a_file)
    assert not (tmp_path / "no").exists() and a_file.read_text() == "not a folder"


def test_reconstruct_out_from_a_project_and_from_pairs(tmp_path, project, pairs, no_work):
    before = {p.name: p.read_bytes() for p in project.iterdir() if p.is_file()}
    missing = tmp_path / "no" / "R.json"
    run = refused(run_cli("reconstruct", project, "--out", missing), missing)
    assert "does not exist" in run
    assert {p.name: p.read_bytes() for p in project.iterdir() if p.is_file()} == before  # nothing saved
    refused(run_cli("reconstruct", "--pairs", pairs, "--out", missing), missing)
    refused(run_cli("reconstruct", "--pairs", pairs, "--out", tmp_path), tmp_path)
    assert not missing.parent.exists()


def test_lines_out(tmp_path, shared_data, no_work):
    missing = tmp_path / "no" / "R.json"
    refused(run_cli("lines", "--vgg", shared_data / "vgg" / "corridor", "--out", missing), missing)


def test_export_checks_every_output_before_writing_any(tmp_path, project):
    good = tmp_path / "points.ply"
    for option, bad in (("--obj", tmp_path / "no" / "scene.obj"), ("--calibration", tmp_path / "no" / "c.json"),
                        ("--opencv", tmp_path / "no" / "o.json"), ("--colmap", tmp_path / "no" / "colmap")):
        line = refused(run_cli("export", project, "--ply", good, option, bad), bad)
        assert option in line and "does not exist" in line
        assert not good.exists(), "the PLY was written before the bad output was refused"
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert "is a file" in refused(run_cli("export", project, "--ply", good, "--colmap", a_file), a_file)
    assert not good.exists()
    assert run_cli("export", project, "--ply", good).code == 0 and good.stat().st_size > 0

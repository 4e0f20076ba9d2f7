"""Every command's output path is checked BEFORE the work starts (``cli-contract.md``: exit 2, one
``error:`` line naming the path): a missing folder, a folder where a file is wanted, a file where a
folder is wanted. The work is replaced by a function that fails the test if it is ever called."""

from __future__ import annotations

import json

import pytest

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


def test_reconstruct_out_never_replaces_an_image_it_reads(tmp_path, project, no_work):
    """Issue 18, defect 1: ``reconstruct P --out P/images/view_0.jpg`` made the image a JSON file (exit 0), and
    in folder mode ``--out F/photo.jpg`` replaced the user's photograph."""
    from core.io.project import load_project

    image = load_project(project).image_path(0)
    before = image.read_bytes()
    line = refused(run_cli("reconstruct", project, "--out", image), image)
    assert "input" in line and image.read_bytes() == before
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in ("a.png", "b.png"):
        (folder / name).write_bytes(image.read_bytes())
    photo = folder / "b.png"
    refused(run_cli("reconstruct", folder, "--out", photo), photo)
    assert photo.read_bytes() == before and not (folder / "project.json").exists()


def test_outputs_never_replace_a_fifo_or_a_symbolic_link(tmp_path, matches_doc, project, no_work):
    """Issue 18, defect 2: an output is renamed over its target, which replaced a device node (/dev/full,
    /dev/null) or a symbolic link by a regular file with exit 0. A FIFO stands for the device (mknod needs
    root); both must be refused and stay what they were."""
    import os
    import stat

    path, _ = matches_doc
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "elsewhere.json")
    for target in (fifo, link):
        line = refused(run_cli("autocalibrate", "--matches", path, "--out", target), target)
        assert "symbolic link" in line or "not a regular file" in line
        refused(run_cli("export", project, "--ply", target), target)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and link.is_symlink() and not (tmp_path / "elsewhere.json").exists()


def test_two_outputs_of_one_export_may_not_share_a_path(tmp_path, project):
    """Issue 18, defect 14: ``export P --ply same.out --obj same.out`` reported both with exit 0, but the OBJ had
    overwritten the PLY."""
    same = tmp_path / "same.out"
    line = refused(run_cli("export", project, "--ply", same, "--obj", same), same)
    assert "--obj" in line and "--ply" in line
    assert not same.exists()


def test_gui_without_a_display_is_an_error_line(monkeypatch):
    """Issue 18, defect 12: ``omnisfm gui`` with no display aborted inside Qt (exit 134)."""
    from app.commands.gui import display_problem

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("QT_QPA_PLATFORM", raising=False)
    line = run_cli("gui").error_line()
    assert "no display" in line and "xvfb-run" in line
    assert display_problem({"DISPLAY": ":0"}, "linux") is None
    assert display_problem({"QT_QPA_PLATFORM": "offscreen"}, "linux") is None
    assert display_problem({}, "darwin") is None


def test_relative_paths_work_as_absolute_ones(tmp_path, monkeypatch):
    """Issue 18, defect 5: inside a folder, ``omnisfm reconstruct imgdir`` failed with 'imgdir/view_0.jpg: image
    file not found' (the relative folder was resolved again against itself). Every path of the command line is
    now made absolute once."""
    import shutil
    from pathlib import Path

    sample = Path(__file__).resolve().parents[2] / "sample_projects" / "fisheye190_room" / "images"
    (tmp_path / "imgdir").mkdir()
    for name in ("view_0.jpg", "view_1.jpg"):
        shutil.copy(sample / name, tmp_path / "imgdir" / name)
    monkeypatch.chdir(tmp_path)
    run = run_cli("reconstruct", "imgdir", "--quiet", "--out", "result.json")
    assert run.code == 0, run.stderr
    assert json.loads((tmp_path / "result.json").read_text())["points3d"] > 100
    assert (tmp_path / "imgdir" / "project.json").is_file()

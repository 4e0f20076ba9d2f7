"""A full disk (writes fail with ENOSPC, simulated by tests/reliability/faults.py): saving a project,
``--out``, ``--save-project``, PLY/OBJ export fail with a clear message naming the file or folder, leave
the previous file intact and leave no temporary (or half, or stray side) file."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest

from core.io.project import ProjectError, load_project, save_project
from tests.core.project_samples import full_project, test_model  # noqa: F401
from tests.reliability.conftest import run_cli
from tests.reliability.faults import full_disk, temporaries


def snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


_RESULTS: dict = {}


@pytest.fixture
def fast_work(monkeypatch):
    """The two-view autocalibration runs once per session and is then reused: these tests are about
    writing its result, not about computing it again (~2 s each)."""
    import core.pipeline.two_view.autocalibrate as two_view

    real = two_view.autocalibrate_two_view

    def cached(*args, **kwargs):
        if "result" not in _RESULTS:
            _RESULTS["result"] = real(*args, **kwargs)
        return _RESULTS["result"]
    monkeypatch.setattr(two_view, "autocalibrate_two_view", cached)


@pytest.fixture
def project(tmp_path, test_model):  # noqa: F811
    folder = tmp_path / "project"
    save_project(full_project(folder))
    return folder


@pytest.mark.parametrize("where", ["side file start", "side file middle", "project.json"])
def test_save_project_on_a_full_disk_keeps_the_previous_project(project, monkeypatch, where):
    """The disk fills at the start or in the middle of the new side file, or after it, in project.json
    (the new, complete side file must then be removed again: the old project.json names the old one)."""
    p = load_project(project)
    p2 = replace(p, name="renamed")
    before = snapshot(project)
    probe = project.parent / "probe"  # how many bytes a save writes in all (side file, then project.json)
    shutil.copytree(project, probe)
    with monkeypatch.context() as m:
        budget = full_disk(m, 10**9)
        save_project(replace(load_project(probe), name="renamed"))
        total = 10**9 - budget[0]
    side = (probe / "arrays_b.npz").stat().st_size
    assert total > side
    free = {"side file start": 0, "side file middle": side // 2, "project.json": total - 1}[where]
    with monkeypatch.context() as m:
        full_disk(m, free)
        with pytest.raises(ProjectError) as err:
            save_project(p2)
    assert str(project) in str(err.value) and "No space left on device" in str(err.value)
    assert snapshot(project) == before and temporaries(project) == []
    assert load_project(project).name == p.name


def test_save_as_on_a_full_disk_leaves_no_half_image(project, tmp_path, monkeypatch):
    """Save as copies the images: a copy cut short by the full disk must not stay as a half image."""
    p = load_project(project)
    target = tmp_path / "copy"
    with monkeypatch.context() as m:
        full_disk(m, 200)
        with pytest.raises(ProjectError, match="No space left on device"):
            save_project(p, target)
    images = [q for q in target.rglob("*") if q.is_file()]
    for q in images:  # an image that is there is complete
        assert q.read_bytes() == (project / q.relative_to(target)).read_bytes()
    assert temporaries(target) == [] and not (target / "project.json").exists()


def test_cli_out_on_a_full_disk(tmp_path, matches_doc, monkeypatch, fast_work):
    path, _ = matches_doc
    out = tmp_path / "R.json"
    out.write_text('{"previous": true}')
    with monkeypatch.context() as m:
        full_disk(m, 0)
        run = run_cli("autocalibrate", "--matches", path, "--out", out, "--quiet", "--max-iterations", "300")
    assert run.code == 2
    line = run.error_line()
    assert str(out) in line and "No space left on device" in line
    assert json.loads(out.read_text()) == {"previous": True} and temporaries(tmp_path) == []


@pytest.mark.parametrize("exists", [False, True])
def test_cli_save_project_on_a_full_disk(tmp_path, matches_doc, monkeypatch, fast_work, exists):
    """The project folder is left as it was: absent, or holding only what it held before."""
    path, _ = matches_doc
    folder = tmp_path / "saved"
    if exists:
        folder.mkdir()
        (folder / "notes.txt").write_text("mine")
    with monkeypatch.context() as m:
        full_disk(m, 0)
        run = run_cli("autocalibrate", "--matches", path, "--save-project", folder, "--quiet",
                      "--max-iterations", "300")
    assert run.code == 2
    line = run.error_line()
    assert str(folder) in line and "No space left on device" in line
    if exists:
        assert snapshot(folder) == {"notes.txt": b"mine"}
    else:
        assert not folder.exists()


@pytest.mark.parametrize("kind", ["ply", "obj"])
def test_cli_export_on_a_full_disk(project, tmp_path, monkeypatch, kind):
    out = tmp_path / f"scene.{kind}"
    assert run_cli("export", project, f"--{kind}", out).code == 0
    previous = out.read_bytes()
    with monkeypatch.context() as m:
        full_disk(m, 100)
        run = run_cli("export", project, f"--{kind}", out)
    assert run.code == 2
    line = run.error_line()
    assert str(out) in line and "No space left on device" in line
    assert out.read_bytes() == previous and temporaries(tmp_path) == []


def test_stand_in_images_on_a_full_disk_are_complete_or_absent(tmp_path, monkeypatch):
    """``--save-project`` from a MATCHES.json writes two stand-in PNGs: the disk fills up inside the
    second one, so the first is a complete, readable PNG and the second is absent (no half PNG, no
    temporary)."""
    from types import SimpleNamespace

    import cv2

    from core.pipeline.two_view import project_export
    from core.viewfield.precalibration import ViewField

    vf = ViewField.circle(319.5, 239.5, 230.0)
    camera = SimpleNamespace(view_field=vf)
    result = SimpleNamespace(image_size=(640, 480), camera=camera, camera2=lambda: camera)
    written = project_export._stand_in_images(tmp_path / "ok", result)  # unlimited disk: the sizes
    sizes = [p.stat().st_size for p in written]
    with monkeypatch.context() as m:
        full_disk(m, sizes[0] + sizes[1] // 2)
        with pytest.raises(OSError, match="No space left"):
            project_export._stand_in_images(tmp_path / "full", result)
    images = tmp_path / "full" / "images"
    assert sorted(p.name for p in images.iterdir()) == ["matches_view1.png"] and temporaries(tmp_path) == []
    first = cv2.imread(str(images / "matches_view1.png"))
    assert first is not None and first.shape == (480, 640, 3)
    assert (images / "matches_view1.png").read_bytes() == written[0].read_bytes()

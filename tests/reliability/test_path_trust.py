"""Path trust: project.json is data only. Image (and side-file) paths that are absolute or escape the
project folder (``..``, a symbolic link) are refused on load AND on save, also when missing images are
allowed; files the user chose elsewhere are copied in, never referenced where they are.
(tests/core/io/test_project.py covers the basic load refusals.)"""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from core.scene.project import ImageInfo

from core.io.project import ProjectError, import_images, load_project, missing_images, new_project, relocate_images, save_project
from tests.core.project_samples import write_disk_image


def _edit(folder, path):
    doc = json.loads((folder / "project.json").read_text())
    doc["images"][0]["path"] = path
    (folder / "project.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("path, word", [
    ("/etc/hostname", "must be relative"), ("C:/Windows/x.png", "must be relative"),
    ("../outside.png", "must stay inside"), ("images/../../outside.png", "must stay inside"),
    ("images\\a.png", "backslashes"),
])
def test_load_refuses_escaping_paths_even_when_missing_images_are_allowed(project, tmp_path, path, word):
    write_disk_image(tmp_path / "outside.png")
    _edit(project, path)
    for allow in (False, True):
        with pytest.raises(ProjectError, match=r"images\[0\]\.path") as err:
            load_project(project, allow_missing_images=allow)
        assert word in str(err.value)


def test_a_symlink_to_a_missing_outside_file_is_refused_not_missing(project, tmp_path):
    (project / "images" / "link.png").symlink_to(tmp_path / "gone.png")  # dangling, points outside
    _edit(project, "images/link.png")
    with pytest.raises(ProjectError, match="resolves outside"):
        load_project(project, allow_missing_images=True)


@pytest.mark.parametrize("path", ["../outside.png", "/tmp/abs.png", "images/../../x.png"])
def test_save_refuses_escaping_paths_and_writes_nothing(project, tmp_path, path):
    p = load_project(project)
    before = {q: q.read_bytes() for q in project.rglob("*") if q.is_file()}
    bad = replace(p, images=(ImageInfo(path, (64, 48)),) + p.images[1:])
    with pytest.raises(ProjectError, match=r"images\[0\]\.path"):
        save_project(bad)
    target = tmp_path / "elsewhere" / "copy"
    with pytest.raises(ProjectError, match=r"images\[0\]\.path"):
        save_project(bad, target)
    assert {q: q.read_bytes() for q in project.rglob("*") if q.is_file()} == before
    assert not (tmp_path / "outside.png").exists() and not target.exists()


def test_save_as_into_a_folder_whose_images_link_points_outside(project, tmp_path):
    """images/ of the target is a symbolic link to a folder outside it: copying the images there would
    write outside the project, so the save is refused and nothing lands in the linked folder."""
    outside = tmp_path / "outside_dir"
    outside.mkdir()
    target = tmp_path / "copy"
    target.mkdir()
    (target / "images").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ProjectError, match="outside the project folder"):
        save_project(load_project(project), target)
    assert list(outside.iterdir()) == [] and not (target / "project.json").exists()


def test_user_chosen_outside_images_are_copied_in(tmp_path):
    camera = tmp_path / "camera"
    write_disk_image(camera / "x.png", size=(40, 30))
    folder = tmp_path / "p"
    folder.mkdir()
    saved = save_project(new_project(folder, import_images(folder, [camera / "x.png"])))
    doc = json.loads((folder / "project.json").read_text())
    assert doc["images"][0]["path"] == "images/x.png"
    assert (folder / "images" / "x.png").read_bytes() == (camera / "x.png").read_bytes()
    (camera / "x.png").unlink()  # the project does not depend on the user's original
    assert load_project(folder).images == saved.images


def test_relocated_images_are_copied_to_their_recorded_paths(project, tmp_path):
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("a.png", "b.png"):
        (project / "images" / name).rename(moved / name)
    p = load_project(project, allow_missing_images=True)
    assert missing_images(p) == [0, 1]
    found, problems = relocate_images(p, moved)
    assert found == [0, 1] and problems == []
    assert (project / "images" / "a.png").read_bytes() == (moved / "a.png").read_bytes()
    assert json.loads((project / "project.json").read_text())["images"][0]["path"] == "images/a.png"
    assert missing_images(load_project(project)) == []

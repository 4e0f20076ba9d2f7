"""Project folders: full round trip, one ProjectError per kind of bad input, atomic save."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import core.io.project as project_io
from core.io.project import ProjectError, import_images, load_project, new_project, save_project
from core.scene.tracks import Tracks, TrackError
from tests.core.project_samples import full_project, test_model, write_disk_image  # noqa: F401


def _assert_same(a, b):
    assert a.name == b.name and a.fov_deg == b.fov_deg and a.camera_type == b.camera_type
    assert a.images == b.images
    assert (a.calibration is None) == (b.calibration is None)
    if a.calibration is not None:
        assert a.calibration.to_dict() == b.calibration.to_dict()
    np.testing.assert_array_equal(a.points.obs, b.points.obs)
    np.testing.assert_array_equal(a.lines.obs, b.lines.obs)
    assert a.automatic_line_tracks == b.automatic_line_tracks
    assert (a.point_inlier is None) == (b.point_inlier is None)
    if a.point_inlier is not None:
        np.testing.assert_array_equal(a.point_inlier, b.point_inlier)
    assert (a.reconstruction is None) == (b.reconstruction is None)
    if a.reconstruction is not None:
        ra, rb = a.reconstruction, b.reconstruction
        np.testing.assert_array_equal(ra.rotations(), rb.rotations())
        np.testing.assert_array_equal(ra.translations(), rb.translations())
    for key in ("pose_valid", "points3d", "point_colors", "point_track_ids", "lines3d", "line_track_ids") \
            if a.reconstruction is not None else ():
        x, y = getattr(a.reconstruction, key), getattr(b.reconstruction, key)
        assert x.dtype.kind == y.dtype.kind
        np.testing.assert_array_equal(x, y)
    assert a.log == b.log


@pytest.fixture
def saved(tmp_path, test_model):
    folder = tmp_path / "proj"
    project = full_project(folder)
    save_project(project)
    return project, folder


def _edit_json(folder, edit):
    path = folder / "project.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _arrays_path(folder):
    return folder / json.loads((folder / "project.json").read_text())["arrays"]


def _edit_arrays(folder, edit):
    path = _arrays_path(folder)
    with np.load(path) as npz:
        arrays = dict(npz)
    edit(arrays)
    np.savez(path, **arrays)


def test_full_round_trip(saved):
    project, folder = saved
    loaded = load_project(folder)
    _assert_same(project, loaded)
    assert loaded.folder == folder.resolve()
    # the calibration still maps pixels to the same rays
    px = np.array([[31.5, 23.5], [40.0, 30.0]])
    np.testing.assert_allclose(loaded.calibration.pixels_to_rays(px),
                               project.calibration.pixels_to_rays(px), atol=1e-15)
    # saving the loaded project again changes nothing
    save_project(loaded)
    _assert_same(project, load_project(folder))


def test_save_as_copies_images(saved, tmp_path):
    project, folder = saved
    other = tmp_path / "copy"
    moved = save_project(load_project(folder), other)
    assert (other / "images/sub/c.png").read_bytes() == (folder / "images/sub/c.png").read_bytes()
    assert moved.folder == other.resolve()
    _assert_same(project, load_project(other))


def test_image_path_is_relative_posix(saved):
    _, folder = saved
    doc = json.loads((folder / "project.json").read_text())
    assert [im["path"] for im in doc["images"]] == ["images/a.png", "images/b.png",
                                                    "images/sub/c.png"]
    assert doc["format_version"] == 7


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d["images"][2].update(path="images/missing.png"),
     "project.json: images[2].path: image file not found"),
    (lambda d: d["images"][0].update(view_field={"center": [1, 2], "semi_axes": [-3, 4]}),
     "project.json: images[0].view_field.semi_axes: must be two positive numbers, got [-3, 4]"),
    (lambda d: d["images"][1].update(size="64x48"), "project.json: images[1].size:"),
    (lambda d: d.update(name=17), "project.json: name: must be a string"),
    (lambda d: d.update(images={}), "project.json: images: must be a list"),
    (lambda d: d["log"][1].update(inliers="27"), "project.json: log[1].inliers:"),
    (lambda d: d["log"][0].update(time="yesterday"), "project.json: log[0].time:"),
    (lambda d: d.update(camera_type="pinhole"), "project.json: camera_type:"),
    (lambda d: d.update(format_version=8), "project.json: format_version: 8 is newer"),
    (lambda d: d.update(walkthrough={"camera": "fisheye", "steps": [{"key": "zero", "params": {"a": "x"}}]}),
     "project.json: walkthrough.steps[0].params.a: must be a finite number"),
    (lambda d: d.update(format_version=0), "project.json: format_version: unknown version 0"),
    (lambda d: d.update(format_version="1"), "project.json: format_version: must be an integer"),
    (lambda d: d.pop("format_version"), "project.json: format_version: is missing"),
    (lambda d: d["images"][0].update(path="/etc/passwd"), "project.json: images[0].path: must be relative"),
    (lambda d: d["images"][0].update(path="../outside.png"), "project.json: images[0].path: must stay inside"),
    (lambda d: d["images"][0].update(path="images/../../outside.png"), "project.json: images[0].path:"),
    (lambda d: d.update(arrays="../arrays.npz"), "project.json: arrays: must stay inside"),
    (lambda d: d["images"].append(dict(d["images"][0])), "project.json: images[3].path: repeats images[0]"),
    (lambda d: d["calibration"]["params"].update(f="wide"), "project.json: calibration:"),
    (lambda d: d["calibration"].update(model="no_such_model"), "project.json: calibration: unknown camera model"),
])
def test_bad_project_json(saved, edit, needle):
    _, folder = saved
    _edit_json(folder, edit)
    with pytest.raises(ProjectError) as info:
        load_project(folder)
    assert needle in str(info.value)


@pytest.mark.parametrize("literal, field", [
    ("NaN", "project.json: fov_deg:"), ("Infinity", "project.json: fov_deg:"),
    ("1e999", "project.json: fov_deg:"),
])
def test_non_finite_numbers(saved, literal, field):
    _, folder = saved
    path = folder / "project.json"
    text = path.read_text().replace('"fov_deg": 190.0', f'"fov_deg": {literal}')
    assert literal in text
    path.write_text(text)
    with pytest.raises(ProjectError, match=field):
        load_project(folder)


def test_nan_in_view_field_names_the_field(saved):
    _, folder = saved
    path = folder / "project.json"
    text = path.read_text().replace('"angle_deg": 12.5', '"angle_deg": NaN')
    path.write_text(text)
    with pytest.raises(ProjectError, match=r"images\[0\]\.view_field\.angle_deg: must be a finite"):
        load_project(folder)


def test_path_escaping_by_symlink(saved, tmp_path):
    _, folder = saved
    outside = tmp_path / "outside.png"
    write_disk_image(outside)
    (folder / "images" / "link.png").symlink_to(outside)
    _edit_json(folder, lambda d: d["images"][0].update(path="images/link.png"))
    with pytest.raises(ProjectError, match=r"images\[0\]\.path: resolves outside"):
        load_project(folder)


@pytest.mark.parametrize("text", ['{"format_version": 1, "name": ', "", "[1, 2]", '{"a": 1} x'])
def test_malformed_json(saved, text):
    _, folder = saved
    (folder / "project.json").write_text(text)
    with pytest.raises(ProjectError, match=r"^project\.json: file: "):
        load_project(folder)


def test_missing_folder_and_file(tmp_path):
    with pytest.raises(ProjectError, match="project folder not found"):
        load_project(tmp_path / "nope")
    with pytest.raises(ProjectError, match=r"project\.json: file: not found"):
        load_project(tmp_path)


@pytest.mark.parametrize("edit, needle", [
    (lambda a: a.update(point_obs=a["point_obs"][:, :3]), "point_obs: must have shape (N, 4)"),
    (lambda a: a.update(poses=a["poses"][:2]), "poses: must have 3 rows, got 2"),
    (lambda a: a.update(point_inlier=a["point_inlier"][:5]), "point_inlier: must have 30 rows"),
    (lambda a: a.update(point_inlier=a["point_inlier"].astype(float)), "point_inlier: must be boolean"),
    (lambda a: a.update(point_colors=a["point_colors"].astype(np.int32)), "point_colors: must be uint8"),
    (lambda a: a.update(point_colors=a["point_colors"][:3]), "point_colors: must have 10 rows"),
    (lambda a: a["point_obs"].__setitem__((4, 3), np.nan), "point_obs: must be finite"),
    (lambda a: a["point_obs"].__setitem__((4, 1), 3), "point_obs[4, 1]: image index must be an integer in [0, 3)"),
    (lambda a: a["point_obs"].__setitem__((4, 0), 0.5), "point_obs[:, 0]: track ids must be non-negative"),
    (lambda a: a["point_obs"].__setitem__((3, slice(0, 2)), a["point_obs"][0, :2]),
     "point_obs: a track has two observations in the same image"),
    (lambda a: a["poses"].__setitem__((0, 0, 0), 3.0), "poses[0]: the rotation of a valid pose"),
    (lambda a: a.pop("pose_valid"), "needs both 'poses' and 'pose_valid'"),
    (lambda a: a.update(point_obs=np.array([["a", "b", "c", "d"]])), "point_obs: must be real numbers"),
])
def test_bad_arrays(saved, edit, needle):
    _, folder = saved
    _edit_arrays(folder, edit)
    with pytest.raises(ProjectError) as info:
        load_project(folder)
    msg = str(info.value)
    assert msg.startswith(_arrays_path(folder).name + ": ") and needle in msg


def test_pickled_npz_object_refused(saved):
    _, folder = saved
    path = _arrays_path(folder)
    with np.load(path) as npz:
        arrays = dict(npz)
    arrays["point_obs"] = np.array([{"evil": 1}], dtype=object)
    np.savez(path, **arrays)
    with pytest.raises(ProjectError, match=r"point_obs: cannot be read without pickle"):
        load_project(folder)


def test_corrupt_npz(saved):
    _, folder = saved
    _arrays_path(folder).write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ProjectError, match=r"file: is not a readable \.npz"):
        load_project(folder)
    _arrays_path(folder).unlink()
    with pytest.raises(ProjectError, match=r"^project\.json: arrays: side file not found: arrays\.npz"):
        load_project(folder)


def test_invalid_pose_allowed_when_flagged_invalid(saved):
    """An invalid pose (pose_valid False) may hold anything finite; a user sees it as 'not placed'. Its
    rows are no rotation, so it loads as the identity; the valid poses are kept."""
    project, folder = saved
    _edit_arrays(folder, lambda a: a["poses"].__setitem__((2, 0, 0), 5.0))
    rec = load_project(folder).reconstruction
    assert not rec.pose_valid[2]
    np.testing.assert_array_equal(rec.cams_from_world[2].matrix(), np.eye(4))
    np.testing.assert_array_equal(rec.rotations()[:2], project.reconstruction.rotations()[:2])


def test_side_file_poses_load_as_rigid_transforms_and_save_back_unchanged(saved, tmp_path):
    """The (n, 3, 4) [R | t] rows of arrays.npz are the cam_from_world of each image, read and written
    bit for bit (a project saved before the model held Rigid3 poses opens and saves unchanged)."""
    _, folder = saved
    with np.load(_arrays_path(folder)) as npz:
        rows = npz["poses"]
    rec = load_project(folder).reconstruction
    assert rows.shape == (3, 3, 4)
    for k, pose in enumerate(rec.cams_from_world):
        np.testing.assert_array_equal(pose.R, rows[k, :, :3])
        np.testing.assert_array_equal(pose.t, rows[k, :, 3])
    again = save_project(load_project(folder), tmp_path / "again")
    with np.load(_arrays_path(again.folder)) as npz:
        assert npz["poses"].dtype == rows.dtype
        np.testing.assert_array_equal(npz["poses"], rows)


@pytest.mark.parametrize("stage", ["arrays", "json"])
def test_crash_during_save_keeps_old_project(saved, monkeypatch, stage):
    project, folder = saved
    changed = project_io.Project(
        "renamed", project.images[:2], 100.0, "auto", None, Tracks(project.points.obs[:2]),
        folder=folder)

    class Crash(Exception):
        pass

    with pytest.MonkeyPatch.context() as mp:
        if stage == "arrays":  # die after writing part of the side file
            def savez(f, **arrays):
                f.write(b"PK\x03\x04partial")
                raise Crash()
            mp.setattr(project_io.np, "savez", savez)
        else:  # side file complete, die before project.json is replaced
            def atomic_write_json(path, obj):
                raise Crash()
            mp.setattr(project_io, "atomic_write_json", atomic_write_json)
        with pytest.raises(Crash):
            save_project(changed)
    _assert_same(project, load_project(folder))
    leftovers = [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []


def test_save_refuses_invalid_project(saved):
    project, folder = saved
    before = (folder / "project.json").read_text()
    bad = project_io.Project("x", project.images[:1], None, "auto", None, project.points, folder=folder)
    with pytest.raises(ProjectError, match=r"image index must be an integer in \[0, 1\)"):
        save_project(bad)
    assert (folder / "project.json").read_text() == before


def test_new_project_and_import(tmp_path):
    outside = tmp_path / "camera"
    write_disk_image(outside / "x.png", size=(40, 30))
    write_disk_image(outside / "y.png", size=(50, 20))
    folder = tmp_path / "proj"
    folder.mkdir()
    with pytest.raises(ProjectError, match="outside the project folder"):
        new_project(folder, [outside / "x.png"])
    copied = import_images(folder, [outside / "x.png", outside / "y.png"])
    assert [p.relative_to(folder.resolve()).as_posix() for p in copied] == ["images/x.png",
                                                                         "images/y.png"]
    project = new_project(folder, copied)
    assert [im.size for im in project.images] == [(40, 30), (50, 20)]
    save_project(project)
    loaded = load_project(folder)
    assert loaded.name == "proj" and [im.path for im in loaded.images] == ["images/x.png",
                                                                          "images/y.png"]
    # importing another file of the same name keeps both
    write_disk_image(tmp_path / "other" / "x.png", size=(10, 10))
    again = import_images(folder, [tmp_path / "other" / "x.png"])
    assert again[0].name == "x_1.png"
    (folder / "images" / "bad.png").write_bytes(b"not an image")
    with pytest.raises(ProjectError, match="not a readable image"):
        new_project(folder, ["images/bad.png"])
    shutil.rmtree(outside)
    with pytest.raises(ProjectError, match="image file not found"):
        import_images(folder, [outside / "x.png"])


def test_tracks_helpers():
    obs = np.array([[0, 0, 1, 2], [0, 1, 3, 4], [1, 0, 5, 6], [2, 1, 7, 8], [1, 1, 9, 9], [3, 2, 0, 0]])
    t = Tracks(obs)
    assert t.n_tracks == 4 and t.next_track_id() == 4
    ids, xi, xj = t.pair(0, 1)
    np.testing.assert_array_equal(ids, [0, 1])
    np.testing.assert_array_equal(xi, [[1, 2], [5, 6]])
    np.testing.assert_array_equal(xj, [[3, 4], [9, 9]])
    t2 = t.add(2, 0, (10, 11))
    assert len(t) == 6 and len(t2) == 7
    np.testing.assert_array_equal(t2.pair(0, 1)[0], [0, 1, 2])
    t3 = t2.move(2, 0, (12, 13))
    np.testing.assert_array_equal(t3.observation(2, 0), [12, 13])
    np.testing.assert_array_equal(t2.observation(2, 0), [10, 11])
    t4 = t3.remove(0, 1)
    np.testing.assert_array_equal(t4.pair(0, 1)[0], [1, 2])
    with pytest.raises(TrackError, match="already has an observation"):
        t.add(0, 0, (1, 1))
    with pytest.raises(TrackError, match="no observation"):
        t.remove(3, 0)
    with pytest.raises(TrackError):
        t.add(9, 0, (np.nan, 1))
    with pytest.raises(TrackError):
        Tracks(np.zeros((2, 6)))
    with pytest.raises(ValueError):
        t.obs[0, 0] = 5  # read-only: the old object cannot change under an undo command


@pytest.mark.parametrize("name", ["fisheye190_room", "paracatadioptric_room"])
def test_sample_project_save_load_round_trip(tmp_path, name):
    """The shipped sample projects load, save elsewhere (images copied) and load back unchanged."""
    folder = Path(__file__).resolve().parents[3] / "sample_projects" / name
    original = load_project(folder)
    assert original.images, "a sample project without images"
    save_project(original, tmp_path / name)
    _assert_same(original, load_project(tmp_path / name))
    for im in original.images:
        assert (tmp_path / name / im.path).read_bytes() == (folder / im.path).read_bytes()

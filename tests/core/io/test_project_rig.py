"""Project format 6: a camera rig (core/scene/rig.py) and its frames survive a save and a load; a format-5 project
written by hand loads unchanged with no rig; a bad rig field is refused with its name."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from core.cameras.base import Camera
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.io.project import ProjectError, load_project, save_project
from core.scene.rig import Rig, RigError, RigFrame, RigSensor
from core.viewfield.precalibration import ViewField
from tests.core.project_samples import EquidistantTestModel, full_project, test_model, write_disk_image  # noqa: F401


def _stereo(calibrated: bool = True) -> Rig:
    """Two halves of the 64 x 48 images of full_project, 12 cm apart, turned by 2 degrees."""
    left_vf = ViewField.circle(15.5, 23.5, 15.0)
    right_vf = ViewField((16.0, 23.0), (15.5, 14.5), 20.0)
    camera = Camera(EquidistantTestModel(), np.array([9.5]), right_vf) if calibrated else None
    R = so3_exp(np.radians([0.0, 2.0, 0.5]))
    return Rig("side-by-side", (RigSensor("left", (0, 0, 32, 48), left_vf, Rigid3.identity()),
                                RigSensor("right", (32, 0, 32, 48), right_vf, Rigid3(R, [-0.12, 0.001, 0.0]), camera)))


def test_a_rig_and_its_frames_round_trip(tmp_path, test_model):
    folder = tmp_path / "p"
    base = full_project(folder)
    frames = tuple(RigFrame((im.path,)) for im in base.images)
    save_project(replace(base, rig=_stereo(), rig_frames=frames))
    loaded = load_project(folder)
    rig = loaded.rig
    assert rig.layout == "side-by-side" and [s.name for s in rig.sensors] == ["left", "right"]
    assert [s.region for s in rig.sensors] == [(0, 0, 32, 48), (32, 0, 32, 48)]
    assert rig.sensors[1].view_field == _stereo().sensors[1].view_field
    np.testing.assert_array_equal(rig.sensors[1].sensor_from_rig.R, _stereo().sensors[1].sensor_from_rig.R)
    np.testing.assert_array_equal(rig.sensors[1].sensor_from_rig.t, [-0.12, 0.001, 0.0])
    assert rig.sensors[0].camera is None and rig.sensors[1].camera.params.tolist() == [9.5]
    assert loaded.rig_frames == frames and loaded.rig_frame_images(2) == [2]
    # the other fields are untouched by the rig
    assert loaded.calibration.model.name == base.calibration.model.name and len(loaded.points) == len(base.points)
    save_project(replace(loaded, rig=None, rig_frames=()))
    assert load_project(folder).rig is None and load_project(folder).rig_frames == ()


def test_one_file_per_sensor_frames_round_trip(tmp_path, test_model):
    folder = tmp_path / "p"
    base = full_project(folder)
    rig = Rig("files", (RigSensor("0", (0, 0, 64, 48)), RigSensor("1", (0, 0, 64, 48), None,
                                                                   Rigid3(np.eye(3), [0.0, 0.0, 0.05]))))
    frame = RigFrame((base.images[0].path, base.images[2].path))
    save_project(replace(base, rig=rig, rig_frames=(frame,)))
    loaded = load_project(folder)
    assert loaded.rig.layout == "files" and loaded.rig_frames == (frame,) and loaded.rig_frame_images(0) == [0, 2]


def test_a_hand_written_format_5_project_loads_without_a_rig(tmp_path):
    folder = tmp_path / "p5"
    write_disk_image(folder / "images" / "one.png")
    write_disk_image(folder / "images" / "two.png")
    (folder / "project.json").write_text("""{
      "format_version": 5, "name": "old",
      "images": [{"path": "images/one.png", "size": [64, 48],
                  "view_field": {"center": [31.5, 23.5], "semi_axes": [20.0, 20.0], "angle_deg": 0.0}},
                 {"path": "images/two.png", "size": [64, 48], "view_field": null}],
      "fov_deg": 190.0, "camera_type": "fisheye", "calibration": null, "noncentral": null,
      "log": [], "walkthrough": {"camera": "", "inlier_step": "", "steps": []}
    }""")
    project = load_project(folder)
    assert project.rig is None and project.rig_frames == ()
    assert [im.path for im in project.images] == ["images/one.png", "images/two.png"]
    assert project.images[0].view_field == ViewField.circle(31.5, 23.5, 20.0) and project.fov_deg == 190.0
    saved = save_project(project)
    assert json.loads((folder / "project.json").read_text())["format_version"] == 7 and saved.rig is None
    doc = json.loads((folder / "project.json").read_text())
    (folder / "project.json").write_text(json.dumps(dict(doc, format_version=5, rig={"layout": "files"})))
    with pytest.raises(ProjectError, match="rig: is not part of format_version 5"):
        load_project(folder)


def _rig_doc(tmp_path, test_model):
    folder = tmp_path / "p"
    base = full_project(folder)
    save_project(replace(base, rig=_stereo(), rig_frames=tuple(RigFrame((im.path,)) for im in base.images)))
    return folder, json.loads((folder / "project.json").read_text())


@pytest.mark.parametrize("edit, needle", [
    (lambda r: r.update(layout="quad"), "rig.layout: must be one of"),
    (lambda r: r["sensors"].pop(), "rig.sensors: must be a list of two to 64 sensors"),
    (lambda r: r["sensors"][1].update(region=[32, 0, 0, 48]), r"rig.sensors\[1\].region"),
    (lambda r: r["sensors"][1].update(region=[20, 0, 32, 48]), "overlap in the shared frame"),
    (lambda r: r["sensors"][1].update(name="left"), "names must be unique"),
    (lambda r: r["sensors"][0]["sensor_from_rig"].update(t=[0.1, 0, 0]), "sensor 0 .* must be the identity"),
    (lambda r: r["sensors"][1]["sensor_from_rig"].update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]),
     r"rig.sensors\[1\].sensor_from_rig.R"),
    (lambda r: r["sensors"][1].update(view_field={"center": [1, 2], "semi_axes": [-3, 4]}),
     r"rig.sensors\[1\].view_field.semi_axes"),
    (lambda r: r["sensors"][1].update(region=[32, 0, 40, 48]), "does not fit in a frame file of 64 x 48"),
    (lambda r: r["frames"].append(["images/none.png"]), "file images/none.png is not an image of the project"),
    (lambda r: r["frames"].append(["images/a.png"]), "file images/a.png is in frames 0 and 3"),
    (lambda r: r["frames"].__setitem__(0, ["images/a.png", "images/b.png"]), "frame 0 has 2 files"),
])
def test_a_bad_rig_field_is_named(tmp_path, test_model, edit, needle):
    folder, doc = _rig_doc(tmp_path, test_model)
    edit(doc["rig"])
    (folder / "project.json").write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=needle):
        load_project(folder)


def test_the_project_refuses_frames_without_a_rig(tmp_path, test_model):
    base = full_project(tmp_path / "p")
    with pytest.raises(RigError, match="3 rig frames but no rig"):
        replace(base, rig_frames=tuple(RigFrame((im.path,)) for im in base.images))

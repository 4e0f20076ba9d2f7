"""The rig data model (core/scene/rig.py): regions cut frames into sensor images without copies, sensors'
poses compose with the rig's, files group into frames by their pattern, and bad values are named."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.scene.rig import (Rig, RigError, RigFrame, RigSensor, check_frames, frames_from_files, parse_rig_layout,
                            sensor_image, sensor_images)


def _side_by_side() -> Rig:
    R = so3_exp(np.radians([1.0, -2.0, 0.5]))
    return Rig("side-by-side", (RigSensor("left", (0, 0, 40, 30)),
                                RigSensor("right", (40, 0, 40, 30), None, Rigid3(R, [-0.12, 0.0, 0.0]))))


def test_sensor_images_are_the_regions_as_views():
    frame = np.arange(30 * 80 * 3, dtype=np.uint16).reshape(30, 80, 3)
    rig = _side_by_side()
    right = sensor_image(frame, rig.sensors[1])
    assert right.shape == (30, 40, 3) and np.shares_memory(right, frame)
    assert right[0, 0].tolist() == frame[0, 40].tolist()             # the region's pixel (0, 0) is frame pixel (40, 0)
    per_sensor = sensor_images(rig, [frame, frame + 1])
    assert len(per_sensor) == 2 and len(per_sensor[0]) == 2
    assert per_sensor[1][1][5, 7, 2] == frame[5, 47, 2] + 1
    files = Rig("files", (RigSensor("a", (0, 0, 20, 10)), RigSensor("b", (0, 0, 20, 10))))
    a, b = np.zeros((10, 20)), np.ones((10, 20))
    assert sensor_images(files, [(a, b)])[1][0] is not None and sensor_images(files, [(a, b)])[1][0][0, 0] == 1
    with pytest.raises(RigError, match="region \\[40, 0, 40, 30\\] does not fit in the frame image of 60 x 30"):
        sensor_image(frame[:, :60], rig.sensors[1])
    with pytest.raises(RigError, match="frame 0 holds 1 images"):
        sensor_images(files, [a])


def test_sensor_poses_compose_with_the_rig_pose():
    rig = _side_by_side()
    rig_from_world = Rigid3(so3_exp([0.1, 0.4, -0.2]), [0.3, -1.0, 2.0])
    left, right = rig.sensors_from_world(rig_from_world)
    X = np.array([[0.5, -0.2, 3.0]])
    np.testing.assert_allclose(left.apply(X), rig_from_world.apply(X))
    # the right lens's centre lies 12 cm from the left one's: the baseline a user measures
    np.testing.assert_allclose(np.linalg.norm(right.center - left.center), 0.12, atol=1e-12)


@pytest.mark.parametrize("make, needle", [
    (lambda: Rig("triple", _side_by_side().sensors), "layout must be one of"),
    (lambda: Rig("side-by-side", _side_by_side().sensors[:1]), "two to 64 sensors, got 1"),
    (lambda: Rig("side-by-side", (_side_by_side().sensors[1], _side_by_side().sensors[0])), "must be the identity"),
    (lambda: Rig("side-by-side", (RigSensor("a", (0, 0, 40, 30)), RigSensor("a", (40, 0, 40, 30)))), "'a' repeats"),
    (lambda: Rig("dual-fisheye", (RigSensor("a", (0, 0, 40, 30)), RigSensor("b", (39, 0, 40, 30)))), "overlap"),
    (lambda: Rig("files", (RigSensor("a", (0, 0, 40, 30)), RigSensor("b", (40, 0, 40, 30)))), "from \\(0, 0\\)"),
    (lambda: RigSensor("a", (0, 0, 40)), "four integers"),
    (lambda: RigSensor("a", (0, 0, 40, 0)), "width, height >= 1"),
    (lambda: RigSensor("", (0, 0, 40, 30)), "non-empty string"),
    (lambda: RigFrame(()), "one or more non-empty file paths"),
])
def test_bad_rigs_are_named(make, needle):
    with pytest.raises(RigError, match=needle):
        make()


def test_files_group_into_frames_by_the_pattern():
    paths = [f"images/{cam}/f_{k}.png" for k in (10, 2, 1) for cam in ("right", "left")]
    frames, names = frames_from_files(paths, "files:{sensor}/f_*.png")
    assert names == ("left", "right")
    assert [f.files for f in frames] == [(f"images/left/f_{k}.png", f"images/right/f_{k}.png") for k in (1, 2, 10)]
    check_frames(Rig("files", (RigSensor("left", (0, 0, 8, 8)), RigSensor("right", (0, 0, 8, 8)))), frames)
    frames, names = frames_from_files(["cam0_a.jpg", "cam1_a.jpg", "cam2_a.jpg"], "files", "cam{sensor}_*.jpg")
    assert names == ("0", "1", "2") and frames[0].file_of(2) == "cam2_a.jpg"
    shared, names = frames_from_files(["b.png", "a.png"], "side-by-side")
    assert [f.files for f in shared] == [("b.png",), ("a.png",)] and names == () and shared[0].file_of(1) == "b.png"


@pytest.mark.parametrize("paths, pattern, needle", [
    (["l/1.png", "l/2.png", "r/1.png"], "{sensor}/*.png", "unequal numbers of files: l: 2, r: 1"),
    (["l/1.png", "l/2.png", "r/1.png", "r/3.png"], "{sensor}/*.png", "frame 2 \\(l/2.png\\) has no file of sensor r"),
    (["l/1.png", "r/1.jpg"], "{sensor}/*.png", "file r/1.jpg does not match"),
    (["l/1.png", "l/2.png"], "{sensor}/*.png", "found 1 sensor \\(l\\)"),
    (["l/1.png"], "*.png", "holds {sensor} exactly once"),
])
def test_bad_groupings_are_named(paths, pattern, needle):
    with pytest.raises(RigError, match=needle):
        frames_from_files(paths, "files", pattern)


def test_the_command_line_layouts_parse():
    assert parse_rig_layout("dual-fisheye") == ("dual-fisheye", None)
    assert parse_rig_layout("files:cam{sensor}/*.png") == ("files", "cam{sensor}/*.png")
    with pytest.raises(RigError, match="got 'files:'"):
        parse_rig_layout("files:")

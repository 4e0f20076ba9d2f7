"""Guided matching in the pair view: available only with a calibration, runs as a job, adds matches on
the calibrated epipolar curves as one undoable step, and does not add the same matches twice."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from app.commands_undo import push_edit
from core.cameras.registry import camera_from_dict
from core.geometry.transforms import Rigid3
from core.io.project import load_project, save_project
from core.viewfield.precalibration import ViewField
from tests.gui.editing_helpers import SAMPLE, open_window, sample_copy
from tests.gui.test_pair_editing import _half_size_sample

pytestmark = pytest.mark.gui

GROUND_TRUTH = json.loads((SAMPLE / "ground_truth.json").read_text())


def _true_camera(scale: float = 1.0):
    """The sample's true camera, for images scaled by ``scale`` (fisheye_asin, eq. 15:
    theta = asin(b r / a) / b, so r scales with a)."""
    d = GROUND_TRUTH["camera"]
    vf = d["view_field"]
    d = dict(d, params=dict(d["params"], a=d["params"]["a"] * scale),
             view_field=ViewField(((vf["center"][0] + 0.5) * scale - 0.5, (vf["center"][1] + 0.5) * scale - 0.5),
                                  (vf["semi_axes"][0] * scale, vf["semi_axes"][1] * scale),
                                  vf["angle_deg"]).to_dict())
    return camera_from_dict(d)


def _epipolar_angle_deg(camera, vf1, vf2, xy: np.ndarray) -> np.ndarray:
    """(N,) angle between the ray of each image-2 point and the epipolar plane of its image-1 point under
    the true relative pose (X2 = R X1 + t)."""
    from core.cameras.base import Camera

    R = np.array(GROUND_TRUTH["relative"]["R"])
    t = np.array(GROUND_TRUTH["relative"]["t"])
    rays1 = Camera(camera.model, camera.params, vf1).pixels_to_rays(xy[:, :2])
    rays2 = Camera(camera.model, camera.params, vf2).pixels_to_rays(xy[:, 2:])
    normals = np.cross(t, rays1 @ R.T)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.degrees(np.arcsin(np.abs(np.clip(np.einsum("ij,ij->i", normals, rays2), -1.0, 1.0))))


def test_guided_matching_needs_a_calibration(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    act = w.editing.pair_view.guided_action
    assert act in w.edit_menu.actions()  # beside Auto-match
    assert not act.isEnabled() and "no calibration" in act.toolTip() and "epipolar" in act.toolTip()
    push_edit(w.undo_stack, w.document, replace(w.project, calibration=_true_camera()), "calibration",
              "Calibrate")
    assert act.isEnabled() and "Not available" not in act.toolTip()
    w.undo_stack.undo()
    assert not act.isEnabled()


@pytest.mark.slow
def test_guided_matching_adds_matches_on_the_true_epipolar_curves_once(qtbot, tmp_path):
    folder = _half_size_sample(tmp_path / "half")
    save_project(replace(load_project(folder), calibration=_true_camera(0.5)), folder)
    w = open_window(qtbot, folder)
    pv, doc = w.editing.pair_view, w.document
    assert pv.guided_action.isEnabled()
    before = doc.project
    n = before.points.n_tracks
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        pv.guided_action.trigger()
        assert w.jobs.busy  # off the GUI thread
    added = doc.project.points.n_tracks - n
    assert added > 100
    assert w.undo_stack.undoText() == f"Guided matching: {added} points between view_0.jpg and view_1.jpg"
    assert str(added) in w.statusBar().currentMessage()
    ids, xy0, xy1 = doc.project.points.pair(0, 1)
    new = ids >= n
    assert new.sum() == added
    vf0, vf1 = (im.view_field for im in doc.project.images)
    angle = _epipolar_angle_deg(doc.project.calibration, vf0, vf1, np.hstack([xy0[new], xy1[new]]))
    # at half size one pixel is up to ~0.4 deg; guided matching keeps matches within 0.4 deg of the estimated
    # curves and the refinement moves them to ~0.1 px (0.04 deg); plain matching of this pair (STRONG_FEATURES,
    # no guidance) leaves 9 % of its matches beyond 0.4 deg of the true curves, median 0.06 deg
    assert np.median(angle) < 0.04 and np.mean(angle < 0.4) > 0.97
    # the sample's ground-truth tracks are already in the pair: none of them is added again
    _, gt0, gt1 = before.points.pair(0, 1)
    gt = np.hstack([gt0, gt1])
    d = np.abs(np.hstack([xy0[new], xy1[new]])[:, None] - gt[None]).max(axis=2)
    assert d.min() > 1.0
    # the same matching again finds only matches that are there already
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        pv.guided_action.trigger()
    assert doc.project.points.n_tracks - (n + added) < 0.05 * added
    while doc.project.points.n_tracks != n + added:
        w.undo_stack.undo()
    w.undo_stack.undo()
    assert doc.project.points.n_tracks == n
    np.testing.assert_array_equal(doc.project.points.obs, before.points.obs)
    assert w.editing.table.model().rowCount() == n


def _with_true_poses(project, rotation_error_deg: float = 0.0):
    """The project with a reconstruction holding the sample's true poses (image 0 the world frame), image 1's
    rotation optionally turned by ``rotation_error_deg`` about the vertical."""
    from core.geometry.rotations import so3_exp
    from core.scene.project import Reconstruction

    R = so3_exp(np.array([0.0, np.radians(rotation_error_deg), 0.0])) @ np.array(GROUND_TRUTH["relative"]["R"])
    t = np.array(GROUND_TRUTH["relative"]["t"])
    return replace(project, reconstruction=Reconstruction((Rigid3.identity(), Rigid3(R, t)), np.ones(2, bool)))


def test_the_reconstruction_gives_the_pose_of_a_pair_both_ways(tmp_path):
    from app.edits import reconstruction_pose

    project = load_project(sample_copy(tmp_path))
    assert reconstruction_pose(project, 0, 1) is None  # no reconstruction yet
    project = _with_true_poses(project)
    cam1_from_cam0 = reconstruction_pose(project, 0, 1)
    R, t = cam1_from_cam0.R, cam1_from_cam0.t
    np.testing.assert_allclose(R, GROUND_TRUTH["relative"]["R"], atol=1e-12)
    np.testing.assert_allclose(t, GROUND_TRUTH["relative"]["t"], atol=1e-12)
    cam0_from_cam1 = reconstruction_pose(project, 1, 0)
    np.testing.assert_allclose(cam0_from_cam1.R, R.T, atol=1e-12)
    np.testing.assert_allclose(cam0_from_cam1.t, -R.T @ t, atol=1e-12)
    rec = project.reconstruction
    one_place = replace(rec, cams_from_world=(rec.cams_from_world[0], Rigid3(R, np.zeros(3))))
    assert reconstruction_pose(replace(project, reconstruction=one_place), 0, 1) is None  # a rotation


@pytest.mark.slow
def test_guided_matching_follows_the_reconstructions_poses(tmp_path):
    """With the true poses the matches lie on the true curves; with image 1 turned by 10 deg they follow the
    wrong curves: the pose, not the pair's own first E, is what guides (measured: 1833 matches, 98 % within
    0.4 deg of the true curves; 10 deg off: 578, 25 %)."""
    from app.edits import guided_match, reconstruction_pose
    from core.jobs import NULL_REPORTER

    folder = _half_size_sample(tmp_path / "half")
    project = replace(load_project(folder), calibration=_true_camera(0.5))
    vf0, vf1 = (im.view_field for im in project.images)
    angles = []
    for error in (0.0, 10.0):
        posed = _with_true_poses(project, error)
        xy = guided_match(project.image_path(0), project.image_path(1), project.calibration, vf0, vf1,
                          reporter=NULL_REPORTER, pose=reconstruction_pose(posed, 0, 1))
        angles.append(_epipolar_angle_deg(project.calibration, vf0, vf1, xy))
    right, wrong = angles
    assert len(right) > 200 and np.median(right) < 0.04 and np.mean(right < 0.4) > 0.97
    assert np.mean(wrong < 0.4) < 0.5 and len(wrong) < 0.5 * len(right)


def test_the_guided_action_passes_the_reconstructions_pose(qtbot, tmp_path, monkeypatch):
    from app import edits

    folder = sample_copy(tmp_path)
    save_project(_with_true_poses(replace(load_project(folder), calibration=_true_camera())), folder)
    seen = {}

    def fake_guided_match(*args, reporter, pose=None):
        seen["pose"] = pose
        return np.zeros((0, 4))

    monkeypatch.setattr(edits, "guided_match", fake_guided_match)
    w = open_window(qtbot, folder)
    with qtbot.waitSignal(w.jobs.finished, timeout=10000):
        w.editing.pair_view.guided_action.trigger()
    cam1_from_cam0 = seen["pose"]
    np.testing.assert_allclose(cam1_from_cam0.R, GROUND_TRUTH["relative"]["R"], atol=1e-9)
    np.testing.assert_allclose(cam1_from_cam0.t, GROUND_TRUTH["relative"]["t"], atol=1e-9)
    assert "reconstruction" in w.editing.pair_view.guided_action.toolTip()

"""The View field tab of a rig project (app/actions_edit.py): the lens chooser of the editor shows the rig's lenses,
an edit of a lens changes that lens of the project's rig (in its region's pixels, undoable), and Detect
automatically finds every lens's view field in its half of the frame, not one ellipse over the whole frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.main_window import SAMPLES_DIR
from core.io.project import load_project, save_project
from tests.gui.editing_helpers import open_window

pytestmark = pytest.mark.gui

SAMPLE = SAMPLES_DIR / "stereo_rig_room"


@pytest.fixture
def window(qtbot, tmp_path):
    folder = tmp_path / "rig"
    save_project(load_project(SAMPLE), folder)
    w = open_window(qtbot, folder)
    w.editing.tabs.setCurrentWidget(w.editing.viewfield_editor)
    return w


def test_the_lens_chooser_edits_the_rigs_lens(qtbot, window):
    w, vfe = window, window.editing.viewfield_editor
    assert vfe.lens_row.isVisible()
    assert [vfe.lens_box.itemText(k) for k in range(vfe.lens_box.count())] == ["left", "right"]
    w.editing.detect_view_field()                     # Edit > Detect automatically, on the rig's first frame
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=60_000)
    truth = json.loads((SAMPLE / "ground_truth.json").read_text())["sensors"]
    for sensor, true in zip(w.project.rig.sensors, truth):     # each lens found in its own region's pixels
        np.testing.assert_allclose(sensor.view_field.center, true["camera"]["view_field"]["center"], atol=2.0)
        assert sensor.view_field.r_max == pytest.approx(true["camera"]["view_field"]["semi_axes"][0], abs=2.0)
    assert all(im.view_field is None for im in w.project.images)  # no ellipse over the whole frame
    detected = w.project.rig.sensors[1].view_field
    vfe.lens_box.setCurrentIndex(1)                   # the user picks the right lens and types a larger radius
    assert vfe.fields["cx"].value() == pytest.approx(detected.center[0] + 480, abs=0.01)   # frame pixels
    vfe.fields["r_max"].setValue(detected.r_max + 5.0)
    vfe.fields["r_max"].editingFinished.emit()
    right = w.project.rig.sensors[1].view_field
    assert right.r_max == pytest.approx(detected.r_max + 5.0, abs=0.01)
    np.testing.assert_allclose(right.center, detected.center, atol=0.01)   # region pixels, as the rig keeps them
    assert w.project.rig.sensors[0].view_field.r_max != pytest.approx(right.r_max, abs=0.01)
    assert w.undo_stack.undoText() == "Change the view field of lens right"
    w.undo_stack.undo()
    assert w.project.rig.sensors[1].view_field.r_max == pytest.approx(detected.r_max, abs=1e-9)
    w.undo_stack.undo()
    assert [s.view_field for s in w.project.rig.sensors] == [None, None]


def test_one_file_per_lens_edits_that_lens(qtbot, tmp_path):
    import cv2

    from app.actions_file import create_project
    from core.viewfield.precalibration import ViewField

    src = tmp_path / "src"
    src.mkdir()
    rng = np.random.default_rng(0)
    files = []
    for name in ("camL_0.png", "camR_0.png", "camL_1.png", "camR_1.png", "camL_2.png", "camR_2.png"):
        cv2.imwrite(str(src / name), rng.integers(0, 255, (150, 200, 3), dtype=np.uint8))
        files.append(src / name)
    project = create_project(tmp_path / "lenses", files, "files", "cam{sensor}_*.png")
    w = open_window(qtbot, project.folder)
    row = [im.path for im in w.project.images].index("images/camR_1.png")
    w.thumbnails.setCurrentRow(row)
    w.editing.tabs.setCurrentWidget(w.editing.viewfield_editor)
    circle = ViewField.circle(101.0, 74.0, 70.0)
    w.editing.viewfield_editor.view_field_edited.emit(circle)      # the user's edit of this file's ellipse
    assert w.project.rig.sensors[1].view_field is circle            # lens R, what its rig calibration takes
    assert w.project.rig.sensors[0].view_field is None and all(im.view_field is None for im in w.project.images)
    w.thumbnails.setCurrentRow([im.path for im in w.project.images].index("images/camR_0.png"))
    assert w.editing.viewfield_editor.view.view_field is circle     # every file of lens R shows it
    w.undo_stack.undo()
    assert w.project.rig.sensors[1].view_field is None

"""Defects a new user met on a first day with the app on real fish-eye and catadioptric images (the trial of
fisheye190, ocamcalib_fisheye2 and the Kaidan mirror), each reproduced on a small synthetic input (offscreen)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from dataclasses import replace

from core.io.project import load_project, save_project
from tests.gui.editing_helpers import open_window
from tests.gui.test_pair_editing import _half_size_sample

pytestmark = pytest.mark.gui


def _textured_border_project(folder):
    """The room sample at half size with no view fields and no matches yet (a new project) and the same dim texture outside the
    lens's circle in both images, as a lens housing or a dark ring shows in every image of a real camera.
    Returns (folder, the true view field)."""
    _half_size_sample(folder)
    project = load_project(folder)
    truth = project.images[0].view_field
    w, h = project.images[0].size
    yy, xx = np.mgrid[0:h, 0:w]
    outside = ~truth.contains(np.stack([xx.ravel(), yy.ravel()], 1)).reshape(h, w)
    texture = np.zeros((h, w), np.uint8)
    rng = np.random.default_rng(0)
    for _ in range(300):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(texture, centre, int(rng.integers(2, 6)), int(rng.integers(25, 60)), -1)
    for k in range(2):
        img = cv2.imread(str(project.image_path(k)))
        img[outside] = texture[outside][:, None]
        cv2.imwrite(str(project.image_path(k)), img)
    save_project(replace(project, images=tuple(replace(im, view_field=None) for im in project.images),
                         points=type(project.points)(np.zeros((0, 4)))), folder)
    return folder, truth


def test_auto_match_before_any_view_field_matches_only_inside_the_lens_circle(qtbot, tmp_path):
    """On a new project of real fish-eye images, Auto-match before "Detect automatically" matched the whole frame:
    the static texture outside the circle (the same in every image) gave matches in the dark border. Now the
    missing view fields are detected for the matching and kept, in the same undoable step."""
    folder, truth = _textured_border_project(tmp_path / "border")
    w = open_window(qtbot, folder)
    pv, doc = w.editing.pair_view, w.document
    w.editing.tabs.setCurrentWidget(pv)
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        pv.automatch_action.trigger()
    ids, xy0, xy1 = doc.project.points.pair(0, 1)
    assert len(ids) > 100
    margin = replace(truth, semi_axes=(truth.semi_axes[0] + 2, truth.semi_axes[1] + 2))
    assert margin.contains(xy0).all() and margin.contains(xy1).all()     # none in the border's texture
    for im in doc.project.images:                                        # the fields shown in the View field tab
        assert im.view_field is not None
        assert np.hypot(*np.subtract(im.view_field.center, truth.center)) < 2.0
        assert abs(im.view_field.semi_axes[0] - truth.semi_axes[0]) < 2.0
    assert "view field detected for images 0 and 1" in w.statusBar().currentMessage()
    w.undo_stack.undo()                                                  # one step: matches and fields
    assert len(doc.project.points) == 0
    assert all(im.view_field is None for im in doc.project.images)

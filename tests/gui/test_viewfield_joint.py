"""The view-field editor over all images of one lens (issue #16): the brightness envelope and the edge frequency
shown instead of the image, the joint ellipse beside the image's own, the image whose own fit disagrees flagged,
and "Use the joint ellipse" for one image or the whole lens, each one Undo.

The lens is four rendered disks (a bright textured disk of radius 100 px about (160, 140) on a dark surround);
the fourth is rendered 18 px right and 12 px up, so its own fit is 21.6 px off the lens's and must be flagged."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.viewfield.joint import lens_envelopes
from tests.gui.editing_helpers import open_window

pytestmark = pytest.mark.gui

CENTRE, RADIUS, MOVED = (160.0, 140.0), 100.0, (18.0, -12.0)


def _disk(seed: int, centre, size=(320, 280)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    scene = cv2.GaussianBlur(rng.uniform(60, 230, (h, w)).astype(np.float32), (0, 0), 3)
    inside = np.hypot(xx - centre[0], yy - centre[1]) <= RADIUS
    return np.clip(np.where(inside, scene, 8.0) + rng.normal(0, 2, (h, w)), 0, 255).astype(np.uint8)


@pytest.fixture
def lens(qtbot, tmp_path):
    """A new project of the four disks, the view-field editor on show at image 0; (window, grey images)."""
    moved = (CENTRE[0] + MOVED[0], CENTRE[1] + MOVED[1])
    images = [_disk(k, CENTRE) for k in range(3)] + [_disk(3, moved)]
    src = []
    for k, img in enumerate(images):
        src.append(tmp_path / f"disk_{k}.png")
        cv2.imwrite(str(src[-1]), img)
    w = open_window(qtbot)
    assert w.file_features.new_project(tmp_path / "lens", src)
    w.editing.tabs.setCurrentWidget(w.editing.viewfield_editor)
    w.thumbnails.setCurrentRow(0)
    return w, images


def _shown(editor) -> np.ndarray:
    """The full-resolution grey levels the editor's view shows (H, W) uint8."""
    from PySide6.QtGui import QImage

    img = editor.view.image.convertToFormat(QImage.Format.Format_Grayscale8)
    h, w, stride = img.height(), img.width(), img.bytesPerLine()
    return np.frombuffer(img.constBits(), np.uint8, count=h * stride).reshape(h, stride)[:, :w].copy()


def _show_envelope(qtbot, w):
    editor = w.editing.viewfield_editor
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        editor.underlay_actions["envelope"].trigger()
    return editor


def test_the_envelope_toggle_shows_the_lens_envelope_and_flags_the_moved_disk(qtbot, lens):
    w, images = lens
    editor = _show_envelope(qtbot, w)
    envelope, edge_frequency = lens_envelopes(images)
    # the pixels shown are the envelope of the four images (to the grey level), not image 0
    assert np.max(np.abs(_shown(editor).astype(int) - np.rint(envelope * 255).astype(int))) <= 1
    assert np.mean(np.abs(_shown(editor).astype(int) - images[0].astype(int))) > 10
    editor.underlay_actions["edge frequency"].trigger()       # the second choice: from the cache, no job
    assert not w.jobs.busy
    assert np.max(np.abs(_shown(editor).astype(int) - np.rint(edge_frequency * 255).astype(int))) <= 1
    editor.underlay_actions["edge frequency"].trigger()       # again: the image
    assert editor.underlay == "image" and np.array_equal(_shown(editor), images[0])
    # the joint ellipse is the rendered disk's, drawn beside the image's own; the moved disk alone is flagged
    joint = editor.view.joint_view_field
    np.testing.assert_allclose(joint.center, CENTRE, atol=0.5)
    assert joint.r_max == pytest.approx(RADIUS, abs=0.5)
    flagged = editor.disagreeing()
    assert [a.name.split("/")[-1] for a in flagged] == ["disk_3.png"]
    assert flagged[0].centre_offset_px == pytest.approx(math.hypot(*MOVED), abs=1.0)
    text = editor.lens_info.text()
    assert "disk_3.png" in text and "disk_0.png" not in text and "σ" in text, text


def test_use_the_joint_ellipse_here_and_for_the_lens_each_one_undo(qtbot, lens):
    w, _ = lens
    w.thumbnails.setCurrentRow(3)
    editor = _show_envelope(qtbot, w)
    assert editor.use_joint_action.isEnabled()
    before = [im.view_field for im in w.project.images]
    depth = w.undo_stack.count()
    editor.use_joint_action.trigger()
    joint = editor.view.joint_view_field
    assert w.project.images[3].view_field == joint and w.undo_stack.count() == depth + 1
    np.testing.assert_allclose(editor.view.view_field.center, CENTRE, atol=0.5)   # the handles moved with it
    w.undo_stack.undo()
    assert [im.view_field for im in w.project.images] == before
    editor.use_joint_all_action.trigger()
    assert all(im.view_field == joint for im in w.project.images) and w.undo_stack.count() == depth + 1
    w.undo_stack.undo()
    assert [im.view_field for im in w.project.images] == before


def test_cancelling_the_envelope_job_goes_back_to_the_image_and_says_so(qtbot, lens):
    w, images = lens
    editor = w.editing.viewfield_editor
    with qtbot.waitSignal(w.jobs.cancelled, timeout=60000):
        editor.underlay_actions["envelope"].trigger()
        assert w.jobs.busy                       # computed in the background: the event loop goes on
        w.jobs.cancel()
    assert editor.underlay == "image" and not editor.underlay_actions["envelope"].isChecked()
    assert "cancelled" in editor.lens_info.text() and np.array_equal(_shown(editor), images[0])


def test_an_envelope_without_a_joint_ellipse_says_why_and_offers_nothing_to_use(qtbot, tmp_path):
    """A lens whose images show no boundary: the envelope is shown, the reason given, no joint ellipse to use."""
    from widgets.viewfield_editor import ViewFieldEditor

    path = tmp_path / "flat.png"
    cv2.imwrite(str(path), np.full((60, 80), 90, np.uint8))
    editor = ViewFieldEditor()
    qtbot.addWidget(editor)
    editor.set_image(path)
    with qtbot.waitSignal(editor.envelope_requested):
        editor.underlay_actions["envelope"].trigger()
    envelope = np.linspace(0.0, 1.0, 60 * 80, dtype=np.float32).reshape(60, 80)
    editor.set_lens_envelope(envelope, np.zeros_like(envelope), None, (), "flat.png", "no boundary in view")
    assert np.max(np.abs(_shown(editor).astype(int) - np.rint(envelope * 255).astype(int))) <= 1
    assert "no boundary in view" in editor.lens_info.text() and editor.view.joint_view_field is None
    assert not editor.use_joint_action.isEnabled() and not editor.use_joint_all_action.isEnabled()
    with pytest.raises(ValueError, match="one size"):
        editor.set_lens_envelope(envelope, envelope[:10], None)

"""The view-field editor on a rig frame (widgets/viewfield_editor.py): the lenses' ellipses shown in the frame's
pixels, the chosen lens edited by its handles and fields, each edit reported once in that lens's region pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.synthetic.rig_render import rendered_rig
from tests.gui.editing_helpers import drag
from widgets.viewfield_editor import ViewFieldEditor, handle_positions

pytestmark = pytest.mark.gui


@pytest.fixture
def editor(qtbot, tmp_path):
    rendered = rendered_rig("stereo", 1)
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), rendered.frames[0])
    widget = ViewFieldEditor()
    qtbot.addWidget(widget)
    widget.resize(1100, 500)
    widget.show()
    assert widget.set_image(path)
    widget.set_rig(rendered.rig)
    qtbot.wait(20)
    return widget, rendered.rig


def test_the_chosen_lens_is_edited_in_its_region_pixels(qtbot, editor):
    widget, rig = editor
    left, right = rig.sensors
    assert widget.lens_row.isVisible() and [widget.lens_box.itemText(k) for k in range(2)] == ["left", "right"]
    widget.lens_box.setCurrentIndex(1)                       # the user picks the right lens
    shown = widget.view.view_field
    np.testing.assert_allclose(shown.center, np.add(right.view_field.center, (right.region[0], 0)))
    assert widget.fields["cx"].value() == pytest.approx(right.view_field.center[0] + 320, abs=0.01)
    (other,) = widget.view.other_view_fields                  # the left lens, drawn dashed
    np.testing.assert_allclose(other.center, left.view_field.center)
    edits, plain = [], []
    widget.sensor_view_field_edited.connect(lambda k, vf: edits.append((k, vf)))
    widget.view_field_edited.connect(plain.append)
    start = handle_positions(shown)["centre"]
    end = drag(qtbot, widget.view, start, start + [12.0, -8.0], steps=6)
    assert len(edits) == 1 and not plain
    k, vf = edits[0]
    tol = 1.5 / widget.view.zoom
    assert k == 1 and vf.semi_axes == right.view_field.semi_axes
    np.testing.assert_allclose(vf.center, np.asarray(right.view_field.center) + (end - start), atol=tol)
    widget.fields["r_max"].setValue(right.view_field.r_max + 5.0)
    widget.fields["r_max"].editingFinished.emit()
    assert len(edits) == 2 and edits[1][0] == 1
    assert edits[1][1].r_max == pytest.approx(right.view_field.r_max + 5.0, abs=0.01)
    assert edits[1][1].center[0] < 320                        # region pixels, not the frame's


def test_a_single_image_leaves_the_rig(qtbot, editor):
    widget, rig = editor
    widget.set_view_field(rig.sensors[0].view_field)
    assert widget.rig is None and not widget.lens_row.isVisible() and widget.view.other_view_fields == ()
    edits = []
    widget.view_field_edited.connect(edits.append)
    start = handle_positions(rig.sensors[0].view_field)["centre"]
    drag(qtbot, widget.view, start, start + [5.0, 5.0])
    assert len(edits) == 1

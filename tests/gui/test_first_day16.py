"""Defects a new user met on the first day with the app (session 16: a new project of ocamcalib_fisheye2's 15
images and the fisheye190 sample, in a 1600x1000 window), each reproduced on a small input."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt

from tests.gui.editing_helpers import open_window
from tests.gui.test_viewfield_joint import _show_envelope, lens  # noqa: F401  (the four disks of one lens)

pytestmark = pytest.mark.gui


def _ticked(wt, k: int) -> bool:
    return "✔" in wt.panel.step_list.item(k).text()


def test_an_undone_step_no_longer_shows_as_done(qtbot, tmp_path):
    """Steps 1-11 run, then Edit > Undo five times: the 3D pane showed 0 points (the reconstruction undone) while
    the rows 7-11 kept their ticks and the result panel its "good" results. An undone step's row is not ticked
    and its panel says it was undone; Redo brings the result back as it was."""
    from tests.gui.test_pair_editing import _half_size_sample

    folder = tmp_path / "room"
    _half_size_sample(folder)
    w = open_window(qtbot, folder)
    wt, panel = w.walkthrough, w.walkthrough.panel
    tri = wt.walk.index("triangulation")
    wt.run_to(tri)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=300000)
    assert _ticked(wt, tri) and w.document.project.reconstruction is not None
    panel.step_list.setCurrentRow(tri)
    w.undo_stack.undo()                                       # "Walkthrough: Triangulation"
    assert w.document.project.reconstruction is None
    assert not _ticked(wt, tri) and wt.statuses()[tri] == "not run"
    assert "undone" in panel.details.text() and "Redo" in panel.details.text()
    assert all(_ticked(wt, k) for k in range(tri))            # the earlier steps still hold their results
    w.undo_stack.redo()
    assert _ticked(wt, tri) and wt.walk.fresh(tri) and "undone" not in panel.details.text()
    for _ in range(3):                                        # triangulation, two-parameter, one-parameter nonlinear
        w.undo_stack.undo()
    assert [_ticked(wt, k) for k in range(tri - 2, tri + 1)] == [False] * 3
    assert all(_ticked(wt, k) for k in range(tri - 2))
    assert "Undone" in panel.progress_label.text()


def _numbered_from_one(folder):
    """The six-image walk sample with its files named as a camera names them, from 1 (Fisheye2_1.jpg ...), so
    that a 0-based index shown to the user differs from the file's number."""
    import shutil
    from dataclasses import replace

    from core.io.project import load_project, save_project
    from tests.gui.walk_sample import WALK_DIR

    src = load_project(WALK_DIR)
    (folder / "images").mkdir(parents=True)
    images = []
    for k, im in enumerate(src.images):
        name = f"images/Fisheye2_{k + 1}.jpg"
        shutil.copy(src.image_path(k), folder / name)
        images.append(replace(im, path=name))
    save_project(replace(src, images=tuple(images), folder=folder), folder)
    return folder


def _walk_without_view_fields(folder, keep: tuple[int, ...] = ()):
    """The walk sample numbered from one in ``folder`` with the view field of every image but ``keep`` taken out of
    its project.json: (folder, the project.json's image entries as they were)."""
    import json

    folder = _numbered_from_one(folder)
    doc = json.loads((folder / "project.json").read_text())
    before = [dict(im) for im in doc["images"]]
    for k, im in enumerate(doc["images"]):
        if k not in keep:
            im["view_field"] = None
    (folder / "project.json").write_text(json.dumps(doc))
    return folder, before


def _run_view_field_row(qtbot, folder):
    """The window on ``folder``, its walkthrough on pair (2, 3) after the View field row ran: (window, walkthrough)."""
    w = open_window(qtbot, folder)
    wt = w.walkthrough
    w.editing.pair_view.set_pair(2, 3)
    wt.run_to(wt.walk.index("view_field"))
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=120000)
    assert wt.statuses()[0] == "done"
    return w, wt


def test_images_are_named_by_their_files_not_by_0_based_indices(qtbot, tmp_path):
    """The pair Fisheye2_8.jpg / Fisheye2_15.jpg read "images 7–14" in the walkthrough, "x 7" in the table and
    "image 7" in the step texts and the undo texts: 0-based indices of files numbered from 1."""
    w = open_window(qtbot, _numbered_from_one(tmp_path / "walk"))
    wt, pv = w.walkthrough, w.editing.pair_view
    pv.set_pair(2, 3)
    label = wt.panel.pair_label.text()
    assert "Fisheye2_3.jpg" in label and "Fisheye2_4.jpg" in label and "2" not in label.replace("Fisheye2_", "")
    header = [w.editing.table.model().headerData(c, Qt.Orientation.Horizontal) for c in range(5)]
    assert header[1:5] == ["x Fisheye2_3", "y Fisheye2_3", "x Fisheye2_4", "y Fisheye2_4"]
    wt.run_to(wt.walk.index("view_field"))             # takes the project's view fields: no detection
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=120000)
    wt.panel.step_list.setCurrentRow(0)
    text = wt.panel.details.text()
    assert "Fisheye2_3.jpg: centre" in text and "Fisheye2_4.jpg: centre" in text
    assert "image 2" not in text and "image 3" not in text
    w.thumbnails.setCurrentRow(2)
    w.editing.set_view_field(w.document.project.images[2].view_field)
    assert w.undo_stack.undoText() == "Change the view field of Fisheye2_3.jpg"


def test_the_walkthrough_starts_on_the_pair_with_most_matches_and_says_why(qtbot, tmp_path):
    """Every project opened on images 0-1, without a word of why or how to choose. The walk sample's images 2 and 3
    share the most tracks (counted here from the tracks themselves): it opens on them, and says so."""
    import numpy as np

    from core.io.project import load_project
    from tests.gui.walk_sample import WALK_DIR

    project = load_project(WALK_DIR)
    seen = [set(project.points.track_column[project.points.image_column == k].tolist())
            for k in range(len(project.images))]
    shared = {(i, j): len(seen[i] & seen[j]) for i in range(len(seen)) for j in range(i + 1, len(seen))}
    best = max(shared, key=shared.get)
    assert best != (0, 1)
    w = open_window(qtbot, _numbered_from_one(tmp_path / "walk"))
    wt = w.walkthrough
    assert w.editing.pair_view.pair == best
    hint = wt.panel.pair_hint.text()
    assert wt.panel.pair_hint.isVisible() and "most matches" in hint and str(shared[best]) in hint, hint
    assert "Pair tab" in hint
    w.editing.pair_view.set_pair(0, 1)                 # the user's choice: no longer "the most matches"
    assert "most matches" not in wt.panel.pair_hint.text()


def test_the_advice_names_the_walkthroughs_step_not_the_command_line(qtbot, tmp_path):
    """The rows and the advice read "omnisfm reconstruct" (a command a user of the app does not run): "more images
    (omnisfm reconstruct) ... determine it". They name the walkthrough's own multi-view row."""
    from dataclasses import replace

    from core.io.project import load_project, save_project
    from core.scene.project import StepResult
    from tests.gui.editing_helpers import sample_copy

    folder = sample_copy(tmp_path)
    advice = "from r = 57 px on θ may be off by more: more images (omnisfm reconstruct) or matches nearer the rim"
    saved = StepResult(key="influence", title="Influence check", message="6 matches dropped", warnings=(advice,),
                       pair=(0, 1))
    save_project(replace(load_project(folder), walkthrough=(saved,), walkthrough_camera="fisheye"), folder)
    w = open_window(qtbot, folder)
    wt = w.walkthrough
    rows = [wt.panel.step_list.item(k).text() for k in range(wt.panel.step_list.count())]
    assert not any("omnisfm" in r for r in rows), rows
    multi = wt.walk.index("multi_view")
    wt.panel.step_list.setCurrentRow(wt.walk.index("influence"))
    text = wt.panel.details.text()
    assert "omnisfm" not in text and f"step {multi + 1}, Multi-view" in text, text
    assert "Multi-view" in rows[multi] and rows[multi].startswith(f"{multi + 1}.")


def test_the_view_field_step_uses_the_lenss_joint_view_field_as_the_multi_view_step(qtbot, tmp_path):
    """The walkthrough's View field row detected the view fields of its pair alone, where the command line's
    multi-view run (and the View field tab's Detect) use the joint view field of all the lens's images: two
    programs. The row now detects over the lens, sets the field for every image of it, and says so."""
    import numpy as np

    from core.io.images import read_image
    from core.io.project import load_project
    from core.jobs import NullReporter
    from core.pipeline.multi_view.sequence_project import _view_fields    # the command line's detection

    folder, _ = _walk_without_view_fields(tmp_path / "walk")
    project = load_project(folder)
    cli, _, _ = _view_fields(project, [read_image(project.image_path(k)) for k in range(len(project.images))],
                             NullReporter())
    w, wt = _run_view_field_row(qtbot, folder)
    images = w.document.project.images
    assert all(im.view_field is not None for im in images)          # every image of the lens, one Undo
    for im, vf in zip(images, cli):
        assert np.hypot(*np.subtract(im.view_field.center, vf.center)) < 0.5
        assert np.allclose(im.view_field.semi_axes, vf.semi_axes, atol=0.5)
    wt.panel.step_list.setCurrentRow(0)
    assert "over the lens's 6 images" in wt.panel.details.text()
    w.undo_stack.undo()
    assert all(im.view_field is None for im in w.document.project.images)


def test_the_view_field_row_says_which_image_had_its_field_and_which_got_the_lenss(qtbot, tmp_path):
    """With one image of the pair lacking a view field, the View field row said "detected over the lens" for both
    images, also for the one whose field the project had (and the step kept). Each image says where its field
    came from, and the kept one is the project's."""
    from core.viewfield.precalibration import ViewField

    folder, before = _walk_without_view_fields(tmp_path / "walk", keep=(2,))
    kept = before[2]["view_field"]
    w, wt = _run_view_field_row(qtbot, folder)
    wt.panel.step_list.setCurrentRow(0)
    text = wt.panel.details.text()
    rows = {name: next((line for line in text.split("<br>") if f"{name}: centre" in line), text)
            for name in ("Fisheye2_3.jpg", "Fisheye2_4.jpg")}
    assert "from the project" in rows["Fisheye2_3.jpg"] and "over the lens" not in rows["Fisheye2_3.jpg"], rows
    assert "detected over the lens's 6 images" in rows["Fisheye2_4.jpg"], rows
    assert w.document.project.images[2].view_field == ViewField.from_dict(kept)    # the project's, not re-detected


def test_the_camera_family_status_says_what_it_means_without_jargon(qtbot, tmp_path):
    """Opening a project of unknown family said "Camera family fisheye (fisheye, confidence 0.80): no central blob:
    the centre is not dark: its brightness envelope is 1.02 of the image's (a central blob is below 0.60)". It
    says what the images show, what that means for the camera and where to change it."""
    from dataclasses import replace

    from core.io.project import load_project, save_project
    from tests.gui.test_pair_editing import _half_size_sample

    folder = tmp_path / "room"
    _half_size_sample(folder)
    save_project(replace(load_project(folder), camera_type="auto"), folder)
    w = open_window(qtbot)
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        assert w.open_project(folder)
    qtbot.waitUntil(lambda: "fish" in w.statusBar().currentMessage(), timeout=10000)
    message = w.statusBar().currentMessage()
    assert "reflection" in message and "Camera box" in message, message
    assert not any(word in message for word in ("blob", "envelope", "(fisheye,")), message


def test_the_thumbnails_follow_the_pair_shown(qtbot, tmp_path):
    """The pair view on images 8 and 15 while the thumbnails still highlighted image 1: the first image of the pair
    is the current thumbnail and both of the pair's are framed (counted in the pixels the list shows)."""
    from PySide6.QtGui import QImage

    from app.actions_edit import PAIR_FRAME_COLOR

    w = open_window(qtbot, _numbered_from_one(tmp_path / "walk"))
    thumbs = w.thumbnails
    w.editing.pair_view.set_pair(1, 0)
    assert thumbs.currentRow() == 1 and thumbs.currentItem().text() == "Fisheye2_2.jpg"
    thumbs.viewport().repaint()
    shown = thumbs.viewport().grab().toImage().convertToFormat(QImage.Format.Format_RGB32)

    def framed(k: int) -> int:
        rect = thumbs.visualItemRect(thumbs.item(k))
        return sum(shown.pixel(x, y) == PAIR_FRAME_COLOR.rgb() for x in range(rect.left(), rect.right())
                   for y in range(rect.top(), rect.bottom()))

    assert framed(0) > 100 and framed(1) > 100 and framed(2) == 0


def test_the_use_joint_buttons_are_offered_only_when_they_change_something(qtbot, lens):
    """"Use the joint ellipse here" and "Use it for all of the lens" stayed enabled after they had been used (or
    with nothing to use), and pressing them again pushed one more undo step that changed nothing."""
    w, _ = lens
    w.thumbnails.setCurrentRow(3)
    editor = w.editing.viewfield_editor
    assert not editor.use_joint_action.isEnabled() and not editor.use_joint_all_action.isEnabled()
    editor = _show_envelope(qtbot, w)
    assert editor.use_joint_action.isEnabled() and editor.use_joint_all_action.isEnabled()
    editor.use_joint_all_action.trigger()
    assert not editor.use_joint_action.isEnabled() and not editor.use_joint_all_action.isEnabled()
    assert "already" in editor.use_joint_all_action.toolTip()
    w.undo_stack.undo()
    assert editor.use_joint_action.isEnabled() and editor.use_joint_all_action.isEnabled()


def test_the_joint_ellipses_label_stays_whole_inside_a_narrow_view(qtbot):
    """In the 1600 px window the view-field editor's label "joint (all images of th" ran out of its view. The label
    is inside the view, whole, or the short "joint" when the view is narrower than it."""
    import numpy as np

    from core.viewfield.precalibration import ViewField
    from widgets.viewfield_editor import JOINT_LABEL, ViewFieldEditor

    envelope = np.zeros((480, 768), np.float32)
    for width in (560, 360):                       # the editor as wide as the 1600 px window's, and narrower
        editor = ViewFieldEditor()
        qtbot.addWidget(editor)
        editor.resize(width, 700)
        editor.show()
        qtbot.waitExposed(editor)
        editor.set_lens_envelope(envelope, envelope, ViewField.circle(385.4, 240.9, 285.3), (), "a.jpg")
        text, rect = editor.view.joint_label()
        viewport = editor.view.viewport().rect()
        assert viewport.contains(rect.toAlignedRect()), (width, rect, viewport)
        metrics = editor.view.viewport().fontMetrics()
        assert text == JOINT_LABEL or metrics.horizontalAdvance(JOINT_LABEL) > viewport.width() - 8
        assert rect.width() >= metrics.horizontalAdvance(text)


@pytest.mark.vtk
def test_the_view_field_editors_image_gets_room_in_a_1600_px_window(qtbot, tmp_path):
    """1600 x 1000, the wide layout (3D pane as a column): the editor's image was 265 px wide, the 3D pane and the
    images sharing the width alike beside the editor's 230 px of fields. The 3D pane gets what its toolbars need,
    the images the rest."""
    from tests.gui.test_layout_resize import hidden_items

    from app.document import Document
    from app.main_window import MainWindow
    from core.io.project import load_project
    from tests.gui.editing_helpers import sample_copy

    w = MainWindow(Document(load_project(sample_copy(tmp_path))), show_3d=True, layout="wide")
    qtbot.addWidget(w, before_close_func=lambda win: win.undo_stack.setClean())
    w.resize(1600, 1000)
    w.show()
    qtbot.waitExposed(w)
    editor = w.editing.viewfield_editor
    w.editing.tabs.setCurrentWidget(editor)
    qtbot.waitUntil(lambda: editor.view.width() > 320, timeout=10000)
    assert not hidden_items(w.scene_view.toolbar) and not hidden_items(w.scene_view.filter_bar)


def test_showing_the_view_tab_does_not_widen_the_image_tabs_for_good(qtbot, tmp_path):
    """After one look at the View tab the image tabs could not be narrower than 768 px: its status line ("view_0.jpg:
    perspective 1024 × 768, field of view 90.0°, yaw 0.0°, ...") did not wrap, so in the 1600 px window the 3D pane
    shrank from 410 to 320 px and the dock's rows wrapped, also after switching back to the Pair tab."""
    from tests.gui.test_view_tab import calibrated_copy, open_view_tab, wait_rendered

    w, features, tab = open_view_tab(qtbot, calibrated_copy(tmp_path))
    tab.status.clear()
    narrowest = tab.minimumSizeHint().width()          # what the rows of fields above the view need
    wait_rendered(qtbot, features)
    assert "perspective" in tab.status.text()
    # the status line needs no more width than the rows of fields: the tab is as narrow as before it was shown
    assert tab.status.minimumSizeHint().width() <= narrowest, (narrowest, tab.status.minimumSizeHint().width())


def test_the_table_shows_long_file_names_in_its_column_titles_whole(qtbot):
    """A new project of ocamcalib_fisheye190 (files Fisheye190deg1.jpg ...): the correspondence table's coordinate
    columns read "isheye190de", their titles "x Fisheye190deg1" cut to the width of a number. Each coordinate
    column is at least as wide as its title."""
    import numpy as np

    from widgets.correspondence_table import CorrespondenceTable

    table = CorrespondenceTable()
    qtbot.addWidget(table)
    xy = np.array([[490.41, 465.32], [480.84, 269.53]])
    table.set_rows([0, 1], xy, xy + 1.0, None, np.zeros(2), names=("Fisheye190deg1", "Fisheye190deg2"))
    bar = table.horizontalHeader()
    for c in range(1, 5):
        title = table.model().headerData(c, Qt.Orientation.Horizontal)
        assert "Fisheye190deg" in title
        assert bar.sectionSize(c) >= bar.fontMetrics().horizontalAdvance(title) + 12, (title, bar.sectionSize(c))

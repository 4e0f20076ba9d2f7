"""Bad input in the desktop app, driven as a user would (issue 8): every problem shows a dialog or a
status message naming the file or value, nothing crashes, nothing is lost (the document stays modified,
the undo history survives), and nothing outside the project is trusted.

Modal dialogs are patched: QMessageBox.question is answered by tests/gui/conftest.py (Discard) unless a
test answers itself; QMessageBox.critical / warning record their text and answer No."""

from __future__ import annotations

import html

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QFileDialog, QMessageBox

from app import edits
from app.commands_undo import push_edit
from core.io import atomic
from core.io.project import load_project, missing_images, save_project
from core.scene.tracks import Tracks
from tests.core.project_samples import full_project, test_model  # noqa: F401
from tests.gui.editing_helpers import SAMPLE, open_window
from tests.reliability.faults import full_disk, temporaries

pytestmark = pytest.mark.gui


@pytest.fixture
def dialogs(monkeypatch):
    """(kind, title, text) of every critical/warning box; they answer No (no Save As)."""
    shown = []

    def record(kind):
        def box(parent, title, text, *args, **kwargs):
            shown.append((kind, title, text))
            return QMessageBox.StandardButton.No
        return staticmethod(box)

    monkeypatch.setattr(QMessageBox, "critical", record("critical"))
    monkeypatch.setattr(QMessageBox, "warning", record("warning"))
    return shown


def answer_question(monkeypatch, button):
    asked = []

    def question(parent, title, text, *args, **kwargs):
        asked.append(text)
        return button
    monkeypatch.setattr(QMessageBox, "question", staticmethod(question))
    return asked


@pytest.fixture
def project(tmp_path, test_model):  # noqa: F811
    folder = tmp_path / "room"
    save_project(full_project(folder))
    return folder


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def edit(w):
    """One undoable edit: delete point track 0."""
    push_edit(w.undo_stack, w.document, edits.delete_point_tracks(w.project, [0]), "points", "Delete track 0")


# ---- opening -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("change, words", [
    (lambda d: json.dumps(dict(d, format_version=8)), ["project.json", "format_version", "8", "newer"]),
    (lambda d: json.dumps(d)[:-30], ["project.json", "not valid JSON"]),
    (lambda d: json.dumps(dict(d, images=[dict(d["images"][0], size=[0, 4])])), ["images[0].size", "[0, 4]"]),
    (lambda d: json.dumps(dict(d, images=[dict(d["images"][0], path="/etc/passwd")])),
     ["images[0].path", "/etc/passwd"]),
])
def test_opening_a_malformed_or_future_project(qtbot, project, tmp_path, dialogs, change, words):
    other = tmp_path / "other"
    save_project(full_project(other))
    w = open_window(qtbot, other)
    doc = json.loads((project / "project.json").read_text())
    (project / "project.json").write_text(change(doc))
    before = snapshot(project)
    assert w.open_project(project) is False
    kind, title, text = dialogs[-1]
    assert kind == "critical" and title == "Cannot open project"
    for word in words:
        assert word in text, text
    assert w.project.folder == other.resolve() and w.thumbnails.count() == 3  # the open project stays
    assert snapshot(project) == before  # and the bad one is not touched


def test_missing_images_open_marked_missing_and_save_keeps_them(qtbot, project, dialogs, no_modal_prompts):
    (project / "images" / "b.png").unlink()
    w = open_window(qtbot)
    assert w.open_project(project)  # the conftest answers the question "Discard": open marked missing
    assert "images/b.png" in no_modal_prompts[-1] and "1 of the 3 images" in no_modal_prompts[-1]
    assert w.thumbnails.item(1).text() == "b.png (missing)" and w.thumbnails.item(0).text() == "a.png"
    label = w.file_features.missing_label
    assert not label.isHidden() and "images/b.png" in label.text()
    w.thumbnails.setCurrentRow(1)  # showing the missing image: a status message, no crash
    assert "images/b.png" in w.statusBar().currentMessage()
    edit(w)
    assert w.save() and dialogs == [] and w.undo_stack.isClean()
    saved = load_project(project, allow_missing_images=True)
    assert [im.path for im in saved.images] == ["images/a.png", "images/b.png", "images/sub/c.png"]
    assert missing_images(saved) == [1] and len(saved.points) == len(full_project(project).points) - 3


def test_locate_missing_images(qtbot, project, tmp_path, dialogs, monkeypatch):
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("a.png", "b.png"):
        shutil.move(project / "images" / name, moved / name)
    wrong = cv2.imread(str(moved / "b.png"))
    cv2.imwrite(str(moved / "b.png"), cv2.resize(wrong, (32, 24)))  # another picture: other size
    asked = answer_question(monkeypatch, QMessageBox.StandardButton.Yes)
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(moved))
    w = open_window(qtbot)
    assert w.open_project(project)
    assert "images/a.png" in asked[0] and "images/b.png" in asked[0]
    kind, _, text = dialogs[-1]
    assert kind == "warning" and "Found 1 of 2" in text and "images/b.png" in text and "32 x 24" in text
    assert (project / "images" / "a.png").read_bytes() == (moved / "a.png").read_bytes()
    assert not (project / "images" / "b.png").exists()
    assert missing_images(w.project) == [1] and w.thumbnails.item(1).text().endswith("(missing)")
    assert w.thumbnails.item(0).text() == "a.png"


def test_cancel_opening_a_project_with_missing_images(qtbot, project, tmp_path, monkeypatch):
    other = tmp_path / "other"
    save_project(full_project(other))
    w = open_window(qtbot, other)
    (project / "images" / "sub" / "c.png").unlink()
    answer_question(monkeypatch, QMessageBox.StandardButton.Cancel)
    assert w.open_project(project) is False and w.project.folder == other.resolve()


# ---- saving: a read-only folder, a full disk ------------------------------------------------------------
def _deny_writes_in(monkeypatch, folder: Path):
    """A read-only folder. The mode is set, and since root ignores modes, the refusal the file system
    gives is also simulated at the call that creates files there (mkstemp of the atomic writes)."""
    folder.chmod(0o555)
    real = atomic.tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() in (folder.resolve(), (folder / ".autosave").resolve()):
            raise PermissionError(13, "Permission denied", str(dir))
        return real(*args, dir=dir, **kwargs)
    monkeypatch.setattr(atomic.tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize("save_as", [False, True])
def test_read_only_project_folder(qtbot, project, tmp_path, monkeypatch, save_as):
    w = open_window(qtbot, project)
    edit(w)
    before = snapshot(project)
    _deny_writes_in(monkeypatch, project)
    shown = []

    def critical(parent, title, text, *args, **kwargs):
        shown.append(text)
        return QMessageBox.StandardButton.Yes if save_as else QMessageBox.StandardButton.No
    monkeypatch.setattr(QMessageBox, "critical", staticmethod(critical))
    target = tmp_path / "elsewhere"
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(target))
    try:
        assert w.file_features.autosave() is False  # the recovery copy cannot be written either
        assert "Autosave failed" in w.statusBar().currentMessage()
        assert w.save() is save_as
        assert str(project.resolve()) in shown[0] and "Permission denied" in shown[0]
        assert "another folder" in shown[0]
        assert snapshot(project) == before
        if save_as:
            assert w.project.folder == target.resolve() and w.undo_stack.isClean()
            assert len(load_project(target).points) == len(w.project.points)
        else:  # nothing lost: still modified, the edit still undoable
            assert w.isWindowModified() and not w.undo_stack.isClean() and w.undo_stack.count() == 1
            w.undo_stack.undo()
            assert len(w.project.points) == len(load_project(project).points)
    finally:
        project.chmod(0o755)


def test_full_disk_while_saving(qtbot, project, dialogs, monkeypatch):
    w = open_window(qtbot, project)
    edit(w)
    before = snapshot(project)
    with monkeypatch.context() as m:
        full_disk(m, 0)
        assert w.save() is False
    kind, title, text = dialogs[-1]
    assert kind == "critical" and str(project.resolve()) in text and "No space left on device" in text
    assert snapshot(project) == before and temporaries(project) == []
    assert not w.undo_stack.isClean()
    assert w.save() and dialogs[-1:] == [dialogs[-1]] and w.undo_stack.isClean()  # space again: saved


def test_full_disk_while_exporting(qtbot, project, tmp_path, dialogs, monkeypatch):
    w = open_window(qtbot, project)
    out = tmp_path / "points.ply"
    assert w.export_actions.export_to("ply", out)
    previous = out.read_bytes()
    with monkeypatch.context() as m:
        full_disk(m, 64)
        assert w.export_actions.export_to("ply", out) is False
    kind, title, text = dialogs[-1]
    assert title == "Export failed" and str(out) in text and "No space left on device" in text
    assert out.read_bytes() == previous and temporaries(tmp_path) == []


# ---- adding images --------------------------------------------------------------------------------------
def _new_project(w, monkeypatch, files, target):
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: ([str(p) for p in files], ""))
    monkeypatch.setattr(type(w.file_features), "ask_project_folder", lambda self: str(target))
    return w.file_features.new_project_dialog()


def test_new_project_refuses_a_file_that_is_no_image_or_a_truncated_jpeg(qtbot, tmp_path, dialogs, monkeypatch):
    good = SAMPLE / "images" / "view_0.jpg"
    notes = tmp_path / "notes.jpg"
    notes.write_text("meeting notes, not pixels")
    data = (SAMPLE / "images" / "view_1.jpg").read_bytes()
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(data[: len(data) // 2])
    w = open_window(qtbot)
    for bad, word in ((notes, "not a readable image"), (cut, "truncated JPEG")):
        target = tmp_path / f"new_{bad.stem}"
        target.mkdir()
        assert _new_project(w, monkeypatch, [good, bad], target) is False
        kind, title, text = dialogs[-1]
        assert title == "Cannot create the project" and str(bad) in text and word in text
        assert list(target.iterdir()) == []  # nothing copied, no half project
        assert w.project is None


def test_new_project_of_16_bit_grayscale_rgba_images_of_different_sizes(qtbot, tmp_path, dialogs, monkeypatch):
    img = cv2.resize(cv2.imread(str(SAMPLE / "images" / "view_0.jpg")), (320, 320), interpolation=cv2.INTER_AREA)
    files = {"gray.png": cv2.cvtColor(img, cv2.COLOR_BGR2GRAY),
             "rgba.png": cv2.cvtColor(img, cv2.COLOR_BGR2BGRA),
             "deep.png": img.astype(np.uint16) * 257,
             "wide.png": cv2.copyMakeBorder(img, 0, 0, 40, 40, cv2.BORDER_CONSTANT)}
    src = tmp_path / "src"
    src.mkdir()
    for name, pixels in files.items():
        assert cv2.imwrite(str(src / name), pixels)
    target = tmp_path / "new"
    target.mkdir()
    w = open_window(qtbot)
    assert _new_project(w, monkeypatch, [src / n for n in files], target) and dialogs == []
    assert [im.size for im in w.project.images] == [(320, 320)] * 3 + [(400, 320)]
    for row in range(4):
        assert not w.thumbnails.item(row).icon().isNull(), w.thumbnails.item(row).text()
        w.statusBar().clearMessage()
        w.thumbnails.setCurrentRow(row)
        assert "Cannot read" not in w.statusBar().currentMessage()
    assert w.file_features.missing_label.isHidden()


# ---- importing matches ----------------------------------------------------------------------------------
def test_import_matches_with_nan_other_size_then_a_good_file(qtbot, tmp_path, dialogs):
    folder = tmp_path / "room"
    shutil.copytree(SAMPLE, folder)
    w = open_window(qtbot, folder)
    edit(w)
    n_tracks = len(np.unique(w.project.points.track_column))
    doc = json.loads((SAMPLE / "MATCHES.json").read_text())
    raw = json.dumps(doc)
    value = json.dumps(doc["matches"][2][1])
    nan = tmp_path / "nan.json"
    nan.write_text(raw.replace(value, "NaN", 1))
    small = tmp_path / "small.json"
    small.write_text(json.dumps(dict(doc, image_size=[640, 480])))
    for path, word in ((nan, "NaN"), (small, "640 x 480")):
        assert w.file_features.import_matches(path) is False
        kind, title, text = dialogs[-1]
        assert title == "Cannot import the matches" and str(path) in text and word in text
        assert w.undo_stack.count() == 1  # nothing imported, the earlier edit still there
    good = tmp_path / "good.json"
    good.write_text(json.dumps(dict(doc, matches=doc["matches"][:40])))
    assert w.file_features.import_matches(good)
    assert len(np.unique(w.project.points.track_column)) == n_tracks + 40 and w.undo_stack.count() == 2
    w.undo_stack.undo()
    assert len(np.unique(w.project.points.track_column)) == n_tracks


# ---- a step that fails ----------------------------------------------------------------------------------
def _sample_with(folder: Path, matches: np.ndarray | None, blank: bool = False) -> Path:
    shutil.copytree(SAMPLE, folder)
    p = load_project(folder)
    if blank:  # uniform images: automatic matching finds nothing
        for i in range(2):
            cv2.imwrite(str(p.image_path(i)), np.full((1024, 1024, 3), 128, np.uint8))
    if matches is not None:
        n = len(matches)
        ids = np.arange(n, dtype=float)
        obs = np.concatenate([np.column_stack([ids, np.zeros(n), matches[:, :2]]),
                              np.column_stack([ids, np.ones(n), matches[:, 2:]])])
        p = replace(p, points=Tracks(obs), point_inlier=None)
    save_project(replace(p, calibration=None, reconstruction=None), folder)
    return folder


def _scene_matches(kind: str, n: int = 300, seed: int = 1) -> np.ndarray:
    """Matches (M, 4) of the sample's true camera, 0.5 px noise: ``plane`` (every point on the plane
    z = 2 of camera 1, the sample's motion) or ``rotation`` (the sample's rotation, no translation)."""
    from tests.gui.walkthrough_samples import ground_truth

    gt = ground_truth(np.zeros((0, 4)), np.zeros(0, bool))
    rng = np.random.default_rng(seed)
    if kind == "plane":
        X = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), np.full(n, 2.0)])
        t = 0.6 * gt.t
    else:
        X = rng.normal(size=(n, 3))
        t = np.zeros(3)
    X2 = X @ gt.R.T + t
    p1, v1 = gt.camera.rays_to_pixels(X / np.linalg.norm(X, axis=1, keepdims=True))
    p2, v2 = gt.camera.rays_to_pixels(X2 / np.linalg.norm(X2, axis=1, keepdims=True))
    keep = v1 & v2
    return np.hstack([p1[keep], p2[keep]]) + rng.normal(0.0, 0.5, (keep.sum(), 4))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["too few matches", "all on one plane", "pure rotation"])
def test_a_failing_step_shows_its_error_and_the_undo_history_survives(qtbot, tmp_path, dialogs, case):
    """Too few matches (6, and blank images: nothing to match automatically) must fail at matching with
    the count in the message. On a plane or under a pure rotation a step may fail or warn (a pure rotation
    must at least be warned about as a degenerate motion); whichever it does is shown (a failed step is a
    failed row with its reason in the walkthrough's details, and Run all stops there, without a dialog:
    issue 23), and where the triangulation ran, its details warn of the small parallax (rotation) or of the
    planar scene; nothing crashes, and the edit made before the run is still in the undo history, undoable
    after the walkthrough's own steps."""
    matches = {"too few matches": _scene_matches("plane")[:6], "all on one plane": _scene_matches("plane"),
               "pure rotation": _scene_matches("rotation")}[case]
    folder = _sample_with(tmp_path / "p", matches, blank=case == "too few matches")
    w = open_window(qtbot, folder, size=(1500, 950))
    before = w.project
    push_edit(w.undo_stack, w.document, edits.delete_point_tracks(w.project, [0]), "points", "Delete track 0")
    wt = w.walkthrough
    qtbot.mouseClick(wt.panel.run_all_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=120000)
    statuses = wt.statuses()
    assert "running" not in statuses
    failed = {k: wt.walk.outcomes[k].result.verdict_reasons[0] for k, st in enumerate(statuses) if st == "failed"}
    if case == "too few matches":
        k = statuses.index("failed")
        assert wt.walk.specs[k].title == "Matching" and "only 0 tentative matches" in failed[k]
        assert statuses[:k] == ["done"] * k
    assert len(failed) <= 1 and all(st in ("not run", "unavailable") for st in statuses[min(failed, default=99) + 1:])
    for k, message in failed.items():  # every failure is shown in the details, no dialog
        wt.panel.step_list.setCurrentRow(k)
        wt.refresh()
        assert message and html.escape(message, quote=False) in wt.panel.details.text()
    assert dialogs == []
    if case == "pure rotation" and not failed:  # a degenerate motion must at least be warned about
        texts = " ".join(o.result.message + " ".join(o.result.warnings) for o in wt.walk.outcomes if o is not None)
        assert "degenerate" in texts or "rotation" in texts, texts
    if case == "pure rotation" and failed:
        assert "it only rotated" in next(iter(failed.values())) or "rotation" in next(iter(failed.values()))
    keys = [spec.key for spec in wt.walk.specs]
    tri = keys.index("triangulation")
    if case != "too few matches" and not any(k < tri for k in failed) and wt.walk.outcomes[tri] is not None \
            and wt.walk.outcomes[tri].result.status != "failed":
        # the triangulation ran: its warning (structure.triangulation_step) is in the step's details
        assert statuses[tri] in ("done", "doubtful", "failed")
        wt.panel.step_list.setCurrentRow(tri)
        wt.refresh()
        details = wt.panel.details.text()
        warnings = [line for line in details.split("<br>") if line.startswith("warning:")]
        if case == "pure rotation":
            assert any("small parallax" in line or "rotation" in line for line in warnings), details
        else:
            assert any(line.startswith("warning: planar scene") for line in warnings), details
    assert w.undo_stack.text(0) == "Delete track 0"
    while w.undo_stack.canUndo():
        w.undo_stack.undo()
    np.testing.assert_array_equal(w.project.points.obs, before.points.obs)
    assert w.project.calibration is None

"""File > New project from video...: the dialog, the background job with progress and Cancel, and the project
of frames that opens."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QSettings

from app.video_dialog import VideoProjectDialog
from core.io.project import load_project
from tests.gui.editing_helpers import open_window
from tests.video_samples import BLURRED, write_sample_video

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return write_sample_video(tmp_path_factory.mktemp("gui_video") / "walk.mp4")


@pytest.fixture
def settings(tmp_path):
    return QSettings(str(tmp_path / "prefs.ini"), QSettings.Format.IniFormat)


def test_the_dialog_creates_and_opens_a_project_of_the_frames(qtbot, video, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    target = tmp_path / "from_video"
    seen = {}

    def fill_in(dialog):
        dialog.video_edit.setText(str(video))
        seen["default folder"] = dialog.folder_edit.text()
        dialog.folder_edit.setText(str(target))
        dialog.every_radio.setChecked(True)
        dialog.every_spin.setValue(5)
        seen["parallax enabled"] = dialog.parallax_spin.isEnabled()
        return True

    monkeypatch.setattr(VideoProjectDialog, "exec", fill_in)
    progress = []
    w.jobs.progress.connect(lambda f, m: progress.append(f))
    with qtbot.waitSignal(w.jobs.finished, timeout=120_000):
        assert w.file_features.new_video_action.trigger() is None
    assert seen == {"default folder": str(video.with_suffix("")), "parallax enabled": False}
    # every 5th frame, a blurred one replaced by the next sharp frame
    expected = [next(k for k in range(b, b + 5) if k not in BLURRED) for b in range(0, 40, 5)]
    names = [f"frame_{k:06d}.jpg" for k in expected]
    assert w.project is not None and w.project.folder == target.resolve()
    assert [im.path for im in w.project.images] == names
    assert w.thumbnails.count() == len(names)
    assert [im.path for im in load_project(target).images] == names
    assert progress and max(progress) > 0.5


def test_cancel_stops_the_job_and_leaves_no_frame(qtbot, video, tmp_path, settings):
    from core.pipeline.keyframes import KeyframeOptions

    w = open_window(qtbot, settings=settings)
    target = tmp_path / "cancelled"
    # cancel once frame 20 is reached: keyframes were written by then, and must go again
    w.jobs.progress.connect(lambda f, m: w.cancel_button.click() if "frame 20" in m else None)
    with qtbot.waitSignal(w.jobs.cancelled, timeout=120_000):
        w.file_features.start_video_project(video, target, KeyframeOptions())
    w.jobs.wait(60_000)
    assert not target.exists()
    assert w.project is None


def test_a_bad_video_is_a_message_and_nothing_opens(qtbot, tmp_path, settings, monkeypatch):
    from PySide6.QtWidgets import QMessageBox

    from core.pipeline.keyframes import KeyframeOptions

    w = open_window(qtbot, settings=settings)
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"no video")
    errors = []
    monkeypatch.setattr(QMessageBox, "critical", lambda parent, title, text, *a: errors.append(text))
    with qtbot.waitSignal(w.jobs.failed, timeout=60_000):
        w.file_features.start_video_project(bad, tmp_path / "p", KeyframeOptions())
    assert errors and f"video {bad}: not a readable video" in errors[0]
    assert w.project is None and not (tmp_path / "p").exists()

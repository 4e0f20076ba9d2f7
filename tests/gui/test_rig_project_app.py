"""File > New project of a camera rig: the camera choice, the rig recorded in the project, and the rig calibration
job (the function of ``omnisfm reconstruct --rig``) with its Cancel."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QFileDialog, QInputDialog

from app.actions_file import RIG_CHOICES
from core.io.project import load_project
from tests.gui.editing_helpers import open_window

pytestmark = pytest.mark.gui


@pytest.fixture
def settings(tmp_path):
    return QSettings(str(tmp_path / "prefs.ini"), QSettings.Format.IniFormat)


def _frames(folder, names, size=(400, 150)):
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in names:
        cv2.imwrite(str(folder / name), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    return [folder / n for n in names]


def _choose(monkeypatch, w, layout, files, target, pattern=None):
    item = next(text for text, value in RIG_CHOICES.items() if value == layout)
    offered = []

    def get_item(parent, title, label, items, *a, **k):
        offered.extend(items)
        return item, True

    monkeypatch.setattr(QInputDialog, "getItem", get_item)
    monkeypatch.setattr(QInputDialog, "getText", lambda *a, **k: (pattern, pattern is not None))
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: ([str(p) for p in files], ""))
    monkeypatch.setattr(type(w.file_features), "ask_project_folder", lambda self: str(target))
    return offered


def test_new_project_of_a_side_by_side_rig(qtbot, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    files = _frames(tmp_path / "src", [f"frame_{k}.png" for k in (10, 2, 1)])
    target = tmp_path / "stereo"
    offered = _choose(monkeypatch, w, "side-by-side", files, target)
    w.file_features.new_rig_action.trigger()
    assert [RIG_CHOICES[o] for o in offered] == [None, "side-by-side", "dual-fisheye", "files"]
    rig = w.project.rig
    assert rig is not None and rig.layout == "side-by-side"
    assert [s.region for s in rig.sensors] == [(0, 0, 200, 150), (200, 0, 200, 150)]   # the halves of 400 x 150
    assert [f.files for f in w.project.rig_frames] == [("images/frame_1.png",), ("images/frame_2.png",),
                                                       ("images/frame_10.png",)]
    assert load_project(target).rig.layout == "side-by-side"                      # saved, format 6
    assert "Calibrate the camera rig" in w.statusBar().currentMessage()


def test_new_project_of_one_file_per_lens(qtbot, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    files = _frames(tmp_path / "src", ["camL_0.png", "camR_0.png", "camL_1.png", "camR_1.png"], (200, 150))
    _choose(monkeypatch, w, "files", files, tmp_path / "lenses", pattern="cam{sensor}_*.png")
    w.file_features.new_rig_action.trigger()
    rig = w.project.rig
    assert [s.name for s in rig.sensors] == ["L", "R"] and rig.layout == "files"
    assert [f.files for f in w.project.rig_frames] == [("images/camL_0.png", "images/camR_0.png"),
                                                       ("images/camL_1.png", "images/camR_1.png")]


def test_a_pattern_that_groups_nothing_is_refused_by_name(qtbot, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    files = _frames(tmp_path / "src", ["camL_0.png", "other.png"], (200, 150))
    _choose(monkeypatch, w, "files", files, tmp_path / "bad", pattern="cam{sensor}_*.png")
    errors = []
    monkeypatch.setattr(w, "show_error", lambda title, text: errors.append(text))
    assert w.file_features.new_rig_action.trigger() is None
    assert errors and "other.png" in errors[0]
    assert not (tmp_path / "bad" / "project.json").exists()


def test_the_rig_calibration_job_reports_progress_and_cancels(qtbot, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    files = _frames(tmp_path / "src", [f"frame_{k}.png" for k in range(3)])
    _choose(monkeypatch, w, "side-by-side", files, tmp_path / "stereo")
    w.file_features.new_rig_action.trigger()
    before = w.project
    monkeypatch.setattr(w, "show_error", lambda title, text: None)
    progress = []
    w.jobs.progress.connect(lambda f, m: progress.append(m))
    job = w.file_features.calibrate_rig()
    assert job is not None and job.name == "Calibrate the camera rig"
    qtbot.waitUntil(lambda: bool(progress), timeout=60_000)
    w.jobs.cancel()
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=60_000)
    assert w.project is before and not w.undo_stack.canUndo()                 # nothing applied


def test_the_rig_menu_asks_the_baseline_and_calibrates_as_the_command_line(qtbot, tmp_path, settings, monkeypatch):
    """File > Calibrate the camera rig runs what ``omnisfm reconstruct FOLDER --rig side-by-side --baseline-m 0.12``
    runs: the same function with the same options (1 px for matches found in images, the length given as the
    rig's scale); 0 in the dialog leaves the rig up to scale, as the command line without --baseline-m."""
    from app.cli import build_parser
    from app.commands.rig_reconstruct import rig_options
    from core.pipeline.rig.rig_project import calibrate_project_rig

    w = open_window(qtbot, settings=settings)
    files = _frames(tmp_path / "src", [f"frame_{k}.png" for k in range(3)])
    _choose(monkeypatch, w, "side-by-side", files, tmp_path / "stereo")
    w.file_features.new_rig_action.trigger()
    started = []
    monkeypatch.setattr(w.jobs, "start", lambda fn, *args, **kw: started.append((fn, args)))
    for typed, cli in ((0.12, ["--baseline-m", "0.12"]), (0.0, [])):
        monkeypatch.setattr(QInputDialog, "getDouble", lambda *a, v=typed, **k: (v, True))
        w.file_features.rig_action.trigger()
        fn, args = started.pop()
        assert fn is calibrate_project_rig and args[0] is w.project and args[1] == "side-by-side"
        expected = rig_options(build_parser().parse_args(["reconstruct", str(tmp_path / "stereo"), "--rig",
                                                          "side-by-side", *cli]))
        assert args[3] == expected and args[3].sequence.two_view.sigma_px == 1.0
        assert args[3].baseline == (0.12 if typed else None)
    monkeypatch.setattr(QInputDialog, "getDouble", lambda *a, **k: (0.12, False))     # Cancel: no job
    w.file_features.rig_action.trigger()
    assert not started

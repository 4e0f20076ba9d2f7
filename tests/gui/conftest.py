"""GUI test fixtures: per-user preferences (QSettings) go to a temporary folder, never ~/.config."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QSettings


@pytest.fixture(autouse=True)
def isolated_settings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("settings")
    QSettings.setDefaultFormat(QSettings.Format.IniFormat)
    QSettings.setPath(QSettings.Format.IniFormat, QSettings.Scope.UserScope, str(folder))
    QSettings.setPath(QSettings.Format.NativeFormat, QSettings.Scope.UserScope, str(folder))
    return folder


@pytest.fixture(autouse=True)
def no_modal_prompts(monkeypatch):
    """A modal QMessageBox.question would block an offscreen test run forever (nobody can click it),
    e.g. the unsaved-changes prompt when qtbot closes a modified window at teardown. Answer
    "Discard" by default and record the prompts; tests about a prompt monkeypatch their own answer."""
    from PySide6.QtWidgets import QMessageBox

    asked: list[str] = []

    def question(parent, title, text, *args, **kwargs):
        asked.append(text)
        return QMessageBox.StandardButton.Discard

    monkeypatch.setattr(QMessageBox, "question", staticmethod(question))
    return asked

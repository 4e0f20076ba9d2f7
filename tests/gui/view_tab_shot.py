"""Screenshots of the View tab (run under ``xvfb-run -a -s "-screen 0 1920x1080x24"``).

    python tests/gui/view_tab_shot.py OUT_DIR [PROJECT_DIR...]

Opens a copy of the fish-eye sample (sample_projects/fisheye190_room), calibrates it with the walkthrough's
"Run all", and saves the View tab in its three modes as OUT_DIR/view_tab_room_{perspective,equirect,cubemap}.png;
then, for each PROJECT_DIR given (calibrated projects, e.g. one ``omnisfm reconstruct`` made of real images), the
perspective view and the panorama as OUT_DIR/view_tab_<name>_*.png. Prints one JSON line per shot."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from PySide6.QtCore import Qt  # noqa: E402
from PySide6.QtTest import QTest  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from tests.gui.shot_common import wait  # noqa: E402


def shoot(app, w, out: Path, tag: str, modes=("perspective", "equirect", "cubemap")) -> None:
    features, tab = w.view_tab, w.view_tab.tab
    w.editing.tabs.setCurrentWidget(tab)
    for mode in modes:
        tab.mode_combo.setCurrentIndex(tab.mode_combo.findData(mode))
        if mode == "perspective":
            tab.set_orientation(yaw_deg=25.0, pitch_deg=-5.0, roll_deg=0.0, fov_deg=100.0)
        else:
            tab.set_orientation(yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0)
        wait(app, 1.0)
        wait(app, 120, lambda: (features.rendered_view is not None and features.rendered_view.kind == mode
                                and features.settled and "(preview)" not in tab.status.text()))
        wait(app, 0.5)
        path = out / f"view_tab_{tag}_{mode}.png"
        w.screen().grabWindow(w.winId()).save(str(path))
        print(json.dumps({"shot": str(path), "status": tab.status.text(), "canvas": [tab.canvas.width(),
                          tab.canvas.height()], "shown": tab.canvas.shown_width}))


def main(out_dir: str, projects: list[str]) -> int:
    from PySide6.QtCore import QSettings

    settings_dir = tempfile.mkdtemp(prefix="omnisfm-settings-")
    for fmt in (QSettings.Format.IniFormat, QSettings.Format.NativeFormat):
        QSettings.setPath(fmt, QSettings.Scope.UserScope, settings_dir)
    QSettings.setDefaultFormat(QSettings.Format.IniFormat)
    app = QApplication(sys.argv[:1])
    from app.document import Document
    from app.main_window import MainWindow, fit_to_screen
    from core.io.project import load_project
    from tests.gui.walkthrough_samples import copy_sample

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    folder, _ = copy_sample(Path(tempfile.mkdtemp(prefix="omnisfm-viewtab-")) / "room")
    w = MainWindow(Document(load_project(folder)), show_3d=False, layout="auto")
    fit_to_screen(w)
    w.show()
    QTest.qWaitForWindowExposed(w)
    w.editing.tabs.setCurrentWidget(w.view_tab.tab)
    wait(app, 1.0)
    path = out / "view_tab_room_uncalibrated.png"
    w.screen().grabWindow(w.winId()).save(str(path))
    print(json.dumps({"shot": str(path)}))
    wt = w.walkthrough
    QTest.mouseClick(wt.panel.run_all_button, Qt.MouseButton.LeftButton)
    wait(app, 300, lambda: wt.running is None and not wt.plan)
    shoot(app, w, out, "room")
    for project_dir in projects:
        w.undo_stack.setClean()
        w.open_project(project_dir)
        shoot(app, w, out, Path(project_dir).name, ("perspective", "equirect"))
    w.undo_stack.setClean()
    w.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))

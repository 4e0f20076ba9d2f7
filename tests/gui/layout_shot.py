"""Screenshot of the main window on one screen size (run under its own ``xvfb-run -s "-screen 0 WxHx24"``).

    python tests/gui/layout_shot.py OUT_DIR TAG

Opens a noisy copy of the fish-eye sample with two line correspondences, fits the window to the screen as the
app does, runs the whole calibration walkthrough from its "Run all" button, selects its result step, shows the
pair view (and, in the compact layout, the 3D tab), saves OUT_DIR/main_window_TAG.png (+ _3d.png), the 3D pane alone as
OUT_DIR/scene_view_TAG.png, then closes the project and saves the start page as OUT_DIR/start_page_TAG.png, and
prints the pane geometry as one JSON line. Per-user preferences go to a temporary folder."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from PySide6.QtWidgets import QApplication  # noqa: E402

from tests.gui.shot_common import isolate_settings, open_and_run_all, wait  # noqa: E402




def main(out_dir: str, tag: str) -> int:
    isolate_settings()
    app = QApplication(sys.argv[:1])
    from app import edits
    from core.io.project import load_project
    from tests.gui.walkthrough_samples import copy_sample

    folder, _ = copy_sample(Path(tempfile.mkdtemp(prefix="omnisfm-layout-")) / "room")
    project = load_project(folder)
    ids, xy0 = project.points.in_image(0)
    _, xy1 = project.points.in_image(1)
    for a, b in ((3, 250), (40, 410)):       # segments between two scene points: line correspondences
        project, _ = edits.add_line_track(project, {0: (*xy0[a], *xy0[b]), 1: (*xy1[a], *xy1[b])})
    w = open_and_run_all(app, project, 120)
    wt = w.walkthrough
    w.editing.tabs.setCurrentWidget(w.editing.pair_view)
    wt.panel.step_list.setCurrentRow(wt.walk.index("statistics"))  # the result: its residuals and θ(r)
    wait(app, 1.5)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    screen = w.screen().availableGeometry()
    sv = w.scene_view

    def geometry() -> dict:
        return {"visible": sv.isVisible(), "width": sv.width(), "height": sv.height()}

    info = {"screen": [screen.width(), screen.height()], "window": [w.frameGeometry().width(),
            w.frameGeometry().height()], "compact": w.compact, "statuses": wt.statuses(),
            "tabs": [w.editing.tabs.width(), w.editing.tabs.height()], "dock": w.walkthrough.dock.width(),
            "pair": [w.editing.pair_view.width(), w.editing.pair_view.height()], "scene": geometry(),
            "steps_fit": wt.panel.step_list.verticalScrollBar().maximum() == 0,
            "curved_lines": [len(p) for p in w.editing.pair_view.views[0].line_paths()]}
    w.screen().grabWindow(w.winId()).save(str(out / f"main_window_{tag}.png"))
    if w.compact:
        w.show_3d_pane()
        wait(app, 1.5)
        info["scene_3d_tab"] = geometry()
        w.screen().grabWindow(w.winId()).save(str(out / f"main_window_{tag}_3d.png"))
    sv.save_screenshot(out / f"scene_view_{tag}.png")
    info["scene_background"] = [round(255 * c) for c in sv.plotter.renderer.GetBackground()]  # as drawn
    w.file_features.remember(folder)  # a project worked on: the start page lists it
    w.undo_stack.setClean()
    w.document.replace(None)
    wait(app, 1.0)
    info["start_page"] = {"new": w.start_page.new_button.isVisible(), "recent": w.start_page.recent.count()}
    w.screen().grabWindow(w.winId()).save(str(out / f"start_page_{tag}.png"))
    print(json.dumps(info))
    w.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], sys.argv[2]))

"""Screenshot of the multi-view walkthrough step on the walk sample (run under ``xvfb-run -s "-screen 0
1920x1080x24"``, the 3D pane beside the images):

    python tests/gui/walk_shot.py OUT_DIR

Copies sample_projects/fisheye_room_walk into a temporary samples folder, opens it from File > Sample projects,
runs the whole walkthrough from its "Run all" button, selects the multi-view step, hides the field-of-view
glyphs and looks down on the loop in the 3D pane (framed on the cameras and the bulk of the points, as Reset view
frames), saves
OUT_DIR/walkthrough_multi_view.png and prints one JSON line: statuses, the 3D pane's geometry and actors, the
camera centres of the reconstruction in the pane's display pixels (and which lie inside the pane)."""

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

from tests.gui.shot_common import isolate_settings, wait  # noqa: E402




def main(out_dir: str) -> int:
    isolate_settings()  # (it wrote the recent projects of the user's own settings: a new user's trial)
    app = QApplication(sys.argv[:1])
    from app.document import Document
    from app.main_window import MainWindow, fit_to_screen
    from tests.gui.walk_sample import open_from_samples_menu, samples_copy
    from widgets.scene_view import project_to_display, view_bounds

    samples = samples_copy(Path(tempfile.mkdtemp(prefix="omnisfm-walk-")))
    w = MainWindow(Document(), show_3d=True, samples_dir=samples, layout="auto")      # as run_app does
    fit_to_screen(w)
    w.show()
    QTest.qWaitForWindowExposed(w)
    open_from_samples_menu(w)
    wt = w.walkthrough
    QTest.mouseClick(wt.panel.run_all_button, Qt.MouseButton.LeftButton)
    wait(app, 900, lambda: wt.running is None and not wt.plan)   # Run all, on a loaded machine too
    w.editing.tabs.setCurrentWidget(w.editing.pair_view)
    wt.panel.step_list.setCurrentRow(wt.walk.index("multi_view"))
    wait(app, 1.5)
    sv = w.scene_view
    # as a user looking at the loop would: hide the field-of-view glyphs (toolbar) and turn the view to look
    # down on the walk (world = camera 0: y down), the room's walls around it
    sv.kind_actions["fields"].trigger()
    rec = w.document.project.reconstruction
    sv.plotter.view_vector((0.0, -1.0, 0.0), viewup=(0.0, 0.0, 1.0), render=False)
    sv.plotter.reset_camera(render=False, bounds=view_bounds(rec, sv.shown_points))  # as Reset view frames
    sv.plotter.camera.zoom(1.25)          # a turn of the wheel: the loop larger, the walls still in view
    sv.plotter.render()
    wait(app, 0.5)
    centres = rec.camera_centres()[rec.pose_valid]
    display, _, inside = project_to_display(sv.plotter.renderer, centres)
    cameras = sv.actors.get("cameras")
    info = {"statuses": wt.statuses(), "failed": {str(k): v for k, v in wt.failed.items()},
            "compact": w.compact, "window": [w.frameGeometry().width(), w.frameGeometry().height()],
            "scene": {"visible": sv.isVisible(), "width": sv.width(), "height": sv.height()},
            "actors": sorted(sv.actors), "posed": int(rec.pose_valid.sum()), "n_views": len(rec.cams_from_world),
            "camera_segments": 0 if cameras is None else int(cameras.GetMapper().GetInput().GetNumberOfCells()),
            "centres_display": display.round(1).tolist(), "centres_inside": inside.tolist(),
            "pane_size": list(sv.plotter.renderer.GetSize()), "details": wt.panel.details.text()}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w.screen().grabWindow(w.winId()).save(str(out / "walkthrough_multi_view.png"))
    print(json.dumps(info))
    w.undo_stack.setClean()
    w.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))

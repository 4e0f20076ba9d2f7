"""Screenshots of the lines in the app (run under ``xvfb-run -a -s "-screen 0 1920x1080x24"``).

    python tests/gui/lines_shot.py OUT_DIR

Opens a copy of the fish-eye room sample, runs the whole walkthrough from its "Run all" button (its last step is
the line stage of ``omnisfm reconstruct``), selects the Lines step and saves the window as
OUT_DIR/walkthrough_lines.png and the 3D pane with the segments as OUT_DIR/scene_view_lines.png; then picks the
3D segment nearest the pane's centre, which selects its line track in the pair view, and saves the window as
OUT_DIR/line_picked.png. Prints one JSON line: the statuses, the line count, the picked track and the pair view's
selection. Per-user preferences go to a temporary folder."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from tests.gui.shot_common import isolate_settings, open_and_run_all, wait  # noqa: E402


def main(out_dir: str) -> int:
    isolate_settings()
    app = QApplication(sys.argv[:1])
    from core.io.project import load_project, save_project
    from tests.gui.editing_helpers import SAMPLE
    from widgets.scene_view import project_to_display

    folder = Path(tempfile.mkdtemp(prefix="omnisfm-lines-")) / "room"
    save_project(load_project(SAMPLE), folder)
    w = open_and_run_all(app, load_project(folder), 300)
    wt = w.walkthrough
    k = wt.walk.index("lines")
    wt.panel.step_list.setCurrentRow(k)
    w.show_3d_pane()
    sv = w.scene_view
    sv.reset_view()
    wait(app, 2.0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w.screen().grabWindow(w.winId()).save(str(out / "walkthrough_lines.png"))
    sv.save_screenshot(out / "scene_view_lines.png")
    rec = w.document.project.reconstruction
    L = np.asarray(rec.lines3d, float)
    mid = 0.5 * (L[:, :3] + L[:, 3:])
    display, _, inside = project_to_display(sv.plotter.renderer, mid)
    width, height = sv.plotter.renderer.GetSize()
    centre = np.array([width / 2, height / 2])
    order = np.argsort(np.where(inside, np.linalg.norm(display - centre, axis=1), np.inf))
    picked = None
    for m in order[:20]:
        picked_ids = []
        sv.line_picked.connect(picked_ids.append)
        sv.pick_at(*display[m])
        sv.line_picked.disconnect(picked_ids.append)
        if picked_ids:
            picked = picked_ids[0]
            break
    wait(app, 1.5)
    w.screen().grabWindow(w.winId()).save(str(out / "line_picked.png"))
    print(json.dumps({"statuses": wt.statuses(), "lines3d": int(len(L)), "picked": picked,
                      "highlighted": sv.highlighted_line, "pair": list(w.editing.pair_view.pair),
                      "selected_lines": sorted(w.editing.pair_view.selected_lines),
                      "compact": w.compact}))
    w.undo_stack.setClean()
    w.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))

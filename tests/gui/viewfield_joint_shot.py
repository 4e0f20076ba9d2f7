"""Screenshot of the view-field editor over all images of one lens (run under its own
``xvfb-run -a -s "-screen 0 1600x1000x24"``).

    python tests/gui/viewfield_joint_shot.py OUT_DIR

A new project of the lens zoo's "clipped on four sides" lens, 8 views of 480 px (``bench/lens_zoo.py``'s images,
rendered on first use), Detect automatically over the lens on image view_5.png, then that image's own fit set
(so that it shows beside the joint ellipse), the brightness envelope shown and the docks hidden so the editor's
message is read in full; saves OUT_DIR/viewfield_editor_joint.png (README's screenshot). Per-user preferences go
to a temporary folder."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from PySide6.QtWidgets import QApplication, QDockWidget  # noqa: E402

from tests.gui.shot_common import isolate_settings, wait  # noqa: E402

LENS, WIDTH, VIEWS, SHOWN = "clipped on four sides", 480, 8, 5


def main(out_dir: str) -> int:
    import cv2

    from app.document import Document
    from app.main_window import MainWindow, fit_to_screen
    from bench.lens_zoo import zoo_images
    from core.io.images import read_image
    from core.synthetic.lens_zoo import lens_zoo
    from core.viewfield import detect_view_field

    isolate_settings()
    app = QApplication(sys.argv[:1])
    case = {c.name: c for c in lens_zoo(WIDTH)}[LENS]
    tmp = Path(tempfile.mkdtemp(prefix="omnisfm-joint-"))
    src = []
    for k, img in enumerate(zoo_images(case, WIDTH, VIEWS)):
        src.append(tmp / f"view_{k}.png")
        cv2.imwrite(str(src[-1]), img)
    w = MainWindow(Document(None), show_3d=False, layout="auto")
    fit_to_screen(w)
    w.show()
    wait(app, 1.0)
    if not w.file_features.new_project(tmp / "lens", src):
        return 1
    editor = w.editing.viewfield_editor
    w.editing.tabs.setCurrentWidget(editor)
    w.thumbnails.setCurrentRow(SHOWN)
    wait(app, 0.5)
    w.editing.detect_view_field()                       # over the lens's images: one field for all of them
    wait(app, 300, lambda: not w.jobs.busy)
    project = w.document.project
    w.editing.set_view_field(detect_view_field(read_image(project.image_path(SHOWN))).view_field)
    editor.underlay_actions["envelope"].trigger()
    wait(app, 300, lambda: not w.jobs.busy)
    for dock in w.findChildren(QDockWidget):
        dock.hide()
    wait(app, 1.5)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ok = editor.grab().save(str(out / "viewfield_editor_joint.png"))
    w.undo_stack.setClean()                             # a throw-away project: closing asks nothing
    w.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))

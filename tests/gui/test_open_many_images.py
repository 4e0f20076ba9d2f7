"""A 10-image project opens: ten thumbnails (each showing its own image), the image of the pair on show shown.
The timing is measured by bench/app_open.py, not here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PySide6.QtGui import QImage

from app.main_window import THUMB_SIZE
from tests.gui.editing_helpers import open_window
from tests.gui.many_images import write_project

pytestmark = pytest.mark.gui


def _rgb(image: QImage) -> np.ndarray:
    image = image.convertToFormat(QImage.Format.Format_RGB888)
    w, h, stride = image.width(), image.height(), image.bytesPerLine()
    rows = np.frombuffer(image.constBits(), np.uint8, h * stride).reshape(h, stride)
    return rows[:, :3 * w].reshape(h, w, 3)


def test_ten_image_project_opens_with_ten_thumbnails(qtbot, tmp_path):
    project = write_project(tmp_path / "ten", n_images=10, n_tracks=3000, size=1024, seed=4)
    window = open_window(qtbot)
    assert window.open_project(project.folder)
    thumbs = window.thumbnails
    assert thumbs.count() == 10
    assert [thumbs.item(k).text() for k in range(10)] == [f"view_{k:02d}.jpg" for k in range(10)]
    # the project opens on the pair with the most matches (the walkthrough says why) and the thumbnails follow it
    shown = window.editing.pair_view.combo_i.currentIndex()
    assert 0 <= shown < 10 and thumbs.currentRow() == shown and window.image_view.has_image
    assert (window.image_view.image.width(), window.image_view.image.height()) == (1024, 1024)
    assert window.editing.pair_view.combo_i.count() == 10
    small = []
    for k in range(10):
        pix = thumbs.item(k).icon().pixmap(THUMB_SIZE)
        assert not pix.isNull()
        assert pix.width() <= THUMB_SIZE.width() and pix.height() <= THUMB_SIZE.height()
        small.append(_rgb(pix.toImage()).astype(float))
    for k in range(10):  # each thumbnail looks like its own image, not like another one
        bgr = cv2.imread(str(project.image_path(k)))
        h, w = small[k].shape[:2]
        truth = cv2.resize(bgr[..., ::-1], (w, h), interpolation=cv2.INTER_AREA).astype(float)
        errors = [np.abs(s - truth).mean() if s.shape == truth.shape else np.inf for s in small]
        assert int(np.argmin(errors)) == k and errors[k] < 12

"""The app's lens view-field detection (app/edits.py detect_lens_in_files) with the project folder's cache: a second
detection reads the images' own fits from it, and a damaged entry is said in the result's message."""

from __future__ import annotations

import cv2
import numpy as np

from app.edits import detect_lens_in_files
from core.io.image_cache import CACHE_DIR
from core.jobs import NULL_REPORTER
from tests.core.io.test_image_cache import VIEW_FIELD, _images


def test_a_second_detection_reads_the_cache_and_a_damaged_entry_is_said(tmp_path, monkeypatch):
    paths = []
    for k, image in enumerate(_images(3)):
        paths.append(tmp_path / f"view{k}.png")
        cv2.imwrite(str(paths[k]), image)
    names = [p.name for p in paths]
    lens, vfs = detect_lens_in_files(paths, names, reporter=NULL_REPORTER, cache_folder=tmp_path)
    assert all(np.hypot(*np.subtract(v.center, VIEW_FIELD.center)) < 2.0 for v in vfs)
    entries = sorted((tmp_path / CACHE_DIR).glob("viewfield-*.npz"))
    assert len(entries) == 3
    calls = []
    import core.viewfield.joint as joint

    original = joint.detect_view_field
    monkeypatch.setattr(joint, "detect_view_field", lambda *a, **k: calls.append(1) or original(*a, **k))
    again, vfs_again = detect_lens_in_files(paths, names, reporter=NULL_REPORTER, cache_folder=tmp_path)
    assert len(calls) == 1                           # the envelope's detection only: the images' own fits are cached
    np.testing.assert_allclose([v.center for v in vfs_again], [v.center for v in vfs], atol=1e-6)
    entries[0].write_bytes(b"damaged")
    damaged, _ = detect_lens_in_files(paths, names, reporter=NULL_REPORTER, cache_folder=tmp_path)
    assert "damaged and was ignored" in damaged.message
    assert "damaged" not in again.message

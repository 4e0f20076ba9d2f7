"""The desktop app opens a large image and auto-matches it within a memory bound (issue 8).

A child process (tests/reliability/app_memory.py) opens a project of two 6000 x 4500 JPEGs in the
MainWindow offscreen, waits until the image is shown, presses "Auto-match points" and reports its peak
resident memory (VmHWM). The bound follows from the size of one full-resolution BGR image (3 bytes a
pixel, 81 MB here): the two images shown, each once however many views show it, with its pyramid
(2 x 4/3), the two arrays auto-match decodes (2), the matcher's working copies (<= 2) and the decoding
transient of the image being opened (<= 2), plus one for the window's own buffers and the allocator's
slack: 9 image sizes above the child's baseline (Python, Qt and the app imported); about 7.5 are used. The
project's images have no view field, so Auto-match detects them first (the field kept in the same undoable
step): its working copies add up to 2 more, 11 in all (measured: 9.5, 928 MiB).
Before the views shared one decoded pyramid per file, every view (main, two pair views, view-field
editor) held its own 4-byte-a-pixel copy: about 12 image sizes here (1064 MiB), and a 12000 x 9000
JPEG was refused outright by Qt's 256 MB image-allocation limit.
"""

from __future__ import annotations

import pytest

from tests.reliability.app_memory import make_huge_project, measure

W, H = 6000, 4500


@pytest.mark.slow
def test_the_app_shows_and_matches_a_6000_by_4500_image_within_11_image_sizes(tmp_path):
    report = measure(make_huge_project(tmp_path, W, H), timeout_s=300)
    image_mib = W * H * 3 / 2**20
    # shown at full resolution (scene = full-resolution pixels), painted from a smaller pyramid level
    assert report["shown_size"] == [W, H]
    assert max(report["painted_size"]) < W and report["thumbnails"] == [True, True]
    # matched: the new tracks are undoable, announced, and in full-resolution pixels
    n_new = (report["observations"] - report["observations_before"]) // 2
    assert n_new >= 200, report
    # the images had no view field: it is detected first, in the same undoable step
    # the images are named by their files (as the file list shows them)
    assert report["undo_text"] == (f"Auto-match {n_new} points between huge_1.jpg and huge_2.jpg, with the view "
                                   "field of huge_1.jpg and huge_2.jpg")
    assert report["status"] == (f"Added {n_new} automatic matches, inside the view field detected for huge_1.jpg "
                                "and huge_2.jpg (View field tab)")
    assert report["obs_max_xy"][0] > 0.6 * W and report["obs_max_xy"][1] > 0.6 * H, report
    assert report["vm_hwm_mib"] < report["baseline_mib"] + 11 * image_mib, report

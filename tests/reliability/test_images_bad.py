"""Image input of ``omnisfm autocalibrate``: unreadable and truncated files are refused (exit 2, one
``error:`` line naming the file, no output); grayscale, RGBA and 16-bit images, and two images of
different sizes, work.

Different sizes are allowed: each image gets its own view field (detected in it; merged with the other
when they agree), the matches are in each image's own pixels, and RESULT.json then carries
``view_field_2``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.commands.autocalibrate import _read_image
from tests.reliability.conftest import run_cli

SAMPLE = "sample_projects/fisheye190_room/images/view_{}.jpg"
SIZE = 256


@pytest.fixture(scope="module")
def colour(tmp_path_factory):
    """The two sample fish-eye views at 256 x 256, 8-bit BGR, and their folder."""
    from pathlib import Path
    repo = Path(__file__).resolve().parents[2]
    folder = tmp_path_factory.mktemp("images")
    imgs = [cv2.resize(cv2.imread(str(repo / SAMPLE.format(k))), (SIZE, SIZE), interpolation=cv2.INTER_AREA)
            for k in (0, 1)]
    for k, im in enumerate(imgs):
        assert cv2.imwrite(str(folder / f"view_{k}.png"), im)
    return folder, imgs


def refused(run, path, word):
    assert run.code == 2, run.stderr
    line = run.error_line()
    assert str(path) in line and word in line, line


def test_not_an_image(colour, tmp_path):
    folder, _ = colour
    for name, content in (("notes.png", b"hello, not pixels"), ("empty.jpg", b""),
                          ("noise.jpg", b"\xff\xd8" + bytes(range(256)) * 4)):
        path = tmp_path / name
        path.write_bytes(content)
        out = tmp_path / "R.json"
        refused(run_cli("autocalibrate", path, folder / "view_1.png", "--out", out), path, "not a readable image")
        assert not out.exists()


def test_truncated_jpeg_and_png(colour, tmp_path):
    folder, imgs = colour
    ok, jpeg = cv2.imencode(".jpg", imgs[0])
    ok2, png = cv2.imencode(".png", imgs[0])
    assert ok and ok2
    for name, data in (("cut.jpg", jpeg.tobytes()), ("cut.png", png.tobytes())):
        whole = tmp_path / ("whole" + name[3:])
        whole.write_bytes(data)
        assert _read_image(whole).shape == (SIZE, SIZE, 3)  # the complete file reads
        path = tmp_path / name
        path.write_bytes(data[: len(data) * 2 // 3])
        out = tmp_path / "R.json"
        refused(run_cli("autocalibrate", path, folder / "view_1.png", "--out", out), path, "truncated")
        assert not out.exists()


def test_a_truncated_jpeg_with_an_end_marker_appended(colour, tmp_path):
    """Issue 18, defect 13: the cut file ends in FF D9 like a whole one; libjpeg decodes the rest as grey and
    only prints "Corrupt JPEG data" -- it was accepted and gave exit 3. Now exit 2 naming the file."""
    folder, imgs = colour
    ok, jpeg = cv2.imencode(".jpg", imgs[0])
    assert ok
    data = jpeg.tobytes()
    path = tmp_path / "cut_with_eoi.jpg"
    path.write_bytes(data[: len(data) // 2] + b"\xff\xd9")
    out = tmp_path / "R.json"
    run = run_cli("autocalibrate", path, folder / "view_1.png", "--out", out)
    refused(run, path, "corrupt")
    assert not out.exists()


def test_grayscale_rgba_and_16_bit_decode_to_the_same_pixels(colour, tmp_path):
    _, imgs = colour
    gray = cv2.cvtColor(imgs[0], cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(imgs[0], cv2.COLOR_BGR2BGRA))
    cv2.imwrite(str(tmp_path / "w.png"), imgs[0].astype(np.uint16) * 257)  # 16-bit, same intensities
    np.testing.assert_array_equal(_read_image(tmp_path / "g.png"), np.repeat(gray[:, :, None], 3, axis=2))
    np.testing.assert_array_equal(_read_image(tmp_path / "a.png"), imgs[0])
    np.testing.assert_array_equal(_read_image(tmp_path / "w.png"), imgs[0])


@pytest.mark.slow
def test_grayscale_with_a_larger_16_bit_rgba_image(colour, tmp_path):
    """Image 1 grayscale 8-bit; image 2 RGBA 16-bit and padded by 24 px on the left and 12 px on top:
    the calibration works and the second view field is the first moved by the padding."""
    _, imgs = colour
    cv2.imwrite(str(tmp_path / "g.png"), cv2.cvtColor(imgs[0], cv2.COLOR_BGR2GRAY))
    padded = cv2.copyMakeBorder(imgs[1], 12, 4, 24, 8, cv2.BORDER_CONSTANT, value=(0, 0, 0))
    cv2.imwrite(str(tmp_path / "w.png"), cv2.cvtColor(padded, cv2.COLOR_BGR2BGRA).astype(np.uint16) * 257)
    out = tmp_path / "R.json"
    run = run_cli("autocalibrate", tmp_path / "g.png", tmp_path / "w.png", "--out", out, "--quiet",
                  "--max-iterations", "300")
    assert run.code == 0, run.stderr
    doc = json.loads(out.read_text())
    assert doc["image_size"] == [SIZE, SIZE]
    c1 = np.array(doc["camera"]["view_field"]["center"])
    c2 = np.array(doc["view_field_2"]["center"])
    np.testing.assert_allclose(c2 - c1, [24.0, 12.0], atol=1.5)
    assert len(doc["inliers"]) >= 50 and doc["rms_reprojection_px"] < 2.0

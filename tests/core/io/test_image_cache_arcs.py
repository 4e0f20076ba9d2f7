"""The line arcs in the per-image cache of a project folder (core/io/image_cache.py, the line stage's step 1 in
core/pipeline/lines/multi_view_lines.py): a second run reads them and gives the same views, another image, camera or
option is detected again, a damaged entry is a warning and is detected again."""

from __future__ import annotations

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.features import curved_segments
from core.features.curved_segments import CurvedSegmentOptions
from core.io.image_cache import CACHE_DIR, ImageCache
from core.pipeline.lines import multi_view_lines
from core.pipeline.lines.multi_view_lines import LineStageOptions, view_arcs_of_images
from core.viewfield.precalibration import ViewField

H, W, R_MAX = 420, 430, 200.0
#: three great circles (camera frame) drawn as step edges in every image
NORMALS = np.array([[1.0, 0.2, 0.1], [0.1, 1.0, -0.3], [0.7, -0.7, 0.2]])
NORMALS /= np.linalg.norm(NORMALS, axis=1, keepdims=True)
OPTIONS = LineStageOptions(min_length_px=20, detection=CurvedSegmentOptions(min_chain_px=15))


def _camera(b: float = 0.25) -> Camera:
    theta_max = np.radians(95.0)
    return Camera(make_model("fisheye_asin"), np.array([b * R_MAX / np.sin(b * theta_max), b]),
                  ViewField.circle((W - 1) / 2.0, (H - 1) / 2.0, R_MAX))


def _image(camera: Camera, normals: np.ndarray = NORMALS) -> np.ndarray:
    """Each pixel's ray r gets the brightness of the sign pattern of (n_k . r): edges on the circles n_k . r = 0
    (2 x 2 supersampled, as tests/core/features/test_curved_segments.py draws them)."""
    ys, xs = np.mgrid[0:2 * H, 0:2 * W]
    rays = camera.pixels_to_rays(np.stack([(xs + 0.5) / 2 - 0.5, (ys + 0.5) / 2 - 0.5], axis=-1).reshape(-1, 2))
    levels = (rays @ normals.T > 0) @ (2.0 ** np.arange(3))
    grey = np.where(np.all(np.isfinite(rays), axis=1), 40 + 170 * ((levels * 0.6180339) % 1.0), 0.0)
    grey = grey.reshape(H, 2, W, 2).mean(axis=(1, 3))
    return np.repeat(grey[:, :, None], 3, axis=2).astype(np.uint8)


def _views(images, cameras, cache):
    n = len(images)
    return view_arcs_of_images(images, cameras, np.repeat(np.eye(3)[None], n, 0), np.zeros((n, 3)), OPTIONS, cache)


def _forbid_detection(monkeypatch):
    def fail(*_args, **_kwargs):
        raise AssertionError("the arcs were detected again although the cache holds them")

    monkeypatch.setattr(multi_view_lines, "detect_great_circles", fail)


def _same_views(a, b) -> None:
    for u, v in zip(a, b):
        for name in ("normals", "first", "last", "support"):
            np.testing.assert_array_equal(getattr(u, name), getattr(v, name))
        assert len(u.pixels) == len(v.pixels)
        for p, q in zip(u.pixels, v.pixels):
            np.testing.assert_array_equal(p, q)
        np.testing.assert_array_equal(u.edges.edges, v.edges.edges)


def test_a_second_run_reads_the_arcs_and_gives_the_same_views(tmp_path, monkeypatch):
    camera = _camera()
    drawn = [NORMALS, NORMALS[:, [1, 0, 2]]]
    images = [_image(camera, normals) for normals in drawn]
    first = _views(images, [camera] * 2, ImageCache(tmp_path))
    # the three circles are found (each within a degree of its plane), so the cache holds real arcs
    for view, normals in zip(first, drawn):
        angle = np.degrees(np.arccos(np.clip(np.abs(view.normals @ normals.T), 0, 1)))
        assert np.all(angle.min(axis=0) < 1.0), angle.min(axis=0)
    assert len(list((tmp_path / CACHE_DIR).glob("arcs-*.npz"))) == 2
    _forbid_detection(monkeypatch)
    cache = ImageCache(tmp_path)
    second = _views(images, [camera] * 2, cache)
    assert (cache.hits, cache.misses, cache.warnings) == (2, 0, [])
    _same_views(first, second)          # the edge map of step 6 is there too, computed again


@pytest.mark.parametrize("change", ["image", "camera", "view field", "options"])
def test_another_image_camera_or_option_is_detected_again(tmp_path, change):
    camera = _camera()
    image = _image(camera)
    _views([image], [camera], ImageCache(tmp_path))
    options = OPTIONS
    if change == "image":
        image = image.copy()
        image[H // 2, W // 2] ^= 1                         # one pixel
    elif change == "camera":                                # a lens coefficient in its 12th digit
        camera = camera.with_params(camera.params * np.array([1.0, 1.0 + 1e-12]))
    elif change == "view field":
        camera = Camera(camera.model, camera.params, ViewField.circle((W - 1) / 2.0 + 0.5, (H - 1) / 2.0, R_MAX))
    else:
        options = LineStageOptions(min_length_px=20, detection=CurvedSegmentOptions(min_chain_px=15, canny_high=90.0))
    cache = ImageCache(tmp_path)
    view_arcs_of_images([image], [camera], np.eye(3)[None], np.zeros((1, 3)), options, cache)
    assert (cache.hits, cache.misses) == (0, 1)
    assert len(list((tmp_path / CACHE_DIR).glob("arcs-*.npz"))) == 2       # stored beside the first


def test_a_damaged_entry_is_a_warning_and_is_detected_again(tmp_path):
    camera = _camera()
    images = [_image(camera)]
    first = _views(images, [camera], ImageCache(tmp_path))
    (entry,) = (tmp_path / CACHE_DIR).glob("arcs-*.npz")
    entry.write_bytes(entry.read_bytes()[:200])            # truncated
    cache = ImageCache(tmp_path)
    again = _views(images, [camera], cache)
    assert cache.hits == 0 and len(cache.warnings) == 1 and "damaged" in cache.warnings[0], cache.warnings
    _same_views(first, again)
    cache = ImageCache(tmp_path)                            # written again: read back whole
    _views(images, [camera], cache)
    assert (cache.hits, cache.warnings) == (1, [])


def test_arcs_whose_arrays_do_not_fit_together_are_a_warning(tmp_path):
    camera = _camera()
    images = [_image(camera)]
    first = _views(images, [camera], ImageCache(tmp_path))
    (entry,) = (tmp_path / CACHE_DIR).glob("arcs-*.npz")
    with np.load(entry) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["pixel_counts"] = arrays["pixel_counts"] + 1    # the counts no longer add up to the pixels
    np.savez(entry, **arrays)
    cache = ImageCache(tmp_path)
    again = _views(images, [camera], cache)
    assert cache.hits == 0 and len(cache.warnings) == 1 and "damaged" in cache.warnings[0], cache.warnings
    _same_views(first, again)


def test_without_a_cache_every_run_detects(monkeypatch):
    camera = _camera()
    calls = []
    detect = curved_segments.detect_great_circles
    monkeypatch.setattr(multi_view_lines, "detect_great_circles", lambda *a, **k: calls.append(1) or detect(*a, **k))
    _views([_image(camera)] * 2, [camera] * 2, None)
    _views([_image(camera)] * 2, [camera] * 2, None)
    assert len(calls) == 4

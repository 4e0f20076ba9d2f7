"""The per-image cache of a project folder (core/io/image_cache.py) as the reconstruction uses it: a second run takes
the features and the view-field detections from it, a changed image or option is detected again, a damaged entry is
ignored with a warning."""

from __future__ import annotations

import numpy as np
import pytest

from core.features.guided import STRONG_FEATURES
from core.io.image_cache import CACHE_DIR, ImageCache, _features_key, image_digest
from core.parallel import SerialExecutor
from core.pipeline.multi_view import sequence_project
from core.pipeline.multi_view.sequence_project import detect_all
from core.viewfield.detect import DetectOptions
from core.viewfield.joint import own_detections
from core.viewfield.precalibration import ViewField

H, W = 240, 320
VIEW_FIELD = ViewField.circle(159.5, 119.5, 105.0)


def _images(n: int = 3, seed: int = 0) -> list[np.ndarray]:
    """Textured disks (a lit view field on black) of H x W BGR: blobs SIFT finds, a boundary the detector finds."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    inside = np.hypot(xx - VIEW_FIELD.center[0], yy - VIEW_FIELD.center[1]) <= VIEW_FIELD.r_max
    out = []
    for _ in range(n):
        texture = rng.uniform(60, 250, (H // 8, W // 8))
        grey = np.kron(texture, np.ones((8, 8)))
        grey = np.where(inside, grey, 0.0).astype(np.uint8)
        out.append(np.repeat(grey[:, :, None], 3, axis=2))
    return out


def _forbid_detection(monkeypatch):
    def fail(_):
        raise AssertionError("an image was detected again although the cache holds its features")

    monkeypatch.setattr(sequence_project, "_detect_one", fail)


def test_second_run_takes_the_features_from_the_cache(tmp_path, monkeypatch):
    images = _images()
    digests = [image_digest(im) for im in images]
    vfs = [VIEW_FIELD] * len(images)
    first = detect_all(images, vfs, executor=SerialExecutor(), cache=ImageCache(tmp_path), digests=digests)
    assert all(len(f.xy) > 50 for f in first)
    assert len(list((tmp_path / CACHE_DIR).glob("features-*.npz"))) == len(images)
    _forbid_detection(monkeypatch)
    cache = ImageCache(tmp_path)
    second = detect_all(images, vfs, executor=SerialExecutor(), cache=cache, digests=digests)
    assert (cache.hits, cache.misses, cache.warnings) == (len(images), 0, [])
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        assert a.descriptors.dtype == b.descriptors.dtype and a.detector == b.detector


def test_a_changed_image_or_view_field_is_detected_again(tmp_path):
    images = _images()
    vfs = [VIEW_FIELD] * len(images)
    detect_all(images, vfs, executor=SerialExecutor(), cache=ImageCache(tmp_path),
               digests=[image_digest(im) for im in images])
    changed = [im.copy() for im in images]
    changed[1][100:110, 150:160] = 255          # ten by ten pixels of one image
    cache = ImageCache(tmp_path)
    feats = detect_all(changed, vfs, executor=SerialExecutor(), cache=cache,
                       digests=[image_digest(im) for im in changed])
    assert (cache.hits, cache.misses) == (2, 1)
    fresh = sequence_project._detect_one((changed[1], vfs[1]))
    np.testing.assert_array_equal(feats[1].xy, fresh.xy)     # the changed image's own features, not the old ones
    smaller = ViewField.circle(159.5, 119.5, 90.0)            # another view field: features of another mask
    cache = ImageCache(tmp_path)
    detect_all(images, [smaller] * len(images), executor=SerialExecutor(), cache=cache,
               digests=[image_digest(im) for im in images])
    assert (cache.hits, cache.misses) == (0, len(images))


def test_a_damaged_entry_is_ignored_with_a_warning_and_written_again(tmp_path):
    images = _images(2)
    digests = [image_digest(im) for im in images]
    vfs = [VIEW_FIELD] * 2
    first = detect_all(images, vfs, executor=SerialExecutor(), cache=ImageCache(tmp_path), digests=digests)
    entries = sorted((tmp_path / CACHE_DIR).glob("features-*.npz"))
    entries[0].write_bytes(entries[0].read_bytes()[:200])       # truncated
    entries[1].write_bytes(b"not a cache entry at all")
    cache = ImageCache(tmp_path)
    again = detect_all(images, vfs, executor=SerialExecutor(), cache=cache, digests=digests)
    assert cache.misses == 2 and len(cache.warnings) == 2
    assert all("damaged and was ignored" in w for w in cache.warnings)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.xy, b.xy)
    cache = ImageCache(tmp_path)                                 # the entries were written again
    detect_all(images, vfs, executor=SerialExecutor(), cache=cache, digests=digests)
    assert (cache.hits, cache.warnings) == (2, [])


def test_an_entry_of_the_right_format_but_wrong_arrays_is_a_warning(tmp_path):
    images = _images(1)
    digest = image_digest(images[0])
    cache = ImageCache(tmp_path)
    key = _features_key(digest, VIEW_FIELD, STRONG_FEATURES)
    cache.write(key, {"xy": np.zeros((5, 2)), "descriptors": np.zeros((4, 128), np.float32), "sizes": np.zeros(5),
                      "detector": np.array("sift")})          # 5 keypoints, 4 descriptors
    assert cache.features(digest, VIEW_FIELD, STRONG_FEATURES) is None
    assert len(cache.warnings) == 1 and "inconsistent shapes" in cache.warnings[0]


def test_view_field_detections_are_cached_and_a_failure_too(tmp_path, monkeypatch):
    images = _images(2) + [np.full((H, W, 3), 128, np.uint8)]     # a flat image: no boundary at all
    digests = [image_digest(im) for im in images]
    first = own_detections(images, DetectOptions(), ImageCache(tmp_path), digests)
    assert np.hypot(*np.subtract(first[0].view_field.center, VIEW_FIELD.center)) < 2.0
    assert abs(first[0].view_field.r_max - VIEW_FIELD.r_max) < 2.0
    assert isinstance(first[2], str) and first[2]                 # the failure's message

    def fail(*_, **__):
        raise AssertionError("detected again although the cache holds the detection")

    monkeypatch.setattr("core.viewfield.joint.detect_view_field", fail)
    cache = ImageCache(tmp_path)
    second = own_detections(images, DetectOptions(), cache)        # the digests computed inside
    assert cache.hits == 3
    assert second[2] == first[2]
    for a, b in zip(first[:2], second[:2]):
        np.testing.assert_allclose(a.view_field.center, b.view_field.center, atol=1e-9)
        np.testing.assert_allclose(a.view_field.semi_axes, b.view_field.semi_axes, atol=1e-9)
        np.testing.assert_array_equal(a.boundary_points, b.boundary_points)
        assert (a.confidence, a.method, a.messages) == (b.confidence, b.method, b.messages)
        assert len(a.candidates) == len(b.candidates)


def test_a_folder_that_cannot_be_written_warns_once(tmp_path):
    (tmp_path / CACHE_DIR).write_text("a file where the cache folder would be")
    images = _images(2)
    cache = ImageCache(tmp_path)
    feats = detect_all(images, [VIEW_FIELD] * 2, executor=SerialExecutor(), cache=cache,
                       digests=[image_digest(im) for im in images])
    assert all(len(f.xy) > 50 for f in feats)
    assert len(cache.warnings) == 1 and "cannot be written" in cache.warnings[0]


@pytest.mark.parametrize("shape", [(4, 5), (4, 5, 3)])
def test_the_digest_depends_on_every_pixel_and_the_shape(shape):
    a = np.zeros(shape, np.uint8)
    b = a.copy()
    b.flat[-1] = 1
    assert image_digest(a) != image_digest(b)
    assert image_digest(a) != image_digest(a.reshape(-1))
    assert image_digest(a) == image_digest(a.copy())


def test_features_of_other_options_are_detected_and_cached_apart(tmp_path):
    """detect_all with a keypoint cap (``options``, FeatureOptions.max_features) keeps at most that many per image,
    a subset of the uncapped ones (SIFT keeps the strongest), matches with them, and its cache entries never stand
    in for the default's."""
    from dataclasses import replace

    from core.pipeline.multi_view.sequence_project import match_all_pairs

    images = _images()
    digests = [image_digest(im) for im in images]
    vfs = [VIEW_FIELD] * len(images)
    capped = replace(STRONG_FEATURES, max_features=40)
    few = detect_all(images, vfs, executor=SerialExecutor(), cache=ImageCache(tmp_path), digests=digests,
                     options=capped)
    cache = ImageCache(tmp_path)
    full = detect_all(images, vfs, executor=SerialExecutor(), cache=cache, digests=digests)
    assert (cache.hits, cache.misses) == (0, len(images))
    for a, b in zip(few, full):
        assert 0 < len(a.xy) <= 40 < len(b.xy)
        assert {tuple(p) for p in np.round(a.xy, 6)} <= {tuple(p) for p in np.round(b.xy, 6)}
    matches = match_all_pairs(images, vfs, len(images), features=few, executor=SerialExecutor(), options=capped)
    for (i, j), xy in matches.items():
        assert len(xy) <= 40 and {tuple(p) for p in np.round(xy[:, :2], 6)} <= {tuple(p) for p in np.round(few[i].xy, 6)}

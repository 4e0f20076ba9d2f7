"""Resampling through remap tables (anti-aliasing where the view shrinks the image) and keeping the tables."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.remap import (EquirectangularView, PerspectiveView, RemapError, TablesCache, cached_remap_tables,
                        read_tables_npz, remap_image, remap_tables, write_tables_npz)
from core.remap.resample import pyramid_levels
from core.viewfield.precalibration import ViewField

SIZE = (800, 800)


def fisheye() -> Camera:
    model = make_model("equisolid")
    return Camera(model, model.initial_params(380.0, math.radians(95.0)), ViewField.circle(400.0, 400.0, 380.0))


def stripes(period_px: float) -> np.ndarray:
    x = np.arange(SIZE[0])
    row = (127.5 + 127.5 * np.cos(2 * np.pi * x / period_px)).astype(np.uint8)
    return np.repeat(row[None, :], SIZE[1], axis=0)


def test_shrinking_view_does_not_alias_fine_texture():
    """Stripes of 2.5 input px seen 4-5 times smaller are finer than the output's pixels: the honest view is
    their mean grey, while plain sampling turns them into coarse moire."""
    camera = fisheye()
    view = PerspectiveView(fov_deg=100.0, size=(80, 60))
    tables = remap_tables(camera, view, SIZE)
    assert tables.scale[tables.mask].min() > 3.0 and pyramid_levels(tables) >= 2
    image = stripes(2.5)
    for method in ("bilinear", "lanczos"):
        aliased = remap_image(image, tables, method=method, antialias=False).astype(float)
        smooth = remap_image(image, tables, method=method).astype(float)
        assert aliased.std() > 20.0
        assert smooth.std() < 0.25 * aliased.std()
        assert abs(smooth.mean() - 127.5) < 5.0


def test_enlarging_view_reads_the_image_once_and_keeps_detail():
    camera = fisheye()
    tables = remap_tables(camera, PerspectiveView(fov_deg=40.0, size=(400, 300)), SIZE)
    assert pyramid_levels(tables) == 0
    image = stripes(12.0)
    out = remap_image(image, tables)
    expected = cv2.remap(image, tables.map_x, tables.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert np.array_equal(out, expected)
    assert out.std() > 60.0


def test_masked_pixels_get_the_fill_and_dtypes_are_kept():
    camera = fisheye()
    tables = remap_tables(camera, EquirectangularView(size=(180, 90)), SIZE)
    colour = np.full((SIZE[1], SIZE[0], 3), 200, np.uint16)
    out = remap_image(colour, tables, method="lanczos", fill=7)
    assert out.dtype == np.uint16 and out.shape == (90, 180, 3)
    assert np.all(out[~tables.mask] == 7) and np.all(out[tables.mask] == 200)
    with pytest.raises(RemapError, match="800 x 800"):
        remap_image(np.zeros((10, 10), np.uint8), tables)
    with pytest.raises(RemapError, match="cubic"):
        remap_image(colour, tables, method="cubic")


def test_cache_gives_the_same_tables_and_new_ones_for_another_view(tmp_path):
    camera = fisheye()
    cache = TablesCache(folder=tmp_path / "maps")
    view = PerspectiveView(fov_deg=90.0, size=(64, 48))
    first = cache.get(camera, view, SIZE)
    assert cache.get(camera, view, SIZE) is first and (cache.hits, cache.misses) == (1, 1)
    other = cache.get(camera, PerspectiveView(fov_deg=90.0, size=(64, 48), yaw_deg=5.0), SIZE)
    assert other.key != first.key and cache.misses == 2
    assert cache.get(camera, view, (800, 801)).key != first.key          # another image size, other tables
    # a later run with the same folder reads the files instead of computing
    later = TablesCache(folder=tmp_path / "maps")
    again = later.get(camera, view, SIZE)
    assert (later.hits, later.misses) == (1, 0)
    assert np.array_equal(again.map_x, first.map_x) and np.array_equal(again.mask, first.mask)
    # a damaged file is made again
    (tmp_path / "maps" / f"{first.key}.npz").write_bytes(b"not a zip")
    fresh = TablesCache(folder=tmp_path / "maps")
    assert np.array_equal(fresh.get(camera, view, SIZE).map_y, first.map_y) and fresh.misses == 1
    assert cached_remap_tables(camera, view, SIZE) is cached_remap_tables(camera, view, SIZE)


def test_memory_cache_forgets_the_least_recently_used():
    camera = fisheye()
    views = [PerspectiveView(fov_deg=90.0, size=(64, 48), yaw_deg=float(k)) for k in range(3)]
    one = remap_tables(camera, views[0], SIZE).nbytes
    cache = TablesCache(max_bytes=2 * one)
    for v in views:
        cache.get(camera, v, SIZE)
    assert len(cache) == 2
    cache.get(camera, views[0], SIZE)
    assert cache.misses == 4


def test_maps_file_is_what_cv2_remap_takes(tmp_path):
    camera = fisheye()
    tables = remap_tables(camera, PerspectiveView(fov_deg=60.0, size=(120, 90)), SIZE)
    path = tmp_path / "MAPS.npz"
    write_tables_npz(path, tables, {"note": "test"})
    maps = np.load(path)                              # what a user does with the file
    image = stripes(9.0)
    mine = cv2.remap(image, maps["map_x"], maps["map_y"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert np.array_equal(mine, remap_image(image, tables, antialias=False))
    back, description = read_tables_npz(path)
    assert back.key == tables.key and back.image_size == SIZE and description == {"note": "test"}
    np.savez(tmp_path / "bad.npz", map_x=maps["map_x"])
    with pytest.raises(RemapError, match="bad.npz: missing array 'map_y'"):
        read_tables_npz(tmp_path / "bad.npz")

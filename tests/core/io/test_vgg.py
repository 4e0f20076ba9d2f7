"""The Oxford VGG line-data reader (core/io/vgg.py) on the shared data and on broken copies."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.lines import plucker_from_points
from core.io.vgg import read_vgg_lines
from core.solvers.line_triangulation import squared_distances


def test_model_house(shared_data):
    data = read_vgg_lines(shared_data / "vgg" / "model_house")
    assert data.view_names == tuple(f"house.{i:03d}" for i in range(10))
    assert data.P.shape == (10, 3, 4) and data.segments.shape == (30, 10, 4)
    seen = data.visible.sum(axis=1)
    assert seen.min() >= 5 and seen.max() == 10 and data.dropped == 0
    # model_house's extra columns are dropped: first segment of house.000 is "330.21 283.428 594.949 219.914 ..."
    first = np.loadtxt(shared_data / "vgg" / "model_house" / "house.000.lines")[0, :4]
    row = np.flatnonzero(data.visible[:, 0])[0]
    assert np.allclose(data.segments[row, 0], first)
    # the given 3D segments reproject to the segments (README: median about 0.1-0.4 px)
    l3d = np.loadtxt(shared_data / "vgg" / "model_house" / "house.l3d")
    d2 = squared_distances(data.P, plucker_from_points(l3d[:, :3], l3d[:, 3:]), data.segments, data.visible)
    assert np.sqrt(np.median(d2[data.visible] / 2)) < 1.0


def test_merton_names_and_corridor(shared_data):
    merton = read_vgg_lines(shared_data / "vgg" / "merton1")
    assert merton.view_names == ("001", "002", "003") and merton.segments.shape == (295, 3, 4)
    assert merton.visible.all()
    corridor = read_vgg_lines(shared_data / "vgg" / "corridor")
    assert corridor.view_names[0] == "bt.000" and corridor.segments.shape == (69, 11, 4)


@pytest.fixture()
def house_copy(shared_data, tmp_path):
    src = shared_data / "vgg" / "model_house"
    dst = tmp_path / "house"
    dst.mkdir()
    for p in src.iterdir():
        if p.is_file() and (p.suffix in (".P", ".lines") or p.name.endswith("nview-lines")):
            shutil.copy(p, dst / p.name)
    return dst


def test_missing_star_and_minus_one_are_the_same(house_copy):
    nview = house_copy / "house.nview-lines"
    a = read_vgg_lines(house_copy)
    nview.write_text(nview.read_text().replace("*", "-1"))
    b = read_vgg_lines(house_copy)
    assert np.array_equal(a.visible, b.visible) and np.array_equal(a.segments, b.segments)


@pytest.mark.parametrize("file, mutate, message", [
    ("house.003.lines", lambda t: t.replace("\n", "\n1.0 2.0 abc 4.0\n", 1), r"house\.003\.lines:2: not a number"),
    ("house.003.lines", lambda t: t.replace("\n", "\n1.0 2.0\n", 1), r"house\.003\.lines:2: expected at least 4"),
    ("house.001.P", lambda t: "\n".join(t.splitlines()[:2]), r"house\.001\.P: expected 3 rows"),
    ("house.nview-lines", lambda t: t + "1 2 3\n", r"house\.nview-lines:31: expected 10 columns"),
    ("house.nview-lines", lambda t: t + "999 * * * * * * * * 1\n", r"house\.nview-lines:31: index 999 out of range"),
    ("house.nview-lines", lambda t: t + "x * * * * * * * * 1\n", r"house\.nview-lines:31: column 1"),
])
def test_malformed_input_names_the_file_and_line(house_copy, file, mutate, message):
    path = house_copy / file
    path.write_text(mutate(path.read_text()))
    with pytest.raises(InputError, match=message):
        read_vgg_lines(house_copy)


def test_missing_files(house_copy, tmp_path):
    (house_copy / "house.004.lines").unlink()
    with pytest.raises(InputError, match=r"house\.004\.lines: missing"):
        read_vgg_lines(house_copy)
    with pytest.raises(InputError, match="not a folder"):
        read_vgg_lines(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"\*\.P"):
        read_vgg_lines(empty)

"""Atomic writes: complete or absent, and no litter from writes that were killed."""

import os

import pytest

from core.io.atomic import atomic_write_json, atomic_write_text


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "result.json"
    atomic_write_json(target, {"v": 1})
    with pytest.raises(ValueError):
        atomic_write_json(target, {"v": float("nan")})  # NaN is not JSON: refused before anything is renamed
    assert target.read_text().strip().endswith("}") and '"v": 1' in target.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_temporaries_of_a_killed_write_are_removed_by_the_next_write(tmp_path):
    target = tmp_path / "project.json"
    stale = tmp_path / ".project.json.abc123.tmp"  # what mkstemp leaves when the process is killed mid-write
    stale.write_text("half")
    other = tmp_path / ".arrays.npz.zz.tmp"  # another file's temporary is not ours to delete
    other.write_text("x")
    atomic_write_text(target, "complete\n")
    assert target.read_text() == "complete\n"
    assert not stale.exists() and other.exists()


def test_new_files_are_readable_by_others_like_ordinary_files(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "x")
    assert os.stat(target).st_mode & 0o777 == 0o644

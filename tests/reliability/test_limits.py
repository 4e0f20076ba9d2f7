"""Issue 18, defects 3, 4 and 7: resource limits (core/io/limits.py) are checked before the memory they guard
is allocated. Small files that stated huge sizes (a 30000 x 30000 PNG of a few bytes, a zip bomb, an npy
header of 1e15 elements, n_images of 1e9, image_size of 60000 x 60000) took gigabytes or crashed; now each
is exit 2 naming the file and the limit, and the process stays small."""

from __future__ import annotations

import json
import resource
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from core.io import limits
from tests.reliability.conftest import refused, run_cli

REPO = Path(__file__).resolve().parents[2]
OMNISFM = REPO / ".venv" / "bin" / "omnisfm"


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A valid PNG signature, an IHDR chunk stating ``width`` x ``height`` grey pixels, an empty IDAT and
    IEND: about 60 bytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))
    return path


def _zip_bomb(path: Path, key: str, n_bytes: int) -> None:
    """An npz whose member ``key`` is a float64 array of ``n_bytes`` zero bytes, deflated (1000:1)."""
    header = {"descr": "<f8", "fortran_order": False, "shape": (n_bytes // 8,)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, z.open(f"{key}.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        block = bytes(1 << 22)
        for _ in range(n_bytes // len(block)):
            f.write(block)


def _side_file(project: Path) -> Path:
    return project / json.loads((project / "project.json").read_text())["arrays"]


def test_a_huge_png_is_refused_from_its_header(tmp_path):
    big = _png_header_only(tmp_path / "big.png", 30000, 30000)
    line = refused(run_cli("autocalibrate", big, big, "--quiet"), big)
    assert "30000 x 30000" in line and "megapixels" in line


def test_a_zip_bomb_side_file_is_refused_before_decompression(project):
    side = _side_file(project)
    _zip_bomb(side, "points3d", 2 * limits.MAX_ARRAYS_BYTES)
    assert side.stat().st_size < 2_000_000
    line = refused(run_cli("export", project, "--ply", project.parent / "o.ply"), side.name)
    assert "limit" in line


def test_an_npy_header_of_1e15_elements_is_refused(project):
    side = _side_file(project)
    with zipfile.ZipFile(side, "w") as z, z.open("points3d.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False,
                                                 "shape": (10**15 // 3, 3)})
        f.write(bytes(64))
    line = refused(run_cli("export", project, "--ply", project.parent / "o.ply"), side.name, "points3d")
    assert "shape" in line


@pytest.mark.parametrize("n", [10**9, 10**10])
def test_n_images_above_the_limit(tmp_path, matches_doc, n):
    _, doc = matches_doc
    pairs = tmp_path / "PAIRS.json"
    pairs.write_text(json.dumps({"n_images": n, "image_size": doc["image_size"], "view_field": doc["view_field"],
                                 "pairs": [{"i": 0, "j": 1, "matches": doc["matches"]}]}))
    line = refused(run_cli("reconstruct", "--pairs", pairs, "--quiet"), pairs, "n_images")
    assert str(limits.MAX_IMAGES) in line


@pytest.mark.parametrize("size", [[60000, 60000], [10**12, 10**12]])
def test_an_image_size_above_the_limit_leaves_no_project(tmp_path, matches_doc, size):
    _, doc = matches_doc
    path = tmp_path / "big.json"
    path.write_text(json.dumps(dict(doc, image_size=size, view_field=dict(doc["view_field"]))))
    target = tmp_path / "DIR"
    line = refused(run_cli("autocalibrate", "--matches", path, "--save-project", target, "--quiet"), path,
                   "image_size")
    assert "megapixels" in line
    assert not target.exists()


def test_matches_above_the_cap_are_subsampled_with_a_warning(tmp_path, matches_doc, monkeypatch):
    from app.commands.autocalibrate import read_matches_file

    _, doc = matches_doc
    rows = doc["matches"] * 5  # 375 rows
    path = tmp_path / "many.json"
    path.write_text(json.dumps(dict(doc, matches=rows)))
    monkeypatch.setattr(limits, "MAX_MATCHES_PER_PAIR", 100)
    warnings: list[str] = []
    matches, *_ = read_matches_file(path, seed=3, warnings=warnings)
    assert matches.shape == (100, 4)
    assert len(warnings) == 1 and "375 matches" in warnings[0] and "100" in warnings[0]
    every = {tuple(r) for r in np.asarray(rows, float)}
    assert all(tuple(r) in every for r in matches)  # rows of the file, not made up
    again, *_ = read_matches_file(path, seed=3, warnings=[])
    assert np.array_equal(matches, again)  # deterministic
    monkeypatch.setattr(limits, "MAX_MATCHES_PER_PAIR", 1000)
    all_rows, *_ = read_matches_file(path, seed=3, warnings=warnings)
    assert len(all_rows) == 375 and len(warnings) == 1  # below the cap nothing is dropped


def _peak_mib(*args) -> tuple[int, float, str]:
    """Exit code, peak resident memory (MiB) and stderr of ``omnisfm ARGS`` in a child of a fresh child, so
    that ``RUSAGE_CHILDREN`` holds only that run."""
    probe = ("import resource, subprocess, sys\n"
             "r = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
             "sys.stderr.write(r.stderr)\n"
             "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")
    run = subprocess.run([sys.executable, "-c", probe, str(OMNISFM), *map(str, args)], capture_output=True,
                         text=True, timeout=600, cwd=REPO)
    code, kib = run.stdout.split()
    return int(code), int(kib) / 1024, run.stderr


def test_small_hostile_inputs_stay_under_2_gb(tmp_path, matches_doc):
    _, doc = matches_doc
    big = _png_header_only(tmp_path / "big.png", 30000, 30000)
    bomb_project = tmp_path / "bomb"
    bomb_project.mkdir()
    (bomb_project / "project.json").write_text(json.dumps({"format_version": 2, "name": "b", "images": [],
                                                           "arrays": "arrays.npz"}))
    _zip_bomb(bomb_project / "arrays.npz", "point_obs", 3 * 1024**3 // 2)  # 1.5 GiB in 1.5 MB
    pairs = tmp_path / "PAIRS.json"
    pairs.write_text(json.dumps({"n_images": 10**9, "image_size": doc["image_size"],
                                 "view_field": doc["view_field"], "pairs": [{"i": 0, "j": 1,
                                                                             "matches": doc["matches"]}]}))
    huge_size = tmp_path / "size.json"
    huge_size.write_text(json.dumps(dict(doc, image_size=[60000, 60000])))
    cases = [("autocalibrate", big, big, "--quiet"), ("export", bomb_project, "--ply", tmp_path / "o.ply"),
             ("reconstruct", "--pairs", pairs, "--quiet"),
             ("autocalibrate", "--matches", huge_size, "--save-project", tmp_path / "DIR", "--quiet")]
    for case in cases:
        assert all(Path(a).stat().st_size < 10_000_000 for a in case if isinstance(a, Path) and Path(a).is_file())
        code, peak, stderr = _peak_mib(*case)
        assert code == 2 and stderr.startswith("error:") and "limit" in stderr, (case, stderr)
        assert peak < 2048, (case, peak)

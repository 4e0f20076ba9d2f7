"""The public API of ``core``: cheap to import, every entry point documented, and the example of
the README run as it stands there (two real fish-eye images calibrated, a folder of three reconstructed),
judged against the OCamCalib calibration shipped with the images."""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import core
from tests.conftest import REPO
from tests.core.pipeline.two_view.test_real_pairs import ocamcalib_theta

README = REPO / "README.md"


def _blocks(language: str) -> list[str]:
    """The ``language`` code blocks of the README's section on the library."""
    text = README.read_text()
    section = text[text.index("## The library"):]
    section = section[:section.index("\n## ", 3)]
    return re.findall(rf"```{language}\n(.*?)```", section, flags=re.S)


def test_import_core_loads_no_subpackage():
    """``import core`` loads no subpackage, no scipy and no OpenCV: the entry points load on first use."""
    code = ("import sys, core; print(sorted(m for m in sys.modules if m.startswith(('core.', 'cv2', 'scipy'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == "['core.errors', 'core.lazy_exports']"


def test_every_entry_point_resolves_and_has_a_docstring_with_shapes():
    for name in core.__all__:
        doc = getattr(core, name).__doc__ or ""
        assert len(doc.split()) >= (5 if name.endswith("Error") else 12), f"core.{name} has no real docstring"
    arrays = ("autocalibrate_two_view", "autocalibrate_images", "detect_view_field", "Camera", "reconstruct_project",
              "write_ply", "make_two_view")
    for name in arrays:
        assert re.search(r"\(\w+, \d\)|\(H, W", getattr(core, name).__doc__), f"core.{name}: no shapes"
    with pytest.raises(AttributeError, match="no attribute 'calibrate'"):
        core.calibrate  # noqa: B018


@pytest.mark.slow
def test_the_library_example_runs_as_documented(shared_data, monkeypatch, tmp_path):
    (code,) = _blocks("python")
    (printed,) = _blocks("text")
    monkeypatch.chdir(REPO)
    monkeypatch.setattr("tempfile.mkdtemp", lambda *a, **k: str(tmp_path))
    out = io.StringIO()
    namespace: dict = {}
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), namespace)
    # the same lines as the documentation shows, numbers aside
    mask = lambda text: [re.sub(r"\d+(\.\d+)?", "#", ln) for ln in text.strip().splitlines()]  # noqa: E731
    assert mask(out.getvalue()) == mask(printed)

    pair, result, project, folder = (namespace[k] for k in ("pair", "result", "project", "folder"))
    calib = shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt"
    # the two images: a fish-eye seeing 80 degrees and more off-axis at the rim of its view field, with
    # theta(r) within the paper's accuracy of OCamCalib's at the inlier pixels
    assert pair.family == "fisheye"
    assert len(pair.inliers) > 100
    assert np.degrees(pair.camera.theta_of_r(np.array([pair.camera.r_max]))[0]) > 80.0
    px = pair.matches[pair.inlier_mask, :2]
    err = np.degrees(np.abs(np.arccos(np.clip(pair.camera.pixels_to_rays(px)[:, 2], -1, 1))
                            - ocamcalib_theta(px, calib)))
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 2.0

    # the folder: every view posed and saved with the points, its shared camera as good as the pair's
    assert result.n_images == 3 and len(result.points3d) > 100
    rec = core.load_project(folder).reconstruction
    assert rec is not None and rec.pose_valid.all() and np.all(np.isfinite(rec.translations()))
    assert len(rec.points3d) == len(result.points3d) and np.all(np.isfinite(rec.points3d))
    header = (folder / "points.ply").read_bytes().split(b"end_header")[0].decode("ascii")
    assert f"element vertex {len(rec.points3d) + 3}" in header  # the points and the three camera centres
    rays = result.camera.pixels_to_rays(px)  # the same lens: OCamCalib's theta at the pair's inlier pixels
    err = np.degrees(np.abs(np.arccos(np.clip(rays[:, 2], -1, 1)) - ocamcalib_theta(px, calib)))
    assert np.median(err) < 1.0 and np.percentile(err, 95) < 2.0

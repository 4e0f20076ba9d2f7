"""Fully automatic two-view autocalibration on real fish-eye images (../shared/data/omni/ocamcalib_fisheye2),
compared with the independent OCamCalib calibration shipped beside them (calib_results.txt, read here by
a small reader of its own; see ../shared/data/omni/README.md for the meaning of the polynomial)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_images


def ocamcalib_theta(pixels: np.ndarray, calib_path) -> np.ndarray:
    """Angle from the optical axis (rad) of pixels (N, 2) [x, y]: the ray of pixel (row, col) is
    (x', y', f(rho)) with (x', y') the affine-corrected offsets from the centre (row_c, col_c),
    [row; col] - c = [c d; e 1] [x'; y'], f the DIRECT polynomial, angle atan2(rho, -f(rho))."""
    rows = [ln.split() for ln in open(calib_path).read().splitlines() if ln.strip() and not ln.startswith("#")]
    ss = np.array([float(v) for v in rows[0][1:]])
    row_c, col_c = float(rows[2][0]), float(rows[2][1])
    c, d, e = (float(v) for v in rows[3])
    A = np.array([[c, d], [e, 1.0]])
    off = np.linalg.solve(A, np.stack([pixels[:, 1] - row_c, pixels[:, 0] - col_c]))
    rho = np.hypot(off[0], off[1])
    f = sum(a * rho ** k for k, a in enumerate(ss))
    return np.arctan2(rho, -f)


def test_ocamcalib_reader_is_plausible(shared_data):
    """The calibration's centre maps to the axis and its view-field circle (~286 px) to about 90 deg."""
    calib = shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt"
    th = ocamcalib_theta(np.array([[385.783141, 241.019976], [385.78 + 286.0, 241.02]]), calib)
    assert th[0] == pytest.approx(0.0, abs=1e-9)
    assert 80.0 < np.degrees(th[1]) < 100.0


@pytest.mark.slow
@pytest.mark.parametrize("pair", [(8, 15), (1, 5)])
def test_real_pair_against_ocamcalib(shared_data, pair):
    """Two pairs, from the two images only (view field, features, hierarchy in the matcher's support order,
    bundle adjustment, the matcher's two-view search through the first calibration, least-squares refinement
    of those matches, second run), against the issue's goals: >= 150 inliers, RMS reprojection <= 0.6 px after
    bundle adjustment, theta(r) within 1.5 deg of OCamCalib at every inlier pixel. Not every pair reaches them
    (``bench/autocal.py --real-only --all``: 15 of the 105 pairs meet all three with seed 0). 8-15 did not before
    the refinement (1.86 deg), 1-5 not before the refinement's Levenberg–Marquardt steps (139 inliers)."""
    folder = shared_data / "omni" / "ocamcalib_fisheye2"
    im1 = cv2.imread(str(folder / f"Fisheye2_{pair[0]}.jpg"))
    im2 = cv2.imread(str(folder / f"Fisheye2_{pair[1]}.jpg"))
    res = autocalibrate_images(im1, im2, fov_deg=180.0, camera="fisheye", options=TwoViewOptions(sigma_px=1.0))
    assert res.inlier_mask.sum() >= 150
    assert res.rms_reprojection_px <= 0.6
    px = res.matches[res.inlier_mask, :2]
    rays = res.camera.pixels_to_rays(px)
    err = np.degrees(np.abs(np.arccos(np.clip(rays[:, 2], -1, 1)) - ocamcalib_theta(px, folder / "calib_results.txt")))
    assert err.max() <= 1.5
    guided = res.steps[0]
    assert guided["name"].startswith("guided matching") and guided["guided"] > guided["tentative"]
    assert 150 <= guided["refined"] < guided["guided"]  # the refinement drops matches it cannot settle

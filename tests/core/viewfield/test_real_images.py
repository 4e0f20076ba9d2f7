"""View-field detection on the real images of ../shared/data/omni against hand measurements.

How the expected values were measured (by a person, not by this code): 40 x 40 px crops of the image at
the left, right, top and bottom boundary (and the diagonals) were enlarged 16x with a linear contrast
stretch and a labelled pixel grid, looked at in an image viewer, and the pixel where the intensity is
half-way across the boundary transition was read off at a few rows (or columns) per crop. A circle is
fitted to those hand-read points below (plain algebraic least squares, written out here). The
tolerances follow from how well the points could be read: the RMS residual of the hand points about
their own circle is given with each set; the sharp mirror edges (Kaidan, omnidir) and the 190-degree
lens read to about 1 px, the soft, vignetted rim of ocamcalib_fisheye2 (a 10-15 px ramp into the dark)
only to about 2 px, plus the ambiguity of where on that ramp "the edge" is.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.viewfield import DetectionResult, detect_view_field

# (x, y) pixels read by hand, pixel centres, (0, 0) = centre of the top-left pixel
HAND = {
    # soft rim; hand-point RMS about their circle 1.4 px. Rows 110-130 / 241 / 350-380, both sides.
    ("ocamcalib_fisheye2", "Fisheye2_3.jpg"): dict(tol_centre=3.5, tol_radius=3.5, points=[
        [100, 241], [124, 120], [128, 110], [124, 350], [127, 360], [131, 370], [136, 380],
        [670, 241], [639, 110], [643, 120], [646, 130], [648, 350], [646, 360], [641, 370]]),
    # circle visible left and right; RMS 0.7 px. Rows 110-130 / 240 / 340-370, both sides.
    ("ocamcalib_fisheye190", "Fisheye190deg2.jpg"): dict(tol_centre=2.0, tol_radius=2.0, points=[
        [67, 243], [651, 240], [96.5, 110], [93, 120], [89.5, 130], [619, 110], [623.5, 120], [627, 130],
        [85, 350], [89.5, 360], [94, 370], [633, 340], [630.5, 350], [627.5, 360], [622.5, 370]]),
    # inner edge of the dark mount ring (where the mirror's picture ends); RMS 1.1 px.
    # left/right at row 246, top/bottom at column 325, and the four diagonals.
    ("ocamcalib_kaidan_catadioptric", "KaidanOmni10.jpg"): dict(tol_centre=2.0, tol_radius=2.0, points=[
        [103, 246], [548, 246], [325, 23.5], [325, 469.5], [173, 80], [163.5, 90], [155.5, 100],
        [475, 80], [483.5, 90], [493.5, 100], [155.75, 390], [161, 400], [169, 410], [495.5, 390],
        [488.3, 400], [478.6, 410]]),
    # the faint edge between the mirror and the bright wall around it (the mirror circle leaves the
    # image at the top and bottom); on the right at row 300 the outer edge of a thin rim highlight.
    # Two low-contrast crops (upper left, lower right) and two ambiguous ones at the top were not used.
    # RMS 1.3 px.
    ("omnidir_catadioptric", "4.jpg"): dict(tol_centre=2.5, tol_radius=2.5, points=[
        [101.5, 436], [1161.3, 436], [1101.5, 190], [1104.5, 200], [1108, 210], [168, 690], [173, 700],
        [177, 710], [124.5, 280], [122, 290], [119.5, 300], [116.5, 310], [1144.5, 300], [114.5, 550],
        [115.5, 560], [117.5, 570], [1143.5, 550], [1143.5, 560], [1143, 570]]),
}

#: the first four images of each folder (name order by number) are used for the consistency checks
FIRST = {
    "ocamcalib_fisheye2": [f"Fisheye2_{i}.jpg" for i in range(1, 5)],
    "ocamcalib_fisheye190": [f"Fisheye190deg{i}.jpg" for i in range(1, 5)],
    "ocamcalib_kaidan_catadioptric": [f"KaidanOmni{i}.jpg" for i in range(1, 5)],
    "omnidir_catadioptric": [f"{i}.jpg" for i in range(1, 5)],
}
#: allowed spread of the centres (max distance from the folder median, px) and of the radii (relative)
SPREAD = {"ocamcalib_fisheye2": (5.0, 0.02), "ocamcalib_fisheye190": (5.0, 0.02),
          "ocamcalib_kaidan_catadioptric": (1.5, 0.01), "omnidir_catadioptric": (1.5, 0.01)}


def circle_through(points):
    """Algebraic least-squares circle x^2 + y^2 = 2 cx x + 2 cy y + k -> (cx, cy), r, residual RMS."""
    p = np.asarray(points, float)
    sol = np.linalg.lstsq(np.c_[2 * p, np.ones(len(p))], (p ** 2).sum(axis=1), rcond=None)[0]
    c = sol[:2]
    r = math.sqrt(sol[2] + c @ c)
    rms = math.sqrt(np.mean((np.hypot(*(p - c).T) - r) ** 2))
    return c, r, rms


@pytest.fixture(scope="module")
def detections(shared_data: Path) -> dict[tuple[str, str], DetectionResult]:
    names = {(folder, name) for folder, files in FIRST.items() for name in files} | set(HAND)
    out = {}
    for folder, name in sorted(names):
        path = shared_data / "omni" / folder / name
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert image is not None, f"cannot read {path}"
        out[folder, name] = detect_view_field(image)
    return out


@pytest.mark.parametrize("key", sorted(HAND), ids=lambda k: k[0])
def test_detection_matches_the_hand_measurement(detections, key):
    spec = HAND[key]
    centre, radius, rms = circle_through(spec["points"])
    assert rms < 1.6  # the hand points themselves lie on a circle
    vf = detections[key].view_field
    dc = math.hypot(vf.center[0] - centre[0], vf.center[1] - centre[1])
    assert dc <= spec["tol_centre"], f"{key}: centre {vf.center} vs hand {centre.round(2)}"
    # the view fields are circles to within 1 %: compare both semi-axes with the hand radius
    for axis in vf.semi_axes:
        assert abs(axis - radius) <= spec["tol_radius"], f"{key}: semi-axes {vf.semi_axes} vs hand r {radius:.2f}"


def test_fisheye2_centre_agrees_with_ocamcalib(detections, shared_data):
    """calib_results.txt gives the distortion centre as "row column" (0-based), i.e. (y, x)."""
    lines = [ln.strip() for ln in (shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt")
             .read_text().splitlines()]
    row, col = (float(v) for v in lines[lines.index('#center: "row" and "column", starting from 0 (C convention)')
                                        + 2].split())
    ocam = np.array([col, row])
    centres = np.array([detections["ocamcalib_fisheye2", n].view_field.center for n in FIRST["ocamcalib_fisheye2"]])
    assert np.linalg.norm(np.median(centres, axis=0) - ocam) <= 3.0, (centres, ocam)
    assert np.all(np.linalg.norm(centres - ocam, axis=1) <= 6.0), (centres, ocam)


@pytest.mark.parametrize("folder", sorted(FIRST))
def test_one_camera_one_view_field(detections, folder):
    """All images of a folder come from one camera: the view fields agree."""
    vfs = [detections[folder, n].view_field for n in FIRST[folder]]
    centres = np.array([v.center for v in vfs])
    radii = np.array([v.semi_axes for v in vfs]).ravel()
    max_centre, max_radius = SPREAD[folder]
    spread = np.linalg.norm(centres - np.median(centres, axis=0), axis=1).max()
    assert spread <= max_centre, f"{folder}: centres {centres.round(1).tolist()}"
    assert radii.max() - radii.min() <= max_radius * np.median(radii), f"{folder}: radii {radii.round(1).tolist()}"


def test_catadioptric_boundaries_are_the_mirror_edges(detections):
    """Kaidan: the inner edge of the dark ring, not its outer edge (~255 px) nor the lens circle.
    omnidir: the mirror, whose circle leaves the image at the top and bottom."""
    for name in FIRST["ocamcalib_kaidan_catadioptric"]:
        res = detections["ocamcalib_kaidan_catadioptric", name]
        assert "dark ring" in res.method
        assert res.view_field.r_max < 230
        assert any(abs(c.r_max - 255) < 5 for c in res.candidates)  # the ring's outer edge was seen too
    for name in FIRST["omnidir_catadioptric"]:
        res = detections["omnidir_catadioptric", name]
        assert 0.6 < res.coverage < 0.9
        assert res.inlier_fraction > 0.4

"""Strong matching on the real fish-eye images of ocamcalib_fisheye2, judged with their OCamCalib
calibration (rays from calib_results.txt, E by RANSAC, inliers at sqrt(eq. 11) <= 0.3 deg).

Thresholds sit a margin below the values bench/matching.py measured (docs/matching.md) on these
exact pairs: 2-3 and 14-15 are consecutive shots (58 and 87 deg of rotation), 3-12 is far apart.
"""

import math

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.diagnostics import match_diagnostics
from core.features.guided import STRONG_FEATURES, match_two_views
from core.features.points import FeatureOptions, detect_features, match_features
from core.geometry.essential import pose_from_essential
from core.geometry.rotations import rotation_angle
from core.io.ocamcalib import read_ocamcalib
from core.viewfield.precalibration import ViewField

# detect_view_field gives circles of radius 283-286 px centred within 2 px of this on these images
VIEW_FIELD = ViewField.circle(386.5, 240.0, 284.0)
SIZE = (748, 480)


@pytest.fixture(scope="module")
def folder(shared_data):
    return shared_data / "omni" / "ocamcalib_fisheye2"


@pytest.fixture(scope="module")
def ocam(folder):
    return read_ocamcalib(folder / "calib_results.txt")


def _image(folder, k):
    img = cv2.imread(str(folder / f"Fisheye2_{k}.jpg"), cv2.IMREAD_GRAYSCALE)
    assert img is not None, f"cannot read Fisheye2_{k}.jpg"
    return img


def test_ocamcalib_reader_agrees_with_the_files_own_inverse_polynomial(ocam):
    """cam2world (our reader) followed by OCamCalib's world2cam with the file's separately fitted
    inverse polynomial must return the pixel: that checks the row/column, affine and frame choices."""
    assert ocam.image_size == (748, 480) and ocam.poly[0] == pytest.approx(-206.3866)
    rng = np.random.default_rng(0)
    pix = np.c_[rng.uniform(120, 650, 400), rng.uniform(5, 475, 400)]
    q = ocam.pixels_to_rays(pix)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    xo, yo, zo = q[:, 1], q[:, 0], -q[:, 2]  # back to OCamCalib's frame
    norm = np.hypot(xo, yo)
    rho = np.polynomial.polynomial.polyval(np.arctan(zo / norm), np.array(ocam.inverse_poly))
    x, y = xo / norm * rho, yo / norm * rho
    c, d, e = ocam.affine
    row, col = x * c + y * d + ocam.center_rc[0], x * e + y + ocam.center_rc[1]
    assert np.max(np.hypot(col - pix[:, 0], row - pix[:, 1])) < 0.05  # px (measured 0.0014)
    # our camera frame: x along image x, y along image y, z forward
    centre = np.array([[ocam.center_rc[1], ocam.center_rc[0]]])
    np.testing.assert_allclose(ocam.pixels_to_rays(centre)[0], [0, 0, 1], atol=1e-9)
    right, below = ocam.pixels_to_rays(centre + [[100.0, 0.0], [0.0, 100.0]])
    assert right[0] > 0.4 and abs(right[1]) < 0.05 and below[1] > 0.4 and abs(below[0]) < 0.05


def test_malformed_calibration_is_refused(tmp_path):
    bad = tmp_path / "calib_results.txt"
    bad.write_text("#poly\n5 -200 0 0.002\n#inv\n2 1 2\n#c\n240 380\n#a\n1 0 0\n#s\n480 748\n")
    with pytest.raises(InputError, match="direct polynomial"):
        read_ocamcalib(bad)
    with pytest.raises(InputError, match="cannot read"):
        read_ocamcalib(tmp_path / "missing.txt")


@pytest.mark.slow
@pytest.mark.parametrize("pair", [(2, 3), (14, 15), (3, 12)])
def test_strong_matching_on_real_fisheye_pairs(folder, ocam, pair):
    i, j = pair
    img1, img2 = _image(folder, i), _image(folder, j)
    f1 = detect_features(img1, VIEW_FIELD, STRONG_FEATURES)
    f2 = detect_features(img2, VIEW_FIELD, STRONG_FEATURES)
    res = match_two_views(img1, img2, VIEW_FIELD, ocam, features=(f1, f2))
    assert res.guided
    d = match_diagnostics(res.matches.xy, ocam, VIEW_FIELD, SIZE, scores=res.matches.scores)
    first = match_diagnostics(res.tentative.xy, ocam, VIEW_FIELD, SIZE, scores=res.tentative.scores)
    # measured (2-3, 14-15, 3-12; bench/matching.py): 677/667/504 guided matches, inlier ratio
    # 0.76/0.73/0.79, fewest inliers in a ring 77/74/112, guided / tentative inliers 2.9/12/5.5
    assert d.n_tentative >= 350
    assert d.inlier_ratio >= 0.6
    assert d.ring_inliers.min() >= 30 and d.all_rings_covered
    assert d.n_inliers >= 1.3 * first.n_inliers  # the issue asks for +30 %
    # one-to-one: no pixel of either image is used twice
    assert len(np.unique(np.round(res.matches.xy[:, :2], 2), axis=0)) == d.n_tentative
    assert len(np.unique(np.round(res.matches.xy[:, 2:], 2), axis=0)) == d.n_tentative


@pytest.mark.slow
def test_guided_matches_beat_plain_sift_and_follow_the_right_model(folder, ocam):
    """Pair 2-3: plain SIFT (FeatureOptions(), chosen without any E) gives 77 inliers of 123
    matches; the strong matcher must give far more, and its final E the same rotation."""
    img1, img2 = _image(folder, 2), _image(folder, 3)
    res = match_two_views(img1, img2, VIEW_FIELD, ocam,
                          features=(detect_features(img1, VIEW_FIELD, STRONG_FEATURES),
                                    detect_features(img2, VIEW_FIELD, STRONG_FEATURES)))
    d = match_diagnostics(res.matches.xy, ocam, VIEW_FIELD, SIZE, scores=res.matches.scores)
    base_opt = FeatureOptions()
    base = match_features(detect_features(img1, VIEW_FIELD, base_opt), detect_features(img2, VIEW_FIELD, base_opt),
                          base_opt)
    db = match_diagnostics(base.xy, ocam, VIEW_FIELD, SIZE, scores=base.scores)
    assert db.n_inliers >= 40  # the plain matches carry a model of their own (measured 77)
    assert d.n_inliers >= 3 * db.n_inliers  # measured 460 vs 77

    def rotation(xy, diag):
        inl = xy[diag.inlier_mask]
        return pose_from_essential(diag.E, ocam.pixels_to_rays(inl[:, :2]), ocam.pixels_to_rays(inl[:, 2:]))[0]

    # measured 0.7 deg apart (of a 58 deg rotation); a spurious E would differ by tens of degrees
    gap = math.degrees(rotation_angle(rotation(res.matches.xy, d).T @ rotation(base.xy, db)))
    assert gap < 2.0

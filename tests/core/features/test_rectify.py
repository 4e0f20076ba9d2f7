"""Locally rectified views: the resampling tables agree with the camera, keypoints map back right."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.features.points import FeatureOptions, match_features
from core.features.rectify import RectifyOptions, detect_rectified, rectified_views, view_rotations
from core.viewfield.precalibration import ViewField

VF = ViewField.circle(386.5, 240.0, 284.0)
NOMINAL = Camera(make_model("equiangular", theta_max=math.radians(92.5), r_max=VF.r_max), [], VF)


@pytest.fixture(scope="module")
def image(shared_data):
    img = cv2.imread(str(shared_data / "omni" / "ocamcalib_fisheye2" / "Fisheye2_3.jpg"), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    return img


def test_views_are_rotations_and_tables_follow_the_camera():
    opts = RectifyOptions()
    Rs = view_rotations(opts)
    assert len(Rs) == 1 + opts.n_side
    for R in Rs:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    tilts = [math.degrees(math.acos(R[2, 2])) for R in Rs[1:]]
    np.testing.assert_allclose(tilts, opts.tilt_deg)
    views = rectified_views(NOMINAL, VF, opts)
    rng = np.random.default_rng(0)
    for v in views:
        s = v.map_xy.shape[0]
        pts = rng.uniform(0, s - 1, size=(300, 2))
        ys, xs = np.floor(pts[:, 1]).astype(int), np.floor(pts[:, 0]).astype(int)
        ok = v.valid[ys, xs] & v.valid[ys + 1, xs + 1] & v.valid[ys, xs + 1] & v.valid[ys + 1, xs]
        direct, _ = NOMINAL.rays_to_pixels(v.rays_of(pts[ok]))
        # bilinear interpolation of a smooth map over one view pixel (< 2 fish-eye px): tiny error
        np.testing.assert_allclose(v.to_image_pixels(pts[ok]), direct, atol=0.05)
        assert ok.sum() > 50


def test_rectified_keypoints_follow_a_known_rotation_of_the_image(image):
    """Rotating the fish-eye image about the view-field centre rotates every keypoint with it."""
    h, w = image.shape
    M = cv2.getRotationMatrix2D(VF.center, 30.0, 1.0)
    rotated = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR)
    opts = FeatureOptions(contrast_threshold=0.01, clahe_clip=3.0)
    f1 = detect_rectified(image, NOMINAL, VF, opts)
    f2 = detect_rectified(rotated, NOMINAL, VF, opts)
    assert len(f1.xy) > 300 and np.all(VF.contains(f1.xy, margin=opts.margin_px))
    # overlapping views do not duplicate keypoints (one owner view per ray): a corner found in two
    # views would map back to nearly (not exactly: SIFT's orientation twins are exact) the same pixel.
    # Measured 2% of such close pairs (1.1% on the fish-eye image itself); without ownership the
    # views' overlaps would double a large part of the keypoints.
    pairs = cKDTree(f1.xy).query_pairs(1.5, output_type="ndarray")
    gap = np.linalg.norm(f1.xy[pairs[:, 0]] - f1.xy[pairs[:, 1]], axis=1)
    assert np.count_nonzero(gap > 0.01) < 0.04 * len(f1.xy)
    m = match_features(f1, f2, opts)
    assert len(m.xy) > 100
    predicted = m.xy[:, :2] @ M[:, :2].T + M[:, 2]
    err = np.linalg.norm(predicted - m.xy[:, 2:], axis=1)
    # the views do not turn with the image, so a point is seen through another cut-out after the
    # rotation: some matches are wrong (measured 86% within 2 px); the right ones sit where the
    # rotation puts them, which a wrong table or a wrong back-mapping would break
    assert np.mean(err < 2.0) > 0.8
    assert np.median(err) < 0.6


def test_bad_rectify_options_are_refused():
    with pytest.raises(InputError, match="fov_deg"):
        RectifyOptions(fov_deg=175.0)
    with pytest.raises(InputError, match="n_side"):
        RectifyOptions(n_side=-1)

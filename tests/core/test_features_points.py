"""Point features: detected only inside the view field; matches are right for a known image warp."""

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.points import FeatureOptions, detect_features, match_images, to_gray8
from core.viewfield.precalibration import ViewField


@pytest.fixture(scope="module")
def fisheye_image(shared_data):
    img = cv2.imread(str(shared_data / "omni" / "ocamcalib_fisheye2" / "Fisheye2_3.jpg"))
    assert img is not None
    return img


def test_keypoints_lie_inside_the_view_field(fisheye_image):
    vf = ViewField((385.0, 240.0), (230.0, 220.0), 15.0)
    feats = detect_features(fisheye_image, vf, FeatureOptions(margin_px=6.0))
    assert len(feats.xy) > 100
    r = vf.precalibrated_radius(feats.xy)
    # keypoints are sub-pixel while the mask is per pixel: allow one (stretched) pixel
    assert r.max() <= vf.r_max - 6.0 + 1.5


def test_matches_follow_a_known_rotation(fisheye_image):
    h, w = fisheye_image.shape[:2]
    centre = (385.0, 240.0)
    M = cv2.getRotationMatrix2D(centre, 25.0, 1.0)
    rotated = cv2.warpAffine(fisheye_image, M, (w, h), flags=cv2.INTER_LINEAR)
    vf = ViewField.circle(*centre, 230.0)
    m = match_images(fisheye_image, rotated, vf)
    assert len(m.xy) > 100
    predicted = m.xy[:, :2] @ M[:, :2].T + M[:, 2]
    err = np.linalg.norm(predicted - m.xy[:, 2:], axis=1)
    assert np.mean(err < 2.0) > 0.9
    assert np.all((m.scores > 0) & (m.scores <= 1)) and np.all(np.diff(m.scores) <= 0)


def test_bad_options_and_images_are_refused():
    with pytest.raises(InputError, match="detector"):
        FeatureOptions(detector="surf")
    with pytest.raises(InputError, match="ratio"):
        FeatureOptions(ratio=1.5)
    with pytest.raises(InputError, match="channels"):
        to_gray8(np.zeros((10, 10, 2), np.uint8))
    g16 = to_gray8((np.arange(100, dtype=np.uint16).reshape(10, 10) * 600))
    assert g16.dtype == np.uint8 and g16.max() == 255

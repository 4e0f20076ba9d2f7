"""Point features: detected only inside the view field; matches are right for a known image warp."""

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.points import (FeatureOptions, Features, detect_features, match_images, nearest_descriptors,
                                  to_gray8)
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


def _blob_image(w, h, centres, sigma):
    """uint8 (h, w): dark background with bright Gaussian blobs (sigma px) at sub-pixel centres (N, 2)."""
    img = np.full((h, w), 40.0, np.float32)
    half = int(5 * sigma)
    off = np.arange(-half, half + 1, dtype=np.float32)
    for x, y in centres:
        x0, y0 = int(round(x)), int(round(y))
        gx, gy = np.exp(-((off + x0 - x) ** 2) / (2 * sigma**2)), np.exp(-((off + y0 - y) ** 2) / (2 * sigma**2))
        img[y0 - half:y0 + half + 1, x0 - half:x0 + half + 1] += 180.0 * np.outer(gy, gx)
    return np.clip(img, 0, 255).astype(np.uint8)


def _blob_centres(vf, n, seed, separation):
    """n random centres inside 0.9 r_max, each at least ``separation`` px from the others."""
    rng = np.random.default_rng(seed)
    kept = []
    while len(kept) < n:
        ang, rad = rng.uniform(0, 2 * np.pi), 0.9 * vf.r_max * np.sqrt(rng.uniform(0.02, 1.0))
        p = np.array([vf.center[0] + rad * np.cos(ang), vf.center[1] + rad * np.sin(ang)])
        if all(np.linalg.norm(p - q) >= separation for q in kept):
            kept.append(p)
    return np.array(kept)


@pytest.mark.parametrize("size, vf, sigma, detection_radius", [
    ((1600, 1200), ViewField.circle(800.3, 600.7, 560.0), 3.0, 0.0),          # full resolution
    pytest.param((6000, 4500), ViewField.circle(3050.3, 2230.6, 2150.0), 10.0, 600.0,  # reduced 3.6x
                 marks=pytest.mark.slow)])
def test_keypoints_come_back_in_full_resolution_pixel_centres(size, vf, sigma, detection_radius):
    """Isolated blobs at known sub-pixel centres: SIFT keypoints must land on them in full-resolution
    pixels (centre of the top-left pixel = (0, 0)). A half-pixel slip of the reduction's convention
    would move them by 0.5/f - 0.5 = 1.3 px, OpenCV's own +0.25 px SIFT shift by 0.25/f = 0.9 px."""
    centres = _blob_centres(vf, 60, seed=1, separation=12 * sigma)
    opts = FeatureOptions(contrast_threshold=0.02, detection_radius_px=detection_radius)
    feats = detect_features(_blob_image(*size, centres, sigma), vf, opts)
    nearest = np.linalg.norm(centres[:, None] - feats.xy[None], axis=2)
    err = feats.xy[nearest.argmin(axis=1)] - centres
    dist = np.linalg.norm(err, axis=1)
    assert np.mean(dist < 1.0) >= 0.9  # (almost) every blob found: measured 60 of 60, reduced 56
    assert np.median(dist) < 0.15  # measured 0.014 (full) and 0.02 px (reduced)
    assert np.all(np.abs(np.median(err, axis=0)) < 0.1)  # no systematic shift
    # sizes in full-resolution pixels too: a blob's SIFT diameter is a fixed multiple of its sigma
    # (measured 1.76 at both scales; 0.5 had the reduction's factor been left in)
    assert 1.2 < np.median(feats.sizes[nearest.argmin(axis=1)]) / sigma < 3.0


def test_detection_radius_is_validated():
    with pytest.raises(InputError, match="detection_radius_px"):
        FeatureOptions(detection_radius_px=10.0)
    FeatureOptions(detection_radius_px=0.0)  # full resolution


_LARGE_CHILD = """
import sys, json
import cv2, numpy as np
sys.path.insert(0, {repo!r})
from core.features.points import FeatureOptions, match_images
from core.viewfield.precalibration import ViewField
small = cv2.imread({path!r})
pad = (561 - small.shape[0]) // 2
small = cv2.copyMakeBorder(small, pad, 561 - small.shape[0] - pad, 0, 0, cv2.BORDER_CONSTANT, value=0)
s = {scale}
big = cv2.resize(small, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)   # (4488, 5984, 3) uint8
centre = ((385.0 + 0.5) * s - 0.5, (240.0 + pad + 0.5) * s - 0.5)
M = cv2.getRotationMatrix2D(centre, 25.0, 1.0)
rotated = cv2.warpAffine(big, M, (big.shape[1], big.shape[0]), flags=cv2.INTER_LINEAR)
vf = ViewField.circle(*centre, 230.0 * s)
m = match_images(big, rotated, vf, options=FeatureOptions())
hwm_kib = int([l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1])
print(json.dumps({{"xy": m.xy.tolist(), "M": M.tolist(), "hwm_mib": hwm_kib / 1024, "shape": big.shape}}))
"""


@pytest.mark.slow
def test_a_large_image_is_matched_in_full_resolution_pixels_with_bounded_memory(shared_data):
    """A 5984x4488 colour image (a real fish-eye upscaled 8x) and its copy rotated 25 degrees, matched
    in a child process: matches follow the rotation in full-resolution pixels, and the peak memory
    (VmHWM) stays within a bound set by the image size."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    scale = 8
    code = _LARGE_CHILD.format(repo=str(Path(__file__).resolve().parents[3]), scale=scale,
                               path=str(shared_data / "omni" / "ocamcalib_fisheye2" / "Fisheye2_3.jpg"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout)
    h, w, _ = res["shape"]
    xy, M = np.array(res["xy"]), np.array(res["M"])
    assert len(xy) > 100
    assert xy[:, [0, 2]].max() > 748 * 2 and xy[:, [1, 3]].max() > 480 * 2  # full-resolution pixels
    predicted = xy[:, :2] @ M[:, :2].T + M[:, 2]
    err = np.linalg.norm(predicted - xy[:, 2:], axis=1)
    f = 600.0 / (230.0 * scale)  # detection scale: 0.33
    assert np.mean(err < 2.0 / f) > 0.9  # 2 detection pixels
    # generous: interpreter and libraries (~150 MiB) plus 8 BGR images' worth, where the child holds 2
    # (measured 600 MiB in all); SIFT at full resolution keeps ~40 float32 copies of the doubled grey
    # image (> 3 GiB here)
    image_mib = w * h * 3 / 2**20  # one BGR image: 77 MiB
    bound_mib = 512 + 8 * image_mib
    assert res["hwm_mib"] < bound_mib, f"peak {res['hwm_mib']:.0f} MiB, bound {bound_mib:.0f} MiB"


def _features(descriptors: np.ndarray, detector: str, rng) -> Features:
    n = len(descriptors)
    return Features(rng.uniform(0, 500, (n, 2)), descriptors, np.ones(n), detector)


@pytest.mark.parametrize("detector", ["sift", "orb"])
@pytest.mark.parametrize("block", [1 << 24, 700])
def test_nearest_descriptors_are_those_of_opencvs_brute_force_matcher(detector, block, monkeypatch):
    """The k nearest of each row and the nearest of each column, as cv2.BFMatcher finds them (an independent
    brute force), also when the distance matrix is split into blocks of rows."""
    import core.features.points as points

    monkeypatch.setattr(points, "MAX_DISTANCE_BLOCK", block)
    rng = np.random.default_rng(3)
    if detector == "sift":     # unit-norm, non-negative: RootSIFT-like, where |a|² + |b|² - 2 a·b cancels most
        d1, d2 = (np.sqrt(rng.dirichlet(np.full(128, 0.3), n)).astype(np.float32) for n in (300, 260))
        norm = cv2.NORM_L2
    else:
        d1, d2 = (rng.integers(0, 256, (n, 32), dtype=np.uint8) for n in (300, 260))
        norm = cv2.NORM_HAMMING
    f1, f2 = _features(d1, detector, rng), _features(d2, detector, rng)
    nn, dist, back = nearest_descriptors(f1, f2, 4)
    matcher = cv2.BFMatcher(norm)
    knn = matcher.knnMatch(d1, d2, k=4)
    cv_dist = np.array([[m.distance for m in row] for row in knn])
    np.testing.assert_allclose(dist, cv_dist, rtol=1e-5, atol=1e-5)
    if detector == "sift":     # distinct real distances: the same neighbours in the same order
        assert np.array_equal(nn, [[m.trainIdx for m in row] for row in knn])
    else:                      # integer distances tie: the neighbours' distances are those of the matcher's
        assert np.array_equal(np.take_along_axis(points.descriptor_distance_matrix(d1, d2, "orb"), nn, axis=1),
                              cv_dist)
    back_cv = np.array([m.trainIdx for m in matcher.match(d2, d1)])
    d_back = points.descriptor_distance_matrix(d2, d1, detector)
    np.testing.assert_allclose(d_back[np.arange(len(d2)), back], d_back[np.arange(len(d2)), back_cv], atol=1e-5)
    with pytest.raises(InputError, match="k must lie"):
        nearest_descriptors(f1, f2, 261)

"""Least-squares matching of point matches (core.features.refine) on synthetic images with known warps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.refine import RefineOptions, refine_matches, start_affine

H, W = 360, 480


def _waves(seed: int, shortest_px: float, longest_px: float, n: int = 40):
    rng = np.random.default_rng(seed)
    k = rng.uniform(2 * np.pi / longest_px, 2 * np.pi / shortest_px, n)
    a, phase = rng.uniform(0, np.pi, n), rng.uniform(0, 2 * np.pi, n)
    return k * np.cos(a), k * np.sin(a), phase


def texture(x: np.ndarray, y: np.ndarray, seed: int, shortest_px: float = 5.0, longest_px: float = 16.0):
    """A sum of 40 plane waves (wavelengths in [shortest_px, longest_px]) at pixels x, y: grey levels ~[40, 200]."""
    kx, ky, phase = _waves(seed, shortest_px, longest_px)
    v = np.zeros(np.broadcast(x, y).shape)
    for a, b, c in zip(kx, ky, phase):
        v += np.cos(a * x + b * y + c)
    return 120.0 + 12.0 * v


YY, XX = np.mgrid[0:H, 0:W].astype(float)


def textured(seed: int = 0, **kw) -> np.ndarray:
    """(H, W) float32 image of :func:`texture`."""
    return texture(XX, YY, seed, **kw).astype(np.float32)


def warp(seed: int, M: np.ndarray, t: np.ndarray, gain: float = 1.0, offset: float = 0.0, **kw) -> np.ndarray:
    """Image 2 with I2(M x + t) = gain I1(x) + offset, evaluated exactly (no interpolation: warping a
    sampled image with cv2.warpAffine biases sub-pixel shifts by ~0.04 px, measured)."""
    Minv = np.linalg.inv(M)
    x1 = Minv[0, 0] * (XX - t[0]) + Minv[0, 1] * (YY - t[1])
    y1 = Minv[1, 0] * (XX - t[0]) + Minv[1, 1] * (YY - t[1])
    return (texture(x1, y1, seed, **kw) * gain + offset).astype(np.float32)


def rotation(deg: float, scale: float = 1.0) -> np.ndarray:
    a = np.radians(deg)
    return scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


M = rotation(12.0, 1.08) @ np.array([[1.0, 0.06], [0.0, 0.95]])
T = np.array([17.35, -9.62])


def test_recovers_a_known_affine_shift_within_five_hundredths_of_a_pixel():
    img1 = textured(1)
    img2 = warp(1, M, T, gain=1.15, offset=-6.0)  # also a photometric change
    rng = np.random.default_rng(2)
    p1 = rng.uniform([60, 60], [W - 60, H - 60], (300, 2))
    truth2 = p1 @ M.T + T
    start = truth2 + rng.uniform(-1.0, 1.0, truth2.shape)  # a SIFT-like error of up to 1 px
    # the start affine of a SIFT pair: scale ratio and orientation, not the shear
    A0 = start_affine(np.full(300, 4.0), np.full(300, 4.0 * 1.0), np.zeros(300), np.full(300, 12.0))
    res = refine_matches(img1, img2, np.hstack([p1, start]), np.full(300, 4.0), np.full(300, 4.0),
                         np.zeros(300), np.full(300, 12.0))
    assert np.allclose(A0[0], rotation(12.0))
    err = np.linalg.norm(res.matches[:, 2:] - truth2, axis=1)
    assert res.converged_mask.mean() > 0.95
    ok = res.converged_mask
    assert np.median(err[ok]) < 0.05 and np.percentile(err[ok], 95) < 0.1
    assert np.allclose(res.matches[:, :2], p1)  # image-1 points stay
    assert np.median(np.abs(res.affine[ok] - M).max(axis=(1, 2))) < 0.02
    assert np.all(res.ncc[ok] > 0.99)


def test_translation_only_and_photometric_off_also_recover_a_pure_shift():
    img1 = textured(3)
    img2 = warp(3, np.eye(2), np.array([2.3, -1.7]))
    p1 = np.array([[150.0, 120.0], [300.0, 200.0], [240.0, 260.0]])
    truth2 = p1 + [2.3, -1.7]
    m = np.hstack([p1, truth2 + [[0.6, -0.4], [-0.5, 0.7], [0.3, 0.3]]])
    res = refine_matches(img1, img2, m, options=RefineOptions(affine=False, photometric=False))
    assert res.converged_mask.all()
    assert np.abs(res.matches[:, 2:] - truth2).max() < 0.05


def test_a_match_on_a_flat_patch_is_flagged_and_left_where_it_was():
    img1 = textured(4)
    img1[100:200, 100:220] = 128.0  # a uniform wall
    img2 = np.roll(img1, (2, 3), axis=(0, 1))  # moved by (3, 2) px
    m = np.array([[160.0, 150.0, 163.4, 151.6],  # inside the flat area
                  [350.0, 260.0, 353.2, 262.1]])  # textured
    res = refine_matches(img1, img2, m)
    assert not res.converged_mask[0]
    assert np.array_equal(res.matches[0], m[0])
    assert res.converged_mask[1]
    assert np.abs(res.matches[1, 2:] - [353.0, 262.0]).max() < 0.05


def test_wrong_matches_end_with_a_low_ncc_and_are_flagged():
    img1 = textured(5)
    img2 = warp(5, M, T)
    rng = np.random.default_rng(6)
    p1 = rng.uniform([60, 60], [W - 60, H - 60], (150, 2))
    right = p1 @ M.T + T
    inside = np.all((right > 20) & (right < [W - 20, H - 20]), axis=1)  # whole patches in image 2
    p1, right = p1[inside][:100], right[inside][:100]
    wrong = rng.uniform([60, 60], [W - 60, H - 60], (100, 2))
    wrong = wrong[np.linalg.norm(wrong - right, axis=1) > 20]  # other places of the image
    n = len(wrong)
    res = refine_matches(img1, img2, np.hstack([p1[:n], wrong]), start=np.repeat(M[None], n, axis=0))
    good = refine_matches(img1, img2, np.hstack([p1, right + 0.5]), start=np.repeat(M[None], len(p1), axis=0))
    assert res.converged_mask.mean() < 0.05
    # a free affine + gain fits some of any texture: the wrong end well below the right ones
    assert np.median(res.ncc) < RefineOptions().min_ncc and np.mean(res.ncc > 0.95) < 0.05
    assert good.converged_mask.mean() > 0.95 and np.min(good.ncc[good.converged_mask]) > 0.99


def test_patches_leaving_the_image_are_flagged_and_bad_input_is_refused():
    img = textured(7)
    res = refine_matches(img, img, np.array([[2.0, 2.0, 2.5, 2.5], [200.0, 200.0, 200.4, 199.8]]))
    assert res.converged_mask.tolist() == [False, True]
    assert np.abs(res.matches[1, 2:] - 200.0).max() < 0.05
    with pytest.raises(InputError):
        refine_matches(img, img, np.zeros((3, 3)))
    with pytest.raises(InputError):
        refine_matches(img, img, np.array([[1.0, np.nan, 2.0, 2.0]]))
    with pytest.raises(InputError):
        RefineOptions(grid=4)
    with pytest.raises(InputError):
        RefineOptions(min_radius_px=10.0, max_radius_px=5.0)
    empty = refine_matches(img, img, np.zeros((0, 4)))
    assert empty.matches.shape == (0, 4) and empty.converged_mask.shape == (0,)


def test_the_pipeline_option_refines_sift_matches_towards_the_true_warp():
    """autocalibrate_images' refinement step on SIFT matches of a warped texture: the kept matches keep their
    image-1 keypoints and features (index1, index2), and their image-2 points move closer to the truth."""
    from core.features.points import FeatureOptions, detect_features, match_features
    from core.pipeline.two_view.autocalibrate import MatchRefinement, _refine_found
    from core.viewfield.precalibration import ViewField

    img1 = textured(8, shortest_px=6.0, longest_px=24.0)
    img2 = warp(8, M, T, shortest_px=6.0, longest_px=24.0)
    g1, g2 = (np.clip(v, 0, 255).astype(np.uint8) for v in (img1, img2))
    vf = ViewField((W / 2, H / 2), (170.0, 170.0), 0.0)
    opts = FeatureOptions()
    f1, f2 = detect_features(g1, vf, opts), detect_features(g2, vf, opts)
    found = match_features(f1, f2, opts)
    truth = found.xy[:, :2] @ M.T + T
    right = np.linalg.norm(found.xy[:, 2:] - truth, axis=1) < 2.0
    assert right.sum() > 50
    refined = _refine_found(found, f1, f2, (g1, g2), vf, vf, MatchRefinement())
    assert 0.5 * len(found.xy) < len(refined.xy) <= len(found.xy)
    assert np.allclose(refined.xy[:, :2], f1.xy[refined.index1])
    truth_r = refined.xy[:, :2] @ M.T + T
    ok = np.linalg.norm(f2.xy[refined.index2] - truth_r, axis=1) < 2.0
    raw_err = np.linalg.norm(f2.xy[refined.index2][ok] - truth_r[ok], axis=1)
    ref_err = np.linalg.norm(refined.xy[ok, 2:] - truth_r[ok], axis=1)
    assert np.median(ref_err) < 0.5 * np.median(raw_err), (np.median(ref_err), np.median(raw_err))

"""Line matching: the band descriptor, the epipolar and point-match filters, and matches between
neighbouring model_house views judged against the given VGG line matches (docs/segments.md)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.line_matching import (LineMatchOptions, band_descriptors, epipolar_overlap,
                                         fundamental_from_cameras, match_segments, point_support)
from core.features.points import detect_features, match_features
from core.features.segments import collinear_with, covered_intervals, detect_segments, segment_lengths
from core.io.vgg import read_camera, read_segments
from core.viewfield.precalibration import ViewField


def _camera(centre, yaw_deg, f=500.0) -> np.ndarray:
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    K = np.array([[f, 0, 320], [0, f, 240], [0, 0, 1.0]])
    return K @ np.concatenate([R, -R @ np.asarray(centre, float)[:, None]], axis=1)


def _project(P, X):
    x = np.c_[X, np.ones(len(X))] @ P.T
    return x[:, :2] / x[:, 2:]


def test_fundamental_from_cameras_satisfies_epipolar_constraint():
    rng = np.random.default_rng(1)
    P1, P2 = _camera([0, 0, 0], 0), _camera([0.5, 0.1, 0.05], 8)
    X = rng.uniform([-1, -1, 4], [1, 1, 8], (50, 3))
    x1, x2 = _project(P1, X), _project(P2, X)
    F = fundamental_from_cameras(P1, P2)
    residual = np.einsum("ni,ij,nj->n", np.c_[x2, np.ones(50)], F, np.c_[x1, np.ones(50)])
    line_norm = np.linalg.norm((np.c_[x1, np.ones(50)] @ F.T)[:, :2], axis=1)
    assert np.max(np.abs(residual) / line_norm) < 1e-6  # pixel distance of x2 from its epipolar line


def test_epipolar_overlap_separates_segments_along_the_epipolar_direction():
    P1, P2 = _camera([0, 0, 0], 0), _camera([0.5, 0.0, 0.0], 0)  # sideways motion: horizontal epipolar lines
    F = fundamental_from_cameras(P1, P2)
    X = np.array([[0, -0.5, 5], [0, 0.5, 5], [0.3, -0.5, 5], [0.3, 0.1, 5]], float)
    s1 = np.concatenate([_project(P1, X[:2]).ravel(), _project(P1, X[2:]).ravel()]).reshape(2, 4)
    s2 = np.concatenate([_project(P2, X[:2]).ravel(), _project(P2, X[2:]).ravel()]).reshape(2, 4)
    ov = epipolar_overlap(F, s1, s2)
    assert np.isclose(ov[0, 0], 1.0) and np.isclose(ov[1, 1], 1.0)
    assert np.isclose(ov[1, 0], 1.0)  # the shorter segment lies inside the longer one's epipolar band
    # segment 0's epipolar band spans y = 190..290, segment 1 (y = 190..250) moved down by 70 px keeps
    # 30 of its 60 px inside it, moved by 110 px none
    half = s2[1] + np.array([0, 70, 0, 70])
    assert np.isclose(epipolar_overlap(F, s1[:1], half[None])[0, 0], 0.5)
    below = s2[1] + np.array([0, 110, 0, 110])
    assert epipolar_overlap(F, s1[:1], below[None])[0, 0] == 0.0


def _scene_image(seed=3, shape=(240, 320)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (shape[0] // 8, shape[1] // 8)).astype(np.float32), (0, 0), 1.0)
    img = cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    for k in range(12):
        x, y = rng.uniform([20, 20], [shape[1] - 60, shape[0] - 60])
        w, h = rng.uniform(25, 60, 2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), float(rng.uniform(0, 255)), -1)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_band_descriptor_is_rotation_invariant():
    img = _scene_image()
    segs = detect_segments(img)[:20]
    rot = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)  # (x, y) -> (H - 1 - y, x)
    h = img.shape[0]
    segs_rot = np.stack([h - 1 - segs[:, 1], segs[:, 0], h - 1 - segs[:, 3], segs[:, 2]], axis=1)
    d, oriented = band_descriptors(img, segs)
    d_rot, oriented_rot = band_descriptors(rot, segs_rot[:, [2, 3, 0, 1]])  # endpoints also swapped
    dist = np.linalg.norm(d - d_rot, axis=1)
    others = np.linalg.norm(d[:, None] - d_rot[None], axis=2) + np.eye(len(d)) * 9
    assert np.median(dist) < 0.05 and np.all(dist < others.min(axis=1)), (dist, others.min(axis=1))
    # the orientation rule chose the same physical direction in both images
    back = np.stack([oriented_rot[:, 1], h - 1 - oriented_rot[:, 0]], axis=1)
    assert np.allclose(back, oriented[:, :2], atol=1e-6)


def test_match_segments_on_a_shifted_image_and_point_support():
    img = _scene_image(seed=5)
    shift = np.array([7.0, 3.0])
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    img2 = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT)
    s1 = detect_segments(img)
    s2 = detect_segments(img2)
    m = match_segments(img, s1, img2, s2)  # descriptor only, no geometric filter
    assert len(m.index1) >= 0.5 * min(len(s1), len(s2))
    ok = collinear_with(s1[m.index1] + np.tile(shift, 2), s2[m.index2]).diagonal()
    assert ok.mean() >= 0.8, ok.mean()  # rectangles repeat: a few parallel edges get confused
    assert np.all((m.scores > 0) & (m.scores <= 1)) and np.all(np.diff(m.scores) <= 0)
    grid = np.stack(np.meshgrid(np.arange(10, 310, 12.0), np.arange(10, 230, 12.0)), axis=-1).reshape(-1, 2)
    mp = match_segments(img, s1, img2, s2, point_matches=np.concatenate([grid, grid + shift], axis=1))
    ok_p = collinear_with(s1[mp.index1] + np.tile(shift, 2), s2[mp.index2]).diagonal()
    assert ok_p.mean() >= 0.95 and len(mp.index1) >= 0.8 * len(m.index1), (ok_p.mean(), len(mp.index1))
    # point matches displaced by the shift support the true pair (same side of both segments)
    pts = np.array([[100.0, 100.0], [150.0, 60.0]])
    seg1 = np.array([[90.0, 110.0, 160.0, 110.0]])
    pm = np.concatenate([pts, pts + shift], axis=1)
    assert point_support(pm, seg1, seg1 + np.tile(shift, 2), 60.0)[0, 0] == 2
    # a segment 60 px higher in image 2 has both points below it, while they are above seg1: -2
    assert point_support(pm, seg1, seg1 + np.array([0, -60.0, 0, -60.0]), 60.0)[0, 0] == -2


def test_options_validate():
    with pytest.raises(InputError):
        LineMatchOptions(ratio=1.5)
    with pytest.raises(InputError):
        LineMatchOptions(n_strips=0)


# ---- model_house: precision against the given matches ---------------------------------------------------

def _overlap_fraction(detected: np.ndarray, given: np.ndarray) -> np.ndarray:
    """(G, D) overlap along the line (docs/segments.md) as a fraction of the shorter segment."""
    t0, t1 = covered_intervals(given, detected, angle_deg=2.5, distance_px=2.0)
    shorter = np.minimum(segment_lengths(given)[:, None], segment_lengths(detected)[None, :])
    return np.maximum(t1 - t0, 0.0) / np.maximum(shorter, 1e-12)


def _project_lines(P: np.ndarray, l3d: np.ndarray) -> np.ndarray:
    x0 = np.c_[l3d[:, :3], np.ones(len(l3d))] @ P.T
    x1 = np.c_[l3d[:, 3:], np.ones(len(l3d))] @ P.T
    return np.c_[x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:]]


def _sampson_px(F: np.ndarray, xy: np.ndarray) -> np.ndarray:
    h1, h2 = np.c_[xy[:, :2], np.ones(len(xy))], np.c_[xy[:, 2:], np.ones(len(xy))]
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    return np.abs(np.sum(h2 * Fx1, axis=1)) / np.sqrt(np.sum(Fx1[:, :2] ** 2, 1) + np.sum(Ftx2[:, :2] ** 2, 1))


def judge(matches, segs_i, segs_j, given_i, given_j, rows, lines_i, lines_j):
    """(correct, known) boolean arrays over the matches (the rule of docs/segments.md)."""
    a, b = matches.index1, matches.index2
    cover_i = _overlap_fraction(segs_i, given_i) >= 0.5
    cover_j = _overlap_fraction(segs_j, given_j) >= 0.5
    on_i = collinear_with(lines_i, segs_i, angle_deg=5.0, distance_px=3.0)
    on_j = collinear_with(lines_j, segs_j, angle_deg=5.0, distance_px=3.0)
    known = np.zeros(len(a), bool)
    correct = np.zeros(len(a), bool)
    for k, (gi, gj) in enumerate(rows):
        covers = cover_i[gi, a] | cover_j[gj, b]
        known |= covers
        correct |= covers & on_i[k, a] & on_j[k, b]
    return correct, known


@pytest.mark.slow
def test_house_neighbour_matches_agree_with_given_matches(shared_data):
    """Issue number: precision >= 90 % over the matches the given data can judge (measured 96 %)."""
    folder = shared_data / "vgg" / "model_house"
    nview = np.array([[-1 if t == "*" else int(t) for t in line.split()]
                      for line in (folder / "house.nview-lines").read_text().splitlines() if line.strip()])
    l3d = np.loadtxt(folder / "house.l3d")
    assert nview.shape == (30, 10) and l3d.shape == (30, 6)
    views = range(10)
    images = [cv2.imread(str(folder / "images" / f"house.{v:03d}.pgm"), cv2.IMREAD_GRAYSCALE) for v in views]
    given = [read_segments(folder / f"house.{v:03d}.lines") for v in views]
    cams = [read_camera(folder / f"house.{v:03d}.P") for v in views]
    segs = [detect_segments(img) for img in images]
    whole = ViewField.circle(383.5, 287.5, 480.0)  # covers the whole 768 x 576 image
    features = [detect_features(img, whole) for img in images]
    totals = np.zeros(3, int)
    per_pair = []
    for i in range(9):
        j = i + 1
        F = fundamental_from_cameras(cams[i], cams[j])
        points = match_features(features[i], features[j]).xy
        points = points[_sampson_px(F, points) < 2.0]  # point matches consistent with the calibration
        m = match_segments(images[i], segs[i], images[j], segs[j], fundamental=F, point_matches=points)
        sel = (nview[:, i] >= 0) & (nview[:, j] >= 0)
        correct, known = judge(m, segs[i], segs[j], given[i], given[j], nview[sel][:, [i, j]],
                               _project_lines(cams[i], l3d[sel]), _project_lines(cams[j], l3d[sel]))
        per_pair.append((len(m.index1), int(known.sum()), int(correct.sum())))
        totals += per_pair[-1]
        assert len(m.index1) >= 50, per_pair
    assert totals[1] >= 100, per_pair
    assert totals[2] / totals[1] >= 0.90, per_pair

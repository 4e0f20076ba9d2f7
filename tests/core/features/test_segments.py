"""Straight segments: LSD + merging on synthetic drawings, the overlap measure, and coverage of the
given VGG segments on the real model_house images (definition in docs/segments.md)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.features.segments import (SegmentOptions, assign_to_reference, collinear_with, coverage,
                                    detect_segments, merge_collinear, segment_lengths)
from core.io.vgg import read_segments

HOUSE_VIEWS = range(10)


def _polygons(polygons: list[np.ndarray], shape=(240, 320), seed=0) -> np.ndarray:
    """Grey image of dark filled anti-aliased polygons (corners (K, 2)) on a light, mildly noisy background."""
    rng = np.random.default_rng(seed)
    img = np.full(shape, 200, np.uint8)
    for corners in polygons:
        cv2.fillPoly(img, [np.rint(corners * 16).astype(np.int32)], 60, cv2.LINE_AA, shift=4)
    return np.clip(img + rng.normal(0, 3, shape), 0, 255).astype(np.uint8)


def _edges(corners: np.ndarray) -> np.ndarray:
    return np.concatenate([corners, np.roll(corners, -1, axis=0)], axis=1)


def test_detect_finds_polygon_edges_at_their_true_place():
    quad = np.array([[30.3, 40.7], [150.2, 52.1], [140.6, 190.4], [45.1, 170.8]])
    tri = np.array([[200.4, 30.2], [300.7, 120.5], [190.2, 210.9]])
    segs = detect_segments(_polygons([quad, tri]), SegmentOptions(min_length_px=20))
    truth = np.concatenate([_edges(quad), _edges(tri)])
    # a step edge is found within a pixel; corners shorten each edge by a few pixels
    cov = coverage(truth, segs, angle_deg=1.0, distance_px=1.0)
    assert np.all(cov > 0.85), cov
    assert len(segs) <= len(truth) + 2  # no fragments: every edge is one segment (plus stray noise)
    assert np.all(segment_lengths(segs) >= 20)


def test_merge_collinear_joins_pieces_and_keeps_parallel_lines_apart():
    pieces = np.array([[0, 0, 40, 0.3], [44, 0.3, 90, 0.6], [92, 0.7, 130, 1.0],  # one broken line
                       [0, 5, 60, 5],  # parallel, 5 px away: separate
                       [140, 1.0, 200, 1.5 + 12]])  # continues the line but turns by ~11 deg
    merged = merge_collinear(pieces, angle_deg=2.0, offset_px=1.5, gap_px=6.0)
    assert len(merged) == 3
    longest = merged[np.argmax(segment_lengths(merged))]
    assert np.isclose(segment_lengths(longest[None])[0], np.hypot(130, 1.0), atol=0.5)


def test_coverage_counts_only_nearly_collinear_overlap():
    ref = np.array([[0, 0, 100, 0]], float)
    half = np.array([[50, 0.5, 150, 0.5]], float)  # covers [50, 100]
    assert np.isclose(coverage(ref, half)[0], 0.5)
    assert coverage(ref, np.array([[0, 3, 100, 3]]))[0] == 0  # 3 px off
    assert coverage(ref, np.array([[0, -4, 100, 4]]))[0] == 0  # crosses at 4.6 deg
    both = np.array([[0, 0, 30, 0], [20, 0, 60, 0.2]])  # overlapping pieces count once
    assert np.isclose(coverage(ref, both)[0], 0.6)
    assert assign_to_reference(half, ref).tolist() == [0]
    assert assign_to_reference(np.array([[95, 0, 200, 0]]), ref).tolist() == [-1]  # 5 % of its length
    assert collinear_with(ref, np.array([[200, 1, 300, 1]]))[0, 0]  # beyond the extent, on the line


def test_options_validate():
    with pytest.raises(InputError):
        SegmentOptions(merge_angle_deg=60)
    with pytest.raises(InputError):
        SegmentOptions(lsd_scale=0)


def house_coverage(shared_data, view: int) -> float:
    """Length-weighted coverage of the given VGG segments of one house view by the detected segments."""
    folder = shared_data / "vgg" / "model_house"
    image = cv2.imread(str(folder / "images" / f"house.{view:03d}.pgm"), cv2.IMREAD_GRAYSCALE)
    assert image is not None and image.shape == (576, 768)
    given = read_segments(folder / f"house.{view:03d}.lines")
    cov = coverage(given, detect_segments(image), angle_deg=2.5, distance_px=2.0)
    lengths = segment_lengths(given)
    return float(np.sum(cov * lengths) / np.sum(lengths))


def test_house_coverage_of_given_segments(shared_data):
    """Issue number: >= 60 % of the given segments' length, on every view (measured 62-72 %)."""
    per_view = [house_coverage(shared_data, v) for v in HOUSE_VIEWS]
    assert min(per_view) >= 0.60, per_view
    assert np.mean(per_view) >= 0.63, per_view

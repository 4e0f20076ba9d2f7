"""The edge pixels' noise measured against the points' (core/optim/sphere_line_ba.py, LineNoise), which weighs them
in the joint adjustment of points and lines: on the synthetic box room with known noise, independent per pixel
and shared along each arc."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry.transforms import Rigid3
from core.optim.bundle import BundleOptions, BundleProblem
from core.optim.sphere_line_ba import LinePixels, adjust_points_and_lines, arc_index
from core.solvers.sphere_line_triangulation import triangulate_lines_from_rays
from tests.core.sphere_line_scenes import fisheye_camera, make_scene

SIGMA = 0.5
#: the error shared by the pixels of one arc in the second scene (px, per image axis)
ARC_SIGMA = 0.3


@pytest.fixture(scope="module")
def scene():
    return make_scene(fisheye_camera(), sigma=SIGMA)


def _joint(scene, pixels: np.ndarray):
    """The joint adjustment with measured weights from the truth's poses and points, the lines triangulated."""
    problem = BundleProblem(scene.camera, [Rigid3(R, t) for R, t in zip(scene.R, scene.t)], scene.points,
                            scene.point_obs)
    start = triangulate_lines_from_rays(scene.R, scene.t, scene.obs).lines
    line_pixels = LinePixels(scene.obs.line, scene.obs.view, pixels)
    options = BundleOptions(loss="cauchy", loss_scale_px=2 * SIGMA, freeze_intrinsics=("centre",), pose_std=False)
    return adjust_points_and_lines(problem, line_pixels, start, options, line_weighting="measured"), line_pixels


def test_independent_pixel_noise_weighs_a_pixel_like_a_point_coordinate(scene):
    """Points and edge pixels both with independent noise SIGMA per axis: the pixels' noise is SIGMA, nothing is
    shared along an arc, so each pixel weighs as much as a point coordinate and (nearly) every pixel is used."""
    res, line_pixels = _joint(scene, scene.pixels)
    noise = res.line_noise
    assert noise.point_px == pytest.approx(SIGMA, rel=0.1)
    # the first-order distance of a pixel with noise SIGMA per axis to a curve is SIGMA
    assert noise.pixel_px == pytest.approx(SIGMA, rel=0.1)
    assert noise.arc_px < 0.15 * SIGMA
    record = noise.record(line_pixels)
    assert 0.85 < record["line_weight_min"] <= record["line_weight_max"] < 1.15
    assert record["line_pixels_used"] >= 0.8 * record["line_pixels"]


def test_an_error_shared_along_each_arc_is_measured_and_lowers_the_arcs_weight(scene):
    """Every arc's pixels displaced by one common offset (ARC_SIGMA per axis, as an edge shifted by blur): the
    shared part is measured, a pixel then weighs less than a point coordinate, and fewer pixels per arc carry the
    arc's information."""
    rng = np.random.default_rng(7)
    arc = arc_index(LinePixels(scene.obs.line, scene.obs.view, scene.pixels))
    offsets = rng.normal(0.0, ARC_SIGMA, (arc.max() + 1, 2))
    res, line_pixels = _joint(scene, scene.pixels + offsets[arc])
    noise = res.line_noise
    assert noise.pixel_px == pytest.approx(SIGMA, rel=0.15)
    # a 2D offset of ARC_SIGMA per axis moves a curve by ARC_SIGMA along its normal
    assert noise.arc_px == pytest.approx(ARC_SIGMA, rel=0.35)
    record = noise.record(line_pixels)
    n = np.bincount(arc)
    k = noise.pixels_per_arc(n)
    # the information of k pixels, 1 / (pixel² / k + arc²), is at least 90 % of that of all n of the arc
    kept = (noise.pixel_px ** 2 / n + noise.arc_px ** 2) / (noise.pixel_px ** 2 / k + noise.arc_px ** 2)
    assert kept.min() >= 0.9 - 1e-12
    assert record["line_pixels_used"] < 0.6 * record["line_pixels"]
    # a pixel weighs clearly less than a point coordinate (independent pixels: about 1)
    assert record["line_weight_max"] < 0.75
    # the points are not pulled by the displaced arcs beyond their own noise
    assert res.rms_points_px < 1.05 * SIGMA

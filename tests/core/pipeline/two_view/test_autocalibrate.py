"""The two-view autocalibration end to end on synthetic scenes with ground truth (core.synthetic):
the fish-eye hierarchy, the choice of the camera family by GRIC, degenerate motions, heavy outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.geometry import angle_between_rotations
from core.pipeline.two_view.hierarchy import run_steps, steps_for
from core.pipeline.two_view.steps import StepOptions
from core.pipeline.two_view.autocalibrate import (TwoViewOptions, autocalibrate_two_view, matches_context,
                                                 result_to_json)
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((520.0, 500.0), (460.0, 460.0), 0.0)
SCENE = box_room(seed=3, n_surface=3000, n_clutter=600)


def lens(name: str, fov_deg: float) -> Camera:
    model = make_model(name)
    return Camera(model, model.initial_params(VF.r_max, math.radians(fov_deg / 2)), VF)


def f1_score(found: np.ndarray, truth: np.ndarray) -> float:
    return 2 * np.sum(found & truth) / (found.sum() + truth.sum())


def theta_error_deg(camera: Camera, truth: Camera) -> float:
    r = np.linspace(0.0, 0.95 * VF.r_max, 100)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - truth.theta_of_r(r)).max()))


@pytest.fixture(scope="module")
def equisolid_result():
    cam = lens("equisolid", 200.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=0.5, outlier_fraction=0.5, n_inliers=400, seed=8)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=200.0, camera="fisheye", seed=1)
    return cam, data, res


def test_fisheye_hierarchy_on_an_equisolid_lens(equisolid_result):
    """equisolid = eq. 15 (arcsine) with b = 1/2, so the two-parameter model is exact. 0.5 px noise on
    400 inliers, 50 % outliers: outliers rejected (F1 >= 0.97, the issue's goal), rotation within 0.1 deg and
    translation direction within 0.5 deg (the issue's goal), theta(r) within 0.5 deg for r <= 0.95 r_max
    (the issue asks 0.2 deg for 500 inliers; 400 here, and two views leave theta(r) the least determined)."""
    cam, data, res = equisolid_result
    assert res.camera.model.name in ("equisolid", "fisheye_asin", "kannala_brandt")
    assert f1_score(res.inlier_mask, data.inlier_mask) >= 0.97
    assert float(np.degrees(angle_between_rotations(res.R, data.R))) < 0.1
    assert math.degrees(math.acos(min(1.0, float(res.t @ data.t)))) < 0.5
    assert theta_error_deg(res.camera, cam) < 0.5
    names = [s["name"] for s in res.steps]
    assert names[:4] == ["zero-parameter (equiangular, 8-point on rays)", "one-parameter linear (eq. 16)",
                         "one-parameter nonlinear (eq. 17)", "two-parameter (eq. 15)"]
    assert "two-view bundle adjustment" in names
    # the hierarchy rejects outliers gradually: the zero-parameter model already keeps most inliers
    assert res.steps[0]["inliers"] >= 0.8 * data.inlier_mask.sum()


def test_structure_and_statistics(equisolid_result):
    """Points in front of both cameras; RMS reprojection near the ML bound sigma sqrt(1/4) = 0.25 px per
    coordinate (4 coordinates, 3 point parameters per match)."""
    cam, data, res = equisolid_result
    assert len(res.points3d) >= 0.95 * res.inlier_mask.sum()
    assert np.all(res.inlier_mask[res.point_match_index])
    X2 = res.points3d @ res.R.T + res.t
    # depth along the measured rays is positive in both cameras
    rays1 = res.camera.pixels_to_rays(res.matches[res.point_match_index, :2])
    rays2 = res.camera2().pixels_to_rays(res.matches[res.point_match_index, 2:])
    assert np.all(np.einsum("ij,ij->i", rays1, res.points3d) > 0)
    assert np.all(np.einsum("ij,ij->i", rays2, X2) > 0)
    assert 0.18 < res.rms_reprojection_px < 0.35
    doc = result_to_json(res)
    assert len(doc["theta_of_r"]) == 64 and doc["points3d"] == len(res.points3d)
    assert doc["inliers"] == [int(i) for i in np.flatnonzero(res.inlier_mask)]


def test_auto_chooses_the_paracatadioptric_family():
    """A para-catadioptric camera (210 deg): GRIC prefers the para-catadioptric model over the fish-eye
    and the hyperbolic (one more parameter) families, and says why."""
    cam = lens("paracatadioptric", 210.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=0.5, outlier_fraction=0.3, n_inliers=300, seed=4)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=210.0, camera="auto", seed=0)
    assert res.family == "paracatadioptric"
    assert set(res.gric) == {"fisheye", "paracatadioptric", "hyperbolic"}
    assert res.gric["paracatadioptric"] == min(res.gric.values())
    assert "GRIC" in res.choice
    assert theta_error_deg(res.camera, cam) < 1.0    # 300 inliers at 0.5 px, one model parameter
    assert f1_score(res.inlier_mask, data.inlier_mask) >= 0.97


def test_forward_motion_is_reported():
    cam = lens("equisolid", 190.0)
    data = make_two_view(cam, SCENE, kind="forward", sigma=0.5, outlier_fraction=0.2, n_inliers=300, seed=2,
                         max_rotation_deg=2.0)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=190.0, camera="fisheye", seed=0)
    assert any("forward" in w for w in res.warnings)


def test_sideways_motion_keeps_the_centre_out_of_sampling():
    cam = lens("equisolid", 190.0)
    data = make_two_view(cam, SCENE, kind="sideways", sigma=0.5, outlier_fraction=0.2, n_inliers=300, seed=2,
                         max_rotation_deg=3.0)
    shared = [s for s in steps_for("fisheye", ("calibration",)) if s.key in ("zero", "linear")]
    state = run_steps(matches_context(data.matches, (1040, 1000), VF, fov_deg=190.0, camera="fisheye"), shared,
                      TwoViewOptions()).state
    assert state.sideways
    from core.pipeline.two_view.steps import make_sampler

    sampler = make_sampler(state, StepOptions(), np.flatnonzero(state.inlier_mask))
    rng = np.random.default_rng(0)
    drawn = np.concatenate([sampler.sample(15, rng) for _ in range(200)])
    # the bucketing sampler zones a match by the mean of its two precalibrated radii
    radii = 0.5 * (VF.precalibrated_radius(data.matches[drawn, :2]) + VF.precalibrated_radius(data.matches[drawn, 2:]))
    assert radii.min() >= StepOptions().central_fraction * VF.r_max * 0.999
    everything = 0.5 * (VF.precalibrated_radius(data.matches[:, :2]) + VF.precalibrated_radius(data.matches[:, 2:]))
    assert np.any(everything[state.inlier_mask] < StepOptions().central_fraction * VF.r_max)  # there were some


def test_bad_input_is_an_input_error():
    with pytest.raises(InputError, match="too few"):
        autocalibrate_two_view(np.zeros((5, 4)), (100, 100), VF)
    with pytest.raises(InputError, match="camera"):
        autocalibrate_two_view(np.zeros((50, 4)), (100, 100), VF, camera="pinhole")


@pytest.mark.slow
def test_eighty_percent_outliers():
    """80 % random outliers (200 inliers among 1000): the neighbourhood-consensus PROSAC order finds the
    inliers (F1 >= 0.95, the issue's goal). The rotation within 0.5 deg: about 5 % of the kept matches are
    false ones lying near their epipolar curves, and with 200 inliers they decide between lens models the
    BIC finds nearly tied (equisolid and eq. 15 within 1 here), whose poses differ by about 0.3 deg."""
    cam = lens("equisolid", 200.0)
    data = make_two_view(cam, SCENE, kind="general", sigma=0.5, outlier_fraction=0.8, n_inliers=200, seed=6)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=200.0, camera="fisheye", seed=0)
    assert f1_score(res.inlier_mask, data.inlier_mask) >= 0.95
    assert float(np.degrees(angle_between_rotations(res.R, data.R))) < 0.5


def test_a_planar_scene_is_warned_about(equisolid_result):
    """All matches on the floor of the room: the epipolar geometry of uncalibrated views is not determined
    by a plane, so the result must say so (a warning naming the planar scene); the room with its
    walls (the fixture) must not get that warning."""
    from dataclasses import replace

    from core.pipeline.two_view.degeneracy import planar_structure_warning

    floor = SCENE.point_surface == 2                        # the face Y = -h/2
    assert np.allclose(SCENE.points[floor, 1], SCENE.points[floor, 1][0])
    plane = replace(SCENE, points=SCENE.points[floor], point_surface=SCENE.point_surface[floor])
    cam = lens("equisolid", 190.0)
    data = make_two_view(cam, plane, kind="general", sigma=0.5, outlier_fraction=0.2, n_inliers=300, seed=4)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=190.0, camera="fisheye", seed=0)
    assert any(w.startswith("planar scene") for w in res.warnings), res.warnings
    assert not any(w.startswith("planar scene") for w in equisolid_result[2].warnings)
    # the criterion itself: a noisy plane with 5 % of points off it is planar, the room is not
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-3, 3, 400), rng.uniform(-3, 3, 400), 2 + rng.normal(0, 0.01, 400)])
    X[:20, 2] += rng.uniform(1, 3, 20)
    assert planar_structure_warning(X) is not None
    assert planar_structure_warning(SCENE.points - [0, 0, 0.1]) is None


def test_a_pure_rotation_is_warned_about_once():
    """Under a pure rotation the result says so in one small-parallax warning with the final model's
    parallax (the triangulation step's own warning is not repeated)."""
    cam = lens("equisolid", 190.0)
    data = make_two_view(cam, SCENE, kind="rotation", sigma=0.5, outlier_fraction=0.2, n_inliers=300, seed=5)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=190.0, camera="fisheye", seed=0)
    assert sum(w.startswith("small parallax") for w in res.warnings) == 1, res.warnings
    assert f"{res.median_parallax_deg:.2f} deg" in next(w for w in res.warnings if w.startswith("small parallax"))


def test_matches_in_one_corner_of_the_view_field_are_warned_about(equisolid_result):
    """Inliers that cover a small part of the view field leave theta(r) extrapolated elsewhere: the result
    says so (a coverage warning naming the image and the cells); the room seen all around does not."""
    cam, data, full = equisolid_result
    assert not any(w.startswith("poor coverage") for w in full.warnings), full.warnings
    u = VF.to_precalibrated(data.matches[:, :2])
    corner = (u[:, 0] > 0) & (u[:, 1] > 0)                  # a quarter of image 1: 2 sectors per ring
    res = autocalibrate_two_view(data.matches[corner], (1040, 1000), VF, fov_deg=200.0, camera="fisheye", seed=1)
    warned = [w for w in res.warnings if w.startswith("poor coverage")]
    assert len(warned) == 1 and "of image 1" in warned[0], res.warnings


def test_the_coverage_criterion_counts_cells_inside_the_image():
    from core.pipeline.two_view.degeneracy import coverage_warning

    rng = np.random.default_rng(2)
    r = VF.r_max * np.sqrt(rng.uniform(0, 1, 2000))          # uniform over the disc: every cell covered
    a = rng.uniform(0, 2 * np.pi, 2000)
    px = VF.from_precalibrated(np.column_stack([r * np.cos(a), r * np.sin(a)]))
    xy = np.hstack([px, px])
    assert coverage_warning(xy, VF, VF, (1040, 1000)) is None
    outer = np.linalg.norm(VF.to_precalibrated(px), axis=1) > 0.6 * VF.r_max   # the central ring (to 0.577) empty
    assert "per ring from the centre 0/" in coverage_warning(xy[outer], VF, VF, (1040, 1000))
    # image 2 alone may be the poorly covered one
    half = a < np.pi / 2
    assert "of image 2" in coverage_warning(np.hstack([px[: half.sum()], px[half]]), VF, VF, (1040, 1000))

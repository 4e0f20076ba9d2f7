"""The camera family of ``--camera auto`` (core.pipeline.two_view.family_choice): the images' evidence decides the
candidates, hyperbolic against parabolic is a test reported in the result, and without evidence the real fish-eyes
stay fish-eyes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.pipeline.two_view.autocalibrate import (autocalibrate_images, autocalibrate_two_view, matches_context,
                                                 result_to_json)
from core.pipeline.two_view.state import PipelineInputError
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((520.0, 500.0), (460.0, 460.0), 0.0)
SCENE = box_room(seed=3, n_surface=3000, n_clutter=600)
MIRRORS = {"paracatadioptric", "hyperbolic", "spherical"}


def lens(name: str, fov_deg: float) -> Camera:
    model = make_model(name)
    return Camera(model, model.initial_params(VF.r_max, math.radians(fov_deg / 2)), VF)


def hyperbolic_mirror(xi: float, fov_deg: float) -> Camera:
    """theta(r_max) = fov / 2: gamma = r_max (cos theta_max + xi) / sin theta_max (r = gamma sin theta / (cos theta
    + xi) at r_max)."""
    tm = math.radians(fov_deg / 2)
    return Camera(make_model("hyperbolic"), np.array([xi, VF.r_max * (math.cos(tm) + xi) / math.sin(tm)]), VF)


def hierarchy_models(res) -> set[str]:
    """The models of the hierarchy's steps that ran (chosen or not)."""
    return {rec["model"] for rec in res.steps}


@pytest.fixture(scope="module")
def para_matches():
    """A para-catadioptric camera of 210 deg, 300 inliers at 0.5 px, 30 % outliers (under auto without evidence
    the para-catadioptric family wins: test_autocalibrate.py)."""
    return make_two_view(lens("paracatadioptric", 210.0), SCENE, kind="general", sigma=0.5, outlier_fraction=0.3,
                         n_inliers=300, seed=4).matches


def test_fisheye_evidence_leaves_the_mirror_families_out(para_matches):
    res = autocalibrate_two_view(para_matches, (1040, 1000), VF, fov_deg=210.0, camera="auto", seed=0,
                                 family_evidence="fisheye")
    assert res.family == "fisheye"
    assert set(res.gric) == {"fisheye"}
    assert not hierarchy_models(res) & {"paracatadioptric", "hyperbolic", "hyperbolic_1p", "spherical"}   # never ran
    record = result_to_json(res)["family_choice"]
    assert record["evidence"] == "fisheye" and set(record["left_out"]) == MIRRORS
    assert record["hyperbolic_against_parabolic"] is None


def test_without_evidence_the_parabola_is_kept_and_the_test_says_why(para_matches):
    """The hyperbolic candidate of a parabolic mirror is no better than the parabola: xi = 1 is kept, and the
    record gives xi, its standard deviation and both GRICs."""
    res = autocalibrate_two_view(para_matches, (1040, 1000), VF, fov_deg=210.0, camera="auto", seed=0)
    assert res.family == "paracatadioptric"
    test = result_to_json(res)["family_choice"]["hyperbolic_against_parabolic"]
    assert test["prefers_hyperbola"] is False and "xi = 1 kept" in test["reason"]
    assert abs(test["xi"] - 1.0) < 0.05 and 0.0 < test["xi_std"] < 0.1
    assert math.isfinite(test["gric_hyperbolic"]) and math.isfinite(test["gric_parabolic"])
    assert any("hyperbolic against parabolic" in w for w in res.warnings)


def test_mirror_evidence_leaves_the_fisheye_family_out():
    """An equisolid fish-eye told to be a mirror is calibrated as a mirror: the fish-eye steps do not run."""
    data = make_two_view(lens("equisolid", 200.0), SCENE, kind="general", sigma=0.5, outlier_fraction=0.3,
                         n_inliers=300, seed=2)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=200.0, camera="auto", seed=0,
                                 family_evidence="mirror")
    assert res.family in MIRRORS
    assert "fisheye" not in res.gric
    assert not hierarchy_models(res) & {"fisheye_asin_1p", "fisheye_asin"}
    assert set(res.family_choice["left_out"]) >= {"fisheye"}


def test_a_hyperbolic_mirror_is_preferred_to_the_parabola():
    """xi = 0.75 at 215 deg, sideways: the test prefers the hyperbola, its xi is the truth's within three of its
    standard deviations (and 0.03), and auto keeps the hyperbolic family."""
    truth = hyperbolic_mirror(0.75, 215.0)
    data = make_two_view(truth, SCENE, kind="sideways", sigma=0.5, outlier_fraction=0.5, n_inliers=400, seed=3)
    res = autocalibrate_two_view(data.matches, (1040, 1000), VF, fov_deg=215.0, camera="auto", seed=0)
    test = res.family_choice["hyperbolic_against_parabolic"]
    assert test["prefers_hyperbola"] is True, test["reason"]
    assert abs(test["xi"] - 0.75) < max(3 * test["xi_std"], 0.03)
    assert test["gric_hyperbolic"] < test["gric_parabolic"]
    assert res.family == "hyperbolic"


def test_unknown_evidence_is_refused_by_name():
    with pytest.raises(PipelineInputError, match="'glass'"):
        matches_context(np.zeros((50, 4)), (100, 100), VF, family_evidence="glass")


@pytest.mark.slow
@pytest.mark.parametrize("pair", [(1, 2), (5, 6)])
def test_real_fisheyes_stay_fisheyes_without_evidence(shared_data, pair):
    """ocamcalib_fisheye190 (a 190 deg fish-eye) from the two images under auto with no evidence: a fish-eye
    family, in the first calibration too (1-2 once chose the parabola there, whose guided matching left 118
    inliers; 5-6 ended para-catadioptric), with the issue's 150 inliers."""
    folder = shared_data / "omni" / "ocamcalib_fisheye190"
    im1, im2 = (cv2.imread(str(folder / f"Fisheye190deg{i}.jpg")) for i in pair)
    res = autocalibrate_images(im1, im2, camera="auto")
    assert res.family == "fisheye" and res.family_choice["family"] == "fisheye"
    assert res.inlier_mask.sum() >= 150
    guided = res.steps[0]
    assert guided["name"].startswith("guided matching") and guided["model"] not in MIRRORS | {"hyperbolic_1p"}


def _state(camera: Camera, n_inliers: int, n: int = 400) -> "TwoViewState":
    """A finished hierarchy state of ``camera`` whose first ``n_inliers`` of ``n`` matches are inliers."""
    from core.pipeline.two_view.state import TwoViewState

    rng = np.random.default_rng(0)
    matches = rng.uniform(100.0, 900.0, (n, 4))
    return TwoViewState(matches, VF, VF, 230.0, camera=camera, inlier_mask=np.arange(n) < n_inliers)


def test_a_rival_family_fit_of_as_many_matches_is_warned_about():
    """A parabola (the adjusted result) of 162 inliers against the unified model (xi = 0.6, 230 deg) of 180: their
    theta(r) differ by more than RIVAL_LENS_DEG (16; the parabola of the same theta(r_max) is 24 deg from that
    mirror), so the matches do not decide the lens; with 120 inliers (42 of the parabola's rejected, none of its own
    added: McNemar's z = 6.5) the rival explains fewer matches, and a stereographic fish-eye of the parabola's
    theta(r) (2 atan(r / 2f), a = 2f) is the same lens: no warning."""
    from core.pipeline.two_view.family_choice import RIVAL_FIT_WARNING, rival_fit_warning
    from core.pipeline.two_view.hierarchy import RIVAL_LENS_DEG

    tm = math.radians(115.0)
    parabola = Camera(make_model("paracatadioptric"), np.array([VF.r_max / math.tan(tm / 2)]), VF)
    mirror = hyperbolic_mirror(0.6, 230.0)
    chosen = np.arange(400) < 162

    def warning_of(rival: str, state) -> str | None:
        return rival_fit_warning("paracatadioptric", parabola, chosen, {rival: state}, RIVAL_LENS_DEG)

    warning = warning_of("hyperbolic", _state(mirror, 180))
    assert warning is not None and warning.startswith(RIVAL_FIT_WARNING)
    assert "hyperbolic" in warning and "180 inliers" in warning and "162 inliers" in warning
    assert warning_of("hyperbolic", _state(mirror, 120)) is None
    stereographic = Camera(make_model("stereographic"), np.array([parabola.params[0] / 2.0]), VF)
    radii = np.linspace(0, VF.r_max, 9)
    assert np.allclose(stereographic.theta_of_r(radii), parabola.theta_of_r(radii))
    assert warning_of("fisheye", _state(stereographic, 170)) is None


def test_a_mirror_found_only_in_its_centre_is_not_given_as_determined():
    """A 230 deg mirror of xi = 0.6 at 80 % outliers (200 inliers of 1000): the hierarchy's inliers lie in the
    centre of the view field and a family can fit them with a lens tens of degrees off (the parabola, 48.9 deg,
    on main e69a761 without a word of it). Either theta(r) is within 6 deg of the truth or the result says the
    matches do not determine the model."""
    from core.pipeline.two_view.family_choice import RIVAL_FIT_WARNING

    tm = math.radians(115.0)
    vf = ViewField((640.0, 512.0), (480.0, 480.0), 0.0)
    cam = Camera(make_model("hyperbolic"), np.array([0.6, 480.0 * (math.cos(tm) + 0.6) / math.sin(tm)]), vf)
    data = make_two_view(cam, box_room(seed=1, n_surface=4000, n_clutter=800), kind="general", sigma=0.5,
                         outlier_fraction=0.8, n_inliers=200, seed=3)
    res = autocalibrate_two_view(data.matches, (1280, 1024), vf, fov_deg=230.0, camera="auto", seed=0)
    r = np.linspace(0.0, 0.95 * 480.0, 100)
    theta_err = float(np.degrees(np.abs(res.camera.theta_of_r(r) - cam.theta_of_r(r)).max()))
    assert theta_err <= 6.0 or any(w.startswith(RIVAL_FIT_WARNING) for w in res.warnings), (theta_err, res.warnings)

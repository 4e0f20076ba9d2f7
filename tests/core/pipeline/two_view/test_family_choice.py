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

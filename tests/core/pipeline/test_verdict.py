"""The criteria of core.pipeline.verdict, each once where it fires and once where it does not, with the numbers
of the cases the issues report (issue 23: the Kaidan images, the noise-free para-catadioptric sample; issue 18:
random matches)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.pipeline.two_view.judges import motion_of, still_fraction
from core.pipeline.verdict import (DOUBTFUL, FAILED, GOOD, Verdict, VerdictError, combine, coverage,
                                   fit_against_previous, inliers_against_chance, loop_gap, motion,
                                   not_trustworthy, still_radius_px, theta_against_pairs, undetermined_parameters)
from core.pipeline.verdict import family_against_start


def test_random_matches_are_not_more_than_chance():
    # 23 of 1000 uniform random matches at 1.52 px, where a random pairing lands with probability 0.0084: the
    # count a 15-point sample plus chance gives (issue 18's noise "calibrated" with exit 0)
    verdict, nfa = inliers_against_chance(1000, 23, 0.0084, 15, 3000, 1.52)
    assert verdict.status == FAILED and nfa >= 1
    assert verdict.reasons[0].startswith("the inliers are not more than chance")
    assert "23 of 1000" in verdict.reasons[0] and "1.52 px" in verdict.reasons[0]


def test_real_inliers_are_far_more_than_chance():
    # 375 of 398 (a real fish-eye pair) at a chance of 5 %: nothing like it happens by chance
    verdict, nfa = inliers_against_chance(398, 375, 0.05, 15, 3000, 1.52)
    assert verdict.status == GOOD and nfa < 1e-100


def test_a_count_just_above_chance_is_doubtful():
    # 1000 matches at chance 1 %: 10 expected by chance; with the 15 of the sample, 47 inliers are rare but not
    # rare enough for a sure result
    n, p = 1000, 0.01
    statuses = {k: inliers_against_chance(n, k, p, 15, 3000, 1.0)[0].status for k in (30, 47, 80)}
    assert statuses == {30: FAILED, 47: DOUBTFUL, 80: GOOD}


def test_bad_chance_inputs_are_refused():
    with pytest.raises(VerdictError, match="chance"):
        inliers_against_chance(10, 11, 0.1, 8, 100, 1.0)
    with pytest.raises(VerdictError, match="chance"):
        inliers_against_chance(10, 5, 1.5, 8, 100, 1.0)


def test_a_standard_deviation_above_its_value_is_undetermined():
    # the noncentral fit of the noise-free sample: cx = 492 +- 3.8e3 px is not determined, f = 22322 +- 1.9e3 is
    verdict = undetermined_parameters({"f": 22322.0, "cx": 492.0}, {"f": 1.9e3, "cx": 3.8e3}, " px")
    assert verdict.status == DOUBTFUL and "cx = 492" in verdict.reasons[0] and "f = " not in verdict.reasons[0]
    assert undetermined_parameters({"f": 22322.0}, {"f": 1.9e3}).status == GOOD
    assert undetermined_parameters({"f": 1.0}, {}).status == GOOD      # no std: nothing judged


def test_a_step_that_worsens_the_fit_is_doubtful():
    # issue 23: the Kaidan noncentral step, 1.57 px against the central 0.47 px
    worse = fit_against_previous("RMS px", 0.47, 1.57, "the central fit", higher_is_better=False)
    assert worse.status == DOUBTFUL and "1.57" in worse.reasons[0] and "0.47" in worse.reasons[0]
    assert fit_against_previous("RMS px", 0.47, 0.45, "the central fit", False).status == GOOD
    assert fit_against_previous("inliers", 576, 300, "the linear step", True).status == DOUBTFUL
    assert fit_against_previous("inliers", 576, 560, "the linear step", True).status == GOOD


def test_a_loop_that_does_not_close_is_doubtful():
    # issue 23: the Kaidan sequence's loop gap of 21 % of its path after the global adjustment
    assert loop_gap(0.21, 1.6).status == DOUBTFUL and "21.00 %" in loop_gap(0.21, 1.6).reasons[0]
    assert loop_gap(0.01, 0.05).status == GOOD


def test_a_static_or_rotating_camera_fails_and_says_so():
    static = motion(0.2, 0.6, 0.8, 0.47, 2.0)
    assert static.status == FAILED and "it did not move" in static.reasons[0]
    # a pure rotation's parallax is the rays' noise (0.10 deg measured for a noise of 0.10 deg)
    rotating = motion(0.10, 0.0, 12.0, 0.10, 2.0)
    assert rotating.status == FAILED and "it only rotated" in rotating.reasons[0] and "12.0 deg" in rotating.reasons[0]
    # the turntable of radius 0.3: 0.46 deg of parallax for that noise is a motion
    assert motion(0.46, 0.01, 30.0, 0.10, 2.0).status == GOOD


def test_motion_of_matches_counts_the_points_that_stayed_still():
    rng = np.random.default_rng(0)
    x1 = rng.uniform(100, 900, (100, 2))
    moved = x1 + rng.normal(0, 30, (100, 2))
    still = x1 + rng.normal(0, 0.2, (100, 2))
    half = np.vstack([np.hstack([x1[:50], still[:50]]), np.hstack([x1[50:], moved[50:]])])
    assert "did not move" in motion_of(half, np.eye(3), 5.0, 0.1, 0.5).reasons[0]
    assert motion_of(np.hstack([x1, moved]), np.eye(3), 5.0, 0.1, 0.5).status == GOOD


def test_the_still_radius_follows_the_noise():
    # matches of a static camera at 1 px (each image): their displacement's RMS is 2 px; within a fixed 1 px stays
    # only 1 - exp(-1/4) = 22 % of them, about the STILL_FRACTION of 20 %, within the noise's radius 63 %
    rng = np.random.default_rng(1)
    x1 = rng.uniform(100, 900, (2000, 2))
    static = np.hstack([x1 + rng.normal(0, 1.0, x1.shape), x1 + rng.normal(0, 1.0, x1.shape)])
    assert still_fraction(static, still_radius_px(1.0)) == pytest.approx(1 - math.exp(-1), abs=0.03)
    assert "did not move" in motion_of(static, np.eye(3), 0.2, 0.2, 1.0).reasons[0]
    with pytest.raises(VerdictError):
        still_radius_px(0.0)


def test_poor_coverage_is_doubtful():
    assert coverage("poor coverage: the inliers cover only 6 of the 24 view-field cells").status == DOUBTFUL
    assert coverage(None).status == GOOD


def test_combine_keeps_the_worst_status_and_its_reasons_first():
    v = combine(Verdict(GOOD, ("fine",)), Verdict(DOUBTFUL, ("weak",)), None, Verdict(FAILED, ("broken",)))
    assert v.status == FAILED and v.reasons == ("broken", "weak", "fine")
    assert v.levels == (FAILED, DOUBTFUL, GOOD)   # a passed check stays good in the combined verdict
    assert combine().status == GOOD and combine(None).reasons == ()
    assert combine(Verdict(DOUBTFUL, ("weak", "thin"), (DOUBTFUL, GOOD))).levels == (DOUBTFUL, GOOD)
    with pytest.raises(VerdictError, match="levels"):
        Verdict(DOUBTFUL, ("weak",), (DOUBTFUL, GOOD))
    assert Verdict(DOUBTFUL, ("x",)).to_dict() == {"status": "doubtful", "reasons": ["x"]}
    with pytest.raises(VerdictError, match="status"):
        Verdict("maybe")


def test_log10_nfa_orders_results_beyond_underflow():
    """The family choice compares significances: log10 NFA agrees with the NFA where that is representable
    (the binomial tail by hand: 3000 tests x P[Binomial(10, 0.5) >= 10] = 3000 / 1024) and stays finite and
    ordered where the NFA itself underflows to 0."""
    from core.pipeline.verdict import log10_nfa
    assert log10_nfa(25, 25, 0.5, 15, 3000) == pytest.approx(np.log10(3000 / 1024))
    strong, stronger = log10_nfa(5000, 4000, 0.02, 15, 3000), log10_nfa(5000, 4500, 0.02, 15, 3000)
    assert np.isfinite(strong) and np.isfinite(stronger) and stronger < strong < -300


def test_a_final_theta_outside_the_pairs_scatter_is_doubtful():
    """Four pairs calibrate θ(r) = 0.3 deg/px · r with ±0.1 deg of scatter. A final curve 0.5 deg off lies within
    the floor of 1 deg: good. A final curve 2 deg too steep at the rim (a lens model the adjustment did not
    determine) is doubtful, naming the radius. Pairs that scatter by 2 deg themselves support a 3 deg difference."""
    r = np.linspace(10.0, 300.0, 30)
    truth = 0.3 * r
    tight = truth + np.array([[-0.1], [0.0], [0.05], [0.1]])
    names = ["(0, 1)", "(1, 2)", "(2, 3)", "(3, 0)"]
    assert theta_against_pairs(r, truth + 0.5, tight, names).status == GOOD
    bent = truth + 2.0 * (r / 300.0) ** 2
    v = theta_against_pairs(r, bent, tight, names)
    assert v.status == DOUBTFUL and "at r = 300 px" in v.reasons[0] and "(2, 3)" in v.reasons[0]
    loose = truth + np.array([[-2.0], [0.0], [2.0], [-1.0]])
    assert theta_against_pairs(r, truth + 3.0, loose, names).status == GOOD
    with pytest.raises(VerdictError):
        theta_against_pairs(r, truth, tight[:, :5], names)


def test_a_family_that_loses_inliers_in_most_pairs_is_doubtful():
    """The inlier counts of the rendered clipped fish-eye of bench/lens_zoo.py forced to the parabolic mirror's model
    (the one-parameter start, then the mirror's fit, per pair): 6 of 7 pairs lose inliers, a sign-test probability
    of 1/64 by chance, so the family is doubtful and the worst pair is named. The same pairs with the fish-eye
    family (none loses), or with 4 of 7 pairs losing and 2 gaining (22/64 by chance), are good; five pairs that all
    lose are the fewest that can be doubtful (1/32); a tie counts for neither side."""
    start = [77, 47, 77, 48, 85, 242, 87]
    names = [f"({k}, {k + 1})" for k in range(7)]
    wrong = family_against_start(start, [69, 41, 71, 48, 79, 199, 86], names)
    assert wrong.status == DOUBTFUL and "6 of 7 pairs" in wrong.reasons[0] and "(5, 6): 199 against 242" in wrong.reasons[0]
    assert family_against_start(start, [81, 47, 78, 48, 85, 244, 88], names).status == GOOD
    assert family_against_start(start, [69, 41, 71, 48, 80, 250, 90], names).status == GOOD
    assert family_against_start([10] * 5, [9] * 5, names[:5]).status == DOUBTFUL
    assert family_against_start([10] * 4, [9] * 4, names[:4]).status == GOOD
    with pytest.raises(VerdictError):
        family_against_start(start, start[:3], names)


def test_two_pairs_of_a_wrong_rung_do_not_widen_the_pairs_scatter():
    """Seven pairs (the rendered para-catadioptric mirror forced to a fish-eye, bench/lens_zoo.py): five agree on
    θ(78 px) within about 1.5 deg around 53.7 deg, two of the equisolid rung say 38 deg. Their standard deviation
    (8 deg) would pass a final curve of that rung at 41 deg; the robust spread of seven pairs does not, while a
    final curve among the five is good."""
    r = np.array([78.0])
    pairs = np.array([[54.5], [53.7], [38.1], [53.9], [56.0], [52.5], [38.6]])
    names = [f"({k}, {k + 1})" for k in range(7)]
    v = theta_against_pairs(r, np.array([41.2]), pairs, names)
    assert v.status == DOUBTFUL and "53.70 deg" in v.reasons[0]
    assert theta_against_pairs(r, np.array([54.0]), pairs, names).status == GOOD


def test_the_evidence_against_a_calibration_is_one_reason():
    assert not_trustworthy([]).status == GOOD
    v = not_trustworthy(["the refined centre lies 12 px from the joint one", "the pairs disagree"])
    assert v.status == DOUBTFUL and len(v.reasons) == 1
    assert v.reasons[0] == ("the calibration is not trustworthy: the refined centre lies 12 px from the joint one; "
                            "the pairs disagree")


# ---- 3D lines ----------------------------------------------------------------------------------------------
def test_lines_verdict_good_doubtful_failed():
    from core.pipeline.verdict import LINE_RMS_FACTOR, lines_verdict

    good = lines_verdict(40, 50, 10, 0.45, 0.40, 1.0, True, "points and lines adjusted together")
    assert good.status == "good" and "1.12 x the points' noise bound 0.400 px" in good.reasons[1]
    # no line at all fails, naming the rejections
    assert lines_verdict(0, 12, 12, 0.0, 0.4, 1.0).status == "failed"
    assert "12 of 12 line tracks were rejected" in lines_verdict(0, 12, 12, 0.0, 0.4, 1.0).reasons[0]
    # most candidates rejected, or edges far off the lines' images (against the points' measured noise)
    assert lines_verdict(10, 30, 20, 0.45, 0.40, 1.0).status == "doubtful"
    off = lines_verdict(40, 50, 5, (LINE_RMS_FACTOR + 0.1) * 0.4, 0.40, 1.0)
    assert off.status == "doubtful" and "the edges do not lie on the lines' images" in off.reasons[0]
    # noise-free points measure no noise: the assumed noise is the bound then
    exact = lines_verdict(40, 50, 5, 0.45, 1e-12, 1.0)
    assert exact.status == "good" and "the assumed noise" in exact.reasons[-1]
    # a joint adjustment refused by its guard is doubtful, with its reason
    refused = lines_verdict(40, 50, 5, 0.45, 0.40, 1.0, False, "θ(r) would move by 0.48 deg")
    assert refused.status == "doubtful" and "θ(r) would move by 0.48 deg" in refused.reasons[0]


def test_lines_verdict_rejects_impossible_counts():
    from core.pipeline.verdict import VerdictError, lines_verdict

    with pytest.raises(VerdictError, match="rejected"):
        lines_verdict(3, 5, 6, 0.4, 0.4, 1.0)

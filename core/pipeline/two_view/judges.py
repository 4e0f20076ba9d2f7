"""The verdict of each row of the two-view table (:data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`, its
``judge``), from the context before and after the row, with the criteria of :mod:`core.pipeline.verdict`.

* the hierarchy's rows (§4.2.2): their inliers against chance (:func:`chance_of`, :func:`inliers_verdict`),
  against the inliers of the step before them at a threshold no tighter (the fit against the previous step), and
  failed when the camera did not move (:func:`still_fraction`: any model fits a static camera's matches, so the
  first row already says so);
* triangulation: the motion (a camera that did not move fails);
* the adjustments: undetermined parameters (a standard deviation above its value);
* the result: its inliers against chance, the motion (a camera that did not move or only rotated fails, the
  parallax against the final model's measured noise; a turn about the optical axis, which keeps the rays'
  angles off the axis, fails too), the coverage of the view field and θ(r)'s standard deviation
  (:func:`theta_deviation_of`: not trustworthy when three of it exceed 1 deg over r <= 0.85 r_max, as many views');
* the noncentral refinement: the model the comparison of :mod:`core.pipeline.two_view.noncentral` kept and
  its undetermined parameters;
* the lines: :func:`core.pipeline.verdict.lines_verdict` of the line stage.

:func:`overall_verdict` combines the rows of the calibration a result holds (the chosen family's under
``auto``).
"""

from __future__ import annotations

import math

import numpy as np

from core.pipeline.two_view.context import TwoViewContext, TwoViewOptions
from core.pipeline.two_view.degeneracy import axial_turn_warning, coverage_warning, off_axis_change_deg
from core.pipeline.two_view.state import TwoViewState
from core.pipeline.two_view.structure import rescore
from core.errors import EstimationError
from core.pipeline.verdict import (DOUBTFUL, FAILED, GOOD, Verdict, combine, coverage, fit_against_previous,
                                   inliers_against_chance, log10_nfa, motion, not_trustworthy, theta_undetermined,
                                   undetermined_parameters, STILL_FRACTION, still_radius_px)

#: the matches of the largest minimal sample of the hierarchy (the 15-point QEPs of eq. 15 and of the hyperbolic
#: step), taken as fitted by construction in the chance test of every step (the conservative choice)
HIERARCHY_SAMPLE = 15
#: random pairings of the points of image 1 with those of image 2 per match in the chance estimate
CHANCE_PERMUTATIONS = 5
#: the rows of a family under ``auto`` (the others are shared); a row outside the chosen family is not judged
#: in the overall verdict
FAMILY_ROWS = {"nonlinear": ("fisheye",), "two_param": ("fisheye",), "para": ("paracatadioptric", "hyperbolic"),
               "hyperbolic_fov": ("hyperbolic",), "hyperbolic": ("hyperbolic",), "lens_choice": ("fisheye",), "influence": ("fisheye",)}


def chance_of(state: TwoViewState, camera, R, t, threshold_px: float, seed: int = 0) -> float:
    """The probability (0..1) that a random match lies within ``threshold_px`` of its epipolar curve under the
    model (camera, R (3, 3), t (3,)): the fraction of the points of image 1 paired at random with the image-2
    points of other matches (:data:`CHANCE_PERMUTATIONS` pairings each, the matches' own distributions over the
    view fields kept) that the model classifies as inliers; (hits + 1) / (pairings + 1), never 0."""
    m = state.matches
    rng = np.random.default_rng(seed)
    hits = total = 0
    for _ in range(CHANCE_PERMUTATIONS):
        order = rng.permutation(len(m))
        shuffled = state.evolve(matches=np.concatenate([m[:, :2], m[order, 2:]], axis=1))
        mask, _, _ = rescore(shuffled, camera, R, t, 1.0, threshold_px=threshold_px)
        hits += int(mask.sum())
        total += len(mask)
    return (hits + 1) / (total + 1)


def inliers_verdict(state: TwoViewState, camera, R, t, mask, threshold_px: float, options: TwoViewOptions) -> Verdict:
    """The inliers ``mask`` (N,) of the model against chance (:func:`core.pipeline.verdict.inliers_against_chance`,
    the hypotheses RANSAC's most samples ``options.steps.max_iterations``)."""
    chance = chance_of(state, camera, R, t, threshold_px, int(options.seed))
    verdict, _ = inliers_against_chance(state.n_matches, int(np.sum(mask)), chance, HIERARCHY_SAMPLE,
                                        options.steps.max_iterations, threshold_px)
    return verdict


def _threshold(state: TwoViewState) -> float:
    return float(next(r["threshold_px"] for r in reversed(state.steps) if "threshold_px" in r
                      and not r["name"].startswith("(not chosen)")))


def chance_verdict(state: TwoViewState, options: TwoViewOptions) -> tuple[Verdict, float]:
    """The inliers of a hierarchy's state against chance at its last step's threshold (as :func:`inliers_verdict`)
    and the log10 of their NFA (:func:`core.pipeline.verdict.log10_nfa`): the tests by which ``auto`` leaves a
    family out of the family choice."""
    thr = _threshold(state)
    chance = chance_of(state, state.camera, state.R, state.t, thr, int(options.seed))
    args = (state.n_matches, int(np.sum(state.inlier_mask)), chance, HIERARCHY_SAMPLE, options.steps.max_iterations)
    verdict, _ = inliers_against_chance(*args, thr)
    return verdict, log10_nfa(*args)


def _changed(before: TwoViewContext, after: TwoViewContext) -> tuple[str, TwoViewState] | None:
    for key, st in after.hierarchy.items():
        if before.hierarchy.get(key) is not st:
            return key, st
    return None


def judge_hierarchy(reads: str):
    """The judge of a hierarchy row that starts from the state of ``reads`` (a family, else the shared start)."""

    def judge(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict | None:
        changed = _changed(before, after)
        if changed is None:          # the family was left out (auto): no result to judge
            return None
        _, st = changed
        thr = _threshold(st)
        verdicts = [inliers_verdict(st, st.camera, st.R, st.t, st.inlier_mask, thr, options)]
        still_px = still_radius_px(options.sigma_px)
        still = still_fraction(st.matches[st.inlier_mask], still_px)
        if still >= STILL_FRACTION:        # a static camera fits any model: said from the first row on
            verdicts.append(motion(math.nan, still, _rotation_deg(st.R), None, still_px))
        prev = before.hierarchy.get(reads, before.hierarchy.get("shared"))
        if prev is not None and prev.inlier_mask is not None and thr >= _threshold(prev) * (1 - 1e-9):
            verdicts.append(fit_against_previous("inliers", float(prev.n_inliers), float(st.n_inliers),
                                                 f"the step before ({prev.camera.model.name})", True))
        return combine(*verdicts)

    return judge


def judge_input(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """The view field and the matching: good, doubtful with the view-field detection's warnings."""
    if after.matches is not None and before.matches is None:
        return Verdict(GOOD, (f"{len(after.matches)} tentative matches",))
    if after.input_warnings and not before.input_warnings:
        return Verdict(DOUBTFUL, tuple(after.input_warnings))
    return Verdict(GOOD, ("view fields: " + "; ".join(
        f"centre ({v.center[0]:.1f}, {v.center[1]:.1f}), semi-axes {v.semi_axes[0]:.1f} x {v.semi_axes[1]:.1f} px"
        for v in dict.fromkeys((after.view_field1, after.view_field2))),))


def judge_family_choice(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    return Verdict(GOOD, (after.choice.reason,))


def _rotation_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def still_fraction(matches: np.ndarray, still_px: float) -> float:
    """The fraction (0..1) of the inlier matches (K, 4) px that moved by under ``still_px`` between the images
    (:func:`core.pipeline.verdict.still_radius_px` of their noise; 1 without matches)."""
    m = np.asarray(matches, float).reshape(-1, 4)
    return float(np.mean(np.linalg.norm(m[:, 2:] - m[:, :2], axis=1) < still_px)) if len(m) else 1.0


def motion_of(matches: np.ndarray, R: np.ndarray, median_parallax_deg: float, ray_noise: float | None,
              sigma_px: float) -> Verdict:
    """The motion verdict of inlier matches (K, 4) px of pixel noise ``sigma_px`` with the rotation R (3, 3), the
    inliers' median parallax (deg) and the rays' measured angular noise (deg; None: the rotation not judged)
    (:func:`core.pipeline.verdict.motion`, still within :func:`core.pipeline.verdict.still_radius_px`)."""
    still_px = still_radius_px(sigma_px)
    return motion(median_parallax_deg, still_fraction(matches, still_px), _rotation_deg(R), ray_noise, still_px)


def axial_turn_of(result) -> Verdict:
    """Failed when the inliers of the two-view ``result`` keep their angles off the optical axis (a turn about
    it: :func:`core.pipeline.two_view.degeneracy.axial_turn_warning`), else good with that change."""
    change = off_axis_change_deg(result.camera, result.camera2(), result.matches[result.inlier_mask])
    warning = axial_turn_warning(change, _rotation_deg(result.R))
    if warning is not None:
        return Verdict(FAILED, (warning,))
    return Verdict(GOOD, (f"the inliers' angles off the optical axis change by a median of {change:.2f} deg",))


def judge_triangulation(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    est, rec = after.structure, after.records[-1]
    # the hierarchy's model is not yet adjusted: its residuals overstate the rays' noise, so only the still
    # points are judged here, the rotation on the final model (judge_result)
    return motion_of(after.state.matches[est.inlier_mask], est.R, float(rec["median_parallax_deg"]), None,
                     options.sigma_px)


def judge_adjustment(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """An adjustment row: doubtful when it failed (the hierarchy's estimate is kept), or when it leaves a
    parameter undetermined (the standard deviations of its record)."""
    if after.bundle_failed and not before.bundle_failed or after.lens_failed and not before.lens_failed:
        return Verdict(DOUBTFUL, tuple(w for w in after.warnings if w not in before.warnings))
    new = [r for r in after.records if r not in before.records]
    std = next((r["intrinsics_std"] for r in reversed(new) if r.get("intrinsics_std")), {})
    est = after.estimate
    params = dict(zip(est.camera.model.param_names, map(float, est.camera.params)))
    rms = next((r["rms_px"] for r in reversed(new) if isinstance(r.get("rms_px"), float)), None)
    words = Verdict(GOOD, (f"{int(np.sum(est.inlier_mask))} inliers" + (f", RMS {rms:.3f} px" if rms else ""),))
    return combine(words, undetermined_parameters(params, std))


def theta_deviation_of(ctx: TwoViewContext):
    """θ(r)'s standard deviation of the context's estimate (the refinement's solution) at the radii of
    :func:`core.pipeline.two_view.influence.precision_radii`: a
    :class:`core.pipeline.multi_view.lens_uncertainty.ThetaDeviation` of
    :func:`core.pipeline.multi_view.lens_uncertainty.two_view_theta_deviation` (the points in units of the
    baseline), or the str of why it could not be computed (a singular system)."""
    from core.pipeline.multi_view.lens_uncertainty import two_view_theta_deviation
    from core.pipeline.two_view.influence import precision_radii

    est, m = ctx.estimate, ctx.matches
    idx = est.point_match_index
    baseline = float(np.linalg.norm(est.t))
    try:
        return two_view_theta_deviation(est.camera, est.R, np.asarray(est.t) / baseline, est.points3d / baseline,
                                        m[idx, :2], m[idx, 2:], precision_radii(est.camera),
                                        ctx.state.camera_for(2, est.camera))
    except EstimationError as exc:
        return str(exc)


def lens_determined(deviation, r_max: float) -> Verdict:
    """The two-view lens judged as a many-view one (:func:`core.pipeline.verdict.theta_undetermined` with its
    defaults): not trustworthy (:func:`core.pipeline.verdict.not_trustworthy`) when THETA_SIGMAS times θ(r)'s
    standard deviation ``deviation`` (of :func:`theta_deviation_of`; a str: not computed, said) exceeds
    THETA_GOAL_DEG at some r <= THETA_JUDGED_FRACTION ``r_max``, else good. That test implies the two-view warning's
    (:func:`core.pipeline.two_view.influence.theta_precision_warning`: 0.5 deg over r <= 0.95 r_max), so a result
    the verdict doubts is always warned, and one warned without it is determined to the many-view goal."""
    if isinstance(deviation, str):
        return not_trustworthy([f"the views do not determine the lens: {deviation}"])
    determined = theta_undetermined(deviation.r_px, deviation.std_deg, r_max, deviation.source,
                                    calibration="a calibration of a real camera")
    return determined if determined.status == GOOD else not_trustworthy(determined.reasons[:1])


def judge_result(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """The calibration's result: its inliers against chance, the motion (:func:`motion_of`, :func:`axial_turn_of`),
    the coverage of the view field and whether the two views determine the lens (:func:`lens_determined`)."""
    res, est = after.result, after.estimate
    thr = est.threshold_px if est.threshold_px is not None else _threshold(after.state)
    mask = res.inlier_mask
    chance = inliers_verdict(after.state, res.camera, res.R, res.t, mask, thr, options)
    # the rays' noise: the RMS angle between the measured rays and their points under the final model
    moved = motion_of(res.matches[mask], res.R, res.median_parallax_deg, res.rms_angular_deg, options.sigma_px)
    covered = coverage(coverage_warning(res.matches[mask], after.view_field1, after.view_field2, after.image_size))
    fit = Verdict(GOOD, (f"RMS reprojection {res.rms_reprojection_px:.3f} px over {int(mask.sum())} inliers",))
    deviation = res.theta_deviation if res.theta_deviation is not None else theta_deviation_of(after)
    determined = lens_determined(deviation, res.camera.r_max)
    return combine(chance, moved, axial_turn_of(res), covered, determined, fit)


def judge_guided(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    if after.guided is None:
        return Verdict(GOOD, (f"{after.guided_found} guided matches, not more than the first calibration's "
                              f"inliers: the first calibration stays",))
    return Verdict(GOOD, (f"{after.guided_found} guided matches, {len(after.guided.xy)} kept by the refinement",))


def judge_second(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """The second calibration: the result's own verdict (the rows of the run on the guided matches) when it is
    kept; a failed second run is doubtful (the first stays)."""
    if after.second is None:
        return Verdict(DOUBTFUL, tuple(w for w in after.result.warnings if w not in after.first.warnings)
                       or ("the calibration on the guided matches failed; the first calibration stays",))
    kept = after.result is not after.first
    words = (f"{int(after.second.inlier_mask.sum())} inliers on the guided matches against "
             f"{int(after.first.inlier_mask.sum())} first: the {'second' if kept else 'first'} calibration is kept")
    return combine(Verdict(GOOD, (words,)), after.verdicts.get("statistics"))


def judge_noncentral(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """The noncentral refinement: the comparison's words (which model the project uses, by BIC) and its
    undetermined parameters, said held at their prior."""
    choice = after.noncentral
    return choice.verdict


def judge_multi_view(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    result, _ = after.sequence
    return result.verdict


def judge_lines(before: TwoViewContext, after: TwoViewContext, options: TwoViewOptions) -> Verdict:
    """The line step: the verdict of its stage (:func:`core.pipeline.lines.multi_view_lines.stage_verdict`, in its
    RESULT.json keys), failed with the error of a stage that failed."""
    info = after.lines[1]["lines"]
    if "error" in info:
        return Verdict(FAILED, (f"the line stage failed: {info['error']}",))
    return Verdict(info["verdict"]["status"], tuple(info["verdict"]["reasons"]))


def overall_verdict(verdicts: dict, family: str) -> Verdict:
    """The verdict of a calibration: its rows' verdicts (``verdicts`` row key -> Verdict) combined, the rows of
    families other than ``family`` left out (under ``auto`` they are the families not chosen). A good one gives
    the reasons of the result's row ("statistics") only, another the reasons of its doubtful and failed rows."""
    rows = [v for key, v in verdicts.items() if family in FAMILY_ROWS.get(key, (family,))]
    overall = combine(*rows)
    if overall.status == GOOD:
        return verdicts.get("statistics", overall)
    return combine(*(v for v in rows if v.status != GOOD))     # only what is doubtful or failed


__all__ = ["CHANCE_PERMUTATIONS", "FAMILY_ROWS", "HIERARCHY_SAMPLE", "axial_turn_of", "chance_of", "chance_verdict", "inliers_verdict", "judge_adjustment",
           "judge_family_choice", "judge_guided", "judge_hierarchy", "judge_input", "judge_lines", "judge_multi_view",
           "judge_noncentral", "judge_result", "judge_second", "judge_triangulation", "lens_determined", "motion_of",
           "overall_verdict", "still_fraction", "theta_deviation_of"]

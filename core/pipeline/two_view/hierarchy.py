"""The two-view pipeline as ONE declarative table of steps per camera family (Mičušík–Pajdla §4.2.2, §4.3, §5.3).

:data:`TWO_VIEW_STEPS` is the only list of the steps, their options and what each needs. ``omnisfm
autocalibrate`` (:func:`core.pipeline.two_view.autocalibrate.autocalibrate_images` and
``autocalibrate_two_view``) and the app's walkthrough both iterate over it (:func:`steps_for`, :func:`run_step`),
so they run the same program. Every step is ``run(context, options, reporter) -> context`` over an immutable
:class:`core.pipeline.two_view.context.TwoViewContext`, with the one :class:`~core.pipeline.two_view.context.TwoViewOptions`.

The hierarchy of each family (§4.2.2; :mod:`core.pipeline.two_view.steps`):

* shared: zero-parameter (equi-angular, 8-point on rays; then the motion check of
  :mod:`core.pipeline.two_view.degeneracy`: a forward translation adds a warning, a sideways one keeps the
  central zone out of the later samples) -> one-parameter linear (eq. 16, 9-point QEP);
* fish-eye: -> one-parameter nonlinear (eq. 17, 9-point QEP) -> two-parameter (eq. 15, 15-point QEP);
* para-catadioptric: -> para-catadioptric (9-point quartic PEP, §4.1.1);
* hyperbolic: -> para-catadioptric -> hyperbolic at the nominal field of view (xi alone, 9-point QEP searched over
  the domain of xi) -> hyperbolic (unified model, 15-point QEP of the linearisation eq. 19);
* spherical: -> the spherical mirror's central approximation (theta = 2 asin(r / R), §5.1, 9-point QEP), a
  candidate under ``auto`` only when the images show a mirror (its theta(r) is the equisolid fish-eye's:
  without that evidence the fish-eye stands for it); each mirror step makes the motion check again with its own
  translation;
* ``auto`` runs the four (only those the images' evidence admits, ``TwoViewContext.family_evidence``) and keeps
  the family with the lowest GRIC (:mod:`core.pipeline.two_view.family_choice`; a hyperbolic result only when the
  data prefer it to the parabola); a family whose steps fail is left out (its error becomes a warning).

Then (§4.3) the triangulation of the inliers, the lens-model choice by BIC of the family's ladder (fish-eyes,
and mirrors: the parabola, the unified model at the nominal field of view and free;
:mod:`core.pipeline.two_view.lens_choice`) and the influence check (:mod:`core.pipeline.two_view.influence`),
bundle-adjustment passes when the choice fails or is off, and the statistics of the result. From two images
the view fields are detected first and the features matched; after the first calibration the matches are found
again along its epipolar curves (guided matching, with sub-pixel refinement), the calibration rows run again on
them and the second calibration is kept when it has more inliers. The noncentral refinement of mirrors (§5.3)
and the multi-view reconstruction (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`, as
``omnisfm reconstruct``) and its line stage follow in the walkthrough; ``omnisfm autocalibrate`` does not run them.

Every row has a judge (:mod:`core.pipeline.two_view.judges`, the criteria of :mod:`core.pipeline.verdict`):
:func:`run_step` keeps the row's verdict (good, doubtful or failed, with its reasons) in the context, so the
command line (RESULT.json's ``"verdict"``, exit 3 on a failed one) and the walkthrough (its marks) show the same.
The noncentral row keeps the central or the noncentral model by BIC
(:func:`core.pipeline.two_view.noncentral.choose_model`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import EstimationError, InputError
from core.features.guided import GuidedOptions
from core.geometry.errors import GeometryError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import BundleError
from core.pipeline.two_view import steps
from core.pipeline.two_view.context import (Estimate, MatchRefinement, TwoViewContext, TwoViewOptions,
                                            TwoViewResult)
from core.pipeline.two_view.degeneracy import check_motion, coverage_warning, small_parallax_warning
from core.pipeline.two_view.family_choice import (admits, choose_by_gric, hyperbola_against_parabola,
                                                  rival_fit_warning, state_gric, why_not_candidate)
from core.pipeline.two_view import judges
from core.pipeline.two_view.influence import INFLUENCE_LIMIT, theta_influence, theta_precision_warning
from core.pipeline.two_view.lens_choice import (MAX_DRIFT_DEG, MAX_START_ERROR_DEG, adjust_candidate, as_unified,
                                                fixed_of, ladder_for, select_lens_model)
from core.pipeline.two_view.noncentral import NoncentralStepOptions
from core.pipeline.two_view.state import MIN_MATCHES, PipelineInputError, TwoViewState
from core.pipeline.two_view.steps import theta_range_of
from core.pipeline.two_view.structure import (BundleStepOptions, TriangulationOptions, bundle_step,
                                              reprojection_errors_px, rescore, triangulate_inliers,
                                              triangulation_step)
from core.pipeline.verdict import Verdict
from core.viewfield.precalibration import ViewField

FAMILIES = ("fisheye", "paracatadioptric", "hyperbolic", "spherical")
CAMERA_CHOICES = ("auto",) + FAMILIES
MIRRORS = ("paracatadioptric", "hyperbolic", "spherical")

Run = Callable[[TwoViewContext, TwoViewOptions, Reporter], TwoViewContext]


@dataclass(frozen=True)
class TwoViewStep:
    """One row of the table.

    key; title; run(context, options, reporter) -> context; families: the camera choices (a family or
    "auto") whose pipeline holds the step; options: the :class:`TwoViewOptions` fields it reads ("steps.x" a
    field of its StepOptions); needs: the context fields it reads; stage: "input" (view field, matching),
    "calibration" (the rows a calibration of matches runs, again on the guided matches), "guided" (from two
    images only, after the first calibration) or "after" (the walkthrough and ``omnisfm reconstruct``, not
    ``omnisfm autocalibrate``); skip(context, options) -> why the step does nothing here (None: it runs);
    judge(before, after, options) -> its :class:`core.pipeline.verdict.Verdict` (:mod:`core.pipeline.two_view.judges`;
    None: nothing to judge), kept in the context's ``verdicts`` under ``key``."""

    key: str
    title: str
    run: Run
    families: tuple[str, ...]
    options: tuple[str, ...]
    needs: tuple[str, ...]
    stage: str
    skip: Callable[[TwoViewContext, TwoViewOptions], str | None] = lambda ctx, options: None
    judge: Callable[[TwoViewContext, TwoViewContext, TwoViewOptions], Verdict | None] | None = None


# ---- input: view fields and matches -----------------------------------------------------------------------
def _view_field(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The view field of each image detected (ellipse fit; merged when they agree,
    :func:`core.viewfield.precalibration.shared_view_fields`; with the inner boundary of a mirror's view field
    found in both images, :func:`core.viewfield.inner.with_inner_boundary`), unless given."""
    from core.viewfield.detect import detect_view_field, low_confidence_warning
    from core.viewfield.inner import with_inner_boundary
    from core.viewfield.precalibration import shared_view_fields

    if ctx.view_field1 is not None:
        return _mirror_evidence(ctx.evolve(view_field2=ctx.view_field1 if ctx.view_field2 is None
                                           else ctx.view_field2))
    if ctx.images is None:
        raise PipelineInputError("a view field is required (give view_field or images to detect it in)")
    d1 = detect_view_field(ctx.images[0], reporter=SubReporter(reporter, 0.0, 0.5))
    d2 = detect_view_field(ctx.images[1], reporter=SubReporter(reporter, 0.5, 1.0))
    warnings = tuple(w for w in (low_confidence_warning(d1, "image 1"), low_confidence_warning(d2, "image 2"))
                     if w is not None)
    vf1, vf2 = with_inner_boundary(shared_view_fields([d1.view_field, d2.view_field]), ctx.images)
    return _mirror_evidence(ctx.evolve(view_field1=vf1, view_field2=vf2,
                                       input_warnings=ctx.input_warnings + warnings))


def _mirror_evidence(ctx: TwoViewContext) -> TwoViewContext:
    """Under ``auto``, a view field with an inner boundary (the camera's own reflection in a mirror,
    :func:`core.viewfield.inner.detect_inner_boundary`) is the evidence "mirror" of the family choice, unless
    evidence was given. Its absence is no evidence: a mirror whose reflection is not in view (rendered, masked)
    looks like a fish-eye, so the families' fits decide."""
    if (ctx.camera == "auto" and ctx.family_evidence is None
            and any(vf is not None and vf.inner is not None for vf in (ctx.view_field1, ctx.view_field2))):
        return ctx.evolve(family_evidence="mirror")
    return ctx


#: guided matching of two images (:func:`core.features.guided.match_two_views` on the rays of the first
#: calibration; its features and seed replaced by the images' feature options and the seed). On the real pairs
#: a band of 0.8 deg with the tentative matches added did no better than the matcher's 0.4 deg (bench/autocal.py)
GUIDED = GuidedOptions()


def _guided_options(options: TwoViewOptions) -> GuidedOptions:
    from core.features.guided import STRONG_FEATURES

    return replace(GUIDED, features=options.features or STRONG_FEATURES, seed=int(options.seed))


def refinement_possible(vf1: ViewField, vf2: ViewField, feature_options) -> bool:
    """Whether the matches of images detected with ``feature_options`` in these view fields can be refined:
    the refinement needs the full-resolution grey images, which images detected on a reduced copy (a view
    field over ``FeatureOptions.detection_radius_px``) never hold, for memory."""
    from core.features.points import detection_scale

    return min(detection_scale(vf1, feature_options), detection_scale(vf2, feature_options)) >= 1.0


def _refinement(ctx: TwoViewContext, options: TwoViewOptions) -> MatchRefinement | None:
    """The refinement of ``options`` when these images allow it, else None."""
    fopts = _guided_options(options).features
    if options.refine is None or not refinement_possible(ctx.view_field1, ctx.view_field2, fopts):
        return None
    return options.refine


def _refine_found(found, f1, f2, grays, vf1: ViewField, vf2: ViewField, refine: MatchRefinement):
    """Matches (M, 4) with the image-2 points refined by least-squares matching
    (:func:`core.features.refine.refine_matches`, started from the SIFT pairs' scale and orientation);
    the flagged ones dropped or kept as found (``refine.drop_flagged``)."""
    from core.features.points import Matches
    from core.features.refine import refine_matches

    i1, i2 = np.asarray(found.index1, int), np.asarray(found.index2, int)
    angles1 = None if f1.angles is None else f1.angles[i1]
    angles2 = None if f2.angles is None else f2.angles[i2]
    refined = refine_matches(grays[0], grays[1], found.xy, f1.sizes[i1], f2.sizes[i2], angles1, angles2,
                             refine.options, vf1, vf2)
    keep = refined.converged_mask if refine.drop_flagged else np.ones(len(found.xy), bool)
    return Matches(refined.matches[keep], np.asarray(found.scores)[keep], i1[keep], i2[keep])


def _grays(ctx: TwoViewContext):
    from core.features.points import to_gray8

    return to_gray8(ctx.images[0]), to_gray8(ctx.images[1])


def _matching(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """SIFT features detected and matched inside the view fields (the matcher's settings measured on real
    fish-eyes), ordered by neighbourhood support (ties by score: :func:`core.features.guided.support_order`, the
    PROSAC order of the zero-parameter step), unless the matches are given."""
    from core.features.guided import support_order
    from core.features.points import detect_features, match_features

    if ctx.matches is not None:
        return ctx
    if ctx.images is None:
        raise PipelineInputError("matches are required (give matches or images to match)")
    reporter.update(0.1, "detecting and matching features")
    gopts = _guided_options(options)
    vf1, vf2 = ctx.view_field1, ctx.view_field2
    f1, f2 = detect_features(ctx.images[0], vf1, gopts.features), detect_features(ctx.images[1], vf2, gopts.features)
    found = match_features(f1, f2, gopts.features)
    refine = _refinement(ctx, options)
    if refine is not None and refine.tentative:
        found = _refine_found(found, f1, f2, _grays(ctx), vf1, vf2, refine)
    if len(found.xy) < MIN_MATCHES:
        raise EstimationError(f"only {len(found.xy)} tentative matches were found between the images "
                              f"(need at least {MIN_MATCHES})")
    order = support_order(found, vf1, vf2, gopts.support_radius)
    return ctx.evolve(features=(f1, f2), tentative=found, matches=np.asarray(found.xy, float), scores=order)


# ---- the hierarchy (§4.2.2) -------------------------------------------------------------------------------
def _zero(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The zero-parameter step, then the motion check (warnings, the sideways flag)."""
    state = TwoViewState(ctx.matches, ctx.view_field1, ctx.view_field2, ctx.fov_deg, scores=ctx.scores,
                         sigma_px=options.sigma_px)
    state = steps.zero_parameter_step(state, options.step_options, reporter)
    mask = state.inlier_mask
    check = check_motion(state.t, state.u1[mask], state.u2[mask], state.r_max)
    for w in check.warnings:
        state = state.with_warning(w)
    state = state.evolve(sideways=check.sideways)
    return ctx.evolve(hierarchy={"shared": state}, state=state)


def _hierarchy_step(step: Callable, reads: str, writes: str) -> Run:
    """A step of the hierarchy on the state of ``reads`` (a family, else the shared start), giving ``writes``'s.
    Under ``auto`` a failure leaves the family out (``failed``); else it is raised."""

    def run(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
        if ctx.camera == "auto" and (reads in ctx.failed or writes in ctx.failed):
            return ctx
        base = ctx.hierarchy.get(reads, ctx.hierarchy.get("shared"))
        if base is None:
            raise EstimationError(f"{step.__name__}: needs the result of an earlier step")
        try:
            state = step(base, options.step_options, reporter)
        except EstimationError as exc:
            if ctx.camera != "auto":
                raise
            return ctx.evolve(failed={**ctx.failed, writes: f"{writes}: {exc}"})
        return ctx.evolve(hierarchy={**ctx.hierarchy, writes: state},
                          state=state if ctx.camera != "auto" else ctx.state)

    run.__doc__ = step.__doc__
    return run


def _excluded_by_evidence(family: str) -> Callable[[TwoViewContext, TwoViewOptions], str | None]:
    """The skip of a hierarchy row of ``family``: under ``auto``, why the images' evidence leaves the family out
    (:func:`core.pipeline.two_view.family_choice.admits`), else None."""

    def skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
        why = None if ctx.camera != "auto" else why_not_candidate(family, ctx.family_evidence)
        return None if why is None else f"{why}: the {family} family is not a candidate"

    return skip


def _family_choice(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """``auto``: the family whose final state has the lowest GRIC among the candidates; the other families'
    records are kept (their names prefixed "(not chosen)"), a failed family's error becomes a warning. Not
    candidates: the families the images' evidence excludes (``ctx.family_evidence``,
    :func:`core.pipeline.two_view.family_choice.admits`). Left out, with a warning: a family whose inliers are not
    more than chance (:func:`judges.chance_verdict`; unless every family's are not) and a hyperbolic result the
    data do not prefer to the parabola (:func:`core.pipeline.two_view.family_choice.hyperbola_against_parabola`,
    reported in the choice)."""
    evidence = ctx.family_evidence
    failed = dict(ctx.failed)
    for family in FAMILIES:   # a family whose first step failed has failed as a whole (hyperbolic after para)
        if family == "hyperbolic" and "paracatadioptric" in failed and family not in failed:
            failed[family] = failed["paracatadioptric"].replace("paracatadioptric:", "hyperbolic:", 1)
    left_out = {f: f"{f}: not a candidate, {why_not_candidate(f, evidence)}" for f in FAMILIES
                if not admits(f, evidence)}
    finals = {f: ctx.hierarchy[f] for f in FAMILIES
              if f in ctx.hierarchy and f not in failed and f not in left_out}
    candidates = dict(finals)
    left_out.update({f: failed[f] for f in FAMILIES if f in failed and f not in left_out})
    if not finals:
        raise EstimationError("every camera family failed: " + "; ".join(left_out.values()))
    # a family whose result is not more than chance (its own verdict fails) is left out, unless all are
    by_chance = {f: judges.chance_verdict(st, options) for f, st in finals.items()}
    if any(not v.failed for v, _ in by_chance.values()):
        for f, (v, _) in by_chance.items():
            if v.failed:
                left_out[f] = f"{f}: " + "; ".join(v.reasons)
                del finals[f]
    test = None
    if "hyperbolic" in finals and "paracatadioptric" in ctx.hierarchy:
        para = ctx.hierarchy["paracatadioptric"]
        nfa_para = by_chance["paracatadioptric"][1] if "paracatadioptric" in by_chance else \
            judges.chance_verdict(para, options)[1]
        test = hyperbola_against_parabola(finals["hyperbolic"], para, by_chance["hyperbolic"][1], nfa_para)
        if not test.prefers_hyperbola and len(finals) > 1:
            left_out["hyperbolic"] = test.reason
            del finals["hyperbolic"]
    choice = choose_by_gric(finals)
    # every candidate's GRIC is reported, also of those left out (the reason names who competed)
    choice = replace(choice, scores={f: choice.scores.get(f, state_gric(st)) for f, st in candidates.items()},
                     evidence=evidence, left_out=left_out, hyperbola_test=test,
                     rivals={f: st for f, st in candidates.items()
                             if f != choice.family and not by_chance[f][0].failed})
    final = choice.state
    for f, why in left_out.items():     # the failed families first; those the evidence excludes are no candidates
        if admits(f, evidence):
            final = final.with_warning(f"camera family left out: {why}")
    start = ctx.hierarchy["shared"]
    others = [rec for fam, st in candidates.items() if fam != choice.family for rec in st.steps[len(start.steps):]]
    final = final.evolve(steps=final.steps + tuple(dict(rec, name=f"(not chosen) {rec['name']}") for rec in others))
    reporter.update(1.0, choice.reason)
    return ctx.evolve(state=final, choice=choice, failed=failed)


# ---- structure and the lens model (§4.3) --------------------------------------------------------------------
def _triangulation(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """Angular-optimal triangulation of the hierarchy's inliers
    (:func:`core.pipeline.two_view.structure.triangulation_step`)."""
    final = ctx.state
    try:
        triangulated = triangulation_step(final, TriangulationOptions(options.min_parallax_deg), reporter)
    except GeometryError as exc:
        raise EstimationError(f"triangulation failed: {exc}") from None
    est = Estimate(final.camera, final.R, final.t, final.inlier_mask, triangulated.points3d,
                   triangulated.point_inliers)
    return ctx.evolve(structure=est, estimate=est, records=(triangulated.steps[-1],),
                      warnings=tuple(triangulated.warnings))


def _no_adjustment(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    if not options.bundle:
        return "the two-view bundle adjustment is off (options.bundle)"
    if len(ctx.structure.point_match_index) < options.steps.min_inliers:
        return (f"only {len(ctx.structure.point_match_index)} triangulated inliers "
                f"(the adjustment needs {options.steps.min_inliers})")
    return None


#: the camera families that have a lens-model ladder (:func:`core.pipeline.two_view.lens_choice.ladder_for`)
LADDER_FAMILIES = ("fisheye",) + MIRRORS


def _lens_choice_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    if ctx.state.camera.model.family not in LADDER_FAMILIES:
        return (f"the lens-model ladders are for fish-eyes and mirrors ({', '.join(LADDER_FAMILIES)}); this camera "
                f"is {ctx.state.camera.model.family}")
    if not options.polynomial:
        return "the lens-model choice is off (options.polynomial)"
    no_adjustment = _no_adjustment(ctx, options)
    if no_adjustment is not None:
        return no_adjustment
    # a model chosen on inliers that are not more than chance would only fit the noise of random matches (and its
    # re-classification at the fitted noise take hundreds of them in): the hierarchy's result goes on to be refused
    chance, _ = judges.chance_verdict(ctx.state, options)
    if chance.failed:
        return "the hierarchy's inliers are not more than chance: no lens model is chosen on them"
    return None


def _failed_adjustment(ctx: TwoViewContext, exc: Exception, what: str) -> TwoViewContext:
    """A failed adjustment (``what``: which one) keeps the estimate of the hierarchy; its warning says what failed
    on which images, why it likely did (a singular system: parameters the inliers do not determine) and what to
    do."""
    why = (": its equations are singular, the inliers do not determine every parameter of the camera and the "
           "pose (a camera that hardly moved, few inliers or inliers over a small part of the view field)"
           if isinstance(exc, np.linalg.LinAlgError) else "")
    return ctx.evolve(estimate=ctx.structure, bundle_failed=True, warnings=ctx.warnings + (
        f"bundle adjustment failed: {what} of image 1 and image 2 stopped ({exc}){why}; the result is the "
        f"hierarchy's estimate before it, not adjusted; take the images from places farther apart, with matches "
        f"over the whole view field",))


ADJUSTMENT_ERRORS = (BundleError, CameraModelError, GeometryError, ValueError, np.linalg.LinAlgError)

#: the lens-model choice is made again when the re-classification changes this fraction of the inliers
LADDER_RERUN_FRACTION = 0.02
#: the re-classification after the lens-model choice uses the noise estimated by its adjustment, but at least
#: this fraction of the assumed noise (an upper guess within a factor of two: 1 px for real matches at 0.5 px;
#: a gate much tighter than the matches' spread drops good rim matches and lets a free polynomial drift)
NOISE_FLOOR = 0.5


#: the mirror ladder adjusts with the Cauchy loss of the two-view bundle adjustment (BundleStepOptions.loss_sigmas
#: times the assumed noise): the few false matches the hierarchy's inliers keep near their epipolar curves (F1 0.989)
#: dominate the squared loss's chi2 and there favour the free unified model (its RMS 0.295 px against 0.319 at the
#: field of view, on a 200 deg mirror of xi = 0.6; on the true inliers alone 0.254 against 0.255, the one-parameter
#: fit 0.03 deg from the truth). Measured at 1 and 2 sigma: that mirror 0.007 and 0.198 deg off, the parabola of a
#: 220 deg stereographic lens 0.154 and 0.003 deg (both within the two views' standard error, 0.2-0.6 deg)
MIRROR_LOSS_SIGMAS = BundleStepOptions().loss_sigmas


def ladder_loss_px(family: str, sigma_px: float) -> float | None:
    """The Cauchy loss scale (px) of the ladder adjustments of ``family``: None (the squared loss) for a fish-eye,
    MIRROR_LOSS_SIGMAS sigma_px for a mirror."""
    return None if family == "fisheye" else MIRROR_LOSS_SIGMAS * sigma_px


def _lens_choice(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The lens model chosen by BIC among the ladder of the family (:func:`core.pipeline.two_view.lens_choice.ladder_for`:
    the fish-eye ladder, or the mirror models the camera choice allows, the unified one also at the nominal field of
    view), each adjusted by
    maximum likelihood on the triangulated inliers of the hierarchy's estimate. Then all matches are
    re-classified with the chosen camera at k sigma, sigma the noise estimated by the adjustment (floored at
    NOISE_FLOOR of the assumed one: the assumed noise is an upper guess, e.g. 1 px for real matches that
    reach 0.5 px, and a looser gate lets in mismatches near the epipolar curves whose pull on the weakly
    determined theta(r) is large); when the inliers changed, the choice is made again on the new ones
    (more than LADDER_RERUN_FRACTION of them) or the chosen model adjusted on them, at most
    ``bundle_passes`` times. The influence check follows as its own step."""
    t0 = time.perf_counter()
    state, step_options = ctx.state, options.steps
    base = ctx.structure
    camera, R, t, mask, idx = base.camera, base.R, base.t, base.inlier_mask, base.point_match_index
    ladder = ladder_for(ctx.camera, camera.model.family, ctx.family_evidence)
    nominal = {"theta_max": state.theta_max}
    loss = ladder_loss_px(camera.model.family, state.sigma_px)
    try:
        best, rec = select_lens_model(camera, R, t, base.points3d, state.matches[idx, :2], state.matches[idx, 2:],
                                      state.view_field2, ladder, SubReporter(reporter, 0.0, 0.5),
                                      theta_range_of(state), loss, nominal, ctx.executor)
        cam, R, t, points = best.camera, best.R, best.t, best.points
        termination, iterations = best.termination, best.iterations
        rerun = False
        thr = None
        for k in range(options.bundle_passes):
            span = SubReporter(reporter, 0.5 + 0.5 * k / options.bundle_passes,
                               0.5 + 0.5 * (k + 1) / options.bundle_passes)
            sigma = max(rec["sigma_px"], NOISE_FLOOR * state.sigma_px)
            new_mask, _, thr = rescore(state, cam, R, t, step_options.inlier_sigmas, sigma)
            new_points, new_idx, _ = triangulate_inliers(state, cam, R, t, new_mask, options.min_parallax_deg)
            if np.array_equal(new_idx, idx) or len(new_idx) < step_options.min_inliers:
                mask = new_mask if len(new_idx) >= step_options.min_inliers else mask
                break
            changed = len(np.setxor1d(new_idx, idx)) > LADDER_RERUN_FRACTION * len(idx)
            if changed and not rerun:
                rerun = True
                best, rec = select_lens_model(cam, R, t, new_points, state.matches[new_idx, :2],
                                              state.matches[new_idx, 2:], state.view_field2, ladder, span,
                                              theta_range_of(state), loss, nominal, ctx.executor)
            else:
                zero = fixed_of(best.label)
                best = adjust_candidate(best.label, cam, zero, R, t, new_points, state.matches[new_idx, :2],
                                        state.matches[new_idx, 2:], state.view_field2, reporter=span,
                                        loss_scale_px=loss)
            cam, R, t, points, idx, mask = best.camera, best.R, best.t, best.points, new_idx, new_mask
            termination, iterations = best.termination, iterations + best.iterations
    except EstimationError as exc:
        return ctx.evolve(lens_failed=True, warnings=ctx.warnings + (
            f"lens model choice failed, the model is the hierarchy's: {exc}",))
    except ADJUSTMENT_ERRORS as exc:
        return _failed_adjustment(ctx, exc, "the adjustment of the lens-model choice")
    rec = dict(rec, label=best.label, model=cam.model.name, inliers=int(np.asarray(mask).sum()), rerun=rerun,
               threshold_px=float(thr), params=_params(cam), termination=termination, iterations=int(iterations),
               seconds=time.perf_counter() - t0)
    est = Estimate(cam, R, t, np.array(mask, bool), points, idx, float(thr), best)
    return ctx.evolve(estimate=est, records=ctx.records + (rec,))


#: most rounds of the influence check (:func:`_influence`)
INFLUENCE_ROUNDS = 3


def _influence(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The influence check after the lens-model choice (:mod:`core.pipeline.two_view.influence`): matches whose
    removal alone would move theta(r) by more than INFLUENCE_LIMIT standard errors are not measurements
    of one scene point (false matches lying within the noise of their epipolar curves, which no residual
    gate can reject) and are dropped; the chosen model is adjusted again by maximum likelihood on the
    rest, at most INFLUENCE_ROUNDS times. A mirror chosen at the nominal field of view is returned as the unified
    model of the same theta(r) (:func:`core.pipeline.two_view.lens_choice.as_unified`)."""
    t0 = time.perf_counter()
    state, est = ctx.state, ctx.estimate
    best, idx = est.candidate, est.point_match_index
    zero = fixed_of(best.label)
    mask = np.array(est.inlier_mask, bool)
    dropped, iterations = 0, 0
    try:
        for _ in range(INFLUENCE_ROUNDS):
            reporter.check_cancelled()
            m = state.matches[idx]
            influence = theta_influence(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:], zero,
                                        state.camera_for(2, best.camera))
            bad = ~(influence.z <= INFLUENCE_LIMIT)
            if not bad.any() or len(idx) - int(bad.sum()) < options.steps.min_inliers:
                break
            keep = ~bad
            try:
                adjusted = adjust_candidate(best.label, best.camera, zero, best.R, best.t, best.points[keep],
                                            m[keep, :2], m[keep, 2:], state.view_field2,
                                            loss_scale_px=ladder_loss_px(best.camera.model.family, state.sigma_px))
            except BundleError:
                break
            mask[idx[bad]] = False
            dropped += int(bad.sum())
            iterations += adjusted.iterations
            best, idx = adjusted, idx[keep]
    except EstimationError as exc:
        return ctx.evolve(estimate=ctx.structure, lens_failed=True, records=ctx.records[:-1], warnings=ctx.warnings
                          + (f"lens model choice failed, the model is the hierarchy's: {exc}",))
    except ADJUSTMENT_ERRORS as exc:
        return _failed_adjustment(ctx.evolve(records=ctx.records[:-1]), exc, "the adjustment of the influence check")
    cam = as_unified(best.camera)
    lens = dict(ctx.records[-1], label=best.label, model=cam.model.name, inliers=int(mask.sum()),
                params=_params(cam), influence_rejected=int(dropped),
                iterations=int(ctx.records[-1]["iterations"] + iterations))
    own = {"name": "influence check (matches that alone move theta(r))", "model": cam.model.name,
           "inliers": int(mask.sum()), "seconds": time.perf_counter() - t0, "params": _params(cam),
           "influence_rejected": int(dropped), "limit_std": float(INFLUENCE_LIMIT), "iterations": int(iterations)}
    summary = _adjustment_record(cam, mask, lens["threshold_px"], lens["termination"], lens["iterations"],
                                 lens["seconds"] + own["seconds"])
    est = Estimate(cam, best.R, best.t, mask, best.points, idx, est.threshold_px)
    # the ladder may end in another mirror family than the family choice (the unified model over the parabola):
    # the choice's warning that the family was left out no longer holds
    stale = f"camera family left out: {cam.model.family}"
    warnings = ctx.warnings if cam.model.family == ctx.state.camera.model.family else tuple(
        w for w in ctx.warnings if not w.startswith(stale))
    return ctx.evolve(estimate=est, records=ctx.records[:-1] + (lens, own, summary), warnings=warnings)


def _adjustment_record(cam: Camera, mask, threshold_px: float, termination: str, iterations: int,
                       seconds: float) -> dict:
    return {"name": "two-view bundle adjustment", "model": cam.model.name, "inliers": int(np.sum(mask)),
            "seconds": float(seconds), "params": _params(cam), "threshold_px": float(threshold_px),
            "ransac_iterations": 0, "termination": termination, "iterations": int(iterations)}


def _params(camera: Camera) -> dict:
    return {k: float(v) for k, v in zip(camera.model.param_names, camera.params)}


def _bundle_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    if ctx.bundle_failed:
        return "the adjustment failed: the result is the hierarchy's estimate"
    if ctx.estimate is not ctx.structure:
        return "the lens-model choice adjusted the camera"
    if ctx.state.camera.model.family in LADDER_FAMILIES and options.polynomial and not ctx.lens_failed:
        return f"the lens-model choice adjusts a {ctx.state.camera.model.family} camera"
    return _no_adjustment(ctx, options)


def _bundle(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """Bundle adjustment passes (at most ``options.bundle_passes``), each a
    :func:`core.pipeline.two_view.structure.bundle_step` (re-classifying all matches against the spread of the
    hierarchy's inliers) followed by re-triangulating the inliers optimally with the adjusted camera
    (:func:`core.pipeline.two_view.structure.triangulate_inliers`): in the flat valley of theta(r) against the
    pose the points' block step speeds the adjustment up a lot. Stops when theta(r) moves by less
    than 0.005 deg."""
    t0 = time.perf_counter()
    state, est = ctx.state, ctx.structure
    camera, R, t, mask, points, idx = (est.camera, est.R, est.t, est.inlier_mask, est.points3d,
                                       est.point_match_index)
    r = np.linspace(0.0, camera.r_max, 65)
    bundle_options = BundleStepOptions(sigma_px=options.sigma_px, inlier_sigmas=options.steps.inlier_sigmas)
    iterations = 0
    rec = thr = None
    std: dict = {}
    try:
        for k in range(options.bundle_passes):
            reporter.update(k / options.bundle_passes, f"bundle adjustment pass {k + 1}")
            adjusted = bundle_step(state.evolve(camera=camera, R=R, t=t, points3d=points, point_inliers=idx),
                                   bundle_options, reporter)
            rec = adjusted.steps[-1]
            iterations += rec["iterations"]
            moved = float(np.degrees(np.abs(adjusted.camera.theta_of_r(r) - camera.theta_of_r(r)).max()))
            camera, R, t, mask, thr = (adjusted.camera, adjusted.R, adjusted.t, adjusted.inlier_mask,
                                       rec["threshold_px"])
            std = rec["intrinsics_std"]
            points, idx, _ = triangulate_inliers(state, camera, R, t, mask, options.min_parallax_deg)
            if len(idx) < options.steps.min_inliers:
                raise EstimationError(f"only {len(idx)} inliers left after the bundle adjustment")
            if moved < 0.005:
                break
    except ADJUSTMENT_ERRORS as exc:
        return _failed_adjustment(ctx, exc, "the two-view bundle adjustment")
    summary = dict(_adjustment_record(camera, mask, thr, rec["termination"], iterations, time.perf_counter() - t0),
                   intrinsics_std=dict(std), rms_px=rec["rms_px"], sigma_px=rec["sigma_px"])
    return ctx.evolve(estimate=Estimate(camera, R, t, mask, points, idx, float(thr)), records=ctx.records + (summary,))


#: a final RMS reprojection error above this many times the assumed noise (sigma_px) is no result: measured,
#: results are at 0.1-0.7 sigma on the real and synthetic pairs; 168 px (168 sigma) on two cut-outs of fish-eye
#: images without a view-field boundary, where a spurious small circle was taken for the view field
RMS_REFUSE_SIGMAS = 10.0


def _statistics_of(state: TwoViewState, camera: Camera, R, t, points, idx):
    """rms_angular_deg and rms_reprojection_px of the points (K, 3) of matches idx (K,)."""
    if len(idx) == 0:
        return math.inf, math.inf
    cam1, cam2 = state.camera_for(1, camera), state.camera_for(2, camera)
    X2 = points @ R.T + t
    d1, d2, ok = reprojection_errors_px(state, camera, R, t, points, idx)
    rms_px = float(np.sqrt(np.mean(np.concatenate([d1[ok], d2[ok]]) ** 2 / 2.0))) if ok.any() else math.inf
    m1 = cam1.pixels_to_rays(state.matches[idx, :2])
    m2 = cam2.pixels_to_rays(state.matches[idx, 2:])
    a1 = np.arccos(np.clip(np.einsum("ij,ij->i", m1, points / np.linalg.norm(points, axis=1, keepdims=True)), -1, 1))
    a2 = np.arccos(np.clip(np.einsum("ij,ij->i", m2, X2 / np.linalg.norm(X2, axis=1, keepdims=True)), -1, 1))
    rms_ang = float(np.degrees(np.sqrt(np.mean(np.concatenate([a1, a2]) ** 2))))
    return rms_ang, rms_px


#: a rival family's fit is a different lens beyond this (deg;
#: :func:`core.pipeline.two_view.family_choice.rival_fit_warning`): the rival is a hierarchy state, not adjusted,
#: and an adjustment moves its start by up to MAX_DRIFT_DEG (the parabola of a 220 deg stereographic lens: 7.9 deg;
#: its fish-eye fit at 80 % outliers 9.9 deg from the result), and a different lens is MAX_START_ERROR_DEG beyond
RIVAL_LENS_DEG = MAX_START_ERROR_DEG + MAX_DRIFT_DEG


def _statistics(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The result: the parallax and coverage warnings of the final model, rms_angular_deg (angle between measured
    rays and the directions to the points) and rms_reprojection_px over the final inliers; a final RMS above
    RMS_REFUSE_SIGMAS times the assumed noise is refused (no consistent two-view geometry)."""
    final, est = ctx.state, ctx.estimate
    cam, R, t, mask, points, idx = (est.camera, est.R, est.t, est.inlier_mask, est.points3d,
                                    est.point_match_index)
    if len(idx) == 0:
        raise EstimationError("no inlier could be triangulated in front of both cameras")
    _, _, parallax = triangulate_inliers(final, cam, R, t, mask, options.min_parallax_deg)
    # the parallax of the final model replaces the triangulation step's (one warning, the final number)
    warnings = [w for w in ctx.warnings if not w.startswith("small parallax")]
    vf1, vf2 = ctx.view_field1, ctx.view_field2
    m = ctx.matches
    for warning in (small_parallax_warning(parallax), coverage_warning(m[mask], vf1, vf2, ctx.image_size)):
        if warning is not None:
            warnings.append(warning)
    choice = ctx.choice
    # another family that explains the matches about as well with a different lens: the choice is not decided
    rival = None if choice is None else rival_fit_warning(choice.family, cam, mask, choice.rivals, RIVAL_LENS_DEG)
    if rival is not None:
        warnings.append(rival)
    rms_ang, rms_px = _statistics_of(final, cam, R, t, points, idx)
    if not (math.isfinite(rms_px) and rms_px <= RMS_REFUSE_SIGMAS * options.sigma_px):
        raise EstimationError(f"no consistent two-view geometry: the final model leaves an RMS reprojection error "
                              f"of {rms_px:.1f} px over its {int(mask.sum())} inliers (the matches' noise is "
                              f"taken as {options.sigma_px:g} px)")
    deviation = judges.theta_deviation_of(ctx)       # once: the warning's and the verdict's (judges.judge_result)
    precision = theta_precision_warning(deviation, cam.r_max)
    if precision is not None:
        warnings.append(precision)
    reporter.update(1.0, f"done: {cam.model.name}, {int(mask.sum())} inliers, RMS {rms_px:.3f} px")
    records = tuple(r for r in final.steps) + tuple(r for r in ctx.records if not r["name"].startswith("triangulation"))
    result = TwoViewResult(
        camera=cam, view_field2=None if vf2 == vf1 else vf2, R=np.asarray(R), t=np.asarray(t) / np.linalg.norm(t),
        matches=m, scores=None if ctx.scores is None else np.asarray(ctx.scores, float),
        inlier_mask=np.asarray(mask, bool), points3d=points, point_match_index=idx, rms_angular_deg=rms_ang,
        rms_reprojection_px=rms_px, steps=records, warnings=tuple(warnings), family=cam.model.family,
        gric={} if choice is None else dict(choice.scores), choice="" if choice is None else choice.reason,
        fov_deg=ctx.fov_deg, image_size=ctx.image_size, seconds=time.perf_counter() - ctx.t_start,
        median_parallax_deg=parallax, family_choice=None if choice is None else choice.to_dict(),
        theta_deviation=deviation)
    return ctx.evolve(result=result)


# ---- from two images: guided matching and the second calibration ------------------------------------------
def _guided_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    if not options.guided:
        return "guided matching is off (options.guided)"
    if ctx.features is None or ctx.images is None:
        return "the matches were given: guided matching needs the images and their features"
    return None


def _guided(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The matcher's two-view search through the first calibration (:func:`core.features.guided.match_two_views`
    with :data:`GUIDED`: first-E candidates in support order with retries on hard pairs, guided matching along
    their epipolar curves, the E with most inliers), then the sub-pixel refinement of those matches
    (``options.refine``, unless detection ran on a reduced copy: it needs the full-resolution grey images)."""
    from core.features.guided import match_two_views

    first = ctx.result
    ctx = ctx.evolve(first=first, guided=None, second=None)
    reporter.update(0.0, f"guided matching along the epipolar curves ({len(first.inliers)} inliers so far)")
    try:
        again = match_two_views(ctx.images[0], ctx.images[1], ctx.view_field1, first.camera, ctx.view_field2,
                                first.camera2(), _guided_options(options), features=ctx.features,
                                tentative=ctx.tentative)
    except (InputError, ValueError) as exc:
        return ctx.evolve(result=replace(first, warnings=first.warnings + (f"guided matching failed: {exc}",)),
                          first=replace(first, warnings=first.warnings + (f"guided matching failed: {exc}",)))
    if not again.guided or len(again.matches.xy) < max(MIN_MATCHES, len(first.inliers)):
        return ctx.evolve(guided_found=len(again.matches.xy) if again.guided else 0)
    kept_fraction = 1.0
    n_guided = len(again.matches.xy)
    found = again.matches
    refine = _refinement(ctx, options)
    if refine is not None:
        reporter.update(0.5, f"refining {n_guided} guided matches")
        found = _refine_found(found, *ctx.features, _grays(ctx), ctx.view_field1, ctx.view_field2, refine)
        if not refine.tentative:
            kept_fraction = len(found.xy) / max(n_guided, 1)
        if len(found.xy) < MIN_MATCHES:
            return ctx.evolve(guided_found=n_guided)
    return ctx.evolve(guided=found, guided_found=n_guided, kept_fraction=kept_fraction)


def _second_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    if ctx.guided is None:
        return "no guided matches to calibrate on (fewer than the first calibration's inliers, or none)"
    return None


def _second(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The calibration rows of the table run again on the guided matches (their order the matcher's scores);
    the second calibration is kept when it has more inliers than the first's times the fraction of the guided
    matches the refinement kept; else the first stays (with a warning when the second failed)."""
    first = ctx.first
    scores = None if ctx.guided.scores is None else np.asarray(ctx.guided.scores, float)
    start = ctx.calibration_start().evolve(matches=np.asarray(ctx.guided.xy, float), scores=scores, verdicts={
        k: v for k, v in ctx.verdicts.items() if step_by_key(k).stage in ("input", "guided")})
    try:
        done = run_steps(start, steps_for(ctx.camera, ("calibration",)), options, reporter)
    except EstimationError as exc:
        return ctx.evolve(result=replace(first, warnings=first.warnings + (
            f"the run on the guided matches failed ({exc}); the result is that of the tentative matches",)))
    second = done.result
    kept = ctx.evolve(second=second, result=first)
    if second.inlier_mask.sum() <= ctx.kept_fraction * first.inlier_mask.sum():
        return kept
    note = {"name": "guided matching (epipolar curves of the first calibration)", "model": first.camera.model.name,
            "inliers": int(first.inlier_mask.sum()), "seconds": float(first.seconds), "params": _params(first.camera),
            "tentative": int(len(ctx.tentative.xy)), "guided": int(ctx.guided_found),
            "refined": int(len(ctx.guided.xy)) if _refinement(ctx, options) is not None else None}
    result = replace(second, steps=(note,) + second.steps, seconds=first.seconds + second.seconds)
    return done.evolve(second=second, result=result)


# ---- after the two views: the walkthrough and omnisfm reconstruct ------------------------------------------
#: the noncentral refinement's mirror and lens when the options give none: a parabolic mirror of a = 16 mm seen
#: from 100 mm, a hyperbolic one of A = 28 mm, B = 23 mm seen from 72.5 mm (the sample rigs of make_samples.py), a
#: spherical one of R = 30 mm seen from 300 mm (ten radii: the distant camera of its central approximation,
#: core/cameras/models/spherical.py)
NONCENTRAL_DEFAULTS = {
    "paracatadioptric": NoncentralStepOptions(mirror_mm=(16.0,), lens_distance_mm=100.0, iterations=30),
    "hyperbolic": NoncentralStepOptions(mirror_mm=(28.0, 23.0), lens_distance_mm=72.5, iterations=30),
    "spherical": NoncentralStepOptions(mirror_mm=(30.0,), lens_distance_mm=300.0, iterations=30),
}


def noncentral_options(options: TwoViewOptions, family: str) -> NoncentralStepOptions:
    """The noncentral refinement's options: ``options.noncentral``, else the defaults of the mirror family."""
    if options.noncentral is not None:
        return options.noncentral
    return NONCENTRAL_DEFAULTS.get(family, NONCENTRAL_DEFAULTS["paracatadioptric"])


def _noncentral_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    family = ctx.result.family if ctx.result is not None else ctx.family
    if family not in MIRRORS:
        return (f"The noncentral refinement models a lens looking at a mirror: it applies to catadioptric "
                f"cameras ({', '.join(MIRRORS)}) only, not to a {family} camera.")
    return None


def _noncentral(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The noncentral refinement of the central estimate on its inliers
    (:func:`core.pipeline.two_view.noncentral.noncentral_refinement`: eq. 25, then the reprojection error of §5.2;
    undetermined parameters held at their prior), then the central and the noncentral model compared by BIC
    (:func:`core.pipeline.two_view.noncentral.choose_model`): the context's ``noncentral`` is the
    :class:`~core.pipeline.two_view.noncentral.NoncentralChoice`."""
    from core.pipeline.two_view.noncentral import compare_with_noncentral

    res = ctx.result
    return ctx.evolve(noncentral=compare_with_noncentral(res, noncentral_options(options, res.family), reporter))


#: the fewest images of the multi-view step
MIN_VIEWS = 3


def _multi_view_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    n = 0 if ctx.project is None else len(ctx.project.images)
    if n < MIN_VIEWS:
        return f"The multi-view step needs at least {MIN_VIEWS} images; this project has {n}."
    return None


def sequence_options(camera: str, options: TwoViewOptions):
    """The options of ``omnisfm reconstruct --camera CAMERA --seed SEED --sigma SIGMA``."""
    from core.pipeline.multi_view.sequence import SequenceOptions

    return SequenceOptions(camera=camera, seed=int(options.seed),
                           two_view=TwoViewOptions(sigma_px=options.sigma_px, seed=int(options.seed)))


def _multi_view(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """All images (as ``omnisfm reconstruct``): the consecutive pairs autocalibrated, their parameters averaged,
    the poses chained, one global bundle adjustment and the densification
    (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`), with the project folder's cache of each
    image's view-field detection and features (:mod:`core.io.image_cache`) when the project has a folder."""
    from core.io.image_cache import ImageCache
    from core.pipeline.multi_view.sequence_project import reconstruct_project

    cache = None if ctx.project.folder is None else ImageCache(ctx.project.folder)
    result, updated = reconstruct_project(ctx.project, sequence_options(ctx.camera, options), reporter, cache=cache)
    return ctx.evolve(sequence=(result, updated))


def _lines_skip(ctx: TwoViewContext, options: TwoViewOptions) -> str | None:
    p = ctx.project
    rec = None if p is None else p.reconstruction
    if p is None or p.calibration is None or rec is None or int(np.sum(rec.pose_valid)) < 2:
        return ("The line step needs a calibrated project with two posed images: run the calibration or the "
                "multi-view step first.")
    return None


def _lines(ctx: TwoViewContext, options: TwoViewOptions, reporter: Reporter) -> TwoViewContext:
    """The line stage of ``omnisfm reconstruct`` on the project: arcs detected, matched, triangulated on the
    sphere with the project's own line tracks, then adjusted with the points as the multi-view step adjusted them
    (:func:`core.pipeline.lines.multi_view_lines.add_project_lines`), with the project folder's cache of each image's
    arcs (:mod:`core.io.image_cache`; "Auto-match lines" and ``omnisfm reconstruct`` keep them there) when the project
    has a folder."""
    from core.io.image_cache import ImageCache
    from core.pipeline.lines.multi_view_lines import PointAdjustment, add_project_lines

    adjustment = PointAdjustment.of_sequence(sequence_options(ctx.camera, options),
                                             None if ctx.sequence is None else ctx.sequence[0])
    cache = None if ctx.project.folder is None else ImageCache(ctx.project.folder)
    return ctx.evolve(lines=add_project_lines(ctx.project, reporter, adjustment=adjustment, cache=cache))


# ---- the table ----------------------------------------------------------------------------------------------
ALL = CAMERA_CHOICES
HIERARCHY_OPTIONS = ("sigma_px", "seed", "steps.inlier_sigmas", "steps.pep_max_iterations")


def _family_row(key: str, title: str, step: Callable, reads: str, writes: str, families: tuple[str, ...]) -> TwoViewStep:
    """The row of a family's hierarchy step (:func:`_hierarchy_step` from ``reads`` to ``writes``), skipped under
    ``auto`` when the images' evidence excludes ``writes`` and judged against the step before (``reads``)."""
    return TwoViewStep(key, title, _hierarchy_step(step, reads, writes), families, HIERARCHY_OPTIONS, ("hierarchy",),
                       "calibration", skip=_excluded_by_evidence(writes), judge=judges.judge_hierarchy(reads))

TWO_VIEW_STEPS: tuple[TwoViewStep, ...] = (
    TwoViewStep("view_field", "View field", _view_field, ALL, (), ("images", "view_field1"), "input",
                judge=judges.judge_input),
    TwoViewStep("matching", "Matching", _matching, ALL, ("seed", "features", "refine"),
                ("images", "view_field1", "view_field2", "matches"), "input", judge=judges.judge_input),
    TwoViewStep("zero", "Zero-parameter (equi-angular, 8-point)", _zero, ALL,
                ("sigma_px", "seed", "steps.inlier_sigmas", "steps.max_iterations", "steps.zero_step_slack_deg"),
                ("matches", "scores", "view_field1", "view_field2"), "calibration",
                judge=judges.judge_hierarchy("shared")),
    TwoViewStep("linear", "One-parameter linear (eq. 16)",
                _hierarchy_step(steps.one_parameter_linear_step, "shared", "shared"), ALL, HIERARCHY_OPTIONS,
                ("hierarchy",), "calibration", judge=judges.judge_hierarchy("shared")),
    _family_row("nonlinear", "One-parameter nonlinear (eq. 17)", steps.one_parameter_nonlinear_step, "fisheye",
                "fisheye", ("auto", "fisheye")),
    _family_row("two_param", "Two-parameter (eq. 15)", steps.two_parameter_step, "fisheye", "fisheye",
                ("auto", "fisheye")),
    _family_row("para", "Para-catadioptric (§4.1.1)", steps.paracatadioptric_step, "shared", "paracatadioptric",
                ("auto", "paracatadioptric", "hyperbolic")),
    _family_row("hyperbolic_fov", "Hyperbolic at the field of view (xi, 9-point)", steps.hyperbolic_fov_step,
                "paracatadioptric", "hyperbolic", ("auto", "hyperbolic")),
    _family_row("hyperbolic", "Hyperbolic (unified model)", steps.hyperbolic_step, "hyperbolic", "hyperbolic",
                ("auto", "hyperbolic")),
    _family_row("spherical", "Spherical mirror (central approximation, §5.1)", steps.spherical_step, "shared",
                "spherical", ("auto", "spherical")),
    TwoViewStep("family_choice", "Camera family by GRIC", _family_choice, ("auto",), ("sigma_px",),
                ("hierarchy", "failed", "family_evidence"), "calibration", judge=judges.judge_family_choice),
    TwoViewStep("triangulation", "Triangulation", _triangulation, ALL, ("min_parallax_deg",), ("state",),
                "calibration", judge=judges.judge_triangulation),
    TwoViewStep("lens_choice", "Lens model (bundle adjustment per model, BIC)", _lens_choice, ALL,
                ("polynomial", "bundle", "bundle_passes", "sigma_px", "steps.inlier_sigmas", "min_parallax_deg"),
                ("state", "structure"), "calibration", _lens_choice_skip, judges.judge_adjustment),
    TwoViewStep("influence", "Influence check", _influence, ALL, ("steps.min_inliers",),
                ("state", "estimate"), "calibration",
                lambda ctx, options: None if ctx.estimate is not None and ctx.estimate.candidate is not None
                else "no lens-model choice to check", judges.judge_adjustment),
    TwoViewStep("bundle", "Bundle adjustment", _bundle, ALL,
                ("bundle", "bundle_passes", "sigma_px", "steps.inlier_sigmas", "min_parallax_deg"),
                ("state", "structure"), "calibration", _bundle_skip, judges.judge_adjustment),
    TwoViewStep("statistics", "Result (RMS, parallax, coverage)", _statistics, ALL, ("sigma_px", "min_parallax_deg"),
                ("state", "estimate"), "calibration", judge=judges.judge_result),
    TwoViewStep("guided", "Guided matching and sub-pixel refinement", _guided, ALL, ("guided", "refine", "seed"),
                ("images", "features", "tentative", "result"), "guided", _guided_skip, judges.judge_guided),
    TwoViewStep("second", "Calibration on the guided matches", _second, ALL, HIERARCHY_OPTIONS,
                ("guided", "first"), "guided", _second_skip, judges.judge_second),
    TwoViewStep("noncentral", "Noncentral refinement for mirrors", _noncentral,
                ALL, ("noncentral",), ("result",), "after", _noncentral_skip, judges.judge_noncentral),
    TwoViewStep("multi_view", "Multi-view with densification (omnisfm reconstruct)", _multi_view, ALL,
                ("sigma_px", "seed"), ("project",), "after", _multi_view_skip, judges.judge_multi_view),
    TwoViewStep("lines", "Lines (3D segments, omnisfm reconstruct)", _lines, ALL, ("sigma_px",), ("project",),
                "after", _lines_skip, judges.judge_lines),
)


def steps_for(camera: str, stages: tuple[str, ...] = ("input", "calibration", "guided")) -> tuple[TwoViewStep, ...]:
    """The rows of ``camera`` (a family or "auto") in the given stages, in order (default: what
    ``omnisfm autocalibrate`` runs from two images)."""
    if camera not in CAMERA_CHOICES:
        raise PipelineInputError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
    return tuple(s for s in TWO_VIEW_STEPS if camera in s.families and s.stage in stages)


def step_by_key(key: str) -> TwoViewStep:
    for s in TWO_VIEW_STEPS:
        if s.key == key:
            return s
    raise KeyError(f"no two-view step {key!r}")


def run_step(step: TwoViewStep, ctx: TwoViewContext, options: TwoViewOptions,
             reporter: Reporter = NULL_REPORTER) -> tuple[TwoViewContext, str | None]:
    """One row on ``ctx``: (the new context with the row's verdict in its ``verdicts``, why it did nothing or
    None)."""
    reporter.check_cancelled()
    reason = step.skip(ctx, options)
    if reason is not None:
        return ctx, reason
    after = step.run(ctx, options, reporter)
    verdict = None if step.judge is None else step.judge(ctx, after, options)
    if verdict is not None:
        after = after.evolve(verdicts={**after.verdicts, step.key: verdict})
    return after, None


def run_steps(ctx: TwoViewContext, rows, options: TwoViewOptions, reporter: Reporter = NULL_REPORTER) -> TwoViewContext:
    """The rows in order, each with its share of the progress."""
    n = max(len(rows), 1)
    for i, step in enumerate(rows):
        ctx, _ = run_step(step, ctx, options, SubReporter(reporter, i / n, (i + 1) / n))
        reporter.update((i + 1) / n, f"{step.title}: done")
    return ctx


def family_of(state: TwoViewState) -> str:
    return state.camera.model.family if state.camera is not None else "unknown"


__all__ = ["CAMERA_CHOICES", "FAMILIES", "GUIDED", "MIN_VIEWS", "TWO_VIEW_STEPS", "TwoViewStep", "family_of",
           "noncentral_options", "refinement_possible", "run_step", "run_steps", "sequence_options", "step_by_key",
           "steps_for"]

"""Verdicts on the results of the pipeline's steps: good, doubtful or failed, each with its reasons.

One verdict per row of the two-view table (:data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`, judged by
:mod:`core.pipeline.two_view.judges`) and one for the multi-view sequence
(:func:`core.pipeline.multi_view.sequence.sequence_verdict`), so that ``omnisfm autocalibrate`` /
``reconstruct`` (RESULT.json's ``"verdict"``, exit 3 on a failed one) and the walkthrough (its marks) agree.
Each criterion below states its threshold and why; a reason is a sentence that names the numbers.

* :func:`inliers_against_chance` -- the inliers against those a random match gives (a-contrario test);
* :func:`undetermined_parameters` -- a standard deviation above its parameter's value;
* :func:`fit_against_previous` -- a step that worsens the fit of the step before it;
* :func:`loop_gap` -- the end-point gap of a closed sequence;
* :func:`motion` -- parallax: a static or rotation-only camera cannot be calibrated by the epipolar geometry;
* :func:`coverage` -- the inliers' coverage of the view field;
* :func:`theta_against_pairs` -- a many-view θ(r) that the pairs' own calibrations do not support;
* :func:`theta_undetermined` -- a θ(r), of many views or of two, whose standard deviation does not exclude
  missing the goal (and the two-view warning's weaker test);
* :func:`poses_against_pairs` -- final poses that the pairs' own relative motions do not support;
* :func:`not_trustworthy` -- the one verdict that gathers the evidence against a calibration;
* :func:`lines_verdict` -- the 3D lines: their count, the fraction rejected, their residuals against the points'
  noise and whether the joint adjustment with the points was kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import bdtrc, gammaln

from core.errors import InputError

GOOD, DOUBTFUL, FAILED = "good", "doubtful", "failed"
STATUSES = (GOOD, DOUBTFUL, FAILED)
_SEVERITY = {GOOD: 0, DOUBTFUL: 1, FAILED: 2}


class VerdictError(InputError):
    """A verdict that cannot be made or read (the message names the value)."""


@dataclass(frozen=True)
class Verdict:
    """status: "good", "doubtful" or "failed"; reasons: sentences naming the numbers, the worst first; levels: the
    status of the check each reason comes from (a combined verdict's passed checks stay "good"; default: every
    reason at ``status``)."""

    status: str = GOOD
    reasons: tuple[str, ...] = ()
    levels: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise VerdictError(f"a verdict's status must be one of {', '.join(STATUSES)}, got {self.status!r}")
        reasons = tuple(self.reasons)
        if not all(isinstance(r, str) for r in reasons):
            raise VerdictError(f"a verdict's reasons must be strings, got {reasons!r}")
        levels = tuple(self.levels) or (self.status,) * len(reasons)
        if len(levels) != len(reasons) or not all(v in STATUSES for v in levels):
            raise VerdictError(f"a verdict's levels must be one of {', '.join(STATUSES)} per reason, got {levels!r}")
        object.__setattr__(self, "reasons", reasons)
        object.__setattr__(self, "levels", levels)

    @property
    def failed(self) -> bool:
        return self.status == FAILED

    def to_dict(self) -> dict:
        """The JSON object {"status": ..., "reasons": [...]}."""
        return {"status": self.status, "reasons": list(self.reasons)}


def combine(*verdicts: Verdict | None) -> Verdict:
    """One verdict of several (None ignored): the worst status, the reasons of the failed ones first, then the
    doubtful, then the good ones (each once)."""
    given = [v for v in verdicts if v is not None]
    if not given:
        return Verdict()
    status = max((v.status for v in given), key=_SEVERITY.__getitem__)
    reasons: list[str] = []
    levels: list[str] = []
    for level in (FAILED, DOUBTFUL, GOOD):
        for v in given:
            for r, lv in zip(v.reasons, v.levels):
                if lv == level and r not in reasons:
                    reasons.append(r)
                    levels.append(lv)
    return Verdict(status, tuple(reasons), tuple(levels))


# ---- inliers against chance ---------------------------------------------------------------------------------
#: an a-contrario detection is kept when fewer than this many results as good are expected from random matches
#: (the number of false alarms, NFA, of Moisan & Stival's a-contrario RANSAC: NFA < 1 means "not expected even
#: once by chance"); between DOUBTFUL_NFA and 1 the result is doubtful. Measured (sample_projects' MATCHES.json,
#: the three real fish-eye pairs of /work/baseline/run.sh): real and synthetic results have NFA < 1e-100, and the
#: random matches that the hierarchy still "calibrated" (16 to 109 inliers of 300 to 1000) NFA > 1
MAX_NFA = 1.0
DOUBTFUL_NFA = 1e-6


def _binomial_sf(k: int, n: int, p: float) -> float:
    """P[X > k] for X ~ Binomial(n, p) (scipy.special.bdtrc, as scipy.stats.binom.sf, without loading
    scipy.stats: 0.6 CPU s of every command's start)."""
    return 1.0 if k < 0 else float(bdtrc(k, n, p))


def _binomial_log_pmf(k: int, n: int, p: float) -> float:
    """log P[X = k] for X ~ Binomial(n, p), 0 <= k <= n (as scipy.stats.binom.logpmf)."""
    if p <= 0.0 or p >= 1.0:
        return 0.0 if k == (0 if p <= 0.0 else n) else -math.inf
    return float(gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1) + k * math.log(p) + (n - k) * math.log1p(-p))


def log10_nfa(n_matches: int, n_inliers: int, chance: float, sample_size: int, n_tests: int) -> float:
    """log10 of the NFA of :func:`inliers_against_chance`, finite also where the NFA underflows (the tail's
    first term bounds it there), so that the significance of two results can be compared."""
    extra, rest = int(n_inliers) - int(sample_size), max(int(n_matches) - int(sample_size), 0)
    # P[X >= extra] >= P[X = extra], whose logarithm stays finite where the tail's underflows (the two agree there)
    if extra <= 0:
        tail = 0.0
    elif extra > rest:      # more inliers than matches beyond the sample: impossible by chance
        tail = -math.inf
    else:
        sf = _binomial_sf(extra - 1, rest, chance)
        tail = max(math.log(sf) if sf > 0 else -math.inf, _binomial_log_pmf(extra, rest, chance))
    return math.log10(max(int(n_tests), 1)) + tail / math.log(10.0)


def inliers_against_chance(n_matches: int, n_inliers: int, chance: float, sample_size: int, n_tests: int,
                           threshold_px: float) -> tuple[Verdict, float]:
    """The inliers against chance: (verdict, NFA).

    A random match lies within ``threshold_px`` of its epipolar curve with probability ``chance`` (measured on
    the data, e.g. by pairing the points of image 1 with those of other matches in image 2). The
    ``sample_size`` matches of a minimal sample fit by construction, so the others are tested:
    NFA = n_tests · P[Binomial(n_matches − s, chance) ≥ n_inliers − s], n_tests the hypotheses the inliers were
    the best of (RANSAC's samples). NFA >= :data:`MAX_NFA` fails ("the inliers are not more than chance"),
    NFA >= :data:`DOUBTFUL_NFA` is doubtful."""
    n, k, s = int(n_matches), int(n_inliers), int(sample_size)
    if not (0.0 <= chance <= 1.0) or n <= 0 or not 0 <= k <= n:
        raise VerdictError(f"inliers_against_chance needs 0 <= inliers <= matches and chance in [0, 1], got "
                           f"{k} of {n}, chance {chance!r}")
    nfa = 10.0 ** log10_nfa(n, k, chance, s, n_tests)
    expected = n * chance
    nfa_words = f"{nfa:.2g}" if nfa > 0 else "under 1e-300"
    words = (f"{k} of {n} matches lie within {threshold_px:.2f} px of their epipolar curves, where a random "
             f"match does with probability {chance:.4f} ({expected:.1f} expected); beyond the {s} of a minimal "
             f"sample, {nfa_words} results as good are expected by chance among {int(n_tests)} hypotheses")
    if nfa >= MAX_NFA:
        return Verdict(FAILED, (f"the inliers are not more than chance: {words} (a result needs fewer than "
                                f"{MAX_NFA:g}); the matches look random",)), nfa
    if nfa >= DOUBTFUL_NFA:
        return Verdict(DOUBTFUL, (f"the inliers are barely more than chance: {words} (a sure result has fewer "
                                  f"than {DOUBTFUL_NFA:g})",)), nfa
    return Verdict(GOOD, (f"the inliers are far more than chance: {words}",)), nfa


# ---- parameters, fit, loop, motion, coverage ------------------------------------------------------------------
def undetermined_parameters(params: dict, std: dict, unit: str = "") -> Verdict:
    """Doubtful when a parameter's standard deviation exceeds its value (|value| < std: the data do not tell it
    from zero, nor from twice its value, so it is undetermined); ``params`` and ``std`` are {name: number}; a
    parameter without a std is not judged."""
    loose = [name for name, s in std.items() if name in params and not (abs(float(params[name])) >= float(s))]
    if not loose:
        return Verdict(GOOD, (f"every estimated parameter exceeds its standard deviation "
                              f"({', '.join(sorted(std)) or 'none given'})",) if std else ())
    words = ", ".join(f"{n} = {float(params[n]):.4g} ± {float(std[n]):.2g}{unit}" for n in loose)
    return Verdict(DOUBTFUL, (f"undetermined parameters (their standard deviation exceeds their value): {words}; "
                              f"the data do not determine them",))


#: a step that loses more than this fraction of the previous step's inliers at a threshold no tighter, or whose
#: RMS error exceeds the previous one's by more than this fraction, worsens the fit (the steps of the hierarchy
#: add parameters, so a model that fits worse than the simpler one before it has gone astray). Measured: the
#: steps of the real pairs and samples lose at most 3 % (the linear step of the para-catadioptric sample)
FIT_LOSS = 0.1


def fit_against_previous(what: str, before: float, after: float, previous: str, higher_is_better: bool) -> Verdict:
    """Doubtful when ``what`` moved from ``before`` (the ``previous`` step) to ``after`` by more than
    :data:`FIT_LOSS` in the bad direction (fewer inliers, a larger RMS error)."""
    if not (math.isfinite(before) and math.isfinite(after)):
        return Verdict(DOUBTFUL, (f"{what}: {before:g} after {previous}, now {after:g}",))
    worse = after < (1.0 - FIT_LOSS) * before if higher_is_better else after > (1.0 + FIT_LOSS) * before + 1e-9
    if worse:
        return Verdict(DOUBTFUL, (f"the fit is worse than that of {previous}: {what} {after:.4g} against "
                                  f"{before:.4g} (more than {100 * FIT_LOSS:.0f} % worse)",))
    return Verdict(GOOD, (f"{what} {after:.4g} against {before:.4g} after {previous}",))


#: a closed sequence whose end-point gap after the global adjustment exceeds this fraction of the path length is
#: doubtful: the chained poses do not come back to the first image (the paper's circle sequences close within
#: about 1 %, Figs. 9 and 11; the real fish-eye loop of bench/fisheye2_sequence.py within a few %)
LOOP_GAP_DOUBTFUL = 0.05


def loop_gap(relative: float, distance: float) -> Verdict:
    """The end-point gap of a closed sequence after its global adjustment: ``relative`` to the path length,
    ``distance`` in baselines."""
    words = f"the loop's end-point gap is {100 * relative:.2f} % of the path ({distance:.3g} baselines)"
    if not (relative <= LOOP_GAP_DOUBTFUL):
        return Verdict(DOUBTFUL, (f"{words}, over {100 * LOOP_GAP_DOUBTFUL:.0f} %: the poses do not close the "
                                  f"loop",))
    return Verdict(GOOD, (words,))


#: an inlier that moved between the images by less than this many times the matches' pixel noise sigma stayed still
#: (:func:`still_radius_px`): a match of a static camera moves by its noise alone, the difference of two 2-D
#: measurements of sigma each, whose RMS is 2 sigma, so 63 % of a static camera's matches stay within it whatever
#: the noise. Before it the radius was a fixed 1 px, which is 2 sigma at the synthetic 0.5 px but 1 sigma at the
#: 1 px assumed for real images, where a static camera's matches stay within it only 22 % of the time, about
#: STILL_FRACTION: a synthetic static camera at 1 px (a room and a board moved before it,
#: tests/core/pipeline/two_view/test_static_camera.py) had 15 % of its inliers within 1 px, passed this test and
#: failed as "it only rotated" instead
STILL_NOISE_RMS = 2.0


def still_radius_px(sigma_px: float) -> float:
    """The displacement (px) under which a match of noise ``sigma_px`` (px, each image) stayed still:
    :data:`STILL_NOISE_RMS` sigma."""
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        raise VerdictError(f"the pixel noise must be positive, got {sigma_px!r}")
    return STILL_NOISE_RMS * float(sigma_px)


#: the camera did not move when at least this fraction of the inliers stayed still: a moving camera moves every
#: scene point in the image but those on its rotation axis or, without rotation, at its epipoles and at
#: infinity, so a large still part is the static background of a static camera. Measured within 1 px: the Kaidan
#: pairs 1-2, 2-3, 3-4 46-61 % of the inliers, the omnidir_catadioptric pairs 1-2, 2-3, 4-5, 5-6 (shots 0.1-0.2 deg
#: apart) 64-83 %; the real fish-eye pairs and the samples 0 %. Within :func:`still_radius_px` (2 px at the 1 px of
#: real images; the final inliers of ``autocalibrate_images``): the Kaidan pairs 1-10, 10-11, ..., 14-15 64-76 %
#: (54-71 % within 1 px), omnidir 1-2, 2-3 77-79 %; the 18 ocamcalib_fisheye2 pairs of bench/autocal.py (issue
#: and ``--more``) and the 7 consecutive fisheye190 pairs 0 % (their inliers all moved by more than 2 px: the
#: board and the room about it move between its images). The epipolar geometry of identical points holds for
#: any translation, so they calibrate nothing (Theorem 2 with t undefined)
STILL_FRACTION = 0.2
#: the motion is a pure rotation when the median parallax of the inliers is under this many times the measured
#: angular noise of the rays (the RMS angle between the rays and their triangulated points under the final
#: model): the rays of a pure rotation meet only through their noise, with a median parallax of
#: about 1.7 times it (two rays, each off by a 2D Gaussian angle), so neither the translation nor the radial
#: profile of the camera is constrained by the epipolar geometry. Measured (noise in parentheses): a synthetic
#: pure rotation 0.10 deg; synthetic turntables of radius 0.3 in 30 deg steps 0.28-0.47 deg (about 0.08); the
#: consecutive real fish-eye pairs of the 15-image loop down to 0.36 deg (about 0.08); the samples 11-17 deg.
#: Not caught here: the omnidir_catadioptric pair 3-4 (an 80 deg turn of a mirror camera about its axis), to which
#: the hierarchy fits a translation with 4.35 deg of parallax; the turn about the optical axis fails by
#: :data:`core.pipeline.two_view.degeneracy.AXIAL_TURN_DTHETA_DEG` instead. (Under
#: :data:`core.pipeline.two_view.degeneracy.LOW_PARALLAX_DEG`, 1.5 deg, a pair is only warned about.)
ROTATION_NOISE_FACTOR = 3.0
#: how every verdict begins that judges a pair's or a sequence's images rather than a model (the static camera and
#: the pure rotation here, the turn about the optical axis in core/pipeline/two_view/degeneracy.py): no model fitted
#: to such images is a calibration, and the app marks every later row of them so (app/walkthrough.py)
IMAGES_FAILURE = "these images cannot calibrate this camera"


def motion(median_parallax_deg: float, still_fraction: float, rotation_deg: float,
           ray_noise_deg: float | None, still_px: float) -> Verdict:
    """Parallax: failed when the camera did not move (at least :data:`STILL_FRACTION` of the inliers moved by
    under ``still_px``, :func:`still_radius_px` of the matches' noise) or only rotated (median parallax of the
    inliers under :data:`ROTATION_NOISE_FACTOR` times ``ray_noise_deg``, the measured angular noise of the rays;
    None: the rotation is not judged here)."""
    if still_fraction >= STILL_FRACTION:
        return Verdict(FAILED, (f"{IMAGES_FAILURE}: it did not move ({100 * still_fraction:.0f} % "
                                f"of the inliers stayed within {still_px:.3g} px between the images, at least "
                                f"{100 * STILL_FRACTION:.0f} % is a static camera); take images from different places",))
    if ray_noise_deg is None:
        return Verdict(GOOD, (f"the camera moved: {100 * still_fraction:.0f} % of the inliers stayed still; median "
                              f"parallax {median_parallax_deg:.2f} deg (judged on the final model)",))
    limit = ROTATION_NOISE_FACTOR * ray_noise_deg
    if median_parallax_deg < limit:
        return Verdict(FAILED, (f"{IMAGES_FAILURE}: it only rotated (by {rotation_deg:.1f} "
                                f"deg; the median parallax of the inliers is {median_parallax_deg:.2f} deg, under "
                                f"{limit:.2f} = {ROTATION_NOISE_FACTOR:g} x the rays' noise of {ray_noise_deg:.2f} deg, "
                                f"what a pure rotation gives); take images from different places",))
    return Verdict(GOOD, (f"the camera moved: median parallax {median_parallax_deg:.2f} deg (the rays' noise "
                          f"{ray_noise_deg:.2f} deg), {100 * still_fraction:.0f} % of the inliers stayed still",))


def coverage(warning: str | None, covered: str = "") -> Verdict:
    """Doubtful when the inliers cover little of the view field (``warning`` of
    :func:`core.pipeline.two_view.degeneracy.coverage_warning`: under a third of its cells, or a ring empty, so
    θ(r) is extrapolated over the rest)."""
    if warning is not None:
        return Verdict(DOUBTFUL, (warning,))
    return Verdict(GOOD, (f"the inliers cover the view field{covered}",))


# ---- many-view θ(r) against the pairs, and trust -------------------------------------------------------------
#: the many-view θ(r) disagrees with the pairs' own calibrations when, at some r, it lies farther from their
#: median than PAIRS_THETA_SIGMAS times their standard deviation there and at least PAIRS_THETA_FLOOR_DEG: each
#: pair is an independent calibration, so a final curve outside their scatter was not made by their data but by
#: the many-view adjustment (a lens model it cannot determine, a wrong view field). The floor is above the
#: difference of correct results measured on the shared fish-eye sets (docs/viewfield/README.md)
PAIRS_THETA_SIGMAS = 3.0
PAIRS_THETA_FLOOR_DEG = 1.0
#: from this many pairs on, their spread is the robust one (1.4826 x the median absolute deviation): a few pairs
#: of a wrong rung (equisolid among Kannala–Brandt pairs) inflate the standard deviation until a final curve
#: of that rung passes (the rendered para-catadioptric mirror forced to a fish-eye: final 12.5 deg from the pairs'
#: median at 78 px, standard deviation 8.1 deg, robust spread 1.5); with fewer, the MAD of one pair decides
PAIRS_ROBUST_MIN = 5


def theta_against_pairs(r_px: np.ndarray, final_deg: np.ndarray, pairs_deg: np.ndarray, pair_names) -> Verdict:
    """Doubtful when the final θ(r) (R,) deg at the precalibrated radii ``r_px`` (R,) lies beyond the pairs'
    scatter: ``pairs_deg`` (K, R) the θ(r) of the K pairs' own calibrations (``pair_names`` K labels), their
    median and standard deviation (ddof 1; 0 for one pair) at each r; the limit is max(PAIRS_THETA_FLOOR_DEG,
    PAIRS_THETA_SIGMAS x the standard deviation; from PAIRS_ROBUST_MIN pairs on the robust one, 1.4826 MAD)."""
    r, final, pairs = np.asarray(r_px, float), np.asarray(final_deg, float), np.atleast_2d(np.asarray(pairs_deg, float))
    if pairs.shape[1:] != final.shape or r.shape != final.shape or len(pairs) == 0 or len(pair_names) != len(pairs):
        raise VerdictError(f"theta_against_pairs needs r (R,), final (R,), pairs (K, R) and K names, got "
                           f"{r.shape}, {final.shape}, {pairs.shape}, {len(pair_names)}")
    centre = np.median(pairs, axis=0)
    if len(pairs) >= PAIRS_ROBUST_MIN:
        spread = 1.4826 * np.median(np.abs(pairs - centre), axis=0)
    else:
        spread = pairs.std(axis=0, ddof=1) if len(pairs) > 1 else np.zeros_like(final)
    limit = np.maximum(PAIRS_THETA_FLOOR_DEG, PAIRS_THETA_SIGMAS * spread)
    off = np.abs(final - centre)
    k = int(np.argmax(off - limit))
    words = (f"at r = {r[k]:.0f} px the final θ is {final[k]:.2f} deg, the median of the {len(pairs)} pairs' own "
             f"calibrations ({', '.join(pair_names)}) {centre[k]:.2f} deg, spread {spread[k]:.2f} deg")
    if off[k] > limit[k]:
        return Verdict(DOUBTFUL, (f"the final θ(r) disagrees with the pairs' own calibrations: {words} (a "
                                  f"difference of {off[k]:.2f} deg, over {limit[k]:.2f})",))
    return Verdict(GOOD, (f"the final θ(r) lies within the pairs' scatter: at most {float(np.max(off)):.2f} deg from "
                          f"their median",))


#: the views do not determine θ(r) when THETA_SIGMAS of its standard deviation exceed THETA_GOAL_DEG somewhere over
#: r <= THETA_JUDGED_FRACTION r_max: the many-view goal of issue 16 for real cameras (θ within 1 deg of an
#: independent calibration in the median), so a result that cannot be told from one that misses it is doubtful;
#: 0.85 r_max is where the fisheye2 lens's OCamCalib calibration has its board corners (bench/colmap_side_by_side.py)
THETA_GOAL_DEG = 1.0
THETA_SIGMAS = 3.0
THETA_JUDGED_FRACTION = 0.85
#: the two-view warning's (:func:`core.pipeline.two_view.influence.theta_precision_warning`): issue 16's two-view
#: goal, θ within 0.5 deg or a warning saying why not, over r <= 0.95 r_max. A two-view verdict judges the many-view
#: goal above: the synthetic fish-eyes of bench/autocal.py --quick, 0.003-0.19 deg off, have 3 deviations of
#: 0.57-0.61 deg at 0.95 r_max, so the warning's bound would call right results doubtful
TWO_VIEW_THETA_GOAL_DEG = 0.5
TWO_VIEW_JUDGED_FRACTION = 0.95


def theta_undetermined(r_px: np.ndarray, std_deg: np.ndarray, r_max: float, source: str = "",
                       goal_deg: float = THETA_GOAL_DEG, judged_fraction: float = THETA_JUDGED_FRACTION,
                       calibration: str = "a many-view calibration") -> Verdict:
    """Doubtful when THETA_SIGMAS x θ(r)'s standard deviation ``std_deg`` (R,) at the radii ``r_px`` (R,) exceeds
    ``goal_deg`` at some r <= ``judged_fraction`` ``r_max`` (defaults: the goal THETA_GOAL_DEG up to
    THETA_JUDGED_FRACTION, of many views' and two views' verdicts; the two-view warning's: TWO_VIEW_THETA_GOAL_DEG
    up to TWO_VIEW_JUDGED_FRACTION; ``source``: how the deviation was found, ``calibration``: what is to reach the
    goal, both said in the reason). A deviation that is not finite (an undetermined lens) is doubtful too."""
    r, std = np.asarray(r_px, float).ravel(), np.asarray(std_deg, float).ravel()
    judged = r <= judged_fraction * r_max + 1e-9
    if r.shape != std.shape or not judged.any():
        raise VerdictError(f"theta_undetermined needs radii and deviations of one shape, some within "
                           f"{judged_fraction} r_max, got {r.shape}, {std.shape}, r_max {r_max!r}")
    r, std = r[judged], std[judged]
    k = int(np.argmax(np.where(np.isfinite(std), std, np.inf)))
    words = (f"θ(r)'s standard deviation reaches {std[k]:.2f} deg at r = {r[k]:.0f} px "
             f"({r[k] / r_max:.2f} r_max){source}")
    if not THETA_SIGMAS * std[k] <= goal_deg:
        return Verdict(DOUBTFUL, (f"the views do not determine the lens: {words}; {THETA_SIGMAS:g} times it exceeds "
                                  f"the {goal_deg:g} deg {calibration} is to reach",))
    return Verdict(GOOD, (f"the views determine the lens: {words}",))


#: the pairs' fits of a camera family lose inliers against the shared one-parameter start systematically when a
#: one-sided sign test over the pairs (ties dropped) gives a probability under this of as many losses by chance
FAMILY_SIGN_P = 0.05


def family_against_start(start_inliers, family_inliers, pair_names) -> Verdict:
    """Doubtful when the camera family of a sequence fits its pairs worse than the family-free start does:
    ``start_inliers`` (K,) the inliers of each pair's one-parameter linear start (eq. 16), ``family_inliers`` (K,)
    those of the same pair's last fit of the final family at no tighter threshold (``pair_names`` K labels).
    Every family's hierarchy starts from that start (§4.2.2) and its model can follow any lens the start can
    approximate, so a right family keeps at least the start's inliers; a wrong one (a parabolic mirror's model
    on a fish-eye) loses some in most pairs. The sign test: with L pairs losing and W gaining, doubtful when
    P(at least L losses of L + W | 1/2 each) < FAMILY_SIGN_P (never with fewer than 5 pairs that differ)."""
    start, fam = np.asarray(start_inliers, float).ravel(), np.asarray(family_inliers, float).ravel()
    if start.shape != fam.shape or len(pair_names) != len(start):
        raise VerdictError(f"family_against_start needs K start counts, K family counts and K names, got "
                           f"{start.shape}, {fam.shape}, {len(pair_names)}")
    lost, gained = int(np.sum(fam < start)), int(np.sum(fam > start))
    p = _binomial_sf(lost - 1, lost + gained, 0.5) if lost else 1.0
    words = (f"in {lost} of {len(start)} pairs the family's fit keeps fewer inliers than the one-parameter start "
             f"(eq. 16) it began from, in {gained} more ({int(fam.sum())} against {int(start.sum())} in all)")
    if lost and p < FAMILY_SIGN_P:
        worst = int(np.argmax((start - fam) / np.maximum(start, 1)))
        return Verdict(DOUBTFUL, (f"the camera family does not fit the pairs: {words}, by chance with probability "
                                  f"{p:.3f} (under {FAMILY_SIGN_P}); e.g. {pair_names[worst]}: {int(fam[worst])} "
                                  f"against {int(start[worst])}",))
    return Verdict(GOOD, (f"the camera family fits the pairs: {words}",))


#: a pair's own relative motion differs from the final poses' when the angle between the two rotations, or between
#: the two translation directions, exceeds POSE_SIGMAS times the pair's standard deviation of it and its floor:
#: the floors stand above what a right reconstruction's weakly linked views show (the rendered zoo at 480 px:
#: relative rotations up to 3.1 deg off the truth in the final poses)
POSE_SIGMAS = 3.0
POSE_ROTATION_FLOOR_DEG = 2.0
POSE_DIRECTION_FLOOR_DEG = 5.0
#: ... and it disagrees when, besides, the final poses' motion keeps under this fraction of the matches that the
#: better of the two motions keeps within the pair's threshold; when both keep at least that fraction the pair fits
#: both (a wall that fills both images: the rendered full-frame lens's pair (4, 6) kept 235, 228 and 231 of 360
#: matches under its own motion, the final poses' 45 deg from it, and the truth), and when only the final one
#: does, the pair's own RANSAC missed the better motion (8-point samples at a quarter of inliers) and it agrees
POSE_SUPPORT_FRACTION = 0.8
#: the final poses are doubtful only when at least this many disagreeing pairs run between a group of images and the
#: others, and more of them than agreeing ones: one pair that contradicts a pose no other pair supports is as likely
#: its own wrong motion, and a pair whose matches fit motions far apart may agree with a wrong pose
POSE_MIN_DISAGREEING = 2
#: up to this many images every split into two groups is tried (2^(n-1) of them); beyond, the groups that the
#: agreeing pairs link and the single images
POSE_EXHAUSTIVE_IMAGES = 16


def _splits(n: int, agree_edges) -> np.ndarray:
    """Candidate groups (S, n) bool of ``n`` images: every split (the last image outside) for n up to
    POSE_EXHAUSTIVE_IMAGES, else the groups of the graph of ``agree_edges`` and every single image."""
    if n <= POSE_EXHAUSTIVE_IMAGES:
        masks = np.arange(1, 2 ** (n - 1), dtype=np.int64)
        return ((masks[:, None] >> np.arange(n)) & 1).astype(bool)
    parent = list(range(n))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in agree_edges:
        parent[root(a)] = root(b)
    roots = np.array([root(a) for a in range(n)])
    groups = [roots == r for r in np.unique(roots)] + [np.arange(n) == k for k in range(n)]
    return np.array([g for g in groups if 0 < g.sum() < n], bool).reshape(-1, n)


def pair_against_poses(d) -> str:
    """"agrees", "disagrees" or "fits both" of one pair's own motion against the final poses' (``d`` a
    :class:`core.pipeline.multi_view.pose_consistency.MotionDisagreement`): agrees within POSE_SIGMAS of its
    standard deviations and the floors, or when the final motion keeps more matches than its own by over
    1 / POSE_SUPPORT_FRACTION; beyond them, disagrees when the final motion keeps under POSE_SUPPORT_FRACTION of
    the better one's, else fits both (its matches do not tell the two motions apart)."""
    if (d.rotation_deg <= max(POSE_SIGMAS * d.rotation_std_deg, POSE_ROTATION_FLOOR_DEG)
            and d.direction_deg <= max(POSE_SIGMAS * d.direction_std_deg, POSE_DIRECTION_FLOOR_DEG)):
        return "agrees"
    best = max(d.n_inliers, d.final_support)
    if d.final_support < POSE_SUPPORT_FRACTION * best:
        return "disagrees"
    return "fits both" if d.n_inliers >= POSE_SUPPORT_FRACTION * best else "agrees"


@dataclass(frozen=True, eq=False)
class PoseSplits:
    """The pairs measured on their own against the final poses, and the candidate splits of the images they link:
    kinds (one of "agrees", "disagrees", "fits both" per pair, :func:`pair_against_poses`); linked: the images of
    the agreeing and disagreeing pairs; groups (S, len(linked)) bool: candidate groups over ``linked``
    (:func:`_splits`); n_bad, n_agree (S,): the disagreeing and agreeing pairs across each."""

    kinds: tuple[str, ...]
    linked: tuple[int, ...]
    groups: np.ndarray
    n_bad: np.ndarray
    n_agree: np.ndarray

    def group(self, k: int) -> tuple[int, ...]:
        """The images of candidate k's smaller side (image indices)."""
        side = self.groups[k] if self.groups[k].sum() <= len(self.linked) / 2 else ~self.groups[k]
        return tuple(v for v, inside in zip(self.linked, side) if inside)

    def ranked(self) -> np.ndarray:
        """The candidates with at least POSE_MIN_DISAGREEING disagreeing pairs across, the most disagreement over
        agreement first, then the smaller group."""
        size = np.minimum(self.groups.sum(axis=1), len(self.linked) - self.groups.sum(axis=1))
        order = np.lexsort((size, -(self.n_bad - self.n_agree)))
        return order[self.n_bad[order] >= POSE_MIN_DISAGREEING]


def pose_splits(disagreements, n_images: int) -> PoseSplits:
    """:class:`PoseSplits` of ``disagreements`` (:class:`core.pipeline.multi_view.pose_consistency.MotionDisagreement`)
    among ``n_images`` images."""
    items = list(disagreements)
    for d in items:
        if not (0 <= d.i < n_images and 0 <= d.j < n_images):
            raise VerdictError(f"poses_against_pairs: pair ({d.i}, {d.j}) is not a pair of {n_images} images")
    kinds = tuple(pair_against_poses(d) for d in items)
    counted = [d for d, k in zip(items, kinds) if k != "fits both"]
    linked = tuple(sorted({v for d in counted for v in (d.i, d.j)}))
    index = {v: k for k, v in enumerate(linked)}
    groups = (_splits(len(linked), [(index[d.i], index[d.j]) for d, k in zip(items, kinds) if k == "agrees"])
              if len(linked) >= 2 else np.zeros((0, len(linked)), bool))

    def crossing(kind: str) -> np.ndarray:
        a = np.array([index[d.i] for d, k in zip(items, kinds) if k == kind], int)
        b = np.array([index[d.j] for d, k in zip(items, kinds) if k == kind], int)
        return (groups[:, a] != groups[:, b]).sum(axis=1)

    return PoseSplits(kinds, linked, groups, crossing("disagrees"), crossing("agrees"))


def poses_against_pairs(disagreements, n_images: int) -> Verdict:
    """Doubtful when a group of the ``n_images`` images is held to the others by pairs that mostly disagree with
    the final poses: each pair measured on its own (``disagreements``,
    :class:`core.pipeline.multi_view.pose_consistency.MotionDisagreement`) agrees, disagrees or fits both motions
    (:func:`pair_against_poses`; the last tell nothing and are left out); of the splits of the images that those
    pairs link into two groups (:func:`pose_splits`), the one with the most disagreeing pairs across it over the
    agreeing ones is doubtful when at least POSE_MIN_DISAGREEING disagreeing pairs and more than agreeing ones
    cross it: the relative poses between the two groups are not what the images show."""
    items = list(disagreements)
    splits = pose_splits(items, n_images)
    agree = [d for d, k in zip(items, splits.kinds) if k == "agrees"]
    bad = [d for d, k in zip(items, splits.kinds) if k == "disagrees"]
    words = (f"of the {len(items)} pairs measured on their own, {len(agree)} agree with the final poses, "
             f"{len(bad)} disagree and {len(items) - len(agree) - len(bad)} fit both")
    if len(bad) < POSE_MIN_DISAGREEING or len(splits.linked) < 2:
        return Verdict(GOOD, (words + (" (disagreeing: " + ", ".join(f"({d.i}, {d.j})" for d in bad) + ")"
                                       if bad else ""),))
    ranked = [k for k in splits.ranked() if splits.n_bad[k] > splits.n_agree[k]]
    if not ranked:
        return Verdict(GOOD, (words + " (disagreeing: " + ", ".join(f"({d.i}, {d.j})" for d in bad)
                              + "; no group of images is held to the others mostly by them)",))
    k = int(ranked[0])
    group = splits.group(k)
    rest = [v for v in splits.linked if v not in group]
    across = [d for d in bad if (d.i in group) != (d.j in group)]
    worst = max(across, key=lambda d: max(d.n_inliers, d.final_support) - d.final_support)
    return Verdict(DOUBTFUL, (f"the poses disagree with the pairs' own relative motions: images "
                              f"{', '.join(map(str, group))} and images {', '.join(map(str, rest))} are linked by "
                              f"{int(splits.n_bad[k])} pairs that disagree with their final relative poses and "
                              f"{int(splits.n_agree[k])} that agree; e.g. pair ({worst.i}, {worst.j}): its own motion keeps "
                              f"{worst.n_inliers} of its matches, the final poses' {worst.final_support}, "
                              f"{worst.rotation_deg:.1f} deg in rotation (standard deviation "
                              f"{worst.rotation_std_deg:.2f}) and {worst.direction_deg:.1f} deg in translation "
                              f"direction (standard deviation {worst.direction_std_deg:.2f}) from it; {words}",))


def not_trustworthy(reasons) -> Verdict:
    """The one verdict on the evidence against a calibration (sentences, each naming its numbers): doubtful with
    the reason "the calibration is not trustworthy: <why>", or good when there is none."""
    reasons = [str(r) for r in reasons]
    if not reasons:
        return Verdict(GOOD, ("the view field and the pairs' calibrations agree with the result",))
    return Verdict(DOUBTFUL, ("the calibration is not trustworthy: " + "; ".join(reasons),))


# ---- 3D lines ----------------------------------------------------------------------------------------------
#: a line stage that rejects more than this fraction of its candidate line tracks is doubtful: most of what was
#: matched is not one 3D line (a wrong calibration or poses make true matches disagree); measured: the rendered
#: samples and the real fish-eye sequence reject under a third
LINES_REJECTED_DOUBTFUL = 0.5
#: the lines are doubtful when their RMS pixel distance exceeds this many times the points' noise bound (the
#: points' RMS reprojection error, the ML estimate of their noise): edge pixels located as well as the points lie
#: at about the bound (bench/lines_reconstruct.py), arcs that are not the image of one 3D line lie further
LINE_RMS_FACTOR = 2.0
#: a points' RMS under this fraction of the assumed pixel noise measures no noise (noise-free tracks, e.g. of a
#: rendered sample); the assumed noise is then the bound
MEASURED_NOISE_FRACTION = 0.1


def lines_verdict(n_lines: int, n_candidates: int, n_rejected: int, line_rms_px: float, point_rms_px: float,
                  sigma_px: float, joint_kept: bool | None = None, joint_reason: str = "") -> Verdict:
    """The 3D lines of a reconstruction: failed without any (``n_candidates`` line tracks, ``n_rejected`` of them
    rejected); doubtful when more than :data:`LINES_REJECTED_DOUBTFUL` of the candidates were rejected, when the
    lines' RMS ``line_rms_px`` exceeds :data:`LINE_RMS_FACTOR` times the points' noise bound (``point_rms_px``,
    or the assumed noise ``sigma_px`` where the points measure none: :data:`MEASURED_NOISE_FRACTION`), or when
    the joint adjustment with the points was refused (``joint_kept`` False; None: not run) for ``joint_reason``."""
    if n_candidates < 0 or not 0 <= n_rejected <= max(n_candidates, 0) or n_lines < 0:
        raise VerdictError(f"lines_verdict needs 0 <= rejected <= candidates and lines >= 0, got {n_lines} lines, "
                           f"{n_rejected} of {n_candidates} rejected")
    if n_lines == 0:
        return Verdict(FAILED, (f"no 3D line: {n_rejected} of {n_candidates} line tracks were rejected"
                                if n_candidates else "no 3D line: no line was matched between the images",))
    verdicts = []
    fraction = n_rejected / n_candidates if n_candidates else 0.0
    words = f"{n_lines} 3D lines; {n_rejected} of {n_candidates} line tracks rejected ({100 * fraction:.0f} %)"
    verdicts.append(Verdict(DOUBTFUL, (f"{words}, over {100 * LINES_REJECTED_DOUBTFUL:.0f} %: most matched lines "
                                       f"are not one 3D line",)) if fraction > LINES_REJECTED_DOUBTFUL
                    else Verdict(GOOD, (words,)))
    measured = point_rms_px >= MEASURED_NOISE_FRACTION * sigma_px
    bound = point_rms_px if measured else sigma_px
    source = "the points' RMS" if measured else "the assumed noise (the points measure none)"
    ratio = line_rms_px / bound
    fit = (f"the lines' RMS {line_rms_px:.3f} px is {ratio:.2f} x the points' noise bound {bound:.3f} px "
           f"({source})")
    verdicts.append(Verdict(DOUBTFUL, (f"{fit}, over {LINE_RMS_FACTOR:g} x: the edges do not lie on the lines' "
                                       f"images",)) if not ratio <= LINE_RMS_FACTOR else Verdict(GOOD, (fit,)))
    if joint_kept is False:
        verdicts.append(Verdict(DOUBTFUL, (f"the lines disagree with the points: {joint_reason}",)))
    elif joint_kept:
        verdicts.append(Verdict(GOOD, (joint_reason,)))
    return combine(*verdicts)


__all__ = ["DOUBTFUL", "DOUBTFUL_NFA", "FAILED", "FIT_LOSS", "GOOD", "LOOP_GAP_DOUBTFUL", "MAX_NFA",
           "ROTATION_NOISE_FACTOR", "STATUSES", "STILL_FRACTION", "STILL_NOISE_RMS", "Verdict", "VerdictError", "combine",
           "FAMILY_SIGN_P", "coverage", "family_against_start", "fit_against_previous", "inliers_against_chance",
           "lines_verdict", "loop_gap", "motion", "still_radius_px", "LINES_REJECTED_DOUBTFUL", "LINE_RMS_FACTOR", "MEASURED_NOISE_FRACTION",
           "not_trustworthy", "theta_against_pairs", "undetermined_parameters", "PAIRS_THETA_FLOOR_DEG",
           "PAIRS_ROBUST_MIN", "PAIRS_THETA_SIGMAS", "POSE_DIRECTION_FLOOR_DEG", "POSE_ROTATION_FLOOR_DEG", "POSE_SIGMAS",
           "POSE_MIN_DISAGREEING", "POSE_SUPPORT_FRACTION", "PoseSplits", "pair_against_poses", "pose_splits",
           "poses_against_pairs",
           "THETA_GOAL_DEG", "THETA_JUDGED_FRACTION", "THETA_SIGMAS", "TWO_VIEW_JUDGED_FRACTION",
           "TWO_VIEW_THETA_GOAL_DEG", "theta_undetermined"]

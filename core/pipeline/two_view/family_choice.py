"""Model selection between camera families by GRIC (Torr, "Geometric motion segmentation and model
selection", Phil. Trans. R. Soc. A 1998; "An assessment of information criteria for motion model
selection", CVPR 1997):

    GRIC = Σ_i ρ(e_i² / σ²) + λ1 d n + λ2 k,   ρ(x) = min(x, λ3 (r - d)),

with e_i the residual of match i in pixels, σ the pixel noise, n the number of matches, r = 4 the
dimension of one observation (two image points), d = 3 the dimension of the model's manifold in that
space (an epipolar geometry: one constraint on four coordinates), k the number of parameters
(5 for the relative pose plus the camera model's parameters), λ1 = log r, λ2 = log(r n), λ3 = 2.
Lower is better. Here e_i is the square root of eq. (11) converted to pixels by the local
pixel-to-angle scale of the candidate's own camera (:mod:`core.cameras.angle_scale`); the cap ρ makes
outliers cost the same under every model, so the criterion compares how well each model explains the
inliers against its number of parameters.

The hyperbolic family contains the para-catadioptric one (xi = 1, gamma = a,
:mod:`core.cameras.models.hyperbolic`), and a stereographic fish-eye has the same theta(r). Hyperbolic against
parabolic is a test of the nested hypothesis xi = 1 (:func:`hyperbola_against_parabola`): the data prefer the
hyperbola when xi differs from 1 by more than XI_SIGMAS standard deviations (the Gauss-Newton ones of
:func:`core.optim.camera_pose.camera_params_std` at the assumed noise), its GRIC is lower than the parabola's, and
its inliers are at least as significant against chance as the parabola's (the log10 NFA of
:func:`core.pipeline.verdict.log10_nfa`): a hyperbola contains the parabola, so a hyperbolic result whose inliers
random matches explain better than the parabola's (xi just above -cos theta_max puts every ray near one cone, a
band that holds random matches) is a spurious root, not a mirror. Otherwise xi = 1 is kept: the hyperbolic
candidate is left out and the para-catadioptric one stands for the mirror.

Two families may also explain about the same matches equally well and still differ in theta(r) by degrees:
inliers that leave part of the view field empty fix theta(r) only where they are, and each family extrapolates
it by its own form (at 80 % outliers the inliers of a 230 deg mirror of xi = 0.6 lay in the central ring only,
the parabola won with 162 inliers against the unified model's 180 and was 48.9 deg off). A family that explains
the matches about as well -- the chosen one's inliers that it rejects, b, are not significantly more than its
inliers that the chosen one rejects, c: McNemar's z = (b - c) / sqrt(b + c) <= SUPPORT_SIGMAS -- and whose
theta(r) differs from the result's (the chosen family adjusted by the lens-model choice) by more than a different
lens's (``different_lens_deg``) is a rival fit (:func:`rival_fit_warning`): the result then carries a warning with
the two numbers.

What the images show of the camera (``evidence``: "mirror" for an inner boundary, the camera's reflection in the
mirror; "fisheye"; None when nothing is known) decides which families are candidates at all
(:func:`admits`; the spherical mirror only under "mirror"); among the candidates the lowest GRIC wins.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from core.cameras.angle_scale import match_scales
from core.optim.camera_pose import camera_params_std
from core.pipeline.two_view.state import PipelineInputError, TwoViewState

R_DIM, D_DIM, LAMBDA3 = 4, 3, 2.0
POSE_PARAMS = 5
#: standard deviations within which a hyperbolic xi counts as 1 (the para-catadioptric model): the two-sided
#: 95 % test of the nested hypothesis xi = 1
XI_SIGMAS = 2.0
#: what the images may say of the camera (:func:`admits`)
FAMILY_EVIDENCE = ("mirror", "fisheye")


def check_evidence(evidence: str | None) -> str | None:
    """``evidence`` if it is one of FAMILY_EVIDENCE or None, else a PipelineInputError naming it."""
    if evidence is not None and evidence not in FAMILY_EVIDENCE:
        raise PipelineInputError(f"family evidence must be one of {', '.join(FAMILY_EVIDENCE)} or None, got {evidence!r}")
    return evidence


#: the families that are candidates only when the images show a mirror: the spherical mirror's central theta(r)
#: (2 asin(r / R), :mod:`core.cameras.models.spherical`) is the equisolid fish-eye's (f = R / 2), so without that
#: evidence the fish-eye family stands for it and two views cannot tell them apart
MIRROR_EVIDENCE_ONLY = ("spherical",)


def admits(family: str, evidence: str | None) -> bool:
    """Whether a camera ``family`` is a candidate under the images' ``evidence``: "fisheye" admits the fish-eye
    family only, "mirror" the mirror families only (para-catadioptric, hyperbolic, spherical), None every family
    but those of MIRROR_EVIDENCE_ONLY."""
    if check_evidence(evidence) is None:
        return family not in MIRROR_EVIDENCE_ONLY
    return (family == "fisheye") == (evidence == "fisheye")


def why_not_candidate(family: str, evidence: str | None) -> str | None:
    """Why ``family`` is no candidate under ``evidence`` (:func:`admits`; e.g. "the images show a mirror"), None
    when it is one."""
    if admits(family, evidence):
        return None
    if evidence is None:
        return "the images show no mirror (without one a spherical mirror's theta(r) is an equisolid fish-eye's)"
    return f"the images show a {evidence}"


def gric(residuals_px: np.ndarray, sigma_px: float, n_params: int) -> float:
    """GRIC of pixel residuals (N,) under noise sigma_px with n_params parameters (module docstring)."""
    e = np.asarray(residuals_px, float)
    n = e.size
    if n == 0 or not (sigma_px > 0):
        raise ValueError("GRIC needs residuals and a positive sigma")
    rho = np.minimum(np.where(np.isfinite(e), (e / sigma_px) ** 2, np.inf), LAMBDA3 * (R_DIM - D_DIM))
    return float(rho.sum() + math.log(R_DIM) * D_DIM * n + math.log(R_DIM * n) * n_params)


@dataclass(frozen=True)
class Choice:
    """The chosen family and its state; ``scores`` maps family -> GRIC (of every candidate, also those left out);
    ``reason`` is a log line; ``evidence`` the images' (:func:`admits`); ``left_out`` family -> why it was not a
    candidate or was left out; ``hyperbola_test`` the :class:`HyperbolaTest` when both mirror results competed;
    ``rivals`` family -> final state of the other candidates whose inliers are more than chance (the fits
    :func:`rival_fit_warning` compares the final result with)."""

    family: str
    state: TwoViewState
    scores: dict[str, float]
    reason: str
    evidence: str | None = None
    left_out: dict[str, str] = field(default_factory=dict)
    hyperbola_test: "HyperbolaTest | None" = None
    rivals: dict[str, TwoViewState] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The family-choice record of RESULT.json (without the state)."""
        return {"family": self.family, "evidence": self.evidence, "gric": {k: float(v) for k, v in self.scores.items()},
                "reason": self.reason, "left_out": dict(self.left_out),
                "hyperbolic_against_parabolic": None if self.hyperbola_test is None else self.hyperbola_test.to_dict()}


def state_gric(state: TwoViewState) -> float:
    """GRIC of a finished hierarchy: residuals of ALL matches in pixels, sigma = the assumed noise."""
    cam = state.camera
    scales = match_scales(state.camera_for(1), state.camera_for(2), state.matches)
    return gric(state.residuals / scales, state.sigma_px, POSE_PARAMS + len(cam.params))


@dataclass(frozen=True)
class HyperbolaTest:
    """Hyperbolic against parabolic (module docstring): xi and its standard deviation xi_std; the GRIC and the
    log10 NFA of both results; prefers_hyperbola; reason (a log line)."""

    xi: float
    xi_std: float
    gric_hyperbolic: float
    gric_parabolic: float
    log10_nfa_hyperbolic: float
    log10_nfa_parabolic: float
    prefers_hyperbola: bool
    reason: str

    def to_dict(self) -> dict:
        return asdict(self)


def hyperbola_against_parabola(hyperbolic: TwoViewState, parabolic: TwoViewState, log10_nfa_hyperbolic: float,
                               log10_nfa_parabolic: float) -> HyperbolaTest:
    """The test of the hyperbolic result against the para-catadioptric one it extends (module docstring), given
    the log10 NFA of each (:func:`core.pipeline.two_view.judges.chance_verdict`)."""
    cam = hyperbolic.camera
    if cam.model.family != "hyperbolic" or "xi" not in cam.model.param_names:
        raise ValueError(f"the hyperbola test needs a hyperbolic result, got {cam.model.name!r}")
    mask = hyperbolic.inlier_mask
    scales = match_scales(hyperbolic.camera_for(1), hyperbolic.camera_for(2), hyperbolic.matches)
    i = cam.model.param_names.index("xi")
    xi = float(cam.params[i])
    std = float(camera_params_std(cam.model, cam.params, hyperbolic.R, hyperbolic.t, hyperbolic.u1[mask],
                                  hyperbolic.u2[mask], scales[mask], hyperbolic.sigma_px)[i])
    g_h, g_p = state_gric(hyperbolic), state_gric(parabolic)
    nfa_h, nfa_p = float(log10_nfa_hyperbolic), float(log10_nfa_parabolic)
    numbers = (f"xi = {xi:.4f} +- {std:.4f}, GRIC {g_h:.1f} against the parabola's {g_p:.1f}, NFA 10^{nfa_h:.0f} "
               f"against 10^{nfa_p:.0f}")
    if not abs(1.0 - xi) > XI_SIGMAS * std:
        why = f"xi is within {XI_SIGMAS:g} standard deviations of 1"
    elif not g_h < g_p:
        why = "the hyperbola's GRIC is not lower"
    elif not nfa_h <= nfa_p:
        why = "its inliers are less significant against chance than the parabola's (a spurious root)"
    else:
        return HyperbolaTest(xi, std, g_h, g_p, nfa_h, nfa_p, True, f"hyperbolic against parabolic: the data prefer "
                             f"the hyperbola ({numbers})")
    return HyperbolaTest(xi, std, g_h, g_p, nfa_h, nfa_p, False, f"hyperbolic against parabolic: xi = 1 kept, {why} "
                         f"({numbers})")


#: a family explains the matches about as well as the chosen one unless McNemar's z of their inlier sets exceeds
#: this (:func:`rival_fit_warning`; 2: the one-sided 97.7 % normal quantile)
SUPPORT_SIGMAS = 2.0
#: how the warning of :func:`rival_fit_warning` begins
RIVAL_FIT_WARNING = "camera model not determined by the matches"


def rival_fit_warning(chosen_family: str, camera, inlier_mask: np.ndarray, others: dict[str, TwoViewState],
                      different_lens_deg: float) -> str | None:
    """A warning when a family of ``others`` (family -> final hierarchy state over the same matches, each more than
    chance) explains the matches about as well as the result of ``chosen_family`` (its adjusted ``camera`` and
    ``inlier_mask`` (N,): McNemar's z of the two inlier masks at most SUPPORT_SIGMAS) with a theta(r) more than
    ``different_lens_deg`` from the result's somewhere in [0, r_max] (module docstring): the matches do not decide
    between two different lenses; the largest such difference is named. None otherwise. The result is the
    adjusted one: a hierarchy state is the start of the lens-model choice and may itself be degrees off (the
    parabola of a 220 deg stereographic lens: 7.9 deg before its adjustment, 0.003 after)."""
    mask = np.asarray(inlier_mask, bool)
    n = int(mask.sum())
    r = np.linspace(0.0, camera.r_max, 65)
    theta = camera.theta_of_r(r)
    worst = None
    for family, st in others.items():
        other = np.asarray(st.inlier_mask, bool)
        n_other = int(other.sum())
        only_chosen, only_other = int(np.sum(mask & ~other)), int(np.sum(other & ~mask))
        if family == chosen_family or only_chosen - only_other > SUPPORT_SIGMAS * math.sqrt(only_chosen + only_other):
            continue
        diff = np.degrees(np.abs(st.camera.theta_of_r(r) - theta))
        diff = np.where(np.isfinite(diff), diff, np.inf)
        k = int(np.argmax(diff))
        if diff[k] > different_lens_deg and (worst is None or diff[k] > worst[1]):
            worst = (family, float(diff[k]), float(r[k]), n_other, st.camera.model.name, only_chosen, only_other)
    if worst is None:
        return None
    family, d, at, n_other, model, only_chosen, only_other = worst
    return (f"{RIVAL_FIT_WARNING}: the {family} fit ({model}, {n_other} inliers) explains the matches about as "
            f"well as the chosen {chosen_family} ({camera.model.name}, {n} inliers; {only_chosen} of them "
            f"rejected by the {family} fit, {only_other} of its own rejected by the {chosen_family} one), and their "
            f"θ(r) differ by {d:.1f} deg at r = {at:.0f} px (precalibrated): θ(r) may be that far off; use images "
            f"whose matches fill the view field, or give the camera family")


def choose_by_gric(states: dict[str, TwoViewState]) -> Choice:
    """The family whose final state has the lowest GRIC (ties: the first given)."""
    if not states:
        raise ValueError("no candidate model to choose from")
    scores = {family: state_gric(st) for family, st in states.items()}
    best = min(scores, key=lambda f: scores[f])
    ranked = ", ".join(f"{f} {v:.1f}" + (f" ({states[f].camera.model.name}, {states[f].n_inliers} inliers)")
                       for f, v in sorted(scores.items(), key=lambda kv: kv[1]))
    reason = f"chose {best} by GRIC (lower is better): {ranked}"
    return Choice(best, states[best], scores, reason)

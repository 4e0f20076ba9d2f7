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
:mod:`core.cameras.models.hyperbolic`), and a stereographic fish-eye has the same theta(r). A hyperbolic result
whose xi is not distinguishable from 1 (|1 - xi| within XI_SIGMAS standard deviations, the Gauss-Newton ones of
:func:`core.optim.camera_pose.camera_params_std` at the assumed noise) is the para-catadioptric model, already a
candidate: it is no evidence of a mirror and is left out (:func:`parabola_in_disguise`), so that the simpler
families compete on their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.cameras.angle_scale import match_scales
from core.optim.camera_pose import camera_params_std
from core.pipeline.two_view.state import TwoViewState

R_DIM, D_DIM, LAMBDA3 = 4, 3, 2.0
POSE_PARAMS = 5
#: standard deviations within which a hyperbolic xi counts as 1 (the para-catadioptric model): the two-sided
#: 95 % test of the nested hypothesis xi = 1
XI_SIGMAS = 2.0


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
    """The chosen family and its state; ``scores`` maps family -> GRIC; ``reason`` is a log line."""

    family: str
    state: TwoViewState
    scores: dict[str, float]
    reason: str


def state_gric(state: TwoViewState) -> float:
    """GRIC of a finished hierarchy: residuals of ALL matches in pixels, sigma = the assumed noise."""
    cam = state.camera
    scales = match_scales(state.camera_for(1), state.camera_for(2), state.matches)
    return gric(state.residuals / scales, state.sigma_px, POSE_PARAMS + len(cam.params))


def parabola_in_disguise(state: TwoViewState) -> str | None:
    """Why the hyperbolic ``state`` is the para-catadioptric model (module docstring), or None when its xi differs
    from 1 by more than XI_SIGMAS standard deviations (or the state is not of the hyperbolic family)."""
    cam = state.camera
    if cam.model.family != "hyperbolic" or "xi" not in cam.model.param_names:
        return None
    mask = state.inlier_mask
    scales = match_scales(state.camera_for(1), state.camera_for(2), state.matches)
    i = cam.model.param_names.index("xi")
    xi = float(cam.params[i])
    std = float(camera_params_std(cam.model, cam.params, state.R, state.t, state.u1[mask], state.u2[mask],
                                  scales[mask], state.sigma_px)[i])
    if abs(1.0 - xi) > XI_SIGMAS * std:
        return None
    return (f"hyperbolic: xi = {xi:.4f} +- {std:.4f} is within {XI_SIGMAS:g} standard deviations of 1, "
            f"the para-catadioptric model (already a candidate)")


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

"""Noncentral refinement of a central catadioptric two-view result (Mičušík–Pajdla §5.3–5.4, eqs. 24, 25).

The central autocalibration (para-catadioptric §4.1.1, hyperbolic, or the spherical mirror's central
approximation §5.1, whose real mirror has no single viewpoint, Fig. 12) is the start: the lens + mirror rig of
eq. (24) is initialised ideally aligned to mimic the central camera (:func:`params_from_central`, the mirror
from its specification, the lens on the mirror axis), the relative pose goes to the mirror frames
(:func:`pose_from_central`) with the baseline set to the user's value (the mirror size fixes the scale, so the
baseline is no gauge any more), then

1. Σ d_i² of the shortest transversals (eq. 25) is minimised over the free rig parameters and the pose
   (:func:`core.optim.noncentral_ba.reconstruct_transversals`, reprojection refinement off);
2. the matches whose transversal midpoints project into both views are refined by the reprojection error
   through the iterative projection of §5.2 (:func:`core.optim.noncentral_ba.refine_reprojection`).

Groups holding a parameter whose standard deviation exceeds its value (:func:`undetermined_groups`) are held at
their prior (the central-mimicking start) and the fit is made again without them. :func:`choose_model` then
compares the central and the noncentral model by BIC with the extra parameters counted and keeps the better
(:class:`NoncentralChoice`; the other is kept for comparison); :func:`compare_with_noncentral` does both on a
central two-view result, and :meth:`NoncentralChoice.calibration` is what a project records of it
(:class:`core.scene.project.NoncentralCalibration`: which model it uses, the rig with its standard deviations).

Standard deviations of the free rig parameters come from the covariance σ̂² (JᵀJ)⁻¹ of the eq. 25 fit at the
final estimate (J over the free parameters and the 5 pose degrees of freedom, σ̂² = Σ d² / (N − p)).
Poses and points are returned in the contract's camera frames (the mirror frame = MIRROR_FROM_CENTRAL of it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from core.cameras.base import Camera
from core.cameras.noncentral import (MIRROR_FROM_CENTRAL, NoncentralCatadioptric, params_from_central,
                                     pose_from_central, viewpoint_spread)
from core.cameras.noncentral.mirrors import make_mirror
from core.errors import EstimationError, InputError
from core.geometry.rotations import so3_exp
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.lm import LMOptions
from core.pipeline.verdict import GOOD, Verdict
from core.scene.project import NoncentralCalibration
from core.optim.noncentral_ba import (NoncentralBAOptions, reconstruct_transversals, refine_reprojection,
                                      reprojection_residuals, tangent_basis, transversal_residuals)

#: central registry model -> mirror of eq. (24)
MIRROR_OF_CENTRAL = {"paracatadioptric": "parabolic", "hyperbolic": "hyperbolic", "spherical": "spherical"}
#: fixed: square pixels, the roll gauge, and the mirror (its specification sets the scale)
FROZEN_GROUPS = ("aspect_skew", "lens_roll", "mirror")


class NoncentralStepError(InputError):
    """A noncentral refinement that cannot be done (not a catadioptric camera, bad option)."""


def applies_to(camera_model_name: str) -> bool:
    """Whether a central camera model has a mirror to refine (para-catadioptric, hyperbolic or spherical)."""
    return camera_model_name in MIRROR_OF_CENTRAL


@dataclass(frozen=True)
class NoncentralStepOptions:
    """mirror_mm: the mirror's parameters in mm (parabolic: (a,); hyperbolic: (A, B); spherical: (R,)); lens_distance_mm:
    lens centre to the mirror focus (None: 2e for a hyperbolic mirror, which makes the rig central; 100 mm
    for a parabolic one); baseline_m: the distance between the two views; iterations of each LM stage;
    min_parallax_deg of a usable match."""

    mirror_mm: tuple[float, ...] = (16.0,)
    lens_distance_mm: float | None = None
    baseline_m: float = 1.0
    iterations: int = 50
    min_parallax_deg: float = 1.0

    def __post_init__(self) -> None:
        mm = tuple(self.mirror_mm)
        if not mm or not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in mm):
            raise NoncentralStepError(f"mirror_mm must be positive sizes in mm, got {self.mirror_mm!r}")
        object.__setattr__(self, "mirror_mm", tuple(float(v) for v in mm))
        if self.lens_distance_mm is not None and not (math.isfinite(self.lens_distance_mm)
                                                      and self.lens_distance_mm > 0):
            raise NoncentralStepError(f"lens_distance_mm must be > 0, got {self.lens_distance_mm!r}")
        if not (math.isfinite(self.baseline_m) and self.baseline_m > 0):
            raise NoncentralStepError(f"baseline_m must be > 0, got {self.baseline_m!r}")
        if not (isinstance(self.iterations, (int, np.integer)) and not isinstance(self.iterations, bool)
                and self.iterations >= 1):
            raise NoncentralStepError(f"iterations must be an integer >= 1, got {self.iterations!r}")
        if not 0.0 <= self.min_parallax_deg < 90.0:
            raise NoncentralStepError(f"min_parallax_deg must be in [0, 90), got {self.min_parallax_deg!r}")


@dataclass(frozen=True, eq=False)
class NoncentralStepResult:
    """model and params (P,) of the rig (names ``model.param_names``), std {name: σ} of the free ones;
    R, t cam2_from_cam1 in the contract frame (|t| = baseline_m); points3d (K, 3) in camera 1's frame of
    the matches ``match_index`` (K,) (indices into the given matches); residuals_px (K,) per-match RMS of
    the reprojection errors over both images; rms_reprojection_px (per coordinate); rms_transversal_mm
    (eq. 25); viewpoint_spread_mm: RMS distance of the reflected rays from their best common point (0 for
    a central camera); theta_of_r (K, 2) [r px, theta rad] along +x from the image of the mirror axis; seconds;
    held: {name: (the prior it is held at, the std the free fit gave it)} of the parameters the data did not
    determine (:func:`undetermined_groups`), fixed in the final fit."""

    model: NoncentralCatadioptric
    params: np.ndarray
    std: dict
    R: np.ndarray
    t: np.ndarray
    points3d: np.ndarray
    match_index: np.ndarray
    residuals_px: np.ndarray
    rms_reprojection_px: float
    rms_transversal_mm: float
    viewpoint_spread_mm: float
    theta_of_r: np.ndarray
    seconds: float
    held: dict = field(default_factory=dict)

    @property
    def param_dict(self) -> dict:
        return dict(zip(self.model.param_names, map(float, self.params)))


def _rim_radius(mirror_kind: str, mirror_m: tuple[float, ...], theta_max: float) -> float:
    """Radius (m) of the mirror point seen from the focus at theta_max off the axis (+2 % margin); a spherical
    mirror, which has no focus, reflects a distant camera's ray at theta = 2 alpha off the axis from the point whose
    normal is alpha off it (:mod:`core.cameras.models.spherical`): R sin(theta_max / 2) (+2 %, at most R)."""
    mirror = make_mirror(mirror_kind, mirror_m)
    if mirror_kind == "spherical":
        R = float(mirror_m[0])
        return min(1.02 * R * math.sin(0.5 * theta_max), R * (1.0 - 1e-9))
    d = np.array([[math.sin(theta_max), 0.0, math.cos(theta_max)]])
    x, _, hit = mirror.intersect(np.zeros((1, 3)), d, bounded=False)
    if not hit[0]:
        raise NoncentralStepError(f"the {mirror_kind} mirror {mirror_m} m does not cover "
                                  f"{math.degrees(theta_max):.0f} deg off its axis")
    return 1.02 * float(np.hypot(x[0, 0], x[0, 1]))


def _pose_perturbed(R: np.ndarray, t: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R ← exp(δ_rot) R, t ← |t| normalise(t + B δ_t) (the pose parametrisation of the eq. 25 fit)."""
    t_new = t + tangent_basis(t) @ delta[3:]
    return so3_exp(delta[:3]) @ R, t_new * (np.linalg.norm(t) / np.linalg.norm(t_new))


def _eq25_std(model, params, R, t, m1, m2, free: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """σ (len(free),) of the free parameters from σ̂² (JᵀJ)⁻¹ of the transversals d (eq. 25)."""
    d = transversal_residuals(model, params, R, t, m1, m2)[0]
    cols = []
    for k, h in zip(free, steps[free]):
        e = np.zeros(len(params))
        e[k] = h
        cols.append((transversal_residuals(model, params + e, R, t, m1, m2)[0]
                     - transversal_residuals(model, params - e, R, t, m1, m2)[0]) / (2 * h))
    base = float(np.linalg.norm(t))
    for k in range(5):
        h = 1e-6 * (1.0 if k < 3 else base)
        e = np.zeros(5)
        e[k] = h
        Rp, tp = _pose_perturbed(R, t, e)
        Rm, tm = _pose_perturbed(R, t, -e)
        cols.append((transversal_residuals(model, params, Rp, tp, m1, m2)[0]
                     - transversal_residuals(model, params, Rm, tm, m1, m2)[0]) / (2 * h))
    J = np.stack(cols, axis=1)
    dof = len(d) - J.shape[1]
    if dof <= 0:
        return np.full(len(free), np.inf)
    sigma2 = float(d @ d) / dof
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(len(free), np.inf)
    return np.sqrt(np.maximum(np.diag(cov)[:len(free)], 0.0))


def noncentral_refinement(camera: Camera, R: np.ndarray, t: np.ndarray, matches: np.ndarray,
                          options: NoncentralStepOptions = NoncentralStepOptions(),
                          reporter: Reporter = NULL_REPORTER) -> NoncentralStepResult:
    """Refine a central catadioptric two-view estimate (camera, cam2_from_cam1 R (3, 3), t (3,)) on its
    inlier matches (N, 4) [x1, y1, x2, y2] px with the noncentral rig of eq. (24) (see the module docstring).
    Raises NoncentralStepError for a non-catadioptric camera or bad options, EstimationError when the fit
    has too few usable matches or fails."""
    t_start = time.perf_counter()
    name = camera.model.name
    if not applies_to(name):
        raise NoncentralStepError(f"noncentral refinement needs a catadioptric camera "
                                  f"({', '.join(MIRROR_OF_CENTRAL)}), not {name}")
    mirror_kind = MIRROR_OF_CENTRAL[name]
    mirror_m = tuple(v * 1e-3 for v in options.mirror_mm)
    mirror = make_mirror(mirror_kind, mirror_m)      # validates the number of parameters
    if options.lens_distance_mm is not None:
        lens_distance = options.lens_distance_mm * 1e-3
    elif mirror_kind == "hyperbolic":
        lens_distance = 2.0 * mirror.e
    else:
        lens_distance = 0.1
    matches = np.asarray(matches, float)
    if matches.ndim != 2 or matches.shape[1] != 4 or not np.all(np.isfinite(matches)):
        raise NoncentralStepError(f"matches must be a finite (N, 4) array, got shape {matches.shape}")
    theta_max = float(camera.theta_of_r(np.array([camera.r_max]))[0])
    model = NoncentralCatadioptric(mirror_kind, "perspective", _rim_radius(mirror_kind, mirror_m, theta_max))
    params0 = params_from_central(model, camera, mirror_m, lens_distance)
    R0, t0 = pose_from_central(R, t)
    t0 = t0 * (options.baseline_m / np.linalg.norm(t0))
    m1, m2 = matches[:, :2], matches[:, 2:]
    fit = _fit(model, params0, R0, t0, m1, m2, FROZEN_GROUPS, options, SubReporter(reporter, 0.0, 0.6))
    held = undetermined_groups(model, fit.params, fit.std)
    held_values = {}
    if held:
        # the data do not determine these groups: held at their prior (the central-mimicking start) and fitted again
        held_values = {model.param_names[k]: (float(params0[k]), fit.std[model.param_names[k]])
                       for g in held for k in model.groups[g]}
        reporter.update(0.6, f"noncentral refinement: {', '.join(held)} held at their prior, fitted again")
        fit = _fit(model, params0, R0, t0, m1, m2, FROZEN_GROUPS + held, options, SubReporter(reporter, 0.6, 0.95))
    params, used = fit.params, fit.used
    resid = fit.refined.reprojection_residuals
    per_match = np.sqrt(0.5 * (resid[:, 0] ** 2 + resid[:, 1] ** 2 + resid[:, 2] ** 2 + resid[:, 3] ** 2))
    rays = model.backproject(np.concatenate([m1[used], m2[used]]), params, bounded=False)
    _, spread, _ = viewpoint_spread(rays.points[rays.valid], rays.directions[rays.valid])
    r = np.linspace(0.0, camera.r_max, 64)
    axis = model.axis_pixel(params)
    ray_r = model.backproject(axis + np.stack([r, np.zeros_like(r)], axis=1), params, bounded=False)
    theta = np.arccos(np.clip(ray_r.directions[:, 2], -1.0, 1.0))
    table = np.stack([r, theta], axis=1)[ray_r.valid]
    F = MIRROR_FROM_CENTRAL
    R_c, t_c = pose_from_central(fit.refined.R, fit.refined.t)   # the conjugation is its own inverse
    reporter.update(1.0, f"noncentral refinement: RMS {fit.refined.rms_reprojection_px:.3f} px")
    return NoncentralStepResult(
        model=model, params=params, std=fit.std, R=R_c, t=t_c, points3d=fit.refined.points @ F.T, match_index=used,
        residuals_px=per_match, rms_reprojection_px=float(fit.refined.rms_reprojection_px),
        rms_transversal_mm=1e3 * fit.refined.rms_transversal, viewpoint_spread_mm=1e3 * spread, theta_of_r=table,
        seconds=time.perf_counter() - t_start, held=held_values)


@dataclass(frozen=True, eq=False)
class _Fit:
    params: np.ndarray
    std: dict
    used: np.ndarray
    refined: object


def _fit(model, params0, R0, t0, m1, m2, frozen_groups: tuple[str, ...], options: NoncentralStepOptions,
         reporter: Reporter) -> _Fit:
    """Eq. 25 then the reprojection error of §5.2 with ``frozen_groups`` held at ``params0``; σ of the free
    parameters from the eq. 25 fit."""
    ba = NoncentralBAOptions(frozen_groups=frozen_groups, refine_reprojection=False,
                             lm=LMOptions(max_iterations=int(options.iterations), cost_tol=1e-14),
                             reprojection_lm=LMOptions(max_iterations=int(options.iterations), cost_tol=1e-12),
                             min_parallax_deg=options.min_parallax_deg)
    reporter.update(0.0, "noncentral refinement: transversals (eq. 25)")
    try:
        stage1 = reconstruct_transversals(model, params0, R0, t0, m1, m2, ba, SubReporter(reporter, 0.0, 0.4))
    except InputError as exc:
        raise EstimationError(f"noncentral refinement: {exc}") from None
    reporter.check_cancelled()
    used = np.flatnonzero(stage1.valid)
    ok = reprojection_residuals(model, stage1.params, stage1.R, stage1.t, stage1.points[used], m1[used],
                                m2[used], ba.projection)[1]
    used = used[ok]
    n_free = int(sum(len(model.groups[g]) for g in model.groups if g not in frozen_groups))
    if len(used) < n_free + 6:
        raise EstimationError(f"noncentral refinement: only {len(used)} matches project into both views "
                              f"after eq. 25 (need {n_free + 6})")
    reporter.update(0.4, f"noncentral refinement: reprojection error of {len(used)} points (§5.2)")
    refined = refine_reprojection(model, stage1.params, stage1.R, stage1.t, stage1.points[used], m1[used],
                                  m2[used], ba, SubReporter(reporter, 0.4, 1.0))
    reporter.check_cancelled()
    params = refined.params
    frozen = np.zeros(model.n_params, bool)
    for g in frozen_groups:
        frozen[list(model.groups[g])] = True
    free = np.flatnonzero(~frozen)
    steps = 1e-6 * (np.abs(params) + np.where(np.arange(model.n_params) < 5, abs(params[0]), 1e-2))
    std = _eq25_std(model, params, refined.R, refined.t, m1[used], m2[used], free, steps)
    return _Fit(params, {model.param_names[k]: float(s) for k, s in zip(free, std)}, used, refined)


def undetermined_groups(model: NoncentralCatadioptric, params: np.ndarray, std: dict) -> tuple[str, ...]:
    """The free parameter groups of ``model`` holding a parameter whose standard deviation exceeds its value
    (the data do not tell it from zero: :func:`core.pipeline.verdict.undetermined_parameters`)."""
    out = []
    for g, idx in model.groups.items():
        names = [model.param_names[k] for k in idx]
        if any(n in std and not abs(float(params[k])) >= std[n] for n, k in zip(names, idx)):
            out.append(g)
    return tuple(out)


#: the noise floor (px) of the model comparison: two fits at the noise-free level are told apart by their
#: parameter counts alone
BIC_SIGMA_FLOOR_PX = 1e-6


@dataclass(frozen=True, eq=False)
class NoncentralChoice:
    """The central and the noncentral model compared on the same matches by BIC (:func:`choose_model`): kept
    "central" or "noncentral" (the model the walkthrough keeps), bic {"central", "noncentral"}, the
    per-coordinate RMS reprojection errors rms_px {"central", "noncentral"} and the free parameter counts k,
    n_matches, sigma_px (σ̂ of the comparison), refined (the noncentral fit, kept for comparison either way),
    verdict (:class:`core.pipeline.verdict.Verdict`: which model is used and why; the held parameters)."""

    kept: str
    bic: dict
    rms_px: dict
    k: dict
    n_matches: int
    sigma_px: float
    refined: NoncentralStepResult
    verdict: Verdict

    def calibration(self, pair: tuple[int, int] | None = None) -> NoncentralCalibration:
        """What a project records of the comparison: the kept model, the rig with its standard deviations and
        held parameters, the criterion's numbers and words; ``pair`` the project's images it was fitted on."""
        r = self.refined
        return NoncentralCalibration(kept=self.kept, model=r.model, params=r.params, std=dict(r.std),
                                     held=dict(r.held), bic=dict(self.bic), rms_px=dict(self.rms_px), k=dict(self.k),
                                     n_matches=self.n_matches, reason=self.verdict.reasons[0], pair=pair)


def central_residuals_sq(result, matches_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared reprojection errors (K,) (both images, px²) of the central two-view ``result``
    (:class:`core.pipeline.two_view.context.TwoViewResult`) at the matches ``matches_index`` (indices into
    ``result.matches``) it triangulated, and the mask (len(matches_index),) of those it did."""
    row = np.full(len(result.matches), -1)
    row[result.point_match_index] = np.arange(len(result.point_match_index))
    rows = row[matches_index]
    have = rows >= 0
    X1 = result.points3d[rows[have]]
    px1, v1 = result.camera.rays_to_pixels(X1)
    px2, v2 = result.camera2().rays_to_pixels(X1 @ np.asarray(result.R).T + result.t)
    m = result.matches[matches_index[have]]
    d2 = np.sum((px1 - m[:, :2]) ** 2, axis=1) + np.sum((px2 - m[:, 2:]) ** 2, axis=1)
    ok = v1 & v2 & np.isfinite(d2)
    have[np.flatnonzero(have)[~ok]] = False
    return d2[ok], have


def choose_model(result, refined: NoncentralStepResult) -> NoncentralChoice:
    """Central against noncentral by BIC = χ²/σ̂² + k ln n (Schwarz), over the 4 coordinates n of the matches
    both fits reprojected, χ² each model's sum of squared reprojection errors, k its free camera parameters (the
    pose's 5 and the points' 3 each are common to both and cancel) and σ̂² = χ²_noncentral / (n − k − 5 − 3 n/4),
    the noise of the larger model (floored at :data:`BIC_SIGMA_FLOOR_PX`). The lower BIC is kept: the extra
    parameters of the rig must pay for themselves (on a central camera they fit noise only). ``result`` is the
    central :class:`core.pipeline.two_view.context.TwoViewResult` whose inliers ``refined`` was fitted on."""
    inliers = result.inliers
    global_index = inliers[refined.match_index]
    central_sq, have = central_residuals_sq(result, global_index)
    nc_sq = 2.0 * refined.residuals_px[have] ** 2
    n_matches = int(have.sum())
    k = {"central": len(result.camera.params), "noncentral": len(refined.std)}
    if n_matches <= k["noncentral"] + 6:
        raise EstimationError(f"noncentral refinement: only {n_matches} matches reprojected by both models "
                              f"(need {k['noncentral'] + 7} to compare them)")
    n_obs = 4 * n_matches
    chi2 = {"central": float(central_sq.sum()), "noncentral": float(nc_sq.sum())}
    dof = max(n_obs - 3 * n_matches - 5 - k["noncentral"], 1)
    sigma = max(math.sqrt(chi2["noncentral"] / dof), BIC_SIGMA_FLOOR_PX)
    bic = {m: chi2[m] / sigma ** 2 + k[m] * math.log(n_obs) for m in chi2}
    rms = {m: math.sqrt(chi2[m] / n_obs) for m in chi2}
    kept = "noncentral" if bic["noncentral"] < bic["central"] else "central"
    other = "central" if kept == "noncentral" else "noncentral"
    words = (f"the project uses the {kept} model: BIC {kept} {bic[kept]:.1f} against {other} {bic[other]:.1f} "
             f"(χ²/σ̂² + k ln n over {n_obs} coordinates, σ̂ {sigma:.3g} px; RMS {rms[kept]:.3f} px with "
             f"{k[kept]} camera parameters against {rms[other]:.3f} px with {k[other]}); the {other} one is kept "
             f"for comparison")
    reasons = [words]
    if refined.held:
        reasons.append("held at their prior, the data do not determine them (standard deviation above the value "
                       "in the free fit): " + ", ".join(f"{n} = {v:.4g} (± {s:.2g} free)"
                                                         for n, (v, s) in refined.held.items()))
    return NoncentralChoice(kept, bic, rms, k, n_matches, sigma, refined, Verdict(GOOD, tuple(reasons)))


def compare_with_noncentral(result, options: NoncentralStepOptions,
                            reporter: Reporter = NULL_REPORTER) -> NoncentralChoice:
    """The noncentral refinement (:func:`noncentral_refinement`) of the central catadioptric two-view ``result``
    (:class:`core.pipeline.two_view.context.TwoViewResult`) on its inliers, compared with it by BIC
    (:func:`choose_model`). Raises as those two do."""
    refined = noncentral_refinement(result.camera, result.R, result.t, result.matches[result.inlier_mask], options,
                                    reporter)
    return choose_model(result, refined)

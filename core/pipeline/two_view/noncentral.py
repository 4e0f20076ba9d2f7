"""Noncentral refinement of a central catadioptric two-view result (Mičušík–Pajdla §5.3–5.4, eqs. 24, 25).

The central autocalibration (para-catadioptric §4.1.1 or hyperbolic) is the start: the lens + mirror rig of
eq. (24) is initialised ideally aligned to mimic the central camera (:func:`params_from_central`, the mirror
from its specification, the lens on the mirror axis), the relative pose goes to the mirror frames
(:func:`pose_from_central`) with the baseline set to the user's value (the mirror size fixes the scale, so the
baseline is no gauge any more), then

1. Σ d_i² of the shortest transversals (eq. 25) is minimised over the free rig parameters and the pose
   (:func:`core.optim.noncentral_ba.reconstruct_transversals`, reprojection refinement off);
2. the matches whose transversal midpoints project into both views are refined by the reprojection error
   through the iterative projection of §5.2 (:func:`core.optim.noncentral_ba.refine_reprojection`).

Standard deviations of the free rig parameters come from the covariance σ̂² (JᵀJ)⁻¹ of the eq. 25 fit at the
final estimate (J over the free parameters and the 5 pose degrees of freedom, σ̂² = Σ d² / (N − p)).
Poses and points are returned in the contract's camera frames (the mirror frame = MIRROR_FROM_CENTRAL of it).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.cameras.noncentral import (MIRROR_FROM_CENTRAL, NoncentralCatadioptric, params_from_central,
                                     pose_from_central, viewpoint_spread)
from core.cameras.noncentral.mirrors import make_mirror
from core.errors import EstimationError, InputError
from core.geometry.rotations import so3_exp
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.lm import LMOptions
from core.optim.noncentral_ba import (NoncentralBAOptions, reconstruct_transversals, refine_reprojection,
                                      reprojection_residuals, tangent_basis, transversal_residuals)

#: central registry model -> mirror of eq. (24)
MIRROR_OF_CENTRAL = {"paracatadioptric": "parabolic", "hyperbolic": "hyperbolic"}
#: fixed: square pixels, the roll gauge, and the mirror (its specification sets the scale)
FROZEN_GROUPS = ("aspect_skew", "lens_roll", "mirror")


class NoncentralStepError(InputError):
    """A noncentral refinement that cannot be done (not a catadioptric camera, bad option)."""


def applies_to(camera_model_name: str) -> bool:
    """Whether a central camera model has a mirror to refine (para-catadioptric or hyperbolic)."""
    return camera_model_name in MIRROR_OF_CENTRAL


@dataclass(frozen=True)
class NoncentralStepOptions:
    """mirror_mm: the mirror's parameters in mm (parabolic: (a,); hyperbolic: (A, B)); lens_distance_mm:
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
    a central camera); theta_of_r (K, 2) [r px, theta rad] along +x from the image of the mirror axis; seconds."""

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

    @property
    def param_dict(self) -> dict:
        return dict(zip(self.model.param_names, map(float, self.params)))


def _rim_radius(mirror_kind: str, mirror_m: tuple[float, ...], theta_max: float) -> float:
    """Radius (m) of the mirror point seen from the focus at theta_max off the axis (+2 % margin)."""
    mirror = make_mirror(mirror_kind, mirror_m)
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
    ba = NoncentralBAOptions(frozen_groups=FROZEN_GROUPS, refine_reprojection=False,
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
    n_free = int(sum(len(model.groups[g]) for g in model.groups if g not in FROZEN_GROUPS))
    if len(used) < n_free + 6:
        raise EstimationError(f"noncentral refinement: only {len(used)} matches project into both views "
                              f"after eq. 25 (need {n_free + 6})")
    reporter.update(0.4, f"noncentral refinement: reprojection error of {len(used)} points (§5.2)")
    refined = refine_reprojection(model, stage1.params, stage1.R, stage1.t, stage1.points[used], m1[used],
                                  m2[used], ba, SubReporter(reporter, 0.4, 0.95))
    reporter.check_cancelled()
    params = refined.params
    frozen = np.zeros(model.n_params, bool)
    for g in FROZEN_GROUPS:
        frozen[list(model.groups[g])] = True
    free = np.flatnonzero(~frozen)
    steps = 1e-6 * (np.abs(params) + np.where(np.arange(model.n_params) < 5, abs(params[0]), 1e-2))
    std = _eq25_std(model, params, refined.R, refined.t, m1[used], m2[used], free, steps)
    resid = refined.reprojection_residuals
    per_match = np.sqrt(0.5 * (resid[:, 0] ** 2 + resid[:, 1] ** 2 + resid[:, 2] ** 2 + resid[:, 3] ** 2))
    rays = model.backproject(np.concatenate([m1[used], m2[used]]), params, bounded=False)
    _, spread, _ = viewpoint_spread(rays.points[rays.valid], rays.directions[rays.valid])
    r = np.linspace(0.0, camera.r_max, 64)
    axis = model.axis_pixel(params)
    ray_r = model.backproject(axis + np.stack([r, np.zeros_like(r)], axis=1), params, bounded=False)
    theta = np.arccos(np.clip(ray_r.directions[:, 2], -1.0, 1.0))
    table = np.stack([r, theta], axis=1)[ray_r.valid]
    F = MIRROR_FROM_CENTRAL
    R_c, t_c = pose_from_central(refined.R, refined.t)   # the conjugation is its own inverse
    reporter.update(1.0, f"noncentral refinement: RMS {refined.rms_reprojection_px:.3f} px")
    return NoncentralStepResult(
        model=model, params=params, std={model.param_names[k]: float(s) for k, s in zip(free, std)},
        R=R_c, t=t_c, points3d=refined.points @ F.T, match_index=used, residuals_px=per_match,
        rms_reprojection_px=float(refined.rms_reprojection_px), rms_transversal_mm=1e3 * refined.rms_transversal,
        viewpoint_spread_mm=1e3 * spread, theta_of_r=table, seconds=time.perf_counter() - t_start)

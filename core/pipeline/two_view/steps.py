"""The steps of the hierarchical two-view autocalibration (Mičušík–Pajdla §4.2.2, §4.3).

Every step is ``step(state, options, reporter) -> TwoViewState`` and returns a NEW state with one
more record ``{"name", "model", "inliers", "seconds", "params", "threshold_px", "ransac_iterations"}``.

* :func:`zero_parameter_step` -- the equi-angular model theta = theta_max r / r_max (no parameter)
  gives rays; RANSAC over the linear 8-point essential matrix on rays (eq. 10, residual the square
  root of eq. 11) on all matches, PROSAC-ordered by the neighbourhood consensus of the matches (and
  their scores when they carry some; :mod:`core.features.consensus`).
  Its threshold allows the model error of the fixed model (``zero_step_slack_deg``).
* :func:`radial_step` -- a richer model (fisheye_linear eq. 16, fisheye_asin_1p eq. 17,
  fisheye_asin eq. 15, paracatadioptric §4.1.1, hyperbolic, spherical §5.1): it starts from the
  previous camera converted to the new model by least squares on theta(r)
  (:func:`core.cameras.opencv_fisheye.fit_model`), samples only from the previous step's inliers
  (gradual outlier rejection, §4.2.2) with the bucketing sampler of §4.3 when a minimal solver is
  used, and scores on all matches.
* Each step ends with :func:`refine_and_rescore`: alternately a local refinement of the model
  parameters and the pose on the current inliers (:mod:`core.optim.camera_pose`, robust loss) and a
  re-classification of ALL matches with the refined camera. The threshold is k · sigma_eff pixels
  through the local pixel-to-angle scale (:mod:`core.cameras.angle_scale`), where sigma_eff is the
  larger of the assumed pixel noise and the robust spread of the current inliers' residuals
  (median / 1.177, the median of a chi(2) variable), so the threshold shrinks as the model improves.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.cameras.opencv_fisheye import fit_model
from core.cameras.registry import make_model
from core.errors import EstimationError, InputError
from core.geometry.errors import GeometryError
from core.geometry.essential import angular_error, pose_from_essential
from core.geometry.rotations import skew
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.features.consensus import prosac_scores
from core.optim.camera_pose import admissible, refine_camera_and_pose
from core.pipeline.two_view.degeneracy import check_motion, replace_motion_warnings
from core.pipeline.two_view.state import TwoViewState
from core.cameras.angle_scale import CHI2_2DOF_99, match_scales
from core.robust.estimators import (EssentialOnRaysEstimator, ParacatadioptricEstimator, PixelScaledEstimator,
                                    RadialQepEstimator)
from core.robust.ransac import RansacOptions, ransac
from core.robust.samplers import BucketingSampler, ProsacSampler, UniformSampler
from core.solvers.errors import SolverError
from core.solvers.paracatadioptric_9pt import ParacatadioptricOptions
from core.solvers.radial_qep import RadialProblem, RadialQepOptions

#: the median of a chi variable with 2 degrees of freedom, sqrt(2 ln 2): residual median / sigma
CHI2_MEDIAN = math.sqrt(2.0 * math.log(2.0))


class PipelineOptionsError(InputError):
    """Invalid pipeline options (the message names the option)."""


@dataclass(frozen=True)
class StepOptions:
    """Options shared by the steps (validated).

    inlier_sigmas: threshold in units of the effective pixel noise (default: the 99 % chi(2) quantile);
    zero_step_slack_deg: extra angular tolerance of the fixed zero-parameter model;
    refine_rounds: refinement / re-classification rounds per step; min_inliers: fewer is a failure;
    confidence, max_iterations, time_limit_seconds: RANSAC; seed; central_fraction: the disc not
    sampled for sideways motion (fraction of r_max, Theorem 2); max_nfev: least-squares evaluations.
    """

    inlier_sigmas: float = CHI2_2DOF_99
    zero_step_slack_deg: float = 2.0
    refine_rounds: int = 4
    min_inliers: int = 15
    confidence: float = 0.999
    max_iterations: int = 3000
    time_limit_seconds: float = 30.0
    seed: int = 0
    central_fraction: float = 0.3
    max_nfev: int = 60
    pep_max_iterations: int = 12
    pep_time_limit_seconds: float = 20.0

    def __post_init__(self) -> None:
        for name in ("inlier_sigmas", "zero_step_slack_deg", "time_limit_seconds", "pep_time_limit_seconds"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PipelineOptionsError(f"StepOptions.{name} must be a number > 0, got {v!r}")
        for name, lo in (("refine_rounds", 1), ("min_inliers", 8), ("max_iterations", 1),
                         ("max_nfev", 5), ("seed", 0), ("pep_max_iterations", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo):
                raise PipelineOptionsError(f"StepOptions.{name} must be an integer >= {lo}, got {v!r}")
        if not (0.0 < self.confidence < 1.0):
            raise PipelineOptionsError(f"StepOptions.confidence must be in (0, 1), got {self.confidence!r}")
        if not (0.0 <= self.central_fraction < 0.57):
            raise PipelineOptionsError(
                f"StepOptions.central_fraction must be in [0, 0.57), got {self.central_fraction!r}")


class SubsetSampler:
    """A sampler over the subset ``indices`` of N data: draws from ``inner`` (built on the subset)
    and maps its indices back to 0..N-1."""

    def __init__(self, inner, indices: np.ndarray, n_data: int) -> None:
        self.inner = inner
        self.indices = np.asarray(indices, int)
        self.n_data = int(n_data)

    def reset(self) -> None:
        self.inner.reset()

    def sample(self, sample_size: int, rng: np.random.Generator) -> np.ndarray:
        return self.indices[self.inner.sample(sample_size, rng)]

    def all_inlier_probability(self, inlier_mask: np.ndarray, sample_size: int) -> float:
        """The inner sampler's probability on the subset (w^k over the subset if it has none)."""
        sub = np.asarray(inlier_mask, bool)[self.indices]
        inner = getattr(self.inner, "all_inlier_probability", None)
        return inner(sub, sample_size) if inner is not None else float(sub.mean()) ** sample_size


def make_sampler(state: TwoViewState, options: StepOptions, candidates: np.ndarray | None = None,
                 prosac: bool = False, zones: bool = True):
    """The sampler over ``candidates`` (indices, default all matches).

    ``prosac``: PROSAC ordered by the neighbourhood consensus (and the matcher's scores, if any;
    :mod:`core.features.consensus`) -- for the outlier-heavy first step. Otherwise the bucketing sampler
    of §4.3: three equal-area zones, the central disc left out for sideways motion (Theorem 2); without
    ``zones``, uniform over the candidates.
    """
    idx = np.arange(state.n_matches) if candidates is None else np.asarray(candidates, int)
    m = state.matches[idx]
    if not zones:
        inner = UniformSampler(len(idx))
    elif prosac:
        scores = None if state.scores is None else state.scores[idx]
        inner = ProsacSampler(prosac_scores(m, scores))
    else:
        central = options.central_fraction if state.sideways else 0.0
        inner = BucketingSampler.from_pixels(m[:, :2], m[:, 2:], state.view_field1, central,
                                             state.view_field2)
        if int(inner.samplable_mask.sum()) < 15:
            inner = BucketingSampler.from_pixels(m[:, :2], m[:, 2:], state.view_field1, 0.0,
                                                 state.view_field2)
    return SubsetSampler(inner, idx, state.n_matches)


def _residuals(state: TwoViewState, camera: Camera, E: np.ndarray) -> np.ndarray:
    """sqrt of eq. (11) (N,) rad of all matches through ``camera``."""
    rays1, rays2 = state.rays(camera)
    return np.sqrt(angular_error(E, rays1, rays2))


def msac_px(state: TwoViewState, camera: Camera, residuals: np.ndarray, threshold_px: float) -> float:
    """MSAC cost Σ min(e², thr²) of all matches with residuals (N,) rad converted to pixels."""
    scales = match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
    px = residuals / scales
    return float(np.sum(np.minimum(np.where(np.isfinite(px), px, np.inf) ** 2, threshold_px ** 2)))


def _record(name: str, camera: Camera, mask: np.ndarray, seconds: float, threshold_px: float,
            iterations: int, extra: dict | None = None) -> dict:
    rec = {"name": name, "model": camera.model.name, "inliers": int(mask.sum()),
           "seconds": float(seconds),
           "params": {k: float(v) for k, v in zip(camera.model.param_names, camera.params)},
           "threshold_px": float(threshold_px), "ransac_iterations": int(iterations)}
    if extra:
        rec.update(extra)
    return rec


def refine_and_rescore(state: TwoViewState, camera: Camera, R: np.ndarray, t: np.ndarray,
                       mask: np.ndarray, options: StepOptions, reporter: Reporter = NULL_REPORTER,
                       refine_params: bool = True, slack_deg: float = 0.0):
    """Rounds of (refine params + pose on the inliers, re-classify all matches), annealed.

    Round i gates the matches at sqrt(thr² + (slack_i / s)²) px with slack_i = slack_deg / 2^i (the
    model error an earlier, coarser model may have left), refines with a Cauchy loss of that scale
    on the gated matches, and re-classifies. The final threshold is k · sigma_eff (module docstring).
    Returns (camera, R, t, E, inlier_mask, residuals (N,) rad, threshold_px).
    """
    u1, u2 = state.u1, state.u2
    k = options.inlier_sigmas
    thr_px = k * state.sigma_px
    free = None if refine_params else np.zeros(len(camera.params), bool)
    rounds = options.refine_rounds + (int(math.ceil(math.log2(max(slack_deg / 0.05, 1.0)))) if slack_deg > 0 else 0)
    E = skew(t) @ R
    res = _residuals(state, camera, E)
    for it in range(rounds):
        reporter.check_cancelled()
        reporter.update(it / rounds, f"refining {camera.model.name} on {int(mask.sum())} inliers")
        scales = match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
        slack_px = math.radians(slack_deg) / 2.0 ** it / float(np.median(scales))
        gate_px = math.hypot(thr_px, slack_px)
        if slack_deg > 0:
            mask = res / scales <= gate_px
        if mask.sum() < options.min_inliers:
            break
        ref = refine_camera_and_pose(camera.model, camera.params, R, t, u1[mask], u2[mask], scales[mask],
                                     state.r_max, f_scale_px=gate_px / k, max_nfev=options.max_nfev, free=free,
                                     theta_range=theta_range_of(state))
        camera = camera.with_params(ref.params)
        R, t, E = ref.R, ref.t, ref.E
        scales = match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
        res = _residuals(state, camera, E)
        px = res / scales
        sigma_eff = max(state.sigma_px, float(np.median(px[mask])) / CHI2_MEDIAN)
        thr_px = k * sigma_eff
        new_mask = px <= thr_px
        if np.array_equal(new_mask, mask) and slack_px < 0.5 * thr_px:
            break
        mask = new_mask
    return camera, R, t, E, mask, res, thr_px


def zero_parameter_step(state: TwoViewState, options: StepOptions = StepOptions(),
                        reporter: Reporter = NULL_REPORTER) -> TwoViewState:
    """Equi-angular rays + RANSAC on the 8-point essential matrix (§4.2.1 last paragraph)."""
    t0 = time.perf_counter()
    model = make_model("equiangular", theta_max=state.theta_max, r_max=state.r_max)
    camera = Camera(model, np.zeros(0), state.view_field1)
    rays1, rays2 = state.rays(camera)
    scales = match_scales(camera, state.camera_for(2, camera), state.matches)
    thr = math.hypot(options.inlier_sigmas * state.sigma_px * float(np.median(scales)),
                     math.radians(options.zero_step_slack_deg))
    estimator = EssentialOnRaysEstimator(rays1, rays2)
    ropts = RansacOptions(threshold=thr, confidence=options.confidence, max_iterations=options.max_iterations,
                          seed=options.seed, time_limit_seconds=options.time_limit_seconds)
    result = ransac(estimator, state.n_matches, ropts, make_sampler(state, options, prosac=True),
                    SubReporter(reporter, 0.0, 0.6))
    if not result.found or result.n_inliers < options.min_inliers:
        raise EstimationError(f"zero-parameter step: no essential matrix with at least {options.min_inliers} "
                              f"inliers among {state.n_matches} matches ({result.n_inliers} found)")
    mask = result.inlier_mask
    try:
        R, t, front = pose_from_essential(result.model, rays1[mask], rays2[mask])
    except GeometryError as exc:
        raise EstimationError(f"zero-parameter step: no relative pose from E: {exc}") from None
    camera, R, t, E, mask, res, thr_px = refine_and_rescore(
        state, camera, R, t, mask, options, SubReporter(reporter, 0.6, 1.0), refine_params=False)
    rec = _record("zero-parameter (equiangular, 8-point on rays)", camera, mask,
                  time.perf_counter() - t0, thr_px, result.iterations)
    return state.evolve(camera=camera, E=E, R=R, t=t, inlier_mask=mask, residuals=res).with_record(rec)


def convert_camera(camera: Camera, model_name: str, theta_max: float, constants: dict | None = None) -> Camera:
    """The previous camera expressed in ``model_name`` (least squares on theta(r)); eq. (17) models get
    theta_max = theta(r_max) of the previous camera unless ``constants`` give it. Falls back to the model's
    initial parameters."""
    try:
        new, _ = fit_model(camera, model_name, **(constants or {}))
    except (CameraModelError, ValueError, FloatingPointError):
        model = make_model(model_name, **(constants or {}))
        return Camera(model, model.initial_params(camera.r_max, theta_max), camera.view_field)
    # a parameter without first-order effect (the arcsine models' b at 0) would never move: restart it
    r = np.linspace(0.0, camera.r_max, 33)
    _, _, th_p = new.model.theta_derivatives(r, new.params)
    flat = np.abs(th_p).max(axis=0) * np.maximum(np.abs(new.params), 1e-3) < 1e-9
    if flat.any():
        params = new.params.copy()
        params[flat] = new.model.initial_params(camera.r_max, min(theta_max, math.pi * 0.999))[flat]
        try:
            new = new.with_params(params)
        except CameraModelError:
            pass
    return new


def theta_range_of(state: TwoViewState) -> tuple[float, float]:
    """Admissible theta(r_max) (rad): the nominal half field of view -30 % / +30 % (below 178 deg)."""
    return (0.7 * state.theta_max, min(1.3 * state.theta_max, math.radians(178.0)))


#: the first linearisation points of a QEP besides the previous step's estimate (deg of theta(r) change,
#: :class:`core.solvers.radial_qep.RadialQepOptions`): a warm start needs two near ones
WARM_START_ANGLES_DEG = (-3.0, 3.0)
#: ... and a parameter the previous model held fixed (the mirror's xi, fixed at 1 by the parabola) is
#: searched over its domain: the theta(r) of a 230 deg hyperbolic mirror of xi = 0.6 is 25 deg from the
#: parabola's of the same field of view
DOMAIN_START_ANGLES_DEG = (-48.0, -24.0, -12.0, -6.0, -3.0, 3.0, 6.0, 12.0, 24.0, 48.0)


def pep_estimator(state: TwoViewState, camera: Camera, start_angles_deg: tuple[float, ...] = WARM_START_ANGLES_DEG):
    """The minimal-solver RANSAC estimator of the camera's model (core/robust/estimators/), or None:
    paracatadioptric -> the 9-point quartic PEP; one free parameter -> the 9-point QEP, two -> the
    15-point QEP (eqs. 19-21), both linearised at the camera's parameters and at the points
    ``start_angles_deg`` away; more parameters -> None."""
    name = camera.model.name
    u1, u2 = state.u1, state.u2
    if name == "paracatadioptric":
        lo, hi = theta_range_of(state)
        return ParacatadioptricEstimator(u1, u2, state.r_max, ParacatadioptricOptions(
            theta_max=min(state.theta_max, math.radians(170)), theta_range=(lo, min(hi, math.radians(175)))))
    n = len(camera.params)
    if n not in (1, 2):
        return None
    try:
        problem = RadialProblem.for_model(camera.model, state.r_max, state.theta_max, params0=camera.params,
                                          theta_range=theta_range_of(state))
    except SolverError:
        return None
    # linearised at the previous step's estimate: two extra start points suffice (the solver's default
    # four serve a cold start)
    return RadialQepEstimator(problem, u1, u2, RadialQepOptions(start_angles_deg=start_angles_deg, iterations=6))


def radial_step(state: TwoViewState, model_name: str, name: str, options: StepOptions = StepOptions(),
                reporter: Reporter = NULL_REPORTER, slack_deg: float = 0.0,
                start_angles_deg: tuple[float, ...] = WARM_START_ANGLES_DEG, zones: bool = True,
                constants: dict | None = None) -> TwoViewState:
    """One step of the hierarchy with the registry model ``model_name`` (module docstring).

    With a minimal solver for the model: RANSAC over samples of the previous inliers, scored on all
    matches with the threshold hypot(k sigma s, slack_deg) (rad), then ``refine_and_rescore``.
    Without one (models of three or more parameters): ``refine_and_rescore`` from the converted
    previous camera. The solver's hypothesis and the converted previous estimate are both refined and
    the better by MSAC at the noise threshold (pixels) is kept, so a step never makes things worse.
    ``start_angles_deg``: the solver's first linearisation points; ``zones``: sample the previous inliers by
    the zones of §4.3 (else uniformly, :func:`make_sampler`); ``constants``: of the new model (default: those of
    :func:`convert_camera`).
    """
    if state.camera is None or state.inlier_mask is None:
        raise EstimationError(f"{name}: needs the result of an earlier step")
    t0 = time.perf_counter()
    camera = convert_camera(state.camera, model_name, state.theta_max, constants)
    R, t, mask = state.R, state.t, state.inlier_mask
    estimator = pep_estimator(state, camera, start_angles_deg)
    if estimator is not None:
        estimator = PixelScaledEstimator(
            estimator, state.camera_for(1, camera), state.camera_for(2, camera), state.matches,
            partial(admissible, camera.model, r_max=state.r_max, theta_range=theta_range_of(state)))
    iterations = 0
    starts = [(camera, R, t, mask)]
    sub = SubReporter(reporter, 0.0, 0.6 if estimator is not None else 0.0)
    if estimator is not None and state.n_inliers >= estimator.sample_size + 2:
        scales = match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
        thr = math.hypot(options.inlier_sigmas * state.sigma_px,
                         math.radians(slack_deg) / float(np.median(scales)))
        ropts = RansacOptions(threshold=thr, confidence=options.confidence,
                              max_iterations=options.pep_max_iterations, seed=options.seed,
                              time_limit_seconds=options.pep_time_limit_seconds, local_optimization=False)
        result = ransac(estimator, state.n_matches, ropts,
                        make_sampler(state, options, np.flatnonzero(state.inlier_mask), zones=zones), sub)
        iterations = result.iterations
        if result.found and result.n_inliers >= options.min_inliers:
            try:
                cand = camera.with_params(result.model.params)
                rays1, rays2 = state.rays(cand)
                R_new, t_new, _ = pose_from_essential(result.model.E, rays1[result.inlier_mask],
                                                      rays2[result.inlier_mask])
                starts.insert(0, (cand, R_new, t_new, result.inlier_mask))
            except (CameraModelError, GeometryError):
                pass
    # refine from the solver's hypothesis and from the previous estimate; keep the better (MSAC at
    # the noise threshold, in pixels): a step never makes the estimate worse
    best, best_score = None, math.inf
    for i, (cam0, R0, t0_, mask0) in enumerate(starts):
        out = refine_and_rescore(state, cam0, R0, t0_, mask0, options,
                                 SubReporter(reporter, sub.stop + (1 - sub.stop) * i / len(starts),
                                             sub.stop + (1 - sub.stop) * (i + 1) / len(starts)))
        score = msac_px(state, out[0], out[5], options.inlier_sigmas * state.sigma_px)
        if score < best_score:
            best, best_score = out, score
    camera, R, t, E, mask, res, thr_px = best
    if mask.sum() < options.min_inliers:
        raise EstimationError(f"{name}: only {int(mask.sum())} inliers left (need {options.min_inliers})")
    rec = _record(name, camera, mask, time.perf_counter() - t0, thr_px, iterations)
    return state.evolve(camera=camera, E=E, R=R, t=t, inlier_mask=mask, residuals=res).with_record(rec)


def one_parameter_linear_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """theta = a r (eq. 16)."""
    return radial_step(state, "fisheye_linear", "one-parameter linear (eq. 16)", options, reporter)


def one_parameter_nonlinear_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """theta = asin(r sin(b theta_max) / R) / b (eq. 17)."""
    return radial_step(state, "fisheye_asin_1p", "one-parameter nonlinear (eq. 17)", options, reporter)


def two_parameter_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """theta = asin(b r / a) / b (eq. 15)."""
    return radial_step(state, "fisheye_asin", "two-parameter (eq. 15)", options, reporter)


def with_motion_check(state: TwoViewState) -> TwoViewState:
    """The state with the motion check (:func:`core.pipeline.two_view.degeneracy.check_motion`: its warnings and
    the sideways flag of the sampler) made again with its own translation and inliers. The mirror steps make it:
    the zero-parameter model is far from a mirror's theta(r) (50 deg at 230 deg, xi = 0.6), and its translation
    with it (measured 8 deg from the axis where the true one is 60 deg)."""
    mask = state.inlier_mask
    check = check_motion(state.t, state.u1[mask], state.u2[mask], state.r_max)
    return state.evolve(warnings=replace_motion_warnings(state.warnings, check), sideways=check.sideways)


def paracatadioptric_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """theta = 2 atan(r / a) (§4.1.1), then the motion check again (:func:`with_motion_check`)."""
    return with_motion_check(radial_step(state, "paracatadioptric", "para-catadioptric (§4.1.1)", options, reporter))


def hyperbolic_fov_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """The unified model at the nominal field of view, xi alone (``hyperbolic_1p``, 9-point QEP searched over the
    domain of xi: DOMAIN_START_ANGLES_DEG); the nominal field of view, not the parabola's theta(r_max), which
    the parabola bends to fit a mirror it cannot represent (104 deg for a 230 deg mirror of xi = 0.6). Its samples are drawn uniformly from the previous
    inliers: the parabola's inliers are where it was right, and a mirror of small xi bends theta(r) so far from
    it (25 deg at 230 deg, xi = 0.6) that the outer zones of §4.3 hold more of its false inliers than true ones
    (measured: 2 true of 9 there against 331 of 332 in the inner zone), which equal zone quotas would put into
    every sample."""
    return with_motion_check(radial_step(
        state, "hyperbolic_1p", "hyperbolic, xi at the field of view (unified model)", options, reporter,
        start_angles_deg=DOMAIN_START_ANGLES_DEG, zones=False, constants={"theta_max": state.theta_max}))


def hyperbolic_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """The unified sphere model r = gamma sin theta / (cos theta + xi) (15-point QEP), then the motion check again
    (:func:`with_motion_check`)."""
    return with_motion_check(radial_step(state, "hyperbolic", "hyperbolic (unified model)", options, reporter))


def spherical_step(state, options=StepOptions(), reporter=NULL_REPORTER):
    """The spherical mirror's central approximation theta = 2 asin(r / R) (§5.1, one parameter,
    :mod:`core.cameras.models.spherical`; 9-point QEP) from the one-parameter linear step, then the motion check
    again (:func:`with_motion_check`). The real mirror is noncentral (its caustic, Fig. 12); the noncentral
    refinement of §5.3 follows in the walkthrough."""
    return with_motion_check(radial_step(state, "spherical", "spherical mirror (central approximation, §5.1)",
                                         options, reporter))

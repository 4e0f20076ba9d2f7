"""The final choice of the lens model by maximum likelihood over a ladder of models.

Two views determine theta(r) only weakly: the more parameters a model has, the wider its maximum-
likelihood (ML) estimate scatters (a free Kannala–Brandt polynomial fitted to a stereographic lens from
500 matches at sigma = 0.5 px ends up 1.6 deg off even when started at the truth), while a model that
cannot represent the lens is biased (eq. 15 is 0.37 deg off a stereographic lens, which the pose
absorbs as 1 deg of rotation). So after the two-view bundle adjustment of the hierarchy's model every
candidate of :data:`FISHEYE_LADDER` -- the classic one-parameter projections, eq. 15, and the
Kannala–Brandt polynomial of increasing order -- is started from the adjusted camera (least squares on
theta(r)), adjusted on the same inlier observations (pose and points free, the view-field centre and the
gauge fixed; the squared loss, or the Cauchy loss at the noise scale c: a few mismatches lying near their
epipolar curves pass every gate, and their pull on the weakly determined theta(r) is large -- 3 such among
500 inliers moved an exactly modelled equisolid lens by 0.3 deg), and the one with the lowest

    BIC = χ² / σ² + k ln(n)     (Schwarz 1978; χ² = Σ e², or Σ c² ln(1 + e²/c²) under the Cauchy loss,
                                 e = pixel reprojection errors, n their count),

is kept, with σ² = χ² / (n - d) of the richest model that converged (whatever the assumed noise) and k
the number of free lens parameters. Nested models thus differ by a
likelihood-ratio test at ln(n) per parameter (7.6 for 1000 observations, a 99.4 % chi-square(1) quantile).

Mirrors have their own ladder (:func:`ladder_for`, :data:`MIRROR_LADDER`): the para-catadioptric mirror (a), the
unified model at the nominal field of view (``hyperbolic_1p``: xi alone, theta(r_max) = the given half field of
view, the rim of the mirror), the unified model (xi, gamma) and, when the images show a mirror, the spherical
mirror's central approximation (R; §5.1, its theta(r) is no unified model's: the best unified fit of a 200-230 deg
spherical mirror is 8.5-12.6 deg off). Two views pin the two-parameter mirror weakly: a
200 deg mirror of xi = 0.6 moved sideways, 500 matches at sigma = 0.5 px, has its maximum-likelihood theta(r)
0.94 deg off the truth when adjusted on the true inliers from the truth, the one-parameter form 0.03 deg (its
chi2 is 1.0 px^2 higher, 18 in units of sigma^2, against ln(n) = 7.6 for the extra parameter). A field of view
given 4 deg off raises that chi2 by 3.2 px^2 (57 units): the data then choose the two-parameter mirror. The
one-parameter winner is returned as the unified model of the same theta(r) (:func:`as_unified`).
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from core.cameras.base import Camera, CameraModelError
from core.cameras.opencv_fisheye import fit_model, fit_radii
from core.cameras.registry import make_model, model_class
from core.errors import EstimationError
from core.geometry.errors import GeometryError
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.parallel import Executor
from core.optim.bundle import BundleError, BundleOptions, BundleProblem, BundleResult, bundle_adjust
from core.optim.camera_pose import THETA_RANGE, admissible
from core.pipeline.two_view.family_choice import admits

#: (label, registry model, indices of its parameters fixed at 0): the fish-eye candidates
FISHEYE_LADDER: tuple[tuple[str, str, tuple[int, ...]], ...] = (
    ("equisolid", "equisolid", ()),
    ("stereographic", "stereographic", ()),
    ("fisheye_asin", "fisheye_asin", ()),
    ("kannala_brandt(f, k1)", "kannala_brandt", (2, 3, 4)),
    ("kannala_brandt(f, k1, k2)", "kannala_brandt", (3, 4)),
    ("kannala_brandt", "kannala_brandt", ()),
)

#: the mirror candidates (the module docstring), the same form; the unified model at the field of view gets the
#: nominal theta_max (``constants`` of :func:`start_camera`)
MIRROR_LADDER: tuple[tuple[str, str, tuple[int, ...]], ...] = (
    ("paracatadioptric", "paracatadioptric", ()),
    ("hyperbolic at the field of view", "hyperbolic_1p", ()),
    ("hyperbolic", "hyperbolic", ()),
    ("spherical", "spherical", ()),
)


def ladder_for(camera_choice: str, family: str, evidence: str | None = None
               ) -> tuple[tuple[str, str, tuple[int, ...]], ...]:
    """The ladder of a result of ``family`` under the camera choice ``camera_choice`` ("auto" or a family): the
    fish-eye ladder for a fish-eye; for a mirror the mirror models the choice allows ("paracatadioptric" the
    parabola alone, "hyperbolic" the unified models, "spherical" the spherical mirror; "auto": those of
    :data:`MIRROR_LADDER` whose family the images' ``evidence`` admits,
    :func:`core.pipeline.two_view.family_choice.admits`: the spherical mirror only when they show a mirror).
    ValueError naming a family without a ladder."""
    if family == "fisheye":
        return FISHEYE_LADDER
    allowed = {"paracatadioptric": ("paracatadioptric",), "hyperbolic": ("hyperbolic_1p", "hyperbolic"),
               "spherical": ("spherical",)}
    if family not in allowed:
        raise ValueError(f"no lens-model ladder for the camera family {family!r}")
    if camera_choice in allowed:
        return tuple(rung for rung in MIRROR_LADDER if rung[1] in allowed[camera_choice])
    return tuple(rung for rung in MIRROR_LADDER if admits(model_class(rung[1]).family, evidence))


def fixed_of(label: str) -> tuple[int, ...]:
    """The indices fixed at 0 of the ladder rung ``label`` (of either ladder). KeyError naming an unknown one."""
    for rung_label, _, zero in FISHEYE_LADDER + MIRROR_LADDER:
        if rung_label == label:
            return zero
    raise KeyError(f"no lens-model ladder rung {label!r}")


def as_unified(camera: Camera) -> Camera:
    """A ``hyperbolic_1p`` camera as the unified model ``hyperbolic`` of the same theta(r) (xi, gamma(xi)); any
    other camera unchanged."""
    if camera.model.name != "hyperbolic_1p":
        return camera
    xi = float(camera.params[0])
    return Camera(make_model("hyperbolic"), np.array([xi, camera.model.gamma(xi)]), camera.view_field)


#: a candidate whose best theta(r) fit to the adjusted camera is worse than this (deg) cannot be the lens:
#: the adjusted camera of a wrong model is a few degrees off the lens (eq. 15 on a stereographic lens: 4),
#: a candidate further off is a different lens and is not adjusted at all (with MAX_DRIFT_DEG, the rival families'
#: fits of :data:`core.pipeline.two_view.hierarchy.RIVAL_LENS_DEG`)
MAX_START_ERROR_DEG = 6.0
#: an adjusted candidate further than this (deg) from the camera it started from has drifted along the flat
#: two-view valley (small parallax: a free polynomial went 25-50 deg off on a real pair) and is left out
MAX_DRIFT_DEG = 10.0


@dataclass(frozen=True)
class Candidate:
    """One adjusted candidate: label, camera, poses (V Rigid3 cam_from_world; two views: pose 0 the identity and
    |t| of pose 1 = 1), points (K, 3), chi2 = Σ e² (px², or its Cauchy form) over its observations,
    n_observations (pixel coordinates), sum_sq = Σ e² (px²), k free lens parameters, n_structure free pose and
    point parameters (3 K + 6 (V - 1) - 1: the similarity gauge removed), lens_std (k,) the standard deviations
    of the free lens parameters (in the order of ``camera.params`` without the fixed ones); the adjustment's
    iterations and termination, and its result (``bundle``, the observations' inlier mask and residuals)."""

    label: str
    camera: Camera
    poses: tuple[Rigid3, ...]
    points: np.ndarray
    chi2: float
    n_observations: int
    sum_sq: float
    k: int
    n_structure: int
    lens_std: np.ndarray
    iterations: int
    termination: str = ""
    bundle: BundleResult | None = None

    @property
    def R(self) -> np.ndarray:
        """(3, 3) rotation of pose 1 (two views: cam2_from_cam1)."""
        return np.asarray(self.poses[1].R)

    @property
    def t(self) -> np.ndarray:
        """(3,) translation of pose 1 (two views: unit)."""
        return np.asarray(self.poses[1].t)


def start_camera(camera: Camera, model_name: str, zero: tuple[int, ...] = (),
                 constants: dict | None = None) -> tuple[Camera, float]:
    """``camera`` converted to ``model_name`` by least squares on theta(r) over the view field with the
    parameters ``zero`` fixed at 0; ``constants`` (e.g. ``theta_max``) are given to the models that take them;
    returns (camera, max theta difference over [0, r_max] in deg)."""
    accepted = inspect.signature(model_class(model_name).__init__).parameters
    start, _ = fit_model(camera, model_name, **{k: v for k, v in (constants or {}).items() if k in accepted})
    if zero:
        r = fit_radii(camera.r_max)
        theta = camera.theta_of_r(r)
        free = np.setdiff1d(np.arange(len(start.params)), zero)
        params = np.array(start.params, float)
        params[list(zero)] = 0.0

        def residuals(p):
            q = params.copy()
            q[free] = p
            return start.model.theta_derivatives(r, q)[0] - theta

        def jacobian(p):
            q = params.copy()
            q[free] = p
            return start.model.theta_derivatives(r, q)[2][:, free]

        sol = least_squares(residuals, params[free], jac=jacobian, method="lm")
        params[free] = sol.x
        start = start.with_params(params)
    r = np.linspace(0.0, camera.r_max, 65)
    err = float(np.degrees(np.nanmax(np.abs(start.theta_of_r(r) - camera.theta_of_r(r)))))
    return start, err if math.isfinite(err) else math.inf


def adjust_views(label: str, start: Camera, zero: tuple[int, ...], poses, points, observations, view_fields=None,
                 max_iterations: int = 100, reporter: Reporter = NULL_REPORTER, loss_scale_px: float | None = None,
                 point_iterations: int = 0) -> Candidate:
    """Bundle adjustment of ``start`` over V views (one lens for all images, the centre and the parameters
    ``zero`` fixed; poses V Rigid3 cam_from_world and points (K, 3) free up to the similarity gauge) on the
    observations (M, 4) [image, point, x, y] (px): squared loss, or with ``loss_scale_px`` = c the Cauchy loss,
    whose chi2 is then Σ c² ln(1 + e²/c²) (= Σ e² for the small errors of inliers). ``view_fields``: one per
    image when the images have their own (the lens shared), else None. Raises BundleError when the adjustment
    fails or keeps under half the observations."""
    poses = list(poses)
    V = len(poses)
    if view_fields is None or all(vf == start.view_field for vf in view_fields):
        problem = BundleProblem((start,), poses, points, observations)
    else:
        problem = BundleProblem(tuple(Camera(start.model, start.params, vf) for vf in view_fields), poses, points,
                                observations, np.arange(V), share_model=True)
    robust = loss_scale_px is not None
    options = BundleOptions(loss="cauchy" if robust else "linear", loss_scale_px=loss_scale_px if robust else 1.0,
                            freeze_intrinsics=("centre",), freeze_params=zero, max_iterations=max_iterations,
                            cost_tol=1e-10, pose_std=False, refit_inliers=False, point_iterations=point_iterations)
    res = bundle_adjust(problem, options, reporter)
    e = res.residuals[np.isfinite(res.residuals).all(axis=1)]
    if len(e) < len(observations) // 2:
        raise BundleError(f"{label}: the adjustment lost the observations")
    cam = Camera(start.model, res.cameras[0].params, start.view_field)
    chi2 = float(np.sum(loss_scale_px ** 2 * np.log1p((e / loss_scale_px) ** 2))) if robust else float(np.sum(e * e))
    free = np.setdiff1d(np.arange(len(start.params)), zero)
    return Candidate(label, cam, tuple(res.poses), res.points3d, chi2, int(e.size), float(np.sum(e * e)),
                     len(free), 3 * len(points) + 6 * (V - 1) - 1, np.asarray(res.intrinsics_std[0])[free],
                     int(res.iterations), res.termination, res)


def adjust_candidate(label: str, start: Camera, zero: tuple[int, ...], R, t, points, matches1, matches2,
                     view_field2=None, max_iterations: int = 100, reporter: Reporter = NULL_REPORTER,
                     loss_scale_px: float | None = None) -> Candidate:
    """Two-view bundle adjustment of ``start`` (:func:`adjust_views`; image 2 in ``view_field2`` when given) on
    the K matches' pixels (K, 2), (K, 2) with points (K, 3) and the pose R, t; the result is scaled to |t| = 1.
    Raises BundleError when it fails."""
    K = len(points)
    obs = np.concatenate([np.column_stack([np.zeros(K), np.arange(K), matches1]),
                          np.column_stack([np.ones(K), np.arange(K), matches2])])
    view_fields = None if view_field2 is None else (start.view_field, view_field2)
    cand = adjust_views(label, start, zero, [Rigid3.identity(), Rigid3(R, t)], points, obs, view_fields,
                        max_iterations, reporter, loss_scale_px)
    pose = cand.poses[1]
    scale = float(np.linalg.norm(pose.t))
    if not (math.isfinite(scale) and scale > 0):
        raise BundleError(f"{label}: the adjustment lost the baseline or the observations")
    return replace(cand, poses=(Rigid3.identity(), Rigid3(np.asarray(pose.R), np.asarray(pose.t) / scale)),
                   points=cand.points / scale)


@dataclass(frozen=True, eq=False)
class PairAdjustment:
    """The adjustment of a ladder rung on one pair (:func:`adjust_candidate` on these inputs), as a picklable
    callable ``(label, start, zero, reporter) -> Candidate``: the ``adjust`` of :func:`ladder_candidates` whose
    rungs may run as tasks of an executor. R (3, 3), t (3,) of cam2_from_cam1, points (K, 3), the matches' pixels
    matches1, matches2 (K, 2), view_field2 and loss_scale_px as :func:`adjust_candidate`'s."""

    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    matches1: np.ndarray
    matches2: np.ndarray
    view_field2: object = None
    loss_scale_px: float | None = None

    def __call__(self, label: str, start: Camera, zero: tuple[int, ...], reporter: Reporter = NULL_REPORTER
                 ) -> Candidate:
        return adjust_candidate(label, start, zero, self.R, self.t, self.points, self.matches1, self.matches2,
                                self.view_field2, reporter=reporter, loss_scale_px=self.loss_scale_px)


def bic_scores(candidates: list[Candidate]) -> tuple[dict[str, float], float]:
    """BIC (module docstring) of each candidate and the noise estimate σ = sqrt(Σ e² / (n - d)) (px per
    coordinate), both from the candidate with the most lens parameters (d = its ``n_structure`` + k)."""
    richest = max(candidates, key=lambda c: (c.k, -c.chi2))
    dof = richest.n_observations - (richest.n_structure + richest.k)
    sigma2 = richest.chi2 / max(dof, 1)
    if not (sigma2 > 0 and math.isfinite(sigma2)):
        raise EstimationError("model ladder: no usable noise estimate")
    scores = {c.label: c.chi2 / sigma2 + c.k * math.log(c.n_observations) for c in candidates}
    return scores, math.sqrt(richest.sum_sq / max(dof, 1))


#: the failures that leave one ladder rung out (its reason recorded) instead of stopping the ladder
RUNG_ERRORS = (BundleError, CameraModelError, GeometryError, ValueError, np.linalg.LinAlgError)


def _adjusted_rung(entry: tuple, reporter: Reporter = NULL_REPORTER) -> "Candidate | str":
    """The candidate of one ladder rung ``entry`` = (adjust, label, start, zero): ``adjust(label, start, zero,
    reporter)``, or why its adjustment failed (the message, at most 200 characters): one task of
    :func:`ladder_candidates` on an executor, the failure a value so the rungs come back in the ladder's order."""
    adjust, label, start, zero = entry
    try:
        return adjust(label, start, zero, reporter)
    except RUNG_ERRORS as exc:
        return str(exc)[:200]


def ladder_candidates(camera: Camera, adjust, ladder=FISHEYE_LADDER, reporter: Reporter = NULL_REPORTER,
                      theta_range: tuple[float, float] = THETA_RANGE, constants: dict | None = None,
                      executor: Executor | None = None) -> tuple[list[Candidate], dict[str, str]]:
    """Every ladder model (label, registry model, fixed indices) started from ``camera``
    (:func:`start_camera`, with ``constants``) and adjusted by ``adjust(label, start, zero, reporter) -> Candidate``; returns the
    adjusted candidates and {label: why it was left out}: a start further than :data:`MAX_START_ERROR_DEG` from
    ``camera``, an adjustment that failed, drifted more than :data:`MAX_DRIFT_DEG` away, or ended outside the
    admissible lenses of the hierarchy (:func:`core.optim.camera_pose.admissible`: theta(r_max) in
    ``theta_range`` rad, the shape of theta(r)) -- a free polynomial can fold theta(r) into a spurious fit of a
    flat valley. The rungs' adjustments are independent: with ``executor`` (:mod:`core.parallel`) they run as its
    tasks, one per rung (``adjust`` must then be picklable, e.g. :class:`PairAdjustment`; the candidates are the
    same as in this process, each adjustment deterministic), else one after the other here. Raises
    EstimationError when no candidate could be adjusted."""
    candidates: list[Candidate] = []
    skipped: dict[str, str] = {}
    n = len(ladder)
    r = np.linspace(0.0, camera.r_max, 65)
    outcome: dict[str, "Candidate | str"] = {}      # per rung label: its candidate, or why it was left out
    started, positions = [], []                      # (adjust, label, start, zero) of the rungs to adjust
    for i, (label, model_name, zero) in enumerate(ladder):
        try:
            start, err = start_camera(camera, model_name, zero, constants)
        except RUNG_ERRORS as exc:
            outcome[label] = str(exc)[:200]
            continue
        if err > MAX_START_ERROR_DEG:
            outcome[label] = f"theta(r) fit {err:.2f} deg off the adjusted camera"
            continue
        started.append((adjust, label, start, zero))
        positions.append(i)
    if executor is None:
        adjusted = []
        for i, entry in zip(positions, started):
            reporter.check_cancelled()
            reporter.update(i / n, f"model ladder: {entry[1]}")
            adjusted.append(_adjusted_rung(entry, SubReporter(reporter, i / n, (i + 1) / n)))
    else:
        adjusted = executor.map(_adjusted_rung, [(k,) for k in range(len(started))], started, reporter,
                                "model ladder")
    outcome.update({entry[1]: found for entry, found in zip(started, adjusted)})
    for label, _, _ in ladder:
        cand = outcome[label]
        try:
            if isinstance(cand, str):
                skipped[label] = cand
                continue
            drift = float(np.degrees(np.nanmax(np.abs(cand.camera.theta_of_r(r) - camera.theta_of_r(r)))))
            if not drift <= MAX_DRIFT_DEG:
                skipped[label] = f"adjusted {drift:.1f} deg away from the start camera"
                continue
            if not admissible(cand.camera.model, cand.camera.params, cand.camera.r_max, theta_range):
                theta_max = math.degrees(float(cand.camera.theta_of_r(np.array([cand.camera.r_max]))[0]))
                skipped[label] = f"adjusted to an inadmissible lens (theta(r_max) = {theta_max:.1f} deg)"
                continue
            candidates.append(cand)
        except RUNG_ERRORS as exc:
            skipped[label] = str(exc)[:200]
    if not candidates:
        raise EstimationError("model ladder: no candidate lens model could be adjusted: "
                              + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    return candidates, skipped


def ladder_record(name: str, best: Candidate, candidates: list[Candidate], scores: dict[str, float], sigma: float,
                  skipped: dict[str, str], inliers: int, seconds: float) -> dict:
    """The step record of a ladder choice: the model kept, its parameters, per candidate the score, the RMS
    (px) and how its adjustment ended, and why the others were left out."""
    return {"name": name, "model": best.camera.model.name, "label": best.label, "inliers": int(inliers),
            "sigma_px": float(sigma), "seconds": seconds,
            "params": {k: float(v) for k, v in zip(best.camera.model.param_names, best.camera.params)},
            "bic": {c.label: float(scores[c.label]) for c in candidates},
            "rms_px": {c.label: float(math.sqrt(c.chi2 / c.n_observations)) for c in candidates},
            "adjustments": {c.label: f"{c.iterations} iterations, {c.termination}" for c in candidates},
            "skipped": skipped}


def select_lens_model(camera: Camera, R, t, points, matches1, matches2, view_field2=None, ladder=FISHEYE_LADDER,
                      reporter: Reporter = NULL_REPORTER, theta_range: tuple[float, float] = THETA_RANGE,
                      loss_scale_px: float | None = None, constants: dict | None = None,
                      executor: Executor | None = None) -> tuple[Candidate, dict]:
    """Adjust every ladder model started from the adjusted ``camera`` (see module docstring) on the matches'
    pixels (K, 2), (K, 2) with their points (K, 3), pose R, t (image 2 in ``view_field2`` when given and
    different); returns (the lowest-BIC candidate, record with the BIC per model and the noise estimate
    ``sigma_px``). An adjusted candidate outside the admissible lenses of the hierarchy
    (:func:`core.optim.camera_pose.admissible`: theta(r_max) in ``theta_range`` rad, the shape of theta(r)) is
    left out: a free polynomial can fold theta(r) into a spurious fit of the flat two-view valley.
    ``loss_scale_px``: adjust with the Cauchy loss of that scale (:func:`adjust_candidate`); ``constants``: of the
    ladder's models (:func:`start_camera`); ``executor``: where the rungs' adjustments run
    (:func:`ladder_candidates`; None: here, one after the other).

    Raises EstimationError when no candidate could be adjusted.
    """
    t0 = time.perf_counter()
    adjust = PairAdjustment(R, t, points, matches1, matches2, view_field2, loss_scale_px)
    candidates, skipped = ladder_candidates(camera, adjust, ladder, reporter, theta_range, constants, executor)
    scores, sigma = bic_scores(candidates)
    best = min(candidates, key=lambda c: scores[c.label])
    record = ladder_record("lens model choice (bundle adjustment per model, BIC)", best, candidates, scores, sigma,
                           skipped, len(points), time.perf_counter() - t0)
    return best, record


__all__ = ["FISHEYE_LADDER", "MIRROR_LADDER", "Candidate", "PairAdjustment", "as_unified", "fixed_of", "ladder_for", "adjust_candidate", "adjust_views", "bic_scores", "ladder_candidates",
           "ladder_record", "select_lens_model", "start_camera"]

"""The calibration walkthrough: the steps of the two-view hierarchy one at a time (no Qt).

The steps are those of :mod:`core.pipeline.two_view.hierarchy` (Mičušík–Pajdla §4.2.2, §4.3) with the view
field, the matches, the triangulation and the two-view bundle adjustment around them:

* fisheye: view field, matching, zero-parameter, one-parameter linear (eq. 16), one-parameter
  nonlinear (eq. 17), two-parameter (eq. 15), triangulation, bundle adjustment;
* paracatadioptric: ... one-parameter linear, para-catadioptric (§4.1.1), triangulation, bundle;
* hyperbolic: ... para-catadioptric, hyperbolic (unified model), triangulation, bundle;

then, for every family, the noncentral refinement for mirrors (§5.3, eqs. 24, 25;
:mod:`core.pipeline.two_view.noncentral`, catadioptric cameras only) and the multi-view step (consecutive
pairs, averaging, chaining, global bundle adjustment: :func:`core.pipeline.multi_view.sequence_project.reconstruct_project`,
three images or more). ``unavailable(k)`` says why a step cannot run (None when it can); those steps are
skipped by Run all and are no prerequisite of the later ones.

:class:`Walkthrough` holds one :class:`StepOutcome` per step (its :class:`TwoViewState` for the
estimation steps) and a stale flag. ``job(k)`` returns a plain function ``fn(reporter=...)`` over
immutable inputs for the JobRunner's worker; ``accept(k, outcome)`` (GUI thread) stores the result and
marks every later step stale. :func:`apply_outcome` returns the project with the calibration, the
inlier mask of the pair's tracks, the step log and (after triangulation) the reconstruction.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from typing import Callable

import numpy as np

from core.cameras.base import Camera
from core.errors import EstimationError, InputError
from core.geometry.transforms import Rigid3
from core.scene.project import Project, Reconstruction, StepRecord
from core.jobs import Reporter
from core.optim.bundle import BundleError
from core.pipeline.two_view import steps as core_steps
from core.pipeline.two_view import structure as core_structure
from core.pipeline.two_view.degeneracy import check_motion
from core.pipeline.two_view.noncentral import NoncentralStepOptions, noncentral_refinement
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.multi_view.sequence_project import reconstruct_project
from core.pipeline.two_view.state import MIN_MATCHES, TwoViewState
from core.pipeline.two_view.steps import StepOptions
from core.cameras.angle_scale import CHI2_2DOF_99, match_scales
from core.pipeline.two_view.autocalibrate import DEFAULT_FOV_DEG, TwoViewOptions
from core.viewfield.precalibration import ViewField

FAMILIES = ("fisheye", "paracatadioptric", "hyperbolic")


class WalkthroughError(InputError):
    """A walkthrough request that cannot be done (bad option, missing earlier step, no pair)."""


@dataclass(frozen=True)
class StepSettings:
    """Options of one step: threshold_px (inlier threshold, = inlier_sigmas · sigma_px of the core
    steps), iterations (RANSAC samples, or bundle-adjustment iterations), seed; the noncentral step's
    mirror_mm (parabola a, or hyperbola A), mirror_b_mm (hyperbola B), lens_distance_mm (lens centre to
    the mirror focus), baseline_m (distance of the two views: the mirror size fixes the scale)."""

    threshold_px: float = 1.5
    iterations: int = 3000
    seed: int = 0
    mirror_mm: float = 16.0
    mirror_b_mm: float = 20.0
    lens_distance_mm: float = 100.0
    baseline_m: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.threshold_px, (int, float)) and math.isfinite(self.threshold_px)
                and 0.05 <= self.threshold_px <= 100.0):
            raise WalkthroughError(f"threshold_px must be in [0.05, 100], got {self.threshold_px!r}")
        for name, hi in (("mirror_mm", 1e4), ("mirror_b_mm", 1e4), ("lens_distance_mm", 1e5), ("baseline_m", 1e4)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= hi):
                raise WalkthroughError(f"{name} must be in (0, {hi:g}], got {v!r}")
        for name, lo in (("iterations", 1), ("seed", 0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo):
                raise WalkthroughError(f"{name} must be an integer >= {lo}, got {v!r}")

    @property
    def sigma_px(self) -> float:
        """The pixel noise the core steps assume: threshold / the 99 % chi(2) quantile."""
        return float(self.threshold_px) / CHI2_2DOF_99


@dataclass(frozen=True)
class StepSpec:
    """key, title, the settings it uses (names of StepSettings fields) and its defaults."""

    key: str
    title: str
    uses: tuple[str, ...]
    defaults: StepSettings = field(default_factory=StepSettings)


_SPECS = {
    "view_field": StepSpec("view_field", "View field", ()),
    "matching": StepSpec("matching", "Matching", ()),
    "zero": StepSpec("zero", "Zero-parameter (equi-angular, 8-point)", ("threshold_px", "iterations", "seed")),
    "linear": StepSpec("linear", "One-parameter linear (eq. 16)", ("threshold_px", "iterations", "seed"),
                       StepSettings(iterations=12)),
    "nonlinear": StepSpec("nonlinear", "One-parameter nonlinear (eq. 17)", ("threshold_px", "iterations", "seed"),
                          StepSettings(iterations=12)),
    "two_param": StepSpec("two_param", "Two-parameter (eq. 15)", ("threshold_px", "iterations", "seed"),
                          StepSettings(iterations=12)),
    "para": StepSpec("para", "Para-catadioptric (§4.1.1)", ("threshold_px", "iterations", "seed"),
                     StepSettings(iterations=12)),
    "hyperbolic": StepSpec("hyperbolic", "Hyperbolic (unified model)", ("threshold_px", "iterations", "seed"),
                           StepSettings(iterations=12)),
    "triangulation": StepSpec("triangulation", "Triangulation", ()),
    "bundle": StepSpec("bundle", "Bundle adjustment", ("threshold_px", "iterations"), StepSettings(iterations=50)),
    "noncentral": StepSpec("noncentral", "Noncentral refinement for mirrors",
                           ("iterations", "mirror_mm", "lens_distance_mm", "baseline_m"), StepSettings(iterations=30)),
    "noncentral_hyperbolic": StepSpec("noncentral_hyperbolic", "Noncentral refinement for mirrors",
                                      ("iterations", "mirror_mm", "mirror_b_mm", "lens_distance_mm", "baseline_m"),
                                      StepSettings(iterations=30, mirror_mm=28.0, mirror_b_mm=23.0,
                                                   lens_distance_mm=72.5)),
    "multi_view": StepSpec("multi_view", "Multi-view (chaining, global bundle)",
                           ("threshold_px", "iterations", "seed"), StepSettings(iterations=50)),
}

_ORDER = {
    "fisheye": ("view_field", "matching", "zero", "linear", "nonlinear", "two_param", "triangulation", "bundle",
                "noncentral", "multi_view"),
    "paracatadioptric": ("view_field", "matching", "zero", "linear", "para", "triangulation", "bundle",
                         "noncentral", "multi_view"),
    "hyperbolic": ("view_field", "matching", "zero", "linear", "para", "hyperbolic", "triangulation", "bundle",
                   "noncentral_hyperbolic", "multi_view"),
}
#: the smallest number of images of the multi-view step
MIN_VIEWS = 3

_RADIAL = {"linear": core_steps.one_parameter_linear_step, "nonlinear": core_steps.one_parameter_nonlinear_step,
           "two_param": core_steps.two_parameter_step, "para": core_steps.paracatadioptric_step,
           "hyperbolic": core_steps.hyperbolic_step}


def step_specs(family: str) -> tuple[StepSpec, ...]:
    """The steps of a camera family, in order."""
    if family not in _ORDER:
        raise WalkthroughError(f"unknown camera family {family!r}; choose one of {', '.join(FAMILIES)}")
    return tuple(_SPECS[k] for k in _ORDER[family])


@dataclass(frozen=True, eq=False)
class PairInput:
    """What the walkthrough reads from the project: images (i, j), their view fields (or None), the
    image paths, the point tracks seen in both: ids (N,), matches (N, 4) [xi, yi, xj, yj] px; fov_deg;
    the whole project (for the multi-view step; None without one) and its number of images."""

    pair: tuple[int, int]
    view_fields: tuple[ViewField | None, ViewField | None]
    paths: tuple[object, object]
    track_ids: np.ndarray
    matches: np.ndarray
    fov_deg: float
    project: Project | None = None

    @property
    def n_images(self) -> int:
        return 2 if self.project is None else len(self.project.images)

    def same_as(self, other: "PairInput | None") -> bool:
        return (other is not None and self.pair == other.pair and self.view_fields == other.view_fields
                and self.fov_deg == other.fov_deg and np.array_equal(self.track_ids, other.track_ids)
                and np.array_equal(self.matches, other.matches) and self.same_views_as(other))

    def same_views_as(self, other: "PairInput") -> bool:
        """The other images and their tracks (what only the multi-view step reads) are unchanged."""
        a, b = self.project, other.project
        if a is None or b is None:
            return a is b
        return (a.images == b.images and len(a.points) == len(b.points)
                and np.array_equal(a.points.obs, b.points.obs))


def pair_input(project: Project, i: int = 0, j: int = 1) -> PairInput:
    """The tracks of images i and j seen in both (sorted by id) and their view fields."""
    if project is None or not (0 <= i < len(project.images) and 0 <= j < len(project.images)) or i == j:
        raise WalkthroughError("the walkthrough needs a project with two different images")
    pts = project.points
    ids_i, xy_i = pts.in_image(i)
    ids_j, xy_j = pts.in_image(j)
    common, a, b = np.intersect1d(ids_i, ids_j, return_indices=True)
    matches = np.hstack([xy_i[a], xy_j[b]]) if len(common) else np.zeros((0, 4))
    paths = tuple(project.image_path(k) if project.folder is not None else None for k in (i, j))
    return PairInput((i, j), (project.images[i].view_field, project.images[j].view_field), paths,
                     common.astype(np.int64), matches.astype(float),
                     float(project.fov_deg) if project.fov_deg else DEFAULT_FOV_DEG, project)


@dataclass(frozen=True, eq=False)
class StepOutcome:
    """The result of one step: key, summary lines, model name, params {name: value}, std {name: value}
    (empty where the core gives none), inliers of n, seconds, residuals_px (M,) of the inliers, the
    theta(r) table (K, 2) of the camera, the TwoViewState after the step (estimation steps and
    later), view fields and matches (the first two steps), points3d / point_ids (triangulation, bundle)."""

    key: str
    title: str
    message: str
    seconds: float
    model: str = ""
    params: dict = field(default_factory=dict)
    std: dict = field(default_factory=dict)
    inliers: int = 0
    n: int = 0
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_of_r: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    state: TwoViewState | None = None
    view_fields: tuple | None = None
    matches: np.ndarray | None = None
    track_ids: np.ndarray | None = None
    points3d: np.ndarray | None = None
    point_ids: np.ndarray | None = None
    new_matches: bool = False
    project: Project | None = None
    log_only: bool = False

    @property
    def camera(self) -> Camera | None:
        return None if self.state is None else self.state.camera


# ---- the step functions (worker thread: pure functions of immutable inputs) ------------------------
def _view_field_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """The view fields of both images: the project's, or detected in the image (ellipse fit)."""
    t0 = time.perf_counter()
    vfs, how = [], []
    for k, (vf, path) in enumerate(zip(inp.view_fields, inp.paths)):
        reporter.check_cancelled()
        if vf is None:
            if path is None:
                raise WalkthroughError(f"image {inp.pair[k]} has no view field and no image file to detect it in")
            from app.edits import detect_in_file
            from core.jobs import SubReporter
            vf = detect_in_file(path, reporter=SubReporter(reporter, 0.5 * k, 0.5 * (k + 1))).view_field
            how.append("detected")
        else:
            how.append("from the project")
        vfs.append(vf)
    lines = [f"image {inp.pair[k]}: centre ({v.center[0]:.1f}, {v.center[1]:.1f}), semi-axes "
             f"{v.semi_axes[0]:.1f} x {v.semi_axes[1]:.1f} px, {v.angle_deg:.1f}° ({h})"
             for k, (v, h) in enumerate(zip(vfs, how))]
    return StepOutcome("view_field", _SPECS["view_field"].title, "\n".join(lines), time.perf_counter() - t0,
                       view_fields=tuple(vfs))


def _matching_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """The pair's correspondences from the project; with fewer than 16, SIFT matching inside the view
    fields (the matches are then added to the project as new tracks)."""
    t0 = time.perf_counter()
    vfs = prev["view_field"].view_fields
    if len(inp.matches) >= MIN_MATCHES:
        return StepOutcome("matching", _SPECS["matching"].title,
                           f"{len(inp.matches)} correspondences of images {inp.pair[0]} and {inp.pair[1]} "
                           "from the project", time.perf_counter() - t0, n=len(inp.matches),
                           matches=inp.matches, track_ids=inp.track_ids)
    if inp.paths[0] is None:
        raise WalkthroughError(f"only {len(inp.matches)} correspondences and no image files to match")
    from app.edits import automatch
    found = automatch(inp.paths[0], inp.paths[1], vfs[0], vfs[1], reporter=reporter)
    if len(found) < MIN_MATCHES:
        raise EstimationError(f"automatic matching found only {len(found)} matches (need {MIN_MATCHES})")
    return StepOutcome("matching", _SPECS["matching"].title, f"{len(found)} automatic SIFT matches (added to "
                       "the project)", time.perf_counter() - t0, n=len(found), matches=np.asarray(found, float),
                       track_ids=None, new_matches=True)


def _step_options(settings: StepSettings, key: str) -> StepOptions:
    if key == "zero":
        return StepOptions(max_iterations=int(settings.iterations), seed=int(settings.seed))
    return StepOptions(pep_max_iterations=int(settings.iterations), seed=int(settings.seed))


def residuals_px(state: TwoViewState, camera: Camera, residuals_rad: np.ndarray) -> np.ndarray:
    """Angular residuals (N,) rad -> pixels through the local pixel-to-angle scale of each match."""
    scales = match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
    return residuals_rad / scales


def _estimation_outcome(key: str, state: TwoViewState, t0: float, extra: str = "") -> StepOutcome:
    cam, mask = state.camera, state.inlier_mask
    res = residuals_px(state, cam, state.residuals)[mask]
    rec = state.steps[-1]
    msg = (f"{cam.model.name}: {int(mask.sum())} inliers of {state.n_matches}, threshold "
           f"{rec.get('threshold_px', 0.0):.2f} px, {rec.get('ransac_iterations', 0)} RANSAC samples")
    return StepOutcome(key, _SPECS[key].title, msg + extra, time.perf_counter() - t0, cam.model.name,
                       dict(zip(cam.model.param_names, map(float, cam.params))), {}, int(mask.sum()),
                       state.n_matches, res[np.isfinite(res)], cam.theta_of_r_table(64), state)


def _last_state(prev: dict) -> TwoViewState:
    for out in reversed(list(prev.values())):
        if out is not None and out.state is not None:   # None: a step that does not apply
            return out.state
    raise WalkthroughError("run the earlier steps first")


def _zero_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """Zero-parameter step and the motion check of :func:`core.pipeline.two_view.hierarchy.shared_start`."""
    t0 = time.perf_counter()
    vf1, vf2 = prev["view_field"].view_fields
    state = TwoViewState(prev["matching"].matches, vf1, vf2, inp.fov_deg, sigma_px=settings.sigma_px)
    state = core_steps.zero_parameter_step(state, _step_options(settings, "zero"), reporter)
    mask = state.inlier_mask
    check = check_motion(state.t, state.u1[mask], state.u2[mask], state.r_max)
    for w in check.warnings:
        state = state.with_warning(w)
    state = state.evolve(sideways=check.sideways)
    extra = "".join(f"\nwarning: {w}" for w in check.warnings)
    return _estimation_outcome("zero", state, t0, extra)


def _radial(key: str):
    def run(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
        t0 = time.perf_counter()
        state = _last_state(prev).evolve(sigma_px=settings.sigma_px)
        return _estimation_outcome(key, _RADIAL[key](state, _step_options(settings, key), reporter), t0)
    run.__doc__ = _RADIAL[key].__doc__
    return run


def _reprojection(state: TwoViewState, camera: Camera, R, t, points, idx) -> np.ndarray:
    """RMS over both images of the pixel reprojection errors (K,) of points (K, 3) of matches idx."""
    d1, d2, visible = core_structure.reprojection_errors_px(state, camera, R, t, points, idx)
    return np.sqrt(0.5 * (d1 ** 2 + d2 ** 2))[visible]


def _triangulation_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """Angular-optimal triangulation of the inliers (:func:`core.pipeline.two_view.structure.triangulation_step`)."""
    t0 = time.perf_counter()
    before = _last_state(prev)
    state = core_structure.triangulation_step(before, core_structure.TriangulationOptions(0.2), reporter)
    extra = "".join(f"\nwarning: {w}" for w in state.warnings if w not in before.warnings)  # parallax, plane
    points, pidx = state.points3d, state.point_inliers
    err = _reprojection(state, state.camera, state.R, state.t, points, pidx)
    cam = state.camera
    return StepOutcome("triangulation", _SPECS["triangulation"].title,
                       f"{len(pidx)} points of {state.n_inliers} inliers in front of both cameras, RMS reprojection "
                       f"{float(np.sqrt(np.mean(err ** 2))):.3f} px{extra}", time.perf_counter() - t0, cam.model.name,
                       dict(zip(cam.model.param_names, map(float, cam.params))), {}, len(pidx), state.n_matches,
                       err, cam.theta_of_r_table(64), state, points3d=points, point_ids=pidx)


def _bundle_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """Two-view bundle adjustment (:func:`core.pipeline.two_view.structure.bundle_step`) of the model parameters, the
    second pose and the points (Cauchy loss, view-field centre and gauge fixed), all matches re-classified
    at the step's threshold; standard deviations of the parameters from the adjustment's covariance."""
    t0 = time.perf_counter()
    options = core_structure.BundleStepOptions(sigma_px=settings.sigma_px, max_iterations=int(settings.iterations),
                                               threshold_px=float(settings.threshold_px))
    try:
        state = core_structure.bundle_step(prev["triangulation"].state, options, reporter)
    except (BundleError, np.linalg.LinAlgError) as exc:
        raise EstimationError(f"bundle adjustment failed: {exc}") from None
    rec, cam, mask = state.steps[-1], state.camera, state.inlier_mask
    points, pidx = state.points3d, state.point_inliers
    per_point = _reprojection(state, cam, state.R, state.t, points, pidx)
    return StepOutcome("bundle", _SPECS["bundle"].title,
                       f"{rec['termination']} after {rec['iterations']} iterations; RMS {rec['rms_px']:.3f} px "
                       f"(σ̂ {rec['sigma_px']:.3f} px); {int(mask.sum())} inliers of {state.n_matches} at "
                       f"{settings.threshold_px:.2f} px", time.perf_counter() - t0, cam.model.name,
                       dict(zip(cam.model.param_names, map(float, cam.params))), dict(rec["intrinsics_std"]),
                       int(mask.sum()), state.n_matches, per_point, cam.theta_of_r_table(64), state,
                       points3d=points, point_ids=pidx)


def _noncentral_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """Noncentral refinement of the bundle-adjusted central estimate on its inliers
    (:func:`core.pipeline.two_view.noncentral.noncentral_refinement`: eq. 25, then the reprojection error of §5.2)."""
    t0 = time.perf_counter()
    state = prev["bundle"].state
    mirror = (settings.mirror_mm, settings.mirror_b_mm) if state.camera.model.name == "hyperbolic" \
        else (settings.mirror_mm,)
    options = NoncentralStepOptions(mirror_mm=mirror, lens_distance_mm=float(settings.lens_distance_mm),
                                    baseline_m=float(settings.baseline_m), iterations=int(settings.iterations))
    inliers = np.flatnonzero(state.inlier_mask)
    res = noncentral_refinement(state.camera, state.R, state.t, state.matches[inliers], options, reporter)
    model = res.model
    central_rms = float(np.sqrt(np.mean(prev["bundle"].residuals_px ** 2))) if len(prev["bundle"].residuals_px) \
        else float("nan")
    free = [n for n in model.param_names if n in res.std]
    msg = (f"noncentral {model.mirror} mirror + {model.lens} lens: RMS reprojection "
           f"{res.rms_reprojection_px:.3f} px per coordinate over {len(res.match_index)} inliers (central "
           f"bundle: {central_rms:.3f} px per match)\nRMS transversal (eq. 25) {res.rms_transversal_mm:.3f} mm; "
           f"rays miss a common viewpoint by {res.viewpoint_spread_mm:.3f} mm RMS (0 for a central camera)\n"
           f"fixed: aspect, skew, lens roll, mirror {', '.join(f'{v:g}' for v in mirror)} mm; baseline "
           f"{settings.baseline_m:g} m")
    return StepOutcome("noncentral", _SPECS["noncentral"].title, msg, time.perf_counter() - t0,
                       f"noncentral {model.mirror}", {n: res.param_dict[n] for n in free}, dict(res.std),
                       len(res.match_index), state.n_matches, res.residuals_px, res.theta_of_r, state,
                       log_only=True)


def _observation_residuals(result) -> np.ndarray:
    """Pixel distances (K,) of the kept observations of the reconstructed tracks to their reprojections."""
    tracks = result.tracks
    obs = tracks.obs
    row_of_track = np.full(tracks.n_tracks, -1, np.int64)
    row_of_track[result.point_track_ids] = np.arange(len(result.point_track_ids))
    rows = row_of_track[obs[:, 0].astype(np.int64)]
    keep = (rows >= 0) & result.observation_inlier
    out = []
    for k, (cam, pose) in enumerate(zip(result.cameras, result.poses)):
        sel = keep & (obs[:, 1].astype(np.int64) == k)
        if not sel.any():
            continue
        X = result.points3d[rows[sel]] @ pose.R.T + pose.t
        px, visible = cam.rays_to_pixels(X)
        d = np.linalg.norm(px - obs[sel, 2:4], axis=1)
        out.append(d[visible & np.isfinite(d)])
    return np.concatenate(out) if out else np.zeros(0)


def _multi_view_step(inp: PairInput, settings: StepSettings, prev, reporter: Reporter) -> StepOutcome:
    """All images: the consecutive pairs (and the closing pair) autocalibrated, their parameters averaged,
    the poses chained and one global bundle adjustment (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`)."""
    t0 = time.perf_counter()
    family = _last_state(prev).camera.model.family
    camera = family if family in FAMILIES else "auto"
    options = SequenceOptions(camera=camera, seed=int(settings.seed), max_iterations=int(settings.iterations),
                              two_view=TwoViewOptions(sigma_px=settings.sigma_px))
    result, updated = reconstruct_project(inp.project, options, reporter)
    cam = result.camera
    lines = [f"{result.n_images} views, {len(result.points3d)} points of {result.tracks.n_tracks} tracks, RMS "
             f"reprojection {result.rms_reprojection_px:.3f} px; the sequence is "
             + ("closed (loop through image 0)" if result.closed else "open")]
    for name, label in (("pairwise", "chaining the pairs' own poses"), ("averaged", "chaining with the averaged "
                        "camera"), ("bundle", "after the global bundle adjustment")):
        if name in result.gaps:
            g = result.gaps[name]
            lines.append(f"loop gap {label}: {g.distance:.4f} baselines = {100 * g.relative:.2f} % of the path, "
                         f"{g.rotation_deg:.2f}°")
    for pair in result.pairs:
        tv = pair.two_view
        lines.append(f"pair {pair.i}–{pair.j}: " + (f"{int(tv.inlier_mask.sum())} inliers of {len(pair.matches)}"
                                                   if tv is not None else f"failed ({pair.error})"))
    spread = result.averaged.summary()["spread"]
    lines.append("pair spread of the parameters: " + ", ".join(f"{k} {v:.2g}" for k, v in spread.items()))
    for k, pose in enumerate(result.poses):
        c = pose.center
        lines.append(f"view {k}: centre ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f})")
    lines += [f"warning: {w}" for w in result.warnings]
    residuals = _observation_residuals(result)
    return StepOutcome("multi_view", _SPECS["multi_view"].title, "\n".join(lines), time.perf_counter() - t0,
                       cam.model.name, dict(zip(cam.model.param_names, map(float, cam.params))), {},
                       int(result.observation_inlier.sum()), len(result.observation_inlier), residuals,
                       cam.theta_of_r_table(64), None, project=updated)


_RUNNERS: dict[str, Callable] = {"view_field": _view_field_step, "matching": _matching_step, "zero": _zero_step,
                                 "triangulation": _triangulation_step, "bundle": _bundle_step,
                                 "noncentral": _noncentral_step, "noncentral_hyperbolic": _noncentral_step,
                                 "multi_view": _multi_view_step, **{k: _radial(k) for k in _RADIAL}}


# ---- the walkthrough ---------------------------------------------------------------------------------
class Walkthrough:
    """The steps of one family for one image pair, their settings, outcomes and stale flags.

    ``status(k)`` is "done", "stale" (its inputs changed since it ran) or "not run".
    """

    def __init__(self, family: str = "fisheye") -> None:
        self.family = family
        self.specs = step_specs(family)
        self.settings = [s.defaults for s in self.specs]
        self.outcomes: list[StepOutcome | None] = [None] * len(self.specs)
        self.stale = [False] * len(self.specs)
        self.input: PairInput | None = None

    def __len__(self) -> int:
        return len(self.specs)

    def index(self, key: str) -> int:
        for k, s in enumerate(self.specs):
            if s.key == key:
                return k
        raise WalkthroughError(f"the {self.family} walkthrough has no step {key!r}")

    def set_family(self, family: str) -> None:
        """Change the family: the shared first steps keep their results, the others are cleared."""
        if family == self.family:
            return
        old = {s.key: (st, o, stl) for s, st, o, stl in zip(self.specs, self.settings, self.outcomes, self.stale)}
        self.family, self.specs = family, step_specs(family)
        self.settings = [old[s.key][0] if s.key in old else s.defaults for s in self.specs]
        self.outcomes, self.stale = [None] * len(self.specs), [False] * len(self.specs)
        for k, s in enumerate(self.specs):
            if s.key not in old or old[s.key][1] is None or s.key not in ("view_field", "matching", "zero", "linear"):
                break
            self.outcomes[k], self.stale[k] = old[s.key][1], old[s.key][2]

    def status(self, k: int) -> str:
        if self.outcomes[k] is None:
            return "not run"
        return "stale" if self.stale[k] else "done"

    def fresh(self, k: int) -> bool:
        return self.outcomes[k] is not None and not self.stale[k]

    def unavailable(self, k: int) -> str | None:
        """Why step k cannot run for this camera family or project (None when it can)."""
        key = self.specs[k].key
        if key.startswith("noncentral") and self.family not in ("paracatadioptric", "hyperbolic"):
            return (f"The noncentral refinement models a lens looking at a mirror: it applies to catadioptric "
                    f"cameras (paracatadioptric, hyperbolic) only, not to a {self.family} camera.")
        if key == "multi_view":
            n = 0 if self.input is None else self.input.n_images
            if n < MIN_VIEWS:
                return f"The multi-view step needs at least {MIN_VIEWS} images; this project has {n}."
        return None

    def runnable(self) -> list[int]:
        """The steps that can run, in order."""
        return [k for k in range(len(self)) if self.unavailable(k) is None]

    def first_needed(self) -> int:
        """The first runnable step that is not done (len(self) when all are)."""
        for k in self.runnable():
            if not self.fresh(k):
                return k
        return len(self)

    def plan_to(self, k: int) -> list[int]:
        """The runnable steps to run for step k: the first not done up to k."""
        first = self.first_needed()
        return [m for m in self.runnable() if min(first, k) <= m <= k]

    def invalidate_from(self, k: int) -> None:
        """Steps k and later become stale (those that ran)."""
        for m in range(max(k, 0), len(self)):
            if self.outcomes[m] is not None:
                self.stale[m] = True

    def set_settings(self, k: int, settings: StepSettings) -> None:
        if settings != self.settings[k]:
            self.settings[k] = settings
            self.invalidate_from(k)

    def set_input(self, inp: PairInput) -> None:
        """New project data: a changed view field invalidates from the first step, changed matches
        from the matching step."""
        old, self.input = self.input, inp
        if old is None or inp.same_as(old):
            return
        if old.pair != inp.pair or old.view_fields != inp.view_fields or old.fov_deg != inp.fov_deg:
            self.invalidate_from(0)
        elif np.array_equal(old.track_ids, inp.track_ids) and np.array_equal(old.matches, inp.matches):
            self.invalidate_from(self.index("multi_view"))   # only the other images changed
        else:
            self.invalidate_from(self.index("matching"))

    def job(self, k: int) -> Callable:
        """``fn(reporter=...) -> StepOutcome`` of step k over the current input and earlier outcomes."""
        if self.input is None:
            raise WalkthroughError("there is no image pair to calibrate")
        reason = self.unavailable(k)
        if reason is not None:
            raise WalkthroughError(reason)
        missing = [self.specs[m].title for m in self.runnable() if m < k and not self.fresh(m)]
        if missing:
            raise WalkthroughError(f"run the earlier steps first: {', '.join(missing)}")
        prev = {s.key: o for s, o in zip(self.specs[:k], self.outcomes[:k])}
        inp, settings, runner = self.input, self.settings[k], _RUNNERS[self.specs[k].key]

        def run(*, reporter: Reporter) -> StepOutcome:
            reporter.check_cancelled()
            outcome = runner(inp, settings, prev, reporter)
            reporter.check_cancelled()
            return outcome

        run.__name__ = self.specs[k].title
        return run

    def accept(self, k: int, outcome: StepOutcome) -> None:
        """Store the outcome of step k; every later step that ran becomes stale."""
        self.outcomes[k] = outcome
        self.stale[k] = False
        self.invalidate_from(k + 1)

    def latest_state(self) -> TwoViewState | None:
        """The TwoViewState of the last fresh estimation step (None before the zero-parameter step)."""
        for k in range(len(self) - 1, -1, -1):
            if self.fresh(k) and self.outcomes[k].state is not None:
                return self.outcomes[k].state
        return None


# ---- applying a result to the project -----------------------------------------------------------------
def apply_outcome(project: Project, inp: PairInput, outcome: StepOutcome) -> tuple[Project, str]:
    """The project after an estimation step: calibration, the inlier flags of the pair's tracks in both
    images, one more log record and, with 3D points, the two-view reconstruction. Returns
    (project, what changed: "reconstruction", "points", "all" (multi-view) or "log" (noncentral))."""
    if outcome.project is not None:
        return outcome.project, "all"
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    log = project.log + (StepRecord(f"walkthrough: {outcome.title}", outcome.model, int(outcome.inliers),
                                    float(outcome.seconds), outcome.message.split("\n")[0], stamp,
                                    dict(outcome.params)),)
    if outcome.log_only:
        return replace(project, log=log), "log"
    state = outcome.state
    if state is None:
        raise WalkthroughError(f"{outcome.title} has no estimate to apply")
    i, j = inp.pair
    pts = project.points
    inlier = np.ones(len(pts), bool) if project.point_inlier is None else project.point_inlier.copy()
    ids = inp.track_ids
    if ids is not None and len(ids) == len(state.inlier_mask):
        track, image = pts.track_column, pts.image_column
        in_pair = np.isin(image, [i, j])
        pos = np.searchsorted(ids, track)
        pos = np.minimum(pos, len(ids) - 1)
        hit = in_pair & (ids[pos] == track)
        inlier[hit] = state.inlier_mask[pos[hit]]
    vfs = list(project.images)
    vfs[i] = replace(vfs[i], view_field=state.view_field1)
    vfs[j] = replace(vfs[j], view_field=state.view_field2)
    new = replace(project, calibration=state.camera, point_inlier=inlier, log=log, images=tuple(vfs))
    if outcome.points3d is None or ids is None:
        return new, "points"
    n = len(project.images)
    cams_from_world = [Rigid3.identity()] * n
    cams_from_world[j] = Rigid3(state.R, state.t)
    valid = np.zeros(n, bool)
    valid[[i, j]] = True
    rec = Reconstruction(cams_from_world=tuple(cams_from_world), pose_valid=valid,
                         points3d=np.asarray(outcome.points3d, float),
                         point_colors=np.full((len(outcome.points3d), 3), 200, np.uint8),
                         point_track_ids=ids[outcome.point_ids].astype(np.int64))
    return replace(new, reconstruction=rec), "reconstruction"

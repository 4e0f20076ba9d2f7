"""The calibration walkthrough: the rows of the two-view table one at a time (no Qt).

The steps, their options and their order are those of :data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`
(the program ``omnisfm autocalibrate`` runs, then the noncentral refinement of mirrors, the multi-view step of
``omnisfm reconstruct`` and its line stage); this module keeps only how each step is shown. :class:`Walkthrough` holds one
:class:`StepOutcome` per row (the core's immutable context after it and the :class:`core.scene.project.StepResult`
it shows) and a stale flag; all rows share one :class:`~core.pipeline.two_view.context.TwoViewOptions`, as the
command line does. ``job(k)`` returns a plain function ``fn(reporter=...)`` over immutable inputs for the
JobRunner's worker; ``accept(k, outcome)`` (GUI thread) stores the result and marks every later step stale.
:func:`apply_outcome` returns the project with the calibration, the inlier flags of the pair's tracks, the step
results and (after triangulation) the reconstruction. The step results are saved with the project (with the track
ids of their matches), so a reopened project shows each step as it was (:meth:`Walkthrough.restore`); when its
matching step had matched the images, running the steps again matches them again, as the command line does, and
replaces the tracks it had added. Each result holds its row's verdict from the core
(:mod:`core.pipeline.two_view.judges`); a step whose core raises is a failed result with the error as its reason.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, fields, is_dataclass, replace
from datetime import datetime, timezone
from typing import Callable

import numpy as np

from app.image_names import image_name, image_names, with_image_names
from core.cameras.angle_scale import match_scales
from core.cameras.base import Camera
from core.errors import EstimationError, InputError
from core.geometry.essential import angular_error, essential_from_pose
from core.geometry.transforms import Rigid3
from core.jobs import Reporter, SubReporter
# (imported here, on the GUI thread: a first import in a job's worker would hold the interpreter for ~0.1 s)
from core.pipeline.lines.multi_view_lines import (NEAR_ANGLE_DEG, REJECTION_TEXT, LineStageOptions,
                                                  line_angle_statistics)
from core.pipeline.two_view.context import DEFAULT_FOV_DEG, TwoViewContext, TwoViewOptions, default_sigma_px
from core.pipeline.two_view.hierarchy import (FAMILIES, MIN_VIEWS, TwoViewStep, noncentral_options, run_step,
                                              steps_for)
from core.pipeline.two_view.state import MIN_MATCHES, TwoViewState
from core.pipeline.verdict import IMAGES_FAILURE
from core.scene.project import Project, Reconstruction, StepRecord, StepResult
from core.viewfield.precalibration import ViewField

#: the camera choices of the walkthrough, its default first
CAMERAS = FAMILIES + ("auto",)
#: every row the walkthrough shows: the command line's, then the noncentral, multi-view and line steps
STAGES = ("input", "calibration", "guided", "after")


#: the app's titles of the rows the command line runs as ``omnisfm reconstruct`` (the core's titles name the
#: command; in the app they are steps of the walkthrough)
APP_TITLES = {"multi_view": "Multi-view with densification (all images)",
              "lines": "Lines (3D segments over all images)"}


def walkthrough_rows(family: str) -> tuple[TwoViewStep, ...]:
    """The rows of the walkthrough of ``family``: the core's table (:func:`steps_for` over :data:`STAGES`), with
    the app's titles (:data:`APP_TITLES`)."""
    return tuple(replace(s, title=APP_TITLES.get(s.key, s.title)) for s in steps_for(family, STAGES))


def in_app_words(text: str, rows) -> str:
    """A core text that advises the command line's ``omnisfm reconstruct`` pointing to the walkthrough's own
    multi-view row instead ("more images (the walkthrough's step 15, Multi-view)")."""
    k = next((n for n, s in enumerate(rows) if s.key == "multi_view"), None)
    if k is None or "omnisfm reconstruct" not in text:
        return text
    step = f"the walkthrough's step {k + 1}, Multi-view"
    return re.sub(r"'?omnisfm reconstruct'?", step, text.replace("(omnisfm reconstruct)", f"({step})"))


class WalkthroughError(InputError):
    """A walkthrough request that cannot be done (bad option, missing earlier step, no pair)."""


# ---- the options the panel edits: names -> (how to read, how to write) one TwoViewOptions -----------------
def _get(options: TwoViewOptions, path: str):
    if path in ("mirror_mm", "mirror_b_mm", "lens_distance_mm", "baseline_m", "noncentral.iterations"):
        return None
    obj = options
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj, path: str, value):
    head, _, rest = path.partition(".")
    if not rest:
        return replace(obj, **{head: value})
    return replace(obj, **{head: _set(getattr(obj, head), rest, value)})


#: the numeric options of the rows the panel shows (paths into TwoViewOptions; the noncentral mirror separately)
EDITABLE = ("sigma_px", "seed", "steps.inlier_sigmas", "steps.max_iterations", "steps.pep_max_iterations",
            "min_parallax_deg", "bundle_passes")
NONCENTRAL_EDITABLE = ("mirror_mm", "mirror_b_mm", "lens_distance_mm", "baseline_m", "noncentral.iterations")


def option_values(options: TwoViewOptions, step: TwoViewStep, family: str) -> dict:
    """The panel's values of the options ``step`` uses ({name: number})."""
    out = {name: _get(options, name) for name in step.options if name in EDITABLE}
    if "noncentral" in step.options:
        nc = noncentral_options(options, family)
        out["mirror_mm"] = nc.mirror_mm[0]
        if family == "hyperbolic":
            out["mirror_b_mm"] = nc.mirror_mm[1] if len(nc.mirror_mm) > 1 else nc.mirror_mm[0]
        out["lens_distance_mm"] = nc.lens_distance_mm if nc.lens_distance_mm is not None else 100.0
        out["baseline_m"] = nc.baseline_m
        out["noncentral.iterations"] = nc.iterations
    return out


def with_option_values(options: TwoViewOptions, values: dict, family: str) -> TwoViewOptions:
    """``options`` with the panel's ``values`` ({name: number}); the options validate themselves."""
    try:
        for name, v in values.items():
            if name in EDITABLE:
                options = _set(options, name, type(_get(options, name))(v))
        nc_values = {k: v for k, v in values.items() if k in NONCENTRAL_EDITABLE}
        if nc_values:
            nc = noncentral_options(options, family)
            mirror = list(nc.mirror_mm)
            if "mirror_mm" in nc_values:
                mirror[0] = float(nc_values["mirror_mm"])
            if "mirror_b_mm" in nc_values and len(mirror) > 1:
                mirror[1] = float(nc_values["mirror_b_mm"])
            nc = replace(nc, mirror_mm=tuple(mirror),
                         lens_distance_mm=float(nc_values.get("lens_distance_mm", nc.lens_distance_mm or 100.0)),
                         baseline_m=float(nc_values.get("baseline_m", nc.baseline_m)),
                         iterations=int(nc_values.get("noncentral.iterations", nc.iterations)))
            options = replace(options, noncentral=nc)
    except (TypeError, ValueError) as exc:
        raise WalkthroughError(str(exc)) from None
    return options


# ---- the pair read from the project --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PairInput:
    """What the walkthrough reads from the project: images (i, j), their view fields (or None), the
    image paths, the point tracks seen in both: ids (N,), matches (N, 4) [xi, yi, xj, yj] px; fov_deg;
    image_size (W, H) of image i; the whole project (for the multi-view step; None without one); names: the two
    images' file names (:func:`app.image_names.image_name`), as the texts name them."""

    pair: tuple[int, int]
    view_fields: tuple[ViewField | None, ViewField | None]
    paths: tuple[object, object]
    track_ids: np.ndarray
    matches: np.ndarray
    fov_deg: float
    image_size: tuple[int, int] = (0, 0)
    project: Project | None = None
    names: tuple[str, str] = ("image 1", "image 2")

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
                     float(project.fov_deg) if project.fov_deg else DEFAULT_FOV_DEG,
                     tuple(project.images[i].size), project, (image_name(project, i), image_name(project, j)))


def pair_match_counts(project: Project) -> np.ndarray:
    """(n, n) int: entry (i, j), i < j, the point tracks seen in both images i and j; with the project's inlier
    flags (:attr:`Project.point_inlier`, the matches a step found coherent with its epipolar geometry) only the
    tracks flagged inliers in both. Zero on and below the diagonal."""
    from scipy.sparse import csr_matrix

    n = len(project.images)
    pts = project.points
    keep = np.ones(len(pts), bool) if project.point_inlier is None else np.asarray(project.point_inlier, bool)
    if not keep.any() or n < 2:
        return np.zeros((n, n), np.int64)
    _, track_row = np.unique(pts.track_column[keep], return_inverse=True)
    seen = csr_matrix((np.ones(int(keep.sum())), (track_row, pts.image_column[keep].astype(np.int64))),
                      shape=(int(track_row.max()) + 1, n))
    seen.data[:] = 1.0                       # a track seen twice in one image counts once
    return np.triu(np.asarray((seen.T @ seen).todense(), np.int64), 1)


def starting_pair(project: Project) -> tuple[tuple[int, int], str]:
    """The image pair the walkthrough starts on and why, in words: the pair of the step results saved with the
    project; else the pair with the most matches (:func:`pair_match_counts`: the most inliers where a step flagged
    them); else, without matches, the first two images (the Matching step then matches them)."""
    n = 0 if project is None else len(project.images)
    if n < 2:
        return (0, 1), ""
    saved = next((r.pair for r in project.walkthrough if r.pair is not None and max(r.pair) < n), None)
    if saved is not None:
        return tuple(saved), "the pair the saved step results ran on"
    if n == 2:
        return (0, 1), ""            # the project's only pair
    counts = pair_match_counts(project)
    if counts.max() == 0:
        return (0, 1), "the first two images: the project has no matches yet, so the Matching step matches them"
    i, j = np.unravel_index(int(np.argmax(counts)), counts.shape)
    coherent = "inlier matches" if project.point_inlier is not None else "matches"
    others = int((counts > 0).sum()) - 1
    return (int(i), int(j)), (f"the pair with the most {coherent} ({int(counts[i, j])}"
                              + (f"; {others} other pairs have fewer)" if others > 0 else ")"))


@dataclass(frozen=True, eq=False)
class LensDetection:
    """The view fields of the pair's lens detected over all its images, as the View field tab's Detect and the
    multi-view step of the command line detect them (:func:`app.edits.detect_lens_in_files`, the joint view field
    of :mod:`core.viewfield.joint`): images (the project indices of the lens's images), view_fields (one per image:
    the project's where set, else the detected one, as the multi-view step uses them), detected (the images that had
    none: the step sets theirs), message (which fit and why), pair (the project indices of the pair whose View field
    row detected it) and warnings (the joint detection's)."""

    images: tuple[int, ...]
    view_fields: tuple[ViewField, ...]
    detected: tuple[int, ...]
    message: str
    pair: tuple[int, int]
    warnings: tuple[str, ...] = ()

    def of(self, k: int) -> ViewField:
        return self.view_fields[self.images.index(k)]


def detect_over_lens(inp: PairInput, reporter: Reporter) -> LensDetection | None:
    """The joint view field of the lens of the pair ``inp`` over all of the lens's images of the project (its images
    of one size, or one rig lens's files), set for those without a view field; None when the pair's images are not
    two of at least two images of one lens in a project folder (the pair's own detection then applies)."""
    from app.edits import detect_lens_in_files, images_of_lens
    from core.viewfield.detect import low_confidence_warning
    from core.viewfield.joint import PER_IMAGE_MERGE

    project = inp.project
    if project is None or project.folder is None:
        return None
    i, j = inp.pair
    lens = images_of_lens(project, i)
    if j not in lens or len(lens) < 2:
        return None
    missing = [k for k in lens if project.images[k].view_field is None]
    found, view_fields = detect_lens_in_files([project.image_path(k) for k in lens],
                                              [image_name(project, k) for k in lens], reporter=reporter,
                                              cache_folder=project.folder)
    # the warnings of the multi-view step's detection (core.pipeline.multi_view.sequence_project): the doubtful
    # own fits of the images merged, else why the joint (or no) boundary is used and the joint detection's doubts
    if found.source == PER_IMAGE_MERGE:
        warnings = [low_confidence_warning(found.joint.per_image[lens.index(k)].detection, image_name(project, k))
                    for k in missing]
    else:
        warnings = [found.message] + (list(found.joint.warnings) if found.joint is not None
                                      and not found.refine_centre else [])
    return LensDetection(tuple(lens), tuple(project.images[k].view_field or vf for k, vf in zip(lens, view_fields)),
                         tuple(missing), found.message, (i, j),
                         tuple(w for w in warnings if w is not None))


def start_context(inp: PairInput, camera: str, from_images: bool) -> TwoViewContext:
    """The context the first row starts from: the images (read from their files when the view fields or the
    matches must be found), the project's view fields (both, else detected), its matches of the pair (unless
    ``from_images``: then matched automatically, as ``omnisfm autocalibrate IMAGE1 IMAGE2``) and the project (the
    multi-view step)."""
    vf1, vf2 = inp.view_fields
    if vf1 is None or vf2 is None:
        vf1 = vf2 = None
    own = not from_images
    images = None
    if inp.paths[0] is not None and (vf1 is None or not own):
        from core.io.images import read_image

        images = (read_image(inp.paths[0]), read_image(inp.paths[1]))
    if images is None and (vf1 is None or not own):
        raise WalkthroughError(f"only {len(inp.matches)} correspondences and no image files to match")
    size = inp.image_size if inp.image_size != (0, 0) or images is None else \
        (int(images[0].shape[1]), int(images[0].shape[0]))
    return TwoViewContext(camera=camera, image_size=tuple(int(v) for v in size), fov_deg=inp.fov_deg,
                          images=images, view_field1=vf1, view_field2=vf2,
                          matches=inp.matches if own else None, project=inp.project, t_start=time.perf_counter())


# ---- one step's outcome and how it is shown ------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StepOutcome:
    """A row's outcome: its :class:`StepResult` (what it shows and what the project keeps, with the track ids of
    the context's matches and whether the step found them itself), the context after it (None for a result
    reopened from a file); project: the multi-view or the line step's project; point_colors (K, 3) uint8 RGB of the pair's 3D points
    (:func:`pair_structure`), sampled from the images in the background job (None: no points or no images); lens:
    the View field step's detection over the lens's images (:func:`detect_over_lens`; set in the project with it)."""

    result: StepResult
    context: TwoViewContext | None = None
    project: Project | None = None
    point_colors: np.ndarray | None = None
    lens: LensDetection | None = None

    @property
    def track_ids(self) -> np.ndarray | None:
        """The track ids (N,) of the context's matches (None: not tracks of the project yet)."""
        return self.result.track_ids

    @property
    def new_matches(self) -> bool:
        """The step found its matches in the images: they are (to be) added to the project as tracks."""
        return self.result.added_tracks

    @property
    def key(self) -> str:
        return self.result.key

    @property
    def title(self) -> str:
        return self.result.title

    @property
    def state(self) -> TwoViewState | None:
        return None if self.context is None else self.context.state

    @property
    def camera(self) -> Camera | None:
        est = None if self.context is None else (self.context.estimate or self.context.state)
        return None if est is None else est.camera

    @property
    def inliers(self) -> int:
        r = self.result
        return int(r.inlier_mask.sum()) if r.inlier_mask is not None else int(r.numbers.get("inliers", 0) or 0)



def _params(camera: Camera) -> dict:
    return {k: float(v) for k, v in zip(camera.model.param_names, camera.params)}


def _formula(camera: Camera) -> str:
    doc = (type(camera.model).__doc__ or camera.model.name).strip().splitlines()[0]
    return f"{camera.model.name}: {doc}"


def _fov_deg(camera: Camera) -> float | None:
    try:
        v = float(camera.fov_deg())
    except (ValueError, ArithmeticError, AttributeError):
        return None
    return v if math.isfinite(v) else None


def classification_px(state: TwoViewState, camera: Camera, R, t) -> np.ndarray:
    """The residual every step classifies the matches by: the square root of eq. (11) of each match (N,) converted
    to pixels through the local pixel-to-angle scale of ``camera`` (:func:`core.pipeline.two_view.structure.rescore`)."""
    rays1, rays2 = state.rays(camera)
    res = np.sqrt(angular_error(essential_from_pose(R, t), rays1, rays2))
    return res / match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)


def _hierarchy_threshold_px(state: TwoViewState) -> float:
    """The threshold (px) of the hierarchy's last step (of the family kept)."""
    return float(next(r["threshold_px"] for r in reversed(state.steps) if "threshold_px" in r
                      and not r["name"].startswith("(not chosen)")))


def _final_threshold_px(ctx: TwoViewContext) -> float:
    """The threshold (px) the calibration's final flags were set at: the estimate's last classification, else the
    hierarchy's last step's."""
    if ctx.estimate.threshold_px is not None:
        return float(ctx.estimate.threshold_px)
    return _hierarchy_threshold_px(ctx.state)


def _json_numbers(rec: dict) -> dict:
    """The JSON-safe numbers and words of a core record (nested dicts of numbers kept)."""
    out = {}
    for k, v in rec.items():
        if isinstance(v, bool) or v is None or isinstance(v, str):
            out[k] = v
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[k] = float(v) if math.isfinite(float(v)) else None
        elif isinstance(v, dict):
            out[k] = {str(a): (float(b) if isinstance(b, (int, float, np.floating)) and math.isfinite(float(b))
                               else str(b)) for a, b in v.items()}
    return out


def _changed_state(before: TwoViewContext, after: TwoViewContext) -> TwoViewState | None:
    for key, st in after.hierarchy.items():
        if before.hierarchy.get(key) is not st:
            return st
    return None


def _model_change(prev: Camera | None, cam: Camera) -> str:
    if prev is None or prev.model.name == cam.model.name:
        return ""
    names = ", ".join(prev.model.param_names) or "none"
    return (f"new model: its parameters ({', '.join(cam.model.param_names) or 'none'}) are not those of "
            f"{prev.model.name} ({names}) and mean something else; compare the θ(r) curves, not the numbers")


#: the rows whose texts are about the whole project (its image indices), not about the pair
PROJECT_ROWS = ("multi_view", "lines")


def images_failure_reason(result: StepResult) -> str | None:
    """The reason of a pair row's failed verdict about the pair's images (:data:`~core.pipeline.verdict.IMAGES_FAILURE`); None when
    its verdict did not fail so, or the row is about the whole project (:data:`PROJECT_ROWS`)."""
    if result.key in PROJECT_ROWS or result.verdict != "failed":
        return None
    return next((w for w in result.verdict_reasons if w.startswith(IMAGES_FAILURE)), None)


def describe(step: TwoViewStep, before: TwoViewContext, after: TwoViewContext, reason: str | None,
             seconds: float, options: TwoViewOptions, names: tuple[str, str],
             lens: LensDetection | None = None) -> StepResult:
    """What row ``step`` of the pair of images ``names`` (their file names) shows: its words, model, parameters
    (± standard deviations where the core gives them), the inlier flags it set, the residuals it classified by and
    its threshold (px), θ(r), warnings, time and the row's verdict (the core's, :mod:`core.pipeline.two_view.judges`:
    the command line gives the same; the core's "image 1" and "image 2" named by their files,
    :func:`app.image_names.with_image_names`); ``lens``: the View field row's view fields detected over the lens's
    images, :func:`detect_over_lens`)."""
    result = _describe(step, before, after, reason, seconds, options, names, lens)
    verdict = after.verdicts.get(step.key) if reason is None else None
    if verdict is None or verdict is before.verdicts.get(step.key):
        return result
    reasons = tuple(_named(r, step, after.project, names) for r in verdict.reasons)
    return replace(result, verdict=verdict.status, verdict_reasons=reasons, verdict_levels=verdict.levels)


def _named(text: str, step: TwoViewStep, project: Project | None, names: tuple[str, str]) -> str:
    """A core text of row ``step`` with its images named by their files: the project's indices in the rows about
    the project (:data:`PROJECT_ROWS`), "image 1" and "image 2" of the pair ``names`` in the others."""
    if step.key in PROJECT_ROWS:
        return with_image_names(text, image_names(project))
    return with_image_names(text, names, first=1)


def failed_result(step: TwoViewStep, message: str, seconds: float, options: TwoViewOptions,
                  names: tuple[str, str], project: Project | None = None) -> StepResult:
    """What a row of the pair of images ``names`` that raised shows: failed, with the error as its verdict's
    reason."""
    message = _named(message, step, project, names)
    opts = {name: _get(options, name) for name in step.options if isinstance(_get(options, name), (int, float))}
    return StepResult(key=step.key, title=step.title, status="failed", message=message, options=opts,
                      seconds=float(seconds), verdict="failed", verdict_reasons=(message,))


def _describe(step: TwoViewStep, before: TwoViewContext, after: TwoViewContext, reason: str | None,
              seconds: float, options: TwoViewOptions, names: tuple[str, str],
              lens: LensDetection | None = None) -> StepResult:
    opts = {name: _get(options, name) for name in step.options if _get(options, name) is not None
            and isinstance(_get(options, name), (int, float))}
    base = dict(key=step.key, title=step.title, options=opts, seconds=float(seconds))
    if reason is not None:
        return StepResult(**base, status="skipped", message=f"skipped: {reason}")
    lines: list[str] = []
    numbers: dict = {}
    cam = mask = px = thr = None
    std: dict = {}
    prev_cam = (before.estimate.camera if before.estimate is not None else
                before.state.camera if before.state is not None else None)
    new_warnings = [with_image_names(w, names, first=1) for w in after.warnings + (after.state.warnings if after.state
                    is not None else ()) if w not in before.warnings + (before.state.warnings if before.state
                                                                         is not None else ())]
    key = step.key
    if key == "view_field":
        for n, (k, v, given) in enumerate(zip(names, (after.view_field1, after.view_field2),
                                              (before.view_field1, before.view_field2))):
            came = ("detected in the pair" if not given else f"detected over the lens's {len(lens.images)} images"
                    if lens is not None and lens.pair[n] in lens.detected else "from the project")
            lines.append(f"{k}: centre ({v.center[0]:.1f}, {v.center[1]:.1f}), semi-axes {v.semi_axes[0]:.1f}"
                         f" x {v.semi_axes[1]:.1f} px, {v.angle_deg:.1f}° ({came})")
        if after.view_field1 == after.view_field2 and before.view_field1 is None:
            lines.append("the two detected view fields agree: one view field for both images")
        if lens is not None:
            lines.append(f"the lens's view field over its {len(lens.images)} images (as the multi-view step and the "
                         f"View field tab's Detect find it), set for the {len(lens.detected)} without one: "
                         f"{lens.message}")
        lines.append("field of view: not known until a model maps r to θ (the next steps)")
        new_warnings = [with_image_names(w, names, first=1) for w in after.input_warnings]
    elif key == "matching":
        n = len(after.matches)
        lines.append(f"{n} correspondences from the project" if before.matches is not None else
                     f"{n} automatic SIFT matches inside the view fields, in the matcher's support order (the "
                     f"PROSAC order of the next step); added to the project")
    elif key in ("zero", "linear", "nonlinear", "two_param", "para", "hyperbolic_fov", "hyperbolic"):
        st = _changed_state(before, after)
        if st is None:
            failed = [v for k, v in after.failed.items() if k not in before.failed]
            return StepResult(**base, status="skipped", message="left out: " + ("; ".join(failed) or "its family failed"))
        rec = st.steps[-1]
        cam, mask, thr = st.camera, st.inlier_mask, float(rec["threshold_px"])
        px = st.residuals / match_scales(st.camera_for(1), st.camera_for(2), st.matches)
        lines.append(_formula(cam))
        lines.append(f"{int(mask.sum())} inliers of {st.n_matches}: residual ≤ threshold {thr:.2f} px = "
                     f"{options.steps.inlier_sigmas:.2f} × σ_eff, σ_eff = max(σ {options.sigma_px:g} px, the inliers' "
                     f"spread {thr / options.steps.inlier_sigmas:.3f} px); {rec.get('ransac_iterations', 0)} RANSAC samples")
        if key == "zero":
            lines.append(f"the motion is {'sideways: the central zone is left out of the later samples' if st.sideways else 'general'}")
        prev = before.hierarchy.get({"nonlinear": "fisheye", "two_param": "fisheye", "hyperbolic_fov": "paracatadioptric",
                                     "hyperbolic": "hyperbolic"}.get(key, "shared"), before.hierarchy.get("shared"))
        prev_cam = None if prev is None else prev.camera
    elif key == "family_choice":
        ch = after.choice
        numbers["gric"] = {k: float(v) for k, v in ch.scores.items()}
        lines.append(ch.reason)
        if ch.hyperbola_test is not None:
            lines.append(ch.hyperbola_test.reason)
        st = after.state
        cam, mask = st.camera, st.inlier_mask
        px = st.residuals / match_scales(st.camera_for(1), st.camera_for(2), st.matches)
        thr = _hierarchy_threshold_px(st)
    elif key == "triangulation":
        rec = after.records[-1]
        est = after.structure
        cam, mask = est.camera, est.inlier_mask
        st = after.state
        px = st.residuals / match_scales(st.camera_for(1), st.camera_for(2), st.matches)
        thr = _hierarchy_threshold_px(st)
        lines.append(f"{rec['points']} points of {int(mask.sum())} inliers in front of both cameras (angular-optimal"
                     f" triangulation); median parallax {rec['median_parallax_deg']:.2f}°; the inliers are the "
                     f"hierarchy's")
    elif key in ("lens_choice", "influence", "bundle"):
        est = after.estimate
        if est is after.structure:       # it failed and kept the hierarchy's estimate
            return StepResult(**base, status="done", message="; ".join(new_warnings) or "no change",
                              warnings=tuple(new_warnings))
        rec = [r for r in after.records if r not in before.records]
        cam, mask = est.camera, est.inlier_mask
        thr = float(est.threshold_px)
        px = classification_px(after.state, cam, est.R, est.t)
        if key == "lens_choice":
            lr = rec[-1]
            numbers = {"bic": lr["bic"], "rms_px": lr["rms_px"], "sigma_px": lr["sigma_px"], "label": lr["label"],
                       "skipped": {k: str(v) for k, v in lr.get("skipped", {}).items()}}
            ranked = sorted(lr["bic"].items(), key=lambda kv: kv[1])
            lines.append(f"chosen: {lr['label']} — the lowest BIC = χ²/s² + k ln n, with s = {lr['sigma_px']:.3f} px the "
                         f"estimated noise: "
                         + ", ".join(f"{k} {v:.1f}" for k, v in ranked))
            lines.append(_formula(cam))
            lines.append(f"every candidate adjusted by maximum likelihood on the {lr['inliers']} triangulated inliers, "
                         f"then all matches re-classified at {thr:.2f} px" + (" (the choice made again on the new "
                                                                               "inliers)" if lr.get("rerun") else ""))
        elif key == "influence":
            own = next(r for r in rec if r["name"].startswith("influence"))
            numbers = {"influence_rejected": own["influence_rejected"], "limit_std": own["limit_std"]}
            lines.append(f"{own['influence_rejected']} matches dropped whose removal alone would move θ(r) by more "
                         f"than {own['limit_std']:g} standard errors (they lie within the noise of their epipolar "
                         f"curves, below the threshold, yet are not one scene point); the model adjusted again")
        else:
            summary = rec[-1]
            std = dict(summary.get("intrinsics_std", {}))
            lines.append(f"{summary['termination']} after {summary['iterations']} iterations; RMS "
                         f"{summary.get('rms_px', float('nan')):.3f} px (estimated noise "
                         f"{summary.get('sigma_px', float('nan')):.3f} px); all matches re-classified at {thr:.2f} px")
    elif key == "statistics":
        res = after.result
        cam, mask = res.camera, res.inlier_mask
        px, thr = classification_px(after.state, cam, res.R, res.t), _final_threshold_px(after)
        lines.append(f"{cam.model.name} ({res.family}): {int(mask.sum())} inliers of {len(mask)}, RMS reprojection "
                     f"{res.rms_reprojection_px:.3f} px, {res.rms_angular_deg:.4f}° on the sphere; median parallax "
                     f"{res.median_parallax_deg:.2f}°")
        numbers = {"rms_reprojection_px": res.rms_reprojection_px, "rms_angular_deg": res.rms_angular_deg}
        new_warnings = [with_image_names(w, names, first=1) for w in res.warnings]
    elif key == "guided":
        if after.guided is None:
            lines.append(f"guided matching found {after.guided_found} matches, not more than the first calibration's "
                         f"{len(after.first.inliers)} inliers: the first calibration stays")
        else:
            lines.append(f"{len(after.tentative.xy)} tentative matches; {after.guided_found} found again along the "
                         f"epipolar curves of the first calibration; {len(after.guided.xy)} kept by the sub-pixel "
                         f"refinement (kept fraction {after.kept_fraction:.2f})")
        numbers = {"tentative": len(after.tentative.xy), "guided": after.guided_found,
                   "refined": None if after.guided is None else len(after.guided.xy)}
    elif key == "second":
        res, first, second = after.result, after.first, after.second
        if second is None:
            lines.append("; ".join(with_image_names(w, names, first=1) for w in res.warnings if w not in first.warnings)
                         or "the second calibration failed")
        else:
            kept = res is not first
            lines.append(f"on the guided matches: {int(second.inlier_mask.sum())} inliers ({second.camera.model.name}), "
                         f"against {int(first.inlier_mask.sum())} of the first × kept fraction {after.kept_fraction:.2f}"
                         f": the {'second' if kept else 'first'} calibration is kept")
        cam, mask = res.camera, res.inlier_mask    # the kept calibration's flags, by its classification residual
        px, thr = classification_px(after.state, cam, res.R, res.t), _final_threshold_px(after)
    elif key == "noncentral":
        choice = after.noncentral
        r = choice.refined
        model = r.model
        nc = noncentral_options(options, after.result.family)
        lines.append(f"noncentral {model.mirror} mirror + {model.lens} lens: RMS reprojection {r.rms_reprojection_px:.3f}"
                     f" px per coordinate over {len(r.match_index)} inliers (central {choice.rms_px['central']:.3f} px)")
        lines.append(f"RMS transversal (eq. 25) {r.rms_transversal_mm:.3f} mm; rays miss a common viewpoint by "
                     f"{r.viewpoint_spread_mm:.3f} mm RMS (0 for a central camera)")
        lines.append(f"fixed: aspect, skew, lens roll, mirror {', '.join(f'{v:g}' for v in nc.mirror_mm)} mm; baseline "
                     f"{nc.baseline_m:g} m" + (f"; held at their prior: {', '.join(r.held)}" if r.held else ""))
        numbers = {"inliers": int(len(r.match_index)), "kept": choice.kept, "bic": dict(choice.bic),
                   "rms_px": dict(choice.rms_px)}
        if choice.kept == "central":      # the central camera stays; the rig's numbers are for comparison
            cam = after.result.camera
            lines.append(f"the central {cam.model.name} camera stays; the noncentral fit for comparison: "
                         + ", ".join(f"{n} = {r.param_dict[n]:.4g} ± {r.std[n]:.2g}" for n in r.std))
            return StepResult(**base, status="done", message="\n".join(lines), model=cam.model.name,
                              params=_params(cam), residuals_px=np.asarray(r.residuals_px, float),
                              theta_of_r=cam.theta_of_r_table(64), fov_deg=_fov_deg(cam),
                              numbers=_json_numbers(numbers))
        lines.append(f"the project uses the noncentral rig (saved with it, the central {after.result.camera.model.name} "
                     f"camera kept for comparison); the multi-view step, the line step and the exports model central "
                     f"cameras only, so they continue with the central camera, and the multi-view step replaces the "
                     f"calibration by its own central one")
        free = [n for n in model.param_names if n in r.std]
        return StepResult(**base, status="done", message="\n".join(lines), model=f"noncentral {model.mirror}",
                          params={n: float(r.param_dict[n]) for n in free}, std={k: float(v) for k, v in r.std.items()},
                          residuals_px=np.asarray(r.residuals_px, float), theta_of_r=np.asarray(r.theta_of_r, float),
                          numbers=_json_numbers(numbers))
    elif key == "multi_view":
        return _describe_multi_view(base, after)
    elif key == "lines":
        return _describe_lines(base, after)
    if cam is not None and prev_cam is not None and key not in ("view_field", "matching"):
        change = _model_change(prev_cam, cam)
        if change:
            lines.append(change)
    fov = None if cam is None else _fov_deg(cam)
    if cam is not None:
        lines.append(f"field of view {fov:.1f}°" if fov is not None else "field of view: unknown")
    return StepResult(
        **base, status="done", message="\n".join(lines), model="" if cam is None else cam.model.name,
        params={} if cam is None else _params(cam), std={k: float(v) for k, v in std.items()},
        inlier_mask=None if mask is None else np.asarray(mask, bool),
        residuals_px=None if px is None else np.asarray(px, float), threshold_px=None if thr is None else float(thr),
        theta_of_r=None if cam is None else cam.theta_of_r_table(64), fov_deg=fov, warnings=tuple(new_warnings),
        numbers=_json_numbers(numbers))


def _signed_zero_free(values, decimals: int) -> list[str]:
    """``values`` printed with ``decimals`` decimals, a value that rounds to zero printed "0.000" and not "-0.000"
    (a centre coordinate of -1e-5 read as a direction)."""
    rounded = np.round(np.asarray(values, dtype=float), decimals) + 0.0     # + 0.0 turns -0.0 into 0.0
    return [f"{v:.{decimals}f}" for v in rounded]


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


def _describe_multi_view(base: dict, after: TwoViewContext) -> StepResult:
    result, project = after.sequence
    names = image_names(project, result.n_images)   # (the project's indices without a project)
    cam = result.camera
    lines = [f"{result.n_images} views, {len(result.points3d)} points of {result.tracks.n_tracks} tracks, RMS "
             f"reprojection {result.rms_reprojection_px:.3f} px; the sequence is "
             + (f"closed (loop through {names[0]})" if result.closed else "open")]
    for name, label in (("pairwise", "chaining the pairs' own poses"), ("averaged", "chaining with the averaged "
                        "camera"), ("bundle", "after the global bundle adjustment")):
        if name in result.gaps:
            g = result.gaps[name]
            lines.append(f"loop gap {label}: {g.distance:.4f} baselines = {100 * g.relative:.2f} % of the path, "
                         f"{g.rotation_deg:.2f}°")
    initial = result.structure == "incremental"     # one pair autocalibrated, the other views registered to it
    for pair in result.pairs:
        tv = pair.two_view
        lines.append(("initial pair " if initial else "pair ") + f"{names[pair.i]}–{names[pair.j]}: "
                     + (f"{int(tv.inlier_mask.sum())} inliers of {len(pair.matches)}" if tv is not None
                        else f"failed ({pair.error})"))
    summary = result.averaged.summary()
    if initial:
        lines.append(f"the other {result.n_images - 2} views registered to it one by one (incremental structure)")
    if summary["pairs_used"] >= 2:       # one pair's "spread" of 0 read as pairs agreeing perfectly
        lines.append(f"spread of the parameters over the {summary['pairs_used']} pairs averaged: "
                     + ", ".join(f"{k} {v:.2g}" for k, v in summary["spread"].items()))
    for k, pose in enumerate(result.poses):
        lines.append(f"{names[k]}: camera centre ({', '.join(_signed_zero_free(pose.center, 3))})")
    lines.append(_formula(cam))
    fov = _fov_deg(cam)
    lines.append(f"field of view {fov:.1f}°" if fov is not None else "field of view: unknown")
    return StepResult(**base, status="done", message="\n".join(lines), model=cam.model.name, params=_params(cam),
                      residuals_px=_observation_residuals(result), theta_of_r=cam.theta_of_r_table(64), fov_deg=fov,
                      warnings=tuple(with_image_names(w, names) for w in result.warnings),
                      numbers={"observation_inliers": int(result.observation_inlier.sum()),
                               "observations": int(len(result.observation_inlier)),
                               **({"initial_image_i": int(result.pairs[0].i), "initial_image_j": int(result.pairs[0].j)}
                                  if initial and result.pairs else {})})


#: the joint adjustment's numbers the line step keeps (its record in RESULT.json's ``lines.joint``)
_JOINT_NUMBERS = ("kept", "points_rms_px_before", "points_rms_px_after", "theta_change_deg", "line_rms_px_before",
                  "line_rms_px_after")


def _describe_lines(base: dict, after: TwoViewContext) -> StepResult:
    """The line step: the count, the rejections and why, the joint adjustment with the points (kept or why not, the
    points' RMS before and after), the residual of each line (its histogram) and the angles between the 3D lines
    (:func:`core.pipeline.lines.multi_view_lines.line_angle_statistics`)."""
    updated, doc = after.lines
    info = doc["lines"]
    if "error" in info:
        return StepResult(**base, status="done", message=f"line stage failed: {info['error']}",
                          numbers={"lines3d": 0})
    n = int(doc["lines3d"])
    own = len(set(updated.lines.track_ids) - set(int(v) for v in info["track_ids"])) if n else 0
    lines = [f"{n} 3D line segments from {info['candidate_tracks']} line tracks, RMS {info['rms_px']:.3f} px over "
             f"the measured edge pixels (median per line {info['median_line_rms_px']:.3f} px), "
             f"{info['views_per_line']:.1f} views per line"]
    lines.append(f"arcs per image: {', '.join(str(v) for v in info['arcs_per_image'])}; "
                 f"{info['pair_matches']} pair matches")
    rejected = {k: v for k, v in info["rejected"].items() if v}
    lines.append("rejected: " + ("none" if not rejected else
                                 "; ".join(f"{v} ({k.replace('_', ' ')}: {REJECTION_TEXT[k]})"
                                           for k, v in rejected.items())))
    if own:
        lines.append(f"{own} line tracks of the project have no 3D segment (rejected, or seen in fewer than two posed views)")
    joint = info.get("joint", {})
    if joint.get("reason"):
        lines.append(f"joint adjustment with the points: {joint['reason']}")
    numbers = {"lines3d": n, "rms_px": info["rms_px"], "candidate_tracks": info["candidate_tracks"],
               **{f"rejected_{k}": v for k, v in info["rejected"].items()},
               **{f"joint_{k}": v for k, v in joint.items() if k in _JOINT_NUMBERS and v is not None}}
    segments = np.asarray(info["segments"], float).reshape(-1, 6)
    if n >= 2:
        angles = line_angle_statistics(segments[:, 3:] - segments[:, :3])
        par, perp = angles["median_parallel_deg"], angles["median_perpendicular_deg"]
        lines.append(f"angles between the 3D lines (pairs within {NEAR_ANGLE_DEG:g}°): "
                     f"{angles['near_parallel_pairs']} near-parallel pairs, "
                     + (f"median {par:.2f}° from 0°" if par is not None else "none")
                     + f"; {angles['near_perpendicular_pairs']} near-perpendicular pairs, "
                     + (f"median {perp:.2f}° from 90°" if perp is not None else "none"))
        numbers.update({k: v for k, v in angles.items() if v is not None})
    cam = updated.calibration             # the lens of the lines: the joint one where it was kept
    return StepResult(**base, status="done", message="\n".join(lines), model=cam.model.name, params=_params(cam),
                      theta_of_r=cam.theta_of_r_table(64), fov_deg=_fov_deg(cam),
                      residuals_px=np.asarray(info["line_rms_px"], float),
                      threshold_px=float(LineStageOptions().max_residual_px), numbers=_json_numbers(numbers))


def with_tracks(result: StepResult, pair: tuple[int, int], track_ids: np.ndarray | None,
                added: bool) -> StepResult:
    """``result`` of a step on ``pair`` with the track ids (N,) of its context's matches and whether the step found
    them itself. The ids name the rows of its inlier flags; a result without flags keeps them only when it has no
    rows of another kind either (a skipped step: the next step reads them on), not the noncentral step's residuals
    of its inliers nor the multi-view step's of its observations."""
    rows = result.inlier_mask is not None or result.residuals_px is None
    return replace(result, pair=tuple(pair), track_ids=track_ids if rows else None, added_tracks=bool(added))


def same_result(a: StepResult, b: StepResult) -> bool:
    """Two step results say the same (every field equal but the stale flag: the project keeps each result with its
    flag, :meth:`Walkthrough.results`)."""
    for f in fields(StepResult):
        if f.name == "stale":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x is y:
            continue
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


# ---- the walkthrough ---------------------------------------------------------------------------------------------
class Walkthrough:
    """The rows of one camera choice for one image pair, the one options object, outcomes and stale flags.

    ``status(k)`` is "done", "skipped", "failed" (it raised), "stale" (its inputs changed since it ran) or
    "not run"; ``verdict(k)`` the verdict of a step that ran ("good", "doubtful", "failed" or "").
    """

    def __init__(self, family: str = "fisheye", options: TwoViewOptions | None = None) -> None:
        if family not in CAMERAS:
            raise WalkthroughError(f"unknown camera family {family!r}; choose one of {', '.join(CAMERAS)}")
        self.family = family
        self.specs = walkthrough_rows(family)
        self.options = options or TwoViewOptions()
        self.outcomes: list[StepOutcome | None] = [None] * len(self.specs)
        self.stale = [False] * len(self.specs)
        self.input: PairInput | None = None
        self.from_images: bool | None = None      # the pair's matches are found in its images (set by set_input)
        self.sigma_given = options is not None
        # the input the stale flags were right for before the project last changed under them, with those flags
        # (and from_images, options): an undo or a switch back to it makes them right again (None once a step ran)
        self._synced: tuple[PairInput, list[bool], bool | None, TwoViewOptions] | None = None
        # the outcomes whose results an undo took from the project, by step key (a redo brings them back)
        self._undone: dict[str, StepOutcome] = {}

    def __len__(self) -> int:
        return len(self.specs)

    def index(self, key: str) -> int:
        for k, s in enumerate(self.specs):
            if s.key == key:
                return k
        raise WalkthroughError(f"the {self.family} walkthrough has no step {key!r}")

    def set_family(self, family: str) -> None:
        """Change the camera: the shared first steps keep their results, the others are cleared."""
        if family == self.family:
            return
        if family not in CAMERAS:
            raise WalkthroughError(f"unknown camera family {family!r}; choose one of {', '.join(CAMERAS)}")
        old = {s.key: (o, stl) for s, o, stl in zip(self.specs, self.outcomes, self.stale)}
        self._synced = None
        self._undone.clear()
        self.family, self.specs = family, walkthrough_rows(family)
        self.outcomes, self.stale = [None] * len(self.specs), [False] * len(self.specs)
        for k, s in enumerate(self.specs):
            if s.key not in ("view_field", "matching", "zero", "linear") or old.get(s.key, (None,))[0] is None:
                break
            self.outcomes[k], self.stale[k] = old[s.key]
            if self.outcomes[k].context is not None:   # the camera asked for travels with the context
                self.outcomes[k] = replace(self.outcomes[k], context=self.outcomes[k].context.evolve(camera=family))

    def status(self, k: int) -> str:
        out = self.outcomes[k]
        if out is None:
            return "not run"
        if self.stale[k]:
            return "stale"
        return out.result.status if out.result.status in ("skipped", "failed") else "done"

    def verdict(self, k: int) -> str:
        """The verdict of step k ("good", "doubtful", "failed"; "" when it has none or did not run)."""
        out = self.outcomes[k]
        return "" if out is None else out.result.verdict

    def images_failure_before(self, k: int) -> int | None:
        """The first pair row before row ``k`` (not stale) whose verdict failed on the pair's images
        (:data:`core.pipeline.verdict.IMAGES_FAILURE`: the camera did not move, only rotated, turned about its axis); None when
        there is none or row ``k`` is about the whole project (:data:`PROJECT_ROWS`, judged on its own)."""
        if self.specs[k].key in PROJECT_ROWS:
            return None
        for m in range(k):
            out = self.outcomes[m]
            if out is not None and not self.stale[m] and images_failure_reason(out.result) is not None:
                return m
        return None

    def fresh(self, k: int) -> bool:
        """Step k ran on the current inputs without raising and its context is at hand (not only its saved
        result)."""
        out = self.outcomes[k]
        return out is not None and not self.stale[k] and out.context is not None and out.result.status != "failed"

    def unavailable(self, k: int) -> str | None:
        """Why step k cannot run for this project (None when it can)."""
        key = self.specs[k].key
        if key == "multi_view":
            n = 0 if self.input is None else self.input.n_images
            if n < MIN_VIEWS:
                return f"The multi-view step needs at least {MIN_VIEWS} images; this project has {n}."
        if key in ("guided", "second") and self.input is not None and not self.from_images:
            return ("The pair's matches are the project's own (drawn by hand or added by the Pair tab's "
                    "Auto-match), and this step would replace them: once calibrated, the Pair tab's Guided button "
                    "matches again along the epipolar curves and keeps them; or delete the pair's matches, and the "
                    "walkthrough's Matching step finds its own.")
        if key == "noncentral" and self.family == "fisheye":
            return ("The noncentral refinement models a lens looking at a mirror: it applies to catadioptric "
                    "cameras (paracatadioptric, hyperbolic) only, not to a fisheye camera.")
        return None

    def runnable(self) -> list[int]:
        return [k for k in range(len(self)) if self.unavailable(k) is None]

    def first_needed(self) -> int:
        """The first runnable step that is not fresh (len(self) when all are)."""
        for k in self.runnable():
            if not self.fresh(k):
                return k
        return len(self)

    def plan_to(self, k: int) -> list[int]:
        """The runnable steps to run for step k: the first not fresh up to k."""
        first = self.first_needed()
        return [m for m in self.runnable() if min(first, k) <= m <= k]

    def invalidate_from(self, k: int) -> None:
        for m in range(max(k, 0), len(self)):
            if self.outcomes[m] is not None:
                self.stale[m] = True

    def option_values(self, k: int) -> dict:
        return option_values(self.options, self.specs[k], self.family)

    def set_options(self, options: TwoViewOptions) -> None:
        """New options: every step from the first one that reads a changed option becomes stale."""
        if options == self.options:
            return
        self.sigma_given = self.sigma_given or options.sigma_px != self.options.sigma_px
        changed = {f.name for f in fields(TwoViewOptions) if getattr(options, f.name) != getattr(self.options, f.name)}
        for name in list(changed):
            a, b = getattr(options, name), getattr(self.options, name)
            if is_dataclass(a) and is_dataclass(b) and type(a) is type(b):
                changed |= {f"{name}.{f.name}" for f in fields(a) if getattr(a, f.name) != getattr(b, f.name)}
        self.options = options
        self._synced = None
        for k, s in enumerate(self.specs):
            if any(o in changed for o in s.options):
                self.invalidate_from(k)
                return

    def set_option_values(self, k: int, values: dict) -> None:
        self.set_options(with_option_values(self.options, values, self.family))

    def set_input(self, inp: PairInput) -> None:
        """New project data: a changed view field invalidates from the first step, changed matches from the
        matching step, other images from the multi-view step. Back on the input of the last run (an undo, the
        pair shown again), the steps are as fresh as they were then."""
        old, self.input = self.input, inp
        if self._synced is not None and inp.same_as(self._synced[0]):
            _, stale, self.from_images, self.options = self._synced
            self.stale, self._synced = list(stale), None
            return
        synced = (old, list(self.stale), self.from_images, self.options)
        if self.from_images is None or (old is not None and old.pair != inp.pair) or \
                all(out is None for out in self.outcomes):
            # a pair without matches of its own is matched in its images (then with that default pixel noise);
            # decided again until a step ran: matches added before (Auto-match) are the pair's own, not matched twice
            self.from_images = len(inp.matches) < MIN_MATCHES
            if not self.sigma_given:
                self.options = replace(self.options, sigma_px=default_sigma_px(self.from_images))
        if old is None or inp.same_as(old):
            return
        if old.pair != inp.pair or old.view_fields != inp.view_fields or old.fov_deg != inp.fov_deg:
            first = 0
        elif np.array_equal(old.track_ids, inp.track_ids) and np.array_equal(old.matches, inp.matches):
            first = self.index("multi_view") if "multi_view" in [s.key for s in self.specs] else len(self)
        elif not self._own_matches(old, inp):
            first = self.index("matching")
        else:
            return
        if self._synced is None:
            self._synced = synced
        self.invalidate_from(first)

    def _own_matches(self, old: PairInput, inp: PairInput) -> bool:
        """The change is the walkthrough's own: the matches it found and added (the context holds them)."""
        k = self.index("matching")
        out = self.outcomes[k]
        return (out is not None and out.new_matches and len(old.matches) < MIN_MATCHES
                and out.context is not None and len(inp.matches) >= len(out.context.matches))

    def job(self, k: int) -> Callable:
        """``fn(reporter=...) -> StepOutcome`` of step k over the current input and the context before it."""
        if self.input is None:
            raise WalkthroughError("there is no image pair to calibrate")
        reason = self.unavailable(k)
        if reason is not None:
            raise WalkthroughError(reason)
        missing = [self.specs[m].title for m in self.runnable() if m < k and not self.fresh(m)]
        if missing:
            raise WalkthroughError(f"run the earlier steps first: {', '.join(missing)}")
        before = [self.outcomes[m] for m in self.runnable() if m < k]
        prev = before[-1] if before else None
        inp, step, options, family, from_images = self.input, self.specs[k], self.options, self.family, \
            bool(self.from_images)
        prev_ctx = None if prev is None else prev.context
        prev_ids = None if prev is None else prev.track_ids

        def run(*, reporter: Reporter) -> StepOutcome:
            reporter.check_cancelled()
            ctx = start_context(inp, family, from_images) if prev_ctx is None else prev_ctx
            if step.key == "matching":     # the project's current matches of the pair (or none: match the images)
                ctx = ctx.evolve(matches=None if from_images else inp.matches, scores=None, features=None,
                                 tentative=None)
            if step.key in ("multi_view", "lines"):   # the project as it is now (the lines drawn by hand too)
                ctx = ctx.evolve(project=inp.project)
            t0 = time.perf_counter()
            lens = None
            if step.key == "view_field" and ctx.view_field1 is None:   # the lens's view field, as the CLI's
                lens = detect_over_lens(inp, SubReporter(reporter, 0.0, 0.95))
                if lens is not None:
                    ctx = ctx.evolve(view_field1=lens.of(inp.pair[0]), view_field2=lens.of(inp.pair[1]),
                                     input_warnings=ctx.input_warnings + lens.warnings)
            try:
                after, why = run_step(step, ctx, options, reporter)
            except EstimationError as exc:      # a failed step, shown as such (the plan stops there)
                failed = failed_result(step, str(exc), time.perf_counter() - t0, options, inp.names, inp.project)
                return StepOutcome(replace(failed, pair=inp.pair), ctx)
            seconds = time.perf_counter() - t0
            reporter.check_cancelled()
            result = describe(step, ctx, after, why, seconds, options, inp.names, lens)
            ids = prev_ids
            new = False
            if step.key == "matching":
                own = ctx.matches is not None
                ids, new = (inp.track_ids, False) if own else (None, True)
            if step.key == "second" and after.result is not after.first:
                ids, new = None, True      # the kept calibration is of the guided matches: new tracks
            project = None
            if step.key == "multi_view" and after.sequence is not None:
                project = after.sequence[1]
            elif step.key == "lines" and after.lines is not None:
                project = after.lines[0]
            structure = pair_structure(after, step.key)
            colors = None if structure is None else pair_point_colors(inp.paths, structure[4][structure[3]])
            return StepOutcome(with_tracks(result, inp.pair, ids, new), after, project, colors, lens)

        run.__name__ = step.title
        return run

    def accept(self, k: int, outcome: StepOutcome) -> None:
        """Store the outcome of step k; every later step that ran becomes stale."""
        self.outcomes[k] = outcome
        self.stale[k] = False
        self._synced = None
        self._undone.clear()        # a new result: the undo stack's redo steps are gone
        self.invalidate_from(k + 1)

    def run_snapshot(self) -> tuple:
        """What a run starts from (its input, options and stale flags), for :meth:`keep_after_stop`."""
        return self.input, self.options, list(self.stale)

    def keep_after_stop(self, snapshot: tuple, ran) -> None:
        """A run stopped before its end (cancelled, superseded): the steps it did not run again are as stale as
        before it, when the input and options are still those it started from. Its accepted steps ran again on
        the same input (a reopened project's steps, whose contexts are not saved), so the later results still
        describe the project; without this they all read "stale" after a cancel and were saved so."""
        inp, options, stale = snapshot
        if inp is None or self.input is None or not self.input.same_as(inp) or self.options != options:
            return
        for m in range(len(self.stale)):
            if m not in ran:
                self.stale[m] = stale[m]

    def latest(self) -> StepOutcome | None:
        """The outcome of the last fresh step with a camera."""
        for k in range(len(self) - 1, -1, -1):
            if self.fresh(k) and self.outcomes[k].camera is not None:
                return self.outcomes[k]
        return None

    def latest_state(self) -> TwoViewState | None:
        out = self.latest()
        return None if out is None else out.state

    def results(self) -> tuple[StepResult, ...]:
        """The step results to keep in the project (with their stale flags)."""
        return tuple(replace(o.result, stale=bool(s)) for o, s in zip(self.outcomes, self.stale) if o is not None)

    def follow_results(self, project: Project) -> list[int]:
        """Follow the step results the project holds after an edit that was not a step's (an undo, a redo): a step
        whose result the project no longer holds is not run (its outcome is kept aside, so a redo brings it back
        with its context), a step whose result it holds anew shows it. Only for the project's results of this
        camera choice (another camera's results are not these rows'). Returns the steps that were undone."""
        if project is None or (project.walkthrough and project.walkthrough_camera != self.family):
            return []
        by_key = {r.key: r for r in project.walkthrough}
        undone = []
        for k, s in enumerate(self.specs):
            saved, out = by_key.get(s.key), self.outcomes[k]
            if out is not None and saved is not None and same_result(out.result, saved):
                continue
            if out is not None:
                self._undone[s.key] = out
            if saved is None:
                if out is not None:
                    undone.append(k)
                self.outcomes[k], self.stale[k] = None, False
                continue
            aside = self._undone.pop(s.key, None)
            self.outcomes[k] = aside if aside is not None and same_result(aside.result, saved) else \
                StepOutcome(replace(saved, stale=False))
            self.stale[k] = bool(saved.stale)
        if undone:
            self._synced = None
        return undone

    def was_undone(self, k: int) -> bool:
        """Step k ran, and its result was undone (the project no longer holds it)."""
        return self.outcomes[k] is None and self.specs[k].key in self._undone

    def restore(self, project: Project) -> None:
        """Show the step results saved with ``project`` (run by this camera choice): the steps say what they said;
        running a later step runs them again first (their contexts are not saved), from the images when the saved
        matching step found its matches there (the project's tracks are then its own output, not given matches)."""
        if not project.walkthrough or project.walkthrough_camera != self.family:
            return
        by_key = {r.key: r for r in project.walkthrough}
        if "matching" in by_key:     # matched in the images: a rerun matches them again, as the command line
            self.from_images = by_key["matching"].added_tracks
        sigmas = [r.options["sigma_px"] for r in project.walkthrough if "sigma_px" in r.options]
        if sigmas:        # the saved noise, as the steps ran with it
            self.options = replace(self.options, sigma_px=float(sigmas[-1]))
            self.sigma_given = True
        for k, s in enumerate(self.specs):
            r = by_key.get(s.key)
            if r is not None:
                self.outcomes[k] = StepOutcome(replace(r, stale=False))
                self.stale[k] = bool(r.stale)


# ---- applying a result to the project ------------------------------------------------------------------------------
def two_view_reconstruction(n_images: int, i: int, j: int, R: np.ndarray, t: np.ndarray, points3d: np.ndarray,
                            track_ids: np.ndarray) -> Reconstruction:
    """The reconstruction of a pair: image i at the origin, image j at cam2_from_cam1 (R, t), the points (P, 3)
    of the tracks ``track_ids`` (P,)."""
    cams_from_world = [Rigid3.identity()] * n_images
    cams_from_world[j] = Rigid3(R, t)
    valid = np.zeros(n_images, bool)
    valid[[i, j]] = True
    return Reconstruction(cams_from_world=tuple(cams_from_world), pose_valid=valid,
                          points3d=np.asarray(points3d, float),
                          point_colors=np.full((len(points3d), 3), 200, np.uint8),
                          point_track_ids=np.asarray(track_ids, np.int64))


def apply_outcome(project: Project, inp: PairInput, outcome: StepOutcome,
                  results: tuple[StepResult, ...] = (), camera: str = "") -> tuple[Project, str]:
    """The project after a step: its step results (``results``, of the walkthrough of ``camera``) and one more log
    record; after an estimation step the calibration, the inlier flags of the pair's tracks in both images (the
    flags the step set, the step named by the project's ``inlier_step``) and, with 3D points, the two-view
    reconstruction; after the View field row's detection over the lens (``outcome.lens``) the view field of each of
    the lens's images that had none. Returns (project, what changed: "reconstruction", "points", "view_field", "all"
    (multi-view) or "log")."""
    r = outcome.result
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    log = project.log + (StepRecord(f"walkthrough: {r.title}", r.model, int(0 if r.inlier_mask is None
                                                                           else r.inlier_mask.sum()),
                                    float(r.seconds), r.message.split("\n")[0], stamp, dict(r.params)),)
    if outcome.project is not None:      # the noncentral rig stays only with the calibration it was compared with
        kept = project.noncentral if _same_camera(outcome.project.calibration, project.calibration) else None
        return replace(outcome.project, log=log, walkthrough=results, walkthrough_camera=camera,
                       noncentral=kept), "all"
    # the flags stay those of the step that set them while its result is kept (not when this run replaces it)
    flagged = project.inlier_step if project.inlier_step != r.key and project.inlier_step in {
        x.key for x in results} else ""
    new = replace(project, log=log, walkthrough=results, walkthrough_camera=camera, inlier_step=flagged)
    lens = outcome.lens
    if lens is not None and lens.detected and r.status == "done":
        from app.edits import with_lens_view_fields   # the lens's view field, for each of its images without one

        return with_lens_view_fields(new, list(lens.detected), [lens.of(k) for k in lens.detected]), "view_field"
    ctx = outcome.context
    cam = outcome.camera
    if r.key == "noncentral":            # which model the project uses: the comparison's choice, or the central
        choice = ctx.noncentral if ctx is not None and r.status == "done" else None
        return replace(new, noncentral=None if choice is None else choice.calibration(pair=inp.pair)), "log"
    if ctx is None or cam is None or r.status in ("skipped", "failed") or r.inlier_mask is None:
        return new, "log"
    i, j = inp.pair
    pts = project.points
    inlier = np.ones(len(pts), bool) if project.point_inlier is None else project.point_inlier.copy()
    ids = outcome.track_ids
    mapped = ids is not None and len(ids) == len(r.inlier_mask)
    if mapped:
        order = np.argsort(ids)
        sorted_ids = ids[order]
        track, image = pts.track_column, pts.image_column
        in_pair = np.isin(image, [i, j])
        pos = np.minimum(np.searchsorted(sorted_ids, track), len(ids) - 1)
        hit = in_pair & (sorted_ids[pos] == track)
        inlier[hit] = r.inlier_mask[order[pos[hit]]]
    images = list(project.images)
    images[i] = replace(images[i], view_field=ctx.view_field1)
    images[j] = replace(images[j], view_field=ctx.view_field2)
    new = replace(new, calibration=cam, point_inlier=inlier, images=tuple(images),
                  inlier_step=r.key if mapped else "",
                  noncentral=project.noncentral if _same_camera(cam, project.calibration) else None)
    structure = pair_structure(ctx, r.key)
    if ids is None or structure is None:
        return new, "points"
    R, t, points, idx, _ = structure
    rec = two_view_reconstruction(len(project.images), i, j, np.asarray(R), np.asarray(t), points, ids[idx])
    if outcome.point_colors is not None and len(outcome.point_colors) == len(points):
        rec = replace(rec, point_colors=outcome.point_colors)
    return replace(new, reconstruction=rec), "reconstruction"


def calibration_failure(project: Project | None) -> str | None:
    """Why the project's calibration is not one, by the walkthrough's current results: the Multi-view row's
    failed verdict (its first reason), or, without a current Multi-view result, the first pair row's failure on the
    images (:data:`core.pipeline.verdict.IMAGES_FAILURE`: a static camera, a pure rotation), which no later row of the pair undoes;
    None when neither (a good Multi-view result made the calibration from other pairs)."""
    if project is None:
        return None
    current = [r for r in project.walkthrough if r.status == "done" and not r.stale]
    for r in current:
        if r.key == "multi_view":
            return f"{r.title} row: {r.verdict_reasons[0]}" if r.verdict == "failed" and r.verdict_reasons else None
    for r in current:
        reason = images_failure_reason(r)
        if reason is not None:
            return f"{r.title} row: {reason}"
    return None


def multi_view_initial_pair(project: Project | None) -> tuple[int, int] | None:
    """The image pair (i, j) the project's 3D model started from: the initial pair of the walkthrough's Multi-view
    row (its incremental structure), while that row's result is current and the reconstruction is its own (every
    view posed by it, more than a pair); None otherwise."""
    if project is None or project.reconstruction is None or int(np.sum(project.reconstruction.pose_valid)) <= 2:
        return None
    for r in project.walkthrough:
        if r.key == "multi_view" and r.status == "done" and not r.stale and "initial_image_i" in r.numbers:
            return int(r.numbers["initial_image_i"]), int(r.numbers["initial_image_j"])
    return None


def _same_camera(a: Camera | None, b: Camera | None) -> bool:
    """Whether two calibrations are the same camera (model, parameters and view field)."""
    if a is None or b is None:
        return a is b
    return (a.model.name == b.model.name and a.view_field == b.view_field
            and np.array_equal(a.full_params, b.full_params))


def pair_structure(ctx: TwoViewContext, key: str):
    """The pair's 3D structure after step ``key``: (R, t, points3d (K, 3), point_match_index (K,), matches
    (N, 4) px), from the final result after the steps that make it, else from the estimate; None without
    points."""
    if ctx is None:
        return None
    est = ctx.estimate if ctx.result is None or key not in ("second", "statistics", "guided") else None
    res = ctx.result if est is None else None
    if res is not None:
        return res.R, res.t, res.points3d, res.point_match_index, res.matches
    if est is None or ctx.matches is None:
        return None
    return est.R, est.t, est.points3d, est.point_match_index, ctx.matches


def pair_point_colors(paths, matches: np.ndarray) -> np.ndarray | None:
    """RGB (K, 3) uint8 of the points of ``matches`` (K, 4) [xi, yi, xj, yj] px: the mean of the bilinear image
    colours at both observations (:func:`core.io.export.sample_colors`, as the exports colour a track), or of the
    one image that can be read; None when neither can (the points keep their neutral grey)."""
    from core.io.export import sample_colors
    from core.io.images import read_image_or_none

    total = np.zeros((len(matches), 3))
    count = np.zeros(len(matches))
    for k, path in enumerate(paths):
        img = None if path is None else read_image_or_none(path)
        if img is None:
            continue
        rgb, inside = sample_colors(img, np.asarray(matches, float)[:, 2 * k:2 * k + 2])
        total[inside] += rgb[inside]
        count[inside] += 1
    if not count.any():
        return None
    colors = np.full((len(matches), 3), 200.0)
    seen = count > 0
    colors[seen] = total[seen] / count[seen, None]
    return np.clip(np.round(colors), 0, 255).astype(np.uint8)

"""The view field of one lens from all its images together (Mičušík–Pajdla §3.2, Fig. 6b).

The image circle of a lens is fixed while the scene moves through it, so per-pixel statistics over the lens's
images show the lit area better than any one image: where one image has dark content meeting the dark rim, or
a low-contrast floor running up to it, another image has bright content there. Two envelopes are formed over
the images (each scaled to its own 99.5th percentile of grey, so exposure changes do not matter):

* the brightness envelope: per pixel the ``percentile``-th percentile of the grey levels (a high percentile, not
  the maximum, so one flare or one noisy sample does not lift the surround);
* the edge frequency: per pixel the fraction of the images with a gradient above that image's noise level.

The boundary is detected on the brightness envelope by :func:`core.viewfield.detect.detect_view_field` (its
radial edges, RANSAC and full-resolution refinement; only edge points away from the frame border are used, so a
clipped circle is fitted to its visible arcs alone). That ellipse, the median of the per-image fits and the most
confident of them are starts: about each, every image's own sub-pixel boundary edges are located, pooled and fitted robustly, and the
fit with the most support in the images wins. Each image's own detection is then compared with the joint
ellipse: a fit farther from it than the two fits' uncertainties allow is flagged by name and never used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, SubReporter
from core.viewfield.detect import (LOW_CONFIDENCE, DetectionResult, DetectOptions, _check_image, _coverage,
                                   _refine_full, _sample, _to_grey, _trimmed_fit, detect_view_field)
from core.viewfield.fit import ellipse_distances, fit_circle, fit_ellipse
from core.viewfield.precalibration import ViewField, shared_view_fields

#: systematic uncertainty of a detected boundary, as a fraction of r_max, added to the fits' statistical one:
#: on the shared real images one lens's per-image centres scatter by up to 2 % of r_max (ocamcalib_fisheye2:
#: 5.6 px on r = 286 px, a soft 10-15 px rim, docs/viewfield/README.md)
SYSTEMATIC_FRACTION = 0.01
#: a per-image fit disagrees with the joint one beyond this many standard deviations (chi-square, 2 degrees
#: of freedom, 99.9 %: sqrt(13.8))
DISAGREEMENT_SIGMAS = 3.7
#: the joint view field is uncertain when at least this fraction of the confident per-image fits disagree
CONFLICT_FRACTION = 0.5


@dataclass(frozen=True)
class ImageAgreement:
    """How one image's own detection compares with the joint view field.

    name: the image's name (as given, else "image k"); detection: its own DetectionResult, None when the
    detection failed (``message`` says why); centre_offset_px: distance of its centre from the joint one;
    radius_offset_px: its r_max minus the joint one; sigmas: the larger of both offsets in units of their
    combined uncertainty; agrees: sigmas <= DISAGREEMENT_SIGMAS (False when there is no fit); joint_support: the
    fraction of the image's visible boundary profiles that gave an inlier edge of the joint fit (NaN: not measured).
    """

    name: str
    detection: DetectionResult | None
    centre_offset_px: float
    radius_offset_px: float
    sigmas: float
    agrees: bool
    message: str = ""
    joint_support: float = math.nan


@dataclass(frozen=True)
class JointDetection:
    """The view field of one lens from its N images.

    view_field: the joint ellipse (pixels); confidence in [0, 1]: the median over the images of the fraction of
    their visible boundary profiles with an inlier edge x min(1, coverage / 0.5) x min(1, 1 px / RMS), as for
    one image (:class:`core.viewfield.detect.DetectionResult`); detection: the pooled fit as a DetectionResult;
    per_image: one ImageAgreement per image, in the order given; envelope (H, W) float32 in [0, 1]: the
    brightness envelope; edge_frequency (H, W) float32 in [0, 1]; warnings: the flagged images (one warning
    naming them) and, when the view field is uncertain, one warning saying so and why; uncertain: True when the
    latter was issued; centre_sigma_px: the pooled fit's statistical standard deviations (x, y) of the centre
    (:func:`fit_uncertainty`); inner_boundaries: candidate ellipses left out because they are brighter outside
    than inside (a mirror's camera reflection, :func:`_polarity`).
    """

    view_field: ViewField
    confidence: float
    detection: DetectionResult
    per_image: tuple[ImageAgreement, ...]
    envelope: np.ndarray
    edge_frequency: np.ndarray
    warnings: tuple[str, ...] = ()
    uncertain: bool = False
    centre_sigma_px: tuple[float, float] = field(default=(math.nan, math.nan))
    inner_boundaries: tuple[ViewField, ...] = ()


def _grey_scaled(image) -> np.ndarray:
    """An image (H, W[, 3]) as grey float32 divided by its 99.5th percentile (exposure-free)."""
    grey = _to_grey(_check_image(image))
    hi = float(np.percentile(grey[::4, ::4], 99.5))
    return grey / hi if hi > 0 else grey


def lens_envelopes(images, percentile: float = 90.0, reporter=NULL_REPORTER) -> tuple[np.ndarray, np.ndarray]:
    """The brightness envelope and the edge frequency of N images (H, W[, 3]) of one lens.

    Returns two (H, W) float32 arrays in [0, 1]: the ``percentile``-th percentile over the images of their grey
    levels (each divided by its 99.5th percentile), and the fraction of the images whose gradient magnitude (of
    the image smoothed with sigma 1.2 px) exceeds 4 noise levels (1.4826 x its median). Raises InputError for
    fewer than one image, images of different sizes or an unusable image.
    """
    images = list(images)
    if not images:
        raise InputError("a joint view-field detection needs at least one image")
    if not (isinstance(percentile, (int, float)) and 50.0 <= percentile <= 100.0):
        raise InputError(f"percentile must lie in [50, 100], got {percentile!r}")
    size = np.asarray(images[0]).shape[:2]
    for k, img in enumerate(images):
        if np.asarray(img).shape[:2] != size:
            raise InputError(f"the images of one lens must have one size: image {k} is "
                             f"{np.asarray(img).shape[1]} x {np.asarray(img).shape[0]} px, image 0 "
                             f"{size[1]} x {size[0]} px")
    h, w = size
    greys = np.empty((len(images), h, w), np.float32)
    edges = np.zeros((h, w), np.float32)
    for k, img in enumerate(images):
        reporter.check_cancelled()
        reporter.update(k / len(images), f"view field: envelope of image {k + 1} of {len(images)}")
        g = _grey_scaled(img)
        greys[k] = g
        blur = cv2.GaussianBlur(g, (0, 0), 1.2)
        mag = np.hypot(cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)) / 8
        edges += mag > 4.0 * 1.4826 * float(np.median(mag)) + 1e-6
    envelope = np.empty((h, w), np.float32)
    rows = max(1, (1 << 22) // max(1, len(images) * w))  # bounded temporary memory
    for r0 in range(0, h, rows):
        envelope[r0:r0 + rows] = np.percentile(greys[:, r0:r0 + rows], percentile, axis=0)
    return np.clip(envelope, 0.0, 1.0), edges / len(images)


def fit_uncertainty(view_field: ViewField, points: np.ndarray, rms_px: float) -> np.ndarray:
    """Standard deviations (3,) of (cx, cy, r_max) of a circle through boundary points (N, 2) with residual RMS
    ``rms_px``: the Gauss-Newton covariance rms² (JᵀJ)⁻¹ of the orthogonal distances, J rows
    (-cos t, -sin t, -1). A boundary visible only left and right has a large sigma in y. Pixels."""
    p = np.asarray(points, float)
    d = p - np.asarray(view_field.center)
    n = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    J = np.concatenate([-d / n, -np.ones((len(p), 1))], axis=1)
    try:
        cov = max(rms_px, 1e-3) ** 2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(3, np.inf)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _polarity(envelope: np.ndarray, vf: ViewField, margin: float) -> int:
    """The sign of the boundary in the envelope: -1 when it is darker outside on at least 3/4 of the visible
    boundary, +1 when brighter outside there, else 0 (mixed, e.g. a mirror edge against a wall)."""
    h, w = envelope.shape
    t = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    unit = np.stack([np.cos(t), np.sin(t)], axis=1)
    step = max(3.0, 0.01 * vf.r_max)
    inner = vf.from_precalibrated((vf.r_max - step) * unit)
    outer = vf.from_precalibrated((vf.r_max + step) * unit)
    ok = np.all([(p[:, 0] >= margin) & (p[:, 0] <= w - 1 - margin) & (p[:, 1] >= margin) & (p[:, 1] <= h - 1 - margin)
                 for p in (inner, outer)], axis=0)
    if ok.sum() < 8:
        return 0
    darker_out = np.mean(_sample(envelope, inner[ok, 0], inner[ok, 1]) > _sample(envelope, outer[ok, 0], outer[ok, 1]))
    return -1 if darker_out >= 0.75 else (1 if darker_out <= 0.25 else 0)


#: a grey level within this fraction of the image's clipping level counts as clipped
CLIP_FRACTION = 0.98
#: an image is clipped when at least this fraction of its pixels lie at its clipping level
CLIPPED_AREA = 0.002
#: angular bins (of the refinement's rays) within which a clipped edge is replaced by unclipped ones
CLIP_BIN_DEG = 5.0
#: reweighting rounds of the pooled fit, and the floor of an image's edge variance (px²: 0.3 px RMS, the
#: sharpest rims of the shared real images, so one image cannot outweigh all others)
PRECISION_ITERATIONS = 3
MIN_EDGE_VARIANCE_PX2 = 0.1


def _clipped_inside(grey: np.ndarray, vf: ViewField, pts: np.ndarray, depth_px: float) -> np.ndarray:
    """(N,) True where the grey image (H, W) reaches its clipping level (its maximum, when at least
    CLIPPED_AREA of the pixels lie within CLIP_FRACTION of it) within ``depth_px`` inside the boundary points
    (N, 2): there the blurred boundary ramp is cut off at the top, and its located edge lies outside the
    boundary (on the shared fisheye2 images by 2.5 px more than the unclipped edges)."""
    top = float(grey.max())
    level = CLIP_FRACTION * top
    if top <= 0 or np.count_nonzero(grey >= level) < CLIPPED_AREA * grey.size:
        return np.zeros(len(pts), bool)
    d = pts - np.asarray(vf.center)
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    depths = np.arange(1.0, depth_px + 0.5, 1.0)
    inner = np.max([_sample(grey, *(pts - u * s).T) for s in depths], axis=0)
    return inner >= level


def _image_edges(image, vf: ViewField, sign: int, options: DetectOptions):
    """One image's part of :func:`_pooled_fit`, an executor task carrying that image alone: its sub-pixel
    boundary edges across ``vf`` (:func:`core.viewfield.detect._refine_full`) -> (usable points (M, 2), their
    ray indices (M,), their clipped-inside flags (M,), :func:`_clipped_inside`, the number of its visible
    profiles, at least 1), or None when the image shows no boundary about ``vf`` (EstimationError, InputError)."""
    try:
        img = _check_image(image)
        h, w = img.shape[:2]
        scale = min(1.0, options.coarse_max_side / max(h, w))
        p, ok, n_visible = _refine_full(img, vf, sign, scale, options)
        clipped = _clipped_inside(_to_grey(img), vf, p[ok], 2.5 / scale + 4.0 + 3 * options.edge_sigma_px)
    except (EstimationError, InputError):
        return None
    return p[ok], np.flatnonzero(ok), clipped, max(n_visible, 1)


def _pooled_fit(edges, vf: ViewField, size: tuple[int, int], options: DetectOptions, messages: list[str]
                ) -> tuple[ViewField, np.ndarray, np.ndarray, float]:
    """The joint ellipse refined on the images themselves: each image's sub-pixel boundary edges across ``vf``
    (``edges``: per image the result of :func:`_image_edges`, the full-resolution profiles of
    :func:`core.viewfield.detect.detect_view_field`; ``size``: the images' (H, W)), pooled, and one robust fit
    to all of them -> (view field, inlier points (M, 2), the fraction of each image's visible profiles that gave
    an inlier (N,), RMS px). Edges whose inside is clipped (:func:`_clipped_inside`) are left out where another
    image shows the same arc (within CLIP_BIN_DEG) unclipped."""
    h, w = size
    n_rays = options.n_refine_rays
    pts = np.concatenate([e[0] for e in edges])
    owner = np.concatenate([np.full(len(e[0]), k) for k, e in enumerate(edges)])
    ray, clipped = (np.concatenate([e[i] for e in edges]) for i in (1, 2))
    visible = [e[3] for e in edges]
    bins = (ray * (360.0 / n_rays) // CLIP_BIN_DEG).astype(int)
    unclipped_bins = np.unique(bins[~clipped])
    use = ~(clipped & np.isin(bins, unclipped_bins))
    pts, owner = pts[use], owner[use]
    if len(pts) < 6:
        raise EstimationError(f"the images show only {len(pts)} boundary edge points near the joint view field")
    fitted, keep = _trimmed_fit(pts, options.shape, _coverage(vf, w, h, options.border_margin_px), messages,
                                options.seed)
    # each image's edges weighted by their precision about the pooled fit: an image whose rim is hidden by
    # dark content, flare or scene edges scatters more and counts less (weights 1 / its mean squared distance)
    kind = fit_circle if fitted.semi_axes[0] == fitted.semi_axes[1] else fit_ellipse
    for _ in range(PRECISION_ITERATIONS):
        d2 = ellipse_distances(fitted, pts[keep]) ** 2
        counts = np.maximum(np.bincount(owner[keep], minlength=len(edges)), 1)
        variance = np.bincount(owner[keep], weights=d2, minlength=len(edges)) / counts
        weights = 1.0 / np.maximum(variance, MIN_EDGE_VARIANCE_PX2)
        fitted = kind(pts[keep], weights=weights[owner[keep]], max_relative_rms=None)
    support = np.bincount(owner[keep], minlength=len(edges)) / np.asarray(visible, float)
    rms = float(np.sqrt(np.mean(ellipse_distances(fitted, pts[keep]) ** 2)))
    return fitted, pts[keep], np.minimum(support, 1.0), rms


def _pooled_attempt(edges, vf: ViewField, size: tuple[int, int], options: DetectOptions, messages: list[str]):
    """:func:`_pooled_fit` about one start on the images' ``edges`` (:func:`_image_edges`) -> (its result, or
    None when one image's edges failed (None) or the pooled edges show no boundary about it (EstimationError,
    InputError), ``messages`` with the fit's added)."""
    if any(e is None for e in edges):
        return None, messages
    try:
        return _pooled_fit(edges, vf, size, options, messages), messages
    except (EstimationError, InputError):
        return None, messages


def _edge_tasks(images, starts, options: DetectOptions) -> list:
    """The :func:`_image_edges` tasks (functools.partial, each carrying one image, so that a worker holds one
    image per task) of the pooled refits about ``starts`` ((view field, sign) each), start by start, image by
    image."""
    from functools import partial

    return [partial(_image_edges, img, vf, sign, options) for vf, sign in starts for img in images]


def _called(task):
    """``task()``: runs the prepared task (a functools.partial) on an executor."""
    return task()


def _compare(joint: ViewField, joint_sigma: np.ndarray, det: DetectionResult) -> tuple[float, float, float]:
    """(centre offset px, radius offset px, the larger offset in sigmas) of a detection against the joint."""
    own = det.view_field
    sigma = fit_uncertainty(own, det.boundary_points, det.rms_px) if len(det.boundary_points) >= 3 \
        else np.full(3, np.inf)
    floor = SYSTEMATIC_FRACTION * joint.r_max
    total = np.sqrt(joint_sigma ** 2 + sigma ** 2 + floor ** 2)
    dc = np.subtract(own.center, joint.center)
    dr = own.r_max - joint.r_max
    z = max(float(np.hypot(dc[0] / total[0], dc[1] / total[1])), abs(dr) / float(total[2]))
    return float(np.hypot(*dc)), float(dr), z


def _names_list(names: list[str], limit: int = 6) -> str:
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def centre_std_px(view_field: ViewField, statistical_px=(0.0, 0.0)) -> np.ndarray:
    """Standard deviations (2,) in px of a detected view-field centre (x, y): the fit's statistical ones
    (e.g. ``JointDetection.centre_sigma_px``) and the systematic SYSTEMATIC_FRACTION x r_max in quadrature, the
    uncertainty a bundle adjustment's prior on the centre takes (:class:`core.optim.bundle.CentrePrior`)."""
    stat = np.nan_to_num(np.asarray(statistical_px, float), nan=0.0)
    return np.hypot(stat, SYSTEMATIC_FRACTION * view_field.r_max)


def _most_confident_fit(detections, starts: list[ViewField]) -> ViewField | None:
    """The most confident per-image fit (confidence at least LOW_CONFIDENCE) as one more start of the pooled
    refit, None when there is none or it is one of ``starts`` already. A start, not a result: the pooled refit
    about it must win on the images' support like the others. Where the envelope and most images show another
    edge (the elliptical mirror's zoo case at 960 px: six of eight per-image fits, and the envelope's, are circles
    of the minor axis, 12-18 px off, confidence 0.25-0.37), a few images that show the rim cleanly (two of eight,
    confidence 0.98) still give the start whose pooled refit the images support best (median support 0.97
    against 0.62)."""
    confident = [d for d in detections if d is not None and d.confidence >= LOW_CONFIDENCE]
    if not confident:
        return None
    best = max(confident, key=lambda d: d.confidence).view_field
    return None if any(best == s for s in starts) else best


def detect_view_field_jointly(images, options: DetectOptions = DetectOptions(), names=None, detections=None,
                              percentile: float = 90.0, reporter=NULL_REPORTER, executor=None) -> JointDetection:
    """The view field of one lens from its images (each (H, W) or (H, W, 3) BGR, one size).

    The ellipse is detected on the brightness envelope (:func:`lens_envelopes`) with ``options``; each image's
    own detection (``detections``: per image a DetectionResult, None or the message of a failed detection (str),
    e.g. from a project's cache, :mod:`core.io.image_cache`; else detected here) is compared with it
    (:class:`ImageAgreement`). Warnings: one naming the images whose own fit disagrees beyond
    DISAGREEMENT_SIGMAS (those fits are not used), and one saying that the calibration rests on an uncertain
    view field when the joint detection is doubtful (confidence < LOW_CONFIDENCE: no boundary in view) or when
    at least CONFLICT_FRACTION of the confident per-image fits (confidence >= LOW_CONFIDENCE) disagree with it.
    A candidate brighter outside than inside (:func:`_polarity` +1) is not a view-field boundary (a view field is
    bright inside and dark outside) and is kept aside in ``inner_boundaries``. Raises InputError for unusable
    images and EstimationError when neither the envelope nor the images show a boundary that is darker outside.
    The envelope's detection and each image's edges about each start (one image per task, :func:`_image_edges`)
    run as tasks on ``executor`` (:class:`core.parallel.Executor`; None: in this process), with the same result;
    the pooled fits run in this process.
    """
    images = list(images)
    n = len(images)
    names = [f"image {k + 1}" for k in range(n)] if names is None else [str(s) for s in names]
    if len(names) != n:
        raise InputError(f"names must name each of the {n} images, got {len(names)}")
    if detections is not None and len(detections) != n:
        raise InputError(f"detections must hold one result (or None) per image: {n} images, {len(detections)}")
    envelope, edge_frequency = lens_envelopes(images, percentile, SubReporter(reporter, 0.0, 0.3))
    dets, failures = [], []
    for k, img in enumerate(images):
        reporter.check_cancelled()
        det, message = None if detections is None else detections[k], ""
        if isinstance(det, str):
            det, message = None, det
        if detections is None:
            try:
                det = detect_view_field(img, options, SubReporter(reporter, 0.3 + 0.5 * k / n, 0.3 + 0.5 * (k + 1) / n))
            except EstimationError as exc:
                message = str(exc)
        dets.append(det)
        failures.append(message or "no detection")
    # starting ellipses: the envelope's boundary, the median of the per-image fits and the most confident of them;
    # the one whose pooled refit has the most support in the images themselves wins (a start is never the result).
    # The envelope's detection and each image's edges about the per-image starts (which do not need it) run as one
    # round of tasks on ``executor``, the images' edges about the envelope's boundary as a second, one image per
    # task; the pooled fits run here on those small arrays. Each task is deterministic, so the result does not
    # depend on the executor
    from functools import partial

    from core.parallel import SerialExecutor

    run = SerialExecutor() if executor is None else executor
    margin = options.border_margin_px + 1.0
    found = [d.view_field for d in dets if d is not None]
    median = None
    if found:
        centre = np.median([v.center for v in found], axis=0)
        axes = np.median([v.semi_axes for v in found], axis=0)
        median = ViewField((float(centre[0]), float(centre[1])), (float(axes[0]), float(axes[1])),
                           float(np.median([v.angle_deg for v in found])))
    confident = _most_confident_fit(dets, [] if median is None else [median])
    image_starts = [(start, _polarity(envelope, start, margin)) for start in (median, confident) if start is not None]
    size = envelope.shape
    refitted = [(start, sign) for start, sign in image_starts if sign <= 0]
    tasks = [partial(_own_detection, envelope, options)] + _edge_tasks(images, refitted, options)
    done = run.map(_called, [(k,) for k in range(len(tasks))], tasks, SubReporter(reporter, 0.8, 0.9),
                   "view field: envelope and the images' edges about the per-image starts")
    on_envelope = None if isinstance(done[0], str) else done[0]
    edges = iter(done[1 + k * n:1 + (k + 1) * n] for k in range(len(refitted)))
    # (start, its sign, (its pooled refit or None, its messages)), in the order envelope, median, most confident
    candidates = [(start, sign, _pooled_attempt(next(edges), start, size, options, []) if sign <= 0 else None)
                  for start, sign in image_starts]
    if confident is not None and on_envelope is not None and confident == on_envelope.view_field:
        candidates = candidates[:-1]   # the most confident fit is the envelope's boundary: one start
    if on_envelope is not None:
        sign = _polarity(envelope, on_envelope.view_field, margin)
        refit = None if sign > 0 else _pooled_attempt(
            run.map(_called, [(k,) for k in range(n)], _edge_tasks(images, [(on_envelope.view_field, sign)], options),
                    SubReporter(reporter, 0.9, 1.0), "view field: the images' edges about the envelope's boundary"),
            on_envelope.view_field, size, options, list(on_envelope.messages))
        candidates.insert(0, (on_envelope.view_field, sign, refit))
    if not candidates:
        raise EstimationError(f"no view-field boundary in the envelope of the {n} images nor in any one of them")
    h, w = envelope.shape
    best, inner = None, []
    for k, (start, sign, refit) in enumerate(candidates):
        if sign > 0:  # brighter outside than inside: an inner boundary (a mirror's camera reflection), not the rim
            inner.append(start)
            continue
        fitted, messages = refit
        if fitted is not None and (best is None or np.sum(fitted[2]) > np.sum(best[0][2])):
            best = (fitted, messages, k)
    if best is None and inner:
        c = inner[0]
        raise EstimationError(f"no view-field boundary in the {n} images: the circular edge found (centre "
                              f"({c.center[0]:.1f}, {c.center[1]:.1f}), radius {c.r_max:.1f} px) is brighter "
                              f"outside than inside, an inner boundary such as the camera's reflection in a "
                              f"mirror; a view field is bright inside and dark outside")
    if best is None:
        raise EstimationError(f"no view-field boundary in the {n} images: no edges along the candidate ellipses")
    (vf, used, support, rms), messages, winner = best
    coverage = _coverage(vf, w, h, options.border_margin_px)
    confidence = float(np.median(support) * min(1.0, coverage / 0.5) * min(1.0, 1.0 / max(rms, 1e-9)))
    joint = DetectionResult(vf, used, float(np.median(support)), coverage, rms, confidence,
                            "pooled edges of all images about the envelope's boundary"
                            if on_envelope is not None and winner == 0 else
                            "pooled edges of all images about the per-image fits' median", tuple(messages))
    joint_sigma = fit_uncertainty(vf, used, rms)
    per_image = []
    for k, det in enumerate(dets):
        if det is None:
            per_image.append(ImageAgreement(names[k], None, math.nan, math.nan, math.inf, False, failures[k],
                                            float(support[k])))
            continue
        dc, dr, z = _compare(vf, joint_sigma, det)
        per_image.append(ImageAgreement(names[k], det, dc, dr, z, z <= DISAGREEMENT_SIGMAS, "", float(support[k])))
    warnings = []
    stray = [a for a in per_image if a.detection is not None and not a.agrees]
    if stray:
        worst = max(stray, key=lambda a: a.centre_offset_px)
        warnings.append(f"the view fields fitted to {_names_list([a.name for a in stray])} alone disagree with the "
                        f"one of all {n} images (centre ({vf.center[0]:.1f}, {vf.center[1]:.1f}), radius "
                        f"{vf.r_max:.1f} px) beyond their uncertainty, by up to {worst.centre_offset_px:.1f} px "
                        f"({worst.name}); they are not used")
    reasons = []
    if joint.confidence < LOW_CONFIDENCE:
        reasons.append(f"no clear boundary is visible in the {n} images together (confidence "
                       f"{joint.confidence:.2f} < {LOW_CONFIDENCE})")
    conflicting = conflicting_fits(per_image)
    if conflicting:
        far = max(conflicting, key=lambda a: a.centre_offset_px)
        confident = sum(1 for a in per_image if a.detection is not None and a.detection.confidence >= LOW_CONFIDENCE)
        reasons.append(f"{len(conflicting)} of the {confident} confident per-image fits "
                       f"({_names_list([a.name for a in conflicting])}) disagree with it, by up to "
                       f"{far.centre_offset_px:.1f} px in the centre and {abs(far.radius_offset_px):.1f} px in "
                       f"the radius ({far.name})")
    if reasons:
        warnings.append(f"the calibration rests on an uncertain view field (centre ({vf.center[0]:.1f}, "
                        f"{vf.center[1]:.1f}), radius {vf.r_max:.1f} px): " + "; ".join(reasons)
                        + "; check it in the app's View field step or give it")
    reporter.update(1.0, "view field: done")
    return JointDetection(vf, joint.confidence, joint, tuple(per_image), envelope, edge_frequency,
                          tuple(warnings), bool(reasons), (float(joint_sigma[0]), float(joint_sigma[1])),
                          tuple(inner))


#: what the view fields of a lens's images are (:class:`LensViewFields`): the mean of the per-image fits (they
#: agree, and the joint one lies within their spread of it), the joint view field, or none in view (the image
#: centre and the half diagonal, with the centre to be refined over the views)
PER_IMAGE_MERGE, JOINT, NO_BOUNDARY = "per-image merge", "joint", "no boundary"


@dataclass(frozen=True)
class LensViewFields:
    """The view field each image of one lens is calibrated with, and why.

    view_fields: one per image, in the order given; source: PER_IMAGE_MERGE, JOINT or NO_BOUNDARY; message: one
    sentence saying which and why (numbers in px); refine_centre: True when the centre is a guess that the
    many-view adjustment must refine (NO_BOUNDARY); joint: the joint detection (None when it was refused)."""

    view_fields: tuple[ViewField, ...]
    source: str
    message: str
    refine_centre: bool = False
    joint: JointDetection | None = None


def nominal_view_field(width: int, height: int) -> ViewField:
    """The view field of a lens whose boundary is not in view (a full-frame, "diagonal" fish-eye): a circle about
    the image centre ((W - 1) / 2, (H - 1) / 2) through the corners (r_max = half the diagonal, px), the frame
    being the largest rectangle inside the image circle."""
    if not (int(width) >= 1 and int(height) >= 1):
        raise InputError(f"an image size must be positive, got {width!r} x {height!r}")
    return ViewField.circle((width - 1) / 2.0, (height - 1) / 2.0, math.hypot(width, height) / 2.0)


def contradicts(agreement: ImageAgreement) -> bool:
    """Whether one image's own fit (an :class:`ImageAgreement`) contradicts the joint view field: it is confident
    (confidence >= LOW_CONFIDENCE), disagrees with it, and the image's own edges support it at least as well as
    they support the joint fit (its inlier fraction >= ``joint_support``; not measured: it does). A fit that the
    image's own edges support less than the joint one is a weaker reading of the same rim, not evidence against
    it: the elliptical mirror's zoo case at 960 px, six per-image circles of the minor axis 14-21 px off with
    0.59-0.67 of their profiles inliers, where the joint ellipse has 0.93-1.00 of the same images' profiles."""
    det = agreement.detection
    if det is None or det.confidence < LOW_CONFIDENCE or agreement.agrees:
        return False
    return not det.inlier_fraction < agreement.joint_support


def conflicting_fits(per_image) -> list[ImageAgreement]:
    """Of the images' ImageAgreement (``JointDetection.per_image``), the confident fits (confidence >=
    LOW_CONFIDENCE) that contradict the joint view field (:func:`contradicts`), when they are at least
    CONFLICT_FRACTION of the confident ones (else none): the images' own boundaries contradict the joint one, as
    on a lens whose rim one image alone does not show."""
    confident = [a for a in per_image if a.detection is not None and a.detection.confidence >= LOW_CONFIDENCE]
    conflicting = [a for a in confident if contradicts(a)]
    return conflicting if confident and len(conflicting) >= CONFLICT_FRACTION * len(confident) else []


def view_fields_to_use(joint: JointDetection) -> LensViewFields:
    """The view field each image of the lens is calibrated with (the many-view path follows this rule):

    * no boundary in view (joint confidence < LOW_CONFIDENCE): :func:`nominal_view_field` for every image, the
      centre to be refined over the views;
    * every image has its own fit, they all merge into one (:func:`core.viewfield.precalibration.shared_view_fields`),
      none disagrees with the joint view field, and the joint one lies within the fits' spread of their mean
      (centre: within the standard deviation of the fits' centres, sqrt(sx² + sy²); radius: within that of their
      r_max): the mean of the per-image fits, as before the joint detection existed, so the results of sets like
      ocamcalib_fisheye2 stay what they were;
    * else the joint view field for every image: a stray per-image fit is never the lens's view field."""
    n = len(joint.per_image)
    h, w = joint.envelope.shape
    if joint.confidence < LOW_CONFIDENCE:
        vf = nominal_view_field(w, h)
        return LensViewFields((vf,) * n, NO_BOUNDARY, (
            f"no view-field boundary is visible in the {n} images (joint confidence {joint.confidence:.2f} < "
            f"{LOW_CONFIDENCE}): the calibration starts from the image centre ({vf.center[0]:.1f}, "
            f"{vf.center[1]:.1f}) with r_max = half the diagonal, {vf.r_max:.1f} px, and refines the centre over "
            f"the views"), True, joint)
    vf = joint.view_field
    own = [a.detection.view_field for a in joint.per_image if a.detection is not None]
    where = f"centre ({vf.center[0]:.1f}, {vf.center[1]:.1f}), radius {vf.r_max:.1f} px"
    if len(own) == n >= 2 and all(a.agrees for a in joint.per_image):
        merged = shared_view_fields(own)
        if all(m == merged[0] for m in merged):
            centres = np.array([v.center for v in own], float)
            spread_c = float(np.hypot(*centres.std(axis=0, ddof=1)))
            spread_r = float(np.std([v.r_max for v in own], ddof=1))
            d_c = float(np.hypot(*np.subtract(vf.center, merged[0].center)))
            d_r = abs(vf.r_max - merged[0].r_max)
            if d_c <= spread_c and d_r <= spread_r:
                m = merged[0]
                return LensViewFields(tuple(merged), PER_IMAGE_MERGE, (
                    f"the view field is the mean of the {n} images' own fits (centre ({m.center[0]:.1f}, "
                    f"{m.center[1]:.1f}), radius {m.r_max:.1f} px): the one of all images together ({where}) lies "
                    f"within their spread of it ({d_c:.2f} <= {spread_c:.2f} px in the centre, {d_r:.2f} <= "
                    f"{spread_r:.2f} px in the radius)"), False, joint)
    return LensViewFields((vf,) * n, JOINT, f"the view field is the one of all {n} images together ({where})",
                          False, joint)


def _own_detection(image, options: DetectOptions = DetectOptions()):
    """One image's :func:`core.viewfield.detect.detect_view_field` with ``options``, or the message (str) of a
    detection that failed (a task of :func:`own_detections`)."""
    try:
        return detect_view_field(image, options)
    except EstimationError as exc:
        return str(exc)


def own_detections(images, options: DetectOptions = DetectOptions(), cache=None, digests=None,
                   reporter=NULL_REPORTER, executor=None) -> list:
    """Each image's own :func:`core.viewfield.detect.detect_view_field` with ``options``: a DetectionResult, or the
    message (str) of a detection that failed. With ``cache`` (:class:`core.io.image_cache.ImageCache`; ``digests``:
    the images' :func:`core.io.image_cache.image_digest`, computed here when None) a detection it holds for the same
    pixels and options is taken from it, and the others are stored in it. The detections not in the cache run as
    one task per image on ``executor`` (:class:`core.parallel.Executor`; None: in this process, in order); each is
    deterministic (its RANSAC's seed is ``options.seed``), so the result does not depend on the executor."""
    from functools import partial

    from core.parallel import SerialExecutor

    if cache is not None and digests is None:
        from core.io.image_cache import image_digest

        digests = [image_digest(im) for im in images]
    out = [None if cache is None else cache.detection(digests[k], options) for k in range(len(images))]
    todo = [k for k, found in enumerate(out) if found is None]
    if todo:
        detect = _own_detection if options == DetectOptions() else partial(_own_detection, options=options)
        found = (SerialExecutor() if executor is None else executor).map(
            detect, [(t,) for t in range(len(todo))], [images[k] for k in todo], reporter,
            f"view fields of {len(todo)} images detected")
        for k, det in zip(todo, found):
            out[k] = det
            if cache is not None:
                cache.put_detection(digests[k], options, det)
    return out


def lens_view_fields(images, names=None, options: DetectOptions = DetectOptions(),
                     reporter=NULL_REPORTER, cache=None, digests=None, executor=None) -> LensViewFields:
    """The view fields of N >= 2 images (H, W[, 3], one size) of one lens: :func:`detect_view_field_jointly` (the
    images' own detections from ``cache`` where it holds them, the others one task per image on ``executor``,
    :func:`own_detections`), then :func:`view_fields_to_use`; when the joint detection is refused (no boundary
    darker outside than inside in the images, EstimationError) the images have no boundary in view (NO_BOUNDARY,
    the message says why). Raises InputError for unusable images or images of different sizes."""
    images = list(images)
    try:
        detections = own_detections(images, options, cache, digests, SubReporter(reporter, 0.0, 0.5), executor)
        joint = detect_view_field_jointly(images, options, names=names, detections=detections,
                                          reporter=SubReporter(reporter, 0.5, 1.0), executor=executor)
    except EstimationError as exc:
        h, w = np.asarray(images[0]).shape[:2]
        vf = nominal_view_field(w, h)
        return LensViewFields((vf,) * len(images), NO_BOUNDARY, (
            f"no view-field boundary was found in the {len(images)} images ({exc}): the calibration starts from the "
            f"image centre ({vf.center[0]:.1f}, {vf.center[1]:.1f}) with r_max = half the diagonal, {vf.r_max:.1f} "
            f"px, and refines the centre over the views"), True, None)
    return view_fields_to_use(joint)

"""The inner boundary of a mirror's view field, and whether images look like a mirror camera at all.

A catadioptric camera sees itself: in the middle of the mirror's image lies the camera's own reflection (or the
mirror's holder, or a dark ring), a blob where no scene point is seen (the mirrors of Mičušík–Pajdla §4.1). The blob is
fixed while the scene moves through the image, so, as for the outer envelope (:mod:`core.viewfield.joint`), it
is found on the per-pixel statistics of all images of one camera: on the brightness envelope (the
``percentile``-th percentile over the images of their grey levels, :func:`core.viewfield.joint.lens_envelopes`),
the blob stays dark where every other pixel is lit in some image.

Detection (:func:`detect_inner_boundary`): rays are cast from the outer view field's centre in the precalibrated
image (eq. 4). When the envelope about the centre is dark against the image (the median of the disc of radius
``CENTRE_FRACTION`` r_max below ``DARK_RATIO`` times the median of the annulus 0.3-0.9 r_max), each ray's first
crossing of the level ``RISE`` of the way from the centre's level to the ray's surround (the annulus' level, or
the ray's own where darker) is a coarse edge. The blob's boundary is an edge in every image, at one place, and
the blob is darker than whatever lies beside it, so the boundary is the steepest rise, in a window about the
crossing, of the median over the images of their outward grey-level derivative (the envelope alone is lifted
late where a static dark-grey object touches the blob). A robust ellipse (RANSAC circle, then a trimmed fit,
:func:`core.viewfield.detect._trimmed_fit`, then refits to the edges on it) is fitted to those edges; rays that
meet other static dark things first (a tripod, the camera's holder) are left out as outliers. The boundary is
kept when it is supported (a fraction ``min_support`` of the rays have an edge on it), has contrast (the
envelope just outside it is at least ``min_contrast`` brighter, relative, than just inside), lies about the
centre and is of a plausible size.

Evidence (:func:`family_evidence`): an annulus with such a central blob says "mirror"; a lit centre, or no blob
boundary, says "fisheye". The numbers on the shared images are in ``docs/viewfield/inner.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER
from core.viewfield.detect import _sample, _trimmed_fit
from core.viewfield.fit import ellipse_distances, fit_circle, fit_ellipse
from core.viewfield.joint import _grey_scaled, lens_envelopes
from core.viewfield.precalibration import ViewField, ViewFieldError

#: the central disc whose envelope must be dark, as a fraction of r_max
CENTRE_FRACTION = 0.03
#: the centre counts as dark when its envelope median is below this fraction of the annulus' median
DARK_RATIO = 0.6
#: a ray leaves the dark centre where the envelope first rises this fraction of the way from the centre's level
#: to the ray's surround (a coarse position, refined on the images' own edges)
RISE = 0.25
#: the boundary is looked for from twice this fraction of the crossing's radius (at least EDGE_WINDOW_PX) inside
#: the crossing to EDGE_WINDOW_PX outside it: the crossing lags a sharp edge by the width of its rise (1-3 px),
#: and lies outside the blob where a static dark-grey object touches it (the Kaidan blob beside a dark cupboard:
#: 5-8 px); further out lies the next edge (the far side of the Kaidan camera's holder)
EDGE_WINDOW_FRACTION, EDGE_WINDOW_PX = 0.1, 3.0
#: rounds of refitting to the edges within ``InnerOptions.edge_tolerance_px`` of the fit
CONSENSUS_ROUNDS = 5


@dataclass(frozen=True)
class InnerOptions:
    """Options of :func:`detect_inner_boundary`.

    percentile: the brightness envelope's percentile over the images; n_rays: rays cast from the centre;
    min_radius_fraction, max_radius_fraction: the plausible inner semi-major axis as fractions of r_max;
    max_offset_fraction: the largest distance of the inner centre from the outer one, fraction of r_max;
    min_support: the fraction of the rays with an edge within ``edge_tolerance_px`` of the boundary;
    min_contrast: (outside - inside) / outside of the envelope across the boundary; seed: the RANSAC seed.
    """

    percentile: float = 90.0
    n_rays: int = 360
    min_radius_fraction: float = 0.04
    max_radius_fraction: float = 0.6
    max_offset_fraction: float = 0.15
    min_support: float = 0.5
    min_contrast: float = 0.25
    edge_tolerance_px: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.n_rays, int) and self.n_rays >= 16):
            raise InputError(f"n_rays must be an integer >= 16, got {self.n_rays!r}")
        if not 0.0 < self.min_radius_fraction < self.max_radius_fraction < 1.0:
            raise InputError(f"need 0 < min_radius_fraction < max_radius_fraction < 1, got "
                             f"{self.min_radius_fraction!r}, {self.max_radius_fraction!r}")
        for name in ("max_offset_fraction", "min_support", "min_contrast"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < 1.0):
                raise InputError(f"{name} must lie in (0, 1), got {v!r}")
        if not (isinstance(self.edge_tolerance_px, (int, float)) and self.edge_tolerance_px > 0):
            raise InputError(f"edge_tolerance_px must be positive, got {self.edge_tolerance_px!r}")


@dataclass(frozen=True)
class InnerBoundary:
    """The inner boundary found in the images of one camera, or why none was.

    ellipse: the inner ellipse (pixels), None when none was found; candidate: the fitted ellipse even when it
    was refused (None when there was nothing to fit); support: the fraction of the rays with an edge within the
    tolerance of ``candidate``; contrast: (outside - inside) / outside of the envelope across it; dark_ratio:
    the envelope's median in the central disc over its median in the annulus 0.3-0.9 r_max; rms_px: the RMS
    distance of the supporting edges to it; reasons: why it was kept or refused, in words.
    """

    ellipse: ViewField | None
    candidate: ViewField | None
    support: float
    contrast: float
    dark_ratio: float
    rms_px: float
    reasons: tuple[str, ...]

    @property
    def found(self) -> bool:
        return self.ellipse is not None


@dataclass(frozen=True)
class FamilyEvidence:
    """What the images say about the camera family: ``family`` "mirror" (an annulus with a central blob) or
    "fisheye"; confidence in [0, 1]; reasons in words; inner: the inner-boundary detection it rests on."""

    family: str
    confidence: float
    reasons: tuple[str, ...]
    inner: InnerBoundary


def _ray_profiles(envelope: np.ndarray, view_field: ViewField, n_rays: int, r_top: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit directions (n_rays, 2) in the precalibrated image, radii (R,) (0.5 px steps, precalibrated px) and
    the envelope sampled along every ray (n_rays, R)."""
    t = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
    unit = np.stack([np.cos(t), np.sin(t)], axis=1)
    radii = np.arange(0.0, r_top, 0.5)
    u = unit[:, None, :] * radii[None, :, None]
    px = view_field.from_precalibrated(u.reshape(-1, 2)).reshape(n_rays, len(radii), 2)
    return unit, radii, _sample(envelope, px[..., 0], px[..., 1])


def _first_crossings(profiles: np.ndarray, radii: np.ndarray, dark: float, bright: float, r_first: float,
                     min_contrast: float) -> np.ndarray:
    """Per ray the radius (n_rays,) where ``profiles`` (n_rays, R) first rise RISE of the way from ``dark`` to
    the ray's surround beyond ``r_first``: the image's level ``bright``, or the ray's own upper quartile where
    that is darker (a dark floor on one side of the blob); NaN for a ray that never does, or whose surround is
    less than ``min_contrast`` (relative) brighter than ``dark``."""
    beyond = radii[None, :] >= r_first
    surround = np.minimum(np.nanpercentile(np.where(beyond, profiles, np.nan), 75, axis=1), bright)
    level = dark + RISE * (surround - dark)
    above = (profiles >= level[:, None]) & beyond
    usable = above.any(axis=1) & (surround - dark > min_contrast * surround)
    return np.where(usable, radii[np.argmax(above, axis=1)], np.nan)


def _steepest_rises(rise: np.ndarray, radii: np.ndarray, start: np.ndarray, until: np.ndarray) -> np.ndarray:
    """Per ray the radius (n_rays,) of the largest ``rise`` (n_rays, R) between ``start`` and ``until``
    (n_rays,), with a parabolic sub-sample peak; NaN where ``until`` is NaN."""
    out = np.full(len(rise), np.nan)
    ok = np.isfinite(until)
    if not ok.any():
        return out
    g = rise[ok]
    span = (radii[None, :] >= start[ok, None]) & (radii[None, :] <= until[ok, None])
    j = np.clip(np.argmax(np.where(span, g, -np.inf), axis=1), 1, len(radii) - 2)
    rows = np.arange(len(j))
    g0, g1, g2 = g[rows, j - 1], g[rows, j], g[rows, j + 1]
    denom = g0 - 2 * g1 + g2
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(denom < 0, 0.5 * (g0 - g2) / denom, 0.0)
    out[ok] = radii[j] + (radii[1] - radii[0]) * np.clip(shift, -0.5, 0.5)
    return out


def _median_radial_rise(images, view_field: ViewField, n_rays: int, r_top: float) -> np.ndarray:
    """The median over the images of the outward derivative of each image's grey level (divided by its 99.5th
    percentile, smoothed with sigma 1 px) along the rays of :func:`_ray_profiles`, (n_rays, R) per 0.5 px."""
    rises = []
    for image in images:
        grey = cv2.GaussianBlur(_grey_scaled(image), (0, 0), 1.0)
        rises.append(np.gradient(_ray_profiles(grey, view_field, n_rays, r_top)[2], axis=1))
    return np.median(rises, axis=0)


def detect_inner_boundary(images, view_field: ViewField, options: InnerOptions = InnerOptions(),
                          reporter=NULL_REPORTER) -> InnerBoundary:
    """The inner boundary of the view field of N images (H, W[, 3]) of one camera (see the module docstring).

    ``view_field`` is the camera's outer view field (its inner ellipse, if any, is ignored). Returns an
    :class:`InnerBoundary` whose ``ellipse`` is None, with the reasons, when the images show none. Raises
    InputError for unusable images (:func:`core.viewfield.joint.lens_envelopes`).
    """
    if not isinstance(view_field, ViewField):
        raise InputError(f"view_field must be a ViewField, got {type(view_field).__name__}")
    o = options
    envelope, _ = lens_envelopes(images, o.percentile)
    reporter.update(0.5, "looking for the inner boundary of the view field")
    envelope = cv2.GaussianBlur(envelope, (0, 0), 1.0)
    vf = view_field.outer
    r_max = vf.r_max
    r_top = min(o.max_radius_fraction * 1.25, 0.9) * r_max
    unit, radii, prof = _ray_profiles(envelope, vf, o.n_rays, r_top)
    annulus = _ray_profiles(envelope, vf, 90, 0.9 * r_max)[2][:, int(0.3 * r_max / 0.5):]
    bright = float(np.median(annulus))
    dark = float(np.median(prof[:, radii <= max(CENTRE_FRACTION * r_max, 2.0)]))
    dark_ratio = dark / bright if bright > 0 else math.inf

    def refused(why: str, cand=None, support=0.0, contrast=0.0, rms=math.nan) -> InnerBoundary:
        return InnerBoundary(None, cand, support, contrast, dark_ratio, rms, (why,))

    if not dark_ratio < DARK_RATIO:
        return refused(f"the centre is not dark: its brightness envelope is {dark_ratio:.2f} of the image's "
                       f"(a central blob is below {DARK_RATIO:.2f})")
    r_first = 0.5 * o.min_radius_fraction * r_max
    crossing = _first_crossings(prof, radii, dark, bright, r_first, o.min_contrast)
    window = np.maximum(EDGE_WINDOW_FRACTION * crossing, EDGE_WINDOW_PX)
    edges = _steepest_rises(_median_radial_rise(images, vf, o.n_rays, r_top), radii,
                            np.maximum(crossing - 2 * window, r_first), crossing + EDGE_WINDOW_PX)
    ok = np.isfinite(edges)
    if ok.sum() < 12:
        return refused(f"only {int(ok.sum())} of {o.n_rays} rays leave the dark centre within "
                       f"{r_top:.0f} px")
    pts = vf.from_precalibrated(unit[ok] * edges[ok, None])
    messages: list[str] = []
    try:
        cand, _ = _trimmed_fit(pts, "auto", float(ok.mean()), messages, o.seed)
    except (InputError, EstimationError, ViewFieldError, np.linalg.LinAlgError) as exc:
        return refused(f"no ellipse fits the edges of the dark centre: {exc}")
    d = ellipse_distances(cand, pts)
    on = np.abs(d) <= o.edge_tolerance_px
    for _ in range(CONSENSUS_ROUNDS):  # refit to the edges on the boundary alone (a static holder beside the
        if on.sum() < 6:               # blob, which the trimmed fit's 3 MAD lets in, pulls it outwards)
            break
        cand = fit_ellipse(pts[on], max_relative_rms=None) if cand.semi_axes[0] != cand.semi_axes[1] \
            else fit_circle(pts[on], max_relative_rms=None)
        d = ellipse_distances(cand, pts)
        new = np.abs(d) <= o.edge_tolerance_px
        if np.array_equal(new, on):
            break
        on = new
    support = float(on.sum() / o.n_rays)
    rms = float(np.sqrt(np.mean(d[on] ** 2))) if on.any() else math.nan
    # contrast across the boundary, on the supporting rays: a band 10-20 % of the radius either side
    r_in = cand.r_max
    uc = cand.to_precalibrated(pts[on])
    uc /= np.maximum(np.linalg.norm(uc, axis=1, keepdims=True), 1e-12)
    inside = [_sample(envelope, *cand.from_precalibrated(uc * r_in * (1 - s)).T) for s in (0.1, 0.15, 0.2)]
    outside = [_sample(envelope, *cand.from_precalibrated(uc * r_in * (1 + s)).T) for s in (0.1, 0.15, 0.2)]
    lo, hi = float(np.median(inside)), float(np.median(outside))
    contrast = (hi - lo) / hi if hi > 0 else 0.0
    offset = float(np.hypot(*np.subtract(cand.center, vf.center)))
    fit_note = f"; {messages[-1]}" if messages else ""
    if support < o.min_support:
        return refused(f"only {100 * support:.0f}% of the rays have an edge on the dark centre's boundary "
                       f"(needs {100 * o.min_support:.0f}%){fit_note}", cand, support, contrast, rms)
    if contrast < o.min_contrast:
        return refused(f"the dark centre's boundary has a contrast of {contrast:.2f} (needs "
                       f"{o.min_contrast:.2f})", cand, support, contrast, rms)
    if not o.min_radius_fraction * r_max <= r_in <= o.max_radius_fraction * r_max:
        return refused(f"the dark centre's radius {r_in:.1f} px is not between {o.min_radius_fraction:.2f} and "
                       f"{o.max_radius_fraction:.2f} of r_max = {r_max:.1f} px", cand, support, contrast, rms)
    if offset > o.max_offset_fraction * r_max:
        return refused(f"the dark centre lies {offset:.1f} px from the view field's centre (more than "
                       f"{o.max_offset_fraction:.2f} r_max)", cand, support, contrast, rms)
    why = (f"inner boundary centre ({cand.center[0]:.1f}, {cand.center[1]:.1f}) px, semi-axes "
           f"{cand.semi_axes[0]:.1f}, {cand.semi_axes[1]:.1f} px: {100 * support:.0f}% of the rays on it "
           f"(RMS {rms:.2f} px), contrast {contrast:.2f}, centre {dark_ratio:.2f} as bright as the image{fit_note}")
    return InnerBoundary(cand, cand, support, contrast, dark_ratio, rms, (why,))


def with_inner_boundary(view_fields, images, options: InnerOptions = InnerOptions(),
                        reporter=NULL_REPORTER) -> list[ViewField]:
    """The view fields (one per image) with the inner boundary detected jointly over ``images``
    (:func:`detect_inner_boundary`), when they are one camera's (all equal, as
    :func:`core.viewfield.precalibration.shared_view_fields` makes those of one lens), the images have one size,
    none has an inner ellipse yet and one is found; the view fields unchanged otherwise."""
    vfs, images = list(view_fields), list(images)
    if (not vfs or len(images) != len(vfs) or any(v != vfs[0] or v.inner is not None for v in vfs)
            or len({np.asarray(im).shape[:2] for im in images}) != 1):
        return vfs
    found = detect_inner_boundary(images, vfs[0], options, reporter)
    if not found.found:
        return vfs
    try:
        return [v.with_inner(found.ellipse) for v in vfs]
    except ViewFieldError:  # an inner ellipse the outer one does not hold: none
        return vfs


#: the evidence's confidence in "mirror" grows from 0 at the detection's thresholds to 1 at these values
FULL_SUPPORT, FULL_CONTRAST = 0.9, 0.6


def family_evidence(images, view_field: ViewField, options: InnerOptions = InnerOptions(),
                    reporter=NULL_REPORTER) -> FamilyEvidence:
    """Whether N images (H, W[, 3]) of one camera look like a mirror camera or a fish-eye.

    "mirror" when the view field is an annulus about a central dark blob whose boundary
    :func:`detect_inner_boundary` finds; its confidence rises linearly with the boundary's support (from
    ``options.min_support`` to FULL_SUPPORT) and contrast (from ``options.min_contrast`` to FULL_CONTRAST), the
    smaller of both, between 0.5 and 1. "fisheye" otherwise: with confidence 0.8 when the centre is lit (its
    envelope at least DARK_RATIO of the image's), 0.6 when it is dark but has no boundary (a dark object at the
    centre, or a mirror whose reflection is not sharp). A mirror whose camera reflection is not in view (a
    rendered or masked image) looks like a fish-eye here: the evidence is the image's alone.
    """
    inner = detect_inner_boundary(images, view_field, options, reporter)
    if inner.found:
        s = (inner.support - options.min_support) / (FULL_SUPPORT - options.min_support)
        c = (inner.contrast - options.min_contrast) / (FULL_CONTRAST - options.min_contrast)
        confidence = 0.5 + 0.5 * float(np.clip(min(s, c), 0.0, 1.0))
        return FamilyEvidence("mirror", confidence,
                              ("an annulus about a dark central blob, the camera's reflection: " + inner.reasons[0],),
                              inner)
    lit = not inner.dark_ratio < DARK_RATIO
    return FamilyEvidence("fisheye", 0.8 if lit else 0.6,
                          ("no central blob: " + inner.reasons[0],), inner)

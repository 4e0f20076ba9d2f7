"""The view fields of a multi-lens frame: how many lenses share the frame file, their regions and their ellipses.

A side-by-side stereo module writes both lenses into one frame, each in its half (its circle inside the half, or
clipped by it); a dual-lens 360-degree camera writes two circles into a 2:1 frame, one per square half. Either
way the frame splits at its vertical middle into two regions, and each region is one lens seen through all the
frames together: :func:`core.viewfield.joint.lens_view_fields` runs on the region's images (the brightness
envelope of the frames, the pooled sub-pixel edges of every frame, Mičušík–Pajdla §3.2), giving the view field
in the region's own pixels.

With ``layout="auto"`` the frame is split only when both halves show a lens of their own
(:data:`MIN_CUT_DISTANCE_FRACTION`), first on each half's brightness envelope alone (one detection per half, so
a single-lens frame costs two detections), then on the joint detection: a confident boundary (confidence >=
``LOW_CONFIDENCE`` of ``core/viewfield/detect.py``) whose centre lies inside its half, away from the middle line.
One lens cut in two fails this: each half shows an arc of the same circle, whose centre lies on or near the cut.
A doubtful boundary on one half's envelope, the other half's lens found, decides nothing: the joint detection,
which pools every frame's own edges, decides that half (the envelope of one frame of issue 21's module proxy, its
clipped circle dark at the rim over the carpet, gave a wrong arc of confidence 0.22, the frame's own detection
the lens within 0.1 px); two doubtful halves are one lens (a single-lens frame costs no joint detection).
A 2:1 frame (within :data:`TWO_TO_ONE_TOLERANCE`) of two lenses is called "dual-fisheye", any other
"side-by-side" (a stereo module of square halves is named dual-fisheye by "auto": give its layout).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, SubReporter
from core.scene.rig import SHARED_FILE_LAYOUTS, Rig, RigSensor
from core.viewfield.detect import LOW_CONFIDENCE, DetectOptions, detect_view_field
from core.viewfield.joint import NO_BOUNDARY, LensViewFields, lens_envelopes, lens_view_fields
from core.viewfield.precalibration import ViewField

#: the layouts :func:`detect_rig_view_fields` accepts
DETECT_LAYOUTS = ("auto",) + SHARED_FILE_LAYOUTS
#: a half holds a lens of its own when its view field's centre lies at least this fraction of the half's width
#: from the middle line (a circle cut in two has its centre on the cut: 0; a lens in its half: about 0.5)
MIN_CUT_DISTANCE_FRACTION = 0.25
#: a frame whose width / height is within this relative distance of 2 is a 2:1 (dual-fisheye) frame
TWO_TO_ONE_TOLERANCE = 0.03
#: the names of the two sensors by layout
SENSOR_NAMES = {"side-by-side": ("left", "right"), "dual-fisheye": ("front", "back")}


@dataclass(frozen=True)
class RigViewFields:
    """What :func:`detect_rig_view_fields` found.

    n_lenses: 1 (an ordinary single-lens frame, not split) or 2; rig: the :class:`core.scene.rig.Rig` of the two
    lenses (regions, view fields in the region's pixels or None when a region shows no boundary, identity
    transforms), None for one lens; lenses: each region's :class:`core.viewfield.joint.LensViewFields` (None for a
    region whose edges fit no ellipse; () for one lens); message: one sentence per lens saying what was found and
    why (numbers in px)."""

    n_lenses: int
    rig: Rig | None
    lenses: tuple[LensViewFields | None, ...]
    message: str


def _check_frames(frames) -> list[np.ndarray]:
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise InputError("a rig's view-field detection needs at least one frame")
    size = frames[0].shape[:2]
    for k, f in enumerate(frames):
        if f.ndim not in (2, 3) or f.shape[:2] != size:
            raise InputError(f"the frames of a rig must be images of one size: frame {k} has shape {f.shape}, "
                             f"frame 0 {frames[0].shape}")
    if size[1] < 64 or size[0] < 32:
        raise InputError(f"a frame of {size[1]} x {size[0]} px is too small to hold two lenses")
    return frames


def halves(width: int, height: int) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
    """The regions (x0, y0, width, height) px of the left and right halves of a frame of ``width`` x ``height``."""
    half = int(width) // 2
    return (0, 0, half, int(height)), (half, 0, int(width) - half, int(height))


#: :func:`_own_lens`'s sentence on a boundary too doubtful to decide with
DOUBTFUL = "a doubtful boundary"


def _own_lens(vf: ViewField | None, confidence: float, region: tuple[int, int, int, int], cut_at_right: bool,
              reason: str = "no view-field boundary") -> tuple[bool, str]:
    """Whether a half shows a lens of its own (module docstring) by its view field ``vf`` (None: none found, for
    ``reason``) of detection ``confidence``, and why in words (starting with :data:`DOUBTFUL` when the boundary's
    confidence is too low to tell)."""
    if vf is None:
        return False, reason
    w, h = region[2], region[3]
    if confidence < LOW_CONFIDENCE:
        return False, f"{DOUBTFUL} (confidence {confidence:.2f} < {LOW_CONFIDENCE})"
    cx, cy = vf.center
    cut_distance = (w - cx) if cut_at_right else cx
    if not (0 <= cx <= w - 1 and 0 <= cy <= h - 1):
        return False, f"a boundary centred outside it at ({cx:.1f}, {cy:.1f})"
    if cut_distance < MIN_CUT_DISTANCE_FRACTION * w:
        return False, (f"the arc of a circle centred {cut_distance:.1f} px from the middle line (< "
                       f"{MIN_CUT_DISTANCE_FRACTION} x {w} px): one lens cut in two")
    return True, f"centre ({cx:.1f}, {cy:.1f}), radius {vf.r_max:.1f} px, confidence {confidence:.2f}"


def _envelope_lens(images, region, cut_at_right: bool, options: DetectOptions, reporter) -> tuple[bool, str]:
    """The quick test of a half: its brightness envelope's boundary (one detection,
    :func:`core.viewfield.joint.lens_envelopes`) against :func:`_own_lens`."""
    envelope, _ = lens_envelopes(images, reporter=SubReporter(reporter, 0.0, 0.5))
    try:
        det = detect_view_field(envelope, options, SubReporter(reporter, 0.5, 1.0))
    except (EstimationError, InputError) as exc:         # InputError: the edges fit no ellipse
        return _own_lens(None, 0.0, region, cut_at_right, f"no view-field boundary ({exc})")
    return _own_lens(det.view_field, det.confidence, region, cut_at_right)


def _region_lens(images, n_frames: int, options: DetectOptions, reporter) -> tuple[LensViewFields | None, str]:
    """The region's :func:`core.viewfield.joint.lens_view_fields`, or None and why when its edges fit no ellipse."""
    try:
        return lens_view_fields(images, [f"frame {i + 1}" for i in range(n_frames)], options, reporter), ""
    except InputError as exc:
        return None, f"no view field: {exc}"


def detect_rig_view_fields(frames, layout: str = "auto", options: DetectOptions = DetectOptions(),
                           reporter=NULL_REPORTER) -> RigViewFields:
    """The lenses of the frames of a rig sharing one frame file, and their view fields.

    Parameters
    ----------
    frames : sequence of ndarray (H, W) or (H, W, 3)
        All frames of the rig (one size): each lens's view field is detected on its region of all of them
        together (:func:`core.viewfield.joint.lens_view_fields`).
    layout : str
        "auto" (split only where two lenses are seen, module docstring), "side-by-side" or "dual-fisheye" (split
        at the middle line whatever the halves show).
    options : DetectOptions
        The detection options of each region.

    Returns
    -------
    RigViewFields
        Count, the rig (regions, view fields in each region's pixels, identity sensor_from_rig), each region's
        detection and a message.

    Raises
    ------
    InputError
        No frame, frames of different sizes, a frame too small, or an unknown layout.
    """
    if layout not in DETECT_LAYOUTS:
        raise InputError(f"layout must be one of {', '.join(DETECT_LAYOUTS)}, got {layout!r}")
    frames = _check_frames(frames)
    H, W = frames[0].shape[:2]
    regions = halves(W, H)
    images = [[np.ascontiguousarray(f[y0:y0 + h, x0:x0 + w]) for f in frames] for x0, y0, w, h in regions]
    if layout == "auto":
        quick = [_envelope_lens(images[k], regions[k], k == 0, options, SubReporter(reporter, 0.1 * k, 0.1 * k + 0.1))
                 for k in range(2)]
        if not any(ok for ok, _ in quick) or any(not ok and not text.startswith(DOUBTFUL) for ok, text in quick):
            why = "; ".join(f"the {side} half shows {text}" for side, (ok, text) in zip(("left", "right"), quick))
            return RigViewFields(1, None, (), f"one lens in the {W} x {H} px frames: {why}")
    lenses, verdicts = [], []
    for k, region in enumerate(regions):
        lens, reason = _region_lens(images[k], len(frames), options,
                                    SubReporter(reporter, 0.2 + 0.4 * k, 0.6 + 0.4 * k))
        lenses.append(lens)
        if lens is None or lens.source == NO_BOUNDARY or lens.joint is None:
            confidence = "" if lens is None or lens.joint is None else f" (confidence {lens.joint.confidence:.2f})"
            verdicts.append(_own_lens(None, 0.0, region, k == 0, reason or (
                f"no view-field boundary in view{confidence}; its view field is left unset")))
        else:
            verdicts.append(_own_lens(lens.view_fields[0], lens.joint.confidence, region, k == 0))
    if layout == "auto":
        if not all(ok for ok, _ in verdicts):
            why = "; ".join(f"the {side} half shows {text}" for side, (ok, text) in zip(("left", "right"), verdicts))
            return RigViewFields(1, None, (), f"one lens in the {W} x {H} px frames: {why}")
        layout = "dual-fisheye" if abs(W / H - 2.0) <= 2.0 * TWO_TO_ONE_TOLERANCE else "side-by-side"
    sensors, words = [], []
    for name, region, lens, (ok, text) in zip(SENSOR_NAMES[layout], regions, lenses, verdicts):
        vf = None if lens is None or lens.source == NO_BOUNDARY else lens.view_fields[0]
        sensors.append(RigSensor(name, region, vf))
        words.append(f"{name} lens in region {list(region)}: {text}")
    reporter.update(1.0, "view fields of the rig: done")
    return RigViewFields(2, Rig(layout, tuple(sensors)), tuple(lenses),
                         f"two lenses ({layout}) in the {W} x {H} px frames: " + "; ".join(words))


def view_field_errors_px(found, truth) -> tuple[float, float]:
    """(centre distance, largest semi-axis difference) px of a found view field from the true one (inf when
    none was found)."""
    if found is None:
        return math.inf, math.inf
    dc = math.hypot(found.center[0] - truth.center[0], found.center[1] - truth.center[1])
    da = max(abs(a - b) for a, b in zip(found.semi_axes, truth.semi_axes))
    return dc, da

"""Degenerate motions of the autocalibration (Mičušík–Pajdla §4.4, Theorem 2).

For a translation T = (tx, ty, tz) the camera model g(.) is recoverable only up to an additive
constant when every correspondence satisfies eq. (23):

    u2 ty + v2 tx - u1 ty - v1 tx = 0.

* forward motion (t along the optical axis, tx = ty = 0) fulfils eq. (23) for every match: the model
  cannot be fully calibrated -- a warning;
* sideways motion (t ⊥ the optical axis) fulfils it approximately near the view-field centre, so the
  central zone is kept out of RANSAC sampling (it is still scored).

Eq. (23) is evaluated on the precalibrated points normalised by r_max (u/r_max), with (tx, ty) of the
unit translation in camera 1 (after undoing the rotation for camera 2's points the paper's pure
translation is approximated by the estimated t); the statistic is the RMS of its left side relative to
the RMS of |u2 - u1| |t_xy| it would have for unrelated displacements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.pipeline.verdict import IMAGES_FAILURE

#: translation within this angle of the optical axis is "forward"
FORWARD_ANGLE_DEG = 15.0
#: translation within this angle of the image plane is "sideways"
SIDEWAYS_ANGLE_DEG = 30.0
#: eq. (23) "holds" when its RMS is below this fraction of the displacement scale
EQ23_RATIO = 0.1


#: the first words of the warnings of :func:`check_motion` (a later check replaces an earlier one's)
MOTION_WARNING_PREFIXES = ("degenerate motion:", "near-degenerate motion:")


@dataclass(frozen=True)
class MotionCheck:
    """axis_angle_deg: angle between t and the optical axis (0..90, sign-free); forward, sideways;
    eq23_ratio: RMS of eq. (23) over the inliers relative to the displacement scale; warnings."""

    axis_angle_deg: float
    forward: bool
    sideways: bool
    eq23_ratio: float
    warnings: tuple[str, ...]


def eq23_residuals(u1: np.ndarray, u2: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Left side of eq. (23) (N,) for points u1, u2 (N, 2) and a translation t (3,)."""
    tx, ty = float(t[0]), float(t[1])
    return u2[:, 0] * ty + u2[:, 1] * tx - u1[:, 0] * ty - u1[:, 1] * tx


def check_motion(t: np.ndarray, u1: np.ndarray, u2: np.ndarray, r_max: float) -> MotionCheck:
    """Classify the motion of unit t (3,) with inlier points u1, u2 (K, 2) (precalibrated px)."""
    t = np.asarray(t, float) / np.linalg.norm(t)
    axis_angle = math.degrees(math.acos(min(1.0, abs(float(t[2])))))
    forward = axis_angle <= FORWARD_ANGLE_DEG
    sideways = axis_angle >= 90.0 - SIDEWAYS_ANGLE_DEG
    s1, s2 = u1 / r_max, u2 / r_max
    e = eq23_residuals(s1, s2, t)
    scale = float(np.sqrt(np.mean(np.sum((s2 - s1) ** 2, axis=1)))) * max(math.hypot(t[0], t[1]), 1e-12)
    ratio = float(np.sqrt(np.mean(e ** 2)) / scale) if scale > 0 and len(e) else 0.0
    warnings = []
    if forward:
        warnings.append(f"degenerate motion: the translation is {axis_angle:.1f} deg from the optical axis "
                        f"(forward motion, Theorem 2 / eq. 23): the camera model is determined only up to "
                        f"an additive constant in g(r); the calibration may be inaccurate")
    elif len(e) and ratio < EQ23_RATIO:
        warnings.append(f"near-degenerate motion: eq. (23) holds for the inliers (relative RMS {ratio:.3f} "
                        f"< {EQ23_RATIO}): the camera model may be determined only up to an additive constant")
    return MotionCheck(axis_angle, forward, sideways, ratio, tuple(warnings))


def replace_motion_warnings(warnings: tuple[str, ...], check: MotionCheck) -> tuple[str, ...]:
    """``warnings`` without those of an earlier :func:`check_motion`, followed by those of ``check``."""
    return tuple(w for w in warnings if not w.startswith(MOTION_WARNING_PREFIXES)) + check.warnings


#: the triangulated scene is "planar" when 90 % of its points lie within this fraction of their
#: median depth from one plane (noise of a triangulated point at 0.5 px and a 1:3 baseline-to-depth
#: ratio is about 1 % of its depth; a room with walls and floor is tens of per cent thick)
PLANE_THICKNESS = 0.05


def planar_structure_warning(points3d: np.ndarray) -> str | None:
    """A warning when the triangulated points (K, 3) (camera-1 frame) lie on one plane, else None.

    Points on one plane do not determine the epipolar geometry of uncalibrated views (a family of
    fundamental matrices fits them), and even with the lens known the relative pose of a plane has two
    solutions: the result can fit the matches to a fraction of a pixel and still be wrong (it often is
    right for a wide view of a plane, but nothing in the matches tells which).
    The plane is the least-squares one through the 90 % of points nearest to their median (so a few
    false points do not hide a plane); its thickness is the 90 % quantile of the distances to it.
    """
    X = np.asarray(points3d, float)
    X = X[np.all(np.isfinite(X), axis=1)]
    if len(X) < 10:
        return None
    near = np.linalg.norm(X - np.median(X, axis=0), axis=1)
    X = X[near <= np.quantile(near, 0.9)]
    centred = X - X.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    thickness = float(np.quantile(np.abs(centred @ normal), 0.9))
    depth = float(np.median(np.linalg.norm(X, axis=1)))
    if not depth > 0 or thickness >= PLANE_THICKNESS * depth:
        return None
    return (f"planar scene: 90% of the triangulated points lie within {100 * thickness / depth:.1f}% of "
            f"their depth from one plane; a plane determines the epipolar geometry of uncalibrated "
            f"views only weakly and leaves two relative poses, so the pose and the camera model may be "
            f"wrong even though the matches fit: add matches off that plane")


#: below this median parallax (deg) of the inliers the motion is close to a pure rotation: E and the
#: camera model are then only weakly determined by the epipolar constraint
LOW_PARALLAX_DEG = 1.5


def small_parallax_warning(median_parallax_deg: float) -> str | None:
    """A warning when the median angle between the inlier rays at their points is below
    LOW_PARALLAX_DEG (a motion close to a pure rotation), else None."""
    if median_parallax_deg >= LOW_PARALLAX_DEG:
        return None
    return (f"small parallax: the median angle between the inlier rays at their points is "
            f"{median_parallax_deg:.2f} deg (< {LOW_PARALLAX_DEG}); the motion is close to a pure rotation "
            f"and the camera model is only weakly determined")


def near_rotation_warning(parallax_deg: dict[tuple[int, int], float]) -> str | None:
    """A warning for a sequence, naming the pairs (i, j) whose inliers' median parallax (deg) is under
    LOW_PARALLAX_DEG (a motion close to a pure rotation: its translation, and the depth of what only it sees,
    are not determined); None when there is none. When it is every pair, only the calibration and the
    rotations are determined."""
    low = {k: v for k, v in parallax_deg.items() if v < LOW_PARALLAX_DEG}
    if not low:
        return None
    names = ", ".join(f"({i}, {j})" for i, j in low)
    span = f"{min(low.values()):.2f}-{max(low.values()):.2f}" if len(low) > 1 else f"{next(iter(low.values())):.2f}"
    if len(low) == len(parallax_deg):
        return (f"every pair is close to a pure rotation (median parallax of its inliers {span} deg < "
                f"{LOW_PARALLAX_DEG:g}): the camera positions and the 3D points are not determined, only the "
                f"calibration and the rotations; take the images from different places for a 3D model")
    return (f"the pairs {names} are close to pure rotations (median parallax of their inliers {span} deg < "
            f"{LOW_PARALLAX_DEG:g}): their translations, and the depth of the points only they see, are weakly "
            f"determined")


#: below this median change (deg) of the inliers' angle off the optical axis between the images the matches do not
#: constrain θ(r): a turn about the optical axis keeps every ray's angle θ off the axis (r2 = r1 for every
#: match), so any θ(r) fits it, and a small translation or tilt added to the turn changes θ by only a little
#: more. The median parallax and the rays' noise do not see it: the hierarchy then fits a translation, with
#: parallax, to the camera model it cannot determine. Measured under the final model: the omnidir_catadioptric
#: pair 3-4 (an 80 deg turn of a mirror camera about its axis) 0.95 deg; the real fish-eye pairs 2.4-19 deg
#: (ocamcalib_fisheye2: the consecutive pairs 5.0 and more, 8-15 16.6; ocamcalib_fisheye190, a board moved before
#: a static camera: 1-2 5.6, 3-4 6.2, 4-5 6.6, 5-6 8.9, 7-8 2.4). The limit is about their geometric mean
AXIAL_TURN_DTHETA_DEG = 1.5


def off_axis_change_deg(camera1, camera2, matches: np.ndarray) -> float:
    """The median change |θ2 − θ1| (deg) of the angle off the optical axis of the matches (K, 4) px between
    image 1 (``camera1``) and image 2 (``camera2``, :class:`core.cameras.base.Camera`); 0 without matches."""
    m = np.asarray(matches, float).reshape(-1, 4)
    if not len(m):
        return 0.0
    r1 = np.linalg.norm(camera1.view_field.to_precalibrated(m[:, :2]), axis=1)
    r2 = np.linalg.norm(camera2.view_field.to_precalibrated(m[:, 2:]), axis=1)
    return float(np.degrees(np.median(np.abs(camera2.theta_of_r(r2) - camera1.theta_of_r(r1)))))


def axial_turn_warning(median_change_deg: float, rotation_deg: float) -> str | None:
    """Why the images cannot calibrate the camera when the median change of the inliers' angle off the optical
    axis (:func:`off_axis_change_deg`) is under :data:`AXIAL_TURN_DTHETA_DEG` (a turn about the optical axis,
    ``rotation_deg`` the estimated rotation), else None."""
    if median_change_deg >= AXIAL_TURN_DTHETA_DEG:
        return None
    return (f"{IMAGES_FAILURE}: it turned about its optical axis (by {rotation_deg:.1f} "
            f"deg) and the inliers' angles off the axis changed by a median of only {median_change_deg:.2f} deg "
            f"(< {AXIAL_TURN_DTHETA_DEG:g}); such a turn keeps every ray's angle off the axis, so any camera model "
            f"fits it; take images from different places")


#: a cell of the view field (the three equal-area rings of the bucketing, §4.3, times COVERAGE_SECTORS
#: sectors) is covered when it holds at least this many inliers
COVERAGE_MIN_PER_CELL = 3
COVERAGE_SECTORS = 8
#: fewer covered cells than this fraction of the cells inside the image (in either image) is warned about.
#: Measured: ocamcalib_fisheye190 1-2 (a board moved before a static camera) covers 6 and 7 of 24; the
#: ocamcalib_fisheye2 pairs taken around a room cover 11-19 of 24
COVERAGE_MIN_FRACTION = 1.0 / 3.0


def coverage_warning(xy: np.ndarray, view_field1, view_field2, image_size: tuple[int, int]) -> str | None:
    """A warning when the inliers xy (K, 4) cover little of either image's view field, else None: θ(r) is
    then extrapolated from a small part of the image (the bucketing needs matches in every ring)."""
    from core.features.diagnostics import coverage_cells, visible_cells

    xy = np.asarray(xy, float).reshape(-1, 4)
    for k, (pixels, vf) in enumerate(((xy[:, :2], view_field1), (xy[:, 2:], view_field2)), start=1):
        visible = visible_cells(vf, image_size, COVERAGE_SECTORS)
        covered = (coverage_cells(pixels, vf, COVERAGE_SECTORS) >= COVERAGE_MIN_PER_CELL) & visible
        n_vis, n_cov = int(visible.sum()), int(covered.sum())
        empty_ring = bool(np.any(visible.any(axis=1) & ~covered.any(axis=1)))
        if n_vis and (n_cov < COVERAGE_MIN_FRACTION * n_vis or empty_ring):
            per_ring = "/".join(f"{int(c)}" for c in covered.sum(axis=1))
            return (f"poor coverage: the inliers cover only {n_cov} of the {n_vis} view-field cells of image {k} "
                    f"(3 rings x {COVERAGE_SECTORS} sectors, >= {COVERAGE_MIN_PER_CELL} inliers each; per ring "
                    f"from the centre {per_ring}): the camera model is extrapolated over the rest of the view "
                    f"field and may be wrong there; use images whose matches fill the view field")
    return None

"""Triangulation of rays: depths along unit rays, valid for rays in any direction (also z < 0).

* :func:`triangulate_midpoint` -- the midpoint of the common perpendicular of two rays.
* :func:`triangulate_optimal` -- the angular L2-optimal two-view triangulation (Lee & Civera,
  "Triangulation: why optimize?", BMVC 2019; Oliensis 2002): the two rays are rotated by the
  smallest sum of squared sines onto a common epipolar plane -- the minimiser of eq. (11) of
  Mičušík–Pajdla -- after which they intersect exactly and the midpoint is that intersection.
* :func:`triangulate_midpoint_n` -- the least-squares point of n rays (batched).

Depths are signed distances along the unit rays from the camera centres, so "behind the camera"
means a negative depth, never z < 0 (a fish-eye sees points with z < 0 in front of its centre).
Every function returns masks (cheirality: both depths positive; parallax: the angle between the
rays at the point is at least ``min_parallax_deg``) instead of NaN or infinite points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.geometry.errors import GeometryError
from core.geometry.transforms import Rigid3

_TINY = 1e-12


def as_unit_rays(rays, name: str = "rays") -> np.ndarray:
    """Validate rays (N, 3): finite and non-zero; return them normalised to unit length."""
    arr = np.asarray(rays, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise GeometryError(f"{name} must have shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} contain non-finite values")
    norm = np.linalg.norm(arr, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise GeometryError(f"{name} contain zero vectors")
    return arr / norm


def _require_pose(cam2_from_cam1) -> Rigid3:
    if not isinstance(cam2_from_cam1, Rigid3):
        raise GeometryError(f"cam2_from_cam1 must be a Rigid3, got {type(cam2_from_cam1).__name__}")
    return cam2_from_cam1


def midpoint_depths(dirs1: np.ndarray, center2: np.ndarray, dirs2: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depths (λ1, λ2) minimising |λ1 d1 − (c2 + λ2 d2)| for rays from 0 and from c2.

    dirs1, dirs2 (..., N, 3) unit, center2 (..., 3) -> λ1, λ2 (..., N) and sin² of the angle
    between the rays (..., N). Parallel rays give finite depths (the denominator is floored) and
    sin² = 0, which every caller turns into a failed parallax test.
    """
    c2 = np.asarray(center2, dtype=float)[..., None, :]
    b = np.einsum("...i,...i->...", dirs1, dirs2)
    e1 = np.einsum("...i,...i->...", dirs1, c2)
    e2 = np.einsum("...i,...i->...", dirs2, c2)
    sin2 = np.clip(1.0 - b * b, 0.0, 1.0)
    denom = np.maximum(sin2, _TINY)
    return (e1 - b * e2) / denom, (b * e1 - e2) / denom, sin2


@dataclass(frozen=True)
class TwoViewTriangulation:
    """Triangulated points of N correspondences.

    points (N, 3) in camera-1 coordinates; depths1, depths2 (N,) signed distances along the unit
    rays (rays1 in camera 1, rays2 in camera 2, the corrected rays for the optimal method);
    parallax_deg (N,) the angle between the two rays; masks (N,) bool.
    """

    points: np.ndarray
    depths1: np.ndarray
    depths2: np.ndarray
    parallax_deg: np.ndarray
    cheirality_mask: np.ndarray
    parallax_mask: np.ndarray
    rays1: np.ndarray
    rays2: np.ndarray

    @property
    def valid_mask(self) -> np.ndarray:
        """In front of both cameras and with enough parallax (N,)."""
        return self.cheirality_mask & self.parallax_mask


def _validate_min_parallax(min_parallax_deg: float) -> float:
    v = float(min_parallax_deg)
    if not (math.isfinite(v) and 0.0 <= v < 180.0):
        raise GeometryError(f"min_parallax_deg must be in [0, 180), got {min_parallax_deg!r}")
    return v


def _two_view(f1: np.ndarray, f2_in1: np.ndarray, pose: Rigid3, min_parallax_deg: float
              ) -> TwoViewTriangulation:
    """Midpoint of unit rays f1 (from 0) and f2_in1 (from camera 2's centre), both in frame 1."""
    c2 = pose.center
    d1, d2, sin2 = midpoint_depths(f1, c2, f2_in1)
    points = 0.5 * (d1[:, None] * f1 + (c2 + d2[:, None] * f2_in1))
    cos = np.einsum("ij,ij->i", f1, f2_in1)
    parallax = np.degrees(np.arctan2(np.sqrt(sin2), cos))
    return TwoViewTriangulation(
        points=points, depths1=d1, depths2=d2, parallax_deg=parallax,
        cheirality_mask=(d1 > 0) & (d2 > 0),
        parallax_mask=(parallax >= min_parallax_deg) & (sin2 > _TINY),
        rays1=f1, rays2=pose.rotate(f2_in1))


def triangulate_midpoint(rays1, rays2, cam2_from_cam1, min_parallax_deg: float = 0.5
                         ) -> TwoViewTriangulation:
    """Midpoint triangulation of rays1 (N, 3) in camera 1 and rays2 (N, 3) in camera 2.

    cam2_from_cam1: a :class:`Rigid3`, X2 = R X1 + t.
    """
    pose = _require_pose(cam2_from_cam1)
    f1, f2 = as_unit_rays(rays1, "rays1"), as_unit_rays(rays2, "rays2")
    if f1.shape != f2.shape:
        raise GeometryError(f"rays1 and rays2 differ in shape: {f1.shape} vs {f2.shape}")
    return _two_view(f1, f2 @ pose.R, pose, _validate_min_parallax(min_parallax_deg))


def epipolar_correction(f1: np.ndarray, f2_in1: np.ndarray, baseline: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The L2-optimal angular correction of ray pairs onto a common epipolar plane.

    f1, f2_in1 (N, 3) unit rays in one frame, baseline (3,) the direction between the centres.
    The plane normal n ⊥ baseline minimises (n·f1)² + (n·f2)² (eq. 11): the eigenvector of the
    smallest eigenvalue of the 2x2 matrix Σ a aᵀ, a = the rays projected on the plane ⊥ baseline.
    Returns the corrected unit rays (N, 3), (N, 3) and the normals n (N, 3).
    """
    b = np.asarray(baseline, dtype=float)
    nb = np.linalg.norm(b)
    if not np.isfinite(nb) or nb == 0:
        raise GeometryError("the baseline is zero: a pure rotation cannot be triangulated")
    b = b / nb
    # orthonormal basis (e1, e2) of the plane ⊥ b
    helper = np.eye(3)[np.argmin(np.abs(b))]
    e1 = np.cross(b, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b, e1)
    P = np.stack([e1, e2], axis=1)  # (3, 2)
    a1, a2 = f1 @ P, f2_in1 @ P  # (N, 2)
    p = a1[:, 0] ** 2 + a2[:, 0] ** 2
    s = a1[:, 1] ** 2 + a2[:, 1] ** 2
    q = a1[:, 0] * a1[:, 1] + a2[:, 0] * a2[:, 1]
    phi = 0.5 * np.arctan2(2.0 * q, p - s)  # direction of the largest eigenvalue
    n = np.stack([-np.sin(phi), np.cos(phi)], axis=1) @ P.T  # smallest eigenvalue, (N, 3)

    def project(f: np.ndarray) -> np.ndarray:
        g = f - np.einsum("ij,ij->i", f, n)[:, None] * n
        return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), _TINY)

    return project(f1), project(f2_in1), n


def triangulate_optimal(rays1, rays2, cam2_from_cam1, min_parallax_deg: float = 0.5
                        ) -> TwoViewTriangulation:
    """Angular-optimal two-view triangulation: correct the rays onto the epipolar plane that
    minimises eq. (11), then intersect them (midpoint). rays1, rays2 (N, 3); cam2_from_cam1 a :class:`Rigid3`,
    X2 = R X1 + t.

    The returned ``rays1``/``rays2`` are the corrected rays; the sum of squared sines of the
    corrections equals the angular error eq. (11) of the pair.
    """
    pose = _require_pose(cam2_from_cam1)
    f1, f2 = as_unit_rays(rays1, "rays1"), as_unit_rays(rays2, "rays2")
    if f1.shape != f2.shape:
        raise GeometryError(f"rays1 and rays2 differ in shape: {f1.shape} vs {f2.shape}")
    g1, g2, _ = epipolar_correction(f1, f2 @ pose.R, pose.center)
    return _two_view(g1, g2, pose, _validate_min_parallax(min_parallax_deg))


@dataclass(frozen=True)
class MultiViewTriangulation:
    """points (..., 3); depths (..., M) along each unit ray; masks (...,) bool."""

    points: np.ndarray
    depths: np.ndarray
    cheirality_mask: np.ndarray
    parallax_mask: np.ndarray

    @property
    def valid_mask(self) -> np.ndarray:
        return self.cheirality_mask & self.parallax_mask


def triangulate_midpoint_n(centers, directions, min_parallax_deg: float = 0.5
                           ) -> MultiViewTriangulation:
    """Least-squares point of M rays: argmin_X Σ |(I − d dᵀ)(X − c)|², batched.

    centers, directions (..., M, 3), all in one frame (directions need not be unit).
    The parallax test asks for the smallest eigenvalue of Σ (I − d dᵀ) to be at least
    1 − cos(min_parallax) (its value for two rays at that angle); ill-posed points are
    solved with a truncated pseudo-inverse and flagged, never NaN.
    """
    c = np.asarray(centers, dtype=float)
    d = np.asarray(directions, dtype=float)
    if c.shape != d.shape or c.ndim < 2 or c.shape[-1] != 3 or c.shape[-2] < 2:
        raise GeometryError(f"centers and directions must both be (..., M>=2, 3), got {c.shape}, {d.shape}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(d))):
        raise GeometryError("centers and directions must be finite")
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise GeometryError("directions contain zero vectors")
    d = d / norm
    proj = np.eye(3) - d[..., :, None] * d[..., None, :]  # (..., M, 3, 3)
    A = proj.sum(axis=-3)
    rhs = np.einsum("...mij,...mj->...i", proj, c)
    w, V = np.linalg.eigh(A)
    floor = _TINY * np.maximum(w[..., -1:], _TINY)
    inv_w = np.where(w > floor, 1.0 / np.maximum(w, floor), 0.0)
    X = np.einsum("...ij,...j,...kj,...k->...i", V, inv_w, V, rhs)
    depths = np.einsum("...mi,...mi->...m", X[..., None, :] - c, d)
    min_par = math.radians(_validate_min_parallax(min_parallax_deg))
    return MultiViewTriangulation(points=X, depths=depths,
                                  cheirality_mask=np.all(depths > 0, axis=-1),
                                  parallax_mask=(w[..., 0] >= max(1.0 - math.cos(min_par), _TINY)))

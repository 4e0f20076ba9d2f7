"""Rigid transforms named for what they map: ``cam2_from_cam1`` maps camera-1 coordinates to
camera-2 coordinates, X2 = R X1 + t (the R, t the command line reports), and compose like matrices:
``cam3_from_cam1 = cam3_from_cam2 @ cam2_from_cam1`` (COLMAP's ``Rigid3d``, ``cam_from_world``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.geometry.errors import GeometryError


@dataclass(frozen=True)
class Rigid3:
    """A rigid transform b_from_a: X_b = R X_a + t, R (3, 3) a rotation, t (3,)."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        R = np.array(self.R, dtype=float)
        t = np.array(self.t, dtype=float).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise GeometryError(f"Rigid3 needs R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise GeometryError("Rigid3 R and t must be finite")
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise GeometryError("Rigid3 R must be a rotation (orthonormal, det +1)")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def identity(cls) -> "Rigid3":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_axes_and_center(cls, axes, center) -> "Rigid3":
        """b_from_a of a frame b whose axes are the columns of ``axes`` (3, 3) (a_from_b's rotation) and
        whose origin is ``center`` (3,) in frame a: R = axesᵀ, t = −R center (a camera placed in the world
        gives cam_from_world)."""
        R = np.asarray(axes, dtype=float).T
        return cls(R, -R @ np.asarray(center, dtype=float))

    @classmethod
    def from_matrix(cls, M) -> "Rigid3":
        """From a (3, 4) or (4, 4) matrix [R | t]."""
        M = np.asarray(M, dtype=float)
        if M.shape not in ((3, 4), (4, 4)):
            raise GeometryError(f"a rigid transform matrix must be (3, 4) or (4, 4), got {M.shape}")
        return cls(M[:3, :3], M[:3, 3])

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R, self.t
        return M

    def apply(self, points) -> np.ndarray:
        """Points (..., 3) in frame a -> points (..., 3) in frame b."""
        return np.asarray(points, dtype=float) @ self.R.T + self.t

    def rotate(self, directions) -> np.ndarray:
        """Directions (rays) (..., 3) in frame a -> frame b (no translation)."""
        return np.asarray(directions, dtype=float) @ self.R.T

    def inverse(self) -> "Rigid3":
        """a_from_b: X_a = Rᵀ X_b − Rᵀ t."""
        return Rigid3(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: "Rigid3") -> "Rigid3":
        """c_from_a = c_from_b @ b_from_a."""
        if not isinstance(other, Rigid3):
            return NotImplemented
        return Rigid3(self.R @ other.R, self.R @ other.t + self.t)

    @property
    def center(self) -> np.ndarray:
        """Origin of frame b expressed in frame a (the camera centre of cam_from_world): −Rᵀ t."""
        return -self.R.T @ self.t

    def with_unit_translation(self) -> "Rigid3":
        """The same rotation with t scaled to unit norm (two-view results are known up to scale)."""
        n = float(np.linalg.norm(self.t))
        if n == 0:
            raise GeometryError("cannot normalise a zero translation")
        return Rigid3(self.R, self.t / n)


def relative_pose(cam1_from_world: Rigid3, cam2_from_world: Rigid3) -> Rigid3:
    """cam2_from_cam1 = cam2_from_world @ world_from_cam1: R = R2 R1ᵀ, t = t2 − R t1 (X2 = R X1 + t)."""
    R = cam2_from_world.R @ cam1_from_world.R.T
    return Rigid3(R, cam2_from_world.t - R @ cam1_from_world.t)


def camera_center(R, t) -> np.ndarray:
    """Camera centres (..., 3) = −Rᵀ t of cam_from_world poses R (..., 3, 3), t (..., 3)."""
    R, t = np.asarray(R, dtype=float), np.asarray(t, dtype=float)
    return -np.einsum("...ji,...j->...i", R, t)

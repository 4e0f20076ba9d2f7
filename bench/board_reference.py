"""An independent reference pose for the real pairs of ../shared/data/omni/ocamcalib_fisheye2: the checkerboard.

The board lies on the floor in every image. OpenCV finds its 6 x 8 inner corners
(``cv2.findChessboardCornersSB``, exhaustive, accuracy flags) in 14 of the 15 images; image 5 gives only a
5 x 8 subset, whose place on the board is ambiguous, so it has no reference. With OCamCalib's calibration
(``calib_results.txt``), each image's pose relative to the board (R_b, t_b: X_cam = R_b X_board + t_b) is
fitted by least squares on the angles between the corner rays and the directions to the grid points. The
grid is centred, so OpenCV's two possible corner orders (the board turned by 180 deg) differ by a
rotation F = diag(-1, -1, 1) of the board frame.

The relative rotation of a pair then follows as R_j F R_i^T (F or the identity, whichever is nearer).
It does not depend on any match or on the two-view pipeline. It assumes the board did not move between
the shots. On 6-15 and 4-9 it agrees with the rotation of the room's own matches within 0.17 deg; on
other pairs the two differ by 0.5-1.4 deg. So the board reference tells a right relative pose from a wrong
one at a few degrees, not at a tenth.

Run on its own (``.venv/bin/python bench/board_reference.py``) it prints, per image, whether the whole grid is
found and the angular RMS of the board pose fit.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from core.geometry.rotations import rotation_angle
from core.io.ocamcalib import read_ocamcalib

FISHEYE2 = Path(__file__).resolve().parents[2] / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
PATTERN = (6, 8)
#: the board turned by 180 deg about its normal (the other corner order of OpenCV)
FLIP = np.diag([-1.0, -1.0, 1.0])
#: a pair's rotation further than this (deg) from the board's is a wrong relative pose: the board reference
#: itself differs from the room's matches by up to 1.4 deg, wrong first models by 6-76 deg
WRONG_POSE_DEG = 5.0


def board_corners(gray: np.ndarray) -> np.ndarray | None:
    """The 48 inner corners (48, 2) [x, y] in OpenCV's order, or None when the whole 6 x 8 grid is not found."""
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, PATTERN, flags=flags)
    return corners.reshape(-1, 2).astype(float) if ok else None


def _grids() -> tuple[np.ndarray, np.ndarray]:
    """Centred grid points (48, 3) of the two row/column layouts OpenCV may report."""
    a = np.array([[x - 3.5, y - 2.5, 0.0] for y in range(6) for x in range(8)])
    b = np.array([[x - 2.5, y - 3.5, 0.0] for y in range(8) for x in range(6)])
    return a, b


def board_pose(rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, rms angle deg) of the board from the unit rays (48, 3) of its corners (X_cam = R X + t, grid
    units = squares): least squares on the cross products of the rays with the directions to the grid points,
    from four starting rotations and both layouts, the points in front of the camera."""
    best = None
    for grid in _grids():
        def residuals(x, grid=grid):
            p = grid @ Rotation.from_rotvec(x[:3]).as_matrix().T + x[3:]
            p /= np.linalg.norm(p, axis=1, keepdims=True)
            return np.cross(p, rays).ravel()

        for start in ((0, 0, 0), (np.pi, 0, 0), (0, np.pi, 0), (0, 0, np.pi)):
            sol = least_squares(residuals, np.array([*start, 0.0, 0.0, 5.0]))
            R = Rotation.from_rotvec(sol.x[:3]).as_matrix()
            in_front = np.all(np.einsum("ij,ij->i", grid @ R.T + sol.x[3:], rays) > 0)
            if in_front and (best is None or sol.cost < best[0]):
                best = (sol.cost, R, sol.x[3:].copy(), float(np.degrees(np.sqrt(np.mean(sol.fun ** 2)))))
    if best is None:
        raise ValueError("no board pose puts the corners in front of the camera")
    return best[1], best[2], best[3]


@lru_cache(maxsize=1)
def board_poses(folder: Path = FISHEYE2) -> dict[int, tuple[np.ndarray, np.ndarray, float]]:
    """Image number -> (R_b, t_b, rms deg) of the board under OCamCalib's calibration, for the images where
    the whole grid is found."""
    ocam = read_ocamcalib(folder / "calib_results.txt")
    out = {}
    for k in range(1, 16):
        gray = cv2.imread(str(folder / f"Fisheye2_{k}.jpg"), cv2.IMREAD_GRAYSCALE)
        corners = None if gray is None else board_corners(gray)
        if corners is not None:
            out[k] = board_pose(ocam.pixels_to_rays(corners))
    return out


def board_rotations(folder: Path = FISHEYE2) -> dict[int, np.ndarray]:
    """Image number -> board rotation R_b (3, 3) (:func:`board_poses`)."""
    return {k: pose[0] for k, pose in board_poses(folder).items()}


def rotation_error_deg(R_ij: np.ndarray, i: int, j: int) -> float:
    """Angle (deg) between a pair's relative rotation R_ij (X_j = R_ij X_i + t) and the board's, or NaN when
    image i or j has no board reference."""
    boards = board_rotations()
    if i not in boards or j not in boards or not np.all(np.isfinite(R_ij)):
        return float("nan")
    return min(float(np.degrees(rotation_angle(np.asarray(R_ij).T @ (boards[j] @ F @ boards[i].T))))
               for F in (np.eye(3), FLIP))


def main() -> None:
    poses = board_poses()
    for k in range(1, 16):
        if k in poses:
            print(f"image {k:2d}: 6 x 8 grid found, board pose fit RMS {poses[k][2]:.3f} deg, "
                  f"camera {np.linalg.norm(poses[k][1]):.1f} squares from the board centre")
        else:
            print(f"image {k:2d}: the whole 6 x 8 grid is not found: no reference")


if __name__ == "__main__":
    main()

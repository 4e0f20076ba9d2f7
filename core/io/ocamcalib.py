"""Reader of an OCamCalib ``calib_results.txt`` (Scaramuzza's polynomial omnidirectional model).

The file holds, after ``#`` comment lines: the DIRECT polynomial (count, then a0..aN; ``ss``),
the inverse polynomial (count, coefficients; unused here), the centre ``row col`` (0-based),
the affine parameters ``c d e`` and the image size ``height width``.

cam2world (OCamCalib): for a pixel (row, col), with A = [c d; e 1],
(xp, yp) = A⁻¹ (row − row_c, col − col_c), rho = |(xp, yp)|, ray ∝ (xp, yp, f(rho)),
f(rho) = Σ a_i rhoⁱ; the angle from the optical axis is atan2(rho, −f(rho)).
In our camera frame (x along image x = col, y along image y = row, z towards the scene, see the
command-line contract) the ray is ∝ (yp, xp, −f(rho)) -- a proper rotation of OCamCalib's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class OcamCalibCamera:
    """An OCamCalib calibration: ``pixels_to_rays`` like :class:`core.cameras.base.Camera`.

    poly (K,): direct polynomial a0..a(K-1); center_rc (2,): (row, col); affine (3,): (c, d, e);
    image_size (2,): (width, height); inverse_poly: world2cam's polynomial rho(theta) with theta =
    atan(z / |(x, y)|) in OCamCalib's frame (kept for reference; not used by ``pixels_to_rays``).
    """

    poly: tuple[float, ...]
    center_rc: tuple[float, float]
    affine: tuple[float, float, float]
    image_size: tuple[int, int]
    inverse_poly: tuple[float, ...] = ()

    def pixels_to_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) [x = col, y = row] -> unit rays (N, 3) in our camera frame."""
        p = np.atleast_2d(np.asarray(pixels, float))
        c, d, e = self.affine
        inv_det = 1.0 / (c - d * e)
        dr = p[:, 1] - self.center_rc[0]
        dc = p[:, 0] - self.center_rc[1]
        xp = inv_det * (dr - d * dc)
        yp = inv_det * (-e * dr + c * dc)
        rho = np.hypot(xp, yp)
        f = np.polynomial.polynomial.polyval(rho, np.asarray(self.poly))
        rays = np.stack([yp, xp, -f], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def theta_of_rho(self, rho: np.ndarray) -> np.ndarray:
        """Angle from the optical axis (radians) at the OCamCalib radius rho (px, after A⁻¹)."""
        rho = np.asarray(rho, float)
        return np.arctan2(rho, -np.polynomial.polynomial.polyval(rho, np.asarray(self.poly)))


def _numbers(path: Path, line: str, lineno: int) -> list[float]:
    try:
        return [float(v) for v in line.split()]
    except ValueError:
        raise InputError(f"{path}:{lineno}: expected numbers, got {line.strip()!r}") from None


def read_ocamcalib(path) -> OcamCalibCamera:
    """Parse ``calib_results.txt``; a malformed file raises :class:`InputError` naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    rows = [(i + 1, line) for i, line in enumerate(text.splitlines())
            if line.strip() and not line.lstrip().startswith("#")]
    if len(rows) < 5:
        raise InputError(f"{path}: expected 5 data lines (polynomial, inverse polynomial, centre, "
                         f"affine, image size), found {len(rows)}")
    values = [_numbers(path, line, n) for n, line in rows[:5]]
    names = ("direct polynomial", "inverse polynomial")
    for k in range(2):
        count = values[k][0] if values[k] else -1
        if count != int(count) or count < 1 or len(values[k]) != int(count) + 1:
            raise InputError(f"{path}:{rows[k][0]}: {names[k]} must be a count followed by that "
                             f"many coefficients")
    for k, (what, n) in enumerate((("centre", 2), ("affine parameters", 3), ("image size", 2)), 2):
        if len(values[k]) != n:
            raise InputError(f"{path}:{rows[k][0]}: {what} needs {n} numbers, got {len(values[k])}")
    c, d, e = values[3]
    if abs(c - d * e) < 1e-9:
        raise InputError(f"{path}:{rows[3][0]}: the affine matrix [c d; e 1] is singular")
    height, width = values[4]
    if height < 1 or width < 1:
        raise InputError(f"{path}:{rows[4][0]}: image size must be positive")
    return OcamCalibCamera(tuple(values[0][1:]), (values[2][0], values[2][1]), (c, d, e),
                           (int(width), int(height)), tuple(values[1][1:]))

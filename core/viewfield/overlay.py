"""Drawing a view-field ellipse over an image (for the app and for the docs)."""

from __future__ import annotations

import cv2
import numpy as np

from core.errors import InputError
from core.viewfield.precalibration import ViewField

_SHIFT = 4  # fractional bits of the sub-pixel polyline coordinates


def to_display(image) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8/uint16/float -> (H, W, 3) uint8 BGR (uint16 and float stretched
    between their 0.5 and 99.5 percentiles)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InputError(f"overlay needs an image of shape (H, W) or (H, W, 3), got {img.shape}")
    if img.dtype != np.uint8:
        f = img.astype(np.float32)
        lo, hi = np.percentile(f[::4, ::4], [0.5, 99.5])
        f = (f - lo) * (255.0 / max(float(hi - lo), 1e-12))
        img = np.clip(f, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img.copy()


def overlay(image, view_field: ViewField, color: tuple[int, int, int] = (0, 255, 0), thickness: int = 1,
            points: np.ndarray | None = None, max_width: int | None = None) -> np.ndarray:
    """The image (H, W, 3) uint8 BGR with the view-field ellipse (and its centre) drawn, sub-pixel.

    points (N, 2): boundary points to mark in red; max_width: downscale the result to at most this width.
    """
    out = to_display(image)
    ring = np.round(view_field.boundary(720) * (1 << _SHIFT)).astype(np.int32)
    cv2.polylines(out, [ring.reshape(-1, 1, 2)], True, color, thickness, cv2.LINE_AA, _SHIFT)
    c = np.round(np.asarray(view_field.center) * (1 << _SHIFT)).astype(np.int32)
    arm = 6 << _SHIFT
    cv2.line(out, (int(c[0] - arm), int(c[1])), (int(c[0] + arm), int(c[1])), color, thickness, cv2.LINE_AA, _SHIFT)
    cv2.line(out, (int(c[0]), int(c[1] - arm)), (int(c[0]), int(c[1] + arm)), color, thickness, cv2.LINE_AA, _SHIFT)
    if points is not None and len(points):
        for x, y in np.round(np.asarray(points, float) * (1 << _SHIFT)).astype(np.int32):
            cv2.circle(out, (int(x), int(y)), 1 << _SHIFT, (0, 0, 255), -1, cv2.LINE_AA, _SHIFT)
    if max_width is not None and out.shape[1] > max_width:
        f = max_width / out.shape[1]
        out = cv2.resize(out, (max_width, max(1, round(out.shape[0] * f))), interpolation=cv2.INTER_AREA)
    return out

"""The image of a line segment under a calibrated central camera (Mičušík–Pajdla §4.1, Bartoli–Sturm §2).

A 3D line and the camera centre span its interpretation plane; on the unit sphere of rays the line is the
great circle of that plane, and the camera maps the circle to a curve in the image (a conic for the
para-catadioptric camera, a general curve for a fish-eye). Between a segment's end points the image of the
line is the shorter great-circle arc between their rays (spherical linear interpolation,
:func:`core.geometry.sphere_lines.great_circle_arcs`), projected back.
"""

from __future__ import annotations

import numpy as np

from core.cameras.base import Camera
from core.geometry.sphere_lines import great_circle_arcs


def segment_images(camera: Camera, segments: np.ndarray, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The image curves (L, n, 2) px of segments (L, 4) [x0, y0, x1, y1] px under ``camera`` and a mask
    (L, n) of the samples that project into the view field (invisible samples hold the chord's pixel)."""
    seg = np.asarray(segments, float).reshape(-1, 4)
    if len(seg) == 0:
        return np.zeros((0, n, 2)), np.zeros((0, n), bool)
    rays = camera.pixels_to_rays(seg.reshape(-1, 2)).reshape(-1, 2, 3)
    arcs = great_circle_arcs(rays[:, 0], rays[:, 1], n)
    pixels, visible = camera.rays_to_pixels(arcs.reshape(-1, 3))
    pixels = pixels.reshape(len(seg), n, 2)
    visible = visible.reshape(len(seg), n) & np.all(np.isfinite(pixels), axis=2)
    s = np.linspace(0.0, 1.0, n)[None, :, None]
    chord = seg[:, None, :2] * (1.0 - s) + seg[:, None, 2:] * s
    return np.where(visible[..., None], pixels, chord), visible

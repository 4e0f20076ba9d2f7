"""Resampling an image through remap tables: bilinear or Lanczos, with anti-aliasing where the view shrinks it.

Where a view shrinks the input (``RemapTables.scale`` > 1 input pixels per output pixel), sampling the input
directly aliases: fine texture becomes moiré. The input is then sampled from a Gaussian pyramid (``cv2.pyrDown``:
level l is the image blurred and halved l times, its pixel x / 2^l is the input pixel x) at the level
log2(scale) chosen per output pixel, blending the two nearest levels linearly (trilinear mip-mapping), so that
each output pixel averages about the input pixels it covers. Where the view enlarges the image only level 0
is read, which is one ``cv2.remap``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from core.remap.tables import RemapError, RemapTables

METHODS = {"bilinear": cv2.INTER_LINEAR, "lanczos": cv2.INTER_LANCZOS4}
#: most pyramid levels used against aliasing (a view shrinking the image 256 times is blurred as if 256)
MAX_PYRAMID_LEVELS = 8


def pyramid_levels(tables: RemapTables) -> int:
    """How many pyramid levels above the input the tables read: ceil(log2 of the largest scale), 0 when the view
    nowhere shrinks the image."""
    top = tables.max_scale       # the scale is 1 outside the mask
    return 0 if top <= 1.0 else min(MAX_PYRAMID_LEVELS, math.ceil(math.log2(top) - 1e-9))


def _remap(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, interpolation: int) -> np.ndarray:
    if image.ndim == 3 and image.shape[2] > 4:  # cv2.remap takes at most 4 channels
        return np.stack([_remap(image[..., k], map_x, map_y, interpolation) for k in range(image.shape[2])], -1)
    return cv2.remap(image, map_x, map_y, interpolation, borderMode=cv2.BORDER_REPLICATE)


def remap_image(image: np.ndarray, tables: RemapTables, method: str = "bilinear", antialias: bool = True,
                fill=0) -> np.ndarray:
    """The view of ``image`` that ``tables`` describe.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array
        An input image of ``tables.image_size`` (W, H); any dtype cv2.remap takes (uint8, uint16, float32...).
    tables : RemapTables
        From :func:`core.remap.tables.remap_tables` (or the cache).
    method : "bilinear" or "lanczos"
        The interpolation (Lanczos: 8 x 8 taps, sharper, may ring; clipped to the dtype's range).
    antialias : bool
        Sample from the pyramid level of the local scale where the view shrinks the image (see the module).
    fill : number
        The value of the output pixels outside the mask (not seen by the camera).

    Returns
    -------
    (H_out, W_out) or (H_out, W_out, C) array of ``image``'s dtype.
    """
    if method not in METHODS:
        raise RemapError(f"resampling method must be one of {', '.join(METHODS)}, got {method!r}")
    image = np.asarray(image)
    W, H = tables.image_size
    if image.ndim not in (2, 3) or image.shape[:2] != (H, W):
        raise RemapError(f"the remap tables are for {W} x {H} px images, got an image of shape {image.shape}")
    interpolation = METHODS[method]
    levels = pyramid_levels(tables) if antialias else 0
    if levels == 0:
        out = _remap(image, tables.map_x, tables.map_y, interpolation)
    else:
        level = np.clip(np.log2(np.maximum(tables.scale, 1e-12)), 0.0, float(levels))
        acc = None
        pyramid_image = image
        for k in range(levels + 1):
            if k > 0:
                pyramid_image = cv2.pyrDown(pyramid_image)
            weight = np.clip(1.0 - np.abs(level - k), 0.0, 1.0).astype(np.float32)
            if not np.any(weight > 0):
                continue
            sampled = _remap(pyramid_image, tables.map_x / np.float32(2 ** k), tables.map_y / np.float32(2 ** k),
                             interpolation).astype(np.float32)
            w = weight if sampled.ndim == 2 else weight[..., None]
            acc = sampled * w if acc is None else acc + sampled * w
        out = acc
    if np.issubdtype(image.dtype, np.integer) and out.dtype != image.dtype:  # blended pyramid levels
        info = np.iinfo(image.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    out = out.astype(image.dtype, copy=False)
    mask = tables.mask if out.ndim == 2 else tables.mask[..., None]
    if fill == 0:  # one multiplication is about half the time of a masked copy (0.05 s for a 4096 x 2048 RGB view)
        np.multiply(out, mask, out=out)
    else:
        np.copyto(out, np.asarray(fill, out.dtype), where=~mask)
    return out

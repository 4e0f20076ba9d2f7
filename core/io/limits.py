"""The resource limits of every input, in one place (README "Limits", ``docs/conventions.md``).

Each limit is checked before the memory it guards is allocated: an image's pixel count from its header
before it is decoded (:mod:`core.io.images`), the side file's arrays from their npy headers inside the zip
before they are read (:mod:`core.io.project`), a JSON input's byte size before it is parsed and its counts
(images, matches) before arrays of them are built (``app/cli_io.py``). Above a limit the input is refused
with an :class:`InputError` naming the file, the value and the limit -- except matches above
:data:`MAX_MATCHES_PER_PAIR`, which are subsampled (:func:`subsample_matches`) with a warning.
With these limits no input file under 10 MB makes a command use more than 2 GB of memory.
"""

from __future__ import annotations

import numpy as np

from core.errors import InputError

#: most pixels (width x height) of one image; a decoded 8-bit BGR image of this size takes 360 MB
MAX_IMAGE_PIXELS = 120_000_000
#: most pixels along one side of an image (JPEG's own limit is 65535)
MAX_IMAGE_SIDE = 65_535
#: most bytes of a JSON input (MATCHES.json, PAIRS.json, project.json)
MAX_JSON_BYTES = 64 * 1024 * 1024
#: most images of one reconstruction (PAIRS.json n_images, a project's images)
MAX_IMAGES = 2_000
#: most tentative matches of one image pair; more are subsampled to this many (a warning says so)
MAX_MATCHES_PER_PAIR = 20_000
#: most bytes of all arrays of a project's side file (arrays.npz), uncompressed
MAX_ARRAYS_BYTES = 256 * 1024 * 1024
#: largest assumed pixel noise (--sigma-px), in pixels
MAX_SIGMA_PX = 100.0
#: match coordinates must lie within this many image sides of the image (a point far outside it is no pixel)
COORDINATE_MARGIN_SIDES = 10.0


def check_image_pixels(width: int, height: int, what: str) -> None:
    """Refuse a ``width`` x ``height`` image above :data:`MAX_IMAGE_PIXELS` or :data:`MAX_IMAGE_SIDE`.

    Raises :class:`InputError` naming ``what`` (the file or field), its size and the limit."""
    if max(width, height) > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise InputError(f"{what}: {width} x {height} px is larger than the limit of "
                         f"{MAX_IMAGE_PIXELS / 1e6:g} megapixels ({MAX_IMAGE_SIDE} px a side)")


def check_count(count: int, limit: int, what: str) -> None:
    """Refuse ``count`` above ``limit``: InputError naming ``what``, e.g. 'pairs file P: n_images'."""
    if count > limit:
        raise InputError(f"{what} = {count} is more than the limit of {limit}")


def subsample_matches(n: int, seed: int = 0, limit: int | None = None) -> np.ndarray | None:
    """Indices (sorted, ``limit`` of them, default :data:`MAX_MATCHES_PER_PAIR`) of a seeded uniform
    subsample of ``n`` matches, or None when ``n <= limit`` (all are kept). The same ``n`` and ``seed`` give
    the same subsample."""
    limit = MAX_MATCHES_PER_PAIR if limit is None else limit
    if n <= limit:
        return None
    return np.sort(np.random.default_rng(seed).choice(n, size=limit, replace=False))


def check_coordinates(values: np.ndarray, image_size: tuple[int, int], what: str) -> None:
    """Refuse pixel coordinates ``values`` (N, 2k) (x, y, x, y, ...) farther than
    :data:`COORDINATE_MARGIN_SIDES` image sides outside an image of ``image_size`` (W, H):
    InputError naming ``what``, the row, the column and the value."""
    values = np.asarray(values, float)
    if values.size == 0:
        return
    margin = COORDINATE_MARGIN_SIDES * max(image_size)
    sides = np.tile(np.asarray(image_size, float), values.shape[1] // 2)
    bad = (values < -margin) | (values > sides + margin)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(f"{what}[{row}][{col}] = {values[row, col]:g} lies far outside the "
                         f"{image_size[0]} x {image_size[1]} image (more than {COORDINATE_MARGIN_SIDES:g} "
                         f"image sides)")


def check_view_field_in_image(center, semi_axes, image_size: tuple[int, int], what: str) -> None:
    """Refuse a view-field ellipse that cannot belong to an image of ``image_size`` (W, H) px: its centre
    ``center`` (x, y) outside the image, or a semi-axis (``semi_axes``, px) below 1 px or above
    :data:`COORDINATE_MARGIN_SIDES` image sides. InputError naming ``what`` and the value."""
    w, h = image_size
    cx, cy = (float(v) for v in center)
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise InputError(f"{what}.center: ({cx:g}, {cy:g}) lies outside the {w} x {h} image")
    top = COORDINATE_MARGIN_SIDES * max(w, h)
    if not all(1.0 <= float(a) <= top for a in semi_axes):
        raise InputError(f"{what}.semi_axes: [{', '.join(f'{float(a):g}' for a in semi_axes)}] must be "
                         f"between 1 and {top:g} px for a {w} x {h} image")

"""Remap tables: for every pixel of a virtual view (:mod:`core.remap.views`) the input pixel of its ray.

A view gives each output pixel a unit ray in the camera frame; the calibrated camera sends the ray to the input
pixel that sees it, through the model's theta(r) and the view field's precalibration u = A (p - c), eq. (4)
(``core/viewfield/precalibration.py``): p = c + A^-1 r(theta) (x, y) / |(x, y)|. The result is what OpenCV's
``cv2.remap`` takes, two float32 maps, with a mask of the output pixels the camera does not see (outside the
view field, or outside the input image) and the local scale that :func:`core.remap.resample.remap_image` uses
against aliasing.

Central cameras (:class:`core.cameras.base.Camera`, any model of ``core/cameras/registry.py``): r(theta) is the
inverse of the model's own theta(r), tabulated at :data:`RADIUS_SAMPLES` radii from 0 to r_max and interpolated
linearly (theta(r) is strictly increasing on the view field): 4 M rays cost two array passes instead of an
iterative inverse per ray, and the pixels agree with ``Camera.rays_to_pixels`` to 2e-4 px (float32 rounding)
(``tests/core/remap/test_tables.py``).

Noncentral cameras (:class:`NoncentralCamera`, the lens + mirror of eq. (24), ``core/cameras/noncentral``) have
no single centre: each pixel has its own ray (a point on the mirror and a direction). The view is then made for
points at infinity: an output ray d is sent to the pixel whose reflected ray has the direction d (its point on
the mirror ignored), found by Gauss-Newton on p(u) - d from the central approximation of §5.1. Rays are in the
mirror frame (z the mirror axis towards the lens).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.noncentral.model import MIRROR_FROM_CENTRAL, NoncentralCatadioptric, central_approximation
from core.errors import InputError
from core.io.limits import check_image_pixels
from core.remap.views import View

#: radii at which theta(r) is tabulated to invert it (interpolation error at most 4e-7 px against every model's
#: r_of_theta, r_max = 500 px)
RADIUS_SAMPLES = 16385
#: output rows computed at once (bounds the float64 temporaries to about 80 MB for a 4096-pixel-wide view)
ROWS_PER_CHUNK = 128
#: Gauss-Newton iterations and the angular tolerance (rad) of the noncentral inverse
NONCENTRAL_ITERATIONS = 12
NONCENTRAL_TOLERANCE_RAD = 1e-6
#: output pixels between the samples of the local scale
SCALE_STRIDE = 4
#: version of the tables' computation, part of the cache key (bump when the maps change)
TABLES_VERSION = 1


class RemapError(InputError):
    """Remap tables that cannot be made or read (the message names the value or file)."""


@dataclass(frozen=True, eq=False)
class NoncentralCamera:
    """A noncentral lens + mirror camera (eq. 24) with its parameter vector (P,), as :func:`remap_tables`
    takes it; ``model.image_size`` (W, H), when set, bounds the pixels it sees."""

    model: NoncentralCatadioptric
    params: np.ndarray

    def __post_init__(self) -> None:
        params = np.array(self.model.validate(self.params), float)
        params.setflags(write=False)
        object.__setattr__(self, "params", params)

    def to_dict(self) -> dict:
        m = self.model
        return {"noncentral": {"mirror": m.mirror, "lens": m.lens, "rim_radius": repr(float(m.rim_radius)),
                               "image_size": list(m.image_size) if m.image_size else None},
                "params": [float(v) for v in self.params]}


@dataclass(frozen=True, eq=False)
class RemapTables:
    """The maps of one view of one camera for input images of ``image_size`` (W, H) px.

    map_x, map_y : (H_out, W_out) float32, the input pixel (x right, y down, (0, 0) the centre of the top-left
        pixel) seen by each output pixel: ``cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR)``.
    mask : (H_out, W_out) bool, True where the camera sees the output pixel's ray inside its view field and the
        input pixel lies in the image (-0.5 .. W - 0.5, -0.5 .. H - 0.5); map values elsewhere are -1.
    scale : (H_out, W_out) float32, input pixels per output pixel (the longer of the map's derivatives along the
        output x and y): above 1 the view shrinks the image there.
    key : the hash of camera, view and image size (:func:`tables_key`) the tables were made for.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    mask: np.ndarray
    scale: np.ndarray
    image_size: tuple[int, int]
    key: str

    @property
    def output_size(self) -> tuple[int, int]:
        """(W, H) of the output image, pixels."""
        return self.map_x.shape[1], self.map_x.shape[0]

    @cached_property
    def max_scale(self) -> float:
        """The largest input pixels per output pixel of the seen pixels (1 where none is seen)."""
        return float(self.scale.max()) if self.scale.size else 1.0

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.map_x, self.map_y, self.mask, self.scale))


def describe(camera: Camera | NoncentralCamera) -> dict:
    """The camera as JSON (``Camera.to_dict`` or :meth:`NoncentralCamera.to_dict`)."""
    if isinstance(camera, (Camera, NoncentralCamera)):
        return camera.to_dict()
    raise RemapError(f"remap tables need a Camera or a NoncentralCamera, got {type(camera).__name__}")


def tables_key(camera: Camera | NoncentralCamera, view: View, image_size: tuple[int, int]) -> str:
    """sha256 (hex) of the camera, the view and the input image size: equal keys, equal tables."""
    doc = {"version": TABLES_VERSION, "camera": describe(camera), "view": view.to_dict(),
           "image_size": [int(v) for v in image_size]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise RemapError(f"image_size must be two positive integers (W, H), got {image_size!r}") from None
    if w < 1 or h < 1:
        raise RemapError(f"image_size must be two positive integers (W, H), got {image_size!r}")
    check_image_pixels(w, h, "image_size")
    return w, h


class _RadiusOfTheta:
    """r(theta) of a central camera by linear interpolation in the model's own theta(r), 0 <= r <= r_max."""

    def __init__(self, camera: Camera) -> None:
        model, params = camera.model, camera.params
        r_top = min(camera.r_max, model.r_limit(params) * (1 - 1e-12))
        self.r = np.linspace(0.0, r_top, RADIUS_SAMPLES)
        self.theta = model.theta(self.r, params)
        if not (np.all(np.isfinite(self.theta)) and np.all(np.diff(self.theta) > 0)):
            raise RemapError(f"camera {model.name} {np.round(params, 6).tolist()}: theta(r) is not strictly "
                             f"increasing on 0 .. {r_top:.1f} px, so it cannot be inverted")
        self.theta_rim = float(self.theta[-1])

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        return np.interp(theta, self.theta, self.r)


def _central_pixels(camera: Camera, inverse: _RadiusOfTheta, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays (N, 3) -> input pixels (N, 2) and visibility (N,): theta <= theta(r_max), eq. (4) backwards."""
    x, y, z = rays[:, 0], rays[:, 1], rays[:, 2]
    rho = np.hypot(x, y)
    theta = np.arctan2(rho, z)
    with np.errstate(invalid="ignore"):
        visible = theta <= inverse.theta_rim * (1 + 1e-12)      # False for NaN rays
    r = inverse(np.where(visible, theta, 0.0))
    on_axis = rho <= 1e-15
    scale = r / np.where(on_axis, 1.0, rho)
    ux, uy = np.where(on_axis, r, x * scale), np.where(on_axis, 0.0, y * scale)
    # p = c + A^-1 u, eq. (4) backwards, written out: a (N, 2) @ (2, 2) product is several times slower
    A_inv, (cx, cy) = camera.view_field.A_inv, camera.view_field.center
    pixels = np.stack([cx + A_inv[0, 0] * ux + A_inv[0, 1] * uy, cy + A_inv[1, 0] * ux + A_inv[1, 1] * uy], axis=1)
    return pixels, visible


def _noncentral_pixels(camera: NoncentralCamera, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directions (N, 3) in the mirror frame -> the pixels (N, 2) whose reflected rays have them, visibility (N,).

    Gauss-Newton on e(u) = p(u) - d, ∂e/∂u by central differences, started at the central approximation."""
    model, params = camera.model, camera.params
    finite = np.all(np.isfinite(rays), axis=1)
    d = np.where(finite[:, None], rays, [0.0, 0.0, 1.0])
    central = central_approximation(model, params)
    u, _ = central.rays_to_pixels(d @ MIRROR_FROM_CENTRAL)

    def directions(pixels):
        out = model.backproject(pixels, params, bounded=False)
        return out.directions, out.valid

    step = 1e-3
    for _ in range(NONCENTRAL_ITERATIONS):
        p, ok = directions(u)
        e = p - d
        J = np.stack([(directions(u + [step, 0.0])[0] - directions(u - [step, 0.0])[0]) / (2 * step),
                      (directions(u + [0.0, step])[0] - directions(u - [0.0, step])[0]) / (2 * step)], axis=2)
        JtJ = np.einsum("nki,nkj->nij", J, J)
        g = np.einsum("nki,nk->ni", J, e)
        det = JtJ[:, 0, 0] * JtJ[:, 1, 1] - JtJ[:, 0, 1] * JtJ[:, 1, 0]
        good = ok & np.isfinite(det) & (np.abs(det) > 1e-30)
        det = np.where(good, det, 1.0)
        du = -np.stack([JtJ[:, 1, 1] * g[:, 0] - JtJ[:, 0, 1] * g[:, 1],
                        JtJ[:, 0, 0] * g[:, 1] - JtJ[:, 1, 0] * g[:, 0]], axis=1) / det[:, None]
        norm = np.linalg.norm(du, axis=1, keepdims=True)
        u = u + np.where(good[:, None], du * np.minimum(1.0, 50.0 / np.maximum(norm, 1e-300)), 0.0)
    p, _ = directions(u)
    seen = model.backproject(u, params, bounded=True).valid
    angle = np.linalg.norm(np.cross(p, d), axis=1)
    visible = finite & seen & (angle < NONCENTRAL_TOLERANCE_RAD) & (np.sum(p * d, axis=1) > 0)
    return u, visible


def _local_scale(map_x: np.ndarray, map_y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Input pixels per output pixel (H, W): the longer of |∂map/∂x| and |∂map/∂y|, each the smaller of its
    forward and backward difference (a jump of the map, e.g. at a panorama's seam, is not a scale), measured
    every :data:`SCALE_STRIDE` output pixels and interpolated between; 1 outside the mask."""
    s = SCALE_STRIDE
    mx = np.where(mask[::s, ::s], map_x[::s, ::s], np.nan)
    my = np.where(mask[::s, ::s], map_y[::s, ::s], np.nan)
    scale = np.full(mx.shape, np.nan, np.float32)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            if mx.shape[axis] < 2:
                continue
            step = np.hypot(np.diff(mx, axis=axis), np.diff(my, axis=axis)) / s
            lo = [slice(None), slice(None)]
            hi = [slice(None), slice(None)]
            lo[axis], hi[axis] = slice(1, None), slice(None, -1)
            one_sided = np.full(mx.shape, np.nan, np.float32)
            one_sided[tuple(lo)] = step                                   # backward differences
            one_sided[tuple(hi)] = np.fmin(one_sided[tuple(hi)], step)    # and forward ones
            scale = np.fmax(scale, one_sided)
    scale = np.where(np.isfinite(scale), scale, 1.0).astype(np.float32)
    H, W = map_x.shape
    full = scale if scale.shape == (H, W) else cv2.resize(scale, (W, H), interpolation=cv2.INTER_LINEAR)
    return np.where(mask, full, 1.0).astype(np.float32)


def remap_tables(camera: Camera | NoncentralCamera, view: View, image_size: tuple[int, int]) -> RemapTables:
    """The remap tables of ``view`` through ``camera`` for input images of ``image_size`` (W, H) px.

    Parameters
    ----------
    camera : Camera or NoncentralCamera
        Central: any registry model in its view field (pixels (N, 2) <-> unit rays (N, 3)). Noncentral: the view
        is for points at infinity (each output ray goes to the pixel whose reflected direction it is).
    view : PerspectiveView, EquirectangularView, CylindricalView or CubemapView
        The virtual camera, its rays in the camera frame (:mod:`core.remap.views`).
    image_size : (W, H)
        Size of the input images, pixels (the view field's pixels).

    Returns
    -------
    RemapTables
        float32 maps (H_out, W_out) for ``cv2.remap``, the mask and the local scale. A pure function of its
        arguments; :func:`core.remap.cache.cached_remap_tables` keeps the result.
    """
    W, H = _check_image_size(image_size)
    key = tables_key(camera, view, (W, H))
    W_out, H_out = view.output_size
    map_x = np.empty((H_out, W_out), np.float32)     # every row is filled below
    map_y = np.empty((H_out, W_out), np.float32)
    mask = np.empty((H_out, W_out), bool)
    inverse = _RadiusOfTheta(camera) if isinstance(camera, Camera) else None
    for r0 in range(0, H_out, ROWS_PER_CHUNK):
        r1 = min(H_out, r0 + ROWS_PER_CHUNK)
        rays = view.rays(r0, r1).reshape(-1, 3)
        if inverse is not None:
            pixels, visible = _central_pixels(camera, inverse, rays)
        else:
            pixels, visible = _noncentral_pixels(camera, rays)
        visible &= ((pixels[:, 0] >= -0.5) & (pixels[:, 0] <= W - 0.5)
                    & (pixels[:, 1] >= -0.5) & (pixels[:, 1] <= H - 0.5))
        block = (r1 - r0, W_out)
        mask[r0:r1] = visible.reshape(block)
        map_x[r0:r1] = np.where(visible, pixels[:, 0], -1.0).reshape(block)
        map_y[r0:r1] = np.where(visible, pixels[:, 1], -1.0).reshape(block)
    scale = _local_scale(map_x, map_y, mask)
    for a in (map_x, map_y, mask, scale):
        a.setflags(write=False)
    return RemapTables(map_x, map_y, mask, scale, (W, H), key)

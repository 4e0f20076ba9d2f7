"""A zoo of wide-angle lenses for the view-field bench: rendered images of a textured room, several views per lens.

The room is the box of :class:`core.synthetic.scenes.RoomGeometry` (world frame X right, Y down, Z forward),
ray-cast into cube maps by :func:`room_cubemap` (numpy only: walls with random coloured patches and a grey,
low-contrast carpet running up the lower 0.8 m of the walls and over the floor), then resampled through each
lens by :func:`core.synthetic.render.resample_cubemap`. The sensor adds, in this order: a Gaussian optical blur
(sigma 0.7 px, which also anti-aliases the rim of the one-ray-per-pixel resampling), vignetting to ``vignetting`` of the centre's brightness at r_max (quadratic in the precalibrated
radius, eq. 4), the lens's static occluders (the camera's own reflection in a hyperbolic mirror: a dark disc),
veiling glare (GLARE_GREY, everywhere), Gaussian noise and 8-bit quantisation. The cases (:func:`lens_zoo`) are a circle inside the frame, a circle
clipped top and bottom with the carpet at the rim, a circle clipped on all four sides, a full-frame diagonal
fish-eye without a boundary, an elliptical para-catadioptric image and a hyperbolic mirror, each at any
resolution (the geometry scales with the image).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.synthetic.render import FACE_FROM_CUBE, resample_cubemap, subpixel_offsets
from core.synthetic.scenes import RoomGeometry
from core.synthetic.sequences import rotation_about
from core.viewfield.precalibration import ViewField

#: texels per metre of the room's textures
TEXELS_PER_METRE = 120
#: height (m) of the grey carpet up the walls
CARPET_HEIGHT = 0.8
#: grey level of the carpet (BGR, 0-255): dark and nearly uniform
CARPET_GREY = 40
#: veiling glare (grey levels) added everywhere, also outside the view field
GLARE_GREY = 8.0


def _surface_texture(rng: np.random.Generator, width_m: float, height_m: float, carpet_rows: int) -> np.ndarray:
    """A wall (H, W, 3) uint8: a tinted base with random rectangles, discs and lines; the last ``carpet_rows``
    rows are the carpet (grey with +-6 levels of fine noise)."""
    w, h = max(8, int(width_m * TEXELS_PER_METRE)), max(8, int(height_m * TEXELS_PER_METRE))
    base = rng.uniform(90, 230, 3)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = base.astype(np.uint8)
    for _ in range(int(25 * width_m * height_m)):
        colour = tuple(int(v) for v in rng.uniform(0, 255, 3))
        x, y, s = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(4, 40))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + s, y + int(s * rng.uniform(0.4, 1.6))), colour, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), s // 2, colour, -1, cv2.LINE_AA)
        else:
            cv2.line(img, (x, y), (x + int(rng.integers(-60, 60)), y + int(rng.integers(-60, 60))), colour, 2,
                     cv2.LINE_AA)
    if carpet_rows > 0:
        carpet_rows = min(carpet_rows, h)
        img[h - carpet_rows:] = (CARPET_GREY + rng.normal(0, 3, (carpet_rows, w, 1))).clip(0, 255).astype(np.uint8)
    return img


def room_textures(room: RoomGeometry, seed: int) -> list[np.ndarray]:
    """Textures of the six surfaces X-, X+, Y- (ceiling), Y+ (floor, all carpet), Z-, Z+ (H, W, 3) uint8."""
    rng = np.random.default_rng(seed)
    w, h, d = room.width, room.height, room.depth
    carpet = int(CARPET_HEIGHT * TEXELS_PER_METRE)
    return [_surface_texture(rng, d, h, carpet), _surface_texture(rng, d, h, carpet),
            _surface_texture(rng, w, d, 0), _surface_texture(rng, w, d, max(8, int(d * TEXELS_PER_METRE))),
            _surface_texture(rng, w, h, carpet), _surface_texture(rng, w, h, carpet)]


def _texels(texture: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear texels (N, 3) of texture (H, W, 3) at (x, y) (N,) (maps padded to rows of 4096: OpenCV's limit)."""
    n, cols = len(x), 4096
    rows = max(1, -(-n // cols))
    mx, my = np.zeros(rows * cols, np.float32), np.zeros(rows * cols, np.float32)
    mx[:n], my[:n] = x, y
    out = cv2.remap(texture, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n]


#: per wall axis (X, Y, Z): the world axes along the texture's columns and rows (rows run down, +Y, on walls)
_TEXTURE_AXES = ((2, 1), (0, 2), (0, 1))


def room_colours(room: RoomGeometry, textures: list[np.ndarray], centre: np.ndarray,
                 directions: np.ndarray) -> np.ndarray:
    """Colours (N, 3) float32 of the room's walls hit by the rays from ``centre`` (3,) along ``directions``
    (N, 3) (world frame, any length, none zero), by casting each ray to the box's walls (bilinear texels of
    ``textures``, :func:`room_textures`). A wall's texture has its rows running from the ceiling (row 0) to
    the floor. InputError if ``centre`` is not inside the room."""
    half = np.array([room.width, room.height, room.depth]) / 2
    c = np.asarray(centre, float)
    if np.any(np.abs(c) >= half):
        raise InputError(f"the cube-map centre {c.tolist()} must lie inside the room (half extents {half.tolist()})")
    d = np.asarray(directions, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(d > 0, (half - c) / d, np.where(d < 0, (-half - c) / d, np.inf))
    axis = np.argmin(t_axis, axis=1)
    t = t_axis[np.arange(len(d)), axis]
    hit = c + t[:, None] * d
    out = np.zeros((len(d), 3), np.float32)
    for ax in range(3):
        for positive in (False, True):
            sel = (axis == ax) & ((d[:, ax] > 0) == positive)
            if not np.any(sel):
                continue
            tex = textures[2 * ax + int(positive)]
            th, tw = tex.shape[:2]
            u_ax, v_ax = _TEXTURE_AXES[ax]
            mx = ((hit[sel, u_ax] + half[u_ax]) / (2 * half[u_ax]) * (tw - 1)).astype(np.float32)
            my = ((hit[sel, v_ax] + half[v_ax]) / (2 * half[v_ax]) * (th - 1)).astype(np.float32)
            out[sel] = _texels(tex, mx, my)
    return out


def room_cubemap(room: RoomGeometry, textures: list[np.ndarray], centre: np.ndarray, face_size: int,
                 supersample: int = 1) -> np.ndarray:
    """Cube-map faces (6, S, S, 3) uint8 of the room seen from ``centre`` (3,) (the convention of
    :mod:`core.synthetic.render`): the :func:`room_colours` of each face pixel's ray, or with ``supersample`` n > 1
    the mean over the rays of n sub-pixel offsets (:func:`core.synthetic.render.subpixel_offsets`): one ray per
    pixel puts the room's edges, along the faces' pixel grid, on the nearest pixel boundary."""
    S = int(face_size)
    f, pc = S / 2.0, (S - 1) / 2.0
    gx, gy = np.meshgrid(np.arange(S, dtype=float), np.arange(S, dtype=float), indexing="xy")
    offsets = subpixel_offsets(supersample)
    faces = np.zeros((6, S, S, 3), np.uint8)
    for k in range(6):
        total = np.zeros((S * S, 3), np.float32)
        for dx, dy in offsets:
            q = np.stack([(gx + dx - pc) / f, (gy + dy - pc) / f, np.ones_like(gx)], axis=-1).reshape(-1, 3)
            total += room_colours(room, textures, centre, q @ FACE_FROM_CUBE[k])   # FACE_FROM_CUBE^T q, row-wise
        faces[k] = np.rint(total / len(offsets)).reshape(S, S, 3).clip(0, 255).astype(np.uint8)
    return faces


@dataclass(frozen=True)
class LensCase:
    """One lens of the zoo: its camera (model, parameters, view field = the truth), the image size (W, H), the
    vignetting (brightness at r_max relative to the centre), the radius of the static dark disc at the centre as
    a fraction of r_max (0: none), and whether its boundary is in view at all."""

    name: str
    camera: Camera
    image_size: tuple[int, int]
    vignetting: float = 0.5
    dark_disc: float = 0.0
    boundary_visible: bool = True


def lens_zoo(width: int = 640) -> list[LensCase]:
    """The six lenses of the zoo for images ``width`` px wide (4:3); lengths scale with the width."""
    if not (isinstance(width, int) and width >= 160):
        raise InputError(f"width must be an integer >= 160 px, got {width!r}")
    s = width / 640.0
    W, H = width, round(width * 3 / 4)
    cx, cy = (W - 1) / 2 + 3.3 * s, (H - 1) / 2 - 2.1 * s      # the lens sits a little off the frame centre

    def linear(r_max: float, fov_deg: float) -> tuple:
        return make_model("fisheye_linear"), np.array([math.radians(fov_deg / 2) / r_max])

    cases = []
    model, p = linear(225 * s, 185.0)
    cases.append(LensCase("circle inside", Camera(model, p, ViewField.circle(cx, cy, 225 * s)), (W, H)))
    # the held-back camera of issue 16 at half size: r = 280 px on 640 x 480, 200 degrees, carpet to the rim
    model, p = linear(280 * s, 200.0)
    cases.append(LensCase("clipped top/bottom, carpet at the rim", Camera(model, p, ViewField.circle(cx, cy, 280 * s)),
                          (W, H), vignetting=0.35))
    model, p = linear(350 * s, 200.0)
    cases.append(LensCase("clipped on four sides", Camera(model, p, ViewField.circle(cx, cy, 350 * s)), (W, H)))
    model, p = linear(420 * s, 200.0)
    cases.append(LensCase("full-frame diagonal", Camera(model, p, ViewField.circle(cx, cy, 420 * s)), (W, H),
                          boundary_visible=False))
    a_para = 220 * s / math.tan(math.radians(105) / 2)
    cases.append(LensCase("elliptical para-catadioptric",
                          Camera(make_model("paracatadioptric"), np.array([a_para]),
                                 ViewField((cx, cy), (220 * s, 220 * s / 1.06), 25.0)), (W, H), vignetting=0.7))
    xi, theta_max, r_h = 0.8, math.radians(110), 220 * s
    gamma = r_h * (math.cos(theta_max) + xi) / math.sin(theta_max)
    cases.append(LensCase("hyperbolic mirror, own reflection", Camera(make_model("hyperbolic"), np.array([xi, gamma]),
                          ViewField.circle(cx, cy, r_h)), (W, H), vignetting=0.7, dark_disc=0.2))
    return cases


def zoo_poses(n_views: int, seed: int, room: RoomGeometry = RoomGeometry()) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n_views`` (centre (3,), world_from_cam (3, 3)) moving through the room: centres 1.0-1.6 m above the
    floor at least 0.8 m from the walls, random heading, pitched 0-35 degrees down, rolled up to 10 degrees."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_views):
        centre = np.array([rng.uniform(-room.width / 2 + 0.8, room.width / 2 - 0.8),
                           room.height / 2 - rng.uniform(1.0, 1.6),
                           rng.uniform(-room.depth / 2 + 0.8, room.depth / 2 - 0.8)])
        R = (rotation_about([0, 1.0, 0], rng.uniform(0, 2 * np.pi))
             @ rotation_about([1.0, 0, 0], -math.radians(rng.uniform(0, 35)))
             @ rotation_about([0, 0, 1.0], math.radians(rng.uniform(-10, 10))))
        out.append((centre, R))
    return out


#: the smallest and the largest cube-map face (px) of :func:`cubemap_face_size`
MIN_FACE, MAX_FACE = 128, 2048


def cubemap_face_size(camera: Camera) -> int:
    """The cube-map face size S (px, a power of 2 in [MIN_FACE, MAX_FACE]) that samples the scene at least as
    finely as ``camera``'s image does: a face of S px spans 90 deg with S / 2 px per radian at its centre, the lens
    has 1 / θ'(r) px per radian along the radius and r / sin θ(r) across it (eq. 18), largest at the rim of a
    fish-eye beyond 180 deg. A coarser cube map makes the image a magnified interpolation of it, whose features
    the detector places off their true rays: the clipped 200 deg lens of :func:`lens_zoo` at 480 px (up to 213
    px/rad) rendered from 128 px faces (64 px/rad) gave a many-view θ(r) 1.15 / 1.55 deg off (median / max
    within 0.95 r_max), from 512 px faces 0.06 / 0.13 deg, the view field alike."""
    r = np.linspace(0.02, 1.0, 200) * camera.r_max
    theta = camera.theta_of_r(r)
    radial = np.gradient(r) / np.maximum(np.gradient(theta), 1e-12)
    across = r / np.maximum(np.sin(np.minimum(theta, math.radians(175.0))), 1e-12)
    finest = float(np.max(np.maximum(radial, across)))
    return int(min(MAX_FACE, max(MIN_FACE, 2 ** math.ceil(math.log2(2.0 * finest)))))


def render_lens_views(case: LensCase, n_views: int = 8, seed: int = 0, noise_grey: float = 3.0,
                      room: RoomGeometry = RoomGeometry(), face_size: int | None = None,
                      face_supersample: int = 1, supersample: int = 1) -> list[np.ndarray]:
    """``n_views`` images (H, W, 3) uint8 BGR of the room through ``case``'s lens (see the module docstring);
    seeded: the same seed gives the same images. ``face_size``: of the cube maps (px), None: as fine as the
    lens (:func:`cubemap_face_size`); a coarser one is faster and serves tests of the view field, whose rim it
    does not move, but not a calibration. ``face_supersample``: the faces' rays per pixel (:func:`room_cubemap`;
    1, the default, keeps the zoo's images as they were). ``supersample``: k x k rays per image pixel, averaged
    (:func:`core.synthetic.render.resample_cubemap`; 1, the default: one ray through each pixel centre)."""
    textures = room_textures(room, seed)
    W, H = case.image_size
    vf = case.camera.view_field
    face = cubemap_face_size(case.camera) if face_size is None else int(face_size)
    if face < 8:
        raise InputError(f"face_size must be an integer >= 8 px, got {face_size!r}")
    rng = np.random.default_rng(seed + 1)
    gain = vignetting_gain(vf, (W, H), case.vignetting)
    if case.dark_disc > 0:
        gx, gy = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float), indexing="xy")
        r = vf.precalibrated_radius(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(H, W) / vf.r_max
        disc = r < case.dark_disc
    images = []
    for centre, R in zoo_poses(n_views, seed, room):
        faces = room_cubemap(room, textures, centre, face, face_supersample)
        img = resample_cubemap(faces, case.camera, (W, H), cube_from_cam=R,
                               supersample=supersample).image.astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), 0.7) * gain[..., None]
        if case.dark_disc > 0:
            img[disc] = 18.0
        images.append(sensor_readout(img, rng, noise_grey))
    return images


def vignetting_gain(view_field: ViewField, image_size: tuple[int, int], vignetting: float) -> np.ndarray:
    """The sensor's vignetting (H, W) for an image of ``image_size`` (W, H) px: 1 at the view field's centre,
    falling quadratically in the precalibrated radius (eq. 4) to ``vignetting`` at r_max and beyond."""
    W, H = (int(v) for v in image_size)
    gx, gy = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float), indexing="xy")
    r = view_field.precalibrated_radius(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(H, W) / view_field.r_max
    return 1.0 - (1.0 - float(vignetting)) * np.minimum(r, 1.0) ** 2


def sensor_readout(image: np.ndarray, rng: np.random.Generator, noise_grey: float) -> np.ndarray:
    """The sensor's last steps on an image (H, W, 3) float of the light it receives (blurred and vignetted):
    veiling glare (GLARE_GREY everywhere), Gaussian noise of ``noise_grey`` grey levels from ``rng`` and 8-bit
    quantisation (uint8)."""
    img = np.asarray(image, float) + (GLARE_GREY + rng.normal(0, noise_grey, np.shape(image)))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)

"""Render cube maps of the textured synthetic room with VTK (pyvista, off-screen).

Outside ``core`` on purpose: core may not import VTK (import-linter). The cube-map convention (face order,
face frames, pixel grid, depth = z along the face axis) is the one of :mod:`core.synthetic.render`, so that
``core.synthetic.resample_cubemap`` turns these faces into the image of any registry camera.

The room is :class:`core.synthetic.scenes.RoomGeometry` (world frame X right, Y down, Z forward): six textured
walls (random patches, posters, text), a parquet floor, a door with its frame, a window with a mullion cross
and a table. Every surface is drawn unlit (``lighting=False``) so its colour does not depend on the viewpoint,
which keeps the renders photo-consistent between camera positions.

Sub-pixel truth (measured by bench/render_truth.py against the room's true edges and the walls' exact depth):
VTK's 90-degree face with focal S / 2 puts its pixel centres where the convention says (principal point within
0.005 px, focal within 3e-5, not flipped), but a face rendered with one sample per pixel places every geometric
edge on the pixel boundary nearest to it. The room's edges are parallel to the cube's axes, so their images in
the faces are straight lines along the pixel grid (or through the face centre) and that rounding is the same all
along an edge: up to half a face pixel, the whole edge shifted. :class:`CubemapRenderer` therefore averages
``supersample`` renders per face whose pixel centres are moved by sub-pixel offsets in an n-rooks pattern (no two
offsets share a column or a row, so an edge along the grid is placed to 1 / ``supersample`` px); the depth face
comes from one more render at the pixel centres themselves. The door, its frame and the window lie exactly in
their wall's plane (the true edges of :func:`core.synthetic.scenes.room_segments` are there), drawn in front of
it by a depth-buffer polygon offset (:attr:`TexturedQuad.layer`) instead of a few millimetres in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pyvista as pv
from vtkmodules.vtkRenderingCore import vtkMapper

from core.synthetic.render import FACE_FROM_CUBE, subpixel_offsets
from core.synthetic.scenes import RoomGeometry

PX_PER_METRE = 200  # texture resolution (5 mm per texel)
#: the polygon offset (factor, units) of one layer of coplanar quads (OpenGL glPolygonOffset; negative: nearer)
LAYER_OFFSET = (-1.0, -4.0)
#: renders averaged per face pixel by default (sub-pixel offsets, see the module docstring)
FACE_SUPERSAMPLE = 8


@dataclass
class TexturedQuad:
    """A planar rectangle: corner ``origin`` (3,), edge vectors ``u`` (3,) and ``v`` (3,), texture (H, W, 3)
    uint8 whose row 0 is at origin + v, column 0 at origin (texture t runs along v, s along u). ``layer`` > 0:
    the quad lies in the plane of a quad of a lower layer (a door on its wall) and is drawn in front of it by a
    depth offset of ``layer`` steps (:data:`LAYER_OFFSET`), its geometry unmoved."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray
    layer: int = 0

    def mesh(self) -> pv.PolyData:
        o, u, v = (np.asarray(a, float) for a in (self.origin, self.u, self.v))
        pts = np.array([o, o + u, o + u + v, o + v])
        mesh = pv.PolyData(pts, faces=np.array([4, 0, 1, 2, 3]))
        mesh.active_texture_coordinates = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
        return mesh


# ---- procedural textures -----------------------------------------------------------------------
def _noise(rng: np.random.Generator, h: int, w: int, scale: int) -> np.ndarray:
    """Smooth value noise (h, w) in [0, 1] with features of about ``scale`` texels."""
    small = rng.uniform(0, 1, (max(2, h // scale + 2), max(2, w // scale + 2))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _random_colour(rng: np.random.Generator) -> tuple[int, int, int]:
    hsv = np.uint8([[[rng.integers(0, 180), rng.integers(120, 256), rng.integers(90, 256)]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])


def _patches(img: np.ndarray, rng: np.random.Generator, n: int, min_size: int, max_size: int) -> None:
    """Draw ``n`` random filled rectangles, circles and ellipses (in place)."""
    h, w = img.shape[:2]
    for _ in range(n):
        c = _random_colour(rng)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(rng.integers(min_size, max_size))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + s, y + int(s * rng.uniform(0.4, 1.6))), c, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), s // 2, c, -1, lineType=cv2.LINE_AA)
        else:
            cv2.ellipse(img, (x, y), (s // 2, max(2, s // 4)), float(rng.uniform(0, 180)), 0, 360, c, -1,
                        lineType=cv2.LINE_AA)


def _poster(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    img = np.full((h, w, 3), _random_colour(rng), np.uint8)
    _patches(img, rng, 40, max(4, w // 20), max(8, w // 4))
    words = ["OMNI", "SfM", "FISH", "EYE", "190", "ROOM", "LINE", "POINT"]
    for k in range(3):
        cv2.putText(img, str(rng.choice(words)), (int(0.08 * w), int((0.3 + 0.25 * k) * h)),
                    cv2.FONT_HERSHEY_DUPLEX, w / 220, (255, 255, 255), max(2, w // 90), cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (20, 20, 20), max(3, w // 60))
    return img


def wall_texture(rng: np.random.Generator, width_m: float, height_m: float, base: tuple[int, int, int]
                 ) -> np.ndarray:
    """A wall: a tinted base colour with value noise, many random patches and a few posters."""
    w, h = int(width_m * PX_PER_METRE), int(height_m * PX_PER_METRE)
    tint = np.array(base, np.float32)
    img = (tint * (0.65 + 0.35 * _noise(rng, h, w, 40))[..., None]).astype(np.uint8)
    _patches(img, rng, int(45 * width_m * height_m), 10, 70)
    for _ in range(max(1, int(width_m // 1.5))):
        pw = int(rng.uniform(0.5, 0.9) * PX_PER_METRE)
        ph = int(pw * rng.uniform(1.2, 1.5))
        x, y = int(rng.integers(0, max(1, w - pw))), int(rng.integers(0, max(1, h // 2 - ph // 3)))
        img[y:y + ph, x:x + pw] = _poster(rng, pw, ph)[: h - y, : w - x]
    return img


def floor_texture(rng: np.random.Generator, width_m: float, depth_m: float) -> np.ndarray:
    """Parquet: planks of random wood tints with grain noise and dark joints, plus a few rugs."""
    w, h = int(width_m * PX_PER_METRE), int(depth_m * PX_PER_METRE)
    img = np.zeros((h, w, 3), np.uint8)
    plank_w, plank_l = 30, 180
    grain = _noise(rng, h, w, 6)
    for x0 in range(0, w, plank_w):
        y0 = -int(rng.integers(0, plank_l))
        while y0 < h:
            tint = np.array([rng.uniform(120, 200), rng.uniform(70, 120), rng.uniform(30, 70)], np.float32)
            ys, ye = max(0, y0), min(h, y0 + plank_l)
            block = grain[ys:ye, x0:x0 + plank_w, None]
            img[ys:ye, x0:x0 + plank_w] = (tint * (0.75 + 0.35 * block)).clip(0, 255).astype(np.uint8)
            img[ys:min(h, ys + 2), x0:x0 + plank_w] = 40
            y0 += plank_l
        img[:, x0:x0 + 2] = 35
    for _ in range(2):
        rw, rh = int(rng.uniform(0.8, 1.4) * PX_PER_METRE), int(rng.uniform(0.6, 1.0) * PX_PER_METRE)
        x, y = int(rng.integers(0, w - rw)), int(rng.integers(0, h - rh))
        rug = np.full((rh, rw, 3), _random_colour(rng), np.uint8)
        _patches(rug, rng, 60, 6, 40)
        cv2.rectangle(rug, (0, 0), (rw - 1, rh - 1), (240, 240, 240), 8)
        img[y:y + rh, x:x + rw] = rug
    return img


def ceiling_texture(rng: np.random.Generator, width_m: float, depth_m: float) -> np.ndarray:
    """Light ceiling tiles with speckle and a few dark lamps."""
    w, h = int(width_m * PX_PER_METRE), int(depth_m * PX_PER_METRE)
    img = (np.array([225, 225, 215], np.float32) * (0.8 + 0.2 * _noise(rng, h, w, 5))[..., None]).astype(np.uint8)
    tile = PX_PER_METRE // 2
    img[::tile] = 120
    img[:, ::tile] = 120
    _patches(img, rng, int(25 * width_m * depth_m), 8, 40)
    return img


def door_texture(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    w, h = int(width_m * PX_PER_METRE), int(height_m * PX_PER_METRE)
    img = (np.array([150, 85, 40], np.float32) * (0.7 + 0.3 * _noise(rng, h, w, 4))[..., None]).astype(np.uint8)
    m = w // 8
    for (y0, y1) in ((m, h // 2 - m // 2), (h // 2 + m // 2, h - m)):
        cv2.rectangle(img, (m, y0), (w - m, y1), (90, 45, 20), 6)
    cv2.circle(img, (w - m, h // 2), 10, (230, 200, 60), -1, lineType=cv2.LINE_AA)
    return img


def window_texture(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    """A view outside: sky gradient with clouds, hills and houses, crossed by a white mullion."""
    w, h = int(width_m * PX_PER_METRE), int(height_m * PX_PER_METRE)
    sky = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    img = ((1 - sky) * np.array([90, 150, 235], np.float32) + sky * np.array([200, 225, 250], np.float32))
    img = np.broadcast_to(img, (h, w, 3)).copy()
    clouds = _noise(rng, h, w, 25)
    img = img * (1 - 0.6 * clouds[..., None]) + 255 * 0.6 * clouds[..., None]
    img = img.astype(np.uint8)
    hills = (0.65 * h + 0.1 * h * np.sin(np.linspace(0, 6, w) + rng.uniform(0, 6))).astype(int)
    for x in range(w):
        img[hills[x]:, x] = (50, 130, 50)
    for _ in range(6):
        x = int(rng.integers(0, w - 60))
        y = int(rng.integers(int(0.55 * h), int(0.8 * h)))
        cv2.rectangle(img, (x, y), (x + 50, y + 40), _random_colour(rng), -1)
        cv2.fillPoly(img, [np.array([[x - 5, y], [x + 25, y - 25], [x + 55, y]])], (160, 40, 30))
    t = max(6, w // 40)
    img[:, w // 2 - t // 2: w // 2 + t // 2] = 245
    img[h // 2 - t // 2: h // 2 + t // 2] = 245
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (245, 245, 245), 2 * t)
    return img


def wood_texture(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    w, h = max(8, int(width_m * PX_PER_METRE)), max(8, int(height_m * PX_PER_METRE))
    img = (np.array([110, 70, 35], np.float32) * (0.6 + 0.4 * _noise(rng, h, w, 5))[..., None]).astype(np.uint8)
    _patches(img, rng, max(3, int(30 * width_m * height_m)), 4, 25)
    return img


# ---- the room ------------------------------------------------------------------------------------
def room_quads(room: RoomGeometry, seed: int = 0) -> list[TexturedQuad]:
    """All textured rectangles of the room: 6 walls, door (and frame), window, table top and legs."""
    rng = np.random.default_rng(seed)
    hx, hy, hz = room.half_extents
    X, Y, Z = np.eye(3)
    quads = [
        # walls seen from inside: u along the wall, v upwards (-Y), u x v points into the room (not mirrored)
        TexturedQuad(np.array([-hx, hy, -hz]), 2 * hz * Z, -2 * hy * Y,
                     wall_texture(rng, 2 * hz, 2 * hy, (200, 190, 140))),            # X = -hx
        TexturedQuad(np.array([hx, hy, hz]), -2 * hz * Z, -2 * hy * Y,
                     wall_texture(rng, 2 * hz, 2 * hy, (150, 190, 210))),            # X = +hx
        TexturedQuad(np.array([hx, hy, -hz]), -2 * hx * X, -2 * hy * Y,
                     wall_texture(rng, 2 * hx, 2 * hy, (190, 160, 190))),            # Z = -hz
        TexturedQuad(np.array([-hx, hy, hz]), 2 * hx * X, -2 * hy * Y,
                     wall_texture(rng, 2 * hx, 2 * hy, (170, 200, 160))),            # Z = +hz
        TexturedQuad(np.array([-hx, hy, -hz]), 2 * hx * X, 2 * hz * Z, floor_texture(rng, 2 * hx, 2 * hz)),
        TexturedQuad(np.array([-hx, -hy, -hz]), 2 * hx * X, 2 * hz * Z, ceiling_texture(rng, 2 * hx, 2 * hz)),
    ]
    # the fixtures lie in their wall's plane, drawn in front of it by their layer (no z-fighting, no parallax)
    door = room.door_corners()  # bottom-left, top-left, top-right, bottom-right on Z = +hz
    frame = 0.08
    quads.append(TexturedQuad(door[0] + np.array([-frame, 0, 0]), (room.door_width + 2 * frame) * X,
                              (room.door_height + frame) * -Y,
                              np.full((8, 8, 3), (245, 245, 240), np.uint8), layer=1))
    quads.append(TexturedQuad(door[0], room.door_width * X, room.door_height * -Y,
                              door_texture(rng, room.door_width, room.door_height), layer=2))
    win = room.window_corners()  # on X = -hx
    quads.append(TexturedQuad(win[0], room.window_width * Z, room.window_height * -Y,
                              window_texture(rng, room.window_width, room.window_height), layer=1))
    lo, hi = room.table_box()
    quads += box_quads(lo, hi, rng)
    leg = 0.05
    for x in (lo[0] + leg, hi[0] - 2 * leg):
        for z in (lo[2] + leg, hi[2] - 2 * leg):
            quads += box_quads(np.array([x, hi[1], z]), np.array([x + leg, room.floor_y, z + leg]), rng)
    return quads


def box_quads(lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator) -> list[TexturedQuad]:
    """The 6 faces of an axis-aligned box with wood textures."""
    d = hi - lo
    X, Y, Z = np.eye(3) * d[:, None]
    faces = [(lo, X, Z), (lo + Y, X, Z), (lo, X, Y), (lo + Z, X, Y), (lo, Z, Y), (lo + X, Z, Y)]
    return [TexturedQuad(o, u, v, wood_texture(rng, np.linalg.norm(u), np.linalg.norm(v))) for o, u, v in faces]


class CubemapRenderer:
    """Off-screen pyvista plotter holding the room; :meth:`render` gives the 6 faces at a centre, each face pixel
    the mean of ``supersample`` renders at :func:`subpixel_offsets` (module docstring)."""

    def __init__(self, quads: list[TexturedQuad], face_size: int = 768, near: float = 0.02, far: float = 20.0,
                 supersample: int = FACE_SUPERSAMPLE):
        self.face_size = int(face_size)
        self.near, self.far = near, far
        self.offsets = subpixel_offsets(supersample)
        # coplanar layers need the mappers' polygon offset, a global VTK switch: set per render, restored by close()
        self._resolve = vtkMapper.GetResolveCoincidentTopology()
        self.plotter = pv.Plotter(off_screen=True, window_size=(self.face_size, self.face_size))
        # no multi-sampling: with MSAA the z-buffer holds one sub-pixel sample, (-1/8, +3/8) px off the centre
        self.plotter.ren_win.SetMultiSamples(0)
        self.plotter.set_background("black")
        for q in quads:
            tex = pv.Texture(np.ascontiguousarray(q.texture))
            tex.interpolate = True
            tex.mipmap = True
            actor = self.plotter.add_mesh(q.mesh(), texture=tex, lighting=False)
            mapper = actor.GetMapper()
            mapper.SetRelativeCoincidentTopologyPolygonOffsetParameters(q.layer * LAYER_OFFSET[0],
                                                                       q.layer * LAYER_OFFSET[1])

    def _colour(self, offset: np.ndarray) -> np.ndarray:
        """One render's colour (S, S, 3), the pixel centres moved by ``offset`` (2,) px (x right, y down), the
        layers of coplanar quads resolved by their polygon offsets."""
        S = self.face_size
        # vtkCamera's window centre translates normalised device coordinates (y up, 2 / S per pixel): with the
        # window centre at (2 dx / S, -2 dy / S) each pixel sees the scene at its centre + offset
        self.plotter.camera.SetWindowCenter(2.0 * offset[0] / S, -2.0 * offset[1] / S)
        vtkMapper.SetResolveCoincidentTopologyToPolygonOffset()
        self.plotter.render()
        img = self.plotter.screenshot(return_img=True)
        if img.shape[:2] != (S, S):
            raise RuntimeError(f"VTK rendered {img.shape[:2]} instead of {(S, S)}")
        return img[..., :3]

    def _depth(self) -> np.ndarray:
        """The depth (S, S) (metres along the face axis) at the pixel centres. Rendered without the layers'
        polygon offsets, which VTK applies to the z-buffer itself (a few cm at 3 m with ``near`` = 2 cm):
        coplanar quads have the same true depth, whichever of them wins the depth test."""
        self.plotter.camera.SetWindowCenter(0.0, 0.0)
        vtkMapper.SetResolveCoincidentTopologyToOff()
        self.plotter.render()
        self.plotter.screenshot(return_img=True)
        z = self.plotter.get_image_depth(fill_value=np.nan, reset_camera_clipping_range=False)
        return -np.asarray(z, float)

    def render(self, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Faces (6, S, S, 3) uint8 and depth faces (6, S, S) (metres along each face's axis) at ``centre``."""
        S = self.face_size
        centre = np.asarray(centre, float)
        faces = np.zeros((6, S, S, 3), np.uint8)
        depth = np.zeros((6, S, S))
        cam = self.plotter.camera
        for k, R in enumerate(FACE_FROM_CUBE):
            cam.position = tuple(centre)
            cam.focal_point = tuple(centre + R[2])
            cam.up = tuple(-R[1])
            cam.view_angle = 90.0
            cam.clipping_range = (self.near, self.far)
            depth[k] = self._depth()
            total = np.zeros((S, S, 3))
            for offset in self.offsets:
                total += self._colour(offset)
            faces[k] = np.clip(np.rint(total / len(self.offsets)), 0, 255).astype(np.uint8)
        cam.SetWindowCenter(0.0, 0.0)
        if not np.all(np.isfinite(depth)):
            raise RuntimeError("the cube map sees outside the room (depth without surface)")
        return faces, depth

    def close(self) -> None:
        self.plotter.close()
        vtkMapper.SetResolveCoincidentTopology(self._resolve)

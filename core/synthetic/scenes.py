"""Synthetic scenes with ground truth: a box room with points on its surfaces, clutter and 3D segments.

World frame (shared by every synthetic generator): X to the right, Y down (gravity), Z forward, metres,
so a camera with R = I (contract camera frame: x image right, y image down, z optical axis) is level
and looks horizontally along +Z. The room is the box [-w/2, w/2] x [-h/2, h/2] x [-d/2, d/2]:
the floor is the plane Y = +h/2, the ceiling Y = -h/2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError


class SceneError(InputError):
    """Invalid scene parameters (the message names the value)."""


@dataclass(frozen=True)
class RoomGeometry:
    """A box room and the fixtures whose straight edges give 3D segments (all in metres).

    width (X), height (Y), depth (Z). The door is on the wall Z = +d/2, the window on the wall X = -w/2,
    the table stands on the floor near the wall X = +w/2.
    """

    width: float = 6.0
    height: float = 3.0
    depth: float = 5.0
    door_width: float = 0.9
    door_height: float = 2.1
    door_offset: float = 1.2            # door centre X
    window_width: float = 1.6
    window_height: float = 1.1
    window_sill: float = 0.9            # window bottom edge height above the floor
    window_offset: float = -0.5         # window centre Z
    table_size: tuple[float, float] = (1.4, 0.8)   # (X, Z) extent of the top
    table_height: float = 0.75
    table_centre: tuple[float, float] = (1.8, -1.2)  # (X, Z) centre of the top

    def __post_init__(self) -> None:
        for name in ("width", "height", "depth", "door_width", "door_height", "window_width",
                     "window_height", "table_height"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise SceneError(f"room {name} must be a positive number, got {v!r}")
        if self.door_height >= self.height or self.window_sill + self.window_height >= self.height:
            raise SceneError("room door/window must be lower than the room height")
        if abs(self.door_offset) + self.door_width / 2 >= self.width / 2:
            raise SceneError(f"room door_offset {self.door_offset} puts the door outside its wall")
        if abs(self.window_offset) + self.window_width / 2 >= self.depth / 2:
            raise SceneError(f"room window_offset {self.window_offset} puts the window outside its wall")
        tx, tz = self.table_centre
        sx, sz = self.table_size
        if abs(tx) + sx / 2 >= self.width / 2 or abs(tz) + sz / 2 >= self.depth / 2:
            raise SceneError(f"room table at {self.table_centre} does not fit into the room")

    @property
    def half_extents(self) -> np.ndarray:
        """(3,) half sizes of the box (X, Y, Z)."""
        return 0.5 * np.array([self.width, self.height, self.depth], float)

    @property
    def floor_y(self) -> float:
        return 0.5 * self.height

    def door_corners(self) -> np.ndarray:
        """(4, 3) door corners on the wall Z = +d/2: bottom-left, top-left, top-right, bottom-right."""
        hw, z, fy = self.door_width / 2, self.depth / 2, self.floor_y
        x0, x1 = self.door_offset - hw, self.door_offset + hw
        y1 = fy - self.door_height
        return np.array([[x0, fy, z], [x0, y1, z], [x1, y1, z], [x1, fy, z]], float)

    def window_corners(self) -> np.ndarray:
        """(4, 3) window corners on the wall X = -w/2 (closed loop order)."""
        x, fy = -self.width / 2, self.floor_y
        z0, z1 = self.window_offset - self.window_width / 2, self.window_offset + self.window_width / 2
        y0, y1 = fy - self.window_sill, fy - self.window_sill - self.window_height
        return np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]], float)

    def table_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box of the table top slab (lo (3,), hi (3,)), 4 cm thick."""
        tx, tz = self.table_centre
        sx, sz = self.table_size
        top = self.floor_y - self.table_height
        return (np.array([tx - sx / 2, top, tz - sz / 2]), np.array([tx + sx / 2, top + 0.04, tz + sz / 2]))


@dataclass(frozen=True)
class Scene:
    """Ground-truth 3D structure in world coordinates.

    points (N, 3); segments (L, 6) rows [X0, Y0, Z0, X1, Y1, Z1]; point_surface (N,) integer label of the
    surface each point lies on (0..5 walls in the order -X, +X, -Y (ceiling), +Y (floor), -Z, +Z; 6 clutter).
    """

    points: np.ndarray
    segments: np.ndarray
    point_surface: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    room: RoomGeometry | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, float).reshape(-1, 3)
        seg = np.asarray(self.segments, float).reshape(-1, 6)
        lab = np.asarray(self.point_surface, int).reshape(-1)
        if lab.size == 0:
            lab = np.full(len(pts), -1, int)
        if len(lab) != len(pts):
            raise SceneError(f"point_surface has {len(lab)} labels for {len(pts)} points")
        if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(seg))):
            raise SceneError("scene points and segments must be finite")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "point_surface", lab)


def _box_edges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(12, 6) edges of the axis-aligned box [lo, hi]."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    idx = np.arange(8)
    pairs = [(i, j) for i in idx for j in idx if i < j and bin(i ^ j).count("1") == 1]
    return np.array([np.concatenate([corners[i], corners[j]]) for i, j in pairs])


def _loop_edges(corners: np.ndarray, closed: bool) -> np.ndarray:
    """Consecutive corner pairs (K, 6) of a polyline of corners (K', 3)."""
    nxt = np.roll(corners, -1, axis=0)
    seg = np.concatenate([corners, nxt], axis=1)
    return seg if closed else seg[:-1]


def room_segments(room: RoomGeometry) -> np.ndarray:
    """(L, 6) straight 3D segments: 12 room edges, the door frame (3), the window frame (4), the table (12)."""
    h = room.half_extents
    parts = [_box_edges(-h, h), _loop_edges(room.door_corners(), closed=False),
             _loop_edges(room.window_corners(), closed=True), _box_edges(*room.table_box())]
    return np.concatenate(parts, axis=0)


def box_room(seed: int | np.random.Generator = 0, room: RoomGeometry | None = None,
             n_surface: int = 1500, n_clutter: int = 300, clutter_margin: float = 0.5) -> Scene:
    """A box room (:class:`RoomGeometry`, default 6 x 3 x 5 m, centred on the origin): a :class:`Scene` of
    ``n_surface`` points uniformly on its six faces (by area) and ``n_clutter`` points uniformly inside the
    box shrunk by ``clutter_margin`` metres (points (N, 3) m), and the segments (L, 6) m of
    :func:`room_segments`; ``seed`` or a generator makes it reproducible."""
    rng = np.random.default_rng(seed)
    room = room or RoomGeometry()
    if n_surface < 0 or n_clutter < 0:
        raise SceneError(f"point counts must be >= 0, got n_surface={n_surface}, n_clutter={n_clutter}")
    h = room.half_extents
    if np.any(h <= clutter_margin):
        raise SceneError(f"clutter_margin {clutter_margin} leaves no room for clutter")
    # face k: axis k // 2 fixed at -h or +h (k even / odd); area of the face = product of the other two sizes
    areas = np.array([4 * h[(a + 1) % 3] * h[(a + 2) % 3] for a in (0, 0, 1, 1, 2, 2)])
    face = rng.choice(6, size=n_surface, p=areas / areas.sum())
    pts = rng.uniform(-1.0, 1.0, size=(n_surface, 3)) * h
    axis = face // 2
    sign = np.where(face % 2 == 0, -1.0, 1.0)
    pts[np.arange(n_surface), axis] = sign * h[axis]
    clutter = rng.uniform(-1.0, 1.0, size=(n_clutter, 3)) * (h - clutter_margin)
    points = np.concatenate([pts, clutter], axis=0)
    labels = np.concatenate([face, np.full(n_clutter, 6)])
    return Scene(points, room_segments(room), labels, room)

"""Virtual cameras to look through a calibrated image: perspective, equirectangular, cylindrical, cube map.

A view is a frozen description (size, field of view, orientation) that gives, for every output pixel, the unit
ray it looks along in the *camera frame* of the calibrated camera (``docs/conventions.md``: x along image x,
y along image y (down), z the optical axis). :func:`core.remap.tables.remap_tables` sends these rays through
the camera model to input pixels.

Orientation. Every view has its own frame (x right, y down, z forward) turned against the camera by
``yaw_deg`` (about the camera's y axis, positive towards +x: to the right), then ``pitch_deg`` (about the new x
axis, positive upwards: towards -y), then ``roll_deg`` (about the view axis, positive turns the view frame's x
towards its y, so the picture turns counter-clockwise on screen):
cam_from_view = R_y(yaw) R_x(pitch) R_z(roll). With all three zero the view looks along the optical axis.

Pixel grids: (0, 0) is the centre of the top-left output pixel; a view of size (W, H) has W columns, H rows.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from core.errors import InputError
from core.io.limits import check_image_pixels
from core.synthetic.render import CUBE_FACES, FACE_FROM_CUBE


class ViewError(InputError):
    """An invalid virtual view (the message names the value)."""


def _rotation_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rotation_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_size(size, kind: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
        ok = all(float(v) == int(v) for v in size) and len(tuple(size)) == 2
    except (TypeError, ValueError):
        raise ViewError(f"{kind} view size must be two positive integers (width, height), got {size!r}") from None
    if not ok or w < 1 or h < 1:
        raise ViewError(f"{kind} view size must be two positive integers (width, height), got {size!r}")
    check_image_pixels(w, h, f"{kind} view size")
    return w, h


def _check_angle(value, name: str, kind: str, lo: float, hi: float, closed_hi: bool = False) -> float:
    v = float(value)
    inside = lo < v <= hi if closed_hi else lo < v < hi
    if not (math.isfinite(v) and inside):
        bracket = "]" if closed_hi else ")"
        raise ViewError(f"{kind} view {name} must be in ({lo:g}, {hi:g}{bracket} degrees, got {value!r}")
    return v


@dataclass(frozen=True, kw_only=True)
class _OrientedView(ABC):
    """Shared by every view: the orientation angles (degrees, keyword-only) and the ray grid by rows."""

    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    kind: ClassVar[str]

    def _check_orientation(self) -> None:
        for name in ("yaw_deg", "pitch_deg", "roll_deg"):
            if not math.isfinite(float(getattr(self, name))):
                raise ViewError(f"{self.kind} view {name} is not finite: {getattr(self, name)!r}")

    @property
    def cam_from_view(self) -> np.ndarray:
        """The rotation (3, 3) from the view frame to the camera frame, R_y(yaw) R_x(pitch) R_z(roll)."""
        return (_rotation_y(math.radians(self.yaw_deg)) @ _rotation_x(math.radians(self.pitch_deg))
                @ _rotation_z(math.radians(self.roll_deg)))

    @property
    def output_size(self) -> tuple[int, int]:
        """(W, H) of the output image, pixels."""
        return tuple(self.size)

    def rays(self, row_start: int = 0, row_stop: int | None = None) -> np.ndarray:
        """Unit rays (rows, W, 3) in the camera frame of output rows ``row_start:row_stop``; NaN where an output
        pixel looks nowhere (the empty cells of a cube cross)."""
        W, H = self.output_size
        row_stop = H if row_stop is None else min(int(row_stop), H)
        xs = np.arange(W, dtype=float)
        ys = np.arange(int(row_start), row_stop, dtype=float)
        d = self._view_rays(xs, ys)
        R = self.cam_from_view
        if np.array_equal(R, np.eye(3)):
            return d
        # R d per pixel, written out: a (N, 3) @ (3, 3) product is several times slower on millions of rays
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        return np.stack([R[k, 0] * x + R[k, 1] * y + R[k, 2] * z for k in range(3)], axis=-1)

    def to_dict(self) -> dict:
        """The view as JSON: ``{"kind": ..., <its fields>}`` (the key of cached maps)."""
        return {"kind": self.kind, **{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}}

    @abstractmethod
    def _view_rays(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Unit rays (len(ys), len(xs), 3) in the view frame of output columns xs and rows ys."""


@dataclass(frozen=True)
class PerspectiveView(_OrientedView):
    """A pinhole camera: horizontal field of view ``fov_deg`` in (0, 180), ``size`` (W, H) px, square pixels.

    Focal length f = (W / 2) / tan(fov / 2) px, principal point ((W - 1) / 2, (H - 1) / 2): :attr:`K`.
    """

    fov_deg: float = 90.0
    size: tuple[int, int] = (1024, 768)
    kind: ClassVar[str] = "perspective"

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", _check_size(self.size, self.kind))
        object.__setattr__(self, "fov_deg", _check_angle(self.fov_deg, "fov_deg", self.kind, 0.0, 180.0))
        self._check_orientation()

    @property
    def K(self) -> np.ndarray:
        """The calibration matrix (3, 3) of the output image, pixels."""
        W, H = self.size
        f = 0.5 * W / math.tan(math.radians(self.fov_deg) / 2.0)
        return np.array([[f, 0.0, (W - 1) / 2.0], [0.0, f, (H - 1) / 2.0], [0.0, 0.0, 1.0]])

    def _view_rays(self, xs, ys):
        K = self.K
        gx, gy = np.meshgrid((xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], indexing="xy")
        d = np.stack([gx, gy, np.ones_like(gx)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass(frozen=True)
class EquirectangularView(_OrientedView):
    """A longitude-latitude panorama of ``size`` (W, H) px: longitude from -180 deg (left edge) to 180 deg
    (right edge) over the columns, latitude from ``lat_max_deg`` (top edge) to ``lat_min_deg`` (bottom edge) over
    the rows, both linear (the whole sphere by default, a band otherwise).

    In the view frame longitude lon and latitude lat are the direction (cos lat sin lon, -sin lat, cos lat cos lon):
    lon = lat = 0 is the view axis (the optical axis by default), lat = 90 deg straight up (-y).
    """

    size: tuple[int, int] = (4096, 2048)
    lat_min_deg: float = -90.0
    lat_max_deg: float = 90.0
    kind: ClassVar[str] = "equirect"

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", _check_size(self.size, self.kind))
        lo, hi = float(self.lat_min_deg), float(self.lat_max_deg)
        if not (math.isfinite(lo) and math.isfinite(hi) and -90.0 <= lo < hi <= 90.0):
            raise ViewError(f"equirect view latitudes must satisfy -90 <= lat_min_deg < lat_max_deg <= 90, "
                            f"got {self.lat_min_deg!r}, {self.lat_max_deg!r}")
        self._check_orientation()

    def longitudes(self, xs: np.ndarray) -> np.ndarray:
        """Longitude (rad) of output columns xs."""
        W = self.size[0]
        return -math.pi + (np.asarray(xs, float) + 0.5) * (2.0 * math.pi / W)

    def latitudes(self, ys: np.ndarray) -> np.ndarray:
        """Latitude (rad) of output rows ys."""
        H = self.size[1]
        lo, hi = math.radians(self.lat_min_deg), math.radians(self.lat_max_deg)
        return hi - (np.asarray(ys, float) + 0.5) * ((hi - lo) / H)

    def _view_rays(self, xs, ys):
        lon, lat = self.longitudes(xs), self.latitudes(ys)
        cl, sl = np.cos(lat)[:, None], np.sin(lat)[:, None]
        d = np.empty((len(ys), len(xs), 3))
        d[..., 0] = cl * np.sin(lon)[None, :]
        d[..., 1] = -np.broadcast_to(sl, (len(ys), len(xs)))
        d[..., 2] = cl * np.cos(lon)[None, :]
        return d


@dataclass(frozen=True)
class CylindricalView(_OrientedView):
    """A cylinder about the view's vertical axis: ``hfov_deg`` in (0, 360] of longitude over the columns
    (linear), ``vfov_deg`` in (0, 180) over the rows, linear in height on the cylinder (tan of the elevation):
    vertical lines of the scene stay vertical and straight."""

    size: tuple[int, int] = (2048, 768)
    hfov_deg: float = 360.0
    vfov_deg: float = 90.0
    kind: ClassVar[str] = "cylindrical"

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", _check_size(self.size, self.kind))
        object.__setattr__(self, "hfov_deg",
                           _check_angle(self.hfov_deg, "hfov_deg", self.kind, 0.0, 360.0, closed_hi=True))
        object.__setattr__(self, "vfov_deg", _check_angle(self.vfov_deg, "vfov_deg", self.kind, 0.0, 180.0))
        self._check_orientation()

    def _view_rays(self, xs, ys):
        W, H = self.size
        hfov = math.radians(self.hfov_deg)
        lon = -hfov / 2.0 + (xs + 0.5) * (hfov / W)
        top = math.tan(math.radians(self.vfov_deg) / 2.0)
        height = top - (ys + 0.5) * (2.0 * top / H)          # up is positive
        d = np.empty((len(ys), len(xs), 3))
        d[..., 0] = np.sin(lon)[None, :]
        d[..., 1] = -height[:, None]
        d[..., 2] = np.cos(lon)[None, :]
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


#: cells (column, row) of the faces of a horizontal cross, 4 x 3 faces: up above, down below the front (+z)
CROSS_CELLS = {"-x": (0, 1), "+z": (1, 1), "+x": (2, 1), "-z": (3, 1), "-y": (1, 0), "+y": (1, 2)}
CUBE_LAYOUTS = ("faces", "cross")


@dataclass(frozen=True)
class CubemapView(_OrientedView):
    """Six 90-degree pinhole faces of ``face_size`` px, in the cube-map convention of
    ``core/synthetic/render.py`` (face order ``CUBE_FACES`` = +x, -x, +y, -y, +z, -z of the view frame; face k
    has the frame ``FACE_FROM_CUBE[k]``, focal length S / 2, principal point ((S - 1) / 2, (S - 1) / 2)).

    ``layout="faces"``: one (6 S) x S strip, face k in columns k S .. (k + 1) S - 1 (:meth:`face_images` cuts it);
    ``"cross"``: a 4 S x 3 S horizontal cross (``CROSS_CELLS``: -x, +z, +x, -z in the middle row, -y (up) above
    and +y (down) below +z), its six empty cells looking nowhere (masked).
    """

    face_size: int = 1024
    layout: str = "faces"
    kind: ClassVar[str] = "cubemap"

    def __post_init__(self) -> None:
        if self.layout not in CUBE_LAYOUTS:
            raise ViewError(f"cubemap layout must be one of {', '.join(CUBE_LAYOUTS)}, got {self.layout!r}")
        S = self.face_size
        if isinstance(S, bool) or not isinstance(S, (int, np.integer)) or S < 1:
            raise ViewError(f"cubemap face_size must be a positive integer, got {S!r}")
        object.__setattr__(self, "face_size", int(S))
        check_image_pixels(*self.output_size, "cubemap view size")
        self._check_orientation()

    @property
    def output_size(self) -> tuple[int, int]:
        S = self.face_size
        return (6 * S, S) if self.layout == "faces" else (4 * S, 3 * S)

    def _face_cells(self) -> np.ndarray:
        """Face index (rows, columns) of each S x S cell of the layout, -1 for an empty cell."""
        if self.layout == "faces":
            return np.arange(6)[None, :]
        cells = np.full((3, 4), -1)
        for k, name in enumerate(CUBE_FACES):
            col, row = CROSS_CELLS[name]
            cells[row, col] = k
        return cells

    def _view_rays(self, xs, ys):
        S = self.face_size
        f, c = S / 2.0, (S - 1) / 2.0
        cells = self._face_cells()
        face = cells[(ys // S).astype(int)[:, None], (xs // S).astype(int)[None, :]]      # (rows, W)
        gx, gy = np.meshgrid((xs % S - c) / f, (ys % S - c) / f, indexing="xy")
        q = np.stack([gx, gy, np.ones_like(gx)], axis=-1)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        d = np.einsum("...ji,...j->...i", FACE_FROM_CUBE[np.maximum(face, 0)], q)   # FACE_FROM_CUBE^T q
        d[face < 0] = np.nan
        return d

    def face_images(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """The six faces {name: (S, S, ...)} of an output image (either layout), by ``CUBE_FACES`` name."""
        S = self.face_size
        W, H = self.output_size
        if image.shape[:2] != (H, W):
            raise ViewError(f"a {self.layout} cube map of face size {S} is {W} x {H} px, got an image of "
                            f"{image.shape[1]} x {image.shape[0]}")
        out = {}
        for k, name in enumerate(CUBE_FACES):
            col, row = (k, 0) if self.layout == "faces" else CROSS_CELLS[name]
            out[name] = image[row * S:(row + 1) * S, col * S:(col + 1) * S]
        return out


View = PerspectiveView | EquirectangularView | CylindricalView | CubemapView
VIEW_KINDS = {cls.kind: cls for cls in (PerspectiveView, EquirectangularView, CylindricalView, CubemapView)}


def view_from_dict(d: dict) -> View:
    """Inverse of ``view.to_dict()``; ViewError naming the bad key or value."""
    if not isinstance(d, dict) or d.get("kind") not in VIEW_KINDS:
        raise ViewError(f"a view needs 'kind', one of {', '.join(VIEW_KINDS)}, got {str(d)[:80]}")
    cls = VIEW_KINDS[d["kind"]]
    fields = {k: (tuple(v) if k == "size" else v) for k, v in d.items() if k != "kind"}
    try:
        return cls(**fields)
    except TypeError as exc:
        raise ViewError(f"{d['kind']} view: {exc}") from None

"""The view-field ellipse and the precalibration of Mičušík–Pajdla §3.2, eq. (4).

A pixel p maps to the precalibrated point u = A (p - c), with
A = Rot(phi) · diag(1, a/b) · Rot(-phi): the ellipse is stretched along its minor axis
until it is a circle of radius a, and the image axes keep their directions
(``docs/conventions.md``). r = |u| is the precalibrated radius in pixels, r_max = a.

A mirror's view field may also hold an inner ellipse (``ViewField.inner``): the camera's own reflection, the
mirror's holder or a dark ring in the middle of the image, where no scene point is seen
(``docs/viewfield/inner.md``). :meth:`ViewField.contains` is the one test of "seen by the camera": inside the
outer ellipse and outside the inner one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class ViewFieldError(ValueError):
    """An invalid view-field ellipse (the message names the bad value)."""


#: nominal field of view when none is given (deg): between the fish-eyes (180-220) and mirrors
DEFAULT_FOV_DEG = 190.0


def _rot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class ViewField:
    """The view-field ellipse: centre (cx, cy) px, semi-axes a >= b px, angle of the a axis (degrees).

    The angle is measured from the image x axis towards +y (counter-clockwise as seen with y down).
    ``inner``: an optional ellipse (a ViewField without an inner one of its own) inside which nothing of the
    scene is seen, e.g. the camera's reflection in a mirror; its centre must lie inside the outer ellipse and
    its semi-major axis below the outer one's. The precalibration (eq. 4) is the outer ellipse's alone.
    """

    center: tuple[float, float]
    semi_axes: tuple[float, float]
    angle_deg: float = 0.0
    inner: "ViewField | None" = None

    def __post_init__(self) -> None:
        cx, cy = (float(v) for v in self.center)
        a, b = (float(v) for v in self.semi_axes)
        phi = float(self.angle_deg)
        for name, v in (("center[0]", cx), ("center[1]", cy), ("semi_axes[0]", a),
                        ("semi_axes[1]", b), ("angle_deg", phi)):
            if not math.isfinite(v):
                raise ViewFieldError(f"view field {name} is not finite: {v!r}")
        if b <= 0 or a <= 0:
            raise ViewFieldError(f"view field semi_axes must be positive, got [{a}, {b}]")
        if a < b:  # normalise: a is the major axis
            a, b, phi = b, a, phi + 90.0
        phi = (phi + 90.0) % 180.0 - 90.0
        object.__setattr__(self, "center", (cx, cy))
        object.__setattr__(self, "semi_axes", (a, b))
        object.__setattr__(self, "angle_deg", phi)
        if self.inner is not None:
            self._check_inner(self.inner)

    def _check_inner(self, inner) -> None:
        if not isinstance(inner, ViewField):
            raise ViewFieldError(f"view field inner must be a ViewField or None, got {type(inner).__name__}")
        if inner.inner is not None:
            raise ViewFieldError("view field inner ellipse cannot hold an inner ellipse of its own")
        if inner.semi_axes[0] >= self.semi_axes[0]:
            raise ViewFieldError(f"view field inner semi-axis {inner.semi_axes[0]:g} px must be below the outer "
                                 f"one, {self.semi_axes[0]:g} px")
        if float(self.precalibrated_radius(np.array([inner.center]))[0]) >= self.r_max:
            raise ViewFieldError(f"view field inner centre ({inner.center[0]:g}, {inner.center[1]:g}) lies outside "
                                 f"the outer ellipse")

    def with_inner(self, inner: "ViewField | None") -> "ViewField":
        """The same outer ellipse with the inner ellipse ``inner`` (None: without one)."""
        return ViewField(self.center, self.semi_axes, self.angle_deg, inner)

    @property
    def outer(self) -> "ViewField":
        """The outer ellipse alone (no inner one)."""
        return self if self.inner is None else ViewField(self.center, self.semi_axes, self.angle_deg)

    # -- construction and serialisation -------------------------------------------------
    @classmethod
    def circle(cls, cx: float, cy: float, radius: float) -> "ViewField":
        return cls((cx, cy), (radius, radius), 0.0)

    @classmethod
    def from_dict(cls, d: dict) -> "ViewField":
        """Parse ``{"center": [cx, cy], "semi_axes": [a, b], "angle_deg": phi[, "inner": {same keys}]}``."""
        if not isinstance(d, dict):
            raise ViewFieldError(f"view field must be an object, got {type(d).__name__}")
        try:
            center = d["center"]
            axes = d["semi_axes"]
        except KeyError as exc:
            raise ViewFieldError(f"view field is missing {exc.args[0]!r}") from None
        for key, val in (("center", center), ("semi_axes", axes)):
            if (not isinstance(val, (list, tuple)) or len(val) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in val)):
                raise ViewFieldError(f"view field {key} must be two numbers, got {val!r}")
        angle = d.get("angle_deg", 0.0)
        if not isinstance(angle, (int, float)) or isinstance(angle, bool):
            raise ViewFieldError(f"view field angle_deg must be a number, got {angle!r}")
        inner = d.get("inner")
        if inner is not None:
            if isinstance(inner, dict) and "inner" in inner:
                raise ViewFieldError("view field inner ellipse cannot hold an inner ellipse of its own")
            try:
                inner = cls.from_dict(inner)
            except ViewFieldError as exc:
                raise ViewFieldError(f"view field inner: {exc}") from None
        try:
            return cls(tuple(center), tuple(axes), float(angle), inner)
        except OverflowError:  # an integer too large for a float, e.g. 1e400 written without a point
            raise ViewFieldError(f"view field has a number out of range: {str(d)[:80]}") from None

    def to_dict(self) -> dict:
        """The object :meth:`from_dict` reads; ``"inner"`` only when there is an inner ellipse."""
        d = {"center": [float(self.center[0]), float(self.center[1])],
             "semi_axes": [float(self.semi_axes[0]), float(self.semi_axes[1])],
             "angle_deg": float(self.angle_deg)}
        if self.inner is not None:
            d["inner"] = self.inner.to_dict()
        return d

    # -- precalibration, eq. (4) ---------------------------------------------------------
    @property
    def r_max(self) -> float:
        """Radius of the view-field circle in the precalibrated image (= a), pixels."""
        return self.semi_axes[0]

    @property
    def A(self) -> np.ndarray:
        """The 2x2 precalibration matrix A = Rot(phi) diag(1, a/b) Rot(-phi)."""
        phi = math.radians(self.angle_deg)
        a, b = self.semi_axes
        return _rot(phi) @ np.diag([1.0, a / b]) @ _rot(-phi)

    @property
    def A_inv(self) -> np.ndarray:
        phi = math.radians(self.angle_deg)
        a, b = self.semi_axes
        return _rot(phi) @ np.diag([1.0, b / a]) @ _rot(-phi)

    def to_precalibrated(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> precalibrated points u (N, 2), eq. (4)."""
        p = np.asarray(pixels, dtype=float)
        return (p - np.asarray(self.center)) @ self.A.T

    def from_precalibrated(self, u: np.ndarray) -> np.ndarray:
        """Precalibrated points u (N, 2) -> pixels (N, 2)."""
        u = np.asarray(u, dtype=float)
        return u @ self.A_inv.T + np.asarray(self.center)

    def precalibrated_radius(self, pixels: np.ndarray) -> np.ndarray:
        """r = |A (p - c)| (N,), pixels."""
        return np.linalg.norm(self.to_precalibrated(pixels), axis=-1)

    def contains(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask (N,) of pixels seen by the camera: inside the outer ellipse shrunk by ``margin``
        precalibrated px and outside the inner ellipse (when there is one) grown by ``margin`` of its own
        precalibrated px (:meth:`in_inner`)."""
        inside = self.precalibrated_radius(pixels) <= self.r_max - margin
        if self.inner is not None:
            inside &= ~self.in_inner(pixels, margin)
        return inside

    def in_inner(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask (N,) of pixels inside the inner ellipse grown by ``margin`` (its precalibrated px);
        all False without an inner ellipse."""
        if self.inner is None:
            return np.zeros(np.atleast_2d(np.asarray(pixels, float)).shape[0], bool)
        return self.inner.precalibrated_radius(pixels) <= self.inner.r_max + margin

    def boundary(self, n: int = 256) -> np.ndarray:
        """Points (n, 2) on the ellipse, in pixels."""
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        circle = self.r_max * np.stack([np.cos(t), np.sin(t)], axis=1)
        return self.from_precalibrated(circle)

    def scaled(self, rho: float) -> "ViewField":
        """The same view field (and inner ellipse) in an image scaled by rho about the pixel origin."""
        return ViewField((self.center[0] * rho, self.center[1] * rho),
                         (self.semi_axes[0] * rho, self.semi_axes[1] * rho), self.angle_deg,
                         None if self.inner is None else self.inner.scaled(rho))


#: detected view fields within this fraction of r_max (centre and semi-axes) of their median are one lens's
MERGE_TOLERANCE = 0.02


def shared_view_fields(view_fields, tolerance: float = MERGE_TOLERANCE) -> list[ViewField]:
    """The same lens seen in several images has one view field. Every detection whose centre and semi-axes lie
    within ``tolerance`` · r_max of the detections' median becomes the mean of those detections (the detection
    noise divided by the square root of their number; on the 15 ocamcalib_fisheye2 images the per-image centres
    scatter by 1.6 px in x and 1.1 px in y, their mean lies 0.4 px from OCamCalib's, so the calibration
    ``omnisfm reconstruct`` reports has the lens's centre rather than one image's fit, 1.9 px off for the first
    image; theta(r) about it is as good either way, 0.38 / 0.39 deg median); the others (another lens, a
    failed fit) keep their own. The mean keeps the members' inner ellipse when they all have the same one (the
    joint detection of :mod:`core.viewfield.inner` gives one lens one), else has none. Returns a list as long
    as ``view_fields``."""
    vfs = list(view_fields)
    if len(vfs) < 2:
        return vfs
    centres = np.array([v.center for v in vfs], float)
    axes = np.array([v.semi_axes for v in vfs], float)
    c_ref, a_ref = np.median(centres, axis=0), np.median(axes, axis=0)
    tol = tolerance * float(np.median([v.r_max for v in vfs]))
    near = (np.hypot(*(centres - c_ref).T) <= tol) & (np.abs(axes - a_ref).max(axis=1) <= tol)
    if near.sum() < 2:
        return vfs
    members = [v for v, ok in zip(vfs, near) if ok]
    first = members[0].angle_deg
    d_angle = np.mean([((v.angle_deg - first + 90.0) % 180.0) - 90.0 for v in members])
    c, a = centres[near].mean(axis=0), axes[near].mean(axis=0)
    inners = {v.inner for v in members}
    mean = ViewField((float(c[0]), float(c[1])), (float(a[0]), float(a[1])), float(first + d_angle),
                     inners.pop() if len(inners) == 1 else None)
    return [mean if ok else v for v, ok in zip(vfs, near)]

"""The noncentral catadioptric camera of Mičušík–Pajdla §5.2, eq. (24): a lens looking at a mirror.

An image point u is back-projected by the lens (K, pose R_c, t_c relative to the mirror) to a viewing
ray, the ray meets the mirror at x and is reflected to the scene direction p:

    x = λ R_cᵀ K⁻¹ u + t_c,      p = d − 2 (d · n̂) n̂,  d = R_cᵀ K⁻¹ u / |K⁻¹ u|          (eq. 24)

all in the mirror frame (F at the origin, z the mirror axis towards the lens, :mod:`.mirrors`). The
pose of the mirror in the world, (R_m, t_m) of eq. 24, is the pose of the view: a view with
``mirror_from_world`` (R, t), X_m = R X_w + t, has x_w = Rᵀ (x − t), p_w = Rᵀ p (so R_m = R, t_m = −Rᵀ t).

Lenses: "perspective" (a pinhole at t_c; the slightly noncentral, non-telecentric case of Fig. 14) and
"telecentric" (orthographic: parallel rays along the lens axis through the points t_c + R_cᵀ (K⁻¹u)_xy;
with an ideal alignment and a parabolic mirror the camera is exactly central, §4.1.1).

The flat parameter vector (``PARAM_NAMES`` + the mirror's parameters) has named groups so a bundle
adjustment can freeze them:

  focal (f: px, or px per scene unit for a telecentric lens), aspect_skew (fy / fx, skew), centre (cx, cy),
  lens_tilt (w_x, w_y), lens_roll (w_z), lens_offset (t_x, t_y), lens_distance (t_z), mirror (a | A, B | R)

with the lens orientation camera-to-mirror = exp([w]ₓ) · diag(1, −1, −1) (the ideal lens looks down the
mirror axis, w = 0; w is a rotation vector in the mirror frame). A rotation about the mirror axis is a
gauge freedom of an axially symmetric mirror (it moves the world frame), hence ``lens_roll`` is frozen by
default; for a telecentric lens the distance t_z along its rays is a gauge as well.

Central frame. The registry's central models (core/cameras) send the image x, y axes to the ray's x, y
(no mirror flip, see ``paracatadioptric``); physically the image y axis of a lens looking down the mirror
axis is −y of the mirror frame. Hence mirror-frame rays = ``MIRROR_FROM_CENTRAL`` @ central rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.cameras.base import Camera
from core.cameras.noncentral.mirrors import MIRRORS, Mirror, MirrorError, make_mirror
from core.errors import InputError
from core.geometry.rotations import so3_exp
from core.viewfield.precalibration import ViewField

#: reflection between the central models' ray frame and the mirror frame (diag(1, -1, 1))
MIRROR_FROM_CENTRAL = np.diag([1.0, -1.0, 1.0])
#: camera-to-mirror rotation of the ideal lens looking down the mirror axis (= its own transpose)
IDEAL_MIRROR_FROM_LENS = np.diag([1.0, -1.0, -1.0])
LENSES = ("perspective", "telecentric")
PARAM_NAMES = ("f", "aspect", "skew", "cx", "cy", "w_x", "w_y", "w_z", "t_x", "t_y", "t_z")
BASE_GROUPS = {"focal": (0,), "aspect_skew": (1, 2), "centre": (3, 4), "lens_tilt": (5, 6),
               "lens_roll": (7,), "lens_offset": (8, 9), "lens_distance": (10,)}


class NoncentralModelError(InputError):
    """Invalid noncentral camera configuration or parameters (the message names the value)."""


@dataclass(frozen=True)
class Rays:
    """Reflected rays of eq. (24): points on the mirror (N, 3), unit directions (N, 3), valid mask (N,)."""

    points: np.ndarray
    directions: np.ndarray
    valid: np.ndarray

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Rays":
        """The rays in the world frame of a view with mirror_from_world (R, t): x_w = Rᵀ (x − t), p_w = Rᵀ p."""
        return Rays((self.points - t) @ R, self.directions @ R, self.valid)


@dataclass(frozen=True)
class NoncentralCatadioptric:
    """A lens + mirror camera (eq. 24): configuration ``mirror`` kind, ``lens`` kind and mirror rim.

    The parameters are a flat vector (see module docstring); ``param_names``/``groups`` name its entries.
    """

    mirror: str = "parabolic"
    lens: str = "perspective"
    rim_radius: float = math.inf
    image_size: tuple[int, int] | None = None
    param_names: tuple[str, ...] = field(init=False)
    groups: dict[str, tuple[int, ...]] = field(init=False, compare=False)

    def __post_init__(self) -> None:
        if self.mirror not in MIRRORS:
            raise NoncentralModelError(f"unknown mirror {self.mirror!r}; known: {', '.join(MIRRORS)}")
        if self.lens not in LENSES:
            raise NoncentralModelError(f"unknown lens {self.lens!r}; known: {', '.join(LENSES)}")
        if not self.rim_radius > 0:
            raise NoncentralModelError(f"rim_radius must be > 0, got {self.rim_radius!r}")
        mirror_names = MIRRORS[self.mirror].param_names
        object.__setattr__(self, "param_names", PARAM_NAMES + mirror_names)
        groups = dict(BASE_GROUPS)
        groups["mirror"] = tuple(range(len(PARAM_NAMES), len(PARAM_NAMES) + len(mirror_names)))
        object.__setattr__(self, "groups", groups)

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def default_frozen_groups(self) -> tuple[str, ...]:
        """Groups fixed by default: square pixels and zero skew (§5.4.1), the roll gauge, and for a
        telecentric lens the distance gauge."""
        frozen = ("aspect_skew", "lens_roll")
        return frozen + (("lens_distance",) if self.lens == "telecentric" else ())

    def make_params(self, f: float, centre, mirror_params, *, lens_rotvec=(0.0, 0.0, 0.0),
                    lens_centre=(0.0, 0.0, 0.0), aspect: float = 1.0, skew: float = 0.0) -> np.ndarray:
        """Assemble the flat parameter vector (n_params,)."""
        p = np.concatenate([[f, aspect, skew], np.ravel(centre), np.ravel(lens_rotvec),
                            np.ravel(lens_centre), np.ravel(mirror_params)]).astype(float)
        self.validate(p)
        return p

    def validate(self, params: np.ndarray) -> np.ndarray:
        params = np.asarray(params, float)
        if params.shape != (self.n_params,):
            raise NoncentralModelError(f"noncentral {self.mirror}/{self.lens} takes {self.n_params} parameters "
                                       f"{self.param_names}, got shape {params.shape}")
        if not np.all(np.isfinite(params)):
            raise NoncentralModelError(f"noncentral parameters are not finite: {params.tolist()}")
        if params[0] <= 0 or params[1] <= 0:
            raise NoncentralModelError(f"focal and aspect must be > 0, got {params[0]!r}, {params[1]!r}")
        return params

    # ---- pieces of eq. 24 ---------------------------------------------------------------------
    def mirror_surface(self, params: np.ndarray) -> Mirror:
        params = np.asarray(params, float)
        try:
            return make_mirror(self.mirror, params[len(PARAM_NAMES):], self.rim_radius)
        except MirrorError as exc:
            raise NoncentralModelError(str(exc)) from None

    @staticmethod
    def K(params: np.ndarray) -> np.ndarray:
        """The upper-triangular calibration (3, 3): [[f, skew, cx], [0, aspect f, cy], [0, 0, 1]]."""
        f, aspect, skew, cx, cy = (float(v) for v in params[:5])
        return np.array([[f, skew, cx], [0.0, aspect * f, cy], [0.0, 0.0, 1.0]])

    @staticmethod
    def mirror_from_lens(params: np.ndarray) -> np.ndarray:
        """R_cᵀ (3, 3): lens-frame directions to mirror-frame directions, exp([w]ₓ) · diag(1, −1, −1)."""
        return so3_exp(np.asarray(params[5:8], float)) @ IDEAL_MIRROR_FROM_LENS

    def lens_rays(self, pixels: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Viewing rays of the lens in the mirror frame: origins (N, 3), unit directions (N, 3)."""
        pixels = np.atleast_2d(np.asarray(pixels, float))
        params = np.asarray(params, float)
        f, aspect, skew, cx, cy = params[:5]
        qy = (pixels[:, 1] - cy) / (aspect * f)
        qx = (pixels[:, 0] - cx - skew * qy) / f
        M = self.mirror_from_lens(params)
        t_c = params[8:11]
        if self.lens == "perspective":
            d = np.stack([qx, qy, np.ones_like(qx)], axis=1) @ M.T
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            return np.broadcast_to(t_c, d.shape).copy(), d
        o = np.stack([qx, qy, np.zeros_like(qx)], axis=1) @ M.T + t_c
        return o, np.broadcast_to(M[:, 2], o.shape).copy()

    def lens_project(self, points: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Image (N, 2) of mirror-frame points (N, 3) by the lens alone (the inverse of ``lens_rays``)."""
        points = np.atleast_2d(np.asarray(points, float))
        params = np.asarray(params, float)
        q = (points - params[8:11]) @ self.mirror_from_lens(params)   # lens frame
        if self.lens == "perspective":
            q = q / q[:, 2:3]
        else:
            q = np.concatenate([q[:, :2], np.ones((len(q), 1))], axis=1)
        return (q @ self.K(params).T)[:, :2]

    # ---- eq. 24 -------------------------------------------------------------------------------
    def backproject(self, pixels: np.ndarray, params: np.ndarray, bounded: bool = True) -> Rays:
        """Pixels (N, 2) -> reflected rays in the mirror frame (eq. 24); misses of the mirror are invalid.

        ``bounded=False``: the surface continues past the rim and the image border (for iterative solvers).
        """
        params = self.validate(params)
        mirror = self.mirror_surface(params)
        o, d = self.lens_rays(pixels, params)
        x, _, hit = mirror.intersect(o, d, bounded)
        p = mirror.reflect(np.where(hit[:, None], x, np.array([0.0, 0.0, 1.0])), d)
        valid = hit
        if bounded and self.image_size is not None:
            W, H = self.image_size
            px = np.atleast_2d(pixels)
            valid = valid & (px[:, 0] >= -0.5) & (px[:, 1] >= -0.5) & (px[:, 0] <= W - 0.5) & (px[:, 1] <= H - 0.5)
        return Rays(x, p, valid)

    # ---- the image of the mirror and its central approximation (§5.1) -------------------------
    def axis_pixel(self, params: np.ndarray) -> np.ndarray:
        """Image (2,) of the mirror's vertex on its axis."""
        mirror = self.mirror_surface(params)
        o, d = np.array([[0.0, 0.0, 10.0 * _mirror_size(mirror)]]), np.array([[0.0, 0.0, -1.0]])
        x, _, hit = mirror.intersect(o, d)
        if not hit[0]:
            raise NoncentralModelError("the mirror axis does not meet the mirror")
        return self.lens_project(x, params)[0]

    def rim_pixels(self, params: np.ndarray, n: int = 64) -> np.ndarray:
        """Image (n, 2) of the mirror's rim circle (requires a finite rim_radius)."""
        if not math.isfinite(self.rim_radius):
            raise NoncentralModelError("rim_pixels needs a finite rim_radius")
        mirror = self.mirror_surface(params)
        phi = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        rho = np.full(n, self.rim_radius)
        z = _surface_height(mirror, rho)
        return self.lens_project(np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1), params)

    def view_field(self, params: np.ndarray) -> ViewField:
        """The circle (centre = image of the mirror vertex, radius = mean image radius of the rim)."""
        c = self.axis_pixel(params)
        r = float(np.mean(np.linalg.norm(self.rim_pixels(params) - c, axis=1)))
        return ViewField.circle(float(c[0]), float(c[1]), r)


def _mirror_size(mirror: Mirror) -> float:
    return max(mirror.params) if not math.isfinite(mirror.rim_radius) else max(mirror.rim_radius, *mirror.params)


def _surface_height(mirror: Mirror, rho: np.ndarray) -> np.ndarray:
    """z (N,) of the mirror surface at distances rho (N,) from the axis (the lens side)."""
    o = np.stack([rho, np.zeros_like(rho), np.full_like(rho, 10.0 * _mirror_size(mirror))], axis=1)
    unbounded = type(mirror)(mirror.params)
    x, _, hit = unbounded.intersect(o, np.broadcast_to([0.0, 0.0, -1.0], o.shape))
    if not np.all(hit):
        raise NoncentralModelError(f"the {mirror.kind} mirror has no surface at radius {rho[~hit][0]!r}")
    return x[:, 2]


def central_approximation(model: NoncentralCatadioptric, params: np.ndarray, n: int = 400) -> Camera:
    """The central registry camera (§5.1: paracatadioptric, hyperbolic, spherical) closest to the model.

    Fits the central model's parameters and the image centre (view field = ``model.view_field``) to the
    reflected directions of pixels on a polar grid, by least squares on the sine of the angular error.
    The rays of the returned Camera are in the central frame: mirror rays ≈ MIRROR_FROM_CENTRAL @ rays.
    """
    from scipy.optimize import least_squares

    from core.cameras.registry import make_model

    params = model.validate(params)
    vf = model.view_field(params)
    c, r_rim = np.asarray(vf.center), vf.r_max
    rr, phi = np.meshgrid(np.linspace(0.05, 0.999, n // 20) * r_rim, np.linspace(0, 2 * math.pi, 20, endpoint=False))
    pixels = c + np.stack([rr.ravel() * np.cos(phi.ravel()), rr.ravel() * np.sin(phi.ravel())], axis=1)
    rays = model.backproject(pixels, params)
    pixels, target = pixels[rays.valid], rays.directions[rays.valid] @ MIRROR_FROM_CENTRAL
    if len(pixels) < 10:
        raise NoncentralModelError("the lens sees too little of the mirror to fit a central model")
    central = make_model(MIRRORS[model.mirror].central_model)
    rim_rays = model.backproject(model.rim_pixels(params) * 0.999 + 0.001 * c, params)
    theta_rim = float(np.mean(np.arccos(np.clip(rim_rays.directions[rim_rays.valid, 2], -1, 1))))
    x0 = np.concatenate([central.initial_params(r_rim, min(theta_rim, math.pi - 1e-3)), c])
    k = len(x0) - 2

    def residual(x):
        cam = Camera(central, x[:k], ViewField.circle(x[k], x[k + 1], r_rim))
        return np.cross(cam.pixels_to_rays(pixels), target).ravel()

    lower = np.concatenate([[b[0] for b in central.bounds], [-np.inf, -np.inf]])
    upper = np.concatenate([[b[1] for b in central.bounds], [np.inf, np.inf]])
    x0 = np.clip(x0, lower + 1e-9, upper - 1e-9)
    fit = least_squares(residual, x0, bounds=(lower, upper), x_scale="jac")
    return Camera(central, fit.x[:k], ViewField.circle(fit.x[k], fit.x[k + 1], r_rim))


def pose_from_central(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A relative pose (R, t) estimated with a central registry camera (contract frame) -> the mirror frames
    of eq. (24): conjugation by MIRROR_FROM_CENTRAL (a reflection, so R stays a rotation)."""
    F = MIRROR_FROM_CENTRAL
    return F @ np.asarray(R, float) @ F, F @ np.asarray(t, float)


def params_from_central(model: NoncentralCatadioptric, camera: Camera, mirror_params, lens_distance: float
                        ) -> np.ndarray:
    """Initial parameters (P,) of the ideally aligned rig that mimics a central autocalibration (§5, §5.4.1).

    The lens sits on the mirror axis at ``lens_distance`` looking down it, the principal point is the view-field
    centre of ``camera`` and the focal length (px per scene unit for a telecentric lens) is the least-squares
    scale matching the rig's image radius of each reflected angle theta to the central camera's r(theta); for
    the telecentric parabolic rig this reproduces the central camera exactly.
    """
    if not lens_distance > 0:
        raise NoncentralModelError(f"lens_distance must be > 0, got {lens_distance!r}")
    centre = np.asarray(camera.view_field.center, float)
    unit = model.make_params(1.0, (0.0, 0.0), mirror_params, lens_centre=(0.0, 0.0, lens_distance))
    mirror = model.mirror_surface(unit)
    rim = mirror.rim_radius if math.isfinite(mirror.rim_radius) else max(mirror.params)
    rho = np.linspace(0.02, 1.0, 60) * rim
    x = np.stack([rho, np.zeros_like(rho), _surface_height(mirror, rho)], axis=1)
    r_unit = np.linalg.norm(model.lens_project(x, unit), axis=1)
    o, d = model.lens_rays(model.lens_project(x, unit), unit)
    theta = np.arccos(np.clip(mirror.reflect(x, d)[:, 2], -1.0, 1.0))
    r_central, ok = camera.model.r_of_theta(theta, camera.params, r_hint=camera.r_max)
    ok &= r_central <= camera.r_max * 1.2
    if ok.sum() < 5:
        raise NoncentralModelError("the central camera does not cover the mirror's angles; cannot initialise")
    f = float(np.sum(r_unit[ok] * r_central[ok]) / np.sum(r_unit[ok] ** 2))
    return model.make_params(f, centre, mirror_params, lens_centre=(0.0, 0.0, lens_distance))

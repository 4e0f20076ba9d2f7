"""Radially symmetric central camera models, and the camera that composes one with a view field.

Every central model of Mičušík–Pajdla §3 (eq. 1: p = (h(r) u, g(r))) is, after precalibration,
a monotonic function theta(r) from the precalibrated radius r (pixels) to the angle between the
ray and the optical axis: theta = atan2(r h(r), g(r)). A model therefore implements only

* ``theta_derivatives(r, params)`` -> (theta, dtheta/dr, dtheta/dparams), analytic,
* optionally ``r_of_theta(theta, params)`` in closed form (a safeguarded Newton inverse is the default),

and the :class:`Camera` does the rest generically: pixel -> unit ray, ray (any direction, also
backwards) -> pixel or invisible, and the Jacobians of projection with respect to the 3D point,
the model parameters and the view-field centre (chain rule through dr/dp = -theta_p / theta_r).

Models are small stateless objects: constants (theta_max, r_max of eq. 17 models) are fixed at
construction, the free parameters are a flat vector with named index groups
("scale", "distortion") that bundle adjustment can freeze (PoseLib/COLMAP camera models).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from core.viewfield.precalibration import ViewField


class CameraModelError(ValueError):
    """Invalid camera model name, constants or parameters (the message names the value)."""


class RadialModel(ABC):
    """A central, axially symmetric mapping theta(r) with a flat parameter vector."""

    name: ClassVar[str]
    family: ClassVar[str]  # "fisheye" | "paracatadioptric" | "hyperbolic" | "spherical" | "perspective"
    param_names: ClassVar[tuple[str, ...]]
    groups: ClassVar[dict[str, tuple[int, ...]]] = {}

    # ---- required ----------------------------------------------------------------------
    @abstractmethod
    def theta_derivatives(self, r: np.ndarray, params: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """theta (N,), dtheta/dr (N,), dtheta/dparams (N, P) at radii r (N,) px."""

    @abstractmethod
    def r_limit(self, params: np.ndarray) -> float:
        """Largest radius (px) on which theta(r) is defined and strictly increasing (may be inf)."""

    # ---- optional, with generic defaults ----------------------------------------------
    def constants(self) -> dict:
        """Fixed constants of the model (e.g. theta_max, r_max for eq. 17), JSON-serialisable."""
        return {}

    def theta(self, r: np.ndarray, params: np.ndarray) -> np.ndarray:
        return self.theta_derivatives(np.asarray(r, float), np.asarray(params, float))[0]

    def derivatives_at(self, theta: np.ndarray, r: np.ndarray, params: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """dtheta/dr (N,) and dtheta/dparams (N, P) at the radii r (N,) px of known angles theta (N,) =
        theta(r) (what :meth:`r_of_theta` returned them for). Default: :meth:`theta_derivatives` of r; a model
        that finds theta(r) iteratively but has r(theta) in closed form evaluates them at theta directly."""
        _, th_r, th_p = self.theta_derivatives(r, params)
        return th_r, th_p

    def validate_params(self, params: np.ndarray) -> None:
        params = np.asarray(params, float)
        if params.shape != (len(self.param_names),):
            raise CameraModelError(
                f"{self.name} takes {len(self.param_names)} parameters {self.param_names}, "
                f"got shape {params.shape}")
        if not np.all(np.isfinite(params)):
            raise CameraModelError(f"{self.name} parameters are not finite: {params.tolist()}")

    def r_of_theta(self, theta: np.ndarray, params: np.ndarray, r_hint: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Radii r (N,) with theta(r) = theta and a validity mask (N,).

        Default: bracketed Newton on [0, r_search] where r_search = min(r_limit, 4 * r_hint).
        Angles beyond the model's range are invalid (r = nan is never returned: invalid r = 0).
        """
        theta = np.asarray(theta, float)
        params = np.asarray(params, float)
        r_hi = self.r_limit(params)
        if not math.isfinite(r_hi):
            r_hi = 4.0 * (r_hint if r_hint else 1000.0)
        r_hi = r_hi * (1 - 1e-12)
        t_hi = float(self.theta(np.array([r_hi]), params)[0])
        valid = (theta >= 0) & (theta <= t_hi)
        lo = np.zeros_like(theta)
        hi = np.full_like(theta, r_hi)
        # initial guess by linear interpolation, then safeguarded Newton
        r = np.clip(theta / max(t_hi, 1e-300) * r_hi, 0, r_hi)
        for _ in range(60):
            t, dt, _ = self.theta_derivatives(r, params)
            f = t - theta
            lo = np.where(f < 0, r, lo)
            hi = np.where(f > 0, r, hi)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = f / dt
            r_new = r - step
            bad = ~np.isfinite(r_new) | (r_new <= lo) | (r_new >= hi)
            r_new = np.where(bad, 0.5 * (lo + hi), r_new)
            if np.all(np.abs(r_new - r) <= 1e-12 * np.maximum(1.0, r_hi)):
                r = r_new
                break
            r = r_new
        r = np.where(valid, r, 0.0)
        return r, valid

    @abstractmethod
    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """A sensible starting parameter vector for a view field of radius r_max and FOV 2*theta_max."""


@dataclass(frozen=True)
class Camera:
    """A radial model with parameters, placed in the image by a view field (precalibration).

    Parameters
    ----------
    model : RadialModel
        theta(r) of the precalibrated radius r (px), radians (:func:`core.cameras.registry.make_model`).
    params : ndarray (P,)
        The model's parameters, in its own units (:attr:`RadialModel.param_names`).
    view_field : ViewField
        The view-field ellipse, px; it maps pixels to precalibrated points (eq. 4).

    ``pixels_to_rays`` maps pixels (N, 2) to unit rays (N, 3) (also past 90 degrees off-axis),
    ``rays_to_pixels`` rays (N, 3) to pixels (N, 2) and visibility (N,); ``theta_of_r`` (rad) and
    ``fov_deg`` describe the lens.

    The full parameter vector used by bundle adjustment is ``(model params..., cx, cy)``;
    ``groups`` names its index sets: the model's groups plus "centre".
    """

    model: RadialModel
    params: np.ndarray
    view_field: ViewField
    _params: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        params = np.array(self.params, dtype=float).reshape(-1)
        self.model.validate_params(params)
        params.setflags(write=False)
        object.__setattr__(self, "params", params)

    # ---- parameter vector ------------------------------------------------------------------
    @property
    def full_params(self) -> np.ndarray:
        return np.concatenate([self.params, np.asarray(self.view_field.center, float)])

    @property
    def groups(self) -> dict[str, tuple[int, ...]]:
        n = len(self.params)
        g = dict(self.model.groups)
        g["centre"] = (n, n + 1)
        return g

    def with_full_params(self, full: np.ndarray) -> "Camera":
        full = np.asarray(full, float)
        n = len(self.params)
        vf = ViewField((full[n], full[n + 1]), self.view_field.semi_axes, self.view_field.angle_deg,
                       self.view_field.inner)
        return Camera(self.model, full[:n], vf)

    def with_params(self, params: np.ndarray) -> "Camera":
        return Camera(self.model, params, self.view_field)

    # ---- radial mapping ----------------------------------------------------------------------
    @property
    def r_max(self) -> float:
        return self.view_field.r_max

    def theta_of_r(self, r: np.ndarray) -> np.ndarray:
        return self.model.theta(np.asarray(r, float), self.params)

    def theta_of_r_table(self, n: int = 64) -> np.ndarray:
        """(n, 2) samples [r, theta] with r from 0 to r_max (precalibrated px), theta in radians."""
        r = np.linspace(0.0, self.r_max, n)
        return np.stack([r, self.theta_of_r(r)], axis=1)

    def fov_deg(self) -> float:
        """Full field of view 2 theta(r_max), degrees."""
        return float(np.degrees(2.0 * self.theta_of_r(np.array([self.r_max]))[0]))

    # ---- pixels <-> rays ---------------------------------------------------------------------
    def pixels_to_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> unit rays (N, 3) in the camera frame (z may be negative past 90 deg)."""
        u = self.view_field.to_precalibrated(np.atleast_2d(pixels))
        return rays_from_precalibrated(self.model, self.params, u)

    def rays_to_pixels(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays or points (N, 3), any direction -> pixels (N, 2) and visibility (N,).

        Visible means the model maps the ray's angle to a radius inside the view field
        (r <= r_max, with a relative tolerance of 1e-9). Invisible rows get finite placeholder pixels.
        """
        X = np.atleast_2d(np.asarray(rays, float))
        u, valid = precalibrated_from_rays(self.model, self.params, X, self.r_max)
        r = np.linalg.norm(u, axis=1)
        visible = valid & (r <= self.r_max * (1 + 1e-9))
        return self.view_field.from_precalibrated(u), visible

    def project_with_jacobians(self, X: np.ndarray):
        """Project points X (N, 3) with Jacobians.

        Returns (pixels (N, 2), visible (N,), J_point (N, 2, 3), J_params (N, 2, P+2)) where the
        parameter Jacobian is with respect to ``full_params`` (model params then centre).
        """
        X = np.atleast_2d(np.asarray(X, float))
        x, y, z = X[:, 0], X[:, 1], X[:, 2]
        rho2 = x * x + y * y
        rho = np.sqrt(rho2)
        n2 = rho2 + z * z
        theta = np.arctan2(rho, z)
        r, valid = self.model.r_of_theta(theta, self.params, r_hint=self.r_max)
        th_r, th_p = self.model.derivatives_at(np.where(valid, theta, 0.0), r, self.params)
        with np.errstate(divide="ignore", invalid="ignore"):
            dr_dtheta = np.where(valid, 1.0 / th_r, 0.0)
        # unit direction in the image plane; on the axis use the limit of (x, y)/rho
        safe = rho > 1e-12 * np.sqrt(np.maximum(n2, 1e-300))
        rho_s = np.where(safe, rho, 1.0)
        dirx = np.where(safe, x / rho_s, 1.0)
        diry = np.where(safe, y / rho_s, 0.0)
        u = np.stack([r * dirx, r * diry], axis=1)
        pixels = self.view_field.from_precalibrated(u)
        rr = np.linalg.norm(u, axis=1)
        visible = (valid & (rr <= self.r_max * (1 + 1e-9)) & np.all(np.isfinite(X), axis=1)
                   & (n2 > 0))

        # dtheta/dX
        n2_s = np.where(n2 > 0, n2, 1.0)
        dth = np.stack([z * dirx / n2_s, z * diry / n2_s, -rho / n2_s], axis=1)  # (N,3)
        # d(dir)/dX: dir = (x, y)/rho
        inv_rho = np.where(safe, 1.0 / rho_s, 0.0)
        ddir = np.zeros((len(X), 2, 3))
        ddir[:, 0, 0] = inv_rho * (1 - dirx * dirx)
        ddir[:, 0, 1] = -inv_rho * dirx * diry
        ddir[:, 1, 0] = -inv_rho * dirx * diry
        ddir[:, 1, 1] = inv_rho * (1 - diry * diry)
        # near the axis r/rho -> dr/dtheta / |z|, use that limit for the direction term
        ratio = np.where(safe, r * inv_rho, dr_dtheta / np.maximum(np.abs(z), 1e-300))
        du_dX = (dr_dtheta[:, None, None] * np.stack([dirx, diry], 1)[:, :, None] * dth[:, None, :])
        du_dX += np.where(safe[:, None, None], r[:, None, None] * ddir,
                          ratio[:, None, None] * np.array([[1.0, 0, 0], [0, 1.0, 0]])[None])
        Ainv = self.view_field.A_inv
        J_point = np.matmul(Ainv, du_dX)

        # parameters: r(theta; p) implicit, dr/dp = -theta_p / theta_r
        with np.errstate(divide="ignore", invalid="ignore"):
            dr_dp = np.where(valid[:, None], -th_p / th_r[:, None], 0.0)
        with np.errstate(invalid="ignore"):
            du_dp = np.stack([dirx, diry], 1)[:, :, None] * dr_dp[:, None, :]
        du_dp[~valid] = 0.0  # no derivative where the point has no image (flagged by ``visible``)
        J_model = np.matmul(Ainv, du_dp)
        J_centre = np.broadcast_to(np.eye(2), (len(X), 2, 2))
        J_params = np.concatenate([J_model, J_centre], axis=2)
        return pixels, visible, J_point, J_params

    # ---- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"type": self.model.family, "model": self.model.name,
                "params": {k: float(v) for k, v in zip(self.model.param_names, self.params)},
                "constants": self.model.constants(),
                "view_field": self.view_field.to_dict()}


def rays_from_precalibrated(model: RadialModel, params: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Precalibrated points u (N, 2) -> unit rays (N, 3): (sin(theta) u/|u|, cos(theta))."""
    u = np.atleast_2d(np.asarray(u, float))
    r = np.linalg.norm(u, axis=1)
    theta = model.theta(r, params)
    s = np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(r > 0, s / np.where(r > 0, r, 1.0), 0.0)
    return np.stack([u[:, 0] * scale, u[:, 1] * scale, np.cos(theta)], axis=1)


def precalibrated_from_rays(model: RadialModel, params: np.ndarray, X: np.ndarray,
                            r_hint: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rays or points (N, 3) -> precalibrated points u (N, 2) and validity (N,)."""
    X = np.atleast_2d(np.asarray(X, float))
    rho = np.hypot(X[:, 0], X[:, 1])
    theta = np.arctan2(rho, X[:, 2])
    r, valid = model.r_of_theta(theta, params, r_hint=r_hint)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rho > 0, r / np.where(rho > 0, rho, 1.0), 0.0)
    valid = valid & np.all(np.isfinite(X), axis=1) & (np.linalg.norm(X, axis=1) > 0)
    # on the axis the azimuth is undefined: use +x (as project_with_jacobians does), so that the
    # backward axis ray (theta = pi, r > 0) lands on its circle, not on the centre
    ux = np.where(rho > 0, X[:, 0] * scale, r)
    return np.stack([ux, X[:, 1] * scale], axis=1), valid

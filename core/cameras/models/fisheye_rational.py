"""The rational ("Nikon FC-E8") fish-eye models of Mičušík–Pajdla §4.2.1.

* ``fisheye_rational``: theta = a r / (1 + b r^2), eq. (15) first; Theorem 1 with
  a' = a / rho, b' = b / rho^2.
* ``fisheye_rational_1p``: eq. (17) first, i.e. eq. (15) with a eliminated by theta(r_max) = theta_max:
  theta = (1 + b R^2) theta_max r / (R (1 + b r^2)), R = r_max; Theorem 1 with R' = rho R, b' = b / rho^2.

Both are c r / (1 + b r^2) with c = a, resp. c = theta_max (1 + b R^2) / R:
dtheta/dr = c (1 - b r^2) / (1 + b r^2)^2, increasing for r < 1/sqrt(b) when b > 0 and for
r < 1/sqrt(-b) (where theta -> inf) when b < 0. The inverse is the root of b theta r^2 - c r + theta = 0
on the increasing branch, r = 2 theta / (c + sqrt(c^2 - 4 b theta^2)) (stable also for b -> 0).
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, ThetaMaxRmax, check_fov
from core.cameras.registry import register


def _rational_r_of_theta(theta: np.ndarray, c: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    theta = np.asarray(theta, float)
    disc = c * c - 4.0 * b * theta * theta
    valid = (theta >= 0) & (theta <= math.pi) & (disc >= 0)
    r = 2.0 * theta / (c + np.sqrt(np.maximum(disc, 0.0)))
    return np.where(valid, r, 0.0), valid


def _rational_r_limit(c: float, b: float) -> float:
    """Largest r with theta increasing and theta <= pi."""
    r_pi, ok = _rational_r_of_theta(np.array([math.pi]), c, b)
    if ok[0]:
        return float(r_pi[0])
    return 1.0 / math.sqrt(b)  # b > 0 and theta peaks below pi at r = 1/sqrt(b)


def _rational_core(r: np.ndarray, c: float, b: float):
    """theta, dtheta/dr, dtheta/dc, dtheta/db of theta = c r / (1 + b r^2)."""
    r2 = r * r
    den = 1.0 + b * r2
    theta = c * r / den
    return theta, c * (1.0 - b * r2) / den ** 2, r / den, -c * r * r2 / den ** 2


@register
class FisheyeRational(BoundedModel):
    """theta = a r / (1 + b r^2), eq. (15) first; a > 0 (rad/px), b (1/px^2)."""

    name = "fisheye_rational"
    family = "fisheye"
    param_names = ("a", "b")
    groups = {"scale": (0,), "distortion": (1,)}
    bounds = ((0.0, math.inf), (-math.inf, math.inf))

    def theta_derivatives(self, r, params):
        a, b = (float(v) for v in params)
        r = self.clamp(r, params)
        theta, th_r, th_a, th_b = _rational_core(r, a, b)
        return theta, th_r, np.stack([th_a, th_b], axis=1)

    def r_limit(self, params) -> float:
        a, b = (float(v) for v in params)
        return _rational_r_limit(a, b)

    def r_of_theta(self, theta, params, r_hint=None):
        a, b = (float(v) for v in params)
        return _rational_r_of_theta(theta, a, b)

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """b = 0 (the linear model, eq. 16) and a = theta_max / r_max."""
        check_fov(self.name, r_max, theta_max)
        return np.array([theta_max / r_max, 0.0])


@register
class FisheyeRational1p(ThetaMaxRmax, BoundedModel):
    """Eq. (17) first: theta = (1 + b R^2) theta_max r / (R (1 + b r^2)); b > -1/R^2."""

    name = "fisheye_rational_1p"
    family = "fisheye"
    param_names = ("b",)
    groups = {"scale": (), "distortion": (0,)}

    def param_bounds(self):
        return np.array([-1.0 / self.r_max ** 2]), np.array([math.inf])

    def _c(self, b: float) -> float:
        return self.theta_max * (1.0 + b * self.r_max ** 2) / self.r_max

    def theta_derivatives(self, r, params):
        b = float(params[0])
        r = self.clamp(r, params)
        theta, th_r, th_c, th_b = _rational_core(r, self._c(b), b)
        dc_db = self.theta_max * self.r_max
        return theta, th_r, (th_b + th_c * dc_db)[:, None]

    def r_limit(self, params) -> float:
        b = float(params[0])
        return _rational_r_limit(self._c(b), b)

    def r_of_theta(self, theta, params, r_hint=None):
        b = float(params[0])
        return _rational_r_of_theta(theta, self._c(b), b)

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """b = 0: the equi-angular model through (R, theta_max) of the constants."""
        check_fov(self.name, r_max, theta_max)
        return np.array([0.0])

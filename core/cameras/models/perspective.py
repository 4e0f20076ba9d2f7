"""Ordinary (non-omnidirectional) cameras: the pinhole and Fitzgibbon's one-parameter division model.

* ``perspective``: theta = atan(r / f), ray (u, f); only rays with theta < 90 deg are visible.
  Theorem 1 with f' = rho f.
* ``division``: the division model of Fitzgibbon (CVPR 2001; the paper's ref. [12]): an undistorted
  point u / (1 + k r^2), i.e. the ray p = (u, f (1 + k r^2)) (eq. 1 with h = 1, g = f (1 + k r^2)):

      theta = atan2(r, f (1 + k r^2)),
      dtheta/dr = f (1 - k r^2) / (r^2 + g^2),  dtheta/df = -r (1 + k r^2) / (r^2 + g^2),
      dtheta/dk = -f r^3 / (r^2 + g^2).

  For k > 0 theta increases up to r = 1/sqrt(k); for k <= 0 it increases for every r (for k < 0 past
  90 deg once 1 + k r^2 < 0, as eq. 1 prescribes). The inverse solves f k sin(theta) r^2 - cos(theta) r
  + f sin(theta) = 0 on the branch through r = 0. Theorem 1 with f' = rho f, k' = k / rho^2.
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register


@register
class Perspective(BoundedModel):
    """theta = atan(r / f); f > 0 px."""

    name = "perspective"
    family = "perspective"
    param_names = ("f",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        f = float(params[0])
        r = self.clamp(r, params)
        den = f * f + r * r
        return np.arctan2(r, f), f / den, (-r / den)[:, None]

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        theta = np.asarray(theta, float)
        c = np.cos(theta)
        valid = (theta >= 0) & (theta < 0.5 * math.pi) & (c > 1e-12)
        r = float(params[0]) * np.sin(theta) / np.where(valid, c, 1.0)
        return np.where(valid, r, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max, limit=0.5 * math.pi)
        return np.array([r_max / math.tan(theta_max)])


@register
class Division(BoundedModel):
    """theta = atan2(r, f (1 + k r^2)); f > 0 px, k (1/px^2)."""

    name = "division"
    family = "perspective"
    param_names = ("f", "k")
    groups = {"scale": (0,), "distortion": (1,)}
    bounds = ((0.0, math.inf), (-math.inf, math.inf))

    def theta_derivatives(self, r, params):
        f, k = (float(v) for v in params)
        r = self.clamp(r, params)
        r2 = r * r
        g = f * (1.0 + k * r2)
        den = np.maximum(r2 + g * g, 1e-300)
        theta = np.arctan2(r, g)
        th_p = np.stack([-r * (1.0 + k * r2) / den, -f * r * r2 / den], axis=1)
        return theta, f * (1.0 - k * r2) / den, th_p

    def r_limit(self, params) -> float:
        f, k = (float(v) for v in params)
        return 1.0 / math.sqrt(k) if k > 0 else math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        f, k = (float(v) for v in params)
        theta = np.asarray(theta, float)
        s, c = np.sin(theta), np.cos(theta)
        disc = c * c - 4.0 * f * f * k * s * s
        root = np.sqrt(np.maximum(disc, 0.0))
        # r = 2 f s / (c + root); for c < 0 (k < 0 only) use the cancellation-free (root - c) / (-2 f k s)
        den_pos = c + root
        with np.errstate(divide="ignore", invalid="ignore"):
            r_pos = 2.0 * f * s / den_pos
            r_neg = (root - c) / (-2.0 * f * k * s)
        r = np.where(c >= 0, r_pos, r_neg)
        valid = ((theta >= 0) & (theta < math.pi) & (disc >= 0) & np.isfinite(r)
                 & ((c > 1e-12) | (k < 0)))
        return np.where(valid, r, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """k = 0 (the pinhole) and f = r_max / tan(theta_max)."""
        check_fov(self.name, r_max, theta_max, limit=0.5 * math.pi)
        return np.array([r_max / math.tan(theta_max), 0.0])

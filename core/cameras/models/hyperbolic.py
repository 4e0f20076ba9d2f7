"""Central hyperbolic (and, in the limit, parabolic) catadioptric cameras: the unified sphere model
(Geyer–Daniilidis 2000; Mei–Rives 2007) with mirror parameter xi in (0, 1] and scale gamma (px).

A ray at angle theta to the mirror axis meets the unit sphere at (sin theta, cos theta); projecting it
from (0, 0, -xi) onto the image plane gives

    r = gamma sin(theta) / (cos(theta) + xi),

visible only for cos(theta) > -xi (r -> inf there). Closed-form inverse (the "lifting" of the
unified model): with m = r / gamma, eta = (xi + sqrt(1 + (1 - xi^2) m^2)) / (1 + m^2),
(sin theta, cos theta) = (eta m, eta - xi). Derivatives (implicit, from r(theta)):

    dtheta/dr = (cos theta + xi)^2 / (gamma (1 + xi cos theta)),
    dtheta/dgamma = -(r / gamma) dtheta/dr,   dtheta/dxi = sin theta / (1 + xi cos theta).

xi = 1 is the para-catadioptric camera with a = gamma (r = gamma tan(theta/2)). Theorem 1 holds with
gamma' = rho gamma, xi' = xi. Frame as for ``paracatadioptric`` (no mirror flip).
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.base import CameraModelError
from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register

#: xi used by ``initial_params`` when the field of view allows it
INITIAL_XI = 0.9
#: rays with cos(theta) + xi below this are invisible (the mirror's asymptotic cone)
CONE_MARGIN = 1e-9


@register
class Hyperbolic(BoundedModel):
    """r = gamma sin(theta) / (cos(theta) + xi); 0 < xi <= 1, gamma > 0 px."""

    name = "hyperbolic"
    family = "hyperbolic"
    param_names = ("xi", "gamma")
    groups = {"scale": (1,), "distortion": (0,)}
    bounds = ((0.0, 1.0), (0.0, math.inf))

    def theta_derivatives(self, r, params):
        xi, gamma = (float(v) for v in params)
        r = self.clamp(r, params)
        m = r / gamma
        m2 = m * m
        eta = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * m2)) / (1.0 + m2)
        theta = np.arctan2(eta * m, eta - xi)
        c, s = np.cos(theta), np.sin(theta)
        one_xc = 1.0 + xi * c
        th_r = (c + xi) ** 2 / (gamma * one_xc)
        th_p = np.stack([s / one_xc, -m * th_r], axis=1)
        return theta, th_r, th_p

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        xi, gamma = (float(v) for v in params)
        theta = np.asarray(theta, float)
        den = np.cos(theta) + xi
        valid = (theta >= 0) & (theta <= math.pi) & (den > CONE_MARGIN)
        r = gamma * np.sin(theta) / np.where(valid, den, 1.0)
        return np.where(valid, r, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """xi = INITIAL_XI (larger, up to 1, if theta_max needs it); gamma from theta(r_max) = theta_max."""
        check_fov(self.name, r_max, theta_max)
        xi = min(1.0, max(INITIAL_XI, -math.cos(theta_max) + 0.05))
        den = math.cos(theta_max) + xi
        if den <= CONE_MARGIN:
            raise CameraModelError(
                f"{self.name}: theta_max = {math.degrees(theta_max):.6g} deg is beyond every xi <= 1")
        return np.array([xi, r_max * den / math.sin(theta_max)])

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

``hyperbolic_1p`` is the one-parameter form at a known field of view, as eq. (17) is for eq. (15): theta(r_max)
= theta_max fixes

    gamma(xi) = r_max (cos theta_max + xi) / sin theta_max,

so xi alone (xi > -cos theta_max, where gamma > 0) shapes theta(r), with dtheta/dxi|_1p = dtheta/dxi +
dtheta/dgamma r_max / sin theta_max. How much a mirror of a wide field of view bends theta(r) depends on xi
alone: at 230 deg, theta(r_max / 2) is 102 deg for xi = 0.6 and 82 deg for xi = 0.9.
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.base import CameraModelError
from core.cameras.models._common import BoundedModel, ThetaMaxRmax, check_fov
from core.cameras.registry import register

#: xi used by ``initial_params`` when the field of view allows it
INITIAL_XI = 0.9
#: rays with cos(theta) + xi below this are invisible (the mirror's asymptotic cone)
CONE_MARGIN = 1e-9


def unified_theta(r: np.ndarray, xi: float, gamma: float):
    """theta (N,) rad of precalibrated radii r (N,) >= 0 px, dtheta/dr (N,), dtheta/dxi (N,), dtheta/dgamma (N,)
    (module docstring)."""
    m = r / gamma
    m2 = m * m
    eta = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * m2)) / (1.0 + m2)
    theta = np.arctan2(eta * m, eta - xi)
    c, s = np.cos(theta), np.sin(theta)
    one_xc = 1.0 + xi * c
    th_r = (c + xi) ** 2 / (gamma * one_xc)
    return theta, th_r, s / one_xc, -m * th_r


def unified_r_of_theta(theta, xi: float, gamma: float):
    """r (N,) px of angles theta (N,) rad and whether each is visible (N,) (r = 0 where not)."""
    theta = np.asarray(theta, float)
    den = np.cos(theta) + xi
    valid = (theta >= 0) & (theta <= math.pi) & (den > CONE_MARGIN)
    r = gamma * np.sin(theta) / np.where(valid, den, 1.0)
    return np.where(valid, r, 0.0), valid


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
        theta, th_r, th_xi, th_gamma = unified_theta(self.clamp(r, params), xi, gamma)
        return theta, th_r, np.stack([th_xi, th_gamma], axis=1)

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        xi, gamma = (float(v) for v in params)
        return unified_r_of_theta(theta, xi, gamma)

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """xi = INITIAL_XI (larger, up to 1, if theta_max needs it); gamma from theta(r_max) = theta_max."""
        check_fov(self.name, r_max, theta_max)
        xi = min(1.0, max(INITIAL_XI, -math.cos(theta_max) + 0.05))
        den = math.cos(theta_max) + xi
        if den <= CONE_MARGIN:
            raise CameraModelError(
                f"{self.name}: theta_max = {math.degrees(theta_max):.6g} deg is beyond every xi <= 1")
        return np.array([xi, r_max * den / math.sin(theta_max)])


@register
class Hyperbolic1p(ThetaMaxRmax, BoundedModel):
    """The unified model with theta(r_max) = theta_max: xi in (max(0, -cos theta_max), 1], gamma(xi) (module
    docstring)."""

    name = "hyperbolic_1p"
    family = "hyperbolic"
    param_names = ("xi",)
    groups = {"scale": (), "distortion": (0,)}

    def __init__(self, theta_max: float, r_max: float) -> None:
        super().__init__(theta_max, r_max)
        if self.theta_max >= math.pi:
            raise CameraModelError(f"{self.name} constant theta_max must be < pi rad (every xi <= 1 sees less), "
                                   f"got {theta_max!r}")

    def param_bounds(self):
        return np.array([max(0.0, -math.cos(self.theta_max))]), np.array([1.0])

    def gamma(self, xi: float) -> float:
        """gamma(xi) px of theta(r_max) = theta_max."""
        return self.r_max * (math.cos(self.theta_max) + xi) / math.sin(self.theta_max)

    def theta_derivatives(self, r, params):
        xi = float(params[0])
        gamma = self.gamma(xi)
        theta, th_r, th_xi, th_gamma = unified_theta(self.clamp(r, params), xi, gamma)
        return theta, th_r, (th_xi + th_gamma * self.r_max / math.sin(self.theta_max))[:, None]

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        xi = float(params[0])
        return unified_r_of_theta(theta, xi, self.gamma(xi))

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """xi = INITIAL_XI, or the middle of the domain when the field of view needs a larger xi (theta(r_max) =
        theta_max holds by the constants, not by these arguments)."""
        check_fov(self.name, r_max, theta_max)
        lo = float(self.param_bounds()[0][0])
        return np.array([INITIAL_XI if INITIAL_XI > lo else 0.5 * (lo + 1.0)])

"""The linear fish-eye models of Mičušík–Pajdla §4.2.1: eq. (16) and the zero-parameter limit.

* ``equiangular``: theta = (theta_max / r_max) r, no free parameter (§4.2.1, last paragraph:
  b'' := 0, a'' := theta_max / r_max).
* ``fisheye_linear``: theta = a r (eq. 16, first); Theorem 1 with a' = a / rho.
* ``fisheye_linear_inv``: theta = r / a (eq. 16, second); Theorem 1 with a' = rho a.

The ray is p = (u, |u| / tan theta) (eq. 18); theta may exceed 90 deg (z < 0).
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, ThetaMaxRmax, check_fov
from core.cameras.registry import register


def _linear_r_of_theta(theta: np.ndarray, slope: float) -> tuple[np.ndarray, np.ndarray]:
    """r = theta / slope for theta in [0, pi]; invalid rows get r = 0."""
    theta = np.asarray(theta, float)
    valid = (theta >= 0) & (theta <= math.pi)
    return np.where(valid, theta / slope, 0.0), valid


@register
class Equiangular(ThetaMaxRmax, BoundedModel):
    """theta = (theta_max / r_max) r: the zero-parametric equi-angular model (no parameters)."""

    name = "equiangular"
    family = "fisheye"
    param_names = ()
    groups = {"scale": (), "distortion": ()}

    @property
    def slope(self) -> float:
        return self.theta_max / self.r_max

    def theta_derivatives(self, r, params):
        r = self.clamp(r, params)
        return self.slope * r, np.full_like(r, self.slope), np.zeros((len(r), 0))

    def r_limit(self, params) -> float:
        return math.pi / self.slope

    def r_of_theta(self, theta, params, r_hint=None):
        return _linear_r_of_theta(theta, self.slope)

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """No parameters: theta(r_max) = theta_max holds by the constants, not by these arguments."""
        check_fov(self.name, r_max, theta_max)
        return np.zeros(0)


@register
class FisheyeLinear(BoundedModel):
    """theta = a r, eq. (16) first; a > 0 in rad/px."""

    name = "fisheye_linear"
    family = "fisheye"
    param_names = ("a",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        a = float(params[0])
        r = self.clamp(r, params)
        return a * r, np.full_like(r, a), r[:, None].copy()

    def r_limit(self, params) -> float:
        return math.pi / float(params[0])

    def r_of_theta(self, theta, params, r_hint=None):
        return _linear_r_of_theta(theta, float(params[0]))

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max)
        return np.array([theta_max / r_max])


@register
class FisheyeLinearInv(BoundedModel):
    """theta = r / a, eq. (16) second; a > 0 in px/rad."""

    name = "fisheye_linear_inv"
    family = "fisheye"
    param_names = ("a",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        a = float(params[0])
        r = self.clamp(r, params)
        return r / a, np.full_like(r, 1.0 / a), (-r / (a * a))[:, None]

    def r_limit(self, params) -> float:
        return math.pi * float(params[0])

    def r_of_theta(self, theta, params, r_hint=None):
        return _linear_r_of_theta(theta, 1.0 / float(params[0]))

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max)
        return np.array([r_max / theta_max])

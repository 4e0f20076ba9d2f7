"""Classical fish-eye projections that are not the paper's models (ground truth for tests, and targets
of conversion): equisolid (equal-area) and stereographic, each with a focal length f in px.

* ``equisolid``: r = 2 f sin(theta / 2), theta = 2 asin(r / 2f), up to theta = pi at r = 2f.
* ``stereographic``: r = 2 f tan(theta / 2), theta = 2 atan(r / 2f) (every theta < pi).

Both satisfy Theorem 1 with f' = rho f.
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register


@register
class Equisolid(BoundedModel):
    """theta = 2 asin(r / 2f); f > 0 px."""

    name = "equisolid"
    family = "fisheye"
    param_names = ("f",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        f = float(params[0])
        r = self.clamp(r, params)
        y = r / (2.0 * f)
        root = np.sqrt(np.maximum(1.0 - y * y, 1e-300))
        th_r = 1.0 / (f * root)
        return 2.0 * np.arcsin(y), th_r, (-r / f * th_r)[:, None]

    def r_limit(self, params) -> float:
        return 2.0 * float(params[0])

    def r_of_theta(self, theta, params, r_hint=None):
        theta = np.asarray(theta, float)
        valid = (theta >= 0) & (theta <= math.pi)
        return np.where(valid, 2.0 * float(params[0]) * np.sin(0.5 * theta), 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max, limit=math.pi + 1e-12)
        return np.array([r_max / (2.0 * math.sin(0.5 * theta_max))])


@register
class Stereographic(BoundedModel):
    """theta = 2 atan(r / 2f); f > 0 px."""

    name = "stereographic"
    family = "fisheye"
    param_names = ("f",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        f = float(params[0])
        r = self.clamp(r, params)
        y = r / (2.0 * f)
        th_r = 1.0 / (f * (1.0 + y * y))
        return 2.0 * np.arctan(y), th_r, (-r / f * th_r)[:, None]

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        theta = np.asarray(theta, float)
        valid = (theta >= 0) & (theta < math.pi)
        t = np.tan(0.5 * np.where(valid, theta, 0.0))
        return np.where(valid, 2.0 * float(params[0]) * t, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max)
        return np.array([r_max / (2.0 * math.tan(0.5 * theta_max))])

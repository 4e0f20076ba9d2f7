"""The para-catadioptric camera of Mičušík–Pajdla §4.1.1: an orthographic camera looking at a
parabolic mirror z = (a^2 - r^2) / (2a) with its focus F at the origin.

The ray of the precalibrated point u is p = (u, (a^2 - |u|^2) / (2a)), hence

    theta = atan2(r, (a^2 - r^2) / (2a)) = 2 atan(r / a),   r = a tan(theta / 2),

so theta = 90 deg at r = a (the mirror's rim at the height of F). Theorem 1 holds with a' = rho a
(the paper sets a = a'' / rho for its pixel scaling convention; same relation).

Frame: unlike eq. (12) we do NOT apply the mirror flip (-u): as required by the camera-frame
contract, x runs along image x, y along image y and z is the mirror axis, with the image centre at
theta = 0 (exactly the unified sphere model with xi = 1). The reflection therefore makes this frame
mirror-symmetric to the physical one; reconstructions are consistent (an overall reflection).
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register


@register
class Paracatadioptric(BoundedModel):
    """theta = 2 atan(r / a); a > 0 px (the radius of the theta = 90 deg circle)."""

    name = "paracatadioptric"
    family = "paracatadioptric"
    param_names = ("a",)
    groups = {"scale": (0,), "distortion": ()}
    bounds = ((0.0, math.inf),)

    def theta_derivatives(self, r, params):
        a = float(params[0])
        r = self.clamp(r, params)
        th_r = 2.0 * a / (a * a + r * r)
        return 2.0 * np.arctan2(r, a), th_r, (-r / a * th_r)[:, None]

    def r_limit(self, params) -> float:
        return math.inf

    def r_of_theta(self, theta, params, r_hint=None):
        theta = np.asarray(theta, float)
        valid = (theta >= 0) & (theta < math.pi)
        t = np.tan(0.5 * np.where(valid, theta, 0.0))
        return np.where(valid, float(params[0]) * t, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        check_fov(self.name, r_max, theta_max)
        return np.array([r_max / math.tan(0.5 * theta_max)])

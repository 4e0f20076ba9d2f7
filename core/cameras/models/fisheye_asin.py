"""The arcsine ("Sigma 8mm-f4-EX") fish-eye models of Mičušík–Pajdla §4.2.1.

* ``fisheye_asin``: theta = asin(b r / a) / b, eq. (15) second; Theorem 1 with a' = rho a, b' = b.
* ``fisheye_asin_1p``: eq. (17) second, theta = asin(r sin(b theta_max) / R) / b, R = r_max
  (eq. 15 with a eliminated by theta(R) = theta_max); Theorem 1 with R' = rho R, b' = b.

The paper's formulas are even in b (b and -b give the same lens). Here negative b continues the
family analytically instead: with the signed curvature s = b |b| (``curved_trig``)

    theta = asin_s(r / a),   r = a sin_s(theta),

i.e. asin(b r/a)/b for b > 0, r/a at b = 0 (eq. 16 second) and asinh(|b| r/a)/|b| for b < 0, so
b < 0 models lenses that compress the periphery (theta below the equi-angular line) and b = 0 is an
interior point. theta, dtheta/dr and dtheta/db are computed by series near b r/a = 0, without
cancellation. Note dtheta/db = 0 at b = 0 (theta depends on b^2 to first order), so
``initial_params`` starts at a small positive b.
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.models._common import BoundedModel, ThetaMaxRmax, check_fov
from core.cameras.models.curved_trig import asin_s, sin_s
from core.cameras.registry import register

#: starting distortion of ``initial_params``: a few tenths of a percent of theta at 90 deg
INITIAL_B = 0.1


def _theta_top(b: float) -> float:
    """Largest angle on the increasing branch: pi/(2b) for b > 0 (asin's end), capped at pi."""
    return min(math.pi, math.pi / (2.0 * b)) if b > 0 else math.pi


def _r_of_theta(theta, b: float, scale: float):
    """r = scale * sin_s(theta) with validity 0 <= theta <= theta_top(b)."""
    theta = np.asarray(theta, float)
    valid = (theta >= 0) & (theta <= _theta_top(b))
    r = scale * sin_s(b * abs(b), np.where(valid, theta, 0.0))[0]
    return np.where(valid, r, 0.0), valid


@register
class FisheyeAsin(BoundedModel):
    """theta = asin(b r / a) / b, eq. (15) second; a > 0 (px/rad), b (dimensionless)."""

    name = "fisheye_asin"
    family = "fisheye"
    param_names = ("a", "b")
    groups = {"scale": (0,), "distortion": (1,)}
    bounds = ((0.0, math.inf), (-math.inf, math.inf))

    def theta_derivatives(self, r, params):
        a, b = (float(v) for v in params)
        r = self.clamp(r, params)
        g, g_y, g_s = asin_s(b * abs(b), r / a)
        th_a = -g_y * r / (a * a)
        th_b = g_s * 2.0 * abs(b)
        return g, g_y / a, np.stack([th_a, th_b], axis=1)

    def r_limit(self, params) -> float:
        a, b = (float(v) for v in params)
        return float(a * sin_s(b * abs(b), _theta_top(b))[0])

    def r_of_theta(self, theta, params, r_hint=None):
        a, b = (float(v) for v in params)
        return _r_of_theta(theta, b, a)

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """b = INITIAL_B (0 if theta_max is past its branch) and a from theta(r_max) = theta_max."""
        check_fov(self.name, r_max, theta_max)
        b = INITIAL_B if INITIAL_B * theta_max < math.pi / 2 else 0.0
        return np.array([r_max / float(sin_s(b * abs(b), theta_max)[0]), b])


@register
class FisheyeAsin1p(ThetaMaxRmax, BoundedModel):
    """Eq. (17) second: theta = asin(r sin(b theta_max) / R) / b; b < pi / (2 theta_max)."""

    name = "fisheye_asin_1p"
    family = "fisheye"
    param_names = ("b",)
    groups = {"scale": (), "distortion": (0,)}

    def param_bounds(self):
        return np.array([-math.inf]), np.array([math.pi / (2.0 * self.theta_max)])

    def _q(self, b: float):
        """sin_s(theta_max) / R and its derivative with respect to s: the slope 1/a of eq. (15)."""
        q, _, q_s = sin_s(b * abs(b), self.theta_max)
        return float(q) / self.r_max, float(q_s) / self.r_max

    def theta_derivatives(self, r, params):
        b = float(params[0])
        r = self.clamp(r, params)
        q, q_s = self._q(b)
        g, g_y, g_s = asin_s(b * abs(b), r * q)
        th_b = (g_s + g_y * r * q_s) * 2.0 * abs(b)
        return g, g_y * q, th_b[:, None]

    def r_limit(self, params) -> float:
        b = float(params[0])
        return float(sin_s(b * abs(b), _theta_top(b))[0]) / self._q(b)[0]

    def r_of_theta(self, theta, params, r_hint=None):
        b = float(params[0])
        return _r_of_theta(theta, b, 1.0 / self._q(b)[0])

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """b = INITIAL_B, inside the domain (theta(R) = theta_max holds by the constants)."""
        check_fov(self.name, r_max, theta_max)
        b = INITIAL_B if INITIAL_B * self.theta_max < math.pi / 2 else 0.0
        return np.array([b])

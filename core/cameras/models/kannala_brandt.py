"""The Kannala–Brandt polynomial fish-eye model as used by OpenCV's ``cv2.fisheye`` module.

r = f d(theta),  d(theta) = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),

with f in px (the precalibrated radius, so OpenCV's fx = fy = f for a circular view field).
Not one of the paper's models: a ground-truth lens for tests and the target of the OpenCV
conversion (``core.cameras.opencv_fisheye``). theta(r) is found by safeguarded Newton on
[0, theta_lim], where theta_lim is the first zero of d'(theta) (capped at pi); its derivatives
follow from the implicit function F = f d(theta) - r = 0:

    dtheta/dr = 1 / (f d'),   dtheta/df = -d / (f d'),   dtheta/dk_i = -theta^(2i+1) / d'.

Theorem 1 holds with f' = rho f (the k_i are unchanged).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from core.cameras.models._common import BoundedModel, check_fov
from core.cameras.registry import register

_NEWTON_ITERS = 60


def _d(theta: np.ndarray, k: np.ndarray):
    """d(theta) (N,), d'(theta) (N,) and the powers theta^3, theta^5, theta^7, theta^9 (N, 4)."""
    t2 = theta * theta
    powers = np.stack([theta * t2, theta * t2 ** 2, theta * t2 ** 3, theta * t2 ** 4], axis=1)
    d = theta + powers @ k
    d_prime = 1.0 + (3 * k[0] + (5 * k[1] + (7 * k[2] + 9 * k[3] * t2) * t2) * t2) * t2
    return d, d_prime, powers


def _derivatives(theta: np.ndarray, f: float, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dtheta/dr (N,) and dtheta/d(f, k1..k4) (N, 5) at the angles theta (N,) (module docstring)."""
    d, dp, powers = _d(theta, k)
    dp = np.maximum(dp, 1e-300)
    return 1.0 / (f * dp), np.concatenate([(-d / (f * dp))[:, None], -powers / dp[:, None]], axis=1)


def theta_lim(k: np.ndarray) -> float:
    """First angle where d'(theta) = 0 (d stops increasing), capped at pi; remembered per k (every projection
    clamps its radii with it: a polynomial's roots per call were a tenth of the line stage, bench/lines_cost.py)."""
    return _theta_lim(tuple(float(v) for v in np.asarray(k, float).reshape(4)))


@functools.lru_cache(maxsize=1024)
def _theta_lim(k: tuple[float, float, float, float]) -> float:
    # d'(theta) = 1 + 3 k1 t + 5 k2 t^2 + 7 k3 t^3 + 9 k4 t^4 in t = theta^2
    coef = np.array([9 * k[3], 7 * k[2], 5 * k[1], 3 * k[0], 1.0])
    nz = np.flatnonzero(coef != 0)
    roots = np.roots(coef[nz[0]:]) if len(nz) > 1 else np.array([])
    real = roots[np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots.real))].real
    real = real[(real > 0) & (real < math.pi ** 2)]
    return math.sqrt(real.min()) if len(real) else math.pi


@register
class KannalaBrandt(BoundedModel):
    """r = f theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8); f > 0 px."""

    name = "kannala_brandt"
    family = "fisheye"
    param_names = ("f", "k1", "k2", "k3", "k4")
    groups = {"scale": (0,), "distortion": (1, 2, 3, 4)}
    bounds = ((0.0, math.inf),) + ((-math.inf, math.inf),) * 4

    def theta_derivatives(self, r, params):
        f = float(params[0])
        k = np.asarray(params[1:], float)
        r = self.clamp(r, params)
        t_hi = theta_lim(k)
        target = r / f
        lo = np.zeros_like(r)
        hi = np.full_like(r, t_hi)
        theta = np.clip(target, 0.0, t_hi)
        active = np.arange(theta.size)      # the radii still iterating: each stops when its own step is tiny
        for _ in range(_NEWTON_ITERS):
            th, tg = theta[active], target[active]
            d, dp, _ = _d(th, k)
            g = d - tg
            lo_a = np.where(g < 0, th, lo[active])
            hi_a = np.where(g > 0, th, hi[active])
            with np.errstate(divide="ignore", invalid="ignore"):
                new = th - g / dp
            bad = ~np.isfinite(new) | (new < lo_a) | (new > hi_a)
            new = np.where(bad, 0.5 * (lo_a + hi_a), new)
            theta[active], lo[active], hi[active] = new, lo_a, hi_a
            active = active[np.abs(new - th) > 1e-15 * max(1.0, t_hi)]
            if active.size == 0:
                break
        return (theta,) + _derivatives(theta, f, k)

    def derivatives_at(self, theta, r, params):
        """The derivatives of the module docstring at theta itself (r = f d(theta) in closed form: no Newton)."""
        return _derivatives(np.asarray(theta, float), float(params[0]), np.asarray(params[1:], float))

    def r_limit(self, params) -> float:
        f = float(params[0])
        k = np.asarray(params[1:], float)
        return float(f * _d(np.array([theta_lim(k)]), k)[0][0])

    def r_of_theta(self, theta, params, r_hint=None):
        f = float(params[0])
        k = np.asarray(params[1:], float)
        theta = np.asarray(theta, float)
        valid = (theta >= 0) & (theta <= theta_lim(k))
        r = f * _d(np.where(valid, theta, 0.0), k)[0]
        return np.where(valid, r, 0.0), valid

    def initial_params(self, r_max: float, theta_max: float) -> np.ndarray:
        """The equi-angular lens through (r_max, theta_max): f = r_max / theta_max, k = 0."""
        check_fov(self.name, r_max, theta_max, limit=math.pi + 1e-12)
        return np.array([r_max / theta_max, 0.0, 0.0, 0.0, 0.0])

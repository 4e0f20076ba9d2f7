"""Local refinement of the camera parameters and the relative pose on the inliers (§4.3, last
paragraph: the Gold Standard step, here on the sphere).

Minimises Σ ρ(e_i / s_i) over the model parameters p, the rotation R = exp([w]x) R0 and the unit
translation t = normalise(t0 + a e1 + b e2) (e1, e2 ⊥ t0), where

    e_i = q2ᵀ E q1 / sqrt(|P2 E q1|² + |P1 Eᵀ q2|²),   E = [t]x R,  P = I - q qᵀ,

is the signed first-order angular distance of the pair of unit rays to a common epipolar plane (its
square is the Sampson form of eq. 11 on the sphere), s_i the local pixel-to-angle scale of the match
(:mod:`core.cameras.angle_scale`), so e_i / s_i is in pixels and ρ is the soft-L1 loss with scale
``f_scale_px``. scipy's trust-region least squares with the model's parameter box as bounds; the Jacobian uses the
analytic dtheta/dparams of the model (ray derivative dq/dp = (cos theta u/r, -sin theta) dtheta/dp)
and differences of e along it, so theta(r) is evaluated once per parameter vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from core.cameras.base import CameraModelError, RadialModel
from core.geometry.rotations import skew, so3_exp

#: admissible half field of view theta(r_max) of a refined camera (rad)
THETA_RANGE = (math.radians(20.0), math.radians(178.0))
#: admissible theta(r_max / 2) / theta(r_max): every lens of the paper and the classic projections lie
#: well inside (equisolid 0.45-0.5, equi-angular 0.5, stereographic and para-catadioptric <= 0.66);
#: candidates outside have put (almost) every ray on one cone, a spurious near-zero epipolar error
SHAPE_RANGE = (0.3, 0.72)
#: ... except for the families that bend theta(r) further: a hyperbolic mirror of xi = 0.6 at 230 deg has 0.89
#: (core/cameras/models/hyperbolic.py); its spurious roots lie at xi just above -cos theta_max, 0.97 and more
SHAPE_RANGES = {"hyperbolic": (0.3, 0.95)}


@dataclass(frozen=True)
class Refined:
    """params (P,), R (3, 3), t (3,) unit, E (3, 3) = [t]x R, cost (robust, px²), success."""

    params: np.ndarray
    R: np.ndarray
    t: np.ndarray
    E: np.ndarray
    cost: float
    success: bool


def tangent_basis(t: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) orthogonal to the unit vector t and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(t)))]
    e1 = np.cross(t, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(t, e1)])


def signed_epipolar_angles(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """e_i (N,) of the module docstring for unit rays (N, 3), E (3, 3) with |t| = 1 (rad)."""
    Eq1 = rays1 @ E.T
    Etq2 = rays2 @ E
    alg = np.einsum("ij,ij->i", rays2, Eq1)
    A = np.einsum("ij,ij->i", Eq1, Eq1) + np.einsum("ij,ij->i", Etq2, Etq2)
    denom = np.sqrt(np.maximum(A - 2.0 * alg * alg, 1e-24))
    return alg / denom


def model_bounds(model: RadialModel, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds (P,), (P,) of the model's parameters (open lower bounds moved a hair inside)."""
    getter = getattr(model, "param_bounds", None)
    if getter is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo, hi = (np.asarray(v, float) for v in getter())
    with np.errstate(invalid="ignore"):
        lo = np.where(np.isfinite(lo), lo + 1e-9 * np.maximum(1.0, np.abs(lo)), -np.inf)
    return lo, hi


def admissible(model: RadialModel, params: np.ndarray, r_max: float,
               theta_range: tuple[float, float] = THETA_RANGE) -> bool:
    """Parameters in the model's domain, defined up to r_max, theta(r_max) in theta_range (rad)."""
    try:
        with np.errstate(all="ignore"):
            model.validate_params(params)
            if model.r_limit(params) < r_max * (1 - 1e-9):
                return False
            th_half, th = (float(v) for v in model.theta(np.array([0.5 * r_max, r_max]), params))
    except (CameraModelError, ValueError, ZeroDivisionError, OverflowError):
        return False
    lo, hi = SHAPE_RANGES.get(model.family, SHAPE_RANGE)
    return (math.isfinite(th) and math.isfinite(th_half) and theta_range[0] <= th <= theta_range[1]
            and lo * th <= th_half <= hi * th)


class _EpipolarProblem:
    """The residuals e_i / s_i (K,) px of the module docstring and their Jacobian over
    x = (the free model parameters, w (3,), a, b) around (params0, R0, t0)."""

    def __init__(self, model: RadialModel, params0: np.ndarray, R0: np.ndarray, t0: np.ndarray,
                 u1: np.ndarray, u2: np.ndarray, scales: np.ndarray, free: np.ndarray | None = None):
        self.model = model
        self.params0 = np.asarray(params0, float)
        self.R0 = np.asarray(R0, float)
        self.t0 = np.asarray(t0, float) / np.linalg.norm(t0)
        P = self.params0.size
        self.free = np.ones(P, bool) if free is None else np.asarray(free, bool)
        self.nf = int(self.free.sum())
        self.basis = tangent_basis(self.t0)
        self.inv_s = 1.0 / np.asarray(scales, float)
        u = np.concatenate([u1, u2])
        self.r = np.linalg.norm(u, axis=1)
        pos = self.r > 0
        self.dirs = np.where(pos[:, None], u / np.where(pos, self.r, 1.0)[:, None], 0.0)
        self.K = len(u1)
        self.bad = np.full(self.K, 1e3)
        self._cache: dict = {}

    def x0(self) -> np.ndarray:
        x = np.zeros(self.nf + 5)
        x[:self.nf] = self.params0[self.free]
        return x

    def unpack(self, x: np.ndarray):
        p = self.params0.copy()
        p[self.free] = x[:self.nf]
        R = so3_exp(x[self.nf:self.nf + 3]) @ self.R0
        t = self.t0 + x[self.nf + 3:self.nf + 5] @ self.basis
        return p, R, t / np.linalg.norm(t)

    def rays_and_derivatives(self, p: np.ndarray):
        """Unit rays (2K, 3) and their derivatives (2K, 3, nf) w.r.t. the free parameters, or None."""
        key = p.tobytes()
        if key not in self._cache:
            self._cache.clear()
            try:
                with np.errstate(all="ignore"):
                    theta, _, th_p = self.model.theta_derivatives(self.r, p)
            except (CameraModelError, ValueError, ZeroDivisionError, OverflowError):
                theta = None
            if theta is None or not (np.all(np.isfinite(theta)) and np.all(np.isfinite(th_p))):
                self._cache[key] = None
            else:
                s_t, c_t = np.sin(theta), np.cos(theta)
                q = np.column_stack([self.dirs * s_t[:, None], c_t])
                dq_dtheta = np.column_stack([self.dirs * c_t[:, None], -s_t])
                self._cache[key] = (q, dq_dtheta[:, :, None] * th_p[:, None, self.free])
        return self._cache[key]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        p, R, t = self.unpack(x)
        got = self.rays_and_derivatives(p)
        if got is None:
            return self.bad
        q, K = got[0], self.K
        return signed_epipolar_angles(skew(t) @ R, q[:K], q[K:]) * self.inv_s

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Model columns: directional differences of e along dq/dp (the rays' analytic derivatives);
        pose columns: central differences with the rays fixed. Both without re-evaluating theta."""
        p, R, t = self.unpack(x)
        got = self.rays_and_derivatives(p)
        K, nf = self.K, self.nf
        J = np.zeros((K, nf + 5))
        if got is None:
            return J
        q, dq = got
        E = skew(t) @ R
        h = 1e-7
        for k in range(nf):
            qp, qm = q + h * dq[:, :, k], q - h * dq[:, :, k]
            J[:, k] = (signed_epipolar_angles(E, qp[:K], qp[K:])
                       - signed_epipolar_angles(E, qm[:K], qm[K:])) * self.inv_s / (2 * h)
        for k in range(5):
            xp, xm = x.copy(), x.copy()
            xp[nf + k] += h
            xm[nf + k] -= h
            _, Rp, tp = self.unpack(xp)
            _, Rm, tm = self.unpack(xm)
            J[:, nf + k] = (signed_epipolar_angles(skew(tp) @ Rp, q[:K], q[K:])
                            - signed_epipolar_angles(skew(tm) @ Rm, q[:K], q[K:])) * self.inv_s / (2 * h)
        return J


def refine_camera_and_pose(model: RadialModel, params0: np.ndarray, R0: np.ndarray, t0: np.ndarray,
                           u1: np.ndarray, u2: np.ndarray, scales: np.ndarray, r_max: float,
                           f_scale_px: float, max_nfev: int = 60, free: np.ndarray | None = None,
                           theta_range: tuple[float, float] = THETA_RANGE) -> Refined:
    """Refine (params, R, t) on precalibrated inlier points u1, u2 (K, 2) with scales (K,) rad/px.

    ``free`` (P,) bool selects the model parameters to optimise (default all). Returns the start
    when the optimiser fails or leaves the admissible domain (``success`` False).
    """
    problem = _EpipolarProblem(model, params0, R0, t0, u1, u2, scales, free)
    nf = problem.nf
    lo_p, hi_p = model_bounds(model, problem.params0.size)
    lo = np.concatenate([lo_p[problem.free], np.full(5, -np.inf)])
    hi = np.concatenate([hi_p[problem.free], np.full(5, np.inf)])
    x0 = np.clip(problem.x0(), lo, hi)
    start_cost = float(np.sum(_soft_l1(problem.residuals(x0), f_scale_px)))
    try:
        res = least_squares(problem.residuals, x0, jac=problem.jacobian, bounds=(lo, hi), loss="soft_l1",
                            f_scale=f_scale_px, x_scale="jac", max_nfev=max_nfev, method="trf")
        x = res.x
        cost = 2.0 * float(res.cost)
    except (ValueError, np.linalg.LinAlgError):
        x, cost = x0, math.inf
    p, R, t = problem.unpack(x)
    if not (np.all(np.isfinite(x)) and cost <= start_cost and admissible(model, p, r_max, theta_range)):
        p, R, t = problem.unpack(x0)
        return Refined(p, R, t, skew(t) @ R, start_cost, False)
    return Refined(p, R, t, skew(t) @ R, cost, True)


def camera_params_std(model: RadialModel, params: np.ndarray, R: np.ndarray, t: np.ndarray,
                      u1: np.ndarray, u2: np.ndarray, scales: np.ndarray, sigma_px: float) -> np.ndarray:
    """Standard deviations (P,) of the model parameters ``params`` (P,) at the relative pose (R (3, 3), t (3,))
    fitted to inlier points u1, u2 (K, 2) with scales (K,) rad/px: the Gauss-Newton covariance
    sigma_px² (JᵀJ)⁻¹ of the residuals of the module docstring over the parameters and the pose (5), its model
    block's diagonal. ``inf`` for a parameter the matches do not determine (JᵀJ singular there)."""
    if not sigma_px > 0:
        raise ValueError(f"camera_params_std needs a positive sigma_px, got {sigma_px!r}")
    problem = _EpipolarProblem(model, params, R, t, u1, u2, scales)
    J = problem.jacobian(problem.x0())
    if not np.any(J):
        raise CameraModelError(f"{model.name}: parameters {np.asarray(params).tolist()} give no rays to differentiate")
    cov = np.linalg.pinv(J.T @ J, rcond=1e-12, hermitian=True)
    var = np.diag(cov)[:problem.nf]
    std = sigma_px * np.sqrt(np.maximum(var, 0.0))
    return np.where(var > 0, std, np.inf)


def _soft_l1(e: np.ndarray, f_scale: float) -> np.ndarray:
    """scipy's soft_l1 loss 2 (sqrt(1 + z) - 1) f², z = (e / f)² (matches 2 * res.cost)."""
    z = (e / f_scale) ** 2
    return 2.0 * (np.sqrt(1.0 + z) - 1.0) * f_scale ** 2

"""Fitting the view-field ellipse (or circle) to boundary points (Mičušík–Pajdla §3.2, Fig. 6b).

Ellipse: the direct least-squares, ellipse-specific fit of Fitzgibbon, Pilu and Fisher (PAMI 1999) in
the numerically stable form of Halíř and Flusser (WSCG 1998), on points normalised to zero mean and
unit spread, followed by a geometric refinement that minimises the orthogonal (Euclidean) distances of
the points to the ellipse (Gauss–Newton / Levenberg–Marquardt over (cx, cy, a, b, phi), foot points by
Newton's method, Jacobian from the envelope theorem). Circle: the algebraic fit of Kåsa, then the same
geometric refinement over (cx, cy, r).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from core.errors import InputError
from core.viewfield.precalibration import ViewField, ViewFieldError

#: relative RMS (of a) above which points are declared not to lie on an ellipse
_MAX_RELATIVE_RMS = 0.02
#: smallest axis ratio b/a of a view field: pixel aspect ratios and oblique mirrors stay far above it;
#: a thinner "ellipse" is what five nearly collinear (rounded) clicks produce
MIN_AXIS_RATIO = 0.2


def _check_points(points, weights, minimum: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{what} needs points of shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what}: the points contain NaN or infinite values")
    if weights is None:
        w = np.ones(len(p))
    else:
        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape != (len(p),):
            raise InputError(f"{what}: weights must have shape ({len(p)},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"{what}: weights must be finite and non-negative")
    keep = w > 0
    p, w = p[keep], w[keep]
    if len(p) < minimum:
        raise InputError(f"{what} needs at least {minimum} points with positive weight, got {len(p)}")
    # Collinear or coincident points: the smaller principal spread vanishes.
    centred = p - np.average(p, axis=0, weights=w)
    sv = np.linalg.svd(centred * np.sqrt(w)[:, None], compute_uv=False)
    if sv[0] <= 1e-12 or sv[1] <= 1e-9 * sv[0]:
        raise InputError(f"{what}: the points are collinear or coincident")
    if len(set(map(tuple, np.round(p, 9).tolist()))) < minimum:   # distinct points (np.unique(axis=0): 10x slower)
        raise InputError(f"{what} needs at least {minimum} distinct points")
    return p, w


def _normalisation(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    mean = np.average(p, axis=0, weights=w)
    scale = math.sqrt(np.average(np.sum((p - mean) ** 2, axis=1), weights=w))
    return mean, scale


# -- ellipse ------------------------------------------------------------------------------
def conic_to_view_field(conic: np.ndarray) -> ViewField:
    """Conic coefficients (A, B, C, D, E, F) of A x² + B xy + C y² + D x + E y + F = 0 -> ViewField.

    Raises InputError when the conic is not a real, non-degenerate ellipse.
    """
    A, B, C, D, E, F = (float(v) for v in np.asarray(conic, dtype=float).reshape(6))
    disc = B * B - 4.0 * A * C
    if not disc < 0:
        raise InputError(f"the fitted conic is not an ellipse (B^2 - 4AC = {disc:.3g} >= 0)")
    # centre: gradient of the quadratic form vanishes
    cx = (2.0 * C * D - B * E) / disc
    cy = (2.0 * A * E - B * D) / disc
    f0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F  # value at the centre
    M = np.array([[A, B / 2.0], [B / 2.0, C]])
    evals, evecs = np.linalg.eigh(M)
    # points satisfy (p - c)^T M (p - c) = -f0; real ellipse iff -f0 has the sign of the eigenvalues
    axes_sq = -f0 / evals
    if not (np.all(np.isfinite(axes_sq)) and np.all(axes_sq > 0)):
        raise InputError("the fitted conic is an imaginary or degenerate ellipse")
    axes = np.sqrt(axes_sq)
    i_major = int(np.argmax(axes))
    v = evecs[:, i_major]
    phi = math.degrees(math.atan2(v[1], v[0]))
    try:
        return ViewField((cx, cy), (float(axes[i_major]), float(axes[1 - i_major])), phi)
    except ViewFieldError as exc:
        raise InputError(f"the fitted conic gives an invalid ellipse: {exc}") from None


def _direct_conic(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Halíř–Flusser direct ellipse-specific least squares on normalised points q (N, 2) -> conic (6,).

    Minimises sum w (a^T d)^2 subject to 4AC - B^2 = 1 via the reduced 3x3 eigenproblem.
    """
    x, y = q[:, 0], q[:, 1]
    sw = np.sqrt(w)[:, None]
    D1 = np.stack([x * x, x * y, y * y], axis=1) * sw
    D2 = np.stack([x, y, np.ones_like(x)], axis=1) * sw
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError:
        raise InputError("the points are degenerate for an ellipse fit (singular scatter matrix)") from None
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])  # premultiply by inv(C1)
    evals, evecs = np.linalg.eig(M)
    evecs = np.real(evecs)
    cond = 4.0 * evecs[0] * evecs[2] - evecs[1] ** 2
    ok = np.flatnonzero(cond > 0)
    if len(ok) == 0:
        raise InputError("the points do not determine an ellipse (no ellipse-specific solution)")
    a1 = evecs[:, ok[np.argmin(np.abs(np.real(evals[ok])))]]
    return np.concatenate([a1, T @ a1])


def _sampson_rms(q: np.ndarray, w: np.ndarray, conic: np.ndarray) -> float:
    """Weighted RMS of the Sampson (first-order geometric) distances |Q(q)| / |grad Q(q)|."""
    A, B, C, D, E, F = conic
    x, y = q[:, 0], q[:, 1]
    val = A * x * x + B * x * y + C * y * y + D * x + E * y + F
    grad = np.hypot(2 * A * x + B * y + D, B * x + 2 * C * y + E)
    return math.sqrt(np.average((val / np.maximum(grad, 1e-300)) ** 2, weights=w))


def _reject_other_conics(q: np.ndarray, w: np.ndarray, ellipse_conic: np.ndarray) -> None:
    """InputError when a hyperbola or parabola explains the normalised points q (N, 2) far better
    than the best ellipse (the unconstrained conic: smallest right singular vector of the design matrix)."""
    x, y = q[:, 0], q[:, 1]
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1) * np.sqrt(w)[:, None]
    general = np.linalg.svd(design, full_matrices=False)[2][-1]
    disc = general[1] ** 2 - 4 * general[0] * general[2]
    if disc < 0:
        return
    rms_general = _sampson_rms(q, w, general)
    rms_ellipse = _sampson_rms(q, w, ellipse_conic)
    if rms_ellipse > 1e-6 and rms_general < 0.5 * rms_ellipse:
        kind = "hyperbola" if disc > 1e-9 else "parabola"
        raise InputError(f"the points lie on a {kind}, not on an ellipse")


#: the Newton iterations of :func:`_foot_parameters` stop once no step exceeds this (rad): a step of 1e-12 leaves
#: an error of the order of its square, below the resolution of a float64 angle
FOOT_STEP_TOL_RAD = 1e-12


def _foot_parameters(q: np.ndarray, a: float, b: float, iterations: int = 12) -> np.ndarray:
    """Parameter t (N,) of the nearest point (a cos t, b sin t) to q (N, 2) in the ellipse frame (Newton, at most
    ``iterations`` steps, fewer once every step is below FOOT_STEP_TOL_RAD)."""
    qx, qy = q[:, 0], q[:, 1]
    t = np.arctan2(a * qy, b * qx)
    d = b * b - a * a
    aqx, bqy = a * qx, b * qy
    for _ in range(iterations):
        s, c = np.sin(t), np.cos(t)
        f = d * s * c + aqx * s - bqy * c
        fp = d * (c * c - s * s) + aqx * c + bqy * s
        step = np.where(np.abs(fp) > 1e-12, f / np.where(fp == 0, 1.0, fp), 0.0)
        np.minimum(step, 0.5, out=step)
        np.maximum(step, -0.5, out=step)
        t = t - step
        if not np.any(np.abs(step) > FOOT_STEP_TOL_RAD):
            break
    return t


def ellipse_distances(view_field: ViewField, points: np.ndarray) -> np.ndarray:
    """Signed orthogonal distances (N,) of points (N, 2) to the ellipse, positive outside, pixels."""
    return _ellipse_residuals_and_jacobian(_vf_params(view_field), np.asarray(points, float), jac=False)[0]


def _vf_params(vf: ViewField) -> np.ndarray:
    return np.array([vf.center[0], vf.center[1], vf.semi_axes[0], vf.semi_axes[1],
                     math.radians(vf.angle_deg)])


def _ellipse_residuals_and_jacobian(theta: np.ndarray, p: np.ndarray, jac: bool = True):
    cx, cy, a, b, phi = theta
    cphi, sphi = math.cos(phi), math.sin(phi)
    dx, dy = p[:, 0] - cx, p[:, 1] - cy
    q = np.stack([cphi * dx + sphi * dy, -sphi * dx + cphi * dy], axis=1)  # R^T (p - c)
    t = _foot_parameters(q, a, b)
    ct, st = np.cos(t), np.sin(t)
    ex, ey = a * ct, b * st
    nx, ny = b * ct, a * st  # outward normal (unnormalised) in the ellipse frame
    nn = np.hypot(nx, ny)
    nx, ny = nx / nn, ny / nn
    r = (q[:, 0] - ex) * nx + (q[:, 1] - ey) * ny
    if not jac:
        return r, None
    # envelope theorem: d r / d theta = -n . dE/d theta (in the image frame), E = c + R (a cos t, b sin t)
    Nx, Ny = cphi * nx - sphi * ny, sphi * nx + cphi * ny
    J = np.empty((len(p), 5))
    J[:, 0] = -Nx
    J[:, 1] = -Ny
    J[:, 2] = -ct * nx
    J[:, 3] = -st * ny
    # dR/dphi (ex, ey) = R (-ey, ex): in the ellipse frame its dot with n is (-ey nx + ex ny)
    J[:, 4] = -(-ey * nx + ex * ny)
    return r, J


def _refine_ellipse(vf: ViewField, p: np.ndarray, w: np.ndarray) -> ViewField:
    sw = np.sqrt(w)
    theta0 = _vf_params(vf)
    a0 = vf.semi_axes[0]

    last: dict = {}     # the residuals and Jacobian of the last parameters asked for (jac follows fun at one x)

    def evaluate(theta):
        if "theta" not in last or not np.array_equal(last["theta"], theta):
            last["theta"] = np.array(theta, copy=True)
            last["r"], last["J"] = _ellipse_residuals_and_jacobian(theta, p)
        return last["r"], last["J"]

    def fun(theta):
        return evaluate(theta)[0] * sw

    def jac(theta):
        return evaluate(theta)[1] * sw[:, None]

    lower = np.array([-np.inf, -np.inf, 1e-6 * a0, 1e-6 * a0, -np.inf])
    scale = np.array([a0, a0, a0, a0, 1.0])
    # MINPACK's Levenberg-Marquardt (a third of the bounded trust region's cost); the bounded one when it leaves
    # the positive semi-axes (a start near a degenerate ellipse)
    res = least_squares(fun, theta0, jac=jac, method="lm", x_scale=scale, xtol=1e-12, ftol=1e-12, max_nfev=200)
    if not (np.all(np.isfinite(res.x)) and np.all(res.x[2:4] > lower[2:4])):
        res = least_squares(fun, theta0, jac=jac, method="trf", bounds=(lower, np.inf), x_scale=scale, xtol=1e-12,
                            ftol=1e-12, max_nfev=200)
    cx, cy, a, b, phi = res.x
    try:
        return ViewField((cx, cy), (a, b), math.degrees(phi))
    except ViewFieldError as exc:
        raise InputError(f"the geometric ellipse refinement failed: {exc}") from None


def _check_axis_ratio(vf: ViewField) -> None:
    ratio = vf.semi_axes[1] / vf.semi_axes[0]
    if ratio < MIN_AXIS_RATIO:
        raise InputError(f"the fitted ellipse has axis ratio b/a = {ratio:.2g} < {MIN_AXIS_RATIO}: the points "
                         f"lie nearly on a straight line, not around a view field")


def fit_ellipse(points: np.ndarray, weights: np.ndarray | None = None, refine: bool = True,
                max_relative_rms: float | None = _MAX_RELATIVE_RMS) -> ViewField:
    """Fit the view-field ellipse to boundary points (N, 2), N >= 5, pixels; optional weights (N,) >= 0.

    Direct ellipse-specific least squares (Fitzgibbon/Halíř–Flusser) on normalised coordinates, then
    (``refine``) weighted orthogonal-distance least squares. Raises InputError for fewer than 5 points,
    collinear or coincident points, an ellipse thinner than MIN_AXIS_RATIO, and points that do not lie
    on an ellipse: a conic that is no real ellipse, or (unless ``max_relative_rms`` is None) an RMS orthogonal distance above
    ``max_relative_rms`` x a (hyperbola-like or scattered sets).
    """
    p, w = _check_points(points, weights, 5, "ellipse fit")
    mean, scale = _normalisation(p, w)
    q = (p - mean) / scale
    conic_q = _direct_conic(q, w)
    # back to pixel coordinates: x_q = (x - m) / s
    A, B, C, D, E, F = conic_q
    mx, my = mean
    s = scale
    A2, B2, C2 = A / s**2, B / s**2, C / s**2
    D2 = D / s - 2 * A2 * mx - B2 * my
    E2 = E / s - 2 * C2 * my - B2 * mx
    F2 = (A2 * mx * mx + B2 * mx * my + C2 * my * my - D / s * mx - E / s * my + F)
    vf = conic_to_view_field(np.array([A2, B2, C2, D2, E2, F2]))
    _reject_other_conics(q, w, conic_q)
    _check_axis_ratio(vf)  # before the refinement too: its bounds refuse a start thinner than 1e-6
    if refine:
        vf = _refine_ellipse(vf, p, w)
        _check_axis_ratio(vf)
    if max_relative_rms is None:
        return vf
    rms = math.sqrt(np.average(ellipse_distances(vf, p) ** 2, weights=w))
    if rms > max_relative_rms * vf.semi_axes[0] + 1e-9:
        raise InputError(f"the points do not lie on an ellipse (RMS distance {rms:.3g} px is "
                         f"{100 * rms / vf.semi_axes[0]:.1f}% of the major semi-axis)")
    return vf


# -- circle -------------------------------------------------------------------------------
def fit_circle(points: np.ndarray, weights: np.ndarray | None = None, refine: bool = True,
               max_relative_rms: float | None = _MAX_RELATIVE_RMS) -> ViewField:
    """Fit a circular view field to boundary points (N, 2), N >= 3, pixels; optional weights (N,) >= 0.

    Kåsa's algebraic fit x² + y² + D x + E y + F = 0 on normalised coordinates, then (``refine``)
    weighted geometric least squares of |p - c| - r. Raises InputError for < 3, collinear or
    coincident points, and (unless ``max_relative_rms`` is None) points whose RMS distance to the
    circle exceeds ``max_relative_rms`` x r.
    """
    p, w = _check_points(points, weights, 3, "circle fit")
    mean, scale = _normalisation(p, w)
    q = (p - mean) / scale
    sw = np.sqrt(w)
    M = np.stack([q[:, 0], q[:, 1], np.ones(len(q))], axis=1) * sw[:, None]
    rhs = -(q[:, 0] ** 2 + q[:, 1] ** 2) * sw
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    cq = -sol[:2] / 2.0
    r2 = float(cq @ cq - sol[2])
    if not r2 > 0:
        raise InputError("the points do not determine a circle")
    theta = np.array([cq[0] * scale + mean[0], cq[1] * scale + mean[1], math.sqrt(r2) * scale])

    if refine:
        def fun(th):
            return (np.hypot(p[:, 0] - th[0], p[:, 1] - th[1]) - th[2]) * sw

        def jac(th):
            d = np.maximum(np.hypot(p[:, 0] - th[0], p[:, 1] - th[1]), 1e-12)
            return np.stack([-(p[:, 0] - th[0]) / d, -(p[:, 1] - th[1]) / d, -np.ones(len(p))], axis=1) * sw[:, None]

        theta = least_squares(fun, theta, jac=jac, method="lm", xtol=1e-12, ftol=1e-12).x
    cx, cy, r = theta
    r = abs(r)
    resid = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - r
    rms = math.sqrt(np.average(resid**2, weights=w))
    if not (np.isfinite(r) and r > 0):
        raise InputError("the circle fit failed (no finite radius)")
    if max_relative_rms is not None and rms > max_relative_rms * r + 1e-9:
        raise InputError(f"the points do not lie on a circle (RMS distance {rms:.3g} px)")
    return ViewField.circle(cx, cy, r)

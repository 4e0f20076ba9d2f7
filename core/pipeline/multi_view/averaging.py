"""Averaging the camera parameters estimated by several image pairs (Mičušík–Pajdla §4.1.3 / §4.2.3: the
parameters of all pairs of the circle sequence are averaged before the poses are recomputed).

Pairs may end in different models of one family (the hierarchy picks per pair), so the average is taken in
one model: the model (name and constants) with the most inliers over the pairs. Models with constants (eq. 17:
theta_max, r_max) get the median of the pairs' constants. Every other camera is expressed in that model by
least squares on theta(r) (:func:`core.cameras.opencv_fisheye.fit_model`). The robust mean: each pair's distance
from the pointwise median curve theta(r) (RMS over 32 radii in [0, r_max]); a pair farther than ``n_mad`` robust
standard deviations (median distance / 0.6745) is left out; the average is the model fitted (least squares,
started from the mean parameters) to the mean curve theta(r) of the rest: for models with correlated parameters
(Kannala–Brandt's polynomial) the mean of the curves is the meaningful mean, not that of the coefficients. The spread is
the standard deviation of the kept pairs (per parameter and of theta(r_max) in degrees).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from core.cameras.base import Camera, CameraModelError
from core.cameras.opencv_fisheye import fit_model
from core.cameras.registry import make_model
from core.errors import EstimationError

#: median of |z| for a standard normal z
HALF_NORMAL_MEDIAN = 0.6745


class AveragingError(EstimationError):
    """No average camera could be formed (no pair, or no conversion into the common model)."""


@dataclass(frozen=True, eq=False)
class AveragedCamera:
    """camera: the average (in ``view_field``); pair_params (K, P) the pairs' parameters in its model
    (NaN-free; rows of pairs that could not be converted are dropped from ``pair_index``); pair_index (K,)
    the input positions of those rows; used_mask (K,) the rows inside the robust window; spread (P,) std of
    the used rows; theta_max_deg (K,) theta(r_max) of each row; theta_max_spread_deg std of the used ones;
    conversion_rms_deg (K,) theta(r) misfit of each conversion (0 for pairs already in the model)."""

    camera: Camera
    pair_params: np.ndarray
    pair_index: np.ndarray
    used_mask: np.ndarray
    spread: np.ndarray
    theta_max_deg: np.ndarray
    theta_max_spread_deg: float
    conversion_rms_deg: np.ndarray

    def summary(self) -> dict:
        """JSON-friendly statistics (for step records)."""
        names = self.camera.model.param_names
        return {"params": {k: float(v) for k, v in zip(names, self.camera.params)},
                "spread": {k: float(v) for k, v in zip(names, self.spread)},
                "theta_max_spread_deg": float(self.theta_max_spread_deg),
                "pairs_used": int(self.used_mask.sum()), "pairs": int(len(self.used_mask))}


def _key(camera: Camera) -> tuple[str, tuple]:
    return camera.model.name, tuple(sorted(camera.model.constants().items()))


def common_model(cameras: Sequence[Camera], weights: Sequence[float]):
    """The model all pairs are averaged in: the (name, constants) key with the largest total weight,
    constants replaced by the medians over the cameras of that name. Returns a RadialModel."""
    total: dict[tuple, float] = defaultdict(float)
    for cam, w in zip(cameras, weights):
        total[_key(cam)] += float(w)
    name = max(total.items(), key=lambda kv: kv[1])[0][0]
    same = [c for c in cameras if c.model.name == name]
    consts = {}
    for k, v in same[0].model.constants().items():
        vals = [c.model.constants()[k] for c in same]
        consts[k] = float(np.median(vals)) if all(isinstance(x, (int, float)) for x in vals) else v
    return make_model(name, **consts)


def _in_model(camera: Camera, model) -> tuple[np.ndarray, float]:
    if _key(camera) == (model.name, tuple(sorted(model.constants().items()))):
        return np.asarray(camera.params, float), 0.0
    converted, rms_deg = fit_model(camera, model.name, **model.constants())
    return np.asarray(converted.params, float), float(rms_deg)


def _theta_max(model, params: np.ndarray, r_max: float) -> float:
    return float(model.theta(np.array([r_max]), params)[0])


def _fit_to_curve(model, params: np.ndarray, theta: np.ndarray, r: np.ndarray, vf) -> Camera:
    """The model's parameters closest (least squares) to the curve theta(r) (n,), started from the mean of the
    pairs' parameters (K, P); the mean itself when the fit fails or leaves the model's domain."""
    start = params.mean(axis=0)
    if start.size:
        def residuals(p):
            return model.theta_derivatives(r, p)[0] - theta

        def jacobian(p):
            return model.theta_derivatives(r, p)[2]

        try:
            with np.errstate(all="ignore"):
                fit = least_squares(residuals, start, jac=jacobian, x_scale="jac", max_nfev=100)
            if fit.success and np.all(np.isfinite(fit.x)):
                return Camera(model, fit.x, vf)
        except (CameraModelError, ValueError, FloatingPointError, np.linalg.LinAlgError):
            pass
    try:
        return Camera(model, start, vf)
    except CameraModelError:
        return Camera(model, np.median(params, axis=0), vf)


def average_cameras(cameras: Sequence[Camera], weights: Sequence[float] | None = None, view_field=None,
                    n_mad: float = 3.0) -> AveragedCamera:
    """Robust mean of the pairs' cameras (module docstring). weights (K,): the pairs' inlier counts
    (default 1), used only to choose the common model. view_field: of the result (default cameras[0]'s)."""
    cams = list(cameras)
    if not cams:
        raise AveragingError("no camera to average")
    if not (math.isfinite(n_mad) and n_mad > 0):
        raise AveragingError(f"n_mad must be > 0, got {n_mad!r}")
    w = np.ones(len(cams)) if weights is None else np.asarray(weights, float)
    vf = cams[0].view_field if view_field is None else view_field
    model = common_model(cams, w)
    rows, index, rms = [], [], []
    for k, cam in enumerate(cams):
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # a failed fit is caught by the checks below
                p, e = _in_model(cam, model)
        except (CameraModelError, ValueError, FloatingPointError, np.linalg.LinAlgError):
            continue
        if np.all(np.isfinite(p)) and math.isfinite(e):
            rows.append(p)
            index.append(k)
            rms.append(e)
    if not rows:
        raise AveragingError(f"no pair's camera could be expressed in the model {model.name}")
    P = np.array(rows).reshape(len(rows), -1)
    th = np.degrees([_theta_max(model, p, vf.r_max) for p in P])
    r = np.linspace(0.0, vf.r_max, 32)
    curves = np.array([model.theta(r, p) for p in P])
    dev = np.sqrt(np.mean((curves - np.median(curves, axis=0)) ** 2, axis=1))
    scale = float(np.median(dev)) / HALF_NORMAL_MEDIAN
    used = dev <= n_mad * max(scale, 1e-12)
    camera = _fit_to_curve(model, P[used], curves[used].mean(axis=0), r, vf)
    spread = P[used].std(axis=0) if used.sum() > 1 else np.zeros(P.shape[1])
    th_spread = float(th[used].std()) if used.sum() > 1 else 0.0
    return AveragedCamera(camera, P, np.array(index, np.int64), used, spread, th, th_spread, np.array(rms))

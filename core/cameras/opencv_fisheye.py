"""Conversion between camera models, and to / from OpenCV's fish-eye model (``cv2.fisheye``).

OpenCV's fish-eye camera is the Kannala–Brandt polynomial (registry name "kannala_brandt")
theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) followed by
pixel = K2 theta_d (cos phi, sin phi) + c, with K2 = [[fx, fx alpha], [0, fy]] upper triangular.
Ours is pixel = f A^-1 d(theta) (cos phi, sin phi) + c with A^-1 the symmetric inverse precalibration
(Rot(angle) diag(1, b/a) Rot(-angle)). The two agree exactly when

    f A^-1 = K2 Q^T,   Q = Rz(psi),

i.e. K2 is the triangular factor of f A^-1 (psi = 0 for a circle or an axis-aligned ellipse) and the
OpenCV camera frame is our frame rotated about the optical axis by -psi:
``ray_ours = cam_from_opencv(K) @ ray_opencv``. This frame rotation is the only approximation of
using K alone: ignoring it turns every ray by |psi| about the axis (an angular error of at most
|psi| sin(theta)); with it (as ``rvec`` of ``cv2.fisheye.projectPoints``) the mapping is exact up to
the fit error of D.

OpenCV's limits (why tests compare only below 90 deg): ``cv2.fisheye.projectPoints`` computes theta
from x/z, y/z, so a point with z <= 0 (theta >= 90 deg) is projected to the wrong place;
``cv2.fisheye.undistortPoints`` returns x/z, y/z, which cannot represent theta >= 90 deg and it ignores
the skew K[0, 1]; ``projectPoints`` reads the skew only from its ``alpha`` argument
(pass alpha = K[0, 1] / K[0, 0]).
"""

from __future__ import annotations

import inspect
import math

import numpy as np
from scipy.optimize import least_squares

from core.cameras.base import Camera, CameraModelError
from core.cameras.models._common import EDGE
from core.cameras.registry import make_model, model_class
from core.viewfield.precalibration import ViewField

#: radii sampled for the least-squares fits, uniformly over the view-field disk
N_FIT_SAMPLES = 400


def fit_radii(r_max: float, n: int = N_FIT_SAMPLES) -> np.ndarray:
    """(n,) radii in (0, r_max] with density proportional to r: equal weight per unit image area."""
    return r_max * np.sqrt((np.arange(n) + 0.5) / n)


def _rot2(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def _kb_linear_start(r: np.ndarray, theta: np.ndarray, theta_r: np.ndarray) -> np.ndarray:
    """Kannala–Brandt (f, k1..k4) by linear least squares on r = f d(theta).

    The radius residuals are weighted by dtheta/dr, i.e. approximately angular.
    """
    basis = np.stack([theta ** (2 * i + 1) for i in range(5)], axis=1)  # theta, theta^3, ..., theta^9
    w = theta_r[:, None]
    coef, *_ = np.linalg.lstsq(basis * w, r * theta_r, rcond=None)
    return np.concatenate([[coef[0]], coef[1:] / coef[0]])


def fit_model(camera: Camera, target_model_name: str, **constants) -> tuple[Camera, float]:
    """Convert ``camera`` to another model by least squares on theta(r) over [0, r_max].

    The radii are spread uniformly over the view-field area (``fit_radii``). A target with
    constants theta_max / r_max (eq. 17 models, equiangular) gets the source camera's theta(r_max)
    and r_max unless they are given. Returns (camera with the same view field, rms angular error in
    degrees). Raises CameraModelError if the target cannot be fitted to finite parameters.
    """
    r_max = camera.r_max
    theta_src_max = float(camera.theta_of_r(np.array([r_max]))[0])
    cls = model_class(target_model_name)
    accepted = inspect.signature(cls.__init__).parameters
    if "theta_max" in accepted:
        constants.setdefault("theta_max", min(theta_src_max, math.pi))
    if "r_max" in accepted:
        constants.setdefault("r_max", r_max)
    model = make_model(target_model_name, **constants)

    r = fit_radii(r_max)
    theta_src = camera.theta_of_r(r)

    def residuals(p):
        return model.theta_derivatives(r, p)[0] - theta_src

    def jacobian(p):
        return model.theta_derivatives(r, p)[2]

    if len(model.param_names) == 0:
        params = np.zeros(0)
    else:
        if target_model_name == "kannala_brandt":
            theta_r = camera.model.theta_derivatives(r, camera.params)[1]
            x0 = _kb_linear_start(r, theta_src, theta_r)
        else:
            try:
                x0 = model.initial_params(r_max, theta_src_max)
            except CameraModelError:  # e.g. a pinhole cannot reach theta >= 90 deg: start inside
                x0 = model.initial_params(r_max, min(theta_src_max, 0.4 * math.pi))
        if hasattr(model, "param_bounds"):
            lo, hi = model.param_bounds()
            finite = np.isfinite(lo)
            lo = lo.copy()
            lo[finite] += 1e-12 * np.maximum(1.0, np.abs(lo[finite]))  # the lower bounds are open
            x0 = np.clip(x0, lo, hi)
        else:
            lo = np.full(len(x0), -np.inf)
            hi = np.full(len(x0), np.inf)
        sol = least_squares(residuals, x0, jac=jacobian, bounds=(lo, hi), method="trf",
                            x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=500)
        params = sol.x
        if not np.all(np.isfinite(params)):
            raise CameraModelError(f"fit of {target_model_name!r} gave non-finite parameters")
    fitted = Camera(model, params, camera.view_field)
    res = residuals(params)
    return fitted, float(np.degrees(math.sqrt(float(np.mean(res * res)))))


def to_opencv_fisheye(camera: Camera) -> tuple[np.ndarray, np.ndarray, float]:
    """OpenCV fish-eye intrinsics of ``camera``: (K (3, 3), D (4,), rms_deg).

    D and the focal f come from ``fit_model(camera, "kannala_brandt")`` (rms_deg is that fit's
    angular RMS over the view-field area, also beyond 90 deg); K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]
    is the triangular factor of f A^-1 with the view-field centre (see the module docstring for the
    frame rotation ``cam_from_opencv(K)`` that makes it exact for a rotated ellipse).
    """
    kb, rms_deg = fit_model(camera, "kannala_brandt")
    f = float(kb.params[0])
    M = f * camera.view_field.A_inv
    psi = math.atan2(-M[1, 0], M[1, 1])
    K2 = M @ _rot2(psi)
    K = np.array([[K2[0, 0], K2[0, 1], camera.view_field.center[0]],
                  [0.0, K2[1, 1], camera.view_field.center[1]],
                  [0.0, 0.0, 1.0]])
    return K, np.array(kb.params[1:], float), rms_deg


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CameraModelError(f"K must be a finite 3x3 matrix, got {np.asarray(K).tolist()!r}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise CameraModelError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CameraModelError(f"K needs fx > 0 and fy > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K


def cam_from_opencv(K) -> np.ndarray:
    """(3, 3) rotation about z taking OpenCV camera-frame rays to ours: ray_ours = R @ ray_opencv.

    It is the orthogonal polar factor of K[:2, :2] (identity without skew).
    """
    K = _check_K(K)
    U, _, Vt = np.linalg.svd(K[:2, :2])
    Q = U @ Vt
    R = np.eye(3)
    R[:2, :2] = Q
    return R


def from_opencv_fisheye(K, D, image_size, view_field: ViewField | None = None) -> Camera:
    """A "kannala_brandt" Camera from OpenCV fish-eye intrinsics K (3, 3), D (4,), image (W, H).

    K[:2, :2] = P Q (polar decomposition): the symmetric P = f A^-1 gives the focal f (its larger
    eigenvalue), the view-field axis ratio and angle; Q is the frame rotation ``cam_from_opencv(K)``.
    The view-field centre is (cx, cy). Its extent (semi-major axis, precalibrated px) is that of
    ``view_field`` when given (only its size is used), else the ellipse through the farthest image
    corner; either way it is capped where the polynomial stops increasing (theta <= 180 deg).
    """
    K = _check_K(K)
    D = np.asarray(D, float).reshape(-1)
    if D.shape != (4,) or not np.all(np.isfinite(D)):
        raise CameraModelError(f"D must be 4 finite numbers, got {np.asarray(D).tolist()!r}")
    W, H = (float(v) for v in image_size)
    if not (W > 0 and H > 0):
        raise CameraModelError(f"image_size must be positive, got {image_size!r}")
    U, S, Vt = np.linalg.svd(K[:2, :2])
    P = U @ np.diag(S) @ U.T
    evals, evecs = np.linalg.eigh(P)  # ascending
    f = float(evals[1])
    ratio = float(evals[0] / evals[1])
    angle = math.degrees(math.atan2(evecs[1, 1], evecs[0, 1]))
    params = np.concatenate([[f], D])
    model = make_model("kannala_brandt")
    model.validate_params(params)
    centre = (float(K[0, 2]), float(K[1, 2]))
    if view_field is not None:
        r_max = view_field.r_max
    else:
        shape = ViewField(centre, (1.0, ratio), angle)
        corners = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, H - 0.5]])
        r_max = float(shape.precalibrated_radius(corners).max())
    r_max = min(r_max, model.r_limit(params) * EDGE)
    return Camera(model, params, ViewField(centre, (r_max, r_max * ratio), angle))

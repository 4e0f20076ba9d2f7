"""Synthetic two-view correspondences for the solver tests, made through the Camera API.

Points are drawn in all directions around camera 1 (uniform on the sphere, depths 2..10), kept
when both cameras see them (``Camera.rays_to_pixels`` visibility), so the samples cover the
whole view field including the part beyond 90 degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry import essential_from_pose, so3_exp
from core.viewfield.precalibration import ViewField


@dataclass
class TwoViewSample:
    camera: Camera
    u1: np.ndarray      # (N, 2) precalibrated, px
    u2: np.ndarray
    E: np.ndarray       # (3, 3) true essential matrix, q2^T E q1 = 0
    r_max: float
    theta_max: float    # true half field of view (rad)


def make_camera(name: str, params, radius: float = 600.0, ellipse: bool = False,
                constants: dict | None = None) -> Camera:
    """A camera of registry model ``name`` in a view field of major semi-axis ``radius`` px (a circle,
    or a rotated ellipse with axes ratio 0.93)."""
    model = make_model(name, **(constants or {}))
    r_max = radius
    if ellipse:
        vf = ViewField((812.0, 603.0), (r_max, 0.93 * r_max), 17.0)
    else:
        vf = ViewField.circle(812.0, 603.0, r_max)
    return Camera(model, np.asarray(params, float), vf)


def two_view(camera: Camera, n: int, rng: np.random.Generator, sigma_px: float = 0.0,
             rotation_deg: float = 40.0) -> TwoViewSample:
    """n correspondences seen by both cameras; X2 = R X1 + t, |t| = 1, a random rotation;
    sigma_px: Gaussian pixel noise added to both images."""
    axis = rng.normal(size=3)
    R = so3_exp(axis / np.linalg.norm(axis) * math.radians(rng.uniform(5.0, rotation_deg)))
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    p1, p2 = [], []
    have = 0
    while have < n:
        d = rng.normal(size=(4 * n, 3))
        X1 = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2.0, 10.0, size=(4 * n, 1))
        X2 = X1 @ R.T + t
        px1, vis1 = camera.rays_to_pixels(X1)
        px2, vis2 = camera.rays_to_pixels(X2)
        keep = vis1 & vis2
        p1.append(px1[keep])
        p2.append(px2[keep])
        have += int(keep.sum())
    px1 = np.concatenate(p1)[:n] + sigma_px * rng.normal(size=(n, 2))
    px2 = np.concatenate(p2)[:n] + sigma_px * rng.normal(size=(n, 2))
    vf = camera.view_field
    theta_max = float(camera.theta_of_r(np.array([camera.r_max]))[0])
    return TwoViewSample(camera, vf.to_precalibrated(px1), vf.to_precalibrated(px2),
                         essential_from_pose(R, t), camera.r_max, theta_max)


def essential_distance(E: np.ndarray, E_true: np.ndarray) -> float:
    """min over sign of |E/|E| - ±E_true/|E_true|| (Frobenius)."""
    a = E / np.linalg.norm(E)
    b = E_true / np.linalg.norm(E_true)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def _constraint(camera: Camera, params: np.ndarray, pose: np.ndarray, u1: np.ndarray,
                u2: np.ndarray) -> np.ndarray:
    """c_i = q2^T E q1 (N,) with rays from the camera model at params and E from pose (6,)."""
    from core.cameras.base import rays_from_precalibrated
    from core.geometry import skew
    R = so3_exp(pose[:3])
    t = np.array([math.sin(pose[3]) * math.cos(pose[4]), math.sin(pose[3]) * math.sin(pose[4]),
                  math.cos(pose[3])])
    E = skew(t) @ R
    q1 = rays_from_precalibrated(camera.model, params, u1)
    q2 = rays_from_precalibrated(camera.model, params, u2)
    return np.einsum("ni,ij,nj->n", q2, E, q1)


def crb_std(camera: Camera, sample: TwoViewSample, u1_true: np.ndarray, u2_true: np.ndarray,
            sigma_px: float, free: tuple[int, ...]) -> np.ndarray:
    """First-order standard deviations (len(free),) of the free camera parameters of a maximum-
    likelihood two-view fit with i.i.d. pixel noise sigma_px (Gold Standard / Sampson covariance,
    Hartley–Zisserman ch. 5): Cov = (J^T W J)^-1, J = dc/dphi over (free params, rotation, translation
    direction), W = diag(1 / (sigma² |dc_i/dx_i|²)). Circular view fields only (u is in pixels)."""
    from core.geometry import so3_log
    U, _, Vt = np.linalg.svd(sample.E)
    # pose of E: any decomposition works for the derivatives (same constraint surface)
    W_ = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    R = U @ W_ @ Vt
    t = U[:, 2]
    pose = np.concatenate([so3_log(R), [math.acos(np.clip(t[2], -1, 1)), math.atan2(t[1], t[0])]])
    p0 = camera.params.copy()
    phi0 = np.concatenate([p0[list(free)], pose])

    def c_of(phi, v1=u1_true, v2=u2_true):
        p = p0.copy()
        p[list(free)] = phi[:len(free)]
        return _constraint(camera, p, phi[len(free):], v1, v2)

    J = []
    for k in range(len(phi0)):
        h = 1e-6 * max(abs(phi0[k]), 1e-3) if k < len(free) else 1e-6
        if k < len(free) and abs(phi0[k]) < 1e-12:
            h = 1e-6 * np.max(np.abs(sample.u1)) ** -2
        e = np.zeros_like(phi0)
        e[k] = h
        J.append((c_of(phi0 + e) - c_of(phi0 - e)) / (2 * h))
    J = np.array(J).T                                                        # (N, dim)
    grad2 = np.zeros(len(u1_true))
    for img in (0, 1):
        for ax in (0, 1):
            d = np.zeros_like(u1_true)
            d[:, ax] = 1e-4
            if img == 0:
                g = (c_of(phi0, u1_true + d, u2_true) - c_of(phi0, u1_true - d, u2_true)) / 2e-4
            else:
                g = (c_of(phi0, u1_true, u2_true + d) - c_of(phi0, u1_true, u2_true - d)) / 2e-4
            grad2 += g * g
    Wt = 1.0 / (sigma_px ** 2 * grad2)
    cov = np.linalg.inv(J.T @ (J * Wt[:, None]))
    return np.sqrt(np.diag(cov)[:len(free)])

"""Synthetic bundle-adjustment problems with ground truth for tests/core/test_bundle*.py."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.optim.bundle import BundleProblem
from core.synthetic import box_room, observe, sequence, two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((515.3, 508.1), (480.0, 474.0), 15.0)


def registry_camera(name: str = "fisheye_asin", fov_deg: float = 190.0, vf: ViewField = VF,
                    params: np.ndarray | None = None) -> Camera:
    """A registry camera with the rim of its view field at fov_deg / 2 (the model's own initial_params)."""
    model = make_model(name)
    if params is None:
        params = model.initial_params(vf.r_max, np.radians(fov_deg / 2))
    return Camera(model, params, vf)


@dataclass(frozen=True)
class Truth:
    camera: Camera
    poses: list[Rigid3]
    points: np.ndarray          # (P, 3) observed at least twice
    observations: np.ndarray    # (M, 4) noisy [image, point, x, y]
    pixels_true: np.ndarray     # (M, 2)
    sigma: float

    def problem(self, camera=None, poses=None, points=None, observations=None) -> BundleProblem:
        return BundleProblem(camera or self.camera, poses or self.poses,
                             self.points if points is None else points,
                             self.observations if observations is None else observations)


def make_truth(n_views: int = 2, sigma: float = 0.5, n_points: int = 600, seed: int = 0,
               camera: Camera | None = None) -> Truth:
    """Views of a box room (two_view "general" for 2 views, a random-walk sequence otherwise)."""
    camera = camera or registry_camera()
    rng = np.random.default_rng(seed)
    scene = box_room(rng, n_surface=n_points, n_clutter=n_points // 5)
    if n_views == 2:
        poses = list(two_view("general", 0.6, rng))
    else:
        poses = sequence(n_views, "random", length=2.0, seed=rng)
    obs = observe(camera, poses, scene.points, sigma, rng)
    keep = obs.visible.sum(axis=0) >= 2
    vis = obs.visible[:, keep]
    img, pt = np.nonzero(vis)
    pixels = obs.pixels[:, keep][img, pt]
    true = obs.pixels_true[:, keep][img, pt]
    observations = np.column_stack([img, pt, pixels])
    return Truth(camera, poses, scene.points[keep], observations, true, sigma)


def perturb_poses(poses, rng, angle_deg: float = 1.5, t_fraction: float = 0.05) -> list[Rigid3]:
    """Pose 0 unchanged; the others rotated by angle_deg about random axes and t scaled by ~(1 ± t_fraction)."""
    out = [poses[0]]
    for p in poses[1:]:
        axis = rng.normal(size=3)
        dR = so3_exp(np.radians(angle_deg) * axis / np.linalg.norm(axis))
        dt = t_fraction * np.linalg.norm(p.t) * rng.normal(size=3) / np.sqrt(3)
        out.append(Rigid3(dR @ p.R, p.t + dt))
    return out


def perturb_camera(camera: Camera, rng, fraction: float = 0.05, centre_px: float = 3.0) -> Camera:
    """Model parameters scaled by (1 ± fraction), the centre moved by centre_px."""
    n = len(camera.params)
    full = camera.full_params.copy()
    full[:n] *= 1 + fraction * rng.choice([-1.0, 1.0], size=n)
    full[n:] += centre_px * rng.choice([-1.0, 1.0], size=2)
    return camera.with_full_params(full)


def rms_bound(sigma: float, n_residuals: int, n_free: int) -> float:
    """The ML residual RMS sigma sqrt((N - d) / N) (GUIDE §4)."""
    return sigma * np.sqrt((n_residuals - n_free) / n_residuals)

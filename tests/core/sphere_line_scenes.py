"""Seeded omnidirectional line scenes for the sphere-line tests: the box room's segments seen by a 190-degree
fish-eye (fisheye_asin) or a 210-degree para-catadioptric camera along a short random sequence, sampled densely
along every segment (core.synthetic.observe_segments) with pixel noise sigma."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.lines import plucker_from_points
from core.optim.sphere_line_ba import ray_pixel_jacobians
from core.solvers.sphere_line_triangulation import RayObservations
from core.synthetic import box_room, observe, observe_segments, sequence
from core.viewfield.precalibration import ViewField


def rectangle_image(camera: Camera, x_range: tuple[float, float], y_range: tuple[float, float], depth: float,
                    hole_x: tuple[float, float], hole_y: tuple[float, float] | None, level: float,
                    background: float, shape: tuple[int, int] = (1024, 1024)) -> np.ndarray:
    """A grey image (H, W) uint8 of a rectangle of brightness ``level`` on a ``background``, x and y in the
    ranges on the plane z = depth (camera frame), seen through ``camera`` (one ray per pixel centre); a patch
    x in ``hole_x``, y in ``hole_y`` (None: all of the rectangle's height) of the background's brightness."""
    h, w = shape
    grid = np.stack(np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float)), axis=-1).reshape(-1, 2)
    q = camera.pixels_to_rays(grid)
    hole_y = y_range if hole_y is None else hole_y
    with np.errstate(all="ignore"):
        x, y = (q[:, :2] * (depth / q[:, 2:3])).T
        inside = np.isfinite(x) & np.isfinite(y) & (q[:, 2] > 0) & (x >= x_range[0]) & (x <= x_range[1]) \
            & (y >= y_range[0]) & (y <= y_range[1]) \
            & ~((x >= hole_x[0]) & (x <= hole_x[1]) & (y >= hole_y[0]) & (y <= hole_y[1]))
    return np.clip(np.where(inside, level, background).reshape(h, w), 0, 255).astype(np.uint8)


def fisheye_camera() -> Camera:
    """fisheye_asin, theta(480 px) = 95 deg (190 degrees), an elliptic view field."""
    b, r_max, theta_max = 0.25, 480.0, np.radians(95.0)
    return Camera(make_model("fisheye_asin"), [b * r_max / np.sin(b * theta_max), b],
                  ViewField((513.2, 509.6), (480.0, 477.0), 20.0))


def paracatadioptric_camera() -> Camera:
    """paracatadioptric, theta(450 px) = 105 deg (210 degrees)."""
    r_max, theta_max = 450.0, np.radians(105.0)
    return Camera(make_model("paracatadioptric"), [r_max / np.tan(theta_max / 2)],
                  ViewField((510.8, 514.1), (450.0, 448.0), -35.0))


@dataclass(frozen=True)
class SphereLineScene:
    camera: Camera
    R: np.ndarray            # (V, 3, 3) cam_from_world
    t: np.ndarray            # (V, 3)
    lines: np.ndarray        # (M, 6) true unit Plücker lines
    obs: RayObservations
    pixels: np.ndarray       # (n, 2) noisy pixels of obs
    sigma: float
    points: np.ndarray       # (P, 3) true scene points seen in >= 2 views
    point_obs: np.ndarray    # (K, 4) [view, point, x, y] noisy


def make_scene(camera: Camera, sigma: float = 0.5, n_views: int = 5, n_samples: int = 40, seed: int = 1,
               min_rays: int = 5) -> SphereLineScene:
    scene = box_room(0)
    poses = sequence(n_views, "random", length=1.0, seed=seed, start=(-0.3, 0.0, -0.3), max_rotation_deg=20)
    rng = np.random.default_rng(seed + 100)
    segs = scene.segments
    line, view, pix = [], [], []
    for i, pose in enumerate(poses):
        o = observe_segments(camera, pose, segs, n_samples=n_samples, sigma=sigma, seed=rng)
        l, s = np.nonzero(o.visible)
        line.append(l)
        view.append(np.full(l.size, i))
        pix.append(o.pixels[l, s])
    line, view, pix = map(np.concatenate, (line, view, pix))
    counts = np.zeros((len(segs), n_views), int)
    np.add.at(counts, (line, view), 1)
    good = (counts >= min_rays).sum(axis=1) >= 2
    keep = good[line] & (counts[line, view] >= min_rays)
    renumber = np.cumsum(good) - 1
    line, view, pix = renumber[line[keep]], view[keep], pix[keep]
    segs = segs[good]
    rays, J = ray_pixel_jacobians(camera, pix)
    L = plucker_from_points(segs[:, :3], segs[:, 3:])
    pts = observe(camera, poses, scene.points[::6], sigma, rng)
    seen = pts.visible.sum(axis=0) >= 2
    v_idx, p_idx = np.nonzero(pts.visible[:, seen])
    point_obs = np.column_stack([v_idx, p_idx, pts.pixels[:, seen][v_idx, p_idx]])
    return SphereLineScene(camera, np.stack([p.R for p in poses]), np.stack([p.t for p in poses]),
                           L / np.linalg.norm(L, axis=1, keepdims=True), RayObservations(line, view, rays, J),
                           pix, sigma, scene.points[::6][seen], point_obs)

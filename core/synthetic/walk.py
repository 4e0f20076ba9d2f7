"""A long rendered walk with loops through the textured box room, ground truth known (the scaling benchmark
``bench/walk_scaling.py``, the pair-selection tests).

The camera is a 190-degree fish-eye (``fisheye_linear``, θ = r / a, θ(r_max) = 95 deg) carried around the room's
middle on :data:`LAPS` laps of :data:`VIEWS_PER_LAP` views each, its axis along the walking direction (the walk
sample of ``sample_projects/make_samples.py``, longer): every lap is a loop that comes back to where it started,
and each lap has its own radius, height and pitch, so a view of a later lap sees the place of an earlier one from
a little aside (the loop closures that image retrieval must find). The first N views of the walk are a shorter
walk of the same kind (N = 25: half a lap, 50: one loop, 100: two, 200: four). Frames:
:func:`core.synthetic.video.render_room_frames` (optical blur, noise, 8 bits).
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.transforms import Rigid3
from core.errors import InputError
from core.synthetic.sequences import rotation_about
from core.synthetic.video import render_room_frames
from core.viewfield.precalibration import ViewField

#: views of one lap and laps of the whole walk
VIEWS_PER_LAP = 50
LAPS = 4
#: the walk's full field of view (deg)
WALK_FOV_DEG = 190.0
#: the rendered image size (W, H) px of the benchmark walk
WALK_SIZE = (640, 480)


def walk_camera(image_size: tuple[int, int] = WALK_SIZE) -> Camera:
    """The walk's camera: fisheye_linear of WALK_FOV_DEG over a view-field circle of radius 0.47 H, centred
    a little off the image centre (as a real lens mount is)."""
    W, H = (int(v) for v in image_size)
    vf = ViewField.circle(W / 2 + 0.8 * W / 640, H / 2 - 0.6 * H / 480, 0.47 * H)
    model = make_model("fisheye_linear")
    return Camera(model, model.initial_params(vf.r_max, math.radians(WALK_FOV_DEG / 2)), vf)


def walk_poses(n_views: int = VIEWS_PER_LAP * LAPS, views_per_lap: int = VIEWS_PER_LAP) -> list[Rigid3]:
    """The cam_from_world poses of the first ``n_views`` views (module docstring), in the room's frame (X right,
    Y down, Z forward, metres): lap k has radius 1.1 + 0.15 sin(1.7 k) m about (0, 0, 0.2), height
    0.1 + 0.05 k m below the middle, pitch 3 cos(3 φ + k) deg."""
    if not (isinstance(n_views, int) and n_views >= 2 and views_per_lap >= 4):
        raise InputError(f"walk: n_views must be an integer >= 2 and views_per_lap >= 4, got {n_views!r}, "
                         f"{views_per_lap!r}")
    poses = []
    for v in range(n_views):
        lap, k = divmod(v, views_per_lap)
        phi = 2 * np.pi * (k + 0.37 * lap) / views_per_lap
        radius = 1.1 + 0.15 * math.sin(1.7 * lap)
        centre = np.array([radius * math.cos(phi), -0.1 - 0.05 * lap + 0.04 * math.sin(2 * phi),
                           0.2 + 0.85 * radius * math.sin(phi)])
        yaw = math.atan2(-math.sin(phi), math.cos(phi))      # the tangent (-sin, cos) of the loop, from +Z
        pitch = math.radians(3.0 * math.cos(3 * phi + lap))
        axes = rotation_about([0, 1.0, 0], yaw) @ rotation_about([1.0, 0, 0], pitch)
        poses.append(Rigid3.from_axes_and_center(axes, centre))
    return poses


def render_walk(n_views: int = VIEWS_PER_LAP * LAPS, image_size: tuple[int, int] = WALK_SIZE,
                views_per_lap: int = VIEWS_PER_LAP, seed: int = 0) -> Iterator[np.ndarray]:
    """The frames (H, W, 3) uint8 BGR of :func:`walk_poses` through :func:`walk_camera` (seeded)."""
    camera = walk_camera(image_size)
    poses = [(p.center, p.R.T) for p in walk_poses(n_views, views_per_lap)]
    return render_room_frames(camera, image_size, poses, seed=seed)

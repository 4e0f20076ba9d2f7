"""Rendered video of the textured box room through a wide-angle camera moving along a path (tests, benches).

Each frame casts the camera's ray of every pixel inside the view field (``camera.pixels_to_rays``, computed
once) from the frame's centre into the room (:func:`core.synthetic.lens_zoo.room_colours`, the walls of
:func:`core.synthetic.lens_zoo.room_textures`); outside the view field is black. The sensor adds a Gaussian
blur of 0.7 px (anti-aliasing the one ray per pixel), Gaussian noise and 8-bit quantisation. Frames listed
in ``blur_sigma_px`` are further blurred with that Gaussian sigma (a shaken or defocused frame).

Poses are (centre (3,) in metres, world_from_cam (3, 3)) in the room's frame (X right, Y down, Z forward),
as in :func:`core.synthetic.lens_zoo.zoo_poses`.
"""

from __future__ import annotations

from typing import Iterator, Sequence

import cv2
import numpy as np

from core.cameras.base import Camera
from core.synthetic.lens_zoo import room_colours, room_textures
from core.synthetic.scenes import RoomGeometry
from core.synthetic.sequences import rotation_about

#: sigma (px) of the optical blur every frame gets
OPTICAL_BLUR_PX = 0.7


def render_room_frames(camera: Camera, image_size: tuple[int, int], poses: Sequence[tuple[np.ndarray, np.ndarray]],
                       blur_sigma_px: dict[int, float] | None = None, noise_grey: float = 2.0, seed: int = 0,
                       room: RoomGeometry = RoomGeometry()) -> Iterator[np.ndarray]:
    """The frames (H, W, 3) uint8 BGR, one per pose of ``poses``, of the room through ``camera`` at
    ``image_size`` (W, H) (module docstring); seeded: the same arguments give the same frames."""
    W, H = (int(v) for v in image_size)
    textures = room_textures(room, seed)
    rng = np.random.default_rng(seed + 1)
    gx, gy = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float), indexing="xy")
    pixels = np.stack([gx.ravel(), gy.ravel()], axis=1)
    inside = camera.view_field.contains(pixels)
    rays = camera.pixels_to_rays(pixels[inside])
    ok = np.all(np.isfinite(rays), axis=1)
    where = np.flatnonzero(inside)[ok]
    rays_t = np.ascontiguousarray(rays[ok].T)                 # (3, N): R @ rays_t is fast, rays @ R.T is not
    blur = blur_sigma_px or {}
    for k, (centre, world_from_cam) in enumerate(poses):
        image = np.zeros((H * W, 3), np.float32)
        image[where] = room_colours(room, textures, centre, (np.asarray(world_from_cam, float) @ rays_t).T)
        image = cv2.GaussianBlur(image.reshape(H, W, 3), (0, 0), OPTICAL_BLUR_PX)
        if blur.get(k, 0.0) > 0:
            image = cv2.GaussianBlur(image, (0, 0), float(blur[k]))
        if noise_grey > 0:
            image += np.float32(noise_grey) * rng.standard_normal(image.shape, dtype=np.float32)
        yield np.clip(np.rint(image), 0, 255).astype(np.uint8)


def walk_and_turn_poses(n_walk: int, n_turn: int, step_m: float, turn_deg: float, repeats: int = 1,
                        start=(-1.2, 0.4, -0.6)) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[range]]:
    """Poses of a camera that walks ``n_walk`` frames (``step_m`` metres per frame along its heading, its axis
    horizontal), then turns on the spot for ``n_turn`` frames (``turn_deg`` per frame about the vertical, the
    centre fixed), ``repeats`` times, from ``start`` (X, Y, Z) m. Returns (poses, the frame ranges of the
    turns: in each, every centre equals that of the frame before the range)."""
    centre = np.asarray(start, float)
    heading = 0.0
    poses, turns = [], []
    for _ in range(repeats):
        for _ in range(n_walk):
            R = rotation_about([0, 1.0, 0], np.radians(heading))
            poses.append((centre.copy(), R))
            centre = centre + step_m * (R @ np.array([0.0, 0.0, 1.0]))
        turns.append(range(len(poses), len(poses) + n_turn))
        centre = poses[-1][0].copy()
        for _ in range(n_turn):
            heading += turn_deg
            poses.append((centre.copy(), rotation_about([0, 1.0, 0], np.radians(heading))))
        centre = centre + step_m * (poses[-1][1] @ np.array([0.0, 0.0, 1.0]))
    return poses, turns

"""Synthetic camera rigs with the truth known: two 200 degree fish-eye lenses fixed to one body, moving through the
box room (:func:`core.synthetic.scenes.box_room`), with noisy tentative matches between the frames of each lens and
between the two lenses of one frame (issue 21's rendered-rig numbers, here as matches without images).

Two rigs (:data:`RIGS`):

* ``"stereo"``: a side-by-side stereo module, both lenses looking forward, sensor 1 12 cm to the right of sensor 0
  and turned 1.5 degrees; the lenses' views overlap almost everywhere;
* ``"dual"``: a back-to-back dual-lens 360 degree camera, sensor 1 looking backwards 3 cm behind sensor 0 (and
  tilted 0.4 degrees); 200 degree lenses overlap only in a ring about 10 degrees wide past 90 degrees off-axis.

Frames follow :class:`RigScene`'s conventions (those of the rig data model: ``sensor_from_rig`` X_sensor =
R X_rig + t, sensor 0 the reference with the identity): the rig body walks a loop through the room, turning its
heading by about 12 degrees per frame and pitching and rolling, so that the frame-to-frame rotations have axes in
every direction (what the rig's rotation needs, :mod:`core.pipeline.rig.transform_averaging`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.transforms import Rigid3
from core.synthetic.matches import (Observations, SyntheticDataError, observe, random_pixels_in_view_field,
                                    tentative_matches)
from core.synthetic.scenes import RoomGeometry, box_room
from core.synthetic.sequences import rotation_about
from core.viewfield.precalibration import ViewField

RIGS = ("stereo", "dual")
#: the lenses' precalibrated radius at the view field's edge (px) and their image size (W, H) per lens
LENS_R_MAX_PX = 400.0
LENS_IMAGE_SIZE = (820, 820)
#: the full field of view of both lenses (deg)
LENS_FOV_DEG = 200.0


@dataclass(frozen=True, eq=False)
class RigScene:
    """A rig moving through a room, with its tentative matches.

    cameras: the true camera of each sensor (K of them, each in its own image coordinates, W x H ``image_size``);
    sensor_from_rig: K :class:`~core.geometry.transforms.Rigid3`, X_sensor = R X_rig + t, [0] the identity;
    rig_from_world: F poses of the rig body (the frames); points (P, 3) m, the room's points;
    lens_matches: per sensor, {(frame i, frame j): (N, 4) [x_i, y_i, x_j, y_j] px} with outliers;
    lens_inliers: the same keys -> (N,) True for a true match; cross_matches: {(frame f, 0, 1): (N, 4) [x_0, y_0, x_1,
    y_1]},
    sensor 0's pixel then sensor 1's pixel of one exposure, with outliers (frames with too few shared points left
    out); cross_inliers likewise; observations: per sensor the :class:`~core.synthetic.matches.Observations` of
    every point in every frame (the matches take their noisy pixels from them, so tracks agree); sigma_px: the
    pixel noise.
    """

    name: str
    cameras: tuple[Camera, ...]
    image_size: tuple[int, int]
    sensor_from_rig: tuple[Rigid3, ...]
    rig_from_world: tuple[Rigid3, ...]
    points: np.ndarray
    lens_matches: tuple[dict, ...]
    lens_inliers: tuple[dict, ...]
    cross_matches: dict
    cross_inliers: dict
    observations: tuple[Observations, ...]
    sigma_px: float

    @property
    def n_frames(self) -> int:
        return len(self.rig_from_world)

    @property
    def baseline_m(self) -> float:
        """The distance (m) between the optical centres of sensors 0 and 1."""
        return float(np.linalg.norm(self.sensor_from_rig[1].center))

    def cam_from_world(self, sensor: int, frame: int) -> Rigid3:
        """The true pose of one sensor in one frame: sensor_from_rig @ rig_from_world."""
        return self.sensor_from_rig[sensor] @ self.rig_from_world[frame]


def rig_lens(fov_deg: float = LENS_FOV_DEG, b_rel: float = 0.04, centre_offset=(3.3, -2.1),
             r_max: float = LENS_R_MAX_PX) -> Camera:
    """A fish-eye lens of eq. (15) (theta = a r / (1 + b r^2), :mod:`core.cameras.models.fisheye_rational`) with
    ``fov_deg`` at r_max (px) and b = b_rel / r_max^2, its circular view field a little off the centre of the
    :data:`LENS_IMAGE_SIZE` image by ``centre_offset`` (px)."""
    if not (90.0 < fov_deg < 360.0):
        raise SyntheticDataError(f"fov_deg must be in (90, 360), got {fov_deg!r}")
    b = b_rel / r_max ** 2
    a = math.radians(fov_deg / 2.0) * (1.0 + b * r_max ** 2) / r_max
    W, H = LENS_IMAGE_SIZE
    vf = ViewField.circle((W - 1) / 2 + centre_offset[0], (H - 1) / 2 + centre_offset[1], r_max)
    return Camera(make_model("fisheye_rational"), [a, b], vf)


def rig_path(n_frames: int, seed: int, room: RoomGeometry = RoomGeometry()) -> list[Rigid3]:
    """``n_frames`` rig_from_world poses on an ellipse 1.6 x 1.2 m about the room's centre at 1.2-1.5 m above
    the floor: the heading turns with the path (about 12 degrees per frame over 10 frames) plus up to 8 degrees,
    pitch -20..10 degrees, roll -10..10 degrees (random, seeded)."""
    if not (isinstance(n_frames, int) and n_frames >= 3):
        raise SyntheticDataError(f"a rig path needs an integer n_frames >= 3, got {n_frames!r}")
    rng = np.random.default_rng(seed)
    poses = []
    span = math.radians(120.0)
    for k in range(n_frames):
        s = span * k / (n_frames - 1)
        centre = np.array([0.8 * math.sin(s), room.height / 2 - rng.uniform(1.2, 1.5), -0.6 * math.cos(s)])
        heading = s + math.radians(rng.uniform(-8.0, 8.0))
        axes = (rotation_about([0, 1.0, 0], heading) @ rotation_about([1.0, 0, 0], math.radians(rng.uniform(-10, 20)))
                @ rotation_about([0, 0, 1.0], math.radians(rng.uniform(-10, 10))))
        poses.append(Rigid3.from_axes_and_center(axes, centre))
    return poses


def _rig_truth(name: str) -> tuple[tuple[Camera, Camera], Rigid3]:
    """The two lenses and sensor1_from_rig of rig ``name``."""
    cams = (rig_lens(b_rel=0.04, centre_offset=(3.3, -2.1)), rig_lens(b_rel=0.03, centre_offset=(-1.7, 2.6)))
    if name == "stereo":
        axes = rotation_about([0.3, 1.0, 0.2], math.radians(1.5))
        return cams, Rigid3.from_axes_and_center(axes, [0.12, 0.0, 0.0])
    if name == "dual":
        axes = rotation_about([0, 1.0, 0], math.pi) @ rotation_about([1.0, 0, 0.5], math.radians(0.4))
        return cams, Rigid3.from_axes_and_center(axes, [0.0, 0.0, -0.03])
    raise SyntheticDataError(f"unknown rig {name!r}; choose one of {', '.join(RIGS)}")


def _cross_matches(obs0: Observations, obs1: Observations, vf0: ViewField, vf1: ViewField, frame: int,
                   outlier_fraction: float, max_inliers: int, rng: np.random.Generator):
    """Matches (N, 4) between sensor 0 and sensor 1 of one frame and their inlier mask (N,), or None when fewer
    than 8 points are seen by both."""
    both = np.flatnonzero(obs0.visible[frame] & obs1.visible[frame])
    if len(both) < 8:
        return None
    if len(both) > max_inliers:
        both = np.sort(rng.choice(both, size=max_inliers, replace=False))
    n_out = int(round(len(both) * outlier_fraction / (1.0 - outlier_fraction)))
    inl = np.concatenate([obs0.pixels[frame, both], obs1.pixels[frame, both]], axis=1)
    out = np.concatenate([random_pixels_in_view_field(vf0, n_out, rng), random_pixels_in_view_field(vf1, n_out, rng)],
                         axis=1)
    order = rng.permutation(len(both) + n_out)
    return (np.concatenate([inl, out])[order],
            np.concatenate([np.ones(len(both), bool), np.zeros(n_out, bool)])[order])


def rig_scene(name: str = "stereo", n_frames: int = 10, seed: int = 0, sigma_px: float = 0.5,
              outlier_fraction: float = 0.15, max_inliers: int = 300, frame_gap: int = 3,
              n_surface: int = 900, n_clutter: int = 200) -> RigScene:
    """A synthetic rig scene (module docstring): rig ``name`` in :data:`RIGS` moving in ``n_frames`` frames
    (:func:`rig_path`), every point of a seeded box room observed by both lenses with Gaussian noise ``sigma_px``
    px, tentative matches of every frame pair (i, j) with 0 < j - i <= ``frame_gap`` per lens and of the two
    lenses of every frame, each with ``outlier_fraction`` outliers (uniform in the view fields) and at most
    ``max_inliers`` true matches."""
    if not (0.0 <= outlier_fraction < 1.0):
        raise SyntheticDataError(f"outlier_fraction must be in [0, 1), got {outlier_fraction!r}")
    if not (isinstance(frame_gap, int) and frame_gap >= 1):
        raise SyntheticDataError(f"frame_gap must be an integer >= 1, got {frame_gap!r}")
    cams, sensor1 = _rig_truth(name)
    rng = np.random.default_rng(seed)
    scene = box_room(rng, n_surface=n_surface, n_clutter=n_clutter)
    rig_from_world = rig_path(n_frames, int(rng.integers(1 << 31)))
    sensors = (Rigid3.identity(), sensor1)
    observations = tuple(observe(cam, [s @ p for p in rig_from_world], scene.points, sigma_px, rng)
                         for cam, s in zip(cams, sensors))
    lens_matches, lens_inliers = [], []
    for cam, obs in zip(cams, observations):
        matches, inliers = {}, {}
        for i in range(n_frames):
            for j in range(i + 1, min(i + frame_gap, n_frames - 1) + 1):
                m, mask, _ = tentative_matches(obs, cam.view_field, i, j, outlier_fraction, "random", max_inliers, rng)
                matches[(i, j)], inliers[(i, j)] = m, mask
        lens_matches.append(matches)
        lens_inliers.append(inliers)
    cross, cross_in = {}, {}
    for f in range(n_frames):
        got = _cross_matches(*observations, cams[0].view_field, cams[1].view_field, f, outlier_fraction,
                             max_inliers, rng)
        if got is not None:
            cross[(f, 0, 1)], cross_in[(f, 0, 1)] = got
    return RigScene(name, cams, LENS_IMAGE_SIZE, sensors, tuple(rig_from_world), scene.points, tuple(lens_matches),
                    tuple(lens_inliers), cross, cross_in, observations, float(sigma_px))

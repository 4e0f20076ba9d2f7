"""Rendered camera rigs with the truth known: a side-by-side fish-eye stereo module and a back-to-back dual-fisheye
360-degree camera, moving through the textured room, and the real matcher's matches on their frames.

The rigs (:func:`stereo_rig`, :func:`dual_fisheye_rig`) are :class:`core.scene.rig.Rig` whose sensors carry the
truth: region, view field (in the region's pixels), sensor_from_rig and camera. Both lenses are 200-degree
Kannala-Brandt fish-eyes (``core/cameras/models/kannala_brandt.py``, r = f (theta + k1 theta^3), k1 = -0.02, so
theta(r) is not linear) whose circles lie a little off their region's centre, each lens its own:

* stereo: one frame file holds both lenses side by side, each in its half of 4:3 (the circle inside it); the right
  lens sits 12 cm to the right of the left one (+x of the rig, the left lens's frame: x right, y down, z forward),
  turned by about 1.6 degrees, as the lenses of a real module are never exactly parallel;
* dual-fisheye: a 2:1 frame file with two circles, one per square half; lens 1 looks backwards (turned 180 degrees
  about the vertical, plus 0.6 degrees of misalignment), 3 cm behind lens 0, so past 180 degrees the two view
  fields overlap in a ring of about 10 degrees on each side;
* stereo-module (:func:`module_rig`): the proxy of issue 21's real stereo module, two lenses side by side, each in
  a 4:3 half whose top and bottom clip its circle (radius 1.17 x half the height, as issue 16's camera: only the
  circle's left and right arcs are in view), 12.5 cm apart, seen through the sensor of
  :mod:`core.synthetic.lens_zoo` (optical blur, vignetting, veiling glare, noise, 8 bits) and saved as JPEG.

The rig moves through the room of :mod:`core.synthetic.lens_zoo` along a curve (:func:`rig_poses`: it walks and
turns, pitches and rolls; never a pure rotation). Each lens's image is ray-cast by
:func:`core.synthetic.video.render_room_frames` (the same room for all lenses), pasted into its region, then the
whole frame gets Gaussian noise (one generator for the rig, so the lenses' noise is independent) and 8-bit
quantisation. :func:`cached_rendered_rig` keeps larger renderings under ``~/.cache/omnisfm`` for the benches.

:func:`rig_matches` runs the project's own detector and matcher (:func:`core.pipeline.rig.rig_project.match_rig`:
:func:`core.features.points.detect_features`,
:func:`core.features.points.match_features` with :data:`core.features.guided.STRONG_FEATURES`, as
:func:`core.pipeline.multi_view.sequence_project.match_all_pairs` does) on the rendered sensor images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.scene.rig import Rig, RigSensor, sensor_images
from core.synthetic.lens_zoo import sensor_readout, vignetting_gain
from core.synthetic.scenes import RoomGeometry
from core.synthetic.sequences import rotation_about
from core.synthetic.video import render_room_frames
from core.viewfield.precalibration import ViewField

#: the field of view of both lenses of both rigs (degrees)
LENS_FOV_DEG = 200.0
#: the cubic coefficient of the lenses' Kannala-Brandt theta(r)
LENS_K1 = -0.02
#: the distance between the stereo rig's lens centres (m)
STEREO_BASELINE_M = 0.12
#: the distance between the dual-fisheye rig's lens centres (m)
DUAL_BASELINE_M = 0.03
#: issue 21's real module: the distance between its lens centres (m), its circle's radius over half the lens
#: region's height (the circle clipped top and bottom, as issue 16's camera), the brightness at r_max relative to
#: the centre (the zoo's clipped lens's), the noise (grey levels) and the JPEG quality of its frames
MODULE_BASELINE_M = 0.125
MODULE_RADIUS_OVER_HALF_HEIGHT = 1.17
MODULE_VIGNETTING = 0.35
MODULE_NOISE_GREY = 3.0
MODULE_JPEG_QUALITY = 90
#: the cache of the benches' renderings (outside the repository)
CACHE = Path.home() / ".cache" / "omnisfm"
#: the rendered rigs: :func:`stereo_rig` (its circles inside their halves, or clipped by their top and bottom) and
#: :func:`dual_fisheye_rig`
RIG_KINDS = ("stereo", "dual-fisheye", "stereo-clipped", "stereo-module")


def _lens(vf: ViewField) -> Camera:
    """The 200-degree Kannala-Brandt lens whose r_max is the view field's."""
    theta_max = math.radians(LENS_FOV_DEG / 2)
    f = vf.r_max / (theta_max + LENS_K1 * theta_max ** 3)
    return Camera(make_model("kannala_brandt"), np.array([f, LENS_K1, 0.0, 0.0, 0.0]), vf)


def _check_width(lens_width: int) -> None:
    if not (isinstance(lens_width, int) and not isinstance(lens_width, bool) and lens_width >= 96):
        raise InputError(f"lens_width must be an integer >= 96 px, got {lens_width!r}")


def _sensor_from_rig(centre_in_rig, R) -> Rigid3:
    """The sensor_from_rig of a lens at ``centre_in_rig`` (3,) m with rotation R (3, 3): t = -R c."""
    R = np.asarray(R, float)
    return Rigid3(R, -R @ np.asarray(centre_in_rig, float))


def stereo_rig(lens_width: int = 320, clipped: bool = False) -> Rig:
    """The side-by-side stereo rig (module docstring) of frames 2 ``lens_width`` x 3/4 ``lens_width`` px, the truth
    in every sensor (region, view field, camera, sensor_from_rig). ``clipped``: halves of 5:8 (2 ``lens_width`` x
    5/8 ``lens_width`` frames) whose top and bottom cut each lens's circle (r = 0.4 ``lens_width``), as on a
    200-degree module with a short sensor."""
    _check_width(lens_width)
    w, h = lens_width, round((0.625 if clipped else 0.75) * lens_width)
    s = lens_width / 320.0
    r = (0.4, 0.397) if clipped else (0.355, 0.352)
    left = ViewField.circle((w - 1) / 2 + 2.3 * s, (h - 1) / 2 - 1.7 * s, r[0] * w)
    right = ViewField.circle((w - 1) / 2 - 1.9 * s, (h - 1) / 2 + 1.2 * s, r[1] * w)
    R = so3_exp(np.radians([0.5, -1.4, 0.6]))
    return Rig("side-by-side", (
        RigSensor("left", (0, 0, w, h), left, Rigid3.identity(), _lens(left)),
        RigSensor("right", (w, 0, w, h), right, _sensor_from_rig([STEREO_BASELINE_M, 0.0, 0.0], R), _lens(right))))


def module_rig(lens_width: int = 320) -> Rig:
    """The proxy of issue 21's real stereo module (module docstring) of frames 2 ``lens_width`` x 3/4 ``lens_width``
    px (the real one: ``lens_width`` 1280): each lens's circle of radius MODULE_RADIUS_OVER_HALF_HEIGHT x half the
    region's height, clipped by its top and bottom; the right lens MODULE_BASELINE_M to the right, turned by about
    1.4 degrees."""
    _check_width(lens_width)
    w, h = lens_width, round(0.75 * lens_width)
    s = lens_width / 640.0
    r = MODULE_RADIUS_OVER_HALF_HEIGHT * h / 2
    left = ViewField.circle((w - 1) / 2 - 3.1 * s, (h - 1) / 2 + 2.2 * s, r)
    right = ViewField.circle((w - 1) / 2 + 2.4 * s, (h - 1) / 2 - 1.6 * s, 0.994 * r)
    R = so3_exp(np.radians([-0.4, 1.2, 0.7]))
    return Rig("side-by-side", (
        RigSensor("left", (0, 0, w, h), left, Rigid3.identity(), _lens(left)),
        RigSensor("right", (w, 0, w, h), right, _sensor_from_rig([MODULE_BASELINE_M, 0.0, 0.0], R), _lens(right))))


def dual_fisheye_rig(lens_width: int = 240) -> Rig:
    """The back-to-back dual-fisheye rig (module docstring) of 2:1 frames 2 ``lens_width`` x ``lens_width`` px."""
    _check_width(lens_width)
    w = lens_width
    s = lens_width / 240.0
    front = ViewField.circle((w - 1) / 2 + 1.6 * s, (w - 1) / 2 - 1.1 * s, 0.465 * w)
    back = ViewField.circle((w - 1) / 2 - 1.3 * s, (w - 1) / 2 + 0.9 * s, 0.462 * w)
    R = so3_exp(np.radians([0.3, 0.0, -0.5])) @ rotation_about([0, 1.0, 0], math.pi)
    return Rig("dual-fisheye", (
        RigSensor("front", (0, 0, w, w), front, Rigid3.identity(), _lens(front)),
        RigSensor("back", (w, 0, w, w), back, _sensor_from_rig([0.0, 0.0, -DUAL_BASELINE_M], R), _lens(back))))


def rig_poses(n_frames: int, step_m: float = 0.18, room: RoomGeometry = RoomGeometry()) -> list[Rigid3]:
    """``n_frames`` rig_from_world poses along a curve through the room: the rig walks ``step_m`` per frame while
    it turns 9 degrees per frame, pitches (+-12 degrees) and rolls (+-5 degrees), 1.2-1.4 m above the floor."""
    if not (isinstance(n_frames, int) and not isinstance(n_frames, bool) and n_frames >= 1):
        raise InputError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if not (math.isfinite(step_m) and 0 < step_m <= 0.5):
        raise InputError(f"step_m must lie in (0, 0.5] m, got {step_m!r}")
    poses = []
    centre = np.array([-1.2, room.height / 2 - 1.3, -0.8])
    for k in range(n_frames):
        heading = math.radians(20.0 + 9.0 * k)
        world_from_rig = (rotation_about([0, 1.0, 0], heading)
                          @ rotation_about([1.0, 0, 0], math.radians(-12.0 * math.sin(0.7 * k)))
                          @ rotation_about([0, 0, 1.0], math.radians(5.0 * math.cos(0.5 * k))))
        lift = np.array([0.0, -0.1 * math.sin(0.9 * k), 0.0])
        poses.append(Rigid3.from_axes_and_center(world_from_rig, centre + lift))
        centre = centre + step_m * (rotation_about([0, 1.0, 0], heading) @ np.array([0.0, 0.0, 1.0]))
    half = np.array([room.width, room.height, room.depth]) / 2 - 0.3
    far = [k for k, p in enumerate(poses) if np.any(np.abs(p.center) > half)]
    if far:
        raise InputError(f"{n_frames} frames of {step_m} m walk out of the room at frame {far[0]}: use fewer "
                         f"frames or shorter steps")
    return poses


@dataclass(frozen=True, eq=False)
class RenderedRig:
    """A rendered rig: ``rig`` the truth (sensors' regions, view fields, cameras, sensor_from_rig); ``frames`` the
    frame files (H, W, 3) uint8 BGR; ``rigs_from_world`` one Rigid3 per frame (X_rig = R X_world + t, metres, the
    room's frame of :mod:`core.synthetic.lens_zoo`); ``kind`` one of :data:`RIG_KINDS`."""

    kind: str
    rig: Rig
    frames: tuple[np.ndarray, ...]
    rigs_from_world: tuple[Rigid3, ...]

    @property
    def frame_size(self) -> tuple[int, int]:
        """(W, H) px of a frame file."""
        return int(self.frames[0].shape[1]), int(self.frames[0].shape[0])

    def sensor_images(self) -> list[list[np.ndarray]]:
        """The sensors' images [sensor][frame] (views of the frames, :func:`core.scene.rig.sensor_images`)."""
        return sensor_images(self.rig, self.frames)

    def sensor_from_world(self, sensor: int, frame: int) -> Rigid3:
        """cam_from_world of ``sensor`` in ``frame``."""
        return self.rig.sensors[sensor].sensor_from_rig @ self.rigs_from_world[frame]


def _frame_size(rig: Rig) -> tuple[int, int]:
    return (max(s.region[0] + s.region[2] for s in rig.sensors), max(s.region[1] + s.region[3] for s in rig.sensors))


def render_rig(rig: Rig, rigs_from_world, noise_grey: float = 2.0, seed: int = 0, kind: str = "",
               room: RoomGeometry = RoomGeometry(), vignetting: float | None = None,
               jpeg_quality: int | None = None) -> RenderedRig:
    """The frames of a shared-file rig whose sensors all have a camera (the truth), one per rig pose.

    Each sensor's region is ray-cast through its camera from its centre (``sensor_from_rig @ rig_from_world``),
    black outside its view field; then the frame gets Gaussian noise of ``noise_grey`` grey levels. With
    ``vignetting`` (the brightness at r_max relative to the centre) the sensor is :mod:`core.synthetic.lens_zoo`'s
    instead: each region darkened by :func:`core.synthetic.lens_zoo.vignetting_gain` about its own lens, then the
    frame's glare, noise and 8 bits by :func:`core.synthetic.lens_zoo.sensor_readout`. With ``jpeg_quality`` each
    frame is JPEG-compressed and decoded again (OpenCV's quality 0-100). Seeded."""
    if rig.layout not in ("side-by-side", "dual-fisheye"):
        raise InputError(f"render_rig renders rigs sharing one frame file, not layout {rig.layout!r}")
    missing = [s.name for s in rig.sensors if s.camera is None]
    if missing:
        raise InputError(f"render_rig needs every sensor's camera; {', '.join(missing)} has none")
    if vignetting is not None and not 0 < vignetting <= 1:
        raise InputError(f"vignetting must lie in (0, 1], got {vignetting!r}")
    if jpeg_quality is not None and not (isinstance(jpeg_quality, int) and 1 <= jpeg_quality <= 100):
        raise InputError(f"jpeg_quality must be an integer in [1, 100] or None, got {jpeg_quality!r}")
    poses = tuple(rigs_from_world)
    W, H = _frame_size(rig)
    per_sensor = [render_room_frames(s.camera, s.size, [(c.center, c.R.T) for c in
                                                        (s.sensor_from_rig @ p for p in poses)],
                                     noise_grey=0.0, seed=seed, room=room) for s in rig.sensors]
    gains = None if vignetting is None else [vignetting_gain(s.view_field, s.size, vignetting)[..., None]
                                             for s in rig.sensors]
    rng = np.random.default_rng(seed + 7)
    out = []
    for images in zip(*per_sensor):                        # one frame at a time: the sensors' images of it
        frame = np.zeros((H, W, 3), np.float32 if gains is None else float)
        for k, (sensor, image) in enumerate(zip(rig.sensors, images)):
            x0, y0, w, h = sensor.region
            frame[y0:y0 + h, x0:x0 + w] = image if gains is None else image * gains[k]
        if gains is not None:
            frame = sensor_readout(frame, rng, noise_grey)
        else:
            if noise_grey > 0:
                frame += np.float32(noise_grey) * rng.standard_normal(frame.shape, dtype=np.float32)
            frame = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
        if jpeg_quality is not None:
            ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            frame = cv2.imdecode(data, cv2.IMREAD_COLOR)
        out.append(frame)
    return RenderedRig(kind, rig, tuple(out), poses)


def _rig_of_kind(kind: str, lens_width: int | None) -> Rig:
    if kind not in RIG_KINDS:
        raise InputError(f"kind must be one of {', '.join(RIG_KINDS)}, got {kind!r}")
    if kind == "dual-fisheye":
        return dual_fisheye_rig(lens_width or 240)
    if kind == "stereo-module":
        return module_rig(lens_width or 320)
    return stereo_rig(lens_width or 320, clipped=kind == "stereo-clipped")


def rendered_rig(kind: str = "stereo", n_frames: int = 10, lens_width: int | None = None, seed: int = 0,
                 noise_grey: float = 2.0) -> RenderedRig:
    """``n_frames`` frames of the ``kind`` rig (:data:`RIG_KINDS`) moving along :func:`rig_poses`; small by default
    (stereo 640 x 240, dual-fisheye 480 x 240, stereo-clipped 640 x 200, stereo-module 640 x 240 px: seconds to
    render, for tests). The stereo-module's frames get :func:`_sensor_of_kind`'s sensor (``noise_grey`` unused)."""
    rig = _rig_of_kind(kind, lens_width)
    return render_rig(rig, rig_poses(n_frames), seed=seed, kind=kind, **{"noise_grey": noise_grey,
                                                                        **_sensor_of_kind(kind)})


def _sensor_of_kind(kind: str) -> dict:
    """render_rig's sensor arguments of a rig kind: the stereo-module's zoo sensor and JPEG, the others' plain noise."""
    if kind == "stereo-module":
        return {"noise_grey": MODULE_NOISE_GREY, "vignetting": MODULE_VIGNETTING, "jpeg_quality": MODULE_JPEG_QUALITY}
    return {}


def cached_rendered_rig(kind: str = "stereo", n_frames: int = 10, lens_width: int = 960, seed: int = 0,
                        rerender: bool = False) -> RenderedRig:
    """:func:`rendered_rig` at a bench's size, its frames kept in ``~/.cache/omnisfm`` (the truth is rebuilt from
    the same arguments; a cache file of other frames is rendered again)."""
    path = CACHE / f"rig_{kind}_{lens_width}px_{n_frames}frames_seed{seed}_v2.npz"
    rig = _rig_of_kind(kind, lens_width)
    poses = rig_poses(n_frames)
    if path.is_file() and not rerender:
        with np.load(path, allow_pickle=False) as data:
            frames = data["frames"]
        if frames.shape[0] == n_frames and frames.shape[1:3][::-1] == _frame_size(rig):
            return RenderedRig(kind, rig, tuple(frames), tuple(poses))
    rendered = render_rig(rig, poses, seed=seed, kind=kind, **_sensor_of_kind(kind))
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, frames=np.stack(rendered.frames))
    tmp.replace(path)
    return rendered


@dataclass(frozen=True)
class RigMatches:
    """Tentative matches of a rig's frames by the real matcher, pixels in each sensor's region.

    per_sensor[s][(i, j)]: (N, 4) [x_i, y_i, x_j, y_j] between frames i < j of sensor s (every pair);
    cross[k]: (N, 4) [x_0, y_0, x_1, y_1] between sensors 0 and 1 of frame k."""

    per_sensor: tuple[dict[tuple[int, int], np.ndarray], ...]
    cross: dict[int, np.ndarray]


def rig_matches(rendered: RenderedRig, cross_lens: bool = True) -> RigMatches:
    """The project's own features (STRONG_FEATURES, inside each sensor's true view field) matched between every pair
    of frames per sensor and, with ``cross_lens``, between sensors 0 and 1 of each frame where their view fields
    overlap (the whole view field for side by side; for dual-fisheye the outer ring of
    :data:`core.pipeline.rig.rig_project.DUAL_OVERLAP_RADIUS_FRACTION`), by
    :func:`core.pipeline.rig.rig_project.match_rig`. Tentative: outliers included, as the matcher gives them."""
    from core.pipeline.rig.rig_project import match_rig

    per_sensor, cross = match_rig(rendered.rig, rendered.sensor_images(), cross_lens=cross_lens)
    return RigMatches(tuple(per_sensor), {f: m for (f, _, _), m in cross.items()})

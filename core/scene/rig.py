"""Camera rigs: several lenses (sensors) fixed to one body, exposed together (no file format).

A :class:`Rig` has two to :data:`MAX_SENSORS` :class:`RigSensor`. Each sensor sees its ``region`` of the frame
file (x0, y0, width, height) px: its half of a side-by-side stereo frame, its circle's square of a dual-fisheye
2:1 frame, or the whole file when each lens writes its own file (layout "files"). A sensor's view field and camera
are in its REGION's own pixel coordinates (pixel (0, 0) is the region's top-left pixel), so every single-lens
function of the library (detection, matching, calibration) runs unchanged on :func:`sensor_image`.

Poses follow ``core/geometry/transforms.py``: ``sensor_from_rig`` maps rig coordinates to the sensor's,
X_sensor = R X_rig + t; sensor 0 is the reference (R = I, t = 0), so the rig frame is sensor 0's camera frame. A
frame's pose rig_from_world gives each sensor's cam_from_world = sensor_from_rig @ rig_from_world
(:meth:`Rig.sensors_from_world`).

A :class:`RigFrame` is one exposure: one file for all sensors, or one file per sensor in sensor order.
:func:`frames_from_files` groups the files of a folder into frames; :func:`parse_rig_layout` reads the command
line's ``side-by-side | dual-fisheye | files:PATTERN``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Literal, Sequence

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.geometry.transforms import Rigid3
from core.viewfield.precalibration import ViewField

#: how the sensors of a rig share the frame files: one file, split in two halves (a stereo module); one 2:1
#: file with two circles (a back-to-back 360-degree camera); one file per sensor
RIG_LAYOUTS = ("side-by-side", "dual-fisheye", "files")
#: the layouts whose sensors share one frame file
SHARED_FILE_LAYOUTS = ("side-by-side", "dual-fisheye")
#: the placeholder of the sensor in a "files" pattern (:func:`frames_from_files`)
SENSOR_FIELD = "{sensor}"
#: the most sensors a rig may have (a multi-camera robot has a handful; the bound keeps a hostile project file's
#: pairwise region checks small)
MAX_SENSORS = 64
#: sensor 0's sensor_from_rig must be the identity to this tolerance (rotation entries, translation in metres)
IDENTITY_TOLERANCE = 1e-9

RigLayout = Literal["side-by-side", "dual-fisheye", "files"]


class RigError(InputError):
    """An invalid rig, sensor, frame or file grouping (the message names the value)."""


def _check_region(region, name: str) -> tuple[int, int, int, int]:
    try:
        values = tuple(region)
    except TypeError:
        raise RigError(f"sensor {name!r}: region must be (x0, y0, width, height) px, got {region!r}") from None
    if len(values) != 4 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
        raise RigError(f"sensor {name!r}: region must be four integers (x0, y0, width, height) px, got {region!r}")
    x0, y0, w, h = (int(v) for v in values)
    if x0 < 0 or y0 < 0 or w < 1 or h < 1:
        raise RigError(f"sensor {name!r}: region needs x0, y0 >= 0 and width, height >= 1 px, got {list(values)}")
    return x0, y0, w, h


@dataclass(frozen=True, eq=False)
class RigSensor:
    """One lens of a rig.

    Parameters
    ----------
    name : str
        Its name (unique in the rig), e.g. "left", "0".
    region : (x0, y0, width, height) int px
        Its part of the frame file (the whole file for layout "files").
    view_field : ViewField or None
        Its view-field ellipse in the region's own pixels (None: not known yet, or no boundary in view).
    sensor_from_rig : Rigid3
        X_sensor = R X_rig + t (metres, or the rig's unit when the baseline is known up to scale).
    camera : Camera or None
        Its calibration (view field in the region's pixels), when calibrated.
    """

    name: str
    region: tuple[int, int, int, int]
    view_field: ViewField | None = None
    sensor_from_rig: Rigid3 = Rigid3.identity()
    camera: Camera | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise RigError(f"a sensor name must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "region", _check_region(self.region, self.name))
        if self.view_field is not None and not isinstance(self.view_field, ViewField):
            raise RigError(f"sensor {self.name!r}: view_field must be a ViewField or None, got "
                           f"{type(self.view_field).__name__}")
        if not isinstance(self.sensor_from_rig, Rigid3):
            raise RigError(f"sensor {self.name!r}: sensor_from_rig must be a Rigid3, got "
                           f"{type(self.sensor_from_rig).__name__}")
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise RigError(f"sensor {self.name!r}: camera must be a Camera or None, got {type(self.camera).__name__}")
        _, _, w, h = self.region
        for what, vf in (("view_field", self.view_field),
                         ("camera's view field", None if self.camera is None else self.camera.view_field)):
            if vf is not None and not (-w <= vf.center[0] <= 2 * w and -h <= vf.center[1] <= 2 * h):
                raise RigError(f"sensor {self.name!r}: the {what} centre ({vf.center[0]:g}, {vf.center[1]:g}) px "
                               f"lies far outside its {w} x {h} px region (view fields are in the region's own "
                               f"pixels)")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) px of its region."""
        return self.region[2], self.region[3]


def _is_identity(pose: Rigid3) -> bool:
    return bool(np.abs(pose.R - np.eye(3)).max() <= IDENTITY_TOLERANCE
                and np.abs(pose.t).max() <= IDENTITY_TOLERANCE)


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


@dataclass(frozen=True, eq=False)
class Rig:
    """A rig: layout (:data:`RIG_LAYOUTS`) and sensors (two to :data:`MAX_SENSORS`, sensor 0 the reference).

    With a shared frame file ("side-by-side", "dual-fisheye") the sensors' regions must not overlap; with
    "files" each region starts at (0, 0) of its own file. Sensor 0's ``sensor_from_rig`` must be the identity
    (:data:`IDENTITY_TOLERANCE`). Raises :class:`RigError` naming the value at fault.
    """

    layout: RigLayout
    sensors: tuple[RigSensor, ...]

    def __post_init__(self) -> None:
        if self.layout not in RIG_LAYOUTS:
            raise RigError(f"rig layout must be one of {', '.join(RIG_LAYOUTS)}, got {self.layout!r}")
        sensors = tuple(self.sensors)
        bad = [k for k, s in enumerate(sensors) if not isinstance(s, RigSensor)]
        if bad:
            raise RigError(f"rig sensors[{bad[0]}] must be a RigSensor, got {type(sensors[bad[0]]).__name__}")
        if not 2 <= len(sensors) <= MAX_SENSORS:
            raise RigError(f"a rig has two to {MAX_SENSORS} sensors, got {len(sensors)}")
        names = [s.name for s in sensors]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise RigError(f"rig sensor names must be unique, {', '.join(map(repr, repeated))} repeats")
        if not _is_identity(sensors[0].sensor_from_rig):
            raise RigError(f"sensor 0 ({sensors[0].name!r}) is the rig's reference: its sensor_from_rig must be the "
                           f"identity, got R = {np.round(sensors[0].sensor_from_rig.R, 6).tolist()}, t = "
                           f"{np.round(sensors[0].sensor_from_rig.t, 6).tolist()}")
        if self.layout in SHARED_FILE_LAYOUTS:
            for i in range(len(sensors)):
                for j in range(i + 1, len(sensors)):
                    if _overlap(sensors[i].region, sensors[j].region):
                        raise RigError(f"the regions of sensors {sensors[i].name!r} {list(sensors[i].region)} and "
                                       f"{sensors[j].name!r} {list(sensors[j].region)} overlap in the shared frame")
        else:
            offset = [s for s in sensors if s.region[:2] != (0, 0)]
            if offset:
                raise RigError(f"with one file per sensor a region is its whole file, from (0, 0); sensor "
                               f"{offset[0].name!r} has region {list(offset[0].region)}")
        object.__setattr__(self, "sensors", sensors)

    @property
    def files_per_frame(self) -> int:
        """1 for a shared frame file, else one per sensor."""
        return 1 if self.layout in SHARED_FILE_LAYOUTS else len(self.sensors)

    def sensor_index(self, name: str) -> int:
        """The index of the sensor called ``name``; RigError naming the sensors otherwise."""
        for k, s in enumerate(self.sensors):
            if s.name == name:
                return k
        raise RigError(f"the rig has no sensor {name!r}; its sensors are {', '.join(s.name for s in self.sensors)}")

    def with_sensor(self, index: int, sensor: RigSensor) -> "Rig":
        """The same rig with sensor ``index`` replaced."""
        if not 0 <= index < len(self.sensors):
            raise RigError(f"sensor index {index} is not in the rig's {len(self.sensors)} sensors")
        sensors = list(self.sensors)
        sensors[index] = sensor
        return Rig(self.layout, tuple(sensors))

    def sensors_from_world(self, rig_from_world: Rigid3) -> list[Rigid3]:
        """cam_from_world of each sensor for a frame whose rig pose is ``rig_from_world``:
        sensor_from_rig @ rig_from_world."""
        return [s.sensor_from_rig @ rig_from_world for s in self.sensors]

    def check_frame_size(self, size: tuple[int, int], sensor: int | None = None) -> None:
        """RigError unless a frame file of ``size`` (W, H) px holds the regions (of ``sensor`` only, for
        one file per sensor)."""
        chosen = self.sensors if sensor is None else (self.sensors[sensor],)
        for s in chosen:
            x0, y0, w, h = s.region
            if x0 + w > size[0] or y0 + h > size[1]:
                raise RigError(f"sensor {s.name!r}: region {list(s.region)} does not fit in a frame file of "
                               f"{size[0]} x {size[1]} px")


@dataclass(frozen=True)
class RigFrame:
    """One exposure of a rig: ``files`` (one shared by all sensors, or one per sensor in sensor order), paths as
    the project records them (relative posix) or as given."""

    files: tuple[str, ...]

    def __post_init__(self) -> None:
        files = (self.files,) if isinstance(self.files, str) else tuple(self.files)
        if not files or not all(isinstance(f, str) and f for f in files):
            raise RigError(f"a rig frame needs one or more non-empty file paths, got {self.files!r}")
        if len(set(files)) != len(files):
            raise RigError(f"a rig frame names a file twice: {list(files)}")
        object.__setattr__(self, "files", files)

    def file_of(self, sensor: int) -> str:
        """The file sensor ``sensor`` sees (the shared one for a one-file frame)."""
        if len(self.files) == 1:
            return self.files[0]
        if not 0 <= sensor < len(self.files):
            raise RigError(f"sensor {sensor} has no file in the frame {list(self.files)}")
        return self.files[sensor]


def check_frames(rig: Rig, frames: Sequence[RigFrame]) -> None:
    """RigError unless every frame has :attr:`Rig.files_per_frame` files and no file is in two frames."""
    seen: dict[str, int] = {}
    for k, frame in enumerate(frames):
        if not isinstance(frame, RigFrame):
            raise RigError(f"frame {k} must be a RigFrame, got {type(frame).__name__}")
        if len(frame.files) != rig.files_per_frame:
            raise RigError(f"frame {k} has {len(frame.files)} files; a {rig.layout} rig of {len(rig.sensors)} "
                           f"sensors has {rig.files_per_frame} per frame")
        for f in frame.files:
            if f in seen:
                raise RigError(f"file {f} is in frames {seen[f]} and {k}")
            seen[f] = k


def sensor_image(frame_image: np.ndarray, sensor: RigSensor) -> np.ndarray:
    """The sensor's region of a frame file's image (H, W[, C]): a view (no copy), (height, width[, C]).
    RigError when the region does not fit in the image."""
    image = np.asarray(frame_image)
    if image.ndim not in (2, 3):
        raise RigError(f"a frame image must be (H, W) or (H, W, C), got shape {image.shape}")
    x0, y0, w, h = sensor.region
    if x0 + w > image.shape[1] or y0 + h > image.shape[0]:
        raise RigError(f"sensor {sensor.name!r}: region {list(sensor.region)} does not fit in the frame image of "
                       f"{image.shape[1]} x {image.shape[0]} px")
    return image[y0:y0 + h, x0:x0 + w]


def sensor_images(rig: Rig, frame_images) -> list[list[np.ndarray]]:
    """The images of every sensor in every frame, indexed [sensor][frame] (views, no copies).

    ``frame_images``: per frame, its one shared image (H, W[, C]) for a shared-file layout, or the sequence of
    its images in sensor order for "files"."""
    out: list[list[np.ndarray]] = [[] for _ in rig.sensors]
    for k, frame in enumerate(frame_images):
        if rig.layout in SHARED_FILE_LAYOUTS:
            per_sensor = [frame] * len(rig.sensors)
        else:
            per_sensor = list(frame) if not isinstance(frame, np.ndarray) else [frame]
            if len(per_sensor) != len(rig.sensors):
                raise RigError(f"frame {k} holds {len(per_sensor)} images; the rig's {len(rig.sensors)} sensors "
                               f"each need their own file")
        for s, (sensor, image) in enumerate(zip(rig.sensors, per_sensor)):
            out[s].append(sensor_image(image, sensor))
    return out


def parse_rig_layout(text: str) -> tuple[str, str | None]:
    """``"side-by-side"``, ``"dual-fisheye"`` or ``"files:PATTERN"`` (the command line's ``--rig``) ->
    (layout, pattern or None). RigError naming the text otherwise."""
    if not isinstance(text, str):
        raise RigError(f"a rig layout must be a string, got {text!r}")
    if text in SHARED_FILE_LAYOUTS:
        return text, None
    if text.startswith("files:") and len(text) > len("files:"):
        return "files", text[len("files:"):]
    raise RigError(f"a rig layout is side-by-side, dual-fisheye or files:PATTERN (PATTERN holding {SENSOR_FIELD}), "
                   f"got {text!r}")


def _natural_key(text: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def _pattern_regex(pattern: str) -> re.Pattern:
    """The regular expression of a "files" pattern: ``{sensor}`` -> the named group ``sensor`` (no "/"), ``*`` ->
    any characters but "/", ``?`` -> one of them; every other character literal."""
    if pattern.count(SENSOR_FIELD) != 1:
        raise RigError(f"a files pattern holds {SENSOR_FIELD} exactly once, got {pattern!r}")
    parts = []
    for piece in re.split(r"(\{sensor\}|\*|\?)", pattern):
        if piece == SENSOR_FIELD:
            parts.append(r"(?P<sensor>[^/]+?)")
        elif piece == "*":
            parts.append(r"([^/]*)")
        elif piece == "?":
            parts.append(r"([^/])")
        else:
            parts.append(re.escape(piece))
    return re.compile("".join(parts))


def frames_from_files(paths, layout: str, pattern: str | None = None) -> tuple[tuple[RigFrame, ...], tuple[str, ...]]:
    """Group image files into the frames of a rig.

    Parameters
    ----------
    paths : sequence of str or Path
        The image files (posix paths, e.g. relative to the project folder), in frame order for a shared file.
    layout : str
        "side-by-side" or "dual-fisheye" (each file is one frame), "files" with ``pattern``, or "files:PATTERN".
    pattern : str, optional
        For "files": a glob-like pattern holding ``{sensor}`` once, matched against the END of each path (so
        ``{sensor}/*.png`` matches ``images/left/0001.png``): ``{sensor}`` is the sensor's name, ``*`` any
        characters but "/", ``?`` one of them. Files whose ``*`` and ``?`` parts are equal are one frame.
        E.g. ``cam{sensor}_*.jpg`` groups cam0_0001.jpg and cam1_0001.jpg.

    Returns
    -------
    frames : tuple of RigFrame
        In natural order of their frame parts (``2`` before ``10``); a frame's files in sensor order.
    sensor_names : tuple of str
        The sensors in natural order of their names (() for a shared file: the sensors come from its regions).

    Raises
    ------
    RigError
        A file the pattern does not match, fewer than two sensors, sensors with unequal numbers of files, a
        frame without a file of some sensor (each named with the counts).
    """
    paths = [PurePosixPath(str(p)).as_posix() for p in paths]
    if layout.startswith("files:"):
        layout, pattern = parse_rig_layout(layout)
    if layout in SHARED_FILE_LAYOUTS:
        if pattern is not None:
            raise RigError(f"a pattern groups files only for the files layout, not {layout}")
        if not paths:
            raise RigError("a rig needs at least one frame file")
        return tuple(RigFrame((p,)) for p in paths), ()
    if layout != "files":
        raise RigError(f"rig layout must be one of {', '.join(RIG_LAYOUTS)}, got {layout!r}")
    if pattern is None:
        raise RigError(f"the files layout needs a pattern holding {SENSOR_FIELD}, e.g. files:cam{SENSOR_FIELD}_*.png")
    regex = _pattern_regex(pattern)
    by_sensor: dict[str, dict[tuple, str]] = {}
    for p in paths:
        found = [m for m in (regex.fullmatch(p[k:]) for k in range(len(p)) if k == 0 or p[k - 1] == "/") if m]
        if not found:
            raise RigError(f"file {p} does not match the rig pattern {pattern!r}")
        m = found[0]
        key = tuple(g for i, g in enumerate(m.groups(), start=1) if i != regex.groupindex["sensor"])
        files = by_sensor.setdefault(m.group("sensor"), {})
        if key in files:
            raise RigError(f"files {files[key]} and {p} are both sensor {m.group('sensor')!r} of one frame")
        files[key] = p
    names = tuple(sorted(by_sensor, key=_natural_key))
    if len(names) < 2:
        raise RigError(f"the pattern {pattern!r} found {len(names)} sensor"
                       f"{'' if len(names) == 1 else 's'} ({', '.join(names) or 'none'}) in {len(paths)} files; "
                       f"a rig has two or more")
    counts = {n: len(by_sensor[n]) for n in names}
    if len(set(counts.values())) > 1:
        most = max(names, key=lambda n: counts[n])
        alone = next((f, [n for n in names if key not in by_sensor[n]]) for key, f in sorted(by_sensor[most].items())
                     if any(key not in by_sensor[n] for n in names))
        raise RigError("the sensors have unequal numbers of files: "
                       + ", ".join(f"{n}: {c}" for n, c in counts.items())
                       + f" ({alone[0]} has no file of sensor {', '.join(alone[1])})")
    keys = sorted(by_sensor[names[0]], key=lambda k: _natural_key("/".join(k)))
    frames = []
    for key in keys:
        missing = [n for n in names if key not in by_sensor[n]]
        if missing:
            raise RigError(f"frame {'/'.join(key) or '(no wildcard)'} ({by_sensor[names[0]][key]}) has no file of "
                           f"sensor{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
        frames.append(RigFrame(tuple(by_sensor[n][key] for n in names)))
    return tuple(frames), names

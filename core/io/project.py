"""Project folders: ``project.json`` (format_version 7, relative image paths) plus ``arrays.npz``.

Version 2 adds the walkthrough's step results (``walkthrough``: one object per step, its arrays -- inlier flags,
residuals, theta(r) -- in the side file as ``step<k>_<name>``); a version-1 project migrates to none. Version 3
adds to each step its image pair, the track ids of its matches (``step<k>_track_ids``) and whether it added them
as tracks (``added_tracks``: found in the images), and to the walkthrough the step whose inlier flags the project
holds (``inlier_step``); a version-2 project migrates to steps without track ids, its matching step marked as
having matched the images when the guided step ran (only then was it known), and no inlier step. Version 4 adds
to a view field its optional inner ellipse (``"inner"``: centre, semi-axes, angle, as the view field's own,
``core.viewfield.precalibration.ViewField.inner``); a version-3 project migrates to view fields without one.
Version 5 adds the noncentral rig compared with the calibration and which of the two the project uses
(``"noncentral"``: :meth:`core.scene.project.NoncentralCalibration.to_dict`, or null); a version-4 project
migrates to none (its calibration is the central one it used). Version 6 adds the camera rig whose frames the
images are (``"rig"``: ``{"layout", "sensors": [{"name", "region": [x0, y0, width, height], "view_field",
"sensor_from_rig": {"R": 3 x 3, "t": [3]}, "camera"}], "frames": [[file, ...], ...]}``, or null;
``core/scene/rig.py``; view fields and cameras in each sensor region's own pixels, frame files among the images'
paths); a version-5 project migrates to none (one lens). Version 7 adds which line tracks the line stage made
(``"automatic_line_tracks"``: their ids, :attr:`core.scene.project.Project.automatic_line_tracks`, which its next
run replaces); a version-6 project migrates to none, so its line tracks count as the user's (those repeating the
next run's automatic ones to 1e-6 px excepted, as a version-6 OmniSfM recognised its own).

Load = parse -> migrate by version (:data:`MIGRATIONS`) -> validate every field -> build the
dataclasses. Every problem raises :class:`ProjectError` naming the file and the field, e.g.
``project.json: images[2].view_field.semi_axes: must be two positive numbers, got [-3, 4]``.
Save writes ``arrays.npz`` then ``project.json``, each atomically, so a crash or a full disk leaves the
previous project loadable (and no temporary or half file). The side file holds only plain numeric arrays
(loaded with allow_pickle=False).

Path trust: project.json is data only. Every path in it (images, side file) must be relative, posix,
without ``..`` and must resolve inside the project folder (also through symbolic links); anything else is
refused on load and on save. Files the user chooses from elsewhere are copied in (:func:`import_images`,
:func:`relocate_images`), never referenced where they are.
"""

from __future__ import annotations

import json
import math
import os
import re
import zipfile
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path, PurePosixPath
from typing import Callable

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import InputError
from core.geometry.transforms import Rigid3
from core.io.atomic import atomic_copy, atomic_write, atomic_write_json, os_reason
from core.io.images import image_file_size
from core.io.limits import MAX_ARRAYS_BYTES, MAX_IMAGES, MAX_JSON_BYTES, check_image_pixels, check_view_field_in_image
from core.scene.rig import MAX_SENSORS, RIG_LAYOUTS, Rig, RigError, RigFrame, RigSensor
from core.scene.project import (CAMERA_TYPES, MODELS_USED, ImageInfo, NoncentralCalibration, Project, ProjectError,
                                Reconstruction, StepRecord, StepResult)
from core.scene.tracks import LineTracks, Tracks
from core.viewfield.precalibration import ViewField, ViewFieldError

FORMAT_VERSION = 7
PROJECT_FILE = "project.json"
ARRAYS_FILE = "arrays.npz"
#: Saves alternate between these side-file names, so that the old project.json always names a
#: complete old side file until the new project.json replaces it.
ARRAYS_FILES = (ARRAYS_FILE, "arrays_b.npz")
IMAGES_DIR = "images"

def _from_version_1(doc: dict) -> dict:
    """Version 1 -> 2: no walkthrough step results yet."""
    return {**doc, "walkthrough": {"camera": "", "steps": []}}


def _from_version_2(doc: dict) -> dict:
    """Version 2 -> 3: steps without pair and track ids; the matching step added its matches when the guided
    step (which follows automatic matching only) ran; no step named for the inlier flags."""
    walk = doc.get("walkthrough")
    if not isinstance(walk, dict) or not isinstance(walk.get("steps", []), list):
        return doc                           # refused with its field named by the validation
    steps = walk.get("steps", [])
    guided = any(isinstance(sd, dict) and sd.get("key") == "guided" for sd in steps)
    steps = [dict(sd, added_tracks=guided) if isinstance(sd, dict) and sd.get("key") == "matching" else sd
             for sd in steps]
    return {**doc, "walkthrough": {**walk, "steps": steps, "inlier_step": ""}}


def _from_version_3(doc: dict) -> dict:
    """Version 3 -> 4: view fields without an inner ellipse (a version-3 file holds an ``"inner"`` key
    nowhere, and one found is refused: it was never written by a version-3 OmniSfM)."""
    for k, im in enumerate(doc.get("images", []) if isinstance(doc.get("images"), list) else []):
        vf = im.get("view_field") if isinstance(im, dict) else None
        if isinstance(vf, dict) and "inner" in vf:
            _fail(PROJECT_FILE, f"images[{k}].view_field.inner", "is not part of format_version 3")
    return doc


def _from_version_4(doc: dict) -> dict:
    """Version 4 -> 5: no noncentral rig compared (a version-4 project used its central calibration; a
    ``"noncentral"`` rig found is refused: no version-4 OmniSfM wrote one)."""
    if doc.get("noncentral") is not None:
        _fail(PROJECT_FILE, "noncentral", "is not part of format_version 4")
    return {**doc, "noncentral": None}


def _from_version_5(doc: dict) -> dict:
    """Version 5 -> 6: no camera rig (every image is an exposure of one lens; a ``"rig"`` found is refused: no
    version-5 OmniSfM wrote one)."""
    if doc.get("rig") is not None:
        _fail(PROJECT_FILE, "rig", "is not part of format_version 5")
    return {**doc, "rig": None}


def _from_version_6(doc: dict) -> dict:
    """Version 6 -> 7: no line track known to be automatic (a version-6 project's line tracks are the user's; a
    track named in ``"automatic_line_tracks"`` is refused: no version-6 OmniSfM wrote one)."""
    if doc.get("automatic_line_tracks"):
        _fail(PROJECT_FILE, "automatic_line_tracks", "is not part of format_version 6")
    return {**doc, "automatic_line_tracks": []}


#: ``MIGRATIONS[v]`` turns a parsed project.json of version v into version v + 1.
MIGRATIONS: dict[int, Callable[[dict], dict]] = {1: _from_version_1, 2: _from_version_2, 3: _from_version_3,
                                                 4: _from_version_4, 5: _from_version_5, 6: _from_version_6}


# ---- validation helpers ------------------------------------------------------------------------
def _fail(where: str, what: str, msg: str):
    raise ProjectError(f"{where}: {what}: {msg}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite_number(v) -> bool:
    if not _is_number(v):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer too large for a float
        return False


def _short(v, limit: int = 60) -> str:
    text = json.dumps(v) if _json_safe(v) else repr(v)
    return text if len(text) <= limit else text[:limit] + "..."


def _json_safe(v) -> bool:
    try:
        json.dumps(v, allow_nan=False)
        return True
    except (TypeError, ValueError, OverflowError):
        return False


def _expect(doc: dict, key: str, where: str, prefix: str = ""):
    if key not in doc:
        _fail(where, prefix + key, "is missing")
    return doc[key]


def _expect_one_of(doc: dict, key: str, where: str, prefix: str, allowed):
    """``doc[key]``, which must be one of ``allowed`` (the field named ``prefix + key``)."""
    value = _expect(doc, key, where, prefix)
    if value not in allowed:
        _fail(where, prefix + key, f"must be one of {', '.join(allowed)}, got {_short(value)}")
    return value


def _relative_path(folder: Path, value, where: str, what: str) -> Path:
    """A posix path relative to ``folder`` that stays inside it; returns the absolute path."""
    if not isinstance(value, str) or not value:
        _fail(where, what, f"must be a non-empty relative path, got {_short(value)}")
    if "\\" in value or "\0" in value:
        _fail(where, what, f"must be a posix path without backslashes, got {_short(value)}")
    pure = PurePosixPath(value)
    if pure.is_absolute() or (len(value) > 1 and value[1] == ":"):
        _fail(where, what, f"must be relative to the project folder, got {_short(value)}")
    if ".." in pure.parts:
        _fail(where, what, f"must stay inside the project folder, got {_short(value)}")
    try:
        root = folder.resolve()
        target = (root / pure).resolve()
    except RuntimeError:  # Python 3.11 reports a symbolic-link loop this way
        _fail(where, what, f"is a symbolic link loop: {_short(value)}")
    except OSError as exc:  # e.g. a name too long
        _fail(where, what, f"{os_reason(exc)}: {_short(value)}")
    if not target.is_relative_to(root):
        _fail(where, what, f"resolves outside the project folder: {_short(value)}")
    return target


def _view_field(d, where: str, what: str, inner_allowed: bool = True) -> ViewField | None:
    """The ``view_field`` object (null: None) with its optional ``inner`` ellipse, checked field by field."""
    if d is None:
        return None
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object or null, got {_short(d)}")
    center = _expect(d, "center", where, what + ".")
    if not (isinstance(center, list) and len(center) == 2 and all(map(_finite_number, center))):
        _fail(where, what + ".center", f"must be two finite numbers, got {_short(center)}")
    axes = _expect(d, "semi_axes", where, what + ".")
    if not (isinstance(axes, list) and len(axes) == 2 and all(map(_finite_number, axes))
            and all(v > 0 for v in axes)):
        _fail(where, what + ".semi_axes", f"must be two positive numbers, got {_short(axes)}")
    angle = d.get("angle_deg", 0.0)
    if not _finite_number(angle):
        _fail(where, what + ".angle_deg", f"must be a finite number, got {_short(angle)}")
    inner = d.get("inner")
    if inner is not None and not inner_allowed:
        _fail(where, what + ".inner", "an inner ellipse cannot hold an inner ellipse of its own")
    inner = _view_field(inner, where, what + ".inner", inner_allowed=False)
    try:
        return ViewField(tuple(center), tuple(axes), float(angle), inner)
    except ViewFieldError as exc:  # e.g. overflow to infinity inside the normalisation, an inner one outside
        _fail(where, what, str(exc))


def _image(folder: Path, d, where: str, what: str, allow_missing: bool = False) -> ImageInfo:
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object, got {_short(d)}")
    path = _expect(d, "path", where, what + ".")
    target = _relative_path(folder, path, where, what + ".path")
    if not target.is_file() and not (allow_missing and not target.exists()):
        _fail(where, what + ".path", f"image file not found: {path}")
    size = _expect(d, "size", where, what + ".")
    if not (isinstance(size, list) and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 1_000_000
                    for v in size)):
        _fail(where, what + ".size", f"must be two positive integers [W, H], got {_short(size)}")
    try:
        check_image_pixels(size[0], size[1], f"{where}: {what}.size")
        actual = image_file_size(target) if target.is_file() else None
    except InputError as exc:
        raise ProjectError(str(exc)) from None
    if actual is not None and tuple(actual) != tuple(size):
        _fail(where, what + ".size", f"{_short(size)} is not the size of the image {path} "
              f"({actual[0]} x {actual[1]} px)")
    vf = _view_field(d.get("view_field"), where, what + ".view_field")
    if vf is not None:
        try:
            check_view_field_in_image(vf.center, vf.semi_axes, tuple(size), f"{where}: {what}.view_field")
        except InputError as exc:
            raise ProjectError(str(exc)) from None
    return ImageInfo(str(PurePosixPath(path)), (size[0], size[1]), vf)


def _calibration(d, where: str, what: str = "calibration") -> Camera | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object or null, got {_short(d)}")
    from core.cameras.registry import camera_from_dict

    try:
        return camera_from_dict(d)
    except (CameraModelError, ViewFieldError, TypeError, ValueError, ArithmeticError) as exc:
        _fail(where, what, str(exc) or type(exc).__name__)


def _number_map(d, where: str, what: str, keys, integer: bool = False) -> dict:
    """{name: finite number} with names among ``keys``."""
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object, got {_short(d)}")
    for k, v in d.items():
        if k not in keys:
            _fail(where, f"{what}.{k}", f"is not one of {', '.join(keys)}")
        if not _finite_number(v) or (integer and not isinstance(v, int)):
            _fail(where, f"{what}.{k}", f"must be a finite {'integer' if integer else 'number'}, got {_short(v)}")
    return {k: int(v) if integer else float(v) for k, v in d.items()}


def _noncentral(d, where: str, n_images: int) -> NoncentralCalibration | None:
    """The ``"noncentral"`` object (:meth:`core.scene.project.NoncentralCalibration.to_dict`) or null."""
    if d is None:
        return None
    w = "noncentral"
    if not isinstance(d, dict):
        _fail(where, w, f"must be an object or null, got {_short(d)}")
    from core.cameras.noncentral.model import NoncentralCatadioptric, NoncentralModelError

    kept = _expect_one_of(d, "kept", where, w + ".", MODELS_USED)
    m = _expect(d, "model", where, w + ".")
    if not isinstance(m, dict) or not isinstance(m.get("mirror"), str) or not isinstance(m.get("lens"), str) \
            or not (_finite_number(m.get("rim_radius")) and m["rim_radius"] > 0):
        _fail(where, f"{w}.model", f"must be {{\"mirror\", \"lens\", \"rim_radius\" > 0}}, got {_short(m)}")
    try:
        model = NoncentralCatadioptric(m["mirror"], m["lens"], float(m["rim_radius"]))
    except NoncentralModelError as exc:
        _fail(where, f"{w}.model", str(exc))
    names = model.param_names
    params = _number_map(_expect(d, "params", where, w + "."), where, f"{w}.params", names)
    if set(params) != set(names):
        _fail(where, f"{w}.params", f"must name every parameter {', '.join(names)}, got {', '.join(params)}")
    std = _number_map(d.get("std", {}), where, f"{w}.std", names)
    held_doc = d.get("held", {})
    if not isinstance(held_doc, dict):
        _fail(where, f"{w}.held", f"must be an object, got {_short(held_doc)}")
    held = {}
    for n, h in held_doc.items():
        v = _number_map(h, where, f"{w}.held.{n}", ("prior", "free_std"))
        if n not in names or set(v) != {"prior", "free_std"}:
            _fail(where, f"{w}.held.{n}", f"must be a parameter of the rig with a prior and a free_std, got {_short(h)}")
        held[n] = (v["prior"], v["free_std"])
    n_matches = d.get("n_matches", 0)
    if not isinstance(n_matches, int) or isinstance(n_matches, bool) or n_matches < 0:
        _fail(where, f"{w}.n_matches", f"must be an integer >= 0, got {_short(n_matches)}")
    reason = d.get("reason", "")
    if not isinstance(reason, str):
        _fail(where, f"{w}.reason", f"must be a string, got {_short(reason)}")
    pair = _step_pair(d.get("pair"), where, f"{w}.pair", n_images)
    try:
        return NoncentralCalibration(
            kept=kept, model=model, params=np.array([params[n] for n in names]), std=std, held=held,
            bic=_number_map(d.get("bic", {}), where, f"{w}.bic", MODELS_USED),
            rms_px=_number_map(d.get("rms_px", {}), where, f"{w}.rms_px", MODELS_USED),
            k=_number_map(d.get("k", {}), where, f"{w}.k", MODELS_USED, integer=True), n_matches=n_matches,
            reason=reason, pair=pair)
    except InputError as exc:
        _fail(where, w, str(exc))


def _rigid3(d, where: str, what: str) -> Rigid3:
    """``{"R": 3 x 3 rotation, "t": [3]}`` -> Rigid3."""
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object {{\"R\": 3 x 3, \"t\": [3]}}, got {_short(d)}")
    R, t = _expect(d, "R", where, what + "."), _expect(d, "t", where, what + ".")
    if not (isinstance(R, list) and len(R) == 3 and all(isinstance(row, list) and len(row) == 3
                                                        and all(map(_finite_number, row)) for row in R)):
        _fail(where, what + ".R", f"must be 3 x 3 finite numbers, got {_short(R)}")
    if not (isinstance(t, list) and len(t) == 3 and all(map(_finite_number, t))):
        _fail(where, what + ".t", f"must be three finite numbers, got {_short(t)}")
    try:
        return Rigid3(np.array(R, float), np.array(t, float))
    except InputError as exc:
        _fail(where, what + ".R", str(exc))


def _rigid3_json(pose: Rigid3) -> dict:
    return {"R": pose.R.tolist(), "t": pose.t.tolist()}


def _rig(d, where: str) -> tuple[Rig | None, tuple[RigFrame, ...]]:
    """The ``"rig"`` object (module docstring) or null -> (Rig, its frames); the frames' files are checked against
    the images by :class:`core.scene.project.Project`."""
    if d is None:
        return None, ()
    w = "rig"
    if not isinstance(d, dict):
        _fail(where, w, f"must be an object or null, got {_short(d)}")
    layout = _expect_one_of(d, "layout", where, w + ".", RIG_LAYOUTS)
    sensors_doc = _expect(d, "sensors", where, w + ".")
    if not isinstance(sensors_doc, list) or not 2 <= len(sensors_doc) <= MAX_SENSORS:
        _fail(where, f"{w}.sensors", f"must be a list of two to {MAX_SENSORS} sensors, got {_short(sensors_doc)}")
    sensors = []
    for k, sd in enumerate(sensors_doc):
        what = f"{w}.sensors[{k}]"
        if not isinstance(sd, dict):
            _fail(where, what, f"must be an object, got {_short(sd)}")
        name = _expect(sd, "name", where, what + ".")
        if not isinstance(name, str) or not name.strip():
            _fail(where, what + ".name", f"must be a non-empty string, got {_short(name)}")
        region = _expect(sd, "region", where, what + ".")
        if not (isinstance(region, list) and len(region) == 4
                and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 1_000_000 for v in region)
                and region[2] > 0 and region[3] > 0):
            _fail(where, what + ".region", f"must be four integers [x0, y0, width > 0, height > 0] px, got "
                  f"{_short(region)}")
        vf = _view_field(sd.get("view_field"), where, what + ".view_field")
        camera = _calibration(sd.get("camera"), where, what + ".camera")
        pose = _rigid3(_expect(sd, "sensor_from_rig", where, what + "."), where, what + ".sensor_from_rig")
        try:
            sensors.append(RigSensor(name, tuple(region), vf, pose, camera))
        except RigError as exc:
            _fail(where, what, str(exc))
    frames_doc = d.get("frames", [])
    if not isinstance(frames_doc, list) or len(frames_doc) > MAX_IMAGES:
        _fail(where, f"{w}.frames", f"must be a list of at most {MAX_IMAGES} frames, got {_short(frames_doc)}")
    frames = []
    for k, fd in enumerate(frames_doc):
        if not (isinstance(fd, list) and fd and all(isinstance(f, str) and f for f in fd)):
            _fail(where, f"{w}.frames[{k}]", f"must be a list of image paths, got {_short(fd)}")
        try:
            frames.append(RigFrame(tuple(str(PurePosixPath(f)) for f in fd)))
        except RigError as exc:
            _fail(where, f"{w}.frames[{k}]", str(exc))
    try:
        return Rig(layout, tuple(sensors)), tuple(frames)
    except RigError as exc:
        _fail(where, w, str(exc))


def _rig_json(project: Project) -> dict | None:
    rig = project.rig
    if rig is None:
        return None
    return {"layout": rig.layout,
            "sensors": [{"name": s.name, "region": [int(v) for v in s.region],
                         "view_field": None if s.view_field is None else s.view_field.to_dict(),
                         "sensor_from_rig": _rigid3_json(s.sensor_from_rig),
                         "camera": None if s.camera is None else s.camera.to_dict()} for s in rig.sensors],
            "frames": [list(f.files) for f in project.rig_frames]}


def _step(d, where: str, what: str) -> StepRecord:
    if not isinstance(d, dict):
        _fail(where, what, f"must be an object, got {_short(d)}")
    values = {}
    for key in ("name", "model", "message", "time"):
        v = d.get(key, "") if key in ("message", "time") else _expect(d, key, where, what + ".")
        if not isinstance(v, str):
            _fail(where, f"{what}.{key}", f"must be a string, got {_short(v)}")
        values[key] = v
    if values["time"]:
        try:
            datetime.fromisoformat(values["time"])
        except ValueError:
            _fail(where, f"{what}.time", f"must be an ISO-8601 time, got {_short(values['time'])}")
    inliers = _expect(d, "inliers", where, what + ".")
    if not (isinstance(inliers, int) and not isinstance(inliers, bool) and inliers >= 0):
        _fail(where, f"{what}.inliers", f"must be a non-negative integer, got {_short(inliers)}")
    seconds = _expect(d, "seconds", where, what + ".")
    if not (_finite_number(seconds) and seconds >= 0):
        _fail(where, f"{what}.seconds", f"must be a non-negative number, got {_short(seconds)}")
    params = d.get("params", {})
    if not isinstance(params, dict):
        _fail(where, f"{what}.params", f"must be an object of numbers, got {_short(params)}")
    for k, v in params.items():
        if not _finite_number(v):
            _fail(where, f"{what}.params.{k}", f"must be a finite number, got {_short(v)}")
    return StepRecord(values["name"], values["model"], inliers, float(seconds), values["message"],
                      values["time"], {k: float(v) for k, v in params.items()})


_STEP_ARRAY_KINDS = {"inlier_mask": ((None,), "bool"), "residuals_px": ((None,), "real_or_nan"),
                     "theta_of_r": ((None, 2), "real_or_nan"), "track_ids": ((None,), "int")}
_STEP_ARRAY = re.compile(r"^step(\d+)_(inlier_mask|residuals_px|theta_of_r|track_ids)$")


def _step_pair(v, where: str, what: str, n_images: int) -> tuple[int, int] | None:
    if v is None:
        return None
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(k, int) and not isinstance(k, bool)
                                                        and 0 <= k < n_images for k in v) and v[0] != v[1]):
        _fail(where, what, f"must be null or two different image indices in [0, {n_images}), got {_short(v)}")
    return int(v[0]), int(v[1])


def _step_results(d, where: str, arrays: dict, arrays_name: str,
                  n_images: int) -> tuple[str, str, tuple[StepResult, ...]]:
    """The walkthrough's camera, inlier step and step results of project.json (version 3) with their arrays."""
    if not isinstance(d, dict):
        _fail(where, "walkthrough", f"must be an object, got {_short(d)}")
    camera = d.get("camera", "")
    if not isinstance(camera, str):
        _fail(where, "walkthrough.camera", f"must be a string, got {_short(camera)}")
    steps = d.get("steps", [])
    if not isinstance(steps, list):
        _fail(where, "walkthrough.steps", f"must be a list, got {_short(steps)}")
    inlier_step = d.get("inlier_step", "")
    if not isinstance(inlier_step, str):
        _fail(where, "walkthrough.inlier_step", f"must be a string, got {_short(inlier_step)}")
    out = []
    for k, sd in enumerate(steps):
        what = f"walkthrough.steps[{k}]"
        if not isinstance(sd, dict):
            _fail(where, what, f"must be an object, got {_short(sd)}")
        for key in ("key", "title", "status", "message", "model", "verdict"):
            if not isinstance(sd.get(key, ""), str):
                _fail(where, f"{what}.{key}", f"must be a string, got {_short(sd.get(key))}")
        for key in ("params", "std", "options", "numbers"):
            if not isinstance(sd.get(key, {}), dict):
                _fail(where, f"{what}.{key}", f"must be an object, got {_short(sd.get(key))}")
        for key in ("params", "std"):
            for name, v in sd.get(key, {}).items():
                if not _finite_number(v):
                    _fail(where, f"{what}.{key}.{name}", f"must be a finite number, got {_short(v)}")
        for key in ("threshold_px", "fov_deg"):
            v = sd.get(key)
            if v is not None and not _finite_number(v):
                _fail(where, f"{what}.{key}", f"must be null or a finite number, got {_short(v)}")
        seconds = sd.get("seconds", 0.0)
        if not (_finite_number(seconds) and seconds >= 0):
            _fail(where, f"{what}.seconds", f"must be a non-negative number, got {_short(seconds)}")
        warnings = sd.get("warnings", [])
        if not (isinstance(warnings, list) and all(isinstance(w, str) for w in warnings)):
            _fail(where, f"{what}.warnings", f"must be a list of strings, got {_short(warnings)}")
        if sd.get("verdict", "") not in ("", "good", "doubtful", "failed"):
            _fail(where, f"{what}.verdict", f"must be good, doubtful, failed or empty, got {_short(sd.get('verdict'))}")
        reasons = sd.get("verdict_reasons", [])
        if not (isinstance(reasons, list) and all(isinstance(w, str) for w in reasons)):
            _fail(where, f"{what}.verdict_reasons", f"must be a list of strings, got {_short(reasons)}")
        levels = sd.get("verdict_levels", [])   # (absent before session 13: every reason at the verdict's)
        if not (isinstance(levels, list) and (not levels or len(levels) == len(reasons))
                and all(v in ("good", "doubtful", "failed") for v in levels)):
            _fail(where, f"{what}.verdict_levels", f"must be good, doubtful or failed for each of the "
                  f"{len(reasons)} verdict_reasons, got {_short(levels)}")
        for key in ("stale", "added_tracks"):
            if not isinstance(sd.get(key, False), bool):
                _fail(where, f"{what}.{key}", f"must be true or false, got {_short(sd.get(key))}")
        pair = _step_pair(sd.get("pair"), where, f"{what}.pair", n_images)
        arr = {}
        for name, (shape, kind) in _STEP_ARRAY_KINDS.items():
            a = arrays.get(f"step{k}_{name}")
            if a is None:
                continue
            if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
                _fail(arrays_name, f"step{k}_{name}", f"must have shape {shape}, got {a.shape}")
            if kind == "bool" and a.dtype != np.bool_:
                _fail(arrays_name, f"step{k}_{name}", f"must be boolean, got dtype {a.dtype}")
            if kind == "int":
                if not (np.issubdtype(a.dtype, np.integer) and a.dtype != np.uint64):
                    _fail(arrays_name, f"step{k}_{name}", f"must be integers, got dtype {a.dtype}")
                if np.any(a < 0):
                    _fail(arrays_name, f"step{k}_{name}", f"must be track ids >= 0, got {int(a.min())}")
                a = a.astype(np.int64)
            elif kind != "bool":
                if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                    _fail(arrays_name, f"step{k}_{name}", f"must be real numbers, got dtype {a.dtype}")
                a = a.astype(np.float64)
            arr[name] = a
        ids = arr.get("track_ids")
        for name in ("inlier_mask", "residuals_px"):
            if ids is not None and name in arr and len(arr[name]) != len(ids):
                _fail(arrays_name, f"step{k}_track_ids", f"must have the {len(arr[name])} rows of step{k}_{name}, "
                      f"got {len(ids)}")
        out.append(StepResult(
            key=sd.get("key", ""), title=sd.get("title", ""), status=sd.get("status", "done"),
            message=sd.get("message", ""), options=dict(sd.get("options", {})), model=sd.get("model", ""),
            params={n: float(v) for n, v in sd.get("params", {}).items()},
            std={n: float(v) for n, v in sd.get("std", {}).items()},
            threshold_px=None if sd.get("threshold_px") is None else float(sd["threshold_px"]),
            fov_deg=None if sd.get("fov_deg") is None else float(sd["fov_deg"]), warnings=tuple(warnings),
            seconds=float(seconds), stale=bool(sd.get("stale", False)), numbers=dict(sd.get("numbers", {})),
            verdict=sd.get("verdict", ""), verdict_reasons=tuple(reasons),
            verdict_levels=tuple(levels), pair=pair,
            added_tracks=bool(sd.get("added_tracks", False)), **arr))
    return camera, inlier_step, tuple(out)


def _step_result_json(r: StepResult) -> dict:
    return {"key": r.key, "title": r.title, "status": r.status, "message": r.message, "options": dict(r.options),
            "model": r.model, "params": {k: float(v) for k, v in r.params.items()},
            "std": {k: float(v) for k, v in r.std.items()},
            "threshold_px": None if r.threshold_px is None else float(r.threshold_px),
            "fov_deg": None if r.fov_deg is None else float(r.fov_deg), "warnings": list(r.warnings),
            "seconds": float(r.seconds), "stale": bool(r.stale), "numbers": dict(r.numbers), "verdict": r.verdict,
            "verdict_reasons": list(r.verdict_reasons), "verdict_levels": list(r.verdict_levels), "pair": None if r.pair is None else list(r.pair),
            "added_tracks": bool(r.added_tracks)}


# ---- the side file -----------------------------------------------------------------------------
_ARRAY_SHAPES = {  # key -> (shape with None = free, the kind of dtype)
    "point_obs": ((None, 4), "real"), "line_obs": ((None, 6), "real"),
    "point_inlier": ((None,), "bool"), "poses": ((None, 3, 4), "real"),
    "pose_valid": ((None,), "bool"), "points3d": ((None, 3), "real"),
    "point_colors": ((None, 3), "uint8"), "point_track_ids": ((None,), "int"),
    "lines3d": ((None, 6), "real"), "line_track_ids": ((None,), "int"),
}
_RECONSTRUCTION_KEYS = ("poses", "pose_valid", "points3d", "point_colors", "point_track_ids",
                        "lines3d", "line_track_ids")


def _npy_header(member, name: str, key: str) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) from the npy header of an open zip member, read without its data."""
    try:
        version = np.lib.format.read_magic(member)
        if version not in ((1, 0), (2, 0)):
            raise ValueError(f"npy format version {version} is not supported")
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) \
            else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(member)
    except (ValueError, OSError, EOFError, SyntaxError, TypeError) as exc:
        _fail(name, key, f"is not a readable .npy array: {exc}")
    if dtype.hasobject:
        _fail(name, key, "cannot be read without pickle (refused): it holds Python objects")
    return shape, dtype


def _read_arrays(path: Path, name: str) -> dict[str, np.ndarray]:
    """The side file's arrays of known names. Each member's npy header is read first: the sizes it states
    (and the zip's uncompressed sizes) must stay within :data:`core.io.limits.MAX_ARRAYS_BYTES` in all,
    so a small file claiming a huge array (a zip bomb, a shape of 1e15) is refused before allocation."""
    if not path.is_file():
        _fail(PROJECT_FILE, "arrays", f"side file not found: {name}")
    if not zipfile.is_zipfile(path):
        _fail(name, "file", "is not a readable .npz file (not a zip archive of .npy arrays)")
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            members = [(info, info.filename.removesuffix(".npy")) for info in archive.infolist()]
            members = [(info, key) for info, key in members if key in _ARRAY_SHAPES or _STEP_ARRAY.match(key)]
            total = 0
            for info, key in members:
                total += info.file_size
                if total > MAX_ARRAYS_BYTES:
                    _fail(name, key, f"the arrays take more than the limit of {MAX_ARRAYS_BYTES >> 20} MiB "
                          f"uncompressed")
            total = 0
            for info, key in members:
                with archive.open(info) as member:
                    shape, dtype = _npy_header(member, name, key)
                    count = math.prod(shape)
                    total += count * dtype.itemsize
                    if total > MAX_ARRAYS_BYTES or count * dtype.itemsize > info.file_size:
                        _fail(name, key, f"its header states shape {shape} of {dtype}: more data than the "
                              f"file holds or than the limit of {MAX_ARRAYS_BYTES >> 20} MiB")
                with archive.open(info) as member:
                    arrays[key] = np.lib.format.read_array(member, allow_pickle=False)
    except ProjectError:
        raise
    # zipfile raises NotImplementedError for a compression method or zip version it cannot read
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, NotImplementedError) as exc:
        _fail(name, "file", f"is not a readable .npz file: {exc}")
    return arrays


def _check_array(arrays: dict, key: str, name: str, n_rows: int | None = None) -> np.ndarray | None:
    """Shape, dtype kind and finiteness of one array; None if absent."""
    if key not in arrays:
        return None
    a = arrays[key]
    shape, kind = _ARRAY_SHAPES[key]
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        _fail(name, key, f"must have shape {want}, got {a.shape}")
    if n_rows is not None and a.shape[0] != n_rows:
        _fail(name, key, f"must have {n_rows} rows, got {a.shape[0]}")
    if kind == "bool" and a.dtype != np.bool_:
        _fail(name, key, f"must be boolean, got dtype {a.dtype}")
    if kind == "uint8" and a.dtype != np.uint8:
        _fail(name, key, f"must be uint8, got dtype {a.dtype}")
    if kind == "int" and not (np.issubdtype(a.dtype, np.integer) and a.dtype != np.uint64):
        _fail(name, key, f"must be integers, got dtype {a.dtype}")
    if kind == "real":
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            _fail(name, key, f"must be real numbers, got dtype {a.dtype}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0].tolist()
            _fail(name, key, f"must be finite, got {a[tuple(bad)]} at {bad}")
    if kind == "int":
        a = a.astype(np.int64)
    return a


def _check_obs(obs: np.ndarray, key: str, name: str, n_images: int) -> None:
    ids, img = obs[:, 0], obs[:, 1]
    if np.any(ids != np.round(ids)) or np.any(ids < 0) or np.any(ids >= 2.0 ** 53):
        _fail(name, f"{key}[:, 0]", "track ids must be non-negative integers")
    if np.any(img != np.round(img)) or np.any(img < 0) or np.any(img >= n_images):
        bad = int(np.flatnonzero((img != np.round(img)) | (img < 0) | (img >= n_images))[0])
        _fail(name, f"{key}[{bad}, 1]",
              f"image index must be an integer in [0, {n_images}), got {img[bad]:g}")
    pairs = obs[:, :2].astype(np.int64)
    if len(np.unique(pairs, axis=0)) != len(pairs):
        _fail(name, key, "a track has two observations in the same image")


def _cams_from_world(poses: np.ndarray, pose_valid: np.ndarray, name: str) -> tuple[Rigid3, ...]:
    """The side file's ``poses`` (n, 3, 4) rows [R | t] cam_from_world as Rigid3. A valid pose needs a rotation
    (orthonormal to 1e-6, det +1); an unplaced image's row may hold any finite numbers and, when they are no
    rotation, loads as the identity (it is not used)."""
    R = poses[:, :, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(poses) \
        else np.zeros(0)
    det = np.linalg.det(R) if len(poses) else np.zeros(0)
    rotation = (err <= 1e-6) & (det >= 0)
    bad = np.flatnonzero(pose_valid & ~rotation)
    if len(bad):
        _fail(name, f"poses[{bad[0]}]", "the rotation of a valid pose must be orthonormal, det +1")
    return tuple(Rigid3.from_matrix(M) if ok else Rigid3.identity() for M, ok in zip(poses, rotation))


def _pose_rows(rec: Reconstruction) -> np.ndarray:
    """The side file's ``poses`` (n, 3, 4) rows [R | t] of the reconstruction's cams_from_world."""
    return np.concatenate([rec.rotations(), rec.translations()[:, :, None]], axis=2)


def _reconstruction(arrays: dict, name: str, n_images: int) -> Reconstruction | None:
    present = [k for k in _RECONSTRUCTION_KEYS if k in arrays]
    if not present:
        return None
    if "poses" not in arrays or "pose_valid" not in arrays:
        _fail(name, present[0], "a reconstruction needs both 'poses' and 'pose_valid'")
    poses = _check_array(arrays, "poses", name, n_images)
    pose_valid = _check_array(arrays, "pose_valid", name, n_images)
    cams_from_world = _cams_from_world(poses, pose_valid, name)
    points3d = _check_array(arrays, "points3d", name)
    n_p = 0 if points3d is None else len(points3d)
    colors = _check_array(arrays, "point_colors", name, n_p)
    pt_ids = _check_array(arrays, "point_track_ids", name, n_p)
    lines3d = _check_array(arrays, "lines3d", name)
    n_l = 0 if lines3d is None else len(lines3d)
    ln_ids = _check_array(arrays, "line_track_ids", name, n_l)
    empty = Reconstruction(cams_from_world, pose_valid)
    return Reconstruction(
        cams_from_world, pose_valid,
        empty.points3d if points3d is None else points3d,
        np.full((n_p, 3), 255, np.uint8) if colors is None else colors,
        np.arange(n_p, dtype=np.int64) if pt_ids is None else pt_ids,
        empty.lines3d if lines3d is None else lines3d,
        np.arange(n_l, dtype=np.int64) if ln_ids is None else ln_ids)


# ---- load ----------------------------------------------------------------------------------------
def _parse(path: Path) -> dict:
    if not path.is_file():
        _fail(PROJECT_FILE, "file", f"not found in {path.parent}")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_JSON_BYTES + 1)
        if len(data) > MAX_JSON_BYTES:
            _fail(PROJECT_FILE, "file", f"is larger than the limit of {MAX_JSON_BYTES >> 20} MiB")
        text = data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        _fail(PROJECT_FILE, "file", f"cannot be read: {exc}")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        _fail(PROJECT_FILE, "file", f"is not valid JSON: {exc.msg} at line {exc.lineno} "
              f"column {exc.colno}")
    except RecursionError:
        _fail(PROJECT_FILE, "file", "is nested too deeply")
    except ValueError as exc:  # e.g. an integer with too many digits
        _fail(PROJECT_FILE, "file", f"is not valid JSON: {exc}")
    if not isinstance(doc, dict):
        _fail(PROJECT_FILE, "file", f"must hold a JSON object, got {type(doc).__name__}")
    return doc


def migrate(doc: dict, where: str = PROJECT_FILE) -> dict:
    """Bring a parsed project.json to :data:`FORMAT_VERSION` through :data:`MIGRATIONS`."""
    version = _expect(doc, "format_version", where)
    if not isinstance(version, int) or isinstance(version, bool):
        _fail(where, "format_version", f"must be an integer, got {_short(version)}")
    if version > FORMAT_VERSION:
        _fail(where, "format_version", f"{version} is newer than this OmniSfM supports "
              f"({FORMAT_VERSION}); update OmniSfM")
    if version < 1:
        _fail(where, "format_version", f"unknown version {version}")
    while version < FORMAT_VERSION:
        doc = MIGRATIONS[version](doc)
        version += 1
        doc["format_version"] = version
    return doc


def build_project(doc: dict, folder: Path, arrays: dict[str, np.ndarray] | None = None,
                  allow_missing_images: bool = False) -> Project:
    """Validate a migrated project.json object (and its arrays) and build the :class:`Project`.

    ``allow_missing_images``: an image file that does not exist is accepted (see :func:`missing_images`);
    a path that exists but is no file, or points outside the folder, is refused all the same."""
    w = PROJECT_FILE
    name = _expect(doc, "name", w)
    if not isinstance(name, str):
        _fail(w, "name", f"must be a string, got {_short(name)}")
    images_doc = _expect(doc, "images", w)
    if not isinstance(images_doc, list):
        _fail(w, "images", f"must be a list, got {_short(images_doc)}")
    if len(images_doc) > MAX_IMAGES:
        _fail(w, "images", f"{len(images_doc)} images are more than the limit of {MAX_IMAGES}")
    images = [_image(folder, d, w, f"images[{i}]", allow_missing_images) for i, d in enumerate(images_doc)]
    seen: dict[str, int] = {}
    for i, im in enumerate(images):
        if im.path in seen:
            _fail(w, f"images[{i}].path", f"repeats images[{seen[im.path]}]: {im.path}")
        seen[im.path] = i
    fov = doc.get("fov_deg")
    if fov is not None and not (_finite_number(fov) and 0 < fov <= 360):
        _fail(w, "fov_deg", f"must be null or a number in (0, 360], got {_short(fov)}")
    camera_type = doc.get("camera_type", "auto")
    if camera_type not in CAMERA_TYPES:
        _fail(w, "camera_type", f"must be one of {', '.join(CAMERA_TYPES)}, got {_short(camera_type)}")
    calibration = _calibration(doc.get("calibration"), w)
    log_doc = doc.get("log", [])
    if not isinstance(log_doc, list):
        _fail(w, "log", f"must be a list, got {_short(log_doc)}")
    log = [_step(d, w, f"log[{i}]") for i, d in enumerate(log_doc)]

    arrays_name = doc.get("arrays")
    if arrays is None:
        arrays = {}
        if arrays_name is not None:
            arrays = _read_arrays(_relative_path(folder, arrays_name, w, "arrays"), arrays_name)
    an = arrays_name if isinstance(arrays_name, str) else ARRAYS_FILE
    n = len(images)
    point_obs = _check_array(arrays, "point_obs", an)
    if point_obs is not None:
        _check_obs(point_obs, "point_obs", an, n)
    line_obs = _check_array(arrays, "line_obs", an)
    if line_obs is not None:
        _check_obs(line_obs, "line_obs", an, n)
    n_points = 0 if point_obs is None else len(point_obs)
    point_inlier = _check_array(arrays, "point_inlier", an, n_points)
    walk_camera, inlier_step, walk_steps = _step_results(doc.get("walkthrough", {}), w, arrays, an, n)
    rig, rig_frames = _rig(doc.get("rig"), w)
    reconstruction, noncentral = _reconstruction(arrays, an, n), _noncentral(doc.get("noncentral"), w, n)
    automatic = _automatic_line_tracks(doc.get("automatic_line_tracks", []), w, line_obs)
    try:
        return Project(
            name=name, images=tuple(images), fov_deg=None if fov is None else float(fov),
            camera_type=camera_type, calibration=calibration,
            points=Tracks.empty() if point_obs is None else Tracks(point_obs),
            lines=LineTracks.empty() if line_obs is None else LineTracks(line_obs), automatic_line_tracks=automatic,
            point_inlier=point_inlier, reconstruction=reconstruction,
            log=tuple(log), folder=folder, walkthrough=walk_steps, walkthrough_camera=walk_camera,
            inlier_step=inlier_step, noncentral=noncentral, rig=rig, rig_frames=rig_frames)
    except RigError as exc:
        _fail(w, "rig", str(exc))


def _automatic_line_tracks(v, where: str, line_obs: np.ndarray | None) -> frozenset[int]:
    """The ids of the automatic line tracks: distinct integers, each a line track of ``line_obs``."""
    if not isinstance(v, list) or not all(isinstance(k, int) and not isinstance(k, bool) for k in v):
        _fail(where, "automatic_line_tracks", f"must be a list of line track ids, got {_short(v)}")
    ids = set() if line_obs is None else set(np.unique(line_obs[:, 0]).astype(np.int64).tolist())
    unknown = sorted(set(v) - ids)
    if unknown:
        _fail(where, "automatic_line_tracks", f"{unknown[0]} is not a line track of the project")
    if len(set(v)) != len(v):
        _fail(where, "automatic_line_tracks", "repeats a track id")
    return frozenset(v)


def load_project(folder: str | Path, allow_missing_images: bool = False) -> Project:
    """Read a project folder: parse -> migrate -> validate -> build.

    Parameters
    ----------
    folder : str or Path
        The folder holding ``project.json`` (and its ``.npz`` side file).
    allow_missing_images : bool
        Open a project whose image files are gone (moved, deleted); the app marks them
        (:func:`missing_images`) and offers to locate them (:func:`relocate_images`).

    Returns
    -------
    Project
        Images (relative paths, sizes (W, H) px, view fields), calibration, tracks, reconstruction, log.

    Raises
    ------
    ProjectError
        Naming the file and the field at fault.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ProjectError(f"{folder}: project folder not found")
    doc = migrate(_parse(folder / PROJECT_FILE))
    return build_project(doc, folder.resolve(), allow_missing_images=allow_missing_images)


def missing_images(project: Project) -> list[int]:
    """Indices of the images whose file is not in the project folder (all of them without a folder)."""
    if project.folder is None:
        return list(range(len(project.images)))
    return [i for i in range(len(project.images)) if not project.image_path(i).is_file()]


def relocate_images(project: Project, search_folder: str | Path) -> tuple[list[int], list[str]]:
    """Copy the missing images of ``project`` from ``search_folder`` (the user's choice) into the project.

    An image ``images/a.png`` is looked for as ``search_folder/images/a.png``, then ``search_folder/a.png``;
    a candidate must be a readable image of the recorded size. It is copied (atomically) to the path the
    project records, so project.json keeps its relative paths. Returns (the indices found and copied,
    one message per image still missing, naming it and why)."""
    from core.io.images import read_image

    search = Path(search_folder)
    found: list[int] = []
    problems: list[str] = []
    for i in missing_images(project):
        im = project.images[i]
        pure = PurePosixPath(im.path)
        candidates = [c for c in (search / pure, search / pure.name) if c.is_file()]
        if not candidates:
            problems.append(f"{im.path}: not found in {search}")
            continue
        source = candidates[0]
        try:
            h, w = read_image(source).shape[:2]
        except InputError as exc:
            problems.append(f"{im.path}: {exc}")
            continue
        if (w, h) != tuple(im.size):
            problems.append(f"{im.path}: {source} is {w} x {h} px, the project recorded "
                            f"{im.size[0]} x {im.size[1]} px")
            continue
        target = project.image_path(i)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_copy(source, target)
        except OSError as exc:
            raise ProjectError(f"{target}: cannot copy {source} into the project: {os_reason(exc)}") from None
        found.append(i)
    return found, problems


# ---- save ----------------------------------------------------------------------------------------
def project_to_json(project: Project, arrays_name: str = ARRAYS_FILE) -> dict:
    """The project.json object of a project (format_version :data:`FORMAT_VERSION`)."""
    return {
        "format_version": FORMAT_VERSION, "name": project.name,
        "images": [{"path": im.path, "size": [int(im.size[0]), int(im.size[1])],
                    "view_field": None if im.view_field is None else im.view_field.to_dict()}
                   for im in project.images],
        "fov_deg": None if project.fov_deg is None else float(project.fov_deg),
        "camera_type": project.camera_type,
        "calibration": None if project.calibration is None else project.calibration.to_dict(),
        "noncentral": None if project.noncentral is None else project.noncentral.to_dict(),
        "rig": _rig_json(project),
        "automatic_line_tracks": sorted(int(k) for k in project.automatic_line_tracks),
        "arrays": arrays_name,
        "log": [s.to_dict() for s in project.log],
        "walkthrough": {"camera": project.walkthrough_camera, "inlier_step": project.inlier_step,
                        "steps": [_step_result_json(r) for r in project.walkthrough]},
    }


def project_arrays(project: Project) -> dict[str, np.ndarray]:
    """The arrays.npz content of a project."""
    arrays: dict[str, np.ndarray] = {}
    if len(project.points):
        arrays["point_obs"] = np.asarray(project.points.obs, np.float64)
    if len(project.lines):
        arrays["line_obs"] = np.asarray(project.lines.obs, np.float64)
    if project.point_inlier is not None:
        arrays["point_inlier"] = np.asarray(project.point_inlier)
    rec = project.reconstruction
    if rec is not None:
        for key in _RECONSTRUCTION_KEYS:
            arrays[key] = _pose_rows(rec) if key == "poses" else np.asarray(getattr(rec, key))
    dtypes = {"inlier_mask": bool, "track_ids": np.int64}
    for k, r in enumerate(project.walkthrough):
        for name in StepResult.ARRAYS:
            a = getattr(r, name)
            if a is not None:
                arrays[f"step{k}_{name}"] = np.asarray(a, dtypes.get(name, np.float64))
    return arrays


def _place_images(project: Project, folder: Path, allow_missing: bool) -> None:
    """Make sure every image exists in ``folder`` (copy it from the old folder on save-as, atomically)."""
    for i, im in enumerate(project.images):
        target = _relative_path(folder, im.path, "project", f"images[{i}].path")
        if target.is_file():
            continue
        source = None if project.folder is None else Path(project.folder) / im.path
        if source is None or not source.is_file():
            if allow_missing and not target.exists():
                continue
            _fail("project", f"images[{i}].path", f"image file not found: {im.path}")
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_copy(source, target)


def save_project(project: Project, folder: str | Path | None = None,
                 allow_missing_images: bool = False) -> Project:
    """Write ``arrays.npz`` then ``project.json`` into ``folder`` (default: ``project.folder``).

    The project is validated as a load would before anything is written. Images missing from a new
    folder are copied from the project's old folder (save as); with ``allow_missing_images`` an image
    whose file is gone everywhere stays recorded (and missing). Returns the project bound to ``folder``.
    A failed write (read-only folder, full disk) raises :class:`ProjectError` naming the folder and
    leaves the previous project files as they were, with no temporary or new side file beside them.
    """
    if folder is None:
        if project.folder is None:
            raise ProjectError("project: folder: no folder given to save into")
        folder = project.folder
    folder = Path(folder)
    for i, im in enumerate(project.images):  # untrusted paths are refused before anything is written
        _relative_path(folder, im.path, "project", f"images[{i}].path")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        folder = folder.resolve()
        _place_images(project, folder, allow_missing_images)
    except OSError as exc:
        raise ProjectError(f"{folder}: cannot save the project there: {os_reason(exc)}") from None
    old_name = _current_arrays_name(folder)
    new_name = ARRAYS_FILES[1] if old_name == ARRAYS_FILES[0] else ARRAYS_FILES[0]
    doc = project_to_json(project, new_name)
    arrays = project_arrays(project)
    try:
        text = json.dumps(doc, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ProjectError(f"{PROJECT_FILE}: a value cannot be saved: {exc}") from None
    saved = build_project(json.loads(text), folder, arrays, allow_missing_images)
    new_arrays = folder / new_name
    try:
        atomic_write(new_arrays, lambda f: np.savez(f, **arrays), binary=True)
        try:
            atomic_write_json(folder / PROJECT_FILE, doc)
        except BaseException:
            new_arrays.unlink(missing_ok=True)  # the old project.json names the old side file
            raise
    except OSError as exc:
        raise ProjectError(f"{folder}: cannot save the project there: {os_reason(exc)}") from None
    if old_name is not None and old_name != new_name:
        (folder / old_name).unlink(missing_ok=True)
    return saved


def _current_arrays_name(folder: Path) -> str | None:
    """The side file the folder's current project.json names (if one of ours), else None."""
    try:
        name = json.loads((folder / PROJECT_FILE).read_text(encoding="utf-8")).get("arrays")
    except (OSError, ValueError, AttributeError):
        return None
    return name if name in ARRAYS_FILES else None


# ---- new projects --------------------------------------------------------------------------------
def _image_size(path: Path) -> tuple[int, int]:
    """(W, H) of a readable, complete image (the strict reader: a truncated JPEG is refused)."""
    from core.io.images import read_image

    try:
        img = read_image(path)
    except InputError as exc:
        raise ProjectError(str(exc)) from None
    return int(img.shape[1]), int(img.shape[0])


def import_images(folder: str | Path, paths) -> list[Path]:
    """Copy images (paths) into ``folder/images`` (unless already inside ``folder``); returns their paths
    in ``folder``, in the given order (ready for :func:`new_project`).

    A name already taken by a different file gets a numeric suffix (``a_1.png``). Each copy is atomic;
    if one fails (full disk), the copies made so far are removed and a ProjectError names the image.
    """
    folder = Path(folder).resolve()
    dest_dir = folder / IMAGES_DIR
    out: list[Path] = []
    copied: list[Path] = []
    for p in paths:
        src = Path(p).resolve()
        if not src.is_file():
            raise ProjectError(f"{p}: image file not found")
        if src.is_relative_to(folder):
            out.append(src)
            continue
        dest = dest_dir / src.name
        k = 1
        while dest.exists() and not dest.samefile(src):
            dest = dest_dir / f"{src.stem}_{k}{src.suffix}"
            k += 1
        try:
            dest_dir.mkdir(parents=True, exist_ok=True)
            atomic_copy(src, dest)
        except OSError as exc:
            for c in copied:
                c.unlink(missing_ok=True)
            raise ProjectError(f"{p}: cannot copy the image into {dest_dir}: {os_reason(exc)}") from None
        copied.append(dest)
        out.append(dest)
    return out


#: image files a project folder may hold (what OpenCV reads)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")


def _natural_key(path: Path) -> list:
    """Sort key that orders digit runs by value: ``img_2`` before ``img_10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def images_in_folder(folder) -> list[Path]:
    """The image files directly inside ``folder``, in natural order of their names (img_2 before img_10)."""
    return sorted((p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                  key=_natural_key)


def new_project(folder: str | Path, image_paths, name: str | None = None) -> Project:
    """A new :class:`Project` of images that already lie in ``folder``.

    Parameters
    ----------
    folder : str or Path
        The project folder (it must exist).
    image_paths : iterable of str or Path
        Image files inside ``folder`` (absolute or relative to it), in the order of the views.
    name : str, optional
        Default: the folder's name.

    Copies nothing and writes nothing: call :func:`import_images` first for outside images, then
    :func:`save_project`. Raises ProjectError for an image outside the folder or missing.
    """
    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise ProjectError(f"{folder}: project folder not found")
    images = []
    for p in image_paths:
        p = Path(p)
        absolute = (p if p.is_absolute() else folder / p).resolve()
        if not absolute.is_relative_to(folder):
            raise ProjectError(f"{p}: image lies outside the project folder {folder}; "
                               "import it first (import_images)")
        if not absolute.is_file():
            raise ProjectError(f"{p}: image file not found")
        images.append(ImageInfo(absolute.relative_to(folder).as_posix(), _image_size(absolute)))
    return Project(name=name or folder.name, images=tuple(images), folder=folder)


# ---- one writer at a time ------------------------------------------------------------------------------
def _flock_holder(st: os.stat_result) -> str:
    """The pid holding a flock on the file of ``st``, from Linux's /proc/locks ("unknown" elsewhere)."""
    device = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks", encoding="ascii", errors="replace") as f:
            for line in f:
                fields = line.split()
                if "FLOCK" in fields and device in fields:
                    return fields[fields.index(device) - 1]
    except OSError:
        pass
    return "unknown"


class ProjectLock:
    """The advisory write lock of the project ``folder``: ``fcntl.flock`` on the folder itself (no file is
    added to it), held from construction until :meth:`close` (also on ``with`` exit, on garbage collection,
    or when the process dies).

    Raises :class:`ProjectError` naming the folder and the holder's pid when another process holds it (two
    writers would each save over the other's result), or when the folder cannot be opened."""

    def __init__(self, folder: str | Path) -> None:
        import fcntl

        self.folder = Path(folder)
        self._fd = None
        try:
            fd = os.open(self.folder, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as exc:
            raise ProjectError(f"{self.folder}: cannot lock the project: {os_reason(exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _flock_holder(os.fstat(fd))
            os.close(fd)
            raise ProjectError(f"{self.folder}: the project is in use by another omnisfm process (pid "
                               f"{holder}); try again when it has finished") from None
        self._fd = fd

    def close(self) -> None:
        """Release the lock (closing the folder's descriptor releases the flock)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "ProjectLock":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

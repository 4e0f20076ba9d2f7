"""The project: images, view fields, calibration (central, and the noncentral rig when one was compared with it),
the camera rig its images are frames of (``core/scene/rig.py``), tracks, reconstruction, the step log and the
walkthrough's step results (no file format).

A :class:`Project` is immutable: every edit returns a new one (undo commands keep the old). Reading and
writing the folder (``project.json`` + ``arrays.npz``) is :mod:`core.io.project`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.cameras.noncentral.model import NoncentralCatadioptric
from core.errors import InputError
from core.geometry.transforms import Rigid3, camera_center
from core.scene.rig import Rig, RigError, RigFrame, check_frames
from core.scene.tracks import LineTracks, Tracks
from core.viewfield.precalibration import ViewField

CAMERA_TYPES = ("auto", "fisheye", "paracatadioptric", "hyperbolic", "spherical", "perspective")
#: the camera models a project can use: its central calibration, or the noncentral rig compared with it
MODELS_USED = ("central", "noncentral")


class ProjectError(InputError):
    """A project folder that cannot be loaded or saved; the message names the file and field."""


@dataclass(frozen=True)
class ImageInfo:
    """One image of the project: path relative to the folder (posix), size (W, H) px, view field."""

    path: str
    size: tuple[int, int]
    view_field: ViewField | None = None


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """The poses and the 3D structure of the project's images.

    cams_from_world: one :class:`~core.geometry.transforms.Rigid3` per image (n_images,),
    X_cam = R X_world + t; pose_valid (n_images,) bool: whether the image is placed (the transform of an
    unplaced image is not used). points3d (P, 3) world, point_colors (P, 3) uint8, point_track_ids (P,),
    lines3d (L, 6) segment end points, line_track_ids (L,).
    """

    cams_from_world: tuple[Rigid3, ...]
    pose_valid: np.ndarray
    points3d: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    point_track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lines3d: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    line_track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        poses = tuple(self.cams_from_world)
        bad = [k for k, p in enumerate(poses) if not isinstance(p, Rigid3)]
        if bad:
            raise InputError(f"cams_from_world[{bad[0]}] must be a Rigid3, got {type(poses[bad[0]]).__name__}")
        valid = np.asarray(self.pose_valid, dtype=bool)
        if valid.shape != (len(poses),):
            raise InputError(f"pose_valid must have shape ({len(poses)},) like cams_from_world, got {valid.shape}")
        object.__setattr__(self, "cams_from_world", poses)
        object.__setattr__(self, "pose_valid", valid)

    def cam_from_world(self, image: int) -> Rigid3:
        """The pose of a placed image; InputError naming the image when it is not in the reconstruction or not
        placed."""
        n = len(self.cams_from_world)
        if not 0 <= image < n:
            raise InputError(f"image {image} is not in the reconstruction ({n} views)")
        if not self.pose_valid[image]:
            raise InputError(f"image {image} has no pose in the reconstruction")
        return self.cams_from_world[image]

    def rotations(self) -> np.ndarray:
        """R (n_images, 3, 3) of every cam_from_world pose, valid or not."""
        return np.array([p.R for p in self.cams_from_world], dtype=float).reshape(-1, 3, 3)

    def translations(self) -> np.ndarray:
        """t (n_images, 3) of every cam_from_world pose, valid or not."""
        return np.array([p.t for p in self.cams_from_world], dtype=float).reshape(-1, 3)

    def camera_centres(self) -> np.ndarray:
        """Centres C = -R^T t (n_images, 3) in world coordinates (of every pose, valid or not)."""
        return camera_center(self.rotations(), self.translations())


@dataclass(frozen=True)
class StepRecord:
    """One entry of the project log: a pipeline step and its statistics."""

    name: str
    model: str
    inliers: int
    seconds: float
    message: str = ""
    time: str = ""
    params: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "model": self.model, "inliers": int(self.inliers),
                "seconds": float(self.seconds), "message": self.message, "time": self.time,
                "params": {k: float(v) for k, v in self.params.items()}}


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one step of the calibration walkthrough showed, kept with the project (the rows of
    core/pipeline/two_view/hierarchy.py TWO_VIEW_STEPS): key and title of the row; status "done" or "skipped";
    message (its words, one line each); options {name: number} it ran with; model, params {name: value}, std
    {name: standard deviation} (where the step estimates one); inlier_mask (N,) the flags it set on the pair's
    matches; residuals_px (N,) the residual it classified them by (px); threshold_px its inlier threshold; theta_of_r
    (K, 2) [r px, theta rad]; fov_deg; warnings; seconds; stale (its inputs changed since); numbers: the criterion's
    numbers and counts (e.g. BIC per lens model), JSON numbers and words; verdict "good", "doubtful", "failed" or ""
    (none) and verdict_reasons, its sentences (core/pipeline/verdict.py), verdict_levels the status of the check
    each sentence comes from (empty: all at the verdict's); pair (i, j) the images it ran on;
    track_ids (N,) the project's point tracks its matches are (the rows of inlier_mask and residuals_px; None: not
    tracks of the project); added_tracks: the step found those matches itself (in the images: automatic or guided
    matching) and added them to the project as tracks, so running it again replaces them."""

    key: str
    title: str
    status: str = "done"
    message: str = ""
    options: dict = field(default_factory=dict)
    model: str = ""
    params: dict = field(default_factory=dict)
    std: dict = field(default_factory=dict)
    inlier_mask: np.ndarray | None = None
    residuals_px: np.ndarray | None = None
    threshold_px: float | None = None
    theta_of_r: np.ndarray | None = None
    fov_deg: float | None = None
    warnings: tuple[str, ...] = ()
    seconds: float = 0.0
    stale: bool = False
    numbers: dict = field(default_factory=dict)
    verdict: str = ""
    verdict_reasons: tuple[str, ...] = ()
    verdict_levels: tuple[str, ...] = ()
    pair: tuple[int, int] | None = None
    track_ids: np.ndarray | None = None
    added_tracks: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "warnings", tuple(self.warnings))
        object.__setattr__(self, "verdict_reasons", tuple(self.verdict_reasons))
        object.__setattr__(self, "verdict_levels", tuple(self.verdict_levels))
        if self.pair is not None:
            object.__setattr__(self, "pair", (int(self.pair[0]), int(self.pair[1])))
        if self.track_ids is not None:
            ids = np.asarray(self.track_ids, np.int64).reshape(-1)
            for name in ("inlier_mask", "residuals_px"):
                rows = getattr(self, name)
                if rows is not None and len(rows) != len(ids):
                    raise InputError(f"step {self.key!r}: {len(ids)} track_ids for {len(rows)} rows of {name}")
            object.__setattr__(self, "track_ids", ids)

    #: the fields that are arrays (kept in the side file)
    ARRAYS = ("inlier_mask", "residuals_px", "theta_of_r", "track_ids")


@dataclass(frozen=True, eq=False)
class NoncentralCalibration:
    """The noncentral lens + mirror rig of eq. (24) (``core/cameras/noncentral/model.py``) fitted on the pair of
    a central catadioptric calibration, and the comparison of the two (``core/pipeline/two_view/noncentral.py``,
    BIC): kept "central" or "noncentral" (the model the project uses; the other is kept for comparison); model
    and params (P,) (names ``model.param_names``: px for the lens, m for its pose and the mirror); std {name: σ}
    of the free parameters; held {name: (prior, σ of the free fit)} of those the data did not determine, held at
    their prior; bic, rms_px (per coordinate, px) and k (free camera parameters) per model {"central",
    "noncentral"}; n_matches compared; reason (the comparison's words); pair (i, j) of the project's images it was
    fitted on (None: not a project's pair)."""

    kept: str
    model: NoncentralCatadioptric
    params: np.ndarray
    std: dict
    held: dict = field(default_factory=dict)
    bic: dict = field(default_factory=dict)
    rms_px: dict = field(default_factory=dict)
    k: dict = field(default_factory=dict)
    n_matches: int = 0
    reason: str = ""
    pair: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.kept not in MODELS_USED:
            raise InputError(f"noncentral calibration: kept must be one of {', '.join(MODELS_USED)}, got {self.kept!r}")
        params = np.array(self.model.validate(self.params), float)
        params.setflags(write=False)
        object.__setattr__(self, "params", params)
        names = set(self.model.param_names)
        for what in ("std", "held"):
            unknown = sorted(set(getattr(self, what)) - names)
            if unknown:
                raise InputError(f"noncentral calibration: {what} names {', '.join(unknown)}, not parameters of "
                                 f"the {self.model.mirror} rig ({', '.join(self.model.param_names)})")
        for what in ("bic", "rms_px", "k"):
            unknown = sorted(set(getattr(self, what)) - set(MODELS_USED))
            if unknown:
                raise InputError(f"noncentral calibration: {what} has {', '.join(unknown)}; its keys are "
                                 f"{', '.join(MODELS_USED)}")
        if self.pair is not None:
            object.__setattr__(self, "pair", (int(self.pair[0]), int(self.pair[1])))

    @property
    def param_dict(self) -> dict[str, float]:
        return dict(zip(self.model.param_names, map(float, self.params)))

    def to_dict(self) -> dict:
        """JSON: {"kept", "model": {"mirror", "lens", "rim_radius" (m)}, "params": {name: value}, "std", "held":
        {name: {"prior", "free_std"}}, "bic", "rms_px", "k", "n_matches", "reason", "pair"}."""
        m = self.model
        return {"kept": self.kept, "model": {"mirror": m.mirror, "lens": m.lens, "rim_radius": float(m.rim_radius)},
                "params": self.param_dict, "std": {n: float(v) for n, v in self.std.items()},
                "held": {n: {"prior": float(v), "free_std": float(s)} for n, (v, s) in self.held.items()},
                "bic": {n: float(v) for n, v in self.bic.items()},
                "rms_px": {n: float(v) for n, v in self.rms_px.items()},
                "k": {n: int(v) for n, v in self.k.items()}, "n_matches": int(self.n_matches),
                "reason": self.reason, "pair": None if self.pair is None else list(self.pair)}


@dataclass(frozen=True, eq=False)
class Project:
    """A project: name, images, nominal field of view (deg), camera type, calibration (the central camera the
    multi-view, line and export steps use), noncentral (:class:`NoncentralCalibration`: the noncentral rig compared
    with that calibration on its pair and which of the two the project uses, :attr:`model_used`; None: none
    compared), point and line tracks,
    point_inlier (n_obs,) inlier flags aligned with the rows of ``points.obs`` (None: not judged), reconstruction,
    log, folder; walkthrough: the walkthrough's step results (of the camera ``walkthrough_camera``); inlier_step: the
    key of the walkthrough step whose inlier flags ``point_inlier`` holds on its pair ("" : none, e.g. flags of a
    reconstruction); rig: the camera rig (:class:`core.scene.rig.Rig`) whose frames the images are (None: every
    image is its own exposure of one lens), rig_frames: its frames (:class:`core.scene.rig.RigFrame`, files among
    the images' paths, each image in at most one frame); the view fields of a rig's lenses are its sensors' (in
    their regions' pixels), not the frame images' own ``view_field``; automatic_line_tracks: the ids of the line
    tracks a run of the line stage made (``omnisfm reconstruct``, ``omnisfm lines PROJECT_DIR``, the walkthrough's
    Lines step: ``core.pipeline.lines.multi_view_lines.reconstruct_project_lines``), which its next run replaces;
    every other line track is the user's and kept (drawn by hand, accepted from Auto-match lines, or an automatic
    one the user edited: moving its end point in the app, ``app/edits.py`` ``move_line``, makes it the user's, so
    the edit survives the next run); ids of tracks no longer in ``lines`` (deleted) are dropped."""

    name: str
    images: tuple[ImageInfo, ...] = ()
    fov_deg: float | None = None
    camera_type: str = "auto"
    calibration: Camera | None = None
    points: Tracks = field(default_factory=Tracks.empty)
    lines: LineTracks = field(default_factory=LineTracks.empty)
    point_inlier: np.ndarray | None = None
    reconstruction: Reconstruction | None = None
    log: tuple[StepRecord, ...] = ()
    folder: Path | None = None
    walkthrough: tuple[StepResult, ...] = ()
    walkthrough_camera: str = ""
    inlier_step: str = ""
    noncentral: NoncentralCalibration | None = None
    rig: Rig | None = None
    rig_frames: tuple[RigFrame, ...] = ()
    automatic_line_tracks: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        object.__setattr__(self, "images", tuple(self.images))
        object.__setattr__(self, "log", tuple(self.log))
        object.__setattr__(self, "walkthrough", tuple(self.walkthrough))
        object.__setattr__(self, "rig_frames", tuple(self.rig_frames))
        present = set(int(k) for k in self.lines.track_ids)
        object.__setattr__(self, "automatic_line_tracks",
                           frozenset(int(k) for k in self.automatic_line_tracks) & present)
        if self.rig is None:
            if self.rig_frames:
                raise RigError(f"the project has {len(self.rig_frames)} rig frames but no rig")
            return
        if not isinstance(self.rig, Rig):
            raise RigError(f"the project's rig must be a Rig or None, got {type(self.rig).__name__}")
        check_frames(self.rig, self.rig_frames)
        sizes = {im.path: im.size for im in self.images}
        for k, frame in enumerate(self.rig_frames):
            for s, path in enumerate(frame.files):
                if path not in sizes:
                    raise RigError(f"rig frame {k}: file {path} is not an image of the project")
                self.rig.check_frame_size(sizes[path], None if len(frame.files) == 1 else s)

    def rig_frame_images(self, frame: int) -> list[int]:
        """The indices of the project's images holding rig frame ``frame`` (one, or one per sensor)."""
        if not 0 <= frame < len(self.rig_frames):
            raise RigError(f"rig frame {frame} is not among the project's {len(self.rig_frames)} rig frames")
        index = {im.path: i for i, im in enumerate(self.images)}
        return [index[f] for f in self.rig_frames[frame].files]

    @property
    def model_used(self) -> str:
        """"noncentral" when the noncentral rig was compared with the calibration and kept, else "central"."""
        return "noncentral" if self.noncentral is not None and self.noncentral.kept == "noncentral" else "central"

    def inlier_step_result(self) -> StepResult | None:
        """The walkthrough step result whose inlier flags ``point_inlier`` holds (None when no step's)."""
        return next((r for r in self.walkthrough if self.inlier_step and r.key == self.inlier_step), None)

    def image_path(self, i: int) -> Path:
        """Absolute path of image i (needs ``folder``)."""
        if self.folder is None:
            raise ProjectError("the project has no folder yet: save it first")
        return Path(self.folder) / self.images[i].path

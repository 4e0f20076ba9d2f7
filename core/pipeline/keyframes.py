"""Keyframes of a video for structure from motion: sharp frames with parallax against the last keyframe.

The choice streams over the frames (:class:`core.io.video.VideoReader`), ``neighbours`` frames behind the
decoder, and keeps only what the decision needs:

* **Sharpness.** s_k is the variance of the Laplacian of frame k's grey image, at the size corners are
  tracked in (:data:`ANALYSIS_SIDE_PX`; at full size a compressed video's 8 x 8 block edges and an enlarged
  video's interpolation dominate it), inside the view field (the ellipse shrunk by a few pixels, so the
  rim's own edge does not count). Frame k is *blurred* when
  s_k < ``sharpness_ratio`` x the median of s over its ``neighbours`` frames on each side: the scene's own
  texture changes slowly along a video, blur changes it at once. A blurred frame is never taken and never
  tracked through.
* **Parallax.** Corners of the last keyframe (``cv2.goodFeaturesToTrack`` inside the view field) are
  tracked from sharp frame to sharp frame (pyramidal Lucas-Kanade), each position then refined against the
  keyframe itself so that frame-to-frame errors do not add up. Their pixels become unit rays through a
  camera: the known one, or a nominal equidistant fish-eye (theta = a r with a = fov / 2 / r_max, Mičušík &
  Pajdla eq. 16, ``core/cameras/models/fisheye_linear.py``, on the detected view field) -- the rays need not
  be exact, the rotation is fitted to them. The best rotation R between the keyframe's rays f and the current ones f' (least squares, the
  worst tracks trimmed) takes out what a pure rotation of the camera would do; the parallax is the median
  angle between f' and R f (degrees), which only a translation of the centre makes large. Frame k becomes
  a keyframe once it is at least ``min_parallax_deg``. Tracks lost on the way (the scene leaves the view)
  are renewed in the current frame, which carries the parallax reached so far, so a long rotation-only
  stretch adds no keyframe either.
* **Every N-th.** With ``every`` = N the first sharp frame of each run of N frames is taken instead.

Progress and cancellation follow :mod:`core.jobs`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import EstimationError, InputError
from core.geometry.rotations import nearest_rotation
from core.io.limits import MAX_IMAGES
from core.jobs import NULL_REPORTER
from core.viewfield.precalibration import DEFAULT_FOV_DEG, ViewField

#: pixels the view field is shrunk by for sharpness and corners (the rim's own edge is no texture)
RIM_MARGIN_PX = 6.0
#: the long side (px) of the grey images that corners are tracked in (1080p frames are tracked at 640 x 360)
ANALYSIS_SIDE_PX = 640
#: corners seeded per keyframe; fewer live tracks than MIN_TRACKS are renewed in the current frame
MAX_CORNERS, MIN_TRACKS = 400, 40


@dataclass(frozen=True)
class KeyframeOptions:
    """How keyframes are chosen (module docstring); the values are checked on construction (InputError)."""

    #: None: by parallax; N >= 1: the first sharp frame of each run of N frames instead
    every: int | None = None
    #: parallax (degrees) a keyframe has against the last one, in (0, 90)
    min_parallax_deg: float = 2.0

    #: a frame is blurred below this fraction of its neighbours' median sharpness, in (0, 1)
    sharpness_ratio: float = 0.6
    #: frames on each side that sharpness is judged against (>= 1)
    neighbours: int = 4

    #: nominal field of view (degrees) of the fish-eye that gives rays when no camera is known
    fov_deg: float = DEFAULT_FOV_DEG

    def __post_init__(self) -> None:
        if self.every is not None and not (isinstance(self.every, int) and self.every >= 1):
            raise InputError(f"every must be an integer >= 1 (frames), got {self.every!r}")
        checks = (("min_parallax_deg", self.min_parallax_deg, 0.0 < self.min_parallax_deg < 90.0, "in (0, 90)"),
                  ("sharpness_ratio", self.sharpness_ratio, 0.0 < self.sharpness_ratio < 1.0, "in (0, 1)"),
                  ("neighbours", self.neighbours, isinstance(self.neighbours, int) and self.neighbours >= 1, ">= 1"),
                  ("fov_deg", self.fov_deg, 30.0 <= self.fov_deg < 360.0, "in [30, 360)"))
        for name, value, ok, rule in checks:
            if not (ok and math.isfinite(float(value))):
                raise InputError(f"keyframe option {name} must be {rule}, got {value!r}")


@dataclass(frozen=True)
class KeyframeSelection:
    """The chosen frames and why.

    indices : frame indices of the keyframes, increasing.
    parallax_deg : (K,) parallax (degrees) of each keyframe against the one before (0 for the first; NaN with
        ``every``, which measures none).
    blurred : indices of the frames refused as blurred.
    sharpness : (F,) variance of the Laplacian inside the view field of every decoded frame.
    n_frames : frames decoded. view_field : the frames' view field (the camera's, or :func:`frame_view_field`
    of the first frame). seconds : wall time of the choice. warnings : what the user should know.
    """

    indices: tuple[int, ...]
    parallax_deg: np.ndarray
    blurred: tuple[int, ...]
    sharpness: np.ndarray
    n_frames: int
    view_field: ViewField
    seconds: float = 0.0
    warnings: tuple[str, ...] = field(default_factory=tuple)


def frame_view_field(frame: np.ndarray) -> ViewField:
    """The view-field ellipse of a video frame (H, W, 3): detected (:func:`core.viewfield.detect.detect_view_field`),
    or, for a full-frame picture without a visible boundary, the circle through the frame's corners."""
    from core.viewfield.detect import detect_view_field

    h, w = frame.shape[:2]
    try:
        return detect_view_field(frame).view_field
    except EstimationError:
        return ViewField.circle((w - 1) / 2.0, (h - 1) / 2.0, 0.5 * math.hypot(w, h))


def nominal_camera(view_field: ViewField, fov_deg: float) -> Camera:
    """The equidistant fish-eye theta = a r (``fisheye_linear``, a = fov / 2 / r_max) on ``view_field``."""
    model = make_model("fisheye_linear")
    return Camera(model, model.initial_params(view_field.r_max, math.radians(fov_deg / 2.0)), view_field)


def rotation_compensated_parallax(rays_key: np.ndarray, rays_now: np.ndarray, trim: float = 0.8,
                                  iterations: int = 3) -> tuple[float, np.ndarray]:
    """Median angle (degrees) between ``rays_now`` (N, 3) and R ``rays_key`` (N, 3) for the rotation R that
    best maps the unit rays of a keyframe onto the same points' current rays (least squares on the sphere,
    :func:`core.geometry.rotations.nearest_rotation` of sum f'_k f_k^T, refitted on the ``trim`` fraction of
    tracks with the smallest angles). A pure rotation of a central camera gives 0; returns (degrees, R)."""
    a = np.asarray(rays_key, float)
    b = np.asarray(rays_now, float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise InputError(f"parallax needs two ray arrays (N >= 3, 3) of the same shape, got {a.shape}, {b.shape}")
    keep = np.ones(len(a), bool)
    for _ in range(iterations):
        R = nearest_rotation(b[keep].T @ a[keep])
        rotated = a @ R.T
        angles = np.degrees(np.arctan2(np.linalg.norm(np.cross(rotated, b), axis=1), np.sum(b * rotated, axis=1)))
        keep = angles <= np.quantile(angles, trim)
        if keep.sum() < 3:
            break
    return float(np.median(angles)), R


def _grey_small(frame: np.ndarray, scale: float) -> np.ndarray:
    grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if scale >= 1.0:
        return grey
    h, w = grey.shape
    return cv2.resize(grey, (max(16, round(w * scale)), max(16, round(h * scale))), interpolation=cv2.INTER_AREA)


def _mask(view_field: ViewField, size: tuple[int, int], margin: float) -> np.ndarray:
    w, h = size
    gx, gy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float), indexing="xy")
    inside = view_field.contains(np.stack([gx.ravel(), gy.ravel()], axis=1), margin=margin)
    return inside.reshape(h, w).astype(np.uint8)


def sharpness_of(grey: np.ndarray, mask: np.ndarray) -> float:
    """Variance of the Laplacian (3 x 3, float) of ``grey`` (H, W) inside ``mask`` (H, W) uint8 (non-zero)."""
    lap = cv2.Laplacian(grey, cv2.CV_32F)
    _, std = cv2.meanStdDev(lap, mask=mask)
    return float(std[0, 0]) ** 2


@dataclass
class _Frame:
    index: int
    frame: np.ndarray
    small: np.ndarray
    sharpness: float


class _Tracker:
    """Corners of the last keyframe (or of the renewal frame) tracked to the frames after it."""

    LK = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))

    REFINE = dict(winSize=(21, 21), maxLevel=1, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))

    def __init__(self, options: KeyframeOptions, camera: Camera, mask: np.ndarray, scale: np.ndarray) -> None:
        """``mask`` (h, w) uint8: where corners may lie in the small images; ``scale`` (2,): their size over
        the frame's along x and y."""
        self.options, self.camera, self.mask, self.scale = options, camera, mask, scale
        self.carried = 0.0          # parallax reached before the last renewal (degrees)
        self.rays0 = np.zeros((0, 3))
        self.points = self.corners0 = np.zeros((0, 1, 2), np.float32)
        self.first: np.ndarray | None = None       # the seed frame (grey, small)
        self.previous: np.ndarray | None = None

    def _rays(self, points_small: np.ndarray) -> np.ndarray:
        full = (points_small.reshape(-1, 2).astype(float) + 0.5) / self.scale - 0.5
        return self.camera.pixels_to_rays(full)

    def seed(self, small: np.ndarray, carried: float = 0.0) -> None:
        corners = cv2.goodFeaturesToTrack(small, MAX_CORNERS, 0.01,
                                          max(3.0, min(small.shape) / 60.0), mask=self.mask, blockSize=5)
        self.points = np.zeros((0, 1, 2), np.float32) if corners is None else corners.astype(np.float32)
        self.rays0 = self._rays(self.points) if len(self.points) else np.zeros((0, 3))
        self.corners0 = self.points.copy()
        self.first = self.previous = small
        self.carried = carried

    def parallax(self, small: np.ndarray) -> float:
        """Track to ``small`` and return the parallax (degrees) since the last keyframe; renews the tracks
        when too few are left."""
        if len(self.points):
            moved, status, _ = cv2.calcOpticalFlowPyrLK(self.previous, small, self.points, None, **self.LK)
            ok = status.ravel() == 1
            if np.any(ok):
                xy = moved.reshape(-1, 2)
                h, w = small.shape
                xi = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
                yi = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
                ok &= (self.mask[yi, xi] > 0) & np.all(np.isfinite(xy), axis=1)
            self.points, self.rays0, self.corners0 = moved[ok], self.rays0[ok], self.corners0[ok]
        if len(self.points):  # refined against the seed frame itself: the frame-to-frame errors do not add up
            refined, status, _ = cv2.calcOpticalFlowPyrLK(self.first, small, self.corners0, self.points.copy(),
                                                          flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self.REFINE)
            ok = (status.ravel() == 1) & (np.linalg.norm((refined - self.points).reshape(-1, 2), axis=1) < 2.0)
            self.points, self.rays0, self.corners0 = refined[ok], self.rays0[ok], self.corners0[ok]
        self.previous = small
        current = 0.0
        if len(self.points) >= 3:
            current, _ = rotation_compensated_parallax(self.rays0, self._rays(self.points))
        total = self.carried + current
        if len(self.points) < MIN_TRACKS:
            self.seed(small, carried=total)
        return total


def select_keyframes(frames: Iterable[tuple[int, np.ndarray]], options: KeyframeOptions = KeyframeOptions(),
                     camera: Camera | None = None, n_frames: int = 0,
                     on_keyframe: Callable[[int, np.ndarray], None] | None = None,
                     reporter=NULL_REPORTER) -> KeyframeSelection:
    """Choose the keyframes of a stream of video frames (module docstring).

    Parameters
    ----------
    frames : iterable of (index, frame (H, W, 3) uint8 BGR), indices 0, 1, 2, ... (:meth:`VideoReader.frames`).
    options : KeyframeOptions
    camera : the frames' camera if known (its view field and rays); else the view field is detected on the
        first frame and a nominal fish-eye of ``options.fov_deg`` gives the rays.
    n_frames : the expected number of frames, for progress only (0: unknown).
    on_keyframe : called ``on_keyframe(index, frame)`` for each keyframe as soon as it is chosen (to write it).
    reporter : progress and cancellation (:mod:`core.jobs`).

    Returns
    -------
    KeyframeSelection

    Raises InputError when more than :data:`core.io.limits.MAX_IMAGES` keyframes would be taken.
    """
    t0 = time.perf_counter()
    W = options.neighbours
    window: deque[_Frame] = deque()
    sharpness: list[float] = []
    keyframes: list[int] = []
    parallaxes: list[float] = []
    blurred: list[int] = []
    state: dict = {}

    def prepare(first: np.ndarray) -> None:
        h, w = first.shape[:2]
        cam = camera if camera is not None else nominal_camera(frame_view_field(first), options.fov_deg)
        scale = min(1.0, ANALYSIS_SIDE_PX / max(w, h))
        small = _grey_small(first, scale)
        vf = cam.view_field
        sh, sw = small.shape
        sx, sy = sw / w, sh / h       # pixel centres: x_small = (x + 0.5) sx - 0.5
        vf_small = ViewField(((vf.center[0] + 0.5) * sx - 0.5, (vf.center[1] + 0.5) * sy - 0.5),
                             (vf.semi_axes[0] * sx, vf.semi_axes[1] * sx), vf.angle_deg)
        mask = _mask(vf_small, (sw, sh), RIM_MARGIN_PX * sx + 2.0)
        state.update(camera=cam, scale=scale, mask=mask, tracker=_Tracker(options, cam, mask, np.array([sx, sy])))

    def take(item: _Frame, parallax: float) -> None:
        if len(keyframes) >= MAX_IMAGES:
            raise InputError(f"more than {MAX_IMAGES} keyframes (the limit of images of a project) by frame "
                             f"{item.index}; take fewer (a larger --every N or min parallax)")
        keyframes.append(item.index)
        parallaxes.append(parallax)
        if on_keyframe is not None:
            on_keyframe(item.index, item.frame)

    def decide(pos: int) -> None:
        item = window[pos]
        others = [f.sharpness for k, f in enumerate(window) if k != pos]
        if others and item.sharpness < options.sharpness_ratio * float(np.median(others)):
            blurred.append(item.index)
            return
        if options.every is not None:
            block = item.index // options.every
            if state.get("block") != block:
                state["block"] = block
                take(item, float("nan"))
            return
        tracker: _Tracker = state["tracker"]
        if not keyframes:
            tracker.seed(item.small)
            take(item, 0.0)
            return
        parallax = tracker.parallax(item.small)
        if parallax >= options.min_parallax_deg:
            tracker.seed(item.small)
            take(item, parallax)

    decided = 0       # frames decided so far; window[0] is frame (decided - W) .. when full
    for index, frame in frames:
        reporter.check_cancelled()
        if not state:
            prepare(frame)
        small = _grey_small(frame, state["scale"])
        item = _Frame(index, frame, small, sharpness_of(small, state["mask"]))
        sharpness.append(item.sharpness)
        window.append(item)
        if len(window) > 2 * W + 1:
            window.popleft()
        # frame ``decided`` has its W later neighbours once len(sharpness) > decided + W
        while decided + W < len(sharpness):
            decide(decided - (window[0].index))
            decided += 1
        if index % 10 == 0:
            total = f" of {n_frames}" if n_frames else ""
            reporter.update(min(0.99, index / n_frames) if n_frames else 0.0,
                            f"video frame {index}{total}: {len(keyframes)} keyframe(s), {len(blurred)} blurred")
    while decided < len(sharpness):
        reporter.check_cancelled()
        decide(decided - window[0].index)
        decided += 1
    if not sharpness:
        raise InputError("the video has no frame")
    warnings = []
    if options.every is None and len(keyframes) < 2:
        warnings.append(f"the camera moves too little: no frame has {options.min_parallax_deg:g} degrees of "
                        f"parallax against the first (a tripod pan, or a still camera)")
    reporter.update(1.0, f"{len(keyframes)} keyframe(s) of {len(sharpness)} frames, {len(blurred)} blurred refused")
    cam = state["camera"]
    return KeyframeSelection(tuple(keyframes), np.asarray(parallaxes, float), tuple(blurred),
                             np.asarray(sharpness, float), len(sharpness), cam.view_field,
                             time.perf_counter() - t0, tuple(warnings))


def video_keyframes_to_folder(video: str | Path, folder: str | Path, options: KeyframeOptions = KeyframeOptions(),
                              camera: Camera | None = None, reporter=NULL_REPORTER, min_keyframes: int = 2
                              ) -> tuple[list[Path], KeyframeSelection]:
    """Decode ``video``, choose its keyframes (:func:`select_keyframes`) and write each as
    ``folder/frame_<index>.jpg`` (:func:`core.io.video.write_frame`, atomic), so that ``folder`` is a folder
    of images ready to become a project.

    ``folder`` must be new or empty of images and of a project (InputError naming it otherwise; it is made
    with its parents). On any error or cancellation the frames written so far are removed again (and the
    folder, if it was made here); fewer than ``min_keyframes`` keyframes are such an error (InputError naming the
    video and why). Returns (image paths in time order, the selection).
    """
    from core.io.project import IMAGE_SUFFIXES, PROJECT_FILE
    from core.io.video import VideoReader, frame_file_name, write_frame

    folder = Path(folder)
    if folder.exists():
        if not folder.is_dir():
            raise InputError(f"project folder {folder}: is a file, not a folder")
        taken = [p.name for p in folder.iterdir() if p.name == PROJECT_FILE or p.suffix.lower() in IMAGE_SUFFIXES]
        if taken:
            raise InputError(f"project folder {folder}: already holds {taken[0]}"
                             + (f" and {len(taken) - 1} more image or project file(s)" if len(taken) > 1 else "")
                             + "; give a new or empty folder for the frames")
    with VideoReader(video) as reader:
        made = not folder.exists()
        written: list[Path] = []

        def write(index: int, frame: np.ndarray) -> None:
            path = folder / frame_file_name(index)
            write_frame(path, frame)
            written.append(path)

        try:
            folder.mkdir(parents=True, exist_ok=True)
            selection = select_keyframes(reader.frames(), options, camera, reader.info.frame_count, write, reporter)
            if len(written) < min_keyframes:
                why = "; ".join(selection.warnings) or f"{len(selection.blurred)} of {selection.n_frames} frames blurred"
                raise InputError(f"video {video}: {len(written)} keyframe(s) of {selection.n_frames} frames, "
                                 f"{min_keyframes} needed ({why})")
        except BaseException:
            for path in written:
                path.unlink(missing_ok=True)
            if made:
                try:
                    folder.rmdir()
                except OSError:
                    pass
            raise
    return written, selection

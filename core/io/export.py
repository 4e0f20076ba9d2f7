"""Export a reconstructed project: PLY, OBJ, COLMAP text model, calibration and OpenCV fish-eye JSON, camera rigs.

Every file is written atomically (:mod:`core.io.atomic`): it is complete or absent. Conventions:

* PLY is **binary little endian** (compact, read by MeshLab, CloudCompare, Open3D, plyfile): one
  ``vertex`` element with ``double x, y, z``, ``uchar red, green, blue``, ``uchar is_camera``,
  ``int track_id`` (-1 for a camera) and ``int image_index`` (-1 for a point). The 3D points come
  first, then one vertex per valid camera centre C = -R^T t in :data:`CAMERA_RGB`; a header comment
  says so too.
* Point colours are sampled from the images (bilinear, the contract's pixel convention) at every
  inlier observation of the point's track and averaged (:func:`track_colors`); a point without a
  readable observation keeps its stored colour.
* PLY with 3D line segments: their end points follow the cameras as vertices (colour :data:`LINE_RGB`,
  track_id = the line track, image_index = -1) and one ``edge`` element (``int vertex1, vertex2, track_id``,
  0-based) joins each pair; a project without segments has no edge element.
* OBJ (MTL-free, read by MeshLab and Blender): the points as ``v x y z r g b`` (colour in [0, 1],
  the common vertex-colour extension), then two ``v`` per 3D line segment and one ``l`` (1-based) per
  segment, and optionally each camera as a frustum (apex and four corners, eight ``l``).
* Segment list (:func:`write_segments`): plain text, ``track_id X0 Y0 Z0 X1 Y1 Z1`` per segment.
* Filters (:class:`PointFilter`): an export may keep only the points that pass the 3D view's render
  filters (track length, reprojection error, triangulation angle, distance percentile), measured by
  :func:`point_quality`.
* COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``): COLMAP has no model for a
  field of view >= 180 deg, so the camera is the ``OPENCV_FISHEYE`` (Kannala–Brandt) least-squares
  approximation of :func:`core.cameras.opencv_fisheye.to_opencv_fisheye`, valid below 90 deg off
  axis only (COLMAP projects x/z, y/z); its fit error and the dropped skew are stated in a comment.
  COLMAP puts the centre of the top-left pixel at (0.5, 0.5), ours at (0, 0): principal point and 2D
  points are shifted by +0.5. Image poses are world-to-camera, ``QW QX QY QZ TX TY TZ`` (Hamilton,
  w >= 0) of the OpenCV camera frame (our frame turned about the optical axis by
  ``cam_from_opencv(K)``, the identity for a circular or axis-aligned view field).
  IMAGE_ID = image index + 1, CAMERA_ID = 1 + index of the distinct image size,
  POINT3D_ID = 1 + index of the point in the reconstruction, ERROR = mean reprojection error (px)
  of the point through the project's own camera model (-1 if it projects into none of its images).
* Camera rigs (``core/scene/rig.py``): COLMAP's rig configuration ``rig_config.json`` (COLMAP 3.12+,
  ``colmap rig_configurator --rig_config_path``; :func:`colmap_rig_config`), sensor 0 the reference, the other
  sensors' ``cam_from_rig`` in the OpenCV camera frames as in the text model, each sensor's OPENCV_FISHEYE camera;
  and an OpenCV stereo calibration YAML (``K1 D1 K2 D2 R T``, :func:`opencv_stereo_yaml`) for two lenses under
  180 deg only (cv2.fisheye maps rays under 90 deg off axis).
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.io.images import read_image_or_none
from core.errors import InputError
from core.geometry.rotations import quaternion_from_matrix
from core.io.atomic import atomic_write, atomic_write_json, os_reason
from core.scene.project import Project, Reconstruction
from core.scene.rig import SHARED_FILE_LAYOUTS, Rig
from core.io.project import ARRAYS_FILES, PROJECT_FILE

#: the colour of the camera-centre vertices in the PLY file (magenta: never a sampled point colour
#: by intent, distinct from the usual greys and browns of a scene)
CAMERA_RGB = (255, 0, 255)
#: the colour of the line-segment end points in the PLY file, and of the segments in the OBJ file
LINE_RGB = (0, 191, 255)
#: COLMAP's pixel origin minus ours: the centre of the top-left pixel is (0.5, 0.5) there
COLMAP_PIXEL_OFFSET = 0.5
COLMAP_FILES = ("cameras.txt", "images.txt", "points3D.txt")
_INT32_MAX = 2**31 - 1


class ExportError(InputError):
    """A project that cannot be exported (nothing reconstructed, no calibration, unwritable file)."""


@dataclass(frozen=True)
class ExportSummary:
    """What one export wrote: the files, and the counts of points, cameras and line segments."""

    paths: tuple[Path, ...]
    points: int = 0
    cameras: int = 0
    lines: int = 0
    note: str = ""


# ---- requirements ----------------------------------------------------------------------------
def _where(project: Project) -> str:
    return str(Path(project.folder) / PROJECT_FILE) if project.folder is not None else project.name


def project_files(project: Project) -> list[Path]:
    """The files a project folder owns, which an export must never overwrite: project.json, the
    side files, the images (none before the project is saved)."""
    if project.folder is None:
        return []
    folder = Path(project.folder)
    return ([folder / PROJECT_FILE] + [folder / name for name in ARRAYS_FILES]
            + [project.image_path(i) for i in range(len(project.images))])


def require_reconstruction(project: Project) -> Reconstruction:
    """The project's reconstruction, or :class:`ExportError` naming what is missing."""
    rec = project.reconstruction
    if rec is None:
        raise ExportError(f"{_where(project)}: the project has no reconstruction (no camera poses "
                          "or 3D points): run 'omnisfm reconstruct' first")
    if not np.any(rec.pose_valid) and len(rec.points3d) == 0 and len(rec.lines3d) == 0:
        raise ExportError(f"{_where(project)}: the reconstruction is empty (no valid pose, no 3D "
                          "point, no 3D line)")
    return rec


def require_calibration(project: Project) -> Camera:
    """The project's camera, or :class:`ExportError` naming what is missing."""
    if project.calibration is None:
        raise ExportError(f"{_where(project)}: calibration: the project has no calibrated camera: "
                          "run 'omnisfm autocalibrate' or 'omnisfm reconstruct' first")
    return project.calibration


def _output_path(path) -> Path:
    """``path`` as a Path when it names a file in an existing folder, else ExportError."""
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"output {path}: is a folder, not a file")
    if not path.parent.is_dir():
        raise ExportError(f"output {path}: folder {path.parent} does not exist")
    return path


def _write(path: Path, write, binary: bool = False) -> None:
    path = _output_path(path)
    try:
        atomic_write(path, write, binary=binary)
    except OSError as exc:
        raise ExportError(f"output {path}: cannot be written: {exc}") from None


def _comment_text(text: str) -> str:
    """One line of text safe inside a PLY / OBJ / COLMAP comment."""
    return " ".join(str(text).split())


# ---- colours from the images --------------------------------------------------------------------
def _point_index_of_tracks(rec: Reconstruction, track_ids: np.ndarray) -> np.ndarray:
    """Index into ``rec.points3d`` of each track id (M,), -1 where the track has no 3D point."""
    ids = np.asarray(rec.point_track_ids, np.int64)
    if len(ids) == 0:
        return np.full(len(track_ids), -1, np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.clip(np.searchsorted(ids[order], track_ids), 0, len(ids) - 1)
    found = ids[order][pos] == track_ids
    return np.where(found, order[pos], -1)


def _linked_observations(project: Project, rec: Reconstruction) -> tuple[np.ndarray, np.ndarray]:
    """(observation row indices (K,), point indices (K,)) of the inlier observations of 3D points."""
    point_index = _point_index_of_tracks(rec, project.points.track_column)
    keep = point_index >= 0
    if project.point_inlier is not None:
        keep &= np.asarray(project.point_inlier, bool)
    rows = np.flatnonzero(keep)
    return rows, point_index[rows]


def sample_colors(image_bgr: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear RGB (N, 3) float at pixels (N, 2) ((0, 0) = centre of the top-left pixel) of an
    OpenCV BGR image, and the mask (N,) of pixels inside the image."""
    import cv2

    pixels = np.asarray(pixels, np.float32).reshape(-1, 2)
    h, w = image_bgr.shape[:2]
    inside = ((pixels[:, 0] >= 0) & (pixels[:, 0] <= w - 1)
              & (pixels[:, 1] >= 0) & (pixels[:, 1] <= h - 1))
    if len(pixels) == 0:
        return np.zeros((0, 3)), inside
    map_x = np.ascontiguousarray(pixels[:, 0].reshape(-1, 1))
    map_y = np.ascontiguousarray(pixels[:, 1].reshape(-1, 1))
    bgr = cv2.remap(image_bgr.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)
    return bgr[:, ::-1].astype(np.float64), inside


def track_colors(project: Project) -> tuple[np.ndarray, int]:
    """Colours (P, 3) uint8 of the reconstructed points and how many came from the images.

    Each point gets the mean of the image colours at the inlier observations of its track (images
    read with core.io.images); points with no readable observation keep ``reconstruction.point_colors``.
    """

    rec = require_reconstruction(project)
    n_points = len(rec.points3d)
    colors = np.asarray(rec.point_colors, np.uint8).copy()
    if n_points == 0 or project.folder is None or len(project.points) == 0:
        return colors, 0
    rows, pidx = _linked_observations(project, rec)
    images = project.points.image_column[rows]
    xy = project.points.obs[rows, 2:4]
    total = np.zeros((n_points, 3))
    count = np.zeros(n_points)
    for i in np.unique(images):
        img = read_image_or_none(project.image_path(int(i)))
        if img is None:
            continue
        sel = images == i
        rgb, inside = sample_colors(img, xy[sel])
        np.add.at(total, pidx[sel][inside], rgb[inside])
        np.add.at(count, pidx[sel][inside], 1.0)
    sampled = count > 0
    colors[sampled] = np.clip(np.rint(total[sampled] / count[sampled, None]), 0, 255)
    return colors, int(sampled.sum())


# ---- point quality and filters -------------------------------------------------------------------------
@dataclass(frozen=True)
class PointQuality:
    """Per reconstructed point (P,): the number of inlier observations of its track, the mean reprojection
    error (px, through the project's camera; NaN without a calibration or a visible observation), the
    triangulation angle (deg, :func:`core.pipeline.multi_view.sequence.triangulation_angles_deg`) and the
    distance (world units) from the median of the valid camera centres."""

    track_length: np.ndarray
    error_px: np.ndarray
    angle_deg: np.ndarray
    distance: np.ndarray


def point_quality(project: Project) -> PointQuality:
    """:class:`PointQuality` of the project's reconstructed points (ExportError without a reconstruction)."""
    from core.pipeline.multi_view.sequence import triangulation_angles_deg

    rec = require_reconstruction(project)
    X = np.asarray(rec.points3d, float).reshape(-1, 3)
    n_p = len(X)
    rows, pidx = _linked_observations(project, rec)
    images = project.points.image_column[rows].astype(np.int64)
    on_pose = np.asarray(rec.pose_valid, bool)[images] if len(images) else np.zeros(0, bool)
    rows, pidx, images = rows[on_pose], pidx[on_pose], images[on_pose]
    track_length = np.bincount(pidx, minlength=n_p)
    error = np.full(n_p, np.nan)
    if project.calibration is not None and len(rows):
        mean = _reprojection_errors(project.calibration, rec, images, pidx, project.points.obs[rows, 2:4])
        error = np.where(mean >= 0, mean, np.nan)
    centres = rec.camera_centres()
    angle = triangulation_angles_deg(X, pidx, images, centres)
    valid = centres[np.asarray(rec.pose_valid, bool)]
    origin = np.median(valid, axis=0) if len(valid) else np.zeros(3)
    return PointQuality(track_length, error, angle, np.linalg.norm(X - origin, axis=1))


@dataclass(frozen=True)
class PointFilter:
    """Which points to show or export: at least ``min_track_length`` inlier observations, a mean reprojection
    error of at most ``max_error_px`` (points without a measured error pass), a triangulation angle of at
    least ``min_angle_deg``, and among the nearest ``distance_percentile`` % of the points to the cameras.
    The default keeps every point."""

    min_track_length: int = 0
    max_error_px: float = math.inf
    min_angle_deg: float = 0.0
    distance_percentile: float = 100.0

    def __post_init__(self) -> None:
        if int(self.min_track_length) < 0:
            raise ExportError(f"min_track_length must be >= 0, got {self.min_track_length}")
        if not self.max_error_px > 0:
            raise ExportError(f"max_error_px must be > 0, got {self.max_error_px}")
        if not 0.0 <= self.min_angle_deg < 180.0:
            raise ExportError(f"min_angle_deg must be in [0, 180), got {self.min_angle_deg}")
        if not 0.0 < self.distance_percentile <= 100.0:
            raise ExportError(f"distance_percentile must be in (0, 100], got {self.distance_percentile}")

    @property
    def keeps_all(self) -> bool:
        return self == PointFilter()

    def mask(self, quality: PointQuality) -> np.ndarray:
        """(P,) bool: the points that pass."""
        keep = quality.track_length >= int(self.min_track_length)
        keep &= ~(quality.error_px > self.max_error_px)  # NaN passes
        keep &= quality.angle_deg >= self.min_angle_deg
        if self.distance_percentile < 100.0 and len(quality.distance):
            keep &= quality.distance <= np.percentile(quality.distance, self.distance_percentile)
        return keep


def _point_mask(project: Project, point_filter: PointFilter | None) -> np.ndarray:
    """(P,) bool of the points an export keeps (all without a filter)."""
    n_p = len(require_reconstruction(project).points3d)
    if point_filter is None or point_filter.keeps_all:
        return np.ones(n_p, bool)
    return point_filter.mask(point_quality(project))


# ---- camera glyphs ---------------------------------------------------------------------------------------
#: camera glyphs are at most this fraction of the median distance from a camera to its nearest
#: neighbour (a frustum reaches 1.6 x its scale from the centre: under half the gap), so that the
#: frusta of a dense sequence do not overlap into a star
GLYPH_SPACING = 0.25


def glyph_scale(rec: Reconstruction) -> float:
    """A length for camera glyphs: a tenth of the robust extent (5th to 95th percentile) of the points and camera
    centres, and at most GLYPH_SPACING times the median nearest-neighbour distance of the camera centres."""
    centres = rec.camera_centres()[rec.pose_valid]
    pts = np.vstack([rec.points3d, centres]) if len(rec.points3d) else centres
    if len(pts) < 2:
        return 0.1
    lo, hi = np.percentile(pts, [5, 95], axis=0)
    extent = float(np.linalg.norm(hi - lo))
    scale = 0.1 * extent if extent > 0 else 0.1
    if len(centres) >= 2:
        d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
        np.fill_diagonal(d, np.inf)
        spacing = float(np.median(d.min(axis=1)))
        if spacing > 0:
            scale = min(scale, GLYPH_SPACING * spacing)
    return scale


def frustum_vertices(rec: Reconstruction, scale: float) -> np.ndarray:
    """(n_valid, 5, 3) world points of each valid camera's frustum: the centre C = -R^T t, then the corners of a
    4:3 rectangle ``scale`` along the optical axis (+z), in the order x-y- , x+y-, x+y+, x-y+."""
    valid = np.asarray(rec.pose_valid, bool)
    R, t = rec.rotations()[valid], rec.translations()[valid]
    corners_cam = scale * np.array([[-1, -0.75, 1], [1, -0.75, 1], [1, 0.75, 1], [-1, 0.75, 1.0]])
    corners = np.einsum("nji,kj->nki", R, corners_cam) - np.einsum("nji,nj->ni", R, t)[:, None]
    return np.concatenate([rec.camera_centres()[valid][:, None], corners], axis=1)


#: the eight edges of a frustum over :func:`frustum_vertices` (apex to each corner, then the rectangle)
FRUSTUM_EDGES = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]])


# ---- PLY ------------------------------------------------------------------------------------------
PLY_VERTEX_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"),
                             ("green", "u1"), ("blue", "u1"), ("is_camera", "u1"),
                             ("track_id", "<i4"), ("image_index", "<i4")])
PLY_EDGE_DTYPE = np.dtype([("vertex1", "<i4"), ("vertex2", "<i4"), ("track_id", "<i4")])
_PLY_TYPES = {"<f8": "double", "|u1": "uchar", "<i4": "int"}


def _int32(values: np.ndarray, what: str) -> np.ndarray:
    values = np.asarray(values, np.int64)
    if len(values) and (values.max() > _INT32_MAX or values.min() < -1):
        bad = values[(values > _INT32_MAX) | (values < -1)][0]
        raise ExportError(f"{what} do not fit a PLY int (range -1 .. {_INT32_MAX}), e.g. {bad}")
    return values.astype(np.int32)


def write_ply(project: Project, path: str | Path, colors: np.ndarray | None = None,
              n_from_images: int = 0, point_filter: PointFilter | None = None) -> ExportSummary:
    """Write the reconstruction's 3D points (P, 3) (coloured, see :func:`track_colors`), the valid camera
    centres and the 3D line segments (L, 6) (two vertices and one ``edge`` each) to a binary PLY file, in the
    reconstruction's world frame (camera 0, first baseline 1). Given ``colors`` (P, 3) uint8 RGB (else sampled
    from the images), ``n_from_images`` says how many of them came from the images (the header says so).
    ``point_filter`` keeps only the points that pass it. Returns an :class:`ExportSummary`; ExportError
    without a reconstruction."""
    rec = require_reconstruction(project)
    path = Path(path)
    if colors is None:
        colors, n_from_images = track_colors(project)
    colors = np.asarray(colors, np.uint8).reshape(-1, 3)
    keep = _point_mask(project, point_filter)
    if not keep.all():
        n_from_images = min(int(n_from_images), int(keep.sum()))
    cam_index = np.flatnonzero(rec.pose_valid)
    centres = rec.camera_centres()[cam_index]
    segments = np.asarray(rec.lines3d, float).reshape(-1, 6)
    points = np.asarray(rec.points3d, float).reshape(-1, 3)[keep]
    n_p, n_c, n_l = len(points), len(cam_index), len(segments)
    vertices = np.zeros(n_p + n_c + 2 * n_l, PLY_VERTEX_DTYPE)
    xyz = np.vstack([points, centres, segments.reshape(-1, 3)])
    for k, name in enumerate("xyz"):
        vertices[name] = xyz[:, k]
    rgb = np.vstack([colors[keep], np.tile(np.array(CAMERA_RGB, np.uint8), (n_c, 1)),
                     np.tile(np.array(LINE_RGB, np.uint8), (2 * n_l, 1))])
    for k, name in enumerate(("red", "green", "blue")):
        vertices[name] = rgb[:, k]
    vertices["is_camera"][n_p:n_p + n_c] = 1
    vertices["track_id"] = np.concatenate([
        _int32(rec.point_track_ids, f"output {path}: {_where(project)}: point_track_ids")[keep],
        np.full(n_c, -1, np.int32),
        np.repeat(_int32(rec.line_track_ids, f"output {path}: {_where(project)}: line_track_ids"), 2)])
    vertices["image_index"] = np.concatenate([np.full(n_p, -1, np.int32), cam_index, np.full(2 * n_l, -1, np.int32)])
    header = ["ply", "format binary_little_endian 1.0",
              f"comment OmniSfM export of project {_comment_text(project.name)}",
              f"comment the first {n_p} vertices are the 3D points (is_camera = 0, colour sampled "
              f"from the images for {n_from_images} of them), track_id = their track",
              f"comment the next {n_c} vertices are the camera centres: is_camera = 1, "
              f"colour {CAMERA_RGB[0]} {CAMERA_RGB[1]} {CAMERA_RGB[2]}, image_index = their image"]
    if n_l:
        header.append(f"comment the last {2 * n_l} vertices are the end points of the {n_l} 3D line segments "
                      f"(colour {LINE_RGB[0]} {LINE_RGB[1]} {LINE_RGB[2]}, track_id = their line track), joined "
                      f"by the edge elements")
    header.append(f"element vertex {len(vertices)}")
    header += [f"property {_PLY_TYPES[vertices.dtype[name].str]} {name}"
               for name in vertices.dtype.names]
    edges = np.zeros(n_l, PLY_EDGE_DTYPE)
    if n_l:
        first = n_p + n_c + 2 * np.arange(n_l)
        edges["vertex1"], edges["vertex2"] = first, first + 1
        edges["track_id"] = _int32(rec.line_track_ids, f"output {path}: {_where(project)}: line_track_ids")
        header.append(f"element edge {n_l}")
        header += [f"property {_PLY_TYPES[edges.dtype[name].str]} {name}" for name in edges.dtype.names]
    header += ["end_header", ""]
    data = "\n".join(header).encode("ascii") + vertices.tobytes() + edges.tobytes()
    _write(path, lambda f: f.write(data), binary=True)
    return ExportSummary((path,), n_p, n_c, n_l, f"{n_from_images} point colours from the images")


# ---- OBJ ------------------------------------------------------------------------------------------
def _rows_text(fmt: str, values: np.ndarray) -> str:
    """Format each row of ``values`` with ``fmt`` (one C-level formatting call), one per line."""
    values = np.asarray(values)
    if len(values) == 0:
        return ""
    width = values.shape[1]
    flat = values.reshape(-1).tolist()
    return ((fmt + "\n") * (len(flat) // width)) % tuple(flat)


def _obj_vertices(xyz: np.ndarray, rgb) -> str:
    """``v x y z r g b`` lines of points (N, 3) with colours (N, 3) or (3,) uint8, written in [0, 1]."""
    rgb = np.broadcast_to(np.asarray(rgb, float) / 255.0, (len(xyz), 3))
    return _rows_text("v %.17g %.17g %.17g %.6g %.6g %.6g", np.column_stack([xyz, rgb]))


def write_obj(project: Project, path: str | Path, colors: np.ndarray | None = None, cameras: bool = False,
              point_filter: PointFilter | None = None) -> ExportSummary:
    """Write an MTL-free Wavefront OBJ file (world frame of the reconstruction): the points (P, 3) as
    ``v x y z r g b`` (``colors`` (P, 3) uint8 RGB, default :func:`track_colors`), each 3D line segment (L, 6)
    as two ``v`` and one ``l``, and with ``cameras`` each valid camera as a frustum (:func:`frustum_vertices`
    at :func:`glyph_scale`: five ``v``, eight ``l``). ``point_filter`` keeps only the points that pass it.
    Returns an :class:`ExportSummary`."""
    rec = require_reconstruction(project)
    path = Path(path)
    if colors is None:
        colors, _ = track_colors(project)
    keep = _point_mask(project, point_filter)
    colors = np.asarray(colors, np.uint8).reshape(-1, 3)[keep]
    points = np.asarray(rec.points3d, float).reshape(-1, 3)[keep]
    segments = np.asarray(rec.lines3d, float).reshape(-1, 6)
    n_p, n_l = len(points), len(segments)
    frusta = frustum_vertices(rec, glyph_scale(rec)) if cameras else np.zeros((0, 5, 3))
    n_c = len(frusta)
    first = n_p + 1 + 2 * np.arange(n_l)
    cam_first = n_p + 2 * n_l + 1 + 5 * np.arange(n_c)
    parts = [f"# OmniSfM export of project {_comment_text(project.name)}\n"
             f"# {n_p} points (vertices 1..{n_p}, v x y z r g b with colours in [0, 1]), {n_l} line segments "
             f"(two vertices each, then l), {n_c} camera frusta (five vertices each: centre, four corners)\n",
             "o points\n", _obj_vertices(points, colors)]
    if n_l:
        parts += ["o lines\n", _obj_vertices(segments.reshape(-1, 3), LINE_RGB),
                  _rows_text("l %d %d", np.column_stack([first, first + 1]))]
    if n_c:
        edges = (cam_first[:, None, None] + FRUSTUM_EDGES[None]).reshape(-1, 2)
        parts += ["o cameras\n", _obj_vertices(frusta.reshape(-1, 3), CAMERA_RGB), _rows_text("l %d %d", edges)]
    text = "".join(parts)
    _write(path, lambda f: f.write(text))
    return ExportSummary((path,), n_p, n_c, n_l)


def write_segments(project: Project, path: str | Path) -> ExportSummary:
    """Write the reconstruction's 3D line segments as plain text, one per line: ``track_id X0 Y0 Z0 X1 Y1 Z1``
    (world frame of the reconstruction), after ``#`` comment lines naming the project and the columns."""
    rec = require_reconstruction(project)
    path = Path(path)
    segments = np.asarray(rec.lines3d, float).reshape(-1, 6)
    rows = np.column_stack([np.asarray(rec.line_track_ids, float), segments]) if len(segments) else np.zeros((0, 7))
    text = (f"# OmniSfM 3D line segments of project {_comment_text(project.name)}: {len(segments)}\n"
            "# track_id X0 Y0 Z0 X1 Y1 Z1 (end points, world frame of the reconstruction)\n"
            + _rows_text("%d %.17g %.17g %.17g %.17g %.17g %.17g", rows))
    _write(path, lambda f: f.write(text))
    return ExportSummary((path,), 0, 0, len(segments))


# ---- COLMAP text model ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ColmapCamera:
    """The OPENCV_FISHEYE approximation: params (fx, fy, cx, cy, k1..k4) in COLMAP pixels, the
    rotation ``cam_from_opencv`` (3, 3), the dropped skew (px), the fit error (deg)."""

    params: np.ndarray
    cam_from_opencv: np.ndarray
    skew: float
    rms_deg: float
    theta_max_deg: float


def colmap_camera(camera: Camera) -> ColmapCamera:
    """COLMAP's OPENCV_FISHEYE parameters for ``camera`` (see the module docstring)."""
    from core.cameras.opencv_fisheye import cam_from_opencv, to_opencv_fisheye

    K, D, rms_deg = to_opencv_fisheye(camera)
    params = np.array([K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_OFFSET,
                       K[1, 2] + COLMAP_PIXEL_OFFSET, *D], float)
    return ColmapCamera(params, cam_from_opencv(K), float(K[0, 1]), float(rms_deg),
                        camera.fov_deg() / 2.0)


def _reprojection_errors(camera: Camera, rec: Reconstruction, images: np.ndarray,
                         pidx: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Mean reprojection error (px) per point (P,) over its observations, -1 where none is visible."""
    R, t = rec.rotations()[images], rec.translations()[images]
    X_cam = np.einsum("nij,nj->ni", R, rec.points3d[pidx]) + t
    pixels, visible = camera.rays_to_pixels(X_cam) if len(X_cam) else (np.zeros((0, 2)),
                                                                       np.zeros(0, bool))
    err = np.linalg.norm(pixels - xy, axis=1)
    n_p = len(rec.points3d)
    total = np.bincount(pidx[visible], err[visible], minlength=n_p)
    count = np.bincount(pidx[visible], minlength=n_p)
    return np.where(count > 0, total / np.maximum(count, 1), -1.0)


def colmap_texts(project: Project, colors: np.ndarray | None = None) -> dict[str, str]:
    """The three files of the COLMAP text model, name -> content."""
    rec = require_reconstruction(project)
    camera = require_calibration(project)
    cam = colmap_camera(camera)
    if colors is None:
        colors, _ = track_colors(project)
    colors = np.asarray(colors, np.uint8).reshape(-1, 3)
    valid = np.flatnonzero(rec.pose_valid)
    sizes = sorted({tuple(int(v) for v in project.images[i].size) for i in valid})
    camera_id = {size: k + 1 for k, size in enumerate(sizes)}

    # cameras.txt
    cam_lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(sizes)}",
        f"# OmniSfM: the project camera ({camera.model.name}, field of view "
        f"{2 * cam.theta_max_deg:.1f} deg) has no COLMAP model; OPENCV_FISHEYE is its least-squares "
        f"Kannala-Brandt fit, rms {cam.rms_deg:.4g} deg over the view field, VALID ONLY BELOW 90 DEG "
        "off axis (COLMAP projects x/z, y/z)",
        f"# OmniSfM: skew {cam.skew:.6g} px dropped (OPENCV_FISHEYE has none); pixel centres at "
        "+0.5 (COLMAP convention)"]
    p = cam.params
    for size in sizes:
        cam_lines.append(f"{camera_id[size]} OPENCV_FISHEYE {size[0]} {size[1]} "
                         + " ".join(f"{v:.17g}" for v in p))

    # links between observations and points
    obs = project.points.obs
    rows, pidx = _linked_observations(project, rec)
    linked_point = np.full(len(obs), -1, np.int64)
    linked_point[rows] = pidx
    on_valid = np.isin(project.points.image_column, valid)
    order = np.lexsort((project.points.track_column, project.points.image_column))
    order = order[on_valid[order]]  # observations of written images, by image then track id
    img_of = project.points.image_column[order]
    starts = np.searchsorted(img_of, valid)
    ends = np.searchsorted(img_of, valid, side="right")
    point2d_idx = np.arange(len(order)) - np.repeat(starts, ends - starts)

    # images.txt
    R_cv = np.einsum("ji,njk->nik", cam.cam_from_opencv, rec.rotations()[valid])
    t_cv = rec.translations()[valid] @ cam.cam_from_opencv  # cam_from_opencv^T t
    quats = quaternion_from_matrix(R_cv)
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(valid)}, mean observations per image: "
        f"{len(order) / max(len(valid), 1):.6g}",
        "# OmniSfM: world-to-camera poses (X_cam = R X_world + t) of the OPENCV_FISHEYE frame; "
        "IMAGE_ID = image index + 1, POINT3D_ID = point index + 1"]
    for k, i in enumerate(valid):
        size = tuple(int(v) for v in project.images[i].size)
        name = project.images[i].path
        q, t = quats[k], t_cv[k]
        img_lines.append(f"{i + 1} " + " ".join(f"{v:.17g}" for v in (*q, *t))
                         + f" {camera_id[size]} {name}")
        sel = order[starts[k]:ends[k]]
        table = np.column_stack([obs[sel, 2] + COLMAP_PIXEL_OFFSET, obs[sel, 3] + COLMAP_PIXEL_OFFSET,
                                 np.where(linked_point[sel] >= 0, linked_point[sel] + 1, -1)])
        img_lines.append(_rows_text("%.17g %.17g %d", table).replace("\n", " ").rstrip())

    # points3D.txt
    linked = linked_point[order] >= 0
    link_obs = order[linked]
    link_point = linked_point[link_obs]
    link_image = project.points.image_column[link_obs]
    link_idx = point2d_idx[linked]
    errors = _reprojection_errors(camera, rec, link_image, link_point, obs[link_obs, 2:4])
    by_point = np.argsort(link_point, kind="stable")
    n_p = len(rec.points3d)
    bounds = np.searchsorted(link_point[by_point], np.arange(n_p + 1))
    track_pairs = np.column_stack([link_image[by_point] + 1, link_idx[by_point]])
    mean_track = len(link_obs) / max(n_p, 1)
    pt_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {n_p}, mean track length: {mean_track:.6g}",
        "# OmniSfM: ERROR = mean reprojection error (px) through the project's own camera model"]
    X = np.asarray(rec.points3d, float)
    for j in range(n_p):
        head = (f"{j + 1} {X[j, 0]:.17g} {X[j, 1]:.17g} {X[j, 2]:.17g} "
                f"{colors[j, 0]} {colors[j, 1]} {colors[j, 2]} {errors[j]:.17g}")
        pairs = track_pairs[bounds[j]:bounds[j + 1]]
        pt_lines.append(head + (" " + _rows_text("%d %d", pairs).replace("\n", " ").rstrip()
                                if len(pairs) else ""))
    return {"cameras.txt": "\n".join(cam_lines) + "\n", "images.txt": "\n".join(img_lines) + "\n",
            "points3D.txt": "\n".join(pt_lines) + "\n"}


def _colmap_bytes(project: Project, texts: dict[str, str]) -> dict[str, bytes]:
    """The COLMAP texts encoded as UTF-8; a name that came from a file name of bytes that are not UTF-8
    (held as surrogate escapes) is written as those bytes, so that it names the file on disk. A name that
    cannot be encoded at all is an ExportError naming the image."""
    try:
        return {name: text.encode("utf-8", "surrogateescape") for name, text in texts.items()}
    except UnicodeEncodeError:
        for i, im in enumerate(project.images):
            try:
                im.path.encode("utf-8", "surrogateescape")
            except UnicodeEncodeError as exc:
                raise ExportError(f"{_where(project)}: images[{i}].path {im.path!r} cannot be written as a "
                                  f"COLMAP image name: {exc.reason}") from None
        raise


def write_colmap(project: Project, folder: str | Path,
                 colors: np.ndarray | None = None) -> ExportSummary:
    """Write ``cameras.txt``, ``images.txt``, ``points3D.txt`` into ``folder`` (created if needed,
    its parent must exist); ``colors`` (P, 3) default to :func:`track_colors`.

    Whole or not at all: every text is made and encoded before anything is written; a new folder is
    written as a temporary sibling and renamed into place, files of an existing folder are each replaced
    atomically (a failure removes the files this call added)."""
    folder = Path(folder)
    data = _colmap_bytes(project, colmap_texts(project, colors))  # all computed before anything is written
    if folder.exists() and not folder.is_dir():
        raise ExportError(f"output {folder}: is a file, not a folder")
    if not folder.parent.is_dir():
        raise ExportError(f"output {folder}: folder {folder.parent} does not exist")
    target, staging = folder, None
    if not folder.exists():
        staging = folder.parent / f".{folder.name}.{os.getpid()}.tmp"
        shutil.rmtree(staging, ignore_errors=True)
        folder = staging
    written = []
    try:
        folder.mkdir(exist_ok=True)
        for name in COLMAP_FILES:
            if not (folder / name).exists():
                written.append(folder / name)
            _write(folder / name, lambda f, b=data[name]: f.write(b), binary=True)
        if staging is not None:
            os.rename(staging, target)
    except BaseException as exc:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        for path in written:
            path.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ExportError(f"output {target}: cannot be written: {os_reason(exc)}") from None
        raise
    rec = project.reconstruction
    return ExportSummary(tuple(target / name for name in COLMAP_FILES), len(rec.points3d),
                         int(np.sum(rec.pose_valid)), 0)


# ---- calibration JSON -------------------------------------------------------------------------------
def calibration_json(project: Project) -> dict:
    """``{"camera": camera dict, "theta_of_r": [[r, theta], ...] (64), "fov_deg": float,
    "image_size": [W, H]}`` (the RESULT.json keys of the contract)."""
    camera = require_calibration(project)
    doc = {"camera": camera.to_dict(), "theta_of_r": camera.theta_of_r_table(64).tolist(),
           "fov_deg": camera.fov_deg()}
    if project.images:
        doc["image_size"] = [int(v) for v in project.images[0].size]
    return doc


def opencv_fisheye_json(project: Project) -> dict:
    """``{"model": "opencv_fisheye", "K": 3x3, "D": [k1..k4], "image_size": [W, H], "rms_deg",
    "valid_below_deg": 90, "cam_from_opencv": 3x3, "fov_deg"}`` for ``cv2.fisheye`` (our pixel
    convention: (0, 0) is the centre of the top-left pixel)."""
    from core.cameras.opencv_fisheye import cam_from_opencv, to_opencv_fisheye

    camera = require_calibration(project)
    K, D, rms_deg = to_opencv_fisheye(camera)
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D)) and math.isfinite(rms_deg)):
        raise ExportError(f"{_where(project)}: calibration: the OpenCV fish-eye fit failed")
    doc = {"model": "opencv_fisheye", "K": K.tolist(), "D": D.tolist(), "rms_deg": float(rms_deg),
           "valid_below_deg": 90.0, "cam_from_opencv": cam_from_opencv(K).tolist(),
           "fov_deg": camera.fov_deg(),
           "note": "cv2.fisheye maps only rays less than 90 deg off axis; rms_deg is the fit error "
                   "of the Kannala-Brandt polynomial over the whole view field"}
    if project.images:
        doc["image_size"] = [int(v) for v in project.images[0].size]
    return doc


def _write_json(path: Path, doc: dict) -> ExportSummary:
    path = _output_path(path)
    try:
        atomic_write_json(path, doc)
    except OSError as exc:
        raise ExportError(f"output {path}: cannot be written: {exc}") from None
    except ValueError as exc:  # NaN refused
        raise ExportError(f"output {path}: holds a non-finite number: {exc}") from None
    return ExportSummary((path,))


def write_calibration_json(project: Project, path: str | Path) -> ExportSummary:
    """Write :func:`calibration_json` atomically."""
    return _write_json(Path(path), calibration_json(project))


def write_opencv_fisheye_json(project: Project, path: str | Path) -> ExportSummary:
    """Write :func:`opencv_fisheye_json` atomically."""
    return _write_json(Path(path), opencv_fisheye_json(project))


# ---- camera rigs: COLMAP's rig configuration, OpenCV stereo calibration ------------------------------
#: the file COLMAP's ``rig_configurator`` reads (COLMAP 3.12+, ``--rig_config_path``)
RIG_CONFIG_FILE = "rig_config.json"
#: the widest lens an OpenCV (cv2.fisheye) stereo calibration describes: it maps rays under 90 deg off axis only
OPENCV_STEREO_MAX_FOV_DEG = 180.0


def require_calibrated_rig(project: Project) -> Rig:
    """The project's rig when every sensor has its camera; ExportError naming the sensor otherwise."""
    rig = project.rig
    if rig is None:
        raise ExportError(f"{_where(project)}: has no camera rig (calibrate one: omnisfm reconstruct FOLDER --rig ...)")
    missing = [s.name for s in rig.sensors if s.camera is None]
    if missing:
        raise ExportError(f"{_where(project)}: rig sensor {missing[0]!r} has no calibration yet")
    return rig


def _opencv_rig(rig: Rig) -> tuple[list[ColmapCamera], list[tuple[np.ndarray, np.ndarray]]]:
    """Per sensor its OPENCV_FISHEYE camera and (R, t) of opencv_k_from_opencv_0: X_cv_k = R X_cv_0 + t, the
    rig frame being sensor 0's OpenCV frame (R = C_k^T R_k C_0, t = C_k^T t_k with C = cam_from_opencv)."""
    cams = [colmap_camera(s.camera) for s in rig.sensors]
    C0 = cams[0].cam_from_opencv
    poses = [(c.cam_from_opencv.T @ s.sensor_from_rig.R @ C0, c.cam_from_opencv.T @ s.sensor_from_rig.t)
             for s, c in zip(rig.sensors, cams)]
    return cams, poses


def _image_prefix(project: Project, rig: Rig, k: int) -> str:
    """The image-name prefix COLMAP gives sensor k's images: ``"<name>/"`` for a shared frame file (whose sensor
    images :func:`write_colmap_rig` cuts out into that folder), else the common prefix of the sensor's files."""
    if rig.layout in SHARED_FILE_LAYOUTS:
        return f"{rig.sensors[k].name}/"
    prefix = os.path.commonprefix([f.files[k] for f in project.rig_frames])
    others = [f.files[j] for f in project.rig_frames for j in range(len(rig.sensors)) if j != k]
    clash = next((f for f in others if f.startswith(prefix)), None)
    if not prefix or clash is not None:
        raise ExportError(f"{_where(project)}: rig sensor {rig.sensors[k].name!r}: its files share no name prefix "
                          f"that no other sensor's file has ({clash or 'no common prefix'}); COLMAP's rig "
                          f"configuration tells the sensors apart by prefix")
    return prefix


def colmap_rig_config(project: Project) -> list[dict]:
    """COLMAP's rig configuration (``rig_config.json``): ``[{"cameras": [{"image_prefix", "ref_sensor": true
    (sensor 0) | "cam_from_rig_rotation": [QW, QX, QY, QZ], "cam_from_rig_translation": [3] (the rig's unit),
    "camera_model_name": "OPENCV_FISHEYE", "camera_params": [fx, fy, cx, cy, k1..k4] (COLMAP pixels)}, ...]}]``,
    in the OpenCV camera frames and pixel origin of the COLMAP text export (module docstring)."""
    rig = require_calibrated_rig(project)
    cams, poses = _opencv_rig(rig)
    out = []
    for k, (cam, (R, t)) in enumerate(zip(cams, poses)):
        entry = {"image_prefix": _image_prefix(project, rig, k), "camera_model_name": "OPENCV_FISHEYE",
                 "camera_params": [float(v) for v in cam.params]}
        if k == 0:
            entry["ref_sensor"] = True
        else:
            entry["cam_from_rig_rotation"] = [float(v) for v in quaternion_from_matrix(R)]
            entry["cam_from_rig_translation"] = [float(v) for v in t]
        out.append(entry)
    return [{"cameras": out}]


def write_colmap_rig(project: Project, folder: str | Path) -> ExportSummary:
    """Write :func:`colmap_rig_config` as ``folder/rig_config.json`` (``folder`` created if needed, its parent must
    exist) and, for a shared frame file, each sensor's image of every frame as ``folder/<sensor>/<frame file
    name>`` (its region cut out, lossless PNG: COLMAP reads one image per sensor). Each file atomically."""
    import cv2

    from core.io.images import read_image
    from core.scene.rig import sensor_image

    folder = Path(folder)
    doc = colmap_rig_config(project)
    if not folder.parent.is_dir():
        raise ExportError(f"output {folder}: folder {folder.parent} does not exist")
    rig = project.rig
    paths = []
    try:
        folder.mkdir(exist_ok=True)
        if rig.layout in SHARED_FILE_LAYOUTS:
            for frame in project.rig_frames:
                image = read_image(Path(project.folder) / frame.files[0])
                for sensor in rig.sensors:
                    (folder / sensor.name).mkdir(exist_ok=True)
                    ok, data = cv2.imencode(".png", np.ascontiguousarray(sensor_image(image, sensor)))
                    if not ok:
                        raise ExportError(f"output {folder}: the image of sensor {sensor.name!r} of {frame.files[0]} "
                                          f"cannot be encoded")
                    path = folder / sensor.name / (Path(frame.files[0]).stem + ".png")
                    _write(path, lambda f, b=data.tobytes(): f.write(b), binary=True)
                    paths.append(path)
        summary = _write_json(folder / RIG_CONFIG_FILE, doc)
    except OSError as exc:
        raise ExportError(f"output {folder}: cannot be written: {os_reason(exc)}") from None
    return ExportSummary(summary.paths + tuple(paths), 0, len(rig.sensors), 0)


def opencv_stereo_yaml(project: Project) -> str:
    """The rig's two lenses as an OpenCV stereo calibration (the names of ``cv2.fisheye.stereoCalibrate``), YAML
    text of ``cv2.FileStorage``: ``image_width``, ``image_height`` (sensor 0's region, px), ``K1``, ``D1``, ``K2``,
    ``D2`` (cv2.fisheye K 3x3, D 4x1, our pixel origin), ``R`` (3x3), ``T`` (3x1, the rig's unit): X_2 = R X_1 + T
    in the OpenCV camera frames, ``rms_deg_1``, ``rms_deg_2`` (the Kannala-Brandt fits' error), ``fov_deg_1``,
    ``fov_deg_2``. ExportError for a rig of other than two lenses, or a lens of :data:`OPENCV_STEREO_MAX_FOV_DEG`
    or more (named with its field)."""
    import cv2

    from core.cameras.opencv_fisheye import to_opencv_fisheye

    rig = require_calibrated_rig(project)
    if len(rig.sensors) != 2:
        raise ExportError(f"{_where(project)}: an OpenCV stereo calibration holds two lenses, the rig has "
                          f"{len(rig.sensors)}")
    for s in rig.sensors:
        fov = s.camera.fov_deg()
        if fov >= OPENCV_STEREO_MAX_FOV_DEG:
            raise ExportError(f"{_where(project)}: rig sensor {s.name!r} sees {fov:.1f} deg; an OpenCV stereo "
                              f"calibration (cv2.fisheye) maps rays under 90 deg off axis only, so lenses of "
                              f"{OPENCV_STEREO_MAX_FOV_DEG:g} deg or more are not exported (use --colmap-rig or "
                              f"RESULT.json's rig)")
    fits = [to_opencv_fisheye(s.camera) for s in rig.sensors]
    _, poses = _opencv_rig(rig)
    fs = cv2.FileStorage(".yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    w, h = rig.sensors[0].size
    fs.write("image_width", int(w))
    fs.write("image_height", int(h))
    for k, (K, D, rms) in enumerate(fits, start=1):
        fs.write(f"K{k}", np.asarray(K, np.float64))
        fs.write(f"D{k}", np.asarray(D, np.float64).reshape(4, 1))
    fs.write("R", np.asarray(poses[1][0], np.float64))
    fs.write("T", np.asarray(poses[1][1], np.float64).reshape(3, 1))
    for k, ((_, _, rms), s) in enumerate(zip(fits, rig.sensors), start=1):
        fs.write(f"rms_deg_{k}", float(rms))
        fs.write(f"fov_deg_{k}", float(s.camera.fov_deg()))
    return fs.releaseAndGetString()


def write_opencv_stereo_yaml(project: Project, path: str | Path) -> ExportSummary:
    """Write :func:`opencv_stereo_yaml` atomically."""
    path = _output_path(Path(path))
    text = opencv_stereo_yaml(project)
    try:
        atomic_write(path, lambda f: f.write(text))
    except OSError as exc:
        raise ExportError(f"output {path}: cannot be written: {os_reason(exc)}") from None
    return ExportSummary((path,), 0, 2, 0)

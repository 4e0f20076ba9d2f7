"""The 3D pane: a pyvistaqt ``QtInteractor`` inside our window showing a reconstruction.

One mapping from model item type to VTK actor (:data:`ACTOR_BUILDERS`), one actor per type (a
single PolyData each, so 100 000 points stay one actor with per-point colours): 3D points
(coloured by their image colour, reprojection error or track length, with a colour bar), cameras
(frusta at the valid poses, cam_from_world [R|t], centre C = -R^T t, sized to the scene by
:func:`core.io.export.glyph_scale`), their axes (x red, y green, z blue), their fields of view (a
cone of half-angle theta_max up to 89 deg, a spherical cap of angular radius theta_max beyond 90 deg),
3D line segments, a camera rig as one body per frame (its lenses' frusta joined by the baselines,
:func:`rig_body_segments`), and the world axes with a ground grid in the scene's dominant plane (when one plane
holds at least :data:`PLANE_MIN_FRACTION` of the points). With nothing reconstructed it shows the
world axes.

Two toolbars: the first resets the view, shows or hides each kind (:data:`KINDS`) and sets the point
size; the second holds the render filters (:class:`core.io.export.PointFilter`: minimum track length,
maximum reprojection error, minimum triangulation angle, distance percentile) with the live count of
the points shown, and the colouring. The default view frames the cameras and the bulk of the shown
points (:func:`view_bounds`); the wheel zooms towards the cursor; hovering a camera shows its image
name. A left click (without dragging) on a point highlights it and emits ``point_picked(track_id)``; on a line
segment (no point there) it highlights the segment and emits ``line_picked(line_track_id)``;
:meth:`SceneView.highlight_track` highlights from outside (a table, an image view).
:meth:`SceneView.save_screenshot` writes the pane to PNG. Always ``close()`` it: that releases the
render window (pyvistaqt's tests embed and close it the same way).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyvista as pv
from pyvistaqt import QtInteractor
from PySide6.QtCore import Signal
from PySide6.QtGui import QAction, QCursor
from PySide6.QtWidgets import (QComboBox, QDoubleSpinBox, QFormLayout, QLabel, QMenu, QSpinBox, QToolBar,
                               QToolButton, QToolTip, QVBoxLayout, QWidget, QWidgetAction)

from core.io.export import FRUSTUM_EDGES, PointFilter, PointQuality, frustum_vertices, glyph_scale
from core.robust.ransac import RansacOptions, ransac
from core.scene.project import Reconstruction

CAMERA_COLOR = "orange"
LINE_COLOR = "deepskyblue"
FIELD_COLOR = "yellow"
GRID_COLOR = "#6a6a6a"
BACKGROUND_COLOR = "#202020"
HIGHLIGHT_COLOR = "magenta"
#: a camera rig's bodies: its lenses' frusta joined by the baselines, one body per frame
RIG_COLOR = "#ff5a36"
#: a rig body's frusta are at most this fraction of its baseline deep, so that the lenses stay apart on screen
RIG_FRUSTUM_FRACTION = 0.25
AXIS_RGB = np.array([[230, 40, 40], [40, 200, 40], [60, 90, 255]], np.uint8)
#: the cameras' line actors are drawn in front of everything (in a room of 3D line segments the frusta were lost
#: behind them): VTK's coincident-topology line offset, in units of the depth buffer's resolution, moved by more
#: than the whole depth range. Measured under xvfb (1920x1080, Mesa): three frusta in a cage of 400 segments kept
#: 17 % of their pixels with 3 px lines, 54 % with 1 px lines, 98 % with this offset (3 px lines; 101 % at 2 px)
CAMERAS_ON_TOP_UNITS = -66000.0
#: the 3D line segments' width (px); 3 px lines hid the points and cameras of line-heavy real scenes
LINE_WIDTH = 2
#: a cone is drawn up to this half-angle; a wider field of view gets a spherical cap
MAX_CONE_DEG = 89.0
#: the kinds the user can show or hide, and the actors of each
KINDS = {"points": ("points",), "lines": ("lines",), "cameras": ("cameras", "camera_axes", "rig_bodies"),
         "fields": ("view_cones",), "grid": ("world_axes", "ground_grid")}
KIND_LABELS = {"points": "Points", "lines": "Lines", "cameras": "Cameras", "fields": "Fields of view",
               "grid": "Axes, grid"}
#: how the points are coloured: key -> (menu text, PointQuality field or None for the image colour)
COLOR_MODES = {"image": ("Image colour", None), "error": ("Error (px)", "error_px"),
               "track": ("Track length", "track_length")}
#: a click within this many pixels of a point's centre picks it (or the point size, if larger)
PICK_RADIUS_PX = 6.0
#: hovering within this many pixels of a camera centre shows its image name
HOVER_RADIUS_PX = 12.0
DEFAULT_POINT_SIZE = 4
#: the points' image colours are shown lifted to at least this grey level (of 255), in proportion: a point of a
#: black image region stays visible on the dark background (BACKGROUND_COLOR, 32; on the grey ocamcalib_fisheye2
#: images a third of the points were near black and could not be seen). The exports keep the true colours
POINT_COLOR_FLOOR = 90
#: up to this many points are drawn as shaded spheres; more as flat squares (a software renderer
#: drew 100k sphere impostors 4x slower)
SPHERES_MAX_POINTS = 20_000
SCREENSHOT_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: the default view frames the cameras and this percentage of the shown points nearest to them
FRAMING_PERCENTILE = 85.0
#: one wheel step zooms by this factor
WHEEL_ZOOM = 1.2
#: a ground grid is drawn when one plane holds at least this fraction of the shown points, within
#: PLANE_TOLERANCE times the framed extent
PLANE_MIN_FRACTION = 0.3
PLANE_TOLERANCE = 0.01
GRID_CELLS = 10


def _segments(starts: np.ndarray, ends: np.ndarray) -> pv.PolyData:
    """Line segments (N, 3) -> (N, 3) as one PolyData."""
    n = len(starts)
    pts = np.empty((2 * n, 3))
    pts[0::2], pts[1::2] = starts, ends
    cells = np.column_stack([np.full(n, 2), 2 * np.arange(n), 2 * np.arange(n) + 1]).ravel()
    return pv.PolyData(pts, lines=cells)


def _valid_poses(rec: Reconstruction) -> tuple[np.ndarray, np.ndarray]:
    """R (n, 3, 3) and t (n, 3) of the placed images' cam_from_world poses."""
    return rec.rotations()[rec.pose_valid], rec.translations()[rec.pose_valid]


def _to_world(R: np.ndarray, t: np.ndarray, X_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points (K, 3) of every cam_from_world pose R (n, 3, 3), t (n, 3) -> world (n, K, 3):
    R^T (X - t)."""
    return np.einsum("nji,nkj->nki", R, X_cam[None, :, :] - t[:, None, :])


def shown_colors(rgb: np.ndarray) -> np.ndarray:
    """Image colours (N, 3) uint8 as the 3D pane shows them: each channel mapped linearly from [0, 255] onto
    [:data:`POINT_COLOR_FLOOR`, 255] (black is a grey that stands out of the background; the order of brightness
    and the hues are kept)."""
    c = np.asarray(rgb, float)
    return np.round(POINT_COLOR_FLOOR + (255.0 - POINT_COLOR_FLOOR) * c / 255.0).astype(np.uint8)


def points_mesh(rec: Reconstruction, index: np.ndarray, quality: PointQuality | None = None,
                color_mode: str = "image") -> tuple[pv.PolyData, dict] | None:
    """The points ``rec.points3d[index]`` as one PolyData and its add_mesh options: RGB image colours, or a
    scalar (the :class:`PointQuality` field of ``color_mode``) through a colour map with a colour bar."""
    if color_mode not in COLOR_MODES:
        raise KeyError(f"unknown colouring {color_mode!r}; one of {', '.join(COLOR_MODES)}")
    if len(index) == 0:
        return None
    cloud = pv.PolyData(np.asarray(rec.points3d, float)[index])
    options = dict(point_size=DEFAULT_POINT_SIZE, render_points_as_spheres=len(index) <= SPHERES_MAX_POINTS)
    field = COLOR_MODES[color_mode][1]
    if field is None or quality is None:
        cloud.point_data["rgb"] = shown_colors(np.asarray(rec.point_colors, np.uint8)[index])
        return cloud, dict(options, scalars="rgb", rgb=True)
    values = np.asarray(getattr(quality, field), float)[index]
    title = COLOR_MODES[color_mode][0]
    cloud.point_data[title] = np.where(np.isfinite(values), values, np.nan)
    finite = values[np.isfinite(values)]
    hi = float(np.percentile(finite, 98)) if len(finite) else 1.0
    lo = float(finite.min()) if len(finite) else 0.0
    return cloud, dict(options, scalars=title, cmap="viridis", clim=(lo, max(hi, lo + 1e-9)),
                       nan_color="grey", scalar_bar_args=dict(title=title, vertical=True, position_x=0.88,
                                                              position_y=0.2, height=0.6, width=0.06,
                                                              fmt="%.3g", n_labels=4))


def _cameras(rec: Reconstruction, scale: float, theta_max: float | None = None):
    """Frusta (:func:`core.io.export.frustum_vertices`): apex at the centre, a 4:3 rectangle one ``scale``
    along the optical axis (+z)."""
    if not np.any(rec.pose_valid):
        return None
    frusta = frustum_vertices(rec, scale)  # (n, 5, 3)
    starts = frusta[:, FRUSTUM_EDGES[:, 0]].reshape(-1, 3)
    ends = frusta[:, FRUSTUM_EDGES[:, 1]].reshape(-1, 3)
    return _segments(starts, ends), dict(color=CAMERA_COLOR, line_width=2)


def _camera_axes(rec: Reconstruction, scale: float, theta_max: float | None = None):
    """Per camera three segments from the centre along its x, y, z axes (rows of R), RGB."""
    R, t = _valid_poses(rec)
    if len(R) == 0:
        return None
    ends = _to_world(R, t, 0.8 * scale * np.eye(3)).reshape(-1, 3)
    starts = np.repeat(rec.camera_centres()[rec.pose_valid], 3, axis=0)
    mesh = _segments(starts, ends)
    mesh.cell_data["rgb"] = np.tile(AXIS_RGB, (len(R), 1))
    return mesh, dict(scalars="rgb", rgb=True, line_width=3)


def field_glyph(theta_max: float, length: float, n_rim: int = 48, n_spokes: int = 8,
                n_arc: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Segments (starts (K, 3), ends (K, 3)) of a field-of-view glyph in the camera frame.

    Up to 90 deg: a cone of half-angle min(theta_max, 89 deg), slant ``length`` (spokes from the
    apex and the rim circle). Beyond: a spherical cap of radius ``length`` whose rim lies at
    theta_max off the optical axis (meridian arcs from the axis to the rim, and the rim).
    """
    wide = theta_max > math.radians(90.0)
    theta = theta_max if wide else min(theta_max, math.radians(MAX_CONE_DEG))

    def direction(th, phi):
        return np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi),
                         np.cos(th) * np.ones_like(phi)], axis=-1)

    phi = np.linspace(0, 2 * np.pi, n_rim + 1)
    rim = length * direction(theta, phi)
    starts, ends = [rim[:-1]], [rim[1:]]
    spokes = np.linspace(0, 2 * np.pi, n_spokes, endpoint=False)
    if wide:
        th = np.linspace(0, theta, n_arc + 1)
        arcs = length * direction(th[None, :], spokes[:, None])  # (spokes, n_arc + 1, 3)
        starts.append(arcs[:, :-1].reshape(-1, 3))
        ends.append(arcs[:, 1:].reshape(-1, 3))
    else:
        starts.append(np.zeros((n_spokes, 3)))
        ends.append(length * direction(theta, spokes))
    return np.concatenate(starts), np.concatenate(ends)


def _view_cones(rec: Reconstruction, scale: float, theta_max: float | None = None):
    R, t = _valid_poses(rec)
    if len(R) == 0 or theta_max is None or not theta_max > 0:
        return None
    s, e = field_glyph(float(theta_max), 0.7 * scale)
    return (_segments(_to_world(R, t, s).reshape(-1, 3), _to_world(R, t, e).reshape(-1, 3)),
            dict(color=FIELD_COLOR, line_width=1))


def _lines(rec: Reconstruction, scale: float, theta_max: float | None = None):
    if len(rec.lines3d) == 0:
        return None
    L = np.asarray(rec.lines3d, float)
    return _segments(L[:, :3], L[:, 3:]), dict(color=LINE_COLOR, line_width=LINE_WIDTH)


def _draw_on_top(actor) -> None:
    """Draw the line actor ``actor`` in front of the other actors (:data:`CAMERAS_ON_TOP_UNITS`). VTK's resolve
    mode is one setting for every mapper; the other actors keep their relative offsets of 0."""
    mapper = actor.GetMapper()
    mapper.SetResolveCoincidentTopologyToPolygonOffset()
    mapper.SetRelativeCoincidentTopologyLineOffsetParameters(0.0, CAMERAS_ON_TOP_UNITS)


class PlaneEstimator:
    """Planes through 3 of the points (N, 3) for :func:`core.robust.ransac.ransac`: a model is (unit normal
    (3,), offset d) with n . X = d; the residual is the distance to the plane."""

    sample_size = 3

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, float)

    def generate_models(self, sample: np.ndarray) -> list:
        a, b, c = self.points[sample]
        normal = np.cross(b - a, c - a)
        norm = float(np.linalg.norm(normal))
        if not norm > 1e-12:
            return []
        normal /= norm
        return [(normal, float(normal @ a))]

    def residuals(self, model) -> np.ndarray:
        normal, d = model
        return np.abs(self.points @ normal - d)

    def refine(self, model, inlier_mask: np.ndarray):
        inl = self.points[inlier_mask]
        if len(inl) < 3:
            return None
        centre = inl.mean(axis=0)
        normal = np.linalg.svd(inl - centre, full_matrices=False)[2][2]
        return normal, float(normal @ centre)


def dominant_plane(points: np.ndarray, tolerance: float, min_fraction: float = PLANE_MIN_FRACTION,
                   seed: int = 0) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(unit normal (3,), offset d, inlier mask (N,)) of the plane n . X = d that holds the most of the points
    (N, 3) within ``tolerance``, or None when it holds under ``min_fraction`` of them."""
    points = np.asarray(points, float)
    if len(points) < 10:
        return None
    result = ransac(PlaneEstimator(points), len(points),
                    RansacOptions(threshold=float(tolerance), max_iterations=500, seed=seed))
    if result.model is None or result.inlier_mask.mean() < min_fraction:
        return None
    return result.model[0], result.model[1], result.inlier_mask


def ground_grid(points_in_plane: np.ndarray, normal: np.ndarray, d: float,
                cells: int = GRID_CELLS) -> tuple[np.ndarray, np.ndarray]:
    """Segments (starts (K, 3), ends (K, 3)) of a square grid of ``cells`` x ``cells`` in the plane
    n . X = d, centred on the median of the points (M, 3) that lie in it and spanning their 5th to 95th
    percentile along the two in-plane axes (their principal directions)."""
    centre = np.median(points_in_plane, axis=0)
    centre = centre - (normal @ centre - d) * normal
    flat = points_in_plane - centre
    flat -= np.outer(flat @ normal, normal)
    u = np.linalg.svd(flat, full_matrices=False)[2][0]
    u -= (u @ normal) * normal
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    lo_u, hi_u = np.percentile(flat @ u, [5, 95])
    lo_v, hi_v = np.percentile(flat @ v, [5, 95])
    half = 0.5 * max(hi_u - lo_u, hi_v - lo_v)
    middle = centre + 0.5 * (lo_u + hi_u) * u + 0.5 * (lo_v + hi_v) * v
    ticks = np.linspace(-half, half, cells + 1)
    starts = np.concatenate([middle + np.outer(ticks, u) - half * v, middle - half * u + np.outer(ticks, v)])
    ends = np.concatenate([middle + np.outer(ticks, u) + half * v, middle + half * u + np.outer(ticks, v)])
    return starts, ends


def rig_body_segments(bodies, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Segments (starts (S, 3), ends (S, 3)) world of a camera rig drawn as one body per frame: ``bodies`` per frame
    the cam_from_world :class:`~core.geometry.transforms.Rigid3` of each of its K lenses (sensor_from_rig @
    rig_from_world); each lens's frustum (:func:`core.io.export.frustum_vertices`, ``scale`` deep) and the baseline
    from lens 0's centre to every other lens's."""
    starts, ends = [], []
    for poses in bodies:
        rec = Reconstruction(tuple(poses), np.ones(len(poses), bool))
        frusta = frustum_vertices(rec, scale)                      # (K, 5, 3), apex first
        starts += [frusta[:, FRUSTUM_EDGES[:, 0]].reshape(-1, 3), np.repeat(frusta[:1, 0], len(poses) - 1, axis=0)]
        ends += [frusta[:, FRUSTUM_EDGES[:, 1]].reshape(-1, 3), frusta[1:, 0]]
    if not starts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(starts), np.concatenate(ends)


#: model item type -> builder(reconstruction, scale, theta_max) -> (mesh, add_mesh options) or None; the points
#: are built by :func:`points_mesh` (they follow the filters and the colouring), the ground grid by
#: :meth:`SceneView.show_reconstruction` (it follows the shown points)
ACTOR_BUILDERS = {"cameras": _cameras, "camera_axes": _camera_axes, "view_cones": _view_cones,
                  "lines": _lines}


def project_to_display(renderer, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (N, 3) -> VTK display pixels (N, 2) (origin bottom-left), depth (N,) in
    [-1, 1] (smaller is nearer) and the mask (N,) of points inside the view volume."""
    width, height = renderer.GetSize()
    camera = renderer.GetActiveCamera()
    m = camera.GetCompositeProjectionTransformMatrix(width / max(height, 1), -1, 1)
    M = np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])
    X = np.asarray(points, float).reshape(-1, 3)
    # einsum, not BLAS: a (N, 3) x (3, 4) product gains nothing from threads that busy-wait
    clip = np.einsum("ij,nj->ni", M[:, :3], X) + M[:, 3]
    w = clip[:, 3]
    clip = clip[:, :3]
    in_front = w > 0
    ndc = clip / np.where(in_front, w, 1.0)[:, None]
    x0, y0 = renderer.GetOrigin()
    display = np.column_stack([x0 + (ndc[:, 0] + 1) * 0.5 * width,
                               y0 + (ndc[:, 1] + 1) * 0.5 * height])
    inside = in_front & np.all(np.abs(ndc) <= 1, axis=1)
    return display, ndc[:, 2], inside


def _framing_sphere(rec: Reconstruction, pts: np.ndarray, percentile: float) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), distances (N,)) of the points ``pts`` (N, 3) from the median of the valid camera centres (of
    the points, without a camera)."""
    centres = rec.camera_centres()[np.asarray(rec.pose_valid, bool)]
    origin = np.median(centres if len(centres) else pts, axis=0)
    return origin, np.linalg.norm(pts - origin, axis=1)


def framed_points(rec: Reconstruction, index: np.ndarray | None = None,
                  percentile: float = FRAMING_PERCENTILE) -> np.ndarray:
    """Indices into ``rec.points3d`` of the points (among ``index``, default all) the default view frames: the
    finite ones no farther from the median of the valid camera centres (of the points, without a camera) than
    the ``percentile``-th percentile of their distances."""
    index = np.arange(len(rec.points3d)) if index is None else np.asarray(index, np.int64)
    pts = np.asarray(rec.points3d, float).reshape(-1, 3)[index]
    finite = np.all(np.isfinite(pts), axis=1)
    index, pts = index[finite], pts[finite]
    if len(pts) == 0:
        return index
    dist = _framing_sphere(rec, pts, percentile)[1]
    return index[dist <= np.percentile(dist, percentile)]


def framed_segment_ends(rec: Reconstruction, percentile: float = FRAMING_PERCENTILE) -> np.ndarray:
    """The end points (M, 3) of the 3D line segments the default view frames: those within the sphere of the
    framed points (:func:`framed_points`, all points), so that a segment whose ends the views determine badly (a
    long extrapolation along its line) does not shrink the scene as a stray point would; all of them without
    points."""
    ends = np.asarray(rec.lines3d, float).reshape(-1, 3)
    ends = ends[np.all(np.isfinite(ends), axis=1)]
    pts = np.asarray(rec.points3d, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0 or len(ends) == 0:
        return ends
    origin, dist = _framing_sphere(rec, pts, percentile)
    radius = np.percentile(dist, percentile)
    return ends[np.linalg.norm(ends - origin, axis=1) <= radius]


def view_bounds(rec: Reconstruction | None, index: np.ndarray | None = None, cameras: bool = True,
                lines: bool = True) -> tuple[float, ...] | None:
    """(xmin, xmax, ymin, ymax, zmin, zmax) around the valid camera centres (if ``cameras``), the 3D line
    segments (if ``lines``; :func:`framed_segment_ends`) and the bulk of the points ``index`` (default all;
    :func:`framed_points`), padded
    by 5 %; None (fit everything) without a reconstruction or anything to frame. A few stray far points would
    otherwise shrink the scene to a dot."""
    if rec is None:
        return None
    parts = [np.asarray(rec.points3d, float).reshape(-1, 3)[framed_points(rec, index)]]
    if cameras:
        parts.append(rec.camera_centres()[np.asarray(rec.pose_valid, bool)])
    if lines:
        parts.append(framed_segment_ends(rec))
    X = np.concatenate(parts)
    X = X[np.all(np.isfinite(X), axis=1)]
    if len(X) == 0:
        return None
    lo, hi = X.min(axis=0), X.max(axis=0)
    pad = 0.05 * max(float(np.max(hi - lo)), 1e-6)
    return tuple(float(v) for pair in zip(lo - pad, hi + pad) for v in pair)


#: the directions the default view chooses from: elevations (deg above the cameras' mean horizon) and azimuths
#: (deg about their mean down axis, 0 = from behind); it takes the one that spreads the cameras most on the
#: screen, the first of the list (from behind and above) on a tie
VIEW_ELEVATIONS_DEG = (25.0, 45.0, 65.0, 85.0)
VIEW_AZIMUTHS_DEG = (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0)
#: the default view holds at least this fraction of the framed points (and every camera) inside the pane
FIT_FRACTION = 0.9
#: the default view looks at the points' dominant plane (the ground grid's) from at least this angle (deg) and from
#: the cameras' side: fish-eyes looking down at a floor put the camera spread's best view 0.1-8 deg from the floor
#: (the fisheye2 room: 8 deg), where the floor's points and the grid collapse into one band
MIN_PLANE_VIEW_DEG = 25.0
FIT_MARGIN = 0.92


def _fit_along(X: np.ndarray, n_points: int, view_dir: np.ndarray, up: np.ndarray, tan_h: float,
               tan_v: float) -> tuple[np.ndarray, float]:
    """(focal point (3,), distance) of a view along ``view_dir`` that holds FIT_FRACTION of the first
    ``n_points`` rows of X (N, 3) and all the others within the half-angle tangents tan_h, tan_v."""
    right = np.cross(view_dir, up)
    uv = np.column_stack([X @ right, X @ up])
    if n_points:
        lo, hi = np.percentile(uv[:n_points], [100 * (1 - FIT_FRACTION) / 2, 100 * (1 + FIT_FRACTION) / 2], axis=0)
    else:
        lo, hi = uv.min(axis=0), uv.max(axis=0)
    if len(X) > n_points:  # widened to hold the cameras
        lo, hi = np.minimum(lo, uv[n_points:].min(axis=0)), np.maximum(hi, uv[n_points:].max(axis=0))
    depth = X @ view_dir
    focal = 0.5 * (lo[0] + hi[0]) * right + 0.5 * (lo[1] + hi[1]) * up + float(np.median(depth)) * view_dir
    rel = X - focal
    # a point at (u, v) in the view plane and depth w beyond the focal point is inside from a distance D when
    # |u| <= tan_h (D + w) and |v| <= tan_v (D + w)
    need = np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ up) / tan_v) - rel @ view_dir
    distance = float(np.percentile(need[:n_points], 100 * FIT_FRACTION)) if n_points else 0.0
    if len(X) > n_points:
        distance = max(distance, float(need[n_points:].max()))
    extent = float(np.linalg.norm(np.ptp(X, axis=0)))
    return focal, max(distance, 1e-3 * extent, 1e-6) if extent > 0 else 1.0


def default_view(points: np.ndarray, cameras_from_world: list, aspect: float, view_angle_deg: float,
                 frame_cameras: bool = True, plane: tuple[np.ndarray, float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position (3,), focal point (3,), view up (3,)) of the default perspective view of ``points`` (N, 3) and
    the cameras of the cam_from_world poses (R (3, 3), t (3,)) pairs. Of the directions of
    :data:`VIEW_ELEVATIONS_DEG` x :data:`VIEW_AZIMUTHS_DEG` around the cameras (their mean optical axis, +z rows
    of R, is forward, their mean y is down), the one whose view puts the camera centres farthest apart on the
    screen, each from the nearest distance that keeps :data:`FIT_FRACTION` of the points (and, if
    ``frame_cameras``, every camera) inside the view angle (vertical, deg) of a pane of width / height
    ``aspect``. With the points' dominant ``plane`` (unit normal (3,), offset d: n . X = d), the directions that
    see it from at least :data:`MIN_PLANE_VIEW_DEG` and from the cameras' side come first."""
    points = np.asarray(points, float).reshape(-1, 3)
    if cameras_from_world:
        R = np.array([r for r, _ in cameras_from_world])
        centres = np.array([-r.T @ t for r, t in cameras_from_world])
        forward, down = R[:, 2].mean(axis=0), R[:, 1].mean(axis=0)
    else:
        centres, forward, down = np.zeros((0, 3)), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    forward = forward / max(np.linalg.norm(forward), 1e-12)
    down = down - (down @ forward) * forward
    down = down / max(np.linalg.norm(down), 1e-12)
    side = np.cross(down, forward)
    X = np.vstack([points, centres if frame_cameras else np.zeros((0, 3))])
    if len(X) == 0:
        X = centres if len(centres) else np.zeros((1, 3))
    n_p = min(len(points), len(X))
    tan_v = FIT_MARGIN * math.tan(math.radians(view_angle_deg) / 2.0)
    tan_h = tan_v * (aspect if aspect > 0 else 1.0)  # a pane not laid out yet has no size
    best = None
    min_sine = math.sin(math.radians(MIN_PLANE_VIEW_DEG))
    for elevation in np.radians(VIEW_ELEVATIONS_DEG):
        for azimuth in np.radians(VIEW_AZIMUTHS_DEG):
            level = np.cos(azimuth) * forward + np.sin(azimuth) * side
            view_dir = np.cos(elevation) * level + np.sin(elevation) * down  # from the eye into the scene
            up = np.cross(view_dir, np.cross(down, view_dir))
            up = -up / max(np.linalg.norm(up), 1e-12)  # against "down", square to the view
            focal, distance = _fit_along(X, n_p, view_dir, up, tan_h, tan_v)
            position = focal - distance * view_dir
            score = 0.0
            if len(centres) >= 2:  # the smallest gap between two cameras, in half pane heights
                rel = centres - position
                depth = rel @ view_dir
                if np.all(depth > 0):  # a camera behind the eye spreads nothing
                    screen = np.column_stack([rel @ np.cross(view_dir, up), rel @ up]) / depth[:, None] / tan_v
                    gaps = np.linalg.norm(screen[:, None] - screen[None], axis=2)[np.triu_indices(len(screen), 1)]
                    score = float(gaps.min())
            readable = True
            if plane is not None:
                normal, offset = np.asarray(plane[0], float), float(plane[1])
                cameras_side = float(np.mean(centres @ normal)) - offset if len(centres) else 0.0
                readable = abs(float(view_dir @ normal)) >= min_sine and \
                    (float(position @ normal) - offset) * cameras_side >= 0.0
            if best is None or (readable, score) > (best[0], best[1] * (1 + 1e-9)):
                best = (readable, score, position, focal, up)
            if len(centres) < 2 and readable:
                return position, focal, up
    return best[2], best[3], best[4]


def zoom_about(camera, anchor: np.ndarray, factor: float) -> None:
    """Move a VTK camera (position and focal point) towards the world point ``anchor`` (3,) by ``factor`` (> 1
    nearer): the anchor keeps its place on the screen."""
    anchor = np.asarray(anchor, float)
    for get, set_ in ((camera.GetPosition, camera.SetPosition), (camera.GetFocalPoint, camera.SetFocalPoint)):
        set_(*(anchor + (np.asarray(get()) - anchor) / factor))


class SceneView(QWidget):
    """The reconstruction in 3D (or the world axes when there is none)."""

    #: the track id of a point the user clicked
    point_picked = Signal(int)
    line_picked = Signal(int)
    #: the number of points shown and the number reconstructed, after each change of the filters
    points_counted = Signal(int, int)
    #: a link of the note above the view was clicked (its href)
    note_link_activated = Signal(str)

    def __init__(self, parent=None, empty_hint: str = "Nothing reconstructed yet.") -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(0)
        self.toolbar = QToolBar("3D view")
        layout.addWidget(self.toolbar)
        self.filter_bar = QToolBar("3D filters")
        layout.addWidget(self.filter_bar)
        # a line above the view: what fills the pane while there is no reconstruction (the world axes alone say
        # nothing), else the application's note about the model shown (set_note; its links: note_link_activated)
        self.empty_hint = empty_hint
        self._note = ""
        self.note_label = QLabel(empty_hint)
        self.note_label.setObjectName("scene_note")
        self.note_label.setWordWrap(True)
        self.note_label.setContentsMargins(8, 6, 8, 6)
        self.note_label.linkActivated.connect(self.note_link_activated)
        layout.addWidget(self.note_label)
        # no multisampling: on a software renderer 8x MSAA made a 100k-point frame 4x slower;
        # FXAA smooths the lines almost for free
        self.plotter = QtInteractor(self, multi_samples=1)
        self.plotter.enable_anti_aliasing("fxaa")
        layout.addWidget(self.plotter.interactor, 1)
        self.plotter.set_background(BACKGROUND_COLOR)
        self.plotter.add_axes()  # the orientation marker in the corner
        self.actors: dict[str, object] = {}
        self.visible = {kind: True for kind in KINDS}
        self.point_size = DEFAULT_POINT_SIZE
        self.point_filter = PointFilter()
        self.color_mode = "image"
        self.highlighted_track: int | None = None
        self.hovered_image: int | None = None
        self.shown_points = np.zeros(0, np.int64)  # indices into the reconstruction's points
        self.plane: tuple[np.ndarray, float] | None = None
        self._highlight_actor = None
        self._line_highlight_actor = None
        self.highlighted_line: int | None = None
        self._rec: Reconstruction | None = None
        self._quality: PointQuality | None = None
        self._image_names: list[str] = []
        self._scale = 0.1
        self._press: tuple[int, int] | None = None
        self._closed = False
        self._shown = False
        self._framed_camera = None  # the view reset_view last set, while the user has not moved it since
        self._build_toolbar()
        self._build_filter_bar()
        # pyvista registers release observers on the interactor style, which would swallow them
        self.plotter.iren.add_observer("LeftButtonPressEvent", self._on_press)
        self.plotter.iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        self.plotter.iren.add_observer("MouseMoveEvent", self._on_move)
        self._install_wheel_zoom()
        self.show_reconstruction(None)

    # ---- toolbars --------------------------------------------------------------------------
    def _build_toolbar(self) -> None:
        self.reset_action = QAction("Reset view", self)
        self.reset_action.setToolTip("Frame the cameras and the bulk of the shown points")
        self.reset_action.triggered.connect(self.reset_view)
        self.toolbar.addAction(self.reset_action)
        self.toolbar.addSeparator()
        self.kind_actions: dict[str, QAction] = {}
        for kind in KINDS:
            action = QAction(KIND_LABELS[kind], self)
            action.setCheckable(True)
            action.setChecked(True)
            action.toggled.connect(lambda on, k=kind: self.set_kind_visible(k, on))
            self.toolbar.addAction(action)
            self.kind_actions[kind] = action

    def _build_filter_bar(self) -> None:
        """The second toolbar: the filters (a form in the "Filters" button's popup), the count of the points
        shown, the colouring and the point size."""
        bar = self.filter_bar
        form_widget = QWidget()
        form = QFormLayout(form_widget)

        def spin(box, label: str, tip: str, lo, hi, value, special: str | None = None):
            box.setRange(lo, hi)
            box.setValue(value)
            box.setToolTip(tip)
            if special:
                box.setSpecialValueText(special)
            box.valueChanged.connect(self._on_filter_edited)
            form.addRow(label, box)
            return box

        self.min_track_box = spin(QSpinBox(), "Track length ≥", "Minimum number of images that see a point", 0,
                                  1000, 0, "any")
        self.max_error_box = spin(QDoubleSpinBox(), "Reprojection error ≤",
                                  "Maximum mean reprojection error (px)", 0.0, 1000.0, 0.0, "any")
        self.max_error_box.setSuffix(" px")
        self.max_error_box.setSingleStep(0.5)
        self.min_angle_box = spin(QDoubleSpinBox(), "Triangulation angle ≥",
                                  "Minimum angle (deg) between the rays that see a point", 0.0, 179.0, 0.0, "any")
        self.min_angle_box.setSuffix(" °")
        self.distance_box = spin(QSpinBox(), "Nearest to the cameras",
                                 "Show only this percentage of the points nearest to the cameras", 1, 100, 100)
        self.distance_box.setSuffix(" %")
        menu = QMenu(self)
        holder = QWidgetAction(menu)
        holder.setDefaultWidget(form_widget)
        menu.addAction(holder)
        self.filter_button = QToolButton()
        self.filter_button.setText("Filters")
        self.filter_button.setToolTip("Hide points by track length, reprojection error, triangulation angle or "
                                      "distance")
        self.filter_button.setPopupMode(QToolButton.ToolButtonPopupMode.InstantPopup)
        self.filter_button.setMenu(menu)
        bar.addWidget(self.filter_button)
        self.count_label = QLabel()
        self.count_label.setObjectName("point_count")
        bar.addWidget(self.count_label)
        bar.addSeparator()
        self.color_box = QComboBox()
        self.color_box.setToolTip("Colour the points by their image colour, reprojection error or track length")
        for key, (text, _) in COLOR_MODES.items():
            self.color_box.addItem(text, key)
        self.color_box.currentIndexChanged.connect(lambda _: self.set_color_mode(self.color_box.currentData()))
        bar.addWidget(self.color_box)
        bar.addSeparator()
        self.point_size_box = QSpinBox()
        self.point_size_box.setToolTip("Point size (px)")
        self.point_size_box.setPrefix("size ")
        self.point_size_box.setRange(1, 30)
        self.point_size_box.setValue(self.point_size)
        self.point_size_box.valueChanged.connect(self.set_point_size)
        bar.addWidget(self.point_size_box)

    def _on_filter_edited(self, *_) -> None:
        error = self.max_error_box.value()
        self.set_point_filter(PointFilter(min_track_length=self.min_track_box.value(),
                                          max_error_px=error if error > 0 else math.inf,
                                          min_angle_deg=self.min_angle_box.value(),
                                          distance_percentile=float(self.distance_box.value())))

    def set_point_filter(self, point_filter: PointFilter) -> None:
        """Show only the points that pass ``point_filter`` (kept across reloads); the count label and
        ``points_counted`` follow."""
        self.point_filter = point_filter
        for box, value in ((self.min_track_box, point_filter.min_track_length),
                           (self.max_error_box, 0.0 if math.isinf(point_filter.max_error_px)
                            else point_filter.max_error_px),
                           (self.min_angle_box, point_filter.min_angle_deg),
                           (self.distance_box, int(round(point_filter.distance_percentile)))):
            if box.value() != value:
                box.blockSignals(True)
                box.setValue(value)
                box.blockSignals(False)
        self._rebuild_points()
        self.plotter.render()

    def set_color_mode(self, mode: str) -> None:
        """Colour the points by one of :data:`COLOR_MODES`."""
        if mode not in COLOR_MODES:
            raise KeyError(f"unknown colouring {mode!r}; one of {', '.join(COLOR_MODES)}")
        self.color_mode = mode
        if self.color_box.currentData() != mode:
            self.color_box.blockSignals(True)
            self.color_box.setCurrentIndex(list(COLOR_MODES).index(mode))
            self.color_box.blockSignals(False)
        self._rebuild_points()
        self.plotter.render()

    # ---- content ---------------------------------------------------------------------------
    def show_reconstruction(self, rec: Reconstruction | None, camera=None, fov_deg: float | None = None,
                            quality: PointQuality | None = None, image_names=None, rig_bodies=None) -> None:
        """Replace the displayed items by those of ``rec``. The field-of-view glyphs need the
        half-angle: from ``camera`` (a :class:`core.cameras.base.Camera`) or else ``fov_deg``. The filters
        and the colouring need ``quality`` (:func:`core.io.export.point_quality`; without it every point
        passes the track, error and angle filters); the hover text names image k ``image_names[k]``. A camera
        rig's frames: ``rig_bodies`` per frame its lenses' cam_from_world (:func:`rig_body_segments`), drawn as
        one body each (kind "cameras", in place of the images' frusta)."""
        for name in list(self.actors):
            self.plotter.remove_actor(self.actors.pop(name), render=False)
        self._clear_highlight()
        self._rec = rec
        self._quality = quality
        self._image_names = [str(n) for n in image_names] if image_names is not None else []
        theta_max = None
        if camera is not None:
            theta_max = math.radians(camera.fov_deg() / 2.0)
        elif fov_deg is not None:
            theta_max = math.radians(float(fov_deg) / 2.0)
        if rec is not None:
            self._scale = glyph_scale(rec)
            for name, build in ACTOR_BUILDERS.items():
                if name == "cameras" and rig_bodies:              # the rig bodies hold every lens's frustum
                    continue
                built = build(rec, self._scale, theta_max)
                if built is not None:
                    mesh, options = built
                    self.actors[name] = self.plotter.add_mesh(mesh, name=name, reset_camera=False,
                                                              render=False, **options)
            if rig_bodies:
                baseline = float(np.median([np.linalg.norm(b[-1].center - b[0].center) for b in rig_bodies]))
                starts, ends = rig_body_segments(rig_bodies, min(self._scale, RIG_FRUSTUM_FRACTION * baseline)
                                                 if baseline > 0 else self._scale)
                self.actors["rig_bodies"] = self.plotter.add_mesh(_segments(starts, ends), name="rig_bodies",
                                                                  color=RIG_COLOR, line_width=3, reset_camera=False,
                                                                  render=False, pickable=False)
            for name in KINDS["cameras"]:
                if name in self.actors:
                    _draw_on_top(self.actors[name])
        self._rebuild_points()
        self._show_note()
        if not self.actors:
            self._add_world_axes(1.0)
        self.reset_view()

    def set_note(self, html: str) -> None:
        """The line above the view while a reconstruction is shown (rich text, links emit
        :attr:`note_link_activated`; "" hides it); without a reconstruction the line says what fills the pane."""
        self._note = html
        self._show_note()

    def _show_note(self) -> None:
        text = self.empty_hint if self._rec is None else self._note
        self.note_label.setText(text)
        self.note_label.setVisible(bool(text))

    def _filter_mask(self) -> np.ndarray:
        """(P,) bool: the points that pass the filters; without a quality only the distance percentile."""
        rec = self._rec
        n = 0 if rec is None else len(rec.points3d)
        if n == 0:
            return np.zeros(0, bool)
        if self._quality is not None and len(self._quality.track_length) == n:
            return self.point_filter.mask(self._quality)
        keep = np.ones(n, bool)
        if self.point_filter.distance_percentile < 100.0:
            keep[:] = False
            keep[framed_points(rec, None, self.point_filter.distance_percentile)] = True
        return keep

    def _rebuild_points(self) -> None:
        """The points actor, the ground grid and the world axes for the current filters and colouring."""
        for name in ("points", "ground_grid", "world_axes"):
            if name in self.actors:
                self.plotter.remove_actor(self.actors.pop(name), render=False)
        if self.plotter.scalar_bars:
            self.plotter.remove_scalar_bar(render=False)
        rec = self._rec
        self.shown_points = np.flatnonzero(self._filter_mask())
        total = 0 if rec is None else len(rec.points3d)
        self.count_label.setText(f" {len(self.shown_points)} of {total} points ")
        filtered = not self.point_filter.keeps_all
        self.filter_button.setText("Filters (on)" if filtered else "Filters")
        self.plane = None
        if rec is not None and len(self.shown_points):
            quality = self._quality if self._quality is not None and len(self._quality.track_length) == total else None
            mesh, options = points_mesh(rec, self.shown_points, quality, self.color_mode)
            options = dict(options, point_size=self.point_size)
            show_bar = "scalar_bar_args" in options
            self.actors["points"] = self.plotter.add_mesh(mesh, name="points", reset_camera=False, render=False,
                                                          show_scalar_bar=show_bar, **options)
            self._add_ground_grid(rec)
        if rec is not None:
            self._add_world_axes(2.0 * self._scale)
        if self._highlight_actor is not None and self.highlighted_track is not None:
            track = self.highlighted_track
            if not self._track_shown(track):
                self._clear_highlight()
        self._apply_visibility()
        self.points_counted.emit(len(self.shown_points), total)

    def _track_shown(self, track_id: int) -> bool:
        rec = self._rec
        ids = np.asarray(rec.point_track_ids)[self.shown_points] if rec is not None else np.zeros(0)
        return bool(np.any(ids == int(track_id)))

    def _add_ground_grid(self, rec: Reconstruction) -> None:
        """The grid in the dominant plane of the framed shown points, if one holds enough of them."""
        framed = np.asarray(rec.points3d, float)[framed_points(rec, self.shown_points)]
        if len(framed) < 10:
            return
        extent = float(np.linalg.norm(np.ptp(framed, axis=0)))
        found = dominant_plane(framed, PLANE_TOLERANCE * max(extent, 1e-9))
        if found is None:
            return
        normal, d, inliers = found
        self.plane = (normal, d)
        starts, ends = ground_grid(framed[inliers], normal, d)
        self.actors["ground_grid"] = self.plotter.add_mesh(_segments(starts, ends), color=GRID_COLOR, line_width=1,
                                                           name="ground_grid", reset_camera=False, render=False,
                                                           pickable=False)

    def kind_of(self, actor_name: str) -> str | None:
        return next((k for k, names in KINDS.items() if actor_name in names), None)

    def set_kind_visible(self, kind: str, visible: bool) -> None:
        """Show or hide every actor of ``kind`` (one of :data:`KINDS`); kept across reloads."""
        if kind not in KINDS:
            raise KeyError(f"unknown kind {kind!r}; one of {', '.join(KINDS)}")
        self.visible[kind] = bool(visible)
        action = self.kind_actions[kind]
        if action.isChecked() != bool(visible):
            action.blockSignals(True)
            action.setChecked(bool(visible))
            action.blockSignals(False)
        self._apply_visibility()
        self.plotter.render()

    def _apply_visibility(self) -> None:
        for name, actor in self.actors.items():
            kind = self.kind_of(name)
            actor.SetVisibility(kind is None or self.visible[kind])
        for bar in self.plotter.scalar_bars.values():
            bar.SetVisibility(self.visible["points"])
        if self._highlight_actor is not None:
            self._highlight_actor.SetVisibility(self.visible["points"])
        if self._line_highlight_actor is not None:
            self._line_highlight_actor.SetVisibility(self.visible["lines"])

    def set_point_size(self, size: int) -> None:
        self.point_size = int(size)
        if self.point_size_box.value() != self.point_size:
            self.point_size_box.setValue(self.point_size)
        if "points" in self.actors:
            self.actors["points"].GetProperty().SetPointSize(self.point_size)
        if self._highlight_actor is not None:
            self._highlight_actor.GetProperty().SetPointSize(3 * self.point_size)
        self.plotter.render()

    def reset_view(self) -> None:
        """Frame what is shown (:func:`default_view`): the cameras, the lines and the bulk of the shown points
        (:func:`framed_points`), from behind and above the cameras."""
        rec = self._rec
        renderer = self.plotter.renderer
        if rec is None:
            self.plotter.view_vector((0.0, -0.4, -1.0), viewup=(0.0, -1.0, 0.0), render=False)
            self.plotter.reset_camera(render=False)
            self.plotter.render()
            return
        index = self.shown_points if self.visible["points"] else np.zeros(0, np.int64)
        X = [np.asarray(rec.points3d, float).reshape(-1, 3)[framed_points(rec, index)]]
        if self.visible["lines"]:
            X.append(framed_segment_ends(rec))
        X = np.concatenate(X)
        poses = [(rec.cams_from_world[k].R, rec.cams_from_world[k].t) for k in np.flatnonzero(rec.pose_valid)]
        frame_cameras = self.visible["cameras"] or len(X) == 0
        width, height = renderer.GetSize()
        camera = renderer.GetActiveCamera()
        position, focal, up = default_view(X, poses, width / max(height, 1), camera.GetViewAngle(), frame_cameras,
                                           self.plane)
        camera.SetFocalPoint(*focal)
        camera.SetPosition(*position)
        camera.SetViewUp(*up)
        renderer.ResetCameraClippingRange()
        self._framed_camera = self._camera_state()
        self.plotter.render()  # the only render of a reload: 100k points cost one frame

    def _camera_state(self) -> tuple:
        """The active camera's position, focal point and view-up (to tell whether the user moved it)."""
        camera = self.plotter.renderer.GetActiveCamera()
        return tuple(camera.GetPosition()) + tuple(camera.GetFocalPoint()) + tuple(camera.GetViewUp())

    # ---- wheel zoom and hover ------------------------------------------------------------------
    def _install_wheel_zoom(self) -> None:
        """The wheel zooms towards the point under the cursor (on the focal plane) instead of the view centre:
        an observer on the interactor style replaces its own wheel handling."""
        style = self.plotter.iren.interactor.GetInteractorStyle()
        if style is None:
            return
        style.AddObserver("MouseWheelForwardEvent", lambda *_: self.zoom_at_cursor(WHEEL_ZOOM))
        style.AddObserver("MouseWheelBackwardEvent", lambda *_: self.zoom_at_cursor(1.0 / WHEEL_ZOOM))

    def cursor_anchor(self, x: float, y: float) -> np.ndarray:
        """The world point (3,) under display pixel (x, y) on the plane through the focal point facing the
        camera."""
        renderer = self.plotter.renderer
        camera = renderer.GetActiveCamera()
        renderer.SetWorldPoint(*camera.GetFocalPoint(), 1.0)
        renderer.WorldToDisplay()
        depth = renderer.GetDisplayPoint()[2]
        renderer.SetDisplayPoint(float(x), float(y), depth)
        renderer.DisplayToWorld()
        world = np.asarray(renderer.GetWorldPoint(), float)
        return world[:3] / world[3]

    def zoom_at_cursor(self, factor: float, x: float | None = None, y: float | None = None) -> None:
        """Zoom by ``factor`` (> 1 nearer) towards display pixel (x, y), default the event position."""
        if x is None or y is None:
            x, y = self.plotter.iren.interactor.GetEventPosition()
        camera = self.plotter.renderer.GetActiveCamera()
        zoom_about(camera, self.cursor_anchor(x, y), factor)
        self.plotter.renderer.ResetCameraClippingRange()
        self.plotter.render()

    def camera_at(self, x: float, y: float) -> int | None:
        """The image index of the valid camera whose centre is drawn within :data:`HOVER_RADIUS_PX` of display
        pixel (x, y), or None."""
        rec = self._rec
        if rec is None or not self.visible["cameras"] or not np.any(rec.pose_valid):
            return None
        valid = np.flatnonzero(rec.pose_valid)
        display, _, inside = project_to_display(self.plotter.renderer, rec.camera_centres()[valid])
        d2 = np.where(inside, np.sum((display - [x, y]) ** 2, axis=1), np.inf)
        k = int(np.argmin(d2))
        return int(valid[k]) if d2[k] <= HOVER_RADIUS_PX ** 2 else None

    def camera_label(self, image: int) -> str:
        """The name of the camera of ``image`` shown on hover: its image's file name."""
        return self._image_names[image] if image < len(self._image_names) else f"image {image + 1}"

    def _on_move(self, *_) -> None:
        if self._press is not None:  # rotating
            return
        x, y = self.plotter.iren.interactor.GetEventPosition()
        image = self.camera_at(x, y)
        if image != self.hovered_image:
            self.hovered_image = image
            if image is None:
                QToolTip.hideText()
            else:
                QToolTip.showText(QCursor.pos(), self.camera_label(image), self.plotter.interactor)

    # ---- picking and highlighting -------------------------------------------------------------
    def _on_press(self, *_) -> None:
        self._press = tuple(self.plotter.iren.interactor.GetEventPosition())

    def _on_release(self, *_) -> None:
        press, self._press = self._press, None
        x, y = self.plotter.iren.interactor.GetEventPosition()
        if press is None or abs(x - press[0]) + abs(y - press[1]) > 3:  # a drag rotates
            return
        self.pick_at(x, y)

    def point_at(self, x: float, y: float) -> int | None:
        """Index into the reconstruction's points of the nearest shown point drawn within the
        pick radius of display pixel (x, y) (VTK coordinates, origin bottom-left), or None."""
        rec = self._rec
        if rec is None or len(self.shown_points) == 0 or not self.visible["points"]:
            return None
        display, depth, inside = project_to_display(self.plotter.renderer, rec.points3d[self.shown_points])
        radius = max(PICK_RADIUS_PX, 0.5 * self.point_size)
        near = inside & (np.sum((display - [x, y]) ** 2, axis=1) <= radius * radius)
        if not near.any():
            return None
        candidates = np.flatnonzero(near)
        return int(self.shown_points[candidates[np.argmin(depth[candidates])]])

    def segment_at(self, x: float, y: float, samples: int = 32) -> int | None:
        """Index into the reconstruction's 3D segments of the nearest shown one drawn within the pick radius of
        display pixel (x, y) (VTK coordinates), measured to its image sampled at ``samples`` points, or None."""
        rec = self._rec
        if rec is None or len(rec.lines3d) == 0 or not self.visible["lines"]:
            return None
        L = np.asarray(rec.lines3d, float).reshape(-1, 6)
        s = np.linspace(0.0, 1.0, samples)[None, :, None]
        X = L[:, None, :3] * (1.0 - s) + L[:, None, 3:] * s                                  # (L, K, 3)
        display, _, inside = project_to_display(self.plotter.renderer, X.reshape(-1, 3))
        P, inside = display.reshape(len(L), samples, 2), inside.reshape(len(L), samples)
        a, b = P[:, :-1], P[:, 1:]
        d = b - a
        u = np.clip(np.sum((np.array([x, y]) - a) * d, axis=2) / np.maximum(np.sum(d * d, axis=2), 1e-12), 0, 1)
        dist = np.linalg.norm(a + u[..., None] * d - [x, y], axis=2)
        dist = np.where(inside[:, :-1] & inside[:, 1:], dist, np.inf).min(axis=1)
        k = int(np.argmin(dist))
        return k if dist[k] <= max(PICK_RADIUS_PX, 2.0) else None

    def pick_at(self, x: float, y: float) -> int | None:
        """Pick at display pixel (x, y): highlight the point and emit ``point_picked(track_id)``, else the line
        segment there and emit ``line_picked(line_track_id)``; clicking empty space clears the highlight. Returns
        the point's track id or None."""
        index = self.point_at(x, y)
        if index is None:
            segment = self.segment_at(x, y)
            if segment is not None and self._rec.line_track_ids is not None \
                    and len(self._rec.line_track_ids) == len(self._rec.lines3d):
                line_id = int(self._rec.line_track_ids[segment])
                self.highlight_line(line_id)
                self.line_picked.emit(line_id)
                return None
            self._clear_highlight()
            self.plotter.render()
            return None
        track_id = int(self._rec.point_track_ids[index])
        self.highlight_track(track_id)
        self.point_picked.emit(track_id)
        return track_id

    def highlight_line(self, line_track_id: int | None) -> bool:
        """Highlight the 3D segment of line track ``line_track_id`` (None clears); False if it has none."""
        self._clear_highlight()
        rec = self._rec
        hit = np.zeros(0, np.int64) if rec is None or line_track_id is None or rec.line_track_ids is None else \
            np.flatnonzero(np.asarray(rec.line_track_ids) == int(line_track_id))
        if len(hit) == 0:
            self.plotter.render()
            return False
        self.highlighted_line = int(line_track_id)
        L = np.asarray(rec.lines3d, float)[hit[:1]]
        self._line_highlight_actor = self.plotter.add_mesh(
            _segments(L[:, :3], L[:, 3:]), color=HIGHLIGHT_COLOR, line_width=7, name="line_highlight",
            reset_camera=False, pickable=False, render=False)
        self.plotter.render()
        return True

    def highlight_track(self, track_id: int | None) -> bool:
        """Highlight the 3D point of ``track_id`` (None clears); False if it has no 3D point."""
        self._clear_highlight()
        rec = self._rec
        if track_id is None or rec is None:
            self.plotter.render()
            return False
        hit = np.flatnonzero(np.asarray(rec.point_track_ids) == int(track_id))
        if len(hit) == 0:
            self.plotter.render()
            return False
        self.highlighted_track = int(track_id)
        self._highlight_actor = self.plotter.add_mesh(
            pv.PolyData(np.asarray(rec.points3d[hit[:1]], float)), color=HIGHLIGHT_COLOR,
            point_size=3 * self.point_size, render_points_as_spheres=True, name="highlight",
            reset_camera=False, pickable=False, render=False)
        self._apply_visibility()
        self.plotter.render()
        return True

    def _clear_highlight(self) -> None:
        """No highlighted point nor segment."""
        for actor in (self._highlight_actor, self._line_highlight_actor):
            if actor is not None:
                self.plotter.remove_actor(actor, render=False)
        self._highlight_actor = self._line_highlight_actor = None
        self.highlighted_track = self.highlighted_line = None

    # ---- screenshot ----------------------------------------------------------------------------
    def toolbars_width(self) -> int:
        """The width (px) the pane needs to show every button of its toolbars (none behind the » menu)."""
        return max(self.toolbar.sizeHint().width(), self.filter_bar.sizeHint().width())

    def save_screenshot(self, path: str | Path) -> Path:
        """Write what the pane shows to an image file, PNG unless the suffix names another of
        :data:`SCREENSHOT_FORMATS` (atomically: complete or absent); returns the path."""
        import cv2

        from core.io.atomic import atomic_write

        path = Path(path)
        if not path.suffix:
            path = path.with_suffix(".png")
        ext = path.suffix.lower()
        if ext not in SCREENSHOT_FORMATS:
            raise ValueError(f"{path}: a screenshot is saved as {', '.join(SCREENSHOT_FORMATS)}")
        self.plotter.render()
        rgb = self.plotter.screenshot(return_img=True)
        ok, data = cv2.imencode(ext, np.ascontiguousarray(rgb[..., ::-1]))
        if not ok:
            raise OSError(f"{path}: the screenshot could not be encoded as PNG")
        atomic_write(path, lambda f: f.write(data.tobytes()), binary=True)
        return path

    # ---- life cycle ------------------------------------------------------------------------------
    def showEvent(self, event) -> None:
        super().showEvent(event)
        if not self._shown:  # the first real size is known only now
            self._shown = True
            self.reset_view()

    def resizeEvent(self, event) -> None:
        """A pane resized (the window's columns shared out after it was first shown, a splitter dragged) frames
        its content again while the view is still the one :meth:`reset_view` set, so that the default view holds
        the cameras and the points at any width; a view the user has turned or zoomed is left as it is."""
        super().resizeEvent(event)
        if self._shown and self._framed_camera is not None and self._camera_state() == self._framed_camera:
            self.reset_view()

    def _add_world_axes(self, length: float) -> None:
        """The world axes from the origin, ``length`` long (x red, y green, z blue)."""
        ends = length * np.eye(3)
        mesh = _segments(np.zeros((3, 3)), ends)
        mesh.cell_data["rgb"] = AXIS_RGB
        self.actors["world_axes"] = self.plotter.add_mesh(mesh, scalars="rgb", rgb=True, line_width=4,
                                                          name="world_axes", reset_camera=False, render=False,
                                                          pickable=False)

    def close(self) -> bool:
        if not self._closed:
            self._closed = True
            self.plotter.close()
        return super().close()

    def closeEvent(self, event) -> None:
        if not self._closed:
            self._closed = True
            self.plotter.close()
        super().closeEvent(event)

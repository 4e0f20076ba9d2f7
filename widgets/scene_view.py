"""The 3D pane: a pyvistaqt ``QtInteractor`` inside our window showing a reconstruction.

One mapping from model item type to VTK actor (:data:`ACTOR_BUILDERS`), one actor per type (a
single PolyData each, so 100 000 points stay one actor with per-point colours): 3D points
(coloured), cameras (small frusta at the valid poses, cam_from_world [R|t], centre C = -R^T t),
their axes (x red, y green, z blue), their fields of view (a cone of half-angle theta_max up to
89 deg, a spherical cap of angular radius theta_max beyond 90 deg) and 3D line segments. With
nothing reconstructed it shows the world axes.

A toolbar resets the view, shows or hides each kind (:data:`KINDS`) and sets the point size.
A left click (without dragging) on a point highlights it and emits ``point_picked(track_id)``;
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
from PySide6.QtGui import QAction
from PySide6.QtWidgets import QLabel, QSpinBox, QToolBar, QVBoxLayout, QWidget

from core.geometry.transforms import camera_center
from core.scene.project import Reconstruction

CAMERA_COLOR = "orange"
LINE_COLOR = "deepskyblue"
FIELD_COLOR = "yellow"
HIGHLIGHT_COLOR = "magenta"
AXIS_RGB = np.array([[230, 40, 40], [40, 200, 40], [60, 90, 255]], np.uint8)
#: a cone is drawn up to this half-angle; a wider field of view gets a spherical cap
MAX_CONE_DEG = 89.0
#: the kinds the user can show or hide, and the actors of each
KINDS = {"points": ("points",), "lines": ("lines",), "cameras": ("cameras", "camera_axes"),
         "fields": ("view_cones",)}
KIND_LABELS = {"points": "Points", "lines": "Lines", "cameras": "Cameras", "fields": "Fields of view"}
#: a click within this many pixels of a point's centre picks it (or the point size, if larger)
PICK_RADIUS_PX = 6.0
DEFAULT_POINT_SIZE = 5
#: up to this many points are drawn as shaded spheres; more as flat squares (a software renderer
#: drew 100k sphere impostors 4x slower)
SPHERES_MAX_POINTS = 20_000
SCREENSHOT_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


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


#: camera glyphs are at most this fraction of the median distance from a camera to its nearest
#: neighbour (a frustum reaches 1.6 x its scale from the centre: under half the gap), so that the
#: frusta of a dense sequence do not overlap into a star
GLYPH_SPACING = 0.25


def scene_scale(rec: Reconstruction) -> float:
    """A length for glyphs: a tenth of the robust extent of the points and camera centres, and at most
    GLYPH_SPACING times the median nearest-neighbour distance of the camera centres."""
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


def _points(rec: Reconstruction, scale: float, theta_max: float | None = None):
    if len(rec.points3d) == 0:
        return None
    cloud = pv.PolyData(np.asarray(rec.points3d, float))
    cloud.point_data["rgb"] = np.asarray(rec.point_colors, np.uint8)
    return cloud, dict(scalars="rgb", rgb=True, point_size=DEFAULT_POINT_SIZE,
                       render_points_as_spheres=len(cloud.points) <= SPHERES_MAX_POINTS)


def _cameras(rec: Reconstruction, scale: float, theta_max: float | None = None):
    """Frusta: apex at the centre, a 4:3 rectangle one ``scale`` along the optical axis (+z)."""
    R, t = _valid_poses(rec)
    if len(R) == 0:
        return None
    corners_cam = scale * np.array([[-1, -0.75, 1], [1, -0.75, 1], [1, 0.75, 1], [-1, 0.75, 1.0]])
    corners = _to_world(R, t, corners_cam)
    apex = camera_center(R, t)
    starts = np.concatenate([np.repeat(apex[:, None], 4, 1), corners], axis=1).reshape(-1, 3)
    ends = np.concatenate([corners, np.roll(corners, -1, axis=1)], axis=1).reshape(-1, 3)
    return _segments(starts, ends), dict(color=CAMERA_COLOR, line_width=2)


def _camera_axes(rec: Reconstruction, scale: float, theta_max: float | None = None):
    """Per camera three segments from the centre along its x, y, z axes (rows of R), RGB."""
    R, t = _valid_poses(rec)
    if len(R) == 0:
        return None
    ends = _to_world(R, t, 0.8 * scale * np.eye(3)).reshape(-1, 3)
    starts = np.repeat(camera_center(R, t), 3, axis=0)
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
    return _segments(L[:, :3], L[:, 3:]), dict(color=LINE_COLOR, line_width=3)


#: model item type -> builder(reconstruction, scale, theta_max) -> (mesh, add_mesh options) or None
ACTOR_BUILDERS = {"points": _points, "cameras": _cameras, "camera_axes": _camera_axes,
                  "view_cones": _view_cones, "lines": _lines}


def project_to_display(renderer, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (N, 3) -> VTK display pixels (N, 2) (origin bottom-left), depth (N,) in
    [-1, 1] (smaller is nearer) and the mask (N,) of points inside the view volume."""
    width, height = renderer.GetSize()
    camera = renderer.GetActiveCamera()
    m = camera.GetCompositeProjectionTransformMatrix(width / max(height, 1), -1, 1)
    M = np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])
    X = np.asarray(points, float)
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


def view_bounds(rec: Reconstruction | None) -> tuple[float, ...] | None:
    """(xmin, xmax, ymin, ymax, zmin, zmax) around every valid camera centre and the points between their 1st and
    99th percentiles per axis, padded by 5 %; None (fit everything) without a reconstruction. A few stray far
    points would otherwise shrink the scene to a dot."""
    if rec is None:
        return None
    parts = [rec.camera_centres()[np.asarray(rec.pose_valid, bool)]]
    pts = np.asarray(rec.points3d, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts):
        lo, hi = np.percentile(pts, [1.0, 99.0], axis=0)
        parts.append(pts[np.all((pts >= lo) & (pts <= hi), axis=1)])
    X = np.concatenate([q for q in parts if len(q)]) if any(len(q) for q in parts) else np.zeros((0, 3))
    if len(X) == 0:
        return None
    lo, hi = X.min(axis=0), X.max(axis=0)
    pad = 0.05 * max(float(np.max(hi - lo)), 1e-6)
    return tuple(float(v) for pair in zip(lo - pad, hi + pad) for v in pair)


class SceneView(QWidget):
    """The reconstruction in 3D (or the world axes when there is none)."""

    #: the track id of a point the user clicked
    point_picked = Signal(int)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(0)
        self.toolbar = QToolBar("3D view")
        layout.addWidget(self.toolbar)
        # no multisampling: on a software renderer 8x MSAA made a 100k-point frame 4x slower;
        # FXAA smooths the lines almost for free
        self.plotter = QtInteractor(self, multi_samples=1)
        self.plotter.enable_anti_aliasing("fxaa")
        layout.addWidget(self.plotter.interactor, 1)
        self.plotter.set_background("#202020")
        self.plotter.add_axes()  # the orientation marker in the corner
        self.actors: dict[str, object] = {}
        self.visible = {kind: True for kind in KINDS}
        self.point_size = DEFAULT_POINT_SIZE
        self.highlighted_track: int | None = None
        self._highlight_actor = None
        self._rec: Reconstruction | None = None
        self._press: tuple[int, int] | None = None
        self._closed = False
        self._shown = False
        self._build_toolbar()
        # pyvista registers release observers on the interactor style, which would swallow them
        self.plotter.iren.add_observer("LeftButtonPressEvent", self._on_press)
        self.plotter.iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        self.show_reconstruction(None)

    # ---- toolbar ---------------------------------------------------------------------------
    def _build_toolbar(self) -> None:
        self.reset_action = QAction("Reset view", self)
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
        self.toolbar.addSeparator()
        self.toolbar.addWidget(QLabel(" Point size "))
        self.point_size_box = QSpinBox()
        self.point_size_box.setRange(1, 30)
        self.point_size_box.setValue(self.point_size)
        self.point_size_box.valueChanged.connect(self.set_point_size)
        self.toolbar.addWidget(self.point_size_box)

    # ---- content ---------------------------------------------------------------------------
    def show_reconstruction(self, rec: Reconstruction | None, camera=None,
                            fov_deg: float | None = None) -> None:
        """Replace the displayed items by those of ``rec``. The field-of-view glyphs need the
        half-angle: from ``camera`` (a :class:`core.cameras.base.Camera`) or else ``fov_deg``."""
        for name in list(self.actors):
            self.plotter.remove_actor(self.actors.pop(name), render=False)
        self._clear_highlight()
        self._rec = rec
        theta_max = None
        if camera is not None:
            theta_max = math.radians(camera.fov_deg() / 2.0)
        elif fov_deg is not None:
            theta_max = math.radians(float(fov_deg) / 2.0)
        if rec is not None:
            scale = scene_scale(rec)
            for name, build in ACTOR_BUILDERS.items():
                built = build(rec, scale, theta_max)
                if built is not None:
                    mesh, options = built
                    if name == "points":
                        options = dict(options, point_size=self.point_size)
                    self.actors[name] = self.plotter.add_mesh(mesh, name=name, reset_camera=False,
                                                              render=False, **options)
        if not self.actors:
            self._add_world_axes()
        self._apply_visibility()
        self.reset_view()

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
        if self._highlight_actor is not None:
            self._highlight_actor.SetVisibility(self.visible["points"])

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
        """Fit the cameras and the bulk of the points (:func:`view_bounds`), seen as the contract's camera
        frame (y down, z forward) from behind and above."""
        self.plotter.view_vector((0.0, -0.4, -1.0), viewup=(0.0, -1.0, 0.0), render=False)
        self.plotter.reset_camera(render=False, bounds=view_bounds(self._rec))
        self.plotter.render()  # the only render of a reload: 100k points cost one frame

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
        """Index into the reconstruction's points of the nearest visible point drawn within the
        pick radius of display pixel (x, y) (VTK coordinates, origin bottom-left), or None."""
        rec = self._rec
        if rec is None or len(rec.points3d) == 0 or not self.visible["points"]:
            return None
        display, depth, inside = project_to_display(self.plotter.renderer, rec.points3d)
        radius = max(PICK_RADIUS_PX, 0.5 * self.point_size)
        near = inside & (np.sum((display - [x, y]) ** 2, axis=1) <= radius * radius)
        if not near.any():
            return None
        candidates = np.flatnonzero(near)
        return int(candidates[np.argmin(depth[candidates])])

    def pick_at(self, x: float, y: float) -> int | None:
        """Pick at display pixel (x, y): highlight the point and emit ``point_picked(track_id)``;
        clicking empty space clears the highlight. Returns the track id or None."""
        index = self.point_at(x, y)
        if index is None:
            self._clear_highlight()
            self.plotter.render()
            return None
        track_id = int(self._rec.point_track_ids[index])
        self.highlight_track(track_id)
        self.point_picked.emit(track_id)
        return track_id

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
        if self._highlight_actor is not None:
            self.plotter.remove_actor(self._highlight_actor, render=False)
        self._highlight_actor = None
        self.highlighted_track = None

    # ---- screenshot ----------------------------------------------------------------------------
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

    def _add_world_axes(self) -> None:
        origin = np.zeros((3, 3))
        for k, (name, color) in enumerate((("axis_x", "red"), ("axis_y", "green"), ("axis_z", "blue"))):
            end = np.zeros((1, 3))
            end[0, k] = 1.0
            self.actors[name] = self.plotter.add_mesh(_segments(origin[:1], end), color=color,
                                                      line_width=4, name=name, reset_camera=False,
                                                      render=False)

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

"""The 3D pane: a pyvistaqt ``QtInteractor`` inside our window showing a reconstruction.

One mapping from model item type to VTK actor (:data:`ACTOR_BUILDERS`): 3D points (coloured),
cameras (small frusta at the valid poses, cam_from_world [R|t], centre C = -R^T t) and 3D line
segments. With nothing reconstructed it shows the world axes. Always ``close()`` it: that
releases the render window (pyvistaqt's tests embed and close it the same way).
"""

from __future__ import annotations

import numpy as np
import pyvista as pv
from pyvistaqt import QtInteractor
from PySide6.QtWidgets import QVBoxLayout, QWidget

from core.io.project import Reconstruction

CAMERA_COLOR = "orange"
LINE_COLOR = "deepskyblue"


def _segments(starts: np.ndarray, ends: np.ndarray) -> pv.PolyData:
    """Line segments (N, 3) -> (N, 3) as one PolyData."""
    n = len(starts)
    pts = np.empty((2 * n, 3))
    pts[0::2], pts[1::2] = starts, ends
    cells = np.column_stack([np.full(n, 2), 2 * np.arange(n), 2 * np.arange(n) + 1]).ravel()
    return pv.PolyData(pts, lines=cells)


def scene_scale(rec: Reconstruction) -> float:
    """A length for glyphs: a tenth of the robust extent of the points and camera centres."""
    centres = rec.camera_centres()[rec.pose_valid]
    pts = np.vstack([rec.points3d, centres]) if len(rec.points3d) else centres
    if len(pts) < 2:
        return 0.1
    lo, hi = np.percentile(pts, [5, 95], axis=0)
    extent = float(np.linalg.norm(hi - lo))
    return 0.1 * extent if extent > 0 else 0.1


def _points(rec: Reconstruction, scale: float):
    if len(rec.points3d) == 0:
        return None
    cloud = pv.PolyData(np.asarray(rec.points3d, float))
    cloud.point_data["rgb"] = np.asarray(rec.point_colors, np.uint8)
    return cloud, dict(scalars="rgb", rgb=True, point_size=5, render_points_as_spheres=True)


def _cameras(rec: Reconstruction, scale: float):
    """Frusta: apex at the centre, a 4:3 rectangle one ``scale`` along the optical axis (+z)."""
    poses = rec.poses[rec.pose_valid]
    if len(poses) == 0:
        return None
    R, t = poses[:, :, :3], poses[:, :, 3]
    corners_cam = scale * np.array([[-1, -0.75, 1], [1, -0.75, 1], [1, 0.75, 1], [-1, 0.75, 1.0]])
    # world = R^T (x_cam - t)
    corners = np.einsum("nji,nkj->nki", R, corners_cam[None, :, :] - t[:, None, :])
    apex = -np.einsum("nji,nj->ni", R, t)
    starts = np.concatenate([np.repeat(apex[:, None], 4, 1), corners], axis=1).reshape(-1, 3)
    ends = np.concatenate([corners, np.roll(corners, -1, axis=1)], axis=1).reshape(-1, 3)
    return _segments(starts, ends), dict(color=CAMERA_COLOR, line_width=2)


def _lines(rec: Reconstruction, scale: float):
    if len(rec.lines3d) == 0:
        return None
    L = np.asarray(rec.lines3d, float)
    return _segments(L[:, :3], L[:, 3:]), dict(color=LINE_COLOR, line_width=3)


#: model item type -> builder(reconstruction, scale) -> (mesh, add_mesh options) or None
ACTOR_BUILDERS = {"points": _points, "cameras": _cameras, "lines": _lines}


class SceneView(QWidget):
    """The reconstruction in 3D (or the world axes when there is none)."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.plotter = QtInteractor(self)
        layout.addWidget(self.plotter.interactor)
        self.plotter.set_background("#202020")
        self.plotter.add_axes()  # the orientation marker in the corner
        self.actors: dict[str, object] = {}
        self._closed = False
        self._shown = False
        self.show_reconstruction(None)

    def show_reconstruction(self, rec: Reconstruction | None) -> None:
        """Replace the displayed items by those of ``rec``."""
        for name in list(self.actors):
            self.plotter.remove_actor(self.actors.pop(name), render=False)
        if rec is not None:
            scale = scene_scale(rec)
            for name, build in ACTOR_BUILDERS.items():
                built = build(rec, scale)
                if built is not None:
                    mesh, options = built
                    self.actors[name] = self.plotter.add_mesh(mesh, name=name, reset_camera=False,
                                                              **options)
        if not self.actors:
            self._add_world_axes()
        self.reset_view()

    def reset_view(self) -> None:
        """Fit everything, seen as the contract's camera frame (y down, z forward) from behind
        and above."""
        self.plotter.view_vector((0.0, -0.4, -1.0), viewup=(0.0, -1.0, 0.0), render=False)
        self.plotter.reset_camera()
        self.plotter.render()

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
                                                      line_width=4, name=name, reset_camera=False)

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

"""The 3D pane's render options on a real X display (run under ``xvfb-run -a``): colouring by track length or
error with a colour bar, and the ground grid in the scene's dominant plane (issue 19: "colour by image colour, by
error, or by track length, with a colour bar"; "a ground grid where the scene has a dominant plane")."""

from __future__ import annotations

import numpy as np
import pytest
from vtkmodules.util.numpy_support import vtk_to_numpy

from core.geometry.transforms import Rigid3
from core.io.export import PointQuality
from core.scene.project import Reconstruction
from tests.gui.test_scene_view import view  # noqa: F401  (the pane fixture)

pytestmark = pytest.mark.vtk


def scene(n_plane: int, n_free: int, seed: int = 0) -> Reconstruction:
    """Two cameras 1 apart looking along +z at ``n_plane`` points on the floor y = 1.5 (3 x 6 wide) and ``n_free``
    points anywhere in a 6 x 6 x 6 box."""
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.uniform(-1.5, 1.5, n_plane), np.full(n_plane, 1.5), rng.uniform(1, 7, n_plane)])
    free = rng.uniform([-3, -3, 1], [3, 3, 7], (n_free, 3))
    X = np.vstack([floor, free])
    poses = (Rigid3.identity(), Rigid3(np.eye(3), np.array([-1.0, 0.0, 0.0])))
    return Reconstruction(poses, np.array([True, True]), X, np.full((len(X), 3), 200, np.uint8),
                          np.arange(len(X), dtype=np.int64))


def quality_of(rec: Reconstruction, seed: int = 1) -> PointQuality:
    rng = np.random.default_rng(seed)
    n = len(rec.points3d)
    return PointQuality(track_length=rng.integers(2, 9, n), error_px=rng.gamma(2.0, 0.3, n),
                        angle_deg=rng.uniform(2, 30, n), distance=np.linalg.norm(rec.points3d, axis=1))


def colour_of(lut, value) -> np.ndarray:
    rgb = [0.0, 0.0, 0.0]
    lut.GetColor(float(value), rgb)
    return np.array(rgb)


def grid_points(view) -> np.ndarray:
    return np.asarray(view.actors["ground_grid"].GetMapper().GetInput().GetPoints().GetData())


def test_colouring_by_track_length_and_error_shows_a_colour_bar_of_their_range(view):
    rec = scene(300, 200)
    q = quality_of(rec)
    view.show_reconstruction(rec, quality=q)
    assert not view.plotter.scalar_bars                       # image colours: no bar
    view.set_color_mode("track")
    bars = view.plotter.scalar_bars
    assert len(bars) == 1 and "Track length" in bars
    mapper = view.actors["points"].GetMapper()
    lo, hi = mapper.GetScalarRange()
    assert lo == q.track_length.min() and hi <= q.track_length.max() and hi > lo
    lut = mapper.GetLookupTable()                             # what is drawn: the colour of each point's value
    values = vtk_to_numpy(mapper.GetInput().GetPointData().GetArray("Track length"))
    colours = np.array([colour_of(lut, v) for v in values])
    assert len(np.unique(colours.round(3), axis=0)) >= 5
    assert np.abs(colour_of(lut, q.track_length.min()) - colour_of(lut, hi)).max() > 0.3
    view.set_color_mode("error")
    assert list(view.plotter.scalar_bars.keys()) == ["Error (px)"]
    view.set_kind_visible("points", False)                    # the bar goes with the points it explains
    assert not view.plotter.scalar_bars["Error (px)"].GetVisibility()
    view.set_kind_visible("points", True)
    view.set_color_mode("image")
    assert not view.plotter.scalar_bars


def test_the_ground_grid_lies_in_the_dominant_plane_and_only_where_there_is_one(view):
    view.show_reconstruction(scene(300, 200))                 # 60 % of the points on the floor y = 1.5
    assert "ground_grid" in view.actors
    g = grid_points(view)
    np.testing.assert_allclose(g[:, 1], 1.5, atol=0.05)
    # on the floor (3 x 6) and about its size, not a speck nor the whole box
    centre = g.mean(axis=0)
    assert -1.5 <= centre[0] <= 1.5 and 1.0 <= centre[2] <= 7.0
    assert 3.0 <= max(np.ptp(g[:, 0]), np.ptp(g[:, 2])) <= 9.0
    normal, _ = view.plane
    assert abs(normal[1]) > 0.999
    view.show_reconstruction(scene(0, 500))                   # points scattered in a box: no plane, no grid
    assert "ground_grid" not in view.actors and view.plane is None

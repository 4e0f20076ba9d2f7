"""The 3D items built from a reconstruction (pyvista meshes, no rendering needed)."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry.transforms import Rigid3
from tests.gui.scene_samples import room_project
from core.io.export import glyph_scale
from widgets.scene_view import ACTOR_BUILDERS, points_mesh

pytestmark = pytest.mark.gui


def test_camera_frusta_sit_at_the_centres_and_look_along_z(tmp_path):
    rec = room_project(tmp_path).reconstruction
    rec.pose_valid[1] = False  # an unplaced image gets no camera
    scale = glyph_scale(rec)
    mesh, _ = ACTOR_BUILDERS["cameras"](rec, scale)
    pts = mesh.points.reshape(2, 16, 3)  # two cameras, 8 segments of 2 points each
    for cam, k in zip(pts, [0, 2]):
        R, t = rec.cams_from_world[k].R, rec.cams_from_world[k].t
        centre = -R.T @ t
        starts, ends = cam[0::2], cam[1::2]
        apex, corners = starts[0], ends[:4]
        np.testing.assert_allclose(starts[:4], np.repeat(apex[None], 4, 0))
        np.testing.assert_allclose(apex, centre, atol=1e-12)
        axis = corners.mean(0) - apex
        # the optical axis in the world is the third row of R (cam_from_world)
        np.testing.assert_allclose(axis / np.linalg.norm(axis), R[2], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(axis), scale, rtol=1e-12)


def test_points_keep_their_colours(tmp_path):
    """Shown in their image colours, lifted in proportion into [POINT_COLOR_FLOOR, 255] so that a black point
    stays visible on the dark background: the order of the colours kept, white still white."""
    from widgets.scene_view import POINT_COLOR_FLOOR

    rec = room_project(tmp_path, n_points=50).reconstruction
    mesh, opts = points_mesh(rec, np.arange(len(rec.points3d)))
    np.testing.assert_array_equal(mesh.points, rec.points3d.astype(mesh.points.dtype))
    true = rec.point_colors.astype(float)
    shown = np.asarray(mesh.point_data["rgb"], float)
    np.testing.assert_allclose(shown, POINT_COLOR_FLOOR + true * (255 - POINT_COLOR_FLOOR) / 255, atol=1.0)
    assert shown.min() >= POINT_COLOR_FLOOR
    assert opts["rgb"] is True


def test_scale_follows_the_scene(tmp_path):
    rec = room_project(tmp_path).reconstruction
    big = type(rec)(tuple(Rigid3(p.R, 10 * p.t) for p in rec.cams_from_world), rec.pose_valid, rec.points3d * 10,
                    rec.point_colors, rec.point_track_ids)
    assert glyph_scale(big) == pytest.approx(10 * glyph_scale(rec))
    assert ACTOR_BUILDERS["lines"](rec, 1.0) is None  # no 3D lines: no actor


def test_frusta_of_a_dense_camera_loop_do_not_overlap(tmp_path):
    """Six cameras 0.4 m apart on a loop inside a 10 m room: the frusta must stay smaller than the gap
    to the next camera (they used to be a tenth of the room, overlapping into a star)."""
    rec = room_project(tmp_path).reconstruction
    angles = np.radians(np.arange(6) * 60.0)
    centres = 0.4 * np.column_stack([np.cos(angles), np.zeros(6), np.sin(angles)])
    poses = tuple(Rigid3(np.eye(3), -c) for c in centres)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, (200, 3))
    loop = type(rec)(poses, np.ones(6, bool), pts, np.zeros((200, 3), np.uint8), np.arange(200))
    scale = glyph_scale(loop)
    mesh, _ = ACTOR_BUILDERS["cameras"](loop, scale)
    frusta = mesh.points.reshape(6, 16, 3)
    reach = np.linalg.norm(frusta - centres[:, None], axis=2).max()   # apex to farthest corner
    assert reach < 0.5 * 0.4                                          # half the gap to a neighbour


def test_the_view_fits_the_cameras_and_the_bulk_of_the_points_not_stray_far_ones(tmp_path):
    """A reconstruction with three points a million units out (what a real sequence can leave of tracks
    with no parallax): the fitted view spans the cameras and the room's points, not the stray ones."""
    from dataclasses import replace

    from widgets.scene_view import view_bounds

    rec = room_project(tmp_path).reconstruction
    room = view_bounds(rec)
    far = np.vstack([rec.points3d, [[1e6, 0, 0], [0, -1e6, 0], [0, 0, 1e6]]])
    stray = view_bounds(replace(rec, points3d=far))
    size = lambda b: max(b[1] - b[0], b[3] - b[2], b[5] - b[4])  # noqa: E731
    assert size(stray) < 1.2 * size(room)
    centres = rec.camera_centres()[rec.pose_valid]
    lo, hi = np.array(stray[0::2]), np.array(stray[1::2])
    assert np.all((centres >= lo) & (centres <= hi))
    assert view_bounds(None) is None


def test_a_segment_reaching_far_out_does_not_shrink_the_scene_but_the_room_s_segments_are_framed(tmp_path):
    """A segment triangulated from nearly parallel planes has its ends far along its line: like stray points, it
    must not shrink the room to a dot in the default view, while a segment inside the room is framed."""
    from dataclasses import replace

    from widgets.scene_view import framed_segment_ends, view_bounds

    rec = room_project(tmp_path).reconstruction
    size = lambda b: max(b[1] - b[0], b[3] - b[2], b[5] - b[4])  # noqa: E731
    room = view_bounds(rec, lines=False)
    inside = np.median(rec.points3d, axis=0)
    segments = np.array([np.r_[inside, inside + 0.01], np.r_[inside, inside + [1e4, 0.0, 0.0]]])
    with_lines = replace(rec, lines3d=segments, line_track_ids=np.arange(2))
    assert size(view_bounds(with_lines)) < 1.2 * size(room)
    ends = framed_segment_ends(with_lines)
    assert len(ends) == 3 and not np.any(np.all(np.isclose(ends, inside + [1e4, 0.0, 0.0]), axis=1))

"""The VTK cube-map renderer (sample_projects/render_cubemap.py; VTK stays out of tests/core) against the room's
true geometry, down to a fraction of a pixel."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from core.synthetic import FACE_FROM_CUBE, RoomGeometry
from tests.core.synthetic.test_render import face_directions

SAMPLES = Path(__file__).resolve().parents[2] / "sample_projects"
S = 128
CENTRE = np.array([0.4, 0.1, -0.3])


def load_renderer():
    spec = importlib.util.spec_from_file_location("render_cubemap", SAMPLES / "render_cubemap.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module                  # dataclasses resolve the module's annotations there
    spec.loader.exec_module(module)
    return module


def test_vtk_cubemap_depth_lies_on_the_room_and_is_not_mirrored():
    rc = load_renderer()
    room = RoomGeometry()
    renderer = rc.CubemapRenderer(rc.room_quads(room, seed=0), face_size=128)
    centre = np.array([0.2, 0.1, -0.3])
    try:
        faces, depth = renderer.render(centre)
    finally:
        renderer.close()
    assert faces.shape == (6, 128, 128, 3) and depth.shape == (6, 128, 128)
    X = depth[..., None] * face_directions(128) / np.einsum(
        "kyxi,ki->kyx", face_directions(128), FACE_FROM_CUBE[:, 2, :])[..., None] + centre
    h = room.half_extents
    ceiling = X[3]                                   # face "-y" looks up at the bare ceiling
    assert np.max(np.abs(ceiling[..., 1] + h[1])) < 1e-3
    floor_part = np.abs(X[2][..., 1] - h[1]) < 1e-3  # face "+y": the floor, except under the table
    assert floor_part.mean() > 0.8
    on_box = np.min(np.abs(np.abs(X) - h), axis=-1) < 0.01   # walls (and fixtures 5 mm in front)
    assert on_box[[0, 1, 4, 5]].mean() > 0.8
    # the door (Z = +d/2, around X = +door_offset) appears on the right side of the +z face, in its colours
    door = room.door_corners()
    q = (door - centre) @ FACE_FROM_CUBE[4].T
    px = 64 * q[:, :2] / q[:, 2:] + 63.5
    x0, x1 = int(px[:, 0].min()) + 2, int(px[:, 0].max()) - 2
    y0, y1 = int(px[:, 1].min()) + 2, int(px[:, 1].max()) - 2
    region = faces[4, y0:y1, x0:x1].reshape(-1, 3).astype(float)
    assert x0 > 64 and len(region) > 100
    assert np.all(np.abs(region.mean(0) - np.array([150, 85, 40]) * 0.85) < 25)


@pytest.fixture(scope="module")
def grey_room():
    """Faces and depth of the room with each quad one uniform grey (its index, spread over 30-240), and the room."""
    rc = load_renderer()
    room = RoomGeometry()
    quads = rc.room_quads(room, seed=0)
    greys = np.linspace(30, 240, len(quads)).round().astype(np.uint8)
    rng = np.random.default_rng(3)
    greys = greys[rng.permutation(len(quads))]
    grey_quads = [rc.TexturedQuad(q.origin, q.u, q.v, np.full((4, 4, 3), g, np.uint8), q.layer)
                  for q, g in zip(quads, greys)]
    renderer = rc.CubemapRenderer(grey_quads, face_size=S)
    try:
        faces, depth = renderer.render(CENTRE)
    finally:
        renderer.close()
    return faces.astype(float).mean(axis=3), depth, room


def vertical_edges(room: RoomGeometry) -> list[tuple[float, float, float, float]]:
    """(X, Z, y_top, y_bottom) of the vertical true edges: the room's 4 corners and the window's sides (the door's
    sides have its 8 cm frame, under 2 px at this face size, inside the profile)."""
    h = room.half_extents
    edges = [(sx * h[0], sz * h[2], -h[1], h[1]) for sx in (-1, 1) for sz in (-1, 1)]
    win = room.window_corners()
    edges += [(win[i, 0], win[i, 2], win[1, 1], win[0, 1]) for i in (0, 3)]
    return edges


def test_vertical_edges_lie_on_their_true_columns_to_a_tenth_of_a_face_pixel(grey_room):
    """A vertical 3D edge is a vertical line in a side face (x = S/2 q_x / q_z + (S - 1)/2); its measured column
    (per row, the step's coverage summed across it) must be that line: without anti-aliasing every such edge
    sits on the nearest pixel boundary (up to 0.5 px off, the same all along it), and a window drawn a few
    millimetres in front of its wall is off by its parallax."""
    grey, depth, room = grey_room
    measured = []
    for X, Z, y_top, y_bottom in vertical_edges(room):
        for k in (0, 1, 4, 5):                                  # the side faces +x, -x, +z, -z
            q_top = FACE_FROM_CUBE[k] @ (np.array([X, y_top, Z]) - CENTRE)
            q_bottom = FACE_FROM_CUBE[k] @ (np.array([X, y_bottom, Z]) - CENTRE)
            if q_top[2] <= 0.1:
                continue
            x_true = S / 2 * q_top[0] / q_top[2] + (S - 1) / 2
            rows = np.sort([S / 2 * q[1] / q[2] + (S - 1) / 2 for q in (q_top, q_bottom)])
            r0, r1 = max(8, int(np.ceil(rows[0])) + 3), min(S - 9, int(np.floor(rows[1])) - 3)
            if not (8 <= x_true <= S - 9) or r1 - r0 < 10:
                continue
            a, b = int(np.floor(x_true)) - 3, int(np.floor(x_true)) + 4
            cols = []
            for y in range(r0, r1 + 1):
                prof = grey[k, y, a:b + 1]
                left, right = prof[:2].mean(), prof[-2:].mean()
                if abs(left - right) < 10 or np.ptp(prof[:2]) > 1 or np.ptp(prof[-2:]) > 1:
                    continue                                    # not a clean step here (a corner, a fixture)
                cols.append(a - 0.5 + np.sum((prof - right) / (left - right)))
            if len(cols) >= 10:
                measured.append((np.mean(cols), x_true))
    assert len(measured) >= 4
    offsets = np.array([m - t for m, t in measured])
    assert np.max(np.abs(offsets)) < 0.1, offsets.round(3)


def test_door_and_window_lie_in_their_walls_plane_and_win_its_depth_test(grey_room):
    """The door and the window are drawn in their wall's plane (their true edges are there): the depth faces see
    them at the wall's exact depth (a few millimetres in front before), in one uniform grey (no z-fighting)."""
    grey, depth, room = grey_room
    h = room.half_extents
    for corners, axis, wall in ((room.door_corners(), 2, h[2]), (room.window_corners(), 0, -h[0])):
        d = corners.mean(axis=0) - CENTRE
        k = 2 * int(np.argmax(np.abs(d))) + int(d[np.argmax(np.abs(d))] < 0)
        q = (corners - CENTRE) @ FACE_FROM_CUBE[k].T
        px = S / 2 * q[:, :2] / q[:, 2:] + (S - 1) / 2
        x0, y0 = np.ceil(px.min(axis=0)).astype(int) + 2
        x1, y1 = np.floor(px.max(axis=0)).astype(int) - 2
        assert x1 - x0 > 5 and y1 - y0 > 5
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1].astype(float)
        rays = np.stack([(xs - (S - 1) / 2) / (S / 2), (ys - (S - 1) / 2) / (S / 2), np.ones_like(xs)], -1) \
            @ FACE_FROM_CUBE[k]                                 # cube-frame directions with q_z = 1
        exact = (wall - CENTRE[axis]) / rays[..., axis]         # q_z of the wall's plane along each pixel's ray
        assert np.max(np.abs(depth[k, y0:y1 + 1, x0:x1 + 1] - exact)) < 1e-3
        region = grey[k, y0:y1 + 1, x0:x1 + 1]
        assert np.ptp(region) < 1.0

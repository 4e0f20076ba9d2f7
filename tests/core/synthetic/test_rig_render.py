"""Rendered rigs (core/synthetic/rig_render.py): the frames show each lens inside its own view field, the truth
(lens, view fields, sensor_from_rig, rig poses) agrees with what the real matcher finds in the images, and the
rig moves (translation and rotation, not a pure turn)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry.rotations import rotation_angle
from core.synthetic.lens_zoo import GLARE_GREY
from core.synthetic.rig_render import RIG_KINDS, rendered_rig, rig_matches, rig_poses


def _epipolar_deg(cam_i, cam_j, j_from_i, xy: np.ndarray) -> np.ndarray:
    """Angle (deg) of each ray of camera j from the epipolar plane of its match's ray in camera i."""
    ri, rj = cam_i.pixels_to_rays(xy[:, :2]), cam_j.pixels_to_rays(xy[:, 2:])
    n = np.cross(j_from_i.t, ri @ j_from_i.R.T)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.degrees(np.arcsin(np.abs(np.sum(n * rj, axis=1))))


@pytest.mark.parametrize("kind", RIG_KINDS)
def test_each_lens_is_seen_inside_its_own_view_field(kind):
    rendered = rendered_rig(kind, 2)
    W, H = rendered.frame_size
    assert (W, H) == {"stereo": (640, 240), "dual-fisheye": (480, 240), "stereo-clipped": (640, 200),
                      "stereo-module": (640, 240)}[kind]
    gx, gy = np.meshgrid(np.arange(W), np.arange(H))
    grey = rendered.frames[0].astype(float).mean(axis=2)
    inside_any = np.zeros((H, W), bool)
    for sensor in rendered.rig.sensors:
        x0, y0, w, h = sensor.region
        vf = sensor.view_field
        local = np.stack([gx - x0, gy - y0], axis=-1).reshape(-1, 2).astype(float)
        inside = vf.contains(local, margin=2.0).reshape(H, W) & (gx >= x0) & (gx < x0 + w)
        inside_any |= vf.contains(local, margin=-2.0).reshape(H, W) & (gx >= x0) & (gx < x0 + w)
        assert sensor.camera.fov_deg() == pytest.approx(200.0, abs=0.01)
        assert grey[inside].mean() > 30                                        # the room (walls and carpet) in view
    glare = GLARE_GREY if kind == "stereo-module" else 0.0                     # the zoo's sensor: veiling glare
    assert np.abs(grey[~inside_any]).mean() < 3 + glare                        # noise of 2-3 grey levels on black


def test_the_module_proxy_shows_only_the_side_arcs_of_its_clipped_circles():
    """Issue 21's module: 12.5 cm baseline, each circle (radius 1.17 x half its region's height) clipped by the top and
    bottom of its region and inside it left and right."""
    rig = rendered_rig("stereo-module", 1).rig
    assert np.linalg.norm(rig.sensors[1].sensor_from_rig.center) == pytest.approx(0.125, abs=1e-12)
    for sensor in rig.sensors:
        (cx, cy), r, (_, _, w, h) = sensor.view_field.center, sensor.view_field.r_max, sensor.region
        assert r == pytest.approx(1.17 * h / 2, rel=0.01)
        assert cy - r < 0 and cy + r > h - 1 and cx - r > 0 and cx + r < w - 1


def test_the_stereo_lenses_are_12_cm_apart_and_the_dual_lenses_back_to_back():
    stereo, dual = rendered_rig("stereo", 2).rig, rendered_rig("dual-fisheye", 2).rig
    right = stereo.sensors[1].sensor_from_rig
    assert np.linalg.norm(right.center) == pytest.approx(0.12, abs=1e-12)
    assert right.center[0] == pytest.approx(0.12, abs=1e-3)                    # to the right of the left lens
    assert 0.5 < math.degrees(rotation_angle(right.R)) < 3.0                    # nearly parallel, not exactly
    back = dual.sensors[1].sensor_from_rig
    axis_angle = math.degrees(math.acos(np.clip(back.R[2] @ np.array([0.0, 0.0, 1.0]), -1, 1)))
    assert axis_angle == pytest.approx(180.0, abs=1.0)                          # it looks backwards


def test_the_rig_walks_and_turns():
    poses = rig_poses(10)
    centres = np.array([p.center for p in poses])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    turns = [math.degrees(rotation_angle(b.R @ a.R.T)) for a, b in zip(poses[:-1], poses[1:])]
    assert len(poses) == 10 and steps.min() > 0.1 and min(turns) > 5.0
    assert np.linalg.norm(centres[-1] - centres[0]) > 1.0


@pytest.mark.parametrize("kind", ["stereo", "dual-fisheye"])
def test_the_real_matcher_agrees_with_the_rendered_truth(kind):
    rendered = rendered_rig(kind, 3)
    matches = rig_matches(rendered)
    sensors = rendered.rig.sensors
    # 1 px is 0.87 degrees off-axis on these small lenses (r_max 85-115 px for 100 degrees); correct matches lie
    # within it of their epipolar plane, the matcher's outliers anywhere
    for s, pairs in enumerate(matches.per_sensor):
        assert sorted(pairs) == [(0, 1), (0, 2), (1, 2)]
        for (i, j), xy in pairs.items():
            rel = rendered.sensor_from_world(s, j) @ rendered.sensor_from_world(s, i).inverse()
            err = _epipolar_deg(sensors[s].camera, sensors[s].camera, rel, xy)
            assert len(xy) > 100 and np.mean(err < 1.0) > 0.75, (s, i, j, len(xy), np.median(err))
    assert sorted(matches.cross) == [0, 1, 2]
    for k, xy in matches.cross.items():
        err = _epipolar_deg(sensors[0].camera, sensors[1].camera, sensors[1].sensor_from_rig, xy)
        # the stereo lenses overlap over their whole view fields; back-to-back ones in the ring past 90 degrees
        least, share = (150, 0.85) if kind == "stereo" else (15, 0.4)
        assert len(xy) >= least and np.mean(err < 1.0) > share, (k, len(xy), np.median(err))
        if kind == "dual-fisheye":
            theta = np.degrees(np.arccos(np.clip(sensors[0].camera.pixels_to_rays(xy[err < 1.0, :2])[:, 2], -1, 1)))
            assert np.median(theta) > 80                                       # seen at the rim, beyond the side

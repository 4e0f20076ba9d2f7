"""The view fields of multi-lens frames (core/viewfield/multi.py): a rendered side-by-side stereo frame and a
rendered dual-fisheye 2:1 frame split into their two lenses, each view field within the issue's 2 px of the
rendering's truth; the shared real single-lens images stay one lens."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.errors import InputError
from core.synthetic.rig_render import rendered_rig
from core.viewfield.multi import detect_rig_view_fields, view_field_errors_px

#: the issue's goal: a view field found within 2 px of the true boundary
GOAL_PX = 2.0


def _assert_found(found, truth) -> None:
    assert found.n_lenses == 2 and found.rig.layout == truth.layout
    for got, want in zip(found.rig.sensors, truth.sensors):
        assert got.region == want.region
        dc, da = view_field_errors_px(got.view_field, want.view_field)
        assert dc < GOAL_PX and da < GOAL_PX, (want.name, dc, da, found.message)
        np.testing.assert_array_equal(got.sensor_from_rig.R, np.eye(3))


def test_two_lenses_are_found_in_a_stereo_frame():
    rendered = rendered_rig("stereo", 2)
    _assert_found(detect_rig_view_fields(rendered.frames), rendered.rig)


def test_two_circles_are_found_in_a_dual_fisheye_frame_of_the_given_layout():
    rendered = rendered_rig("dual-fisheye", 1)
    found = detect_rig_view_fields(rendered.frames, layout="dual-fisheye")
    _assert_found(found, rendered.rig)
    assert [s.name for s in found.rig.sensors] == ["front", "back"]


def test_stereo_lenses_clipped_by_their_halves_are_found():
    """Each lens's circle is cut by the top and bottom of its half (a 200-degree module on a short sensor)."""
    rendered = rendered_rig("stereo-clipped", 1)
    _assert_found(detect_rig_view_fields(rendered.frames), rendered.rig)


def test_the_real_modules_clipped_lenses_are_found_in_one_frame():
    """Issue 21's module at a quarter of its size: each 4:3 half clips its lens's circle (radius 1.17 x half the
    height) top and bottom, so only the left and right arcs are in view; vignetting, glare, noise and JPEG."""
    rendered = rendered_rig("stereo-module", 1)
    _assert_found(detect_rig_view_fields(rendered.frames), rendered.rig)


def test_unusable_frames_are_named():
    rendered = rendered_rig("stereo", 2)
    with pytest.raises(InputError, match="frame 1 has shape"):
        detect_rig_view_fields([rendered.frames[0], rendered.frames[1][:, :600]])
    with pytest.raises(InputError, match="layout must be one of"):
        detect_rig_view_fields(rendered.frames, layout="files")


@pytest.mark.parametrize("folder", ["ocamcalib_fisheye2", "ocamcalib_fisheye190", "ocamcalib_kaidan_catadioptric",
                                    "omnidir_catadioptric"])
def test_a_single_lens_image_is_not_split(shared_data, folder):
    paths = sorted(p for p in (shared_data / "omni" / folder).iterdir()
                   if p.suffix.lower() in (".jpg", ".png", ".bmp"))[:2]
    found = detect_rig_view_fields([cv2.imread(str(p)) for p in paths])
    assert found.n_lenses == 1 and found.rig is None, found.message
    assert found.message.startswith("one lens")


def test_a_given_layout_splits_the_frame_and_leaves_a_lens_without_boundary_unset():
    rendered = rendered_rig("stereo", 1)
    frame = rendered.frames[0].copy()
    frame[:, 320:] = np.random.default_rng(0).integers(60, 200, frame[:, 320:].shape)   # no lens on the right
    found = detect_rig_view_fields([frame], layout="side-by-side")
    left, right = found.rig.sensors
    assert right.view_field is None and "right lens in region [320, 0, 320, 240]: no view-field boundary" in found.message
    dc, da = view_field_errors_px(left.view_field, rendered.rig.sensors[0].view_field)
    assert dc < GOAL_PX and da < GOAL_PX

"""The view field of one lens from all its images (core/viewfield/joint.py).

Rendered lenses come from core/synthetic/lens_zoo.py: one ray per pixel, an optical blur of sigma 0.7 px, noise
sigma 3 grey levels; on clean rendered disks the detector reaches 0.04 px (docs/viewfield/README.md), so a
tolerance of 0.5 px in the centre and the radius leaves room for the low-contrast rim and still fails on any
fit that picks a wrong edge (those are tens of pixels off).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.errors import EstimationError, InputError
from core.io.ocamcalib import read_ocamcalib
from core.synthetic.lens_zoo import lens_zoo, render_lens_views
from core.viewfield.detect import DetectionResult, DetectOptions, detect_view_field
from core.viewfield.joint import ImageAgreement, JointDetection, detect_view_field_jointly, view_fields_to_use
from core.viewfield.precalibration import ViewField


def _case(name: str, width: int = 240):
    return next(c for c in lens_zoo(width) if c.name.startswith(name))


def test_clipped_circle_with_carpet_at_the_rim():
    """The circle leaves the frame at the top and bottom; a dark grey carpet under 35 % vignetting runs to the
    rim. The joint view field matches the rendering camera's; an image is flagged exactly when its own fit is
    more than 2 px off the truth (at this size one of the three is: the rim is too faint in it alone)."""
    case = _case("clipped top/bottom")
    images = render_lens_views(case, n_views=3, seed=5)
    truth = case.camera.view_field
    h = case.image_size[1]
    assert 2 * truth.r_max > h  # the circle really is clipped
    joint = detect_view_field_jointly(images)
    vf = joint.view_field
    assert math.hypot(*np.subtract(vf.center, truth.center)) < 0.5, (vf, truth)
    assert abs(vf.r_max - truth.r_max) < 0.5, (vf, truth)
    assert not joint.uncertain
    for a in joint.per_image:
        own = a.detection.view_field
        assert a.agrees == (math.hypot(*np.subtract(own.center, truth.center)) < 2.0), a
    assert joint.envelope.shape == images[0].shape[:2]


def test_a_stray_per_image_fit_is_flagged_and_not_used():
    """A hyperbolic mirror with the camera's dark reflection in the middle; image 2's own fit is the edge of that
    disc (prefer="innermost"), 80 % of r_max off. It is flagged by name and the joint view field is the mirror's."""
    case = _case("hyperbolic")
    images = render_lens_views(case, n_views=3, seed=2)
    dets = [detect_view_field(img) for img in images]
    dets[1] = detect_view_field(images[1], DetectOptions(prefer="innermost", min_radius_fraction=0.1))
    truth = case.camera.view_field
    assert dets[1].view_field.r_max < 0.5 * truth.r_max  # really the disc
    joint = detect_view_field_jointly(images, detections=dets, names=["a.png", "b.png", "c.png"])
    assert [a.agrees for a in joint.per_image] == [True, False, True]
    assert math.hypot(*np.subtract(joint.view_field.center, truth.center)) < 0.5
    assert abs(joint.view_field.r_max - truth.r_max) < 0.5
    flag = [w for w in joint.warnings if "b.png" in w]
    assert len(flag) == 1 and "not used" in flag[0] and "a.png" not in flag[0]


def test_no_boundary_in_view_is_refused_or_warned():
    """Cut-outs of the inside of the images (the middle 40 %, enlarged): no boundary anywhere. The result is
    either refused or carries the uncertain-view-field warning."""
    case = _case("circle inside")
    images = render_lens_views(case, n_views=3, seed=7)
    crops = _cut_outs(images)
    try:
        joint = detect_view_field_jointly(crops)
    except EstimationError:
        return
    assert joint.uncertain
    assert sum("rests on an uncertain view field" in x for x in joint.warnings) == 1
    # uncertain: each image is calibrated with its own fit, not with the joint one
    for a, vf in zip(joint.per_image, view_fields_to_use(joint)):
        assert (vf == joint.view_field) == (a.detection is None)


def _cut_outs(images):
    h, w = images[0].shape[:2]
    return [cv2.resize(im[int(0.3 * h):int(0.7 * h), int(0.3 * w):int(0.7 * w)], (w, h)) for im in images]


def test_the_mirror_s_camera_reflection_is_not_a_view_field():
    """Cut-outs of a hyperbolic mirror's images keep the camera's own reflection, a dark disc: a true circle, but
    brighter outside than inside. Each image alone takes it for the boundary; together they are refused, naming
    the circle as an inner boundary. On the full images the mirror's rim is still found."""
    case = _case("hyperbolic")
    images = render_lens_views(case, n_views=3, seed=3)
    crops = _cut_outs(images)
    dets = [detect_view_field(c) for c in crops]
    assert all(d.confidence > 0.5 for d in dets)  # the per-image detector is confidently wrong here
    with pytest.raises(EstimationError, match="brighter outside than inside"):
        detect_view_field_jointly(crops, detections=dets)
    joint = detect_view_field_jointly(images)
    truth = case.camera.view_field
    assert math.hypot(*np.subtract(joint.view_field.center, truth.center)) < 0.5
    assert abs(joint.view_field.r_max - truth.r_max) < 0.5


def _agreement(vf, agrees=True):
    return ImageAgreement("x", None if vf is None else DetectionResult(vf, np.zeros((0, 2)), 1.0, 1.0, 0.5, 0.9, "t"),
                          0.0, 0.0, 0.0, agrees)


def _joint(vf, per_image, uncertain):
    return JointDetection(vf, 0.9, None, tuple(per_image), np.zeros((2, 2)), np.zeros((2, 2)), (), uncertain)


def test_view_fields_to_use_follow_one_rule():
    """A certain joint view field is used for every image, also for a stray one; an uncertain one only for images
    without a fit of their own, the others keep their own fits (two that agree are averaged: one lens)."""
    joint_vf = ViewField.circle(320, 240, 300)
    a, b = ViewField.circle(330, 250, 290), ViewField.circle(331, 251, 291)
    stray = ViewField.circle(100, 100, 80)
    certain = _joint(joint_vf, [_agreement(a), _agreement(stray, False), _agreement(None, False)], False)
    assert view_fields_to_use(certain) == [joint_vf] * 3
    uncertain = _joint(joint_vf, [_agreement(a), _agreement(b), _agreement(None, False), _agreement(stray, False)],
                       True)
    vfs = view_fields_to_use(uncertain)
    assert vfs[0] == vfs[1] and vfs[0].center == pytest.approx((330.5, 250.5)) and vfs[0].r_max == pytest.approx(290.5)
    assert vfs[2] == joint_vf and vfs[3] == stray


def test_images_of_different_sizes_are_refused():
    img = np.zeros((60, 80), np.uint8)
    with pytest.raises(InputError, match="image 1 is 70 x 60"):
        detect_view_field_jointly([img, np.zeros((60, 70), np.uint8)])


def test_fisheye2_joint_centre_agrees_with_ocamcalib(shared_data):
    """Four real images of the ocamcalib_fisheye2 lens: the joint centre lies within 2.5 px of OCamCalib's
    distortion centre (an independent calibration; the lens's soft rim is defined to about 2 px: the hand
    points of tests/core/viewfield/test_real_images.py lie 1.4 px RMS about their circle)."""
    folder = shared_data / "omni" / "ocamcalib_fisheye2"
    images = [cv2.imread(str(folder / f"Fisheye2_{k}.jpg")) for k in range(1, 5)]
    row, col = read_ocamcalib(folder / "calib_results.txt").center_rc
    joint = detect_view_field_jointly(images)
    assert math.hypot(joint.view_field.center[0] - col, joint.view_field.center[1] - row) < 2.5
    assert 280 < joint.view_field.r_max < 292
    assert not joint.uncertain, joint.warnings


def test_centre_uncertainty_adds_the_systematic_part():
    """The centre's standard deviation for a bundle adjustment's prior: the fit's statistical one and 1 % of r_max
    in quadrature (3-4-5: 3 px statistical, r_max 400 px); no statistical estimate (nan) leaves the systematic."""
    from core.viewfield.joint import centre_std_px
    from core.viewfield.precalibration import ViewField

    vf = ViewField.circle(300.0, 200.0, 400.0)
    assert np.allclose(centre_std_px(vf, (3.0, 0.0)), [5.0, 4.0])
    assert np.allclose(centre_std_px(vf, (np.nan, np.nan)), [4.0, 4.0])

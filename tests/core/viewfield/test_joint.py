"""The view field of one lens from all its images (core/viewfield/joint.py).

Rendered lenses come from core/synthetic/lens_zoo.py: one ray per pixel, an optical blur of sigma 0.7 px, noise
sigma 3 grey levels; on clean rendered disks the detector reaches 0.04 px (docs/viewfield/README.md), so a
tolerance of 0.5 px in the centre and the radius leaves room for the low-contrast rim and still fails on any
fit that picks a wrong edge (those are tens of pixels off).
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from core.errors import EstimationError, InputError
from core.io.ocamcalib import read_ocamcalib
from core.synthetic.lens_zoo import lens_zoo, render_lens_views
from core.viewfield.detect import DetectionResult, DetectOptions, detect_view_field
from core.viewfield.joint import (JOINT, NO_BOUNDARY, PER_IMAGE_MERGE, ImageAgreement, JointDetection,
                                  conflicting_fits, detect_view_field_jointly, lens_view_fields, view_fields_to_use)
from core.viewfield.precalibration import ViewField


def _case(name: str, width: int = 240):
    return next(c for c in lens_zoo(width) if c.name.startswith(name))


def test_clipped_circle_with_carpet_at_the_rim():
    """The circle leaves the frame at the top and bottom; a dark grey carpet under 35 % vignetting runs to the
    rim. The joint view field matches the rendering camera's; an image is flagged exactly when its own fit is
    more than 2 px off the truth (at this size one of the three is: the rim is too faint in it alone)."""
    case = _case("clipped top/bottom")
    images = render_lens_views(case, n_views=3, seed=5, face_size=128)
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
    images = render_lens_views(case, n_views=3, seed=2, face_size=128)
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
    images = render_lens_views(case, n_views=3, seed=7, face_size=128)
    crops = _cut_outs(images)
    try:
        joint = detect_view_field_jointly(crops)
    except EstimationError:
        return
    assert joint.uncertain
    assert sum("rests on an uncertain view field" in x for x in joint.warnings) == 1


def test_without_a_boundary_the_calibration_starts_from_the_image_centre():
    """The same cut-outs through the pipeline's rule: no image's own fit is taken; every image starts from the
    image centre with r_max = half the diagonal (a full-frame lens), and the centre is to be refined."""
    case = _case("circle inside")
    crops = _cut_outs(render_lens_views(case, n_views=3, seed=7, face_size=128))
    lens = lens_view_fields(crops)
    w, h = case.image_size
    assert lens.source == NO_BOUNDARY and lens.refine_centre
    assert all(vf == ViewField.circle((w - 1) / 2, (h - 1) / 2, math.hypot(w, h) / 2) for vf in lens.view_fields)
    assert "no view-field boundary" in lens.message and "refines the centre" in lens.message


def _cut_outs(images):
    h, w = images[0].shape[:2]
    return [cv2.resize(im[int(0.3 * h):int(0.7 * h), int(0.3 * w):int(0.7 * w)], (w, h)) for im in images]


def test_the_mirror_s_camera_reflection_is_not_a_view_field():
    """Cut-outs of a hyperbolic mirror's images keep the camera's own reflection, a dark disc: a true circle, but
    brighter outside than inside. Each image alone takes it for the boundary; together they are refused, naming
    the circle as an inner boundary. On the full images the mirror's rim is still found."""
    case = _case("hyperbolic")
    images = render_lens_views(case, n_views=3, seed=3, face_size=128)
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


def _joint(vf, per_image, confidence=0.9):
    return JointDetection(vf, confidence, None, tuple(per_image), np.zeros((480, 640)), np.zeros((480, 640)))


def test_view_fields_to_use_follow_one_rule():
    """Per-image fits that agree, with the joint view field within their spread of their mean: their mean (what
    the pipeline used before the joint detection). The joint one farther than their spread, or a stray fit, or an
    image without a fit: the joint one for every image, never a per-image fit. No boundary in view (confidence
    under 0.3): the image centre and the half diagonal of the 640 x 480 frame, 400 px."""
    a, b, c = ViewField.circle(330, 250, 290), ViewField.circle(331, 251, 291), ViewField.circle(329.5, 249, 290.5)
    near = ViewField.circle(330.3, 250.1, 290.6)  # 0.3 px from their mean; their centres scatter by 1.3 px
    lens = view_fields_to_use(_joint(near, [_agreement(a), _agreement(b), _agreement(c)]))
    assert lens.source == PER_IMAGE_MERGE and not lens.refine_centre
    assert all(vf.center == pytest.approx((330.1667, 250.0), abs=1e-3) and vf.r_max == pytest.approx(290.5)
               for vf in lens.view_fields)
    far = ViewField.circle(333, 250, 290.5)      # 2.8 px from their mean: beyond their spread
    lens = view_fields_to_use(_joint(far, [_agreement(a), _agreement(b), _agreement(c)]))
    assert lens.source == JOINT and lens.view_fields == (far,) * 3
    stray = ViewField.circle(100, 100, 80)
    for per_image in ([_agreement(a), _agreement(stray, False), _agreement(c)],
                      [_agreement(a), _agreement(None, False), _agreement(c)]):
        lens = view_fields_to_use(_joint(near, per_image))
        assert lens.source == JOINT and lens.view_fields == (near,) * 3
    lens = view_fields_to_use(_joint(near, [_agreement(a), _agreement(b)], confidence=0.2))
    assert lens.source == NO_BOUNDARY and lens.refine_centre
    assert lens.view_fields == (ViewField.circle(319.5, 239.5, 400.0),) * 2


def test_images_own_fits_that_contradict_the_joint_one_are_a_conflict():
    """Half or more of the confident per-image fits disagree with the joint view field: a conflict (the trust
    check names it); fewer, or only unconfident ones: none."""
    vf = ViewField.circle(320, 240, 300)
    ok, bad = _agreement(vf), _agreement(vf, False)
    assert conflicting_fits([ok, bad]) == [bad]
    assert conflicting_fits([ok, ok, bad]) == []
    faint = ImageAgreement("y", DetectionResult(vf, np.zeros((0, 2)), 0.2, 1.0, 0.5, 0.1, "t"), 0.0, 0.0, 9.0, False)
    assert conflicting_fits([ok, faint]) == []
    # a confident fit that its image's own edges support less than the joint one is no contradiction
    weak = replace(bad, detection=replace(bad.detection, inlier_fraction=0.6, confidence=0.35))
    assert conflicting_fits([ok, replace(weak, joint_support=0.99)]) == []
    assert conflicting_fits([ok, replace(weak, joint_support=0.5)]) != []


def test_a_weaker_reading_of_the_same_rim_is_no_contradiction():
    """Two of three images come with their own fits 5 % of r_max off the rim, confident (0.35) but with only 60 %
    of their profiles on them: the images' own edges lie on the joint view field (support near 1 in each), so the
    fits are flagged and not used, yet they do not contradict it (the elliptical mirror's zoo case at 960 px, whose
    minor-axis circles made a false not-trustworthy warning). The same fits with every profile on them do."""
    case = _case("circle inside")
    images = render_lens_views(case, n_views=3, seed=5, face_size=128)
    truth = case.camera.view_field
    off = ViewField.circle(truth.center[0] + 0.05 * truth.r_max, truth.center[1], truth.r_max)
    angles = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    rim = np.column_stack([off.center[0] + off.r_max * np.cos(angles), off.center[1] + off.r_max * np.sin(angles)])
    own = detect_view_field(images[0])
    for inliers, conflict in ((0.6, False), (1.0, True)):
        weak = DetectionResult(off, rim, inliers, 1.0, 0.5, 0.35, "t")
        joint = detect_view_field_jointly(images, detections=[own, weak, weak])
        assert [a.agrees for a in joint.per_image] == [True, False, False]
        assert all(a.joint_support > 0.9 for a in joint.per_image), [a.joint_support for a in joint.per_image]
        assert bool(conflicting_fits(joint.per_image)) == conflict
        assert joint.uncertain == conflict
        assert math.hypot(*np.subtract(joint.view_field.center, truth.center)) < 0.5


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


def test_own_detections_on_worker_processes_equal_those_in_this_process():
    """The images' own detections run as executor tasks (core/parallel.py): on two worker processes the lens's
    view fields, each image's own fit and a failed detection's message are those of the serial run, bit for bit
    (each detection is seeded by its options, so no process may change a result), and the results come back in
    the images' order (a flat grey image among them fails, by name, in its place)."""
    from core.parallel import ProcessExecutor, SerialExecutor
    from core.viewfield.joint import own_detections

    case = _case("circle inside")
    images = render_lens_views(case, n_views=3, seed=4, face_size=128)
    flat = np.full_like(images[0], 128)
    with ProcessExecutor(2) as executor:
        apart = lens_view_fields(images, executor=executor)
        apart_own = own_detections([images[0], flat, images[2]], executor=executor)
    here = lens_view_fields(images, executor=SerialExecutor())
    here_own = own_detections([images[0], flat, images[2]])
    assert apart.view_fields == here.view_fields and apart.source == here.source
    assert [a.detection.view_field for a in apart.joint.per_image] == \
        [a.detection.view_field for a in here.joint.per_image]
    assert isinstance(apart_own[1], str) and "no contrast" in apart_own[1] and apart_own[1] == here_own[1]
    assert apart_own[0].view_field == here_own[0].view_field == here.joint.per_image[0].detection.view_field
    truth = case.camera.view_field
    assert math.hypot(*np.subtract(apart.view_fields[0].center, truth.center)) < 0.5


def test_joint_detection_on_worker_processes_equals_the_serial_one():
    """The envelope's detection and the pooled refits about the starts run as executor tasks: on two worker
    processes the joint detection of a mirror's views is the serial one bit for bit: its ellipse, edge points,
    confidence, which start won (method), the fit's messages, the per-image agreements, the warnings and the inner
    boundaries; and its centre lies within 2 px of the truth."""
    from core.parallel import ProcessExecutor
    from core.viewfield.joint import detect_view_field_jointly, own_detections

    case = _case("hyperbolic mirror, own reflection")
    images = render_lens_views(case, n_views=3, seed=2, face_size=128)
    detections = own_detections(images)
    here = detect_view_field_jointly(images, detections=detections)
    with ProcessExecutor(2) as executor:
        apart = detect_view_field_jointly(images, detections=detections, executor=executor)
    assert apart.view_field == here.view_field and apart.confidence == here.confidence
    assert apart.detection.boundary_points.tobytes() == here.detection.boundary_points.tobytes()
    assert (apart.detection.method, apart.detection.messages, apart.detection.rms_px) == \
        (here.detection.method, here.detection.messages, here.detection.rms_px)
    assert apart.per_image == here.per_image and apart.warnings == here.warnings
    assert apart.inner_boundaries == here.inner_boundaries and apart.centre_sigma_px == here.centre_sigma_px
    truth = case.camera.view_field
    assert math.hypot(*np.subtract(here.view_field.center, truth.center)) < 2.0


def test_no_task_of_the_joint_detection_carries_more_than_one_image():
    """A worker's memory holds the images its tasks carry (issue 17: the 200-view walk's workers peaked at 1.6 GB
    each when every pooled refit was one task holding all the images): each task the joint detection gives its
    executor, pickled as a worker process receives it, is smaller than two of the images; the detection through
    that executor is the serial one."""
    import pickle

    from core.parallel import SerialExecutor
    from core.viewfield.joint import own_detections

    class Measuring(SerialExecutor):
        largest = 0

        def _run(self, fn, tasks, table, reporter, label):
            for t in tasks:
                self.largest = max(self.largest, len(pickle.dumps((fn, [table[k] for k in t]))))
            return super()._run(fn, tasks, table, reporter, label)

    case = _case("clipped top/bottom")
    images = render_lens_views(case, n_views=6, seed=3)
    detections = own_detections(images)
    measuring = Measuring()
    apart = detect_view_field_jointly(images, detections=detections, executor=measuring)
    here = detect_view_field_jointly(images, detections=detections)
    assert measuring.largest < 2 * images[0].nbytes
    assert apart.view_field == here.view_field and apart.per_image == here.per_image
    assert apart.detection.boundary_points.tobytes() == here.detection.boundary_points.tobytes()

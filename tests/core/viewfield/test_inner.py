"""The inner ellipse of a view field: what it masks, how it is stored, and its detection on rendered images."""

from __future__ import annotations

import json

import numpy as np
import pytest

import core.io.project as project_io
from core.cameras import make_model
from core.cameras.base import Camera
from core.features.points import FeatureOptions, detect_features, view_field_mask
from core.io.project import ProjectError, load_project, save_project
from core.scene.project import ImageInfo
from core.synthetic.lens_zoo import lens_zoo, render_lens_views
from core.viewfield.fit import ellipse_distances
from core.viewfield.inner import InnerOptions, detect_inner_boundary, family_evidence, with_inner_boundary
from core.viewfield.precalibration import ViewField, ViewFieldError, shared_view_fields
from tests.core.project_samples import full_project, test_model  # noqa: F401

OUTER = ViewField((320.0, 240.0), (200.0, 190.0), 10.0)
INNER = ViewField((322.0, 238.0), (40.0, 36.0), -20.0)


def test_contains_excludes_the_inner_ellipse_and_its_margin():
    vf = OUTER.with_inner(INNER)
    # along the inner ellipse's major axis (angle -20 deg): 30 px from its centre is inside it, 50 px is not
    axis = np.array([np.cos(np.radians(-20.0)), np.sin(np.radians(-20.0))])
    pts = np.array(INNER.center) + np.outer([0.0, 30.0, 39.0, 41.0, 50.0], axis)
    assert vf.contains(pts).tolist() == [False, False, False, True, True]
    # a margin grows the inner ellipse (in its own precalibrated px) as it shrinks the outer one
    assert vf.contains(pts, margin=4.0).tolist() == [False, False, False, False, True]
    assert OUTER.contains(pts).all()  # without the inner ellipse every point is seen
    assert vf.in_inner(pts).tolist() == [True, True, True, False, False]
    assert not OUTER.in_inner(pts).any()


def test_inner_ellipse_must_lie_inside_and_be_smaller():
    with pytest.raises(ViewFieldError, match="must be below the outer"):
        OUTER.with_inner(ViewField((320.0, 240.0), (250.0, 100.0)))
    with pytest.raises(ViewFieldError, match="lies outside the outer ellipse"):
        OUTER.with_inner(ViewField((600.0, 240.0), (20.0, 20.0)))
    with pytest.raises(ViewFieldError, match="cannot hold an inner ellipse"):
        OUTER.with_inner(INNER.with_inner(ViewField((322.0, 238.0), (5.0, 5.0))))


def test_dict_round_trip_and_old_dicts():
    vf = OUTER.with_inner(INNER)
    d = vf.to_dict()
    assert set(d["inner"]) == {"center", "semi_axes", "angle_deg"}
    assert ViewField.from_dict(json.loads(json.dumps(d))) == vf
    assert "inner" not in OUTER.to_dict()  # the files of a fish-eye stay as they were
    assert ViewField.from_dict({"center": [1.0, 2.0], "semi_axes": [30.0, 20.0]}).inner is None
    with pytest.raises(ViewFieldError, match="view field inner: view field semi_axes must be two numbers"):
        ViewField.from_dict({**OUTER.to_dict(), "inner": {"center": [320, 240], "semi_axes": [5]}})


def test_derived_view_fields_keep_the_inner_ellipse():
    vf = OUTER.with_inner(INNER)
    half = vf.scaled(0.5)
    assert half.inner == ViewField((161.0, 119.0), (20.0, 18.0), -20.0)
    cam = Camera(make_model("fisheye_linear"), np.array([0.008]), vf)
    moved = cam.with_full_params(np.array([0.008, 321.0, 241.0]))
    assert moved.view_field.center == (321.0, 241.0) and moved.view_field.inner == INNER
    merged = shared_view_fields([vf, ViewField((320.4, 240.2), (200.2, 190.1), 10.0, INNER)])
    assert merged[0].inner == INNER
    assert shared_view_fields([vf, ViewField((320.4, 240.2), (200.2, 190.1), 10.0)])[0].inner is None


def test_detection_mask_and_features_leave_the_inner_ellipse_out():
    vf = OUTER.with_inner(INNER)
    mask = view_field_mask((480, 640), vf, margin_px=2.0) > 0
    ys, xs = np.nonzero(mask)
    assert not vf.in_inner(np.column_stack([xs, ys]), 2.0).any()
    assert mask[240, 470] and not mask[238, 322]
    rng = np.random.default_rng(3)
    texture = (rng.random((60, 80)) * 255).astype(np.uint8)
    image = np.kron(texture, np.ones((8, 8), np.uint8))  # 480 x 640 blocks: many corners everywhere
    for options in (FeatureOptions(), FeatureOptions(detection_radius_px=100.0)):  # full size and reduced
        seen = detect_features(image, vf, options).xy
        everywhere = detect_features(image, OUTER, options).xy
        assert len(seen) > 100
        assert np.sum(INNER.precalibrated_radius(everywhere) < INNER.r_max - 3) > 10  # there were some
        assert not np.any(INNER.precalibrated_radius(seen) < INNER.r_max - 1.0)


# ---- project format 4 ----------------------------------------------------------------------------
def test_project_round_trip_with_an_inner_ellipse(tmp_path, test_model):
    project = full_project(tmp_path / "p")
    inner_vf = ViewField((31.5, 23.5), (20.0, 18.5), 12.5, ViewField((31.0, 24.0), (4.0, 3.5), 0.0))
    images = (ImageInfo(project.images[0].path, project.images[0].size, inner_vf),) + project.images[1:]
    from dataclasses import replace
    save_project(replace(project, images=images))
    doc = json.loads((tmp_path / "p" / "project.json").read_text())
    assert doc["format_version"] == project_io.FORMAT_VERSION == 7
    assert doc["images"][0]["view_field"]["inner"]["semi_axes"] == [4.0, 3.5]
    assert "inner" not in doc["images"][2]["view_field"]
    assert load_project(tmp_path / "p").images[0].view_field == inner_vf


def test_version_3_project_migrates_and_a_bad_inner_ellipse_is_named(tmp_path, test_model):
    folder = tmp_path / "p"
    save_project(full_project(folder))
    path = folder / "project.json"
    doc = json.loads(path.read_text())
    doc["format_version"] = 3
    path.write_text(json.dumps(doc))
    loaded = load_project(folder)  # a file written before the inner ellipse existed
    assert all(im.view_field is None or im.view_field.inner is None for im in loaded.images)
    assert loaded.images[0].view_field.center == (31.5, 23.5)
    doc["images"][0]["view_field"]["inner"] = {"center": [31, 24], "semi_axes": [4, 3]}
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=r"images\[0\].view_field.inner: is not part of format_version 3"):
        load_project(folder)
    doc["format_version"] = 4
    doc["images"][0]["view_field"]["inner"] = {"center": [31, 24], "semi_axes": [-4, 3]}
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=r"images\[0\].view_field.inner.semi_axes: must be two positive"):
        load_project(folder)
    doc["images"][0]["view_field"]["inner"] = {"center": [31, 24], "semi_axes": [40, 30]}
    path.write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=r"images\[0\].view_field: view field inner semi-axis 40"):
        load_project(folder)


# ---- detection on rendered images: the zoo's truth is known ------------------------------------------------
@pytest.fixture(scope="module")
def zoo_views():
    return {case.name: (case, render_lens_views(case, n_views=4, seed=0, face_size=128)) for case in lens_zoo(640)}


def test_rendered_mirror_reflection_is_found_and_fish_eyes_have_none(zoo_views):
    for name, (case, images) in zoo_views.items():
        vf = case.camera.view_field
        evidence = family_evidence(images, vf)
        if case.dark_disc > 0:
            # the renderer paints the disc r < dark_disc * r_max (lens_zoo.render_lens_views)
            truth = vf.from_precalibrated(case.dark_disc * vf.r_max
                                          * np.stack([np.cos(np.arange(64) / 64 * 2 * np.pi),
                                                      np.sin(np.arange(64) / 64 * 2 * np.pi)], axis=1))
            assert evidence.family == "mirror", (name, evidence.reasons)
            assert np.abs(ellipse_distances(evidence.inner.ellipse, truth)).max() < 0.5
            assert evidence.confidence > 0.8
        else:
            assert evidence.family == "fisheye", (name, evidence.reasons)
            assert evidence.inner.ellipse is None and evidence.reasons[0].startswith("no central blob")


def test_with_inner_boundary_only_for_one_camera(zoo_views):
    case, images = zoo_views["hyperbolic mirror, own reflection"]
    vf = case.camera.view_field
    both = with_inner_boundary([vf, vf], images[:2])
    assert both[0].inner is not None and both[0] == both[1]
    other = ViewField((vf.center[0] + 9, vf.center[1]), vf.semi_axes)
    assert with_inner_boundary([vf, other], images[:2]) == [vf, other]  # two lenses: left alone
    fish_case, fish_images = zoo_views["circle inside"]
    fvf = fish_case.camera.view_field
    assert with_inner_boundary([fvf, fvf], fish_images[:2]) == [fvf, fvf]


def test_options_are_checked():
    with pytest.raises(Exception, match="n_rays must be an integer >= 16"):
        InnerOptions(n_rays=4)
    with pytest.raises(Exception, match="min_support must lie in"):
        InnerOptions(min_support=1.5)
    with pytest.raises(Exception, match="view_field must be a ViewField"):
        detect_inner_boundary([np.zeros((64, 64), np.uint8)], {"center": [3, 3]})

"""The inner boundary of the shared real mirror images against hand measurements, and the family evidence on
every shared set and sample project.

How the expected points were measured (by a person, not by this code): the per-pixel maximum over all images
of a set (the camera's reflection is dark in every image) was cropped about the central blob, enlarged 4-5x
with a labelled pixel grid (every 5 or 10 px) and looked at in an image viewer, to see where the blob ends;
then, along rows, columns (Kaidan) or rays from the blob's eye-estimated centre (omnidir), the grey values of
that maximum image, and for Kaidan of single images (KaidanOmni1, 5, 9, 13, 17), were read out and the boundary
placed where the value is half-way between the blob's (Kaidan 1-8 of 255, omnidir about 37) and its surround's
just outside. On Kaidan the blob is the camera's lens (a black disc) and, above it, its darker body; at the
upper left it touches a dark-grey cupboard (20-28 of 255) and at the upper right the camera's holder (about
38): the boundary there was read as the step off the black. An ellipse fits these points within 0.8 px
(Kaidan) and 1.5 px (omnidir), so the points are one ellipse each as well as they can be read.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from core.features.points import FeatureOptions, detect_features, match_features
from core.io.project import load_project
from core.viewfield.fit import ellipse_distances
from core.viewfield.inner import family_evidence
from core.viewfield.joint import detect_view_field_jointly

REPO = Path(__file__).resolve().parents[3]

# (x, y) px, pixel centres; read as the module docstring says
HAND_INNER = {
    # rows 210, 240, 270 both sides (240 left only: on its right the blob fades into the holder), column 324
    # top and bottom, columns 300 and 350 bottom
    "ocamcalib_kaidan_catadioptric": [(270.5, 240.0), (324.0, 176.5), (324.0, 299.3), (277.0, 270.0),
                                      (372.9, 270.0), (275.7, 210.0), (372.5, 210.0), (300.0, 293.5),
                                      (350.0, 292.8)],
    # rays from (629, 432) every 20-25 degrees over the upper half and the sides (the lower half is the
    # camera's mount: a bar and a pole, no boundary)
    "omnidir_catadioptric": [(690.5, 432.0), (687.5, 453.3), (687.0, 410.9), (672.1, 388.9), (649.7, 375.1),
                             (629.0, 371.4), (608.5, 375.6), (586.1, 389.1), (571.4, 411.0), (568.7, 432.0),
                             (570.3, 453.4)],
}
FISHEYE_SETS = ("ocamcalib_fisheye2", "ocamcalib_fisheye190")


def _images(shared_data: Path, folder: str) -> list[np.ndarray]:
    paths = sorted((shared_data / "omni" / folder).glob("*.jpg"),
                   key=lambda p: int("".join(filter(str.isdigit, p.stem))))  # by number: 2 before 10
    images = [cv2.imread(str(p)) for p in paths]
    assert paths and all(im is not None for im in images), f"cannot read the images of {folder}"
    return images


@pytest.fixture(scope="module")
def evidence(shared_data: Path) -> dict:
    out = {}
    for folder in (*HAND_INNER, *FISHEYE_SETS):
        images = _images(shared_data, folder)
        outer = detect_view_field_jointly(images).view_field
        out[folder] = (images, outer, family_evidence(images, outer))
    return out


@pytest.mark.parametrize("folder", sorted(HAND_INNER))
def test_inner_boundary_within_3px_of_the_hand_points(evidence, folder):
    _, _, found = evidence[folder]
    assert found.family == "mirror", found.reasons
    assert found.inner.found
    d = ellipse_distances(found.inner.ellipse, np.array(HAND_INNER[folder]))
    assert np.abs(d).max() <= 3.0, np.round(d, 2)


@pytest.mark.parametrize("folder", FISHEYE_SETS)
def test_fish_eye_sets_say_fisheye(evidence, folder):
    _, _, found = evidence[folder]
    assert found.family == "fisheye", found.reasons
    assert found.inner.ellipse is None


@pytest.mark.parametrize("sample", ["fisheye190_room", "fisheye_room_walk"])
def test_rendered_fish_eye_samples_say_fisheye(sample):
    project = load_project(REPO / "sample_projects" / sample)
    images = [cv2.imread(str(project.folder / im.path)) for im in project.images]
    found = family_evidence(images, project.images[0].view_field)
    assert found.family == "fisheye", found.reasons


def test_no_match_inside_the_camera_reflection(evidence):
    """Kaidan images 1 and 5 matched with and without the inner ellipse: without it, matches land on the
    camera's reflection (the blob's rim is static in a static camera); with it, none does."""
    images, outer, found = evidence["ocamcalib_kaidan_catadioptric"]
    vf = outer.with_inner(found.inner.ellipse)
    options = FeatureOptions()
    inside = {}
    for name, field in (("without", outer), ("with", vf)):
        m = match_features(detect_features(images[0], field, options),
                           detect_features(images[4], field, options), options).xy
        inside[name] = int((vf.in_inner(m[:, :2]) | vf.in_inner(m[:, 2:])).sum())
        assert len(m) > 100
    assert inside["without"] > 0 and inside["with"] == 0, inside

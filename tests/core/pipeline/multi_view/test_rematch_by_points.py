"""Poses from points only after a guided re-match (core/pipeline/multi_view/rematch.py, incremental.py): on the
synthetic turntable of 7 fish-eye views of 183 deg (20 % outliers, sigma 0.5 px), an image that only a pair's own
relative pose could register is refused by the run after a re-match (``register_from_pairs=False``) and left out of
the poses a re-match starts from (``IncrementalError.points_cams_from_world``); an image not posed is registered by
absolute pose on its tentative matches to the points of the posed pairs (``register_by_points``) where the truth has
it, and left unposed when its matches to them are wrong."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.pipeline.multi_view.incremental import (MIN_REGISTRATION_INLIERS, IncrementalError, reconstruct_incremental,
                                                  registration_threshold_rad)
from core.pipeline.multi_view.rematch import register_by_points
from tests.core.pipeline.multi_view.test_incremental import OPTIONS
from tests.core.pipeline.multi_view.test_sequence_order import N, SIZE, VF, lens, synthetic_matches

WEAK = 6


def _only_a_pair_registers_the_weak_image(matches):
    """The matches with image WEAK in pair (5, WEAK) only, 10 of them linked to the other images' tracks and the
    rest moved by 0.01 px in image 5 (far below sigma, but no longer the same feature there): WEAK sees at most 10
    triangulated points, too few for an absolute pose (MIN_REGISTRATION_INLIERS), enough for the scale of the pair's
    pose."""
    out = {key: xy for key, xy in matches.items() if WEAK not in key}
    xy = matches[(5, WEAK)].copy()
    xy[10:, :2] += 0.01
    out[(5, WEAK)] = xy
    return out


@pytest.mark.slow
def test_an_image_only_a_pairs_own_pose_registers_is_refused_after_a_rematch():
    matches = _only_a_pair_registers_the_weak_image(synthetic_matches(list(range(N)))[0])
    # with the fallback, image WEAK is tried by the pair's relative pose (registered so, or refused naming it: how
    # many of its few points that pose puts on their rays depends on the initial pair's lens, not on this flag)
    try:
        by_pair = reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
        assert any(s["name"].startswith(f"image {WEAK} registered (relative pose of pair") for s in by_pair.steps)
    except IncrementalError as exc:
        assert f"image {WEAK}: the relative pose of pair (5, {WEAK})" in str(exc), str(exc)
    with pytest.raises(IncrementalError, match=rf"images \[{WEAK}\] cannot be registered .*no image is registered "
                                               rf"from a pair's relative pose") as stopped:
        reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS, register_from_pairs=False)
    assert sorted(stopped.value.points_cams_from_world) == [k for k in range(N) if k != WEAK]


def test_the_poses_a_rematch_starts_from_leave_out_what_a_pair_registered_and_everything_after():
    poses = {k: object() for k in range(5)}
    then = {k: poses[k] for k in range(3)}
    err = IncrementalError("images [5, 6] cannot be registered", (0, 1), ["camera"] * 7, poses, (["then"] * 7, then))
    assert err.points_cams_from_world == then and err.points_cameras == ("then",) * 7
    assert len(err.cams_from_world) == 5
    plain = IncrementalError("images [5, 6] cannot be registered", (0, 1), ["camera"] * 7, poses)
    assert plain.points_cams_from_world == poses         # none registered from a pair: all of them


def _posed_and_tentative():
    matches, truth = synthetic_matches(list(range(N)))
    posed = {k: truth[k] for k in range(N) if k != WEAK}
    guided = {key: xy for key, xy in matches.items() if WEAK not in key}
    return matches, truth, posed, guided


def test_an_image_not_posed_is_registered_by_its_tentative_matches_to_the_posed_pairs_points():
    matches, truth, posed, guided = _posed_and_tentative()
    camera = lens()
    threshold = registration_threshold_rad(camera, OPTIONS.two_view)
    found = register_by_points(matches, guided, [camera] * N, posed, threshold, 0.2, 0)
    assert sorted(found) == [WEAK]
    pose, inliers, total = found[WEAK]
    assert MIN_REGISTRATION_INLIERS <= inliers <= total
    # sigma 0.5 px over hundreds of points: hundredths of a degree; a pose from wrong matches is off by degrees
    worst = max(math.degrees(float(angle_between_rotations(relative_pose(pose, truth[k]).R,
                                                           relative_pose(truth[WEAK], truth[k]).R))) for k in posed)
    assert worst < 0.1, worst
    # its centre within 5 % of a neighbour's baseline (the RANSAC's best minimal sample, not refined: 1.1 % here; a
    # pose from wrong matches is off by baselines)
    baseline = np.linalg.norm(truth[0].center - truth[1].center)
    assert np.linalg.norm(pose.center - truth[WEAK].center) < 0.05 * baseline


def test_an_image_whose_matches_to_the_points_are_all_wrong_is_left_unposed():
    matches, truth, posed, guided = _posed_and_tentative()
    rng = np.random.default_rng(3)
    wrong = {}
    for key, xy in matches.items():       # image WEAK's side of its matches at random pixels of its view field
        xy = xy.copy()
        if WEAK in key:
            side = slice(2, 4) if key[1] == WEAK else slice(0, 2)
            angle, radius = rng.uniform(0, 2 * np.pi, len(xy)), VF.r_max * np.sqrt(rng.uniform(0, 1, len(xy)))
            xy[:, side] = np.column_stack([VF.center[0] + radius * np.cos(angle),
                                           VF.center[1] + radius * np.sin(angle)])
        wrong[key] = xy
    camera = lens()
    threshold = registration_threshold_rad(camera, OPTIONS.two_view)
    assert sum(len(xy) for key, xy in wrong.items() if WEAK in key) >= 100     # many correspondences, none right
    assert register_by_points(wrong, guided, [camera] * N, posed, threshold, 0.2, 0) == {}

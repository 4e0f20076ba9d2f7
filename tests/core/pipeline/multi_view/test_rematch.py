"""The guided re-match once calibrated (core/pipeline/multi_view/rematch.py) on a synthetic turntable of 7 fish-eye
views of 183 deg: image 6's descriptors are so noisy that Lowe's ratio test over every feature keeps too few of its
matches for the incremental reconstruction to register it; matched again along the epipolar curves of the calibrated
camera and the poses it is registered, with the other images and the lens where they were. A set that registers
fully is reconstructed as before, without the step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.features.guided import STRONG_FEATURES
from core.features.points import Features, match_features
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.pipeline.multi_view.incremental import IncrementalError, reconstruct_incremental
from core.pipeline.multi_view.rematch import REMATCH_STEP, reconstruct_with_rematch
from core.synthetic.matches import observe
from core.synthetic.scenes import box_room
from core.synthetic.sequences import turntable
from tests.core.pipeline.multi_view.test_incremental import OPTIONS
from tests.core.pipeline.multi_view.test_sequence_order import N, SIZE, VF, lens, synthetic_matches

WEAK = 6
#: descriptor noise (per dimension, of unit-variance descriptors) of the weak image and of the others: at 2.0 the
#: right neighbour of a feature of image 6 is still the nearest among the few on its epipolar curve, but rarely
#: 0.9 times nearer than the second nearest of all ~1000 features
WEAK_NOISE, NOISE = 2.0, 0.3


def _features(seed=0):
    """Per view the features of the scene points it sees (sigma 0.5 px), one random 128-d descriptor per point with
    noise NOISE (WEAK_NOISE in image WEAK); the true poses."""
    rng = np.random.default_rng(seed)
    poses = turntable(N, 0.3, 30.0)
    points = box_room(seed=1, n_surface=1000, n_clutter=200).points
    obs = observe(lens(), poses, points, 0.5, rng)
    descriptors = rng.normal(size=(len(points), 128))
    feats = []
    for v in range(N):
        seen = np.flatnonzero(obs.visible[v])
        noise = WEAK_NOISE if v == WEAK else NOISE
        d = descriptors[seen] + noise * rng.normal(size=(len(seen), 128))
        feats.append(Features(obs.pixels[v, seen], d.astype(np.float32), np.full(len(seen), 3.0), "sift"))
    return feats, poses


def _tentative(feats):
    return {(i, j): match_features(feats[i], feats[j], STRONG_FEATURES).xy for i in range(N) for j in range(i + 1, N)}


@pytest.mark.slow
def test_an_image_whose_first_matches_are_too_weak_is_registered_after_the_guided_rematch():
    feats, truth = _features()
    matches = _tentative(feats)
    with pytest.raises(IncrementalError, match=rf"images \[{WEAK}\] cannot be registered") as stopped:
        reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert sorted(stopped.value.cams_from_world) == [k for k in range(N) if k != WEAK]
    result, used = reconstruct_with_rematch(matches, feats, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert [s["name"] for s in result.steps].count(REMATCH_STEP) == 1
    # its best pair matched again along the curves: the ratio test among a few candidates keeps several times what
    # the ratio test over every feature kept
    assert max(len(used[(k, WEAK)]) for k in range(WEAK)) >= 3 * max(len(matches[(k, WEAK)]) for k in range(WEAK))
    # the weak image where the turntable has it: rotations to every other view within 0.3 deg (sigma 0.5 px is 0.1
    # deg per ray; its matches come from one pair mostly, through a lens allowed 0.6 deg at the rim, where the well
    # matched images of test_incremental reach 0.1 deg; a wrong registration is off by degrees)
    worst = max(math.degrees(float(angle_between_rotations(relative_pose(result.poses[WEAK], result.poses[k]).R,
                                                           relative_pose(truth[WEAK], truth[k]).R)))
                for k in range(N) if k != WEAK)
    assert worst < 0.3, worst
    r = np.linspace(0.0, 0.95 * VF.r_max, 100)
    assert np.degrees(np.abs(result.camera.theta_of_r(r) - lens().theta_of_r(r))).max() < 0.6


def test_a_set_that_registers_fully_is_not_matched_again():
    matches, _ = synthetic_matches(list(range(N)))
    # no features at all: a re-match would have nothing to match and fail
    result, used = reconstruct_with_rematch(matches, [], N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert used is matches
    assert REMATCH_STEP not in [s["name"] for s in result.steps]
    plain = reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert [p.t.tolist() for p in result.poses] == [p.t.tolist() for p in plain.poses]

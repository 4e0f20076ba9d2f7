"""The guided re-match once calibrated (core/pipeline/multi_view/rematch.py) on a synthetic turntable of 7 fish-eye
views of 183 deg: image 6's descriptors are so noisy that Lowe's ratio test over every feature keeps too few of its
matches for the incremental reconstruction to register it; matched again along the epipolar curves of the calibrated
camera and the poses it is registered, with the other images and the lens where they were. A set that registers
fully is reconstructed as before, without the step. The step runs only with ``SequenceOptions.rematch`` (off by
default) and only after every start of the incremental structure stopped
(core/pipeline/multi_view/sequence_project.py, :func:`_incremental_structure`)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import core.pipeline.multi_view.incremental as incremental
import core.pipeline.multi_view.rematch as rematch

from core.features.guided import STRONG_FEATURES
from core.features.points import Features, match_features
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.jobs import NULL_REPORTER
from core.parallel import SerialExecutor
from core.pipeline.multi_view import sequence_project
from core.pipeline.multi_view.incremental import IncrementalError, reconstruct_incremental
from core.pipeline.multi_view.rematch import REMATCH_STEP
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
REMATCH = replace(OPTIONS, rematch=True)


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


def _structure(matches, feats, options, notes):
    """The incremental structure of ``reconstruct_project`` on these matches: (result, matches, why it stopped)."""
    return sequence_project._incremental_structure(matches, feats, N, [VF] * N, SIZE, 183.0, options, notes,
                                                   NULL_REPORTER, SerialExecutor())


@pytest.mark.slow
def test_an_image_whose_first_matches_are_too_weak_is_registered_after_the_guided_rematch():
    feats, truth = _features()
    matches = _tentative(feats)
    with pytest.raises(IncrementalError, match=rf"images \[{WEAK}\] cannot be registered") as stopped:
        reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert sorted(stopped.value.cams_from_world) == [k for k in range(N) if k != WEAK]
    notes: list[str] = []
    result, used, why = _structure(matches, feats, REMATCH, notes)
    assert why is None and any("matched again with the calibrated camera" in w for w in notes), (why, notes)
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


def _stopping(calls: list):
    """A reconstruct_incremental whose every start stops with image 6 not registered, its calls in ``calls``."""
    def run(matches, n, vfs, size, fov_deg, options, reporter, executor, not_initial=()):
        calls.append(list(not_initial))
        start = next(p for p in ((0, 1), (1, 2), (2, 3)) if p not in not_initial)
        raise IncrementalError(f"images [{WEAK}] cannot be registered (from {start})", initial_pair=start,
                               cameras=[lens()] * N, cams_from_world={k: None for k in range(WEAK - (start[0] > 0))})
    return run


def test_without_the_option_every_stopped_start_leaves_the_matches_to_the_pairwise_structure(monkeypatch):
    calls: list = []
    monkeypatch.setattr(incremental, "reconstruct_incremental", _stopping(calls))
    rematched: list = []
    monkeypatch.setattr(rematch, "reconstruct_after_rematch", lambda stopped, *a, **k: rematched.append(stopped))
    matches: dict = {}
    result, used, why = _structure(matches, [], OPTIONS, [])
    assert result is None and used is matches and rematched == []
    assert len(calls) == sequence_project.INCREMENTAL_STARTS and why.startswith(f"images [{WEAK}] cannot"), why


def test_with_the_option_the_rematch_starts_from_the_start_that_registered_the_most(monkeypatch):
    calls: list = []
    monkeypatch.setattr(incremental, "reconstruct_incremental", _stopping(calls))
    rematched: list = []

    def fails(stopped, *args, **kwargs):
        rematched.append(stopped.initial_pair)
        raise IncrementalError("images [6] cannot be registered (the pairs matched again 1 time)")
    monkeypatch.setattr(rematch, "reconstruct_after_rematch", fails)
    result, used, why = _structure({}, [], REMATCH, [])
    assert result is None and len(calls) == sequence_project.INCREMENTAL_STARTS
    assert rematched == [(0, 1)]                         # 6 images registered there, 5 from the second start
    assert why.startswith(f"images [{WEAK}] cannot be registered (from (0, 1))"), why
    assert "matched again from the start from pair (0, 1): images [6]" in why, why


def test_a_set_that_registers_fully_is_not_matched_again():
    matches, _ = synthetic_matches(list(range(N)))
    # no features at all: a re-match would have nothing to match and fail
    notes: list[str] = []
    result, used, why = _structure(matches, [], REMATCH, notes)
    assert used is matches and why is None and notes == []
    assert REMATCH_STEP not in [s["name"] for s in result.steps]
    plain = reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert [p.t.tolist() for p in result.poses] == [p.t.tolist() for p in plain.poses]

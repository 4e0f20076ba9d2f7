"""The incremental structure (core/pipeline/multi_view/incremental.py) on a synthetic turntable of 7 fish-eye
views of 183 deg with 20 % outliers: every image registered by absolute pose on rays, the poses and the lens
against the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.pipeline.multi_view.incremental import reconstruct_incremental
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.scene.tracks import Tracks
from tests.core.pipeline.multi_view.test_sequence_order import N, SIZE, VF, lens, synthetic_matches

OPTIONS = SequenceOptions(camera="fisheye", seed=0, two_view=TwoViewOptions(sigma_px=0.5), structure="incremental")


def test_every_turntable_view_is_registered_with_the_true_pose_and_lens():
    matches, truth = synthetic_matches(list(range(N)))
    result = reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert result.n_images == N
    registered = [s for s in result.steps if "registered (P3P" in s["name"]]
    assert len(registered) == N - 2                      # one pair calibrated, the other five registered
    assert len([s for s in result.steps if "two-view autocalibration" in s["name"]]) == 1
    # rotations between every two views against the turntable's (sigma 0.5 px over hundreds of points per view:
    # a few hundredths of a degree; 0.1 deg is what a wrong registration could not reach)
    worst = max(math.degrees(float(angle_between_rotations(relative_pose(result.poses[a], result.poses[b]).R,
                                                           relative_pose(truth[a], truth[b]).R)))
                for a in range(N) for b in range(a + 1, N))
    assert worst < 0.1
    # the world is image 0's frame with the baseline of images 0 and 1 of length 1
    assert np.allclose(result.poses[0].R, np.eye(3)) and np.allclose(result.poses[0].t, 0.0)
    assert abs(np.linalg.norm(result.poses[1].center) - 1.0) < 1e-9
    # theta(r) of the lens to 0.95 r_max, at least as good as the pairwise structure on these same matches: it
    # reaches 0.64 deg at the rim (fisheye_asin; this rational lens is not one of the family's models), the
    # incremental one 0.43 deg (Kannala-Brandt); a lens off by a wrong registration is off by degrees
    r = np.linspace(0.0, 0.95 * VF.r_max, 100)
    err = np.degrees(np.abs(result.camera.theta_of_r(r) - lens().theta_of_r(r)))
    assert err.max() < 0.6, err.max()
    assert result.rms_reprojection_px < 0.6              # sigma 0.5 px
    assert result.observation_inlier.sum() >= 0.7 * len(result.tracks.obs)


def test_an_image_seeing_few_points_is_registered_by_the_relative_pose_of_a_verified_pair():
    """_pose_from_pair: image k's pose from 200 matches with a registered image j (sigma 0.5 px) and only 6
    triangulated points seen by k (too few for the absolute pose's 12), one of them a wrong point; the truth is
    recovered, and refused when the points cannot fix the baseline (fewer than min_points agree)."""
    from core.geometry.rotations import so3_exp
    from core.geometry.transforms import Rigid3
    from core.pipeline.multi_view.incremental import _pose_from_pair

    rng = np.random.default_rng(3)
    camera = lens()
    pose_j = Rigid3(so3_exp(np.array([0.05, -0.1, 0.02])), np.array([0.3, -0.1, 0.2]))
    pose_k = Rigid3(so3_exp(np.array([-0.1, 0.3, 0.05])), np.array([-0.8, 0.2, 0.4]))
    world = rng.uniform(-4.0, 4.0, (600, 3))
    world[:, 2] = rng.uniform(-3.0, 3.0, 600) + 6.0 * rng.choice([-1.0, 1.0], 600)    # in front and behind

    def pixels(pose, X):
        px, visible = camera.rays_to_pixels(X @ pose.R.T + pose.t)
        return px + rng.normal(0.0, 0.5, px.shape), visible

    pj, vj = pixels(pose_j, world)
    pk, vk = pixels(pose_k, world)
    both = np.flatnonzero(vj & vk)
    assert len(both) >= 206
    xy = np.hstack([pj[both[:200]], pk[both[:200]]])
    points = world[both[200:206]] + rng.normal(0.0, 0.002, (6, 3))
    points[5] += 1.0                                                                  # a wrong point
    threshold = 3 * 0.5 / (camera.r_max / float(camera.theta_of_r(np.array([camera.r_max]))[0]))
    found = _pose_from_pair(camera, camera, pose_j, xy, pk[both[200:206]], points, threshold, 5)
    assert found is not None
    pose, agree = found
    assert agree == 5
    # the linear 8-point on 200 rays of 0.5 px noise (0.1 deg each) is 0.17 deg off here, before any adjustment;
    # a wrong registration (a mirrored t, a wrong baseline) is off by degrees and by the baseline itself
    assert math.degrees(float(angle_between_rotations(pose.R, pose_k.R))) < 0.5
    assert np.linalg.norm(pose.center - pose_k.center) < 0.05 * np.linalg.norm(pose_k.center - pose_j.center)
    assert _pose_from_pair(camera, camera, pose_j, xy, pk[both[200:206]], points, threshold, 6) is None


def test_the_pairs_verified_on_worker_processes_are_those_verified_here():
    """Step 2 as executor tasks (core/parallel.py): two worker processes give every pair's inlier mask bit for bit
    as this process does, and each keeps about the 80 % of its matches that are not outliers."""
    from core.parallel import ProcessExecutor, SerialExecutor
    from core.pipeline.multi_view.incremental import _pair_inliers

    matches, _ = synthetic_matches(list(range(N)))
    camera = lens()
    keys = [key for key in sorted(matches) if len(matches[key]) >= 100][:6]
    table = [(camera, camera, matches[key], 3.0, 0.5, 0) for key in keys]
    tasks = [(k,) for k in range(len(keys))]
    here = SerialExecutor().map(_pair_inliers, tasks, table)
    with ProcessExecutor(2) as executor:
        there = executor.map(_pair_inliers, tasks, table)
    for key, a, b in zip(keys, here, there):
        assert a is not None and np.array_equal(a, b), key
        assert 0.7 <= a.mean() <= 0.9, (key, a.mean())


def test_the_map_counts_what_a_direct_count_gives_after_each_registration_and_loss():
    """_MapState: after registrations, triangulations and points lost (a local adjustment's outliers), each image's
    count of observations with a point (the next image's score) and each track's registered views equal a direct
    count over the whole table; the points triangulated from the true poses lie on the true scene (0.5 px noise)."""
    from core.pipeline.multi_view.incremental import _MapState
    from core.pipeline.multi_view.tracks import build_tracks

    matches, truth = synthetic_matches(list(range(N)))
    tracks = build_tracks([(i, j, xy) for (i, j), xy in sorted(matches.items())], N).tracks
    camera = lens()
    state = _MapState(tracks, N)
    poses = {}
    rng = np.random.default_rng(0)

    def direct_counts():
        image, track = tracks.image_column, tracks.track_column
        registered_views = np.bincount(track[state.registered[image]], minlength=len(state.has_point))
        seen = np.bincount(image[state.has_point[track]], minlength=N)
        return registered_views, seen

    for k in (2, 3, 0, 5):
        poses[k] = truth[k]
        state.register(k)
        made = state.triangulate(tracks.track_column[tracks.image_column == k], poses, [camera] * N, 0.2)
        assert (made > 0) == (len(poses) >= 2)
        lost = rng.choice(np.flatnonzero(state.has_point), min(20, int(state.has_point.sum())), replace=False)
        state.update_points(lost, state.points[lost], np.zeros(len(lost), bool))
        registered_views, seen = direct_counts()
        assert np.array_equal(state.registered_views, registered_views)
        assert np.array_equal(state.seen, seen)
        assert not state.has_point[lost].any()
    # the points from the true poses: their rays meet near them (the tracks are linked from unverified matches,
    # 20 % of them outliers, so only most of the rays do: median 0.075 deg, 93 % within 2 deg; a point off by a
    # wrong observation row would miss by tens of degrees for nearly all)
    ids = np.flatnonzero(state.has_point)
    assert len(ids) > 100
    rows = np.flatnonzero(state.has_point[tracks.track_column] & state.registered[tracks.image_column])
    towards = np.array([truth[int(k)].R @ state.points[int(t)] + truth[int(k)].t for t, k in tracks.obs[rows, :2]])
    rays = camera.pixels_to_rays(tracks.obs[rows, 2:])
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", rays, towards) / np.linalg.norm(towards, axis=1),
                                         -1.0, 1.0)))
    assert np.median(angle) < 0.5 and np.mean(angle < 2.0) > 0.7, (np.median(angle), np.mean(angle < 2.0))


def test_a_global_adjustment_is_due_when_the_images_or_the_points_have_grown_by_their_ratio():
    """BundleSchedule.global_due, COLMAP's rule (ba_global_images_ratio, ba_global_points_ratio): growth by the
    ratio since the last global adjustment, of either count, and not short of it; the schedule before issue 17
    (DOUBLING_SCHEDULE) at each doubling of the images, whatever the points do."""
    from core.pipeline.multi_view.incremental import DOUBLING_SCHEDULE, BundleSchedule

    colmap = BundleSchedule(global_images_ratio=1.1, global_points_ratio=1.1)
    assert colmap.global_due(11, 1000, 10, 1000) and not colmap.global_due(10, 1000, 10, 1000)
    assert colmap.global_due(10, 1100, 10, 1000) and not colmap.global_due(10, 1099, 10, 1000)
    # 20 images and the points not growing: every image while one more is 10 % more (up to 11 = 1.1 x 10), then
    # every second; the points growing by 20 % per image: every image
    for growth, expected in ((1.0, [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19]), (1.2, list(range(3, 21)))):
        last_images, last_points, due = 2, 100, []
        for n in range(3, 21):
            points = int(round(100 * growth ** (n - 2)))
            if colmap.global_due(n, points, last_images, last_points):
                due.append(n)
                last_images, last_points = n, points
        assert due == expected, (growth, due)
    assert [n for n in range(3, 20) if DOUBLING_SCHEDULE.global_due(n, 10 ** n, 2, 1)][:1] == [4]
    assert not DOUBLING_SCHEDULE.global_due(7, 10 ** 9, 4, 1) and DOUBLING_SCHEDULE.global_due(8, 1, 4, 10 ** 9)
    for bad in ({"global_images_ratio": 1.0}, {"local_images": 1}, {"local_iterations": 0}):
        with pytest.raises(InputError):
            BundleSchedule(**bad)


def _shared_points_map(shared: dict[int, int], n: int):
    """A _MapState of n registered images in which image 0 sees ``shared[v]`` triangulated points with image v
    (each also seen by image n - 1 so that every point has two views; image n - 1 is left unregistered), plus
    points of the others alone."""
    from core.pipeline.multi_view.incremental import _MapState

    rows, t = [], 0
    for v, count in shared.items():
        for _ in range(count):
            rows += [(t, 0, 0.0, 0.0), (t, v, 0.0, 0.0), (t, n - 1, 0.0, 0.0)]
            t += 1
    for _ in range(30):                                      # points image 0 does not see
        rows += [(t, 1, 0.0, 0.0), (t, 2, 0.0, 0.0)]
        t += 1
    state = _MapState(Tracks(np.array(rows, float)), n)
    for v in range(n - 1):
        state.register(v)
    state.update_points(np.arange(t), np.zeros((t, 3)), np.ones(t, bool))
    return state


def test_a_local_adjustment_takes_the_new_image_and_the_registered_ones_sharing_the_most_points_with_it():
    """local_images (COLMAP's FindLocalBundle): the new image first, then the others by the triangulated points they
    share with it, at most n_local in all, no image sharing none, no unregistered image however many it shares."""
    from core.pipeline.multi_view.incremental import local_images

    state = _shared_points_map({4: 50, 1: 40, 5: 30, 2: 20, 3: 10}, 8)      # image 7: unregistered, sees all 150
    assert local_images(state, 0, 4) == [0, 4, 1, 5]
    assert local_images(state, 0, 10) == [0, 4, 1, 5, 2, 3]                  # 6 shares nothing, 7 not registered


def test_a_local_adjustment_brings_a_disturbed_image_back_and_holds_the_others_and_the_lens():
    """local_bundle on the turntable's points triangulated from the true poses: image 3's pose disturbed by 1 deg
    and 5 % of the baseline of images 0 and 1 comes back to where the adjustment from the true pose puts it (the
    same optimum: 0.05 % of that baseline, a tenth of the disturbance's remaining 0.5 %) and near the truth (sigma
    0.5 px over hundreds of points: hundredths of a degree, half a percent of the baseline); the held images do not
    move at all."""
    from core.geometry.rotations import so3_exp
    from core.geometry.transforms import Rigid3
    from core.pipeline.multi_view.incremental import BundleSchedule, _MapState, local_bundle
    from core.pipeline.multi_view.tracks import build_tracks

    matches, truth = synthetic_matches(list(range(N)))
    tracks = build_tracks([(i, j, xy) for (i, j), xy in sorted(matches.items())], N).tracks
    cams = [lens()] * N
    baseline = float(np.linalg.norm(truth[1].center - truth[0].center))
    disturbed = Rigid3(so3_exp(np.radians([0.6, -0.5, 0.6])) @ truth[3].R,
                       truth[3].t + 0.05 * baseline * np.ones(3) / 3 ** 0.5)
    adjusted = []
    for start in (truth[3], disturbed):
        state = _MapState(tracks, N)
        poses = {k: truth[k] for k in range(5)}
        for k in poses:
            state.register(k)
        state.triangulate(np.unique(tracks.track_column), poses, cams, 0.2)
        poses[3] = start
        record = local_bundle(state, [3, 2], poses, cams, OPTIONS, BundleSchedule())
        assert record is not None and record["name"].endswith("3 held)") and state.has_point.sum() > 100
        for k in (0, 1, 4):
            assert poses[k] is truth[k]
        assert math.degrees(float(angle_between_rotations(poses[3].R, truth[3].R))) < 0.05
        assert np.linalg.norm(poses[3].center - truth[3].center) < 0.01 * baseline
        adjusted.append(poses[3])
    assert np.linalg.norm(adjusted[1].center - adjusted[0].center) < 5e-4 * baseline, (adjusted[1].center - adjusted[0].center) / baseline

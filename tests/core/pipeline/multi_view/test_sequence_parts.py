"""The parts of the sequence reconstruction: tracks across pairs (union-find, conflicts), parameter
averaging, pose recomputation with a fixed camera, three-view scales, chaining and the end-point gap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.opencv_fisheye import fit_model
from core.cameras.registry import make_model
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import Rigid3, relative_pose
from core.pipeline.multi_view.averaging import average_cameras
from core.pipeline.multi_view.chaining import chain_poses, end_point_gap, pose_with_camera, relative_scale
from core.pipeline.multi_view.tracks import build_tracks
from core.synthetic import box_room, sequence_pairs, turntable
from core.viewfield.precalibration import ViewField

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)


def fisheye() -> Camera:
    b = 0.04 / 450.0 ** 2
    return Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450.0, b], VF)


# ---- tracks ---------------------------------------------------------------------------------------
def test_a_point_in_three_pairs_is_one_track_of_four_views():
    A = np.array([[10.0, 20.0], [11.0, 21.0], [12.5, 22.5], [14.0, 24.0]])   # one point in images 0..3
    B = np.array([[100.0, 50.0], [101.0, 51.0], [102.0, 52.0], [103.0, 53.0]])
    pairs = [(0, 1, np.array([[*A[0], *A[1]], [*B[0], *B[1]]])),
             (1, 2, np.array([[*A[1], *A[2]]])),
             (2, 3, np.array([[*A[2] + 1e-4, *A[3]], [*B[2], *B[3]]]))]     # 1e-4 px: the same feature
    got = build_tracks(pairs, 4)
    assert got.n_tracks == 3 and got.n_conflicting == 0
    ta = got.match_track[0][0]
    assert got.match_track[1][0] == ta and got.match_track[2][0] == ta
    rows = got.tracks.obs[got.tracks.obs[:, 0] == ta]
    np.testing.assert_array_equal(rows[:, 1], [0, 1, 2, 3])
    np.testing.assert_allclose(rows[:, 2:], A, atol=1e-3)
    # B is seen in (0, 1) and (2, 3) but never linked across image 1-2: two tracks
    assert got.match_track[0][1] != got.match_track[2][1]
    assert got.table(4).shape == (3, 4)


@pytest.mark.parametrize("offset", [(-5000.0, 3.0), (1e15, -1e15)])
def test_tracks_link_the_same_pixels_far_from_the_image_and_beyond_63_bit_keys(offset):
    """Pixels outside the image (negative, as a ray beyond the frame projects) and coordinates whose keys would not
    fit 63 bits (the row-sort fallback of the nodes) link as they do inside: one track of four views, another of
    two, and the 0.001 px apart observation of image 2 stays one node (the decimals' rounding)."""
    A = np.array([[10.0, 20.0], [11.0, 21.0], [12.5, 22.5], [14.0, 24.0]]) + offset
    B = np.array([[100.0, 50.0], [101.0, 51.0]]) - offset         # 1e15: keys spanning 2e17 in x and in y
    pairs = [(0, 1, np.array([[*A[0], *A[1]], [*B[0], *B[1]]])),
             (1, 2, np.array([[*A[1], *A[2]]])),
             (2, 3, np.array([[*A[2] + 1e-3, *A[3]]]))]
    got = build_tracks(pairs, 4)
    assert got.n_tracks == 2 and got.n_conflicting == 0
    ta = got.match_track[0][0]
    assert got.match_track[1][0] == ta and got.match_track[2][0] == ta and got.match_track[0][1] != ta
    np.testing.assert_array_equal(got.tracks.obs[got.tracks.obs[:, 0] == ta, 1], [0, 1, 2, 3])


def test_a_track_with_two_pixels_in_one_image_is_dropped_and_masked_matches_are_ignored():
    A = np.array([[10.0, 20.0], [11.0, 21.0], [12.0, 22.0]])
    B = np.array([[300.0, 50.0], [301.0, 51.0], [302.0, 52.0]])
    C = np.array([[600.0, 80.0], [601.0, 81.0], [602.0, 82.0]])
    pairs = [(0, 1, np.array([[*A[0], *A[1]], [*B[0], *B[1]], [*C[0], *C[1]]])),
             (1, 2, np.array([[*A[1], *A[2]], [*B[1], *A[2]], [*C[1], *C[2]], [*C[1], *B[2]]]))]
    # B1 -> A2 joins A and B (two pixels in images 0 and 1): a conflict; the wrong C1 -> B2 is masked out
    masks = [np.ones(3, bool), np.array([True, True, True, False])]
    got = build_tracks(pairs, 3, masks=masks)
    assert got.n_conflicting == 1
    assert got.n_tracks == 1
    np.testing.assert_allclose(got.tracks.obs[:, 2:], C)
    assert got.match_track[1][3] == -1 and got.match_track[0][0] == -1 and got.match_track[0][2] == 0


def test_a_conflicting_track_is_split_by_the_stronger_matches_when_asked():
    """The wrong B1 -> A2 (weakest) would join A and B; split, A and B stay two tracks and only that match
    joins none; the scores decide which of two contradicting matches wins."""
    A = np.array([[10.0, 20.0], [11.0, 21.0], [12.0, 22.0]])
    B = np.array([[300.0, 50.0], [301.0, 51.0], [302.0, 52.0]])
    pairs = [(0, 1, np.array([[*A[0], *A[1]], [*B[0], *B[1]]])),
             (1, 2, np.array([[*A[1], *A[2]], [*B[1], *A[2]], [*B[1], *B[2]]]))]
    scores = [np.array([0.9, 0.9]), np.array([0.8, 0.1, 0.7])]
    got = build_tracks(pairs, 3, split_conflicts=True, scores=scores)
    assert got.n_conflicting == 1 and got.n_tracks == 2
    ta, tb = got.match_track[0]
    assert ta != tb and list(got.match_track[1]) == [ta, -1, tb]
    for t, P in ((ta, A), (tb, B)):
        rows = got.tracks.obs[got.tracks.obs[:, 0] == t]
        np.testing.assert_array_equal(rows[:, 1], [0, 1, 2])
        np.testing.assert_allclose(rows[:, 2:], P)
    # with B1 -> A2 scored above A1 -> A2, A2 goes with B's track and A keeps images 0 and 1 only
    flipped = build_tracks(pairs, 3, split_conflicts=True, scores=[scores[0], np.array([0.05, 0.8, 0.7])])
    ta, tb = flipped.match_track[0]
    assert list(flipped.match_track[1]) == [-1, tb, -1]
    assert len(flipped.tracks.obs[flipped.tracks.obs[:, 0] == ta]) == 2
    # without splitting the component is dropped whole (the default)
    assert build_tracks(pairs, 3).n_tracks == 0


def test_tracks_of_a_synthetic_sequence_follow_the_scene_points():
    cam = fisheye()
    poses = turntable(5, 0.3, 30.0)
    _, pairs = sequence_pairs(cam, poses, box_room(seed=3, n_surface=150, n_clutter=50), sigma=0.5,
                              outlier_fraction=0.3, pairs=[(0, 1), (1, 2), (2, 3), (3, 4), (0, 2)],
                              max_inliers=None, seed=4)
    got = build_tracks([(i, j, m) for i, j, m, _, _ in pairs], 5, masks=[mask for *_, mask, _ in pairs])
    truth_of_track = {}
    for (_, _, _, mask, idx), t in zip(pairs, got.match_track):
        for tid, pid in zip(t[mask], idx[mask]):
            assert truth_of_track.setdefault(int(tid), int(pid)) == pid   # one scene point per track
    linked = {int(p) for *_, mask, idx in pairs for p in idx[mask]}
    assert got.n_tracks == len(linked) and got.n_conflicting == 0
    assert np.bincount(got.tracks.obs[:, 0].astype(int)).max() == 5


# ---- averaging ------------------------------------------------------------------------------------
def test_average_is_robust_and_in_one_model():
    rng = np.random.default_rng(0)
    model = make_model("fisheye_asin")
    truth = np.array([280.0, 0.2])
    noise = np.array([2.0, 0.02])
    params = truth + noise * rng.normal(size=(20, 2))
    cams = [Camera(model, p, VF) for p in params]
    cams.append(Camera(model, [340.0, -0.3], VF))                        # a failed pair
    converted, rms = fit_model(Camera(model, truth, VF), "fisheye_rational")
    assert rms < 0.5
    cams.append(converted)                                               # another model, converted back
    avg = average_cameras(cams, weights=[100] * len(cams))
    assert avg.camera.model.name == "fisheye_asin"
    assert not avg.used_mask[20] and avg.used_mask[:20].all()
    tol = 4 * noise / math.sqrt(20) + np.array([1.0, 0.02])              # + the conversion's model error
    assert np.all(np.abs(avg.camera.params - truth) < tol)
    np.testing.assert_allclose(avg.spread, noise, rtol=0.5)
    assert avg.theta_max_spread_deg > 0


# ---- poses, scales, chaining ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def three_views():
    cam = fisheye()
    poses = turntable(3, 0.3, 20.0)
    obs, pairs = sequence_pairs(cam, poses, box_room(seed=5, n_surface=300, n_clutter=100), sigma=0.5,
                                outlier_fraction=0.25, max_inliers=None, seed=6)
    return cam, poses, obs, pairs


def test_pose_with_the_true_camera_recovers_the_relative_pose(three_views):
    cam, poses, _, pairs = three_views
    i, j, m, mask, _ = pairs[0]
    rough = mask.copy()
    rough[np.flatnonzero(~mask)[:5]] = True                              # a few outliers among the "inliers"
    got = pose_with_camera(cam, cam, m, rough, 0.5)
    true = relative_pose(poses[i], poses[j])
    R, t = true.R, true.t
    assert math.degrees(angle_between_rotations(got.R, R)) < 0.2
    assert math.degrees(math.acos(np.clip(got.t @ t / np.linalg.norm(t), -1, 1))) < 3.0
    f1 = 2 * np.sum(got.inlier_mask & mask) / (got.inlier_mask.sum() + mask.sum())
    assert f1 > 0.97


def test_three_view_scale_and_chain(three_views):
    cam, poses, obs, _ = three_views
    cam1_from_cam0, cam2_from_cam1 = relative_pose(poses[0], poses[1]), relative_pose(poses[1], poses[2])
    R01, t01 = cam1_from_cam0.R, cam1_from_cam0.t
    R12, t12 = cam2_from_cam1.R, cam2_from_cam1.t
    both = obs.visible[0] & obs.visible[1] & obs.visible[2]
    rays = [cam.pixels_to_rays(obs.pixels[k, both]) for k in range(3)]
    pab = Rigid3(R01, t01 / np.linalg.norm(t01))
    pbc = Rigid3(R12, t12 / np.linalg.norm(t12) * 1.0)
    s = relative_scale(rays[0], rays[1], rays[1], rays[2], pab, pbc)
    true_ratio = np.linalg.norm(t12) / np.linalg.norm(t01)
    # ~300 tracks, 0.5 px noise: the median depth ratio is good to a few per cent
    assert s.ratio == pytest.approx(true_ratio, rel=0.03) and s.n_tracks > 100
    chained = chain_poses([pab, pbc], [true_ratio])
    scale = np.linalg.norm(t01)
    for k in range(3):
        truth = Rigid3(poses[k].R @ poses[0].R.T, poses[k].t - poses[k].R @ poses[0].R.T @ poses[0].t)
        np.testing.assert_allclose(chained[k].R, truth.R, atol=1e-9)
        np.testing.assert_allclose(chained[k].t * scale, truth.t, atol=1e-9)


def test_end_point_gap_of_a_circle():
    poses = turntable(12, 0.3, 30.0)
    ring = [Rigid3(p.R, p.t) for p in poses] + [Rigid3(poses[0].R, poses[0].t)]
    assert end_point_gap(ring).distance == pytest.approx(0.0, abs=1e-12)
    shifted = ring[:-1] + [Rigid3(poses[0].R, poses[0].t + np.array([0.01, 0, 0]))]
    g = end_point_gap(shifted)
    assert g.distance == pytest.approx(0.01, rel=1e-9)
    assert g.path_length == pytest.approx(12 * 2 * 0.3 * math.sin(math.radians(15)), rel=1e-2)


# ---- the global adjustment's input ------------------------------------------------------------------
def test_an_observation_outside_the_lens_domain_is_dropped_not_fatal(monkeypatch):
    """A wrong observation whose point the start geometry puts behind its view (beyond the 128.6 deg the
    lens model maps at all) made the whole adjustment fail; it is dropped, the rest adjusted."""
    import core.pipeline.multi_view.sequence as seq
    from core.scene.tracks import Tracks
    from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust, projectable_observations

    lens = Camera(make_model("fisheye_asin"), [343.5, 0.7], VF)          # theta = asin(0.7 r / a) / 0.7 <= 128.6 deg
    poses = [Rigid3.identity(), Rigid3(np.eye(3), np.array([-1.0, 0.0, 0.0])),
             Rigid3(np.eye(3), np.array([0.0, 0.0, -12.0]))]         # view 2 stands 12 units ahead
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-3, 3, 40), rng.uniform(-3, 3, 40), rng.uniform(14, 20, 40)])
    X[0] = [0.5, 0.2, 6.0]                                             # behind view 2
    X[1] = [-0.4, 0.3, 7.0]                                            # behind view 2
    rows = []
    for p in range(len(X)):
        for k, pose in enumerate(poses):
            px, vis = lens.rays_to_pixels((X[p] @ pose.R.T + pose.t)[None])
            if k == 2 and p in (0, 1):
                px = np.array([[520.0, 480.0]])                        # wrong matches seen by view 2
            elif not vis[0]:
                continue
            rows.append([p, k, *(px[0] + rng.normal(0, 0.3, 2))])
    tracks = Tracks(np.array(rows))
    monkeypatch.setattr(seq, "triangulate_tracks", lambda *a, **k: (X.copy(), np.ones(len(X), bool)))
    obs = tracks.obs
    ba_obs = np.column_stack([obs[:, 1], obs[:, 0], obs[:, 2:]])
    full = BundleProblem(lens, poses, X, ba_obs)
    ok = projectable_observations(full)
    assert ok.sum() == len(obs) - 2 and not ok[(obs[:, 0] < 2) & (obs[:, 1] == 2)].any()
    with pytest.raises(BundleError, match="outside the camera model's domain"):
        bundle_adjust(full, BundleOptions(loss="cauchy", freeze_intrinsics=("centre",)))

    result, keep_ids, used_rows = seq.global_bundle([lens] * 3, poses, tracks, seq.SequenceOptions(camera="fisheye"),
                                              seq.NULL_REPORTER)
    assert set(np.flatnonzero((obs[:, 0] < 2) & (obs[:, 1] == 2))).isdisjoint(used_rows)
    assert {0, 1} <= set(keep_ids)                                      # still seen by views 0 and 1
    assert result.rms_px < 1.0


def test_points_whose_rays_barely_meet_are_found():
    """Two cameras 1 m apart: a point 3 m away (rays meeting at ~19 deg) is kept; one a million metres away
    (1e-4 deg, its depth undetermined: what a real sequence's adjustment leaves of a few low-parallax tracks)
    and one with a single inlier observation are flagged."""
    from core.geometry.transforms import Rigid3
    from core.pipeline.multi_view.sequence import low_parallax_points

    poses = [Rigid3.identity(), Rigid3(np.eye(3), np.array([-1.0, 0.0, 0.0]))]   # camera 2 at x = 1
    points = np.array([[0.5, 0.0, 3.0], [0.0, 0.0, 1e6], [0.2, 0.1, 2.0]])
    track_ids = np.array([4, 7, 9])
    obs = np.array([[4, 0, 0, 0], [4, 1, 0, 0], [7, 0, 0, 0], [7, 1, 0, 0], [9, 0, 0, 0], [9, 1, 0, 0]], float)
    inlier = np.array([True, True, True, True, True, False])
    flagged = low_parallax_points(points, track_ids, obs, inlier, poses, 0.2)
    assert flagged.tolist() == [False, True, True]
    assert not low_parallax_points(points, track_ids, obs, np.ones(6, bool), poses, 0.2)[2]


def test_a_point_at_a_cameras_centre_is_found_and_a_near_one_is_not():
    """The fisheye2 images 6, 7, 8, 15 left a point 6e-12 m from camera 2's centre (median depth 4.6 m): its ray
    there is undefined, and the final adjustment's covariance was singular through it, which hid a lens 5.2 deg
    off. Such a point is flagged; one 5 cm from a camera when the points lie about 3 m away is a point."""
    from core.geometry.transforms import Rigid3
    from core.pipeline.multi_view.sequence import points_at_centres

    poses = [Rigid3.identity(), Rigid3(np.eye(3), np.array([-1.0, 0.0, 0.0]))]   # camera 2 at x = 1
    points = np.array([[0.5, 0.0, 3.0], [1.0, 0.0, 1e-11], [1.0, 0.05, 0.0], [-0.3, 0.2, 2.5], [0.2, -0.4, 3.5]])
    track_ids = np.array([2, 3, 5, 8, 11])
    obs = np.array([[t, i, 0, 0] for t in track_ids for i in (0, 1)], float)
    flagged = points_at_centres(points, track_ids, obs, np.ones(len(obs), bool), poses)
    assert flagged.tolist() == [False, True, False, False, False]
    not_seen_there = np.ones(len(obs), bool)
    not_seen_there[3] = False          # the point at camera 2's centre, not an inlier of camera 2
    assert not points_at_centres(points, track_ids, obs, not_seen_there, poses)[1]


def test_consistent_observations_cut_a_wrong_match_off_its_track():
    """Four views of 60 points; in every third track one observation is another point's pixel (a wrong match
    chained to right ones): exactly those are not kept, and a two-view track whose rays miss each other keeps
    nothing."""
    from core.scene.tracks import Tracks
    from core.pipeline.multi_view.sequence import consistent_observations

    cam = fisheye()
    poses = [Rigid3(p.R, p.t) for p in turntable(4, 0.3, 15.0)]
    rng = np.random.default_rng(5)
    X = rng.uniform([-2, -2, 3], [2, 2, 6], size=(60, 3))
    rows, wrong = [], []
    for t in range(60):
        for k, pose in enumerate(poses):
            px, ok = cam.rays_to_pixels((X[t] @ pose.R.T + pose.t)[None])
            assert ok[0]
            bad = t % 3 == 0 and k == t % 4
            if bad:
                other = (t + 30) % 60
                px, _ = cam.rays_to_pixels((X[other] @ pose.R.T + pose.t)[None])
            rows.append([t, k, *px[0]])
            wrong.append(bad)
    # a two-view track of two unrelated pixels
    for k, t in ((0, 1), (1, 40)):
        px, _ = cam.rays_to_pixels((X[t] @ poses[k].R.T + poses[k].t)[None])
        rows.append([60, k, *px[0]])
        wrong.append(True)
    tracks = Tracks(np.array(rows))
    keep = consistent_observations(tracks, poses, [cam] * 4, threshold_rad=np.radians(0.5))
    is_wrong = {(int(r[0]), int(r[1])): w for r, w in zip(rows, wrong)}
    truth = np.array([not is_wrong[(int(t), int(k))] for t, k in tracks.obs[:, :2]])
    np.testing.assert_array_equal(keep, truth)


def test_pairs_close_to_pure_rotations_are_named_in_one_warning():
    from core.pipeline.two_view.degeneracy import near_rotation_warning

    assert near_rotation_warning({(0, 1): 3.0, (1, 2): 1.6}) is None
    some = near_rotation_warning({(0, 1): 3.0, (1, 2): 0.05, (2, 3): 0.4})
    assert "(1, 2), (2, 3) are close to pure rotations" in some and "0.05-0.40 deg" in some
    assert "(0, 1)" not in some
    every = near_rotation_warning({(0, 1): 0.05, (1, 2): 0.1})
    assert every.startswith("every pair is close to a pure rotation") and "not determined" in every


def test_the_family_fits_compare_each_pair_with_its_linear_start_at_no_tighter_threshold():
    """_family_fits reads each pair's two-view step records: the one-parameter linear start (eq. 16) against the
    last later record of the final camera's family whose threshold is not tighter (a lens-model choice at a
    tighter threshold keeps fewer inliers for that reason alone and is not compared); a pair without a two-view
    result, or without a linear start, is left out."""
    from types import SimpleNamespace

    from core.pipeline.multi_view.sequence_project import _family_fits

    def rec(model, inliers, threshold):
        return {"name": model, "model": model, "inliers": inliers, "threshold_px": threshold}

    para = Camera(make_model("paracatadioptric"), np.array([200.0]), ViewField.circle(320.0, 240.0, 210.0))
    pairs = (SimpleNamespace(i=0, j=1, two_view=SimpleNamespace(steps=(
                 rec("equiangular", 77, 1.5), rec("fisheye_linear", 77, 1.5), rec("paracatadioptric", 62, 2.1),
                 rec("paracatadioptric", 71, 1.5), rec("paracatadioptric", 60, 1.2)))),
             SimpleNamespace(i=1, j=2, two_view=None),
             SimpleNamespace(i=2, j=3, two_view=SimpleNamespace(steps=(rec("paracatadioptric", 50, 1.5),))),
             SimpleNamespace(i=3, j=4, two_view=SimpleNamespace(steps=(
                 rec("fisheye_linear", 40, 1.5), rec("equisolid", 45, 1.5)))))
    start, fitted, names = _family_fits(SimpleNamespace(camera=para, pairs=pairs))
    assert (start, fitted, names) == ([77], [71], ["(0, 1)"])


def test_centres_come_back_from_the_pairs_directions_and_a_wrong_pair_counts_little():
    """Eight centres and the directions of 20 of their pairs, one of them 60 deg off: the centres come back up to
    scale (and c_0 = 0) within 1e-3 of their spread; pairs that do not link every view are refused."""
    from core.pipeline.multi_view.chaining import ChainingError, centres_from_directions

    rng = np.random.default_rng(11)
    true = rng.uniform(-3.0, 3.0, (8, 3))
    true -= true[0]
    keys = [(i, j) for i in range(8) for j in range(i + 1, 8)]
    keys = [keys[k] for k in rng.choice(len(keys), 20, replace=False)] + [(k, k + 1) for k in range(7)]
    directions = [(i, j, true[j] - true[i]) for i, j in keys]
    i, j, u = directions[0]
    turn = np.array([[0.5, -math.sqrt(3) / 2, 0.0], [math.sqrt(3) / 2, 0.5, 0.0], [0.0, 0.0, 1.0]])   # 60 deg
    directions[0] = (i, j, turn @ u if abs(u[2]) < 0.9 * np.linalg.norm(u) else u[[1, 2, 0]])
    centres = centres_from_directions(8, directions, [50.0] * len(directions))
    scale = float(np.sum(centres * true) / np.sum(centres * centres))
    assert scale > 0
    assert np.max(np.linalg.norm(scale * centres - true, axis=1)) < 1e-3 * np.sqrt(np.sum(true ** 2))
    with pytest.raises(ChainingError, match="do not link"):
        centres_from_directions(4, [(0, 1, true[1]), (2, 3, true[3] - true[2])], [1.0, 1.0])


def test_the_final_adjustment_is_run_again_without_the_points_the_filter_drops(monkeypatch):
    """Issue 16: the final filter dropped the points whose rays meet at under 0.2 deg after the adjustment, but the
    lens stayed where they had pulled it. Here twelve tracks whose pixels a wrong lens made (a wrong match chained
    through four rotated views: no point fits them under the true lens) start far away, as if the start had
    triangulated them; the adjustment leaves them there (parallax far under 0.2 deg) and bends the lens towards
    them (0.67 deg off at 0.95 r_max). Adjusted again without them (in two rounds: the first round's filter finds
    only some), the lens is the one of the good tracks alone (0.15 deg off at 0.3 px noise)."""
    import core.pipeline.multi_view.sequence as seq
    from core.geometry.rotations import so3_exp
    from core.scene.tracks import Tracks

    lens = fisheye()
    wrong = Camera(lens.model, [lens.params[0] * 1.02, lens.params[1]], VF)    # theta 2 % larger
    poses = [Rigid3(so3_exp([0.0, math.radians(12.0 * k), 0.0]), np.array([-0.4 * k, 0.0, 0.0])) for k in range(4)]
    rng = np.random.default_rng(5)
    n_good, n_far = 80, 12
    direction = rng.normal(size=(n_good + n_far, 3))
    direction[:, 2] = np.abs(direction[:, 2]) + 0.3
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    depth = np.r_[rng.uniform(3.0, 8.0, n_good), np.full(n_far, 1e5)]
    X = direction * depth[:, None]
    rows = []
    for p in range(len(X)):
        for k, pose in enumerate(poses):
            camera = lens if p < n_good else wrong
            px, vis = camera.rays_to_pixels((X[p] @ pose.R.T + pose.t)[None])
            if vis[0]:
                rows.append([p, k, *(px[0] + rng.normal(0.0, 0.3, 2))])
    tracks = Tracks(np.array(rows))
    monkeypatch.setattr(seq, "triangulate_tracks",
                        lambda t, *a, **k: (X[:t.n_tracks].copy(), np.ones(t.n_tracks, bool)))
    options = seq.SequenceOptions(camera="fisheye", refilter_rounds=2)

    def theta_error_deg(camera):
        px = np.column_stack([np.linspace(500.0, 500.0 + 0.95 * 450.0, 40), np.full(40, 470.0)])
        theta = [np.arccos(np.clip(c.pixels_to_rays(px)[:, 2], -1.0, 1.0)) for c in (camera, lens)]
        return float(np.degrees(np.abs(theta[0] - theta[1])).max())

    first, keep_ids, used_rows = seq.global_bundle([lens] * 4, poses, tracks, options, seq.NULL_REPORTER)
    warnings: list[str] = []
    ba, kept, _, points3d, inlier, records = seq.refiltered_bundle(first, keep_ids, used_rows, tracks, options,
                                                                   warnings, seq.NULL_REPORTER)
    good_rows = tracks.obs[:, 0] < n_good
    alone, _, _ = seq.global_bundle([lens] * 4, poses, Tracks(tracks.obs[good_rows]), options, seq.NULL_REPORTER)
    assert set(kept) == set(range(n_good)) and not inlier[~good_rows].any() and len(points3d) == n_good
    assert records and sum(int(w.split(" of ")[0]) for w in warnings) == n_far        # each dropped once
    bent, mended, reference = (theta_error_deg(c.cameras[0]) for c in (first, ba, alone))
    assert bent > 3.0 * reference                                       # the far tracks bent the lens
    assert mended == pytest.approx(reference, abs=0.01)

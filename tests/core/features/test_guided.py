"""Guided matching: a synthetic wide-angle two-view scene with repeated texture and known pose."""

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.features.guided import epipolar_candidates, epipolar_residuals, guided_matches
from core.features.points import FeatureOptions, Features, match_features
from core.geometry.essential import angular_error, essential_from_pose
from core.geometry.rotations import rotation_angle, so3_exp
from core.viewfield.precalibration import ViewField

VF = ViewField.circle(400.0, 300.0, 300.0)
CAMERA = Camera(make_model("equiangular", theta_max=math.radians(95.0), r_max=VF.r_max), [], VF)


#: the scene's pose cam2_from_cam1
R_TRUE = so3_exp(np.array([0.1, -0.35, 0.2]))
T_TRUE = np.array([0.8, 0.1, 0.3]) / np.linalg.norm([0.8, 0.1, 0.3])


def _scene(seed=0, n_unique=300, n_groups=40, group_size=4, desc_noise=0.02):
    """Points seen by both cameras; ``n_groups`` groups of ``group_size`` points share one
    descriptor (a checkerboard's corners): only geometry can tell them apart."""
    rng = np.random.default_rng(seed)
    R, t = R_TRUE, T_TRUE
    n = n_unique + n_groups * group_size
    pts, rays2_all = [], []
    while sum(len(p) for p in pts) < n:
        d = rng.normal(size=(4 * n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X = d * rng.uniform(3.0, 8.0, size=(4 * n, 1))
        _, vis1 = CAMERA.rays_to_pixels(X)
        _, vis2 = CAMERA.rays_to_pixels(X @ R.T + t)
        pts.append(X[vis1 & vis2])
    X = np.concatenate(pts)[:n]
    px1, _ = CAMERA.rays_to_pixels(X)
    px2, _ = CAMERA.rays_to_pixels(X @ R.T + t)
    base = rng.normal(size=(n_unique + n_groups, 128))
    owner = np.concatenate([np.arange(n_unique), n_unique + np.repeat(np.arange(n_groups), group_size)])
    desc = base[owner]

    def noisy():
        d = np.abs(desc + desc_noise * rng.normal(size=desc.shape)).astype(np.float32)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    f1 = Features(px1, noisy(), np.ones(n), "sift")
    perm = rng.permutation(n)  # image 2 lists its features in another order
    f2 = Features(px2[perm], noisy()[perm], np.ones(n), "sift")
    truth = np.empty(n, int)
    truth[perm] = np.arange(n)  # feature i of image 1 is feature truth[i] of image 2
    repeated = np.arange(n) >= n_unique
    return f1, f2, essential_from_pose(R, t), truth, repeated


def test_guided_matching_resolves_repeated_texture_that_the_ratio_test_drops():
    f1, f2, E, truth, repeated = _scene()
    plain = match_features(f1, f2, FeatureOptions(ratio=0.8))
    plain_repeated = np.isin(plain.index1, np.flatnonzero(repeated))
    # identical descriptors (up to 2% noise) fail Lowe's ratio test: few survive by luck
    assert plain_repeated.sum() < 0.2 * repeated.sum()

    g = guided_matches(f1, f2, CAMERA, E, threshold_rad=math.radians(0.2), ratio=0.8)
    correct = truth[g.index1] == g.index2
    assert correct.mean() > 0.98
    found_repeated = np.isin(g.index1[correct], np.flatnonzero(repeated)).sum()
    assert found_repeated >= 0.8 * repeated.sum()
    assert correct.sum() >= 0.9 * len(truth)
    # one-to-one and sorted by score
    assert len(np.unique(g.index1)) == len(g.index1) and len(np.unique(g.index2)) == len(g.index2)
    assert np.all(np.diff(g.scores) <= 0) and np.all((g.scores > 0) & (g.scores <= 1))
    np.testing.assert_array_equal(g.xy[:, :2], f1.xy[g.index1])
    np.testing.assert_array_equal(g.xy[:, 2:], f2.xy[g.index2])


def test_a_wrong_essential_matrix_gives_almost_no_correct_matches():
    f1, f2, E, truth, _ = _scene(seed=1)
    wrong = essential_from_pose(so3_exp(np.array([0.0, 0.9, 0.0])), np.array([0.0, 0.0, 1.0]))
    g = guided_matches(f1, f2, CAMERA, wrong, threshold_rad=math.radians(0.2), ratio=0.8)
    good = guided_matches(f1, f2, CAMERA, E, threshold_rad=math.radians(0.2), ratio=0.8)
    assert (truth[g.index1] == g.index2).sum() < 0.1 * (truth[good.index1] == good.index2).sum()


def test_twin_keypoints_do_not_defeat_the_ratio_test():
    """SIFT puts a second keypoint (another orientation, another descriptor) at the same place."""
    f1, f2, E, truth, repeated = _scene(seed=2, n_groups=0)
    rng = np.random.default_rng(5)
    k = len(f2.xy)
    # the twin's descriptor is about as close as the true one: the plain ratio test fails
    twin_desc = np.abs(f2.descriptors + 0.0015 * rng.normal(size=f2.descriptors.shape)).astype(np.float32)
    twin_desc /= np.linalg.norm(twin_desc, axis=1, keepdims=True)
    f2t = Features(np.concatenate([f2.xy, f2.xy]), np.concatenate([f2.descriptors, twin_desc]),
                   np.ones(2 * k), "sift")
    plain = match_features(f1, f2t, FeatureOptions(ratio=0.8))
    assert (truth[plain.index1] == plain.index2 % k).sum() >= 0.9 * k
    plain_off = match_features(f1, f2t, FeatureOptions(ratio=0.8, twin_px=0.0))
    assert len(plain_off.xy) < 0.5 * len(plain.xy)  # without twin handling most are lost
    g = guided_matches(f1, f2t, CAMERA, E, threshold_rad=math.radians(0.2), ratio=0.8)
    assert (truth[g.index1] == g.index2 % k).sum() >= 0.9 * k
    assert len(np.unique(g.index2 % k)) == len(g.index2)  # never both a point and its twin


def test_epipolar_candidates_agree_with_eq11():
    rng = np.random.default_rng(3)
    q1 = rng.normal(size=(300, 3))
    q2 = rng.normal(size=(200, 3))
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    q2 /= np.linalg.norm(q2, axis=1, keepdims=True)
    E = essential_from_pose(so3_exp(np.array([0.3, 0.2, -0.1])), np.array([0.0, 0.6, 0.8]))
    res = epipolar_residuals(E, q1, q2)
    i, j = np.meshgrid(np.arange(300), np.arange(200), indexing="ij")
    ref = np.sqrt(angular_error(E, q1[i.ravel()], q2[j.ravel()])).reshape(300, 200)
    np.testing.assert_allclose(res, ref, atol=1e-6)
    for thr in (0.005, 0.02, 0.1):
        cand = epipolar_candidates(E, q1, q2, thr)
        off = cand != (ref <= thr)
        assert np.all(np.abs(ref[off] - thr) < 1e-5)  # disagreements only at float32 rounding


def test_bad_arguments_are_refused():
    f1, f2, E, _, _ = _scene(seed=4, n_unique=20, n_groups=0)
    with pytest.raises(InputError, match="threshold"):
        guided_matches(f1, f2, CAMERA, E, threshold_rad=0.0)
    with pytest.raises(InputError, match="ratio"):
        guided_matches(f1, f2, CAMERA, E, threshold_rad=0.01, ratio=1.5)
    with pytest.raises(InputError, match="E must be"):
        guided_matches(f1, f2, CAMERA, np.full((3, 3), np.nan), threshold_rad=0.01)
    orb = Features(f2.xy, np.zeros((len(f2.xy), 32), np.uint8), f2.sizes, "orb")
    with pytest.raises(InputError, match="detectors"):
        guided_matches(f1, orb, CAMERA, E, threshold_rad=0.01)


def test_guided_options_validate_themselves():
    from core.features.guided import GuidedOptions
    with pytest.raises(InputError, match="first_candidates"):
        GuidedOptions(first_candidates=0)
    with pytest.raises(InputError, match="guided_ratio"):
        GuidedOptions(guided_ratio=0.0)
    with pytest.raises(InputError, match="min_first_inliers"):
        GuidedOptions(min_first_inliers=3)


def test_a_given_pose_keeps_only_pairs_in_front_of_both_cameras():
    """Candidates on the far side of the great circle (the antipodal half) fit E but not the pose."""
    f1, f2, E, truth, _ = _scene(seed=6, n_groups=0)
    from core.geometry.essential import decompose_essential
    R_true = so3_exp(np.array([0.1, -0.35, 0.2]))
    t_true = np.array([0.8, 0.1, 0.3]) / np.linalg.norm([0.8, 0.1, 0.3])
    Rs, ts = decompose_essential(E)
    # the twisted pair: the decomposition whose rotation differs from the truth
    k = int(np.argmax([math.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))) for R in Rs]))
    right = guided_matches(f1, f2, CAMERA, E, math.radians(0.2), 0.8, pose=(R_true, t_true))
    wrong = guided_matches(f1, f2, CAMERA, E, math.radians(0.2), 0.8, pose=(Rs[k], ts[k]))
    assert (truth[right.index1] == right.index2).sum() >= 0.9 * len(truth)
    assert len(wrong.xy) < 0.1 * len(right.xy)


def test_guided_options_are_validated():
    from core.features.guided import GuidedOptions

    with pytest.raises(InputError, match="support_radius"):
        GuidedOptions(support_radius=-0.1)
    with pytest.raises(InputError, match="retry_below_ratio"):
        GuidedOptions(retry_below_ratio=1.5)
    with pytest.raises(InputError, match="retry_iterations"):
        GuidedOptions(retry_iterations=0)


def test_shared_distances_give_the_same_guided_matches():
    """match_two_views computes the descriptor distances once for several E; the result must not change."""
    from core.features.guided import descriptor_distances

    f1, f2, E, truth, _ = _scene(seed=2)
    alone = guided_matches(f1, f2, CAMERA, E, math.radians(0.2), 0.8)
    shared = guided_matches(f1, f2, CAMERA, E, math.radians(0.2), 0.8, distances=descriptor_distances(f1, f2))
    np.testing.assert_array_equal(alone.index1, shared.index1)
    np.testing.assert_array_equal(alone.index2, shared.index2)
    assert np.mean(truth[alone.index1] == alone.index2) > 0.9  # and they are right
    with pytest.raises(InputError, match="distances"):
        guided_matches(f1, f2, CAMERA, E, math.radians(0.2), 0.8, distances=np.zeros((3, 3)))


def test_support_order_puts_coherent_matches_before_better_scored_isolated_ones():
    """The PROSAC order autocalibrate_images shares with match_two_views: support first, score second."""
    from core.features.guided import support_order
    from core.features.points import Matches

    rng = np.random.default_rng(5)
    p1 = rng.uniform(200, 600, size=(120, 2))
    right = np.c_[p1, p1 + [15.0, -4.0] + rng.normal(0, 0.5, p1.shape)]        # one smooth motion
    wrong = np.c_[rng.uniform(100, 700, size=(30, 2)), rng.uniform(100, 700, size=(30, 2))]
    xy = np.concatenate([right, wrong])
    scores = np.r_[np.full(120, 0.1), np.full(30, 0.9)]                          # the wrong ones look better
    m = Matches(xy, scores, np.arange(150), np.arange(150))
    order = support_order(m, VF, VF, 0.15)
    top = np.argsort(-order, kind="stable")[:100]
    assert np.mean(top < 120) > 0.95
    np.testing.assert_array_equal(support_order(m, VF, VF, 0.0), scores)          # 0: the score alone


def test_match_two_views_uses_the_tentative_matches_it_is_given():
    """Given the same tentative matches it would make, the result is the same; given too few, no E is
    trusted to guide and they come back unguided."""
    from core.features.guided import GuidedOptions, match_two_views

    f1, f2, _, truth, _ = _scene(seed=4)
    opts = GuidedOptions(features=FeatureOptions(ratio=0.8), first_threshold_rad=math.radians(0.3))
    tentative = match_features(f1, f2, opts.features)
    alone = match_two_views(None, None, VF, CAMERA, options=opts, features=(f1, f2))
    given = match_two_views(None, None, VF, CAMERA, options=opts, features=(f1, f2), tentative=tentative)
    assert alone.guided and given.guided
    np.testing.assert_array_equal(alone.matches.index1, given.matches.index1)
    np.testing.assert_array_equal(alone.matches.index2, given.matches.index2)
    assert np.mean(truth[given.matches.index1] == given.matches.index2) > 0.9
    few = _first(tentative, 12)
    small = match_two_views(None, None, VF, CAMERA, options=opts, features=(f1, f2), tentative=few)
    assert not small.guided and len(small.matches.xy) == 12


def _first(m, k):
    """The first k matches of m."""
    from core.features.points import Matches

    return Matches(m.xy[:k], m.scores[:k], m.index1[:k], m.index2[:k])


def test_twin_lists_find_every_keypoint_within_twin_px():
    """The one KD-tree query gives the same twins as comparing every pair of keypoints."""
    from core.features.guided import twin_lists

    rng = np.random.default_rng(8)
    xy = rng.uniform(0, 60, size=(400, 2))
    xy = np.concatenate([xy, xy[:50] + rng.uniform(-0.6, 0.6, size=(50, 2))])  # SIFT-like twins
    indptr, indices = twin_lists(xy, 1.0)
    near = np.linalg.norm(xy[:, None] - xy[None], axis=2) <= 1.0
    for k in range(len(xy)):
        assert sorted(indices[indptr[k]:indptr[k + 1]]) == list(np.flatnonzero(near[k]))
    assert near.sum() > len(xy) + 2 * 40  # the twins are there: the test can fail



def test_reanchoring_pulls_an_essential_matrix_a_little_off_back_to_the_truth():
    """A first E 2 deg off: the narrow, permissive guided band (0.4 deg, ratio 0.99) takes in wrong
    repeated-texture matches near the wrong curves and its E stays off; the re-anchoring pass (distinctive
    matches in a 1.5 deg band, E again) brings the pose and the matches back to the truth."""
    from core.features.diagnostics import DiagnosticsOptions, estimate_first_model
    from core.features.guided import GuidedOptions, TwoViewMatches, _pose_of, _reanchor
    from core.geometry import angle_between_rotations

    f1, f2, E, truth, _ = _scene(seed=5)
    R, t = _pose_of(E, np.concatenate([f1.xy, f2.xy[truth]], axis=1), CAMERA, None)
    R_off = so3_exp(np.array([0.0, math.radians(2.0), 0.0])) @ R
    E_off = essential_from_pose(R_off, t)
    opts = GuidedOptions(features=FeatureOptions(ratio=0.8))
    diag = DiagnosticsOptions(threshold_rad=opts.final_threshold_rad, seed=0, max_iterations=500)
    narrow = guided_matches(f1, f2, CAMERA, E_off, opts.guided_threshold_rad, opts.guided_ratio,
                            mutual=False, pose=(R_off, t))
    E_narrow, mask = estimate_first_model(narrow.xy, CAMERA, None, narrow.scores, diag)
    pose_narrow = _pose_of(E_narrow, narrow.xy[mask], CAMERA, None)
    start = TwoViewMatches(narrow, narrow, E_narrow, mask, True, pose_narrow)
    err_narrow = math.degrees(float(angle_between_rotations(pose_narrow[0], R)))
    out = _reanchor(start, f1, f2, CAMERA, None, opts, diag, None)
    err_out = math.degrees(float(angle_between_rotations(out.pose[0], R)))
    assert err_narrow > 0.05  # the narrow band kept some of the error (0.12 deg measured)
    assert np.mean(truth[narrow.index1] == narrow.index2) < 0.9  # and wrong matches (86 % right)
    assert err_out < 0.01
    assert np.mean(truth[out.matches.index1] == out.matches.index2) > 0.98


def test_a_known_pose_matches_a_pair_whose_own_tentative_matches_hold_no_model():
    """Mostly repeated texture: the ratio test keeps too few tentative matches for a first E, so two views
    alone return them unguided; from the pose (e.g. a reconstruction of more views) the guided matching finds
    most points, right."""
    from core.features.guided import GuidedOptions, match_two_views, match_with_pose

    f1, f2, _, truth, repeated = _scene(seed=5, n_unique=12, n_groups=100, group_size=4)
    opts = GuidedOptions(features=FeatureOptions(ratio=0.8), first_threshold_rad=math.radians(0.3))
    alone = match_two_views(None, None, VF, CAMERA, options=opts, features=(f1, f2))
    assert not alone.guided and len(alone.matches.xy) < 25
    posed = match_with_pose((f1, f2), CAMERA, (R_TRUE, 3.0 * T_TRUE), options=opts, tentative=alone.tentative)
    assert posed.guided and posed.tentative is alone.tentative
    right = truth[posed.matches.index1] == posed.matches.index2
    assert len(posed.matches.xy) >= 0.8 * len(truth) and right.mean() > 0.95
    assert np.isin(posed.matches.index1[right], np.flatnonzero(repeated)).sum() >= 0.8 * repeated.sum()
    # its final E is the matches' own, close to the pose's
    assert posed.inlier_mask.mean() > 0.9
    assert np.degrees(rotation_angle(posed.pose[0] @ R_TRUE.T)) < 0.5


def test_match_with_pose_refuses_a_pose_without_epipolar_geometry():
    from core.features.guided import match_with_pose

    f1, f2, *_ = _scene(seed=6)
    with pytest.raises(InputError, match="translation is zero"):
        match_with_pose((f1, f2), CAMERA, (R_TRUE, np.zeros(3)))
    with pytest.raises(InputError, match="pose must be"):
        match_with_pose((f1, f2), CAMERA, (R_TRUE[:2], T_TRUE))
    with pytest.raises(InputError, match="pose must be"):
        match_with_pose((f1, f2), CAMERA, (R_TRUE, np.array([np.nan, 0.0, 1.0])))

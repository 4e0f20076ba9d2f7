"""The final poses against the pairs' own relative motions: a consistent set of poses is left alone, a pose (or a
group of poses) that the pairs' own motions contradict is named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import Rigid3
from core.pipeline.multi_view.pose_consistency import motion_disagreements, pair_motion, pair_motions
from core.pipeline.verdict import DOUBTFUL, GOOD, poses_against_pairs
from core.synthetic import box_room, sequence, sequence_pairs
from core.synthetic.sequences import rotation_about
from core.viewfield.precalibration import ViewField

VF = ViewField((400.0, 300.0), (280.0, 280.0), 0.0)
N = 6
SIGMA_PX = 0.5
#: the inlier threshold in noise standard deviations (the chi-square 99 % of 2 dof, as the pipeline's)
INLIER_SIGMAS = math.sqrt(9.21)


def lens() -> Camera:
    return Camera(make_model("fisheye_linear"), [math.radians(95.0) / 280.0], VF)


@pytest.fixture(scope="module")
def scene():
    poses = sequence(N, "random", length=2.5, seed=3, start=(-1.0, 0.0, 0.0))
    every = [(i, j) for i in range(N) for j in range(i + 1, N)]
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=4, n_surface=500, n_clutter=150), sigma=SIGMA_PX,
                              outlier_fraction=0.3, pairs=every, max_inliers=200, seed=5)
    matches = {(i, j): m for i, j, m, _, _ in pairs}
    motions = pair_motions([lens()] * N, matches, SIGMA_PX, INLIER_SIGMAS, seed=0)
    return poses, matches, motions


def test_a_pairs_own_motion_lies_within_its_standard_deviations_of_the_truth(scene):
    poses, matches, motions = scene
    assert len(motions) == len(matches)      # every pair of the small room sees enough points
    z_rot, z_dir = [], []
    for mo in motions:
        R_true = poses[mo.j].R @ poses[mo.i].R.T
        t_true = poses[mo.j].t - R_true @ poses[mo.i].t
        t_true /= np.linalg.norm(t_true)
        z_rot.append(math.degrees(float(angle_between_rotations(R_true, mo.R))) / mo.rotation_std_deg)
        z_dir.append(math.degrees(math.acos(np.clip(t_true @ mo.t, -1, 1))) / mo.direction_std_deg)
        assert 0.0 < mo.rotation_std_deg < 0.5 and 0.0 < mo.direction_std_deg < 5.0
    # an angle of 3 (rotation) or 2 (direction) Gaussian components in units of sqrt(tr C) is about 1 in RMS;
    # a standard deviation several times too small (the linear solution's: 3-8 x) fails this
    assert 0.5 < float(np.sqrt(np.mean(np.square(z_rot)))) < 2.0
    assert 0.5 < float(np.sqrt(np.mean(np.square(z_dir)))) < 2.5


def test_the_true_poses_agree_with_every_pair(scene):
    poses, _, motions = scene
    verdict = poses_against_pairs(motion_disagreements(poses, motions), N)
    assert verdict.status == GOOD, verdict.reasons
    assert verdict.reasons[0].startswith(f"of the {len(motions)} pairs measured on their own, {len(motions)} agree")


def _turned(poses, images, angle_deg: float):
    """``poses`` with the cameras of ``images`` turned together, as one rigid body, by ``angle_deg`` about the
    vertical through their mean centre (what a reconstruction that chained one wrong relative pose gives: the
    group's own relative motions stay right)."""
    pivot = np.mean([poses[k].center for k in images], axis=0)
    turn = rotation_about([0, 1.0, 0], math.radians(angle_deg))
    out = list(poses)
    for k in images:
        c = pivot + turn @ (poses[k].center - pivot)
        R = poses[k].R @ turn.T            # world_from_cam turned with the group
        out[k] = Rigid3(R, -R @ c)
    return out


def test_a_group_of_poses_turned_against_the_others_is_named(scene):
    poses, _, motions = scene
    split = _turned(poses, [3, 4, 5], 47.0)
    verdict = poses_against_pairs(motion_disagreements(split, motions), N)
    assert verdict.status == DOUBTFUL
    reason = verdict.reasons[0]
    assert reason.startswith("the poses disagree with the pairs' own relative motions: images ")
    # the two sides of the split, held by the 3 x 3 pairs across it
    assert ("images 0, 1, 2 and images 3, 4, 5 are linked by 9 pairs that disagree with their final relative poses "
            "and 0 that agree" in reason or "images 3, 4, 5 and images 0, 1, 2 are linked by 9" in reason)


def test_one_pose_off_by_a_few_degrees_is_named_and_half_a_degree_is_not(scene):
    poses, _, motions = scene
    one = poses_against_pairs(motion_disagreements(_turned(poses, [2], 4.0), motions), N)
    assert one.status == DOUBTFUL
    assert "relative motions: images 2 and images 0, 1, 3, 4, 5 are linked by 5 pairs that disagree" in one.reasons[0]
    small = poses_against_pairs(motion_disagreements(_turned(poses, [2], 0.5), motions), N)
    assert small.status == GOOD


def test_a_pair_without_a_motion_of_its_own_is_left_out():
    rng = np.random.default_rng(0)
    random = np.column_stack([rng.uniform(200, 600, (40, 2)), rng.uniform(200, 600, (40, 2))])
    assert pair_motion(lens(), lens(), 0, 1, random[:10], SIGMA_PX, INLIER_SIGMAS) is None   # too few matches
    assert pair_motion(lens(), lens(), 0, 1, random, SIGMA_PX, INLIER_SIGMAS) is None        # no motion agrees


def test_the_split_makes_the_reconstruction_not_trustworthy_and_the_truth_does_not(scene):
    """Through the trust check of omnisfm reconstruct (core.pipeline.multi_view.sequence_project): the poses'
    reason becomes the one "not trustworthy" warning (a doubtful verdict, exit 3 with --strict)."""
    from types import SimpleNamespace

    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.multi_view.sequence_project import _poses_reason, _trust
    from core.pipeline.two_view.autocalibrate import TwoViewOptions

    poses, matches, _ = scene
    options = SequenceOptions(two_view=TwoViewOptions(sigma_px=SIGMA_PX))
    # the pairs of image 0 and of image 5: 9 pairs, 5 of them across the split below (the test's time halved)
    matches = {key: xy for key, xy in matches.items() if 0 in key or 5 in key}
    for given, status in ((poses, GOOD), (_turned(poses, [3, 4, 5], 47.0), DOUBTFUL)):
        result = SimpleNamespace(camera=lens(), cameras=(lens(),) * N, poses=tuple(given), n_images=N, steps=(),
                                 pairs=(), structure="incremental")
        verdict, warnings = _trust(result, None, False, _poses_reason(result, matches, options))
        assert verdict.status == status
        if status == DOUBTFUL:
            assert warnings == [verdict.reasons[0]]
            assert warnings[0].startswith("the calibration is not trustworthy: the poses disagree with the pairs' "
                                          "own relative motions: images ")
        else:
            assert warnings == []


def _pair(i, j, kind):
    """A pair's comparison of one of the three kinds (rotation within its floor; far off and the final motion
    keeping few of its matches; far off and both keeping them)."""
    from core.pipeline.multi_view.pose_consistency import MotionDisagreement

    angle, support = {"agrees": (0.5, 100), "disagrees": (30.0, 10), "fits both": (30.0, 98)}[kind]
    return MotionDisagreement(i, j, angle, angle, 0.2, 0.5, 100, support)


def test_one_agreeing_pair_across_a_split_does_not_hide_it_and_one_disagreeing_pair_is_not_a_split():
    within = [_pair(0, 1, "agrees"), _pair(1, 2, "agrees"), _pair(3, 4, "agrees"), _pair(4, 5, "agrees")]
    # a pair whose matches fit a wrong pose too (a wall filling both images) agrees across the split
    across = [_pair(0, 3, "disagrees"), _pair(1, 4, "disagrees"), _pair(2, 5, "disagrees"), _pair(2, 3, "agrees")]
    verdict = poses_against_pairs(within + across + [_pair(0, 5, "fits both")], N)
    assert verdict.status == DOUBTFUL
    assert "are linked by 3 pairs that disagree with their final relative poses and 1 that agree" in verdict.reasons[0]
    alone = poses_against_pairs(within + [_pair(0, 3, "disagrees"), _pair(2, 5, "fits both")], N)
    assert alone.status == GOOD and "disagreeing: (0, 3)" in alone.reasons[0]


def test_the_translation_under_a_rotation_comes_from_two_matches():
    """Two noise-free matches under the true rotation give the true translation direction (up to sign, which E
    does not hold); its residuals vanish on every match of the motion."""
    from core.pipeline.multi_view.pose_consistency import TranslationUnderRotationEstimator

    rng = np.random.default_rng(7)
    R = rotation_about([0.3, 1.0, 0.1], math.radians(25.0))
    t = np.array([0.6, -0.2, 0.77]) / np.linalg.norm([0.6, -0.2, 0.77])
    X = rng.normal(size=(30, 3)) * 2.0 + np.array([0.0, 0.0, 1.0])
    q1 = X / np.linalg.norm(X, axis=1, keepdims=True)
    X2 = X @ R.T + t
    q2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
    estimator = TranslationUnderRotationEstimator(q1, q2, R)
    (E,) = estimator.generate_models(np.array([3, 17]))
    E_true = np.cross(np.eye(3), t) @ R      # [t]x R, columns t x e_k
    cosine = abs(float(np.sum(E * E_true)) / (np.linalg.norm(E) * np.linalg.norm(E_true)))
    assert cosine == pytest.approx(1.0, abs=1e-9)
    assert np.max(estimator.residuals(E)) < 1e-9
    assert estimator.generate_models(np.array([4, 4])) == []        # one match twice: no direction


def test_the_translation_under_a_rotation_is_found_alike_in_batches_and_one_sample_at_a_time():
    """The pose check's 2-point RANSAC scores its samples in batches: at 70 % wrong matches it draws, scores and
    refines as when it solves and scores one sample at a time, and ends at the same motion and inliers (the batches
    are a speed-up only)."""
    from core.pipeline.multi_view.pose_consistency import MOTION_RANSAC_ITERATIONS, TranslationUnderRotationEstimator
    from core.robust.ransac import RansacOptions, ransac

    class OneAtATime:
        """The estimator without its batch methods."""
        sample_size = 2

        def __init__(self, estimator):
            self.generate_models, self.residuals, self.refine = \
                estimator.generate_models, estimator.residuals, estimator.refine

    rng = np.random.default_rng(11)
    R = rotation_about([0.2, 1.0, -0.3], math.radians(30.0))
    t = np.array([0.5, 0.1, -0.86]) / np.linalg.norm([0.5, 0.1, -0.86])
    X = rng.normal(size=(400, 3)) * 2.0 + np.array([0.0, 0.0, 3.0])
    q1 = X / np.linalg.norm(X, axis=1, keepdims=True)
    q2 = X @ R.T + t
    q2[:280] = rng.normal(size=(280, 3))                 # 70 % wrong matches
    q2 = q2 + rng.normal(size=q2.shape) * 1e-3 * np.linalg.norm(q2, axis=1, keepdims=True)
    q2 /= np.linalg.norm(q2, axis=1, keepdims=True)
    estimator = TranslationUnderRotationEstimator(q1, q2, R)
    options = RansacOptions(threshold=4e-3, max_iterations=MOTION_RANSAC_ITERATIONS, seed=3)
    batched, single = ransac(estimator, len(q1), options), ransac(OneAtATime(estimator), len(q1), options)
    assert batched.n_inliers >= 100                      # the 120 right matches, less a few of the noise's tail
    np.testing.assert_array_equal(batched.inlier_mask, single.inlier_mask)
    np.testing.assert_array_equal(batched.model, single.model)
    assert (batched.iterations, batched.n_models_tried, batched.n_refinements, batched.score) == \
        (single.iterations, single.n_models_tried, single.n_refinements, single.score)


#: the images of the group that the chain placed at a wrong scale (its link to image 2 assumed equal baselines)
SCALED = (3, 4, 5)


def _rescaled(poses, images, factor: float):
    """``poses`` with the centres of ``images`` moved away from image 2's centre by ``factor`` (rotations kept):
    a chain whose three-view scale at image 2 was unknown and taken as 1, so the directions from image 2 and within
    the group stay right while those between the group and images 0, 1 are wrong."""
    pivot = poses[2].center
    out = list(poses)
    for k in images:
        c = pivot + factor * (poses[k].center - pivot)
        out[k] = Rigid3(poses[k].R, -poses[k].R @ c)
    return out


@pytest.fixture(scope="module")
def mostly_wrong():
    """The room's 15 pairs with 70 % wrong tentative matches (the rendered zoo's circle inside at 480 px had
    about that)."""
    poses = sequence(N, "random", length=2.5, seed=3, start=(-1.0, 0.0, 0.0))
    every = [(i, j) for i in range(N) for j in range(i + 1, N)]
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=4, n_surface=500, n_clutter=150), sigma=SIGMA_PX,
                              outlier_fraction=0.7, pairs=every, max_inliers=60, seed=5)
    return poses, {(i, j): m for i, j, m, _, _ in pairs}


def test_a_group_at_a_wrong_scale_is_named_among_mostly_wrong_matches_and_the_truth_is_not(mostly_wrong):
    """With 70 % wrong matches the 8-point samples rarely draw 8 inliers, so the pairs across the wrongly scaled
    group have no motion of their own and the wrong positions pass; started from the final rotations, the pairs'
    own translation directions name the group. The true poses stay good."""
    poses, matches = mostly_wrong
    wrong = _rescaled(poses, SCALED, 2.5)
    blind = pair_motions([lens()] * N, matches, SIGMA_PX, INLIER_SIGMAS, seed=0)
    for given, status in ((poses, GOOD), (wrong, DOUBTFUL)):
        motions = pair_motions([lens()] * N, matches, SIGMA_PX, INLIER_SIGMAS, seed=0, poses=given)
        assert len(motions) == len(matches)          # every pair measured, where the 8-point alone misses some
        verdict = poses_against_pairs(motion_disagreements(given, motions), N)
        assert verdict.status == status, verdict.reasons
        if status == DOUBTFUL:
            assert ("images 0, 1 and images 2, 3, 4, 5 are linked by" in verdict.reasons[0]
                    or "images 3, 4, 5 and images 0, 1, 2 are linked by" in verdict.reasons[0]), verdict.reasons
    assert len(blind) < len(matches)
    assert poses_against_pairs(motion_disagreements(wrong, blind), N).status == GOOD     # what the check missed


def _relative_rotation_errors_deg(poses, truth) -> np.ndarray:
    return np.array([math.degrees(float(angle_between_rotations(poses[j].R @ poses[i].R.T, truth[j].R @ truth[i].R.T)))
                     for i in range(len(poses)) for j in range(i + 1, len(poses))])


def test_a_group_turned_on_one_chain_pair_is_moved_back_by_the_pairs_across_it(mostly_wrong):
    """A chain that hung images 3, 4, 5 on one wrong relative pose turns them 10 deg as a group; the pairs across
    the group, their own motions measured from the final rotations as the product does, move it back: the moved
    poses' relative rotations lie within the pairs' noise of the truth (the pairs' own rotations: standard deviations
    under 0.5 deg at 0.5 px), where the turned ones were 10 deg off. The true poses are left where they are."""
    from types import SimpleNamespace

    from core.pipeline.multi_view.pose_consistency import realigned_group
    from core.pipeline.multi_view.sequence_project import _realigned

    poses, matches = mostly_wrong
    turned = _turned(poses, [3, 4, 5], 10.0)
    assert _relative_rotation_errors_deg(turned, poses).max() > 9.0
    motions = pair_motions([lens()] * N, matches, SIGMA_PX, INLIER_SIGMAS, seed=0, poses=turned)
    found = realigned_group(turned, motions)
    assert found is not None and found.group in ((3, 4, 5), (0, 1, 2))
    assert found.support * 0.8 > found.final_support                 # the pairs across keep far more matches
    assert _relative_rotation_errors_deg(found.poses, poses).max() < 1.0
    right = pair_motions([lens()] * N, matches, SIGMA_PX, INLIER_SIGMAS, seed=0, poses=poses)
    assert realigned_group(poses, right) is None
    # a project with tracks of its own has no features to match the moved poses again: the reconstruction is then
    # not trustworthy, for a reason that names the group
    kept, doubt = _realigned(SimpleNamespace(poses=tuple(turned)), motions, None, None, matches, None)
    assert kept is None and doubt is not None
    assert doubt.startswith("the poses disagree with the pairs across a group of images: images "
                            f"{', '.join(map(str, found.group))} are placed against the others"), doubt

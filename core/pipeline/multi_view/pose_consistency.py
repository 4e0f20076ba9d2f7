"""The poses of a reconstruction against the relative motions of its verified pairs, each measured on its own.

Every matched image pair (i, j) holds its own estimate of cam_j_from_cam_i, also the pairs the structure did not
use: with the final camera fixed, RANSAC of the 8-point algorithm on rays (eq. 10, residual the square root of
eq. 11; :class:`core.robust.estimators.essential_on_rays.EssentialOnRaysEstimator`) on the pair's tentative
matches, the decomposition with the most points in front (:func:`core.geometry.essential.pose_from_essential`).
Its uncertainty is the Gauss-Newton covariance of the signed angular epipolar errors in pixels
(:func:`core.optim.camera_pose.signed_epipolar_angles` over the matches' pixel-to-angle scales) in the five
degrees of freedom of the motion, R = exp([ω]x) R̂ and t = normalise(t̂ + a e1 + b e2), at the noise measured
by the pair's own inliers, σ̂² = Σ e² / (N − 5), at the maximum-likelihood motion (Gauss-Newton from the linear
solution on the RANSAC's inliers), or the robust (sandwich) covariance where it is larger:

    C = σ̂² (Jᵀ J)⁻¹,   C_s = N/(N − 5) (Jᵀ J)⁻¹ (Σ_k e_k² J_kᵀ J_k) (Jᵀ J)⁻¹,
    σ_R = sqrt(max(tr C_ω, tr C_s,ω)),   σ_t = sqrt(max(tr C_ab, tr C_s,ab))   (rad).

Measured on a synthetic room (6 views, 15 pairs, 0.5 px noise, the true camera): the linear solution's errors
were 3 to 8 times these; the ML motion's rotation errors 1.35 and direction errors 1.8 times them in RMS (an
angle of 3 or 2 Gaussian components measured in sqrt(tr C) is about 1 in RMS).

The 8-point samples need 8 inliers at once, one sample in 65000 at a quarter of inliers: on the rendered zoo's
circle inside at 480 px (70 % of the tentative matches wrong) 300 draws measured 9 of its 28 pairs, and none of the
pairs across the two groups of images its chain had placed at a wrong relative scale (their translation directions
19-131 deg off). So each pair also starts from the final poses' relative rotation, under which the translation
direction needs only 2 matches (:class:`TranslationUnderRotationEstimator`); the start with more inliers is refined
with the rotation free, so the rotation is a start and not an assumption (the same case: 18 pairs measured,
their directions within 1.5 deg of the truth but one, 14.8 deg off at a standard deviation of 7.5).

A pair's inliers must be far more than chance (the a-contrario NFA of :func:`core.pipeline.verdict.log10_nfa`
under DOUBTFUL_NFA, the chance measured by pairing its rays at random), else it has no motion of its own.

The final poses' relative motion R_ij = R_j R_iᵀ, t_ij = t_j − R_ij t_i (cam_from_world) is compared with it
(:func:`motion_disagreements`): the angles between the rotations and between the translation directions, and the
final motion's support, the pair's matches within its threshold under it (:func:`support`). The angles alone do
not decide: on the rendered zoo at 480 px the 8-point RANSAC (about a quarter of inliers) often
ends at a motion 20-47 deg from the truth that keeps fewer matches than the truth does, and matches on one wall
fit motions 45 deg apart alike. :func:`core.pipeline.verdict.poses_against_pairs` judges the differences.

A pair's own motion can stay in the basin of the wrong final rotation it started from: on the zoo's circle inside
at 480 px the 8-point RANSAC's best motions of pairs (1, 5) and (3, 7) kept 21 and 41 matches (63 and 26 deg off
the truth), the translation under the final rotation 39 and 63 (13 and 10 deg off), the truth 45 and 75; and the
matches of pairs (1, 7) and (5, 6) fit a motion 10-13 deg off the truth as well as the truth (99 / 97, 47 / 45; also
by the MSAC cost, 904 / 978 and 1063 / 1079 px²). Together the pairs across a group tell what each alone does not:
:func:`realigned_group` moves the group rigidly where their pooled support grows (206 -> 274 matches there, the
truth 291).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from core.cameras.angle_scale import match_scales
from core.cameras.base import Camera
from core.geometry.errors import GeometryError
from core.geometry.essential import angular_error_unit_rays, pose_from_essential
from core.geometry.rotations import angle_between_rotations, skew, so3_exp
from core.geometry.transforms import Rigid3, relative_pose
from core.jobs import NULL_REPORTER, Reporter
from core.optim.camera_pose import signed_epipolar_angles, tangent_basis
from core.parallel import Executor, SerialExecutor
from core.robust.estimators import EssentialOnRaysEstimator
from core.pipeline.verdict import DOUBTFUL_NFA, log10_nfa
from core.robust.ransac import RansacOptions, ransac

#: fewest RANSAC inliers of a pair whose own motion is compared (as a pair the incremental structure verifies)
MIN_MOTION_INLIERS = 16
#: RANSAC draws per pair (adaptive: a pair with many inliers stops far earlier), as many as the incremental
#: structure's verification of a pair: the support decides, so a motion the RANSAC misses makes no false alarm
#: (rendered zoo at 480 px, circle inside and full-frame: the same verdicts as with 1000 draws, 3.5 x faster; the
#: 105 pairs of the 15 fisheye2 images took 57 of 511 s with 1000 under a load of 20)
MOTION_RANSAC_ITERATIONS = 300
#: random pairings of image 1's rays with image 2's per match in the chance of a random match lying within the
#: threshold; a pair whose inliers are not far more than chance (NFA of core.pipeline.verdict.log10_nfa at or
#: above DOUBTFUL_NFA) has no motion of its own
CHANCE_PERMUTATIONS = 5
#: Gauss-Newton iterations from the RANSAC's linear solution to the ML motion on its inliers
GAUSS_NEWTON_ITERATIONS = 5
#: the numerical step (rad) of the Jacobian
_STEP = 1e-6


@dataclass(frozen=True, eq=False)
class PairMotion:
    """Pair (i, j): R (3, 3), t (3,) unit of cam_j_from_cam_i measured on the pair alone; n_inliers of its
    n_matches within threshold_rad (the RANSAC threshold on the square root of eq. 11); rotation_std_deg,
    direction_std_deg: the standard deviations of its rotation and its translation direction (module
    docstring); rays_i, rays_j (M, 3): the unit rays of its matches under the cameras, for the support of other
    motions (:func:`support`)."""

    i: int
    j: int
    R: np.ndarray
    t: np.ndarray
    n_inliers: int
    rotation_std_deg: float
    direction_std_deg: float
    n_matches: int
    threshold_rad: float
    rays_i: np.ndarray
    rays_j: np.ndarray


@dataclass(frozen=True)
class MotionDisagreement:
    """A pair's own motion against the final poses: rotation_deg, direction_deg (the angles between the two
    rotations and the two translation directions), the pair's standard deviations (deg), its own inliers
    n_inliers and final_support: of its matches, those within its threshold under the final poses' motion."""

    i: int
    j: int
    rotation_deg: float
    direction_deg: float
    rotation_std_deg: float
    direction_std_deg: float
    n_inliers: int
    final_support: int


def support(motion: PairMotion, R: np.ndarray, t: np.ndarray) -> int:
    """How many of the pair's matches lie within its threshold under the motion (R (3, 3), t (3,)) of
    cam_j_from_cam_i: the square root of eq. (11) on its rays, as its RANSAC counted them."""
    E = skew(np.asarray(t, float)) @ np.asarray(R, float)
    if not np.linalg.norm(E) > 0:
        return 0
    err = np.sqrt(angular_error_unit_rays(E[None], motion.rays_i, motion.rays_j)[0])
    return int(np.sum(err <= motion.threshold_rad))


class TranslationUnderRotationEstimator:
    """The translation direction t of cam_j_from_cam_i under a fixed rotation R (3, 3), from unit rays1 / rays2
    (N, 3): the epipolar constraint q2ᵀ [t]x R q1 = 0 of eq. (10) is t · n = 0 with n = R q1 × q2, so two matches
    give t = n_a × n_b (a 2-point sample, where the 8-point one needs 8 inliers: at a quarter of inliers one good
    sample in 16 against one in 65000). Models are E = [t]x R (3, 3); the residual is the square root of eq. (11)
    in radians, as :class:`~core.robust.estimators.essential_on_rays.EssentialOnRaysEstimator`'s; refine: t the
    least-squares null direction of the inliers' n."""

    sample_size = 2

    def __init__(self, rays1: np.ndarray, rays2: np.ndarray, R: np.ndarray) -> None:
        self.rays1, self.rays2, self.R = rays1, rays2, np.asarray(R, float)
        normals = np.cross(rays1 @ self.R.T, rays2)
        self.normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)

    def _model(self, t: np.ndarray) -> np.ndarray | None:
        norm = float(np.linalg.norm(t))
        return None if not norm > 1e-12 else skew(t / norm) @ self.R

    def generate_models(self, sample_indices: np.ndarray) -> list[np.ndarray]:
        a, b = self.normals[np.asarray(sample_indices, int)]
        E = self._model(np.cross(a, b))
        return [] if E is None else [E]

    def generate_models_batch(self, samples: np.ndarray) -> list[list[np.ndarray]]:
        """:meth:`generate_models` of each of H samples (H, 2), the cross products at once: the RANSAC then
        scores them in one :meth:`residuals_batch` and takes them in the same order, so the same result."""
        samples = np.asarray(samples, int)
        t = np.cross(self.normals[samples[:, 0]], self.normals[samples[:, 1]])
        return [[] if E is None else [E] for E in map(self._model, t)]

    def residuals(self, model: np.ndarray) -> np.ndarray:
        """sqrt of eq. (11) (N,), radians."""
        return np.sqrt(angular_error_unit_rays(np.asarray(model)[None], self.rays1, self.rays2)[0])

    def residuals_batch(self, models: list[np.ndarray]) -> np.ndarray:
        """sqrt of eq. (11) (H, N) of H models at once."""
        return np.sqrt(angular_error_unit_rays(np.stack(models), self.rays1, self.rays2))

    def refine(self, model: np.ndarray, inlier_mask: np.ndarray) -> np.ndarray | None:
        n = self.normals[np.asarray(inlier_mask, bool)]
        if len(n) < self.sample_size:
            return None
        return self._model(np.linalg.eigh(n.T @ n)[1][:, 0])


def _residuals_px(R: np.ndarray, t: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, scales: np.ndarray
                  ) -> np.ndarray:
    return signed_epipolar_angles(skew(t) @ R, rays1, rays2) / scales


def _residuals_and_jacobian(R: np.ndarray, t: np.ndarray, q1: np.ndarray, q2: np.ndarray, s: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """The residuals (N,) px and their Jacobian (N, 5) in (ω, a, b) of the module docstring (forward differences of step
    _STEP)."""
    e0 = _residuals_px(R, t, q1, q2, s)
    basis = tangent_basis(t)
    J = np.empty((len(q1), 5))
    for k in range(3):
        w = np.zeros(3)
        w[k] = _STEP
        J[:, k] = (_residuals_px(so3_exp(w) @ R, t, q1, q2, s) - e0) / _STEP
    for k in range(2):
        moved = t + _STEP * basis[k]
        J[:, 3 + k] = (_residuals_px(R, moved / np.linalg.norm(moved), q1, q2, s) - e0) / _STEP
    return e0, J


def pair_motion(camera_i: Camera, camera_j: Camera, i: int, j: int, matches: np.ndarray, sigma_px: float,
                inlier_sigmas: float, seed: int = 0, rotation: np.ndarray | None = None) -> PairMotion | None:
    """The motion cam_j_from_cam_i of the matches (M, 4) [xi, yi, xj, yj] under the fixed cameras, with its
    standard deviations (module docstring); the RANSAC threshold is ``inlier_sigmas`` x ``sigma_px`` (px) at the
    median pixel-to-angle scale. With ``rotation`` (3, 3), a rotation of cam_j_from_cam_i to start from (the final
    poses'), the translation direction under it is found too (:class:`TranslationUnderRotationEstimator`) and the
    start with more inliers is refined: the rotation is a start, the Gauss-Newton refinement frees it. None when
    fewer than MIN_MOTION_INLIERS matches agree with one motion or the motion is undetermined (a singular normal
    matrix)."""
    m = np.asarray(matches, float).reshape(-1, 4)
    if len(m) < MIN_MOTION_INLIERS:
        return None
    rays1, rays2 = camera_i.pixels_to_rays(m[:, :2]), camera_j.pixels_to_rays(m[:, 2:])
    ok = np.all(np.isfinite(rays1), axis=1) & np.all(np.isfinite(rays2), axis=1)
    m, rays1, rays2 = m[ok], rays1[ok], rays2[ok]
    if len(m) < MIN_MOTION_INLIERS:
        return None
    scales = match_scales(camera_i, camera_j, m)
    threshold = float(inlier_sigmas) * float(sigma_px) * float(np.median(scales))
    options = RansacOptions(threshold=threshold, max_iterations=MOTION_RANSAC_ITERATIONS, seed=int(seed))
    found, sample_size = ransac(EssentialOnRaysEstimator(rays1, rays2), len(m), options), \
        EssentialOnRaysEstimator.sample_size
    if rotation is not None:
        under = ransac(TranslationUnderRotationEstimator(rays1, rays2, rotation), len(m), options)
        if under.found and (not found.found or under.n_inliers > found.n_inliers):
            found, sample_size = under, TranslationUnderRotationEstimator.sample_size
    if not found.found or found.n_inliers < MIN_MOTION_INLIERS:
        return None
    # the inliers against chance: image 1's rays paired at random with image 2's (an a-contrario count, as
    # core.pipeline.two_view.judges.chance_of does for the hierarchy's models)
    rng = np.random.default_rng(int(seed))
    shuffled = np.concatenate([rays2[rng.permutation(len(m))] for _ in range(CHANCE_PERMUTATIONS)])
    hits = np.sum(np.sqrt(angular_error_unit_rays(np.asarray(found.model)[None], np.tile(rays1, (CHANCE_PERMUTATIONS, 1)),
                                                  shuffled)[0]) <= threshold)
    chance = (float(hits) + 1.0) / (len(shuffled) + 1.0)
    if log10_nfa(len(m), int(found.n_inliers), chance, sample_size, MOTION_RANSAC_ITERATIONS) >= math.log10(DOUBTFUL_NFA):
        return None
    q1, q2, s = rays1[found.inlier_mask], rays2[found.inlier_mask], scales[found.inlier_mask]
    try:
        R, t, _ = pose_from_essential(found.model, q1, q2)
    except GeometryError:
        return None
    t = t / np.linalg.norm(t)
    for _ in range(GAUSS_NEWTON_ITERATIONS):     # the linear solution is not the ML one its covariance is of
        e0, J = _residuals_and_jacobian(R, t, q1, q2, s)
        normal = J.T @ J
        if not np.all(np.isfinite(normal)) or np.linalg.cond(normal) > 1e12:
            return None
        step = -np.linalg.solve(normal, J.T @ e0)
        R_new = so3_exp(step[:3]) @ R
        t_new = t + tangent_basis(t).T @ step[3:]
        t_new /= np.linalg.norm(t_new)
        if np.sum(_residuals_px(R_new, t_new, q1, q2, s) ** 2) > np.sum(e0 ** 2):
            break
        R, t = R_new, t_new
    e0, J = _residuals_and_jacobian(R, t, q1, q2, s)
    n = len(e0)
    sigma2 = float(np.sum(e0 ** 2)) / max(n - 5, 1)
    normal = J.T @ J
    if not np.all(np.isfinite(normal)) or np.linalg.cond(normal) > 1e12:
        return None
    inv = np.linalg.inv(normal)
    # the larger of the model's covariance and the robust (sandwich) one, whose "meat" is the inliers' own
    # squared residuals: a few inliers of large residual and leverage widen it where they move the motion
    sandwich = inv @ ((J * (e0 ** 2)[:, None]).T @ J) @ inv * (n / max(n - 5, 1))
    rotation_var = max(sigma2 * np.trace(inv[:3, :3]), np.trace(sandwich[:3, :3]))
    direction_var = max(sigma2 * np.trace(inv[3:, 3:]), np.trace(sandwich[3:, 3:]))
    return PairMotion(int(i), int(j), R, t, int(n), math.degrees(math.sqrt(max(rotation_var, 0.0))),
                      math.degrees(math.sqrt(max(direction_var, 0.0))), len(m), threshold, rays1, rays2)


def _pair_motion_task(arguments: tuple) -> PairMotion | None:
    """:func:`pair_motion` of one entry (camera_i, camera_j, i, j, matches, sigma_px, inlier_sigmas, seed,
    rotation) of the executor's table (a task of :func:`pair_motions`)."""
    return pair_motion(*arguments)


def pair_motions(cameras: Sequence[Camera], matches: Mapping[tuple[int, int], np.ndarray], sigma_px: float,
                 inlier_sigmas: float, seed: int = 0, executor: Executor | None = None,
                 reporter: Reporter = NULL_REPORTER, poses: Sequence[Rigid3] | None = None) -> list[PairMotion]:
    """:func:`pair_motion` of every pair {(i, j): matches (M, 4)} under the cameras of its images (one per
    image), those measured, in the order of the pairs; with ``poses`` (cam_from_world, one per image) each pair
    also starts from their relative rotation R_j R_iᵀ. One task per pair on ``executor`` (None: in this process;
    the result is the same on any executor, each task seeded alike)."""
    keys = list(matches)
    table = [(cameras[i], cameras[j], i, j, np.asarray(matches[(i, j)], float), float(sigma_px),
              float(inlier_sigmas), int(seed), None if poses is None else poses[j].R @ poses[i].R.T)
             for i, j in keys]
    found = (SerialExecutor() if executor is None else executor).map(
        _pair_motion_task, [(k,) for k in range(len(keys))], table, reporter, "pairs' own relative motions")
    return [motion for motion in found if motion is not None]


def motion_disagreements(poses: Sequence[Rigid3], motions: Sequence[PairMotion]) -> list[MotionDisagreement]:
    """Each pair's own motion against the relative motion of the poses (cam_from_world, one per image): the
    rotation angle between R_j R_iᵀ and the pair's R, the angle between the direction of t_j − R_j R_iᵀ t_i and
    the pair's t (deg). A pair whose poses coincide in position (no direction) gets direction 0."""
    out = []
    for mo in motions:
        rel = relative_pose(poses[mo.i], poses[mo.j])
        R_ij, t_ij = rel.R, rel.t
        norm = float(np.linalg.norm(t_ij))
        direction = 0.0 if norm == 0.0 else math.degrees(math.acos(float(np.clip(t_ij @ mo.t / norm, -1.0, 1.0))))
        out.append(MotionDisagreement(mo.i, mo.j, float(np.degrees(angle_between_rotations(R_ij, mo.R))), direction,
                                      mo.rotation_std_deg, mo.direction_std_deg, mo.n_inliers,
                                      support(mo, R_ij, t_ij)))
    return out


#: the candidate groups of :func:`realigned_group` tried, those with the most disagreement first
#: (:meth:`core.pipeline.verdict.PoseSplits.ranked`), and of them the REALIGN_TURN_GROUPS first also turned
#: (:func:`_turn_starts`); with 8 and 3 the fisheye190 set (22 pairs measured, 12 disagreeing, nothing moved) took
#: 64.5 CPU s instead of 23.8, and the zoo's circle inside moved the same group either way (its check 5.0 -> 1.5 s)
REALIGN_GROUPS = 3
REALIGN_TURN_GROUPS = 1


@dataclass(frozen=True, eq=False)
class GroupRealignment:
    """The poses (cam_from_world, one per image) with the images ``group`` moved rigidly, started from pair
    ``via``'s own motion (None: from a turn of the group, :func:`_turn_starts`), and the pooled support of the pairs across the group (``pairs``, each its matches within its own
    threshold, :func:`support`): ``support`` under the moved poses, ``final_support`` under the final ones."""

    group: tuple[int, ...]
    via: tuple[int, int] | None
    poses: tuple[Rigid3, ...]
    pairs: tuple[tuple[int, int], ...]
    support: int
    final_support: int


def _pose_support(poses: Sequence[Rigid3], motion: PairMotion) -> int:
    """:func:`support` of the relative motion of ``poses`` (cam_from_world) for the pair of ``motion``."""
    pi, pj = poses[motion.i], poses[motion.j]
    R = pj.R @ pi.R.T
    return support(motion, R, pj.t - R @ pi.t)


def moved_group(poses: Sequence[Rigid3], group: Sequence[int], motion: PairMotion) -> tuple[Rigid3, ...]:
    """``poses`` (cam_from_world) with the images ``group`` moved by one rigid motion of the world, D, so that the
    pair's own motion (``motion``, cam_j_from_cam_i with one image in the group) holds between them: P_g' = P_g D
    for g in the group, where the image k in it gets P_k' = (R, s t) P_o of the other one o (or its inverse), s the
    final distance of their centres (the pair gives the direction only)."""
    inside = set(int(g) for g in group)
    if (motion.i in inside) == (motion.j in inside):
        raise ValueError(f"pair ({motion.i}, {motion.j}) does not cross the group {sorted(inside)}")
    scale = float(np.linalg.norm(poses[motion.j].center - poses[motion.i].center))
    step = Rigid3(motion.R, scale * np.asarray(motion.t, float))          # cam_j_from_cam_i
    if motion.j in inside:
        k, target = motion.j, step @ poses[motion.i]
    else:
        k, target = motion.i, step.inverse() @ poses[motion.j]
    D = poses[k].inverse() @ target
    return tuple(p @ D if v in inside else p for v, p in enumerate(poses))


#: the turns of a group about a mean centre tried as starts besides the disagreeing pairs' own motions: every
#: rotation vector on a grid of GROUP_TURN_STEP_DEG within GROUP_TURN_DEG, the GROUP_TURN_STARTS of the most pooled
#: support refined (a pair's own motion measured from a wrong final rotation can stay in its basin: the synthetic
#: room of tests/core/pipeline/multi_view/test_pose_consistency.py with 70 % wrong matches, a group turned 10 deg,
#: the pairs across 9.6-10 deg off the truth)
GROUP_TURN_DEG = 15.0
GROUP_TURN_STEP_DEG = 5.0
GROUP_TURN_STARTS = 2
#: rounds of the group move's local optimisation (re-gather the pooled inliers, Gauss-Newton on them) and the
#: Gauss-Newton steps of each (:func:`refine_group_move`)
GROUP_LO_ROUNDS = 10
GROUP_GN_STEPS = 5


def _normalised_residuals(poses: Sequence[Rigid3], across: Sequence[PairMotion]) -> list[np.ndarray]:
    """Per pair the signed angular epipolar errors (:func:`core.optim.camera_pose.signed_epipolar_angles`) of its
    matches under the relative motion of ``poses``, in units of the pair's own threshold."""
    out = []
    for m in across:
        rel = relative_pose(poses[m.i], poses[m.j])
        R, t = rel.R, rel.t
        norm = float(np.linalg.norm(t))
        out.append(np.full(len(m.rays_i), np.inf) if not norm > 0 else
                   signed_epipolar_angles(skew(t / norm) @ R, m.rays_i, m.rays_j) / m.threshold_rad)
    return out


def refine_group_move(poses: Sequence[Rigid3], group: Sequence[int], across: Sequence[PairMotion],
                      start: Rigid3) -> tuple[Rigid3, int]:
    """The rigid move D of the images ``group`` (P_g' = P_g D, :func:`moved_group`) that keeps the most matches of the
    pairs ``across`` within their thresholds, from ``start``: local optimisation (LO-RANSAC's, Chum, Matas & Kittler
    2003, over the pooled matches) of GROUP_LO_ROUNDS rounds, each gathering the pooled inliers under D and taking
    up to GROUP_GN_STEPS Gauss-Newton steps on their normalised errors (:func:`_normalised_residuals`) in D's six
    parameters, D = (exp([ω]x) R_D, t_D + δ); a round that does not lower the pooled MSAC cost (Torr & Zisserman
    2000: Σ min(e², 1) of the normalised errors, the truncated quadratic of the pairs' likelihoods) ends it.
    Returns (D, its pooled support: the sum of :func:`support`)."""
    inside = set(int(g) for g in group)

    def moved(D: Rigid3) -> tuple[Rigid3, ...]:
        return tuple(p @ D if v in inside else p for v, p in enumerate(poses))

    def at(D: Rigid3, x: np.ndarray) -> Rigid3:
        return Rigid3(so3_exp(x[:3]) @ D.R, D.t + x[3:])

    def cost(D: Rigid3) -> float:
        return float(sum(np.sum(np.minimum(r * r, 1.0)) for r in _normalised_residuals(moved(D), across)))

    D = start
    best = cost(D)
    for _ in range(GROUP_LO_ROUNDS):
        masks = [np.abs(r) <= 1.0 for r in _normalised_residuals(moved(D), across)]
        if sum(int(k.sum()) for k in masks) < 6:
            break

        def errors(x: np.ndarray) -> np.ndarray:
            return np.concatenate([r[k] for r, k in zip(_normalised_residuals(moved(at(D, x)), across), masks)])

        x = np.zeros(6)
        for _ in range(GROUP_GN_STEPS):
            e0 = errors(x)
            J = np.empty((len(e0), 6))
            for k in range(6):
                dx = np.zeros(6)
                dx[k] = _STEP
                J[:, k] = (errors(x + dx) - e0) / _STEP
            if not np.all(np.isfinite(J)):
                break
            step = -np.linalg.lstsq(J, e0, rcond=None)[0]
            if not np.sum(errors(x + step) ** 2) < np.sum(e0 ** 2):
                break
            x = x + step
        candidate = at(D, x)
        c = cost(candidate)
        if not c < best * (1.0 - 1e-6):
            break
        D, best = candidate, c
    return D, int(sum(_pose_support(moved(D), m) for m in across))


def realigned_group(poses: Sequence[Rigid3], motions: Sequence[PairMotion]) -> GroupRealignment | None:
    """The rigid move of a group of images that the pairs across it support better than the final poses, or None.

    A chain can hang a group of images on one pair whose matches fit a wrong motion as well as the true one (the
    rendered zoo's circle inside at 480 px: images 2, 5, 7 turned 10-13 deg on pair (1, 7), whose matches keep 99
    under the wrong motion and 97 under the truth). Each pair alone then tells little, but together the pairs across
    the group do: of the candidate groups (:func:`core.pipeline.verdict.pose_splits`, at least POSE_MIN_DISAGREEING
    disagreeing pairs across, the REALIGN_GROUPS with the most disagreement), each disagreeing pair across proposes
    the move of the group that makes its own motion hold (:func:`moved_group`), and for the REALIGN_TURN_GROUPS
    first groups so do its best turns (:func:`_turn_starts`), each refined on the pooled matches of
    every pair measured across the group (:func:`refine_group_move`) and scored by their pooled support, the sum of
    :func:`support`. The best proposal is returned when its pooled support exceeds the final poses' by
    1 / POSE_SUPPORT_FRACTION (as one pair's own motion must to disagree with them,
    :func:`core.pipeline.verdict.pair_against_poses`). The same case: final poses 206 of the five pairs across,
    the truth 291, the move proposed by pair (3, 7) and refined 274, its relative rotations 1.8 / 3.6 deg (median /
    max) from the truth where the final ones were 10.3 / 13.3."""
    from core.pipeline.verdict import POSE_SUPPORT_FRACTION, pose_splits

    motions = list(motions)
    splits = pose_splits(motion_disagreements(poses, motions), len(poses))
    candidates = []
    for k in splits.ranked()[:REALIGN_GROUPS]:
        group = splits.group(int(k))
        inside = set(group)
        across = [m for m in motions if (m.i in inside) != (m.j in inside)]
        starts = []
        for m, kind in zip(motions, splits.kinds):
            if kind == "disagrees" and (m.i in inside) != (m.j in inside):
                k_moved = m.j if m.j in inside else m.i
                starts.append(((m.i, m.j), poses[k_moved].inverse() @ moved_group(poses, group, m)[k_moved]))
        candidates.append((group, across, sum(_pose_support(poses, m) for m in across), starts))

    def best_of(tries) -> GroupRealignment | None:
        best = None
        for group, across, final, starts in tries:
            inside = set(group)
            for via, start in starts:
                D, pooled = refine_group_move(poses, group, across, start)
                if pooled * POSE_SUPPORT_FRACTION > final and (
                        best is None or pooled - final > best.support - best.final_support):
                    best = GroupRealignment(group, via, tuple(p @ D if v in inside else p for v, p in enumerate(poses)),
                                            tuple((a.i, a.j) for a in across), int(pooled), int(final))
        return best

    return best_of([(group, across, final, starts + (_turn_starts(poses, group, across) if k < REALIGN_TURN_GROUPS
                                                     else []))
                    for k, (group, across, final, starts) in enumerate(candidates)])


def _turn_starts(poses: Sequence[Rigid3], group: Sequence[int], across: Sequence[PairMotion]
                 ) -> list[tuple[None, Rigid3]]:
    """The GROUP_TURN_STARTS moves D of the group (:func:`moved_group`'s P_g' = P_g D) of the most pooled support
    among its turns Q = exp([w]x) about the mean centre c of either side (its own, or the other images': a group
    hung on one pair turns about that pair's image on the other side), D(X) = Qᵀ (X − c) + c (the centres turn to
    c + Q (C_g − c)): w on the grid of GROUP_TURN_STEP_DEG within GROUP_TURN_DEG, then about each of the best on a
    grid a quarter as fine within half a step."""
    inside = set(int(g) for g in group)

    def scored(rotation_vectors: np.ndarray, c: np.ndarray) -> list[tuple[int, np.ndarray]]:
        out = []
        for w in rotation_vectors:
            Q = so3_exp(w)
            D = Rigid3(Q.T, c - Q.T @ c)
            out.append((sum(_pose_support(tuple(p @ D if v in inside else p for v, p in enumerate(poses)), m)
                            for m in across), w))
        return sorted(out, key=lambda item: -item[0])

    def grid(half_deg: float, step_deg: float) -> np.ndarray:
        k = np.arange(-half_deg, half_deg + 1e-9, step_deg)
        w = np.radians(np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3))
        return w[np.linalg.norm(w, axis=1) <= math.radians(half_deg) + 1e-9]

    coarse = grid(GROUP_TURN_DEG, GROUP_TURN_STEP_DEG)
    fine = grid(GROUP_TURN_STEP_DEG / 2.0, GROUP_TURN_STEP_DEG / 4.0)
    starts = []
    for c in (np.mean([p.center for v, p in enumerate(poses) if v in inside], axis=0),
              np.mean([p.center for v, p in enumerate(poses) if v not in inside], axis=0)):
        for _, w in scored(coarse[np.linalg.norm(coarse, axis=1) > 0], c)[:GROUP_TURN_STARTS]:
            Q = so3_exp(scored(w + fine, c)[0][1])
            starts.append((None, Rigid3(Q.T, c - Q.T @ c)))
    return starts


__all__ = ["CHANCE_PERMUTATIONS", "MIN_MOTION_INLIERS", "support", "MOTION_RANSAC_ITERATIONS", "MotionDisagreement", "PairMotion",
           "TranslationUnderRotationEstimator", "motion_disagreements", "pair_motion", "pair_motions",
           "GROUP_GN_STEPS", "GROUP_LO_ROUNDS", "GroupRealignment", "REALIGN_GROUPS", "REALIGN_TURN_GROUPS", "moved_group",
           "realigned_group", "refine_group_move"]

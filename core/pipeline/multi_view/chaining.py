"""Chaining pairwise relative poses into one trajectory (Mičušík–Pajdla §4.1.3 / §4.2.3, Figs. 9 and 11).

* :func:`pose_with_camera` -- a pair's relative pose recomputed with a given (averaged) camera: the linear
  8-point algorithm on the rays of the pair's inliers (:func:`core.geometry.essential.essential_8point`),
  the decomposition with the most points in front, then the pose-only refinement of the angular epipolar
  error (:func:`core.optim.camera_pose.refine_camera_and_pose` with the model fixed) and a re-classification.
* :func:`relative_scale` -- the scale of pair (b, c) relative to pair (a, b) from tracks seen in a, b and c:
  each pair triangulates the track with a unit baseline (angular-optimal, eq. 11), and the depth along the
  ray in the shared image b is d_ab |t_ab| = d_bc |t_bc|, so |t_bc| / |t_ab| = median(d_ab / d_bc)
  (the median of the log-ratios, robust to the few wrong tracks).
* :func:`chain_poses` -- cam_{k+1}_from_world = (R_k, s_k t_k) ∘ cam_k_from_world, world = the first camera.
* :func:`centres_from_directions` -- the camera centres from pairs' translation directions under known rotations
  (translation averaging): each pair (i, j) asks c_j − c_i ∥ u_ij, least squares with Cauchy reweighting.
* :func:`end_point_gap` -- for a closed sequence unrolled as views 0..n with view n = image 0 again: the
  distance between the chained centres of views n and 0, also relative to the path length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from core.cameras.base import Camera
from core.errors import EstimationError
from core.geometry.errors import GeometryError
from core.geometry.essential import angular_error, essential_8point, pose_from_essential
from core.geometry.rotations import rotation_angle, skew
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_optimal
from core.optim.camera_pose import refine_camera_and_pose
from core.pipeline.two_view.steps import CHI2_MEDIAN
from core.cameras.angle_scale import CHI2_2DOF_99, match_scales
from core.robust.estimators import EssentialOnRaysEstimator
from core.robust.ransac import RansacOptions, ransac


class ChainingError(EstimationError):
    """A relative pose or scale that cannot be estimated (the message names the pair or the views)."""


@dataclass(frozen=True, eq=False)
class PairPose:
    """cam2_from_cam1 R (3, 3), t (3,) unit; inlier_mask (N,) over the pair's matches; threshold_px;
    rms_px: RMS epipolar residual (px equivalents) of the inliers."""

    R: np.ndarray
    t: np.ndarray
    inlier_mask: np.ndarray
    threshold_px: float
    rms_px: float


def _pixel_residuals(R, t, rays1, rays2, scales) -> np.ndarray:
    return np.sqrt(angular_error(skew(t) @ R, rays1, rays2)) / scales


def pose_with_camera(camera1: Camera, camera2: Camera, matches: np.ndarray, inlier_mask: np.ndarray,
                     sigma_px: float, inlier_sigmas: float = CHI2_2DOF_99, max_nfev: int = 60,
                     start: tuple[np.ndarray, np.ndarray] | None = None, max_samples: int = 200,
                     seed: int = 0) -> PairPose:
    """The relative pose of matches (N, 4) with the cameras fixed, from the inliers (N,) bool (module doc).

    A short RANSAC over the given inliers (8-point on rays, :mod:`core.robust`) first removes any wrong
    "inlier" that would bias the linear solution; ``start`` (R, t), e.g. the pair's own
    estimate, is refined as a second candidate and the one with the lower robust cost is kept.
    """
    m = np.asarray(matches, float)
    mask0 = np.asarray(inlier_mask, bool)
    if mask0.sum() < 8:
        raise ChainingError(f"only {int(mask0.sum())} inliers: the 8-point algorithm needs 8")
    rays1 = camera1.pixels_to_rays(m[:, :2])
    rays2 = camera2.pixels_to_rays(m[:, 2:])
    scales = match_scales(camera1, camera2, m)
    idx = np.flatnonzero(mask0)
    threshold = inlier_sigmas * sigma_px * float(np.median(scales[idx]))
    found = ransac(EssentialOnRaysEstimator(rays1[idx], rays2[idx]), len(idx),
                   RansacOptions(threshold=threshold, max_iterations=max_samples, seed=seed))
    mask = mask0.copy()
    if found.found and found.n_inliers >= 8:
        mask[idx[~found.inlier_mask]] = False
    try:
        E = essential_8point(rays1[mask], rays2[mask])
        R, t, _ = pose_from_essential(E, rays1[mask], rays2[mask])
    except GeometryError as exc:
        raise ChainingError(f"no essential matrix from the inliers: {exc}") from None
    u1 = camera1.view_field.to_precalibrated(m[:, :2])
    u2 = camera2.view_field.to_precalibrated(m[:, 2:])
    candidates = [(R, t)] + ([] if start is None else [(np.asarray(start[0], float), np.asarray(start[1], float))])
    best = None
    for R0, t0 in candidates:
        ref = refine_camera_and_pose(camera1.model, camera1.params, R0, t0, u1[mask], u2[mask], scales[mask],
                                     camera1.r_max, f_scale_px=sigma_px, max_nfev=max_nfev,
                                     free=np.zeros(len(camera1.params), bool), theta_range=(0.0, math.pi))
        if best is None or ref.cost < best.cost:
            best = ref
    try:  # the refinement cannot tell t from -t: cheirality on the rays decides
        R, t, _ = pose_from_essential(skew(best.t) @ best.R, rays1[mask], rays2[mask])
    except GeometryError as exc:
        raise ChainingError(f"no relative pose from the refined essential matrix: {exc}") from None
    px = _pixel_residuals(R, t, rays1, rays2, scales)
    sigma_eff = max(sigma_px, float(np.median(px[mask])) / CHI2_MEDIAN)
    thr = inlier_sigmas * sigma_eff
    new_mask = px <= thr
    rms = float(np.sqrt(np.mean(px[new_mask] ** 2))) if new_mask.any() else math.inf
    return PairPose(np.asarray(R), np.asarray(t) / np.linalg.norm(t), new_mask, float(thr), rms)


@dataclass(frozen=True)
class Scale:
    """ratio |t_bc| / |t_ab|; n_tracks used; spread: robust std of the log-ratios."""

    ratio: float
    n_tracks: int
    spread: float


def relative_scale(rays_a: np.ndarray, rays_b_ab: np.ndarray, rays_b_bc: np.ndarray, rays_c: np.ndarray,
                   pose_ab: Rigid3, pose_bc: Rigid3, min_parallax_deg: float = 0.2,
                   min_tracks: int = 5) -> Scale:
    """|t_bc| / |t_ab| from K tracks seen in views a, b, c: rays (K, 3) of a, of b (through pair ab's and
    pair bc's camera), of c; pose_ab = cam_b_from_cam_a, pose_bc = cam_c_from_cam_b (unit translations)."""
    if len(rays_a) < min_tracks:
        raise ChainingError(f"{len(rays_a)} tracks are seen in all three views (need {min_tracks})")
    ab = triangulate_optimal(rays_a, rays_b_ab, pose_ab, min_parallax_deg)
    bc = triangulate_optimal(rays_b_bc, rays_c, pose_bc, min_parallax_deg)
    ok = ab.valid_mask & bc.valid_mask & (ab.depths2 > 0) & (bc.depths1 > 0)
    if ok.sum() < min_tracks:
        raise ChainingError(f"only {int(ok.sum())} of {len(rays_a)} three-view tracks triangulate in front "
                            f"with parallax (need {min_tracks})")
    log_ratio = np.log(ab.depths2[ok] / bc.depths1[ok])
    med = float(np.median(log_ratio))
    spread = 1.4826 * float(np.median(np.abs(log_ratio - med)))
    return Scale(float(math.exp(med)), int(ok.sum()), spread)


def chain_poses(relative: Sequence[Rigid3], ratios: Sequence[float]) -> list[Rigid3]:
    """cam_from_world of views 0..K from K relative poses cam_{k+1}_from_cam_k with unit t and K - 1 scale
    ratios |t_{k+1}| / |t_k| (the first baseline has length 1)."""
    if len(ratios) != max(len(relative) - 1, 0):
        raise ChainingError(f"{len(relative)} relative poses need {len(relative) - 1} scale ratios, "
                            f"got {len(ratios)}")
    poses = [Rigid3.identity()]
    s = 1.0
    for k, rel in enumerate(relative):
        if k > 0:
            s *= float(ratios[k - 1])
        poses.append(Rigid3(rel.R, s * np.asarray(rel.t)) @ poses[-1])
    return poses


#: the Cauchy scale (deg) of the reweighting of :func:`centres_from_directions`: a pair whose direction lies this far
#: from the centres' counts half; its rounds
DIRECTION_CAUCHY_DEG = 5.0
DIRECTION_ROUNDS = 10


def centres_from_directions(n_views: int, directions: Sequence[tuple[int, int, np.ndarray]],
                            weights: Sequence[float]) -> np.ndarray:
    """Centres (n_views, 3) in the world frame from the directions u_ij (3,) (world frame, any length) of
    c_j − c_i of pairs (i, j), with ``weights`` (e.g. their inliers): minimise Σ w |(I − û ûᵀ)(c_j − c_i)|² with
    c_0 = 0 and Σ |c|² = 1 (the smallest right singular vector), the sign that puts most pairs along +u, then
    DIRECTION_ROUNDS rounds of weights w / (1 + (angle / DIRECTION_CAUCHY_DEG)²) by each pair's angle to the
    centres (a wrong pair's direction counts little). The scale is arbitrary (the caller fixes it). Raises
    ChainingError when the pairs do not link every view or leave the centres undetermined (a null space of more
    than one dimension, e.g. views joined through one view only along one line)."""
    n = int(n_views)
    items = [(int(i), int(j), np.asarray(u, float) / np.linalg.norm(u)) for i, j, u in directions]
    base = np.asarray(weights, float)
    if len(base) != len(items) or n < 2:
        raise ChainingError(f"{len(items)} directions need as many weights and 2 or more views, got "
                            f"{len(base)} weights, {n} views")
    links = coo_matrix((np.ones(len(items)), ([i for i, _, _ in items], [j for _, j, _ in items])), shape=(n, n))
    if connected_components(links, directed=False)[0] > 1:
        raise ChainingError(f"the {len(items)} pairs' directions do not link all {n} views")
    w = base.copy()
    for _ in range(DIRECTION_ROUNDS):
        A = np.zeros((3 * len(items), 3 * n))
        for k, (i, j, u) in enumerate(items):
            P = math.sqrt(max(w[k], 0.0)) * (np.eye(3) - np.outer(u, u))
            A[3 * k:3 * k + 3, 3 * j:3 * j + 3] = P
            A[3 * k:3 * k + 3, 3 * i:3 * i + 3] = -P
        _, sv, Vt = np.linalg.svd(A[:, 3:])
        if len(sv) < 3 * (n - 1) or not sv[-2] > 1e-6 * sv[0]:
            raise ChainingError(f"the {len(items)} pairs' directions leave the {n} centres undetermined")
        c = np.vstack([np.zeros(3), Vt[-1].reshape(n - 1, 3)])
        along = np.array([u @ (c[j] - c[i]) for i, j, u in items])
        if np.sum(base * np.sign(along)) < 0:
            c, along = -c, -along
        length = np.array([np.linalg.norm(c[j] - c[i]) for i, j, _ in items])
        angle = np.degrees(np.arccos(np.clip(along / np.maximum(length, 1e-300), -1.0, 1.0)))
        w = base / (1.0 + (angle / DIRECTION_CAUCHY_DEG) ** 2)
    return c


@dataclass(frozen=True)
class Gap:
    """distance between the end and start centres (units of the first baseline); relative: distance over
    the path length (sum of the steps); rotation_deg: angle of R_end R_startᵀ; path_length."""

    distance: float
    relative: float
    rotation_deg: float
    path_length: float


def end_point_gap(poses: Sequence[Rigid3]) -> Gap:
    """Gap between the last and the first of the poses (cam_from_world) of an unrolled closed sequence."""
    C = np.array([p.center for p in poses])
    path = float(np.linalg.norm(np.diff(C, axis=0), axis=1).sum())
    dist = float(np.linalg.norm(C[-1] - C[0]))
    rot = float(np.degrees(rotation_angle(poses[-1].R @ poses[0].R.T)))
    return Gap(dist, dist / path if path > 0 else math.inf, rot, path)

"""How well the final adjustment of a many-view reconstruction determines its lens and its chain's scales.

The final adjustment's covariance σ̂² (JᵀJ)⁻¹ takes the keypoints' errors as independent; they are not: the
errors of one image's keypoints share its blur, its compression and its share of the wrong matches that fit,
so with few images the lens moves with them more than the covariance says (the four fisheye2 images in name
order 13, 14, 15, 6 at seed 0: θ(r) 3.4° off OCamCalib, 0.33° of covariance at 0.85 r_max, 0.77° of the images'
sandwich; docs/autocal_synthetic.md, session 14). The image is then the cluster: the images' cluster-robust
(sandwich) covariance :func:`core.optim.cluster_covariance.frames_covariance` (Liang & Zeger 1986, eq. 2, with the points
eliminated by the Schur complement), of the lens parameters propagated to θ(r) (eq. 1 of Mičušík & Pajdla 2006,
θ = θ(r; q) of the precalibrated radius r, :func:`theta_deviation`), of the poses to the ratio of two baselines
(:func:`baseline_ratio_std`). The larger of the covariance's and the sandwich's is what counts.

Two views (:func:`two_view_theta_deviation`): the same covariance of the two-view refinement at its solution (the
two images as poses 0 and 1, the points theirs); two images are too few clusters for the images' sandwich (at the
optimum their two scores cancel: a rank-one meat), so the clusters are parts of image 1 instead
(:func:`core.pipeline.two_view.influence.spatial_blocks`, sectors and rings about the centre): nearby matches share
their texture and the local distortion of their patches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from core.errors import EstimationError

if TYPE_CHECKING:
    from core.pipeline.multi_view.sequence import SequenceResult


#: the inverse of a singular reduced system is no covariance: its correlation matrix has an eigenvalue below
#: -SINGULAR_TOLERANCE (a chain of two-view tracks whose scale is free: -4.6; regular systems: >= 0 within 1e-15)
SINGULAR_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ThetaDeviation:
    """θ(r)'s standard deviations at the precalibrated radii ``r_px`` (R,): ``covariance_deg`` (R,) of the
    adjustment's covariance (the residuals independent), ``images_deg`` (R,) of the images' sandwich (errors
    shared within an image), ``std_deg`` (R,) the larger of the two; ``n_images`` the clusters, ``sigma_px`` σ̂;
    ``clusters``: what the sandwich's clusters are (default the images; two views: parts of image 1)."""

    r_px: np.ndarray
    covariance_deg: np.ndarray
    images_deg: np.ndarray
    n_images: int
    sigma_px: float
    clusters: str = "images"

    @property
    def std_deg(self) -> np.ndarray:
        return np.maximum(self.covariance_deg, self.images_deg)

    @property
    def source(self) -> str:
        """How the deviation was found, for a verdict's reason."""
        return (f" (the larger of the final adjustment's covariance and the sandwich of its {self.n_images} "
                f"{self.clusters})")


def _theta_gradient(camera, r_px: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """dθ(r)/dq (R, len(indices)) rad per unit of the lens parameters ``indices`` of ``camera.params``, by central
    differences (steps of 1e-6 of each parameter's size)."""
    q = np.asarray(camera.params, float)
    grad = np.empty((len(r_px), len(indices)))
    for col, k in enumerate(indices):
        h = 1e-6 * max(abs(q[k]), 1e-3)
        up, down = q.copy(), q.copy()
        up[k] += h
        down[k] -= h
        grad[:, col] = (camera.model.theta(r_px, up) - camera.model.theta(r_px, down)) / (2.0 * h)
    return grad


@dataclass(frozen=True, eq=False)
class FinalCovariances:
    """The final adjustment of a result re-linearised at its solution: ``covariance`` σ̂² S⁻¹ and ``images`` the
    images' sandwich (n_c, n_c) over the free parameters of every block but the points (poses [ω, δt] of
    :func:`core.optim.bundle.pose_plus`, then the lens), ``blocks`` and their free ``layout``
    (:func:`core.optim.blocks.free_layout`), the ``camera`` of image 0, ``n_images`` the clusters and σ̂ px."""

    covariance: np.ndarray
    images: np.ndarray
    blocks: list
    layout: tuple
    camera: object
    n_images: int
    sigma_px: float

    def _indices(self, block: int, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(which of ``local`` (coordinates of block ``block``) are free, their indices in the kept vector)."""
        free, offsets = self.layout
        at = offsets[block] + np.cumsum(free[block]) - 1
        ok = free[block][local]
        return ok, at[local][ok]

    def std_of(self, gradient: np.ndarray, block: int, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Standard deviations (covariance's, images') (R,) of R functions with ``gradient`` (R, len(local)) over
        the local coordinates ``local`` of block ``block`` (frozen ones contribute nothing)."""
        ok, idx = self._indices(block, np.asarray(local))
        g = np.asarray(gradient, float)[:, ok]

        def std(cov: np.ndarray) -> np.ndarray:
            return np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", g, cov[np.ix_(idx, idx)], g), 0.0))

        return std(self.covariance), std(self.images)


def final_covariances(result: "SequenceResult", clusters: np.ndarray | None = None) -> FinalCovariances:
    """:class:`FinalCovariances` of the final adjustment of ``result``: its cameras, poses, points and inlier
    observations re-linearised at the solution (pixel residuals, the gauge of
    :func:`core.optim.bundle.gauge_frozen_poses`, the lens parameters ``result.lens_frozen`` held as the
    adjustment held them). The view-field centre is held too: θ(r) is a function of the radius alone, and a
    refined centre's own deviation is judged apart (sequence_project's CENTRE_UNDETERMINED_DEG). ``clusters``
    (M,) int: the sandwich's cluster of each of the M rows of ``result.tracks.obs`` (default: its image). Raises
    EstimationError when the observations cannot determine the parameters (a singular system)."""
    from core.optim.blocks import ParameterBlock, free_layout
    from core.optim.bundle import (BundleEvaluator, BundleOptions, BundleProblem, gauge_frozen_poses,
                                   intrinsics_frozen_mask, pose_plus)
    from core.optim.cluster_covariance import frames_covariance
    from core.optim.schur import NormalEquations

    inlier = np.asarray(result.observation_inlier, bool)
    obs = result.tracks.obs[inlier]
    cluster = (obs[:, 1] if clusters is None else np.asarray(clusters)[inlier]).astype(np.int64)
    point_of_track = np.full(int(result.tracks.obs[:, 0].max()) + 1, -1, np.int64)
    point_of_track[np.asarray(result.point_track_ids, np.int64)] = np.arange(len(result.point_track_ids))
    p = point_of_track[obs[:, 0].astype(np.int64)]
    obs, cluster, p = obs[p >= 0], cluster[p >= 0], p[p >= 0]
    seen = np.bincount(p, minlength=len(result.points3d))
    keep = seen[p] >= 2
    used = np.flatnonzero(seen >= 2)
    renumber = np.full(len(result.points3d), -1, np.int64)
    renumber[used] = np.arange(len(used))
    ba_obs = np.column_stack([obs[keep, 1], renumber[p[keep]], obs[keep, 2:4]])
    cameras = list(result.cameras)
    same = all(c.view_field == cameras[0].view_field for c in cameras)
    problem = (BundleProblem(cameras[0], list(result.poses), result.points3d[used], ba_obs) if same else
               BundleProblem(cameras, list(result.poses), result.points3d[used], ba_obs, share_model=True))
    evaluator = BundleEvaluator(problem, "pixel", None)
    values = evaluator.initial_values()
    blocks = [ParameterBlock("poses", values["poses"], local_size=6, plus=pose_plus,
                             frozen=gauge_frozen_poses(problem, BundleOptions()))]
    for name, k, idx in evaluator.intrinsic_layout():
        frozen = intrinsics_frozen_mask(problem.cameras[max(k, 0)], ("centre",), tuple(result.lens_frozen))[idx]
        blocks.append(ParameterBlock(name, values[name], frozen=frozen[None, :]))
    blocks.append(ParameterBlock("points", values["points"]))
    r, jac = evaluator(values)
    if not np.all(np.isfinite(r)):
        raise EstimationError("the final adjustment's covariance: an inlier observation projects outside the lens's "
                              "domain")
    system = NormalEquations(blocks, "points")(jac, r)[0]
    try:
        inverse = system.kept_covariance()
    except np.linalg.LinAlgError:
        raise EstimationError("the final adjustment's system is singular (the views do not determine its "
                              "parameters)") from None
    scale = np.sqrt(np.abs(np.diag(inverse)))
    if not (np.all(np.isfinite(inverse)) and np.all(scale > 0)
            and np.linalg.eigvalsh(inverse / np.outer(scale, scale))[0] > -SINGULAR_TOLERANCE):
        raise EstimationError("the final adjustment's system is singular (the views do not determine its "
                              "parameters: its inverse is no covariance)")
    layout = free_layout(blocks)
    sigma = float(np.sqrt(np.sum(r ** 2) / max(r.size - int(layout[1][-1]), 1)))
    images = frames_covariance(blocks, jac, r, np.ones(r.size, bool), np.repeat(cluster[keep], 2), inverse)
    return FinalCovariances(sigma ** 2 * inverse, images, blocks, layout, problem.cameras[0],
                            int(len(np.unique(cluster[keep]))), sigma)


def theta_deviation(covariances: FinalCovariances, r_px: np.ndarray, clusters: str = "images") -> ThetaDeviation:
    """θ(r)'s standard deviations (:class:`ThetaDeviation`) at the precalibrated radii ``r_px`` (R,) from the
    final adjustment's :class:`FinalCovariances` (the lens block follows the poses; ``clusters`` names the
    sandwich's clusters)."""
    r_px = np.asarray(r_px, float).ravel()
    camera = covariances.camera
    lens = np.arange(len(camera.params))
    cov, images = covariances.std_of(_theta_gradient(camera, r_px, lens), 1, lens)
    return ThetaDeviation(r_px, np.degrees(cov), np.degrees(images), covariances.n_images, covariances.sigma_px,
                          clusters)


def two_view_theta_deviation(camera, R: np.ndarray, t: np.ndarray, points: np.ndarray, matches1: np.ndarray,
                             matches2: np.ndarray, r_px: np.ndarray, camera2=None) -> ThetaDeviation:
    """θ(r)'s standard deviations at the precalibrated radii ``r_px`` (R,) of a two-view refinement at its solution
    (``camera`` of image 1, ``camera2`` of image 2 (its view field; None: the same), R (3, 3), t (3,) of
    cam2_from_cam1, the points (K, 3) in camera 1 of the matches' pixels (K, 2) in image 1 and 2): the
    :func:`final_covariances` of the two images with the lens parameters that are exactly 0 held (those a lower
    rung of a model ladder holds: a fitted parameter is never exactly 0), the sandwich's clusters the parts of
    image 1 of :func:`core.pipeline.two_view.influence.spatial_blocks` (module docstring). Raises EstimationError
    when the matches do not determine the parameters."""
    from types import SimpleNamespace

    from core.geometry.transforms import Rigid3
    from core.pipeline.two_view.influence import spatial_blocks
    from core.scene.tracks import Tracks

    m1, m2 = np.asarray(matches1, float), np.asarray(matches2, float)
    K = len(m1)
    ids = np.arange(K, dtype=float)
    # each match's two observations in a row (the order of Tracks, by track)
    obs = np.stack([np.column_stack([ids, np.zeros(K), m1]), np.column_stack([ids, np.ones(K), m2])], 1).reshape(-1, 4)
    part = np.repeat(np.unique(spatial_blocks(camera, m1), return_inverse=True)[1], 2)
    result = SimpleNamespace(cameras=(camera, camera if camera2 is None else camera2),
                             poses=[Rigid3(np.eye(3), np.zeros(3)), Rigid3(np.asarray(R, float), np.asarray(t, float))],
                             points3d=np.asarray(points, float), point_track_ids=np.arange(K), tracks=Tracks(obs),
                             observation_inlier=np.ones(2 * K, bool),
                             lens_frozen=tuple(int(k) for k in np.flatnonzero(np.asarray(camera.params, float) == 0.0)))
    return theta_deviation(final_covariances(result, part), r_px, "parts of image 1")


def baseline_ratio_std(covariances: FinalCovariances, views: tuple[int, int, int]) -> float:
    """The standard deviation (the larger of the covariance's and the images') of ln(|C_a - C_b| / |C_b - C_c|),
    the ratio of the baselines of images (a, b, c) (C the camera centres -Rᵀt), from the final adjustment: what
    fixes a chain's three-view scale after the adjustment, directly or through the other images' points. By
    central differences over the six local pose coordinates of each of the three images."""
    poses = covariances.blocks[0]
    values = poses.values

    def log_ratio(v: np.ndarray) -> float:
        R = v[:, :9].reshape(-1, 3, 3)
        c = -np.einsum("nji,nj->ni", R, v[:, 9:])
        a, b, cc = views
        return float(np.log(np.linalg.norm(c[a] - c[b]) / np.linalg.norm(c[b] - c[cc])))

    local = np.concatenate([np.arange(6 * k, 6 * k + 6) for k in views])
    grad = np.zeros((1, len(local)))
    h = 1e-6 * max(float(np.abs(values[:, 9:]).max()), 1e-3)
    for col, coord in enumerate(local):
        delta = np.zeros((len(values), 6))
        delta[coord // 6, coord % 6] = h
        grad[0, col] = (log_ratio(poses.plus(values, delta)) - log_ratio(poses.plus(values, -delta))) / (2 * h)
    cov, images = covariances.std_of(grad, 0, local)
    return float(max(cov[0], images[0]))


__all__ = ["FinalCovariances", "ThetaDeviation", "baseline_ratio_std", "final_covariances", "theta_deviation",
           "two_view_theta_deviation"]

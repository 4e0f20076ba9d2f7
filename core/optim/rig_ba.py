"""Bundle adjustment of a camera rig: K lenses (sensors) fixed to one body, seen in F frames (exposures).

Observation o = (frame f, sensor k, point j, pixel p) has the reprojection residual of :mod:`core.optim.bundle`,

    r_o = π_k(R_k (R_f X_j + t_f) + t_k; q_k) - p,

with the rig's pose in frame f, rig_from_world (R_f, t_f), the sensor's fixed sensor_from_rig (R_k, t_k)
(X_sensor = R_k X_rig + t_k; sensor 0 is the rig's reference frame, R_0 = I, t_0 = 0) and the lens q_k of sensor
k (its model parameters and view-field centre, :attr:`core.cameras.base.Camera.full_params`). A point seen by
two sensors of one frame (a match between the lenses where their view fields overlap) is one point of both.
Lenses of one make (``RigBundleProblem.share_model``) share one theta(r) as a function of the fraction of their
view-field radius: one set of model parameters q, lens k's the same with its scale parameter (the model's "scale"
group, through which theta depends on r / q_scale) times s_k = r_max,k / r_max,0, so that theta_k(r) =
theta_0(r / s_k): the same angle at the same fraction of each view field's radius, as one lens design imaged with
focal lengths that differ by the lenses' tolerance. Each lens keeps its own view field and centre.

Evaluation: the F x K products cam_from_world = sensor_from_rig @ rig_from_world are the "images" of a
:class:`core.optim.bundle.BundleEvaluator` (image v = f K + k with camera k), whose residuals, Jacobians, robust
weights and centre prior are used as they are; its pose Jacobian J_v = ∂r/∂(ω_v, δt_v) of the product is carried
to the rig's parameters by the chain rule of the updates R <- exp([ω]x) R, t <- t + δt:

* frame f:   ω_v = R_k ω_f, δt_v = R_k δt_f                     ->  ∂r/∂(ω_f, δt_f) = J_v diag(R_k, R_k);
* sensor k:  ω_v = ω_k,     δt_v = δt_k - [R_k t_f]x ω_k        ->  ∂r/∂ω_k = J_ω - J_t [R_k t_f]x, ∂r/∂δt_k = J_t.

Gauge (7 dof of a similarity): frame 0's rig_from_world is fixed (6), and sensor 1's translation keeps its length
(the baseline: the length the user gives, or 1 for a rig known up to scale): t_1 <- |t_1| (t_1 + B δ) / |t_1 + B δ|
with B (3, 2) an orthonormal basis of the plane orthogonal to t_1, so sensor 1 has 5 local parameters
(ω_1, δ) with ∂t_1/∂δ = B at δ = 0. Sensors k >= 2 have 6.

Solver, robust loss, inlier refit and σ̂ as :func:`core.optim.bundle.bundle_adjust` (:mod:`core.optim.lm`, the
Schur complement on the points, :func:`core.optim.bundle.refit_on_inliers`). The covariance of the rig's
parameters is σ̂² (JᵀJ)⁻¹ restricted to the non-point blocks through the Schur complement; from it
:func:`sensor_std` gives the standard deviations of a sensor's rotation, of its baseline's direction and length.
As the keypoints' errors are correlated within a frame (one frame's matches share its blur, its exposure, its
part of the room), the covariance, which takes every residual as independent, states too little; the frames'
cluster-robust covariance (:func:`core.optim.cluster_covariance.frames_covariance`, the frame the cluster)
holds that correlation as well.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from core.cameras.base import Camera
from core.geometry.rotations import skew, so3_exp
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.blocks import BlockJacobian, ParameterBlock, free_layout
from core.optim.bundle import (LM_LOSS, BundleError, BundleEvaluator, BundleOptions, BundleProblem, CentrePrior,
                               inlier_observations, intrinsics_frozen_mask, pose_plus, refit_on_inliers,
                               standard_deviations)
from core.optim.cluster_covariance import frames_covariance
from core.optim.lm import LMOptions, levenberg_marquardt
from core.optim.schur import NormalEquations


class RigBundleError(BundleError):
    """A rig adjustment problem that cannot be used (the message names the value)."""


def tangent_basis(t: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal columns spanning the plane orthogonal to t (3,), t != 0 (a function of t alone)."""
    u = t / np.linalg.norm(t)
    a = np.zeros(3)
    a[int(np.argmin(np.abs(u)))] = 1.0
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(u, b1)], axis=1)


def fixed_length_plus(values: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Update of poses (n, 12) [R row-major, t] with δ (n, 5) [ω, δ_B] keeping |t|: R <- exp([ω]x) R,
    t <- |t| (t + B δ_B) / |t + B δ_B| (:func:`tangent_basis`; module docstring)."""
    out = np.empty_like(values)
    R = so3_exp(delta[:, :3]) @ values[:, :9].reshape(-1, 3, 3)
    out[:, :9] = R.reshape(-1, 9)
    for i, (t, d) in enumerate(zip(values[:, 9:], delta[:, 3:])):
        moved = t + tangent_basis(t) @ d
        out[i, 9:] = np.linalg.norm(t) * moved / np.linalg.norm(moved)
    return out


def shared_model_scales(cameras: Sequence[Camera]) -> np.ndarray:
    """(K, P) factors of the shared parameters (:attr:`RigBundleProblem.model_scales`); raises RigBundleError for
    cameras of different models or a model without a single scale parameter through which theta depends on
    r / q_scale (checked: theta(s r; q with q_scale s) = theta(r; q))."""
    model = cameras[0].model
    if any(type(c.model) is not type(model) or c.model.constants() != model.constants() for c in cameras):
        raise RigBundleError("lenses sharing one theta(r) need one camera model with equal constants, got "
                             + ", ".join(c.model.name for c in cameras))
    scale = tuple(model.groups.get("scale", ()))
    q = cameras[0].params
    factors = np.ones((len(cameras), len(q)))
    if len(scale) != 1:
        raise RigBundleError(f"the {model.name} model has no single scale parameter: its lenses cannot share theta(r)")
    r = np.linspace(0.1, 0.9, 5) * cameras[0].r_max
    stretched = q.copy()
    stretched[scale[0]] *= 2.0
    if not np.allclose(model.theta(2.0 * r, stretched), model.theta(r, q), rtol=1e-9, atol=1e-12):
        raise RigBundleError(f"the {model.name} model's theta does not depend on r / {model.param_names[scale[0]]}: "
                             f"its lenses cannot share theta(r / r_max)")
    factors[:, scale[0]] = [c.r_max / cameras[0].r_max for c in cameras]
    return factors


def _shared_cameras(cameras: Sequence[Camera]) -> tuple[Camera, ...]:
    """The cameras with cameras[0]'s parameters, each scaled by its :func:`shared_model_scales` row."""
    factors = shared_model_scales(cameras)
    return tuple(c.with_params(cameras[0].params * f) for c, f in zip(cameras, factors))


@dataclass(frozen=True)
class RigBundleProblem:
    """The cameras, rig transforms, frame poses, points and observations of a rig adjustment.

    cameras: K >= 2 cameras, one per sensor, each in its own image coordinates. sensor_from_rig: K
    :class:`~core.geometry.transforms.Rigid3` (X_sensor = R X_rig + t), [0] the identity, |t_1| > 0 (the
    baseline, kept by the adjustment: the scale). rig_from_world: F frame poses (F >= 2). points3d (P, 3) world
    points. observations (M, 5) rows [frame, sensor, point, x, y] (pixels of that sensor). centre_prior: a
    :class:`~core.optim.bundle.CentrePrior` with one row per sensor, used when the centres are free, or None.
    share_model: the lenses (one model, on which theta depends on r / q_scale) share one theta(r / r_max)
    (module docstring; :attr:`model_scales`), each keeping its own view field and centre; the start is
    cameras[0].params (the other cameras are set to it, scaled).
    """

    cameras: Sequence[Camera]
    sensor_from_rig: Sequence[Rigid3]
    rig_from_world: Sequence[Rigid3]
    points3d: np.ndarray
    observations: np.ndarray
    centre_prior: CentrePrior | None = None
    share_model: bool = False

    def __post_init__(self) -> None:
        cams, sensors, frames = tuple(self.cameras), tuple(self.sensor_from_rig), tuple(self.rig_from_world)
        if len(cams) < 2 or not all(isinstance(c, Camera) for c in cams):
            raise RigBundleError(f"a rig needs at least 2 cameras (one per sensor), got {len(cams)}")
        if len(sensors) != len(cams) or not all(isinstance(s, Rigid3) for s in sensors):
            raise RigBundleError(f"sensor_from_rig must be {len(cams)} Rigid3 (one per sensor), got {len(sensors)}")
        if not (np.allclose(sensors[0].R, np.eye(3), atol=1e-9) and np.allclose(sensors[0].t, 0.0, atol=1e-12)):
            raise RigBundleError("sensor 0 is the rig's reference: its sensor_from_rig must be the identity")
        if not np.linalg.norm(sensors[1].t) > 0:
            raise RigBundleError("sensor 1 has no baseline (t = 0): the rig's scale gauge is undefined")
        if len(frames) < 2 or not all(isinstance(p, Rigid3) for p in frames):
            raise RigBundleError(f"rig_from_world must be at least 2 Rigid3 frame poses, got {len(frames)}")
        obs = np.array(self.observations, float)
        if obs.ndim != 2 or obs.shape[1] != 5 or len(obs) == 0 or not np.all(np.isfinite(obs)):
            raise RigBundleError(f"observations must be finite (M, 5) [frame, sensor, point, x, y] with M > 0, got "
                                 f"{obs.shape}")
        idx = obs[:, :3]
        if np.any(idx != np.round(idx)) or idx.min() < 0:
            raise RigBundleError("observation frame, sensor and point indices must be integers >= 0")
        for col, name, n in ((0, "frame", len(frames)), (1, "sensor", len(cams))):
            if idx[:, col].max() >= n:
                raise RigBundleError(f"observation {name} indices must be < {n}, got {int(idx[:, col].max())}")
        if self.share_model:
            cams = _shared_cameras(cams)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "sensor_from_rig", sensors)
        object.__setattr__(self, "rig_from_world", frames)
        object.__setattr__(self, "observations", obs)
        # the points, their count against the observations and the prior are checked by BundleProblem
        object.__setattr__(self, "points3d", self.image_problem().points3d)

    @property
    def n_sensors(self) -> int:
        return len(self.cameras)

    @property
    def model_scales(self) -> np.ndarray:
        """(K, P) the factor of each shared model parameter per lens (``share_model``): 1, and s_k = r_max,k /
        r_max,0 at the model's scale parameter."""
        return shared_model_scales(self.cameras)

    @property
    def n_frames(self) -> int:
        return len(self.rig_from_world)

    def image_problem(self) -> BundleProblem:
        """The :class:`~core.optim.bundle.BundleProblem` of the F K images v = f K + k (camera k,
        cam_from_world = sensor_from_rig[k] @ rig_from_world[f]) with the same points and observations."""
        K = self.n_sensors
        obs = self.observations
        poses = [s @ p for p in self.rig_from_world for s in self.sensor_from_rig]
        image_obs = np.column_stack([obs[:, 0] * K + obs[:, 1], obs[:, 2:]])
        return BundleProblem(list(self.cameras), poses, self.points3d, image_obs,
                             camera_index=np.tile(np.arange(K), self.n_frames), centre_prior=self.centre_prior)


class RigBundleEvaluator:
    """The residual function of :func:`core.optim.lm.levenberg_marquardt` for a :class:`RigBundleProblem`.

    Blocks: "frames" (F, 12) rig_from_world with 6 local parameters, "baseline" (1, 12) sensor 1's
    sensor_from_rig with 5 (:func:`fixed_length_plus`), "sensors" (K - 2, 12) those of sensors 2.. with 6 (only
    when K > 2), "camera_k" (1, P_k + 2) the full parameters of sensor k's camera (with ``share_model`` "model"
    (1, P), the shared parameters q, and "centre_k" (1, 2) instead: camera k's parameters are q times its row of
    :attr:`RigBundleProblem.model_scales`), "points" (P, 3). Residual rows as
    :class:`core.optim.bundle.BundleEvaluator`'s of :meth:`RigBundleProblem.image_problem`.
    """

    def __init__(self, problem: RigBundleProblem, centre_prior: CentrePrior | None | str = "problem") -> None:
        self.problem = problem
        self.images = BundleEvaluator(problem.image_problem(), "pixel", centre_prior)
        obs = problem.observations
        self.frame = obs[:, 0].astype(np.int64)
        self.sensor = obs[:, 1].astype(np.int64)
        self.pt = self.images.pt
        self.n_obs = self.images.n_obs
        self.n_prior = self.images.n_prior
        self.model_scales = problem.model_scales if problem.share_model else None

    def intrinsic_layout(self) -> list[tuple[str, int, np.ndarray]]:
        """(block name, camera k (-1: the shared model), indices into camera k's full_params) per lens block."""
        if self.model_scales is None:
            return self.images.intrinsic_layout()
        n = self.model_scales.shape[1]
        return [("model", -1, np.arange(n))] + [(f"centre_{k}", k, np.array([n, n + 1]))
                                               for k in range(self.problem.n_sensors)]

    def full_params_of(self, values: Mapping[str, np.ndarray], k: int) -> np.ndarray:
        """Camera k's full parameters (P_k + 2,) at ``values`` (also its standard deviations at ``values`` of
        standard deviations: the scaling is linear)."""
        if self.model_scales is None:
            return values[f"camera_{k}"][0]
        return np.concatenate([values["model"][0] * self.model_scales[k], values[f"centre_{k}"][0]])

    @property
    def weights(self) -> np.ndarray | None:
        """(M,) weight of each observation (0 drops it), or None: those of the image evaluator."""
        return self.images.weights

    @weights.setter
    def weights(self, value: np.ndarray | None) -> None:
        self.images.weights = value

    def block_names(self) -> list[str]:
        """The rig's pose blocks, in order (the camera blocks and "points" follow)."""
        return ["frames", "baseline"] + (["sensors"] if self.problem.n_sensors > 2 else [])

    def initial_values(self) -> dict[str, np.ndarray]:
        p = self.problem

        def flat(poses):
            return np.stack([np.concatenate([q.R.ravel(), q.t]) for q in poses])

        vals = {"frames": flat(p.rig_from_world), "baseline": flat(p.sensor_from_rig[1:2])}
        if p.n_sensors > 2:
            vals["sensors"] = flat(p.sensor_from_rig[2:])
        vals.update({name: v for name, v in self.images.initial_values().items()
                     if name != "poses" and not (self.model_scales is not None and name.startswith("camera_"))})
        if self.model_scales is not None:
            n = self.model_scales.shape[1]
            vals["model"] = p.cameras[0].params[None, :].copy()
            vals.update({f"centre_{k}": c.full_params[None, n:n + 2].copy() for k, c in enumerate(p.cameras)})
        return vals

    def sensor_values(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """(K, 12) sensor_from_rig of every sensor, sensor 0's the identity."""
        rows = [np.concatenate([np.eye(3).ravel(), np.zeros(3)])[None], values["baseline"]]
        if self.problem.n_sensors > 2:
            rows.append(values["sensors"])
        return np.concatenate(rows)

    def image_values(self, values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The image evaluator's values: "poses" (F K, 12) = sensor_from_rig @ rig_from_world, the rest as given."""
        S, T = self.sensor_values(values), values["frames"]
        RS, tS = S[:, :9].reshape(-1, 3, 3), S[:, 9:]
        RT, tT = T[:, :9].reshape(-1, 3, 3), T[:, 9:]
        R = RS[None] @ RT[:, None]                                                   # (F, K, 3, 3)
        t = np.einsum("kij,fj->fki", RS, tT) + tS[None]
        poses = np.concatenate([R.reshape(-1, 9), t.reshape(-1, 3)], axis=1)
        out = {k: v for k, v in values.items() if k not in ("frames", "baseline", "sensors")}
        out["poses"] = poses
        if self.model_scales is not None:
            out.update({f"camera_{k}": self.full_params_of(values, k)[None] for k in range(self.problem.n_sensors)})
        return out

    def cameras_of(self, values: Mapping[str, np.ndarray]) -> list[Camera]:
        return [cam.with_full_params(self.full_params_of(values, k)) for k, cam in enumerate(self.problem.cameras)]

    def errors(self, values: Mapping[str, np.ndarray], cameras: Sequence[Camera] | None = None):
        """Pixel residuals (M, 2) and angles (M,) rad (:meth:`core.optim.bundle.BundleEvaluator.errors`)."""
        return self.images.errors(self.image_values(values), cameras)

    def __call__(self, values: Mapping[str, np.ndarray]):
        r, jac = self.images(self.image_values(values))
        if not jac:
            return r, {}
        jac = dict(jac)
        J_pose = jac.pop("poses")
        S, T = self.sensor_values(values), values["frames"]
        R_k = S[:, :9].reshape(-1, 3, 3)[self.sensor]                                   # (M, 3, 3)
        J = J_pose.blocks                                                              # (M, 2, 6) in row order
        J_w, J_t = J[:, :, :3], J[:, :, 3:]
        rows = J_pose.rows
        jac["frames"] = BlockJacobian(rows, self.frame, np.concatenate([J_w @ R_k, J_t @ R_k], axis=2))
        Rt = np.einsum("mij,mj->mi", R_k, T[self.frame, 9:])
        J_ws = J_w - J_t @ skew(Rt)
        one = self.sensor == 1
        B = tangent_basis(values["baseline"][0, 9:])
        jac["baseline"] = BlockJacobian(rows[one], np.zeros(int(one.sum()), np.int64),
                                        np.concatenate([J_ws[one], J_t[one] @ B], axis=2))
        if self.problem.n_sensors > 2:
            more = self.sensor >= 2
            jac["sensors"] = BlockJacobian(rows[more], self.sensor[more] - 2,
                                           np.concatenate([J_ws[more], J_t[more]], axis=2))
        if self.model_scales is not None:                  # camera k's parameters = q * model_scales[k]
            n = self.model_scales.shape[1]
            lens = [jac.pop(f"camera_{k}") for k in range(self.problem.n_sensors)]
            model_rows = np.concatenate([J.rows for J in lens])
            jac["model"] = BlockJacobian(model_rows, np.zeros(len(model_rows), np.int64),
                                         np.concatenate([J.blocks[:, :, :n] * f for J, f in zip(lens, self.model_scales)]))
            for k, J in enumerate(lens):
                jac[f"centre_{k}"] = BlockJacobian(J.rows, J.items, J.blocks[:, :, n:])
        return r, jac


@dataclass(frozen=True)
class RigBundleResult:
    """The adjusted rig and its statistics.

    cameras (K), sensor_from_rig (K Rigid3, [0] the identity), rig_from_world (F), points3d (P, 3);
    rms_px over the inliers' pixel residuals (x and y); reprojection_px (M,) error norms (inf outside the model's
    domain); inlier_mask (M,); sensor_covariance (K, 6, 6): σ̂² (JᵀJ)⁻¹ of [ω, δt] of each sensor_from_rig
    (updates R <- exp([ω]x) R, t <- t + δt; sensor 0 zero; sensor 1's δt has rank 2, its length is the gauge);
    intrinsics_std: per sensor (P_k + 2,) over ``full_params`` (0 for frozen); intrinsics_covariance: per sensor
    (P_k + 2, P_k + 2) σ̂² (JᵀJ)⁻¹ over ``full_params`` (0 for frozen, inf when singular); frame_std (F, 6) [ω (rad), t]
    (frame 0 is the gauge, 0); frames_sensor_covariance, frames_intrinsics_covariance: the same two from the
    frames' cluster-robust covariance (:func:`frames_covariance`; inf when singular, or with fewer than 2 frames);
    sigma σ̂ (px), n_residuals, n_free; costs 0.5 Σ ρ(|r|²) px² as :class:`core.optim.bundle.BundleResult`'s.
    """

    cameras: tuple[Camera, ...]
    sensor_from_rig: tuple[Rigid3, ...]
    rig_from_world: tuple[Rigid3, ...]
    points3d: np.ndarray
    rms_px: float
    reprojection_px: np.ndarray
    inlier_mask: np.ndarray
    sensor_covariance: np.ndarray
    intrinsics_std: tuple[np.ndarray, ...]
    intrinsics_covariance: tuple[np.ndarray, ...]
    frame_std: np.ndarray
    frames_sensor_covariance: np.ndarray
    frames_intrinsics_covariance: tuple[np.ndarray, ...]
    sigma: float
    n_residuals: int
    n_free: int
    initial_cost: float
    final_cost: float
    iterations: int
    termination: str
    seconds: float


def sensor_std(sensor_from_rig: Rigid3, covariance: np.ndarray) -> dict[str, float]:
    """Standard deviations of one sensor's rig transform from its covariance (6, 6) of [ω, δt]
    (:class:`RigBundleResult`): "rotation_deg" sqrt(tr Σ_ω) (the RMS angle of the rotation's error),
    "baseline_direction_deg" and "baseline_length" of the sensor's centre in the rig, c = -Rᵀ t, with
    Σ_c = J Σ Jᵀ, J = ∂c/∂(ω, δt) = [-Rᵀ [t]x, -Rᵀ]: sqrt(tr (P Σ_c P)) / |c| rad with P = I - ĉ ĉᵀ, and
    sqrt(ĉᵀ Σ_c ĉ) (the rig's length unit). A covariance that is not finite (a singular adjustment: inf) gives
    inf for all three, never NaN."""
    cov = np.asarray(covariance, float)
    R, t = sensor_from_rig.R, sensor_from_rig.t
    c = sensor_from_rig.center
    length = float(np.linalg.norm(c))
    if not np.all(np.isfinite(cov)):
        return {"rotation_deg": math.inf, "baseline_direction_deg": math.inf if length > 0 else 0.0,
                "baseline_length": math.inf if length > 0 else 0.0}
    rot = math.degrees(math.sqrt(max(float(np.trace(cov[:3, :3])), 0.0)))
    if not length > 0:
        return {"rotation_deg": rot, "baseline_direction_deg": 0.0, "baseline_length": 0.0}
    J = np.concatenate([-R.T @ skew(t), -R.T], axis=1)
    cov_c = J @ cov @ J.T
    u = c / length
    P = np.eye(3) - np.outer(u, u)
    return {"rotation_deg": rot,
            "baseline_direction_deg": math.degrees(math.sqrt(max(float(np.trace(P @ cov_c @ P)), 0.0)) / length),
            "baseline_length": math.sqrt(max(float(u @ cov_c @ u), 0.0))}


def _kept_covariance(blocks, jac, r, rows_in, sigma: float) -> np.ndarray:
    """σ̂² (JᵀJ)⁻¹ over the free parameters of every block but the points (the last), on the inlier rows."""
    system = NormalEquations(blocks, "points")(jac, r, None if rows_in.all() else rows_in.astype(float))[0]
    return sigma ** 2 * system.kept_covariance()


def _rig_covariances(blocks, kept_cov: np.ndarray, evaluator: "RigBundleEvaluator", baseline: np.ndarray
                     ) -> tuple[np.ndarray, list[np.ndarray]]:
    """(sensor covariances (K, 6, 6) of [ω, δt], lens covariances per sensor over ``full_params``) from a
    covariance of the kept parameters (:class:`RigBundleResult`'s ``sensor_covariance``, ``intrinsics_covariance``)."""
    K = evaluator.problem.n_sensors
    sensor_cov = np.zeros((K, 6, 6))
    c5 = _block_covariance(blocks, kept_cov, ("baseline", 0))
    J = np.zeros((6, 5))
    J[:3, :3], J[3:, 3:] = np.eye(3), tangent_basis(baseline)
    sensor_cov[1] = J @ c5 @ J.T
    for k in range(2, K):
        sensor_cov[k] = _block_covariance(blocks, kept_cov, ("sensors", k - 2))
    lens_cov = []
    for k in range(K):
        if evaluator.model_scales is None:
            lens_cov.append(_block_covariance(blocks, kept_cov, (f"camera_{k}", 0)))
        else:                                              # of q * model_scales[k] and the centre
            f = np.concatenate([evaluator.model_scales[k], [1.0, 1.0]])
            lens_cov.append(f[:, None] * _block_covariance(blocks, kept_cov, ("model", 0), (f"centre_{k}", 0)) * f)
    return sensor_cov, lens_cov


def _block_covariance(blocks, kept_cov: np.ndarray, *items: tuple[str, int]) -> np.ndarray:
    """The joint covariance (n, n) of the local coordinates of ``items`` ((block name, item), in that order: n
    their local sizes added) from the kept covariance, cross terms included (0 where frozen)."""
    frees, offsets = free_layout(blocks)
    free_parts, index_parts = [], []
    for name, item in items:
        b = [k for k, blk in enumerate(blocks) if blk.name == name][0]
        k = blocks[b].local_size
        at = offsets[b] + np.cumsum(frees[b]) - 1                       # index of each free local coordinate
        sel = np.arange(item * k, (item + 1) * k)
        free_parts.append(frees[b][sel])
        index_parts.append(at[sel])
    f = np.concatenate(free_parts)
    idx = np.concatenate(index_parts)[f]
    out = np.zeros((len(f), len(f)))
    out[np.ix_(f, f)] = kept_cov[np.ix_(idx, idx)]
    return out


def rig_bundle_adjust(problem: RigBundleProblem, options: BundleOptions = BundleOptions(loss="cauchy"),
                      reporter: Reporter = NULL_REPORTER, frames_leverage: bool = False) -> RigBundleResult:
    """Refine the rig of ``problem`` (module docstring) with ``options`` as :func:`core.optim.bundle.bundle_adjust`
    reads them (loss, freeze_intrinsics / freeze_params per camera, refit_inliers, point_iterations, ...; pixel
    residuals; freeze_poses / freeze_points are not used); ``frames_leverage``: the frames' covariance
    leverage-corrected (:func:`frames_covariance` with ``row_point``; off by default). Raises RigBundleError for a
    point seen fewer than twice or
    an observation whose point projects outside its lens's domain at the start, core.jobs.Cancelled when
    cancelled."""
    start = time.perf_counter()
    if options.residual != "pixel" or options.freeze_poses or options.freeze_points:
        raise RigBundleError("the rig adjustment uses pixel residuals with free poses and points")
    centre_free = [~intrinsics_frozen_mask(c, options.freeze_intrinsics, options.freeze_params)[list(c.groups["centre"])]
                   for c in problem.cameras]
    evaluator = RigBundleEvaluator(problem, problem.centre_prior if np.any(centre_free) else None)
    counts = np.bincount(evaluator.pt, minlength=len(problem.points3d))
    if np.any(counts < 2):
        raise RigBundleError(f"{int(np.sum(counts < 2))} points are observed fewer than twice; remove them")
    values0 = evaluator.initial_values()
    r0, _ = evaluator(values0)
    bad = ~np.isfinite(r0[:2 * evaluator.n_obs].reshape(-1, 2)).all(axis=1)
    if bad.any():
        raise RigBundleError(f"{int(bad.sum())} observations project outside their lens's domain at the start (e.g. "
                             f"observation {int(np.flatnonzero(bad)[0])}); remove them")
    frame_frozen = np.zeros((problem.n_frames, 6), bool)
    frame_frozen[0] = True
    blocks = [ParameterBlock("frames", values0["frames"], local_size=6, plus=pose_plus, frozen=frame_frozen),
              ParameterBlock("baseline", values0["baseline"], local_size=5, plus=fixed_length_plus)]
    if problem.n_sensors > 2:
        blocks.append(ParameterBlock("sensors", values0["sensors"], local_size=6, plus=pose_plus))
    for name, k, idx in evaluator.intrinsic_layout():                    # k = -1: the shared model
        unseen = k >= 0 and not np.any(evaluator.sensor == k)
        frozen = intrinsics_frozen_mask(problem.cameras[max(k, 0)], options.freeze_intrinsics,
                                        options.freeze_params)[idx]
        blocks.append(ParameterBlock(name, values0[name], frozen=(frozen | unseen)[None, :]))
    blocks.append(ParameterBlock("points", values0["points"]))
    lm_options = LMOptions(max_iterations=options.max_iterations, cost_tol=options.cost_tol, step_tol=options.step_tol,
                           gradient_tol=options.gradient_tol, initial_lambda=options.initial_lambda,
                           loss=LM_LOSS[options.loss], loss_scale=options.loss_scale_px, linear_solver="schur",
                           eliminate="points", eliminate_iterations=options.point_iterations,
                           robust_rows=2 * evaluator.n_obs if evaluator.n_prior else None)
    refit = options.loss != "linear" and options.refit_inliers
    lm = levenberg_marquardt(evaluator, blocks, lm_options, SubReporter(reporter, 0.0, 0.6) if refit else reporter)
    values, iterations, termination, final_cost = lm.values, lm.iterations, lm.stop_reason, lm.final_cost
    pixel_res = evaluator.errors(values)[0]
    inliers = inlier_observations(evaluator, values, options, pixel_res)
    r_final, jac = lm.residuals, lm.jacobian
    if refit:
        values, blocks, inliers, final_cost, more, termination = refit_on_inliers(
            evaluator, blocks, values, inliers, options, lm_options, SubReporter(reporter, 0.6, 1.0))
        iterations += more
        pixel_res = evaluator.errors(values)[0]
        evaluator.weights = None
        r_final, jac = evaluator(values)
    with_prior = np.concatenate([inliers, np.ones(evaluator.n_prior, bool)])
    std, sigma, n_free = standard_deviations(blocks, jac, r_final, with_prior)
    K = problem.n_sensors
    undetermined = (np.full((K, 6, 6), np.inf), [np.full((len(c.full_params),) * 2, np.inf) for c in problem.cameras])
    undetermined[0][0] = 0.0
    (sensor_cov, lens_cov), (frames_sensor_cov, frames_lens_cov) = undetermined, undetermined
    if math.isfinite(sigma):
        rows_in = np.repeat(with_prior, 2)
        try:
            kept = _kept_covariance(blocks, jac, r_final, rows_in, sigma)
        except np.linalg.LinAlgError:
            kept = None
        if kept is not None:
            sensor_cov, lens_cov = _rig_covariances(blocks, kept, evaluator, values["baseline"][0, 9:])
            row_frame = np.concatenate([np.repeat(evaluator.frame, 2), np.full(2 * evaluator.n_prior, -1)])
            try:
                row_point = (np.concatenate([np.repeat(evaluator.pt, 2), np.full(2 * evaluator.n_prior, -1)])
                             if frames_leverage else None)
                frames_cov = frames_covariance(blocks, jac, r_final, rows_in, row_frame, kept / sigma ** 2, row_point)
            except np.linalg.LinAlgError:
                frames_cov = None
            if frames_cov is not None and np.all(np.isfinite(frames_cov)):
                frames_sensor_cov, frames_lens_cov = _rig_covariances(blocks, frames_cov, evaluator,
                                                                      values["baseline"][0, 9:])
    reproj = np.linalg.norm(pixel_res, axis=1)
    n_in = int(inliers.sum())
    rms_px = float(np.sqrt(np.mean(pixel_res[inliers] ** 2))) if n_in else float("inf")
    S = evaluator.sensor_values(values)
    reporter.update(1.0, f"rig bundle adjustment: {termination}, RMS {rms_px:.3g} px")
    return RigBundleResult(
        cameras=tuple(evaluator.cameras_of(values)),
        sensor_from_rig=(Rigid3.identity(),) + tuple(Rigid3(s[:9].reshape(3, 3), s[9:]) for s in S[1:]),
        rig_from_world=tuple(Rigid3(v[:9].reshape(3, 3), v[9:]) for v in values["frames"]),
        points3d=values["points"].copy(), rms_px=rms_px, reprojection_px=np.where(np.isfinite(reproj), reproj, np.inf),
        inlier_mask=inliers, sensor_covariance=sensor_cov,
        intrinsics_std=tuple(evaluator.full_params_of(std, k) for k in range(K)),
        intrinsics_covariance=tuple(lens_cov), frame_std=std["frames"],
        frames_sensor_covariance=frames_sensor_cov, frames_intrinsics_covariance=tuple(frames_lens_cov),
        sigma=float(sigma), n_residuals=2 * (n_in + evaluator.n_prior), n_free=int(n_free),
        initial_cost=float(lm.initial_cost), final_cost=float(final_cost), iterations=int(iterations),
        termination=termination, seconds=time.perf_counter() - start)

"""Maximum-likelihood lines (and poses, and points) for central omnidirectional cameras, on measured rays.

Residual of a measured ray q of line j in view i (:mod:`core.geometry.sphere_lines`), with the line's moment
in camera coordinates a_c = R_i a_j + [t_i]x R_i b_j:

* ``residual="pixel"`` (default, the ML quantity): r = (qᵀ a_c) / |J_pᵀ a_c|, the first-order pixel distance
  of the measured pixel to the image curve of the great circle (J_p = dq/dp at the measured pixel, fixed by
  the camera); invariant to the scale of a_c.
* ``residual="angular"``: r = asin(qᵀ a_c / |a_c|), the angle of the ray to the interpretation plane.

Lines are optimised in the orthonormal representation (Table 4, Jacobian eq. 18; reusing
:mod:`core.optim.line_ba`'s line block), poses cam_from_world as in :mod:`core.optim.bundle` ((V, 12)
[R row-major, t], R <- exp([ω]x) R, t <- t + δt). Gauge (a similarity, 7 dof) when poses are refined: pose 0
frozen and the coordinate k = argmax |t₁₀,k| of pose 1's translation (the rule of core.optim.bundle).
The intrinsics are fixed (they define the measured rays); with points, :class:`core.optim.bundle.BundleEvaluator`
supplies the point residuals and both residual sets go into one LM problem sharing the pose block.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.cameras.base import Camera
from core.errors import EstimationError, InputError
from core.geometry.lines import orthonormal_from_vector, orthonormal_jacobian
from core.geometry.rotations import skew
from core.geometry.sphere_lines import pixel_distances
from core.jobs import NULL_REPORTER, Reporter
from core.optim.bundle import BundleEvaluator, BundleProblem, pose_plus, rays_with_jacobian
from core.optim.line_params import line_block, lines_from_values
from core.optim.lm import BlockJacobian, LMOptions, LMResult, ParameterBlock, levenberg_marquardt
from core.solvers.sphere_line_triangulation import RESIDUALS, RayObservations


def ray_pixel_jacobians(camera: Camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays q (N, 3) of pixels (N, 2) and dq/dp (N, 3, 2): the measured-ray Jacobian of the point bundle
    adjustment (precalibration u = A (p - c), q = (sin θ û, cos θ), θ = θ(|u|)) with dq/dp = -dq/dc."""
    q, dq_dfull = rays_with_jacobian(camera, np.atleast_2d(np.asarray(pixels, float)))
    return q, -dq_dfull[:, :, -2:]


def pixel_residuals(camera: Camera, pixels: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """First-order pixel distances (N,) of pixels (N, 2) to the image curves of the great circles with unit
    normals (N, 3): (n · q) / |J_pᵀ n| (:func:`core.geometry.sphere_lines.pixel_distances`)."""
    q, J = ray_pixel_jacobians(camera, pixels)
    return pixel_distances(q, J, normals)


@dataclass(frozen=True)
class SphereLineBAOptions:
    refine_poses: bool = True
    residual: str = "pixel"
    lm: LMOptions = field(default_factory=lambda: LMOptions(max_iterations=100, cost_tol=1e-9))

    def __post_init__(self) -> None:
        if self.residual not in RESIDUALS:
            raise InputError(f"residual must be one of {RESIDUALS}, got {self.residual!r}")


@dataclass(frozen=True)
class SphereLineBAResult:
    """Lines (M, 6) unit Plücker (world), poses R (V, 3, 3), t (V, 3), RMS of the line residuals (px or rad),
    RMS of the point residuals (px, NaN-free: 0 without points), N scalar residuals and d free parameters
    (minus the gauge), refined points (P, 3) or None."""

    lines: np.ndarray
    R: np.ndarray
    t: np.ndarray
    rms: float
    n_residuals: int
    n_free: int
    iterations: int
    lm: LMResult
    points3d: np.ndarray | None = None
    rms_points_px: float = 0.0


def _pose_values(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.concatenate([R.reshape(-1, 9), t], axis=1)


def _gauge(R: np.ndarray, t: np.ndarray, refine: bool) -> np.ndarray:
    V = R.shape[0]
    frozen = np.full((V, 6), not refine)
    if refine:
        t10 = t[1] - R[1] @ R[0].T @ t[0]
        if not np.linalg.norm(t10) > 1e-12 * max(1.0, float(np.linalg.norm(t[1]))):
            raise InputError("views 0 and 1 have no baseline: the scale gauge is undefined")
        frozen[0] = True
        frozen[1, 3 + int(np.argmax(np.abs(t10)))] = True
    return frozen


class SphereLineEvaluator:
    """Residuals and Jacobians of the line observations: blocks "lines" (M, 11; 4 local) and "poses"."""

    def __init__(self, obs: RayObservations, residual: str = "pixel", row_offset: int = 0) -> None:
        if residual == "pixel" and obs.ray_jacobians is None:
            raise InputError("pixel residuals need the rays' pixel Jacobians (RayObservations.ray_jacobians)")
        self.obs, self.residual, self.row_offset = obs, residual, row_offset
        self.rows = row_offset + np.arange(obs.line.size)

    def __call__(self, values):
        obs = self.obs
        poses, x = values["poses"], values["lines"]
        R = poses[:, :9].reshape(-1, 3, 3)[obs.view]
        t = poses[obs.view, 9:]
        L = lines_from_values(x)[obs.line]
        Ra, Rb = np.einsum("nij,nj->ni", R, L[:, :3]), np.einsum("nij,nj->ni", R, L[:, 3:])
        a_c = Ra + np.cross(t, Rb)
        q = obs.rays
        s = np.einsum("ni,ni->n", q, a_c)
        if self.residual == "pixel":
            g = np.einsum("nij,ni->nj", obs.ray_jacobians, a_c)                 # J_pᵀ a_c (n, 2)
            ng = np.linalg.norm(g, axis=1)
            r = s / ng
            dr = q / ng[:, None] - (s / ng ** 3)[:, None] * np.einsum("nij,nj->ni", obs.ray_jacobians, g)
        else:
            na = np.linalg.norm(a_c, axis=1)
            c = np.clip(s / na, -1.0, 1.0)
            r = np.arcsin(c)
            n = a_c / na[:, None]
            dr = (q - c[:, None] * n) / (na * np.sqrt(np.maximum(1.0 - c * c, 1e-300)))[:, None]
        dr = dr[:, None, :]                                                       # (n, 1, 3)
        dac_dL = np.concatenate([R, skew(t) @ R], axis=2)                         # (n, 3, 6)
        U, W = orthonormal_from_vector(x)
        J_lines = dr @ dac_dL @ orthonormal_jacobian(U, W)[obs.line]              # (n, 1, 4)
        dac_dpose = np.concatenate([-skew(Ra) - skew(t) @ skew(Rb), -skew(Rb)], axis=2)   # (n, 3, 6)
        J_poses = dr @ dac_dpose
        return r, {"lines": BlockJacobian(self.rows, obs.line, J_lines),
                   "poses": BlockJacobian(self.rows, obs.view, J_poses)}


def _check(R, t, obs, lines0):
    R, t, lines0 = np.asarray(R, float), np.asarray(t, float), np.asarray(lines0, float)
    V = R.shape[0]
    if R.shape != (V, 3, 3) or t.shape != (V, 3) or lines0.shape != (obs.n_lines, 6):
        raise InputError(f"inconsistent shapes: R {R.shape}, t {t.shape}, lines {lines0.shape} for "
                         f"{obs.n_lines} observed lines")
    if obs.view.max() >= V:
        raise InputError(f"view index {int(obs.view.max())} out of range for {V} poses")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.all(np.isfinite(lines0))):
        raise InputError("non-finite poses or lines")
    return R, t, lines0


def _unpack(values, obs):
    poses = values["poses"]
    return lines_from_values(values["lines"]), poses[:, :9].reshape(-1, 3, 3), poses[:, 9:].copy()


def _finish(res: LMResult, obs: RayObservations, blocks, what: str):
    """Lines (M, 6), R (V, 3, 3), t (V, 3) of an LM result and its number of free parameters."""
    lines, R_out, t_out = _unpack(res.values, obs)
    if not (np.all(np.isfinite(lines)) and np.all(np.isfinite(t_out))):
        raise EstimationError(f"{what} produced non-finite values")
    return lines, R_out, t_out, sum(int(b.free_mask().sum()) for b in blocks)


def bundle_adjust_sphere_lines(R: np.ndarray, t: np.ndarray, obs: RayObservations, lines0: np.ndarray,
                               options: SphereLineBAOptions = SphereLineBAOptions(),
                               reporter: Reporter = NULL_REPORTER) -> SphereLineBAResult:
    """MLE of lines (orthonormal) and, with ``refine_poses``, poses from ray observations (module docstring).

    R (V, 3, 3), t (V, 3) initial poses cam_from_world; lines0 (M, 6) initial Plücker lines (e.g. QLIN2).
    """
    R, t, lines0 = _check(R, t, obs, lines0)
    evaluator = SphereLineEvaluator(obs, options.residual)
    blocks = [line_block(lines0),
              ParameterBlock("poses", _pose_values(R, t), 6, pose_plus, _gauge(R, t, options.refine_poses))]
    res = levenberg_marquardt(evaluator, blocks, options.lm, reporter)
    lines, R_out, t_out, n_free = _finish(res, obs, blocks, "spherical line bundle adjustment")
    r = res.residuals
    return SphereLineBAResult(lines, R_out, t_out, float(np.sqrt(np.mean(r ** 2))), r.size, n_free,
                              res.iterations, res)


def bundle_adjust_points_and_lines(problem: BundleProblem, obs: RayObservations, lines0: np.ndarray,
                                   options: SphereLineBAOptions = SphereLineBAOptions(),
                                   reporter: Reporter = NULL_REPORTER) -> SphereLineBAResult:
    """Joint MLE of points, lines and poses in one LM problem: the pixel residuals of
    :class:`core.optim.bundle.BundleEvaluator` (2 per point observation) followed by the line residuals,
    sharing the pose block; the cameras are fixed (they also define the measured rays of ``obs``).
    ``options.residual`` should be "pixel" so that both residual sets are in pixels."""
    points_eval = BundleEvaluator(problem, "pixel")
    start = points_eval.initial_values()
    R0 = start["poses"][:, :9].reshape(-1, 3, 3)
    t0 = start["poses"][:, 9:]
    R0, t0, lines0 = _check(R0, t0, obs, lines0)
    n_point_rows = 2 * points_eval.n_obs
    lines_eval = SphereLineEvaluator(obs, options.residual, row_offset=n_point_rows)
    blocks = [ParameterBlock("poses", start["poses"], 6, pose_plus, _gauge(R0, t0, options.refine_poses)),
              ParameterBlock("points", start["points"]),
              line_block(lines0)]
    for name, _, _ in points_eval.intrinsic_layout():
        blocks.append(ParameterBlock(name, start[name], frozen=True))
    m = n_point_rows + obs.line.size

    def residual_fn(values):
        r_pts, jac = points_eval(values)
        r_lin, jac_lin = lines_eval(values)
        jac = dict(jac)
        jac["lines"] = BlockJacobian(jac_lin["lines"].rows, jac_lin["lines"].items, jac_lin["lines"].blocks)
        # one sparse matrix per block, as lm.py accepts: the two pose Jacobians stacked
        jac["poses"] = (jac["poses"].to_sparse(m, len(start["poses"]))
                        + jac_lin["poses"].to_sparse(m, len(start["poses"])))
        for name in list(jac):
            if name != "poses":
                J = jac[name]
                jac[name] = J.to_sparse(m, len(values[name]))
        return np.concatenate([r_pts, r_lin]), jac

    r0 = residual_fn(start | {"lines": blocks[2].values})[0]
    if not np.all(np.isfinite(r0)):
        raise InputError("some point observations project outside the camera model's domain at the start")
    res = levenberg_marquardt(residual_fn, blocks, options.lm, reporter)
    lines, R_out, t_out, n_free = _finish(res, obs, blocks, "joint point and line bundle adjustment")
    r = res.residuals
    r_lines = r[n_point_rows:]
    return SphereLineBAResult(lines, R_out, t_out, float(np.sqrt(np.mean(r_lines ** 2))), r.size, n_free,
                              res.iterations, res, res.values["points"].copy(),
                              float(np.sqrt(np.mean(r[:n_point_rows] ** 2))))

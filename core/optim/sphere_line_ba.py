"""Maximum-likelihood lines (and poses, and points, and the lens) for central omnidirectional cameras.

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

:func:`bundle_adjust_sphere_lines` holds the intrinsics fixed (they define the measured rays).
:func:`adjust_points_and_lines` is the joint adjustment of the product: the point residuals of
:class:`core.optim.bundle.BundleEvaluator` and the line residuals of measured edge pixels (:class:`LinePixels`)
in one problem sharing the poses and the intrinsics (the lens, and the view-field centre where
``BundleOptions`` frees it, with the problem's centre prior). The rays of the edge pixels then follow the
intrinsics, q = q(p; lens, centre) (eq. 1 after the precalibration), so the line residual's Jacobian has an
intrinsic part (∂r/∂q) (∂q/∂intrinsics) (:func:`core.optim.bundle.rays_with_jacobian`; J_p in the
denominator is re-evaluated at every step but not differentiated, a normalisation of second order). Robust
loss, gauge and the squared refit on the inliers are those of :func:`core.optim.bundle.bundle_adjust`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import EstimationError, InputError
from core.geometry.lines import orthonormal_from_vector, orthonormal_jacobian
from core.geometry.rotations import skew
from core.geometry.sphere_lines import pixel_distances
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import (LM_LOSS, BundleEvaluator, BundleOptions, BundleProblem, intrinsics_frozen_mask,
                               gauge_frozen_poses, pose_plus, rays_with_jacobian)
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


def _camera_moments(values, line: np.ndarray, view: np.ndarray):
    """Per observation (n,): R (n, 3, 3), t (n, 3) of its view, R a and R b (n, 3) of its line (moment a,
    direction b) and the moment in the camera a_c = R a + [t]x R b (n, 3), from the "poses" and "lines" blocks."""
    poses = values["poses"]
    R = poses[:, :9].reshape(-1, 3, 3)[view]
    t = poses[view, 9:]
    L = lines_from_values(values["lines"])[line]
    Ra, Rb = np.einsum("nij,nj->ni", R, L[:, :3]), np.einsum("nij,nj->ni", R, L[:, 3:])
    return R, t, Ra, Rb, Ra + np.cross(t, Rb)


def _pixel_distances(q: np.ndarray, Jp: np.ndarray, a_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pixel residuals r = (qᵀ a_c) / |J_pᵀ a_c| (n,) of rays q (n, 3) with pixel Jacobians J_p (n, 3, 2) and
    camera moments a_c (n, 3) (module docstring), and dr/da_c (n, 3)."""
    s = np.einsum("ni,ni->n", q, a_c)
    g = np.einsum("nij,ni->nj", Jp, a_c)                                         # J_pᵀ a_c (n, 2)
    ng = np.linalg.norm(g, axis=1)
    return s / ng, q / ng[:, None] - (s / ng ** 3)[:, None] * np.einsum("nij,nj->ni", Jp, g)


def _line_and_pose_jacobians(dr: np.ndarray, x: np.ndarray, line: np.ndarray, moment) -> tuple[np.ndarray, np.ndarray]:
    """dr/d(line) (n, 1, 4) in the orthonormal update (eq. 18) and dr/d(pose) (n, 1, 6) [ω, δt] from dr/da_c
    (n, 1, 3) and the moments of :func:`_camera_moments`."""
    R, t, Ra, Rb, _ = moment
    U, W = orthonormal_from_vector(x)
    J_lines = dr @ np.concatenate([R, skew(t) @ R], axis=2) @ orthonormal_jacobian(U, W)[line]
    return J_lines, dr @ np.concatenate([-skew(Ra) - skew(t) @ skew(Rb), -skew(Rb)], axis=2)


class SphereLineEvaluator:
    """Residuals and Jacobians of the line observations: blocks "lines" (M, 11; 4 local) and "poses"."""

    def __init__(self, obs: RayObservations, residual: str = "pixel", row_offset: int = 0) -> None:
        if residual == "pixel" and obs.ray_jacobians is None:
            raise InputError("pixel residuals need the rays' pixel Jacobians (RayObservations.ray_jacobians)")
        self.obs, self.residual, self.row_offset = obs, residual, row_offset
        self.rows = row_offset + np.arange(obs.line.size)

    def __call__(self, values):
        obs = self.obs
        moment = _camera_moments(values, obs.line, obs.view)
        q, a_c = obs.rays, moment[-1]
        if self.residual == "pixel":
            r, dr = _pixel_distances(q, obs.ray_jacobians, a_c)
        else:
            s = np.einsum("ni,ni->n", q, a_c)
            na = np.linalg.norm(a_c, axis=1)
            c = np.clip(s / na, -1.0, 1.0)
            r = np.arcsin(c)
            n = a_c / na[:, None]
            dr = (q - c[:, None] * n) / (na * np.sqrt(np.maximum(1.0 - c * c, 1e-300)))[:, None]
        J_lines, J_poses = _line_and_pose_jacobians(dr[:, None, :], values["lines"], obs.line, moment)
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


@dataclass(frozen=True)
class LinePixels:
    """Measured edge pixels of 3D lines: line (n,) index into the lines, image (n,) index into the images of a
    :class:`core.optim.bundle.BundleProblem`, pixels (n, 2) px on the line's image curve."""

    line: np.ndarray
    image: np.ndarray
    pixels: np.ndarray

    def __post_init__(self) -> None:
        pixels = np.asarray(self.pixels, float)
        n = len(pixels)
        index = {name: np.asarray(getattr(self, name)) for name in ("line", "image")}
        for name, v in index.items():
            if v.shape != (n,) or not np.issubdtype(v.dtype, np.integer) or (n and v.min() < 0):
                raise InputError(f"line pixels: {name} must be (n,) integers >= 0 for n = {n} pixels, got "
                                 f"{v.shape} {v.dtype}")
            object.__setattr__(self, name, v.astype(np.int64))
        if pixels.shape != (n, 2) or n == 0 or not np.all(np.isfinite(pixels)):
            raise InputError(f"line pixels must be finite (n, 2) with n > 0, got {pixels.shape}")
        object.__setattr__(self, "pixels", pixels)


@dataclass(frozen=True)
class JointResult:
    """The joint adjustment of :func:`adjust_points_and_lines`: cameras (one per camera of the problem), poses
    R (V, 3, 3), t (V, 3) cam_from_world, points3d (P, 3), lines (L, 6) unit Plücker (world); point_inliers (M,)
    and line_inliers (n,) the observations of the last (squared) pass; rms_points_px over the point inliers' x
    and y residuals, rms_lines_px over the line inliers' pixel distances; line_residuals_px (n,) the pixel
    distance of every edge pixel; iterations; termination."""

    cameras: tuple[Camera, ...]
    R: np.ndarray
    t: np.ndarray
    points3d: np.ndarray
    lines: np.ndarray
    point_inliers: np.ndarray
    line_inliers: np.ndarray
    rms_points_px: float
    rms_lines_px: float
    line_residuals_px: np.ndarray
    iterations: int
    termination: str


class LinePixelEvaluator:
    """Pixel residuals (n,) of :class:`LinePixels` whose rays follow the intrinsics (module docstring), on rows
    ``row_offset`` + k, with the Jacobians of the blocks "lines", "poses" and the intrinsic blocks of
    ``points`` (a :class:`core.optim.bundle.BundleEvaluator`: its cameras, layout and shared model)."""

    def __init__(self, points: BundleEvaluator, obs: LinePixels, row_offset: int) -> None:
        problem = points.problem
        if obs.image.max() >= len(problem.poses):
            raise InputError(f"line pixel image index {int(obs.image.max())} out of range for "
                             f"{len(problem.poses)} images")
        self.points, self.obs, self.row_offset = points, obs, row_offset
        self.rows = row_offset + np.arange(len(obs.line))
        cam_of = problem.camera_index[obs.image]
        self.of_camera = [np.flatnonzero(cam_of == k) for k in range(len(problem.cameras))]

    def __call__(self, values, cameras: list[Camera]):
        obs, n = self.obs, len(self.obs.line)
        q, Jp = np.empty((n, 3)), np.empty((n, 3, 2))
        dq_dfull = [None] * len(cameras)
        for k, (cam, sel) in enumerate(zip(cameras, self.of_camera)):
            if len(sel):
                q[sel], dq = rays_with_jacobian(cam, obs.pixels[sel])
                Jp[sel] = -dq[:, :, -2:]
                dq_dfull[k] = dq
        moment = _camera_moments(values, obs.line, obs.image)
        a_c = moment[-1]
        r, dr = _pixel_distances(q, Jp, a_c)
        J_lines, J_poses = _line_and_pose_jacobians(dr[:, None, :], values["lines"], obs.line, moment)
        jac = {"lines": BlockJacobian(self.rows, obs.line, J_lines), "poses": BlockJacobian(self.rows, obs.image, J_poses)}
        ng = np.linalg.norm(np.einsum("nij,ni->nj", Jp, a_c), axis=1)
        dr_dq = (a_c / ng[:, None])[:, None, :]                                                     # (n, 1, 3)
        layout = self.points.intrinsic_layout()
        for name, k, idx in layout:
            cams = range(len(cameras)) if k < 0 else [k]
            rows, blocks = [], []
            for c in cams:
                sel = self.of_camera[c]
                if len(sel):
                    rows.append(self.rows[sel])
                    blocks.append(dr_dq[sel] @ dq_dfull[c][:, :, idx])
            jac[name] = BlockJacobian(np.concatenate(rows) if rows else np.zeros(0, np.int64),
                                      np.zeros(sum(len(b) for b in rows), np.int64),
                                      np.concatenate(blocks) if blocks else np.zeros((0, 1, len(idx))))
        return r, jac


def _weighted(J: BlockJacobian, rows: np.ndarray, w: np.ndarray) -> BlockJacobian:
    """J with the blocks of the rows ``rows`` (its rows, n = 1) scaled by w of those rows (0 drops them)."""
    return BlockJacobian(J.rows, J.items, J.blocks * w[J.rows - rows[0]][:, None, None])


def adjust_points_and_lines(problem: BundleProblem, line_pixels: LinePixels, lines0: np.ndarray,
                            options: BundleOptions = BundleOptions(),
                            reporter: Reporter = NULL_REPORTER) -> JointResult:
    """Joint ML adjustment of points, lines (orthonormal), poses and the intrinsics (module docstring).

    problem: the point problem (cameras, poses cam_from_world, points, observations, centre prior) as
    :func:`core.optim.bundle.bundle_adjust` takes it; line_pixels: the edge pixels of the lines ``lines0``
    (L, 6) Plücker (world), images indexing ``problem.poses``. ``options``: those of the point adjustment
    (loss and scale in px, frozen intrinsic groups and parameters, iterations, point iterations,
    refit_inliers); the robust loss applies to the point and the line residuals alike, the centre prior stays
    squared. An observation is an inlier of the refit when its error is within ``options.inlier_threshold``
    (a point needs two). Raises InputError for unusable input, EstimationError when the result is not finite.
    """
    lines0 = np.asarray(lines0, float)
    n_lines = int(line_pixels.line.max()) + 1
    if lines0.shape != (n_lines, 6) or not np.all(np.isfinite(lines0)):
        raise InputError(f"lines0 must be finite ({n_lines}, 6) for the observed lines, got {lines0.shape}")
    frozen_masks = [intrinsics_frozen_mask(c, options.freeze_intrinsics, options.freeze_params)
                    for c in problem.cameras]
    centre_free = any(np.any(~m[list(c.groups["centre"])]) for m, c in zip(frozen_masks, problem.cameras))
    points_eval = BundleEvaluator(problem, "pixel", problem.centre_prior if centre_free else None)
    M2, n_line = 2 * points_eval.n_obs, len(line_pixels.line)
    lines_eval = LinePixelEvaluator(points_eval, line_pixels, M2)
    start = points_eval.initial_values()
    blocks = [ParameterBlock("poses", start["poses"], 6, pose_plus, gauge_frozen_poses(problem, options))]
    for name, k, idx in points_eval.intrinsic_layout():
        blocks.append(ParameterBlock(name, start[name], frozen=frozen_masks[max(k, 0)][idx][None, :]))
    blocks += [ParameterBlock("points", start["points"]), line_block(lines0)]
    m = M2 + n_line + 2 * points_eval.n_prior
    line_weights = np.ones(n_line)

    def residual_fn(values):
        try:
            cams = points_eval.cameras_of(values)
        except CameraModelError:                 # a step left the model's parameter domain: rejected
            return np.full(m, np.inf), {}
        r_pts, jac = points_eval(values)
        if not jac:
            return np.full(m, np.inf), {}
        r_lin, jac_lin = lines_eval(values, cams)
        w = line_weights
        out = {"points": jac["points"], "lines": _weighted(jac_lin["lines"], lines_eval.rows, w)}
        for name in [b.name for b in blocks if b.name not in ("points", "lines")]:
            J = jac[name]
            prior_rows = J.rows >= M2              # the centre prior's rows follow the line rows
            J = BlockJacobian(np.where(prior_rows, J.rows + n_line, J.rows), J.items, J.blocks)
            size = len(values[name])
            out[name] = J.to_sparse(m, size) + _weighted(jac_lin[name], lines_eval.rows, w).to_sparse(m, size)
        return np.concatenate([r_pts[:M2], w * r_lin, r_pts[M2:]]), out

    lm_options = LMOptions(max_iterations=options.max_iterations, cost_tol=options.cost_tol,
                           step_tol=options.step_tol, gradient_tol=options.gradient_tol,
                           initial_lambda=options.initial_lambda, loss=LM_LOSS[options.loss],
                           loss_scale=options.loss_scale_px, linear_solver="schur", eliminate="points",
                           eliminate_iterations=options.point_iterations, robust_rows=M2 + n_line)
    refit = options.loss != "linear" and options.refit_inliers
    res = levenberg_marquardt(residual_fn, blocks, lm_options, SubReporter(reporter, 0.0, 0.7) if refit else reporter)
    values, iterations, termination = res.values, res.iterations, res.stop_reason
    point_in, line_in = _joint_inliers(points_eval, lines_eval, values, options)
    if refit:
        points_eval.weights = point_in.astype(float)
        line_weights[:] = line_in
        P = len(values["points"])
        few = np.bincount(points_eval.pt[point_in], minlength=P) < 2
        refit_blocks = [ParameterBlock(b.name, values[b.name], b.local_size, b.plus, few if b.name == "points"
                                       else b.frozen) for b in blocks]
        res = levenberg_marquardt(residual_fn, refit_blocks, replace(lm_options, loss="squared"),
                                  SubReporter(reporter, 0.7, 1.0))
        points_eval.weights = None
        line_weights[:] = 1.0
        values, iterations, termination = res.values, iterations + res.iterations, res.stop_reason
    cameras = tuple(points_eval.cameras_of(values))
    pixel_res = points_eval.errors(values, cameras)[0]
    line_res = lines_eval(values, list(cameras))[0]
    lines, R, t = lines_from_values(values["lines"]), values["poses"][:, :9].reshape(-1, 3, 3), values["poses"][:, 9:]
    if not (np.all(np.isfinite(lines)) and np.all(np.isfinite(t)) and np.all(np.isfinite(values["points"]))):
        raise EstimationError("the joint point and line bundle adjustment produced non-finite values")
    rms_points = float(np.sqrt(np.mean(pixel_res[point_in] ** 2))) if point_in.any() else float("inf")
    rms_lines = float(np.sqrt(np.mean(line_res[line_in] ** 2))) if line_in.any() else float("inf")
    reporter.update(1.0, f"joint point and line adjustment: {termination}, RMS points {rms_points:.3g} px, "
                         f"lines {rms_lines:.3g} px")
    return JointResult(cameras, R.copy(), t.copy(), values["points"].copy(), lines, point_in, line_in, rms_points,
                       rms_lines, line_res, iterations, termination)


def _joint_inliers(points_eval: BundleEvaluator, lines_eval: LinePixelEvaluator, values,
                   options: BundleOptions) -> tuple[np.ndarray, np.ndarray]:
    """(M,) point observations within the inlier threshold whose point has two of them, and (n,) edge pixels
    within it (:attr:`core.optim.bundle.BundleOptions.inlier_threshold`)."""
    cams = points_eval.cameras_of(values)
    reproj = np.linalg.norm(points_eval.errors(values, cams)[0], axis=1)
    thr = options.inlier_threshold
    ok = np.isfinite(reproj) & (reproj <= thr)
    ok &= (np.bincount(points_eval.pt[ok], minlength=len(values["points"])) >= 2)[points_eval.pt]
    r_lin = lines_eval(values, cams)[0]
    return ok, np.isfinite(r_lin) & (np.abs(r_lin) <= thr)

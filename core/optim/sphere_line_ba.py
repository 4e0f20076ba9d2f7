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

Weights of the edge pixels (``line_weighting="measured"``, :class:`LineNoise`). The point residuals count with
weight 1, i.e. in units of the points' noise; an edge pixel's residual is ML only when divided by its own noise
in those units. Its noise has two parts, measured on the data: one independent from pixel to pixel (the scatter
about the arc's own great circle) and one shared by all the pixels of an arc (the arc's circle off its line's
image: an edge displaced by blur or a lens the points see otherwise). n pixels of one arc then carry the
information of one great circle of variance pixel² / n + arc², not that of n independent pixels; each pixel is
weighted point / sqrt(pixel² + n arc²), so that the arc's weight in the adjustment is what it is worth.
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
from core.optim.line_params import line_block, line_values, lines_from_values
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
    distance of every edge pixel; iterations; termination; line_noise: the :class:`LineNoise` the edge pixels were
    weighted by (None: unit weights); converged: every pass stopped before its iteration cap (False: the robust
    pass reached it, the refit was not run and the values are not the joint optimum)."""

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
    line_noise: "LineNoise | None" = None
    converged: bool = True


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

    def rays(self, cameras: list[Camera]) -> tuple[np.ndarray, np.ndarray, list]:
        """The edge pixels' rays q (n, 3), pixel Jacobians J_p (n, 3, 2) and, per camera, dq/d(full params) of its
        pixels (None for a camera without any)."""
        obs, n = self.obs, len(self.obs.line)
        q, Jp = np.empty((n, 3)), np.empty((n, 3, 2))
        dq_dfull = [None] * len(cameras)
        for k, (cam, sel) in enumerate(zip(cameras, self.of_camera)):
            if len(sel):
                q[sel], dq = rays_with_jacobian(cam, obs.pixels[sel])
                Jp[sel] = -dq[:, :, -2:]
                dq_dfull[k] = dq
        return q, Jp, dq_dfull

    def __call__(self, values, cameras: list[Camera]):
        obs = self.obs
        q, Jp, dq_dfull = self.rays(cameras)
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


#: how :func:`adjust_points_and_lines` weighs the edge pixels' residuals against the points': "unit" (each pixel
#: as one point coordinate) or "measured" (:class:`LineNoise`, measured at the start and again before the refit)
LINE_WEIGHTINGS = ("unit", "measured")


def adjust_points_and_lines(problem: BundleProblem, line_pixels: LinePixels, lines0: np.ndarray,
                            options: BundleOptions = BundleOptions(),
                            reporter: Reporter = NULL_REPORTER, line_weighting: str = "unit") -> JointResult:
    """Joint ML adjustment of points, lines (orthonormal), poses and the intrinsics (module docstring).

    problem: the point problem (cameras, poses cam_from_world, points, observations, centre prior) as
    :func:`core.optim.bundle.bundle_adjust` takes it; line_pixels: the edge pixels of the lines ``lines0``
    (L, 6) Plücker (world), images indexing ``problem.poses``. ``options``: those of the point adjustment
    (loss and scale in px, frozen intrinsic groups and parameters, iterations, point iterations,
    refit_inliers); the robust loss applies to the point and the line residuals alike, the centre prior stays
    squared. An observation is an inlier of the refit when its error is within ``options.inlier_threshold``
    (a point needs two). ``line_weighting`` (:data:`LINE_WEIGHTINGS`): "measured" weighs each edge pixel by
    the noise of the lines against the points' (:func:`measure_line_noise`): at the start (the points at the
    points-only result, the edge pixels with the lines and poses adjusted to them alone,
    :func:`_lines_with_their_poses`) for the robust pass, at the robust pass's result for the refit, using of
    each arc the pixels :meth:`LineNoise.subset` keeps; the result's ``line_noise`` is the last measurement.
    A robust pass that reaches ``options.max_iterations`` is not refitted (the result says ``converged=False``:
    from the points' optimum, lines that agree with the points converge in a few iterations, lines that pull
    them away do not, and their refit would cost as much again for a result that is not kept).
    Raises InputError for unusable input, EstimationError when the result is not finite.
    """
    if line_weighting not in LINE_WEIGHTINGS:
        raise InputError(f"line_weighting must be one of {LINE_WEIGHTINGS}, got {line_weighting!r}")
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
    full_eval, subset, noise = lines_eval, np.arange(n_line), None
    if line_weighting == "measured":
        start_values = {b.name: b.values for b in blocks}
        noise = measure_line_noise(points_eval, full_eval, start_values, options,
                                   _lines_with_their_poses(points_eval, full_eval, start_values))
        subset = noise.subset(line_pixels)
        lines_eval = LinePixelEvaluator(points_eval, LinePixels(line_pixels.line[subset], line_pixels.image[subset],
                                                                line_pixels.pixels[subset]), M2)
        n_line = len(subset)
    m = M2 + n_line + 2 * points_eval.n_prior
    line_weights = np.ones(n_line) if noise is None else noise.pixel_weights(lines_eval.obs)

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
    converged = res.stop_reason != "max_iterations"
    point_in, line_in = _joint_inliers(points_eval, full_eval, values, options)
    if refit and converged:
        if noise is not None:
            noise = measure_line_noise(points_eval, full_eval, values, options)
        points_eval.weights = point_in.astype(float)
        line_weights[:] = line_in[subset] * (1.0 if noise is None else noise.pixel_weights(lines_eval.obs))
        P = len(values["points"])
        few = np.bincount(points_eval.pt[point_in], minlength=P) < 2
        refit_blocks = [ParameterBlock(b.name, values[b.name], b.local_size, b.plus, few if b.name == "points"
                                       else b.frozen) for b in blocks]
        res = levenberg_marquardt(residual_fn, refit_blocks, replace(lm_options, loss="squared"),
                                  SubReporter(reporter, 0.7, 1.0))
        points_eval.weights = None
        line_weights[:] = 1.0
        values, iterations, termination = res.values, iterations + res.iterations, res.stop_reason
        converged = res.stop_reason != "max_iterations"
    cameras = tuple(points_eval.cameras_of(values))
    pixel_res = points_eval.errors(values, cameras)[0]
    line_res = full_eval(values, list(cameras))[0]
    lines, R, t = lines_from_values(values["lines"]), values["poses"][:, :9].reshape(-1, 3, 3), values["poses"][:, 9:]
    if not (np.all(np.isfinite(lines)) and np.all(np.isfinite(t)) and np.all(np.isfinite(values["points"]))):
        raise EstimationError("the joint point and line bundle adjustment produced non-finite values")
    rms_points = float(np.sqrt(np.mean(pixel_res[point_in] ** 2))) if point_in.any() else float("inf")
    rms_lines = float(np.sqrt(np.mean(line_res[line_in] ** 2))) if line_in.any() else float("inf")
    reporter.update(1.0, f"joint point and line adjustment: {termination}, RMS points {rms_points:.3g} px, "
                         f"lines {rms_lines:.3g} px")
    return JointResult(cameras, R.copy(), t.copy(), values["points"].copy(), lines, point_in, line_in, rms_points,
                       rms_lines, line_res, iterations, termination, noise, converged)


def _residuals_and_inliers(points_eval: BundleEvaluator, lines_eval: LinePixelEvaluator, values,
                           options: BundleOptions):
    """The point residuals (M, 2) px, the edge pixels' residuals (n,) px, the point observations (M,) within the
    inlier threshold whose point has two of them and the edge pixels (n,) within it
    (:attr:`core.optim.bundle.BundleOptions.inlier_threshold`), at ``values``."""
    cams = points_eval.cameras_of(values)
    point_res = points_eval.errors(values, cams)[0]
    reproj = np.linalg.norm(point_res, axis=1)
    thr = options.inlier_threshold
    ok = np.isfinite(reproj) & (reproj <= thr)
    ok &= (np.bincount(points_eval.pt[ok], minlength=len(values["points"])) >= 2)[points_eval.pt]
    r_lin = lines_eval(values, cams)[0]
    return point_res, r_lin, ok, np.isfinite(r_lin) & (np.abs(r_lin) <= thr)


def _joint_inliers(points_eval: BundleEvaluator, lines_eval: LinePixelEvaluator, values,
                   options: BundleOptions) -> tuple[np.ndarray, np.ndarray]:
    """(M,) point observations and (n,) edge pixels within the inlier threshold (:func:`_residuals_and_inliers`)."""
    return _residuals_and_inliers(points_eval, lines_eval, values, options)[2:]


@dataclass(frozen=True)
class LineNoise:
    """The noise of the edge pixels measured against the points' (px), which weighs them in the joint adjustment.

    point_px: the points' per-axis residual standard deviation (their sum of squares over N - d, N the inlier
    residuals, d = 3 per point and 6 per pose); pixel_px: the scatter of an arc's edge pixels about the arc's own
    great circle (fitted to them, 2 parameters per arc): the part independent from pixel to pixel; arc_px: the
    error an arc's pixels share (its own great circle off the image of its 3D line beyond what pixel_px explains,
    e.g. an edge displaced by blur or a lens the points do not see the same way), from the arcs' distances to
    their lines over 2 K - 4 L degrees of freedom (K arcs, L lines): the independent part adds pixel_px² to each
    of them, the shared one, an offset of the arc's curve (the model the weights assume), n arc_px² to one of an
    arc's two (per degree of freedom n̄ arc_px² / 2, n̄ the mean pixels of an arc). n pixels of an arc are then
    worth one measurement of variance pixel_px² / n + arc_px² of its great circle, so each pixel's residual is
    weighted
    point_px / sqrt(pixel_px² + n arc_px²) against the points' (:meth:`pixel_weights`; 1 where the edge pixels
    show no noise or the points have no degrees of freedom left). arcs: the arcs (line, image) measured, dof_arcs
    their 2 K - 4 L, dof_points the points' N - d."""

    point_px: float
    pixel_px: float
    arc_px: float
    arcs: int
    dof_arcs: int
    dof_points: int

    def pixels_per_arc(self, n: np.ndarray) -> np.ndarray:
        """The fewest pixels (K,) of arcs of n (K,) pixels worth :data:`ARC_INFORMATION` of the n: k with
        pixel² / k + arc² <= (pixel² / n + arc²) / ARC_INFORMATION (at least MIN_ARC_PIXELS, at most n)."""
        n = np.asarray(n, np.int64)
        p2, a2 = self.pixel_px ** 2, self.arc_px ** 2
        room = (p2 / np.maximum(n, 1) + a2) / ARC_INFORMATION - a2
        k = np.ceil(p2 / np.where(room > 0, room, 1.0)) if p2 > 0 else np.zeros(len(n))
        return np.minimum(n, np.maximum(k.astype(np.int64), MIN_ARC_PIXELS))

    def subset(self, pixels: LinePixels) -> np.ndarray:
        """Indices of the edge pixels the adjustment uses: of each arc (its pixels in their order, e.g. along it)
        :meth:`pixels_per_arc` of them, evenly spread."""
        arc = arc_index(pixels)
        n = np.bincount(arc)
        order = np.argsort(arc, kind="stable")
        rank = np.empty(len(arc), np.int64)
        rank[order] = np.arange(len(arc)) - np.searchsorted(arc[order], arc[order])
        k = self.pixels_per_arc(n)[arc]
        span = np.maximum(n[arc] - 1, 1)
        step = np.maximum(k - 1, 1)
        nearest = np.rint(np.rint(rank * step / span) * span / step).astype(np.int64)
        return np.flatnonzero((nearest == rank) | (k >= n[arc]))

    def pixel_weights(self, pixels: LinePixels) -> np.ndarray:
        """Weights (n,) of edge pixels against the point residuals: point_px / sqrt(pixel_px² + k arc_px²), k the
        pixels of its arc among ``pixels``."""
        arc = arc_index(pixels)
        sd = np.sqrt(self.pixel_px ** 2 + np.bincount(arc)[arc] * self.arc_px ** 2)
        if self.dof_points > 0 and np.all(sd > 0):
            return self.point_px / sd
        return np.ones(len(arc))

    def record(self, pixels: LinePixels | None = None) -> dict:
        """JSON numbers of the measurement (and, given the edge pixels, the pixels used per arc and the weights)."""
        out = {"point_noise_px": self.point_px, "line_pixel_noise_px": self.pixel_px,
               "line_arc_noise_px": self.arc_px, "arcs": self.arcs, "dof_arcs": self.dof_arcs}
        if pixels is not None:
            used = self.subset(pixels)
            w = self.pixel_weights(LinePixels(pixels.line[used], pixels.image[used], pixels.pixels[used]))
            out.update(line_pixels_used=int(len(used)), line_pixels=int(len(pixels.line)),
                       line_weight_median=float(np.median(w)), line_weight_min=float(w.min()),
                       line_weight_max=float(w.max()))
        return out


#: an arc's noise is measured from arcs of at least this many inlier edge pixels (its own great circle has 2), and
#: the joint adjustment uses at least this many of an arc's pixels
MIN_ARC_PIXELS = 4
#: the joint adjustment uses the fewest pixels of an arc that carry this fraction of the information of all of them
#: (:meth:`LineNoise.pixels_per_arc`): with an error shared along the arc, more pixels add little
ARC_INFORMATION = 0.9


def arc_index(pixels: LinePixels) -> np.ndarray:
    """The arc (n,) of each edge pixel: one number per (line, image) pair."""
    return np.unique(np.column_stack([pixels.line, pixels.image]), axis=0, return_inverse=True)[1].ravel()


#: the adjustment of the lines with the poses that the noise is first measured at (:func:`_lines_with_their_poses`)
START_LM = LMOptions(max_iterations=30, cost_tol=1e-5)


def _lines_with_their_poses(points_eval: BundleEvaluator, lines_eval: LinePixelEvaluator, values) -> dict:
    """``values`` with the lines and the poses adjusted to the edge pixels alone, the lens held
    (:func:`bundle_adjust_sphere_lines`): where the lines' noise is first measured, so that the poses' errors
    from the points do not count as the lines' (a pose off moves every arc of its view)."""
    obs = lines_eval.obs
    q, Jp, _ = lines_eval.rays(points_eval.cameras_of(values))
    poses = values["poses"]
    R, t = poses[:, :9].reshape(-1, 3, 3), poses[:, 9:]
    try:
        ba = bundle_adjust_sphere_lines(R, t, RayObservations(obs.line, obs.image, q, Jp),
                                        lines_from_values(values["lines"]), SphereLineBAOptions(lm=START_LM))
    except (InputError, EstimationError):           # no baseline for the gauge: the poses as they are
        return dict(values)
    return dict(values, poses=_pose_values(ba.R, ba.t), lines=line_values(ba.lines))


def measure_line_noise(points_eval: BundleEvaluator, lines_eval: LinePixelEvaluator, values,
                       options: BundleOptions, line_values_at: dict | None = None) -> LineNoise:
    """:class:`LineNoise` of the points at ``values`` and of the edge pixels at ``line_values_at`` (default
    ``values``; their inliers only).

    Each arc's own great circle is the smallest eigenvector of Σ q qᵀ / s² over its pixels' rays q, s = |J_pᵀ n|
    the pixel scale of the line's plane n there (the pixel residual of :func:`_pixel_distances` made linear)."""
    point_res, r_lin, point_in, line_in = _residuals_and_inliers(points_eval, lines_eval, values, options)
    values_lines = values if line_values_at is None else line_values_at
    if line_values_at is not None:
        _, r_lin, _, line_in = _residuals_and_inliers(points_eval, lines_eval, values_lines, options)
    n_points = int(np.sum(np.bincount(points_eval.pt[point_in], minlength=len(values["points"])) >= 2))
    N_pts = 2 * int(point_in.sum())
    dof_pts = N_pts - 3 * n_points - 6 * len(values["poses"])
    point_px = float(np.sqrt(np.sum(point_res[point_in] ** 2) / dof_pts)) if dof_pts > 0 else 0.0
    obs = lines_eval.obs
    q, Jp, _ = lines_eval.rays(points_eval.cameras_of(values_lines))
    a_c = _camera_moments(values_lines, obs.line, obs.image)[-1]
    a_c = a_c / np.linalg.norm(a_c, axis=1, keepdims=True)
    arc = arc_index(obs)
    G = int(arc.max()) + 1 if len(arc) else 0
    use = line_in.copy()
    count = np.bincount(arc[use], minlength=G)
    use &= (count >= MIN_ARC_PIXELS)[arc]
    scale = np.linalg.norm(np.einsum("nij,ni->nj", Jp, a_c), axis=1)
    qs = q[use] / scale[use, None]
    C = np.zeros((G, 9))
    outer = np.einsum("ni,nj->nij", qs, qs).reshape(-1, 9)
    for c in range(9):
        C[:, c] = np.bincount(arc[use], weights=outer[:, c], minlength=G)
    measured = count >= MIN_ARC_PIXELS
    own = np.zeros((G, 3))
    own[measured] = np.linalg.eigh(C[measured].reshape(-1, 3, 3))[1][:, :, 0]
    n_own = own[arc[use]]
    r_own = np.einsum("ni,ni->n", q[use], n_own) / np.linalg.norm(np.einsum("nij,ni->nj", Jp[use], n_own), axis=1)
    s_own = np.bincount(arc[use], weights=r_own ** 2, minlength=G)
    s_line = np.bincount(arc[use], weights=r_lin[use] ** 2, minlength=G)
    dof_pixels = int(np.sum(count[measured] - 2))
    pixel_px = float(np.sqrt(np.sum(s_own) / dof_pixels)) if dof_pixels > 0 else 0.0
    line_of_arc = np.zeros(G, np.int64)
    line_of_arc[arc] = obs.line
    arcs_per_line = np.bincount(line_of_arc[measured], minlength=int(obs.line.max()) + 1)
    K = int(np.sum(arcs_per_line[arcs_per_line >= 2]))
    dof_arcs = 2 * K - 4 * int(np.sum(arcs_per_line >= 2))
    arc_px = 0.0
    if dof_arcs > 0:
        several = measured & (arcs_per_line[line_of_arc] >= 2)
        per_dof = float(np.sum(np.maximum(s_line - s_own, 0.0)[several])) / dof_arcs   # pixel_px² + n̄ arc_px² / 2
        arc_px = float(np.sqrt(max(0.0, 2.0 * (per_dof - pixel_px ** 2) / np.mean(count[several]))))
    return LineNoise(point_px, pixel_px, arc_px, int(measured.sum()), int(dof_arcs), int(dof_pts))

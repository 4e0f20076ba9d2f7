"""Line bundle adjustment (Bartoli & Sturm §5): NLIN (lines only, cameras fixed) and MLE (lines and cameras).

The cost is the reprojection error of eqs. 2–3: for every line j seen in view i, the perpendicular pixel
distances of the two measured endpoints to the reprojected line l = P̃_i L_j (eqs. 1, 7). Lines are optimised
in the orthonormal representation with the 4-parameter update of Table 4 (Jacobian eq. 18); residuals are
differentiated analytically through l: dd/dl, dl/dL = P̃ and dl/dP (l = cof(P̄) a + p x (P̄ b), eq. 7).

Cameras for MLE:
* "metric": P_i = K_i R_i [I | -C_i], K_i = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (5 intrinsics per view),
  R_i updated as R <- exp([δ]x) R, centres C_i Euclidean. With free intrinsics per view this spans all
  finite cameras, so the whole 15-dimensional projective ambiguity is a gauge; it is left to the LM damping
  during the iterations and the similarity part is restored afterwards (the first camera's rotation and
  centre and the distance of the first two centres are those of the input). Freezing parameters instead made
  LM crawl (measured on 12 views x 60 lines: 59 iterations freezing 7, 200+ freezing 15, 20 freezing none).
  Projection matrices are decomposed by RQ with det R = +1; a data set given in a reflected frame
  (negative depths, e.g. VGG model_house, corridor) is handled by P' = P diag(-1, -1, -1, 1), X' = -X.
  With ``shared_intrinsics`` one K (5 parameters, its own block) serves all views: the parametrisation is
  then a metric reconstruction and the gauge a similarity (7), again left to the damping and restored.
* Lines may be constrained (§5.3's table, :mod:`core.optim.line_params`) in NLIN and MLE.
* "projective": P_i as a unit 12-vector updated in its 11-dimensional tangent space; the first camera is
  frozen and the remaining 4-dimensional projective gauge is left to the LM damping.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from core.errors import EstimationError, InputError
from core.geometry.lines import finite_segments, line_projection_matrix, orthonormal_from_vector, orthonormal_jacobian
from core.geometry.rotations import skew
from core.jobs import NULL_REPORTER, Reporter
from core.optim.line_params import check_constraints, is_constrained, line_block, lines_from_values
from core.optim.lm import BlockJacobian, LMOptions, LMResult, ParameterBlock, levenberg_marquardt

CAMERA_MODELS = ("metric", "projective")
REFLECTION = np.diag([-1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class LineBAOptions:
    """camera_model: "metric" or "projective"; shared_intrinsics (metric only): one K for all views;
    line_constraints: a name of :data:`core.optim.line_params.LINE_CONSTRAINTS` for all lines or one per line
    (§5.3's constrained cases; with a constraint the metric result is not mapped back to the input's
    similarity gauge, which would rotate and scale the constrained lines)."""

    camera_model: str = "metric"
    lm: LMOptions = field(default_factory=lambda: LMOptions(max_iterations=200, cost_tol=1e-7))
    shared_intrinsics: bool = False
    line_constraints: str | tuple[str, ...] = "free"

    def __post_init__(self) -> None:
        if self.camera_model not in CAMERA_MODELS:
            raise InputError(f"camera_model must be one of {CAMERA_MODELS}, got {self.camera_model!r}")
        if self.shared_intrinsics and self.camera_model != "metric":
            raise InputError("shared_intrinsics needs camera_model='metric'")
        check_constraints(self.line_constraints)


@dataclass(frozen=True)
class LineBAResult:
    """Lines (M, 6) unit Plücker, cameras P (V, 3, 4), RMS reprojection error over all endpoints (px)."""

    lines: np.ndarray
    P: np.ndarray
    rms_px: float
    iterations: int
    seconds: float
    lm: LMResult
    reflected: bool = False


# ---- observations and residuals ------------------------------------------------------------------

@dataclass(frozen=True)
class _Observations:
    line: np.ndarray     # (n,)
    view: np.ndarray     # (n,)
    points: np.ndarray   # (n, 2, 2) measured endpoints


def _observations(segments: np.ndarray, visible: np.ndarray) -> _Observations:
    line, view = np.nonzero(visible)
    return _Observations(line, view, segments[line, view].reshape(-1, 2, 2))


def _distances_and_dl(l: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances d (n, 2) of endpoints (n, 2, 2) to lines l (n, 3), and dd/dl (n, 2, 3)."""
    n = np.hypot(l[:, 0], l[:, 1])[:, None]
    d = (points[..., 0] * l[:, None, 0] + points[..., 1] * l[:, None, 1] + l[:, None, 2]) / n
    dd = np.empty(d.shape + (3,))
    dd[..., 0] = points[..., 0] / n - d * l[:, None, 0] / n ** 2
    dd[..., 1] = points[..., 1] / n - d * l[:, None, 1] / n ** 2
    dd[..., 2] = 1.0 / n
    return d, dd


def line_image_jacobian_wrt_camera(P: np.ndarray, L: np.ndarray) -> np.ndarray:
    """d(P̃ L)/d vec(P) (n, 3, 12) (row-major vec) for cameras (n, 3, 4) and lines (n, 6).

    l = cof(P̄) a + p x (P̄ b): the cofactor rows are r2 x r3, r3 x r1, r1 x r2 of the rows r_k of P̄.
    """
    a, b = L[:, :3], L[:, 3:]
    rows, p = P[:, :, :3], P[:, :, 3]
    m = np.einsum("nij,nj->ni", rows, b)
    J = np.zeros((P.shape[0], 3, 3, 4))
    eye = np.eye(3)
    for r in range(3):
        J[:, (r - 1) % 3, r, :3] += np.cross(rows[:, (r + 1) % 3], a)
        J[:, (r + 1) % 3, r, :3] += np.cross(a, rows[:, (r + 2) % 3])
        J[:, :, r, :3] += np.cross(p, eye[r])[:, :, None] * b[:, None, :]
        J[:, :, r, 3] = np.cross(eye[r], m)
    return J.reshape(-1, 3, 12)


def _line_block_jacobian(obs, dd, Pt_obs, x_lines) -> BlockJacobian:
    U, W = orthonormal_from_vector(x_lines)
    Jo = orthonormal_jacobian(U, W)[obs.line]                      # (n, 6, 4)
    blocks = dd @ (Pt_obs @ Jo)                                    # (n, 2, 4)
    return BlockJacobian(2 * np.arange(obs.line.size), obs.line, blocks)


def _rms(residuals: np.ndarray) -> float:
    return float(np.sqrt(np.mean(residuals ** 2))) if residuals.size else 0.0


def _check(P, segments, visible, lines0):
    P = np.asarray(P, float)
    segments = np.asarray(segments, float)
    visible = np.asarray(visible, bool)
    lines0 = np.asarray(lines0, float)
    M, V = visible.shape
    if P.shape != (V, 3, 4) or segments.shape != (M, V, 4) or lines0.shape != (M, 6):
        raise InputError(f"inconsistent shapes: P {P.shape}, segments {segments.shape}, visible {visible.shape}, "
                         f"lines {lines0.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(lines0)) and np.all(np.isfinite(segments[visible]))):
        raise InputError("non-finite cameras, lines or visible segments")
    return P, segments, visible, lines0


# ---- NLIN ------------------------------------------------------------------------------------------

def refine_lines(P: np.ndarray, segments: np.ndarray, visible: np.ndarray, lines0: np.ndarray,
                 options: LMOptions = LMOptions(max_iterations=100, cost_tol=1e-7),
                 reporter: Reporter = NULL_REPORTER, constraints: str | tuple[str, ...] = "free") -> LineBAResult:
    """NLIN: minimise the reprojection error (eq. 3) over every line's orthonormal representation, cameras fixed.

    P (V, 3, 4), segments (M, V, 4), visible (M, V), lines0 (M, 6) initial Plücker lines (e.g. from QLIN2);
    constraints: §5.3's constrained cases (:mod:`core.optim.line_params`), one name or one per line.
    """
    P, segments, visible, lines0 = _check(P, segments, visible, lines0)
    obs = _observations(segments, visible)
    Pt_obs = line_projection_matrix(P)[obs.view]

    def residual_fn(values):
        x = values["lines"]
        L = lines_from_values(x)[obs.line]
        d, dd = _distances_and_dl(np.einsum("nij,nj->ni", Pt_obs, L), obs.points)
        return d.ravel(), {"lines": _line_block_jacobian(obs, dd, Pt_obs, x)}

    res = levenberg_marquardt(residual_fn, [line_block(lines0, constraints)], options, reporter)
    lines = lines_from_values(res.values["lines"])
    return LineBAResult(lines, P.copy(), _rms(res.residuals), res.iterations, res.seconds, res)


# ---- cameras ---------------------------------------------------------------------------------------

def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K (V, 3, 3) upper triangular with positive diagonal and K[2, 2] = 1, R (V, 3, 3) in SO(3), t (V, 3) with
    P ~ K [R | t] (the overall sign of P is chosen to make det R = +1)."""
    P = np.asarray(P, float)
    Ks, Rs, ts = [], [], []
    for Pi in P:      # per view (few views): scipy's RQ is not batched
        if abs(np.linalg.det(Pi[:, :3])) < 1e-300:
            raise EstimationError("a camera matrix has a singular left 3x3 block: not a finite camera")
        if np.linalg.det(Pi[:, :3]) < 0:
            Pi = -Pi
        K, R = scipy.linalg.rq(Pi[:, :3])
        D = np.diag(np.sign(np.diag(K)))
        K, R = K @ D, D @ R
        t = np.linalg.solve(K, Pi[:, 3])
        Ks.append(K / K[2, 2])
        Rs.append(R)
        ts.append(t)
    return np.array(Ks), np.array(Rs), np.array(ts)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """exp([w]x) (n, 3, 3) for rotation vectors (n, 3)."""
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    Wx = skew(w)
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    A = np.where(small, 1.0 - theta ** 2 / 6.0, np.sin(th) / th)
    B = np.where(small, 0.5 - theta ** 2 / 24.0, (1.0 - np.cos(th)) / th ** 2)
    return np.eye(3) + A * Wx + B * (Wx @ Wx)


def _metric_unpack(x: np.ndarray):
    """K (V, 3, 3), R (V, 3, 3), centres C (V, 3) from the storage (V, 17) = (fx, s, cx, fy, cy, R, C)."""
    fx, s, cx, fy, cy = x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 4]
    K = np.zeros((x.shape[0], 3, 3))
    K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2], K[:, 2, 2] = fx, s, cx, fy, cy, 1.0
    return K, x[:, 5:14].reshape(-1, 3, 3), x[:, 14:17]


def _metric_pack(K, R, C) -> np.ndarray:
    intr = np.stack([K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2]], axis=1)
    return np.concatenate([intr, R.reshape(-1, 9), C], axis=1)


def _metric_plus(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Local update (δK (5), δR (3): R <- exp([δR]x) R, δC (3): C <- C + δC)."""
    K, R, C = _metric_unpack(x)
    out = x.copy()
    out[:, :5] += delta[:, :5]
    out[:, 5:14] = (_rodrigues(delta[:, 5:8]) @ R).reshape(-1, 9)
    out[:, 14:17] = C + delta[:, 8:11]
    return out


def _similarity_gauge(C: np.ndarray) -> np.ndarray:
    """Frozen local coordinates (V, 6) fixing a similarity: pose 0 and the coordinate of centre 1 along which
    it is farthest from centre 0 (the scale)."""
    frozen = np.zeros((C.shape[0], 6), bool)
    frozen[0] = True
    frozen[1, 3 + int(np.argmax(np.abs(C[1] - C[0])))] = True
    return frozen


def _pose_plus(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Local update of rotation and centre only (δR (3), δC (3)); the intrinsics are a separate block."""
    return _metric_plus(x, np.concatenate([np.zeros((x.shape[0], 5)), delta], axis=1))


def _metric_P_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P = K R [I | -C] (V, 3, 4) and dvec(P)/d(local) (V, 12, 11) for the metric parametrisation."""
    K, R, C = _metric_unpack(x)
    V = x.shape[0]
    IC = np.concatenate([np.tile(np.eye(3), (V, 1, 1)), -C[:, :, None]], axis=2)   # [I | -C]
    Mx = R @ IC                                                                   # [R | t]
    P = K @ Mx
    J = np.zeros((V, 3, 4, 11))
    J[:, 0, :, 0] = Mx[:, 0]            # fx
    J[:, 0, :, 1] = Mx[:, 1]            # skew
    J[:, 0, :, 2] = Mx[:, 2]            # cx
    J[:, 1, :, 3] = Mx[:, 1]            # fy
    J[:, 1, :, 4] = Mx[:, 2]            # cy
    eye = np.eye(3)
    KR = K @ R
    for j in range(3):
        J[:, :, :, 5 + j] = K @ skew(eye[j]) @ Mx
        J[:, :, 3, 8 + j] = -KR[:, :, j]
    return P, J.reshape(V, 12, 11)


def _tangent_basis(x: np.ndarray) -> np.ndarray:
    """Orthonormal bases (V, 12, 11) of the tangent spaces of unit 12-vectors x (V, 12) (Householder)."""
    e = np.zeros_like(x)
    e[:, 0] = 1.0
    v = x - np.sign(x[:, :1] + (x[:, :1] == 0)) * e
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    H = np.eye(12) - 2.0 * v[:, :, None] * v[:, None, :]          # H e1 = ±x
    return H[:, :, 1:]


def _projective_plus(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    y = x + np.einsum("vij,vj->vi", _tangent_basis(x), delta)
    return y / np.linalg.norm(y, axis=1, keepdims=True)


def _median_depth_sign(R: np.ndarray, t: np.ndarray, points: np.ndarray, view: np.ndarray) -> float:
    """Median sign of the depths (R X + t)_3 of points (n, 3) in their views (n,) (det R = +1 cameras)."""
    depth = np.einsum("ni,ni->n", R[view][:, 2], points) + t[view][:, 2]
    return float(np.median(np.sign(depth)))


# ---- MLE ------------------------------------------------------------------------------------------

def bundle_adjust_lines(P: np.ndarray, segments: np.ndarray, visible: np.ndarray, lines0: np.ndarray,
                        options: LineBAOptions = LineBAOptions(),
                        reporter: Reporter = NULL_REPORTER) -> LineBAResult:
    """MLE: minimise the reprojection error (eq. 2) over lines (orthonormal) and cameras together.

    P (V, 3, 4) initial cameras, segments (M, V, 4), visible (M, V), lines0 (M, 6) initial lines (QLIN2).
    Returns lines and cameras in the input frame.
    """
    P, segments, visible, lines0 = _check(P, segments, visible, lines0)
    M, V = visible.shape
    if V < 2:
        raise InputError("bundle adjustment needs at least 2 views")
    obs = _observations(segments, visible)
    rows = 2 * np.arange(obs.line.size)
    reflected = False
    if options.camera_model == "metric":
        K, R, t = decompose_projection(P)
        seg3d = finite_segments(P, lines0, segments, visible)
        mid = 0.5 * (seg3d[:, :3] + seg3d[:, 3:])
        if _median_depth_sign(R, t, mid[obs.line], obs.view) < 0:
            reflected = True
            P = P @ REFLECTION
            lines0 = lines0 * np.array([1, 1, 1, -1, -1, -1.0])
            K, R, t = decompose_projection(P)
        C = -np.einsum("vji,vj->vi", R, t)
        cam_values = _metric_pack(K, R, C)
        if options.shared_intrinsics:
            cam_values[:, :5] = cam_values[:, :5].mean(axis=0)
            blocks = [ParameterBlock("cameras", cam_values, 6, _pose_plus, _similarity_gauge(C)),
                      ParameterBlock("intrinsics", cam_values[:1, :5], 5)]
        else:
            blocks = [ParameterBlock("cameras", cam_values, 11, _metric_plus)]   # gauge: see the module docstring

        def metric_values(values):
            x = values["cameras"]
            if options.shared_intrinsics:
                x = x.copy()
                x[:, :5] = values["intrinsics"][0]
            return x

        def cameras(values):
            return _metric_P_and_jacobian(metric_values(values))
    else:
        x0 = P.reshape(V, 12) / np.linalg.norm(P.reshape(V, 12), axis=1, keepdims=True)
        frozen = np.zeros(V, bool)
        frozen[0] = True
        blocks = [ParameterBlock("cameras", x0, 11, _projective_plus, frozen)]

        def cameras(values):
            x = values["cameras"]
            return x.reshape(V, 3, 4), _tangent_basis(x)

    def residual_fn(values):
        Pc, dP = cameras(values)
        xl = values["lines"]
        L = lines_from_values(xl)[obs.line]
        P_obs = Pc[obs.view]
        Pt_obs = line_projection_matrix(P_obs)
        d, dd = _distances_and_dl(np.einsum("nij,nj->ni", Pt_obs, L), obs.points)
        jacobians = {"lines": _line_block_jacobian(obs, dd, Pt_obs, xl)}
        jc = dd @ (line_image_jacobian_wrt_camera(P_obs, L) @ dP[obs.view])
        if options.shared_intrinsics:
            jacobians["cameras"] = BlockJacobian(rows, obs.view, jc[..., 5:])
            jacobians["intrinsics"] = BlockJacobian(rows, np.zeros_like(obs.view), jc[..., :5])
        else:
            jacobians["cameras"] = BlockJacobian(rows, obs.view, jc)
        return d.ravel(), jacobians

    res = levenberg_marquardt(residual_fn, [line_block(lines0, options.line_constraints), *blocks], options.lm,
                              reporter)
    lines = lines_from_values(res.values["lines"])
    P_out = cameras(res.values)[0]
    if options.camera_model == "metric" and not is_constrained(options.line_constraints):
        P_out, lines = _restore_similarity_gauge(cam_values, metric_values(res.values), lines)
    if reflected:
        P_out = P_out @ REFLECTION
        lines = lines * np.array([1, 1, 1, -1, -1, -1.0])
    if not (np.all(np.isfinite(lines)) and np.all(np.isfinite(P_out))):
        raise EstimationError("line bundle adjustment produced non-finite values")
    return LineBAResult(lines, P_out, _rms(res.residuals), res.iterations, res.seconds, res, reflected)


def _restore_similarity_gauge(x_initial: np.ndarray, x_final: np.ndarray, lines: np.ndarray):
    """Map the metric result by the similarity X' = s Q X + τ that restores the first camera's rotation and
    centre and the distance between the first two centres of the initial cameras: cameras (V, 3, 4) and
    lines (M, 6) in the frame of the input. A camera K R [I | -C] becomes K R Qᵀ [I | -(s Q C + τ)] and a line
    (a | b) becomes (s Q a + [τ]x Q b | Q b) (from eq. 4)."""
    _, R_i, C_i = _metric_unpack(x_initial)
    K, R, C = _metric_unpack(x_final)
    Q = R_i[0].T @ R[0]
    dist_i, dist = np.linalg.norm(C_i[1] - C_i[0]), np.linalg.norm(C[1] - C[0])
    s = dist_i / dist if dist > 0 and dist_i > 0 else 1.0
    tau = C_i[0] - s * Q @ C[0]
    x = _metric_pack(K, R @ Q.T, s * C @ Q.T + tau)
    a, b = lines[:, :3] @ Q.T, lines[:, 3:] @ Q.T
    mapped = np.concatenate([s * a + np.cross(tau, b), b], axis=1)
    return _metric_P_and_jacobian(x)[0], mapped / np.linalg.norm(mapped, axis=1, keepdims=True)


def camera_parameter_count(camera_model: str, n_views: int, shared_intrinsics: bool = False) -> int:
    """Effective free camera parameters (for the bound σ sqrt((N - d) / N), d = 4 M + this): 11 V - 15 for
    both models, since with five free intrinsics per view the metric cameras also span all finite cameras
    and the reconstruction is defined up to a projective transformation; with shared intrinsics
    6 V + 5 - 7 (poses, one K, minus a similarity)."""
    if camera_model not in CAMERA_MODELS:
        raise InputError(f"camera_model must be one of {CAMERA_MODELS}, got {camera_model!r}")
    if shared_intrinsics:
        if camera_model != "metric":
            raise InputError("shared_intrinsics needs camera_model='metric'")
        return 6 * n_views - 2
    return 11 * n_views - 15

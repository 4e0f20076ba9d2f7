"""Sparse bundle adjustment of points for any registry camera (central, also beyond 90 degrees).

Minimises 0.5 Σ ρ(|r_o|²) over the observations o = (image i, point j, pixel p) of

* ``residual="pixel"``: r_o = π(R_i X_j + t_i; q) - p, the reprojection error through
  :meth:`Camera.project_with_jacobians` (Mičušík–Pajdla eq. 1 composed with the precalibration);
* ``residual="angular"``: r_o = f · (b₁ᵀ d, b₂ᵀ d), d = X_c / |X_c| the direction to the point and (b₁, b₂) an
  orthonormal basis of the tangent plane at the measured ray m = ``pixels_to_rays(p; q)``; |r_o| = f sin∠(m, d),
  the angular error of eq. (11) to second order, valid for rays in any direction. f = r_max / θ(r_max) of the
  image's camera (fixed at the start) turns radians into pixel equivalents, so the loss scale and the costs are
  in pixels in both modes.

Parameters: per image the pose cam_from_world (R, t), updated as R <- exp([ω]x) R, t <- t + δt (6 local
parameters, :func:`core.geometry.rotations.so3_exp`); per point X (3); per camera its ``full_params`` (model
parameters, then the view-field centre), whose named ``groups`` can be frozen. All Jacobians are analytic.

Centre prior (``BundleProblem.centre_prior``, as COLMAP's ``ba_refine_principal_point`` with a prior): when the
view-field centre c_k of camera k is free, two more residuals per camera, r_k = σ_px (c_k - c̄_k) / σ_c,k
(element-wise), add the prior c_k ~ N(c̄_k, diag σ_c,k²) of the view-field detection to the cost in the same
pixel units as the reprojection residuals (σ_px the noise of one observation coordinate). Without it a free
centre of a sequence with little rotation between the views is barely determined: a shift of the centre is
then almost a common rotation of every view, traded against the lens parameters. The prior residuals are
always squared, never robustified, and carry no observation.

Gauge (7 dof of a similarity) when both poses and points are free: the pose of image 0 is frozen and so is
the coordinate k = argmax |t₁₀,k| of image 1's translation t₁, with t₁₀ = t₁ - R₁ R₀ᵀ t₀ the relative
translation; a similarity that fixes pose 0 changes t₁ by (s - 1) t₁₀, so fixing t₁,k fixes the scale s.

Solver: :func:`core.optim.lm.levenberg_marquardt` with the Schur complement on the points
(:mod:`core.optim.schur`). Standard deviations come from the covariance σ̂² (JᵀJ)⁻¹ over the free parameters
(gauge removed by the freezing above), σ̂² = Σ |r|² / (N - d) over the inliers and the prior residuals, restricted to the camera and pose
blocks through the Schur complement.

Robust losses (Huber, Cauchy with a scale in px) are minimised by the reweighting of lm.py; with
``refit_inliers`` the result is then refined with the squared loss on the inliers only (alternating with a
Cauchy re-placement of the points until the inlier set is stable), i.e. the ML estimate on the inliers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np
from scipy.special import gammaln

from core.cameras.base import Camera, CameraModelError
from core.errors import InputError
from core.geometry.rotations import skew, so3_exp
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.blocks import BlockJacobian, ParameterBlock, free_layout
from core.optim.lm import LMOptions, levenberg_marquardt
from core.optim.schur import NormalEquations

LOSSES = ("linear", "huber", "cauchy")
RESIDUALS = ("pixel", "angular")
LINEAR_SOLVERS = ("schur", "lu")
NOISE_MODELS = ("assumed", "student_t")
#: the degrees of freedom ν :func:`measured_student_t` chooses from (0.5: heavier than Cauchy; 64: nearly Gaussian)
STUDENT_T_DOFS = np.geomspace(0.5, 64.0, 29)
LM_LOSS = {"linear": "squared", "huber": "huber", "cauchy": "cauchy"}


class BundleError(InputError):
    """A bundle-adjustment problem or option that cannot be used (the message names the value)."""


@dataclass(frozen=True)
class BundleOptions:
    """Options of :func:`bundle_adjust`.

    loss: "linear" | "huber" | "cauchy" with ``loss_scale_px`` (pixels, also for angular residuals).
    residual: "pixel" | "angular". freeze_intrinsics: names of ``Camera.groups`` ("scale", "distortion",
    "centre", ...) or "all"; freeze_params: indices into each camera's ``full_params`` also kept fixed (e.g. the
    higher Kannala–Brandt coefficients, for a lower-order polynomial). freeze_poses / freeze_points: keep every pose / point fixed (then no gauge is
    needed). held_poses: indices of the poses kept fixed, the others free (COLMAP's constant poses of a local
    adjustment: the images that see its points but are not adjusted); two or more held poses with distinct centres
    fix the similarity, and no other gauge is added. inlier_threshold_px: an observation is an inlier when its reprojection error is at most this
    (default: 3 loss_scale_px for robust losses, every observation for "linear"). pose_std: also compute pose
    standard deviations. linear_solver: "schur" (points eliminated) or "lu" (whole sparse system).
    refit_inliers: after a robust pass, refine once more with the squared loss on the inliers only (the
    maximum-likelihood estimate on them; Huber alone keeps a bias of up to loss_scale_px per outlier).
    An observation is an inlier when its error is within the threshold and its point has at least two such
    observations (else the point is kept where the robust pass left it). initial_lambda: the starting Marquardt
    damping λ of (JᵀJ + λ diag JᵀJ); a bundle starts near its optimum, where a small λ saves iterations (1e-5:
    11 -> 6 on the bench's 2 x 2000 problem, 19 -> 13 on 36 x 20000, same final cost); a too small λ costs a
    few rejected steps only. point_iterations: after every accepted LM step, up to this many LM iterations on
    the points alone, cameras and poses fixed (``LMOptions.eliminate_iterations``; Schur solver only): points
    with a weakly determined depth (low parallax, optimum towards infinity) then no longer keep the damping of
    the joint step high (on the real 15-view fish-eye sequence of bench/fisheye2_sequence.py: the Cauchy pass
    159 -> 75 iterations, cost 2046.739 -> 2046.738).
    refit_std_tol: the squared-loss refits on the inliers stop once an accepted step moved every estimated quantity
    by less than this many of its standard deviations (:func:`refit_on_inliers`; 0: ``cost_tol`` alone).
    inlier_sigmas: None (default) keeps the configured gate (``inlier_threshold``); a number k: the refit's gate
    is measured after the robust pass, min(configured gate, max(inlier_floor_px, k σ̂)), σ̂ the pixel noise
    measured on the inliers of the configured gate (:func:`measured_noise_px`). k = 3.72 keeps 99.9 % of 2-D
    Gaussian errors (χ² of 2 dof: |r| <= k σ with probability 1 - exp(-k²/2)). A gate from an assumed noise
    (6 px at σ 1 px) lets observations 3-6 px off into the squared refit when the noise is 0.3 px, and they
    bias the lens (issue #16).
    noise_model: "assumed" (default) refits on the configured (or measured) gate as above; "student_t": the
    residual coordinates within the configured gate after the robust pass are fitted with a Student-t of ν degrees
    of freedom and scale s (:func:`measured_student_t`), and the final pass is that model's maximum likelihood, the
    Cauchy loss of scale sqrt(ν) s over every observation (ρ of eq. (11)'s reprojection residuals: a coordinate x
    costs (ν + 1)/2 log(1 + x²/(ν s²)) under the t, c² log(1 + x²/c²) under Cauchy, the same minimiser at
    c² = ν s²), instead of a squared refit: an observation of the heavy tail then keeps a weight that falls off as
    (c/x)², where a gate keeps it fully or drops it (issue #16: the zoo's and fisheye2's residuals have ν 1.4-2,
    nearly Cauchy, at every radius and in every image; docs/noise_model.md: it mends the zoo's clipped lens but moves
    fisheye2's away from OCamCalib, so the sequences keep it off). Not with ``inlier_sigmas``.
    """

    loss: str = "linear"
    loss_scale_px: float = 1.0
    residual: str = "pixel"
    freeze_intrinsics: tuple[str, ...] = ()
    freeze_params: tuple[int, ...] = ()
    freeze_poses: bool = False
    freeze_points: bool = False
    held_poses: tuple[int, ...] = ()
    max_iterations: int = 100
    cost_tol: float = 1e-9
    step_tol: float = 1e-12
    gradient_tol: float = 1e-12
    inlier_threshold_px: float | None = None
    pose_std: bool = True
    linear_solver: str = "schur"
    refit_inliers: bool = True
    refit_std_tol: float = 0.0
    initial_lambda: float = 1e-5
    point_iterations: int = 0
    inlier_sigmas: float | None = None
    inlier_floor_px: float = 1.0
    noise_model: str = "assumed"

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise BundleError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if not (np.isfinite(self.loss_scale_px) and self.loss_scale_px > 0):
            raise BundleError(f"loss_scale_px must be a positive number, got {self.loss_scale_px!r}")
        if self.residual not in RESIDUALS:
            raise BundleError(f"residual must be one of {RESIDUALS}, got {self.residual!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise BundleError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {self.linear_solver!r}")
        groups = self.freeze_intrinsics
        if isinstance(groups, str):
            groups = (groups,)
        groups = tuple(groups)
        if not all(isinstance(g, str) for g in groups):
            raise BundleError(f"freeze_intrinsics must be group names, got {self.freeze_intrinsics!r}")
        object.__setattr__(self, "freeze_intrinsics", groups)
        indices = tuple(self.freeze_params)
        if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) and i >= 0 for i in indices):
            raise BundleError(f"freeze_params must be parameter indices >= 0, got {self.freeze_params!r}")
        object.__setattr__(self, "freeze_params", tuple(int(i) for i in indices))
        held = tuple(self.held_poses)
        if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) and i >= 0 for i in held):
            raise BundleError(f"held_poses must be pose indices >= 0, got {self.held_poses!r}")
        object.__setattr__(self, "held_poses", tuple(sorted({int(i) for i in held})))
        for name in ("max_iterations", "point_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise BundleError(f"{name} must be an integer >= 0, got {v!r}")
        for name in ("cost_tol", "step_tol", "gradient_tol", "refit_std_tol"):
            if not getattr(self, name) >= 0:
                raise BundleError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not (np.isfinite(self.initial_lambda) and self.initial_lambda > 0):
            raise BundleError(f"initial_lambda must be a positive number, got {self.initial_lambda!r}")
        if self.inlier_threshold_px is not None and not self.inlier_threshold_px > 0:
            raise BundleError(f"inlier_threshold_px must be > 0 or None, got {self.inlier_threshold_px!r}")
        if self.inlier_sigmas is not None and not (np.isfinite(self.inlier_sigmas) and self.inlier_sigmas > 0):
            raise BundleError(f"inlier_sigmas must be a positive number or None, got {self.inlier_sigmas!r}")
        if not (np.isfinite(self.inlier_floor_px) and self.inlier_floor_px > 0):
            raise BundleError(f"inlier_floor_px must be a positive number, got {self.inlier_floor_px!r}")
        if self.noise_model not in NOISE_MODELS:
            raise BundleError(f"noise_model must be one of {NOISE_MODELS}, got {self.noise_model!r}")
        if self.noise_model == "student_t" and self.inlier_sigmas is not None:
            raise BundleError("noise_model 'student_t' weighs the tails instead of gating them: give no inlier_sigmas")

    @property
    def inlier_threshold(self) -> float:
        if self.inlier_threshold_px is not None:
            return float(self.inlier_threshold_px)
        return np.inf if self.loss == "linear" else 3.0 * self.loss_scale_px


@dataclass(frozen=True)
class CentrePrior:
    """A Gaussian prior on the view-field centre of each camera of a :class:`BundleProblem` (module docstring).

    centres_px (C, 2): the prior means c̄ [x, y] in pixels, one row per camera of the problem (e.g. the detected
    view fields' centres; a chain of adjustments keeps the detection, not the previous result); std_px (C, 2)
    or (2,) or a scalar: the prior standard deviations σ_c in pixels (e.g. the detection's uncertainty,
    :func:`core.viewfield.precalibration.centre_std_px`); pixel_sigma_px: the standard deviation σ_px of one
    observation coordinate, which weighs the prior against the reprojection residuals.
    """

    centres_px: np.ndarray
    std_px: np.ndarray | float
    pixel_sigma_px: float = 1.0

    def __post_init__(self) -> None:
        centres = np.array(self.centres_px, float, ndmin=2)
        if centres.ndim != 2 or centres.shape[1] != 2 or not np.all(np.isfinite(centres)):
            raise BundleError(f"centre prior: centres_px must be finite (C, 2), got {np.shape(self.centres_px)}")
        std = np.broadcast_to(np.asarray(self.std_px, float), centres.shape).copy() \
            if np.ndim(self.std_px) <= 1 and np.size(self.std_px) in (1, 2) else np.asarray(self.std_px, float)
        if std.shape != centres.shape or not np.all(np.isfinite(std) & (std > 0)):
            raise BundleError(f"centre prior: std_px must be finite and > 0 with the shape of centres_px "
                              f"{centres.shape}, got {np.asarray(self.std_px).tolist()}")
        if not (np.isfinite(self.pixel_sigma_px) and self.pixel_sigma_px > 0):
            raise BundleError(f"centre prior: pixel_sigma_px must be a positive number, got {self.pixel_sigma_px!r}")
        object.__setattr__(self, "centres_px", centres)
        object.__setattr__(self, "std_px", std)
        object.__setattr__(self, "pixel_sigma_px", float(self.pixel_sigma_px))

    @property
    def weights(self) -> np.ndarray:
        """(C, 2) σ_px / σ_c: the factor of (c - c̄) in the prior residuals."""
        return self.pixel_sigma_px / self.std_px


@dataclass(frozen=True)
class BundleProblem:
    """Cameras, poses, points and observations.

    cameras: one Camera shared by all images, or a sequence of cameras with ``camera_index`` (V,) naming the
    camera of each image (default: one camera per image when len(cameras) == V).
    poses: V cam_from_world :class:`~core.geometry.transforms.Rigid3`, X_cam = R X_world + t. points3d (P, 3)
    world points. observations (M, 4) rows [image index, point index, x, y] (pixels).
    share_model: the cameras (same model) share one set of model parameters (the lens), each keeping its own
    view field and centre (e.g. one lens with a view field fitted per image); the start is cameras[0].params.
    centre_prior: a :class:`CentrePrior` with one row per camera, used when the centres are free (module
    docstring), or None (a free centre is then determined by the observations alone).
    """

    cameras: Camera | Sequence[Camera]
    poses: Sequence[Rigid3]
    points3d: np.ndarray
    observations: np.ndarray
    camera_index: np.ndarray | None = None
    share_model: bool = False
    centre_prior: CentrePrior | None = None

    def __post_init__(self) -> None:
        cams = (self.cameras,) if isinstance(self.cameras, Camera) else tuple(self.cameras)
        if not cams or not all(isinstance(c, Camera) for c in cams):
            raise BundleError("cameras must be a Camera or a non-empty sequence of Camera")
        poses = tuple(self.poses)
        bad = [k for k, p in enumerate(poses) if not isinstance(p, Rigid3)]
        if bad:
            raise BundleError(f"poses[{bad[0]}] must be a Rigid3 cam_from_world, got "
                              f"{type(poses[bad[0]]).__name__}")
        V = len(poses)
        if V == 0:
            raise BundleError("a bundle problem needs at least one pose")
        points = np.array(self.points3d, float)
        if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
            raise BundleError(f"points3d must be finite (P, 3), got shape {points.shape}")
        obs = np.array(self.observations, float)
        if obs.ndim != 2 or obs.shape[1] != 4 or len(obs) == 0:
            raise BundleError(f"observations must be (M, 4) [image, point, x, y] with M > 0, got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise BundleError("observations must be finite")
        idx = obs[:, :2]
        if np.any(idx != np.round(idx)):
            raise BundleError("observation image and point indices must be integers")
        img, pt = idx[:, 0].astype(np.int64), idx[:, 1].astype(np.int64)
        if img.min() < 0 or img.max() >= V:
            raise BundleError(f"observation image indices must be in [0, {V}), got [{img.min()}, {img.max()}]")
        if pt.min() < 0 or pt.max() >= len(points):
            raise BundleError(f"observation point indices must be in [0, {len(points)}), "
                              f"got [{pt.min()}, {pt.max()}]")
        if self.camera_index is None:
            if len(cams) == 1:
                cidx = np.zeros(V, np.int64)
            elif len(cams) == V:
                cidx = np.arange(V)
            else:
                raise BundleError(f"{len(cams)} cameras for {V} images: give camera_index (V,)")
        else:
            cidx = np.asarray(self.camera_index)
            if cidx.shape != (V,) or not np.issubdtype(cidx.dtype, np.integer) or cidx.min() < 0 \
                    or cidx.max() >= len(cams):
                raise BundleError(f"camera_index must be ({V},) integers in [0, {len(cams)})")
            cidx = cidx.astype(np.int64)
        if self.share_model and any(type(c.model) is not type(cams[0].model)
                                    or c.model.constants() != cams[0].model.constants() for c in cams):
            raise BundleError("share_model needs cameras of one model with equal constants")
        if self.centre_prior is not None:
            if not isinstance(self.centre_prior, CentrePrior):
                raise BundleError(f"centre_prior must be a CentrePrior or None, got {type(self.centre_prior).__name__}")
            if len(self.centre_prior.centres_px) != len(cams):
                raise BundleError(f"centre_prior has {len(self.centre_prior.centres_px)} centres for {len(cams)} "
                                  f"cameras: give one per camera")
        object.__setattr__(self, "share_model", bool(self.share_model) and len(cams) > 1)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "points3d", points)
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "camera_index", cidx)

    @classmethod
    def two_view(cls, camera: Camera, R: np.ndarray, t: np.ndarray, points3d: np.ndarray,
                 matches: np.ndarray) -> "BundleProblem":
        """Two images of one camera: cam2_from_cam1 (R (3, 3), t (3,)), points (K, 3) in camera-1
        coordinates and their matches (K, 4) [x1, y1, x2, y2] (row k observes point k)."""
        matches = np.asarray(matches, float)
        if matches.ndim != 2 or matches.shape[1] != 4:
            raise BundleError(f"matches must be (K, 4) [x1, y1, x2, y2], got {matches.shape}")
        k = np.arange(len(matches))
        obs = np.concatenate([np.column_stack([np.zeros(len(k)), k, matches[:, :2]]),
                              np.column_stack([np.ones(len(k)), k, matches[:, 2:]])])
        return cls(camera, [Rigid3.identity(), Rigid3(R, t)], points3d, obs)

    @property
    def image_index(self) -> np.ndarray:
        return self.observations[:, 0].astype(np.int64)

    @property
    def point_index(self) -> np.ndarray:
        return self.observations[:, 1].astype(np.int64)

    @property
    def pixels(self) -> np.ndarray:
        return self.observations[:, 2:]


@dataclass(frozen=True)
class BundleResult:
    """The refined problem and its statistics.

    cameras (one per input camera), poses (V Rigid3 cam_from_world), points3d (P, 3). Costs 0.5 Σ ρ(|r|²) in
    px² (pixel equivalents for angular residuals): initial_cost at the start with the chosen loss, final_cost
    of the last pass (with a robust loss and refit_inliers: the squared cost over the inliers). rms_px: RMS
    over the scalar pixel reprojection residuals (x and y) of the inliers; rms_angular_deg: RMS angle between measured rays and point directions over
    the inliers. residuals (M, 2) in residual units (px, or rad tangent components for angular);
    reprojection_px (M,) pixel error norms (inf where the point is outside the model's domain); inlier_mask
    (M,). intrinsics_std: per camera (P_k + 2,) over ``full_params`` (0 for frozen); pose_std (V, 6)
    [ω (rad), t] (0 for frozen) or None; sigma: σ̂ (px); n_residuals N (inlier and prior residuals) and n_free d of σ̂² = Σ r² / (N - d).
    inlier_gate_px: the reprojection error up to which an observation was an inlier; measured_noise_px: the
    noise σ̂ the gate was measured from (``BundleOptions.inlier_sigmas``), or the Student-t scale s
    (``noise_model="student_t"``), None when the noise was the assumed one; noise_dof: that t's ν (else None); with it
    final_cost is the Cauchy cost of the final pass, of scale sqrt(ν) s.
    """

    cameras: tuple[Camera, ...]
    poses: tuple[Rigid3, ...]
    points3d: np.ndarray
    initial_cost: float
    final_cost: float
    rms_px: float
    rms_angular_deg: float
    iterations: int
    residuals: np.ndarray
    reprojection_px: np.ndarray
    inlier_mask: np.ndarray
    termination: str
    seconds: float
    intrinsics_std: tuple[np.ndarray, ...]
    pose_std: np.ndarray | None
    sigma: float
    n_residuals: int
    n_free: int
    inlier_gate_px: float = float("inf")
    measured_noise_px: float | None = None
    noise_dof: float | None = None

    @property
    def camera(self) -> Camera:
        """The first (for a shared camera: the) refined camera."""
        return self.cameras[0]

    def two_view_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """cam2_from_cam1 of images 0 and 1 with unit t (``docs/conventions.md``): (R (3, 3), t (3,), points (P, 3)
        in camera-1 coordinates scaled like t)."""
        p0, p1 = self.poses[0], self.poses[1]
        R = p1.R @ p0.R.T
        t = p1.t - R @ p0.t
        scale = float(np.linalg.norm(t))
        if not scale > 0:
            raise BundleError("images 0 and 1 have no baseline")
        return R, t / scale, p0.apply(self.points3d) / scale


# ---- residuals and Jacobians --------------------------------------------------------------------------

def pose_plus(values: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Pose update on (V, 12) [R row-major, t] with δ (V, 6) [ω, δt]: R <- exp([ω]x) R, t <- t + δt."""
    R = so3_exp(delta[:, :3]) @ values[:, :9].reshape(-1, 3, 3)
    return np.concatenate([R.reshape(-1, 9), values[:, 9:] + delta[:, 3:]], axis=1)


def rays_with_jacobian(camera: Camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measured unit rays m (N, 3) of pixels (N, 2) and dm/d full_params (N, 3, P + 2).

    m = (sin θ û, cos θ), u = A (p - c), θ = θ(|u|; q) (eq. 1 after precalibration); du/dc = -A.
    """
    vf = camera.view_field
    A = vf.A
    u = (np.atleast_2d(pixels) - np.asarray(vf.center, float)) @ A.T
    r = np.linalg.norm(u, axis=1)
    theta, th_r, th_q = camera.model.theta_derivatives(r, camera.params)
    s, c = np.sin(theta), np.cos(theta)
    safe = r > 1e-12 * max(vf.r_max, 1.0)
    r_s = np.where(safe, r, 1.0)
    uhat = np.where(safe[:, None], u / r_s[:, None], np.array([1.0, 0.0]))
    s_over_r = np.where(safe, s / r_s, th_r)
    m = np.concatenate([s_over_r[:, None] * u, c[:, None]], axis=1)
    dm_dtheta = np.concatenate([c[:, None] * uhat, -s[:, None]], axis=1)            # (N, 3)
    uu = uhat[:, :, None] * uhat[:, None, :]
    top = s_over_r[:, None, None] * (np.eye(2) - uu) + (c * th_r)[:, None, None] * uu
    bottom = -(s * th_r)[:, None, None] * uhat[:, None, :]
    dm_du = np.concatenate([top, bottom], axis=1)                                     # (N, 3, 2)
    dm_dq = dm_dtheta[:, :, None] * th_q[:, None, :]
    dm_dc = -dm_du @ A
    return m, np.concatenate([dm_dq, dm_dc], axis=2)


def tangent_residuals(m: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e = (b₁ᵀ d, b₂ᵀ d) (N, 2) with b₁ = m × a / |m × a| (a the axis least aligned with m), b₂ = m × b₁;
    returns e, de/dd (N, 2, 3) = [b₁; b₂] and de/dm (N, 2, 3). |e|² = 1 - (mᵀd)² for unit m, d."""
    n = len(m)
    a = np.zeros((n, 3))
    a[np.arange(n), np.argmin(np.abs(m), axis=1)] = 1.0
    v = np.cross(m, a)
    nv = np.linalg.norm(v, axis=1)
    b1 = v / nv[:, None]
    b2 = np.cross(m, b1)
    P1 = (np.eye(3) - b1[:, :, None] * b1[:, None, :]) / nv[:, None, None]
    db1_dm = -P1 @ skew(a)                                                          # (N, 3, 3)
    db2_dm = -skew(b1) + skew(m) @ db1_dm
    e = np.stack([np.einsum("ni,ni->n", b1, d), np.einsum("ni,ni->n", b2, d)], axis=1)
    de_dm = np.stack([np.einsum("ni,nij->nj", d, db1_dm), np.einsum("ni,nij->nj", d, db2_dm)], axis=1)
    return e, np.stack([b1, b2], axis=1), de_dm


def pixel_residuals(camera: Camera, X: np.ndarray, pixels: np.ndarray, jacobians: bool = False):
    """Reprojection residuals r = π(X; q) - p (N, 2) in pixels of points X (N, 3) in the camera frame against
    pixels p (N, 2) (eq. 1 composed with the precalibration), inf where the model cannot map the ray (a ray it maps
    past the view field's edge keeps its residual). With ``jacobians`` also dr/dX (N, 2, 3) and dr/d full_params
    (N, 2, P + 2) (:meth:`Camera.project_with_jacobians`), else None for both."""
    if jacobians:
        px, visible, J_X, J_q = camera.project_with_jacobians(X)
    else:
        (px, visible), J_X, J_q = camera.rays_to_pixels(X), None, None
    u = camera.view_field.to_precalibrated(px)
    in_domain = visible | (np.linalg.norm(u, axis=1) > camera.r_max * (1 + 1e-9))
    return np.where(in_domain[:, None], px - pixels, np.inf), J_X, J_q


def _unit_directions(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions d = X / |X| (N, 3) of points X (N, 3), |X| (N,) and |X| > 0 (N,) (where not: d = 0, |X| = 1)."""
    nX = np.linalg.norm(X, axis=1)
    positive = nX > 0
    norm = np.where(positive, nX, 1.0)
    return X / norm[:, None], norm, positive


class BundleEvaluator:
    """The residual function of :func:`levenberg_marquardt` for a :class:`BundleProblem`.

    Blocks: "poses" (V, 12) with 6 local parameters, "points" (P, 3) and the intrinsics: "camera_k"
    (1, P_k + 2) = full_params of camera k, or with ``share_model`` "model" (1, P) and "centre_k" (1, 2).
    Residual rows 2o, 2o + 1 belong to observation o (M observations); with a centre prior (``centre_prior``,
    default the problem's) rows 2M + 2k, 2M + 2k + 1 are the prior residuals of camera k (module docstring).
    """

    def __init__(self, problem: BundleProblem, residual: str = "pixel",
                 centre_prior: CentrePrior | None | str = "problem") -> None:
        if residual not in RESIDUALS:
            raise BundleError(f"residual must be one of {RESIDUALS}, got {residual!r}")
        self.problem = problem
        self.residual = residual
        self.centre_prior = problem.centre_prior if isinstance(centre_prior, str) else centre_prior
        self.img = problem.image_index
        self.pt = problem.point_index
        self.pixels = problem.pixels
        cam_of_obs = problem.camera_index[self.img]
        self.obs_of_camera = [np.flatnonzero(cam_of_obs == k) for k in range(len(problem.cameras))]
        #: per camera: its observations as an index array, or all of them as a slice (no copies)
        self._take = [slice(None) if len(sel) == len(self.img) else sel for sel in self.obs_of_camera]
        self.px_per_rad = np.array([_px_per_rad(c) for c in problem.cameras])
        self.n_obs = len(self.img)
        #: (M,) weight of each observation's residuals and Jacobian rows (0 drops it), or None
        self.weights: np.ndarray | None = None

    def intrinsic_layout(self) -> list[tuple[str, int, np.ndarray]]:
        """(block name, camera k (-1: the shared model), indices into camera k's full_params) per block."""
        cams = self.problem.cameras
        if not self.problem.share_model:
            return [(f"camera_{k}", k, np.arange(len(c.full_params))) for k, c in enumerate(cams)]
        n = len(cams[0].params)
        return [("model", -1, np.arange(n))] + [(f"centre_{k}", k, np.array([n, n + 1])) for k in range(len(cams))]

    def initial_values(self) -> dict[str, np.ndarray]:
        p = self.problem
        vals = {"poses": np.stack([np.concatenate([q.R.ravel(), q.t]) for q in p.poses]),
                "points": p.points3d.copy()}
        for name, k, idx in self.intrinsic_layout():
            vals[name] = p.cameras[max(k, 0)].full_params[idx][None, :]
        return vals

    def full_params_of(self, values: Mapping[str, np.ndarray], k: int) -> np.ndarray:
        if self.problem.share_model:
            return np.concatenate([values["model"][0], values[f"centre_{k}"][0]])
        return values[f"camera_{k}"][0]

    def cameras_of(self, values: Mapping[str, np.ndarray]) -> list[Camera]:
        return [cam.with_full_params(self.full_params_of(values, k)) for k, cam in enumerate(self.problem.cameras)]

    def points_in_cameras(self, values: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X_c (M, 3), R of each observation (M, 3, 3) and R X_w (M, 3)."""
        poses = values["poses"]
        R = poses[:, :9].reshape(-1, 3, 3)[self.img]
        RX = np.matmul(R, values["points"][self.pt][:, :, None])[:, :, 0]
        return RX + poses[self.img, 9:], R, RX

    def errors(self, values: Mapping[str, np.ndarray], cameras: Sequence[Camera] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel residuals (M, 2) (:func:`pixel_residuals`, whatever ``residual`` is; inf outside the model's
        domain) and angles (M,) in rad between the measured rays and the points at ``values``; ``cameras``: those
        of ``values`` if already made."""
        cameras = self.cameras_of(values) if cameras is None else cameras
        Xc, _, _ = self.points_in_cameras(values)
        pixel_res = np.empty((self.n_obs, 2))
        ang = np.empty(self.n_obs)
        for cam, sel in zip(cameras, self.obs_of_camera):
            pixel_res[sel] = pixel_residuals(cam, Xc[sel], self.pixels[sel])[0]
            m = cam.pixels_to_rays(self.pixels[sel])
            d = _unit_directions(Xc[sel])[0]
            ang[sel] = np.arctan2(np.linalg.norm(np.cross(m, d), axis=1), np.einsum("ni,ni->n", m, d))
        return pixel_res, ang

    def __call__(self, values: Mapping[str, np.ndarray]):
        M = self.n_obs
        try:
            cams = self.cameras_of(values)
        except CameraModelError:          # a step left the model's parameter domain: reject it
            return np.full(2 * M, np.inf), {}
        Xc, R, RX = self.points_in_cameras(values)
        r = np.empty((M, 2))
        J_X = np.empty((M, 2, 3))         # d r / d X_c
        jac: dict[str, object] = {}
        model_rows, model_blocks = [], []
        for k, (cam, sel, take, f) in enumerate(zip(cams, self.obs_of_camera, self._take, self.px_per_rad)):
            if self.residual == "pixel":
                r_k, Jp, Jq = pixel_residuals(cam, Xc[take], self.pixels[take], jacobians=True)
            else:
                m, dm_dq = rays_with_jacobian(cam, self.pixels[take])
                d, norm, positive = _unit_directions(Xc[take])
                e, de_dd, de_dm = tangent_residuals(m, d)
                dd_dX = (np.eye(3) - d[:, :, None] * d[:, None, :]) / norm[:, None, None]
                r_k = np.where(positive[:, None], f * e, np.inf)
                Jp = f * de_dd @ dd_dX
                Jq = f * de_dm @ dm_dq
            r[take] = r_k
            J_X[take] = Jp
            items = np.zeros(len(sel), np.int64)
            if self.problem.share_model:
                n = len(cam.params)
                model_rows.append(2 * sel)
                model_blocks.append(Jq[:, :, :n])
                jac[f"centre_{k}"] = BlockJacobian(rows=2 * sel, items=items, blocks=Jq[:, :, n:])
            else:
                jac[f"camera_{k}"] = BlockJacobian(rows=2 * sel, items=items, blocks=Jq)
        if self.problem.share_model:
            model_rows = np.concatenate(model_rows)
            jac["model"] = BlockJacobian(rows=model_rows, items=np.zeros(len(model_rows), np.int64),
                                         blocks=np.concatenate(model_blocks))
        rows = 2 * np.arange(M)
        J_pose = np.concatenate([-J_X @ skew(RX), J_X], axis=2)     # dX_c/dω = -[R X]x, dX_c/dt = I
        J_point = J_X @ R
        if self.weights is not None:
            w = self.weights
            # a weight of 0 removes the observation, also where it is not finite (outside the lens's domain)
            r = np.where(w[:, None] > 0, r * w[:, None], 0.0)
            J_pose = np.where(w[:, None, None] > 0, J_pose * w[:, None, None], 0.0)
            J_point = np.where(w[:, None, None] > 0, J_point * w[:, None, None], 0.0)
            for name, J in list(jac.items()):
                wj = w[J.rows // 2][:, None, None]
                jac[name] = BlockJacobian(J.rows, J.items, np.where(wj > 0, J.blocks * wj, 0.0))
        jac["poses"] = BlockJacobian(rows=rows, items=self.img, blocks=J_pose)
        jac["points"] = BlockJacobian(rows=rows, items=self.pt, blocks=J_point)
        if self.centre_prior is None:
            return r.reshape(-1), jac
        return np.concatenate([r.reshape(-1), self._prior_residuals(cams, jac).reshape(-1)]), jac

    @property
    def n_prior(self) -> int:
        """The number of cameras with prior residuals (0 without a centre prior)."""
        return 0 if self.centre_prior is None else len(self.problem.cameras)

    def _prior_residuals(self, cams: Sequence[Camera], jac: dict) -> np.ndarray:
        """The centre prior's residuals (C, 2) σ_px (c_k - c̄_k) / σ_c,k; their Jacobian rows (identity times
        the weights on the centre coordinates) are appended to ``jac``'s camera or centre blocks."""
        prior = self.centre_prior
        w = prior.weights
        centres = np.array([c.view_field.center for c in cams], float)
        rows = 2 * self.n_obs + 2 * np.arange(len(cams))
        for k, cam in enumerate(cams):
            name = f"centre_{k}" if self.problem.share_model else f"camera_{k}"
            at = 0 if self.problem.share_model else len(cam.params)
            block = np.zeros((1, 2, jac[name].blocks.shape[2]))
            block[0, :, at:at + 2] = np.diag(w[k])
            J = jac[name]
            jac[name] = BlockJacobian(np.append(J.rows, rows[k]), np.append(J.items, 0),
                                      np.concatenate([J.blocks, block]))
        return w * (centres - prior.centres_px)


def _px_per_rad(camera: Camera) -> float:
    theta = float(camera.theta_of_r(np.array([camera.r_max]))[0])
    if not (np.isfinite(theta) and theta > 0):
        raise BundleError(f"camera {camera.model.name} has no field of view at r_max (theta = {theta})")
    return camera.r_max / theta


# ---- the adjustment ---------------------------------------------------------------------------------

def intrinsics_frozen_mask(camera: Camera, groups: tuple[str, ...], indices: tuple[int, ...] = ()) -> np.ndarray:
    n = len(camera.full_params)
    mask = np.zeros(n, bool)
    if any(i >= n for i in indices):
        raise BundleError(f"camera {camera.model.name} has {n} parameters; freeze_params {indices} is out of range")
    mask[list(indices)] = True
    for g in groups:
        if g in ("all", "intrinsics"):
            mask[:] = True
        elif g in camera.groups:
            mask[list(camera.groups[g])] = True
        else:
            raise BundleError(f"camera {camera.model.name} has no parameter group {g!r}; "
                              f"known: {sorted(camera.groups)} or 'all'")
    return mask


def gauge_frozen_poses(problem: BundleProblem, options: BundleOptions) -> np.ndarray:
    """(V, 6) frozen local pose coordinates: everything if freeze_poses, else the held poses and, unless two of
    them with distinct centres fix the similarity, the gauge of the module doc."""
    V = len(problem.poses)
    frozen = np.full((V, 6), options.freeze_poses)
    if options.freeze_poses or options.freeze_points:
        return frozen
    held = list(options.held_poses)
    if held and held[-1] >= V:
        raise BundleError(f"held_poses names pose {held[-1]}, but the problem has {V}")
    frozen[held] = True
    centres = np.array([problem.poses[k].center for k in held]).reshape(-1, 3)
    if len(held) >= 2 and np.ptp(centres, axis=0).max() > 1e-12 * max(1.0, float(np.abs(centres).max())):
        return frozen
    if V < 2:
        raise BundleError("free poses and points need at least two images (or freeze_poses / freeze_points)")
    p0, p1 = problem.poses[0], problem.poses[1]
    t10 = p1.t - p1.R @ p0.R.T @ p0.t
    if not np.linalg.norm(t10) > 1e-12 * max(1.0, np.linalg.norm(p1.t)):
        raise BundleError("images 0 and 1 have no baseline: the scale gauge is undefined")
    frozen[0] = True
    frozen[1, 3 + int(np.argmax(np.abs(t10)))] = True
    return frozen


def _projectable(evaluator: BundleEvaluator) -> np.ndarray:
    """(M,) bool: observations with a finite residual at the problem's start values."""
    r0, _ = evaluator(evaluator.initial_values())
    return np.isfinite(r0[:2 * evaluator.n_obs].reshape(-1, 2)).all(axis=1)


def projectable_observations(problem: BundleProblem, residual: str = "pixel") -> np.ndarray:
    """(M,) bool: the observations whose point projects inside its camera model's domain at the problem's
    start values (:func:`bundle_adjust` refuses a problem with any other; a caller may drop them first)."""
    return _projectable(BundleEvaluator(problem, residual))


def bundle_adjust(problem: BundleProblem, options: BundleOptions = BundleOptions(),
                  reporter: Reporter = NULL_REPORTER) -> BundleResult:
    """Refine cameras, poses and points of ``problem`` (module docstring); see :class:`BundleResult`.

    Raises BundleError for unusable input (a free point seen fewer than twice, a pixel residual whose point
    projects outside the model's domain at the start, unknown groups, no baseline between images 0 and 1),
    core.jobs.Cancelled when cancelled.
    """
    start = time.perf_counter()
    centre_free = [~intrinsics_frozen_mask(c, options.freeze_intrinsics, options.freeze_params)[list(c.groups["centre"])]
                   for c in problem.cameras]
    # a prior on a frozen centre is a constant: left out, so that freezing the centre is the plain adjustment
    evaluator = BundleEvaluator(problem, options.residual,
                                problem.centre_prior if np.any(centre_free) else None)
    counts = np.bincount(evaluator.pt, minlength=len(problem.points3d))
    if not options.freeze_points and np.any(counts < 2):
        raise BundleError(f"{int(np.sum(counts < 2))} points are observed fewer than twice; remove them or "
                          f"freeze the points")
    start_values = evaluator.initial_values()
    blocks = [ParameterBlock("poses", start_values["poses"], local_size=6, plus=pose_plus,
                             frozen=gauge_frozen_poses(problem, options))]
    for name, k, idx in evaluator.intrinsic_layout():
        cam = problem.cameras[max(k, 0)]
        unseen = k >= 0 and len(evaluator.obs_of_camera[k]) == 0                 # an unused camera is kept
        frozen = intrinsics_frozen_mask(cam, options.freeze_intrinsics, options.freeze_params)[idx] | unseen
        blocks.append(ParameterBlock(name, start_values[name], frozen=frozen[None, :]))
    blocks.append(ParameterBlock("points", problem.points3d, frozen=options.freeze_points))

    bad = ~_projectable(evaluator)
    if np.any(bad):
        raise BundleError(f"{int(bad.sum())} observations project outside the camera model's domain at the "
                          f"start (e.g. observation {int(np.flatnonzero(bad)[0])}); use residual='angular' "
                          f"or remove them")
    use_schur = options.linear_solver == "schur" and not options.freeze_points
    lm_options = LMOptions(max_iterations=options.max_iterations, cost_tol=options.cost_tol,
                           step_tol=options.step_tol, gradient_tol=options.gradient_tol,
                           initial_lambda=options.initial_lambda,
                           loss=LM_LOSS[options.loss], loss_scale=options.loss_scale_px,
                           linear_solver="schur" if use_schur else "lu",
                           eliminate="points" if use_schur else None,
                           eliminate_iterations=options.point_iterations if use_schur else 0,
                           robust_rows=2 * evaluator.n_obs if evaluator.n_prior else None)
    robust = options.loss != "linear"
    refit = robust and options.refit_inliers
    lm = levenberg_marquardt(evaluator, blocks, lm_options, SubReporter(reporter, 0.0, 0.6) if refit else reporter)
    values, iterations, termination, final_cost = lm.values, lm.iterations, lm.stop_reason, lm.final_cost
    cameras = tuple(evaluator.cameras_of(values))
    errors = evaluator.errors(values, cameras)
    inliers = inlier_observations(evaluator, values, options, errors[0])
    r_final, jac = lm.residuals, lm.jacobian           # unweighted: the residual function's own at the solution
    noise = dof = None
    t_noise = measured_student_t(errors[0][inliers], int(free_layout(blocks)[1][-1])) \
        if refit and options.noise_model == "student_t" else None
    if t_noise is not None:              # the t's maximum likelihood replaces the squared refit (BundleOptions)
        noise, dof, refit = t_noise.scale_px, t_noise.dof, False
        blocks = [replace(b, values=values[b.name]) for b in blocks]
        lm = levenberg_marquardt(evaluator, blocks, replace(lm_options, loss_scale=t_noise.cauchy_scale_px),
                                 SubReporter(reporter, 0.6, 1.0))
        values, termination, final_cost = lm.values, lm.stop_reason, lm.final_cost
        iterations += lm.iterations
        cameras = tuple(evaluator.cameras_of(values))
        errors = evaluator.errors(values, cameras)
        inliers = inlier_observations(evaluator, values, options, errors[0])
        r_final, jac = lm.residuals, lm.jacobian
    if refit and options.inlier_sigmas is not None:
        noise = measured_noise_px(np.linalg.norm(errors[0][inliers], axis=1), int(free_layout(blocks)[1][-1]))
        gate = min(options.inlier_threshold, max(options.inlier_floor_px, options.inlier_sigmas * noise))
        options = replace(options, inlier_threshold_px=gate)
        inliers = inlier_observations(evaluator, values, options, errors[0])
    if refit:
        values, blocks, inliers, final_cost, more, termination = refit_on_inliers(
            evaluator, blocks, values, inliers, options, lm_options, SubReporter(reporter, 0.6, 1.0),
            std_tol=options.refit_std_tol)
        iterations += more
        cameras = tuple(evaluator.cameras_of(values))
        errors = evaluator.errors(values, cameras)
        evaluator.weights = None
        r_final, jac = evaluator(values)
    poses = tuple(Rigid3(v[:9].reshape(3, 3), v[9:]) for v in values["poses"])

    # statistics at the solution, on the inliers (and the prior's pseudo-observations)
    r_final = r_final.reshape(-1, 2)
    with_prior = np.concatenate([inliers, np.ones(evaluator.n_prior, bool)])
    pixel_res, ang = errors
    reproj = np.linalg.norm(pixel_res, axis=1)
    reproj = np.where(np.isfinite(reproj), reproj, np.inf)
    n_in = int(inliers.sum())
    rms_px = float(np.sqrt(np.mean(pixel_res[inliers] ** 2))) if n_in else float("inf")
    rms_ang = float(np.degrees(np.sqrt(np.mean(ang[inliers] ** 2)))) if n_in else float("inf")
    std, sigma, n_free = standard_deviations(blocks, jac, r_final, with_prior)
    intr_std = tuple(evaluator.full_params_of(std, k) for k in range(len(problem.cameras)))
    pose_std = std["poses"]
    r_final = r_final[:evaluator.n_obs]
    units = np.ones(len(r_final))
    if options.residual == "angular":
        units = 1.0 / evaluator.px_per_rad[problem.camera_index[evaluator.img]]
    reporter.update(1.0, f"bundle adjustment: {termination}, RMS {rms_px:.3g} px")
    return BundleResult(
        cameras=cameras, poses=poses, points3d=values["points"].copy(), initial_cost=lm.initial_cost,
        final_cost=final_cost, rms_px=rms_px, rms_angular_deg=rms_ang, iterations=iterations,
        residuals=r_final * units[:, None], reprojection_px=reproj, inlier_mask=inliers,
        termination=termination, seconds=time.perf_counter() - start, intrinsics_std=intr_std,
        pose_std=pose_std if options.pose_std else None, sigma=sigma, n_residuals=2 * (n_in + evaluator.n_prior),
        n_free=n_free, inlier_gate_px=float(options.inlier_threshold), measured_noise_px=noise, noise_dof=dof)


def refit_on_inliers(evaluator, blocks, values, inliers, options, lm_options, reporter, max_rounds: int = 3,
                     std_tol: float = 0.0):
    """Squared-loss refinement on the inliers, alternated with a robust (Cauchy) re-placement of every point
    under the refined cameras (so that points pulled by outliers in the robust pass get their inliers back),
    until the inlier set is stable (at most ``max_rounds``). Points with fewer than two inliers are frozen.

    std_tol > 0: each squared-loss pass stops once an accepted step moved every quantity estimated (a lens
    parameter, θ at a radius, a pose or point coordinate) by less than ``std_tol`` of its standard deviation. With
    the Gauss-Newton matrix H, the LM step δ of (H + λD) δ = -g decreases the quadratic model by
    ½ δᵀ(H + 2λD) δ >= ½ δᵀHδ, and a quantity of gradient a moves by |aᵀδ| <= sqrt(aᵀH⁻¹a) sqrt(δᵀHδ)
    = std · sqrt(δᵀHδ) / σ̂ (covariance σ̂² H⁻¹, σ̂² = 2 cost / (N - d) over the N inlier and prior residuals and
    d free parameters). So a decrease below std_tol² σ̂² / 2 = std_tol² cost / (N - d) is such a step: a relative
    cost tolerance of std_tol² / (N - d) (Ceres' default function_tolerance 1e-6 is std_tol 0.06 for
    N - d = 3700, the final adjustment of the 15 fisheye2 images). It cuts the crawl of points whose
    inlier rays are almost parallel towards infinity, which lowers the cost by a geometric series of ever
    smaller steps (about 40 of the 50 iterations of the first refit there).

    Returns (values, blocks, inliers, final cost, iterations, stop reason) of the last squared-loss pass. Any
    evaluator with ``weights``, ``pt``, ``n_prior`` and ``errors`` as :class:`BundleEvaluator` and a "points" block will do
    (the rig adjustment of :mod:`core.optim.rig_ba` uses it too, with std_tol 0).
    """
    P = len(values["points"])
    squared = replace(lm_options, loss="squared")
    # re-placing the points: a redescending loss, so that a point dragged off by an outlier comes back
    replace_points = replace(lm_options, loss="cauchy", max_iterations=min(lm_options.max_iterations, 15),
                             cost_tol=max(lm_options.cost_tol, 1e-6), eliminate_iterations=0)
    iterations = 0

    def with_values(vals, points_frozen, others_frozen=False):
        return [replace(b, values=vals[b.name],
                        frozen=points_frozen if b.name == "points" else (True if others_frozen else b.frozen))
                for b in blocks]

    def refit(vals, inliers, reporter):
        """The squared-loss pass on ``inliers`` from ``vals``: (LM result, its blocks)."""
        evaluator.weights = inliers.astype(float)
        frozen_points = True if options.freeze_points else np.bincount(evaluator.pt[inliers], minlength=P) < 2
        refit_blocks = with_values(vals, frozen_points)
        redundancy = 2 * (int(inliers.sum()) + evaluator.n_prior) - int(free_layout(refit_blocks)[1][-1])
        passed = squared if not (std_tol > 0 and redundancy > 0) else \
            replace(squared, cost_tol=max(squared.cost_tol, std_tol ** 2 / redundancy))
        lm = levenberg_marquardt(evaluator, refit_blocks, passed, reporter)
        evaluator.weights = None
        return lm, refit_blocks

    for round_ in range(max_rounds):
        reporter.check_cancelled()
        lm, refit_blocks = refit(values, inliers, SubReporter(reporter, round_ / max_rounds,
                                                               (round_ + 0.5) / max_rounds))
        iterations += lm.iterations
        if options.freeze_points:
            break
        # the refined cameras can put an outlier's point outside the lens's domain: it takes no part in the
        # re-placement (an observation that cannot be evaluated cannot pull its point back)
        finite = np.isfinite(evaluator.errors(lm.values)[0]).all(axis=1)
        evaluator.weights = None if finite.all() else finite.astype(float)
        moved = levenberg_marquardt(evaluator, with_values(lm.values, False, others_frozen=True), replace_points,
                                    SubReporter(reporter, (round_ + 0.5) / max_rounds, (round_ + 1) / max_rounds))
        evaluator.weights = None
        new_inliers = inlier_observations(evaluator, moved.values, options)
        if np.array_equal(new_inliers, inliers):
            break
        values, inliers = moved.values, new_inliers
    else:
        lm, refit_blocks = refit(values, inliers, reporter)
        iterations += lm.iterations
    return lm.values, refit_blocks, inliers, lm.final_cost, iterations, lm.stop_reason


def measured_noise_px(reprojection_px: np.ndarray, n_free: int) -> float:
    """σ̂ (px) of isotropic Gaussian pixel noise from the (n,) reprojection error norms of the inliers of a robust
    pass: the median of |r| is sqrt(2 ln 2) σ = 1.1774 σ for a 2-D Gaussian (a Rayleigh distribution), robust to
    the outliers still inside a wide gate; scaled by sqrt(N / (N - d)) for the N = 2n residuals and the d free
    parameters the fit absorbed (as in σ̂² = Σ r² / (N - d); a point seen twice keeps one of its four residual
    dimensions). inf when N <= d (nothing measured: the configured gate stays)."""
    n_res = 2 * len(reprojection_px)
    if n_res <= n_free or not len(reprojection_px):
        return float("inf")
    return float(np.median(reprojection_px) / np.sqrt(2.0 * np.log(2.0)) * np.sqrt(n_res / (n_res - n_free)))


@dataclass(frozen=True)
class StudentTNoise:
    """Pixel noise whose coordinates follow a Student-t of ``dof`` ν degrees of freedom and scale ``scale_px`` s
    (:func:`measured_student_t`)."""

    dof: float
    scale_px: float

    @property
    def cauchy_scale_px(self) -> float:
        """c = sqrt(ν) s: the Cauchy loss c² log(1 + x²/c²) of this scale has the t's maximum likelihood as its
        minimiser (the t's negative log-density is (ν + 1)/2 log(1 + x²/(ν s²)) + const)."""
        return float(np.sqrt(self.dof) * self.scale_px)


def measured_student_t(residuals_px: np.ndarray, n_free: int) -> StudentTNoise | None:
    """The Student-t (ν, s) of the (n, 2) pixel residuals of a robust pass's inliers, coordinates taken as
    independent: for each ν of ``STUDENT_T_DOFS`` the maximum-likelihood s by the t's EM fixed point
    s² = mean(w x²), w = (ν + 1) / (ν + x²/s²), then the ν of the largest likelihood; s scaled by sqrt(N / (N - d))
    for the N = 2n residuals and the d free parameters the fit absorbed (as :func:`measured_noise_px`). A Gaussian
    gives the largest ν; heavy tails (a mixture of keypoint accuracies, wrong matches) a small one. None when
    N <= d (nothing measured)."""
    x2 = np.asarray(residuals_px, float).reshape(-1) ** 2
    n_res = x2.size
    if n_res <= n_free or not n_res or not np.any(x2 > 0):
        return None
    nu = STUDENT_T_DOFS[:, None]
    s2 = np.full((len(STUDENT_T_DOFS), 1), np.median(x2) / 0.4549 + 1e-300)   # the median of χ²(1) is 0.4549
    for _ in range(60):
        s2 = np.mean((nu + 1.0) / (nu + x2 / s2) * x2, axis=1, keepdims=True)
    loglik = n_res * (gammaln((nu[:, 0] + 1) / 2) - gammaln(nu[:, 0] / 2) - 0.5 * np.log(nu[:, 0] * np.pi * s2[:, 0])) \
        - (nu[:, 0] + 1) / 2 * np.log1p(x2 / (nu * s2)).sum(axis=1)
    best = int(np.argmax(loglik))
    return StudentTNoise(float(STUDENT_T_DOFS[best]), float(np.sqrt(s2[best, 0] * n_res / (n_res - n_free))))


def inlier_observations(evaluator: BundleEvaluator, values: Mapping[str, np.ndarray], options: BundleOptions,
                        pixel_res: np.ndarray | None = None) -> np.ndarray:
    """(M,) reprojection error <= threshold, and (for free points) the point has two such observations.
    pixel_res (M, 2): the pixel residuals of ``values`` if already computed."""
    if pixel_res is None:
        pixel_res = evaluator.errors(values)[0]
    reproj = np.linalg.norm(pixel_res, axis=1)
    ok = np.isfinite(reproj) & (reproj <= options.inlier_threshold)
    if not options.freeze_points:
        ok &= (np.bincount(evaluator.pt[ok], minlength=len(values["points"])) >= 2)[evaluator.pt]
    return ok


def standard_deviations(blocks, jac, r, inliers):
    """Standard deviations σ̂ sqrt(diag (JᵀJ)⁻¹) over the free parameters (inlier rows only; free points, the last
    block, eliminated by the Schur complement): ({block name: (K, local) std, 0 where frozen} for every block but
    the points, σ̂, number of free parameters d)."""
    rows_in = np.repeat(inliers, 2)
    frees, offsets = free_layout(blocks)
    r_in = r.reshape(-1)[rows_in]
    n_free = int(offsets[-1])
    N = r_in.size
    if N <= n_free:
        sigma = float("nan")
    else:
        sigma = float(np.sqrt(np.sum(r_in ** 2) / (N - n_free)))
    n_kept = int(offsets[-2])          # every block except the points (last)
    std_kept = np.zeros(n_kept)
    if n_kept and np.isfinite(sigma):
        weights = None if rows_in.all() else rows_in.astype(float)
        system = NormalEquations(blocks, "points" if offsets[-1] > n_kept else None)(jac, r, weights)[0]
        try:
            std_kept = sigma * np.sqrt(np.maximum(np.diag(system.kept_covariance()), 0.0))
        except np.linalg.LinAlgError:
            std_kept = np.full(n_kept, np.inf)
    if not np.isfinite(sigma):           # no redundancy: nothing can be estimated
        sigma = float("inf")
        std_kept = np.full(n_kept, np.inf)
    per_block = {}
    for b, f, o0, o1 in zip(blocks[:-1], frees[:-1], offsets[:-2], offsets[1:-1]):
        z = np.zeros(b.n_items * b.local_size)
        z[f] = std_kept[o0:o1]
        per_block[b.name] = z.reshape(b.n_items, b.local_size)
    return per_block, sigma, n_free

"""The fixed transform between two lenses of a rig from each lens's own reconstruction of the same frames.

Each lens k was reconstructed alone (:mod:`core.pipeline.multi_view`): cam_from_world poses P_k,f = (R_k,f, t_k,f)
of frames f = 0..F-1 in its own world frame and its own scale. With the rig transform X = cam1_from_cam0
(R_x, t_x; sensor1_from_rig when sensor 0 is the rig's reference) the two are related by

    R_1,f = R_x R_0,f R_w                                                                    (rotation)

with R_w the rotation between the two worlds, and, for the relative motions A = P_0,j P_0,i⁻¹ and
B = P_1,j P_1,i⁻¹ of every frame pair (i, j), by the hand-eye equation AX = XB's translation part with the unknown
ratio μ of the two reconstructions' scales (Andreff, Horaud & Espiau, "Robot hand-eye calibration using
structure-from-motion", IJRR 2001, eq. 5 with a scale):

    (R_B - I) t_x + μ t_B = R_x t_A,      R_B = R_x R_A R_xᵀ,                                  (hand-eye)

three linear equations in (t_x, μ) per pair, t_x in lens 0's unit.

Rotation: first the axes of the relative rotations, b_ij = R_x a_ij (a, b the rotation vectors of R_A, R_B), give
R_x by orthogonal Procrustes (Park & Martin, "Robot sensor calibration: solving AX = XB on the Euclidean group",
1994); then R_w and R_x are alternately the rotation means of R_0,fᵀ R_xᵀ R_1,f and of R_1,f R_wᵀ R_0,fᵀ over the
frames (:func:`rotation_mean`: the chordal mean, then the geodesic L2 mean started from it), which minimises
Σ_f d(R_1,f, R_x R_0,f R_w)² with d the geodesic angle. Rotations about one axis only leave R_x free about it,
and rotations that are all small leave t_x undetermined: both are measured (:class:`RigTransform`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from core.errors import EstimationError, InputError
from core.geometry.rotations import nearest_rotation, so3_exp, so3_log
from core.geometry.transforms import Rigid3

#: iterations of the geodesic mean and of the alternation of R_w and R_x, and their tolerance (rad)
MEAN_ITERATIONS = 30
MEAN_TOL_RAD = 1e-13


class RigTransformError(EstimationError):
    """The rig transform cannot be found from the lenses' poses (the message names the reason)."""


def rotation_mean(rotations: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The geodesic L2 mean (3, 3) of rotations (N, 3, 3): argmin_R Σ w_n d(R, R_n)², d the rotation angle,
    by Gauss–Newton on SO(3) (R <- R exp(Σ w_n log(Rᵀ R_n) / Σ w_n), Hartley et al., "Rotation averaging", IJCV
    2013, Alg. 1) started from the chordal L2 mean, the rotation nearest Σ w_n R_n
    (:func:`core.geometry.rotations.nearest_rotation`). weights (N,) >= 0, default equal."""
    Rs = np.asarray(rotations, float).reshape(-1, 3, 3)
    if len(Rs) == 0:
        raise InputError("rotation_mean needs at least one rotation")
    w = np.ones(len(Rs)) if weights is None else np.asarray(weights, float)
    if w.shape != (len(Rs),) or np.any(w < 0) or not w.sum() > 0:
        raise InputError(f"rotation_mean: weights must be ({len(Rs)},) >= 0 with a positive sum")
    w = w / w.sum()
    R = nearest_rotation(np.einsum("n,nij->ij", w, Rs))
    for _ in range(MEAN_ITERATIONS):
        step = np.einsum("n,ni->i", w, so3_log(np.swapaxes(R, -1, -2)[None] @ Rs))
        R = R @ so3_exp(step)
        if np.linalg.norm(step) < MEAN_TOL_RAD:
            break
    return R


@dataclass(frozen=True)
class RigTransform:
    """cam1_from_cam0 (R (3, 3), t (3,)) in lens 0's unit, μ: lens 1's unit in lens 0's (a length of lens 1's
    reconstruction times μ is one of lens 0's); rotation_residual_deg (F,): d(R_1,f, R_x R_0,f R_w) per frame;
    axis_spread: the second singular value over the first of the relative rotations' axes (angle-weighted; 0:
    every frame turned about one axis, R_x is free about it); translation_condition: the condition number of the
    hand-eye system in (t_x, μ) (large: t_x undetermined); max_relative_rotation_deg: the largest rotation between
    two frames of lens 0; translation_rms: the hand-eye equations' RMS residual (lens 0's unit)."""

    R: np.ndarray
    t: np.ndarray
    mu: float
    rotation_residual_deg: np.ndarray
    axis_spread: float
    translation_condition: float
    max_relative_rotation_deg: float
    translation_rms: float

    @property
    def cam1_from_cam0(self) -> Rigid3:
        return Rigid3(self.R, self.t)


def rig_transform(cam0_from_world0: Sequence[Rigid3], cam1_from_world1: Sequence[Rigid3]) -> RigTransform:
    """The rig transform (module docstring) from the poses (F each, F >= 3) of the same frames reconstructed by
    lens 0 and lens 1 separately. Raises RigTransformError when the frames did not rotate (no relative rotation
    above 1e-6 rad) or the scale ratio is not positive (the two reconstructions disagree)."""
    P0, P1 = list(cam0_from_world0), list(cam1_from_world1)
    F = len(P0)
    if F < 3 or len(P1) != F:
        raise InputError(f"rig_transform needs the poses of the same F >= 3 frames from both lenses, got {len(P0)} "
                         f"and {len(P1)}")
    R0 = np.array([p.R for p in P0])
    R1 = np.array([p.R for p in P1])
    i, j = np.triu_indices(F, 1)
    RA = R0[j] @ np.swapaxes(R0[i], 1, 2)
    RB = R1[j] @ np.swapaxes(R1[i], 1, 2)
    a, b = so3_log(RA), so3_log(RB)
    angles = np.linalg.norm(a, axis=1)
    if not angles.max() > 1e-6:
        raise RigTransformError("the frames did not rotate relative to each other: the rig's rotation is undetermined")
    # Park & Martin: b = R_x a; angle-weighted axes (the rotation vectors themselves)
    R_x = nearest_rotation(b.T @ a)
    sv = np.linalg.svd(a, compute_uv=False)
    axis_spread = float(sv[1] / sv[0]) if sv[0] > 0 else 0.0
    for _ in range(MEAN_ITERATIONS):
        R_w = rotation_mean(np.swapaxes(R0, 1, 2) @ R_x.T @ R1)
        new = rotation_mean(R1 @ R_w.T @ np.swapaxes(R0, 1, 2))
        moved = float(np.linalg.norm(so3_log(R_x.T @ new)))
        R_x = new
        if moved < MEAN_TOL_RAD:
            break
    residual = np.degrees(np.linalg.norm(so3_log(np.swapaxes(R1, 1, 2) @ R_x @ R0 @ R_w), axis=1))
    # hand-eye translation with the scale ratio: (R_B - I) t_x + mu t_B = R_x t_A
    t0 = np.array([p.t for p in P0])
    t1 = np.array([p.t for p in P1])
    tA = t0[j] - np.einsum("nab,nb->na", RA, t0[i])
    tB = t1[j] - np.einsum("nab,nb->na", RB, t1[i])
    RB_x = R_x[None] @ RA @ R_x.T[None]
    M = np.concatenate([RB_x - np.eye(3), tB[:, :, None]], axis=2).reshape(-1, 4)
    rhs = np.einsum("ab,nb->na", R_x, tA).reshape(-1)
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    sv_m = np.linalg.svd(M, compute_uv=False)
    condition = float(sv_m[0] / sv_m[-1]) if sv_m[-1] > 0 else math.inf
    t_x, mu = sol[:3], float(sol[3])
    if not mu > 0:
        raise RigTransformError(f"the two lenses' reconstructions give a scale ratio of {mu:.3g} (it must be > 0): "
                                f"their poses do not describe one rigid rig")
    rms = float(np.sqrt(np.mean((M @ sol - rhs) ** 2)))
    return RigTransform(R_x, t_x, mu, residual, axis_spread, condition, float(np.degrees(angles.max())), rms)

"""Cluster-robust (sandwich) covariances of an adjustment whose residuals are correlated within a cluster.

The covariance σ̂² (JᵀJ)⁻¹ takes every residual as independent; the keypoints of one exposure share its blur,
its compression and its part of the scene, so their errors are not. With the exposure (a rig's frame, a sequence's
image) as the cluster, :func:`frames_covariance` gives the cluster-robust covariance of the parameters that the
Schur complement keeps (the points, the last block, eliminated), or its leverage-corrected form. Used by the rig
adjustment (:mod:`core.optim.rig_ba`) and by the many-view lens's deviation
(:mod:`core.pipeline.multi_view.lens_uncertainty`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from core.optim.blocks import ParameterBlock, free_layout
from core.optim.schur import _free_sparse_jacobian


def _points_block_solve(points: ParameterBlock, free: np.ndarray, V: sp.coo_matrix, rhs: np.ndarray) -> np.ndarray:
    """V⁻¹ rhs for V (n_e, n_e) the points' block-diagonal normal matrix over their free coordinates ``free``
    (P * k,), one (k, k) block per point (frozen coordinates padded with the identity, as the Schur complement pads
    them: :class:`core.optim.schur.SchurSystem`), rhs (n_e, F); a singular block (the rendered sample's keypoints
    hold one) by its pseudo-inverse."""
    P, k = points.n_items, points.local_size
    full_index = np.flatnonzero(free)                                           # free column -> P * k coordinate
    blocks = np.zeros((P, k, k))
    blocks[:, np.arange(k), np.arange(k)] = (~free).reshape(P, k)
    i, j = full_index[V.row], full_index[V.col]
    np.add.at(blocks, (i // k, i % k, j % k), V.data)
    padded = np.zeros((P * k, rhs.shape[1]))
    padded[full_index] = rhs
    try:
        solved = np.linalg.solve(blocks, padded.reshape(P, k, -1))
    except np.linalg.LinAlgError:              # a point without information along a direction (its rays parallel):
        solved = np.linalg.pinv(blocks) @ padded.reshape(P, k, -1)       # rhs = J_eᵀ r has none along it either
    return solved.reshape(P * k, -1)[full_index]


def frames_covariance(blocks, jac, r: np.ndarray, rows_in: np.ndarray, row_frame: np.ndarray,
                      kept_inverse: np.ndarray, row_point: np.ndarray | None = None) -> np.ndarray:
    """The frames' cluster-robust (sandwich) covariance of the free parameters of every block but the points (the
    last), the points eliminated by the Schur complement (as :meth:`core.optim.schur.SchurSystem.kept_covariance`):

        Σ_F = F / (F - 1) S⁻¹ (Σ_f s_f s_fᵀ) S⁻¹,   s_f = g_c,f - W V⁻¹ g_e,f,

    with g_f = J_fᵀ r_f frame f's share of the gradient at the optimum (its inlier rows; c the kept parameters, e
    the points), S = U - W V⁻¹ Wᵀ the reduced system (``kept_inverse`` = S⁻¹, (n_c, n_c)) and F the frames with
    inlier rows: s_f is frame f's share of the reduced gradient, S⁻¹ s_f the change of the estimate when frame f
    is left out (the infinitesimal jackknife: Efron & Tibshirani 1993, §21.3; the cluster-robust covariance of
    Liang & Zeger 1986, eq. 2, with the few-clusters factor F / (F - 1): Cameron & Miller 2015, §II.C). Rows of
    no frame (``row_frame`` -1: the centre prior) are in S but in no cluster. With independent residuals of one
    σ it is about σ̂² S⁻¹, the covariance; errors shared within a frame make it larger.

    With ``row_point`` (M,) (each row's point, -1 for none) the leverage-corrected sandwich instead (CR3:
    MacKinnon & White 1985; Bell & McCaffrey 2002), the jackknife's one Gauss-Newton step from the optimum:

        Σ_F = (F - 1) / F Σ_f δ_f δ_fᵀ,   δ_f = S₋f⁻¹ (g_c,f - W₋f V₋f⁻¹ g_e,f),

    the score s_f corrected for frame f's leverage (with the points' elimination unchanged, S₋f = S - S_f and
    δ_f = S⁻¹ (I - S_f S⁻¹)⁻¹ s_f), S₋f, W₋f, V₋f the system without frame f's rows (a point left with fewer than 2
    observations dropped, as a refit without the frame drops it), frame f's pose left out of δ_f (when f is the
    gauge frame, the next frame with rows is held in its place; the rig's and lenses' parameters do not depend on
    which frame is held; the frames' own entries of Σ_F are not meaningful). Returns inf (n_c, n_c) with fewer
    than 2 such frames."""
    free, offsets = free_layout(blocks)
    r = np.asarray(r, float).ravel()
    m, n_c = r.size, int(offsets[-2])
    w = rows_in.astype(float)
    J = (sp.diags(w) @ _free_sparse_jacobian(blocks, [b.checked_jacobian(jac, m) for b in blocks], free, m)).tocsc()
    in_frame = (row_frame >= 0) & (w > 0)
    clusters, cluster_of_row = np.unique(row_frame[in_frame], return_inverse=True)
    F = len(clusters)
    if F < 2:
        return np.full((n_c, n_c), np.inf)
    scores_by_row = sp.csc_matrix(((w * r)[in_frame], (np.flatnonzero(in_frame), cluster_of_row)), shape=(m, F))
    J_c, J_e = J[:, :n_c], J[:, n_c:]
    g_c = (J_c.T @ scores_by_row).toarray()                                    # (n_c, F)
    g_e = (J_e.T @ scores_by_row).toarray()                                    # (n_e, F)
    if row_point is None:
        vinv_g_e = _points_block_solve(blocks[-1], free[-1], (J_e.T @ J_e).tocoo(), g_e)
        scores = g_c - (J_c.T @ J_e) @ vinv_g_e                                # (n_c, F): s_f
        half = kept_inverse @ scores
        return F / (F - 1) * (half @ half.T)
    steps = np.column_stack([_frame_deleted_step(blocks, free, offsets, J, g_c[:, i], g_e[:, i], row_frame,
                                                 np.asarray(row_point), in_frame, clusters, i) for i in range(F)])
    return (F - 1) / F * (steps @ steps.T)


def _frame_deleted_step(blocks, free, offsets, J, g_c_f, g_e_f, row_frame, row_point, in_frame, clusters,
                        i: int) -> np.ndarray:
    """δ_f (n_c,) of :func:`frames_covariance`'s leverage-corrected form for frame ``clusters[i]``: the reduced
    system without that frame's rows solved for its gradient share, 0 at the left-out frame's pose."""
    n_c = int(offsets[-2])
    points = blocks[-1]
    k = points.local_size
    kept_rows = in_frame & (row_frame != clusters[i])
    rows_per_point = np.bincount(row_point[kept_rows & (row_point >= 0)], minlength=points.n_items)
    kept_rows |= ~in_frame & (row_frame < 0)                                   # the centre prior stays
    kept_rows &= (row_point < 0) | (rows_per_point[np.maximum(row_point, 0)] >= 4)   # 2 observations of 2 rows
    J_k = sp.diags(kept_rows.astype(float)) @ J
    J_c, J_e = J_k[:, :n_c], J_k[:, n_c:]
    W = (J_c.T @ J_e).tocsr()                                                  # (n_c, n_e)
    dropped = np.repeat(rows_per_point < 4, k)[free[-1]]                       # their V blocks: the identity
    V = (J_e.T @ J_e + sp.diags(dropped.astype(float))).tocoo()
    g_e = np.where(dropped, 0.0, g_e_f)
    solved = _points_block_solve(points, free[-1], V, np.column_stack([W.T.toarray(), g_e]))
    S = (J_c.T @ J_c).toarray() - W @ solved[:, :n_c]
    s = g_c_f - W @ solved[:, n_c]
    frames = [b.name for b in blocks].index("frames")
    pose_free = free[frames].reshape(-1, 6)
    columns = (offsets[frames] + np.cumsum(free[frames]) - 1).reshape(-1, 6)       # the frames' free columns
    left_out = int(clusters[i])
    if not pose_free[left_out].any():               # the gauge frame: the next frame with rows held in its place
        left_out = int(next(f for f in clusters if pose_free[f].any()))
    pose = np.zeros(n_c, bool)
    pose[columns[left_out][pose_free[left_out]]] = True
    step = np.zeros(n_c)
    step[~pose] = np.linalg.solve(S[np.ix_(~pose, ~pose)], s[~pose])
    return step


__all__ = ["frames_covariance"]

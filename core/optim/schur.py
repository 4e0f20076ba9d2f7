"""The normal equations of a block-structured least-squares problem: their assembly and their solve.

For residuals r (m,) with row weights w (m,) and Jacobian J (m, n) over the free local parameters of the
parameter blocks (:mod:`core.optim.blocks`), :class:`NormalEquations` builds H = JᵀWᵀWJ, g = JᵀWᵀW r and
diag(H); each Levenberg-Marquardt iteration (:mod:`core.optim.lm`) then solves (H + diag(d)) δ = -g.

Without an eliminated block H is the assembled sparse matrix, solved by sparse LU (:class:`SparseSystem`).
With one (the points of a bundle adjustment), the variables are split into kept variables c (cameras, poses)
and eliminated variables e whose block H_ee = V is block diagonal with one small (k, k) block per item (each
residual sees at most one point), and the system is reduced to the cameras (:class:`SchurSystem`):

    [U  W] [δc]   [-g_c]        S = U - W V⁻¹ Wᵀ            (the reduced camera system)
    [Wᵀ V] [δe] = [-g_e]   ->   S δc = -g_c + W V⁻¹ g_e,    δe = V⁻¹ (-g_e - Wᵀ δc)

(Triggs, McLauchlan, Hartley & Fitzgibbon, "Bundle adjustment — a modern synthesis", 2000, §6.1).
When the Jacobians are dense :class:`core.optim.blocks.BlockJacobian` s aligned with the eliminated blocks (as
in bundle adjustment: pose, camera and point blocks on the two rows of an observation), U = J_cᵀJ_c,
W = J_cᵀJ_e, V = J_eᵀJ_e (by item) and g are summed straight from the blocks, without a sparse JᵀJ: one matrix
product per combination of kept items (e.g. per image) and scatters whose indices are kept between iterations.
Other Jacobians go through the assembled sparse JᵀJ. W whole is (cameras x points): past :data:`DENSE_W_LIMIT`
entries, or past :data:`DENSE_W_MAX_ITEMS` images, it is kept by rows instead, per image its pose's rows over the
points it sees and a shared camera's rows dense (:meth:`SchurSystem.from_groups`), so that S (the pose rows' part
one block-sparse product, a 6 x 3 block per observation) and the products with W cost what the images see (a pair
of images the points both see), not images x points.
V⁻¹ is computed for all items at once (:func:`batched_inverse`); S is solved densely (Cholesky, LU fallback) when
it is small, else by sparse LU. Frozen coordinates of an item are padded with an identity row/column.
"""

from __future__ import annotations

import warnings
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from core.errors import InputError
from core.optim.blocks import BlockJacobian, ParameterBlock, free_layout

#: reduced systems up to this size are solved densely
DENSE_LIMIT = 3000
#: W (kept x eliminated) is formed densely up to this many entries (8 bytes each), by rows beyond
DENSE_W_LIMIT = 20_000_000
#: W is also kept by rows, whatever its size, when a kept block has more items than this (the images of a large
#: set: each sees a small part of the points, and W whole is mostly zeros; the final adjustment of 100 walk views,
#: W whole 18.9 M entries, 78.4 CPU s with it whole, 54.9 by rows, the same poses to 3e-13); sets up to this many
#: images keep W whole, as before
DENSE_W_MAX_ITEMS = 20
#: a kept row of W touching more than this fraction of the eliminated items is a dense row of S's assembly; the
#: others are grouped by the items they touch when that costs at most this fraction of the dense product
SPARSE_ROW_FRACTION = 0.5


def batched_inverse(M: np.ndarray) -> np.ndarray:
    """Inverses of M (K, k, k): the adjugate over the determinant for k <= 3 (several times faster than LAPACK
    per tiny block; a singular block gives non-finite entries), np.linalg.inv otherwise."""
    k = M.shape[-1]
    if k == 1:
        with np.errstate(divide="ignore", invalid="ignore"):
            return 1.0 / M
    if k == 2:
        a, b, c, d = M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1]
        adj = np.stack([np.stack([d, -b], 1), np.stack([-c, a], 1)], 1)
        det = a * d - b * c
    elif k == 3:
        a, b, c = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
        d, e, f = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
        g, h, i = M[:, 2, 0], M[:, 2, 1], M[:, 2, 2]
        adj = np.empty_like(M)
        adj[:, 0, 0], adj[:, 0, 1], adj[:, 0, 2] = e * i - f * h, c * h - b * i, b * f - c * e
        adj[:, 1, 0], adj[:, 1, 1], adj[:, 1, 2] = f * g - d * i, a * i - c * g, c * d - a * f
        adj[:, 2, 0], adj[:, 2, 1], adj[:, 2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
        det = a * adj[:, 0, 0] + b * adj[:, 1, 0] + c * adj[:, 2, 0]
    else:
        return np.linalg.inv(M)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj / det[:, None, None]


def elimination_positions(free_mask: np.ndarray, local_size: int, offset: int) -> np.ndarray:
    """(K, k) column index in the free-parameter vector of each local coordinate of a block, -1 if frozen.

    free_mask (K * k,) of the block (as :meth:`ParameterBlock.free_mask`), offset = first free column.
    """
    free_mask = np.asarray(free_mask, bool)
    pos = np.full(free_mask.size, -1, dtype=np.int64)
    pos[free_mask] = offset + np.arange(int(free_mask.sum()))
    return pos.reshape(-1, local_size)


def _as_slice(rows: np.ndarray):
    """Increasing indices (n,) as a slice when they are contiguous (indexing is then a view), else themselves."""
    if rows.size and rows[-1] - rows[0] + 1 == rows.size:
        return slice(int(rows[0]), int(rows[-1]) + 1)
    return rows


def _block(rows, cols):
    """The index of the block S[rows x cols] for rows and cols each a slice or an index array."""
    if isinstance(rows, slice) or isinstance(cols, slice):
        return rows, cols
    return np.ix_(rows, cols)


def _row_pattern(support: np.ndarray, K: int):
    """The grouping of the kept rows of W by the eliminated items they touch, from its support (n_c, K) bool:
    rows touching more than :data:`SPARSE_ROW_FRACTION` of the items (e.g. a shared camera's) are the dense rows,
    the others are grouped by identical item support (e.g. the free coordinates of one pose: the points its image
    sees). Returns (dense rows (d,) as a slice or indices, [(rows (g,) as a slice or indices, items (p,))],
    {(a, b): (positions in group a's items, in group b's) of their common items, for a <= b sharing any}), or None
    when no grouping pays (S is then one dense product)."""
    n_c = support.shape[0]
    counts = support.sum(axis=1)
    dense = counts > SPARSE_ROW_FRACTION * K
    sparse_rows = np.flatnonzero(~dense)
    if sparse_rows.size == 0 or np.sum(counts[sparse_rows]) + np.sum(dense) * K > SPARSE_ROW_FRACTION * n_c * K:
        return None
    patterns, which = np.unique(np.packbits(support[sparse_rows], axis=1), axis=0, return_inverse=True)
    groups, position = [], []
    for q in range(len(patterns)):
        rows = sparse_rows[which.ravel() == q]
        items = np.flatnonzero(support[rows[0]])
        groups.append((_as_slice(rows), items))
        pos = np.full(K, -1, np.int64)
        pos[items] = np.arange(items.size)
        position.append(pos)
    common = {}
    for a, (_, items_a) in enumerate(groups):
        for b in range(a, len(groups)):
            in_b = position[b][items_a]
            ia = np.flatnonzero(in_b >= 0)
            if ia.size:
                common[(a, b)] = (ia, in_b[ia])
    return _as_slice(np.flatnonzero(dense)), groups, common


class SchurSystem:
    """H (n, n) sparse symmetric split by ``positions`` (K, k) of the eliminated columns (-1 = frozen slot).

    Raises InputError if H restricted to the eliminated columns is not block diagonal by item.
    """

    def __init__(self, H: sp.spmatrix, positions: np.ndarray) -> None:
        H = sp.csr_matrix(H)
        n = H.shape[0]
        self._split(n, positions)
        K, k, elim = self.K, self.k, self.elim
        item_of = np.full(n, -1, dtype=np.int64)
        slot_of = np.full(n, -1, dtype=np.int64)
        items, slots = np.nonzero(self.slot_used)
        item_of[elim], slot_of[elim] = items, slots
        Hee = H[elim][:, elim].tocoo()
        ri, ci = item_of[elim[Hee.row]], item_of[elim[Hee.col]]
        off = (ri != ci) & (Hee.data != 0)
        if np.any(off):
            raise InputError("the variables to eliminate are not block diagonal (a residual couples two items)")
        V = np.zeros((K, k, k))
        np.add.at(V, (ri, slot_of[elim[Hee.row]], slot_of[elim[Hee.col]]), Hee.data)
        self.V = V
        self.U = H[self.keep][:, self.keep]
        self.W = H[self.keep][:, elim].tocsr()            # (n_c, n_e), columns in used-slot order
        # W in the padded item layout (n_c, K, k) when it fits: S then costs one dense matrix product
        self.W_items = None
        if 0 < self.keep.size * K * k <= DENSE_W_LIMIT:
            W_items = np.zeros((self.keep.size, K, k))
            W_items[:, self.slot_used] = self.W.toarray()
            self.W_items = W_items

    @classmethod
    def from_blocks(cls, n: int, positions: np.ndarray, U: np.ndarray, W, V: np.ndarray) -> "SchurSystem":
        """The system from its parts, without forming H: U (n_c, n_c) dense, W (n_c, K * k) dense or sparse in
        the padded item layout (zero columns on frozen slots) and V (K, k, k) (frozen slots: zero rows and
        columns); ``positions`` (K, k) as in the constructor, the kept columns being the others of 0..n-1."""
        self = cls.__new__(cls)
        self._split(n, positions)
        K, k = self.K, self.k
        if U.shape != (self.keep.size,) * 2 or W.shape != (self.keep.size, K * k) or V.shape != (K, k, k):
            raise InputError(f"Schur parts do not fit: U {U.shape}, W {W.shape}, V {V.shape} for "
                             f"{self.keep.size} kept and {K} x {k} eliminated variables")
        dense = not sp.issparse(W) and self.keep.size > 0
        self.V, self.U = V, (U if dense else sp.csr_matrix(U))
        used = np.flatnonzero(self.slot_used.reshape(-1))
        if not dense:
            self.W = sp.csr_matrix(W)[:, used]
            self.W_items = None
        else:
            self.W_items = np.asarray(W, float).reshape(-1, K, k)
            self._W_dense = W
            self.W = None
        return self

    @classmethod
    def from_groups(cls, n: int, positions: np.ndarray, U: np.ndarray, V: np.ndarray, dense_rows: np.ndarray,
                    W_dense: np.ndarray, groups: list, cache: dict | None = None) -> "SchurSystem":
        """The system from U (n_c, n_c) dense, V (K, k, k) and W by rows without its dense (n_c, K, k) form (a
        bundle of many images and points, where that form would cost images x points): the kept rows
        ``dense_rows`` (d,) touching most items (a shared camera's) with their W_dense (d, K, k), and per kept
        item (an image's pose) a group (rows (g,), items (p,) distinct, blocks (g, p, k)) of the rows touching
        only ``items`` (the points the image sees). The reduced system is then one block-sparse product over the
        groups' rows (:meth:`_reduced_by_pairs`), a pair of images costing the points both see. ``cache``: a dict
        kept by the caller between systems of one structure (one LM run), holding the sparsity of those rows
        (:func:`_group_structure`) while the groups' rows and items stay the same."""
        self = cls.__new__(cls)
        self._split(n, positions)
        if U.shape != (self.keep.size,) * 2 or V.shape != (self.K, self.k, self.k):
            raise InputError(f"Schur parts do not fit: U {U.shape}, V {V.shape} for {self.keep.size} kept and "
                             f"{self.K} x {self.k} eliminated variables")
        self.V, self.U, self.W_items, self._W, self.by_rows = V, U, None, None, True
        groups = [(np.asarray(rows, np.int64), items, blocks) for rows, items, blocks in groups
                  if len(rows) and len(items)]
        table = _group_structure(groups, {} if cache is None else cache)
        W_obs = np.zeros((len(table["item_of_obs"]), table["g_max"], self.k))   # (observations, g_max, k)
        for (rows, items, blocks), s0 in zip(groups, table["indptr"]):
            W_obs[s0:s0 + len(items), :len(rows)] = blocks.transpose(1, 0, 2)
        self._pairs = (table, W_obs)
        groups = [(_as_slice(rows), items, blocks) for rows, items, blocks in groups]
        self._groups = (_as_slice(np.asarray(dense_rows, np.int64)), W_dense, groups, None)
        return self

    def _w_times(self, x_items: np.ndarray) -> np.ndarray:
        """W x (n_c,) for x (K, k) in the padded item layout (zero on frozen slots)."""
        n_c = self.keep.size
        if self.W_items is not None:
            return self.W_items.reshape(n_c, -1) @ x_items.reshape(-1)
        rows_d, W_d, groups, _ = self._groups
        out = np.zeros(n_c)
        out[rows_d] = W_d.reshape(W_d.shape[0], self.K * self.k) @ x_items.reshape(-1)
        for rows, items, W_g in groups:
            out[rows] += np.einsum("gpk,pk->g", W_g, x_items[items])
        return out

    def _wt_times(self, d_c: np.ndarray) -> np.ndarray:
        """Wᵀ d (K, k) in the padded item layout for d (n_c,)."""
        if self.W_items is not None:
            return (d_c @ self.W_items.reshape(self.keep.size, -1)).reshape(self.K, self.k)
        rows_d, W_d, groups, _ = self._groups
        out = np.einsum("dKk,d->Kk", W_d, d_c[rows_d])
        for rows, items, W_g in groups:
            out[items] += np.einsum("gpk,g->pk", W_g, d_c[rows])
        return out

    def _split(self, n: int, positions: np.ndarray) -> None:
        """The eliminated columns elim (n_e,) in the order of the used slots of ``positions`` (K, k) and the kept
        columns keep (n_c,), the others of 0..n-1."""
        positions = np.asarray(positions, np.int64)
        self.n, (self.K, self.k) = n, positions.shape
        self.positions = positions
        self._groups = None
        self._pairs = None              # the pair table of :meth:`from_groups` and W by observation
        self.by_rows = False            # W given by rows (:meth:`from_groups`), never whole
        #: a dict kept by the caller between systems of one structure, holding the last grouping of
        #: :meth:`_row_groups` and the support of W it was made for (None: the grouping is made for this system)
        self.pattern_cache: dict | None = None
        self.slot_used = positions >= 0
        self.elim = positions[self.slot_used]
        is_elim = np.zeros(n, bool)
        is_elim[self.elim] = True
        self.keep = np.flatnonzero(~is_elim)

    @property
    def W(self) -> sp.csr_matrix:
        """W (n_c, n_e) sparse, columns in used-slot order."""
        if self._W is None:
            used = np.flatnonzero(self.slot_used.reshape(-1))
            self._W = sp.csr_matrix(self._W_dense.reshape(self.keep.size, -1)[:, used])
        return self._W

    @W.setter
    def W(self, value) -> None:
        self._W = value

    def _padded(self, damping: np.ndarray) -> np.ndarray:
        """V + diag(damping on the eliminated columns), identity on frozen slots: (K, k, k)."""
        Vd = self.V.copy()
        diag = np.where(self.slot_used, 0.0, 1.0)
        diag[self.slot_used] = damping[self.elim]
        idx = np.arange(self.k)
        Vd[:, idx, idx] += diag
        return Vd

    def _vinv_sparse(self, Vinv: np.ndarray) -> sp.csr_matrix:
        """V⁻¹ restricted to the used slots as a sparse (n_e, n_e) matrix (same column order as W)."""
        n_e = self.elim.size
        local = np.full((self.K, self.k), -1, dtype=np.int64)
        local[self.slot_used] = np.arange(n_e)
        rows = np.broadcast_to(local[:, :, None], Vinv.shape)
        cols = np.broadcast_to(local[:, None, :], Vinv.shape)
        ok = (rows >= 0) & (cols >= 0)
        return sp.csr_matrix((Vinv[ok], (rows[ok], cols[ok])), shape=(n_e, n_e))

    def _apply_vinv(self, Vinv: np.ndarray, x_e: np.ndarray) -> np.ndarray:
        padded = np.zeros((self.K, self.k))
        padded[self.slot_used] = x_e
        return np.matmul(Vinv, padded[:, :, None])[:, :, 0][self.slot_used]

    def _row_groups(self):
        """The kept rows of W_items grouped by the eliminated items they touch, built once per system (None: no
        grouping pays, S is one dense product; the grouping of :func:`_row_pattern`, taken from ``pattern_cache``
        while the support of W stays the same, e.g. over the iterations of one LM run). Returns (dense rows (d,),
        W_items of them (d, K, k), [(rows (g,), items (p,), their blocks (g, p, k))], {(a, b): (positions in group
        a's items, in group b's) of their common items, for a <= b sharing any})."""
        if self._groups is not None:
            return self._groups or None
        Wi = self.W_items
        support = np.any(Wi != 0, axis=2)                                       # (n_c, K)
        cache = self.pattern_cache
        if cache is not None and "support" in cache and np.array_equal(cache["support"], support):
            pattern = cache["pattern"]
        else:
            pattern = _row_pattern(support, self.K)
            if cache is not None:
                cache.update(support=support, pattern=pattern)
        if pattern is None:
            self._groups = ()
            return None
        rows_d, index_groups, common = pattern
        groups = [(rows, items, Wi[rows][:, items]) for rows, items in index_groups]
        self._groups = (rows_d, Wi[rows_d], groups, common)
        return self._groups

    def _reduced(self, Vinv: np.ndarray) -> np.ndarray:
        """S = U - W V⁻¹ Wᵀ (n_c, n_c) dense from W_items, by the row groups of :meth:`_row_groups` when they
        pay: the block of two groups sums over their common items only (W_e = 0 on the others), so a pose pair
        costs the points both images see."""
        n_c, Wi = self.keep.size, self.W_items
        U = self.U.toarray() if sp.issparse(self.U) else np.asarray(self.U)
        grouped = self._row_groups()
        if grouped is None:
            Y = np.matmul(Wi.transpose(1, 0, 2), Vinv)                          # (K, n_c, k)
            return U - Y.transpose(1, 0, 2).reshape(n_c, -1) @ Wi.reshape(n_c, -1).T
        rows_d, W_d, groups, common = grouped
        if self._pairs is not None:
            return self._reduced_by_pairs(Vinv, U, rows_d, W_d, groups)
        S = np.array(U, float)
        d = W_d.shape[0]
        Y_d = None
        if d:
            Y_d = np.matmul(W_d.transpose(1, 0, 2), Vinv).transpose(1, 0, 2)    # (d, K, k)
            S[_block(rows_d, rows_d)] -= Y_d.reshape(d, -1) @ W_d.reshape(d, -1).T
        Ys = []
        for rows, items, W_g in groups:                                         # W_g (g, p, k)
            g = W_g.shape[0]
            Ys.append(np.ascontiguousarray(np.matmul(W_g.transpose(1, 0, 2), Vinv[items]).transpose(1, 0, 2)))
            if Y_d is not None:
                block = Y_d[:, items].reshape(d, -1) @ W_g.reshape(g, -1).T
                S[_block(rows_d, rows)] -= block
                S[_block(rows, rows_d)] -= block.T
        for (a, b), (ia, ib) in common.items():
            (rows_a, _, W_a), (rows_b, _, W_b) = groups[a], groups[b]
            block = Ys[a][:, ia].reshape(W_a.shape[0], -1) @ W_b[:, ib].reshape(W_b.shape[0], -1).T
            S[_block(rows_a, rows_b)] -= block
            if a != b:
                S[_block(rows_b, rows_a)] -= block.T
        return S

    def _reduced_by_pairs(self, Vinv: np.ndarray, U: np.ndarray, rows_d, W_d: np.ndarray, groups: list
                          ) -> np.ndarray:
        """S = U - W V⁻¹ Wᵀ of a system of :meth:`from_groups`: the blocks of the dense rows as in
        :meth:`_reduced`, those of the groups' rows (the images' poses) as one block-sparse product (W_r V⁻¹) W_rᵀ
        of their rows W_r of W, one (g_max, k) block per observation (an image's pose rows at a point it sees,
        :func:`_group_structure`): the block of two images sums the 6 x 3 by 3 x 6 products over the points both
        see, the cost of the pairs of observations of a point, without a product per pair of images."""
        table, W_obs = self._pairs
        S = np.array(U, float)
        d = W_d.shape[0]
        if d:
            Y_d = np.matmul(W_d.transpose(1, 0, 2), Vinv).transpose(1, 0, 2)    # (d, K, k)
            S[_block(rows_d, rows_d)] -= Y_d.reshape(d, -1) @ W_d.reshape(d, -1).T
            for rows, items, W_g in groups:
                block = Y_d[:, items].reshape(d, -1) @ W_g.reshape(W_g.shape[0], -1).T
                S[_block(rows_d, rows)] -= block
                S[_block(rows, rows_d)] -= block.T
        if len(table["item_of_obs"]):
            Y_obs = np.matmul(W_obs, Vinv[table["item_of_obs"]])                 # (observations, g_max, k)
            shape = (table["n_groups"] * table["g_max"], self.K * self.k)         # a group's rows padded to g_max
            W_r = sp.bsr_matrix((W_obs, table["item_of_obs"], table["indptr"]), shape=shape)
            Y_r = sp.bsr_matrix((Y_obs, table["item_of_obs"], table["indptr"]), shape=shape)
            padded, rows = table["padded_rows"], table["rows"]
            S[np.ix_(rows, rows)] -= (Y_r @ W_r.T).toarray()[np.ix_(padded, padded)]
        return S

    def solve(self, damping: np.ndarray, g: np.ndarray) -> np.ndarray:
        """δ (n,) of (H + diag(damping)) δ = -g; non-finite when the damped system is singular."""
        try:
            Vinv = batched_inverse(self._padded(np.asarray(damping, float)))
        except np.linalg.LinAlgError:
            return np.full(self.n, np.nan)
        if not np.all(np.isfinite(Vinv)):
            return np.full(self.n, np.nan)
        g_c, g_e = g[self.keep], g[self.elim]
        if self.keep.size == 0:                     # the eliminated items alone (a points-only step)
            delta = np.empty(self.n)
            delta[self.elim] = self._apply_vinv(Vinv, -g_e)
            return delta
        if self.W_items is not None or self.by_rows:
            n_c = self.keep.size
            S = self._reduced(Vinv)
            S[np.diag_indices(n_c)] += damping[self.keep]
            S = sp.csr_matrix(S) if n_c > DENSE_LIMIT else S
            g_pad = np.zeros((self.K, self.k))
            g_pad[self.slot_used] = g_e
            rhs = -g_c + self._w_times(np.matmul(Vinv, g_pad[:, :, None])[:, :, 0])
            d_c = _solve_symmetric(S, rhs)
            Wt_d = self._wt_times(d_c)[self.slot_used]
        else:
            Y = self.W @ self._vinv_sparse(Vinv)                          # W V⁻¹ (n_c, n_e)
            S = self.U + sp.diags(damping[self.keep]) - Y @ self.W.T
            d_c = _solve_symmetric(S, -g_c + Y @ g_e)
            Wt_d = self.W.T @ d_c
        d_e = self._apply_vinv(Vinv, -g_e - Wt_d)
        delta = np.empty(self.n)
        delta[self.keep], delta[self.elim] = d_c, d_e
        return delta

    def kept_covariance(self) -> np.ndarray:
        """(H⁻¹) restricted to the kept columns, = S⁻¹ at zero damping (n_c, n_c) dense.

        Raises np.linalg.LinAlgError if S is singular (a gauge freedom left in the kept variables).
        """
        Vinv = np.linalg.inv(self._padded(np.zeros(self.n)))
        if self.W_items is not None or self.by_rows:
            S = self._reduced(Vinv)
        else:
            S = self.U - (self.W @ self._vinv_sparse(Vinv)) @ self.W.T
            S = S.toarray() if sp.issparse(S) else np.asarray(S)
        return np.linalg.inv(0.5 * (S + S.T))


class SparseSystem:
    """H (n, n) sparse symmetric, solved whole: the normal equations without an eliminated block."""

    def __init__(self, H: sp.spmatrix) -> None:
        self.H = sp.csc_matrix(H)

    def solve(self, damping: np.ndarray, g: np.ndarray) -> np.ndarray:
        """δ (n,) of (H + diag(damping)) δ = -g by sparse LU; non-finite when the damped system is singular."""
        try:
            return spla.splu((self.H + sp.diags(damping)).tocsc()).solve(-g)
        except RuntimeError:   # exactly singular factor
            return np.full(self.H.shape[0], np.nan)

    def kept_covariance(self) -> np.ndarray:
        """H⁻¹ (n, n) dense (every variable is kept). Raises np.linalg.LinAlgError if H is singular."""
        return np.linalg.inv(self.H.toarray())


def _solve_symmetric(S, rhs: np.ndarray) -> np.ndarray:
    """Solve S x = rhs for symmetric S (dense or sparse): dense Cholesky (LU fallback) when small, sparse LU
    otherwise.

    The dense factorisations are numpy's, which release the GIL: scipy.linalg's f2py wrappers of potrf and sysv
    hold it for the whole factorisation (0.35 s for n = 800), and a bundle adjustment in a worker thread then froze
    the app's GUI thread (tests/gui/test_walkthrough.py's heartbeat saw gaps of 130-190 ms in the Lines step).
    The triangular solves are O(n^2) and stay scipy's."""
    if S.shape[0] == 0:
        return np.zeros(0)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)    # judged by LM through the cost
        if S.shape[0] <= DENSE_LIMIT:
            Sd = S.toarray() if sp.issparse(S) else S
            Sd = 0.5 * (Sd + Sd.T)
            try:
                L = np.linalg.cholesky(Sd)
                y = scipy.linalg.solve_triangular(L, rhs, lower=True, check_finite=False)
                return scipy.linalg.solve_triangular(L, y, lower=True, trans="T", check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                try:
                    return np.linalg.solve(Sd, rhs)
                except (np.linalg.LinAlgError, ValueError):
                    return np.full(rhs.shape, np.nan)
        try:
            return spla.splu(sp.csc_matrix(S)).solve(rhs)
        except RuntimeError:
            return np.full(rhs.shape, np.nan)


# ---- assembly ------------------------------------------------------------------------------------------

def _kept_transposed(blocks: list[ParameterBlock], jacs: list, skip: int, m: int, w: np.ndarray
                     ) -> sp.csr_matrix:
    """J_cᵀ (n_all, m): the transposed row-weighted Jacobian over all local coordinates (frozen included) of
    every block but ``skip``, in block order, from the dense blocks in one COO -> CSR pass (duplicates summed)."""
    rows, cols, data, n_col = [], [], [], 0
    for i, (b, J) in enumerate(zip(blocks, jacs)):
        if i == skip:
            continue
        if isinstance(J, BlockJacobian):
            P, n, k = J.blocks.shape
            r = np.asarray(J.rows, np.int64)[:, None] + np.arange(n)                         # (P, n)
            c = n_col + np.asarray(J.items, np.int64)[:, None] * k + np.arange(k)            # (P, k)
            rows.append(np.broadcast_to(r[:, :, None], (P, n, k)).ravel())
            cols.append(np.broadcast_to(c[:, None, :], (P, n, k)).ravel())
            data.append((J.blocks * w[r][:, :, None]).ravel())
        else:
            Jf = sp.coo_matrix(J)
            rows.append(Jf.row)
            cols.append(Jf.col + n_col)
            data.append(Jf.data * w[Jf.row])
        n_col += b.n_items * b.local_size
    if not rows:
        return sp.csr_matrix((n_col, m))
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(cols), np.concatenate(rows))), shape=(n_col, m))


class _PairSums:
    """Σ of per-block products by item pair through a sparse indicator matrix, the indicators kept between
    iterations while the (rows, items) structure of the Jacobian does not change."""

    def __init__(self) -> None:
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray, sp.csr_matrix]] = {}
        self.groupings: dict[str, _Grouping] = {}
        #: the row grouping of the reduced system (:attr:`SchurSystem.pattern_cache`)
        self.row_pattern: dict = {}

    def indicator(self, items_a: np.ndarray, K_a: int, items_b: np.ndarray | None, K_b: int, slot) -> sp.csr_matrix:
        P = len(items_a)
        key = (slot, K_a, K_b, P)
        hit = self._cache.get(key)
        if hit is not None and np.array_equal(hit[0], items_a) and \
                (items_b is None or np.array_equal(hit[1], items_b)):
            return hit[2]
        pair = items_a * K_b + (0 if items_b is None else items_b)
        indicator = sp.csr_matrix((np.ones(P), (pair, np.arange(P))), shape=(K_a * K_b, P))
        self._cache[key] = (items_a.copy(), None if items_b is None else items_b.copy(), indicator)
        return indicator

    def __call__(self, items_a: np.ndarray, K_a: int, items_b: np.ndarray | None, K_b: int, products: np.ndarray,
                 slot=None) -> np.ndarray:
        """Σ of products (P, i, j) per item pair: (K_a * i, K_b * j) dense, rows item-major; items_b None
        means one item (K_b = 1). ``slot`` names the structure for the cache."""
        P, i, j = products.shape
        sums = self.indicator(items_a, K_a, items_b, K_b, slot) @ products.reshape(P, i * j)
        return sums.reshape(K_a, K_b, i, j).transpose(0, 2, 1, 3).reshape(K_a * i, K_b * j)


#: up to this many combos of kept items, their normal-equation sums are one matrix product per combo
_MAX_COMBO_PRODUCTS = 256


class _Grouping:
    """The observations (eliminated blocks) grouped by the items of the full kept blocks ("combos", e.g.
    (pose, camera)): the combos (n_combo, e) and the indicator (n_combo, P) of their sums, and the indicator
    (K, P) of the sums per eliminated item."""

    def __init__(self, combo_items: np.ndarray, items_e: np.ndarray, K: int) -> None:
        P = len(items_e)
        self.combo_items_in, self.items_e_in = combo_items.copy(), items_e.copy()
        if combo_items.shape[1]:
            dims = tuple(int(d) for d in combo_items.max(axis=0) + 1)
            keys, combo_of = np.unique(np.ravel_multi_index(tuple(combo_items.T), dims), return_inverse=True)
            self.combos = np.stack(np.unravel_index(keys, dims), axis=1)
        else:
            self.combos, combo_of = np.zeros((1, 0), np.int64), np.zeros(P, np.int64)
        combo_of = combo_of.ravel()
        self.to_combos = sp.csr_matrix((np.ones(P), (combo_of, np.arange(P))), shape=(len(self.combos), P))
        #: observations sorted by combo and the combo boundaries, for one matrix product per combo
        self.order = np.argsort(combo_of, kind="stable")
        self.bounds = np.searchsorted(combo_of[self.order], np.arange(len(self.combos) + 1))
        self.sorted = bool(np.all(self.order == np.arange(P)))
        #: scatter indices of U, g and W per layout of the kept blocks
        self.scatter_index: dict[tuple, tuple] = {}
        self.to_items = sp.csr_matrix((np.ones(P), (items_e, np.arange(P))), shape=(K, P))

    def matches(self, combo_items: np.ndarray, items_e: np.ndarray) -> bool:
        return (combo_items.shape == self.combo_items_in.shape and np.array_equal(combo_items, self.combo_items_in)
                and np.array_equal(items_e, self.items_e_in))


def _full_block_products(full: list, B_e: np.ndarray, items_e: np.ndarray, K: int, rw_e: np.ndarray,
                         offsets: dict, U: np.ndarray, W: np.ndarray, g: np.ndarray, cache: dict):
    """The blocks present on every eliminated block (kept ``full`` = [(block index, block, items, weighted
    blocks)]) with J_k = [B_a | B_b | ...] (P, n, c) per observation: J_kᵀ[J_k | r] summed per combo of their
    items gives U and g, J_kᵀ B_e scattered by (item, point) gives W, B_eᵀ[B_e | r] summed per point gives V and
    g_e. Adds into U, W (None: not formed), g; returns V (K, k, k), g_e (K, k) and, when W is None, the products
    [(block index, block, items, J_kᵀ B_e (P, kb, k), each (item, point) once)] W is made of."""
    P, n, k = B_e.shape
    BeT = B_e.transpose(0, 2, 1)
    VV = np.matmul(BeT, np.concatenate([B_e, rw_e[:, :, None]], axis=2))                     # (P, k, k + 1)
    grouping = cache.get("grouping")
    combo_items = np.stack([items for _, _, items, _ in full], axis=1) if full else np.zeros((P, 0), np.int64)
    if grouping is None or not grouping.matches(combo_items, items_e):
        grouping = cache["grouping"] = _Grouping(combo_items, items_e, K)
    by_item = (grouping.to_items @ VV.reshape(P, -1)).reshape(K, k, k + 1)
    V, g_e = np.ascontiguousarray(by_item[:, :, :k]), np.ascontiguousarray(by_item[:, :, k])
    if not full:
        return V, g_e, []
    X = np.concatenate([Bw for *_, Bw in full] + [rw_e[:, :, None]], axis=2)                     # (P, n, c + 1)
    c = X.shape[2] - 1
    JkT = X[:, :, :c].transpose(0, 2, 1)                                                         # (P, c, n)
    n_combo = len(grouping.combos)
    if n_combo <= _MAX_COMBO_PRODUCTS:       # few combos (images): one BLAS product over each combo's rows
        X_s = X if grouping.sorted else X[grouping.order]
        by_combo = np.empty((n_combo, c, c + 1))
        for q, (s0, s1) in enumerate(zip(grouping.bounds[:-1], grouping.bounds[1:])):
            rows = X_s[s0:s1].reshape(-1, c + 1)                                                 # a view
            by_combo[q] = (rows.T @ rows)[:c]
    else:
        by_combo = (grouping.to_combos @ np.matmul(JkT, X).reshape(P, -1)).reshape(-1, c, c + 1)
    n_all = U.shape[0]
    layout = (n_all, K, k) + tuple((offsets[i].start, b.local_size) for i, b, _, _ in full)
    index = grouping.scatter_index.get(layout)
    if index is None:
        # the column of U of each of the c local coordinates per combo; per block: is each (item, point) once?
        col_combo = np.concatenate([offsets[i].start + grouping.combos[:, a][:, None] * b.local_size
                                    + np.arange(b.local_size) for a, (i, b, _, _) in enumerate(full)], axis=1)
        unique = [len(np.unique(items * K + items_e)) == P for _, _, items, _ in full]
        index = grouping.scatter_index[layout] = (
            (col_combo[:, :, None] * n_all + col_combo[:, None, :]).ravel(), col_combo.ravel(), unique)
    U += np.bincount(index[0], by_combo[:, :, :c].ravel(), minlength=n_all * n_all).reshape(n_all, n_all)
    g += np.bincount(index[1], by_combo[:, :, c].ravel(), minlength=n_all)
    products = []
    for (i, b, items, Bw), unique in zip(full, index[2]):
        kb = b.local_size
        WW = np.matmul(Bw.transpose(0, 2, 1), B_e)                                               # (P, kb, k)
        if W is None:
            products.append((i, b, items, WW, unique))
            continue
        W_block = W[offsets[i]].reshape(b.n_items, kb, K, k)                                     # a view
        if b.n_items == 1:          # e.g. a shared camera: its W row block is the per-point sum
            sums = (grouping.to_items @ WW.reshape(P, -1)).reshape(K, kb, k)
            W_block[0] += sums.transpose(1, 0, 2)
        elif unique:                # each (item, point) once, e.g. the poses: a plain scatter (rows of no other)
            W_block[items, :, items_e, :] = WW
        else:
            np.add.at(W_block, (items, slice(None), items_e, slice(None)), WW)
    return V, g_e, products


def _w_by_rows(products: list, items_e: np.ndarray, K: int, k: int, offsets: dict, kept_free: np.ndarray,
               to_items: sp.csr_matrix):
    """W = J_cᵀ J_e by rows, in the numbering of the free kept coordinates, from the products of
    :func:`_full_block_products`: (dense rows (d,), their W (d, K, k), groups [(rows (g,), items (p,), blocks
    (g, p, k))] one per item of a block of many items (an image's pose: the points it sees)) for
    :meth:`SchurSystem.from_groups`; a block of one item (a shared camera) gives dense rows. None when a block of
    many items meets a point twice (no group then holds distinct items)."""
    free_index = np.cumsum(kept_free) - 1
    dense_rows, dense_W, groups = [], [], []
    for i, b, items, WW, unique in products:
        kb, start = b.local_size, offsets[i].start
        if b.n_items == 1:
            rows = start + np.arange(kb)
            f = kept_free[rows]
            dense_rows.append(free_index[rows[f]])
            dense_W.append((to_items @ WW.reshape(len(WW), -1)).reshape(K, kb, k).transpose(1, 0, 2)[f])
            continue
        if not unique:
            return None
        order = np.argsort(items, kind="stable")
        bounds = np.searchsorted(items[order], np.arange(b.n_items + 1))
        WW_sorted, points = WW[order], items_e[order]
        for v, (s0, s1) in enumerate(zip(bounds[:-1], bounds[1:])):
            rows = start + v * kb + np.arange(kb)
            f = kept_free[rows]
            if s1 > s0 and f.any():
                groups.append((free_index[rows[f]], points[s0:s1], WW_sorted[s0:s1][:, f].transpose(1, 0, 2)))
    return (np.concatenate(dense_rows or [np.zeros(0, np.int64)]),
            np.concatenate(dense_W) if dense_W else np.zeros((0, K, k)), groups)


def _group_structure(groups: list, cache: dict) -> dict:
    """The block sparsity of the groups' rows of W of :meth:`SchurSystem.from_groups` (an image's pose rows over
    the points it sees), each group's rows padded to g_max (the most rows of a group) as one block row of
    (g_max, k) blocks: ``item_of_obs`` the item (block column) of each observation (group after group),
    ``indptr`` (n_groups + 1,) the observations' start of each group (its last entry their count), and
    ``padded_rows`` the positions in the padded rows (n_groups * g_max) of the real ``rows`` (the kept rows of S
    they are). Taken from ``cache`` while the groups' rows and items stay the same."""
    key_rows = [rows for rows, _, _ in groups]
    key_items = [items for _, items, _ in groups]
    hit = cache.get("group_structure")
    if hit is not None and len(hit[0]) == len(groups) and all(
            np.array_equal(a, b) for a, b in zip(hit[0], key_rows)) and all(
            np.array_equal(a, b) for a, b in zip(hit[1], key_items)):
        return hit[2]
    lengths = np.array([len(items) for items in key_items], np.int64)
    indptr = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    item_of_obs = np.concatenate(key_items or [np.zeros(0, np.int64)]).astype(np.int64)
    g_max = max((len(rows) for rows in key_rows), default=0)
    padded = np.full((len(groups), g_max), -1, np.int64)
    for q, rows in enumerate(key_rows):
        padded[q, :len(rows)] = rows
    padded_rows = np.flatnonzero(padded.ravel() >= 0)
    table = {"n_groups": len(groups), "g_max": g_max, "item_of_obs": item_of_obs, "indptr": indptr,
             "padded_rows": padded_rows, "rows": padded.ravel()[padded_rows]}
    cache["group_structure"] = ([r.copy() for r in key_rows], [i.copy() for i in key_items], table)
    return table


def _block_products(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Aᵀ B per block: A (P, n, i), B (P, n, j) -> (P, i, j)."""
    return np.matmul(A.transpose(0, 2, 1), B)


def _aligned_products(blocks: list[ParameterBlock], jacs: list, i_elim: int, rows_e: np.ndarray, B_e: np.ndarray,
                      items_e: np.ndarray, m: int, w: np.ndarray, rw_e: np.ndarray, pair_sums: _PairSums,
                      kept_free: np.ndarray):
    """U (n_all, n_all), W (n_all, K k), g_c (n_all,) over all local coordinates of the kept blocks, V (K, k, k)
    and g_e (K, k), when each kept Jacobian is a BlockJacobian whose blocks cover exactly the rows of one
    eliminated block each (at most one per eliminated block), as in bundle adjustment (observation o: pose,
    camera and point blocks on rows 2o, 2o + 1). Sums of dense block products per item pair; the blocks
    present on every eliminated block (e.g. poses, a shared camera) share one product [B_a | ... | B_e]ᵀ[...].
    None otherwise (or when the dense item-pair tables would be too big). rw_e (P_e, n): the weighted
    residuals on the eliminated rows. When W whole would exceed :data:`DENSE_W_LIMIT` entries, W is returned by
    rows (:func:`_w_by_rows`, over the free kept coordinates ``kept_free`` (n_all,)) instead."""
    P_e, n, k = B_e.shape
    K = blocks[i_elim].n_items
    pe_of_row = np.full(m, -1, np.int64)
    pe_of_row[rows_e[:, 0]] = np.arange(P_e)
    full, partial = [], []          # (block index, block, items, weighted blocks[, pe])
    for i, (b, J) in enumerate(zip(blocks, jacs)):
        if i == i_elim:
            continue
        if not isinstance(J, BlockJacobian) or J.blocks.shape[1] != n:
            return None
        rows = np.asarray(J.rows, np.int64)
        pe = pe_of_row[rows]
        if np.any(pe < 0) or (pe.size and np.bincount(pe, minlength=P_e).max() > 1):
            return None
        size = b.n_items * b.local_size
        if size * size > DENSE_W_LIMIT:
            return None
        Bw = J.blocks if w is None else J.blocks * w[rows[:, None] + np.arange(n)][:, :, None]
        items = np.asarray(J.items, np.int64)
        if len(pe) == P_e and np.all(pe == np.arange(P_e)):
            full.append((i, b, items, Bw))
        else:
            partial.append((i, b, items, Bw, pe))
    order = [i for i, *_ in full] + [i for i, *_ in partial]
    sizes = {i: blocks[i].n_items * blocks[i].local_size for i in order}
    offsets, o = {}, 0
    for i in sorted(order):
        offsets[i] = slice(o, o + sizes[i])
        o += sizes[i]
    # W whole (o, K k) while it is small and few items share it; else by rows (per image: the points it sees),
    # without partial blocks
    too_big = o * K * k > DENSE_W_LIMIT
    if too_big and partial:
        return None
    by_rows = too_big or (not partial and max(b.n_items for _, b, _, _ in full) > DENSE_W_MAX_ITEMS if full else False)
    U = np.zeros((o, o))
    W = None if by_rows else np.zeros((o, K * k))
    g = np.zeros(o)
    V, g_e, products = _full_block_products(full, B_e, items_e, K, rw_e, offsets, U, W, g, pair_sums.groupings)
    if by_rows:
        W = _w_by_rows(products, items_e, K, k, offsets, kept_free, pair_sums.groupings["grouping"].to_items)
        if W is not None or too_big:
            return None if W is None else (U, W, g, V, g_e)
        # a block of many items meets a point twice: W whole after all
        U, W, g = np.zeros((o, o)), np.zeros((o, K * k)), np.zeros(o)
        V, g_e, _ = _full_block_products(full, B_e, items_e, K, rw_e, offsets, U, W, g, pair_sums.groupings)
    # blocks on a subset of the eliminated blocks: pairwise with every other block
    for ia, ba, items_a, Ba, pe_a in partial:
        sa = offsets[ia]
        W[sa] = pair_sums(items_a, ba.n_items, items_e[pe_a], K, _block_products(Ba, B_e[pe_a]), slot=("W", ia))
        g[sa] = pair_sums(items_a, ba.n_items, None, 1, _block_products(Ba, rw_e[pe_a][:, :, None]),
                          slot=("g", ia)).ravel()
        others = [(ib, bb, items_b, Bb, None) for ib, bb, items_b, Bb in full] + \
                 [p for p in partial if p[0] >= ia]
        for ib, bb, items_b, Bb, pe_b in others:
            if ib == ia:
                prod, ia_items, ib_items = _block_products(Ba, Ba), items_a, items_a
            else:
                index_b = np.full(P_e, -1, np.int64)
                index_b[np.arange(P_e) if pe_b is None else pe_b] = np.arange(len(items_b))
                pb = index_b[pe_a]
                pa = np.flatnonzero(pb >= 0)
                pb = pb[pa]
                prod, ia_items, ib_items = _block_products(Ba[pa], Bb[pb]), items_a[pa], items_b[pb]
            block = pair_sums(ia_items, ba.n_items, ib_items, bb.n_items, prod, slot=("U", ia, ib))
            U[sa, offsets[ib]] = block
            if ib != ia:
                U[offsets[ib], sa] = block.T
    return U, W, g, V, g_e


def _schur_from_blocks(blocks: Sequence[ParameterBlock], jacs: list, free: list[np.ndarray], i_elim: int,
                       positions: np.ndarray, m: int, r: np.ndarray, w: np.ndarray | None, pair_sums: _PairSums):
    """(SchurSystem of JᵀJ, g = Jᵀ r, diag(JᵀJ)) of the row-weighted problem (rows scaled by w (m,), None: 1) with
    block ``i_elim`` eliminated, built from its dense Jacobian blocks without forming JᵀJ: V by item from
    BᵀB, W = J_cᵀ J_e and U = J_cᵀ J_c from the kept blocks (:func:`_aligned_products`, else through the sparse
    kept Jacobian J_c).

    Returns None when the eliminated block's Jacobian is not a BlockJacobian with each residual row in at most
    one block (then the caller assembles the whole sparse matrix).
    """
    Je = jacs[i_elim]
    if not isinstance(Je, BlockJacobian):
        return None
    P, n, k = Je.blocks.shape
    rows_e = np.asarray(Je.rows, np.int64)[:, None] + np.arange(n)                          # (P, n)
    if P and np.bincount(rows_e.ravel(), minlength=m).max() > 1:
        return None
    items = np.asarray(Je.items, np.int64)
    K = blocks[i_elim].n_items
    slot_used = positions >= 0
    if w is None:                                                                            # unit weights
        B = Je.blocks if slot_used.all() else Je.blocks * slot_used[items][:, None, :]
        rw = r
    else:
        B = Je.blocks * (w[rows_e][:, :, None] * slot_used[items][:, None, :])             # (P, n, k)
        rw = w * r
    rw_e = rw[rows_e]
    kept_free = np.concatenate([f for j, f in enumerate(free) if j != i_elim] or [np.zeros(0, bool)])
    aligned = _aligned_products(blocks, jacs, i_elim, rows_e, B, items, m, w, rw_e, pair_sums, kept_free)
    if aligned is not None:
        U, W, g_c, V, g_items = aligned
        U, g_c = U[np.ix_(kept_free, kept_free)], g_c[kept_free]
        W = W if isinstance(W, tuple) else W[kept_free]
    else:
        V = pair_sums(items, K, None, 1, _block_products(B, B), slot="V").reshape(K, k, k)
        g_items = pair_sums(items, K, None, 1, _block_products(B, rw_e[:, :, None]), slot="V").reshape(K, k)
        # J_e (m, K k) in the padded item layout (frozen slots zero): one entry per row and local coordinate
        Je_sp = sp.csr_matrix((B.reshape(-1, k).ravel(),
                               (np.broadcast_to(rows_e[:, :, None], (P, n, k)).ravel(),
                                np.broadcast_to((items[:, None] * k + np.arange(k))[:, None, :], (P, n, k)).ravel())),
                              shape=(m, K * k))
        JcT = _kept_transposed(blocks, jacs, i_elim, m, np.ones(m) if w is None else w)
        U = (JcT @ JcT.T).toarray()[np.ix_(kept_free, kept_free)]
        W = (JcT @ Je_sp)
        W = W.toarray()[kept_free] if kept_free.size * K * k <= DENSE_W_LIMIT else W.tocsr()[kept_free]
        g_c = (JcT @ rw)[kept_free]
    n_total = int(kept_free.sum() + slot_used.sum())
    schur = SchurSystem.from_groups(n_total, positions, U, V, *W, cache=pair_sums.row_pattern) \
        if isinstance(W, tuple) else \
        SchurSystem.from_blocks(n_total, positions, U, W, V)
    schur.pattern_cache = pair_sums.row_pattern
    g = np.empty(n_total)
    g[schur.keep], g[schur.elim] = g_c, g_items[slot_used]
    diag = np.empty(n_total)
    diag[schur.keep] = np.diag(U)
    diag[schur.elim] = np.diagonal(V, axis1=1, axis2=2)[slot_used]
    return schur, g, diag


def _free_sparse_jacobian(blocks: Sequence[ParameterBlock], jacs: list, free: list[np.ndarray], m: int
                          ) -> sp.csc_matrix:
    """J (m, n) over the free local parameters (masks ``free`` per block), block after block, from the checked
    Jacobians."""
    parts = []
    for b, J, f in zip(blocks, jacs, free):
        J = J.to_sparse(m, b.n_items) if isinstance(J, BlockJacobian) else J
        parts.append(J[:, f])
    return sp.hstack(parts, format="csc")


def _without_unfinite_rows(r: np.ndarray, jacs: list, row_weights: np.ndarray | None) -> tuple[np.ndarray, list]:
    """r (m,) and the checked Jacobians with the rows of weight 0 zeroed when any of them holds a value that is not
    finite (else unchanged, no copy); InputError when a row of positive weight holds one."""
    unfinite = ~np.isfinite(r)
    for J in jacs:
        if isinstance(J, BlockJacobian):
            P, n, _ = J.blocks.shape
            bad = ~np.isfinite(J.blocks).all(axis=2)                                       # (P, n)
            if bad.any():
                unfinite[(np.asarray(J.rows, np.int64)[:, None] + np.arange(n))[bad]] = True
        elif not np.all(np.isfinite(J.data)):
            coo = J.tocoo()
            unfinite[coo.row[~np.isfinite(coo.data)]] = True
    if not unfinite.any():
        return r, jacs
    used = unfinite if row_weights is None else unfinite & (row_weights > 0)
    if used.any():
        raise InputError(f"{int(used.sum())} residual rows that take part in the normal equations are not finite or "
                         f"have a Jacobian that is not (e.g. row {int(np.flatnonzero(used)[0])}): give them weight 0")
    r = np.where(unfinite, 0.0, r)
    cleaned = []
    for J in jacs:
        if isinstance(J, BlockJacobian):
            n = J.blocks.shape[1]
            drop = unfinite[np.asarray(J.rows, np.int64)[:, None] + np.arange(n)]           # (P, n)
            J = BlockJacobian(J.rows, J.items, np.where(drop[:, :, None], 0.0, J.blocks))
        else:
            J = sp.diags((~unfinite).astype(float)) @ J
            J.data[~np.isfinite(J.data)] = 0.0
        cleaned.append(J)
    return r, cleaned


class NormalEquations:
    """The Gauss-Newton system JᵀJ δ = -Jᵀ r of a residual function over the free local parameters of
    ``blocks`` (ordered as :func:`core.optim.blocks.free_layout`), for one set of blocks and frozen coordinates.

    eliminate: the name of the block split off for the Schur complement (its items must not share residual
    rows, e.g. the points of a bundle adjustment), or None to solve the whole system by sparse LU. Calling the
    object builds the system at one linearisation; the index structures of the block sums are kept between calls
    while the rows and items of the Jacobian blocks stay the same (one LM run).
    """

    def __init__(self, blocks: Sequence[ParameterBlock], eliminate: str | None = None) -> None:
        names = [b.name for b in blocks]
        if eliminate is not None and eliminate not in names:
            raise InputError(f"eliminate={eliminate!r} is not a parameter block ({names})")
        self.blocks = list(blocks)
        self.free, offsets = free_layout(self.blocks)
        self.i_elim = None if eliminate is None else names.index(eliminate)
        self.positions = None
        if self.i_elim is not None:
            b = self.blocks[self.i_elim]
            self.positions = elimination_positions(self.free[self.i_elim], b.local_size, int(offsets[self.i_elim]))
        self._pair_sums = _PairSums()

    def __call__(self, jac: Mapping[str, object], r: np.ndarray, row_weights: np.ndarray | None = None):
        """(system, g (n,), diag(JᵀJ) (n,)) of residuals r (m,) and Jacobians ``jac`` (as a residual function
        returns them) with the rows scaled by row_weights (m,) (None: 1). system: a :class:`SchurSystem` with
        ``eliminate``, else a :class:`SparseSystem`; both solve (JᵀJ + diag(d)) δ = -g.

        With ``eliminate``, U, W, V and g are summed from the dense Jacobian blocks (no sparse JᵀJ) when the
        eliminated block's Jacobian is a BlockJacobian touching each residual row at most once; else they are
        split off the assembled sparse JᵀJ (InputError if the eliminated items share residuals).

        A row of weight 0 takes no part, also where its residual or Jacobian is not finite (an outlier outside the
        lens's domain, left out of the statistics of :func:`core.optim.bundle.standard_deviations`); InputError
        for a weight that is negative or not finite, or a residual or Jacobian entry that is not finite on a row
        that takes part (never a silent NaN in the system).
        """
        r = np.asarray(r, float).ravel()
        m = r.size
        jacs = [b.checked_jacobian(jac, m) for b in self.blocks]
        if row_weights is not None:
            row_weights = np.asarray(row_weights, float).ravel()
            if row_weights.shape != (m,):
                raise InputError(f"row weights must be ({m},) like the residuals, got {row_weights.shape}")
            bad = np.flatnonzero(~(np.isfinite(row_weights) & (row_weights >= 0)))
            if bad.size:
                raise InputError(f"row weights must be finite and >= 0: {bad.size} are not (e.g. row {bad[0]}: "
                                 f"{row_weights[bad[0]]})")
        r, jacs = _without_unfinite_rows(r, jacs, row_weights)
        if self.positions is not None:
            built = _schur_from_blocks(self.blocks, jacs, self.free, self.i_elim, self.positions, m, r,
                                       row_weights, self._pair_sums)
            if built is not None:
                return built
        w = np.ones(m) if row_weights is None else row_weights
        Jw = sp.diags(w) @ _free_sparse_jacobian(self.blocks, jacs, self.free, m)
        JtJ = (Jw.T @ Jw).tocsc()
        g = Jw.T @ (w * r)
        system = SparseSystem(JtJ) if self.positions is None else SchurSystem(JtJ, self.positions)
        return system, g, JtJ.diagonal()

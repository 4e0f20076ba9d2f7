"""A generic sparse Levenberg–Marquardt engine over parameter blocks with local parametrisations.

The problem is a set of named :class:`ParameterBlock` s, each holding K items of an ambient vector
(e.g. K lines as 11-vectors, K cameras as 12-vectors) updated through a local parametrisation
``plus(values, delta)`` with ``local_size`` parameters per item (Euclidean by default; manifold updates such
as the orthonormal line update or a rotation update are supplied by the caller). A residual function maps the
current values to a residual vector r (m,) and the Jacobian with respect to the local parameters at
delta = 0, given per block either as a scipy.sparse matrix (m, K * local_size) or as a :class:`BlockJacobian`
(dense blocks at given rows/items, vectorised).

Each iteration solves (JᵀJ + λ D) δ = -Jᵀ r (sparse LU, or with ``linear_solver="schur"`` the Schur
complement on the block-diagonal block named by ``eliminate``, :mod:`core.optim.schur`) with D = diag(JᵀJ)
(Marquardt) or I (Levenberg). For the Schur complement the parts U = J_cᵀJ_c, W = J_cᵀJ_e, V = J_eᵀJ_e (by item)
and g are summed directly from the dense BlockJacobian blocks (:func:`schur_normal_equations`: one matrix
product per combination of kept items, e.g. per image, and scatters with indices kept between iterations), no
sparse JᵀJ; other Jacobians go through the assembled sparse matrix,
and accepts the step when the cost decreases (gain-ratio update of λ after Nielsen; Madsen, Nielsen & Tingleff,
"Methods for non-linear least squares problems", 2004, §3.2). Robust losses (Huber, Cauchy) are applied by
iteratively reweighting each scalar residual with sqrt(ρ'(r²)). Items or single coordinates can be frozen.
With ``eliminate_iterations`` > 0, once an accepted step gains less than :data:`ELIMINATE_AFTER` of the cost,
every accepted step is followed by up to that many LM iterations on the eliminated block alone, the others fixed
(embedded point iterations: Jeong, Nistér, Steedly, Szeliski & Kweon,
"Pushing the envelope of modern methods for bundle adjustment", PAMI 2012, §4.2): points whose depth is weakly
determined (low parallax, optimum towards infinity) are re-placed by their own cheap, decoupled steps instead of
holding the damping λ of the joint step up, which else lets the joint step crawl along the soft modes of the cameras.
Progress and cancellation go through the :mod:`core.jobs` reporter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, Reporter
from core.optim.schur import DENSE_W_LIMIT, SchurSystem, elimination_positions


def euclidean_plus(values: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The Euclidean update x <- x + δ."""
    return values + delta


@dataclass
class ParameterBlock:
    """K items of ``ambient``-sized parameters, updated with ``local_size`` parameters each.

    values: (K, ambient). plus(values (K, ambient), delta (K, local_size)) -> (K, ambient).
    frozen: False, True, a bool mask (K,) of frozen items or (K, local_size) of frozen local coordinates.
    """

    name: str
    values: np.ndarray
    local_size: int | None = None
    plus: Callable[[np.ndarray, np.ndarray], np.ndarray] = euclidean_plus
    frozen: bool | np.ndarray = False

    def __post_init__(self) -> None:
        self.values = np.array(self.values, float, ndmin=2)
        if self.values.ndim != 2:
            raise InputError(f"block {self.name!r}: values must be (K, ambient), got {self.values.shape}")
        if self.local_size is None:
            self.local_size = self.values.shape[1]
        if not np.all(np.isfinite(self.values)):
            raise InputError(f"block {self.name!r}: initial values are not finite")

    @property
    def n_items(self) -> int:
        return self.values.shape[0]

    def free_mask(self) -> np.ndarray:
        """(K * local_size,) True for the local coordinates that are optimised."""
        K, k = self.n_items, self.local_size
        frozen = np.asarray(self.frozen, bool)
        if frozen.ndim == 0:
            mask = np.full((K, k), bool(frozen))
        elif frozen.shape == (K,):
            mask = np.repeat(frozen[:, None], k, axis=1)
        elif frozen.shape == (K, k):
            mask = frozen
        else:
            raise InputError(f"block {self.name!r}: frozen must be a bool, ({K},) or ({K}, {k}), got {frozen.shape}")
        return ~mask.reshape(-1)


@dataclass(frozen=True)
class BlockJacobian:
    """Dense Jacobian blocks: block p covers residual rows rows[p] .. rows[p] + n - 1 and the local parameters
    of item items[p]. rows (P,), items (P,), blocks (P, n, local_size)."""

    rows: np.ndarray
    items: np.ndarray
    blocks: np.ndarray

    def to_sparse(self, n_residuals: int, n_items: int) -> sp.csr_matrix:
        P, n, k = self.blocks.shape
        r = (np.asarray(self.rows)[:, None, None] + np.arange(n)[None, :, None]).repeat(k, axis=2)
        c = (np.asarray(self.items)[:, None, None] * k + np.arange(k)[None, None, :]).repeat(n, axis=1)
        return sp.csr_matrix((self.blocks.ravel(), (r.ravel(), c.ravel())), shape=(n_residuals, n_items * k))


ResidualFunction = Callable[[Mapping[str, np.ndarray]], tuple[np.ndarray, Mapping[str, object]]]


@dataclass(frozen=True)
class LMOptions:
    """Stopping criteria, damping and robust loss of :func:`levenberg_marquardt`.

    loss: "squared", "huber" or "cauchy" with ``loss_scale`` (residual units) where it departs from squares.
    damping: "marquardt" (λ diag(JᵀJ)) or "levenberg" (λ I).
    linear_solver: "lu" (sparse LU of the whole system) or "schur" (eliminate the block named ``eliminate``,
    whose items must not share residuals, e.g. the points of a bundle adjustment).
    eliminate_iterations: with linear_solver="schur", up to this many LM iterations on the eliminated block
    alone (the others fixed) after every accepted step once a step decreased the cost by less than
    :data:`ELIMINATE_AFTER` (module docstring; 0: none).
    Stops when the relative cost decrease of an accepted step (with its eliminated-block iterations) < cost_tol,
    the step norm < step_tol (|x| + step_tol) in local coordinates, max |Jᵀ r| < gradient_tol, or after
    max_iterations.
    """

    max_iterations: int = 100
    cost_tol: float = 1e-10
    step_tol: float = 1e-12
    gradient_tol: float = 1e-12
    initial_lambda: float = 1e-3
    damping: str = "marquardt"
    loss: str = "squared"
    loss_scale: float = 1.0
    max_rejections: int = 30
    linear_solver: str = "lu"
    eliminate: str | None = None
    eliminate_iterations: int = 0

    def __post_init__(self) -> None:
        if self.linear_solver not in ("lu", "schur"):
            raise InputError(f"linear_solver must be 'lu' or 'schur', got {self.linear_solver!r}")
        if (self.linear_solver == "schur") != (self.eliminate is not None):
            raise InputError("linear_solver='schur' needs eliminate=<block name> (and only it)")
        for name in ("max_iterations", "eliminate_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise InputError(f"{name} must be an integer >= 0, got {v!r}")
        for name in ("cost_tol", "step_tol", "gradient_tol"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.initial_lambda > 0:
            raise InputError(f"initial_lambda must be > 0, got {self.initial_lambda!r}")
        if self.damping not in ("marquardt", "levenberg"):
            raise InputError(f"damping must be 'marquardt' or 'levenberg', got {self.damping!r}")
        if self.loss not in ("squared", "huber", "cauchy"):
            raise InputError(f"loss must be 'squared', 'huber' or 'cauchy', got {self.loss!r}")
        if not self.loss_scale > 0:
            raise InputError(f"loss_scale must be > 0, got {self.loss_scale!r}")


@dataclass(frozen=True)
class LMResult:
    """Final values per block, costs (0.5 Σ ρ(r²)), iterations (accepted steps), evaluations, stop reason;
    residuals and jacobian: what the residual function returned at the final values."""

    values: dict[str, np.ndarray]
    initial_cost: float
    final_cost: float
    iterations: int
    evaluations: int
    stop_reason: str
    residuals: np.ndarray
    seconds: float
    cost_history: list[float] = field(default_factory=list)
    jacobian: Mapping[str, object] | None = None


def robust_rho(s: np.ndarray, loss: str, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """ρ(s) and ρ'(s) for squared residuals s (m,): squared, Huber or Cauchy with the given scale."""
    c2 = scale * scale
    if loss == "squared":
        return s, np.ones_like(s)
    if loss == "huber":
        small = s <= c2
        root = np.sqrt(np.maximum(s, 1e-300))
        return np.where(small, s, 2 * scale * root - c2), np.where(small, 1.0, scale / root)
    return c2 * np.log1p(s / c2), 1.0 / (1.0 + s / c2)


def _checked_jacobian(b: ParameterBlock, jac: Mapping[str, object], m: int):
    if b.name not in jac:
        raise InputError(f"the residual function returned no Jacobian for block {b.name!r}")
    J = jac[b.name]
    if isinstance(J, BlockJacobian):
        P, n, k = J.blocks.shape
        rows = np.asarray(J.rows)
        if k != b.local_size or (P and (rows.min() < 0 or rows.max() + n > m
                                        or np.min(J.items) < 0 or np.max(J.items) >= b.n_items)):
            raise InputError(f"Jacobian of block {b.name!r}: blocks (P, n, {k}) at rows [{rows.min()}, "
                             f"{rows.max() + n}) do not fit (m={m}, {b.n_items} items of {b.local_size})")
        return J
    J = sp.csr_matrix(J)
    if J.shape != (m, b.n_items * b.local_size):
        raise InputError(f"Jacobian of block {b.name!r} has shape {J.shape}, expected "
                         f"{(m, b.n_items * b.local_size)}")
    return J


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
    g_e. Adds into U, W, g; returns V (K, k, k), g_e (K, k)."""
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
        return V, g_e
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
    for (i, b, items, Bw), unique in zip(full, index[2]):
        kb = b.local_size
        WW = np.matmul(Bw.transpose(0, 2, 1), B_e)                                               # (P, kb, k)
        W_block = W[offsets[i]].reshape(b.n_items, kb, K, k)                                     # a view
        if b.n_items == 1:          # e.g. a shared camera: its W row block is the per-point sum
            sums = (grouping.to_items @ WW.reshape(P, -1)).reshape(K, kb, k)
            W_block[0] += sums.transpose(1, 0, 2)
        elif unique:                # each (item, point) once, e.g. the poses: a plain scatter (rows of no other)
            W_block[items, :, items_e, :] = WW
        else:
            np.add.at(W_block, (items, slice(None), items_e, slice(None)), WW)
    return V, g_e


def _block_products(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Aᵀ B per block: A (P, n, i), B (P, n, j) -> (P, i, j)."""
    return np.matmul(A.transpose(0, 2, 1), B)


def _aligned_products(blocks: list[ParameterBlock], jacs: list, i_elim: int, rows_e: np.ndarray, B_e: np.ndarray,
                      items_e: np.ndarray, m: int, w: np.ndarray, rw_e: np.ndarray, pair_sums: _PairSums):
    """U (n_all, n_all), W (n_all, K k), g_c (n_all,) over all local coordinates of the kept blocks, V (K, k, k)
    and g_e (K, k), when each kept Jacobian is a BlockJacobian whose blocks cover exactly the rows of one
    eliminated block each (at most one per eliminated block), as in bundle adjustment (observation o: pose,
    camera and point blocks on rows 2o, 2o + 1). Sums of dense block products per item pair; the blocks
    present on every eliminated block (e.g. poses, a shared camera) share one product [B_a | ... | B_e]ᵀ[...].
    None otherwise (or when the dense item-pair tables would be too big). rw_e (P_e, n): the weighted
    residuals on the eliminated rows."""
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
        if size * size > DENSE_W_LIMIT or size * K * k > DENSE_W_LIMIT:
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
    U = np.zeros((o, o))
    W = np.zeros((o, K * k))
    g = np.zeros(o)
    V, g_e = _full_block_products(full, B_e, items_e, K, rw_e, offsets, U, W, g, pair_sums.groupings)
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


def _schur_normal_equations(blocks: list[ParameterBlock], jacs: list, free: list[np.ndarray], i_elim: int,
                            positions: np.ndarray, m: int, r: np.ndarray, w: np.ndarray,
                            pair_sums: _PairSums | None = None):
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
    pair_sums = _PairSums() if pair_sums is None else pair_sums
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
    aligned = _aligned_products(blocks, jacs, i_elim, rows_e, B, items, m, w, rw_e, pair_sums)
    if aligned is not None:
        U, W, g_c, V, g_items = aligned
        U, W, g_c = U[np.ix_(kept_free, kept_free)], W[kept_free], g_c[kept_free]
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
    schur = SchurSystem.from_blocks(n_total, positions, U, W, V)
    g = np.empty(n_total)
    g[schur.keep], g[schur.elim] = g_c, g_items[slot_used]
    diag = np.empty(n_total)
    diag[schur.keep] = np.diag(U)
    diag[schur.elim] = np.diagonal(V, axis1=1, axis2=2)[slot_used]
    return schur, g, diag


def schur_normal_equations(blocks: list[ParameterBlock], jac: Mapping[str, object], r: np.ndarray, eliminate: str,
                           row_weights: np.ndarray | None = None):
    """The Gauss-Newton system of residuals r (m,) and Jacobians ``jac`` (as returned by a residual function)
    over the free local parameters of ``blocks``, rows scaled by row_weights (m,) (default 1), with the block
    named ``eliminate`` split off for the Schur complement: (SchurSystem of JᵀJ, g = Jᵀ r (n,), diag(JᵀJ) (n,)),
    the free parameters ordered block after block as in :func:`levenberg_marquardt`.

    Built from the dense Jacobian blocks (no sparse JᵀJ) when the eliminated block's Jacobian is a
    BlockJacobian touching each residual row at most once; else from the assembled sparse matrix (InputError if
    the eliminated items share residuals).
    """
    names = [b.name for b in blocks]
    if eliminate not in names:
        raise InputError(f"eliminate={eliminate!r} is not a parameter block ({names})")
    r = np.asarray(r, float).ravel()
    w = None if row_weights is None else np.asarray(row_weights, float)
    free = [b.free_mask() for b in blocks]
    sizes = [int(f.sum()) for f in free]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    i = names.index(eliminate)
    positions = elimination_positions(free[i], blocks[i].local_size, int(offsets[i]))
    jacs = [_checked_jacobian(b, jac, r.size) for b in blocks]
    built = _schur_normal_equations(blocks, jacs, free, i, positions, r.size, r, w)
    if built is not None:
        return built
    w = np.ones(r.size) if w is None else w
    Jw = sp.diags(w) @ _assemble(blocks, jac, r.size)
    JtJ = (Jw.T @ Jw).tocsc()
    return SchurSystem(JtJ, positions), Jw.T @ (w * r), JtJ.diagonal()


def _assemble(blocks: list[ParameterBlock], jac: Mapping[str, object], m: int) -> sp.csr_matrix:
    parts = []
    for b in blocks:
        if b.name not in jac:
            raise InputError(f"the residual function returned no Jacobian for block {b.name!r}")
        J = jac[b.name]
        J = J.to_sparse(m, b.n_items) if isinstance(J, BlockJacobian) else sp.csr_matrix(J)
        if J.shape != (m, b.n_items * b.local_size):
            raise InputError(f"Jacobian of block {b.name!r} has shape {J.shape}, expected "
                             f"{(m, b.n_items * b.local_size)}")
        parts.append(J[:, b.free_mask()])
    return sp.hstack(parts, format="csc")


#: the eliminated-block iterations start after the first accepted step that decreases the cost by less than this
#: fraction
ELIMINATE_AFTER = 1e-3


def _only_block(blocks: list[ParameterBlock], values: Mapping[str, np.ndarray], name: str) -> list[ParameterBlock]:
    """The blocks at ``values`` with every block but ``name`` frozen (``name`` keeps its own frozen items)."""
    return [ParameterBlock(b.name, values[b.name], local_size=b.local_size, plus=b.plus,
                           frozen=b.frozen if b.name == name else True) for b in blocks]


def levenberg_marquardt(residual_fn: ResidualFunction, blocks: list[ParameterBlock],
                        options: LMOptions = LMOptions(), reporter: Reporter = NULL_REPORTER) -> LMResult:
    """Minimise 0.5 Σ ρ(r_i²) over the free local parameters of ``blocks``.

    residual_fn(values: {name: (K, ambient)}) -> (r (m,), {name: Jacobian (m, K * local) sparse or BlockJacobian}).
    Returns an :class:`LMResult`; raises EstimationError if the initial residuals are not finite.
    """
    start = time.perf_counter()
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise InputError(f"parameter block names must be unique, got {names}")
    values = {b.name: b.values.copy() for b in blocks}
    free = [b.free_mask() for b in blocks]
    sizes = [int(f.sum()) for f in free]
    offsets = np.concatenate([[0], np.cumsum(sizes)])

    def evaluate(vals, with_jacobian=True):
        # a trial step may leave a model's domain: its non-finite residuals reject the step (below), so the
        # floating-point warnings of getting there are not the user's concern
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r, jac = residual_fn(vals)
        r = np.asarray(r, float).ravel()
        return r, jac

    def cost_of(r):
        with np.errstate(over="ignore"):  # a wild trial step: an infinite cost, which rejects it
            return 0.5 * float(robust_rho(r * r, options.loss, options.loss_scale)[0].sum())

    def apply(vals, delta):
        out = {}
        for b, f, o0, o1 in zip(blocks, free, offsets[:-1], offsets[1:]):
            full = np.zeros(b.n_items * b.local_size)
            full[f] = delta[o0:o1]
            out[b.name] = b.plus(vals[b.name], full.reshape(b.n_items, b.local_size)) if o1 > o0 else vals[b.name]
        return out

    r, jac = evaluate(values)
    if not np.all(np.isfinite(r)):
        raise EstimationError("Levenberg-Marquardt: the initial residuals are not finite")
    cost = initial_cost = cost_of(r)
    history = [cost]
    evaluations, iterations, lam, nu = 1, 0, options.initial_lambda, 2.0
    n_free = int(offsets[-1])
    schur_positions = None
    pair_sums = _PairSums()
    if options.linear_solver == "schur":
        if options.eliminate not in names:
            raise InputError(f"eliminate={options.eliminate!r} is not a parameter block ({names})")
        i = names.index(options.eliminate)
        if sizes[i]:
            schur_positions = elimination_positions(free[i], blocks[i].local_size, int(offsets[i]))
    stop = "max_iterations"
    embed = False
    if n_free == 0:
        stop = "no free parameters"
    elif options.max_iterations == 0:
        stop = "max_iterations"
    while n_free and iterations < options.max_iterations:
        reporter.check_cancelled()
        _, drho = robust_rho(r * r, options.loss, options.loss_scale)
        w = np.sqrt(drho)
        built = None
        if schur_positions is not None:
            jacs = [_checked_jacobian(b, jac, r.size) for b in blocks]
            built = _schur_normal_equations(blocks, jacs, free, i, schur_positions, r.size, r,
                                            None if options.loss == "squared" else w, pair_sums)
        if built is not None:
            schur, g, diag = built
        else:
            J = _assemble(blocks, jac, r.size)
            Jw = sp.diags(w) @ J
            JtJ = (Jw.T @ Jw).tocsc()
            g = Jw.T @ (w * r)
            diag = JtJ.diagonal()
            if schur_positions is not None:
                schur = SchurSystem(JtJ, schur_positions)
        if np.max(np.abs(g)) <= options.gradient_tol:
            stop = "gradient_tol"
            break
        if options.damping == "marquardt":
            D = np.maximum(diag, 1e-12 * max(diag.max(), 1e-300))
        else:
            D = np.ones_like(diag)
        accepted = False
        for _ in range(options.max_rejections):
            reporter.check_cancelled()
            try:
                with np.errstate(all="ignore"):
                    if schur_positions is not None:
                        delta = schur.solve(lam * D, g)
                    else:
                        delta = spla.splu((JtJ + sp.diags(lam * D)).tocsc()).solve(-g)
                ok = np.all(np.isfinite(delta))
            except RuntimeError:   # exactly singular factor
                ok = False
            if not ok:
                lam *= nu
                nu *= 2.0
                continue
            x_norm = np.sqrt(sum(float(np.sum(values[n] ** 2)) for n in names))
            if np.linalg.norm(delta) <= options.step_tol * (x_norm + options.step_tol):
                stop = "step_tol"
                break
            trial = apply(values, delta)
            r_new, jac_new = evaluate(trial)
            evaluations += 1
            new_cost = cost_of(r_new) if np.all(np.isfinite(r_new)) else np.inf
            predicted = 0.5 * float(delta @ (lam * D * delta - g))
            rho = (cost - new_cost) / predicted if predicted > 0 else -1.0
            if new_cost < cost and rho > 0:
                accepted = True
                decrease = cost - new_cost
                values, r, jac, cost = trial, r_new, jac_new, new_cost
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            lam *= nu
            nu *= 2.0
        if stop == "step_tol":
            break
        if not accepted:
            stop = "no decrease"
            break
        # the end game only: from a far start (cameras still wrong) a redescending loss could pull points into
        # a wrong basin
        embed = embed or decrease <= ELIMINATE_AFTER * cost
        if embed and schur_positions is not None and options.eliminate_iterations:
            reporter.check_cancelled()
            inner = levenberg_marquardt(residual_fn, _only_block(blocks, values, options.eliminate),
                                        replace(options, max_iterations=options.eliminate_iterations,
                                                eliminate_iterations=0))
            evaluations += inner.evaluations
            if inner.final_cost < cost:
                decrease += cost - inner.final_cost
                values, r, jac, cost = inner.values, inner.residuals, inner.jacobian, inner.final_cost
        iterations += 1
        history.append(cost)
        reporter.update(iterations / max(options.max_iterations, 1), f"LM iteration {iterations}: cost {cost:.6g}")
        if decrease <= options.cost_tol * max(history[-2], 1e-300):
            stop = "cost_tol"
            break
    return LMResult(values=values, initial_cost=initial_cost, final_cost=cost, iterations=iterations,
                    evaluations=evaluations, stop_reason=stop, residuals=r,
                    seconds=time.perf_counter() - start, cost_history=history, jacobian=jac)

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
(Marquardt) or I (Levenberg),
and accepts the step when the cost decreases (gain-ratio update of λ after Nielsen; Madsen, Nielsen & Tingleff,
"Methods for non-linear least squares problems", 2004, §3.2). Robust losses (Huber, Cauchy) are applied by
iteratively reweighting each scalar residual with sqrt(ρ'(r²)). Items or single coordinates can be frozen.
Progress and cancellation go through the :mod:`core.jobs` reporter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, Reporter
from core.optim.schur import SchurSystem, elimination_positions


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
    Stops when the relative cost decrease of an accepted step < cost_tol, the step norm
    < step_tol (|x| + step_tol) in local coordinates, max |Jᵀ r| < gradient_tol, or after max_iterations.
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

    def __post_init__(self) -> None:
        if self.linear_solver not in ("lu", "schur"):
            raise InputError(f"linear_solver must be 'lu' or 'schur', got {self.linear_solver!r}")
        if (self.linear_solver == "schur") != (self.eliminate is not None):
            raise InputError("linear_solver='schur' needs eliminate=<block name> (and only it)")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 0):
            raise InputError(f"max_iterations must be an integer >= 0, got {self.max_iterations!r}")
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
    """Final values per block, costs (0.5 Σ ρ(r²)), iterations (accepted steps), evaluations, stop reason."""

    values: dict[str, np.ndarray]
    initial_cost: float
    final_cost: float
    iterations: int
    evaluations: int
    stop_reason: str
    residuals: np.ndarray
    seconds: float
    cost_history: list[float] = field(default_factory=list)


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
        r, jac = residual_fn(vals)
        r = np.asarray(r, float).ravel()
        return r, jac

    def cost_of(r):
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
    if options.linear_solver == "schur":
        if options.eliminate not in names:
            raise InputError(f"eliminate={options.eliminate!r} is not a parameter block ({names})")
        i = names.index(options.eliminate)
        if sizes[i]:
            schur_positions = elimination_positions(free[i], blocks[i].local_size, int(offsets[i]))
    stop = "max_iterations"
    if n_free == 0:
        stop = "no free parameters"
    elif options.max_iterations == 0:
        stop = "max_iterations"
    while n_free and iterations < options.max_iterations:
        reporter.check_cancelled()
        J = _assemble(blocks, jac, r.size)
        _, drho = robust_rho(r * r, options.loss, options.loss_scale)
        w = np.sqrt(drho)
        Jw = sp.diags(w) @ J
        rw = w * r
        JtJ = (Jw.T @ Jw).tocsc()
        g = Jw.T @ rw
        if np.max(np.abs(g)) <= options.gradient_tol:
            stop = "gradient_tol"
            break
        diag = JtJ.diagonal()
        if options.damping == "marquardt":
            D = np.maximum(diag, 1e-12 * max(diag.max(), 1e-300))
        else:
            D = np.ones_like(diag)
        accepted = False
        if schur_positions is not None:
            schur = SchurSystem(JtJ, schur_positions)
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
        iterations += 1
        history.append(cost)
        reporter.update(iterations / max(options.max_iterations, 1), f"LM iteration {iterations}: cost {cost:.6g}")
        if decrease <= options.cost_tol * max(history[-2], 1e-300):
            stop = "cost_tol"
            break
    return LMResult(values=values, initial_cost=initial_cost, final_cost=cost, iterations=iterations,
                    evaluations=evaluations, stop_reason=stop, residuals=r,
                    seconds=time.perf_counter() - start, cost_history=history)

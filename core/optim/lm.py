"""A generic sparse Levenberg–Marquardt engine over parameter blocks with local parametrisations.

The problem is a set of named :class:`ParameterBlock` s (:mod:`core.optim.blocks`), each holding K items of an
ambient vector (e.g. K lines as 11-vectors, K cameras as 12-vectors) updated through a local parametrisation
``plus(values, delta)`` with ``local_size`` parameters per item (Euclidean by default; manifold updates such
as the orthonormal line update or a rotation update are supplied by the caller). A residual function maps the
current values to a residual vector r (m,) and the Jacobian with respect to the local parameters at
delta = 0, given per block either as a scipy.sparse matrix (m, K * local_size) or as a :class:`BlockJacobian`
(dense blocks at given rows/items, vectorised).

Each iteration solves (JᵀJ + λ D) δ = -Jᵀ r, the normal equations of :mod:`core.optim.schur` (sparse LU, or
with ``linear_solver="schur"`` the Schur complement on the block-diagonal block named by ``eliminate``), with
D = diag(JᵀJ) (Marquardt) or I (Levenberg), and accepts the step when the cost decreases (gain-ratio update of λ
after Nielsen; Madsen, Nielsen & Tingleff, "Methods for non-linear least squares problems", 2004, §3.2).
Robust losses (Huber, Cauchy) are applied by iteratively reweighting each scalar residual with sqrt(ρ'(r²)).
Items or single coordinates can be frozen.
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

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, Reporter
from core.optim.blocks import BlockJacobian, ParameterBlock, free_layout
from core.optim.schur import NormalEquations

# the blocks that callers of levenberg_marquardt build are importable from here too
__all__ = ["BlockJacobian", "ELIMINATE_AFTER", "LMOptions", "LMResult", "ParameterBlock", "ResidualFunction",
           "levenberg_marquardt", "robust_rho"]

ResidualFunction = Callable[[Mapping[str, np.ndarray]], tuple[np.ndarray, Mapping[str, object]]]


@dataclass(frozen=True)
class LMOptions:
    """Stopping criteria, damping and robust loss of :func:`levenberg_marquardt`.

    loss: "squared", "huber" or "cauchy" with ``loss_scale`` (residual units) where it departs from squares.
    damping: "marquardt" (λ diag(JᵀJ)) or "levenberg" (λ I).
    linear_solver: "lu" (sparse LU of the whole system) or "schur" (eliminate the block named ``eliminate``,
    whose items must not share residuals, e.g. the points of a bundle adjustment).
    robust_rows: the loss applies to the first ``robust_rows`` residuals only, the rest (priors) stay squared;
    None: to all of them.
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
    robust_rows: int | None = None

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
        if self.robust_rows is not None and not (isinstance(self.robust_rows, (int, np.integer))
                                                 and self.robust_rows >= 0):
            raise InputError(f"robust_rows must be an integer >= 0 or None, got {self.robust_rows!r}")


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


#: the eliminated-block iterations start after the first accepted step that decreases the cost by less than this
#: fraction
ELIMINATE_AFTER = 1e-3


def _only_block(blocks: list[ParameterBlock], values: Mapping[str, np.ndarray], name: str) -> list[ParameterBlock]:
    """The blocks at ``values`` with every block but ``name`` frozen (``name`` keeps its own frozen items)."""
    return [replace(b, values=values[b.name], frozen=b.frozen if b.name == name else True) for b in blocks]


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
    free, offsets = free_layout(blocks)

    def evaluate(vals):
        # a trial step may leave a model's domain: its non-finite residuals reject the step (below), so the
        # floating-point warnings of getting there are not the user's concern
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r, jac = residual_fn(vals)
        r = np.asarray(r, float).ravel()
        return r, jac

    def rho_of(r):
        # ρ(r²) and ρ'(r²): the loss on the first robust_rows residuals, squares on the rest
        s = r * r
        n = len(s) if options.robust_rows is None else min(int(options.robust_rows), len(s))
        rho, drho = robust_rho(s[:n], options.loss, options.loss_scale)
        return np.concatenate([rho, s[n:]]), np.concatenate([drho, np.ones(len(s) - n)])

    def cost_of(r):
        with np.errstate(over="ignore"):  # a wild trial step: an infinite cost, which rejects it
            return 0.5 * float(rho_of(r)[0].sum())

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
    eliminate = None
    if options.linear_solver == "schur":
        if options.eliminate not in names:
            raise InputError(f"eliminate={options.eliminate!r} is not a parameter block ({names})")
        i = names.index(options.eliminate)
        eliminate = options.eliminate if offsets[i + 1] > offsets[i] else None   # nothing to eliminate: LU
    normal_equations = NormalEquations(blocks, eliminate)
    stop = "max_iterations"
    embed = False
    if n_free == 0:
        stop = "no free parameters"
    elif options.max_iterations == 0:
        stop = "max_iterations"
    while n_free and iterations < options.max_iterations:
        reporter.check_cancelled()
        _, drho = rho_of(r)
        system, g, diag = normal_equations(jac, r, None if options.loss == "squared" else np.sqrt(drho))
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
            with np.errstate(all="ignore"):
                delta = system.solve(lam * D, g)
            if not np.all(np.isfinite(delta)):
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
        if embed and eliminate is not None and options.eliminate_iterations:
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

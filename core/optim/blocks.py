"""The variables and Jacobians of a block-structured least-squares problem.

A problem is a list of named :class:`ParameterBlock` s, each holding K items of an ambient vector (e.g. K
cameras as 12-vectors, K points as 3-vectors) updated through a local parametrisation ``plus(values, delta)``
with ``local_size`` parameters per item, some of which may be frozen. The free local parameters of all blocks,
block after block and item-major inside a block, are the unknowns of the normal equations
(:mod:`core.optim.schur`) and of the Levenberg-Marquardt loop (:mod:`core.optim.lm`). A residual function gives
the Jacobian of each block with respect to its local parameters at delta = 0 either as a scipy.sparse matrix
(m, K * local_size) or as a :class:`BlockJacobian` of dense blocks at given rows and items.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from core.errors import InputError


def euclidean_plus(values: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The Euclidean update x <- x + δ."""
    return values + delta


@dataclass(frozen=True)
class BlockJacobian:
    """Dense Jacobian blocks: block p covers residual rows rows[p] .. rows[p] + n - 1 and the local parameters
    of item items[p]. rows (P,), items (P,), blocks (P, n, local_size)."""

    rows: np.ndarray
    items: np.ndarray
    blocks: np.ndarray

    def to_sparse(self, n_residuals: int, n_items: int) -> sp.csr_matrix:
        """The (n_residuals, n_items * local_size) sparse matrix (blocks on the same entries summed)."""
        P, n, k = self.blocks.shape
        r = (np.asarray(self.rows)[:, None, None] + np.arange(n)[None, :, None]).repeat(k, axis=2)
        c = (np.asarray(self.items)[:, None, None] * k + np.arange(k)[None, None, :]).repeat(n, axis=1)
        return sp.csr_matrix((self.blocks.ravel(), (r.ravel(), c.ravel())), shape=(n_residuals, n_items * k))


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

    def checked_jacobian(self, jac: Mapping[str, object], n_residuals: int) -> BlockJacobian | sp.csr_matrix:
        """This block's Jacobian from a residual function's ``jac`` over n_residuals rows, as a BlockJacobian or
        a CSR matrix (n_residuals, K * local_size); InputError if it is missing or does not fit."""
        if self.name not in jac:
            raise InputError(f"the residual function returned no Jacobian for block {self.name!r}")
        J = jac[self.name]
        if isinstance(J, BlockJacobian):
            P, n, k = J.blocks.shape
            rows = np.asarray(J.rows)
            if k != self.local_size or (P and (rows.min() < 0 or rows.max() + n > n_residuals
                                               or np.min(J.items) < 0 or np.max(J.items) >= self.n_items)):
                raise InputError(f"Jacobian of block {self.name!r}: blocks (P, n, {k}) at rows [{rows.min()}, "
                                 f"{rows.max() + n}) do not fit (m={n_residuals}, {self.n_items} items of "
                                 f"{self.local_size})")
            return J
        J = sp.csr_matrix(J)
        if J.shape != (n_residuals, self.n_items * self.local_size):
            raise InputError(f"Jacobian of block {self.name!r} has shape {J.shape}, expected "
                             f"{(n_residuals, self.n_items * self.local_size)}")
        return J


def free_layout(blocks: Sequence[ParameterBlock]) -> tuple[list[np.ndarray], np.ndarray]:
    """The free local coordinates of ``blocks``: their masks (K * local_size,) per block and the offsets
    (n_blocks + 1,) of each block's first free parameter in the vector of all free parameters."""
    free = [b.free_mask() for b in blocks]
    return free, np.concatenate([[0], np.cumsum([int(f.sum()) for f in free])]).astype(np.int64)

"""3D lines as a Levenberg–Marquardt parameter block (Bartoli & Sturm §5), shared by the perspective and the
ray-sphere line bundle adjustments.

Storage (M, 11): the orthonormal representation (U, W) of Table 4 (U row-major, first column of W); local
update p = (θ1, θ2, θ3, θ) (M, 4), U <- U R(θ1, θ2, θ3), W <- W R(θ) (Jacobian eq. 18 in
:func:`core.geometry.lines.orthonormal_jacobian`).

Constrained cases (the table at the end of §5.3): a line is kept on a sub-family by freezing update
parameters. With L = (σ1 u1 | σ2 u2): u1 is the normal of the plane through the origin and the line, u2 the
direction, σ1/σ2 the distance to the origin; θ1 rotates about u1, θ2 about u2, θ3 about u3, θ changes σ1/σ2.

* ``"free"``: θ1, θ2, θ3, θ.
* ``"fixed_direction"``: θ2, θ (the paper's row).
* ``"fixed_plane"`` (fixed normal to the plane formed with the origin): θ1, θ. The paper's row lists θ alone,
  which also fixes the direction; θ1 rotates the line within the plane and keeps the normal too.
* ``"fixed_distance"`` (to the origin): θ1, θ2, θ3 (the text: "the 3 update parameters θ"; the extracted
  table shows θ2, θ3 only, θ1 also leaves W and hence the distance unchanged).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from core.errors import InputError
from core.geometry.lines import (orthonormal_from_plucker, orthonormal_from_vector, orthonormal_to_vector,
                                 orthonormal_update, plucker_from_orthonormal)
from core.optim.lm import ParameterBlock

LINE_CONSTRAINTS = {
    "free": (0, 1, 2, 3),
    "fixed_direction": (1, 3),
    "fixed_plane": (0, 3),
    "fixed_distance": (0, 1, 2),
}


def line_values(lines: np.ndarray) -> np.ndarray:
    """Orthonormal storage (M, 11) of Plücker lines (M, 6)."""
    return orthonormal_to_vector(*orthonormal_from_plucker(lines))


def lines_from_values(x: np.ndarray) -> np.ndarray:
    """Unit Plücker lines (M, 6) from the storage (M, 11)."""
    return plucker_from_orthonormal(*orthonormal_from_vector(x))


def line_plus(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The 4-parameter update of Table 4 on the storage: x (M, 11), delta (M, 4) -> (M, 11)."""
    return orthonormal_to_vector(*orthonormal_update(*orthonormal_from_vector(x), delta))


def check_constraints(constraints: str | Sequence[str]) -> None:
    """Raise InputError unless ``constraints`` is a name of LINE_CONSTRAINTS or a sequence of them."""
    names = [constraints] if isinstance(constraints, str) else list(constraints)
    bad = [c for c in names if c not in LINE_CONSTRAINTS]
    if bad or not names:
        raise InputError(f"line constraint must be one of {tuple(LINE_CONSTRAINTS)} (or one per line), "
                         f"got {constraints!r}")


def frozen_line_parameters(constraints: str | Sequence[str], n_lines: int) -> np.ndarray:
    """Frozen local coordinates (M, 4) for one constraint name for all lines or one name per line."""
    check_constraints(constraints)
    names = [constraints] * n_lines if isinstance(constraints, str) else list(constraints)
    if len(names) != n_lines:
        raise InputError(f"{len(names)} line constraints for {n_lines} lines")
    frozen = np.ones((n_lines, 4), bool)
    for j, name in enumerate(names):
        frozen[j, list(LINE_CONSTRAINTS[name])] = False
    return frozen


def line_block(lines0: np.ndarray, constraints: str | Sequence[str] = "free") -> ParameterBlock:
    """The LM block "lines" for initial Plücker lines (M, 6) under the given constraints."""
    frozen = frozen_line_parameters(constraints, lines0.shape[0])
    return ParameterBlock("lines", line_values(lines0), 4, line_plus, False if not frozen.any() else frozen)


def is_constrained(constraints: str | Sequence[str]) -> bool:
    names = [constraints] if isinstance(constraints, str) else list(constraints)
    return any(c != "free" for c in names)

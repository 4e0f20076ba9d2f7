"""Error types of the solvers (both are :class:`ValueError`s via :class:`core.errors.InputError`)."""

from __future__ import annotations

from core.errors import InputError


class SolverError(InputError):
    """Malformed solver input: wrong shapes, too few correspondences, non-finite values, bad options."""


class DegenerateSampleError(SolverError):
    """The sample does not determine the solution (the message says why), e.g. duplicated points,
    points all on one radial line or all at the view-field centre: the polynomial eigenvalue
    problem is singular for every value of the parameter."""

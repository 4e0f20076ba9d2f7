"""Error types of the geometry package (both are :class:`ValueError`s via :class:`InputError`)."""

from __future__ import annotations

from core.errors import InputError


class GeometryError(InputError):
    """Malformed geometric input: wrong shapes, too few correspondences, non-finite values."""


class DegenerateConfigurationError(GeometryError):
    """The data do not determine the requested quantity (e.g. a rank-deficient 8-point system)."""

"""The estimator protocol: how a problem plugs into the generic :func:`core.robust.ransac.ransac`.

The RANSAC loop knows no geometry (PoseLib ``robust/ransac_impl.h``, Theia ``solvers/estimator.h``,
scikit-image ``RansacModelProtocol``). A problem supplies an *estimator* object holding its data
(N correspondences, indexed 0..N-1) and these members:

Required
    ``sample_size: int``
        The number of data a minimal (or chosen non-minimal) sample has, e.g. 8 for the linear
        essential matrix, 9 for the paracatadioptric PEP, 15 for the two-parameter fish-eye QEP.
    ``generate_models(sample_indices: ndarray (k,) int) -> list[Model]``
        Solve the problem on the sample: zero, one or several candidate models (a polynomial
        eigenvalue solver returns one candidate per real positive eigenvalue). A model is any
        object the estimator understands -- an array, a tuple, a small dataclass. Degenerate or
        failed samples return ``[]``; they never raise and never return NaN models.
    ``residuals(model) -> ndarray (N,)``
        Non-negative residuals of all N data, vectorised, in the same units as
        ``RansacOptions.threshold``. A datum is an inlier when residual <= threshold, and the
        MSAC score is Σ min(residual², threshold²) (lower is better). A non-finite residual is
        counted as an outlier (the loop never propagates NaN), but estimators should not produce one.

Optional (the loop checks with ``getattr``; the defaults are what it does without them)
    ``residuals_batch(models: list[Model]) -> ndarray (H, N)``
        All hypotheses of one sample at once (default: stack ``residuals`` per model).
    ``refine(model, inlier_mask: ndarray (N,) bool) -> Model | None``
        A non-minimal fit on the inliers, used by local optimisation (LO-RANSAC) and for the
        final polish. ``None`` means "could not refine"; the loop keeps the old model.
    ``is_sample_valid(sample_indices) -> bool``
        Cheap rejection before solving (e.g. points too close together). Default: True.
    ``is_model_valid(model, sample_indices) -> bool``
        Rejection of a candidate before scoring (e.g. a calibration parameter out of range, a
        sample failing cheirality). Default: True.

The data count N is passed to ``ransac`` separately (``ransac(estimator, N, options, sampler)``);
samplers choose which data enter a sample (see :mod:`core.robust.samplers`), and every residual
vector covers all N data, so data a sampler never draws (the central disk of the bucketing
sampler) are still scored.

An autocalibration solver's estimator, for instance, holds the precalibrated points of the
matches, returns (camera parameters, E) pairs from ``generate_models`` and measures the residual
as the square root of eq. (11) on the rays the candidate camera produces; the loop then stays the
same for every model of the hierarchy.
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np

Model = Any


@runtime_checkable
class Estimator(Protocol):
    """The required part of the protocol (see the module docstring for the optional part)."""

    sample_size: int

    def generate_models(self, sample_indices: np.ndarray) -> list[Model]: ...

    def residuals(self, model: Model) -> np.ndarray: ...


def residuals_of(estimator: Estimator, models: Sequence[Model]) -> np.ndarray:
    """Residuals (H, N) of H models, through ``residuals_batch`` when the estimator has it."""
    batch = getattr(estimator, "residuals_batch", None)
    if batch is not None:
        return np.asarray(batch(list(models)), dtype=float)
    return np.stack([np.asarray(estimator.residuals(m), dtype=float) for m in models])


def sample_is_valid(estimator: Estimator, sample_indices: np.ndarray) -> bool:
    check = getattr(estimator, "is_sample_valid", None)
    return True if check is None else bool(check(sample_indices))


def model_is_valid(estimator: Estimator, model: Model, sample_indices: np.ndarray) -> bool:
    check = getattr(estimator, "is_model_valid", None)
    return True if check is None else bool(check(model, sample_indices))


def refine_model(estimator: Estimator, model: Model, inlier_mask: np.ndarray) -> Model | None:
    refine = getattr(estimator, "refine", None)
    return None if refine is None else refine(model, inlier_mask)

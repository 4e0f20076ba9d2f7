"""Robust estimation: the generic RANSAC loop, its samplers and the estimators (one protocol,
:mod:`core.robust.estimator`; every estimator in :mod:`core.robust.estimators`)."""

from core.robust.estimator import Estimator
from core.robust.estimators import EssentialOnRaysEstimator
from core.robust.ransac import (RansacOptions, RansacOptionsError, RansacResult,
                                iterations_for_probability, ransac, required_iterations)
from core.robust.samplers import (BucketingSampler, ProsacSampler, Sampler, SamplerError,
                                  UniformSampler)

__all__ = [
    "Estimator", "EssentialOnRaysEstimator", "RansacOptions", "RansacOptionsError", "RansacResult",
    "iterations_for_probability", "ransac", "required_iterations", "BucketingSampler", "ProsacSampler",
    "Sampler", "SamplerError", "UniformSampler",
]

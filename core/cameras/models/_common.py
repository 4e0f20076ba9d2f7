"""Shared machinery of the concrete radial models: parameter domains and radius clamping.

Every model here declares open lower / closed upper bounds on its parameters (``param_bounds``),
used both to validate a parameter vector and as box constraints by least-squares fits
(``core.cameras.opencv_fisheye.fit_model``). ``r_limit`` is the largest radius on which theta(r)
is defined, strictly increasing and at most pi; ``theta_derivatives`` clamps radii to
[0, r_limit] so that it never returns NaN.
"""

from __future__ import annotations

import math

import numpy as np

from core.cameras.base import CameraModelError, RadialModel

#: radii are clamped a hair inside r_limit where dtheta/dr is singular at the limit
EDGE = 1.0 - 1e-12


class BoundedModel(RadialModel):
    """A radial model whose parameters live in a box lower < p <= upper."""

    #: (lower, upper) per parameter; subclasses override or implement ``param_bounds``
    bounds: tuple[tuple[float, float], ...] = ()

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower (P,) and upper (P,) bounds: a valid vector has lower < p <= upper."""
        lo = np.array([b[0] for b in self.bounds], float)
        hi = np.array([b[1] for b in self.bounds], float)
        return lo, hi

    def validate_params(self, params: np.ndarray) -> None:
        super().validate_params(params)
        params = np.asarray(params, float)
        lo, hi = self.param_bounds()
        for name, v, l, h in zip(self.param_names, params, lo, hi):
            if not (l < v <= h):
                raise CameraModelError(
                    f"{self.name} parameter {name} = {v!r} is outside its domain ({l}, {h}]")

    def clamp(self, r: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Radii (N,) clipped to [0, r_limit] (just inside it when r_limit is finite)."""
        r_hi = self.r_limit(params)
        r = np.asarray(r, float)
        if math.isfinite(r_hi):
            return np.clip(r, 0.0, r_hi * EDGE)
        return np.maximum(r, 0.0)

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.constants() == self.constants()

    def __hash__(self) -> int:
        return hash((type(self).__name__, tuple(sorted(self.constants().items()))))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.constants().items())
        return f"{type(self).__name__}({args})"


def positive_constant(model: str, name: str, value: float) -> float:
    """A finite positive constant of ``model`` as float, else CameraModelError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CameraModelError(f"{model} constant {name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise CameraModelError(f"{model} constant {name} must be finite and > 0, got {value!r}")
    return v


class ThetaMaxRmax:
    """Mixin for the eq. (17) models: constants theta_max (rad, 0 < theta_max <= pi) and r_max (px)."""

    def __init__(self, theta_max: float, r_max: float) -> None:
        self.theta_max = positive_constant(self.name, "theta_max", theta_max)
        self.r_max = positive_constant(self.name, "r_max", r_max)
        if self.theta_max > math.pi:
            raise CameraModelError(
                f"{self.name} constant theta_max must be <= pi rad, got {theta_max!r}")

    def constants(self) -> dict:
        return {"theta_max": self.theta_max, "r_max": self.r_max}


def check_fov(model: str, r_max: float, theta_max: float, limit: float = math.pi) -> None:
    """Validate the arguments of ``initial_params``: r_max > 0, 0 < theta_max < limit."""
    if not (math.isfinite(r_max) and r_max > 0):
        raise CameraModelError(f"{model}: r_max must be finite and > 0, got {r_max!r}")
    if not (math.isfinite(theta_max) and 0 < theta_max < limit):
        raise CameraModelError(
            f"{model}: theta_max must be in (0, {limit:.6g}) rad, got {theta_max!r}")

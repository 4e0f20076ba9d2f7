"""Mirror surfaces of catadioptric cameras in the mirror frame (Mičušík–Pajdla §4.1.1, Fig. 7, 14).

The mirror frame has its origin at the focal point F (the sphere's centre for the spherical mirror) and
its z axis along the mirror's symmetry axis, pointing towards the lens. A viewing ray o + λ d of the lens
meets the mirror at the smallest λ > 0 on the physical sheet; the reflected ray (the ray towards the scene)
is p = d − 2 (d · n̂) n̂ (law of reflection, eq. 24). Surfaces, as implicit functions S(x) = 0:

* parabolic, parameter a:        S = x² + y² + 2 a z − a²,   i.e. z = (a² − ρ²) / (2a)      (§4.1.1)
* hyperbolic, semi-axes (A, B):  S = (z − e)² / A² − ρ² / B² − 1, e = sqrt(A² + B²), sheet z < e;
  the foci are F = 0 and F' = (0, 0, 2e) where the lens of a central camera sits
* spherical, radius R:           S = |x|² − R², the near hemisphere (no single viewpoint, Fig. 12)

Every ray–surface intersection is a quadratic α λ² + β λ + γ = 0 solved in closed form (stable roots,
linear when α = 0). ``rim_radius`` bounds the mirror: hits farther than it from the axis are misses.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from core.errors import InputError


class MirrorError(InputError):
    """Invalid mirror parameters (the message names the value)."""


def _smallest_positive_root(alpha: np.ndarray, beta: np.ndarray, gamma: np.ndarray,
                            accept) -> tuple[np.ndarray, np.ndarray]:
    """Smallest root λ > 0 of α λ² + β λ + γ (N,) that satisfies accept(λ) -> bool (N,).

    Stable formulas (q = −(β + sign(β) sqrt(Δ)) / 2, λ = q / α, γ / q); α = 0 falls back to −γ / β.
    Returns λ (N,) (0 where none) and the validity mask (N,).
    """
    scale = np.maximum(np.abs(beta) ** 2, np.abs(alpha * gamma)) + 1e-300
    linear = np.abs(alpha) * np.maximum(np.abs(gamma), 1e-300) <= 1e-14 * scale
    disc = beta * beta - 4.0 * alpha * gamma
    real = linear | (disc >= 0)
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = -0.5 * (beta + np.where(beta >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(linear, -gamma / np.where(beta != 0, beta, 1.0), q / np.where(alpha != 0, alpha, 1.0))
        r2 = np.where(linear, np.inf, gamma / np.where(q != 0, q, 1.0))
    roots = np.stack([r1, r2], axis=1)
    roots = np.where(np.isfinite(roots) & (roots > 0), roots, np.inf)
    ok = np.stack([accept(roots[:, 0]), accept(roots[:, 1])], axis=1) & np.isfinite(roots)
    roots = np.where(ok, roots, np.inf)
    lam = roots.min(axis=1)
    valid = real & np.isfinite(lam)
    return np.where(valid, lam, 0.0), valid


@dataclass(frozen=True)
class Mirror(ABC):
    """An axially symmetric mirror with its parameters ``params`` (in scene units, e.g. metres)."""

    kind: ClassVar[str]
    param_names: ClassVar[tuple[str, ...]]
    central_model: ClassVar[str]   # the registry model that approximates it (§5.1)

    params: tuple[float, ...]
    rim_radius: float = math.inf

    def __post_init__(self) -> None:
        params = tuple(float(v) for v in np.ravel(self.params))
        if len(params) != len(self.param_names):
            raise MirrorError(f"{self.kind} mirror takes parameters {self.param_names}, got {params}")
        if not all(math.isfinite(v) and v > 0 for v in params):
            raise MirrorError(f"{self.kind} mirror parameters must be finite and > 0, got {params}")
        if not (self.rim_radius > 0):
            raise MirrorError(f"{self.kind} mirror rim_radius must be > 0, got {self.rim_radius!r}")
        object.__setattr__(self, "params", params)

    # ---- per-surface pieces ------------------------------------------------------------------
    @abstractmethod
    def implicit(self, x: np.ndarray) -> np.ndarray:
        """S(x) (N,) at points x (N, 3); zero on the surface."""

    @abstractmethod
    def gradient(self, x: np.ndarray) -> np.ndarray:
        """∇S (N, 3) at points x (N, 3), an unnormalised normal pointing to the lens side."""

    @abstractmethod
    def _quadratic(self, o: np.ndarray, d: np.ndarray):
        """Coefficients (α, β, γ) (N,) of S(o + λ d) = α λ² + β λ + γ."""

    def _on_sheet(self, x: np.ndarray) -> np.ndarray:
        return np.ones(len(x), bool)

    # ---- generic ---------------------------------------------------------------------------------
    def normal(self, x: np.ndarray) -> np.ndarray:
        """Unit normals (N, 3) at surface points x (N, 3), on the side facing the lens (+z side)."""
        g = self.gradient(np.atleast_2d(x))
        return g / np.linalg.norm(g, axis=1, keepdims=True)

    def intersect(self, origins: np.ndarray, directions: np.ndarray, bounded: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of rays o + λ d (N, 3) with the mirror: (points (N, 3), λ (N,), hit mask (N,)).

        A miss (no real root, wrong sheet, beyond the rim if ``bounded``) has hit = False and the point set
        to the origin. ``bounded=False`` extends the surface past the rim (smooth for iterative solvers).
        """
        rim = self.rim_radius if bounded else math.inf
        o = np.atleast_2d(np.asarray(origins, float))
        d = np.atleast_2d(np.asarray(directions, float))
        alpha, beta, gamma = self._quadratic(o, d)

        def accept(lam):
            lam_s = np.where(np.isfinite(lam), lam, 0.0)
            x = o + lam_s[:, None] * d
            rho = np.hypot(x[:, 0], x[:, 1])
            return np.isfinite(lam) & self._on_sheet(x) & (rho <= rim)

        lam, hit = _smallest_positive_root(alpha, beta, gamma, accept)
        x = o + lam[:, None] * d
        return np.where(hit[:, None], x, o), lam, hit

    def reflect(self, x: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Reflected unit directions p = d − 2 (d · n̂) n̂ (N, 3) of unit incoming d (N, 3) at points x (eq. 24)."""
        n = self.normal(x)
        d = np.atleast_2d(directions)
        p = d - 2.0 * np.sum(d * n, axis=1, keepdims=True) * n
        return p / np.linalg.norm(p, axis=1, keepdims=True)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "params": dict(zip(self.param_names, self.params)),
                "rim_radius": None if math.isinf(self.rim_radius) else float(self.rim_radius)}


@dataclass(frozen=True)
class ParabolicMirror(Mirror):
    """z = (a² − ρ²) / (2a): rays parallel to the axis reflect through F (§4.1.1)."""

    kind: ClassVar[str] = "parabolic"
    param_names: ClassVar[tuple[str, ...]] = ("a",)
    central_model: ClassVar[str] = "paracatadioptric"

    def implicit(self, x):
        a = self.params[0]
        return x[:, 0] ** 2 + x[:, 1] ** 2 + 2 * a * x[:, 2] - a * a

    def gradient(self, x):
        a = self.params[0]
        return np.stack([2 * x[:, 0], 2 * x[:, 1], np.full(len(x), 2 * a)], axis=1)

    def _quadratic(self, o, d):
        a = self.params[0]
        alpha = d[:, 0] ** 2 + d[:, 1] ** 2
        beta = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]) + 2 * a * d[:, 2]
        gamma = o[:, 0] ** 2 + o[:, 1] ** 2 + 2 * a * o[:, 2] - a * a
        return alpha, beta, gamma


@dataclass(frozen=True)
class HyperbolicMirror(Mirror):
    """(z − e)² / A² − ρ² / B² = 1, the sheet z < e; rays towards F' = (0, 0, 2e) reflect through F."""

    kind: ClassVar[str] = "hyperbolic"
    param_names: ClassVar[tuple[str, ...]] = ("A", "B")
    central_model: ClassVar[str] = "hyperbolic"

    @property
    def e(self) -> float:
        A, B = self.params
        return math.hypot(A, B)

    @property
    def second_focus(self) -> np.ndarray:
        return np.array([0.0, 0.0, 2.0 * self.e])

    def implicit(self, x):
        A, B = self.params
        return (x[:, 2] - self.e) ** 2 / A ** 2 - (x[:, 0] ** 2 + x[:, 1] ** 2) / B ** 2 - 1.0

    def gradient(self, x):
        # -∇S points to the lens side (+z) on the lower sheet, where z - e < 0
        A, B = self.params
        return -np.stack([-2 * x[:, 0] / B ** 2, -2 * x[:, 1] / B ** 2, 2 * (x[:, 2] - self.e) / A ** 2], axis=1)

    def _quadratic(self, o, d):
        A, B = self.params
        oz = o[:, 2] - self.e
        alpha = d[:, 2] ** 2 / A ** 2 - (d[:, 0] ** 2 + d[:, 1] ** 2) / B ** 2
        beta = 2 * oz * d[:, 2] / A ** 2 - 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]) / B ** 2
        gamma = oz ** 2 / A ** 2 - (o[:, 0] ** 2 + o[:, 1] ** 2) / B ** 2 - 1.0
        return alpha, beta, gamma

    def _on_sheet(self, x):
        return x[:, 2] < self.e


@dataclass(frozen=True)
class SphericalMirror(Mirror):
    """|x| = R centred at the origin; the hemisphere facing the lens (Fig. 12b)."""

    kind: ClassVar[str] = "spherical"
    param_names: ClassVar[tuple[str, ...]] = ("R",)
    central_model: ClassVar[str] = "spherical"

    def implicit(self, x):
        return np.sum(x * x, axis=1) - self.params[0] ** 2

    def gradient(self, x):
        return 2.0 * x

    def _quadratic(self, o, d):
        R = self.params[0]
        return np.sum(d * d, axis=1), 2 * np.sum(o * d, axis=1), np.sum(o * o, axis=1) - R * R


MIRRORS: dict[str, type[Mirror]] = {m.kind: m for m in (ParabolicMirror, HyperbolicMirror, SphericalMirror)}


def make_mirror(kind: str, params, rim_radius: float = math.inf) -> Mirror:
    """Mirror ``kind`` ("parabolic", "hyperbolic", "spherical") with its parameters (scene units)."""
    try:
        cls = MIRRORS[kind]
    except KeyError:
        raise MirrorError(f"unknown mirror kind {kind!r}; known: {', '.join(MIRRORS)}") from None
    return cls(tuple(np.ravel(params)), rim_radius)

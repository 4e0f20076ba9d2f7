"""Para-catadioptric autocalibration: the 9-point quartic PEP of Mičušík–Pajdla §4.1.2, eqs. 12–14.

Camera model (registry name "paracatadioptric", NO mirror flip): p = (u, v, g), g = (a² − r²)/(2a),
r = |u| precalibrated, a > 0 in pixels (theta = 90 deg at r = a). Multiplying p₂ᵀ E p₁ = 0 (eq. 12)
by 4a², with p' = 2a p = (2a u, 2a v, a² − r²), gives per correspondence, in f = (E11 … E33):

    D0 = [ 0       0       0          0       0       0          0          0          r1² r2²     ]
    D1 = [ 0       0      −2u2 r1²    0       0      −2v2 r1²   −2u1 r2²   −2v1 r2²    0           ]
    D2 = [ 4u2u1   4u2v1   0          4v2u1   4v2v1   0          0          0         −(r1² + r2²) ]
    D3 = [ 0       0       2u2        0       0       2v2        2u1        2v1        0           ]
    D4 = [ 0       0       0          0       0       0          0          0          1           ]

(eq. 14 with u → −u; docs/equations.md). The points are scaled by 1/r_max first (§4.3 step 2), a is
returned in pixels. The column structure (E11, E12, E21, E22 only at a², E13 … E32 at a and a³,
E33 at a⁰, a², a⁴) makes the problem even in a after substituting g = a (E13, E23, E31, E32):

    (Q0 + mu Q1 + mu² Q2) (E11, E12, g13, E21, E22, g23, g31, g32, E33) = 0,   mu = a²,
    Q0 = D1 on the g columns + D0 on E33;  Q1 = D2 on E11..E22 and E33 + D3 on the g columns;  Q2 = D4,

(the quartic's roots come in pairs ±a: -a mirrors the rays in z), and :mod:`core.solvers.pep`
reduces that to a 6 x 6 standard eigenproblem (instead of the 36 x 36 companion pencil);
a = sqrt(mu) for mu > 0.

Least squares (N > 9): the rows are weighted by 1 / (|p'1||p'2|) at a reference a_ref (so
that a row is ≈ q₂ᵀ E q₁ on unit rays), the system is squared up by W = P(a_ref) (W^T D_i,
a fixed full-rank weight; §4.2.2's W = D0 is rank one here), and the best candidates are then
polished by Levenberg–Marquardt on the first-order geometric (Sampson) error over a and the pose
(:func:`core.solvers.candidates.polish`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.solvers.candidates import (Candidate, check_points, degeneracy_reasons, polish,
                                     score_candidates)
from core.solvers.errors import DegenerateSampleError, SolverError
from core.solvers.pep import DEGENERATE, ColumnStructure, PepOptions, solve_pep

SAMPLE_SIZE = 9
#: powers of a with a non-zero coefficient per column of f (eq. 14): lowest and highest
STRUCTURE = ColumnStructure(np.array([2, 2, 1, 2, 2, 1, 1, 1, 0]), np.array([2, 2, 3, 2, 2, 3, 3, 3, 4]))
_BLOCK, _MID, _E33 = [0, 1, 3, 4], [2, 5, 6, 7], [8]
#: the same in mu = a² after the substitution g = a (E13, E23, E31, E32)
STRUCTURE_MU = ColumnStructure(np.array([1, 1, 0, 1, 1, 0, 0, 0, 0]), np.array([1, 1, 1, 1, 1, 1, 1, 1, 2]))


@dataclass(frozen=True)
class ParacatadioptricOptions:
    """theta_max: nominal half field of view (rad) giving the reference a_ref = r_max / tan(theta_max / 2)
    used for row weighting and the least-squares weight; theta_range: the admissible half field
    of view theta(r_max) = 2 atan(r_max / a) of a candidate (a -> 0 or inf sends every ray to the
    axis, a spurious zero-error solution); max_candidates: how many are returned;
    polish: least-squares polish of the best ``polish_top`` candidates when N > 9."""

    theta_max: float = math.radians(100.0)
    theta_range: tuple[float, float] = (math.radians(30.0), math.radians(170.0))
    max_candidates: int = 8
    polish: bool = True
    polish_top: int = 2
    pep: PepOptions = field(default_factory=lambda: PepOptions(positive=True))

    def __post_init__(self) -> None:
        if not (isinstance(self.theta_max, (int, float)) and 0 < self.theta_max < math.pi):
            raise SolverError(f"theta_max must be in (0, pi) rad, got {self.theta_max!r}")
        for name in ("max_candidates", "polish_top"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise SolverError(f"ParacatadioptricOptions.{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.pep, PepOptions):
            raise SolverError(f"ParacatadioptricOptions.pep must be a PepOptions, got {type(self.pep).__name__}")
        lo, hi = self.theta_range
        if not (0 < lo < hi < math.pi):
            raise SolverError(f"theta_range must satisfy 0 < lo < hi < pi rad, got {self.theta_range!r}")


def design_rows(u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """The rows of D0 … D4 (eq. 14 without the flip) for points u1, u2 (..., N, 2) -> (..., 5, N, 9)."""
    x1, y1 = u1[..., 0], u1[..., 1]
    x2, y2 = u2[..., 0], u2[..., 1]
    q1 = x1 * x1 + y1 * y1
    q2 = x2 * x2 + y2 * y2
    D = np.zeros(u1.shape[:-1] + (5, 9))
    D[..., 0, 8] = q1 * q2
    D[..., 1, 2], D[..., 1, 5] = -2 * x2 * q1, -2 * y2 * q1
    D[..., 1, 6], D[..., 1, 7] = -2 * x1 * q2, -2 * y1 * q2
    D[..., 2, 0], D[..., 2, 1], D[..., 2, 3], D[..., 2, 4] = 4 * x2 * x1, 4 * x2 * y1, 4 * y2 * x1, 4 * y2 * y1
    D[..., 2, 8] = -(q1 + q2)
    D[..., 3, 2], D[..., 3, 5], D[..., 3, 6], D[..., 3, 7] = 2 * x2, 2 * y2, 2 * x1, 2 * y1
    D[..., 4, 8] = 1.0
    return np.moveaxis(D, -2, -3)


def even_form(D: np.ndarray) -> np.ndarray:
    """Q0, Q1, Q2 (..., 3, R, 9) in mu = a² from D0 … D4 (..., 5, R, 9) (module docstring)."""
    Q = np.zeros(D.shape[:-3] + (3,) + D.shape[-2:])
    Q[..., 0, :, _MID] = D[..., 1, :, _MID]
    Q[..., 0, :, _E33] = D[..., 0, :, _E33]
    Q[..., 1, :, _BLOCK] = D[..., 2, :, _BLOCK]
    Q[..., 1, :, _MID] = D[..., 3, :, _MID]
    Q[..., 1, :, _E33] = D[..., 2, :, _E33]
    Q[..., 2, :, _E33] = D[..., 4, :, _E33]
    return Q


def theta_function(r_max: float, theta_range: tuple[float, float]):
    """theta(r) = 2 atan(r / a) and dtheta/dr = 2a / (a² + r²) for candidates a (px) with
    theta(r_max) inside theta_range (a -> 0 or inf sends every ray to the axis), else None."""
    a_lo = r_max / math.tan(0.5 * theta_range[1])
    a_hi = r_max / math.tan(0.5 * theta_range[0])

    def theta_of(params: np.ndarray, r: np.ndarray):
        a = float(params[0])
        if not (math.isfinite(a) and a_lo <= a <= a_hi):
            return None
        return 2.0 * np.arctan2(r, a), 2.0 * a / (a * a + r * r)
    return theta_of


def solve_paracatadioptric_9pt(u1, u2, r_max: float, options: ParacatadioptricOptions | None = None
                               ) -> list[Candidate]:
    """Candidates (a (1,) px, E) from N >= 9 precalibrated correspondences u1, u2 (N, 2) px.

    N = 9: the minimal PEP; N > 9: the least-squares variant (module docstring). Candidates are
    the real positive finite eigenvalues, scored by eq. (11) on all N correspondences, best first.
    Raises :class:`DegenerateSampleError` (with the reason) for degenerate samples; returns []
    when the problem has no real positive solution.
    """
    options = options or ParacatadioptricOptions()
    u1, u2 = check_points(u1, u2, SAMPLE_SIZE)
    if u1.ndim != 2:
        raise SolverError("solve_paracatadioptric_9pt takes one sample (N, 2); use the batch variant")
    r_max = _check_r_max(r_max)
    result = solve_paracatadioptric_9pt_batch(u1[None], u2[None], r_max, options)[0]
    if isinstance(result, str):
        raise DegenerateSampleError(result)
    return result


def solve_paracatadioptric_9pt_batch(u1, u2, r_max: float,
                                     options: ParacatadioptricOptions | None = None
                                     ) -> list[list[Candidate] | str]:
    """Batched over H samples u1, u2 (H, N, 2): per sample its candidates or the degeneracy reason."""
    options = options or ParacatadioptricOptions()
    u1, u2 = check_points(u1, u2, SAMPLE_SIZE)
    r_max = _check_r_max(r_max)
    H, N, _ = u1.shape
    reasons = degeneracy_reasons(u1, u2, r_max, SAMPLE_SIZE)
    s1, s2 = u1 / r_max, u2 / r_max
    a_ref = 1.0 / math.tan(0.5 * options.theta_max)
    D = design_rows(s1, s2)                                              # (H, 5, N, 9)
    n1 = np.sqrt(4 * a_ref ** 2 * np.sum(s1 * s1, -1) + (a_ref ** 2 - np.sum(s1 * s1, -1)) ** 2)
    n2 = np.sqrt(4 * a_ref ** 2 * np.sum(s2 * s2, -1) + (a_ref ** 2 - np.sum(s2 * s2, -1)) ** 2)
    D = D / (n1 * n2)[:, None, :, None]
    if N > SAMPLE_SIZE:
        W = np.einsum("i,hinc->hnc", a_ref ** np.arange(5), D)          # P(a_ref) (H, N, 9)
        D = np.einsum("hnr,hinc->hirc", W, D)
    bad = np.array([r is not None for r in reasons])
    if bad.any():   # keep the batch well-posed: stand-in rows for samples already rejected
        D[bad] = _SAFE
    sol = solve_pep(even_form(D), options.pep, STRUCTURE_MU)
    theta_of = theta_function(r_max, options.theta_range)
    out: list[list[Candidate] | str] = []
    for h in range(H):
        if reasons[h] is not None:
            out.append(reasons[h])
            continue
        if sol.status[h] == DEGENERATE:
            out.append(f"the polynomial eigenvalue problem is singular (rcond {sol.rcond[h]:.1e})")
            continue
        mu, vecs = sol.of(h)
        a = np.sqrt(mu)
        vecs = vecs.copy()
        vecs[:, _MID] /= a[:, None]                                    # g = a E -> E
        cands = score_candidates(theta_of, [np.array([v * r_max]) for v in a], list(vecs), u1[h], u2[h])
        if N > SAMPLE_SIZE and options.polish:
            top = [polish(theta_of, c, np.array([0.1 * c.params[0]]), (0,), u1[h], u2[h])
                   for c in cands[:options.polish_top]]
            cands = sorted(top + cands[options.polish_top:], key=lambda c: c.sample_error)
        out.append(cands[:options.max_candidates])
    return out


def _safe_rows() -> np.ndarray:
    rng = np.random.default_rng(12345)
    return design_rows(rng.normal(size=(SAMPLE_SIZE, 2)), rng.normal(size=(SAMPLE_SIZE, 2)))


_SAFE = _safe_rows()


def _check_r_max(r_max) -> float:
    try:
        r = float(r_max)
    except (TypeError, ValueError):
        raise SolverError(f"r_max must be a number, got {r_max!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise SolverError(f"r_max must be finite and > 0, got {r_max!r}")
    return r

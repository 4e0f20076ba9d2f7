"""Linearised autocalibration of any radial model: the 9-point and 15-point QEPs of Mičušík–Pajdla
§4.2.2, eqs. 19–21, for every registry :class:`~core.cameras.base.RadialModel` with one or two
free parameters (fish-eye eqs. 15–17, the classic lenses, the unified hyperbolic model, ...).

Rays. With theta(r) from ``model.theta_derivatives`` the ray of eq. 18 is p = (u, g), g = r / tan theta.
It is used divided by |p| = r / sin theta, i.e. as the unit ray x = (sin theta u / r, cos theta), which
stays finite at theta = 90 deg (g = 0) and beyond (g < 0) as long as sin theta > 0. Differentiating the
third component at fixed scale gives, per free parameter k (chain rule, dg/dk = -r theta_k / sin² theta),

    s_k = (dg/dk) sin theta / r = -theta_k / sin theta        (0 at r = 0, where the ray is the axis).

Linearisation (eq. 19) around the current parameters P0: p~ = x + alpha s + beta t with s = (0, 0, c_a s_a),
t = (0, 0, c_b s_b), where alpha = (a - a0) / c_a, beta = (b - b0) / c_b and c_k = 1 / max |s_k| over the
sample makes the eigenvalue O(1). "a" is the first free parameter, "b" the second, in the order of
``free`` (default: all parameters in the model's order): fisheye_linear, fisheye_linear_inv,
paracatadioptric, equisolid, stereographic: a = the model's only parameter; fisheye_rational_1p,
fisheye_asin_1p: a = b'' of eq. 17; fisheye_rational, fisheye_asin: a = a'', b = b'' of eq. 15;
hyperbolic: a = xi, b = gamma (free=(0,) solves xi alone with gamma fixed at params0, a 9-point problem).

* one free parameter: (D0 + alpha D1 + alpha² D2) f = 0, f = vec(E) (9 unknowns, 9 points);
* two: (D0 + alpha D1 + alpha² D2) l = 0 with l = (E11 … E33, bE13, bE23, bE31, bE32, bE33, b²E33)
  (eqs. 20–21, re-derived in docs/equations.md; 15 points); beta is read from the lifted entries as the least-squares ratio
  beta = Σ_k (beta E)_k E_k / Σ_k E_k² over the five pairs (the b² E33 entry is not used).

The column structure reduces these to 6 x 6 (resp. 7 x 7) standard eigenproblems (:mod:`core.solvers.pep`).
Because g is linearised, an eigenvalue is exact only at the linearisation point: every candidate is
re-linearised at its own parameters and re-solved (``iterations`` times, keeping the eigenvalue nearest
alpha = 0), a Newton iteration that converges quadratically for exact data.

The linearisation starts from ``model.initial_params(r_max, theta_max)`` (e.g. a0 = theta_max / r_max,
b0 = 0 for fisheye_rational) unless ``params0`` is given; further first linearisations at points
where one parameter moves theta(r) by a few degrees (``start_angles_deg``) reveal roots that the
first one misses (a minimal sample has several exact solutions). Parameters not in ``free`` stay at ``params0``
(e.g. the unified model's second parameter fixed from the view field, or both solved by the 15-point
form when ``free`` names two).

Least squares (N > sample size): rows are squared up by the fixed weight W = D0 at the first
linearisation point (W^T D_i, §4.2.2 "left-multiplication by D1^T"), re-linearised as above; the
linearisation point itself (with E from the 8-point method) joins the candidates, and the best
candidates are polished by Levenberg–Marquardt on the first-order geometric (Sampson) error
of the exact rays over the free parameters and the pose (:func:`core.solvers.candidates.polish`).

Candidates are scored by eq. (11) on the sample (or all matches in the least-squares variant) and
restricted to parameters in the model's domain with r_limit >= r_max and theta(r_max) in
``theta_range`` (parameters sending every ray to the axis give a spurious zero error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.cameras.base import CameraModelError, RadialModel
from core.geometry import GeometryError, essential_8point
from core.solvers.candidates import (Candidate, check_points, degeneracy_reasons, polish,
                                     rays_from_theta, score_candidates)
from core.solvers.errors import DegenerateSampleError, SolverError
from core.solvers.pep import DEGENERATE, ColumnStructure, PepOptions, solve_pep

#: E entries paired with the lifted beta-entries 9..13 of l
_LIFT_PAIRS = np.array([2, 5, 6, 7, 8])
#: powers of alpha per unknown (eqs. 20–21): E11..E33, then bE13, bE23, bE31, bE32, bE33, b²E33
_STRUCTURE = {
    9: ColumnStructure(np.zeros(9, int), np.array([0, 0, 1, 0, 0, 1, 1, 1, 2])),
    15: ColumnStructure(np.zeros(15, int), np.array([0, 0, 1, 0, 0, 1, 1, 1, 2, 0, 0, 0, 0, 1, 0])),
}


@dataclass(frozen=True)
class RadialQepOptions:
    """iterations: re-linearisations per candidate; start_angles_deg: besides params0, further first
    linearisation points, one per free parameter and angle, where that parameter alone is moved
    until theta(r) on [0, r_max] changes by at most the angle (a minimal problem has several exact
    roots, and one linearisation need not reveal the true one; moving by ray angle treats
    parameters with a weak or second-order effect, such as the arcsine models' b, alike);
    step_tol: stop when |alpha|, |beta| fall below;
    max_candidates: how many are returned; theta_range: admissible theta(r_max) (rad);
    polish / polish_top: least-squares polish of the best candidates when N > sample size;
    pep: eigenvalue selection, with a loose real_tol: the linearisation error may turn a real
    root into a nearly real complex pair, whose real part then starts the re-linearisation."""

    iterations: int = 8
    start_angles_deg: tuple[float, ...] = (-6.0, -3.0, 3.0, 6.0)
    step_tol: float = 1e-12
    max_candidates: int = 8
    theta_range: tuple[float, float] = (math.radians(30.0), math.radians(170.0))
    polish: bool = True
    polish_top: int = 2
    pep: PepOptions = field(default_factory=lambda: PepOptions(real_tol=0.25))

    def __post_init__(self) -> None:
        if not (isinstance(self.iterations, int) and self.iterations >= 0):
            raise SolverError(f"RadialQepOptions.iterations must be an integer >= 0, got {self.iterations!r}")
        for name in ("max_candidates", "polish_top"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise SolverError(f"RadialQepOptions.{name} must be an integer >= 1, got {v!r}")
        if (not isinstance(self.start_angles_deg, tuple)
                or not all(isinstance(v, (int, float)) and math.isfinite(v) and v != 0 and abs(v) < 90
                           for v in self.start_angles_deg)):
            raise SolverError("RadialQepOptions.start_angles_deg must be a tuple of non-zero angles "
                              f"below 90 deg, got {self.start_angles_deg!r}")
        if not (isinstance(self.step_tol, (int, float)) and self.step_tol > 0):
            raise SolverError(f"RadialQepOptions.step_tol must be > 0, got {self.step_tol!r}")
        if not isinstance(self.pep, PepOptions):
            raise SolverError(f"RadialQepOptions.pep must be a PepOptions, got {type(self.pep).__name__}")
        lo, hi = self.theta_range
        if not (0 < lo < hi < math.pi):
            raise SolverError(f"theta_range must satisfy 0 < lo < hi < pi rad, got {self.theta_range!r}")


@dataclass(frozen=True, eq=False)
class RadialProblem:
    """A radial model, the view-field radius r_max (px), the linearisation point params0 (P,) and
    the indices of the free parameters (one or two; the others stay at params0)."""

    model: RadialModel
    r_max: float
    params0: np.ndarray
    free: tuple[int, ...]
    theta_range: tuple[float, float] = (math.radians(30.0), math.radians(170.0))

    def __post_init__(self) -> None:
        r_max = float(self.r_max)
        if not (math.isfinite(r_max) and r_max > 0):
            raise SolverError(f"r_max must be finite and > 0, got {self.r_max!r}")
        p0 = np.array(self.params0, float).reshape(-1)
        try:
            self.model.validate_params(p0)
        except CameraModelError as exc:
            raise SolverError(f"bad linearisation point: {exc}") from None
        free = tuple(int(i) for i in self.free)
        if len(free) not in (1, 2) or len(set(free)) != len(free) or not all(0 <= i < p0.size for i in free):
            raise SolverError(f"free must name one or two distinct parameters of {self.model.name} "
                              f"{self.model.param_names}, got {self.free!r}")
        p0.setflags(write=False)
        object.__setattr__(self, "r_max", r_max)
        object.__setattr__(self, "params0", p0)
        object.__setattr__(self, "free", free)

    @classmethod
    def for_model(cls, model: RadialModel, r_max: float, theta_max: float,
                  free: tuple[int, ...] | None = None, params0=None,
                  theta_range: tuple[float, float] | None = None) -> "RadialProblem":
        """params0 defaults to ``model.initial_params(r_max, theta_max)``, free to all parameters."""
        p0 = model.initial_params(r_max, theta_max) if params0 is None else np.asarray(params0, float)
        free = tuple(range(len(model.param_names))) if free is None else free
        kw = {} if theta_range is None else {"theta_range": theta_range}
        return cls(model, r_max, p0, free, **kw)

    @property
    def n_unknowns(self) -> int:
        return 9 if len(self.free) == 1 else 15

    @property
    def sample_size(self) -> int:
        """9 for one free parameter, 15 for two."""
        return self.n_unknowns

    def start_points(self, angles_deg: tuple[float, ...]) -> list[np.ndarray]:
        """params0 and, per free parameter k and angle, params0 with p_k moved (sign of the angle
        gives the direction) until max over r in [0, r_max] of |theta - theta0| equals |angle|
        (bisection; directions that leave the model's domain first are skipped)."""
        key = tuple(angles_deg)
        cache = self.__dict__.setdefault("_starts", {})
        if key not in cache:
            cache[key] = [self.params0.copy()] + [
                p for k in self.free for ang in angles_deg
                if (p := self._moved(k, math.radians(ang))) is not None]
        return [p.copy() for p in cache[key]]

    def _moved(self, k: int, angle: float) -> np.ndarray | None:
        r = np.linspace(0.0, self.r_max, 65)
        theta0 = self.model.theta(r, self.params0)

        def change(step: float) -> float:
            p = self.params0.copy()
            p[k] += step
            try:
                with np.errstate(all="ignore"):
                    self.model.validate_params(p)
                    if self.model.r_limit(p) < self.r_max * (1 - 1e-12):
                        return math.inf
                    d = np.abs(self.model.theta(r, p) - theta0)
            except (CameraModelError, ValueError, ZeroDivisionError, OverflowError):
                return math.inf
            return float(d.max()) if np.all(np.isfinite(d)) else math.inf

        target = abs(angle)
        step = math.copysign(max(abs(self.params0[k]), 1e-300) * 1e-2, angle)
        if self.params0[k] == 0:   # no natural scale: start from the first-order sensitivity
            _, _, th_p = self.model.theta_derivatives(r, self.params0)
            sens = float(np.abs(th_p[:, k]).max())
            step = math.copysign(target / sens if sens > 0 else 1.0, angle) * 1e-2
        lo, hi = 0.0, None
        for _ in range(80):                        # expand until the change exceeds the target
            c = change(step)
            if not math.isfinite(c):
                hi = step
                break
            if c >= target:
                hi = step
                break
            lo, step = step, step * 2.0
        if hi is None:
            return None
        for _ in range(12):                        # a start needs no precision: ~0.1 % of the step
            mid = 0.5 * (lo + hi)
            if change(mid) < target:
                lo = mid
            else:
                hi = mid
        if change(lo) < 0.5 * target:              # the domain ended before the target angle
            return None
        p = self.params0.copy()
        p[k] += lo
        return p

    def theta_of(self, params: np.ndarray, r: np.ndarray):
        """(theta (N,), dtheta/dr (N,)) at radii r (N,), or None outside the admissible domain."""
        params = np.asarray(params, float)
        try:
            with np.errstate(all="ignore"):
                self.model.validate_params(params)
                if self.model.r_limit(params) < max(self.r_max, float(np.max(r))) * (1 - 1e-12):
                    return None
                theta, th_r, _ = self.model.theta_derivatives(np.append(np.asarray(r, float), self.r_max),
                                                              params)   # theta(r_max) in the same call
                th_max = float(theta[-1])
                theta, th_r = theta[:-1], th_r[:-1]
                if not (self.theta_range[0] <= th_max <= self.theta_range[1]):
                    return None
        except (CameraModelError, ValueError, ZeroDivisionError, OverflowError):
            return None
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(th_r))):
            return None
        return (theta, th_r) if np.all(np.sin(theta[np.asarray(r) > 0]) > 0) else None


def solve_radial_qep(problem: RadialProblem, u1, u2, options: RadialQepOptions | None = None
                     ) -> list[Candidate]:
    """Candidates (params (P,), E) from N >= sample_size precalibrated correspondences u1, u2 (N, 2) px.

    Minimal N: the QEP; larger N: the least-squares variant (module docstring). Best first by
    eq. (11) on the N correspondences. Raises :class:`DegenerateSampleError` with the reason for a
    degenerate sample; returns [] when no admissible real solution exists.
    """
    u1, u2 = check_points(u1, u2, problem.sample_size)
    if u1.ndim != 2:
        raise SolverError("solve_radial_qep takes one sample (N, 2); use solve_radial_qep_batch")
    result = solve_radial_qep_batch(problem, u1[None], u2[None], options)[0]
    if isinstance(result, str):
        raise DegenerateSampleError(result)
    return result


def solve_radial_qep_batch(problem: RadialProblem, u1, u2, options: RadialQepOptions | None = None,
                           params_start: np.ndarray | None = None) -> list[list[Candidate] | str]:
    """Batched over H samples u1, u2 (H, N, 2): per sample its candidates, or the degeneracy reason.

    params_start (H, P) or (P,): per-sample linearisation points (default ``problem.params0``).
    """
    options = options or RadialQepOptions()
    u1, u2 = check_points(u1, u2, problem.sample_size)
    H, N, _ = u1.shape
    n = problem.n_unknowns
    P = problem.params0.size
    start = np.broadcast_to(problem.params0 if params_start is None else np.asarray(params_start, float),
                            (H, P)).copy()
    reasons = degeneracy_reasons(u1, u2, problem.r_max, n)
    lin = _linearise(problem, u1, u2, start)
    for h in range(H):
        if reasons[h] is None and lin.reason[h] is not None:
            reasons[h] = lin.reason[h]
    active = np.array([r is None for r in reasons])
    weight = None
    if N > n:
        weight = _coefficients(lin, n)[:, 0].copy()                       # W = D0 (H, N, n)
    cand_h, cand_p, cand_l = [], [], []
    for i, point in enumerate(problem.start_points(options.start_angles_deg)):
        if i == 0:
            lin_s, start_s = lin, start
        else:
            start_s = start + (point - problem.params0)[None, :]
            lin_s = _linearise(problem, u1, u2, start_s)
        ok = active & np.array([r is None for r in lin_s.reason])
        D = _coefficients(lin_s, n)
        if weight is not None:
            D = np.einsum("hnr,hinc->hirc", weight, D)
        D[~ok] = _SAFE[n]
        sol = solve_pep(D, options.pep, _STRUCTURE[n])
        hyp = sol.hypothesis
        use = ok[hyp] & (sol.status[hyp] != DEGENERATE)
        p, valid = _steps(start_s[hyp], lin_s.scales[hyp], problem.free, sol.values, sol.vectors)
        use &= valid
        cand_h.append(hyp[use])
        cand_p.append(p[use])
        cand_l.append(sol.vectors[use])
        if i == 0:
            for h in np.flatnonzero(active & (sol.status == DEGENERATE)):
                reasons[h] = f"the polynomial eigenvalue problem is singular (rcond {sol.rcond[h]:.1e})"
                active[h] = False
    cand_h = np.concatenate(cand_h).astype(int) if cand_h else np.zeros(0, int)
    cand_p = np.concatenate(cand_p).reshape(-1, P) if cand_h.size else np.zeros((0, P))
    cand_l = np.concatenate(cand_l).reshape(-1, n) if cand_h.size else np.zeros((0, n))
    order = np.argsort(cand_h, kind="stable")     # per sample, in the order of the start points
    cand_h, cand_p, cand_l = cand_h[order], cand_p[order], cand_l[order]
    cand_p, cand_l, alive = _relinearise(problem, u1, u2, weight, cand_h, cand_p, cand_l, options)

    out: list[list[Candidate] | str] = []
    for h in range(H):
        if reasons[h] is not None:
            out.append(reasons[h])
            continue
        sel = np.flatnonzero((cand_h == h) & alive)
        params, vecs = _unique(cand_p[sel], cand_l[sel])
        if N > n and options.polish:     # the linearisation point itself, E by the 8-point method
            start_e = _eight_point(problem, start[h], u1[h], u2[h])
            if start_e is not None:
                params.append(start[h].copy())
                vecs.append(np.concatenate([start_e.reshape(-1), np.zeros(n - 9)]))
        cands = score_candidates(problem.theta_of, params, vecs, u1[h], u2[h])
        if N > n and options.polish and cands:
            scales = np.zeros(P)
            scales[list(problem.free)] = lin.scales[h]
            top = [polish(problem.theta_of, c, scales, problem.free, u1[h], u2[h])
                   for c in cands[:options.polish_top]]
            cands = sorted(top + cands[options.polish_top:], key=lambda c: c.sample_error)
        out.append(cands[:options.max_candidates])
    return out


def parameter_scales(problem: RadialProblem, u1, u2, params) -> np.ndarray:
    """Scales (P,) of the parameters at params on matches u1, u2 (N, 2): c_k = 1 / max |s_k| for the
    free parameters (a unit change moves the rays by about one radian at most), 0 for the fixed."""
    u1, u2 = check_points(u1, u2, 1)
    params = np.asarray(params, float)
    lin = _linearise(problem, u1[None], u2[None], params[None])
    scales = np.zeros(params.size)
    if lin.reason[0] is None:
        scales[list(problem.free)] = lin.scales[0]
    else:
        scales[list(problem.free)] = np.maximum(np.abs(params[list(problem.free)]), 1e-12) * 0.1
    return scales


# ---- internals ------------------------------------------------------------------------------

@dataclass
class _Linearisation:
    x1: np.ndarray       # (H, N, 3) unit rays at the linearisation point
    x2: np.ndarray
    s1: np.ndarray       # (H, N, F) scaled third-component derivatives c_k s_k
    s2: np.ndarray
    scales: np.ndarray   # (H, F) c_k
    reason: list


def _unit_rays_and_slopes(problem: RadialProblem, u: np.ndarray, params: np.ndarray):
    """x (N, 3) and s (N, F) at params (module docstring); None if the point is outside the domain."""
    r = np.linalg.norm(u, axis=1)
    try:
        with np.errstate(all="ignore"):
            if problem.model.r_limit(params) < r.max() * (1 - 1e-12):
                return None
            theta, _, th_p = problem.model.theta_derivatives(r, params)
    except (CameraModelError, ValueError, ZeroDivisionError, OverflowError):
        return None
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(th_p))):
        return None
    sin_t = np.sin(theta)
    pos = r > 0
    if not np.all(sin_t[pos] > 0):
        return None
    scale = np.where(pos, sin_t / np.where(pos, r, 1.0), 0.0)
    x = np.column_stack([u * scale[:, None], np.where(pos, np.cos(theta), 1.0)])
    s = np.where(pos[:, None], -th_p[:, list(problem.free)] / np.where(pos, sin_t, 1.0)[:, None], 0.0)
    return x, s


def _linearise(problem: RadialProblem, u1: np.ndarray, u2: np.ndarray, params: np.ndarray) -> _Linearisation:
    H, N, _ = u1.shape
    F = len(problem.free)
    x1, x2 = np.zeros((H, N, 3)), np.zeros((H, N, 3))
    x1[..., 2] = x2[..., 2] = 1.0
    s1, s2 = np.zeros((H, N, F)), np.zeros((H, N, F))
    reason: list = [None] * H
    same = bool(np.all(params == params[:1]))
    groups = [np.arange(H)] if same else [np.array([h]) for h in range(H)]
    for g in groups:
        both = np.concatenate([u1[g].reshape(-1, 2), u2[g].reshape(-1, 2)])
        res = _unit_rays_and_slopes(problem, both, params[g[0]])
        if res is None:
            for h in g:
                reason[h] = "the points lie outside the model's domain at the linearisation point"
            continue
        x, s = res
        m = len(g) * N
        x1[g], x2[g] = x[:m].reshape(len(g), N, 3), x[m:].reshape(len(g), N, 3)
        s1[g], s2[g] = s[:m].reshape(len(g), N, F), s[m:].reshape(len(g), N, F)
    peak = np.maximum(np.abs(s1).max(axis=1), np.abs(s2).max(axis=1))          # (H, F)
    flat = peak <= 1e-12
    for h in np.flatnonzero(flat.any(axis=1)):
        if reason[h] is None:
            reason[h] = "the camera parameters have no first-order effect on the sample's rays"
    scales = 1.0 / np.where(flat, 1.0, peak)
    return _Linearisation(x1, x2, s1 * scales[:, None, :], s2 * scales[:, None, :], scales, reason)


def _coefficients(lin: _Linearisation, n: int) -> np.ndarray:
    """D0, D1, D2 (H, 3, N, n) of the 9- or 15-unknown QEP (eqs. 20–21)."""
    x1, x2 = lin.x1, lin.x2
    sa1, sa2 = lin.s1[..., 0], lin.s2[..., 0]
    H, N, _ = x1.shape
    D = np.zeros((H, 3, N, n))
    D[:, 0, :, :9] = (x2[..., :, None] * x1[..., None, :]).reshape(H, N, 9)
    D[:, 1, :, 2], D[:, 1, :, 5] = x2[..., 0] * sa1, x2[..., 1] * sa1
    D[:, 1, :, 6], D[:, 1, :, 7] = sa2 * x1[..., 0], sa2 * x1[..., 1]
    D[:, 1, :, 8] = x2[..., 2] * sa1 + sa2 * x1[..., 2]
    D[:, 2, :, 8] = sa1 * sa2
    if n == 15:
        tb1, tb2 = lin.s1[..., 1], lin.s2[..., 1]
        D[:, 0, :, 9], D[:, 0, :, 10] = x2[..., 0] * tb1, x2[..., 1] * tb1
        D[:, 0, :, 11], D[:, 0, :, 12] = tb2 * x1[..., 0], tb2 * x1[..., 1]
        D[:, 0, :, 13] = x2[..., 2] * tb1 + tb2 * x1[..., 2]
        D[:, 1, :, 13] = sa2 * tb1 + tb2 * sa1
        D[:, 0, :, 14] = tb1 * tb2
    return D


def _safe_coefficients(n: int) -> np.ndarray:
    """A well-posed stand-in for inactive (degenerate) hypotheses, keeping the batch structure."""
    rng = np.random.default_rng(12345)
    lin = _Linearisation(*(rng.normal(size=(1, n, 3)) for _ in range(2)),
                         *(rng.normal(size=(1, n, 1 if n == 9 else 2)) for _ in range(2)),
                         np.ones((1, 1)), [None])
    return _coefficients(lin, n)[0]


_SAFE = {9: _safe_coefficients(9), 15: _safe_coefficients(15)}
#: candidates of one sample closer than this (in units of the parameter scales) are one root
_MERGE_TOL = 1e-9


def _betas(l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """beta (C,) from lifted vectors l (C, 15) as the least-squares ratio of the five (beta E, E)
    pairs, and whether it is defined (C,) (the paired E entries not all zero)."""
    e = l[:, _LIFT_PAIRS]
    den = np.einsum("ck,ck->c", e, e)
    has = den > 1e-24
    num = np.einsum("ck,ck->c", l[:, 9:14], e)
    return np.divide(num, den, out=np.zeros_like(num), where=has), has


def _steps(params: np.ndarray, scales: np.ndarray, free: tuple[int, ...], alpha: np.ndarray,
           l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (C, P) after the steps alpha (C,) (and beta from l (C, n) for two free parameters)
    from params (C, P) with scales (C, F); and which are valid (C,) (finite, beta defined)."""
    p = np.array(params, dtype=float)
    p[:, free[0]] += scales[:, 0] * alpha
    valid = np.ones(len(alpha), bool)
    if len(free) == 2:
        beta, has = _betas(l)
        p[:, free[1]] += scales[:, 1] * beta
        valid &= has
    return p, valid & np.all(np.isfinite(p), axis=1)


def _step_sizes(alpha: np.ndarray, l: np.ndarray, n_free: int) -> np.ndarray:
    """|alpha| (+ |beta|; inf where beta is undefined) per solution (C,)."""
    if n_free == 1:
        return np.abs(alpha)
    beta, has = _betas(l)
    return np.where(has, np.abs(alpha) + np.abs(beta), np.inf)


def _nearest_solution(hypothesis: np.ndarray, size: np.ndarray, n_hyp: int):
    """Per hypothesis 0..n_hyp-1 the index of its solution of smallest finite size (first on ties;
    -1 if none) and that size (inf if none)."""
    best = np.full(n_hyp, -1)
    best_size = np.full(n_hyp, np.inf)
    if hypothesis.size:
        order = np.lexsort((np.arange(size.size), size, hypothesis))
        first = order[np.r_[True, hypothesis[order][1:] != hypothesis[order][:-1]]]
        first = first[np.isfinite(size[first])]
        best[hypothesis[first]] = first
        best_size[hypothesis[first]] = size[first]
    return best, best_size


def _relinearise(problem, u1, u2, weight, cand_h, cand_p, cand_l, options):
    """Newton-like refinement: re-linearise each candidate at its parameters and keep the eigen-
    solution nearest to (alpha, beta) = 0. Candidates that coincide with an earlier one of the same
    sample (within ``_MERGE_TOL`` of the parameter scale) are merged, and from the fourth iteration on
    a candidate whose step does not at least halve is dropped (Newton converges quadratically near a
    simple root, a wandering start never). Candidates are sorted by sample (cand_h (C,) ascending).
    Returns updated params (C, P), vectors (C, n), alive (C,)."""
    C = len(cand_h)
    alive = np.ones(C, bool)
    done = np.zeros(C, bool)
    prev = np.full(C, np.inf)
    n = problem.n_unknowns
    free = list(problem.free)
    for it in range(options.iterations):
        todo = np.flatnonzero(alive & ~done)
        if todo.size == 0:
            break
        lin = _linearise(problem, u1[cand_h[todo]], u2[cand_h[todo]], cand_p[todo])
        ok = np.array([r is None for r in lin.reason])
        D = _coefficients(lin, n)
        if weight is not None:
            D = np.einsum("hnr,hinc->hirc", weight[cand_h[todo]], D)
        D[~ok] = _SAFE[n]
        sol = solve_pep(D, options.pep, _STRUCTURE[n])
        best, best_size = _nearest_solution(sol.hypothesis, _step_sizes(sol.values, sol.vectors, len(free)),
                                            todo.size)
        live = ok & (sol.status != DEGENERATE) & (best >= 0)
        alive[todo[~live]] = False
        i = np.flatnonzero(live)
        c = todo[i]
        l_new = sol.vectors[best[i]]
        p_new, valid = _steps(cand_p[c], lin.scales[i], problem.free, sol.values[best[i]], l_new)
        stalled = (best_size[i] > 0.5 * prev[c]) & (best_size[i] > 1e-6) & (it >= 3)
        keep = valid & ~stalled
        alive[c[~keep]] = False
        c, i, p_new, l_new = c[keep], i[keep], p_new[keep], l_new[keep]
        cand_p[c], cand_l[c], prev[c] = p_new, l_new, best_size[i]
        done[c[best_size[i] <= options.step_tol]] = True
        # merge: an updated candidate dies if an earlier live one of its sample is at the same place
        others = np.flatnonzero(alive)
        if c.size and others.size > 1:
            tol = _MERGE_TOL * lin.scales[i]                                          # (U, F)
            close = np.all(np.abs(cand_p[c][:, None, free] - cand_p[others][None, :, free])
                           <= tol[:, None, :], axis=2)
            close &= (cand_h[c][:, None] == cand_h[others][None, :]) & (others[None, :] < c[:, None])
            alive[c[close.any(axis=1)]] = False
    return cand_p, cand_l, alive


def _eight_point(problem: RadialProblem, params: np.ndarray, u1: np.ndarray, u2: np.ndarray):
    """E (3, 3) by the linear 8-point method on the rays at params, or None."""
    r1 = problem.theta_of(params, np.linalg.norm(u1, axis=1))
    r2 = problem.theta_of(params, np.linalg.norm(u2, axis=1))
    if r1 is None or r2 is None:
        return None
    try:
        return essential_8point(rays_from_theta(u1, r1[0]), rays_from_theta(u2, r2[0]))
    except GeometryError:
        return None


def _unique(params: np.ndarray, vecs: np.ndarray) -> tuple[list, list]:
    """Drop candidates whose parameters coincide (several eigenvalues may converge to one root)."""
    keep_p, keep_l = [], []
    for p, l in zip(params, vecs):
        if any(np.all(np.abs(p - q) <= 1e-10 * np.maximum(np.abs(q), 1e-300)) for q in keep_p):
            continue
        keep_p.append(p)
        keep_l.append(l)
    return keep_p, keep_l

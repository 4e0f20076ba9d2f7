"""The one RANSAC loop (MSAC scoring, adaptive termination, LO-RANSAC), knowing no geometry.

Per iteration: draw a sample (``sampler``), reject it with ``is_sample_valid``, solve it
(``generate_models``), drop invalid candidates, score all candidates at once with the MSAC
truncated quadratic Σ min(r², τ²) (Torr & Zisserman 2000; lower is better). On a new best model,
local optimisation (Chum, Matas & Kittler 2003) refits on its inliers with ``refine`` and repeats
while the score improves. The number of iterations adapts to the probability p of drawing an
all-inlier sample under the best model: k = log(1 − confidence) / log(1 − p), clamped to
[min_iterations, max_iterations]; p is the sampler's ``all_inlier_probability`` (the inlier ratio among
the data it draws from, e.g. the previous inliers, per zone for the bucketing sampler) or, for a
sampler without it, w^s with w the inlier ratio over all N data.
Progress and cancellation go through the reporter of :mod:`core.jobs`; all randomness comes from
``numpy.random.default_rng(options.seed)``, so a run is reproducible. See
:mod:`core.robust.estimator` for what an estimator provides.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import InputError
from core.jobs import NULL_REPORTER, Reporter
from core.robust.estimator import (Estimator, model_is_valid, refine_model, residuals_of,
                                   sample_is_valid)
from core.robust.samplers import Sampler, UniformSampler


class RansacOptionsError(InputError):
    """Invalid RANSAC options (the message names the option)."""


@dataclass(frozen=True)
class RansacOptions:
    """Options of :func:`ransac`; validated on construction.

    threshold: inlier threshold on the estimator's residuals (its units), > 0.
    confidence: probability of having drawn one all-inlier sample when stopping, in (0, 1).
    min_iterations / max_iterations: bounds on the number of samples drawn.
    seed: seed of the random generator (int >= 0).
    local_optimization / lo_iterations: LO-RANSAC on/off and the most refits per LO run.
    time_limit_seconds: stop after this wall-clock time (None: no limit).
    max_sample_attempts: draws per iteration until ``is_sample_valid`` accepts one.
    check_every: iterations between reporter updates / cancellation checks.
    batch_size: with an estimator that has ``generate_models_batch``, up to this many samples are
        drawn and solved (and their models scored) in one call; they are then taken in order exactly
        as one at a time, and those past the adaptive stop are dropped unused, so the result does
        not depend on it.
    """

    threshold: float
    confidence: float = 0.999
    max_iterations: int = 10_000
    min_iterations: int = 0
    seed: int = 0
    local_optimization: bool = True
    lo_iterations: int = 10
    time_limit_seconds: float | None = None
    max_sample_attempts: int = 100
    check_every: int = 16
    batch_size: int = 32

    def __post_init__(self) -> None:
        def is_int(v: Any) -> bool:
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

        def is_num(v: Any) -> bool:
            return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)

        if not (is_num(self.threshold) and math.isfinite(self.threshold) and self.threshold > 0):
            raise RansacOptionsError(f"threshold must be a finite number > 0, got {self.threshold!r}")
        if not (is_num(self.confidence) and 0.0 < self.confidence < 1.0):
            raise RansacOptionsError(f"confidence must be in (0, 1), got {self.confidence!r}")
        if not (is_int(self.max_iterations) and self.max_iterations >= 1):
            raise RansacOptionsError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        if not (is_int(self.min_iterations) and 0 <= self.min_iterations <= self.max_iterations):
            raise RansacOptionsError(f"min_iterations must be an integer in [0, max_iterations="
                                     f"{self.max_iterations}], got {self.min_iterations!r}")
        if not (is_int(self.seed) and self.seed >= 0):
            raise RansacOptionsError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.local_optimization, bool):
            raise RansacOptionsError(f"local_optimization must be a bool, got {self.local_optimization!r}")
        if not (is_int(self.lo_iterations) and self.lo_iterations >= 1):
            raise RansacOptionsError(f"lo_iterations must be an integer >= 1, got {self.lo_iterations!r}")
        if self.time_limit_seconds is not None and not (
                is_num(self.time_limit_seconds) and self.time_limit_seconds > 0
                and math.isfinite(self.time_limit_seconds)):
            raise RansacOptionsError(
                f"time_limit_seconds must be None or > 0, got {self.time_limit_seconds!r}")
        if not (is_int(self.max_sample_attempts) and self.max_sample_attempts >= 1):
            raise RansacOptionsError(
                f"max_sample_attempts must be an integer >= 1, got {self.max_sample_attempts!r}")
        if not (is_int(self.check_every) and self.check_every >= 1):
            raise RansacOptionsError(f"check_every must be an integer >= 1, got {self.check_every!r}")
        if not (is_int(self.batch_size) and self.batch_size >= 1):
            raise RansacOptionsError(f"batch_size must be an integer >= 1, got {self.batch_size!r}")


@dataclass
class RansacResult:
    """The best model found (None if no sample gave a valid model) with its statistics.

    inlier_mask (N,) bool: residual <= threshold; score: the MSAC cost Σ min(r², τ²) (inf when
    no model was found); termination: "converged" (adaptive criterion met), "max_iterations"
    or "time_limit"; iterations: samples drawn; n_models_tried: candidates scored;
    n_refinements: accepted local-optimisation refits; seconds: wall-clock time.
    """

    model: Any
    inlier_mask: np.ndarray
    score: float
    iterations: int
    n_models_tried: int
    termination: str
    seconds: float
    n_refinements: int = 0
    residuals: np.ndarray | None = field(default=None, repr=False)

    @property
    def found(self) -> bool:
        return self.model is not None

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inlier_mask))

    @property
    def inlier_ratio(self) -> float:
        return self.n_inliers / max(self.inlier_mask.size, 1)


def _progress_text(iterations: int, best_mask: np.ndarray) -> str:
    """The progress line of a RANSAC run: the best hypothesis's inliers, which its refinement (and the step after
    it) then changes, so the finished step may report another count."""
    return f"RANSAC: {iterations} samples, best hypothesis {int(best_mask.sum())} inliers (before its refinement)"


def required_iterations(inlier_ratio: float, sample_size: int, confidence: float) -> float:
    """log(1 − confidence) / log(1 − w^s): samples needed to draw an all-inlier one (inf if w = 0)."""
    return iterations_for_probability(inlier_ratio ** sample_size, confidence)


def iterations_for_probability(p_good: float, confidence: float) -> float:
    """log(1 − confidence) / log(1 − p): samples needed to draw, with the given confidence, one of
    the kind each draw has probability p of being (inf if p = 0)."""
    if p_good <= 0.0:
        return math.inf
    if p_good >= 1.0:
        return 0.0
    return math.log1p(-confidence) / math.log1p(-p_good)


def _score(residuals: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """MSAC costs (H,) and inlier masks (H, N) of residuals (H, N); non-finite = outlier."""
    r = np.where(np.isfinite(residuals), np.abs(residuals), np.inf)
    return np.minimum(r * r, threshold * threshold).sum(axis=1), r <= threshold


def ransac(estimator: Estimator, n_data: int, options: RansacOptions,
           sampler: Sampler | None = None, reporter: Reporter = NULL_REPORTER) -> RansacResult:
    """Robustly fit ``estimator``'s model to its n_data data (see the module docstring).

    sampler: default :class:`UniformSampler` over all data. Raises ``Cancelled`` (from the
    reporter) when cancelled, :class:`RansacOptionsError` for mismatched inputs.
    """
    if not isinstance(options, RansacOptions):
        raise RansacOptionsError("options must be a RansacOptions")
    n_data = int(n_data)
    k = int(estimator.sample_size)
    if k < 1 or n_data < k:
        raise RansacOptionsError(f"RANSAC needs at least sample_size={k} data, got {n_data}")
    sampler = UniformSampler(n_data) if sampler is None else sampler
    if sampler.n_data != n_data:
        raise RansacOptionsError(f"the sampler covers {sampler.n_data} data, the estimator {n_data}")
    sampler.reset()
    rng = np.random.default_rng(options.seed)
    thr = float(options.threshold)
    t0 = time.perf_counter()

    best_model: Any = None
    best_cost = math.inf
    best_mask = np.zeros(n_data, dtype=bool)
    best_res: np.ndarray | None = None
    required = options.max_iterations
    iterations = n_models = n_refinements = 0
    termination = "max_iterations"

    def local_optimization(model, cost, mask, res):
        nonlocal n_refinements
        for _ in range(options.lo_iterations):
            refined = refine_model(estimator, model, mask)
            if refined is None:
                break
            r = residuals_of(estimator, [refined])
            c, m = _score(r, thr)
            if not c[0] < cost:
                break
            model, cost, mask, res = refined, float(c[0]), m[0], r[0]
            n_refinements += 1
        return model, cost, mask, res

    batch_solve = getattr(estimator, "generate_models_batch", None)
    all_inlier_probability = getattr(sampler, "all_inlier_probability", None)
    pending: list = []   # samples drawn ahead: (sample | None, models, costs, masks, residuals), last first

    def draw():
        for _ in range(options.max_sample_attempts):
            candidate = sampler.sample(k, rng)
            if sample_is_valid(estimator, candidate):
                return candidate
        return None

    def solve_ahead(count: int) -> list:
        """Draw ``count`` samples, solve them (batched when the estimator can) and score all their
        valid models in one residual evaluation."""
        samples = [draw() for _ in range(count)]
        drawn = [smp for smp in samples if smp is not None]
        generated = iter(batch_solve(np.stack(drawn)) if batch_solve is not None and drawn else ())
        per_sample = []
        for smp in samples:
            if smp is None:
                per_sample.append((None, []))
                continue
            models = next(generated) if batch_solve is not None else estimator.generate_models(smp)
            per_sample.append((smp, [m for m in models if model_is_valid(estimator, m, smp)]))
        flat = [m for _, models in per_sample for m in models]
        if flat:
            res_all = residuals_of(estimator, flat)
            costs_all, masks_all = _score(res_all, thr)
        out, start = [], 0
        for smp, models in per_sample:
            stop = start + len(models)
            out.append((smp, models, costs_all[start:stop], masks_all[start:stop], res_all[start:stop])
                       if models else (smp, models, None, None, None))
            start = stop
        return out[::-1]

    while iterations < max(required, options.min_iterations):
        if iterations % options.check_every == 0:
            reporter.check_cancelled()
            reporter.update(iterations / max(required, options.min_iterations, 1),
                            _progress_text(iterations, best_mask))
        if (options.time_limit_seconds is not None
                and time.perf_counter() - t0 > options.time_limit_seconds):
            termination = "time_limit"
            break
        if not pending:
            ahead = 1 if batch_solve is None else min(options.batch_size,
                                                      max(required, options.min_iterations) - iterations)
            pending = solve_ahead(max(ahead, 1))
        iterations += 1
        sample, models, costs, masks, res = pending.pop()
        if sample is None or not models:
            continue
        n_models += len(models)
        j = int(np.argmin(costs))
        if costs[j] < best_cost:
            best_model, best_cost, best_mask, best_res = models[j], float(costs[j]), masks[j], res[j]
            if options.local_optimization:
                best_model, best_cost, best_mask, best_res = local_optimization(
                    best_model, best_cost, best_mask, best_res)
            if all_inlier_probability is not None:
                need = iterations_for_probability(all_inlier_probability(best_mask, k), options.confidence)
            else:
                need = required_iterations(best_mask.sum() / n_data, k, options.confidence)
            required = options.max_iterations if not math.isfinite(need) else int(
                min(options.max_iterations, math.ceil(need)))
    else:
        termination = "converged" if required < options.max_iterations else "max_iterations"

    reporter.update(1.0, _progress_text(iterations, best_mask))
    return RansacResult(model=best_model, inlier_mask=best_mask, score=best_cost,
                        iterations=iterations, n_models_tried=n_models, termination=termination,
                        seconds=time.perf_counter() - t0, n_refinements=n_refinements,
                        residuals=best_res)

"""RANSAC estimators (protocol of :mod:`core.robust.estimator`) over the autocalibration solvers.

The solvers stay pure functions in :mod:`core.solvers` (:mod:`core.solvers.paracatadioptric_9pt`, the
quartic PEP of eqs. 12-14; :mod:`core.solvers.radial_qep`, the linearised QEP of eqs. 19-21); these
classes hold the matches and adapt the solvers to the generic loop :func:`core.robust.ransac.ransac`.

A model is a :class:`~core.solvers.candidates.Candidate` (camera parameters, E). Residuals are the
square root of eq. (11) of Mičušík–Pajdla (≈ the angle in radians between the rays and the best
epipolar plane), computed on the rays the candidate's camera parameters give for every match
(§4.3 step 5). ``refine`` is the least-squares PEP on the inliers linearised at the model, followed
by the geometric polish (:func:`core.solvers.candidates.polish`), also started from the model
itself; the best of these by eq. (11) on the inliers is returned.

Matches are precalibrated points u1, u2 (N, 2) px (``ViewField.to_precalibrated``).
"""

from __future__ import annotations

import numpy as np

from core.geometry import angular_error
from core.solvers.candidates import (Candidate, ThetaFunction, check_points, degeneracy_reasons,
                                     polish, ray_pairs_of, total_error)
from core.solvers.paracatadioptric_9pt import (SAMPLE_SIZE, ParacatadioptricOptions,
                                               solve_paracatadioptric_9pt_batch, theta_function)
from core.solvers.radial_qep import (RadialProblem, RadialQepOptions, parameter_scales,
                                     solve_radial_qep_batch)


class _AutocalibrationEstimator:
    """Shared part: data, residuals, validity checks. Subclasses define the solver calls."""

    sample_size: int
    theta_of: ThetaFunction
    free: tuple[int, ...]

    def __init__(self, u1, u2, r_max: float) -> None:
        self.u1, self.u2 = check_points(u1, u2, self.sample_size)
        if self.u1.ndim != 2:
            raise ValueError("the estimator takes matches u1, u2 of shape (N, 2)")
        self.r_max = float(r_max)

    # ---- protocol -------------------------------------------------------------------------
    def is_sample_valid(self, sample_indices: np.ndarray) -> bool:
        idx = np.asarray(sample_indices, int)
        return degeneracy_reasons(self.u1[idx][None], self.u2[idx][None], self.r_max,
                                  self.sample_size)[0] is None

    def is_model_valid(self, model: Candidate, sample_indices: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(model.params)) and np.all(np.isfinite(model.E))
                    and self.theta_of(model.params, np.array([0.0, self.r_max])) is not None)

    def residuals(self, model: Candidate) -> np.ndarray:
        """sqrt(eq. 11) (N,) in radians; inf for every match if the parameters left the domain."""
        pair = ray_pairs_of(self.theta_of, model.params, self.u1, self.u2)
        if pair is None:
            return np.full(len(self.u1), np.inf)
        return np.sqrt(angular_error(model.E, *pair))

    def residuals_batch(self, models: list[Candidate]) -> np.ndarray:
        """(H, N) residuals of H models."""
        if not models:
            return np.zeros((0, len(self.u1)))
        return np.stack([self.residuals(m) for m in models])

    def generate_models(self, sample_indices: np.ndarray) -> list[Candidate]:
        """Candidates of one sample; [] for a degenerate sample (never raises, never NaN)."""
        return self.generate_models_batch(np.asarray(sample_indices, int)[None])[0]

    def refine(self, model: Candidate, inlier_mask: np.ndarray) -> Candidate | None:
        """Least-squares fit on the inliers (at least sample_size of them), or None."""
        mask = np.asarray(inlier_mask, bool)
        if mask.sum() < self.sample_size:
            return None
        u1, u2 = self.u1[mask], self.u2[mask]
        pair = ray_pairs_of(self.theta_of, model.params, u1, u2)
        starts = []
        if pair is not None:
            own = Candidate(np.asarray(model.params, float), model.E, total_error(model.E, *pair))
            starts.append(polish(self.theta_of, own, self._scales(model.params, u1, u2), self.free, u1, u2))
        result = self._least_squares(u1, u2, model.params)
        if not isinstance(result, str):
            starts.extend(result[:1])
        if not starts:
            return None
        return min(starts, key=lambda c: c.sample_error)

    # ---- batch generation -----------------------------------------------------------------
    def generate_models_batch(self, samples: np.ndarray) -> list[list[Candidate]]:
        """Candidates of H samples (H, sample_size) in one batched PEP solve."""
        samples = np.asarray(samples, int)
        out = self._solve(self.u1[samples], self.u2[samples])
        return [r if isinstance(r, list) else [] for r in out]


class ParacatadioptricEstimator(_AutocalibrationEstimator):
    """The 9-point para-catadioptric PEP (eqs. 12–14); model params (a,) px."""

    sample_size = SAMPLE_SIZE
    free = (0,)

    def __init__(self, u1, u2, r_max: float, options: ParacatadioptricOptions | None = None) -> None:
        super().__init__(u1, u2, r_max)
        self.options = options or ParacatadioptricOptions()
        self.theta_of = theta_function(self.r_max, self.options.theta_range)

    def _solve(self, u1, u2):
        return solve_paracatadioptric_9pt_batch(u1, u2, self.r_max, self.options)

    def _least_squares(self, u1, u2, params):
        return solve_paracatadioptric_9pt_batch(u1[None], u2[None], self.r_max, self.options)[0]

    def _scales(self, params, u1, u2):
        return np.array([0.1 * float(params[0])])


#: RANSAC default: one linearisation (the paper's) and two re-linearisations. On noisy minimal
#: samples more starts and Newton steps do not find the truth more often (measured: 68 % of
#: 9-point samples within 5 % with either, sigma 0.5 px) but cost 3x (9-point) to 12x (15-point).
RANSAC_OPTIONS = RadialQepOptions(start_angles_deg=(), iterations=2)


class RadialQepEstimator(_AutocalibrationEstimator):
    """The linearised 9-point (one free parameter) or 15-point (two) QEP of eqs. 19–21
    (options default to :data:`RANSAC_OPTIONS`)."""

    def __init__(self, problem: RadialProblem, u1, u2, options: RadialQepOptions | None = None) -> None:
        self.problem = problem
        self.sample_size = problem.sample_size
        self.free = problem.free
        super().__init__(u1, u2, problem.r_max)
        self.options = options or RANSAC_OPTIONS
        self.theta_of = problem.theta_of

    def _solve(self, u1, u2):
        return solve_radial_qep_batch(self.problem, u1, u2, self.options)

    def _least_squares(self, u1, u2, params):
        return solve_radial_qep_batch(self.problem, u1[None], u2[None], self.options,
                                      params_start=np.asarray(params, float))[0]

    def _scales(self, params, u1, u2):
        return parameter_scales(self.problem, u1, u2, params)

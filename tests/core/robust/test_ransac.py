"""The generic RANSAC loop with a mock estimator (2D lines), and the essential-on-rays estimator."""

import numpy as np
import pytest

from core.geometry import angle_between_rotations, pose_from_essential, so3_exp
from core.jobs import Cancelled, RecordingReporter
from core.robust import (BucketingSampler, EssentialOnRaysEstimator, ProsacSampler, RansacOptions,
                         RansacOptionsError, ransac, required_iterations)


class LineEstimator:
    """A line n·p = d (|n| = 1) through 2D points (N, 2); residual = distance."""

    sample_size = 2

    def __init__(self, points):
        self.points = np.asarray(points, float)
        self.calls = 0

    def is_sample_valid(self, idx):
        return np.linalg.norm(self.points[idx[0]] - self.points[idx[1]]) > 1e-9

    def generate_models(self, idx):
        self.calls += 1
        p, q = self.points[idx]
        d = q - p
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        return [(n, n @ p)]

    def residuals(self, model):
        n, d = model
        return np.abs(self.points @ n - d)

    def refine(self, model, inlier_mask):
        pts = self.points[inlier_mask]
        if len(pts) < 2:
            return None
        c = pts.mean(axis=0)
        n = np.linalg.svd(pts - c)[2][-1]  # total least squares
        return (n, n @ c)


def line_data(rng, n, outlier_ratio, sigma=0.05):
    n_out = int(round(n * outlier_ratio))
    n_in = n - n_out
    angle = 0.7
    direction = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-direction[1], direction[0]])
    offset = 3.0
    s = rng.uniform(-50, 50, n_in)
    inliers = s[:, None] * direction + offset * normal + sigma * rng.standard_normal(n_in)[:, None] * normal
    outliers = rng.uniform(-50, 50, (n_out, 2))
    pts = np.vstack([inliers, outliers])
    truth = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)]
    perm = rng.permutation(n)
    return pts[perm], truth[perm], normal, offset


def f1(pred, truth):
    tp = np.count_nonzero(pred & truth)
    return 2 * tp / (np.count_nonzero(pred) + np.count_nonzero(truth))


@pytest.mark.parametrize("outlier_ratio", [0.5, 0.8])
@pytest.mark.parametrize("lo", [True, False])
def test_line_fitting_with_outliers(outlier_ratio, lo):
    rng = np.random.default_rng(42)
    sigma = 0.05
    pts, truth, normal, offset = line_data(rng, 500, outlier_ratio, sigma)
    est = LineEstimator(pts)
    opts = RansacOptions(threshold=3 * sigma, seed=1, local_optimization=lo)
    res = ransac(est, len(pts), opts)
    assert res.found and res.termination == "converged"
    n, d = res.model
    if n @ normal < 0:
        n, d = -n, -d
    # the line is found: angle and offset within a few sigma / sqrt(inliers) of the truth
    assert np.degrees(np.arccos(min(1.0, n @ normal))) < 0.2
    assert abs(d - offset) < 0.05
    assert f1(res.inlier_mask, truth) >= 0.95
    assert res.iterations <= opts.max_iterations and res.n_models_tried <= res.iterations
    if lo:
        assert res.n_refinements >= 1
    # the number of samples the adaptive criterion allows for the final inlier ratio was honoured
    need = required_iterations(res.inlier_ratio, 2, opts.confidence)
    assert res.iterations <= np.ceil(need) + 1


def test_deterministic_for_a_seed_and_different_for_another():
    rng = np.random.default_rng(0)
    pts, _, _, _ = line_data(rng, 300, 0.7)
    runs = [ransac(LineEstimator(pts), 300, RansacOptions(threshold=0.15, seed=s, local_optimization=False))
            for s in (7, 7, 8)]
    assert runs[0].iterations == runs[1].iterations
    assert np.array_equal(runs[0].inlier_mask, runs[1].inlier_mask)
    assert np.array_equal(runs[0].model[0], runs[1].model[0])
    assert runs[0].iterations != runs[2].iterations or not np.array_equal(runs[0].model[0], runs[2].model[0])


def test_adaptive_termination_stops_early_on_clean_data():
    rng = np.random.default_rng(1)
    pts, _, _, _ = line_data(rng, 200, 0.0, sigma=0.01)
    est = LineEstimator(pts)
    res = ransac(est, 200, RansacOptions(threshold=0.05, max_iterations=10_000, min_iterations=3))
    assert res.termination == "converged"
    assert res.iterations <= 10  # all points are inliers: a handful of samples suffice
    assert res.n_inliers == 200
    # the criterion itself: 50% inliers, 2-point samples, 99% -> log(0.01)/log(0.75) = 16.0
    assert np.isclose(required_iterations(0.5, 2, 0.99), np.log(0.01) / np.log(0.75))


def test_cancel_raises_and_progress_is_reported():
    rng = np.random.default_rng(2)
    pts, _, _, _ = line_data(rng, 300, 0.95)
    reporter = RecordingReporter(cancel_after=3)
    with pytest.raises(Cancelled):
        ransac(LineEstimator(pts), 300, RansacOptions(threshold=0.15, max_iterations=100_000,
                                                     min_iterations=100_000, check_every=8), reporter=reporter)
    assert len(reporter.updates) == 3
    rec = RecordingReporter()
    ransac(LineEstimator(pts), 300, RansacOptions(threshold=0.15, max_iterations=200), reporter=rec)
    fractions = [u[0] for u in rec.updates]
    assert fractions[-1] == 1.0 and all(0 <= f <= 1 for f in fractions)


def test_time_limit_and_max_iterations_terminate():
    rng = np.random.default_rng(3)
    pts, _, _, _ = line_data(rng, 300, 0.97)
    res = ransac(LineEstimator(pts), 300, RansacOptions(threshold=0.15, max_iterations=50))
    assert res.termination == "max_iterations" and res.iterations == 50
    res = ransac(LineEstimator(pts), 300, RansacOptions(threshold=0.15, max_iterations=10**8,
                                                        min_iterations=10**8, time_limit_seconds=0.2))
    assert res.termination == "time_limit" and res.seconds < 2.0


def test_no_model_is_a_value_not_nan():
    class Never(LineEstimator):
        def generate_models(self, idx):
            return []
    pts = np.random.default_rng(4).random((20, 2))
    res = ransac(Never(pts), 20, RansacOptions(threshold=0.1, max_iterations=30))
    assert not res.found and res.n_inliers == 0 and res.score == np.inf and res.n_models_tried == 0


@pytest.mark.parametrize("kwargs", [
    dict(threshold=0.0), dict(threshold=-1.0), dict(threshold=float("nan")),
    dict(threshold=1.0, confidence=1.0), dict(threshold=1.0, confidence=0.0),
    dict(threshold=1.0, max_iterations=0), dict(threshold=1.0, min_iterations=5, max_iterations=4),
    dict(threshold=1.0, seed=-1), dict(threshold=1.0, seed=1.5), dict(threshold=1.0, lo_iterations=0),
    dict(threshold=1.0, time_limit_seconds=0.0), dict(threshold=1.0, local_optimization="yes"),
])
def test_options_validate(kwargs):
    with pytest.raises(RansacOptionsError):
        RansacOptions(**kwargs)
    assert issubclass(RansacOptionsError, ValueError)


def test_options_are_frozen():
    opts = RansacOptions(threshold=1.0)
    with pytest.raises(AttributeError):
        opts.threshold = 2.0


# --- the essential matrix on rays (fish-eye, 200 degrees) through the same loop ---------------

def _fisheye_matches(rng, n, outlier_ratio, sigma):
    cos_max = np.cos(np.radians(100))
    z = rng.uniform(cos_max, 1, 4 * n)
    phi = rng.uniform(0, 2 * np.pi, 4 * n)
    s = np.sqrt(1 - z * z)
    X1 = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1) * rng.uniform(2, 10, (4 * n, 1))
    R = so3_exp([0.2, -0.4, 0.1])
    t = np.array([0.8, 0.0, 0.6])
    X2 = X1 @ R.T + t
    q1 = X1 / np.linalg.norm(X1, axis=1, keepdims=True)
    q2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
    keep = np.flatnonzero(q2[:, 2] >= cos_max)[:n]
    q1, q2 = q1[keep], q2[keep]

    def noisy(q):
        d = sigma * rng.standard_normal(q.shape)
        d -= np.einsum("ij,ij->i", d, q)[:, None] * q
        p = q + d
        return p / np.linalg.norm(p, axis=1, keepdims=True)

    q1, q2 = noisy(q1), noisy(q2)
    outlier = rng.random(n) < outlier_ratio
    random_dirs = rng.standard_normal((outlier.sum(), 3))
    random_dirs[:, 2] = np.abs(random_dirs[:, 2])
    q2[outlier] = random_dirs / np.linalg.norm(random_dirs, axis=1, keepdims=True)
    return q1, q2, ~outlier, R, t


@pytest.mark.parametrize("sampler_kind", ["uniform", "bucketing", "prosac"])
def test_essential_on_rays_with_outliers(sampler_kind):
    rng = np.random.default_rng(6)
    sigma = 1e-3
    n = 300
    q1, q2, truth, R, t = _fisheye_matches(rng, n, 0.4, sigma)
    est = EssentialOnRaysEstimator(q1, q2)
    if sampler_kind == "bucketing":
        # radius ~ angle off-axis for an equidistant fish-eye of r_max = 100 px at 100 degrees
        radii = np.degrees(np.arccos(np.clip(np.c_[q1[:, 2], q2[:, 2]], -1, 1)))
        sampler = BucketingSampler(radii, 100.0, central_fraction=0.15)
    elif sampler_kind == "prosac":
        scores = truth + 0.5 * rng.random(n)  # informative but imperfect scores
        sampler = ProsacSampler(scores)
    else:
        sampler = None
    # residual = sqrt(eq. 11) ~ sigma |N(0, 1)|: 3 sigma keeps 99.7 % of the inliers
    res = ransac(est, n, RansacOptions(threshold=3 * sigma, seed=3), sampler)
    assert res.found
    assert f1(res.inlier_mask, truth) >= 0.95
    R_est, t_est, front = pose_from_essential(res.model, q1[res.inlier_mask], q2[res.inlier_mask])
    assert np.degrees(angle_between_rotations(R_est, R)) < 0.3
    assert np.degrees(np.arccos(np.clip(t_est @ t, -1, 1))) < 1.0
    assert front.mean() > 0.95
    # residuals are radians: at the returned model the inliers' RMS is about sigma (chi²(1))
    rms = np.sqrt(np.mean(res.residuals[truth] ** 2))
    assert 0.7 * sigma < rms < 1.5 * sigma


class MultiCandidateLineEstimator(LineEstimator):
    """Like a polynomial-eigenvalue solver: several candidates per sample, scored in one batch."""

    def __init__(self, points):
        super().__init__(points)
        self.batch_sizes = []

    def generate_models(self, idx):
        (n, d), = super().generate_models(idx)
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        return [(rot @ n, rot @ n @ self.points[idx[0]]), (n, d), (n, d + 5.0)]

    def residuals_batch(self, models):
        self.batch_sizes.append(len(models))
        return np.stack([self.residuals(m) for m in models])

    def is_model_valid(self, model, idx):
        return abs(model[1]) < 1e6


def test_several_candidates_per_sample_are_scored_in_one_batch():
    rng = np.random.default_rng(8)
    pts, truth, normal, offset = line_data(rng, 300, 0.5)
    est = MultiCandidateLineEstimator(pts)
    res = ransac(est, 300, RansacOptions(threshold=0.15, seed=2, local_optimization=False))
    assert set(est.batch_sizes) == {3}  # every sample's three candidates in one call
    assert res.n_models_tried == 3 * len(est.batch_sizes)
    assert f1(res.inlier_mask, truth) >= 0.95
    assert abs(abs(res.model[0] @ normal) - 1) < 1e-3


def test_invalid_models_and_samples_are_never_scored():
    rng = np.random.default_rng(9)
    pts, truth, normal, offset = line_data(rng, 200, 0.3)

    class NoSteepLines(LineEstimator):
        def is_model_valid(self, model, idx):
            return abs(model[0][1]) > 0.5  # normals far from the x axis only

    est = NoSteepLines(pts)
    res = ransac(est, 200, RansacOptions(threshold=0.15, seed=0, local_optimization=False))
    assert abs(res.model[0][1]) > 0.5
    duplicate = np.vstack([pts[:1]] * 5)  # every sample degenerate: rejected, no model
    res = ransac(LineEstimator(duplicate), 5, RansacOptions(threshold=0.1, max_iterations=20,
                                                           max_sample_attempts=3))
    assert not res.found and res.iterations == 20


def test_essential_estimator_rejects_degenerate_samples():
    rng = np.random.default_rng(10)
    q1, q2, _, _, _ = _fisheye_matches(rng, 50, 0.0, 0.0)
    est = EssentialOnRaysEstimator(np.repeat(q1[:1], 50, 0), np.repeat(q2[:1], 50, 0))
    assert est.generate_models(np.arange(8)) == []
    assert not EssentialOnRaysEstimator(q1, q2).is_sample_valid(np.array([0, 0, 1, 2, 3, 4, 5, 6]))
    est = EssentialOnRaysEstimator(q1, q2)
    E = est.generate_models(np.arange(8))[0]
    assert est.residuals(E).max() < 1e-10  # exact data: zero angular residual
    assert est.refine(E, np.arange(50) < 7) is None  # too few inliers to refit

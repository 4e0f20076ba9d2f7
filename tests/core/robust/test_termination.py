"""Adaptive termination from the sampler's own all-inlier probability: samples drawn from a subset
(the previous step's inliers, the bucketing zones) need as many iterations as that subset's inlier
ratio asks for, not the ratio over all data."""

import numpy as np

from core.robust import BucketingSampler, RansacOptions, UniformSampler, ransac, required_iterations
from core.robust.ransac import iterations_for_probability


def test_bucketing_probability_matches_the_frequency_of_all_inlier_samples():
    rng = np.random.default_rng(41)
    radii = rng.uniform(0, 100, 900)
    zone_ratio = np.where(radii < 100 / np.sqrt(3), 0.9, np.where(radii < 100 * np.sqrt(2 / 3), 0.7, 0.5))
    inlier = rng.random(900) < zone_ratio
    sampler = BucketingSampler(radii, 100.0)
    for k in (8,):                                           # quotas 3, 3, 2 with the 2 at a random zone
        p = sampler.all_inlier_probability(inlier, k)
        draws = 10000
        hits = sum(bool(inlier[sampler.sample(k, rng)].all()) for _ in range(draws))
        sd = np.sqrt(p * (1 - p) / draws)
        assert abs(hits / draws - p) < 4 * sd + 0.1 * p     # binomial spread (+ without-replacement bias)
        overall = inlier.mean() ** k
        assert p < overall                               # the weak outer zone counts per quota


class Line:
    sample_size = 2

    def __init__(self, pts):
        self.pts = pts

    def generate_models(self, idx):
        p, q = self.pts[idx]
        d = q - p
        if np.linalg.norm(d) < 1e-12:
            return []
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        return [(n, n @ p)]

    def residuals(self, model):
        n, d = model
        return np.abs(self.pts @ n - d)


def test_sampling_the_previous_inliers_stops_by_their_inlier_ratio():
    rng = np.random.default_rng(42)
    n = 1000
    s = rng.uniform(-50, 50, n)
    pts = np.c_[s, 0.5 * s + 2.0] + 0.01 * rng.standard_normal((n, 2))
    outlier = np.arange(n) >= 300                         # 70 % outliers over all data
    pts[outlier] = rng.uniform(-50, 50, (outlier.sum(), 2))
    previous = np.flatnonzero(~outlier)[:280].tolist() + np.flatnonzero(outlier)[:20].tolist()
    opts = RansacOptions(threshold=0.05, seed=1, local_optimization=False, max_iterations=5000)
    res = ransac(Line(pts), n, opts, UniformSampler(n, np.array(previous)))
    # the candidates are 280 / 300 inliers: about 5 samples give 99.9 % confidence (not ~73 for 30 %)
    assert res.termination == "converged"
    ratio = np.mean(res.inlier_mask[previous])
    assert res.iterations <= int(np.ceil(iterations_for_probability(ratio ** 2, 0.999))) + 1
    assert res.iterations < required_iterations(res.inlier_ratio, 2, 0.999) / 4
    assert np.sum(res.inlier_mask & ~outlier) >= 295

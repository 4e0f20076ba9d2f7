"""Batched hypothesis generation in the RANSAC loop: samples solved together give exactly the result of
solving them one at a time, and the batched 8-point solver agrees with the single one."""

import numpy as np
import pytest

from core.geometry import so3_exp
from core.geometry.essential import essential_8point, essential_8point_batch
from core.robust import EssentialOnRaysEstimator, ProsacSampler, RansacOptions, ransac


def _rays(rng, n, outlier_ratio, sigma=1e-3):
    """Unit rays over 200 degrees in two views, noise sigma (rad), a fraction of random second rays."""
    z = rng.uniform(np.cos(np.radians(100)), 1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    X1 = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1) * rng.uniform(2, 10, (n, 1))
    X2 = X1 @ so3_exp([0.1, -0.3, 0.2]).T + np.array([0.6, 0.1, 0.8])
    q1 = X1 / np.linalg.norm(X1, axis=1, keepdims=True)
    q2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
    q1 = q1 + sigma * rng.standard_normal(q1.shape)
    q2 = q2 + sigma * rng.standard_normal(q2.shape)
    outlier = rng.random(n) < outlier_ratio
    q2[outlier] = rng.standard_normal((int(outlier.sum()), 3))
    return (q1 / np.linalg.norm(q1, axis=1, keepdims=True), q2 / np.linalg.norm(q2, axis=1, keepdims=True),
            ~outlier)


class OneAtATime:
    """The estimator without ``generate_models_batch``: the loop solves each sample on its own."""

    def __init__(self, inner):
        self.inner = inner
        self.sample_size = inner.sample_size

    def __getattr__(self, name):
        if name == "generate_models_batch":
            raise AttributeError(name)
        return getattr(self.inner, name)


class CountingBatches(EssentialOnRaysEstimator):
    def __init__(self, *args):
        super().__init__(*args)
        self.batches = []

    def generate_models_batch(self, samples):
        self.batches.append(len(samples))
        return super().generate_models_batch(samples)


@pytest.mark.parametrize("prosac", [False, True])
def test_batched_samples_give_the_one_at_a_time_result(prosac):
    rng = np.random.default_rng(21)
    q1, q2, truth = _rays(rng, 400, 0.4)
    scores = truth + rng.random(400) if prosac else None

    def run(est, batch_size=32):
        sampler = ProsacSampler(scores) if prosac else None
        return ransac(est, 400, RansacOptions(threshold=3e-3, seed=5, batch_size=batch_size), sampler)

    batched = CountingBatches(q1, q2)
    a = run(batched)
    b = run(OneAtATime(EssentialOnRaysEstimator(q1, q2)))
    c = run(CountingBatches(q1, q2), batch_size=1)
    assert max(batched.batches) > 1                          # samples really were solved together
    assert sum(batched.batches) - a.iterations < 32          # at most one batch drawn past the stop
    for other in (b, c):
        assert other.iterations == a.iterations and other.n_models_tried == a.n_models_tried
        assert np.array_equal(other.inlier_mask, a.inlier_mask)
        assert other.score == pytest.approx(a.score, rel=1e-9)
        assert min(np.abs(other.model - a.model).max(), np.abs(other.model + a.model).max()) < 1e-9
    tp = np.sum(a.inlier_mask & truth)
    assert 2 * tp / (a.inlier_mask.sum() + truth.sum()) > 0.95


def test_batched_8point_matches_the_single_solver_and_flags_degenerate_samples():
    rng = np.random.default_rng(22)
    q1, q2, _ = _rays(rng, 80, 0.0, sigma=1e-3)
    samples = np.stack([rng.choice(80, 8, replace=False) for _ in range(10)])
    samples[3] = samples[3][0]                                # one correspondence eight times
    E, ok = essential_8point_batch(q1[samples], q2[samples])
    assert ok.tolist() == [h != 3 for h in range(10)]
    for h in np.flatnonzero(ok):
        single = essential_8point(q1[samples[h]], q2[samples[h]])
        assert min(np.abs(E[h] - single).max(), np.abs(E[h] + single).max()) < 1e-9
        assert np.allclose(np.linalg.svd(E[h], compute_uv=False), [1, 1, 0], atol=1e-9)
    est = EssentialOnRaysEstimator(q1, q2)
    models = est.generate_models_batch(samples)
    assert models[3] == [] and all(len(m) == 1 for i, m in enumerate(models) if i != 3)

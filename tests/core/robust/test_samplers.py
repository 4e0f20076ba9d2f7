"""Samplers: uniform, bucketing over equal-area zones with an excluded centre (§4.3), PROSAC."""

import math

import numpy as np
import pytest

from core.robust import BucketingSampler, ProsacSampler, SamplerError, UniformSampler
from core.viewfield.precalibration import ViewField


def _uniform_disk_radii(rng, n, r_max):
    return r_max * np.sqrt(rng.random(n))  # area-uniform over the disk


def test_zones_have_equal_area_and_hold_a_third_of_uniform_points():
    r_max = 500.0
    rng = np.random.default_rng(0)
    sampler = BucketingSampler(_uniform_disk_radii(rng, 30000, r_max), r_max)
    edges = (0.0, *sampler.zone_edges, r_max)
    areas = [math.pi * (edges[i + 1] ** 2 - edges[i] ** 2) for i in range(3)]
    assert np.allclose(areas, math.pi * r_max**2 / 3)
    counts = np.bincount(sampler.zone, minlength=3)
    assert np.all(np.abs(counts / 30000 - 1 / 3) < 0.015)


def test_central_disk_is_never_sampled_and_every_zone_is_in_every_sample():
    r_max = 400.0
    rng = np.random.default_rng(1)
    radii = _uniform_disk_radii(rng, 600, r_max)
    sampler = BucketingSampler(radii, r_max, central_fraction=0.3)
    central = radii < 0.3 * r_max
    assert central.sum() > 30 and not sampler.samplable_mask[central].any()
    drawn = np.zeros(600, int)
    draw_rng = np.random.default_rng(2)
    per_zone_9, per_zone_8 = [], []
    for _ in range(2000):
        s9 = sampler.sample(9, draw_rng)
        s8 = sampler.sample(8, draw_rng)
        for s, store in ((s9, per_zone_9), (s8, per_zone_8)):
            assert np.unique(s).size == s.size
            drawn[s] += 1
            store.append(np.bincount(sampler.zone[s], minlength=3))
    assert drawn[central].sum() == 0
    assert np.all(drawn[~central] > 0)  # everything outside the disk gets drawn
    assert np.all(np.array(per_zone_9) == 3)
    z8 = np.array(per_zone_8)
    assert np.all(np.sort(z8, axis=1) == [2, 3, 3])
    # the zone that gets only two points is random, each zone about a third of the time
    short = np.argmin(z8, axis=1)
    assert np.all(np.abs(np.bincount(short, minlength=3) / 2000 - 1 / 3) < 0.05)


def test_sparse_zone_passes_its_share_on_and_too_few_points_raise():
    r_max = 100.0
    radii = np.r_[np.full(2, 10.0), np.full(20, 70.0), np.full(20, 90.0)]  # zone 0 has only 2 points
    sampler = BucketingSampler(radii, r_max)
    rng = np.random.default_rng(3)
    for _ in range(50):
        s = sampler.sample(15, rng)
        counts = np.bincount(sampler.zone[s], minlength=3)
        assert counts[0] == 2 and counts.sum() == 15 and np.unique(s).size == 15
    with pytest.raises(SamplerError):
        BucketingSampler(np.full(5, 80.0), r_max).sample(9, rng)
    with pytest.raises(SamplerError):
        BucketingSampler(radii, r_max, central_fraction=0.6)


def test_bucketing_from_pixels_uses_precalibrated_radii():
    vf = ViewField((500.0, 400.0), (300.0, 150.0), 0.0)
    # along the minor axis (y) the precalibrated radius doubles: 100 px -> r = 200 (> r_max/√3·...)
    p1 = np.array([[500.0, 400.0 + 100.0], [500.0 + 100.0, 400.0]])
    sampler = BucketingSampler.from_pixels(p1, p1, vf)
    assert np.allclose(sampler.radii, [200.0, 100.0])
    assert list(sampler.zone) == [1, 0]  # edges at 173.2 and 244.9


def test_prosac_draws_the_top_ranked_first_then_grows_to_uniform():
    n, m = 200, 8
    rng = np.random.default_rng(4)
    scores = rng.random(n)
    rank = np.empty(n, int)
    rank[np.argsort(-scores)] = np.arange(n)
    sampler = ProsacSampler(scores, growth_max_samples=2000)
    draw_rng = np.random.default_rng(5)
    first = sampler.sample(m, draw_rng)
    assert sorted(rank[first]) == list(range(m))  # the very first sample is the best m
    early = [sampler.sample(m, draw_rng) for _ in range(20)]
    for t, s in enumerate(early, start=2):
        assert np.unique(s).size == m
        assert rank[s].max() <= m - 1 + t  # the set grows by at most one match per draw
    mid_max = max(rank[sampler.sample(m, draw_rng)].max() for _ in range(200))
    assert mid_max < n - 1  # still not the whole set after ~220 of 2000 growth draws
    for _ in range(2000):
        sampler.sample(m, draw_rng)
    late = np.concatenate([sampler.sample(m, draw_rng) for _ in range(3000)])
    counts = np.bincount(late, minlength=n)
    assert counts.min() > 0 and abs(rank[late].mean() - (n - 1) / 2) < 5  # uniform now
    sampler.reset()
    assert sorted(rank[sampler.sample(m, draw_rng)]) == list(range(m))


def test_uniform_sampler_respects_candidates_and_is_deterministic():
    sampler = UniformSampler(50, candidates=np.arange(50) % 2 == 0)
    a = [sampler.sample(5, np.random.default_rng(9)) for _ in range(2)]
    assert np.array_equal(a[0], a[1])
    rng = np.random.default_rng(10)
    s = np.concatenate([sampler.sample(5, rng) for _ in range(500)])
    assert np.all(s % 2 == 0) and np.unique(s).size == 25
    with pytest.raises(SamplerError):
        sampler.sample(26, rng)


def test_all_distinct_counts_repeated_indices_as_np_unique_does():
    from core.robust.samplers import all_distinct

    rng = np.random.default_rng(5)
    for _ in range(500):
        idx = rng.integers(0, 12, size=int(rng.integers(1, 9)))   # small range: repeats are frequent
        assert all_distinct(idx) == (np.unique(idx).size == idx.size)

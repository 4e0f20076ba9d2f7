"""Samplers of the RANSAC loop: which data form the next minimal sample.

* :class:`UniformSampler` -- uniform without replacement, optionally over a subset of the data.
* :class:`BucketingSampler` -- Mičušík–Pajdla §4.3 (and [31]): three concentric zones of equal area
  over the precalibrated radius 0..r_max (boundaries r_max/√3 and r_max·√(2/3)); every sample takes
  a third of its points from each zone (the remainder of sample_size / 3 goes to randomly chosen
  zones, and a zone with too few points passes its share on), and the correspondences inside a
  central disk of radius ``central_fraction · r_max`` are never sampled (but are still scored:
  the loop scores all N data, samplers only choose samples).
* :class:`ProsacSampler` -- PROSAC (Chum & Matas, CVPR 2005): samples are drawn from a growing set
  of the best-scored matches (higher score = better) following the paper's growth function
  T'_n; after ``growth_max_samples`` draws it is uniform over all matches.

Protocol: a sampler has ``n_data``, ``reset()`` (called by the loop before its first draw) and
``sample(sample_size, rng) -> ndarray (sample_size,) int`` of distinct indices into 0..n_data-1.
All randomness comes from the ``rng`` passed in, so a seeded loop is deterministic.
Optionally ``all_inlier_probability(inlier_mask (N,) bool, sample_size) -> float``: the probability
that one of its samples holds inliers only, for the loop's adaptive termination (the uniform and
bucketing samplers count the inliers among the data they draw from, per zone for the bucketing one;
without it the loop uses (inliers / N)^sample_size).
"""

from __future__ import annotations

import itertools
import math
from typing import Protocol, runtime_checkable

import numpy as np

from core.errors import InputError


class SamplerError(InputError):
    """A sampler that cannot produce samples (too few data, bad radii or scores)."""


@runtime_checkable
class Sampler(Protocol):
    n_data: int

    def reset(self) -> None: ...

    def sample(self, sample_size: int, rng: np.random.Generator) -> np.ndarray: ...


def all_distinct(indices: np.ndarray) -> bool:
    """True when the integers ``indices`` (k,) are pairwise distinct (through a Python set: for a minimal sample a
    tenth of the cost of np.unique, which the RANSAC loop would pay twice per sample)."""
    values = np.asarray(indices).tolist()
    return len(set(values)) == len(values)


def draw_distinct(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """k distinct integers (k,) uniform in 0..n-1 (rejection for k << n, else a permutation)."""
    if k > n:
        raise SamplerError(f"cannot draw {k} distinct items from {n}")
    if 4 * k <= n:
        for _ in range(8):
            idx = rng.integers(0, n, size=k)
            if all_distinct(idx):
                return idx
    return rng.permutation(n)[:k]


def _check_sample_size(sample_size: int, available: int, what: str) -> int:
    k = int(sample_size)
    if k < 1:
        raise SamplerError(f"sample_size must be >= 1, got {sample_size}")
    if k > available:
        raise SamplerError(f"a sample of {k} needs at least {k} {what}, only {available} available")
    return k


class UniformSampler:
    """Uniform samples from all n_data, or only from ``candidates`` (indices or a bool mask (N,))."""

    def __init__(self, n_data: int, candidates: np.ndarray | None = None) -> None:
        self.n_data = int(n_data)
        if self.n_data < 1:
            raise SamplerError(f"n_data must be >= 1, got {n_data}")
        if candidates is None:
            self.candidates = np.arange(self.n_data)
        else:
            c = np.asarray(candidates)
            if c.dtype == bool:
                if c.shape != (self.n_data,):
                    raise SamplerError(f"a candidate mask must have shape ({self.n_data},), got {c.shape}")
                c = np.flatnonzero(c)
            c = np.unique(c.astype(int))
            if c.size and (c[0] < 0 or c[-1] >= self.n_data):
                raise SamplerError("candidate indices out of range")
            self.candidates = c

    def reset(self) -> None:
        pass

    def sample(self, sample_size: int, rng: np.random.Generator) -> np.ndarray:
        k = _check_sample_size(sample_size, self.candidates.size, "candidate data")
        return self.candidates[draw_distinct(rng, self.candidates.size, k)]

    def all_inlier_probability(self, inlier_mask: np.ndarray, sample_size: int) -> float:
        """w^k with w the inlier fraction among the candidates (the data samples come from)."""
        w = float(np.mean(np.asarray(inlier_mask, bool)[self.candidates])) if self.candidates.size else 0.0
        return w ** int(sample_size)


ZONE_BOUNDARIES = (1.0 / math.sqrt(3.0), math.sqrt(2.0 / 3.0))  # fractions of r_max: equal areas


class BucketingSampler:
    """Equal-area concentric zones over the precalibrated radius, central disk excluded (§4.3).

    radii: (N,) precalibrated radii (px), or (N, 2) of both images of each match (their mean is
    used). r_max: the view-field radius (px). central_fraction in [0, 1/√3): the radius of the
    excluded central disk as a fraction of r_max. Radii beyond r_max count in the outer zone.
    """

    def __init__(self, radii, r_max: float, central_fraction: float = 0.0) -> None:
        r = np.asarray(radii, dtype=float)
        if r.ndim == 2 and r.shape[1] == 2:
            r = r.mean(axis=1)
        if r.ndim != 1 or r.size == 0:
            raise SamplerError(f"radii must be (N,) or (N, 2), got shape {np.shape(radii)}")
        if not np.all(np.isfinite(r)) or np.any(r < 0):
            raise SamplerError("radii must be finite and non-negative")
        if not (math.isfinite(r_max) and r_max > 0):
            raise SamplerError(f"r_max must be positive, got {r_max!r}")
        if not (0.0 <= central_fraction < ZONE_BOUNDARIES[0]):
            raise SamplerError(f"central_fraction must be in [0, {ZONE_BOUNDARIES[0]:.4f}) so the "
                               f"inner zone keeps an area, got {central_fraction!r}")
        self.n_data = r.size
        self.r_max = float(r_max)
        self.central_fraction = float(central_fraction)
        self.radii = r
        self.zone_edges = (self.r_max * ZONE_BOUNDARIES[0], self.r_max * ZONE_BOUNDARIES[1])
        zone = np.searchsorted(np.asarray(self.zone_edges), r, side="right")
        self.zone = np.where(r < self.central_fraction * self.r_max, -1, zone)
        self.zone_members = [np.flatnonzero(self.zone == z) for z in range(3)]

    @classmethod
    def from_pixels(cls, pixels1, pixels2, view_field, central_fraction: float = 0.0,
                    view_field2=None) -> "BucketingSampler":
        """From matched pixels (N, 2), (N, 2) and the view field(s) (precalibrated radii, eq. 4)."""
        vf2 = view_field if view_field2 is None else view_field2
        radii = np.stack([view_field.precalibrated_radius(pixels1),
                          vf2.precalibrated_radius(pixels2)], axis=1)
        return cls(radii, view_field.r_max, central_fraction)

    @property
    def samplable_mask(self) -> np.ndarray:
        """(N,) bool: the data outside the central disk."""
        return self.zone >= 0

    def reset(self) -> None:
        pass

    def quotas(self, sample_size: int, rng: np.random.Generator) -> np.ndarray:
        """Points per zone (3,) for one sample: a third each, remainder to random zones, overflow
        of a zone with too few points to the others (outer zones first)."""
        sizes = np.array([m.size for m in self.zone_members])
        k = _check_sample_size(sample_size, int(sizes.sum()), "data outside the central disk")
        return self._quotas(k, rng.choice(3, size=k % 3, replace=False), sizes)

    def all_inlier_probability(self, inlier_mask: np.ndarray, sample_size: int) -> float:
        """Π_z w_z^q_z (w_z: the inlier fraction of zone z, q_z its quota), averaged over the equally
        likely choices of the zones taking the remainder of sample_size / 3."""
        mask = np.asarray(inlier_mask, bool)
        sizes = np.array([m.size for m in self.zone_members])
        k = _check_sample_size(sample_size, int(sizes.sum()), "data outside the central disk")
        w = np.array([mask[m].mean() if m.size else 0.0 for m in self.zone_members])
        choices = list(itertools.combinations(range(3), k % 3))
        return float(np.mean([np.prod(w ** self._quotas(k, np.array(c, int), sizes)) for c in choices]))

    @staticmethod
    def _quotas(k: int, extra: np.ndarray, sizes: np.ndarray) -> np.ndarray:
        quota = np.full(3, k // 3)
        quota[extra] += 1
        excess = int(np.maximum(quota - sizes, 0).sum())
        quota = np.minimum(quota, sizes)
        for z in (2, 1, 0):
            if excess == 0:
                break
            give = min(excess, sizes[z] - quota[z])
            quota[z] += give
            excess -= give
        return quota

    def sample(self, sample_size: int, rng: np.random.Generator) -> np.ndarray:
        quota = self.quotas(sample_size, rng)
        parts = [members[draw_distinct(rng, members.size, q)]
                 for members, q in zip(self.zone_members, quota) if q > 0]
        return np.concatenate(parts)


class ProsacSampler:
    """PROSAC: progressive samples from the top-scored matches (scores (N,), higher is better).

    Draw t takes the n-th best match plus sample_size − 1 random ones of the n − 1 better ones,
    n growing with the schedule T'_n of Chum & Matas (eq. 3–4 of the paper, T_N =
    ``growth_max_samples``); once t > T_N samples are uniform over all matches.
    """

    def __init__(self, scores, growth_max_samples: int = 200_000) -> None:
        s = np.asarray(scores, dtype=float).reshape(-1)
        if s.size == 0 or not np.all(np.isfinite(s)):
            raise SamplerError("PROSAC needs finite scores, one per match")
        if int(growth_max_samples) < 1:
            raise SamplerError(f"growth_max_samples must be >= 1, got {growth_max_samples}")
        self.n_data = s.size
        self.growth_max_samples = int(growth_max_samples)
        self.order = np.argsort(-s, kind="stable")  # best first
        self._m: int | None = None
        self.reset()

    def reset(self) -> None:
        self._t = 0
        self._m = None

    def _start(self, m: int) -> None:
        N = self.n_data
        self._m, self._n = m, m
        # T_m = T_N · Π_{i<m} (m − i)/(N − i)
        self._Tn = self.growth_max_samples * math.prod((m - i) / (N - i) for i in range(m))
        self._Tn_prime = 1

    @property
    def subset_size(self) -> int:
        """The current size n of the hypothesis generation set (the top-n matches)."""
        return self._n if self._m is not None else 0

    def sample(self, sample_size: int, rng: np.random.Generator) -> np.ndarray:
        m = _check_sample_size(sample_size, self.n_data, "matches")
        if self._m != m:
            self._start(m)
        self._t += 1
        t, N = self._t, self.n_data
        if t > self.growth_max_samples:
            return draw_distinct(rng, N, m)
        if t > self._Tn_prime and self._n < N:
            Tn_next = self._Tn * (self._n + 1) / (self._n + 1 - m)
            self._Tn_prime += int(math.ceil(Tn_next - self._Tn))
            self._Tn = Tn_next
            self._n += 1
        n = self._n
        if self._Tn_prime < t:  # the schedule has reached N: uniform over the top n
            ranks = draw_distinct(rng, n, m)
        else:
            ranks = np.append(draw_distinct(rng, n - 1, m - 1), n - 1) if m > 1 else np.array([n - 1])
        return self.order[ranks]

"""Which image pairs of a project are matched: every pair of a small set, the neighbours in order plus image
retrieval for a large one (COLMAP's exhaustive, sequential and vocabulary-tree matchers).

- **exhaustive**: up to :data:`EXHAUSTIVE_MAX_IMAGES` images every pair (i, j), i < j, is matched; the view graph
  (:mod:`core.pipeline.multi_view.view_graph`) then chooses the order and the chained pairs from all of them.
- **sequential**: above it, for ordered frames (a video's keyframes, a walk in name order) each image is matched
  with the ``sequential_span`` next ones.
- **retrieval**: and with the ``retrieval_neighbours`` images most similar to it by a global descriptor (VLAD,
  Jégou et al. 2010: the residuals of its SIFT descriptors to a vocabulary of ``words`` k-means words built from
  the images themselves, summed per word, power- and L2-normalised; the score is the cosine of two images'
  descriptors, in [-1, 1]), which finds the loop closures of a walk and the overlaps of an unordered collection.

Every chosen pair carries its reason (:class:`ChosenPair`), which the view graph's record, the progress and the
command line report (:meth:`PairSelection.summary`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from core.errors import InputError

#: largest image count of which every pair is matched (the shared real sets have 4 to 15 images; as before the
#: selection, whose neighbours of span 3 above it are kept and joined by the retrieval pairs)
EXHAUSTIVE_MAX_IMAGES = 20
#: above it: image j is matched with image i when 0 < j - i <= SEQUENTIAL_SPAN
SEQUENTIAL_SPAN = 3
#: above it: each image is also matched with this many of its most similar images by VLAD (not already chosen)
RETRIEVAL_NEIGHBOURS = 5
#: vocabulary size of the VLAD descriptors
VOCABULARY_WORDS = 64
#: descriptors drawn per image to build the vocabulary
VOCABULARY_SAMPLES_PER_IMAGE = 300
#: k-means iterations of the vocabulary
VOCABULARY_ITERATIONS = 15

EXHAUSTIVE, SEQUENTIAL, RETRIEVAL = "exhaustive", "sequential", "retrieval"
REASONS = (EXHAUSTIVE, SEQUENTIAL, RETRIEVAL)


@dataclass(frozen=True)
class PairSelectionOptions:
    """exhaustive_max_images: largest set matched exhaustively; sequential_span: neighbours in order above it (0:
    the images have no order); retrieval_neighbours: most similar images by VLAD per image above it; words:
    vocabulary size; seed: of the vocabulary's sample and k-means."""

    exhaustive_max_images: int = EXHAUSTIVE_MAX_IMAGES
    sequential_span: int = SEQUENTIAL_SPAN
    retrieval_neighbours: int = RETRIEVAL_NEIGHBOURS
    words: int = VOCABULARY_WORDS
    seed: int = 0

    def __post_init__(self) -> None:
        for name, lo in (("exhaustive_max_images", 2), ("sequential_span", 0), ("retrieval_neighbours", 0),
                         ("words", 2), ("seed", 0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo):
                raise InputError(f"PairSelectionOptions.{name} must be an integer >= {lo}, got {v!r}")
        if self.sequential_span == 0 and self.retrieval_neighbours == 0:
            raise InputError("PairSelectionOptions: sequential_span and retrieval_neighbours are both 0, so a set "
                             "above exhaustive_max_images would have no pair")


@dataclass(frozen=True)
class ChosenPair:
    """Images i < j, why they are matched (one of :data:`REASONS`) and, of a retrieval pair, its VLAD cosine."""

    i: int
    j: int
    reason: str
    score: float | None = None

    def to_json(self) -> dict:
        out = {"i": int(self.i), "j": int(self.j), "reason": self.reason}
        if self.score is not None:
            out["score"] = round(float(self.score), 4)
        return out


@dataclass(frozen=True)
class PairSelection:
    """The pairs chosen for ``n_images`` images, sorted by (i, j)."""

    n_images: int
    pairs: tuple[ChosenPair, ...]

    @property
    def keys(self) -> list[tuple[int, int]]:
        """The pairs (i, j), i < j, sorted."""
        return [(p.i, p.j) for p in self.pairs]

    def counts(self) -> dict[str, int]:
        """Pairs per reason (reasons without pairs left out)."""
        out = {r: sum(p.reason == r for p in self.pairs) for r in REASONS}
        return {r: c for r, c in out.items() if c}

    def summary(self) -> str:
        """One line: how many pairs of all, and why, e.g. "pairs matched: 594 of 19900 (sequential 594)"."""
        total = self.n_images * (self.n_images - 1) // 2
        why = ", ".join(f"{r} {c}" for r, c in self.counts().items())
        retrieval = [p.score for p in self.pairs if p.reason == RETRIEVAL]
        scores = (f"; retrieval scores {min(retrieval):.3f}..{max(retrieval):.3f}" if retrieval else "")
        return f"pairs matched: {len(self.pairs)} of {total} ({why}{scores})"

    def to_json(self) -> dict:
        """The record of the selection: counts per reason and every pair with its reason (and score)."""
        return {"n_images": int(self.n_images), "pairs_matched": len(self.pairs),
                "pairs_possible": self.n_images * (self.n_images - 1) // 2, "reasons": self.counts(),
                "pairs": [p.to_json() for p in self.pairs]}


def _check_descriptors(descriptors: Sequence[np.ndarray]) -> list[np.ndarray]:
    out = []
    for k, d in enumerate(descriptors):
        d = np.asarray(d, np.float32)
        if d.ndim != 2 or (len(out) and len(d) and d.shape[1] != out[0].shape[1]):
            raise InputError(f"descriptors of image {k}: expected (N, D) like the others, got shape {d.shape}")
        out.append(d)
    if not any(len(d) for d in out):
        raise InputError("no image has a descriptor: a vocabulary needs some")
    return out


def _nearest_word(desc: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest centre (K, D) of each descriptor (N, D), in blocks."""
    c2 = np.einsum("kd,kd->k", centres, centres)
    out = np.empty(len(desc), np.int64)
    for s in range(0, len(desc), 4096):
        block = desc[s:s + 4096]
        out[s:s + 4096] = np.argmin(c2[None, :] - 2.0 * block @ centres.T, axis=1)
    return out


def build_vocabulary(descriptors: Sequence[np.ndarray], words: int = VOCABULARY_WORDS, seed: int = 0,
                     samples_per_image: int = VOCABULARY_SAMPLES_PER_IMAGE,
                     iterations: int = VOCABULARY_ITERATIONS) -> np.ndarray:
    """The vocabulary (words, D) float32: k-means (k-means++ start, seeded) of up to ``samples_per_image``
    descriptors drawn from each image's (N_k, D); fewer words when fewer descriptors are drawn."""
    descs = _check_descriptors(descriptors)
    rng = np.random.default_rng(seed)
    sample = np.concatenate([d[rng.choice(len(d), min(len(d), samples_per_image), replace=False)]
                             for d in descs if len(d)]).astype(np.float64)
    k = min(int(words), len(sample))
    centres = [sample[rng.integers(len(sample))]]
    d2 = np.sum((sample - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        nxt = sample[rng.choice(len(sample), p=d2 / d2.sum())] if d2.sum() > 0 else sample[rng.integers(len(sample))]
        centres.append(nxt)
        d2 = np.minimum(d2, np.sum((sample - nxt) ** 2, axis=1))
    centres = np.array(centres)
    for _ in range(iterations):
        label = _nearest_word(sample, centres)
        sums = np.zeros_like(centres)
        np.add.at(sums, label, sample)
        count = np.bincount(label, minlength=k)
        filled = count > 0
        centres[filled] = sums[filled] / count[filled, None]
    return centres.astype(np.float32)


def vlad(descriptors: Sequence[np.ndarray], vocabulary: np.ndarray) -> np.ndarray:
    """(n, K*D) float32 VLAD of each image's descriptors (N_k, D) against ``vocabulary`` (K, D): residuals summed per
    nearest word, each word's block L2-normalised (intra-normalisation), signed square root, L2-normalised (an image
    without descriptors: zeros)."""
    descs = _check_descriptors(descriptors)
    centres = np.asarray(vocabulary, np.float64)
    K, D = centres.shape
    out = np.zeros((len(descs), K * D), np.float32)
    for k, d in enumerate(descs):
        if not len(d):
            continue
        d = d.astype(np.float64)
        label = _nearest_word(d, centres)
        v = np.zeros((K, D))
        np.add.at(v, label, d - centres[label])
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        v = np.sign(v) * np.sqrt(np.abs(v))
        out[k] = (v / max(np.linalg.norm(v), 1e-12)).ravel()
    return out


def retrieval_scores(descriptors: Sequence[np.ndarray], words: int = VOCABULARY_WORDS, seed: int = 0) -> np.ndarray:
    """(n, n) cosine similarity of the images' VLAD descriptors (:func:`vlad` over :func:`build_vocabulary` of
    their own descriptors (N_k, D)); the diagonal is -inf."""
    g = vlad(descriptors, build_vocabulary(descriptors, words, seed)).astype(np.float64)
    S = g @ g.T
    np.fill_diagonal(S, -np.inf)
    return S


def select_pairs(n_images: int, descriptors: Sequence[np.ndarray] | None = None,
                 options: PairSelectionOptions = PairSelectionOptions()) -> PairSelection:
    """The pairs of ``n_images`` images to match (module docstring): every pair up to
    ``options.exhaustive_max_images`` images; above it the sequential neighbours and, given each image's local
    descriptors (N_k, D) (e.g. :attr:`core.features.points.Features.descriptors`), the retrieval pairs. Without
    descriptors above the threshold only the sequential ones (an InputError when the images have no order)."""
    n = int(n_images)
    if n < 2:
        raise InputError(f"pair selection needs at least 2 images, got {n_images!r}")
    if descriptors is not None and len(descriptors) != n:
        raise InputError(f"pair selection: {len(descriptors)} descriptor sets for {n} images")
    if n <= options.exhaustive_max_images:
        return PairSelection(n, tuple(ChosenPair(i, j, EXHAUSTIVE) for i in range(n) for j in range(i + 1, n)))
    chosen: dict[tuple[int, int], ChosenPair] = {}
    span = options.sequential_span
    for i in range(n):
        for j in range(i + 1, min(n, i + span + 1)):
            chosen[(i, j)] = ChosenPair(i, j, SEQUENTIAL)
    if descriptors is not None and options.retrieval_neighbours > 0:
        S = retrieval_scores(descriptors, options.words, options.seed)
        for i in range(n):
            ranked = np.argsort(-S[i], kind="stable")
            taken = 0
            for j in ranked:
                j = int(j)
                if taken == options.retrieval_neighbours or not np.isfinite(S[i, j]):
                    break
                key = (min(i, j), max(i, j))
                if key in chosen and chosen[key].reason != RETRIEVAL:
                    continue
                chosen[key] = ChosenPair(key[0], key[1], RETRIEVAL, float(S[i, j]))
                taken += 1
    elif span == 0:
        raise InputError(f"pair selection: {n} unordered images above {options.exhaustive_max_images} need their "
                         f"descriptors for retrieval")
    return PairSelection(n, tuple(chosen[k] for k in sorted(chosen)))

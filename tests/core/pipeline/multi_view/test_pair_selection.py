"""Which pairs a project matches (core.pipeline.multi_view.pair_selection): every pair of a small set, as before
issue 17; of a large walk the neighbours in order plus the loop closures that image retrieval finds."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.parallel import SerialExecutor
from core.pipeline.multi_view.pair_selection import (EXHAUSTIVE, EXHAUSTIVE_MAX_IMAGES, RETRIEVAL, SEQUENTIAL,
                                                     PairSelectionOptions, select_pairs)
from core.pipeline.multi_view.sequence_project import detect_all
from core.synthetic.walk import render_walk, walk_camera


@pytest.mark.parametrize("n", [2, 4, 15, 20, EXHAUSTIVE_MAX_IMAGES])
def test_below_the_threshold_every_pair_is_matched_as_before(n):
    """Up to 20 images every pair was matched before pair selection (105 pairs of the 15 fisheye2 images); the
    threshold now keeps that up to 30, with or without descriptors, each pair said to be exhaustive."""
    every = [(i, j) for i in range(n) for j in range(i + 1, n)]
    rng = np.random.default_rng(n)
    for descriptors in (None, [rng.random((50, 8), np.float32) for _ in range(n)]):
        selection = select_pairs(n, descriptors)
        assert selection.keys == every
        assert selection.counts() == {EXHAUSTIVE: len(every)}
        assert selection.summary() == f"pairs matched: {len(every)} of {len(every)} (exhaustive {len(every)})"
    assert len(select_pairs(15).keys) == 105


def test_above_the_threshold_the_neighbours_in_order_and_the_retrieved_ones():
    n = EXHAUSTIVE_MAX_IMAGES + 10
    sequential = select_pairs(n, options=PairSelectionOptions(sequential_span=2))
    assert sequential.keys == [(i, j) for i in range(n) for j in (i + 1, i + 2) if j < n]
    rng = np.random.default_rng(0)
    # images 0 and n - 1 share their descriptors (the same place seen again), the others are all different
    descriptors = [rng.standard_normal((120, 16)).astype(np.float32) for _ in range(n)]
    descriptors[-1] = descriptors[0] + 0.01 * rng.standard_normal(descriptors[0].shape).astype(np.float32)
    selection = select_pairs(n, descriptors, PairSelectionOptions(sequential_span=2, retrieval_neighbours=1))
    found = {(p.i, p.j): p for p in selection.pairs}
    assert found[(0, n - 1)].reason == RETRIEVAL and found[(0, n - 1)].score > 0.9
    assert all(found[k].reason == SEQUENTIAL for k in sequential.keys)   # retrieval adds, never relabels
    record = selection.to_json()
    assert record["pairs_possible"] == n * (n - 1) // 2 and record["pairs_matched"] == len(found)
    assert {"i": 0, "j": n - 1, "reason": RETRIEVAL, "score": pytest.approx(found[(0, n - 1)].score, abs=1e-4)} \
        in record["pairs"]
    with pytest.raises(InputError, match="unordered images"):
        select_pairs(n, None, PairSelectionOptions(sequential_span=0))
    with pytest.raises(InputError, match="descriptor sets"):
        select_pairs(n, descriptors[:-1])
    with pytest.raises(InputError, match="sequential_span"):
        PairSelectionOptions(sequential_span=-1)


def test_retrieval_keeps_the_loop_closure_of_a_rendered_loop():
    """16 rendered views around one loop of the room (core.synthetic.walk), selected as a large set (the
    threshold lowered to 4, the neighbours 2 in order): the views that close the loop (the last and the first,
    15 apart in order, neighbours in space) are chosen by retrieval, and every retrieved pair is of views near in
    space (at most a quarter of the loop apart; chance would pick farther ones)."""
    n, size = 16, (320, 240)
    frames = list(render_walk(n, size, views_per_lap=n))
    features = detect_all(frames, [walk_camera(size).view_field] * n, executor=SerialExecutor())
    options = PairSelectionOptions(exhaustive_max_images=4, sequential_span=2, retrieval_neighbours=2)
    selection = select_pairs(n, [f.descriptors for f in features], options)
    retrieved = [(p.i, p.j) for p in selection.pairs if p.reason == RETRIEVAL]
    assert (0, n - 1) in retrieved
    loop_distance = [min(j - i, n - (j - i)) for i, j in retrieved]
    assert len(retrieved) >= n and max(loop_distance) <= n // 4, list(zip(retrieved, loop_distance))
    assert "retrieval" in selection.summary()

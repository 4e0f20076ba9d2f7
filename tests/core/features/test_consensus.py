"""The PROSAC order of tentative matches: the two agreement criteria and the one order key."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest

from core.errors import InputError
from core.features.consensus import neighbourhood_consensus, neighbourhood_support, prosac_scores


def _coherent_and_random(seed: int, n_right: int = 200, n_wrong: int = 60):
    """n_right matches of one smooth warp (a 20 degree rotation about the image centre, 1 px noise) and
    n_wrong random pairings, over 600 x 600 px."""
    rng = np.random.default_rng(seed)
    p1 = rng.uniform(100, 700, size=(n_right, 2))
    angle = math.radians(20.0)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    right = np.c_[p1, (p1 - 400) @ rot.T + 400 + rng.normal(0, 1.0, p1.shape)]
    wrong = np.c_[rng.uniform(100, 700, size=(n_wrong, 2)), rng.uniform(100, 700, size=(n_wrong, 2))]
    return np.concatenate([right, wrong])


def test_neighbourhood_support_counts_matches_that_move_together():
    """Right matches of a smooth warp have neighbours moving with them; random pairings do not."""
    xy = _coherent_and_random(3)
    support = neighbourhood_support(xy, 60.0, 60.0)
    # 200 right matches over 600x600 px: ~ 200 * pi 60^2 / 600^2 = 6 neighbours each; a wrong match's
    # neighbours in image 1 land within 60 px in image 2 with probability ~ 3 %
    assert np.median(support[:200]) >= 4 and np.median(support[200:]) <= 1
    assert np.mean(support[:200] > support[200:].max()) > 0.6
    # blocks of rows give the same counts as one (M, M) comparison
    d1 = np.linalg.norm(xy[:, None, :2] - xy[None, :, :2], axis=2)
    d2 = np.linalg.norm(xy[:, None, 2:] - xy[None, :, 2:], axis=2)
    np.testing.assert_array_equal(support, ((d1 <= 60) & (d2 <= 60)).sum(axis=1) - 1)


def test_neighbourhood_support_counts_neighbours_on_the_radius_and_repeated_matches_as_a_direct_comparison():
    """The k-d tree's candidates miss no pair: on an integer grid many neighbours lie exactly on the radius (a
    distance of 3 px, or 5 px as 3-4-5), and repeated matches are each other's neighbours; the counts equal those
    of the direct comparison of every pair of squared distances."""
    rng = np.random.default_rng(7)
    p1 = rng.integers(0, 40, size=(400, 2)).astype(float)
    p2 = p1 + rng.integers(-1, 2, size=p1.shape)
    xy = np.concatenate([np.c_[p1, p2], np.c_[p1[:30], p2[:30]]])         # 30 matches given twice
    for r1, r2 in ((3.0, 3.0), (5.0, 3.0), (0.0, 0.0)):
        s1 = ((xy[:, None, :2] - xy[None, :, :2]) ** 2).sum(axis=2)
        s2 = ((xy[:, None, 2:] - xy[None, :, 2:]) ** 2).sum(axis=2)
        direct = ((s1 <= r1 ** 2) & (s2 <= r2 ** 2)).sum(axis=1) - 1
        np.testing.assert_array_equal(neighbourhood_support(xy, r1, r2), direct)
    assert neighbourhood_support(xy[:30], 5.0, 5.0).max() > 0
    assert neighbourhood_support(xy[:1], 5.0, 5.0).tolist() == [0]
    assert neighbourhood_support(np.zeros((0, 4)), 5.0, 5.0).shape == (0,)


def test_neighbourhood_consensus_counts_shared_nearest_neighbours():
    xy = _coherent_and_random(4)
    c = neighbourhood_consensus(xy)
    # a rotation keeps neighbourhoods: most of the 8 nearest stay the 8 nearest; random pairings share
    # one of them with probability ~ 8 * 8 / 260
    assert np.median(c[:200]) >= 5 and np.median(c[200:]) == 0
    assert neighbourhood_consensus(xy[:1]).tolist() == [0]                     # no neighbour at all


@pytest.mark.parametrize("criterion", ["consensus", "support"])
def test_prosac_order_puts_coherent_matches_first_whatever_their_scores(criterion):
    """With either criterion the order key ranks the matches that move together first, though the random
    ones carry the better matcher scores; among equal counts the better score comes first."""
    xy = _coherent_and_random(5)
    scores = np.r_[np.full(200, 0.1), np.full(60, 0.9)] + np.random.default_rng(0).uniform(0, 0.05, 260)
    support = neighbourhood_consensus if criterion == "consensus" else partial(
        neighbourhood_support, radius1_px=60.0, radius2_px=60.0)
    key = prosac_scores(xy, scores, support)
    top = np.argsort(-key, kind="stable")[:150]
    assert np.mean(top < 200) > 0.95
    # the scores only break ties: the order is the counts' first, then the scores'
    counts = support(xy)
    lexicographic = np.lexsort((-scores, -counts))
    np.testing.assert_array_equal(np.argsort(-key, kind="stable"), lexicographic)


def test_prosac_scores_without_scores_or_criterion():
    xy = _coherent_and_random(6, 30, 10)
    np.testing.assert_array_equal(prosac_scores(xy), neighbourhood_consensus(xy))
    scores = np.linspace(1.0, 0.1, 40)
    np.testing.assert_array_equal(prosac_scores(xy, scores, support=None), scores)
    assert prosac_scores(np.zeros((0, 4)), np.zeros(0)).shape == (0,)
    with pytest.raises(InputError, match="need scores"):
        prosac_scores(xy, None, support=None)
    with pytest.raises(InputError, match="39 scores for 40 matches"):
        prosac_scores(xy, scores[:-1])

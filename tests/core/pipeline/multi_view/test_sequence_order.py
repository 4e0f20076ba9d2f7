"""The image order of ``omnisfm reconstruct`` chosen from the matches (core/pipeline/multi_view/view_graph.py and
core/pipeline/multi_view/sequence_project.py): exact and heuristic best paths, the kept order of a good sequence, a
shuffled synthetic turntable reordered and reconstructed with the poses of the right images, and the 15 real
fish-eye images of ocamcalib_fisheye2 in file order against their OCamCalib calibration."""

from __future__ import annotations

import itertools
import math
import shutil

import cv2
import numpy as np
import pytest

import core.pipeline.multi_view.sequence_project as sequence_project
from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import angle_between_rotations
from core.scene.project import ImageInfo, Project
from core.io.project import load_project, save_project
from core.jobs import Cancelled, FlagReporter
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.multi_view.sequence_project import reconstruct_project
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.pipeline.multi_view.view_graph import (KEEP_ORDER_MIN_SUPPORT, PairChoice, ViewGraphError, best_path, choose_pairs,
                                      coherent_counts, path_score)
from core.synthetic import box_room, sequence_pairs, turntable
from core.viewfield.precalibration import ViewField
from tests.core.pipeline.two_view.test_real_pairs import ocamcalib_theta

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
SIZE = (1000, 940)
N = 7
#: the shuffled project: project image p shows the turntable view PERM[p]
PERM = [3, 0, 5, 1, 6, 2, 4]


def lens() -> Camera:
    b = 0.04 / 450.0 ** 2
    return Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450.0, b], VF)


def chain_matrix(order, n, rng):
    """Weights: 300-400 between chain neighbours, 160-200 two apart, 0-40 otherwise."""
    S = np.triu(rng.integers(0, 40, size=(n, n)), 1)
    S = S + S.T
    for a, b in zip(order[:-1], order[1:]):
        S[a, b] = S[b, a] = rng.integers(300, 400)
    for a, b in zip(order[:-2], order[2:]):
        S[a, b] = S[b, a] = rng.integers(160, 200)
    return S


def same_path(got, truth) -> bool:
    return list(got) == list(truth) or list(got) == list(truth)[::-1]


def test_best_path_is_exact_and_finds_a_hidden_chain():
    rng = np.random.default_rng(0)
    for n in (7, 16):                                   # exact (Held-Karp) and heuristic (greedy + 2-opt)
        truth = rng.permutation(n).tolist()
        assert same_path(best_path(chain_matrix(truth, n, rng)), truth), n
    for _ in range(5):                                  # exact: the brute-force optimum of random weights
        S = rng.integers(0, 100, size=(7, 7))
        S = S + S.T
        best = max(path_score(S, p) for p in itertools.permutations(range(7)))
        assert path_score(S, best_path(S)) == best
    with pytest.raises(ViewGraphError):
        best_path(np.zeros((3, 2)))
    with pytest.raises(ViewGraphError):
        PairChoice(extra_min_support=-1)


def test_choose_pairs_keeps_a_good_order_and_reorders_a_bad_one():
    rng = np.random.default_rng(1)
    S = chain_matrix(list(range(8)), 8, rng)
    order, pairs = choose_pairs(S)
    assert order == list(range(8))
    assert {(k, k + 1) for k in range(7)} <= set(pairs) and (7, 0) not in pairs   # the ends do not match
    # a good order is kept even where another path scores higher: every link reaches the threshold
    S2 = S.copy()
    S2[2, 4] = S2[4, 2] = 5000
    assert choose_pairs(S2)[0] == list(range(8))
    truth = [5, 2, 7, 0, 3, 6, 1, 4]
    order, pairs = choose_pairs(chain_matrix(truth, 8, rng))
    assert same_path(order, truth)
    assert [(a, b) for a, b in pairs if b == a + 2] == [(k, k + 2) for k in range(6)]  # 160..200 >= 150
    assert not [(a, b) for a, b in choose_pairs(np.minimum(S, 149) + 300 * np.eye(8, k=1, dtype=int))[1]
                if b == a + 2]


def synthetic_matches(perm, seed=2):
    """Tentative matches (20 % outliers, sigma 0.5 px) of every pair (i, j), i < j, of the project images
    (project image p = turntable view perm[p]); the true poses of the project images."""
    views = turntable(N, 0.3, 30.0)
    poses = [views[v] for v in perm]
    pairs = [(i, j) for i in range(N) for j in range(i + 1, N)]
    _, found = sequence_pairs(lens(), poses, box_room(seed=1, n_surface=1000, n_clutter=200), sigma=0.5,
                              outlier_fraction=0.2, pairs=pairs, max_inliers=None, seed=seed)
    return {(i, j): m for i, j, m, _, _ in found}, poses


def synthetic_project(tmp_path, n) -> Project:
    """n blank images of distinct colours (BGR (40 k, 120, 200)) with the view field VF, saved."""
    folder = tmp_path / "project"
    (folder / "images").mkdir(parents=True)
    infos = []
    for k in range(n):
        cv2.imwrite(str(folder / "images" / f"view{k}.png"), np.full((SIZE[1], SIZE[0], 3), (40 * k, 120, 200),
                                                                      np.uint8))
        infos.append(ImageInfo(f"images/view{k}.png", SIZE, VF))
    save_project(Project(name="turntable", images=tuple(infos), fov_deg=183.0, camera_type="fisheye"), folder)
    return load_project(folder)


def test_a_well_ordered_turntable_keeps_its_order():
    matches, _ = synthetic_matches(list(range(N)))
    order, pairs, notes = sequence_project._match_pairs(matches, [VF] * N, N)
    assert order == list(range(N))
    assert [(a, b) for a, b, _ in pairs[:N - 1]] == [(k, k + 1) for k in range(N - 1)]
    assert not any("image order chosen" in s for s in notes) and not any("weak links" in s for s in notes)
    S = coherent_counts(matches, [VF] * N)
    # the measured threshold is well below the links of a 30 degree turntable (the test would not be one)
    assert S[np.arange(N - 1), np.arange(1, N)].min() >= 2 * KEEP_ORDER_MIN_SUPPORT


@pytest.mark.slow
@pytest.mark.parametrize("structure", ["pairwise", "incremental"])
def test_a_shuffled_turntable_is_reordered_and_its_poses_land_on_the_right_images(tmp_path, monkeypatch, structure):
    """Every project image posed where its turntable view is, with a good verdict. The pairwise structure (pinned
    with ``structure="pairwise"``) chains the images in an order chosen from the matches and says so in a note;
    the incremental one has no image order, so no such note. Its initial pair is close to a pure rotation (median
    parallax 0.5 deg under its two-view estimate): the sign of its translation must come from the inliers of
    real parallax, else every centre lands reflected through image 0's."""
    matches, poses = synthetic_matches(PERM)
    monkeypatch.setattr(sequence_project, "match_all_pairs", lambda images, vfs, n, reporter, **kw: matches)
    project = synthetic_project(tmp_path, N)
    result, updated = reconstruct_project(project, SequenceOptions(camera="fisheye", seed=3, structure=structure,
                                                                   two_view=TwoViewOptions(polynomial=False)))
    chain = np.argsort(PERM).tolist()                  # the project images in turntable order
    note = [w for w in result.warnings if w.startswith("image order chosen from the matches")]
    if structure == "pairwise":
        assert len(note) == 1 and (str(chain) in note[0] or str(chain[::-1]) in note[0])
        assert any(s.message == note[0] for s in updated.log)
    else:
        assert not note and not any("pairwise one was run instead" in w for w in result.warnings), result.warnings
    assert updated.reconstruction.pose_valid.all()
    # poses: relative to project image 0, against the truth of the image each pose is stored for
    R0, c0 = result.poses[0].R, result.poses[0].center
    T0 = poses[0]
    centres = np.array([p.center for p in result.poses])
    true = np.array([T0.R @ (p.center - T0.center) for p in poses])
    est = np.array([R0 @ (c - c0) for c in centres])
    scale = np.linalg.norm(true[chain[1]] - true[chain[0]]) / np.linalg.norm(est[chain[1]] - est[chain[0]])
    for k in range(N):
        got = result.poses[k].R @ R0.T
        assert math.degrees(angle_between_rotations(got, poses[k].R @ T0.R.T)) < 0.5, k
    assert np.linalg.norm(est * scale - true, axis=1).max() < 0.02 * 2 * math.pi * 0.3
    np.testing.assert_allclose(updated.reconstruction.rotations(), [p.R for p in result.poses], atol=1e-12)
    # tracks' image column and colours in project indices: each point has the colour of an image seeing it
    obs = result.tracks.obs
    seen = {(int(t), int(k)) for t, k in obs[:, :2]}
    colours = updated.reconstruction.point_colors
    assert all((int(t), int(c) // 40) in seen for t, c in zip(updated.reconstruction.point_track_ids, colours[:, 2]))
    # the pairs are reported in project indices, with the matches of those images
    for pair in result.pairs:
        m = matches.get((pair.i, pair.j))
        m = matches[(pair.j, pair.i)][:, [2, 3, 0, 1]] if m is None else m
        np.testing.assert_array_equal(pair.matches, m)
    assert len(updated.images) == N and all(im.view_field is not None for im in updated.images)
    assert result.verdict.status == "good", result.verdict


def test_cancel_stops_the_matching(tmp_path):
    project = synthetic_project(tmp_path, 3)
    reporter = FlagReporter()
    reporter.cancel()
    with pytest.raises(Cancelled):
        reconstruct_project(project, SequenceOptions(camera="fisheye"), reporter)


FISHEYE2 = "omni/ocamcalib_fisheye2"
#: measured: 0.36 deg median |theta - OCamCalib| over r <= 0.95 r_max (max 1.66), 0 unknown scales, 59 s; the
#: project order alone (before the order was chosen): 0.90 deg, 12 unknown scales. Margin: about 0.25 deg
MEDIAN_THETA_DEG = 0.6
MAX_UNKNOWN_SCALES = 2


#: one reconstruction of 15 real images: about 1.5 min on two idle cores, 9 min measured with both cores shared by
#: several other test processes (the default timeout of 10 min failed CI on a loaded machine)
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_15_real_fisheye_images_in_file_order_reach_ocamcalib(shared_data, tmp_path):
    """The pairwise structure (pinned with ``structure="pairwise"``: it chooses the image order from the matches)."""
    src = shared_data / FISHEYE2
    folder = tmp_path / "fisheye2"
    (folder / "images").mkdir(parents=True)
    infos = []
    for k in range(1, 16):
        shutil.copy(src / f"Fisheye2_{k}.jpg", folder / "images" / f"Fisheye2_{k}.jpg")
        infos.append(ImageInfo(f"images/Fisheye2_{k}.jpg", (748, 480)))
    save_project(Project(name="fisheye2", images=tuple(infos), fov_deg=180.0, camera_type="fisheye"), folder)
    result, _ = reconstruct_project(load_project(folder),
                                    SequenceOptions(camera="fisheye", structure="pairwise",
                                                    two_view=TwoViewOptions(sigma_px=1.0)))
    assert any(w.startswith("image order chosen from the matches") for w in result.warnings)
    cam = result.camera
    vf = cam.view_field
    xs, ys = np.meshgrid(np.arange(0, 748, 4.0), np.arange(0, 480, 4.0))
    px = np.column_stack([xs.ravel(), ys.ravel()])
    px = px[np.linalg.norm(vf.to_precalibrated(px), axis=1) <= 0.95 * vf.r_max]
    theta = np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1, 1))
    err = np.degrees(np.abs(theta - ocamcalib_theta(px, src / "calib_results.txt")))
    assert np.median(err) < MEDIAN_THETA_DEG
    assert sum("unknown" in w for w in result.warnings) <= MAX_UNKNOWN_SCALES


def test_an_image_that_matches_the_others_weakly_is_named_as_a_weak_link():
    """Every pair of the last image keeps only 40 of its matches: whatever the order, the chain reaches that
    image through a link under KEEP_ORDER_MIN_SUPPORT, and the notes name it."""
    matches, _ = synthetic_matches(list(range(N)))
    last = N - 1
    thin = {k: (m[:40] if last in k else m) for k, m in matches.items()}
    order, _, notes = sequence_project._match_pairs(thin, [VF] * N, N)
    weak = [s for s in notes if s.startswith("weak links in the chain")]
    assert len(weak) == 1 and (f", {last}): " in weak[0] or f"({last}, " in weak[0]), notes
    S = coherent_counts(thin, [VF] * N)
    at = order.index(last)
    neighbours = [order[k] for k in (at - 1, at + 1) if 0 <= k < N]
    assert all(S[last, k] < KEEP_ORDER_MIN_SUPPORT for k in neighbours)


def test_the_pairs_matched_automatically_are_all_of_a_small_set_and_the_neighbours_of_a_large_one():
    from core.pipeline.multi_view.pair_selection import EXHAUSTIVE_MAX_IMAGES, SEQUENTIAL_SPAN
    from core.pipeline.multi_view.sequence_project import pairs_to_match

    assert pairs_to_match(4).keys == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    n = EXHAUSTIVE_MAX_IMAGES + 5
    many = pairs_to_match(n).keys              # no features: no retrieval, the neighbours in order only
    assert (0, SEQUENTIAL_SPAN) in many and (0, SEQUENTIAL_SPAN + 1) not in many
    assert len(many) == sum(min(SEQUENTIAL_SPAN, n - 1 - i) for i in range(n))

"""A pairwise chain whose scale the chaining had to assume (no three-view tracks) is not trustworthy unless the final
adjustment's points fix it: seen in all three images, or linking the outer two (whose direction closes the triangle)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from core.pipeline.multi_view.sequence_project import MIN_PAIR_MATCHES, _unfixed_scales
from core.scene.tracks import Tracks


def _result(in_all_three: int, in_outer_two: int, spread, kept_fraction: float = 1.0):
    """A result of 4 images whose chain took the scale of images (2, 0, 3) as unknown (``spread`` None) or measured;
    its points: ``in_all_three`` seen in 2, 0, 3, ``in_outer_two`` in 2 and 3 only, 40 in 0 and 1 only."""
    rows, t = [], 0
    for views, count in (((2, 0, 3), in_all_three), ((2, 3), in_outer_two), ((0, 1), 40)):
        for _ in range(count):
            rows += [[t, k, 100.0 + t, 50.0 + k] for k in views]
            t += 1
    tracks = Tracks(np.array(rows, float))
    kept = np.arange(int(round(t * kept_fraction)))
    steps = ({"name": "pair (0, 1) two-view autocalibration"},
             {"name": "poses with the averaged camera, chaining (three-view scales)",
              "scales": [{"views": [2, 0, 3], "ratio": 1.0, "tracks": 0, "spread": spread}]})
    return SimpleNamespace(steps=steps, tracks=tracks, observation_inlier=np.ones(len(tracks.obs), bool),
                           point_track_ids=kept, n_images=4)


def test_a_scale_the_chain_assumed_and_the_points_do_not_fix_is_named():
    reasons = _unfixed_scales(_result(3, 4, None), 5)
    assert reasons == ["the scale of images (2, 0, 3) rests on an assumption: the chaining took their baselines as "
                       "equal, and after the adjustment 3 points are seen in all three (need 5) and 7 in images 2 and "
                       f"3 (need {MIN_PAIR_MATCHES})"]


def test_points_in_all_three_or_in_the_outer_two_fix_it():
    assert _unfixed_scales(_result(5, 0, None), 5) == []                       # seen in all three
    assert _unfixed_scales(_result(0, MIN_PAIR_MATCHES, None), 5) == []        # the triangle closed
    assert _unfixed_scales(_result(0, 0, 0.01), 5) == []                       # the chain measured it


def test_only_the_adjustment_s_points_count():
    """Tracks whose points the adjustment dropped (no 3D point) do not fix the scale."""
    # 10 in all three, but only the first 3 of the tracks have points
    result = _result(10, 0, None)
    result.point_track_ids = np.arange(3)
    assert "3 points are seen in all three" in _unfixed_scales(result, 5)[0]


def test_a_closed_chain_s_last_view_is_image_0():
    """A closed chain is unrolled with view n = image 0 again: the scale of views (2, 3, 4) of 4 images is that of
    images (2, 3, 0), and image 0's points count (here the 40 in images 0 and 1 do not link 2 and 3; 16 seen in
    2 and 0 close the triangle)."""
    result = _result(0, 0, None)
    result.steps = result.steps[:1] + ({**result.steps[1], "scales": [{"views": [2, 3, 4], "ratio": 1.0, "tracks": 0,
                                                                        "spread": None}]},)
    assert "images (2, 3, 0) rests on an assumption" in _unfixed_scales(result, 5)[0]
    rows = np.array([[100 + t, k, 1.0, 2.0] for t in range(MIN_PAIR_MATCHES) for k in (2, 0)], float)
    result.tracks = Tracks(np.concatenate([result.tracks.obs, rows]))
    result.observation_inlier = np.ones(len(result.tracks.obs), bool)
    result.point_track_ids = np.concatenate([result.point_track_ids, 100 + np.arange(MIN_PAIR_MATCHES)])
    assert _unfixed_scales(result, 5) == []


def _adjusted_pairs(pairs, n_views: int = 4, seed: int = 0):
    """A turntable of ``n_views`` (the last lifted off its plane) whose points are each seen by one pair of ``pairs`` only (two-view tracks, σ 0.5
    px), bundle-adjusted; the chain's step says it assumed the scale of images (0, 1, 2)."""
    import math

    from core.cameras.base import Camera
    from core.cameras.registry import make_model
    from core.geometry.transforms import Rigid3
    from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust
    from core.synthetic import box_room, turntable
    from core.synthetic.matches import observe
    from core.viewfield.precalibration import ViewField

    rng = np.random.default_rng(seed)
    cam = Camera(make_model("fisheye_linear"), [math.radians(95.0) / 450.0],
                 ViewField((500.0, 470.0), (450.0, 450.0), 0.0))
    poses = turntable(n_views, 0.3, 40.0)
    lift = np.array([0.0, 0.6, 0.0])                     # the last camera off the others' plane
    poses[-1] = Rigid3(poses[-1].R, poses[-1].t - poses[-1].R @ lift)
    points = box_room(seed=seed, n_surface=1500, n_clutter=0).points
    o = observe(cam, poses, points, 0.5, rng)
    rows, kept = [], []
    for p in range(len(points)):
        i, j = pairs[p % len(pairs)]
        if o.visible[i, p] and o.visible[j, p]:
            rows += [[len(kept), k, *o.pixels[k, p]] for k in (i, j)]
            kept.append(p)
    obs = np.array(rows, float)
    ba = bundle_adjust(BundleProblem(cam, poses, points[kept], obs[:, [1, 0, 2, 3]]),
                       BundleOptions(loss="linear", freeze_intrinsics=("centre",), pose_std=False))
    steps = ({"name": "poses with the averaged camera, chaining (three-view scales)",
              "scales": [{"views": [0, 1, 2], "ratio": 1.0, "tracks": 0, "spread": None}]},)
    return SimpleNamespace(steps=steps, tracks=Tracks(obs), observation_inlier=np.ones(len(obs), bool),
                           point_track_ids=np.arange(len(kept)), n_images=n_views, camera=ba.camera,
                           cameras=(ba.camera,) * n_views, poses=ba.poses, points3d=ba.points3d, lens_frozen=())


def test_a_loop_of_two_view_tracks_fixes_the_scale_in_the_adjustment():
    """No point in all of (0, 1, 2) nor in 0 and 2, but the loop 0-1-2-3-0 closes: the four baselines' directions
    (not in one plane) determine their lengths up to the one scale, so the final adjustment fixes the ratio and
    nothing is said; a chain 0-1-2-3 that does not close leaves it free (a singular system), and it is named."""
    from core.pipeline.multi_view.sequence_project import _final_covariances

    loop = _adjusted_pairs([(0, 1), (1, 2), (2, 3), (0, 3)])
    assert "rests on an assumption" in _unfixed_scales(loop, 5)[0]      # the counts alone
    assert _unfixed_scales(loop, 5, _final_covariances(loop)) == []
    chain = _adjusted_pairs([(0, 1), (1, 2), (2, 3)])
    assert "images (0, 1, 2) rests on an assumption" in _unfixed_scales(chain, 5, _final_covariances(chain))[0]

"""θ(r)'s standard deviation of a many-view adjustment (core.pipeline.multi_view.lens_uncertainty) and the verdict on
it (core.pipeline.verdict.theta_undetermined): small synthetic scenes adjusted by the product's bundle adjustment,
the deviations read at its solution."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust
from core.pipeline.multi_view.lens_uncertainty import final_covariances, theta_deviation
from core.pipeline.verdict import DOUBTFUL, GOOD, THETA_GOAL_DEG, THETA_SIGMAS, theta_undetermined
from core.scene.tracks import Tracks
from core.synthetic import box_room, turntable
from core.synthetic.matches import observe
from core.viewfield.precalibration import ViewField

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
SIGMA = 0.5
R_PX = np.linspace(0.0, VF.r_max, 11)[1:]


def lens() -> Camera:
    return Camera(make_model("kannala_brandt"), [450.0 / math.radians(95.0), -0.02, 0.0, 0.0, 0.0], VF)


def adjusted(n_views: int, seed: int, image_scale_std: float = 0.0, inner_fraction: float = 1.0):
    """A turntable of ``n_views`` seeing a box room through :func:`lens`, σ = SIGMA px of independent noise and, per
    image, its keypoints scaled about the centre by 1 + N(0, ``image_scale_std``) (an error its keypoints share);
    only the points within ``inner_fraction`` r_max of the centre kept; then the bundle adjustment (centre held):
    the result's fields :func:`theta_deviation` reads."""
    rng = np.random.default_rng(seed)
    cam = lens()
    poses = turntable(n_views, 0.3, 20.0)
    points = box_room(seed=seed, n_surface=400, n_clutter=100).points
    o = observe(cam, poses, points, SIGMA, rng)
    pixels = o.pixels.copy()
    centre = np.asarray(VF.center)
    for k in range(n_views):
        pixels[k] = centre + (pixels[k] - centre) * (1.0 + image_scale_std * rng.normal())
    inner = np.hypot(*(o.pixels_true - centre).transpose(2, 0, 1)) <= inner_fraction * VF.r_max
    seen = o.visible & inner
    keep = seen.sum(axis=0) >= 2
    rows = [[p, k, *pixels[k, p]] for p in np.flatnonzero(keep) for k in range(n_views) if seen[k, p]]
    obs = np.array(rows, float)
    point_of = np.full(len(points), -1)
    point_of[np.flatnonzero(keep)] = np.arange(int(keep.sum()))
    problem = BundleProblem(cam, poses, points[keep], np.column_stack([obs[:, 1], point_of[obs[:, 0].astype(int)],
                                                                       obs[:, 2:]]))
    ba = bundle_adjust(problem, BundleOptions(loss="linear", freeze_intrinsics=("centre",), pose_std=False))
    return SimpleNamespace(camera=ba.camera, cameras=(ba.camera,) * n_views, poses=ba.poses, points3d=ba.points3d,
                           point_track_ids=np.flatnonzero(keep), tracks=Tracks(obs),
                           observation_inlier=np.ones(len(obs), bool), lens_frozen=())


def test_independent_noise_the_images_agree_with_the_covariance_and_the_verdict_is_silent():
    deviation = theta_deviation(final_covariances(adjusted(8, seed=1)), R_PX)
    assert deviation.n_images == 8
    assert abs(deviation.sigma_px - SIGMA) < 0.1 * SIGMA                 # σ̂ of a right fit
    # no error shared within an image: the sandwich estimates the same spread as the covariance (8 clusters: a
    # noisy estimate, so within a factor 2)
    ratio = deviation.images_deg[5:] / deviation.covariance_deg[5:]
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert theta_undetermined(R_PX, deviation.std_deg, VF.r_max).status == GOOD


def test_an_error_each_image_s_keypoints_share_shows_in_the_images_sandwich_only():
    """Each image's keypoints scaled by its own 0.3 % about the centre (an error they share): θ(r) ends far more
    than 3 of the covariance's deviations off (it takes the residuals as independent); the images' sandwich is
    over twice the covariance. It still under-reports such an error (here θ about 2 deg off at the rim, 3
    sandwich deviations; measured over seeds 2-4: 3-5)."""
    result = adjusted(8, seed=2, image_scale_std=0.003)
    deviation = theta_deviation(final_covariances(result), R_PX)
    error = np.degrees(np.abs(result.camera.theta_of_r(R_PX) - lens().theta_of_r(R_PX)))
    assert np.all(error[5:] > 3.0 * deviation.covariance_deg[5:])
    assert np.all(deviation.images_deg[5:] > 2.0 * deviation.covariance_deg[5:])
    assert np.all(deviation.std_deg == deviation.images_deg)


def test_points_near_the_axis_only_leave_the_rim_undetermined_and_the_verdict_says_so():
    """Matches within 0.3 r_max: the full polynomial is extrapolated over the rest, its θ(r) there not determined."""
    deviation = theta_deviation(final_covariances(adjusted(4, seed=3, inner_fraction=0.3)), R_PX)
    verdict = theta_undetermined(R_PX, deviation.std_deg, VF.r_max)
    assert verdict.status == DOUBTFUL
    assert verdict.reasons[0].startswith("the views do not determine the lens: θ(r)'s standard deviation reaches")


def test_the_verdict_judges_the_radii_up_to_0_85_r_max_only():
    r = np.array([100.0, 300.0, 380.0, 430.0])           # 0.22, 0.67, 0.84, 0.96 r_max
    over = THETA_GOAL_DEG / THETA_SIGMAS * 1.1
    under = THETA_GOAL_DEG / THETA_SIGMAS * 0.9
    assert theta_undetermined(r, [0.01, 0.05, under, 5.0], 450.0).status == GOOD            # the rim is not judged
    assert theta_undetermined(r, [0.01, 0.05, over, 5.0], 450.0).status == DOUBTFUL
    assert "at r = 380 px (0.84 r_max)" in theta_undetermined(r, [0.01, 0.05, over, 5.0], 450.0).reasons[0]
    assert theta_undetermined(r, [0.01, np.inf, 0.1, 0.1], 450.0).status == DOUBTFUL          # undetermined
    with pytest.raises(ValueError):
        theta_undetermined(r, [0.1, 0.1], 450.0)

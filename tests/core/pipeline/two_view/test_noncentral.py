"""The walkthrough's noncentral refinement (core.pipeline.two_view.noncentral) on the simulated room of Fig. 13
(bench/noncentral_room.py): a perspective lens, tilted and offset, looking at a parabolic mirror."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.noncentral_room import RoomConfig, _perturbed_pose, lower_bound, similarity_align, simulate
from core.cameras import Camera, make_model
from core.cameras.noncentral import pose_from_central
from core.errors import EstimationError
from core.jobs import Cancelled, FlagReporter, RecordingReporter
from core.pipeline.two_view.noncentral import (NoncentralStepError, NoncentralStepOptions, applies_to,
                                           noncentral_refinement)
from core.viewfield.precalibration import ViewField

SIGMA = 0.5


@pytest.fixture(scope="module")
def room():
    cfg = RoomConfig(n_points=300, seed=3, sigma_px=SIGMA)
    sim = simulate(cfg)
    vf = sim.model.view_field(sim.params)
    # the central start: the para-catadioptric camera of the view-field circle and the nominal field of view
    a_px = vf.r_max / math.tan(math.radians(cfg.theta_rim_deg) / 2)
    central = Camera(make_model("paracatadioptric"), [a_px], vf)
    R0, t0 = _perturbed_pose(sim, np.random.default_rng(7))
    R_c, t_c = pose_from_central(R0, t0 / np.linalg.norm(t0))      # mirror frames -> contract frame
    matches = np.hstack([sim.pixels1, sim.pixels2])
    options = NoncentralStepOptions(mirror_mm=(1e3 * cfg.mirror_a,), lens_distance_mm=1e3 * cfg.lens_distance,
                                    baseline_m=cfg.baseline, iterations=40)
    reporter = RecordingReporter()
    result = noncentral_refinement(central, R_c, t_c, matches, options, reporter)
    return sim, central, result, reporter


@pytest.mark.slow
def test_refinement_reaches_the_noise_bound_and_the_true_rig(room):
    sim, _, res, reporter = room
    assert len(res.match_index) >= 0.95 * len(sim.points)
    # the ML residual: per coordinate about sigma sqrt((N - d) / N) (8 free rig parameters + 5 pose + 3 per point)
    bound = lower_bound(sim, 8)
    assert abs(res.rms_reprojection_px / bound - 1) < 0.15
    # the lens offset (5, -5 mm) and the tilt are found; their standard deviations cover the errors
    err_offset = np.abs(res.params[8:10] - sim.params[8:10])
    assert err_offset.max() < 1e-3
    for k, name in ((0, "f"), (8, "t_x"), (9, "t_y"), (10, "t_z")):
        assert abs(res.params[k] - sim.params[k]) < 3 * res.std[name], name
    assert res.params[0] == pytest.approx(sim.params[0], rel=0.1)
    # the rig is noncentral: its rays miss a common viewpoint by a visible amount (the central camera's: 0)
    assert res.viewpoint_spread_mm > 0.05
    # poses and points in the contract frame: |t| is the baseline, the points triangulate the room
    assert np.linalg.norm(res.t) == pytest.approx(1.0, rel=1e-9)
    R_true, t_true = pose_from_central(sim.R, sim.t)
    assert np.degrees(np.arccos(np.clip((np.trace(res.R.T @ R_true) - 1) / 2, -1, 1))) < 0.3
    pts_true = sim.points[res.match_index] @ np.diag([1.0, -1.0, 1.0])
    err = np.linalg.norm(res.points3d - pts_true, axis=1)
    err_aligned = np.linalg.norm(similarity_align(res.points3d, pts_true) - pts_true, axis=1)
    assert np.median(err) < 0.2 and np.median(err_aligned) < 0.05
    assert res.residuals_px.shape == res.match_index.shape and np.all(np.isfinite(res.residuals_px))
    # theta(r) starts near the axis (the lens, 7 mm off the axis at 10 cm, sees the vertex 4 deg off it: its
    # reflection leaves 4 deg off the axis) and grows to beyond 90 degrees
    assert res.theta_of_r[0, 1] < math.radians(6) and res.theta_of_r[-1, 1] > math.radians(95)
    assert np.all(np.diff(res.theta_of_r[8:, 1]) > 0)
    fractions = [f for f, _ in reporter.updates]
    assert fractions[-1] == 1.0 and fractions == sorted(fractions)


def test_only_catadioptric_cameras_and_valid_options():
    assert applies_to("paracatadioptric") and applies_to("hyperbolic")
    assert not applies_to("fisheye_rational")
    fisheye = Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450, 0.04 / 450 ** 2],
                     ViewField.circle(500, 500, 450))
    with pytest.raises(NoncentralStepError, match="catadioptric"):
        noncentral_refinement(fisheye, np.eye(3), np.array([1.0, 0, 0]), np.zeros((20, 4)))
    for bad in ({"mirror_mm": (-1.0,)}, {"baseline_m": 0.0}, {"iterations": 0}, {"lens_distance_mm": float("nan")}):
        with pytest.raises(NoncentralStepError):
            NoncentralStepOptions(**bad)
    para = Camera(make_model("paracatadioptric"), [300.0], ViewField.circle(500, 500, 450))
    with pytest.raises(EstimationError, match="matches"):
        noncentral_refinement(para, np.eye(3), np.array([1.0, 0, 0]), np.full((3, 4), 500.0))


def test_cancel_stops_the_refinement():
    sim = simulate(RoomConfig(n_points=60, seed=2))
    vf = sim.model.view_field(sim.params)
    central = Camera(make_model("paracatadioptric"), [vf.r_max / math.tan(math.radians(52.5))], vf)
    R_c, t_c = pose_from_central(sim.R, sim.t)
    reporter = FlagReporter()
    reporter.cancel()
    with pytest.raises(Cancelled):
        noncentral_refinement(central, R_c, t_c, np.hstack([sim.pixels1, sim.pixels2]), reporter=reporter)


@pytest.mark.slow
def test_hyperbolic_mirror_from_its_central_approximation():
    """A perspective lens near the second focus of a hyperbolic mirror (A = 28, B = 23 mm), tilted and 3 mm
    off the axis; the start is the central hyperbolic camera closest to it (§5.1), the lens at 2e (default)."""
    from core.cameras.noncentral import NoncentralCatadioptric, central_approximation, project
    from core.geometry.rotations import so3_exp

    A, B = 0.028, 0.023
    e = math.hypot(A, B)
    model = NoncentralCatadioptric("hyperbolic", "perspective", 0.03)
    truth = model.make_params(965.0, (500.0, 500.0), (A, B), lens_rotvec=(0.02, -0.015, 0.0),
                              lens_centre=(0.003, -0.002, 2 * e))
    rng = np.random.default_rng(0)
    X = rng.normal(size=(1500, 3))
    X *= rng.uniform(2, 5, (1500, 1)) / np.linalg.norm(X, axis=1, keepdims=True)
    R, t = so3_exp(np.array([0.02, -0.01, 0.2])), np.array([0.8, 0.3, 0.05])
    p1, p2 = project(model, truth, X), project(model, truth, X @ R.T + t)
    seen = np.flatnonzero(p1.visible & p2.visible)[:300]
    matches = np.hstack([p1.pixels[seen], p2.pixels[seen]]) + rng.normal(0, SIGMA, (len(seen), 4))
    central = central_approximation(model, truth)
    assert central.model.name == "hyperbolic"
    R_c, t_c = pose_from_central(R, t / np.linalg.norm(t))
    res = noncentral_refinement(central, R_c, t_c, matches, NoncentralStepOptions(
        mirror_mm=(28.0, 23.0), baseline_m=float(np.linalg.norm(t)), iterations=30))
    n = len(res.match_index)
    assert n >= 290
    bound = SIGMA * math.sqrt((4 * n - 3 * n - 13) / (4 * n))
    assert abs(res.rms_reprojection_px / bound - 1) < 0.15
    assert np.abs(res.params[8:10] - truth[8:10]).max() < 1e-3       # the 3 mm lens offset, to 1 mm
    assert abs(res.params[10] - truth[10]) < 5e-3
    assert res.viewpoint_spread_mm > 0.05


@pytest.mark.slow
def test_the_noise_free_central_sample_keeps_the_central_model():
    """issue 23: on the noise-free para-catadioptric sample the noncentral fit (0.1 px) is worse than the central
    one (0.000 px) with more parameters: BIC keeps the central model; the parameters the data do not determine
    (the image centre, std ~4e3 px) are held at their prior and named."""
    import json
    from pathlib import Path

    from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
    from core.pipeline.two_view.hierarchy import noncentral_options
    from core.pipeline.two_view.noncentral import choose_model

    doc = json.loads((Path(__file__).resolve().parents[4] / "sample_projects" / "paracatadioptric_room"
                      / "MATCHES.json").read_text())
    res = autocalibrate_two_view(np.asarray(doc["matches"])[:, :4], doc["image_size"], ViewField(**doc["view_field"]),
                                 camera="paracatadioptric", options=TwoViewOptions(sigma_px=0.5))
    assert res.rms_reprojection_px < 1e-6                        # the sample is exactly central
    refined = noncentral_refinement(res.camera, res.R, res.t, res.matches[res.inlier_mask],
                                    noncentral_options(TwoViewOptions(), "paracatadioptric"))
    choice = choose_model(res, refined)
    assert choice.kept == "central" and choice.bic["central"] < choice.bic["noncentral"]
    assert choice.rms_px["central"] < choice.rms_px["noncentral"]
    assert choice.verdict.reasons[0].startswith("the project uses the central model")
    assert {"cx", "cy"} <= set(refined.held) and not {"cx", "cy"} & set(refined.std)
    assert "held at their prior" in choice.verdict.reasons[1] and "cx = " in choice.verdict.reasons[1]


@pytest.mark.slow
def test_the_noncentral_rig_of_fig13_keeps_the_noncentral_model_with_a_lower_3d_error():
    """The simulated rig of Fig. 13 (a perspective lens tilted and 7 mm off the axis of a parabolic mirror,
    sigma 0.5 px): calibrated centrally by the pipeline, then refined; BIC keeps the noncentral model and its
    points are closer to the truth (after a similarity) than the central ones (measured 5.5x with 300 points)."""
    from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
    from core.pipeline.two_view.noncentral import choose_model

    cfg = RoomConfig(n_points=300, seed=3, sigma_px=SIGMA)
    sim = simulate(cfg)
    vf = sim.model.view_field(sim.params)
    res = autocalibrate_two_view(np.hstack([sim.pixels1, sim.pixels2]), (1520, 1500), vf,
                                 fov_deg=2 * cfg.theta_rim_deg, camera="paracatadioptric",
                                 options=TwoViewOptions(sigma_px=SIGMA))
    refined = noncentral_refinement(res.camera, res.R, res.t, res.matches[res.inlier_mask], NoncentralStepOptions(
        mirror_mm=(1e3 * cfg.mirror_a,), lens_distance_mm=1e3 * cfg.lens_distance, baseline_m=cfg.baseline,
        iterations=40))
    choice = choose_model(res, refined)
    assert choice.kept == "noncentral" and choice.bic["noncentral"] < choice.bic["central"] - 10
    truth = sim.points @ np.diag([1.0, -1.0, 1.0])
    c = res.point_match_index
    central_err = np.median(np.linalg.norm(similarity_align(res.points3d, truth[c]) - truth[c], axis=1))
    g = res.inliers[refined.match_index]
    nc_err = np.median(np.linalg.norm(similarity_align(refined.points3d, truth[g]) - truth[g], axis=1))
    assert nc_err < central_err / 3


@pytest.mark.parametrize("theta_max_deg", [95.0, 100.0, 115.0, 126.0])
def test_a_spherical_mirror_rim_lies_on_the_sphere_and_reflects_the_rim_ray(theta_max_deg):
    """A distant camera's ray (parallel to the axis) meets the sphere of radius R where the normal is alpha off the
    axis, sin alpha = rho / R, and leaves at 2 alpha (core/cameras/models/spherical.py): the rim that shows
    theta_max lies inside the sphere's silhouette (rho < R, also past 90 deg, where a ray from the centre at
    theta_max would meet it at R sin theta_max) and reflects at least theta_max."""
    from core.pipeline.two_view.noncentral import _rim_radius

    R = 0.03
    rho = _rim_radius("spherical", (R,), math.radians(theta_max_deg))
    assert 0 < rho < R
    assert math.degrees(2 * math.asin(rho / R)) >= theta_max_deg
    assert math.degrees(2 * math.asin(rho / R)) < theta_max_deg + 5.0
    assert applies_to("spherical")

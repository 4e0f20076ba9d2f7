"""Rig autocalibration end to end (core/pipeline/rig/calibrate.py) on a small synthetic side-by-side stereo rig of
two 200 deg lenses 12 cm apart (5 frames, sigma 0.5 px, 15 % outliers; the 10-frame numbers of both rigs are in
bench/rig_calibration.py), its RESULT.json list, and a lens that cannot calibrate itself."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from core.geometry.rotations import angle_between_rotations
from core.pipeline.multi_view.lens_choice import ladder_rung
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.rig.calibrate import (DOUBTFUL_DIRECTION_STD_DEG, RigCalibrationError, RigOptions, RigSensorInput,
                                         calibrate_rig, rig_json, rig_verdict)
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.synthetic.matches import random_pixels_in_view_field
from core.synthetic.rig_scene import rig_scene

OPTIONS = RigOptions(SequenceOptions(structure="incremental", two_view=TwoViewOptions(sigma_px=0.5)), baseline=0.12)


def sensors_of(scene):
    return [RigSensorInput(c.view_field, scene.image_size, "fisheye") for c in scene.cameras]


@pytest.fixture(scope="module")
def stereo():
    scene = rig_scene("stereo", n_frames=5, seed=0, max_inliers=70, frame_gap=2, n_surface=600, n_clutter=100)
    return scene, calibrate_rig(sensors_of(scene), scene.lens_matches, scene.n_frames, scene.cross_matches, OPTIONS)


def theta_error_deg(camera, truth) -> float:
    r = np.linspace(0.0, truth.r_max, 200)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - truth.theta_of_r(r))).max())


@pytest.mark.slow
def test_the_stereo_rig_is_calibrated_from_its_own_frames(stereo):
    scene, cal = stereo
    truth, found = scene.sensor_from_rig[1], cal.sensors[1].sensor_from_rig
    rotation_err = math.degrees(float(angle_between_rotations(found.R, truth.R)))
    cos = found.center @ truth.center / (np.linalg.norm(found.center) * np.linalg.norm(truth.center))
    direction_err = math.degrees(math.acos(min(1.0, float(cos))))
    std = cal.sensors[1].std
    # issue 21's goal is 0.05 deg for the rotation; the 1.5 deg the rig is turned by could not hide below it
    assert rotation_err < 0.05
    # the baseline's direction from 5 frames of a 12 cm rig: within three of its reported deviations, which say it
    # is determined (under the verdict's doubtful threshold), and within issue 21's 0.5 deg (0.13 deg measured with
    # the rig's lens choice; 0.75 deg with each lens's own model, fisheye_asin and the full Kannala-Brandt)
    assert direction_err < 3 * std["baseline_direction_deg"]
    assert std["baseline_direction_deg"] < DOUBTFUL_DIRECTION_STD_DEG
    assert direction_err < 0.5
    assert rotation_err < 4 * std["rotation_deg"]
    # the scale is the baseline given; sensor 0 the reference
    assert abs(np.linalg.norm(found.t) - 0.12) < 1e-12
    assert np.allclose(cal.sensors[0].sensor_from_rig.R, np.eye(3)) and np.allclose(cal.sensors[0].sensor_from_rig.t, 0)
    # each lens within 0.2 deg over its whole view field (its own many-view run alone reaches 0.07 / 0.24 deg here)
    for k in range(2):
        assert theta_error_deg(cal.sensors[k].camera, scene.cameras[k]) < 0.2, k
        # its theta at the rim within three of the deviation reported there, which says it is determined
        rim = np.array([scene.cameras[k].r_max])
        rim_err = math.degrees(abs(float(cal.sensors[k].camera.theta_of_r(rim)[0] - scene.cameras[k].theta_of_r(rim)[0])))
        assert rim_err < 3 * cal.sensors[k].std["theta_rim_deg"] < 1.0, (k, rim_err, cal.sensors[k].std)
    # sigma 0.5 px: the RMS of a maximum-likelihood fit is sigma sqrt((N - d) / N) (short tracks: d is large)
    ba = cal.adjustment
    expected = 0.5 * math.sqrt((ba.n_residuals - ba.n_free) / ba.n_residuals)
    assert 0.85 * expected < cal.rms_reprojection_px < 1.15 * expected
    assert cal.verdict.status == "good", cal.verdict
    # the frame poses in the rig's unit: frame f's rig centre against the truth's, relative to frame 0
    est = np.array([p.center for p in cal.rig_from_world])
    true = np.array([p.center for p in scene.rig_from_world])
    est_rel = (est - est[0]) @ cal.rig_from_world[0].R.T
    true_rel = (true - true[0]) @ scene.rig_from_world[0].R.T
    assert np.abs(est_rel - true_rel).max() < 0.01                      # metres, over a path of about 1.5 m


def test_the_rig_json_carries_every_sensor_as_result_json_writes_cameras(stereo):
    _, cal = stereo
    rig = json.loads(json.dumps(rig_json(cal), allow_nan=False))
    assert [s["sensor"] for s in rig] == [0, 1]
    for s, sensor in zip(rig, cal.sensors):
        R = np.array(s["R"])
        assert R.shape == (3, 3) and np.allclose(R.T @ R, np.eye(3), atol=1e-9) and len(s["t"]) == 3
        assert s["camera"] == sensor.camera.to_dict() and s["view_field"] == s["camera"]["view_field"]
        assert np.array(s["theta_of_r"]).shape == (64, 2)
        assert {"rotation_deg", "baseline_direction_deg", "baseline_length", "params"} <= set(s["std"])
    assert rig[0]["R"] == np.eye(3).tolist() and rig[0]["t"] == [0.0, 0.0, 0.0]
    assert 0 < rig[1]["std"]["rotation_deg"] < 0.05



def test_an_undetermined_deviation_is_written_as_null_not_as_a_number_json_cannot_hold(stereo):
    # a singular covariance (the rendered 640 x 240 stereo's adjustment gives one) leaves sensor_std inf and NaN;
    # RESULT.json must still be written (the command line refuses non-finite numbers), saying "undetermined"
    _, cal = stereo
    s1 = cal.sensors[1]
    std = {"rotation_deg": math.inf, "baseline_direction_deg": math.nan, "baseline_length": 0.01,
           "params": {name: math.inf for name in s1.std["params"]}}
    undetermined = replace(cal, sensors=(cal.sensors[0], replace(s1, std=std)))
    rig = json.loads(json.dumps(rig_json(undetermined), allow_nan=False))
    assert rig[1]["std"]["rotation_deg"] is None and rig[1]["std"]["baseline_direction_deg"] is None
    assert rig[1]["std"]["baseline_length"] == 0.01
    assert rig[1]["std"]["params"] and all(v is None for v in rig[1]["std"]["params"].values())
    assert rig[0]["std"] == json.loads(json.dumps(rig_json(cal)))[0]["std"]

def test_a_lens_that_cannot_calibrate_itself_fails_the_rig_by_name():
    scene = rig_scene("stereo", n_frames=4, seed=1, max_inliers=60, frame_gap=1, n_surface=300, n_clutter=50)
    rng = np.random.default_rng(0)
    vf = scene.cameras[0].view_field
    noise = {key: np.concatenate([random_pixels_in_view_field(vf, 60, rng), random_pixels_in_view_field(vf, 60, rng)],
                                 axis=1) for key in scene.lens_matches[0]}
    with pytest.raises(RigCalibrationError, match="sensor 0: its own calibration failed"):
        calibrate_rig(sensors_of(scene), [noise, scene.lens_matches[1]], scene.n_frames, None, OPTIONS)


@pytest.mark.slow
def test_the_rig_keeps_only_points_of_determined_depth_inside_the_room(stereo):
    # the scene is a room of 6 x 3 x 5 m around the rig's path (core/synthetic/rig_scene.py): a point the rig
    # kept far outside it had no parallax (its depth undetermined) and would frame the 3D pane around nothing
    scene, cal = stereo
    centres = np.array([p.center for p in cal.rig_from_world])
    reach = np.linalg.norm(cal.points3d - centres.mean(axis=0), axis=1)
    assert len(cal.points3d) > 100
    assert reach.max() < math.hypot(6.0, 3.0, 5.0)
    step = next(s for s in cal.steps if s["name"] == "rig bundle adjustment")
    assert step["points3d"] == len(cal.points3d) and step["points_dropped_low_parallax"] >= 0


def test_lenses_not_said_to_be_of_one_make_keep_their_own_parameters_and_the_rig_chooses_their_model(stereo):
    # the synthetic rig's two lenses have the same size and field of view but different theta(r)
    # (core/synthetic/rig_scene.py: b_rel 0.04 and 0.03): nothing may force them onto one theta(r); their model is
    # chosen by the rig's BIC over the models each chose alone and the rig's extra rung, each lens its own parameters
    # (the rendered 640 x 240 stereo as one file per lens: equisolid and fisheye_asin chosen alone, theta 2.4-2.7
    # deg off with a "good" verdict)
    scene, cal = stereo
    step = next(s for s in cal.steps if s["name"].startswith("rig lens model"))
    assert step["one_make"] is False
    own = {ladder_rung(s.lens.camera)[0] for s in cal.sensors}
    assert own | {"kannala_brandt(f, k1)"} <= set(step["bic"]), step["bic"]
    adjustment = next(s for s in cal.steps if s["name"] == "rig bundle adjustment")
    assert adjustment["shared_lens"] is False
    assert not np.allclose(cal.sensors[0].camera.params, cal.sensors[1].camera.params)
    # their theta(r) differ as the truth's do, midway to the rim (0.39 deg apart there), within 0.1 deg
    r = 0.58 * np.array([scene.cameras[0].r_max])
    true_gap = np.degrees(scene.cameras[0].theta_of_r(r) - scene.cameras[1].theta_of_r(r))[0]
    found_gap = np.degrees(cal.sensors[0].camera.theta_of_r(r) - cal.sensors[1].camera.theta_of_r(r))[0]
    assert abs(found_gap - true_gap) < 0.1, (found_gap, true_gap)
    # the spread over the models the data do not tell apart is part of the deviations
    std = cal.sensors[1].std
    assert std["baseline_direction_deg"] == pytest.approx(math.hypot(std["adjustment"]["baseline_direction_deg"],
                                                                     std["lens_model"]["baseline_direction_deg"]))
    assert not any("one make" in r for r in cal.verdict.reasons)


def test_a_rig_whose_lens_models_disagree_on_its_baseline_is_doubtful_by_name(stereo):
    # the adjustment alone is confident (0.1 deg) but two lens models the data cannot tell apart put the baseline
    # 4 deg apart: a user reading "good" would trust a direction that may be 4 deg off
    _, cal = stereo
    std = {"rotation_deg": 0.01, "baseline_direction_deg": math.hypot(0.1, 4.0), "baseline_length": 0.0,
           "adjustment": {"rotation_deg": 0.01, "baseline_direction_deg": 0.1},
           "lens_model": {"rotation_deg": 0.0, "baseline_direction_deg": 4.0}}
    verdict = rig_verdict(cal.transforms, [cal.sensors[0].std, std])
    assert verdict.status == "doubtful"
    assert any("lens models" in r and "4 deg" in r for r in verdict.reasons), verdict.reasons
    confident = dict(std, baseline_direction_deg=0.1, lens_model={"rotation_deg": 0.0, "baseline_direction_deg": 0.0})
    assert rig_verdict(cal.transforms, [cal.sensors[0].std, confident]).status == "good"


def test_a_lens_whose_theta_at_the_rim_is_weakly_determined_makes_the_rig_doubtful_by_name(stereo):
    # 5 small frames barely match the outer 5 % of a lens: a rich model put theta there 0.7-2.3 deg off while the
    # rest was right; a deviation of 0.5 deg at the rim (three of them beyond the 1 deg a real lens needs) says so
    _, cal = stereo
    loose = [dict(s.std, theta_rim_deg=0.5) if s.sensor == 0 else s.std for s in cal.sensors]
    verdict = rig_verdict(cal.transforms, loose)
    assert verdict.status == "doubtful"
    assert any("lens 0" in r and "rim" in r and "0.5 deg" in r for r in verdict.reasons), verdict.reasons
    tight = [dict(s.std, theta_rim_deg=0.1) for s in cal.sensors]
    assert not any("rim" in r and "weakly" in r for r in rig_verdict(cal.transforms, tight).reasons)

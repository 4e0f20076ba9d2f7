"""The turntable circle of Mičušík–Pajdla §4.1.3 / §4.2.3 (Figs. 9 and 11), small and fast: 12 views every
30 degrees, a 183 degree fish-eye (eq. 15 lens, not one of the pipeline's final models), sigma = 0.5 px,
20 % outliers per pair, the loop closed by the pair (11, 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import angle_between_rotations
from core.jobs import Cancelled, RecordingReporter
from core.pipeline.multi_view.sequence import SequenceInputError, SequenceOptions, reconstruct_sequence, sequence_result_to_json
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.synthetic import box_room, sequence_pairs, turntable
from core.viewfield.precalibration import ViewField

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
RADIUS = 0.3
N = 12


def lens() -> Camera:
    b = 0.04 / 450.0 ** 2
    return Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450.0, b], VF)


@pytest.fixture(scope="module")
def circle():
    poses = turntable(N, RADIUS, 360.0 / N)
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=1, n_surface=300, n_clutter=100), sigma=0.5,
                              outlier_fraction=0.2, pairs=[(k, (k + 1) % N) for k in range(N)], max_inliers=None,
                              seed=2)
    reporter = RecordingReporter()
    result = reconstruct_sequence([(i, j, m) for i, j, m, _, _ in pairs], N, VF, (1000, 940), 183.0,
                                  SequenceOptions(camera="fisheye", two_view=TwoViewOptions(polynomial=False)),
                                  reporter)
    return result, poses, pairs, reporter


def _percent_of_circumference(result, poses, name: str) -> float:
    centres = np.array([p.center for p in poses] + [poses[0].center])
    perimeter = float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum())
    return 100.0 * result.gaps[name].relative * perimeter / (2 * math.pi * RADIUS)


@pytest.mark.slow
def test_loop_gap_after_bundle_adjustment_is_within_half_a_percent(circle):
    result, poses, _, _ = circle
    assert result.closed
    assert set(result.gaps) == {"pairwise", "averaged", "bundle"}
    bundle = _percent_of_circumference(result, poses, "bundle")
    assert bundle <= 0.5
    # the global adjustment is what closes the loop: it beats chaining with the averaged parameters
    assert bundle < _percent_of_circumference(result, poses, "averaged")
    assert result.trajectories["bundle"].shape == (N + 1, 3)
    # a loop closed within half a percent by a moving camera: no false alarm
    assert result.verdict.status == "good", result.verdict
    assert any("loop's end-point gap" in r for r in result.verdict.reasons)
    doc = sequence_result_to_json(result)
    assert doc["verdict"]["status"] == "good" and len(doc["verdict"]["pairs"]) == N


@pytest.mark.slow
def test_a_camera_that_only_rotates_fails_and_says_so():
    """The turntable with radius 0 (a camera turning on the spot, 30 deg per view): the first pair's rays meet
    only through their noise, so the sequence is refused with the cause (issue 23)."""
    poses = turntable(4, 1e-9, 30.0)
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=1, n_surface=300, n_clutter=100), sigma=0.5,
                              outlier_fraction=0.2, pairs=[(k, k + 1) for k in range(3)], max_inliers=None, seed=2)
    result = reconstruct_sequence([(i, j, m) for i, j, m, _, _ in pairs], 4, VF, (1000, 940), 183.0,
                                  SequenceOptions(camera="fisheye", two_view=TwoViewOptions(polynomial=False)))
    assert result.verdict.status == "failed"
    assert "these images cannot calibrate this camera: it only rotated" in result.verdict.reasons[0]


@pytest.mark.slow
def test_circle_camera_and_poses_against_the_truth(circle):
    result, poses, _, _ = circle
    r = np.linspace(0.0, 0.95 * VF.r_max, 50)
    assert np.degrees(np.abs(result.camera.theta_of_r(r) - lens().theta_of_r(r)).max()) < 1.0
    p0 = poses[0]
    centres = np.array([p.center for p in result.poses])
    true_centres = np.array([p0.R @ (p.center - p0.center) for p in poses])
    scale = np.linalg.norm(true_centres[1]) / np.linalg.norm(centres[1])
    for k, (got, truth) in enumerate(zip(result.poses, poses)):
        assert math.degrees(angle_between_rotations(got.R, truth.R @ p0.R.T)) < 0.5, k
    err = np.linalg.norm(centres * scale - true_centres, axis=1)
    assert err.max() < 0.02 * 2 * math.pi * RADIUS
    # per-coordinate RMS of the ML fit: below sigma = 0.5 px (tracks of few views fit part of the noise)
    assert 0.3 < result.rms_reprojection_px < 0.55
    assert len(result.points3d) > 300


@pytest.mark.slow
def test_circle_result_json_and_progress(circle):
    result, _, pairs, reporter = circle
    doc = sequence_result_to_json(result)
    assert {"camera", "theta_of_r", "poses", "points3d", "lines3d", "rms_reprojection_px", "steps",
            "warnings"} <= set(doc)
    assert len(doc["poses"]) == N and len(doc["theta_of_r"]) == 64
    assert doc["gaps"]["bundle"]["relative"] == pytest.approx(result.gaps["bundle"].relative)
    names = [s["name"] for s in doc["steps"]]
    assert "parameter averaging (robust mean)" in names and "global bundle adjustment (closed loop)" in names
    fractions = [f for f, _ in reporter.updates]
    assert fractions[-1] == 1.0 and max(fractions[:-1]) <= 1.0
    # the averaging over 12 pairs is reported with its spread
    avg = result.averaged.summary()
    assert avg["pairs"] == N and avg["pairs_used"] >= N - 3 and avg["theta_max_spread_deg"] > 0


def test_bad_sequences_are_input_errors_and_cancel_stops():
    m = np.zeros((20, 4))
    with pytest.raises(SequenceInputError, match=r"\(1, 2\) is missing"):
        reconstruct_sequence([(0, 1, m), (2, 3, m)], 4, VF, (1000, 940))
    with pytest.raises(SequenceInputError, match="repeats"):
        reconstruct_sequence([(0, 1, m), (1, 0, m)], 2, VF, (1000, 940))
    with pytest.raises(SequenceInputError, match="distinct images"):
        reconstruct_sequence([(0, 5, m)], 2, VF, (1000, 940))
    with pytest.raises(SequenceInputError, match="camera"):
        SequenceOptions(camera="pinhole")
    poses = turntable(2, RADIUS, 30.0)
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=3, n_surface=150, n_clutter=50), sigma=0.5, seed=4)
    with pytest.raises(Cancelled):
        reconstruct_sequence([(0, 1, pairs[0][2])], 2, VF, (1000, 940), 183.0, SequenceOptions(camera="fisheye"),
                             RecordingReporter(cancel_after=3))


def test_the_centre_prior_of_a_guessed_centre_is_a_positive_number():
    """``centre_prior_px`` (the prior's standard deviation for a centre that is a guess) is None or > 0 px."""
    assert SequenceOptions(refine_centre=True, centre_prior_px=15.0).centre_prior_px == 15.0
    for bad in (0.0, -3.0, float("nan"), "15"):
        with pytest.raises(SequenceInputError, match="centre_prior_px"):
            SequenceOptions(centre_prior_px=bad)

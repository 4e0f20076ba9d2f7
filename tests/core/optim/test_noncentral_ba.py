"""Two-view noncentral reconstruction: eq. (25) (shortest transversals) and the reprojection refinement,
and the Fig. 13 experiment on a small seeded room (bench/noncentral_room.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.noncentral_room import (
    NONCENTRAL_FROZEN,
    RoomConfig,
    corner_angles_deg,
    run,
    similarity_align,
    simulate,
)
from core.cameras.noncentral import NoncentralCatadioptric
from core.geometry.rotations import so3_exp
from core.jobs import Cancelled, RecordingReporter
from core.optim.noncentral_ba import (
    NoncentralBAError,
    NoncentralBAOptions,
    reconstruct_transversals,
    refine_reprojection,
    transversal_residuals,
    transversals,
)


@pytest.fixture(scope="module")
def exact_room():
    """The slightly noncentral rig of the bench, 150 wall points, no noise."""
    return simulate(RoomConfig(n_points=150, sigma_px=0.0, seed=5))


def _perturbed_start(sim):
    p0 = sim.params.copy()
    p0[0] *= 1.02            # focal
    p0[3:5] += (4.0, -3.0)   # principal point, px
    p0[5:7] += (-0.005, 0.004)   # tilt, rad
    p0[8:11] += (0.001, -0.001, 0.005)   # lens offset and distance, m
    R0 = so3_exp(np.array([0.004, -0.003, 0.005])) @ sim.R
    t0 = so3_exp(np.array([0.0, 0.01, -0.005])) @ sim.t
    return p0, R0, t0


def test_transversal_of_two_known_lines():
    """d is the distance between the lines x = (0, 0, 0) + s (1, 0, 0) and (0, 0, 2) + u (0, 1, 0)."""
    from core.cameras.noncentral.model import Rays

    r1 = Rays(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]), np.array([True]))
    r2 = Rays(np.array([[3.0, 5.0, 2.0]]), np.array([[0.0, 1.0, 0.0]]), np.array([True]))
    d, mid = transversals(r1, r2)
    assert abs(d[0]) == pytest.approx(2.0, abs=1e-15)
    np.testing.assert_allclose(mid[0], [3.0, 0.0, 1.0], atol=1e-15)


def test_exact_data_gives_zero_transversals_at_the_truth(exact_room):
    sim = exact_room
    d, mid, valid = transversal_residuals(sim.model, sim.params, sim.R, sim.t, sim.pixels1, sim.pixels2)
    assert valid.all()
    assert np.abs(d).max() < 1e-12
    np.testing.assert_allclose(mid, sim.points, atol=1e-10)


def test_eq25_recovers_the_truth_without_noise(exact_room):
    sim = exact_room
    p0, R0, t0 = _perturbed_start(sim)
    d0 = transversal_residuals(sim.model, p0, R0, t0, sim.pixels1, sim.pixels2)[0]
    assert np.sqrt(np.mean(d0 ** 2)) > 1e-3           # the start is visibly wrong (mm to cm)
    options = NoncentralBAOptions(frozen_groups=NONCENTRAL_FROZEN, refine_reprojection=False)
    reporter = RecordingReporter()
    rec = reconstruct_transversals(sim.model, p0, R0, t0, sim.pixels1, sim.pixels2, options, reporter)
    assert rec.rms_transversal < 1e-12
    np.testing.assert_allclose(rec.params, sim.params, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(rec.R, sim.R, atol=1e-10)
    np.testing.assert_allclose(rec.t, sim.t, atol=1e-10)
    assert np.linalg.norm(rec.t) == pytest.approx(np.linalg.norm(t0), rel=1e-12)   # the baseline gauge
    np.testing.assert_allclose(rec.points, sim.points, atol=1e-8)
    assert rec.rms_reprojection_px < 1e-6
    assert reporter.updates and reporter.updates[-1][0] == pytest.approx(1.0)


def test_reprojection_refinement_recovers_the_truth_without_noise(exact_room):
    sim = exact_room
    p0, R0, t0 = _perturbed_start(sim)
    points0 = transversal_residuals(sim.model, p0, R0, t0, sim.pixels1, sim.pixels2)[1]
    options = NoncentralBAOptions(frozen_groups=NONCENTRAL_FROZEN)
    rec = refine_reprojection(sim.model, p0, R0, t0, points0, sim.pixels1, sim.pixels2, options)
    assert rec.rms_reprojection_px < 1e-6
    np.testing.assert_allclose(rec.params, sim.params, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(rec.points, sim.points, atol=1e-6)


def test_cancellation_stops_the_reconstruction(exact_room):
    sim = exact_room
    p0, R0, t0 = _perturbed_start(sim)
    with pytest.raises(Cancelled):
        reconstruct_transversals(sim.model, p0, R0, t0, sim.pixels1, sim.pixels2,
                                 NoncentralBAOptions(frozen_groups=NONCENTRAL_FROZEN),
                                 RecordingReporter(cancel_after=2))


def test_bad_inputs_are_clear_errors(exact_room):
    sim = exact_room
    with pytest.raises(NoncentralBAError, match="unknown parameter groups"):
        reconstruct_transversals(sim.model, sim.params, sim.R, sim.t, sim.pixels1, sim.pixels2,
                                 NoncentralBAOptions(frozen_groups=("focal_length",)))
    with pytest.raises(NoncentralBAError, match=r"two \(N, 2\) arrays"):
        reconstruct_transversals(sim.model, sim.params, sim.R, sim.t, sim.pixels1, sim.pixels2[:-1])
    with pytest.raises(NoncentralBAError, match="non-zero 3-vector"):
        reconstruct_transversals(sim.model, sim.params, sim.R, np.zeros(3), sim.pixels1, sim.pixels2)
    with pytest.raises(NoncentralBAError, match="needs more than"):
        reconstruct_transversals(sim.model, sim.params, sim.R, sim.t, sim.pixels1[:5], sim.pixels2[:5])
    with pytest.raises(NoncentralBAError, match="min_parallax_deg"):
        NoncentralBAOptions(min_parallax_deg=-1.0)
    with pytest.raises(NoncentralBAError, match="points must be finite"):
        refine_reprojection(sim.model, sim.params, sim.R, sim.t, sim.points[:-1], sim.pixels1, sim.pixels2)


def test_metrics_of_the_experiment_are_honest():
    """The corner angles and the similarity alignment used by the Fig. 13 numbers."""
    rng = np.random.default_rng(0)
    L = 3.0
    s = rng.uniform(-L, L, 400)
    z = rng.uniform(-1, 2, 400)
    walls = np.repeat(np.arange(4), 100)
    xy = np.select([walls[:, None] == k for k in range(4)],
                   [np.stack([np.full(400, L), s], 1), np.stack([-s, np.full(400, L)], 1),
                    np.stack([np.full(400, -L), -s], 1), np.stack([s, np.full(400, -L)], 1)])
    X = np.column_stack([xy, z])
    np.testing.assert_allclose(corner_angles_deg(X, walls), 90.0, atol=1e-9)
    skewed = X @ np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]).T     # shear x by 0.1 y
    angles = corner_angles_deg(skewed, walls)
    # a parallelogram: two acute and two obtuse corners, 90 -+ atan(0.1)
    np.testing.assert_allclose(np.sort(angles), 90 + np.degrees(math.atan(0.1)) * np.array([-1, -1, 1, 1]),
                               atol=1e-9)
    M = 2.5 * so3_exp(np.array([0.3, -0.2, 1.0]))
    np.testing.assert_allclose(similarity_align(X @ M.T + [1, 2, 3], X), X, atol=1e-12)


@pytest.mark.slow
def test_fig13_room_noncentral_beats_central():
    """Fig. 13 on a small seeded room (400 points, sigma = 0.5 px): the central model skews the room, the
    noncentral model reaches the ML residual bound, square corners and a >= 5x smaller 3D error."""
    out = run(RoomConfig(n_points=400, seed=1))
    sim, central, noncentral = out["sim"], out["central"], out["noncentral"]
    assert len(sim.points) >= 390
    # noncentral: RMS within 10 % of sigma sqrt((N - d) / N) (d = 3 N_points + 8 camera + 5 pose)
    bound = noncentral["bound_px"]
    assert bound == pytest.approx(0.5 * math.sqrt((4 * len(sim.points) - 3 * len(sim.points) - 13)
                                                  / (4 * len(sim.points))), rel=1e-12)
    assert abs(noncentral["rms_px"] / bound - 1) <= 0.10
    assert np.all(np.abs(noncentral["corners_deg"] - 90) <= 1.0)
    # central: visibly worse residuals, a skewed room (a corner off by several degrees)
    assert central["rms_px"] > 1.2 * central["bound_px"]
    assert np.max(np.abs(central["corners_deg"] - 90)) > 3.0
    assert central["rms_3d"] >= 5 * noncentral["rms_3d"]
    # the noncentral calibration approaches the truth: the lens offset to a millimetre, the focal to 10 %
    rec = out["noncentral_rec"]
    assert np.abs(rec.params[8:10] - sim.params[8:10]).max() < 1e-3
    assert rec.params[0] == pytest.approx(sim.params[0], rel=0.1)
    assert isinstance(sim.model, NoncentralCatadioptric)


@pytest.mark.slow
def test_fig13_room_with_the_mirror_estimated_still_holds():
    """The mirror parameter a freed too (started 5 % off): the noncentral fit still reaches the ML bound (one
    parameter more in d), square corners and a >= 5x smaller 3D error than the central model. (a itself is not
    determined, see bench/noncentral_room.py: it moves with the lens position along the rig-scale valley.)"""
    out = run(RoomConfig(n_points=400, seed=1, free_mirror=True))
    sim, central, noncentral = out["sim"], out["central"], out["noncentral"]
    n = len(sim.points)
    assert noncentral["bound_px"] == pytest.approx(0.5 * math.sqrt((4 * n - 3 * n - 14) / (4 * n)), rel=1e-12)
    assert abs(noncentral["rms_px"] / noncentral["bound_px"] - 1) <= 0.10
    assert np.all(np.abs(noncentral["corners_deg"] - 90) <= 1.0)
    assert central["rms_3d"] >= 5 * noncentral["rms_3d"]
    assert out["noncentral_rec"].params[11] != pytest.approx(RoomConfig.mirror_a * 1.05, rel=1e-6)   # it moved

"""The generic sparse Levenberg–Marquardt engine (core/optim/lm.py) on small problems with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from core.errors import InputError
from core.geometry.rotations import so3_exp
from core.jobs import Cancelled, RecordingReporter
from core.optim.lm import BlockJacobian, LMOptions, ParameterBlock, levenberg_marquardt, robust_rho


def _rosenbrock(values):
    x, y = values["xy"][0]
    r = np.array([10 * (y - x * x), 1 - x])
    J = np.array([[-20 * x, 10.0], [-1.0, 0.0]])
    return r, {"xy": sp.csr_matrix(J)}


@pytest.mark.parametrize("damping", ["marquardt", "levenberg"])
def test_rosenbrock_reaches_the_minimum(damping):
    res = levenberg_marquardt(_rosenbrock, [ParameterBlock("xy", [[-1.2, 1.0]])], LMOptions(damping=damping))
    assert np.allclose(res.values["xy"], [[1.0, 1.0]], atol=1e-8)
    assert res.final_cost < 1e-16 < res.initial_cost
    assert 0 < res.iterations < 100
    assert np.all(np.diff(res.cost_history) < 0)      # only decreasing steps are accepted


def _line_fit_problem(x, y):
    """Residuals y - (k x + c) per point with block Jacobians: one item per model (here 1)."""
    def fn(values):
        k, c = values["model"][0]
        r = y - (k * x + c)
        blocks = np.stack([-x, -np.ones_like(x)], axis=1)[:, None, :]
        return r, {"model": BlockJacobian(np.arange(x.size), np.zeros(x.size, int), blocks)}
    return fn


def test_block_jacobians_and_robust_losses():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 10, 60)
    y = 2.0 * x + 1.0 + rng.normal(scale=0.05, size=60)
    y[::10] += 30.0                                  # 10 % gross outliers
    start = [[0.0, 0.0]]
    plain = levenberg_marquardt(_line_fit_problem(x, y), [ParameterBlock("model", start)])
    for loss in ("huber", "cauchy"):
        robust = levenberg_marquardt(_line_fit_problem(x, y), [ParameterBlock("model", start)],
                                     LMOptions(loss=loss, loss_scale=0.2, max_iterations=200))
        # the robust fit is close to the truth; least squares is pulled away by the outliers
        assert np.allclose(robust.values["model"], [[2.0, 1.0]], atol=0.15)
    assert not np.allclose(plain.values["model"], [[2.0, 1.0]], atol=0.5)
    s = np.array([0.0, 1.0, 100.0])
    rho, drho = robust_rho(s, "huber", 1.0)
    assert np.allclose(rho, [0, 1, 19]) and np.allclose(drho, [1, 1, 0.1])


def _rotation_plus(values, delta):
    """Rotations (K, 9) updated by R <- exp([δ]x) R (a manifold block)."""
    return (so3_exp(delta) @ values.reshape(-1, 3, 3)).reshape(-1, 9)


def test_manifold_block_and_freezing():
    """Align rotations to targets: R_k X = Y_k, with a frozen item and a frozen coordinate."""
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3, 3)))
    targets = q * np.sign(np.linalg.det(q))[:, None, None]
    Y = np.einsum("kij,nj->kni", targets, X)

    def fn(values):
        R = values["rot"].reshape(-1, 3, 3)
        RX = np.einsum("kij,nj->kni", R, X)
        r = (RX - Y).ravel()
        # d(R X)/dδ for R <- exp([δ]x) R is -[R X]x
        S = np.zeros(RX.shape + (3,))
        S[..., 0, 1], S[..., 0, 2] = RX[..., 2], -RX[..., 1]
        S[..., 1, 0], S[..., 1, 2] = -RX[..., 2], RX[..., 0]
        S[..., 2, 0], S[..., 2, 1] = RX[..., 1], -RX[..., 0]
        rows = 3 * np.arange(3 * 10)
        return r, {"rot": BlockJacobian(rows, np.repeat(np.arange(3), 10), S.reshape(-1, 3, 3))}

    start = np.tile(np.eye(3).ravel(), (3, 1))
    frozen = np.array([False, True, False])
    res = levenberg_marquardt(fn, [ParameterBlock("rot", start, 3, _rotation_plus, frozen)])
    R = res.values["rot"].reshape(-1, 3, 3)
    assert np.allclose(R[0], targets[0], atol=1e-8) and np.allclose(R[2], targets[2], atol=1e-8)
    assert np.array_equal(R[1], np.eye(3))            # the frozen item did not move
    assert np.allclose(R[0] @ R[0].T, np.eye(3), atol=1e-12)


def test_progress_and_cancel():
    rep = RecordingReporter()
    levenberg_marquardt(_rosenbrock, [ParameterBlock("xy", [[-1.2, 1.0]])], reporter=rep)
    assert rep.updates and all(0 <= f <= 1 for f, _ in rep.updates)
    with pytest.raises(Cancelled):
        levenberg_marquardt(_rosenbrock, [ParameterBlock("xy", [[-1.2, 1.0]])],
                            reporter=RecordingReporter(cancel_after=2))


def test_options_validate_themselves():
    with pytest.raises(InputError):
        LMOptions(loss="l1")
    with pytest.raises(InputError):
        LMOptions(damping="trust")
    with pytest.raises(InputError):
        ParameterBlock("x", [[np.nan]])

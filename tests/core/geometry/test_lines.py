"""Plücker coordinates, line projection (eq. 7), the orthonormal representation and its Jacobian (eq. 18)."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry.lines import (LineGeometryError, finite_segments, klein_constraint, line_projection_matrix,
                                 orthonormal_from_plucker, orthonormal_jacobian, orthonormal_update,
                                 plucker_from_orthonormal, plucker_from_planes, plucker_from_points,
                                 point_line_distance, points_from_plucker, project_lines)


def _unit(L):
    return L / np.linalg.norm(L, axis=-1, keepdims=True)


def _same_line(L1, L2, tol=1e-9):
    """Equal up to a non-zero scale (either sign)."""
    c = np.abs(np.einsum("...i,...i->...", _unit(L1), _unit(L2)))
    return np.all(np.abs(c - 1) < tol)


def test_points_give_a_valid_line_independent_of_the_points_chosen():
    rng = np.random.default_rng(0)
    M, N = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    L = plucker_from_points(M, N)
    assert np.allclose(klein_constraint(L), 0, atol=1e-12)
    s, t = rng.uniform(-3, 3, size=(2, 50, 1))
    L2 = plucker_from_points(M + s * (N - M), M + (t + 0.5) * (N - M))
    assert _same_line(L, L2)
    # homogeneous points with any weights give the same line
    assert _same_line(L, plucker_from_points(np.hstack([2 * M, 2 * np.ones((50, 1))]),
                                             np.hstack([-3 * N, -3 * np.ones((50, 1))])))


def test_meet_of_two_planes_is_the_join_of_two_points_eq6():
    rng = np.random.default_rng(1)
    M, N = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    planes = []
    for _ in range(2):   # planes through M and N
        n = np.cross(N - M, rng.normal(size=(20, 3)))
        planes.append(np.hstack([n, -np.einsum("ij,ij->i", n, M)[:, None]]))
    assert _same_line(plucker_from_points(M, N), plucker_from_planes(*planes))


def test_line_projection_matrix_projects_like_two_points_eq7():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(10, 3, 4))
    M, N = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
    l = project_lines(P, plucker_from_points(M, N))
    m = np.einsum("vij,vj->vi", P, np.hstack([M, np.ones((10, 1))]))
    n = np.einsum("vij,vj->vi", P, np.hstack([N, np.ones((10, 1))]))
    assert _same_line(l, np.cross(m, n))
    # the projected endpoints lie on the projected line (distance in pixels)
    assert np.allclose(point_line_distance(m[:, :2] / m[:, 2:], l), 0, atol=1e-9)
    # also for a camera with a singular left block (centre at infinity): no inverse is needed
    P_aff = P.copy()
    P_aff[:, 2, :3] = 0
    l_aff = np.einsum("vij,vj->vi", line_projection_matrix(P_aff), plucker_from_points(M, N))
    m = np.einsum("vij,vj->vi", P_aff, np.hstack([M, np.ones((10, 1))]))
    n = np.einsum("vij,vj->vi", P_aff, np.hstack([N, np.ones((10, 1))]))
    assert _same_line(l_aff, np.cross(m, n))


def test_orthonormal_round_trip_and_special_lines():
    rng = np.random.default_rng(3)
    L = plucker_from_points(rng.normal(size=(100, 3)), rng.normal(size=(100, 3)))
    U, W = orthonormal_from_plucker(L)
    assert np.allclose(U.transpose(0, 2, 1) @ U, np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(U), 1)
    assert np.allclose(W.transpose(0, 2, 1) @ W, np.eye(2), atol=1e-12)
    assert _same_line(plucker_from_orthonormal(U, W), L)
    # a line through the origin (a = 0) and a line at infinity (b = 0)
    special = np.array([[0, 0, 0, 1.0, 2.0, 3.0], [1.0, -2.0, 0.5, 0, 0, 0]])
    U, W = orthonormal_from_plucker(special)
    assert _same_line(plucker_from_orthonormal(U, W), special)
    assert np.allclose(np.linalg.det(U), 1)
    with pytest.raises(LineGeometryError):
        orthonormal_from_plucker(np.zeros(6))


def test_update_stays_on_the_klein_quadric():
    rng = np.random.default_rng(4)
    U, W = orthonormal_from_plucker(plucker_from_points(rng.normal(size=(30, 3)), rng.normal(size=(30, 3))))
    U2, W2 = orthonormal_update(U, W, rng.normal(scale=0.7, size=(30, 4)))
    L2 = plucker_from_orthonormal(U2, W2)
    assert np.allclose(klein_constraint(L2), 0, atol=1e-12)
    assert np.allclose(np.linalg.norm(L2, axis=1), 1)


def test_orthonormal_jacobian_eq18_matches_central_differences():
    rng = np.random.default_rng(5)
    U, W = orthonormal_from_plucker(plucker_from_points(rng.normal(size=(25, 3)), rng.normal(size=(25, 3))))
    J = orthonormal_jacobian(U, W)
    h = 1e-6
    J_num = np.zeros_like(J)
    for k in range(4):
        p = np.zeros((25, 4))
        p[:, k] = h
        J_num[:, :, k] = (plucker_from_orthonormal(*orthonormal_update(U, W, p))
                          - plucker_from_orthonormal(*orthonormal_update(U, W, -p))) / (2 * h)
    assert np.max(np.abs(J - J_num)) < 1e-8
    # the four directions are independent (a minimal, locally non-singular parametrisation)
    assert np.all(np.linalg.svd(J, compute_uv=False)[:, -1] > 1e-3)


def test_points_from_plucker_lie_on_the_line():
    rng = np.random.default_rng(6)
    M, N = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
    X0, X1 = points_from_plucker(plucker_from_points(M, N))
    assert _same_line(plucker_from_points(X0, X1), plucker_from_points(M, N))
    # X0 is the closest point to the origin: orthogonal to the direction
    assert np.allclose(np.einsum("ij,ij->i", X0, X1 - X0), 0, atol=1e-12)


def test_finite_segments_recover_the_endpoints_without_noise():
    rng = np.random.default_rng(7)
    ends = rng.uniform(-1, 1, size=(8, 2, 3))
    P = np.stack([np.hstack([np.eye(3), [[0.0], [0.0], [6.0]]]),
                  np.hstack([np.eye(3), [[1.0], [0.5], [7.0]]]) * 800])
    Xh = np.concatenate([ends, np.ones((8, 2, 1))], axis=2)
    x = np.einsum("vij,mej->mvei", P, Xh)
    seg = (x[..., :2] / x[..., 2:]).reshape(8, 2, 4)
    got = finite_segments(P, plucker_from_points(ends[:, 0], ends[:, 1]), seg, np.ones((8, 2), bool))
    # the extent of both views' endpoints: both views see the same two endpoints
    assert np.allclose(np.sort(got.reshape(8, 2, 3), axis=1), np.sort(ends, axis=1), atol=1e-9)


def test_geometry_does_not_import_higher_layers():
    """core.geometry (lines, sphere lines, rotations, ...) sits below cameras, solvers, optim and pipeline: none
    of its modules imports them, also not lazily inside a function (sphere_lines used to import
    core.optim.bundle for the measured-ray Jacobian; that now lives in core.optim.sphere_line_ba)."""
    import ast
    from pathlib import Path

    import core.geometry
    higher = ("core.cameras", "core.solvers", "core.robust", "core.optim", "core.pipeline", "core.features",
              "core.io", "core.synthetic")
    offenders = []
    for path in Path(core.geometry.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.name}: {n}" for n in names if n.startswith(higher)]
    assert offenders == []

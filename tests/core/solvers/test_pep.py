"""The batched polynomial eigenvalue solver against scipy's generalised eigensolver on the plain
(unreduced) companion pencil, on random problems with the column structures of eqs. 14 and 20."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl

from core.solvers.errors import SolverError
from core.solvers.pep import (DEGENERATE, OK, PepOptions, column_structure, evaluate, left_multiply,
                              solve_pep, unreduced_companion_pencil)


def _pcd_like(rng, H):
    """Random 9x9 quartic PEPs with the zero pattern of eq. 14."""
    D = rng.normal(size=(H, 5, 9, 9))
    block, mid, e33 = [0, 1, 3, 4], [2, 5, 6, 7], [8]
    for i in range(5):
        if i != 2:
            D[:, i][..., block] = 0
        if i not in (1, 3):
            D[:, i][..., mid] = 0
        if i not in (0, 2, 4):
            D[:, i][..., e33] = 0
    return D


def _reference(coeffs, positive=False):
    """Real finite non-zero eigenvalues from scipy.linalg.eig on the (k n) x (k n) pencil."""
    A, B = unreduced_companion_pencil(coeffs)
    w = sl.eig(A, B, right=False)
    w = w[np.isfinite(w)]
    w = w[(np.abs(w.imag) <= 1e-7 * np.maximum(1, np.abs(w))) & (np.abs(w) > 1e-7) & (np.abs(w) < 1e7)].real
    return np.sort(w[w > 0] if positive else w)


def test_structure_of_eq14_reduces_to_12():
    st = column_structure(_pcd_like(np.random.default_rng(0), 2))
    assert st.lo.tolist() == [2, 2, 1, 2, 2, 1, 1, 1, 0]
    assert st.hi.tolist() == [2, 2, 3, 2, 2, 3, 3, 3, 4]
    assert st.size == 12


@pytest.mark.parametrize("positive", [False, True])
def test_quartic_matches_unreduced_pencil(positive):
    rng = np.random.default_rng(1)
    D = _pcd_like(rng, 20)
    sol = solve_pep(D, PepOptions(positive=positive, real_tol=1e-9))
    assert np.all(sol.status == OK)
    for h in range(20):
        vals, vecs = sol.of(h)
        np.testing.assert_allclose(np.sort(vals), _reference(D[h], positive), rtol=1e-7, atol=1e-9)
        res = np.einsum("krc,kc->kr", evaluate(np.repeat(D[h][None], len(vals), 0), vals), vecs)
        assert np.all(np.linalg.norm(res, axis=1) < 1e-8 * np.abs(D[h]).max() * np.maximum(1, np.abs(vals)) ** 4)
        np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0)


def test_reciprocal_form_when_leading_matrix_is_singular():
    rng = np.random.default_rng(2)
    D = rng.normal(size=(6, 3, 7, 7))
    D[:, 2][..., :3] = 0                # column-leading degrees differ
    D[:, 2, :, 6] = D[:, 2, :, 5]       # L singular (two equal columns): only 1/a works
    sol = solve_pep(D, PepOptions(real_tol=1e-9))
    assert np.all(sol.status == OK)
    for h in range(6):
        np.testing.assert_allclose(np.sort(sol.of(h)[0]), _reference(D[h]), rtol=1e-7, atol=1e-9)


def test_singular_pencil_is_degenerate_not_nan():
    rng = np.random.default_rng(3)
    D = _pcd_like(rng, 3)
    D[1, :, 4, :] = D[1, :, 3, :]       # duplicated equation: det P(a) = 0 for every a
    sol = solve_pep(D)
    assert sol.status.tolist() == [OK, DEGENERATE, OK]
    assert not np.any(sol.hypothesis == 1)
    assert np.all(np.isfinite(sol.values)) and np.all(np.isfinite(sol.vectors))


def test_left_multiply_keeps_an_exact_root():
    """An over-determined PEP built to have the root a = 0.7 keeps it after W^T D_i."""
    rng = np.random.default_rng(4)
    n, N = 5, 12
    f = rng.normal(size=n)
    D = rng.normal(size=(3, N, n))
    P = D[0] + 0.7 * D[1] + 0.49 * D[2]
    D[0] -= np.outer(P @ f, f) / (f @ f)          # now P(0.7) f = 0 exactly
    sq = left_multiply(D[None], rng.normal(size=(1, N, n)))
    vals, vecs = solve_pep(sq, PepOptions(real_tol=1e-9)).of(0)
    k = np.argmin(np.abs(vals - 0.7))
    assert abs(vals[k] - 0.7) < 1e-9
    assert min(np.linalg.norm(vecs[k] - f / np.linalg.norm(f)), np.linalg.norm(vecs[k] + f / np.linalg.norm(f))) < 1e-8


def test_bad_input_is_a_clear_error():
    with pytest.raises(SolverError, match="square"):
        solve_pep(np.zeros((1, 3, 4, 5)))
    with pytest.raises(SolverError, match="finite"):
        solve_pep(np.full((1, 3, 4, 4), np.nan))
    with pytest.raises(SolverError, match="no equation"):
        solve_pep(np.zeros((1, 3, 4, 4)))
    with pytest.raises(SolverError, match="real_tol"):
        PepOptions(real_tol=-1.0)

"""The batched PEP solver when some hypotheses of a batch are exactly singular at the leading end (the
batched ``solve`` refuses such a batch as a whole): the others are still solved, a singular one through
the reciprocal form 1/a, and the condition estimate separates well- from ill-conditioned problems."""

import numpy as np
import scipy.linalg as sl

from core.solvers.pep import DEGENERATE, OK, PepOptions, evaluate, solve_pep, unreduced_companion_pencil


def _reference(coeffs):
    A, B = unreduced_companion_pencil(coeffs)
    w = sl.eig(A, B, right=False)
    w = w[np.isfinite(w)]
    w = w[(np.abs(w.imag) <= 1e-7 * np.maximum(1, np.abs(w))) & (np.abs(w) < 1e7)].real
    return np.sort(w)


def test_exactly_singular_leading_matrix_in_a_batch():
    rng = np.random.default_rng(31)
    D = rng.normal(size=(8, 3, 6, 6))
    D[:, 2][..., :2] = 0                 # columns 0, 1 of degree 1, the others of degree 2
    D[2, 1, 0, :2] = 0.0                 # hypothesis 2: row 0 of the leading matrix exactly zero
    D[2, 2, 0, 2:] = 0.0
    D[5, :, 4, :] = D[5, :, 3, :]        # hypothesis 5: a duplicated equation, det P(a) = 0 for all a
    sol = solve_pep(D, PepOptions(real_tol=1e-9))
    assert sol.status[5] == DEGENERATE and not np.any(sol.hypothesis == 5)
    assert all(sol.status[h] == OK for h in range(8) if h != 5)
    for h in range(8):
        if h == 5:
            continue
        vals, vecs = sol.of(h)
        np.testing.assert_allclose(np.sort(vals), _reference(D[h]), rtol=1e-7, atol=1e-9)
        res = np.einsum("krc,kc->kr", evaluate(np.repeat(D[h][None], len(vals), 0), vals), vecs)
        assert np.all(np.linalg.norm(res, axis=1) < 1e-8 * np.maximum(1, np.abs(vals)) ** 2)
    assert np.all(np.isfinite(sol.values)) and np.all(np.isfinite(sol.vectors))


def test_condition_estimate_tracks_the_true_condition_number():
    rng = np.random.default_rng(32)
    D = rng.normal(size=(40, 3, 9, 9))
    D[:, 2][..., :8] = 0                                  # leading matrix: columns of D1 and one of D2
    scale = 10.0 ** -rng.uniform(0, 10, 40)               # make column 0 nearly dependent on column 1
    D[:, 1, :, 0] = D[:, 1, :, 1] + scale[:, None] * rng.normal(size=(40, 9))
    sol = solve_pep(D)
    L = np.concatenate([D[:, 1, :, :8], D[:, 2, :, 8:]], axis=2)
    true_rc = 1.0 / np.linalg.cond(L / np.linalg.norm(L, axis=1, keepdims=True))
    lead = true_rc >= 1e-6            # estimate >= true / 3 > 1e-7: the leading form is used
    assert 10 <= lead.sum() <= 30
    # never below a third of the 2-norm reciprocal condition (sqrt(9) bounds the norm of unit
    # columns); above it only by the random probes' small overlap with the worst direction
    assert np.all(sol.rcond[lead] >= true_rc[lead] / 3)
    assert np.all(sol.rcond[lead] <= 100 * true_rc[lead])
    assert np.all(sol.status[lead] == OK)

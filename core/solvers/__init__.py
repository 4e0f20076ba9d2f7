"""Minimal and least-squares solvers, one problem per module (the solvers are pure functions: sample in, candidate models out).

* :mod:`core.solvers.pep` -- batched polynomial eigenvalue problems (the shared machinery);
* :mod:`core.solvers.paracatadioptric_9pt` -- Mičušík–Pajdla eqs. 12–14 (quartic PEP, 9 points);
* :mod:`core.solvers.radial_qep` -- eqs. 19–21 (linearised 9-point / 15-point QEP, any radial model);
* :mod:`core.solvers.candidates` -- candidate scoring by eq. (11) and the geometric polish.

Their RANSAC adapters live with the other estimators in :mod:`core.robust.estimators`.

Import from the modules; this package file imports nothing, so that importing one solver does
not pull in the others.
"""

"""Benchmark: hypotheses per second of the polynomial eigenvalue solvers (core.solvers.pep) against a
plain ``scipy.linalg.eig`` on the unreduced (k n) x (k n) companion pencil, measured in the same run.

    .venv/bin/python bench/solvers.py [--hypotheses H] [--repeat R]

Problems: the 9-point fish-eye QEP (eq. 20 with one parameter, 18 x 18 pencil -> 6 x 6), the 15-point
QEP (eqs. 20–21, 30 x 30 -> 7 x 7) and the para-catadioptric quartic PEP (eq. 14, 36 x 36 -> 6 x 6
in mu = a²),
all built from synthetic minimal samples. The eigen-solve stage is timed alone (same coefficients,
same real-eigenvalue filter), then the whole solvers (linearisation, re-linearisation, scoring).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.cameras.base import Camera                                            # noqa: E402
from core.cameras.registry import make_model                                    # noqa: E402
from core.geometry import so3_exp                                               # noqa: E402
from core.solvers import radial_qep                                             # noqa: E402
from core.robust.estimators import RANSAC_OPTIONS                                 # noqa: E402
from core.solvers.paracatadioptric_9pt import (STRUCTURE_MU, design_rows,       # noqa: E402
                                               even_form, solve_paracatadioptric_9pt_batch)
from core.solvers.pep import PepOptions, solve_pep, unreduced_companion_pencil  # noqa: E402
from core.viewfield.precalibration import ViewField                             # noqa: E402

R_MAX = 600.0


def samples(camera: Camera, n: int, H: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """H minimal samples (H, n, 2) of precalibrated correspondences seen by both cameras."""
    u1 = np.zeros((H, n, 2))
    u2 = np.zeros((H, n, 2))
    for h in range(H):
        R = so3_exp(rng.normal(size=3) * 0.4)
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        got1, got2 = [], []
        while sum(len(g) for g in got1) < n:
            d = rng.normal(size=(4 * n, 3))
            X = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2, 10, (4 * n, 1))
            p1, v1 = camera.rays_to_pixels(X)
            p2, v2 = camera.rays_to_pixels(X @ R.T + t)
            got1.append(p1[v1 & v2])
            got2.append(p2[v1 & v2])
        u1[h] = camera.view_field.to_precalibrated(np.concatenate(got1)[:n])
        u2[h] = camera.view_field.to_precalibrated(np.concatenate(got2)[:n])
    return u1, u2


def baseline(coeffs: np.ndarray, positive: bool) -> int:
    """scipy.linalg.eig on each unreduced companion pencil; returns the number of real roots kept."""
    kept = 0
    for D in coeffs:
        A, B = unreduced_companion_pencil(D)
        w = sl.eig(A, B, right=True)[0]
        ok = np.isfinite(w) & (np.abs(w.imag) <= 1e-6 * np.maximum(1, np.abs(w)))
        if positive:
            ok &= w.real > 0
        kept += int(ok.sum())
    return kept


def best_time(fn, repeat: int) -> float:
    """Smallest CPU time (process_time, s) of ``repeat`` runs: robust to other jobs on the machine."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def compare(ours, base, repeat: int) -> tuple[float, float]:
    """Best CPU times of two functions, measured interleaved."""
    t_ours, t_base = [], []
    for _ in range(repeat):
        t_ours.append(best_time(ours, 1))
        t_base.append(best_time(base, 1))
    return min(t_ours), min(t_base)


def eigen_stage(H: int = 400, repeat: int = 7, seed: int = 0) -> list[tuple[str, float, float]]:
    """(problem, ours hyp/s, scipy eig hyp/s) of the eigen-solve stage on H synthetic minimal samples
    per problem: the same coefficients and the same real-eigenvalue filter on both sides, best CPU
    times of ``repeat`` interleaved runs."""
    rng = np.random.default_rng(seed)
    cam_lin, cam_rat, cam_pcd, prob9, prob15 = cameras()
    rows = []
    for label, prob, cam, n in (("9-point QEP (18x18 -> 6x6)", prob9, cam_lin, 9),
                                ("15-point QEP (30x30 -> 7x7)", prob15, cam_rat, 15)):
        u1, u2 = samples(cam, n, H, rng)
        lin = radial_qep._linearise(prob, u1, u2, np.broadcast_to(prob.params0, (H, prob.params0.size)))
        D = radial_qep._coefficients(lin, n)
        opts = PepOptions(real_tol=1e-6)
        ours, base = compare(lambda: solve_pep(D, opts, radial_qep._STRUCTURE[n]),
                             lambda: baseline(D, False), repeat)
        rows.append((label, H / ours, H / base))
    u1, u2 = samples(cam_pcd, 9, H, rng)
    D = design_rows(u1 / R_MAX, u2 / R_MAX)
    opts = PepOptions(positive=True)
    ours, base = compare(lambda: solve_pep(even_form(D), opts, STRUCTURE_MU),
                         lambda: baseline(D, True), repeat)
    rows.append(("para-catadioptric PEP (36x36 -> 6x6)", H / ours, H / base))
    return rows


def print_eigen_stage(rows, H: int, repeat: int) -> None:
    print(f"eigen-solve stage, {H} hypotheses, best CPU time of {repeat} interleaved runs "
          f"(goal: >= 10x for 9-point, >= 5x for 15-point)")
    print(f"{'problem':42s} {'ours hyp/s':>12s} {'scipy eig hyp/s':>16s} {'ratio':>8s}")
    for label, a, b in rows:
        print(f"{label:42s} {a:12.0f} {b:16.0f} {a / b:8.1f}x", flush=True)


def cameras():
    """The synthetic lenses (r_max 600 px, 200 deg) and the 9- and 15-point problems."""
    vf = ViewField.circle(800.0, 600.0, R_MAX)
    th = math.radians(100.0)
    cam_lin = Camera(make_model("fisheye_linear"), np.array([th / R_MAX * 1.03]), vf)
    cam_rat = Camera(make_model("fisheye_rational"), np.array([th / R_MAX * 0.98, 0.05 / R_MAX ** 2]), vf)
    cam_pcd = Camera(make_model("paracatadioptric"), np.array([R_MAX / math.tan(0.5 * 1.02 * th)]), vf)
    prob9 = radial_qep.RadialProblem.for_model(cam_lin.model, R_MAX, th)
    prob15 = radial_qep.RadialProblem.for_model(cam_rat.model, R_MAX, th)
    return cam_lin, cam_rat, cam_pcd, prob9, prob15


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hypotheses", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    H = args.hypotheses
    print_eigen_stage(eigen_stage(H, args.repeat), H, args.repeat)
    rng = np.random.default_rng(1)
    cam_lin, cam_rat, cam_pcd, prob9, prob15 = cameras()

    # ---- whole solvers (for information) ----
    Hs = max(20, H // 8)
    print(f"\nwhole solvers, {Hs} samples (linearise, re-linearise, score; one batched call)")
    d9, d15, dp = samples(cam_lin, 9, Hs, rng), samples(cam_rat, 15, Hs, rng), samples(cam_pcd, 9, Hs, rng)
    fast = RANSAC_OPTIONS
    for label, fn in (
            ("fisheye_linear 9-point", lambda: radial_qep.solve_radial_qep_batch(prob9, *d9)),
            ("fisheye_linear 9-point, RANSAC_OPTIONS", lambda: radial_qep.solve_radial_qep_batch(prob9, *d9, fast)),
            ("fisheye_rational 15-point", lambda: radial_qep.solve_radial_qep_batch(prob15, *d15)),
            ("fisheye_rational 15-point, RANSAC_OPTIONS",
             lambda: radial_qep.solve_radial_qep_batch(prob15, *d15, fast)),
            ("paracatadioptric 9-point", lambda: solve_paracatadioptric_9pt_batch(*dp, R_MAX))):
        t = best_time(fn, 1)
        print(f"{label:42s} {Hs / t:12.0f} samples/s")


if __name__ == "__main__":
    main()

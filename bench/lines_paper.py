"""Reproduce Bartoli & Sturm Figs. 1 and 2 (simulated set-up of §6.1) and the real-data table on VGG.

Set-up (core/synthetic/lines.py): lines in a ball of radius 1 m, cameras about 10 m away looking at it,
focal length 1000 px, Gaussian noise sigma on the endpoints. The "initial camera estimate" the paper gets
from trifocal tensors is simulated by perturbing every camera by sigma_cam = sigma px of reprojection
(core.synthetic.lines.perturb_cameras); LIN, QLIN1, QLIN2 and NLIN use these cameras fixed, MLE (projective
cameras, from QLIN2) refines them. The estimation error is the RMS reprojection error over all
(line, view, endpoint) and over all trials; the theoretical lower bound is sigma sqrt((N - d) / N) with
d = 4 M + 11 V - 15 for the MLE.

Fig. 2(b)'s range: the paper's text (our copy has no figure axes) says only that the cameras are "roughly 10
meters away" and that Fig. 2(b) varies the scene-to-camera distance; 5-30 m is our choice, so every point
other than 10 m is our own sweep, and 25-30 m (the 1 m ball spans 67-80 px) is reported as an extension.
There the MLE at 1 px falls 3-4 % below the bound. The bound is first order (HZ ch. 5): its d is exact (the
reprojection Jacobian has rank 4 M + 11 V - 15 at every distance, tests/core/optim/test_line_ba.py), but its
error grows like sigma^2 times the curvature of the problem, which grows with distance (near-affine
cameras). The bench shows it: Fig. 2(b) is re-run on the same scenes and the same noise scaled to
``--check-noise`` (0.1 px), where the MLE meets the bound at every distance. Fig. 2(b) also runs QLIN2 to
full convergence (200 iterations, tol 1e-9, no early stop): its excess over NLIN at long range is its fixed
point's bias, not the stopping rule.

Plots are drawn with OpenCV (no plotting dependency) into docs/lines/lines_fig1a.png ... lines_fig2b.png
(linked from docs/lines.md); the raw numbers go to bench/out/lines_paper.json (git-ignored).
The printed checks are the issue's targets; the VGG tables are printed as Markdown (copied to docs/lines.md):
the methods with the given cameras, and the cameras from lines alone (§6.2, core.pipeline.lines.from_scratch)
with the plain triplet chain and with the multi-start of the initial triplet (``--scratch-restarts``).

    .venv/bin/python bench/lines_paper.py [--trials 20] [--min-dof 6000] [--check-noise 0.1] [--plots docs/lines]
                                          [--out bench/out]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.io.vgg import read_vgg_lines  # noqa: E402
from core.optim.line_ba import LineBAOptions, bundle_adjust_lines, camera_parameter_count, refine_lines  # noqa: E402
from core.pipeline.lines.from_scratch import LinesFromScratchOptions, lines_from_scratch  # noqa: E402
from core.solvers.line_triangulation import TriangulationOptions, squared_distances, triangulate_lines  # noqa: E402
from core.synthetic.lines import LineSceneOptions, perturb_cameras, simulate_line_scene  # noqa: E402

METHODS = ("lin", "qlin1", "qlin2", "nlin", "mle")
QLIN2_CONVERGED = TriangulationOptions(max_iterations=200, error_tol=1e-9, stop_on_halving=False)
COLOURS = {"lin": (40, 40, 220), "qlin1": (0, 160, 255), "qlin2": (40, 160, 40), "nlin": (200, 120, 0),
           "mle": (160, 40, 160), "bound": (0, 0, 0)}


def run_trial(options: LineSceneOptions, mle_only: bool = False, converged_qlin2: bool = False) -> dict:
    """Sum of squared residuals per method, N, d and QLIN2's iterations for one seeded scene (``mle_only``:
    only the MLE, from QLIN2; ``converged_qlin2``: also QLIN2 run to full convergence, key "qlin2_conv")."""
    scene = simulate_line_scene(options)
    P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), options.noise_px, seed=options.seed + 1000)
    out = {"N": int(2 * scene.visible.sum()),
           "d": 4 * options.n_lines + camera_parameter_count("projective", options.n_views)}
    if mle_only:
        q = triangulate_lines(P0, scene.segments, scene.visible, "qlin2")
        b = bundle_adjust_lines(P0, scene.segments, scene.visible, q.lines, LineBAOptions("projective"))
        out["mle"] = float(squared_distances(b.P, b.lines, scene.segments, scene.visible).sum())
        return out
    if converged_qlin2:
        c = triangulate_lines(P0, scene.segments, scene.visible, "qlin2", QLIN2_CONVERGED)
        out["qlin2_conv"] = float(squared_distances(P0, c.lines, scene.segments, scene.visible).sum())
    for m in ("lin", "qlin1", "qlin2"):
        r = triangulate_lines(P0, scene.segments, scene.visible, m)
        out[m] = float(squared_distances(P0, r.lines, scene.segments, scene.visible).sum())
        if m == "qlin2":
            q = r
    n = refine_lines(P0, scene.segments, scene.visible, q.lines)
    out["nlin"] = float(squared_distances(P0, n.lines, scene.segments, scene.visible).sum())
    b = bundle_adjust_lines(P0, scene.segments, scene.visible, q.lines, LineBAOptions("projective"))
    out["mle"] = float(squared_distances(b.P, b.lines, scene.segments, scene.visible).sum())
    out["qlin2_iterations"] = q.iterations
    return out


def _ratio_and_error(sse: list[float], sigma: float, N: int, d: int) -> tuple[float, float]:
    """MLE RMS / bound - 1 over the pooled trials and its Monte-Carlo standard error (from the spread of the
    per-trial sums of squares; about 1 / sqrt(2 (N - d)) when they follow sigma^2 chi^2)."""
    sse = np.asarray(sse)
    k = sse.sum() / (sigma ** 2 * (N - d))
    se = sse.std(ddof=1) * np.sqrt(len(sse)) / (sigma ** 2 * (N - d))
    return float(np.sqrt(k) - 1), float(se / (2 * np.sqrt(k)))


def experiment(name: str, values, make, trials: int, min_dof: int, check_noise: float | None = None) -> dict:
    """RMS per method and the bound for each x value, over at least ``trials`` seeds and enough seeds for
    ``min_dof`` residual degrees of freedom N - d in total (the relative standard deviation of the MLE's RMS
    about the bound is 1 / sqrt(2 (N - d)): 0.9 % for 6000). With ``check_noise``, the same scenes are also
    run with the noise (and camera perturbation) scaled to that level (same seeds: the same noise draws),
    MLE only, and QLIN2 is also run to full convergence."""
    rows = {m: [] for m in (*METHODS, "bound")}
    iterations, used, mle_error, check, qlin2_conv = [], [], [], [], []
    for x in values:
        acc = {m: 0.0 for m in METHODS}
        acc_conv = 0.0
        mle_sse, check_sse = [], []
        N = d = 0
        opts0 = make(x, 0)
        dof = 2 * opts0.n_lines * opts0.n_views - 4 * opts0.n_lines - camera_parameter_count("projective",
                                                                                            opts0.n_views)
        n_trials = max(trials, int(np.ceil(min_dof / max(dof, 1))))
        used.append(n_trials)
        for t in range(n_trials):
            opts = make(x, t)
            res = run_trial(opts, converged_qlin2=check_noise is not None)
            for m in METHODS:
                acc[m] += res[m]
            mle_sse.append(res["mle"])
            N += res["N"]
            d += res["d"]
            iterations.append(res["qlin2_iterations"])
            if check_noise is not None:
                acc_conv += res["qlin2_conv"]
                check_sse.append(run_trial(replace(opts, noise_px=check_noise), mle_only=True)["mle"])
        for m in METHODS:
            rows[m].append(np.sqrt(acc[m] / N))
        sigma = make(x, 0).noise_px
        rows["bound"].append(sigma * np.sqrt((N - d) / N))
        mle_error.append(_ratio_and_error(mle_sse, sigma, N, d)[1])
        line = f"  {name} x={x} ({n_trials} trials): " + "  ".join(f"{m} {rows[m][-1]:.4f}"
                                                                     for m in (*METHODS, "bound"))
        if check_noise is not None:
            c, ce = _ratio_and_error(check_sse, check_noise, N, d)
            # same scenes and noise draws: the difference of the two ratios has a much smaller error than each
            diff = np.asarray(mle_sse) / sigma ** 2 - np.asarray(check_sse) / check_noise ** 2
            de = float(diff.std(ddof=1) * np.sqrt(len(diff)) / (N - d) / 2)
            check.append((c, ce, rows["mle"][-1] / rows["bound"][-1] - 1 - c, de))
            qlin2_conv.append(float(np.sqrt(acc_conv / N)))
            line += (f"  | MLE/bound-1 at {check_noise:g} px {c:+.2%} +- {ce:.2%}; difference (same noise draws) "
                     f"{check[-1][2]:+.2%} +- {de:.2%}")
        print(line, flush=True)
    out = {"x": list(values), "rows": rows, "iterations": np.concatenate(iterations), "trials": used,
           "mle_error": mle_error}
    if check_noise is not None:
        out.update(check_noise=check_noise, check=check, qlin2_conv=qlin2_conv)
    return out


def draw_plot(path: Path, title: str, xlabel: str, data: dict) -> None:
    """A line chart with axes, ticks, legend; the bound dashed."""
    W, H, left, right, top, bottom = 900, 620, 90, 170, 50, 70
    img = np.full((H, W, 3), 255, np.uint8)
    xs = np.asarray(data["x"], float)
    ys = np.array([data["rows"][m] for m in (*METHODS, "bound")])
    # LIN and QLIN1 have heavy tails (a few lines far off): clip the axis at 3x QLIN2, mark clipped points
    y_max = min(float(np.nanmax(ys)) * 1.05, 3.0 * float(np.max(data["rows"]["qlin2"]))) or 1.0
    x_min, x_max = xs.min(), xs.max()

    def to_px(x, y):
        u = left + (x - x_min) / (x_max - x_min) * (W - left - right)
        v = H - bottom - min(y, y_max) / y_max * (H - top - bottom)
        return int(round(u)), int(round(v))

    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.rectangle(img, (left, top), (W - right, H - bottom), (0, 0, 0), 1)
    for k in range(6):
        y = y_max * k / 5
        _, v = to_px(x_min, y)
        cv2.line(img, (left - 5, v), (W - right, v), (225, 225, 225), 1)
        cv2.putText(img, f"{y:.2f}", (10, v + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for x in xs:
        u, _ = to_px(x, 0)
        cv2.line(img, (u, H - bottom), (u, H - bottom + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{x:g}", (u - 12, H - bottom + 22), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 30), font, 0.65, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, ((W - right + left) // 2 - 60, H - 20), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "estimation error (px)", (W - right + 10, H - bottom - 10), font, 0.42, (0, 0, 0), 1,
                cv2.LINE_AA)
    for i, m in enumerate((*METHODS, "bound")):
        pts = [to_px(x, y) for x, y in zip(xs, data["rows"][m])]
        colour = COLOURS[m]
        if m == "bound":
            for a, b in zip(pts[:-1], pts[1:]):     # dashed
                for s in np.linspace(0, 1, 12)[::2]:
                    p = (int(a[0] + s * (b[0] - a[0])), int(a[1] + s * (b[1] - a[1])))
                    e = min(s + 1 / 11, 1)
                    q = (int(a[0] + e * (b[0] - a[0])), int(a[1] + e * (b[1] - a[1])))
                    cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        else:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
            for p, y in zip(pts, data["rows"][m]):
                if y > y_max:   # off the scale: a triangle at the top edge with the value
                    tri = np.array([[p[0], p[1] - 2], [p[0] - 6, p[1] + 9], [p[0] + 6, p[1] + 9]], np.int32)
                    cv2.fillPoly(img, [tri], colour, cv2.LINE_AA)
                    cv2.putText(img, f"{y:.1f}", (p[0] - 14, p[1] + 24 + 14 * (m == "qlin1")), font, 0.38,
                                colour, 1, cv2.LINE_AA)
                else:
                    cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
        ly = top + 20 + 26 * i
        cv2.line(img, (W - right + 15, ly), (W - right + 50, ly), colour, 2, cv2.LINE_AA)
        label = {"bound": "lower bound", "mle": "MLE"}.get(m, m.upper())
        cv2.putText(img, label, (W - right + 58, ly + 5), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")


def vgg_table(shared: Path) -> str:
    rows = ["| set | views | lines | LIN | QLIN1 | QLIN2 | NLIN | MLE (metric) | MLE (projective) | QLIN2/NLIN - 1 |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("model_house", "corridor", "merton1"):
        data = read_vgg_lines(shared / name)
        res = {}
        for m in ("lin", "qlin1", "qlin2"):
            r = triangulate_lines(data.P, data.segments, data.visible, m)
            res[m] = r
        res["nlin"] = refine_lines(data.P, data.segments, data.visible, res["qlin2"].lines)
        res["mle_m"] = bundle_adjust_lines(data.P, data.segments, data.visible, res["qlin2"].lines,
                                           LineBAOptions("metric"))
        res["mle_p"] = bundle_adjust_lines(data.P, data.segments, data.visible, res["qlin2"].lines,
                                           LineBAOptions("projective"))
        n = 2 * data.visible.sum()

        def rms(key):
            r = res[key]
            P = getattr(r, "P", data.P) if key.startswith("mle") else data.P
            return float(np.sqrt(squared_distances(P, r.lines, data.segments, data.visible).sum() / n))
        vals = {k: rms(k) for k in ("lin", "qlin1", "qlin2", "nlin", "mle_m", "mle_p")}
        rows.append(f"| {name} | {data.P.shape[0]} | {data.visible.shape[0]} | " +
                    " | ".join(f"{vals[k]:.4f}" for k in ("lin", "qlin1", "qlin2", "nlin", "mle_m", "mle_p")) +
                    f" | {vals['qlin2'] / vals['nlin'] - 1:+.2%} |")
        ok_q = abs(vals["qlin2"] / vals["nlin"] - 1) <= 0.02
        ok_m = vals["mle_m"] < vals["qlin2"]
        print(f"  VGG {name}: QLIN2 within 2% of NLIN: {ok_q}; MLE below QLIN2: {ok_m}")
    return "\n".join(rows)


def scratch_table(shared: Path, restarts: int) -> str:
    """Cameras from the lines alone (trifocal chain, QLIN2, projective MLE) with the plain chain and with the
    multi-start of the initial triplet, against the projective MLE from the given cameras."""
    rows = ["| set | views | lines | QLIN2 after registration | MLE from lines | initial triplet (all lines / "
            f"best of {restarts + 1} starts) | MLE from lines, multi-start | MLE from given cameras |",
            "|---|---|---|---|---|---|---|---|"]
    for name in ("model_house", "corridor", "merton1"):
        data = read_vgg_lines(shared / name)
        plain = lines_from_scratch(data.segments, data.visible)
        multi = lines_from_scratch(data.segments, data.visible, LinesFromScratchOptions(restarts=restarts))
        q = triangulate_lines(data.P, data.segments, data.visible, "qlin2")
        given = bundle_adjust_lines(data.P, data.segments, data.visible, q.lines, LineBAOptions("projective"))
        tri = ("n/a (fewer shared lines than a subset)" if multi.rms_initial_triplet_px is None else
               f"{multi.rms_initial_all_lines_px:.4f} / {multi.rms_initial_triplet_px:.4f}")
        rows.append(f"| {name} | {data.P.shape[0]} | {data.visible.shape[0]} | {plain.rms_qlin2_px:.4f} | "
                    f"{plain.rms_px:.4f} | {tri} | {multi.rms_px:.4f} | {given.rms_px:.4f} |")
        print(f"  {name}: from lines / given - 1 = {plain.rms_px / given.rms_px - 1:+.2%} (plain), "
              f"{multi.rms_px / given.rms_px - 1:+.2%} (multi-start)", flush=True)
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="minimum number of seeded scenes per point")
    ap.add_argument("--min-dof", type=int, default=6000, help="minimum total N - d per point")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out", help="raw results (lines_paper.json)")
    ap.add_argument("--plots", type=Path, default=REPO / "docs" / "lines", help="where the PNG plots go")
    ap.add_argument("--check-noise", type=float, default=0.1,
                    help="Fig. 2(b) re-run on the same scenes at this noise (px), MLE only: the first-order check")
    ap.add_argument("--scratch-restarts", type=int, default=20,
                    help="initial-triplet starts of the multi-start row of the cameras-from-lines table")
    ap.add_argument("--figures", nargs="+", choices=("fig1a", "fig1b", "fig2a", "fig2b"),
                    help="run only these figures (the others are read from the saved lines_paper.json)")
    ap.add_argument("--plot-only", action="store_true", help="redraw the plots from the saved lines_paper.json")
    ap.add_argument("--skip-vgg", action="store_true", help="simulated part only (no VGG tables)")
    args = ap.parse_args()
    if not (args.check_noise > 0 and np.isfinite(args.check_noise)):
        ap.error("--check-noise must be a positive number")
    if args.scratch_restarts < 0:
        ap.error("--scratch-restarts must be >= 0")
    args.out.mkdir(parents=True, exist_ok=True)
    args.plots.mkdir(parents=True, exist_ok=True)
    T = args.trials
    start = time.perf_counter()
    figs = {
        "fig1a": ("Fig. 1(a): 20 lines, 3 views", "noise (px)", np.arange(0.25, 2.01, 0.25),
                  lambda x, t: LineSceneOptions(n_lines=20, n_views=3, noise_px=float(x), seed=t)),
        "fig1b": ("Fig. 1(b): 1 px, 3 views", "number of lines", range(15, 61, 5),
                  lambda x, t: LineSceneOptions(n_lines=int(x), n_views=3, noise_px=1.0, seed=t)),
        "fig2a": ("Fig. 2(a): 20 lines, 1 px", "number of views", range(3, 13),
                  lambda x, t: LineSceneOptions(n_lines=20, n_views=int(x), noise_px=1.0, seed=t)),
        "fig2b": ("Fig. 2(b): 20 lines, 3 views, 1 px", "scene to camera distance (m)", range(5, 31, 5),
                  lambda x, t: LineSceneOptions(n_lines=20, n_views=3, noise_px=1.0, distance=float(x), seed=t)),
    }
    saved = args.out / "lines_paper.json"
    results = {}
    if args.plot_only or args.figures:
        results = json.loads(saved.read_text()) if saved.exists() else {}
        for r in results.values():
            r["iterations"] = np.asarray(r["iterations"])
    if not args.plot_only:
        for key, (title, xlabel, values, make) in figs.items():
            if args.figures and key not in args.figures:
                continue
            print(f"{key}: {title}", flush=True)
            results[key] = experiment(key, values, make, T, args.min_dof,
                                      args.check_noise if key == "fig2b" else None)
        saved.write_text(json.dumps({k: {**r, "x": [float(x) for x in r["x"]],
                                         "rows": {m: [float(v) for v in vals] for m, vals in r["rows"].items()},
                                         "iterations": r["iterations"].tolist()} for k, r in results.items()}))
    for key, (title, xlabel, _, _) in figs.items():
        if key in results:
            draw_plot(args.plots / f"lines_{key}.png", title, xlabel, results[key])
    if set(results) != set(figs):
        print(f"only {sorted(results)} available: run all figures for the checks")
        return 0

    print("\nchecks (issue targets):")
    points = [(key, x, m / b - 1, e) for key, r in results.items()
              for x, m, b, e in zip(r["x"], r["rows"]["mle"], r["rows"]["bound"], r.get("mle_error", [0.0] * 99))]
    worst = max(points, key=lambda p: abs(p[2]))
    print(f"  MLE within 3% of the bound at every point: {abs(worst[2]) <= 0.03} (worst {worst[2]:+.2%} at "
          f"{worst[0]} x={worst[1]:g})")
    paper = [p for p in points if p[0] != "fig2b" or p[1] == 10]
    worst_paper = max(paper, key=lambda p: abs(p[2]))
    print(f"  ... at the paper's stated set-up (10 m: Figs. 1(a), 1(b), 2(a), 2(b) at 10 m): "
          f"{abs(worst_paper[2]) <= 0.03} (worst {worst_paper[2]:+.2%} at {worst_paper[0]} x={worst_paper[1]:g})")
    for key, x, rel, e in points:
        if abs(rel) > 0.03:
            print(f"    beyond 3%: {key} x={x:g}: {rel:+.2%} +- {e:.2%} (Monte-Carlo standard error; "
                  f"{abs(rel) / e:.1f} se from 0)" if e > 0 else f"    beyond 3%: {key} x={x:g}: {rel:+.2%}")
    q_n = max(abs(q / n - 1) for r in results.values() for q, n in zip(r["rows"]["qlin2"], r["rows"]["nlin"]))
    print(f"  QLIN2 within 1% of NLIN at every point: {q_n <= 0.01} (worst {q_n:.2%})")
    q_p = max(abs(q / n - 1) for key, r in results.items() for x, q, n in zip(r["x"], r["rows"]["qlin2"],
                                                                             r["rows"]["nlin"])
              if key != "fig2b" or x == 10)
    print(f"  ... at the paper's stated set-up (10 m): {q_p <= 0.01} (worst {q_p:.2%})")
    r2 = results["fig2b"]
    print("  Fig. 2(b), distance sweep (only 10 m is the paper's stated set-up, the rest our sweep; 25-30 m an "
          "extension):")
    for i, (x, m, b, q, n) in enumerate(zip(r2["x"], r2["rows"]["mle"], r2["rows"]["bound"], r2["rows"]["qlin2"],
                                            r2["rows"]["nlin"])):
        line = f"    {x:g} m: MLE / bound - 1 = {m / b - 1:+.2%} +- {r2['mle_error'][i]:.2%}"
        if "check" in r2:
            c, ce, dc, de = r2["check"][i]
            line += (f" (at {r2['check_noise']:g} px: {c:+.2%} +- {ce:.2%}; 1 px minus {r2['check_noise']:g} px on "
                     f"the same noise draws: {dc:+.2%} +- {de:.2%}); QLIN2 / NLIN - 1 = {q / n - 1:+.2%} "
                     f"(QLIN2 to full convergence: {r2['qlin2_conv'][i] / n - 1:+.2%})")
        else:
            line += f"; QLIN2 / NLIN - 1 = {q / n - 1:+.2%}"
        print(line)
    r1 = results["fig1a"]
    i1 = int(np.argmin(np.abs(np.asarray(r1["x"]) - 1.0)))
    v = {m: r1["rows"][m][i1] for m in METHODS}
    order = v["lin"] >= v["qlin1"] > v["qlin2"] >= v["mle"]
    print(f"  at 1 px LIN >= QLIN1 > QLIN2 >= MLE: {order} ({', '.join(f'{m} {v[m]:.4f}' for m in METHODS)})")
    its = np.concatenate([r["iterations"] for r in results.values()])
    print(f"  QLIN2 iterations: {np.mean(its <= 5):.2%} of lines converge within 5 (max {its.max()}, "
          f"median {np.median(its):.0f}); at 10 m (Figs. 1, 2(a)): max "
          f"{max(int(np.max(results[k]['iterations'])) for k in ('fig1a', 'fig1b', 'fig2a'))}")
    print(f"  plots: {', '.join(str(args.plots / f'lines_{k}.png') for k in figs)}")
    print(f"  simulated part: {time.perf_counter() - start:.1f} s")
    if args.plot_only or args.skip_vgg:
        return 0
    print("\nVGG real data, rms_px (given cameras; MLE refines them):")
    print(vgg_table(REPO.parent / "shared" / "data" / "vgg"))
    print("\nVGG cameras from lines (§6.2), rms_px:")
    print(scratch_table(REPO.parent / "shared" / "data" / "vgg", args.scratch_restarts))
    return 0


if __name__ == "__main__":
    sys.exit(main())

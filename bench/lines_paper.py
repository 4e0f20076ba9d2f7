"""Reproduce Bartoli & Sturm Figs. 1 and 2 (simulated set-up of §6.1) and the real-data table on VGG.

Set-up (core/synthetic_lines.py): lines in a ball of radius 1 m, cameras about 10 m away looking at it,
focal length 1000 px, Gaussian noise sigma on the endpoints. The "initial camera estimate" the paper gets
from trifocal tensors is simulated by perturbing every camera by sigma_cam = sigma px of reprojection
(core.synthetic_lines.perturb_cameras); LIN, QLIN1, QLIN2 and NLIN use these cameras fixed, MLE (projective
cameras, from QLIN2) refines them. The estimation error is the RMS reprojection error over all
(line, view, endpoint) and over all trials; the theoretical lower bound is sigma sqrt((N - d) / N) with
d = 4 M + 11 V - 15 for the MLE.

Plots are drawn with OpenCV (no plotting dependency) into docs/lines/lines_fig1a.png ... lines_fig2b.png
(linked from docs/lines.md); the raw numbers go to bench/out/lines_paper.json (git-ignored).
The printed checks are the issue's targets; the VGG table is printed as Markdown (copied to docs/lines.md).

    .venv/bin/python bench/lines_paper.py [--trials 20] [--min-dof 6000] [--plots docs/lines] [--out bench/out]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.io.vgg import read_vgg_lines  # noqa: E402
from core.optim.line_ba import LineBAOptions, bundle_adjust_lines, camera_parameter_count, refine_lines  # noqa: E402
from core.solvers.line_triangulation import squared_distances, triangulate_lines  # noqa: E402
from core.synthetic_lines import LineSceneOptions, perturb_cameras, simulate_line_scene  # noqa: E402

METHODS = ("lin", "qlin1", "qlin2", "nlin", "mle")
COLOURS = {"lin": (40, 40, 220), "qlin1": (0, 160, 255), "qlin2": (40, 160, 40), "nlin": (200, 120, 0),
           "mle": (160, 40, 160), "bound": (0, 0, 0)}


def run_trial(options: LineSceneOptions) -> dict:
    """Sum of squared residuals per method, N, d and QLIN2's iterations for one seeded scene."""
    scene = simulate_line_scene(options)
    P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), options.noise_px, seed=options.seed + 1000)
    out = {}
    for m in ("lin", "qlin1", "qlin2"):
        r = triangulate_lines(P0, scene.segments, scene.visible, m)
        out[m] = float(squared_distances(P0, r.lines, scene.segments, scene.visible).sum())
        if m == "qlin2":
            q = r
    n = refine_lines(P0, scene.segments, scene.visible, q.lines)
    out["nlin"] = float(squared_distances(P0, n.lines, scene.segments, scene.visible).sum())
    b = bundle_adjust_lines(P0, scene.segments, scene.visible, q.lines, LineBAOptions("projective"))
    out["mle"] = float(squared_distances(b.P, b.lines, scene.segments, scene.visible).sum())
    out["N"] = int(2 * scene.visible.sum())
    out["d"] = 4 * options.n_lines + camera_parameter_count("projective", options.n_views)
    out["qlin2_iterations"] = q.iterations
    return out


def experiment(name: str, values, make, trials: int, min_dof: int) -> dict:
    """RMS per method and the bound for each x value, over at least ``trials`` seeds and enough seeds for
    ``min_dof`` residual degrees of freedom N - d in total (the relative standard deviation of the MLE's RMS
    about the bound is 1 / sqrt(2 (N - d)): 0.9 % for 6000)."""
    rows = {m: [] for m in (*METHODS, "bound")}
    iterations, used = [], []
    for x in values:
        acc = {m: 0.0 for m in METHODS}
        N = d = 0
        opts0 = make(x, 0)
        dof = 2 * opts0.n_lines * opts0.n_views - 4 * opts0.n_lines - camera_parameter_count("projective",
                                                                                            opts0.n_views)
        n_trials = max(trials, int(np.ceil(min_dof / max(dof, 1))))
        used.append(n_trials)
        for t in range(n_trials):
            opts = make(x, t)
            res = run_trial(opts)
            for m in METHODS:
                acc[m] += res[m]
            N += res["N"]
            d += res["d"]
            iterations.append(res["qlin2_iterations"])
        for m in METHODS:
            rows[m].append(np.sqrt(acc[m] / N))
        sigma = make(x, 0).noise_px
        rows["bound"].append(sigma * np.sqrt((N - d) / N))
        print(f"  {name} x={x} ({n_trials} trials): " +
              "  ".join(f"{m} {rows[m][-1]:.4f}" for m in (*METHODS, "bound")), flush=True)
    return {"x": list(values), "rows": rows, "iterations": np.concatenate(iterations), "trials": used}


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="minimum number of seeded scenes per point")
    ap.add_argument("--min-dof", type=int, default=6000, help="minimum total N - d per point")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out", help="raw results (lines_paper.json)")
    ap.add_argument("--plots", type=Path, default=REPO / "docs" / "lines", help="where the PNG plots go")
    ap.add_argument("--plot-only", action="store_true", help="redraw the plots from the saved lines_paper.json")
    args = ap.parse_args()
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
    if args.plot_only:
        results = json.loads(saved.read_text())
        for r in results.values():
            r["iterations"] = np.asarray(r["iterations"])
    else:
        results = {}
        for key, (title, xlabel, values, make) in figs.items():
            print(f"{key}: {title}", flush=True)
            results[key] = experiment(key, values, make, T, args.min_dof)
        saved.write_text(json.dumps({k: {**r, "x": [float(x) for x in r["x"]],
                                         "rows": {m: [float(v) for v in vals] for m, vals in r["rows"].items()},
                                         "iterations": r["iterations"].tolist()} for k, r in results.items()}))
    for key, (title, xlabel, _, _) in figs.items():
        draw_plot(args.plots / f"lines_{key}.png", title, xlabel, results[key])

    print("\nchecks (issue targets):")
    all_mle = [(m, b) for r in results.values() for m, b in zip(r["rows"]["mle"], r["rows"]["bound"])]
    worst = max(abs(m / b - 1) for m, b in all_mle if b > 0)
    print(f"  MLE within 3% of the bound at every point: {worst <= 0.03} (worst {worst:.2%})")
    q_n = max(abs(q / n - 1) for r in results.values() for q, n in zip(r["rows"]["qlin2"], r["rows"]["nlin"]))
    print(f"  QLIN2 within 1% of NLIN at every point: {q_n <= 0.01} (worst {q_n:.2%})")
    r2 = results["fig2b"]
    for x, m, b, q, n in zip(r2["x"], r2["rows"]["mle"], r2["rows"]["bound"], r2["rows"]["qlin2"], r2["rows"]["nlin"]):
        print(f"  Fig. 2(b) {x:g} m: MLE / bound - 1 = {m / b - 1:+.2%}, QLIN2 / NLIN - 1 = {q / n - 1:+.2%}")
    r1 = results["fig1a"]
    i1 = int(np.argmin(np.abs(np.asarray(r1["x"]) - 1.0)))
    v = {m: r1["rows"][m][i1] for m in METHODS}
    order = v["lin"] >= v["qlin1"] > v["qlin2"] >= v["mle"]
    print(f"  at 1 px LIN >= QLIN1 > QLIN2 >= MLE: {order} ({', '.join(f'{m} {v[m]:.4f}' for m in METHODS)})")
    its = np.concatenate([r["iterations"] for r in results.values()])
    print(f"  QLIN2 iterations: {np.mean(its <= 5):.2%} of lines converge within 5 (max {its.max()}, "
          f"median {np.median(its):.0f})")
    print(f"  plots: {', '.join(str(args.plots / f'lines_{k}.png') for k in figs)}")
    print(f"  simulated part: {time.perf_counter() - start:.1f} s")
    if args.plot_only:
        return 0
    print("\nVGG real data, rms_px (given cameras; MLE refines them):")
    print(vgg_table(REPO.parent / "shared" / "data" / "vgg"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

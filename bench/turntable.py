"""The turntable circle of Mičušík–Pajdla §4.1.3 / §4.2.3 (Figs. 9 and 11): end-point gaps of the chained
trajectory (issue "Bundle adjustment, noncentral mirrors and many-view sequences", the turntable number).

36 views, one every 10 degrees, the camera 0.3 m off the turntable axis looking outwards; a 183 degree
fish-eye (theta = a r / (1 + b r^2), eq. 15, b != 0); sigma = 0.5 px; 20 % outliers per pair; points on the
walls of a 6 x 3 x 5 m room around the table (core.synthetic). The sequence is closed by the pair (35, 0).
Printed, as a fraction of the circle's circumference: the end-point gap of chaining the pairs' own estimates
(the baseline of this run), of chaining with the averaged parameters, and after the global bundle adjustment
(goal: <= 0.5 %), with the ratios to the baseline. Writes a top view of the three trajectories and the truth
to docs/turntable.png.

Run: .venv/bin/python bench/turntable.py [--views 36] [--step-deg 10] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.pipeline.multi_view.sequence import SequenceOptions, reconstruct_sequence  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions  # noqa: E402
from core.synthetic import box_room, sequence_pairs, turntable  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

R_MAX = 450.0
VF = ViewField((500.0, 470.0), (R_MAX, R_MAX), 0.0)
RADIUS = 0.3


def fisheye_183() -> Camera:
    """theta = a r / (1 + b r^2) with b r_max^2 = 0.04 and theta(r_max) = 91.5 deg."""
    b = 0.04 / R_MAX ** 2
    a = math.radians(91.5) * (1 + b * R_MAX ** 2) / R_MAX
    return Camera(make_model("fisheye_rational"), [a, b], VF)


def to_world(centres: np.ndarray, true_poses, scale: float) -> np.ndarray:
    """Reconstructed centres (world = camera 0, first baseline 1) -> metres in the true world frame."""
    p0 = true_poses[0]
    return (centres * scale) @ p0.R + p0.center


def draw(trajectories: dict[str, np.ndarray], truth: np.ndarray, path: Path) -> None:
    import cv2

    size, margin = 800, 60
    pts = np.concatenate([truth] + list(trajectories.values()))[:, [0, 2]]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    s = (size - 2 * margin) / float(np.max(hi - lo))

    def px(c: np.ndarray) -> np.ndarray:
        xy = (c[:, [0, 2]] - lo) * s + margin
        return np.round(np.column_stack([xy[:, 0], size - xy[:, 1]])).astype(np.int32)

    img = np.full((size, size, 3), 255, np.uint8)
    colours = {"truth": (0, 0, 0), "pairwise": (0, 0, 220), "averaged": (0, 160, 0), "bundle": (220, 0, 0)}
    for name, c in [("truth", truth)] + list(trajectories.items()):
        p = px(c)
        cv2.polylines(img, [p], False, colours[name], 1, cv2.LINE_AA)
        for q in p:
            cv2.circle(img, tuple(int(v) for v in q), 3, colours[name], -1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in p[-1]), 7, colours[name], 1, cv2.LINE_AA)
    for k, name in enumerate(["truth", "pairwise", "averaged", "bundle"]):
        cv2.putText(img, name, (20, 30 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.7, colours[name], 2, cv2.LINE_AA)
    cv2.putText(img, "top view (X right, Z up); ring = end point", (20, size - 20), cv2.FONT_HERSHEY_SIMPLEX,
                0.55, (80, 80, 80), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--step-deg", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", type=Path, default=REPO / "docs" / "turntable.png")
    args = ap.parse_args()

    cam = fisheye_183()
    n = args.views
    poses = turntable(n, RADIUS, args.step_deg)
    scene = box_room(seed=args.seed, n_surface=500, n_clutter=100)
    pair_list = [(k, (k + 1) % n) for k in range(n)]
    _, pairs = sequence_pairs(cam, poses, scene, sigma=0.5, outlier_fraction=0.2, pairs=pair_list,
                              max_inliers=None, seed=args.seed + 1)
    print(f"{n} views every {args.step_deg:g} deg, radius {RADIUS} m, {cam.fov_deg():.1f} deg fish-eye "
          f"({cam.model.name}), sigma 0.5 px, matches per pair {int(np.mean([len(p[2]) for p in pairs]))} "
          f"(20 % outliers)")
    t0 = time.perf_counter()
    result = reconstruct_sequence([(i, j, m) for i, j, m, _, _ in pairs], n, VF, (1000, 940), 183.0,
                                  SequenceOptions(camera="fisheye", seed=args.seed,
                                                  two_view=TwoViewOptions(sigma_px=0.5)))
    seconds = time.perf_counter() - t0
    circumference = 2 * math.pi * RADIUS
    centres_true = np.array([p.center for p in poses] + [poses[0].center])
    perimeter_true = float(np.linalg.norm(np.diff(centres_true, axis=0), axis=1).sum())
    print(f"reconstruction: {seconds:.1f} s, camera {result.camera.model.name} "
          f"{dict(zip(result.camera.model.param_names, np.round(result.camera.params, 6)))}, "
          f"RMS {result.rms_reprojection_px:.3f} px, {len(result.points3d)} points")
    spread = result.averaged.summary()
    print(f"averaging: {spread['pairs_used']} of {spread['pairs']} pairs, theta(r_max) spread "
          f"{spread['theta_max_spread_deg']:.2f} deg, parameter spread {spread['spread']}")
    theta_err = np.degrees(np.abs(result.camera.theta_of_r(np.linspace(0, 0.95 * R_MAX, 50))
                                  - cam.theta_of_r(np.linspace(0, 0.95 * R_MAX, 50))).max())
    print(f"theta(r) error (r <= 0.95 r_max): {theta_err:.3f} deg")
    base = None
    world = {}
    print(f"{'chain':<10} {'gap % of circumference':>24} {'gap (mm)':>10} {'rotation gap':>14} {'ratio':>8}")
    for name in ("pairwise", "averaged", "bundle"):
        g = result.gaps[name]
        gap_m = g.relative * perimeter_true
        pct = 100.0 * gap_m / circumference
        base = pct if base is None else base
        world[name] = to_world(result.trajectories[name], poses, perimeter_true / g.path_length)
        print(f"{name:<10} {pct:>23.3f}% {1000 * gap_m:>10.2f} {g.rotation_deg:>12.3f}° {pct / base:>8.3f}")
    ok = 100.0 * result.gaps["bundle"].relative * perimeter_true / circumference <= 0.5
    print(f"goal (after bundle adjustment <= 0.5 % of the circumference): {'met' if ok else 'NOT met'}")
    draw(world, centres_true, args.png)
    print(f"top view written to {args.png}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

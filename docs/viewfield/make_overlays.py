"""Regenerate the view-field overlays of docs/viewfield/ from ../shared/data/omni and print the numbers.

    .venv/bin/python docs/viewfield/make_overlays.py

Each overlay is the image downscaled to 640 px wide, quantised to 16 grey levels (small PNGs), with the
detected ellipse and its centre drawn in green.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO))

from core.viewfield import ViewField, detect_view_field, overlay  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "omni"
WIDTH = 640


def small_overlay(image: np.ndarray, vf: ViewField) -> np.ndarray:
    h, w = image.shape[:2]
    f = WIDTH / w
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    grey = cv2.resize(grey, (WIDTH, round(h * f)), interpolation=cv2.INTER_AREA)
    grey = (grey // 16) * 16 + 8
    # pixel centres: x_small = (x + 0.5) f - 0.5
    vf_small = ViewField(((vf.center[0] + 0.5) * f - 0.5, (vf.center[1] + 0.5) * f - 0.5),
                         (vf.semi_axes[0] * f, vf.semi_axes[1] * f), vf.angle_deg)
    return overlay(grey, vf_small, color=(0, 255, 0), thickness=1)


def main() -> None:
    rows = []
    for folder in sorted(p for p in DATA.iterdir() if p.is_dir()):
        for path in sorted(folder.glob("*.jpg"), key=lambda p: (len(p.stem), p.stem)):
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            t0 = time.perf_counter()
            res = detect_view_field(image)
            dt = time.perf_counter() - t0
            vf = res.view_field
            cv2.imwrite(str(HERE / f"{folder.name}_{path.stem}.png"), small_overlay(image, vf),
                        [cv2.IMWRITE_PNG_COMPRESSION, 9])
            rows.append((folder.name, path.stem, vf, res, dt))
            print(f"{folder.name:30s} {path.stem:16s} centre ({vf.center[0]:7.2f}, {vf.center[1]:7.2f}) "
                  f"a {vf.semi_axes[0]:6.2f} b {vf.semi_axes[1]:6.2f} rms {res.rms_px:4.2f} "
                  f"inliers {res.inlier_fraction:4.2f} conf {res.confidence:4.2f} {dt:4.2f}s  {res.method}")
    print()
    print("| folder | images | centre (median) | a, b (median) | centre: max distance from median, std (x, y) |")
    print("|---|---|---|---|---|")
    for folder in sorted({r[0] for r in rows}):
        vfs = [r[2] for r in rows if r[0] == folder]
        c = np.array([v.center for v in vfs])
        ab = np.array([v.semi_axes for v in vfs])
        med = np.median(c, axis=0)
        spread = np.max(np.linalg.norm(c - med, axis=1))
        sx, sy = c.std(axis=0)
        print(f"| {folder} | {len(vfs)} | ({med[0]:.1f}, {med[1]:.1f}) | {np.median(ab[:, 0]):.1f}, "
              f"{np.median(ab[:, 1]):.1f} | {spread:.1f} px; ({sx:.1f}, {sy:.1f}) px |")

if __name__ == "__main__":
    main()

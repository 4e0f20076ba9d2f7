"""The view-field generalisation bench: the lens zoo (core/synthetic/lens_zoo.py) and the four shared real sets.

Prints ONE table. Per case: the error of the view-field centre (px) and of r_max (px) of

* the per-image detector (core.viewfield.detect.detect_view_field on each image: median / max over the images),
* the old merge of those (core.viewfield.precalibration.shared_view_fields: median / max over the images; a
  detection far from the median keeps its own stray fit),
* the joint detector (core.viewfield.joint.detect_view_field_jointly on all images of the lens),

the number of images the joint detector flags and whether it says the calibration rests on an uncertain view
field. Zoo cases: 8 views moving through the textured room, at 480 and 960 px wide, seeded; the truth is the
rendering camera's view field (a full-frame lens has none in view: there the warning must fire). Real sets:
the centre against OCamCalib's calibration where it exists (ocamcalib_fisheye2, calib_results.txt), else, and
the radius always, against the hand-measured circle of one image (docs/viewfield/README.md). Then the broken
cases: cut-outs of the inside of the images (no boundary in view), where the joint detector must refuse
(no boundary found) or warn.

Rendered images are cached in bench/out/lens_zoo/ (git-ignored). Run: .venv/bin/python bench/lens_zoo.py
[--views 8] [--widths 480 960] [--no-real]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.errors import EstimationError  # noqa: E402
from core.io.ocamcalib import read_ocamcalib  # noqa: E402
from core.synthetic.lens_zoo import lens_zoo, render_lens_views  # noqa: E402
from core.viewfield.detect import detect_view_field  # noqa: E402
from core.viewfield.joint import detect_view_field_jointly  # noqa: E402
from core.viewfield.precalibration import shared_view_fields  # noqa: E402

OMNI = REPO.parent / "shared" / "data" / "omni"
CACHE = REPO / "bench" / "out" / "lens_zoo"
SEED = 16
#: hand-measured circles (centre, radius; docs/viewfield/README.md, "Hand measurements")
HAND = {"ocamcalib_fisheye2": ((384.9, 239.7), 285.5), "ocamcalib_fisheye190": ((358.2, 243.7), 292.6),
        "ocamcalib_kaidan_catadioptric": ((324.7, 246.5), 223.7), "omnidir_catadioptric": ((630.5, 434.5), 529.2)}


def zoo_images(case, width: int, views: int) -> list[np.ndarray]:
    folder = CACHE / f"{case.name.replace(' ', '_').replace('/', '-').replace(',', '')}_{width}_{views}v_seed{SEED}"
    paths = [folder / f"view_{k}.png" for k in range(views)]
    if all(p.is_file() for p in paths):
        return [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths]
    images = render_lens_views(case, views, seed=SEED)
    folder.mkdir(parents=True, exist_ok=True)
    for p, img in zip(paths, images):
        cv2.imwrite(str(p), img)
    return images


def _errors(vfs, centre, radius) -> tuple[np.ndarray, np.ndarray]:
    c = np.array([v.center for v in vfs], float)
    return np.hypot(*(c - centre).T), np.array([v.r_max for v in vfs]) - radius


def _cell(values) -> str:
    v = np.abs(np.asarray(values, float))
    if v.size == 0 or not np.any(np.isfinite(v)):
        return "failed"
    return f"{np.nanmedian(v):.2f} / {np.nanmax(v):.2f}" if v.size > 1 else f"{v[0]:.2f}"


def evaluate(name: str, images, centre, radius, boundary: bool) -> str:
    t0 = time.time()
    dets = []
    for img in images:
        try:
            dets.append(detect_view_field(img))
        except EstimationError:
            dets.append(None)
    found = [d.view_field for d in dets if d is not None]
    row = [name, str(len(images))]
    if found and boundary:
        ce, re = _errors(found, centre, radius)
        old = shared_view_fields(found)
        oce, ore = _errors(old, centre, radius)
        row += [_cell(ce), _cell(re), _cell(oce), _cell(ore)]
    else:
        row += ["(no boundary)" if found else "failed"] * 4
    try:
        joint = detect_view_field_jointly(images, detections=dets)
        if boundary:
            jce, jre = _errors([joint.view_field], centre, radius)
            row += [f"{jce[0]:.2f}", f"{jre[0]:+.2f}"]
        else:
            row += ["(no boundary)"] * 2
        row += [f"{joint.confidence:.2f}", str(sum(1 for a in joint.per_image if a.detection is not None
                                                     and not a.agrees)), "yes" if joint.uncertain else "no"]
    except EstimationError:
        row += ["refused"] * 2 + ["-", "-", "refused"]
    row.append(f"{time.time() - t0:.0f}")
    return "| " + " | ".join(row) + " |"


def cut_outs(images) -> list[np.ndarray]:
    """The middle 40 % x 40 % of each image, enlarged back to the image size: no boundary in view."""
    out = []
    for img in images:
        h, w = img.shape[:2]
        crop = img[int(0.3 * h):int(0.7 * h), int(0.3 * w):int(0.7 * w)]
        out.append(cv2.resize(crop, (w, h), interpolation=cv2.INTER_LINEAR))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--widths", type=int, nargs="+", default=[480, 960])
    ap.add_argument("--no-real", action="store_true")
    args = ap.parse_args()
    print("| case | images | per-image centre err (median / max) px | per-image r err px | old merge centre err px "
          "| old merge r err px | joint centre err px | joint r err px | joint confidence | flagged | uncertain "
          "warning | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    broken = []
    for width in args.widths:
        for case in lens_zoo(width):
            images = zoo_images(case, width, args.views)
            vf = case.camera.view_field
            print(evaluate(f"{case.name}, {width} px", images, np.array(vf.center), vf.r_max,
                           case.boundary_visible), flush=True)
            if case.boundary_visible and width == args.widths[0]:
                broken.append((f"cut-outs of {case.name}, {width} px", cut_outs(images)))
    if not args.no_real:
        for folder, (hand_c, hand_r) in HAND.items():
            paths = sorted((OMNI / folder).glob("*.jpg"))
            images = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths]
            centre, what = np.array(hand_c), "hand circle"
            calib = OMNI / folder / "calib_results.txt"
            if calib.is_file():
                row_c, col_c = read_ocamcalib(calib).center_rc
                centre, what = np.array([col_c, row_c]), "OCamCalib centre"
            print(evaluate(f"{folder} (real, vs {what})", images, centre, hand_r, True), flush=True)
            broken.append((f"cut-outs of {folder} (real)", cut_outs(images)))
    for name, images in broken:
        print(evaluate(name, images, np.zeros(2), math.nan, False), flush=True)


if __name__ == "__main__":
    main()

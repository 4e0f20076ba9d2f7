"""The view fields of multi-lens rig frames against the rendered truth (issue 21: within 2 px), and the shared real
single-lens sets (each must stay one lens).

Rigs (:mod:`core.synthetic.rig_render`, 10 frames each, rendered once per size; the large ones cached in
~/.cache/omnisfm): the side-by-side stereo module (circles inside their halves), the same with circles clipped by
the halves' top and bottom, the back-to-back dual-fisheye 2:1 camera, and the proxy of issue 21's real module
(stereo-module: 4:3 halves clipping each circle top and bottom, radius 1.17 x half the height, the zoo's sensor,
JPEG), each at two resolutions (lens_width 320 or 240 px, and 960 px; the module 1280 px, the real one's size). :func:`core.viewfield.multi.detect_rig_view_fields` runs with ``layout="auto"`` on all 10
frames; per lens the table gives the centre distance and the largest semi-axis difference (px) from the truth.
The baseline of the same run is the single-lens detection on the whole frames (what a rig frame got before:
:func:`core.viewfield.joint.lens_view_fields`), one ellipse for two lenses, compared with the nearer true lens (in
frame pixels). Then every image of each shared real set (../shared/data/omni) through the auto detection: the
count must be 1.

Run:  .venv/bin/python bench/rig_viewfields.py [--quick] [--rerender]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.synthetic.rig_render import cached_rendered_rig, rendered_rig  # noqa: E402
from core.viewfield.joint import lens_view_fields  # noqa: E402
from core.viewfield.multi import detect_rig_view_fields, view_field_errors_px  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

GOAL_PX = 2.0
N_FRAMES = 10
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "omni"
REAL_SETS = ("ocamcalib_fisheye2", "ocamcalib_fisheye190", "ocamcalib_kaidan_catadioptric", "omnidir_catadioptric")
#: (kind, small lens width, large lens width)
RIGS = (("stereo", 320, 960), ("stereo-clipped", 320, 960), ("dual-fisheye", 240, 960), ("stereo-module", 320, 1280))


def _in_frame(vf: ViewField, region) -> ViewField:
    return ViewField((vf.center[0] + region[0], vf.center[1] + region[1]), vf.semi_axes, vf.angle_deg)


def bench_rig(kind: str, lens_width: int, large: bool, rerender: bool) -> tuple[bool, list[str]]:
    rendered = (cached_rendered_rig(kind, N_FRAMES, lens_width, rerender=rerender) if large
                else rendered_rig(kind, N_FRAMES, lens_width))
    W, H = rendered.frame_size
    t0 = time.perf_counter()
    found = detect_rig_view_fields(rendered.frames)
    seconds = time.perf_counter() - t0
    rows, ok = [], found.n_lenses == 2 and found.rig.layout == rendered.rig.layout
    for k, truth in enumerate(rendered.rig.sensors):
        got = found.rig.sensors[k] if found.rig is not None else None
        dc, da = view_field_errors_px(None if got is None else got.view_field, truth.view_field)
        ok &= dc <= GOAL_PX and da <= GOAL_PX
        rows.append(f"| {kind} | {W} x {H} | {truth.name} (r {truth.view_field.r_max:.0f}) | {found.n_lenses} | "
                    f"{dc:.2f} | {da:.2f} | {seconds:.0f} |")
    t0 = time.perf_counter()
    single = lens_view_fields(list(rendered.frames)).view_fields[0]
    base_s = time.perf_counter() - t0
    errs = [view_field_errors_px(single, _in_frame(s.view_field, s.region)) for s in rendered.rig.sensors]
    dc, da = min(errs)
    rows.append(f"| {kind} | {W} x {H} | baseline: one view field for the frame | 1 | {dc:.2f} | {da:.2f} | "
                f"{base_s:.0f} |")
    return ok, rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small renderings and 4 images per real set")
    parser.add_argument("--rerender", action="store_true", help="render the cached large rigs again")
    args = parser.parse_args(argv)
    print("| rig | frame px | lens | lenses found | centre error px | semi-axis error px | seconds |")
    print("|---|---|---|---|---|---|---|")
    all_ok = True
    for kind, small, big in RIGS:
        for width, large in ((small, False),) + (() if args.quick else ((big, True),)):
            ok, rows = bench_rig(kind, width, large, args.rerender)
            all_ok &= ok
            print("\n".join(rows), flush=True)
    print(f"\nrig view fields within {GOAL_PX:g} px of the truth: {'yes' if all_ok else 'NO'}\n")
    print("| real set | images | lenses found | seconds | message |")
    print("|---|---|---|---|---|")
    singles = True
    for name in REAL_SETS:
        paths = sorted(p for p in (SHARED / name).iterdir() if p.suffix.lower() in (".jpg", ".png", ".bmp"))
        paths = paths[:4] if args.quick else paths
        t0 = time.perf_counter()
        found = detect_rig_view_fields([cv2.imread(str(p)) for p in paths])
        singles &= found.n_lenses == 1
        print(f"| {name} | {len(paths)} | {found.n_lenses} | {time.perf_counter() - t0:.0f} | {found.message} |",
              flush=True)
    print(f"\nevery real single-lens set stays one lens: {'yes' if singles else 'NO'}")
    return 0 if all_ok and singles else 1


if __name__ == "__main__":
    sys.exit(main())

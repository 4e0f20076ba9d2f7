"""CPU cost of the line stage of ``omnisfm reconstruct`` against that of its points, in one run (issue 22: lines
add at most 30 % to the reconstruction).

The points are reconstructed as ``omnisfm reconstruct`` does (incremental default, 1 px; feature detection and
matching in this process, so that ``time.process_time`` counts all of it), then the line stage runs as the command
runs it after them (:func:`core.pipeline.lines.multi_view_lines.add_project_lines` with the point adjustment of the
reconstruction: the lines with the poses fixed, then the joint adjustment). Printed: CPU seconds of the points and
of the lines, the lines' share; then (``--profile``) the line stage once more under cProfile (CPU seconds) split
by its steps (arcs, pair matching, tracks, triangulation, joint adjustment) and the functions that take the most.

    .venv/bin/python bench/lines_cost.py [--set fisheye2] [--cache /tmp/lines_cache] [--joint-weighting measured]
        [--profile [--top 25]] [--image-cache]

With ``--cache`` the point reconstruction (its project, the point adjustment and its CPU seconds) is kept and read
back by the next run (bench/lines_reconstruct.py's cache), so the line stage can be profiled again alone. With
``--image-cache`` the line stage runs twice more with a project cache of the images' arcs in a temporary folder
(:mod:`core.io.image_cache`, as ``omnisfm reconstruct`` keeps them): the first call stores them, the second reads
them; both calls' CPU seconds and whether their 3D segments are the first run's are printed.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread, as bench/ba.py (a shared 2-core box)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.lines_reconstruct import reconstructed  # noqa: E402
from core.features.curved_segments import CurvedSegmentOptions  # noqa: E402
from core.optim.sphere_line_ba import LINE_WEIGHTINGS  # noqa: E402
from core.pipeline.lines.multi_view_lines import (JOIN_PIECES, SEGMENT_EXTENTS, LineStageOptions,  # noqa: E402
                                                  add_project_lines)

#: the line stage's steps and the function whose cumulative time is each (core/pipeline/lines/multi_view_lines.py)
STEPS = (("arcs (detection)", "posed_view_arcs"), ("pair matching", "scored_view_pair"),
         ("tracks", "_tracks_from_matches"), ("triangulation, rejection, segments", "_lines_of_tracks"),
         ("joint adjustment with the points", "adjust_with_points"))


def cumulative(stats: pstats.Stats, name: str) -> float:
    """Cumulative seconds of the function ``name`` (all its definitions) in a profile."""
    return sum(v[3] for (_, _, fn), v in stats.stats.items() if fn == name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", default="fisheye2", help="fisheye2 (15 views) or a sample project's name")
    parser.add_argument("--cache", type=Path, default=None, help="keep / reuse the point reconstruction here")
    parser.add_argument("--profile", action="store_true", help="run the line stage again under cProfile")
    parser.add_argument("--joint-weighting", choices=LINE_WEIGHTINGS, default=LineStageOptions().joint_line_weighting,
                        help="how the joint adjustment weighs the edge pixels (LineStageOptions.joint_line_weighting)")
    parser.add_argument("--top", type=int, default=25, help="with --profile: functions printed by their own time")
    parser.add_argument("--image-cache", action="store_true",
                        help="the line stage twice more through a project cache of the arcs: stored, then read")
    parser.add_argument("--guided", action="store_true",
                        help="the line stage with the guided support of its step 6 (guided_gap_px 12; off by default)")
    parser.add_argument("--join", choices=JOIN_PIECES, default=LineStageOptions().join_pieces,
                        help="what a line's other arcs in a view join (LineStageOptions.join_pieces)")
    parser.add_argument("--contrast-gain", type=float, default=1.0,
                        help="the arcs' detection with Canny's thresholds relative to the local contrast, up to this "
                             "gain (CurvedSegmentOptions.contrast_gain_max; 1: global thresholds)")
    parser.add_argument("--merge-tracks", action="store_true",
                        help="tracks of one 3D line joined over all their views (LineStageOptions.merge_tracks)")
    parser.add_argument("--extend-tracks", action="store_true",
                        help="tracks extended to the views where an arc of no track lies on the line's image "
                             "(LineStageOptions.extend_tracks)")
    parser.add_argument("--extent", choices=SEGMENT_EXTENTS, default=LineStageOptions().segment_extent,
                        help="how a segment spans its views' parts (LineStageOptions.segment_extent)")
    parser.add_argument("--contradicting-views", type=int, default=LineStageOptions().contradicting_views,
                        help="lines rejected when this many views outside their track, and as many as it holds, see "
                             "their segment without an edge (LineStageOptions.contradicting_views; 0: off)")
    parser.add_argument("--occluding-colour", type=float, default=LineStageOptions().occluding_colour_difference,
                        help="the pair matching's one-sided bound for occluding edges "
                             "(LineStageOptions.occluding_colour_difference; 0: off)")
    args = parser.parse_args()
    project, points_cpu, adjustment = reconstructed(args.set, args.cache, cpu=True)
    wall, cpu = time.perf_counter(), time.process_time()
    options = LineStageOptions(joint_line_weighting=args.joint_weighting,
                               detection=CurvedSegmentOptions(min_chain_px=20, contrast_gain_max=args.contrast_gain),
                               join_pieces=args.join, extend_tracks=args.extend_tracks, merge_tracks=args.merge_tracks,
                               segment_extent=args.extent, contradicting_views=args.contradicting_views,
                               occluding_colour_difference=args.occluding_colour, **(dict(guided_gap_px=12.0) if args.guided else {}))
    _, doc = add_project_lines(project, options=options, adjustment=adjustment)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    info, joint = doc["lines"], doc["lines"].get("joint", {})
    print(f"{args.set}: {info['lines3d']} lines of {info.get('candidate_tracks', 0)} tracks; line RMS "
          f"{info.get('rms_px', 0.0):.3f} px; joint kept {joint.get('kept')} ({joint.get('iterations')} iterations): "
          f"{joint.get('reason')}")
    print("  joint: " + ", ".join(f"{k} {v:.4g}" for k, v in joint.items() if isinstance(v, (int, float))))
    if args.set == "fisheye2" and "camera" in joint:
        from bench.colmap_side_by_side import error_stats, judged_pixels, theta_deg
        from bench.lines_reconstruct import FISHEYE2
        from core.cameras.registry import camera_from_dict
        from core.io.ocamcalib import read_ocamcalib

        ocam = read_ocamcalib(FISHEYE2 / "calib_results.txt")
        pixels = judged_pixels(ocam)
        reference = theta_deg(ocam.pixels_to_rays(pixels))
        for label, cam in (("points-only", project.calibration), ("joint", camera_from_dict(joint["camera"]))):
            med, mx = error_stats(theta_deg(cam.pixels_to_rays(pixels)), reference)
            print(f"  theta against OCamCalib, {label}: median {med:.3f} deg, max {mx:.3f} deg")
    print(f"CPU s: points {points_cpu:.1f}, lines {cpu:.1f} (+{100 * cpu / points_cpu:.1f} %; wall {wall:.1f} s)",
          flush=True)
    if args.image_cache:
        import tempfile

        import numpy as np

        from core.io.image_cache import ImageCache

        with tempfile.TemporaryDirectory() as folder:
            for label in ("arcs stored", "arcs read"):
                cache = ImageCache(folder)
                start = time.process_time()
                _, again = add_project_lines(project, options=options, adjustment=adjustment, cache=cache)
                spent = time.process_time() - start
                same = np.array_equal(np.asarray(again["lines"]["segments"]), np.asarray(info["segments"]))
                print(f"  through the project cache, {label}: lines {spent:.1f} CPU s (+{100 * spent / points_cpu:.1f} "
                      f"%), {cache.hits} hits, {cache.misses} misses, segments the same: {same}", flush=True)
    if not args.profile:
        return
    profile = cProfile.Profile(time.process_time)          # again, under the profiler, in CPU seconds
    profile.enable()
    add_project_lines(project, options=options, adjustment=adjustment)
    profile.disable()
    stats = pstats.Stats(profile)
    print(f"under the profiler (CPU s, with its overhead): {sum(v[2] for v in stats.stats.values()):.1f}")
    for label, name in STEPS:
        print(f"  {label}: {cumulative(stats, name):.1f} s")
    out = io.StringIO()
    pstats.Stats(profile, stream=out).sort_stats("tottime").print_stats(args.top)
    print(out.getvalue())


if __name__ == "__main__":
    main()

"""Benchmark of the line stage (core/pipeline/lines/multi_view_lines.py) after ``omnisfm reconstruct``.

Rendered rooms (sample_projects/fisheye190_room, paracatadioptric_room, fisheye_room_walk), against the room's
true 3D edges (:func:`core.synthetic.scenes.room_segments`): a true edge is *visible* when at least two views see
more than ``MIN_EDGE_PX`` pixels of it (sampled along the edge, projected through the true camera into the view
field); it is *reconstructed* when a 3D segment, after the similarity mapping the reconstructed points onto their
true 3D points, lies along it (direction within 1 deg, both end points within 2 % of the room's largest side from
the edge's line). Reported per edge: the direction error and the end-point error against the true edge clipped to
its visible part.

Real ocamcalib_fisheye2 (15 views): the board's 18 grid lines (the 6 x 8 inner corners' 6 rows and 8 columns and
the board's border: 8 + 10 lines) are found in each image from the corners (bench/board_reference.py) and
OCamCalib's calibration; a reconstructed line is grid line g when, in at least two of its images, its measured
edge pixels lie within 0.5 deg of the image of g. Reported: how many grid lines, the angles between parallel ones
and the crossing angles; the time of the point reconstruction and of the line stage.

    .venv/bin/python bench/lines_reconstruct.py [--only fisheye190_room,paracatadioptric_room,fisheye_room_walk,fisheye2]

The line stage runs as ``omnisfm reconstruct`` runs it (add_project_lines with the point adjustment of the
reconstruction): the lines adjusted with the poses fixed, then the joint adjustment of points and lines, kept only
when the points are not worse (core/pipeline/lines/multi_view_lines.py, step 7). Printed: whether it was kept,
the points' RMS points-only and joint, θ(r) of both against the truth (rooms) or OCamCalib (fisheye2), the lines'
RMS against the points' noise bound (their RMS), and the time of the lines against that of the points.

Measured (2 loaded cores, one BLAS thread, commit of this paragraph; before the detection and tracks of the
``--stages`` paragraph below, which took the board from 2 to 17 tracked lines):

* fisheye2, 15 views: joint kept; points RMS 0.8198 -> 0.8214 px (+0.2 %), θ(r) moved by 0.027 deg, θ against
  OCamCalib median / max 0.217 / 0.891 deg points-only, 0.214 / 0.882 deg joint; lines RMS 0.460 (poses fixed)
  -> 0.432 px, 0.53 x the points' RMS (the edges are located better than the SIFT points); 21 segments, 2 of the
  18 grid lines (the board's inner lines break into square-long pieces at every corner and are not detected as
  arcs); lines 74.6 s (of which the joint adjustment 44.9 s, 17 iterations) against 685.7 s for the points (+11 %).
* fisheye190_room, paracatadioptric_room (2 views, noise-free point tracks): the joint adjustment is refused,
  θ(r) would move by 0.418 / 0.481 deg (against the truth: the exact points-only θ(r) 0.000 deg) for 0.03 / 0.02
  px of point RMS, the lines' RMS barely changing (0.4357 -> 0.4354, 0.4142 -> 0.4131 px): θ(r) is weakly held by
  two views, and the rendered edges' pixels carry a bias that pulls it; the points-only result stays. Segments
  along the visible true edges 9/11 and 7/22, direction error median 1.18 and 0.42 deg, end points within 2 % for
  1 and 3 of them (median end-point error 6.8 and 5.6 % of 6 m: the segments cover only the parts of an edge the
  detector found in two views); line RMS 0.44 and 0.41 px; lines +88 % and +76 % of the points' time (the arcs'
  detection and matching on 1024 px images against a 2-view point reconstruction of 20-40 s).
* fisheye_room_walk (6 views, noisy point tracks, measured through ``omnisfm reconstruct``): joint kept, points
  0.3724 -> 0.3743 px, θ(r) moved 0.016 deg, lines 0.446 -> 0.441 px (1.18 x the points' RMS), 148 segments.

``--stages`` (:func:`stages_report`) says where the true lines are lost, stage by stage: of the true lines seen over
``MIN_EDGE_PX`` pixels by two posed views (the rooms' edges through the renderer's camera and poses; the board's
18 lines from OpenCV's corners and OCamCalib), how many lie under an arc in each view and in two views (an arc
lies on a line when 70 % of its edge pixels are within 2 px of its image; the board: within 0.35 deg of its
plane), under a pair match of two such arcs, under a track, under a kept line, and reconstructed to the bounds
above ("good"; the board: parallel ones within 1 deg of each other, crossing ones within 1 deg of 90 deg).
``--cache DIR`` keeps the point reconstructions (minutes on fisheye2) for the next run.

    .venv/bin/python bench/lines_reconstruct.py --stages --cache /tmp/lines_cache [--only ...]

Measured with --stages (heavily loaded machine; "before" = main 0842f6b's detection and tracks on the same point
reconstructions): true lines seen twice / detected per view / in two views / matched / tracked / kept / good:
fisheye190_room 11 / 22 of 25 / 9 / 8 / 8 / 8 / 1 before, 11 / 22 of 25 / 9 / 8 / 8 / 8 / 3 after;
paracatadioptric_room 22 / 28 of 44 / 11 / 8 / 8 / 8 / 3 before, 22 / 31 of 44 / 14 / 10 / 10 / 10 / 3 after;
fisheye2 18 / 165 of 252 / 18 / 18 / 2 / 2 / 1 before (1473 pair matches, 140 of them between two different
board lines, chained into 26 tracks), 18 / 183 of 252 / 18 / 18 / 17 / 17 / 8 after (1923 matches, 137 wrong,
146 tracks). The rooms' pairs lose the rest at detection (edges under texture, the table's edges 4 cm apart)
and at two-view geometry (planes cutting at < 4 deg); "good" fails mostly on the end points (2 % of 6 m).

Sub-pixel edge pixels (:meth:`core.features.curved_segments.EdgeMap.subpixel`), measured against main 3f57484 on
one loaded machine (``--stages`` on the same cached point reconstructions; the board's lines named by their measured
edge pixels, as the paragraph above says, where main's bench named them by both end pixels, which fall outside the
board's extent at its border and gave 8): good fisheye2 16 -> 16 of 18 (tracked 17 -> 18), fisheye190_room 3 -> 4
of 11 (direction within 1 deg 4 -> 6 of 9), paracatadioptric_room 3 -> 3 of 22 (direction 7 -> 7 of 11; the
room's edges are lost at detection: low-contrast parts of edges, edges in one view only), fisheye_room_walk 7 -> 8
of 27. Through ``omnisfm reconstruct``'s route (this script without ``--stages``): the walk's line RMS after the
joint adjustment 0.4727 -> 0.3902 px, 1.27 -> 1.05 x the points' RMS 0.3724 px (points 0.3724 -> 0.3750 / 0.3746 px
joint, θ(r) against the truth 0.006 / 0.004 deg joint, 0.014 deg points-only); the rooms' line RMS 0.430 -> 0.327
and 0.482 -> 0.401 px (joint still refused there). fisheye2, 15 views: the lines now pull θ(r) by 0.180 deg (main:
0.027) and the points' RMS by +2.1 % (0.8198 -> 0.8371 px), so the guard refuses the joint adjustment and the
points-only result stays: θ against OCamCalib 0.217 / 0.891 deg (median / max) where main kept the joint 0.214 /
0.882 deg (the refused joint would give 0.134 / 0.772 deg); line RMS 0.510 (poses fixed) -> 0.442 px joint; 146
segments, all 18 grid lines named (20 segments, parallel pairs median 0.41 deg, crossing median 0.32 deg from 90);
lines 387 s against the points' 1225 s (+32 %, on a machine at load 20; the refused joint adjustment took 258 s,
31 iterations).

Guided support (step 6 of core/pipeline/lines/multi_view_lines.py: each line's parts grown along its image over
the edge the detector missed and stopped at corners with other kept lines; as an option, ``guided_refit``, the line
adjusted again on those edge pixels), ``--stages`` on the same cached point reconstructions: arcs only (the
stage before it, the default again since) against the growth (``--guided``) and against ``guided_refit=True``, the best segment of an edge the longest
within both bounds (the rule above: before it, arcs only, 3 instead of 4 on paracatadioptric_room and 8 instead of
10 on the walk). Good / direction within 1 deg / end points within 2 % / wrong (along no true edge, off every face;
"default" is the growth, ``--guided`` now):

* fisheye190_room (11 edges, 9 along): arcs only 4 / 6 / 5 / 3; default 4 / 6 / 6 / 3; refit 8 / 8 / 8 / 3-4.
* paracatadioptric_room (22 edges, 11 along): 4 / 7 / 6 / 1; default 4 / 7 / 6 / 2; refit 5 / 10 / 5 / 2.
* fisheye_room_walk (27 edges, 19-20 along): 10 / 16 / 11 / 18; default 10 / 16 / 11 / 20; refit 8 / 13 / 12 / 19
  (the refit turns the table's two 0.8 m edges 4 cm apart from 0.97 to 2.0 deg and the window's top from 0.48 to
  1.59 deg while it brings 9 other edges closer).
* fisheye2's board: 18 of 18; default 18; refit 17. Through bench/lines_cost.py (CPU s, points 62.9): lines 13.2 s
  (+21.1 %) arcs only, 15.1 s (+24.0 %) default, 23.7 s (+37.7 %) refit; the joint adjustment kept (points 0.8002
  -> 0.8061 px, θ(r) moved 0.022 deg) arcs only and default alike, refused with the refit (the points would go to
  1.996 px, θ(r) move 0.257 deg). So the refit stays off.

The default's end points on the rooms, per edge (kept tracks): fisheye190_room's shortfalls of 13.5 / 10.5 / 12.0 %
of the room's 6 m become 0.3 / 3.2 / 7.1 %, paracatadioptric_room's 56 / 33 / 28 % become 42 / 1 / 9 %; most
kept edges then miss the bound by direction (1.0-1.8 deg, two views of exact points), which only the refit brought
within 1 deg. The rooms' remaining losses are at detection and matching (paracatadioptric_room: 22 edges seen
twice, 14 detected in both views, 10 matched): 70 % is not reached.

``--stages`` also prints a table per room, one row per true edge (:func:`edge_loss_table`): its pixels in each view
with the arcs' mean signed offset from the true edge's image, the largest angle between its interpretation planes
in two views, the stage it is lost at (:func:`edge_loss_stage`) and the best segment's errors. ``--join`` chooses
what a line's other arcs in a view join (``LineStageOptions.join_pieces``), ``--contrast-gain`` the detection's
thresholds relative to the local contrast (``CurvedSegmentOptions.contrast_gain_max``); the numbers of both, and
what the table says about each lost edge, are in docs/lines.md ("Where the rooms' edges are lost"). ``--extent``
chooses how a segment spans its views' parts (``LineStageOptions.segment_extent``); the end points are compared with
the part of an edge two views see and with the part any view sees, and the per-edge table prints the direction
error a 0.1 px arc offset gives (:func:`two_view_direction_error`): docs/lines.md ("Segment ends").
The per-edge table also prints the direction error of the line from the edge's exact pixels through the
reconstruction's own lens and poses (:func:`true_pixel_direction_error`: their share, no image, no detector).
``--merge-tracks`` joins the tracks of one line (``LineStageOptions.merge_tracks``): docs/lines.md ("What keeps the
allowed edges from good"). ``--corner-gap`` sets ``LineStageOptions.corner_gap_px`` (segment ends joined at the
corners where two lines end, :func:`core.pipeline.lines.multi_view_lines.corner_ends`). ``--stages`` also says why
the wrong segments are wrong (:func:`wrong_segment_classes`: a wrong match of two true edges, a true edge poorly
determined, a texture line; near the epipolar plane or not) and counts the duplicates along a true edge;
``--contradicting-views`` sets ``LineStageOptions.contradicting_views`` (docs/lines.md, "The wrong segments that grow
with the views").

More views: a name ``<sample>_<N>v`` (``--only fisheye190_room_4v``) is the committed sample's lens, room and seed
rendered with N views by the current renderer (:func:`room_folder`, cached in bench/out/lines_views/), and
``--product`` runs ``omnisfm reconstruct --jobs 1`` itself on a copy of each room and scores the saved segments
(:func:`product_report`); numbers in docs/lines.md ("How far the rooms' lines get").

    .venv/bin/python bench/lines_reconstruct.py --product --only fisheye190_room_2v,fisheye190_room_4v,fisheye190_room_6v
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread, as bench/ba.py (a shared 2-core box)

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.noncentral_room import similarity_align  # noqa: E402
from core.cameras.registry import camera_from_dict  # noqa: E402
from core.features.curved_segments import CurvedSegmentOptions  # noqa: E402
from core.io.images import read_image  # noqa: E402
from core.io.project import images_in_folder, load_project, new_project  # noqa: E402
from core.pipeline.lines.multi_view_lines import (JOIN_PIECES, SEGMENT_EXTENTS, LineStageOptions,  # noqa: E402
                                                  PointAdjustment, add_project_lines, lines_of_tracks, match_arcs,
                                                  project_cameras, reconstruct_project_lines)
from core.pipeline.multi_view.sequence import SequenceOptions  # noqa: E402
from core.pipeline.multi_view.sequence_project import pairs_to_match, reconstruct_project  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions  # noqa: E402
from core.synthetic.scenes import RoomGeometry, room_segments  # noqa: E402

SAMPLES = REPO / "sample_projects"
FISHEYE2 = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
#: a true edge counts when at least two views see more than this many pixels of it
MIN_EDGE_PX = 40.0
#: direction and end-point bounds of the issue (deg; fraction of the room's largest side)
DIRECTION_DEG = 1.0
ENDPOINT_FRACTION = 0.02
#: as ``omnisfm reconstruct`` runs on images (app.cli_io.estimation_sigma: 1 px without --sigma-px)
COMMAND = SequenceOptions(two_view=TwoViewOptions(sigma_px=1.0))

#: rooms rendered with more views than the committed samples (``<sample>_<N>v``, :func:`room_folder`), cached here
#: (git-ignored) per render fingerprint
VIEWS_CACHE = REPO / "bench" / "out" / "lines_views"
#: the code that makes those images: a change to any of it renders them again
VIEWS_SOURCES = ("sample_projects/make_samples.py", "sample_projects/render_cubemap.py", "core/synthetic/render.py",
                 "core/synthetic/scenes.py")


def more_views_spec(sample: str, views: int):
    """The committed two-view sample's spec (sample_projects/make_samples.py: lens, room, seed) with ``views`` poses:
    its two poses first, then poses drawn with its seed around their middle (centre within 0.7 m horizontally and
    0.15 m vertically of it, the first pose's axes turned by a yaw of up to 45 deg about the vertical and a pitch of
    up to 5 deg), rendered by the current renderer with exact point tracks (no noise), as the samples are."""
    from dataclasses import replace

    sys.path.insert(0, str(SAMPLES))
    from make_samples import SPECS

    from core.geometry.transforms import Rigid3
    from core.synthetic import rotation_about

    spec = SPECS[sample]()
    if views < len(spec.poses):
        raise SystemExit(f"{sample} has {len(spec.poses)} views; ask for at least as many, not {views}")
    rng = np.random.default_rng(spec.seed)
    middle = np.mean([p.center for p in spec.poses], axis=0)
    poses = list(spec.poses)
    while len(poses) < views:
        yaw, pitch = np.radians(rng.uniform(-45.0, 45.0)), np.radians(rng.uniform(-5.0, 5.0))
        centre = middle + rng.uniform([-0.7, -0.15, -0.7], [0.7, 0.15, 0.7])
        axes = rotation_about([0, 1.0, 0], yaw) @ rotation_about([1.0, 0, 0], pitch) @ spec.poses[0].R.T
        poses.append(Rigid3.from_axes_and_center(axes, centre))
    return replace(spec, name=f"{sample}_{views}v", poses=tuple(poses))


def room_folder(name: str) -> Path:
    """The folder of a rendered room: a committed sample (sample_projects/NAME), or ``<sample>_<N>v`` (e.g.
    fisheye190_room_4v): that sample rendered with N views (:func:`more_views_spec`) into :data:`VIEWS_CACHE`,
    rendered once per fingerprint of the spec and of :data:`VIEWS_SOURCES` (minutes per view at the renderer's
    8 sub-pixel renders per face pixel)."""
    import hashlib

    if (SAMPLES / name / "ground_truth.json").is_file():
        return SAMPLES / name
    sample, _, views = name.rpartition("_")
    if not (views.endswith("v") and views[:-1].isdigit() and (SAMPLES / sample).is_dir()):
        raise SystemExit(f"unknown room {name!r}: a sample of sample_projects/ or <sample>_<N>v")
    spec = more_views_spec(sample, int(views[:-1]))
    h = hashlib.sha1(repr(spec).encode())
    for rel in VIEWS_SOURCES:
        h.update((REPO / rel).read_bytes())
    root = VIEWS_CACHE / f"r{h.hexdigest()[:8]}"
    if not (root / name / "ground_truth.json").is_file():
        from make_samples import build

        info = build(spec, root)
        print(f"{name}: rendered {len(spec.poses)} views, {info['tracks']} tracks, {info['seconds']:.0f} s "
              f"into {root / name}", flush=True)
    return root / name


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """s, R, t with dst ≈ s R src + t for points (N, 3): the least-squares similarity of
    bench/noncentral_room.py (Umeyama 1991), read back from the points it maps."""
    mapped = similarity_align(src, dst)
    A, *_ = np.linalg.lstsq(np.column_stack([src, np.ones(len(src))]), mapped, rcond=None)
    sR = A[:3].T
    s = float(np.cbrt(np.linalg.det(sR)))
    return s, sR / s, A[3]


@dataclass(frozen=True)
class RoomTruth:
    """The true edges (E, 6), the extent (E, 2) of the part of each seen by two views as fractions of the edge
    (NaN: not seen by two views over MIN_EDGE_PX pixels each), and the room's largest side (m); seen_any (E, 2)
    the extent of the part any of those views sees (the views that see the edge over MIN_EDGE_PX pixels)."""

    edges: np.ndarray
    visible: np.ndarray
    size_m: float
    seen_any: np.ndarray


def room_truth(folder: Path, samples: int = 400) -> RoomTruth:
    """The true edges of a rendered room sample and the part of each seen by at least two views."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges = room_segments(room)
    camera = camera_from_dict(gt["camera"])
    s = np.linspace(0.0, 1.0, samples)
    X = edges[:, None, :3] + s[None, :, None] * (edges[:, None, 3:] - edges[:, None, :3])     # (E, S, 3)
    seen = []
    for pose in gt["poses"]:
        R, t = np.array(pose["R"]), np.array(pose["t"])
        px, vis = camera.rays_to_pixels((X.reshape(-1, 3) @ R.T + t))
        px, vis = px.reshape(len(edges), samples, 2), vis.reshape(len(edges), samples)
        step = np.linalg.norm(np.diff(np.where(vis[..., None], px, 0.0), axis=1), axis=2)
        length = np.sum(np.where(vis[:, 1:] & vis[:, :-1], step, 0.0), axis=1)
        seen.append(vis & (length > MIN_EDGE_PX)[:, None])
    seen = np.array(seen)                                                                # (V, E, S)
    twice, once = seen.sum(axis=0) >= 2, seen.any(axis=0)
    interval, interval_any = np.full((len(edges), 2), np.nan), np.full((len(edges), 2), np.nan)
    for e in np.flatnonzero(twice.any(axis=1)):
        idx, any_idx = np.flatnonzero(twice[e]), np.flatnonzero(once[e])
        interval[e] = s[idx[0]], s[idx[-1]]
        interval_any[e] = s[any_idx[0]], s[any_idx[-1]]
    return RoomTruth(edges, interval, float(max(room.width, room.height, room.depth)), interval_any)


def to_truth_frame(project) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity (s, R, t) mapping the reconstruction's points onto their true 3D points."""
    gt = json.loads((Path(project.folder) / "ground_truth.json").read_text())
    true = dict(zip(gt["track_ids"], np.array(gt["points3d"])))
    rec = project.reconstruction
    keep = [k for k, tid in enumerate(rec.point_track_ids) if int(tid) in true]
    return similarity(rec.points3d[keep], np.array([true[int(rec.point_track_ids[k])] for k in keep]))


#: the part of a true edge its segment's end points are compared with (:func:`edge_errors`)
TRUE_PARTS = ("two views", "any view")


def edge_errors(segments: np.ndarray, truth: RoomTruth, part: str = "two views") -> list[dict]:
    """Per visible true edge: the best segment along it (segments (L, 6) in the truth frame): direction error
    (deg), the larger distance of its end points from the edge's line and the end-point errors against the
    part of the edge seen by two views (``part`` "two views") or by any view that sees it (``"any view"``)
    (fractions of the room size), ``segments_along`` the indices of every segment along it (within 5 deg and
    ENDPOINT_FRACTION of its line); None entries where no segment lies along it. The best
    is the longest of those within both bounds (direction, end points) when one is, else the longest: a
    segment along a parallel edge a few cm away (the window's frame, the table's 4 cm slab) does not hide the
    right one."""
    out = []
    for e in np.flatnonzero(np.isfinite(truth.visible[:, 0])):
        a, b = truth.edges[e, :3], truth.edges[e, 3:]
        d = (b - a) / np.linalg.norm(b - a)
        lo, hi = truth.visible[e] if part == "two views" else truth.seen_any[e]
        best, along = None, []
        for index, seg in enumerate(segments):
            p, q = seg[:3], seg[3:]
            u = (q - p) / np.linalg.norm(q - p)
            angle = float(np.degrees(np.arccos(min(1.0, abs(u @ d)))))
            off = max(np.linalg.norm(np.cross(p - a, d)), np.linalg.norm(np.cross(q - a, d))) / truth.size_m
            if angle > 5.0 or off > ENDPOINT_FRACTION:
                continue
            along.append(index)
            ends = sorted([(p - a) @ d, (q - a) @ d])
            length = np.linalg.norm(b - a)
            end_err = max(abs(ends[0] - lo * length), abs(ends[1] - hi * length)) / truth.size_m
            cand = {"edge": int(e), "angle_deg": angle, "offset": float(off), "endpoint": float(end_err),
                    "length_m": float(ends[1] - ends[0])}
            within = cand["angle_deg"] <= DIRECTION_DEG and cand["endpoint"] <= ENDPOINT_FRACTION
            best_within = best is not None and best["angle_deg"] <= DIRECTION_DEG \
                and best["endpoint"] <= ENDPOINT_FRACTION
            if best is None or (within, cand["length_m"]) > (best_within, best["length_m"]):
                best = cand
        out.append(dict(best or {"edge": int(e), "angle_deg": None}, segments_along=along))
    return out


def off_the_room(segments: np.ndarray, folder: Path) -> tuple[int, int]:
    """Of segments (L, 6) in the truth frame: how many lie along no true edge (direction within 5 deg, both end
    points within ENDPOINT_FRACTION of the room size of its line), and how many of those are *wrong*: not both
    end points within that distance of one of the room's six faces or the table's top (a segment along no edge
    but on a face is a line of the walls' texture: a poster's side, a parquet joint)."""
    along_none, wrong = segments_off_the_room(segments, folder)
    return int(along_none.sum()), int(wrong.sum())


def segments_off_the_room(segments: np.ndarray, folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per segment (L, 6) in the truth frame, :func:`off_the_room`'s two tests: (along no true edge (L,) bool,
    wrong (L,) bool: along no edge and off every face)."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges, h = room_segments(room), room.half_extents
    size = float(max(room.width, room.height, room.depth))
    tol = ENDPOINT_FRACTION * size
    planes = [(axis, sign * h[axis]) for axis in range(3) for sign in (-1.0, 1.0)]
    lo, hi = room.table_box()
    planes += [(1, lo[1]), (1, hi[1])]
    along_none, off = np.zeros(len(segments), bool), np.zeros(len(segments), bool)
    for m, seg in enumerate(segments):
        p, q = seg[:3], seg[3:]
        u = (q - p) / np.linalg.norm(q - p)
        along = False
        for a, b in zip(edges[:, :3], edges[:, 3:]):
            d = (b - a) / np.linalg.norm(b - a)
            if np.degrees(np.arccos(min(1.0, abs(u @ d)))) <= 5.0 and \
                    max(np.linalg.norm(np.cross(p - a, d)), np.linalg.norm(np.cross(q - a, d))) <= tol:
                along = True
                break
        if along:
            continue
        along_none[m] = True
        off[m] = not any(abs(p[axis] - c) <= tol and abs(q[axis] - c) <= tol for axis, c in planes)
    return along_none, off


#: the classes of :func:`wrong_segment_classes`
WRONG_CLASSES = ("two edges", "one edge, planes < 10 deg", "one edge", "texture, planes < 10 deg", "texture")
#: the plane angle under which :func:`wrong_segment_classes` calls a line's geometry weak
WEAK_PLANES_DEG = 10.0


def wrong_segment_classes(found, result, ends: np.ndarray, arc_line: list[np.ndarray], folder: Path,
                          errors: list[dict]) -> dict:
    """Why the wrong segments (:func:`segments_off_the_room`) are wrong, from their tracks' matched arcs
    (``found``: :func:`match_arcs`; ``result.source_index`` names each segment's track; ``arc_line`` per view the
    true edge each arc lies on, -1: none): "two edges" (arcs on two different true edges: a wrong match), "one
    edge" (every arc on a true edge is on the same one, and the segment is still off it: the line poorly
    determined), "texture" (no arc, or one, on a true edge: a line of the walls' texture or a curve); the last two
    split by the largest angle between the track's interpretation planes (under WEAK_PLANES_DEG: near the
    epipolar plane). Also the duplicates: segments along a true edge beyond the first (:func:`edge_errors`' 5 deg,
    2 %) and, of all segments, the plane angles (deg) of the good-edge ones against the wrong ones."""
    from core.pipeline.lines.multi_view_lines import _largest_plane_angle

    _, wrong = segments_off_the_room(ends, folder)
    counts = dict.fromkeys(WRONG_CLASSES, 0)
    spread = np.zeros(len(ends))
    for m in range(len(ends)):
        track = found.tracks[int(result.source_index[m])]
        normals = np.array([found.views[v].R.T @ found.views[v].normals[k] for v, k in track.items()])
        spread[m] = np.degrees(_largest_plane_angle(normals))
        if not wrong[m]:
            continue
        labels = np.array([arc_line[v][k] for v, k in track.items()])
        on = np.unique(labels[labels >= 0])
        weak = ", planes < 10 deg" if spread[m] < WEAK_PLANES_DEG else ""
        if len(on) >= 2:
            counts["two edges"] += 1
        elif np.sum(labels >= 0) >= 2:
            counts["one edge" + weak] += 1
        else:
            counts["texture" + weak] += 1
    along = np.zeros(len(ends), np.int64) - 1
    for e in errors:
        a = e.get("segments_along", [])
        along[a] = e["edge"]
    dup = sum(max(0, int(np.sum(along == e["edge"])) - 1) for e in errors)
    views = np.array([len(found.tracks[int(result.source_index[m])]) for m in range(len(ends))], np.int64)
    return {"wrong": int(wrong.sum()), "classes": counts, "duplicates": dup,
            "wrong_views": np.bincount(views[wrong], minlength=3)[2:].tolist(),
            "all_views": np.bincount(views, minlength=3)[2:].tolist(),
            "wrong_planes_deg": np.sort(spread[wrong]).round(1).tolist(),
            "median_planes_deg_wrong": float(np.median(spread[wrong])) if wrong.any() else None,
            "median_planes_deg_right": float(np.median(spread[~wrong])) if (~wrong).any() else None}


def theta_error_deg(camera, truth) -> float:
    """Largest |θ(r) - θ_true(r)| (deg) over r in [0, r_max] of the true camera (its precalibrated radii)."""
    r = np.linspace(0.0, truth.r_max, 200)
    return float(np.degrees(np.max(np.abs(camera.theta_of_r(r) - truth.theta_of_r(r)))))


def run_lines(project, result) -> tuple[object, dict, float]:
    """The line stage as ``omnisfm reconstruct`` runs it after the points (add_project_lines with the point
    adjustment of COMMAND and ``result``): (the project, RESULT.json's line keys, seconds)."""
    t0 = time.perf_counter()
    updated, doc = add_project_lines(project, adjustment=PointAdjustment.of_sequence(COMMAND, result))
    return updated, doc, time.perf_counter() - t0


def joint_lines(joint: dict, bound_px: float) -> list[str]:
    """The joint adjustment's numbers: kept or not, the points' RMS before / after, the lines' RMS against the
    points' noise bound (their RMS after the points-only adjustment)."""
    noise = (f"{joint['line_rms_px_after'] / bound_px:.2f} x the points' noise bound {bound_px:.4f} px"
             if bound_px > 1e-6 else "the points are noise-free here (no noise bound to compare with)")
    return [f"  joint adjustment kept: {joint['kept']} ({joint['reason']}); {joint['iterations']} iterations, "
            f"{joint['seconds']:.1f} s",
            f"  points RMS points-only {joint['points_rms_px_before']:.4f} px -> joint "
            f"{joint['points_rms_px_after']:.4f} px; theta(r) moved by {joint['theta_change_deg']:.3f} deg",
            f"  line RMS (poses fixed) {joint['line_rms_px_before']:.4f} px -> joint {joint['line_rms_px_after']:.4f} "
            f"px: {noise}"]


def room_report(name: str) -> None:
    """Reconstruct a copy of a rendered sample (points from its tracks), then its lines (with the joint
    adjustment); print θ(r) and the point RMS points-only against joint, and the edge scores."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / name
        shutil.copytree(room_folder(name), folder)
        project = load_project(folder)
        t0 = time.perf_counter()
        result, project = reconstruct_project(project, COMMAND)
        t_points = time.perf_counter() - t0
        updated, doc, t_lines = run_lines(project, result)
        info, joint = doc["lines"], doc["lines"]["joint"]
        truth = room_truth(room_folder(name))
        true_camera = camera_from_dict(json.loads((room_folder(name) / "ground_truth.json").read_text())["camera"])
        s, R, t = to_truth_frame(updated)
        segments = np.asarray(info["segments"], float).reshape(-1, 6)
        ends = np.concatenate([s * segments[:, :3] @ R.T + t, s * segments[:, 3:] @ R.T + t], axis=1)
        errors = edge_errors(ends, truth)
        any_errors = edge_errors(ends, truth, "any view")
    found = [e for e in errors if e["angle_deg"] is not None]
    good_any = [e for e in any_errors if e["angle_deg"] is not None and e["angle_deg"] <= DIRECTION_DEG
                and e["endpoint"] <= ENDPOINT_FRACTION]
    good = [e for e in found if e["angle_deg"] <= DIRECTION_DEG and e["endpoint"] <= ENDPOINT_FRACTION]
    angles = np.array([e["angle_deg"] for e in found]) if found else np.zeros(0)
    end_err = np.array([e["endpoint"] for e in found]) if found else np.zeros(0)
    print(f"{name}: {len(updated.images)} views, {info['lines3d']} segments, line RMS {info['rms_px']:.3f} px, "
          f"rejected {info['rejected']}; points {t_points:.1f} s, lines {t_lines:.1f} s "
          f"(+{100 * t_lines / t_points:.0f} %)")
    if "kept" in joint and "camera" in joint:
        print("\n".join(joint_lines(joint, joint["points_rms_px_before"])))
        print(f"  theta(r) error against the truth: points-only {theta_error_deg(project.calibration, true_camera):.3f}"
              f" deg, joint {theta_error_deg(camera_from_dict(joint['camera']), true_camera):.3f} deg")
    else:
        print(f"  joint adjustment: {joint}")
    print(f"  visible true edges (> {MIN_EDGE_PX:.0f} px in two views): {len(errors)}; a segment along it: "
          f"{len(found)} ({100 * len(found) / max(len(errors), 1):.0f} %); direction <= {DIRECTION_DEG} deg and end "
          f"points <= {100 * ENDPOINT_FRACTION:.0f} %: {len(good)} ({100 * len(good) / max(len(errors), 1):.0f} %); "
          f"against the part any view sees: {len(good_any)}")
    if found:
        print(f"  direction error deg: median {np.median(angles):.2f}, max {angles.max():.2f}; end-point error "
              f"(of the room's {truth.size_m:.0f} m): median {100 * np.median(end_err):.1f} %, max "
              f"{100 * end_err.max():.1f} %")


def product_report(name: str) -> dict:
    """``omnisfm reconstruct DIR --jobs 1`` (the product: points, lines, the joint adjustment) on a copy of a rendered
    room (:func:`room_folder`) in a child process; the saved project's segments against the room's true edges
    (:func:`edge_errors`, good against the part any view sees as in ``--stages``), the lines' RMS against the points'
    and the child's CPU seconds. Prints one line and returns its numbers."""
    import resource
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / name
        shutil.copytree(room_folder(name), folder)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        run = subprocess.run([sys.executable, "-m", "app.cli", "reconstruct", str(folder), "--jobs", "1", "--quiet",
                              "--out", str(folder / "RESULT.json")], cwd=REPO, capture_output=True, text=True,
                             env=dict(os.environ, PYTHONPATH=str(REPO)))
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
        if run.returncode != 0:
            print(f"{name}: omnisfm reconstruct exited {run.returncode}: {run.stderr.strip()[-400:]}", flush=True)
            return {"name": name, "exit": run.returncode}
        project = load_project(folder)
        doc = json.loads((folder / "RESULT.json").read_text())
        truth = room_truth(folder)
        s, R, t = to_truth_frame(project)
        seg = project.reconstruction.lines3d
        ends = np.concatenate([s * seg[:, :3] @ R.T + t, s * seg[:, 3:] @ R.T + t], axis=1)
        any_errors = edge_errors(ends, truth, "any view")
        allowed = two_view_direction_error(folder, np.arange(len(project.images)))
        _, wrong = off_the_room(ends, folder)
    good = [e["edge"] for e in any_errors if e["angle_deg"] is not None and e["angle_deg"] <= DIRECTION_DEG
            and e["endpoint"] <= ENDPOINT_FRACTION]
    lines = doc.get("lines", {})
    joint = lines.get("joint", {})
    row = {"name": name, "views": len(project.images), "edges": len(any_errors), "good": len(good),
           "allowed": int(sum(allowed[e["edge"]] <= DIRECTION_DEG for e in any_errors)),
           "along": sum(e["angle_deg"] is not None for e in any_errors),
           "direction_ok": sum(e["angle_deg"] is not None and e["angle_deg"] <= DIRECTION_DEG for e in any_errors),
           "segments": len(seg), "wrong": wrong, "cpu_s": cpu, "good_edges": good,
           "joint_kept": joint.get("kept"), "line_rms_px": joint.get("line_rms_px_after", lines.get("rms_px")),
           "points_rms_px": joint.get("points_rms_px_before")}
    print(f"{name} (omnisfm reconstruct --jobs 1): {row['views']} views, visible edges {row['edges']}, allowed at "
          f"{ARC_NOISE_PX} px by the best pair {row['allowed']}, a segment along {row['along']}, direction ok "
          f"{row['direction_ok']}, good {row['good']} ({100 * row['good'] / max(row['edges'], 1):.0f} %) {good}; "
          f"segments {row['segments']} ({wrong} wrong); joint kept {row['joint_kept']}, line RMS "
          f"{row['line_rms_px']} px, points RMS {row['points_rms_px']} px; CPU {cpu:.0f} s", flush=True)
    return row


def grid_lines_in_images(folder: Path = FISHEYE2) -> dict[int, tuple[np.ndarray, np.ndarray, object]]:
    """Image number -> (R_b, t_b, OCamCalib camera) of the board (bench/board_reference.py)."""
    from bench.board_reference import board_poses
    from core.io.ocamcalib import read_ocamcalib

    ocam = read_ocamcalib(folder / "calib_results.txt")
    return {k: (R, t, ocam) for k, (R, t, _) in board_poses(folder).items()}


#: candidate board lines (point, direction) in grid units, both layouts of OpenCV's corner order covered:
#: lines x = c (along y) and y = c (along x), c = -4.5 .. 4.5
GRID_LINES = ([(np.array([c, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), ("x", c)) for c in np.arange(-4.5, 5.0)]
              + [(np.array([0.0, c, 0.0]), np.array([1.0, 0.0, 0.0]), ("y", c)) for c in np.arange(-4.5, 5.0)])


def identify_grid_lines(project, tracks, boards, tol_deg: float = 0.5) -> dict[int, tuple]:
    """Line track id -> board line key ("x" or "y", c) when, in at least two of its images with a board pose, both
    end pixels' rays (OCamCalib) lie within ``tol_deg`` of that board line's interpretation plane."""
    numbers = [int(Path(im.path).stem.split("_")[-1]) for im in project.images]
    votes: dict[int, dict] = {}
    for row in tracks.obs:
        tid, image = int(row[0]), int(row[1])
        k = numbers[image]
        if k not in boards:
            continue
        R, t, ocam = boards[k]
        rays = ocam.pixels_to_rays(row[2:].reshape(2, 2))
        for P, d, key in GRID_LINES:
            n = np.cross(R @ P + t, R @ d)
            n /= np.linalg.norm(n)
            if np.all(np.degrees(np.abs(np.arcsin(rays @ n))) < tol_deg):
                votes.setdefault(tid, {}).setdefault(key, 0)
                votes[tid][key] += 1
    out = {}
    for tid, v in votes.items():
        key, count = max(v.items(), key=lambda kv: kv[1])
        if count >= 2:
            out[tid] = key
    return out


def fisheye2_report(n_images: int = 15) -> None:
    """Reconstruct a fresh folder of the fisheye2 images, then its lines (with the joint adjustment); θ(r)
    points-only and joint against OCamCalib's, and the board's grid lines among the lines."""
    from bench.colmap_side_by_side import error_stats, judged_pixels, theta_deg
    from core.io.ocamcalib import read_ocamcalib
    from core.scene.tracks import LineTracks

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "fisheye2"
        folder.mkdir()
        for k in range(1, n_images + 1):
            shutil.copy(FISHEYE2 / f"Fisheye2_{k}.jpg", folder)
        project = new_project(folder, images_in_folder(folder))
        t0 = time.perf_counter()
        result, project = reconstruct_project(project, COMMAND)
        t_points = time.perf_counter() - t0
        updated, doc, t_lines = run_lines(project, result)
    info, joint = doc["lines"], doc["lines"]["joint"]
    segments = np.asarray(info["segments"], float).reshape(-1, 6)
    row = {tid: m for m, tid in enumerate(info["track_ids"])}
    tracks = LineTracks(updated.lines.obs[np.isin(updated.lines.obs[:, 0], info["track_ids"])])
    boards = grid_lines_in_images()
    grid = identify_grid_lines(updated, tracks, boards)
    directions = {tid: (segments[row[tid], 3:] - segments[row[tid], :3]) for tid in grid}
    keys = sorted(set(grid.values()))
    print(f"fisheye2: {n_images} views, {info['lines3d']} segments, line RMS {info['rms_px']:.3f} px, rejected "
          f"{info['rejected']}; points {t_points:.1f} s, lines {t_lines:.1f} s (+{100 * t_lines / t_points:.0f} %)")
    if "camera" in joint:
        ocam = read_ocamcalib(FISHEYE2 / "calib_results.txt")
        pixels = judged_pixels(ocam)
        reference = theta_deg(ocam.pixels_to_rays(pixels))
        print("\n".join(joint_lines(joint, joint["points_rms_px_before"])))
        for label, cam in (("points-only", project.calibration), ("joint", camera_from_dict(joint["camera"]))):
            med, mx = error_stats(theta_deg(cam.pixels_to_rays(pixels)), reference)
            print(f"  theta against OCamCalib, {label}: median {med:.3f} deg, max {mx:.3f} deg")
    else:
        print(f"  joint adjustment: {joint}")
    print(f"  board grid lines reconstructed: {len(keys)} distinct of 18 ({len(grid)} segments): {keys}")
    parallel, crossing = [], []
    tids = list(grid)
    for a in range(len(tids)):
        for b in range(a + 1, len(tids)):
            da, db = directions[tids[a]], directions[tids[b]]
            ang = np.degrees(np.arccos(min(1.0, abs(da @ db) / np.linalg.norm(da) / np.linalg.norm(db))))
            (parallel if grid[tids[a]][0] == grid[tids[b]][0] else crossing).append(ang)
    if parallel:
        print(f"  parallel pairs: {len(parallel)}, angle median {np.median(parallel):.2f} deg, max "
              f"{np.max(parallel):.2f} deg")
    if crossing:
        dev = np.abs(90.0 - np.array(crossing))
        print(f"  crossing pairs: {len(crossing)}, |90 - angle| median {np.median(dev):.2f} deg, max "
              f"{dev.max():.2f} deg")


# ---- where the edges are lost, stage by stage (detection and matching) -------------------------------------
#: an arc lies on a true line when this fraction of its edge pixels lie within ON_LINE_PX pixels of the line's
#: image (the board: within ON_LINE_DEG of its interpretation plane and inside its extent)
ON_LINE_FRACTION = 0.7
ON_LINE_PX = 2.0
ON_LINE_DEG = 0.35
#: the board's 18 lines in a canonical board frame (grid units, 8 inner corners along x): 10 lines x = c
#: (c = -4.5 .. 4.5, border included) spanning y in [-3.5, 3.5] and 8 lines y = c spanning x in [-4.5, 4.5]
BOARD_LINES = ([(("x", c), np.array([c, -3.5, 0.0]), np.array([c, 3.5, 0.0])) for c in np.arange(-4.5, 5.0)]
               + [(("y", c), np.array([-4.5, c, 0.0]), np.array([4.5, c, 0.0])) for c in np.arange(-3.5, 4.0)])


@dataclass(frozen=True, eq=False)
class ViewTruth:
    """The true lines seen by one posed view: ``label(pixels)`` -> (n,) index of the true line each pixel lies on
    (-1: none); visible_px (E,) the length of each line's image inside the view field (px)."""

    label: object
    visible_px: np.ndarray


def _pixel_truth(samples_px: np.ndarray, visible: np.ndarray, tol_px: float = ON_LINE_PX) -> ViewTruth:
    """ViewTruth of lines sampled densely in the image: samples (E, S, 2) px, visible (E, S)."""
    from scipy.spatial import cKDTree

    E, S = visible.shape
    step = np.linalg.norm(np.diff(np.where(visible[..., None], samples_px, 0.0), axis=1), axis=2)
    length = np.sum(np.where(visible[:, 1:] & visible[:, :-1], step, 0.0), axis=1)
    pts = samples_px[visible]
    owner = np.repeat(np.arange(E), S).reshape(E, S)[visible]
    tree = cKDTree(pts) if len(pts) else None

    def label(pixels: np.ndarray) -> np.ndarray:
        if tree is None:
            return np.full(len(pixels), -1)
        d, k = tree.query(np.asarray(pixels, float), distance_upper_bound=tol_px)
        return np.where(np.isfinite(d), owner[np.minimum(k, len(owner) - 1)], -1)

    return ViewTruth(label, length)


def room_view_truths(folder: Path, placed: np.ndarray, samples: int = 3000) -> tuple[list[ViewTruth], list]:
    """Per posed view (project indices ``placed``) of a rendered room sample, its true edges' images through the
    renderer's camera and poses (ground_truth.json); and the edges' names."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges = room_segments(room)
    camera = camera_from_dict(gt["camera"])
    s = np.linspace(0.0, 1.0, samples)
    X = edges[:, None, :3] + s[None, :, None] * (edges[:, None, 3:] - edges[:, None, :3])
    out = []
    for k in placed:
        pose = gt["poses"][int(k)]
        R, t = np.array(pose["R"]), np.array(pose["t"])
        px, vis = camera.rays_to_pixels(X.reshape(-1, 3) @ R.T + t)
        out.append(_pixel_truth(px.reshape(len(edges), samples, 2), vis.reshape(len(edges), samples)))
    return out, [f"edge {e}" for e in range(len(edges))]


def board_view_truths(project, placed: np.ndarray, cameras: list, samples: int = 600) -> tuple[list[ViewTruth], list]:
    """Per posed view of the fisheye2 set, the board's 18 lines (:data:`BOARD_LINES`) from OpenCV's corners and
    OCamCalib's calibration (bench/board_reference.py): a pixel lies on a line when its OCamCalib ray is within
    ``ON_LINE_DEG`` of the line's interpretation plane and between its end rays; the lines' lengths in pixels
    through the project's camera. Both OpenCV corner layouts and the board turned by 180 deg are brought to one
    board frame (the one of the first view with a board pose, compared through the reconstruction's rotations),
    so a line keeps its name over the views. Views without a board pose see no line."""
    from bench.board_reference import FLIP, _grids, board_corners
    from core.features.points import to_gray8

    boards = grid_lines_in_images()
    numbers = [int(Path(project.images[int(k)].path).stem.split("_")[-1]) for k in placed]
    R_rec = project.reconstruction.rotations()[placed]
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # canonical -> layout b
    canonical: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for p, k in enumerate(numbers):
        if k not in boards:
            continue
        R, t, ocam = boards[k]
        corners = board_corners(to_gray8(read_image(project.image_path(int(placed[p])))))
        rays = ocam.pixels_to_rays(corners)
        fit = []
        for grid, M in zip(_grids(), (np.eye(3), quarter)):
            q = grid @ R.T + t
            fit.append((np.mean(np.linalg.norm(np.cross(q / np.linalg.norm(q, axis=1, keepdims=True), rays),
                                               axis=1)), M))
        canonical[p] = (R @ min(fit, key=lambda f: f[0])[1], t)
    ref = min(canonical) if canonical else None
    s = np.linspace(0.0, 1.0, samples)
    out = []
    for p in range(len(placed)):
        if p not in canonical:
            out.append(ViewTruth(lambda px: np.full(len(px), -1), np.zeros(len(BOARD_LINES))))
            continue
        R, t = canonical[p]
        # board_from_world must agree with the reference view's, up to the board turned by 180 deg
        Bp, Br = R.T @ R_rec[p], canonical[ref][0].T @ R_rec[ref]
        if np.linalg.norm(FLIP @ Bp - Br) < np.linalg.norm(Bp - Br):
            R = R @ FLIP
        ocam = boards[numbers[p]][2]
        planes, firsts, lasts, lengths = [], [], [], []
        for _, a, b in BOARD_LINES:
            A, B = R @ a + t, R @ b + t
            n = np.cross(A, B)
            planes.append(n / np.linalg.norm(n))
            firsts.append(A / np.linalg.norm(A))
            lasts.append(B / np.linalg.norm(B))
            X = A[None] + s[:, None] * (B - A)[None]
            px, vis = cameras[p].rays_to_pixels(X)
            step = np.linalg.norm(np.diff(np.where(vis[:, None], px, 0.0), axis=0), axis=1)
            lengths.append(float(np.sum(np.where(vis[1:] & vis[:-1], step, 0.0))))
        planes, firsts, lasts = np.array(planes), np.array(firsts), np.array(lasts)
        sin_tol = np.sin(np.radians(ON_LINE_DEG))

        def label(pixels, ocam=ocam, planes=planes, firsts=firsts, lasts=lasts):
            q = ocam.pixels_to_rays(np.asarray(pixels, float))
            on = np.abs(q @ planes.T) < sin_tol                                     # (n, E)
            # between the end rays: on the same side of the planes through each end ray and the normal
            inside = (np.einsum("nc,ec->ne", q, np.cross(planes, firsts)) >= 0) \
                & (np.einsum("nc,ec->ne", q, np.cross(lasts, planes)) >= 0)
            ok = on & inside
            dist = np.where(ok, np.abs(q @ planes.T), np.inf)
            return np.where(ok.any(axis=1), np.argmin(dist, axis=1), -1)

        out.append(ViewTruth(label, np.array(lengths)))
    return out, [f"{k[0]} = {k[1]:+.1f}" for k, _, _ in BOARD_LINES]


def _majority(labels: np.ndarray) -> int:
    """The true line most of ``labels`` (n,) name when at least ON_LINE_FRACTION of them do, else -1."""
    if len(labels) == 0:
        return -1
    values, counts = np.unique(labels, return_counts=True)
    best = int(np.argmax(counts))
    return int(values[best]) if values[best] >= 0 and counts[best] >= ON_LINE_FRACTION * len(labels) else -1


def stage_losses(project, truths: list[ViewTruth], options: LineStageOptions = LineStageOptions()) -> dict:
    """Per stage of the line stage (core/pipeline/lines/multi_view_lines.py) on a reconstructed project, which of
    the true lines seen over MIN_EDGE_PX pixels in two posed views survive: detected as an arc in two views,
    matched in a pair (both arcs on it), in a track (most of its arcs on it), triangulated and kept. Also the wrong
    matches (two arcs on different true lines) and the seconds of steps 1-3 and 4-6."""
    rec = project.reconstruction
    placed = np.flatnonzero(rec.pose_valid)
    cameras = [project_cameras(project)[int(k)] for k in placed]
    images = [read_image(project.image_path(int(k))) for k in placed]
    R, t = rec.rotations()[placed], rec.translations()[placed]
    t0 = time.perf_counter()
    found = match_arcs(images, cameras, R, t, options, pairs_to_match(len(placed)).keys)
    t1 = time.perf_counter()
    result = lines_of_tracks(found, cameras, R, t, options)
    t2 = time.perf_counter()
    E = len(truths[0].visible_px)
    seen = np.array([tr.visible_px > MIN_EDGE_PX for tr in truths])                        # (V, E)
    arc_line = [np.array([_majority(tr.label(px)) for px in view.pixels], np.int64)
                for view, tr in zip(found.views, truths)]
    detected = np.zeros_like(seen)
    for v, lab in enumerate(arc_line):
        detected[v, lab[lab >= 0]] = True
    detected &= seen
    matched, wrong, n_matches = np.zeros(E, bool), 0, 0
    for (i, j), m in found.matches.items():
        a, b = arc_line[i][m[:, 0]], arc_line[j][m[:, 1]]
        matched[a[(a == b) & (a >= 0)]] = True
        wrong += int(np.sum((a != b) & (a >= 0) & (b >= 0)))
        n_matches += len(m)

    def track_line(track: dict) -> int:
        return _majority(np.array([arc_line[v][k] for v, k in track.items()])) \
            if sum(arc_line[v][k] >= 0 for v, k in track.items()) >= 2 else -1

    track_lines = np.array([track_line(tr) for tr in found.tracks], np.int64)
    tracked = np.zeros(E, bool)
    tracked[track_lines[track_lines >= 0]] = True
    kept = np.zeros(E, bool)
    kl = track_lines[result.source_index] if len(result) else np.zeros(0, np.int64)
    kept[kl[kl >= 0]] = True
    target = seen.sum(axis=0) >= 2
    per_edge = {"seen": seen, "detected": detected, "matched": matched, "tracked": tracked, "kept": kept,
                "target": target, "arc_line": arc_line, "arc_pixels": [view.pixels for view in found.views],
                "found": found}
    return {"per_edge": per_edge, "lines": int(target.sum()), "view_lines": int(seen.sum()), "view_detected": int(detected.sum()),
            "detected_twice": int(np.sum(target & (detected.sum(axis=0) >= 2))),
            "matched": int(np.sum(target & matched)), "tracked": int(np.sum(target & tracked)),
            "kept": int(np.sum(target & kept)), "arcs": int(sum(len(v.normals) for v in found.views)),
            "matches": n_matches, "wrong_matches": wrong, "tracks": len(found.tracks), "kept_lines": len(result),
            "kept_on_no_line": int(np.sum(kl < 0)), "seconds_match": t1 - t0, "seconds_triangulate": t2 - t1,
            "result": result}


def reconstructed(name: str, cache: Path | None, cpu: bool = False):
    """The project of a set after the point reconstruction (``omnisfm reconstruct``'s points), saved in and
    read back from ``cache`` / name when given (the points take minutes on fisheye2), and its points' seconds
    (wall clock; with ``cpu``: the CPU seconds of this process, the features detected and matched in it, and the
    :class:`PointAdjustment` of the reconstruction as a third value)."""
    from dataclasses import asdict

    from core.io.project import save_project
    from core.parallel import SerialExecutor

    done = cache is not None and all((cache / name / f).exists() for f in
                                     ("project.json", "points_seconds.txt", "points_cpu.txt", "adjustment.json"))
    if done:
        folder = cache / name
        seconds = float((folder / ("points_cpu.txt" if cpu else "points_seconds.txt")).read_text())
        adjustment = json.loads((folder / "adjustment.json").read_text())
        adjustment = PointAdjustment(**dict(adjustment, lens_frozen=tuple(adjustment["lens_frozen"])))
        return (load_project(folder), seconds, adjustment) if cpu else (load_project(folder), seconds)
    folder = (cache / name) if cache is not None else Path(tempfile.mkdtemp()) / name
    if folder.exists():
        shutil.rmtree(folder)
    if name == "fisheye2":
        folder.mkdir(parents=True)
        for k in range(1, 16):
            shutil.copy(FISHEYE2 / f"Fisheye2_{k}.jpg", folder)
        project = new_project(folder, images_in_folder(folder))
    else:
        shutil.copytree(room_folder(name), folder)
        project = load_project(folder)
    t0, c0 = time.perf_counter(), time.process_time()
    result, project = reconstruct_project(project, COMMAND, executor=SerialExecutor())
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    adjustment = PointAdjustment.of_sequence(COMMAND, result)
    save_project(project, folder)
    (folder / "points_seconds.txt").write_text(f"{seconds:.1f}\n")
    (folder / "points_cpu.txt").write_text(f"{cpu_seconds:.1f}\n")
    (folder / "adjustment.json").write_text(json.dumps(asdict(adjustment)))
    return (project, cpu_seconds, adjustment) if cpu else (project, seconds)


def stages_report(name: str, cache: Path | None = None, options: LineStageOptions = LineStageOptions()) -> dict:
    """Print one row of the per-stage table of a set (:func:`stage_losses`) and the final score of its lines."""
    project, t_points = reconstructed(name, cache)
    placed = np.flatnonzero(project.reconstruction.pose_valid)
    if name == "fisheye2":
        truths, _ = board_view_truths(project, placed, [project_cameras(project)[int(k)] for k in placed])
    else:
        truths, _ = room_view_truths(room_folder(name), placed)
    row = stage_losses(project, truths, options)
    lines = row.pop("result")
    per_edge = row.pop("per_edge")
    if name == "fisheye2":
        final = _board_final(project, lines, truths)
    else:
        truth = room_truth(room_folder(name))
        s, R, t = to_truth_frame(project)
        ends = np.concatenate([s * lines.segments[:, :3] @ R.T + t, s * lines.segments[:, 3:] @ R.T + t], axis=1)
        all_errors = edge_errors(ends, truth)
        any_errors = edge_errors(ends, truth, "any view")
        print("\n".join(edge_loss_table(name, per_edge, all_errors, truths, placed, any_errors,
                                         true_pixel_direction_error(project, placed))))
        row["good_any_view"] = sum(1 for e in any_errors if e["angle_deg"] is not None
                                   and e["angle_deg"] <= DIRECTION_DEG and e["endpoint"] <= ENDPOINT_FRACTION)
        errors = [e for e in all_errors if e["angle_deg"] is not None]
        row["on_no_edge"], row["wrong"] = off_the_room(ends, room_folder(name))
        why = wrong_segment_classes(per_edge["found"], lines, ends, per_edge["arc_line"], room_folder(name), all_errors)
        print(f"{name}: wrong segments {why['wrong']} by class {why['classes']}; duplicates along a true edge "
              f"{why['duplicates']}; tracks of 2, 3, ... views: wrong {why['wrong_views']}, all {why['all_views']}; plane angle deg median wrong {why['median_planes_deg_wrong']}, others "
              f"{why['median_planes_deg_right']}; wrong ones' {why['wrong_planes_deg']}", flush=True)
        final = sum(1 for e in errors if e["angle_deg"] <= DIRECTION_DEG and e["endpoint"] <= ENDPOINT_FRACTION)
        row["along"] = len(errors)
        row["direction_ok"] = sum(1 for e in errors if e["angle_deg"] <= DIRECTION_DEG)
        row["ends_ok"] = sum(1 for e in errors if e["endpoint"] <= ENDPOINT_FRACTION)
    row["good"] = final
    row["points_seconds"] = t_points
    seconds = row["seconds_match"] + row["seconds_triangulate"]
    print(f"{name}: true lines seen twice {row['lines']} | per view {row['view_detected']}/{row['view_lines']} "
          f"detected | detected in 2 views {row['detected_twice']} | matched {row['matched']} | tracked "
          f"{row['tracked']} | kept {row['kept']} | good {final} "
          + (f"(a segment along it {row['along']}, direction ok {row['direction_ok']}, end points ok "
             f"{row['ends_ok']}; good against the part any view sees {row['good_any_view']}) "
             if "along" in row else "") + f"|| arcs {row['arcs']}, matches {row['matches']} "
          f"({row['wrong_matches']} wrong), tracks {row['tracks']}, lines {row['kept_lines']} "
          f"({row['kept_on_no_line']} on no true line" + (f"; segments along no true edge {row['on_no_edge']}, "
                                                            f"off every face of the room (wrong) {row['wrong']}"
                                                            if "wrong" in row else "") + f"); lines {seconds:.1f} s "
          f"(match {row['seconds_match']:.1f}) vs points {t_points:.1f} s (+{100 * seconds / t_points:.0f} %)",
          flush=True)
    return row


def edge_loss_stage(e: int, per_edge: dict, error: dict) -> str:
    """The stage at which true edge ``e`` is lost (:func:`stage_losses`' per-edge arrays, its
    :func:`edge_errors` entry): "not detected" (an arc on it in fewer than two views), "not matched", "not
    tracked", "rejected" (tracked, no kept line on it), "no segment" (kept, but no segment along it within 5 deg
    and 2 % off its line), "off" (a segment along it misses a bound) or "good"; "good by a neighbour's segment"
    when a segment of a parallel edge a few cm away (the table's two edges 4 cm apart) is within the bounds of an
    edge lost before (:func:`edge_errors` counts it as good)."""
    within = error["angle_deg"] is not None and error["angle_deg"] <= DIRECTION_DEG \
        and error["endpoint"] <= ENDPOINT_FRACTION
    lost = None
    if per_edge["detected"][:, e].sum() < 2:
        lost = "not detected"
    else:
        for stage, label in (("matched", "not matched"), ("tracked", "not tracked"), ("kept", "rejected")):
            if not per_edge[stage][e]:
                lost = label
                break
    if lost is not None:
        return "good by a neighbour's segment" if within else lost
    if error["angle_deg"] is None:
        return "no segment"
    if error["angle_deg"] > DIRECTION_DEG or error["endpoint"] > ENDPOINT_FRACTION:
        return "off"
    return "good"


def true_edge_geometry(folder: Path, placed: np.ndarray) -> tuple[object, np.ndarray, np.ndarray]:
    """The renderer's camera of a room sample and the unit normals (V, E, 3) of its true edges' interpretation
    planes in each posed view's camera frame and in the room frame."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges = room_segments(room)
    normals, world = [], []
    for k in placed:
        R, t = np.array(gt["poses"][int(k)]["R"]), np.array(gt["poses"][int(k)]["t"])
        n = np.cross(edges[:, :3] @ R.T + t, edges[:, 3:] @ R.T + t)
        normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
        world.append(normals[-1] @ R)
    return camera_from_dict(gt["camera"]), np.array(normals), np.array(world)


#: the arc offset (px) at which :func:`two_view_direction_error` asks what two views allow
ARC_NOISE_PX = 0.1


def two_view_direction_error(folder: Path, placed: np.ndarray, noise_px: float = ARC_NOISE_PX) -> np.ndarray:
    """Per true edge (E,), the direction error (deg) of the line two views give when one view's arc is off the
    edge's image by ``noise_px`` pixels at its ends, in opposite senses (its great circle turned about the middle
    ray of the part the view sees, so that its end rays move by ``noise_px`` pixels' worth of angle there, through
    the renderer's camera; an offset common to the whole arc moves the line, not its direction): a line from two
    planes (Bartoli-Sturm eq. 6) turns by about the planes' error over the sine of their angle, so edges whose
    planes cut at a few degrees turn by more than the 1 deg bound at any offset the detector can reach. The pair of
    the views that see the edge over MIN_EDGE_PX pixels whose planes cut at the largest angle, the worse of its two
    views turned (either sense); inf where fewer than two views see it."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges = room_segments(room)
    camera = camera_from_dict(gt["camera"])
    s = np.linspace(0.0, 1.0, 400)
    X = edges[:, None, :3] + s[None, :, None] * (edges[:, None, 3:] - edges[:, None, :3])          # (E, S, 3)
    true_planes, tilted_planes = [], []          # per view: world normals (E, 3) and tilted (E, 2, 3); NaN: unseen
    for k in placed:
        R, t = np.array(gt["poses"][int(k)]["R"]), np.array(gt["poses"][int(k)]["t"])
        q = X @ R.T + t
        q /= np.linalg.norm(q, axis=2, keepdims=True)
        px, vis = camera.rays_to_pixels(q.reshape(-1, 3))
        px, vis = np.asarray(px, float).reshape(len(edges), -1, 2), vis.reshape(len(edges), -1)
        step = np.linalg.norm(np.diff(np.where(vis[..., None], px, 0.0), axis=1), axis=2)
        length = np.sum(np.where(vis[:, 1:] & vis[:, :-1], step, 0.0), axis=1)
        true_n, tilted = np.full((len(edges), 3), np.nan), np.full((len(edges), 2, 3), np.nan)
        for e in np.flatnonzero(length > MIN_EDGE_PX):
            n = np.cross(q[e, 0], q[e, -1])
            n /= np.linalg.norm(n)
            seen = np.flatnonzero(vis[e])
            first, last = q[e, seen[0]], q[e, seen[-1]]
            mid = first + last
            mid /= np.linalg.norm(mid)
            half_span = 0.5 * np.arccos(np.clip(first @ last, -1.0, 1.0))
            end_px = px[e, [seen[0], seen[-1]]]
            shifted = camera.pixels_to_rays(np.repeat(end_px, 2, axis=0) + noise_px * np.tile(np.eye(2), (2, 1)))
            delta = float(np.mean(np.arccos(np.clip(np.sum(shifted * np.repeat([first, last], 2, axis=0), axis=1),
                                                    -1.0, 1.0))))               # rad per noise_px at the ends
            beta = np.arcsin(min(1.0, np.sin(delta) / max(np.sin(half_span), 1e-9)))
            true_n[e] = R.T @ n
            tilted[e] = [R.T @ (np.cos(beta) * n + sign * np.sin(beta) * np.cross(mid, n)) for sign in (1.0, -1.0)]
        true_planes.append(true_n)
        tilted_planes.append(tilted)

    def turned(tilted: np.ndarray, other: np.ndarray, d: np.ndarray) -> float:
        d2 = np.cross(tilted, other)
        return float(np.degrees(np.arccos(min(1.0, abs(d2 @ d) / np.linalg.norm(d2)))))

    out = np.full(len(edges), np.inf)
    for e in range(len(edges)):
        sees = [v for v in range(len(placed)) if np.all(np.isfinite(true_planes[v][e]))]
        pairs = [(a, b) for a in sees for b in sees if a < b]
        if not pairs:
            continue
        a, b = max(pairs, key=lambda ab: np.linalg.norm(np.cross(true_planes[ab[0]][e], true_planes[ab[1]][e])))
        d = np.cross(true_planes[a][e], true_planes[b][e])
        d /= np.linalg.norm(d)
        out[e] = max([turned(n, true_planes[b][e], d) for n in tilted_planes[a][e]]
                     + [turned(n, true_planes[a][e], d) for n in tilted_planes[b][e]])
    return out


def true_pixel_direction_error(project, placed: np.ndarray, samples: int = 200) -> np.ndarray:
    """Per true edge (E,) of a rendered room, the direction error (deg) of the line triangulated from the edge's
    exact image pixels (``samples`` per view along its image through the renderer's camera and poses, in every
    posed view that sees it over MIN_EDGE_PX pixels) with the reconstruction's own lens and poses held (QLIN2 on
    rays, then the line-only ML adjustment of the line stage): the share of the poses and the lens in a line's
    direction error, no image and no detector involved; inf where fewer than two views see the edge."""
    from core.optim.sphere_line_ba import SphereLineBAOptions, bundle_adjust_sphere_lines, ray_pixel_jacobians
    from core.solvers.sphere_line_triangulation import (RayObservations, SphereTriangulationOptions,
                                                        triangulate_lines_from_rays)

    folder = Path(project.folder)
    gt = json.loads((folder / "ground_truth.json").read_text())
    room = RoomGeometry(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in gt["room"].items()})
    edges = room_segments(room)
    true_camera = camera_from_dict(gt["camera"])
    cameras = [project_cameras(project)[int(k)] for k in placed]
    rec = project.reconstruction
    R, t = rec.rotations()[placed], rec.translations()[placed]
    _, R_truth, _ = to_truth_frame(project)
    s = np.linspace(0.0, 1.0, 2000)
    out = np.full(len(edges), np.inf)
    for e in range(len(edges)):
        X = edges[e, :3] + s[:, None] * (edges[e, 3:] - edges[e, :3])
        views, rays, jacobians = [], [], []
        for v, k in enumerate(placed):
            pose = gt["poses"][int(k)]
            px, vis = true_camera.rays_to_pixels(X @ np.array(pose["R"]).T + np.array(pose["t"]))
            px = np.asarray(px, float)[vis]
            if len(px) < 2 or np.sum(np.linalg.norm(np.diff(px, axis=0), axis=1)) <= MIN_EDGE_PX:
                continue
            q, J = ray_pixel_jacobians(cameras[v], px[np.linspace(0, len(px) - 1, samples).round().astype(int)])
            keep = np.all(np.isfinite(q), axis=1)
            views.append(np.full(int(keep.sum()), v))
            rays.append(q[keep])
            jacobians.append(J[keep])
        if len(views) < 2:
            continue
        obs = RayObservations(np.zeros(sum(len(q) for q in rays), np.int64), np.concatenate(views),
                              np.concatenate(rays), np.concatenate(jacobians))
        line = triangulate_lines_from_rays(R, t, obs, "qlin2", SphereTriangulationOptions(residual="pixel")).lines
        line = bundle_adjust_sphere_lines(R, t, obs, line, SphereLineBAOptions(refine_poses=False)).lines[0]
        d = R_truth @ line[3:]
        true_d = edges[e, 3:] - edges[e, :3]
        cos = abs(d @ true_d) / (np.linalg.norm(d) * np.linalg.norm(true_d))
        out[e] = float(np.degrees(np.arccos(min(1.0, cos))))
    return out


def edge_loss_table(name: str, per_edge: dict, errors: list[dict], truths: list[ViewTruth],
                    placed: np.ndarray, any_errors: list[dict] | None = None,
                    pose_share: np.ndarray | None = None) -> list[str]:
    """A markdown table, one row per true edge seen over MIN_EDGE_PX pixels by two views: its pixels in each
    posed view (a star: an arc lies on it there; then the mean signed pixel distance of those arcs' edge pixels to
    the true edge's image through the renderer's camera: the images' own offset, the detector being unbiased to
    0.05 px on exactly rendered edges, tests/core/features/test_curved_segments.py), the largest angle between
    the edge's interpretation planes of two views that see it (a two-view line's direction error is about the
    planes' error over the sine of that angle; the pair matching needs ``min_plane_angle_deg``), the stage it is
    lost at (:func:`edge_loss_stage`), the direction error a ARC_NOISE_PX arc offset gives
    (:func:`two_view_direction_error`), and the best segment's direction and end-point errors (the end point's
    as a percentage of the room size; with ``any_errors``, :func:`edge_errors` against the part any view sees,
    also that end-point error; with ``pose_share`` (E,), :func:`true_pixel_direction_error`, the direction error
    of the line from the edge's exact pixels through the reconstruction's lens and poses)."""
    from core.optim.sphere_line_ba import pixel_residuals

    camera, normals, world = true_edge_geometry(room_folder(name), placed)
    views = " | ".join(f"view {int(k)} px (offset)" for k in placed)
    out = [f"{name}, per edge:",
           f"| edge | {views} | plane angle deg | direction deg at {ARC_NOISE_PX} px | lost at | direction deg | "
           f"end points % | off line % |" + (" end points % (any view) |" if any_errors is not None else "")
           + (" direction deg from true pixels |" if pose_share is not None else ""),
           "|---" * (7 + len(placed) + (any_errors is not None) + (pose_share is not None)) + "|"]
    allowed = two_view_direction_error(room_folder(name), placed)
    for row, err in enumerate(errors):
        e = err["edge"]
        cells = []
        for v, tr in enumerate(truths):
            cell = f"{tr.visible_px[e]:.0f}"
            ks = np.flatnonzero(per_edge["arc_line"][v] == e)
            if per_edge["detected"][v, e] and len(ks):
                px = np.concatenate([per_edge["arc_pixels"][v][k] for k in ks]).astype(float)
                d = pixel_residuals(camera, px, np.repeat(normals[v, e][None], len(px), axis=0))
                cell += f"* ({np.mean(d):+.2f})"
            cells.append(cell)
        sees = np.flatnonzero([tr.visible_px[e] > MIN_EDGE_PX for tr in truths])
        angle = max(np.degrees(np.arcsin(min(1.0, np.linalg.norm(np.cross(world[a, e], world[b, e])))))
                    for a in sees for b in sees if a < b) if len(sees) >= 2 else 0.0
        stage = edge_loss_stage(e, per_edge, err)
        nums = (f"{err['angle_deg']:.2f} | {100 * err['endpoint']:.1f} | {100 * err['offset']:.2f}"
                if err["angle_deg"] is not None else "- | - | -")
        if any_errors is not None:
            nums += f" | {100 * any_errors[row]['endpoint']:.1f}" if any_errors[row]["angle_deg"] is not None \
                else " | -"
        if pose_share is not None:
            nums += f" | {pose_share[e]:.3f}"
        out.append(f"| {e} | {' | '.join(cells)} | {angle:.1f} | {allowed[e]:.2f} | {stage} | {nums} |")
    counts = {}
    for err in errors:
        stage = edge_loss_stage(err["edge"], per_edge, err)
        counts[stage] = counts.get(stage, 0) + 1
    out.append(f"{name}: edges by stage {counts}")
    within = [err for err in errors if allowed[err["edge"]] <= DIRECTION_DEG]
    good = [err for err in within if edge_loss_stage(err["edge"], per_edge, err).startswith("good")]
    line = (f"{name}: edges two views allow (a {ARC_NOISE_PX} px arc offset turns the line by at most "
            f"{DIRECTION_DEG} deg) {len(within)} of {len(errors)}; good among them {len(good)}")
    if any_errors is not None:
        good_any = [err for err in any_errors if allowed[err["edge"]] <= DIRECTION_DEG and err["angle_deg"] is not None
                    and err["angle_deg"] <= DIRECTION_DEG and err["endpoint"] <= ENDPOINT_FRACTION]
        line += f" ({len(good_any)} against the part any view sees)"
    out.append(line)
    return out


def _board_final(project, lines, truths: list[ViewTruth]) -> int:
    """The board lines reconstructed to the issue's bounds: a kept line is board line g when, in most of its
    views, most of its measured edge pixels (``lines.measured``, posed-view indices as ``truths``) lie on g; g counts when its directions are within 1 deg of every other counted
    parallel line's and within 1 deg of 90 deg of every crossing one's (greedy: the line off the bound with the most
    others dropped first, of those the worst off)."""
    names = {}
    for tid in range(len(lines)):
        m = lines.measured[lines.measured[:, 0] == tid]
        labels = [_majority(truths[int(v)].label(m[m[:, 1] == v, 2:])) for v in np.unique(m[:, 1])]
        lab = _majority(np.array(labels, np.int64))
        if lab >= 0:
            names[tid] = lab
    dirs = {tid: lines.segments[tid, 3:] - lines.segments[tid, :3] for tid in names}
    family = {tid: BOARD_LINES[g][0][0] for tid, g in names.items()}
    ids = list(names)
    while ids:
        worst, worst_key = None, (0, 0.0)
        for a in ids:
            errors = []
            for b in ids:
                if a == b:
                    continue
                c = abs(dirs[a] @ dirs[b]) / np.linalg.norm(dirs[a]) / np.linalg.norm(dirs[b])
                ang = np.degrees(np.arccos(min(1.0, c)))
                errors.append(ang if family[a] == family[b] else abs(90.0 - ang))
            errors = np.array(errors)
            # the line off the bound with the most others first (the worst pair's two lines share its error, so
            # its error alone would drop one of them by rounding), then the worst off
            key = (int(np.sum(errors > DIRECTION_DEG)), float(errors.max(initial=0.0)))
            if key > worst_key:
                worst, worst_key = a, key
        if worst_key[1] <= DIRECTION_DEG:
            break
        ids.remove(worst)
    return len({names[tid] for tid in ids})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="fisheye190_room,paracatadioptric_room,fisheye_room_walk,fisheye2")
    parser.add_argument("--stages", action="store_true",
                        help="where the true lines are lost, stage by stage (detection and matching)")
    parser.add_argument("--cache", type=Path, default=None,
                        help="with --stages: keep the point reconstructions in this folder and reuse them")
    parser.add_argument("--guided", action="store_true",
                        help="with --stages: the line stage with the guided support of its step 6 (guided_gap_px 12; "
                             "the default, 0, takes the segments from the arcs alone)")
    parser.add_argument("--join", choices=JOIN_PIECES, default=LineStageOptions().join_pieces,
                        help="with --stages: what a line's other arcs in a view join (LineStageOptions.join_pieces)")
    parser.add_argument("--contrast-gain", type=float, default=1.0,
                        help="with --stages: the arcs' detection with Canny's thresholds relative to the local "
                             "contrast, up to this gain (CurvedSegmentOptions.contrast_gain_max; 1: global)")
    parser.add_argument("--extent", choices=SEGMENT_EXTENTS, default=LineStageOptions().segment_extent,
                        help="with --stages: how a segment spans its views' parts (LineStageOptions.segment_extent)")
    parser.add_argument("--merge-tracks", action="store_true",
                        help="tracks of one 3D line joined over all their views (LineStageOptions.merge_tracks)")
    parser.add_argument("--corner-gap", type=float, default=LineStageOptions().corner_gap_px,
                        help="with --stages: segment ends joined where two lines end at a corner within this many "
                             "pixels (LineStageOptions.corner_gap_px; 0: off)")
    parser.add_argument("--contradicting-views", type=int, default=LineStageOptions().contradicting_views,
                        help="with --stages: a line rejected when this many views outside its track see its segment "
                             "without an edge (LineStageOptions.contradicting_views; 0: off)")
    parser.add_argument("--product", action="store_true",
                        help="rooms only: omnisfm reconstruct --jobs 1 on a copy, its saved segments scored "
                             "(product_report); names as --only, also <sample>_<N>v rendered with N views")
    parser.add_argument("--extend-tracks", action="store_true",
                        help="with --stages: tracks extended to the views where an arc of no track lies on the "
                             "line's image (LineStageOptions.extend_tracks)")
    parser.add_argument("--occluding-colour", type=float, default=LineStageOptions().occluding_colour_difference,
                        help="with --stages: the pair matching's one-sided bound for occluding edges "
                             "(LineStageOptions.occluding_colour_difference; 0: off)")
    args = parser.parse_args()
    if args.product:
        for name in args.only.split(","):
            product_report(name)
        return
    if args.stages:
        options = LineStageOptions(join_pieces=args.join, extend_tracks=args.extend_tracks, merge_tracks=args.merge_tracks,
                                   contradicting_views=args.contradicting_views,
                                   corner_gap_px=args.corner_gap, occluding_colour_difference=args.occluding_colour,
                                   segment_extent=args.extent, detection=CurvedSegmentOptions(
            min_chain_px=20, contrast_gain_max=args.contrast_gain), **(dict(guided_gap_px=12.0) if args.guided else {}))
        for name in args.only.split(","):
            stages_report(name, args.cache, options)
        return
    for name in args.only.split(","):
        if name == "fisheye2":
            fisheye2_report()
        else:
            room_report(name)


if __name__ == "__main__":
    main()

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
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.cameras.registry import camera_from_dict  # noqa: E402
from core.io.images import read_image  # noqa: E402
from core.io.project import images_in_folder, load_project, new_project  # noqa: E402
from core.pipeline.lines.multi_view_lines import LineStageOptions, reconstruct_project_lines  # noqa: E402
from core.pipeline.multi_view.sequence import SequenceOptions  # noqa: E402
from core.pipeline.multi_view.sequence_project import reconstruct_project  # noqa: E402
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


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares s, R, t with dst ≈ s R src + t for points (N, 3) (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    U, S, Vt = np.linalg.svd((dst - mu_d).T @ (src - mu_s))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.sum((src - mu_s) ** 2))
    return s, R, mu_d - s * R @ mu_s


@dataclass(frozen=True)
class RoomTruth:
    """The true edges (E, 6), the extent (E, 2) of the part of each seen by two views as fractions of the edge
    (NaN: not seen by two views over MIN_EDGE_PX pixels each), and the room's largest side (m)."""

    edges: np.ndarray
    visible: np.ndarray
    size_m: float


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
    twice = seen.sum(axis=0) >= 2
    interval = np.full((len(edges), 2), np.nan)
    for e in np.flatnonzero(twice.any(axis=1)):
        idx = np.flatnonzero(twice[e])
        interval[e] = s[idx[0]], s[idx[-1]]
    return RoomTruth(edges, interval, float(max(room.width, room.height, room.depth)))


def to_truth_frame(project) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity (s, R, t) mapping the reconstruction's points onto their true 3D points."""
    gt = json.loads((Path(project.folder) / "ground_truth.json").read_text())
    true = dict(zip(gt["track_ids"], np.array(gt["points3d"])))
    rec = project.reconstruction
    keep = [k for k, tid in enumerate(rec.point_track_ids) if int(tid) in true]
    return similarity(rec.points3d[keep], np.array([true[int(rec.point_track_ids[k])] for k in keep]))


def edge_errors(segments: np.ndarray, truth: RoomTruth) -> list[dict]:
    """Per visible true edge: the best segment along it (segments (L, 6) in the truth frame): direction error
    (deg), the larger distance of its end points from the edge's line and the end-point errors against the
    visible part of the edge (fractions of the room size); None entries where no segment lies along it."""
    out = []
    for e in np.flatnonzero(np.isfinite(truth.visible[:, 0])):
        a, b = truth.edges[e, :3], truth.edges[e, 3:]
        d = (b - a) / np.linalg.norm(b - a)
        lo, hi = truth.visible[e]
        best = None
        for seg in segments:
            p, q = seg[:3], seg[3:]
            u = (q - p) / np.linalg.norm(q - p)
            angle = float(np.degrees(np.arccos(min(1.0, abs(u @ d)))))
            off = max(np.linalg.norm(np.cross(p - a, d)), np.linalg.norm(np.cross(q - a, d))) / truth.size_m
            if angle > 5.0 or off > ENDPOINT_FRACTION:
                continue
            ends = sorted([(p - a) @ d, (q - a) @ d])
            length = np.linalg.norm(b - a)
            end_err = max(abs(ends[0] - lo * length), abs(ends[1] - hi * length)) / truth.size_m
            cand = {"edge": int(e), "angle_deg": angle, "offset": float(off), "endpoint": float(end_err),
                    "length_m": float(ends[1] - ends[0])}
            if best is None or cand["length_m"] > best["length_m"]:
                best = cand
        out.append(best or {"edge": int(e), "angle_deg": None})
    return out

"""3D line segments of posed, calibrated images: detected, matched, triangulated on the ray sphere and adjusted.

The line stage after the point reconstruction (steps 1-6 with its poses cam_from_world and lens held fixed, step 7
adjusting them with the points):

1. **Arcs.** Per image, the great-circle arcs of :func:`core.features.curved_segments.detect_great_circles`
   (edge chains inside the view field, grouped on the sphere through the calibrated camera), those of at
   least ``min_length_px`` edge pixels.
2. **Pair matching** (every pair of posed images of :func:`core.pipeline.multi_view.sequence_project.pairs_to_match`).
   An arc of view i with unit normal n (camera frame) spans the world plane (Rᵢᵀ n, n · tᵢ); two arcs of views i
   and j give the 3D line where their planes meet (Bartoli–Sturm eq. 6). A pair is a candidate when the planes
   cut at ``min_plane_angle_deg`` or more, the end rays of both arcs hit that line in front of their cameras,
   and the two arcs' intervals along it overlap by ``min_overlap`` of the shorter (the epipolar constraint on the
   sphere). Candidates are compared by the image on both sides of the candidate 3D line: at ``n_positions``
   points along the overlap the rays turned by ``side_offsets`` pixels' worth of angle to either side of the
   interpretation plane (the plane normal computed from the common 3D line, so its positive side is the same
   surface in both views) are sampled; the score is the larger of the two sides' median absolute colour
   differences (grey levels). Mutual best candidates with a score of at most ``max_colour_difference`` match.
   Then, with ``occluding_colour_difference`` > 0, among the arcs no such match holds and the candidates that
   score refused, mutual best candidates whose *smaller* side's difference is at most that bound match (an
   occluding edge, a table's against the room behind it: its near side is one surface in both views, its far side
   shows what lies behind, which parallax changes between the views).
3. **Tracks**: the matches over all pairs, the most alike first, join the tracks of their arcs unless the
   joined track would hold two arcs of one image or, in three images or more, would not lie on one 3D line (an
   arc's end rays farther than ``track_residual_px`` from the plane of the line its views' planes meet in).
4. **Triangulation** of every track from its arcs' rays (up to ``rays_per_arc`` per arc) with the poses fixed:
   QLIN2 on rays with pixel residuals (:func:`core.solvers.sphere_line_triangulation.triangulate_lines_from_rays`),
   the observations whose RMS pixel distance to the line's image exceeds ``max_residual_px`` dropped and the line
   triangulated again, then the maximum-likelihood line-only adjustment (orthonormal lines, Table 4;
   :func:`core.optim.sphere_line_ba.bundle_adjust_sphere_lines` with the poses frozen). With ``merge_tracks``
   the tracks of one line (an edge broken into two arcs in a view) are joined and triangulated again
   (:func:`merge_line_tracks`). Then the arcs of no
   track that lie on a line's image join its observation in that view (:func:`join_line_pieces`; with
   ``join_pieces="extent"``, the default, they widen the observation, with ``"rays"`` the line is adjusted again
   on their pixels too).
5. **Rejection** (counted per reason in :attr:`LineReconstruction.rejected`): ``"residual"`` fewer than two
   observations within ``max_residual_px``; ``"weak_geometry"`` the views' planes cut at less than
   ``min_plane_angle_deg`` (a line along the baseline); ``"behind_camera"`` an end ray meets the line behind its
   camera or nearly parallel to it; with ``contradicting_views``, ``"contradicted"``: that many views outside the
   track, and as many as the track holds, see the segment (step 6) without an edge there (:func:`contradicts`).
6. **Segments**: each kept observation's part of the line is its arc grown by the guided support
   (:func:`guided_extent`: the image gradient searched across the line's great circle at every half pixel, the
   runs of edge joined over gaps of at most ``guided_gap_px``; the parts of an edge the detector missed: low
   contrast, texture crossing it, its other pieces) and stopped where the line meets another kept line at a
   corner (:func:`corner_bounds`); with ``guided_refit`` the line is adjusted once more on the edge pixels of
   those parts (within ``guided_refit_px`` of its image) and the parts found again. The segment spans the views'
   parts that overlap the part seen by at least two views, an end that one view alone reaches kept unless another
   view that sees the stretch beyond its own part finds the image without an edge there (:func:`segment_extent`,
   :func:`contradicts`; ``segment_extent="seen_twice"``: the shared part alone). Two kept lines whose segments
   both end within ``corner_gap_px`` of the point where they meet end there (:func:`corner_ends`: a room's corner,
   which the arcs stop short of).
7. **Joint adjustment** (:func:`adjust_with_points`): one bundle adjustment of the project's points and the lines
   together (:func:`core.optim.sphere_line_ba.adjust_points_and_lines`: orthonormal lines, the lens, its
   view-field centre where the point adjustment freed it, and the poses shared; the point adjustment's Cauchy loss,
   gauge and squared refit on the inliers; with ``joint_line_weighting="measured"`` each edge pixel weighted by
   the lines' noise measured against the points', :class:`core.optim.sphere_line_ba.LineNoise`), then the
   segments of step 6 again. It is kept only when it converges within :data:`JOINT_MAX_ITERATIONS` and does not
   worsen the points by their own criteria (their RMS on the points-only inliers, θ(r)); else the points-only
   result stays and the step's record says why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from core.cameras.base import Camera
from core.cameras.line_images import segment_images
from core.errors import EstimationError, InputError
from core.features.curved_segments import (CurvedSegmentOptions, EdgeMap, GreatCircleArcs, detect_great_circles,
                                           edge_map)
from core.features.points import view_field_mask
from core.geometry.lines import plucker_from_planes
from core.geometry.rotations import cross
from core.geometry.sphere_lines import fit_great_circle, line_moments_in_camera, pixel_distances
from core.io.images import read_image
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.parallel import Executor, SerialExecutor
from core.optim.sphere_line_ba import (LINE_WEIGHTINGS, SphereLineBAOptions, bundle_adjust_sphere_lines,
                                       ray_pixel_jacobians)
from core.pipeline.multi_view.sequence_project import pairs_to_match
from core.scene.tracks import LineTracks
from core.solvers.sphere_line_triangulation import (RayObservations, SphereTriangulationOptions,
                                                    triangulate_lines_from_rays)

if TYPE_CHECKING:
    from core.io.image_cache import ImageCache

#: reasons a line track is rejected (keys of :attr:`LineReconstruction.rejected`)
REJECTION_REASONS = ("residual", "weak_geometry", "behind_camera", "contradicted")
#: what each reason means (module docstring, step 5), for reports
REJECTION_TEXT = {"residual": "fewer than two views within the residual bound of the line",
                  "weak_geometry": "the views' interpretation planes cut at too small an angle (a line along the "
                                   "baseline)",
                  "behind_camera": "an end ray meets the line behind its camera, nearly parallel to it, or the views "
                                   "share no part of it",
                  "contradicted": "views outside its track see the segment's place without an edge there"}


#: what the other arcs of a line in a view join (:attr:`LineStageOptions.join_pieces`, :func:`join_line_pieces`)
JOIN_PIECES = ("extent", "rays", "off")
#: how a line's segment spans its views' parts (:attr:`LineStageOptions.segment_extent`, :func:`segment_extent`)
SEGMENT_EXTENTS = ("supported", "union", "seen_twice")


@dataclass(frozen=True)
class LineStageOptions:
    """Options of the line stage (module docstring; lengths in pixels, angles in degrees), validated.
    joint_line_weighting: how step 7 weighs the edge pixels against the points
    (:data:`core.optim.sphere_line_ba.LINE_WEIGHTINGS`; "measured": by their noise measured against the points',
    :class:`core.optim.sphere_line_ba.LineNoise`; not the default, see docs/lines.md). guided_*: the guided
    support of step 6 (the largest gap along a line's image, the gradient an edge needs there, the search's half
    width across it; ``guided_gap_px`` 0, the default: the segments span the arcs alone; 12 px on the rendered rooms
    shortened the end-point shortfalls but left the edges good by the issue's bounds at 4 of 11 and 4 of 22, added a
    wrong segment on two sets, and the app's "Auto-match lines" pairs, which are arcs, no longer held the command
    line's segments to 1 px); corner_px: how near (pixels' worth
    of angle) two lines pass for a corner to stop that growth (:func:`corner_bounds`); guided_refit,
    guided_refit_px: the line adjusted again on the guided edge pixels within that distance of its image (step 6; off
    by default: it brings the rendered two-view rooms' directions within 1 deg, 4 -> 8 of 11 edges good, but on
    fisheye2 its lines pull the joint adjustment's points from 0.80 to 2.0 px, bench/lines_reconstruct.py);
    join_pieces: the arcs of no track that lie on a line's image in one of its views join that view's observation
    (:func:`join_line_pieces`, step 4; :data:`JOIN_PIECES`): "extent" (default) its extent, the segment's and the
    track's end pixels, "rays" also its rays in the line-only and the joint adjustments (not the default: on fisheye2
    the longer lines pull the joint adjustment's lens 1.3 deg and it is refused), "off" neither. extend_tracks:
    with join_pieces on, an arc of no track on a line's image in a view its track lacks extends the track to that
    view (:func:`join_line_pieces` with ``extend``) and the line is adjusted again on all its views' rays.
    segment_extent: how the segment spans its views' parts (:data:`SEGMENT_EXTENTS`, :func:`segment_extent`):
    "supported" (default) the parts that overlap the part two views share, an end one view alone reaches kept
    unless another view that sees that stretch shows no edge there (on the rendered rooms the kept edges' end points
    come within 2 % of the part the views see on most of them, docs/lines.md); "union" all of them (more wrong
    segments); "seen_twice" the shared part alone (before). merge_tracks: tracks of one 3D line (an edge broken
    into pieces in a view gives two tracks that share no arc) become one track over all their views
    (:func:`merge_line_tracks`, step 4); off by default: on the rendered rooms it removes duplicate lines (108 -> 101,
    61 -> 59, 249 -> 222) and turns the walk's edge 7 from 2.78 to 0.58 deg, but the good edges stay 4 / 4 / 11 and
    fisheye2's board loses one of its 17 good grid lines (docs/lines.md). corner_gap_px: two lines whose ends both
    lie within that many pixels' worth of angle of the point where they meet (an L or Y junction: a room's corner)
    end there (:func:`corner_ends`; 40, the shortest arc ``min_length_px``, by default: on the rendered rooms the
    arcs stop up to 35 px short of the corners; good edges 4 -> 6, 4 -> 5, 11 -> 12, the board 18 of 18, no more
    wrong segments; at 20 px 4, 5, 12, at 80 px the walk loses 2, docs/lines.md); 0: the ends of the views' parts.
    contradicting_views: a line is rejected ("contradicted") when at least that many posed views outside its track,
    and at least as many as its track holds, see its segment without an edge there (:func:`contradicts`, step 6: a
    texture line triangulated off its wall by two views whose planes cut at a few degrees; the others see empty
    wall where it would be); 0: off. occluding_colour_difference: the pair matching's second round (step 2), a
    candidate among the arcs no two-sided match holds, refused by its larger side, matched when its smaller side's
    colour difference is at most this (grey levels; 0: off): an occluding edge, whose far side differs between the
    views (8, a quarter of
    ``max_colour_difference``, by default: the one-sided matches of the rendered rooms' true edges differ by 3-7
    on their near side, those of their texture lines by 4-32; docs/lines.md)."""

    detection: CurvedSegmentOptions = field(default_factory=lambda: CurvedSegmentOptions(min_chain_px=20))
    min_length_px: int = 40
    min_plane_angle_deg: float = 4.0
    min_end_angle_deg: float = 3.0
    min_overlap: float = 0.5
    n_positions: int = 16
    side_offsets: tuple[float, ...] = (1.5, 3.0)
    max_colour_difference: float = 32.0
    occluding_colour_difference: float = 8.0
    rays_per_arc: int = 24
    max_residual_px: float = 1.5
    track_residual_px: float = 2.0
    max_pairs: int | None = None
    joint_line_weighting: str = "unit"
    guided_gap_px: float = 0.0
    guided_min_gradient: float = 20.0
    guided_window_px: float = 2.0
    corner_px: float = 3.0
    guided_refit: bool = False
    guided_refit_px: float = 1.0
    join_pieces: str = "extent"
    extend_tracks: bool = False
    segment_extent: str = "supported"
    merge_tracks: bool = False
    corner_gap_px: float = 40.0
    contradicting_views: int = 0

    def __post_init__(self) -> None:
        if self.min_length_px < self.detection.min_chain_px:
            raise InputError(f"min_length_px {self.min_length_px} is below the detection's min_chain_px "
                             f"{self.detection.min_chain_px}")
        for name in ("min_plane_angle_deg", "min_end_angle_deg"):
            if not 0 < getattr(self, name) < 90:
                raise InputError(f"{name} must be in (0, 90) degrees, got {getattr(self, name)}")
        if not 0 < self.min_overlap <= 1:
            raise InputError(f"min_overlap must be in (0, 1], got {self.min_overlap}")
        if self.n_positions < 3 or self.rays_per_arc < 4:
            raise InputError(f"n_positions must be >= 3 and rays_per_arc >= 4, got {self.n_positions}, "
                             f"{self.rays_per_arc}")
        if not self.side_offsets or min(self.side_offsets) <= 0:
            raise InputError(f"side_offsets must be positive pixel offsets, got {self.side_offsets}")
        if self.track_residual_px <= 0:
            raise InputError(f"track_residual_px must be > 0, got {self.track_residual_px}")
        if self.guided_gap_px < 0 or self.guided_min_gradient <= 0 or self.guided_window_px < 1 \
                or self.corner_px <= 0 or self.guided_refit_px <= 0:
            raise InputError(f"need guided_gap_px >= 0 (0: segments from the arcs alone), guided_min_gradient > 0 "
                             f"guided_window_px >= 1, corner_px > 0 and guided_refit_px > 0, got "
                             f"{self.guided_gap_px}, {self.guided_min_gradient}, {self.guided_window_px}, "
                             f"{self.corner_px}, {self.guided_refit_px}")
        if self.contradicting_views < 0:
            raise InputError(f"contradicting_views must be >= 0 (0: no line rejected so), got "
                             f"{self.contradicting_views}")
        if self.corner_gap_px < 0:
            raise InputError(f"corner_gap_px must be >= 0 (0: segment ends not joined at corners), got "
                             f"{self.corner_gap_px}")
        if self.segment_extent not in SEGMENT_EXTENTS:
            raise InputError(f"segment_extent must be one of {SEGMENT_EXTENTS}, got {self.segment_extent!r}")
        if self.join_pieces not in JOIN_PIECES:
            raise InputError(f"join_pieces must be one of {JOIN_PIECES}, got {self.join_pieces!r}")
        if self.joint_line_weighting not in LINE_WEIGHTINGS:
            raise InputError(f"joint_line_weighting must be one of {LINE_WEIGHTINGS}, got "
                             f"{self.joint_line_weighting!r}")
        if not 0 <= self.occluding_colour_difference <= self.max_colour_difference:
            raise InputError(f"occluding_colour_difference must be in [0, max_colour_difference "
                             f"{self.max_colour_difference}] (0: off), got {self.occluding_colour_difference}")
        if self.max_colour_difference <= 0 or self.max_residual_px <= 0:
            raise InputError(f"max_colour_difference and max_residual_px must be > 0, got "
                             f"{self.max_colour_difference}, {self.max_residual_px}")


@dataclass(frozen=True, eq=False)
class LineReconstruction:
    """The line stage's result. segments (L, 6) [X0, Y0, Z0, X1, Y1, Z1] world; lines (L, 6) unit Plücker
    (moment | direction, world); track_ids (L,) of ``tracks``; rms_px (L,) RMS pixel distance of each line's
    measured edge pixels to its image; n_views (L,); tracks: the kept observations (one arc's end pixels per
    image, rows [track_id, image, x0, y0, x1, y1]); rejected {reason: count}; arcs_per_image (n_images,);
    pair_matches {(i, j): count}; overall RMS px over every measured ray; seconds; source_index (L,) the index of
    each line's track among the candidate tracks; n_rays (L,) the measured rays of each line; measured (n, 4)
    the measured edge pixels [line (row of ``segments``), image, x, y] px behind those rays; joint: the record of
    the joint adjustment with the points (:func:`adjust_with_points`; empty: not run)."""

    segments: np.ndarray
    lines: np.ndarray
    track_ids: np.ndarray
    rms_px: np.ndarray
    n_views: np.ndarray
    tracks: LineTracks
    rejected: dict
    arcs_per_image: np.ndarray
    pair_matches: dict
    overall_rms_px: float
    n_candidate_tracks: int
    seconds: float
    source_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    n_rays: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    joint: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.segments)

    def summary(self) -> dict:
        """JSON numbers and words for RESULT.json's ``"lines"`` (counts, residuals, rejections)."""
        return {"lines3d": int(len(self)), "rms_px": float(self.overall_rms_px),
                "median_line_rms_px": float(np.median(self.rms_px)) if len(self) else 0.0,
                "views_per_line": float(np.mean(self.n_views)) if len(self) else 0.0,
                "candidate_tracks": int(self.n_candidate_tracks),
                "rejected": {k: int(v) for k, v in self.rejected.items()},
                "arcs_per_image": [int(v) for v in self.arcs_per_image],
                "pair_matches": int(sum(self.pair_matches.values())), "seconds": float(self.seconds)}


# ---- per view ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _ViewArcs:
    """The arcs of one posed view: normals/first/last (K, 3) camera frame, pixels K arrays, R, t, centre; support
    (H, W) the gradient magnitude of its image inside the view field (0 outside; None: arcs drawn by hand, no
    image) and edges its :class:`core.features.curved_segments.EdgeMap`, for the guided support of step 6."""

    normals: np.ndarray
    first: np.ndarray
    last: np.ndarray
    pixels: list
    R: np.ndarray
    t: np.ndarray
    support: np.ndarray | None = None
    edges: EdgeMap | None = None

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def world_planes(self) -> np.ndarray:
        """(K, 4) planes (Rᵀ n, n · t) of the arcs: (Rᵀ n) · X + n · t = 0 for world points X on them."""
        return np.concatenate([self.normals @ self.R, (self.normals @ self.t)[:, None]], axis=1)


def _long_arcs(arcs: GreatCircleArcs, min_length_px: int, R: np.ndarray, t: np.ndarray,
               edges: EdgeMap | None = None, support: np.ndarray | None = None) -> _ViewArcs:
    keep = np.array([len(p) >= min_length_px for p in arcs.pixels], bool) if len(arcs) else np.zeros(0, bool)
    return _ViewArcs(arcs.normals[keep].reshape(-1, 3), arcs.first_rays[keep].reshape(-1, 3),
                     arcs.last_rays[keep].reshape(-1, 3), [p for p, k in zip(arcs.pixels, keep) if k],
                     np.asarray(R, float), np.asarray(t, float), support, edges)


def posed_view_arcs(image: np.ndarray, camera: Camera, R: np.ndarray, t: np.ndarray,
                    options: LineStageOptions) -> _ViewArcs:
    """The great-circle arcs of one posed image (cam_from_world R (3, 3), t (3,)) of at least
    ``options.min_length_px`` edge pixels (module docstring, step 1), with the image's edge map and gradient
    magnitude inside the view field for the guided support of step 6 (through a project's cache:
    :func:`view_arcs_of_images`)."""
    return _detected_view_arcs(image, camera, R, t, options)[0]


def _detected_view_arcs(image, camera, R, t, options: LineStageOptions, arcs: GreatCircleArcs | None = None
                        ) -> tuple[_ViewArcs, GreatCircleArcs | None]:
    """:func:`posed_view_arcs` and the arcs it detected (None when ``arcs`` were given): a task of
    :func:`view_arcs_of_images`."""
    edges = edge_map(image, camera.view_field, options.detection)
    inside = view_field_mask(edges.edges.shape, camera.view_field, options.detection.margin_px) > 0
    detected = detect_great_circles(image, camera, options.detection, edges) if arcs is None else None
    view = _long_arcs(detected if arcs is None else arcs, options.min_length_px, R, t, edges,
                      np.where(inside, edges.magnitude, np.float32(0.0)))
    return view, detected


def view_arcs_of_images(images: list[np.ndarray], cameras: list[Camera], R: np.ndarray, t: np.ndarray,
                        options: LineStageOptions = LineStageOptions(), cache: "ImageCache | None" = None,
                        executor: Executor | None = None, reporter: Reporter = NULL_REPORTER) -> list[_ViewArcs]:
    """Step 1 for n posed images: :func:`posed_view_arcs` of each, one task per image on ``executor`` (None: in this
    process). With ``cache`` (a project's :class:`core.io.image_cache.ImageCache`) the arcs it holds for an image,
    its camera and ``options.detection`` are taken from it (the image's edge map, for step 6, is computed again),
    the others detected and stored: the same views either way."""
    n = len(images)
    executor = SerialExecutor() if executor is None else executor
    known: list = [None] * n
    if cache is not None:
        from core.io.image_cache import image_digest

        digests = [image_digest(im) for im in images]
        known = [cache.arcs(digests[k], cameras[k], options.detection) for k in range(n)]
    held = sum(a is not None for a in known)
    found = executor.map(partial(_arcs_task, options=options), [(k,) for k in range(n)],
                         [(images[k], cameras[k], R[k], t[k], known[k]) for k in range(n)], reporter,
                         f"line arcs of {n} images" + (f" ({held} from the project's cache)" if held else ""))
    for k, (_, detected) in enumerate(found):
        if cache is not None and detected is not None:
            cache.put_arcs(digests[k], cameras[k], options.detection, detected)
    return [view for view, _ in found]


def _drawn_arcs(camera: Camera, segments: np.ndarray, n_samples: int, R: np.ndarray, t: np.ndarray) -> _ViewArcs:
    """Arcs of segments drawn by hand (K, 4) [x0, y0, x1, y1] px: the great circle through the end points'
    rays, its pixels ``n_samples`` points of its image between them (:func:`core.cameras.line_images.segment_images`)."""
    seg = np.asarray(segments, float).reshape(-1, 4)
    rays = camera.pixels_to_rays(seg.reshape(-1, 2)).reshape(-1, 2, 3)
    normals = np.cross(rays[:, 0], rays[:, 1])
    norm = np.linalg.norm(normals, axis=1)
    if not (np.all(np.isfinite(rays)) and np.all(norm > 1e-12)):
        bad = int(np.flatnonzero(~np.isfinite(rays).all(axis=(1, 2)) | ~(norm > 1e-12))[0])
        raise InputError(f"line segment {seg[bad].tolist()} has an end point outside the view field or two "
                         f"end points on one ray")
    curves, visible = segment_images(camera, seg, n_samples)
    pixels = [c[m] if m.sum() >= 2 else s.reshape(2, 2) for c, m, s in zip(curves, visible, seg)]
    return _ViewArcs(normals / norm[:, None], rays[:, 0], rays[:, 1], pixels,
                     np.asarray(R, float), np.asarray(t, float))


def _end_pixels(arcs: list[tuple[int, int]], views: list[_ViewArcs], cameras: list[Camera]) -> np.ndarray:
    """:func:`arc_end_pixels` (n, 4) [x0, y0, x1, y1] of the arcs (view, arc), one camera call per view."""
    out = np.zeros((len(arcs), 4))
    by_view: dict[int, list[int]] = {}
    for p, (v, _) in enumerate(arcs):
        by_view.setdefault(int(v), []).append(p)
    for v, ps in by_view.items():
        ks = np.array([arcs[p][1] for p in ps], np.int64)
        px, _ = cameras[v].rays_to_pixels(np.stack([views[v].first[ks], views[v].last[ks]], axis=1).reshape(-1, 3))
        px = np.asarray(px, float).reshape(-1, 4)
        for row, p, k in zip(px, ps, ks):
            out[p] = row if np.all(np.isfinite(row)) else views[v].pixels[k][[0, -1]].astype(float).reshape(4)
    return out


def arc_end_pixels(view: _ViewArcs, k: int, camera: Camera) -> np.ndarray:
    """The end pixels (2, 2) of arc k of ``view``: its end rays projected (its first and last edge pixel where
    they do not project)."""
    end_px, _ = camera.rays_to_pixels(np.array([view.first[k], view.last[k]]))
    if not np.all(np.isfinite(end_px)):
        end_px = view.pixels[k][[0, -1]].astype(float)
    return np.asarray(end_px, float).reshape(2, 2)


def line_end_pixels(line: np.ndarray, view: _ViewArcs, k: int, camera: Camera) -> np.ndarray:
    """The end pixels (2, 2) of arc k of ``view`` on the image of a 3D line (6,) Plücker (world): the points of the
    line nearest its end rays, projected (as the line stage's tracks hold them); the arc's own end pixels
    (:func:`arc_end_pixels`) where they do not project."""
    origin, direction = _line_points(np.asarray(line, float))
    _, u, _ = ray_line_meeting(view.centre, np.array([view.first[k], view.last[k]]) @ view.R, origin, direction)
    q = (origin + u[:, None] * direction) @ view.R.T + view.t
    px, _ = camera.rays_to_pixels(q / np.linalg.norm(q, axis=1, keepdims=True))
    return np.asarray(px, float).reshape(2, 2) if np.all(np.isfinite(px)) else arc_end_pixels(view, k, camera)


# ---- geometry of candidate lines ------------------------------------------------------------------------
def _line_points(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point nearest the origin (..., 3) and the unit direction (..., 3) of Plücker lines (..., 6)."""
    a, b = lines[..., :3], lines[..., 3:]
    bb = np.sum(b * b, axis=-1, keepdims=True)
    return cross(b, a) / bb, b / np.sqrt(bb)


def ray_line_meeting(centres: np.ndarray, rays: np.ndarray, origins: np.ndarray,
                     directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where world rays C + s q (centres, unit rays (..., 3)) come closest to lines P + u d (origins, unit
    directions (..., 3)), broadcast: s (...) along the ray, u (...) along the line and sin² of the angle
    between them (...) (near 0: parallel, no meeting point)."""
    w0 = centres - origins
    b = np.sum(rays * directions, axis=-1)
    d = np.sum(rays * w0, axis=-1)
    e = np.sum(directions * w0, axis=-1)
    denom = 1.0 - b * b
    safe = np.where(denom > 1e-12, denom, 1.0)
    return (b * e - d) / safe, (e - b * d) / safe, denom


def _end_parameters(view: _ViewArcs, index: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                    min_sin2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parameters u (..., 2) along the lines (origins, directions (..., 3)) where the end rays of the arcs
    ``index`` (...) of ``view`` meet them, and whether both meet in front of the camera at an angle whose
    sine squared is at least ``min_sin2`` (...)."""
    ends = np.stack([view.first[index], view.last[index]], axis=-2) @ view.R          # (..., 2, 3) world
    s, u, sin2 = ray_line_meeting(view.centre, ends, origins[..., None, :], directions[..., None, :])
    ok = np.all((s > 0) & (sin2 >= min_sin2), axis=-1)
    return u, ok, s


# ---- the image on both sides of a line ---------------------------------------------------------------
def _bilinear(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Colours (N, C) float of image (H, W, C) at pixels (N, 2) (the contract's pixel convention)."""
    img = image if image.ndim == 3 else image[:, :, None]
    n, cols = len(pixels), 4096
    rows = max(1, -(-n // cols))
    mx, my = np.full(rows * cols, -1.0, np.float32), np.full(rows * cols, -1.0, np.float32)
    mx[:n], my[:n] = pixels[:, 0], pixels[:, 1]
    out = cv2.remap(img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n].astype(float)


def side_samples(image: np.ndarray, camera: Camera, R: np.ndarray, t: np.ndarray, lines: np.ndarray,
                 intervals: np.ndarray, n_positions: int, offsets_px: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The image on both sides of 3D lines seen by one view: colours (M, n_positions, 2, O, C) at ``n_positions``
    points of each line's interval (M, 2) [u0, u1] (origins and directions of :func:`_line_points`), on the
    rays turned by each offset's angle (``offsets_px`` pixels at the view field's mean angular scale) to the
    positive and the negative side of the line's interpretation plane; and a mask (M, n_positions) of the
    positions whose rays all project into the view field."""
    M = len(lines)
    origins, directions = _line_points(lines)
    s = (np.arange(n_positions) + 0.5) / n_positions
    u = intervals[:, :1] + s[None] * (intervals[:, 1:] - intervals[:, :1])              # (M, K)
    X = origins[:, None] + u[..., None] * directions[:, None]                           # (M, K, 3)
    q = X @ R.T + t
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    n = line_moments_in_camera(lines, R, t)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rad_per_px = np.radians(camera.fov_deg()) / 2.0 / camera.r_max
    off = np.tan(rad_per_px * np.asarray(offsets_px, float))                            # (O,)
    sides = np.array([1.0, -1.0])
    rays = (q[:, :, None, None, :] + (sides[:, None, None] * off[None, :, None])[None, None]
            * n[:, None, None, None, :])                                                # (M, K, 2, O, 3)
    pixels, visible = camera.rays_to_pixels(rays.reshape(-1, 3))
    pixels = np.where(np.isfinite(pixels), pixels, -1.0)
    colours = _bilinear(image, pixels).reshape(M, n_positions, 2, len(off), -1)
    visible = visible.reshape(M, n_positions, -1).all(axis=2)
    return colours, visible


def colour_differences(colours1: np.ndarray, visible1: np.ndarray, colours2: np.ndarray,
                       visible2: np.ndarray) -> np.ndarray:
    """Score (M,) of candidate lines seen in two views (:func:`side_samples`): the larger of the two sides'
    differences of :func:`side_differences`."""
    return side_differences(colours1, visible1, colours2, visible2).max(axis=1)


def side_differences(colours1: np.ndarray, visible1: np.ndarray, colours2: np.ndarray,
                     visible2: np.ndarray) -> np.ndarray:
    """Per candidate line seen in two views (:func:`side_samples`) and per side (M, 2): the median over the
    positions seen by both of the mean absolute colour difference (grey levels); inf where fewer than three
    positions are seen by both."""
    diff = np.abs(colours1 - colours2).mean(axis=(3, 4))                                 # (M, K, 2)
    both = visible1 & visible2
    diff = np.where(both[..., None], diff, np.nan)
    enough = both.sum(axis=1) >= 3
    with np.errstate(all="ignore"), _quiet_nan():
        per_side = np.nanmedian(np.where(enough[:, None, None], diff, 0.0), axis=1)     # (M, 2)
    return np.where(enough[:, None], per_side, np.inf)


class _quiet_nan:
    """Silence numpy's all-NaN slice warning inside a block."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


# ---- pair matching --------------------------------------------------------------------------------------
def match_view_pair(image1: np.ndarray, camera1: Camera, view1: _ViewArcs, image2: np.ndarray,
                    camera2: Camera, view2: _ViewArcs, options: LineStageOptions) -> np.ndarray:
    """Matched arc indices (M, 2) of two posed views (module docstring, step 2), the most alike first."""
    return scored_view_pair(image1, camera1, view1, image2, camera2, view2, options)[0]


def scored_view_pair(image1: np.ndarray, camera1: Camera, view1: _ViewArcs, image2: np.ndarray,
                     camera2: Camera, view2: _ViewArcs, options: LineStageOptions) -> tuple[np.ndarray, np.ndarray]:
    """:func:`match_view_pair`'s matches (M, 2) and their colour differences (M,) (the larger side's, grey levels,
    ascending; also for the one-sided matches of occluding edges, module docstring step 2)."""
    K1, K2 = len(view1.normals), len(view2.normals)
    none = (np.zeros((0, 2), np.int64), np.zeros(0))
    if K1 == 0 or K2 == 0:
        return none
    P1, P2 = view1.world_planes(), view2.world_planes()
    i1, i2 = np.meshgrid(np.arange(K1), np.arange(K2), indexing="ij")
    i1, i2 = i1.ravel(), i2.ravel()
    sin_planes = np.linalg.norm(np.cross(P1[i1, :3], P2[i2, :3]), axis=1)
    keep = sin_planes >= np.sin(np.radians(options.min_plane_angle_deg))
    i1, i2 = i1[keep], i2[keep]
    lines = plucker_from_planes(P1[i1], P2[i2])
    lines /= np.linalg.norm(lines, axis=1, keepdims=True)
    origins, directions = _line_points(lines)
    min_sin2 = np.sin(np.radians(options.min_end_angle_deg)) ** 2
    u1, ok1, _ = _end_parameters(view1, i1, origins, directions, min_sin2)
    u2, ok2, _ = _end_parameters(view2, i2, origins, directions, min_sin2)
    lo = np.maximum(u1.min(axis=1), u2.min(axis=1))
    hi = np.minimum(u1.max(axis=1), u2.max(axis=1))
    shorter = np.minimum(np.ptp(u1, axis=1), np.ptp(u2, axis=1))
    keep = ok1 & ok2 & (hi - lo >= options.min_overlap * shorter) & (shorter > 0)
    if not keep.any():
        return none
    i1, i2, lines = i1[keep], i2[keep], lines[keep]
    intervals = np.stack([lo[keep], hi[keep]], axis=1)
    c1, v1 = side_samples(image1, camera1, view1.R, view1.t, lines, intervals, options.n_positions,
                          options.side_offsets)
    c2, v2 = side_samples(image2, camera2, view2.R, view2.t, lines, intervals, options.n_positions,
                          options.side_offsets)
    per_side = side_differences(c1, v1, c2, v2)
    score = per_side.max(axis=1)
    two_sided = _mutual_best(i1, i2, score, score <= options.max_colour_difference, K1, K2)
    if options.occluding_colour_difference > 0:    # occluding edges, among the arcs left: one side alike
        free = ~np.isin(i1, i1[two_sided]) & ~np.isin(i2, i2[two_sided])
        near = per_side.min(axis=1)
        refused = score > options.max_colour_difference          # the far side differs: what the first round refused
        one_sided = _mutual_best(i1, i2, near, free & refused & (near <= options.occluding_colour_difference), K1, K2)
    else:
        one_sided = np.zeros(0, np.int64)
    chosen = np.concatenate([two_sided, one_sided])          # scored by their larger side's difference, ascending
    chosen = chosen[np.argsort(score[chosen], kind="stable")]
    if len(chosen) == 0:
        return none
    return np.stack([i1[chosen], i2[chosen]], axis=1).astype(np.int64), score[chosen]


def _mutual_best(i1: np.ndarray, i2: np.ndarray, score: np.ndarray, allowed: np.ndarray, K1: int, K2: int
                 ) -> np.ndarray:
    """Indices into the candidates (arcs i1, i2 (C,) of two views with K1, K2 arcs, ``score`` (C,)) of those
    ``allowed`` (C,) whose score is the lowest of both their arcs' allowed candidates."""
    idx = np.flatnonzero(allowed)
    best1 = np.full(K1, np.inf)
    np.minimum.at(best1, i1[idx], score[idx])
    best2 = np.full(K2, np.inf)
    np.minimum.at(best2, i2[idx], score[idx])
    return idx[(score[idx] == best1[i1[idx]]) & (score[idx] == best2[i2[idx]])]


# ---- tracks, triangulation, segments ---------------------------------------------------------------------
def _tracks_from_matches(views: list[_ViewArcs], matches: dict, scores: dict, tolerances: np.ndarray
                         ) -> list[dict[int, int]]:
    """Line tracks {view: arc index} of the pair matches (step 3): the matches taken the most alike first
    (``scores`` {(i, j): (M,)} colour differences), each joining the tracks of its two arcs unless the joined
    track would hold two arcs of one view, or, seen in three views or more, the 3D line its planes meet in
    (:func:`_line_of_planes`) leaves an end ray of one of its arcs farther than that view's ``tolerances`` (n,)
    (sine of the angle) from the line's interpretation plane. A wrong match between two arcs of neighbouring
    parallel lines (a board's) then stays a track of two views instead of chaining lines into one."""
    planes = [v.world_planes() for v in views]
    edges = sorted((float(sc), i, int(a), j, int(b)) for (i, j), m in matches.items()
                   for (a, b), sc in zip(m, scores[(i, j)]))
    owner: dict[tuple[int, int], int] = {}
    tracks: list[dict[int, int] | None] = []
    for _, i, a, j, b in edges:
        ta, tb = owner.get((i, a)), owner.get((j, b))
        if ta is not None and ta == tb:
            continue
        A = tracks[ta] if ta is not None else {i: a}
        B = tracks[tb] if tb is not None else {j: b}
        if any(v in B and B[v] != k for v, k in A.items()):
            continue
        joined = {**A, **B}
        if len(joined) >= 3 and not _consistent_track(joined, views, planes, tolerances):
            continue
        tracks.append(joined)
        for ref in (ta, tb):
            if ref is not None:
                tracks[ref] = None
        for v, k in joined.items():
            owner[(v, k)] = len(tracks) - 1
    return [t for t in tracks if t is not None]


def _line_of_planes(planes: np.ndarray) -> np.ndarray | None:
    """The Plücker line (6,) (moment | direction) that the world planes (k, 4) (unit normals) meet in, in the
    least-squares sense: the two smallest right singular vectors of the planes span its points; None when they
    give no finite line."""
    _, _, Vt = np.linalg.svd(planes)
    p, q = Vt[-1], Vt[-2]
    direction = p[3] * q[:3] - q[3] * p[:3]
    if not np.linalg.norm(direction) > 1e-12:
        return None
    return np.concatenate([cross(p[:3], q[:3]), direction])


def _consistent_track(track: dict[int, int], views: list[_ViewArcs], planes: list[np.ndarray],
                      tolerances: np.ndarray) -> bool:
    """Whether the arcs of a track lie on one 3D line: every arc's end rays within its view's tolerance (sine of
    the angle) of the interpretation plane of the line its planes meet in."""
    line = _line_of_planes(np.array([planes[v][k] for v, k in track.items()]))
    if line is None:
        return False
    for v, k in track.items():
        n = line_moments_in_camera(line, views[v].R, views[v].t)
        n = n / np.linalg.norm(n)
        if max(abs(n @ views[v].first[k]), abs(n @ views[v].last[k])) > tolerances[v]:
            return False
    return True


def _subsample(pixels: np.ndarray, n: int) -> np.ndarray:
    """At most n pixels (n, 2) spread over an arc's pixels (k, 2) ordered along it (by the angle about the
    chord's normal, a proxy of the order along the curve)."""
    if len(pixels) <= n:
        return pixels
    centred = pixels - pixels.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    order = np.argsort(centred @ axis)
    return pixels[order[np.linspace(0, len(pixels) - 1, n).round().astype(int)]]


def _observation_rms(lines: np.ndarray, obs: RayObservations, R: np.ndarray, t: np.ndarray,
                     pair_index: np.ndarray, n_pairs: int) -> np.ndarray:
    """RMS pixel distance (n_pairs,) of each (line, view) observation's rays to the line's image."""
    n = line_moments_in_camera(lines[obs.line], R[obs.view], t[obs.view])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = pixel_distances(obs.rays, obs.ray_jacobians, n)
    sq = np.bincount(pair_index, weights=d * d, minlength=n_pairs)
    cnt = np.bincount(pair_index, minlength=n_pairs)
    return np.sqrt(sq / np.maximum(cnt, 1))


def _arc_rays(arcs: list[tuple[int, int]], views: list[_ViewArcs], cameras: list[Camera], n_rays: int,
              cache: dict) -> None:
    """Fill ``cache`` {(view, arc): (pixels (k, 2), rays (k, 3), pixel Jacobians (k, 3, 2))} for the arcs
    (view, arc) not in it: up to ``n_rays`` pixels spread over each arc (:func:`_subsample`), their rays and
    dq/dp, one camera call per view."""
    todo: dict[int, list[int]] = {}
    for v, k in arcs:
        if (v, k) not in cache:
            todo.setdefault(v, []).append(k)
    for v, ks in todo.items():
        px = [np.asarray(_subsample(views[v].pixels[k], n_rays), float) for k in ks]
        q, J = ray_pixel_jacobians(cameras[v], np.concatenate(px))
        bounds = np.cumsum([0] + [len(p) for p in px])
        for k, p, a, b in zip(ks, px, bounds[:-1], bounds[1:]):
            cache[(v, k)] = (p, q[a:b], J[a:b])


def _ray_observations(tracks: list[dict[int, int]], views: list[_ViewArcs], cameras: list[Camera],
                      n_rays: int, cache: dict | None = None
                      ) -> tuple[RayObservations, np.ndarray, list[tuple[int, int, int]], np.ndarray]:
    """Rays of the tracks' arcs, the (track, view) observation index of each ray, the observations
    (track, view, arc) in that index order and the pixels (n, 2) of the rays; ``cache`` (:func:`_arc_rays`) keeps
    the arcs' rays for the next call."""
    pairs = [(m, v, k) for m, track in enumerate(tracks) for v, k in sorted(track.items())]
    cache = {} if cache is None else cache
    _arc_rays([(v, k) for _, v, k in pairs], views, cameras, n_rays, cache)
    arcs = [cache[(v, k)] for _, v, k in pairs]
    sizes = np.array([len(a[0]) for a in arcs], np.int64)
    index = np.repeat(np.arange(len(pairs)), sizes)
    pair_arr = np.array(pairs, np.int64).reshape(-1, 3)
    obs = RayObservations(pair_arr[index, 0], pair_arr[index, 1], np.concatenate([a[1] for a in arcs]),
                          np.concatenate([a[2] for a in arcs]))
    return obs, index, pairs, np.concatenate([a[0] for a in arcs])


def _triangulate(tracks, views, cameras, R, t, options: LineStageOptions, cache: dict | None = None):
    """(lines (M, 6), observation RMS px (n_obs,), observations [(track, view, arc)], ray observations, their
    observation index, their pixels (n, 2)) of tracks with at least two views: QLIN2 on rays; ``cache`` as
    :func:`_ray_observations`."""
    obs, index, pairs, pixels = _ray_observations(tracks, views, cameras, options.rays_per_arc, cache)
    tri = triangulate_lines_from_rays(R, t, obs, "qlin2", SphereTriangulationOptions(residual="pixel"))
    rms = _observation_rms(tri.lines, obs, R, t, index, len(pairs))
    return tri.lines, rms, pairs, obs, index, pixels


def _check_poses(n: int, cameras: list[Camera], R: np.ndarray, t: np.ndarray) -> None:
    if len(cameras) != n or R.shape != (n, 3, 3) or t.shape != (n, 3) or n < 2:
        raise InputError(f"the line stage needs n >= 2 images with a camera and a pose each, got {n} images, "
                         f"{len(cameras)} cameras, poses {R.shape}, {t.shape}")


@dataclass(frozen=True, eq=False)
class ArcTracks:
    """Steps 1-3 of the line stage: views (n,) the posed arcs of each image; matches {(i, j): (M, 2) arc indices};
    tracks: per candidate track {view: arc index}."""

    views: list
    matches: dict
    tracks: list


def _arcs_task(image_camera_pose_arcs: tuple, options: LineStageOptions) -> tuple[_ViewArcs, GreatCircleArcs | None]:
    """:func:`_detected_view_arcs` of one (image, camera, R, t, known arcs or None) (a task of
    :func:`view_arcs_of_images`)."""
    image, camera, R, t, arcs = image_camera_pose_arcs
    return _detected_view_arcs(image, camera, R, t, options, arcs)


def _pair_task(image_camera_view1: tuple, image_camera_view2: tuple, options: LineStageOptions
               ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scored_view_pair` of two (image, camera, view arcs) (a task of :func:`match_arcs`)."""
    image1, camera1, view1 = image_camera_view1
    image2, camera2, view2 = image_camera_view2
    return scored_view_pair(image1, camera1, view1, image2, camera2, view2, options)


def match_arcs(images: list[np.ndarray], cameras: list[Camera], R: np.ndarray, t: np.ndarray,
               options: LineStageOptions = LineStageOptions(), pairs: list[tuple[int, int]] | None = None,
               reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
               cache: "ImageCache | None" = None) -> ArcTracks:
    """Arcs, pair matches and line tracks of posed images (module docstring, steps 1-3); arguments as
    :func:`reconstruct_lines`. The arcs (one task per image, :func:`view_arcs_of_images`, those ``cache`` holds
    read from it) and the pair matching (one task per pair) run on ``executor`` (:mod:`core.parallel`; None: in
    this process); the tasks are deterministic and their results taken in the tasks' order, so any executor gives
    the serial result."""
    n = len(images)
    R, t = np.asarray(R, float), np.asarray(t, float)
    _check_poses(n, cameras, R, t)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)] if pairs is None else list(pairs)
    executor = SerialExecutor() if executor is None else executor
    views = view_arcs_of_images(images, cameras, R, t, options, cache, executor, SubReporter(reporter, 0.0, 0.6))
    # the pair matching reads the arcs' rays and pixels, not the edge maps of step 6: they stay in this process
    matched = executor.map(partial(_pair_task, options=options), pairs,
                           [(images[k], cameras[k], replace(views[k], support=None, edges=None)) for k in range(n)],
                           SubReporter(reporter, 0.6, 0.9), f"line matching of {len(pairs)} image pairs")
    matches, scores = {}, {}
    for (i, j), (m, sc) in zip(pairs, matched):
        if len(m):
            matches[(i, j)], scores[(i, j)] = m, sc
    tolerances = np.sin(np.array([np.radians(c.fov_deg()) / 2.0 / c.r_max for c in cameras])
                        * options.track_residual_px)
    return ArcTracks(views, matches, _tracks_from_matches(views, matches, scores, tolerances))


def reconstruct_lines(images: list[np.ndarray], cameras: list[Camera], R: np.ndarray, t: np.ndarray,
                      options: LineStageOptions = LineStageOptions(), pairs: list[tuple[int, int]] | None = None,
                      reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
                      cache: "ImageCache | None" = None) -> LineReconstruction:
    """3D line segments of posed images (module docstring).

    images: n BGR or grey arrays; cameras: n calibrated cameras (the same lens, each image's view field);
    R (n, 3, 3), t (n, 3) poses cam_from_world (fixed); pairs: the image pairs (i, j) to match (default every
    pair); executor: where the arcs and the pair matching run (:func:`match_arcs`; None: in this process); cache:
    a project's :class:`core.io.image_cache.ImageCache` of the images' arcs (None: none). Returns a
    :class:`LineReconstruction` (possibly empty); InputError for inconsistent inputs.
    """
    start = time.perf_counter()
    R, t = np.asarray(R, float), np.asarray(t, float)
    found = match_arcs(images, cameras, R, t, options, pairs, reporter, executor, cache)
    reporter.update(0.9, f"triangulating {len(found.tracks)} line tracks")
    return lines_of_tracks(found, cameras, R, t, options, start)


def lines_of_tracks(found: ArcTracks, cameras: list[Camera], R: np.ndarray, t: np.ndarray,
                    options: LineStageOptions = LineStageOptions(), start: float | None = None) -> LineReconstruction:
    """Steps 4-6 (triangulation, rejection, segments) of the tracks of :func:`match_arcs`; ``start`` the
    perf_counter time the stage's seconds count from (default now)."""
    start = time.perf_counter() if start is None else start
    return _lines_of_tracks(found.views, found.tracks, cameras, np.asarray(R, float), np.asarray(t, float), options,
                            np.array([len(v.normals) for v in found.views]),
                            {k: len(m) for k, m in found.matches.items()}, start)


def triangulate_line_tracks(cameras: list[Camera], R: np.ndarray, t: np.ndarray, tracks: list[dict],
                            options: LineStageOptions = LineStageOptions()) -> LineReconstruction:
    """3D segments of line tracks drawn by hand, as :func:`reconstruct_lines` triangulates, rejects and bounds
    its own (steps 4-6 of the module docstring). cameras (n,), R (n, 3, 3), t (n, 3) cam_from_world (fixed);
    tracks: per track {image index: end points (4,) [x0, y0, x1, y1] px}, each arc the great circle through its
    end points' rays. The result's ``source_index`` names each kept line's track in ``tracks``."""
    start = time.perf_counter()
    R, t = np.asarray(R, float), np.asarray(t, float)
    n = len(cameras)
    _check_poses(n, cameras, R, t)
    per_view: list[list[np.ndarray]] = [[] for _ in range(n)]
    arc_tracks: list[dict[int, int]] = []
    for track in tracks:
        if len(track) < 2:
            raise InputError(f"a line track needs end points in two posed images, got images {sorted(track)}")
        arc_tracks.append({})
        for v, seg in sorted(track.items()):
            if not 0 <= int(v) < n:
                raise InputError(f"line track observation in image {v}: there are {n} posed images")
            arc_tracks[-1][int(v)] = len(per_view[v])
            per_view[v].append(np.asarray(seg, float).reshape(4))
    views = [_drawn_arcs(cameras[v], np.array(per_view[v]).reshape(-1, 4), options.rays_per_arc, R[v], t[v])
             for v in range(n)]
    return _lines_of_tracks(views, arc_tracks, cameras, R, t, options, np.zeros(n, np.int64), {}, start)


def _lines_of_tracks(views, tracks, cameras, R, t, options: LineStageOptions, arcs_per_image: np.ndarray,
                     pair_matches: dict, start: float) -> LineReconstruction:
    """Triangulation, rejection and segments of the tracks ({view: arc} over ``views``; module docstring,
    steps 4-6)."""
    rejected = dict.fromkeys(REJECTION_REASONS, 0)
    empty = LineReconstruction(np.zeros((0, 6)), np.zeros((0, 6)), np.zeros(0, np.int64), np.zeros(0),
                               np.zeros(0, np.int64), LineTracks.empty(), rejected, arcs_per_image, pair_matches,
                               0.0, len(tracks), 0.0)
    source = np.arange(len(tracks))
    if not tracks:
        return _with_seconds(empty, start)
    owned = {(v, k) for track in tracks for v, k in track.items()}      # the candidates' arcs join no other line
    cache: dict = {}
    for _ in range(2):                       # triangulate, drop the observations off the line, again
        lines, rms, obs_pairs, _, _, _ = _triangulate(tracks, views, cameras, R, t, options, cache)
        kept: list[dict[int, int]] = [{} for _ in tracks]
        for (m, v, k), e in zip(obs_pairs, rms):
            if e <= options.max_residual_px:
                kept[m][v] = k
        consistent = [len(k) >= 2 for k in kept]
        rejected["residual"] += int(np.sum(~np.asarray(consistent)))
        changed = any(len(a) != len(b) for a, b in zip(kept, tracks))
        tracks = [k for k, ok in zip(kept, consistent) if ok]
        source = source[np.asarray(consistent, bool)]
        if not tracks:
            return _with_seconds(replace_rejected(empty, rejected), start)
        if not changed:
            break
    lines, rms, obs_pairs, obs, index, pixels = _triangulate(tracks, views, cameras, R, t, options, cache)
    lines = bundle_adjust_sphere_lines(R, t, obs, lines, SphereLineBAOptions(refine_poses=False)).lines
    if options.merge_tracks:
        groups, released = merge_line_tracks(tracks, lines, R, t, cache, options.max_residual_px)
        if released or len(groups) < len(tracks):
            owned -= released                        # an edge's other pieces, free to join its merged line
            tracks = [merged for merged, _ in groups]
            source = source[[first for _, first in groups]]
            lines, rms, obs_pairs, obs, index, pixels = _triangulate(tracks, views, cameras, R, t, options, cache)
            lines = bundle_adjust_sphere_lines(R, t, obs, lines, SphereLineBAOptions(refine_poses=False)).lines
    if options.join_pieces != "off":                 # on the line its planes meet in, as the app's pairs do
        planes = [v.world_planes() for v in views]
        of_planes = [_line_of_planes(np.array([planes[v][k] for v, k in track.items()])) for track in tracks]
        joined_views, joined_tracks, joined = join_line_pieces(
            views, tracks, np.array([line if p is None else p / np.linalg.norm(p) for line, p in zip(lines, of_planes)]),
            cameras, options, owned, extend=options.extend_tracks)
        if joined:
            extended = any(v not in old for old, new in zip(tracks, joined_tracks) for v in new)
            if options.join_pieces == "extent":      # the observations' rays stay those of the matched arcs
                for old, new in zip(tracks, joined_tracks):
                    for v, k in new.items():
                        if v in old and k != old[v]:
                            cache[(v, k)] = cache[(v, old[v])]
            views, tracks = joined_views, joined_tracks
            obs, index, obs_pairs, pixels = _ray_observations(tracks, views, cameras, options.rays_per_arc, cache)
            if options.join_pieces == "rays" or extended:    # new rays: the lines adjusted on them
                lines = bundle_adjust_sphere_lines(R, t, obs, lines, SphereLineBAOptions(refine_poses=False)).lines
    rms = _observation_rms(lines, obs, R, t, index, len(obs_pairs))
    min_sin2 = np.sin(np.radians(options.min_end_angle_deg)) ** 2
    rad_per_px = float(np.mean([np.radians(c.fov_deg()) / 2.0 / c.r_max for c in cameras]))
    centres = [[views[v].centre for v in sorted(track)] for track in tracks]
    for refit in range(2 if options.guided_refit else 1):
        origins, directions = _line_points(lines)
        front, normals = np.ones(len(tracks), bool), [[] for _ in tracks]
        arc_intervals, guided_intervals, guided_pixels = [[] for _ in tracks], [[] for _ in tracks], []
        for (m, v, k) in obs_pairs:
            u, ok, _ = _end_parameters(views[v], np.array([k]), origins[m:m + 1], directions[m:m + 1], min_sin2)
            front[m] &= bool(ok[0])
            arc_intervals[m].append((float(u.min()), float(u.max())))
            ends_g, px_g = guided_extent(lines[m], views[v], k, cameras[v], options)
            _, u, _ = ray_line_meeting(views[v].centre, ends_g @ views[v].R, origins[m], directions[m])
            guided_intervals[m].append((float(min(u.min(), arc_intervals[m][-1][0])),
                                        float(max(u.max(), arc_intervals[m][-1][1]))))
            guided_pixels.append(px_g)
            normals[m].append(views[v].R.T @ views[v].normals[k])
        arc_lo, arc_hi = np.array([seen_twice(np.array(iv)) for iv in arc_intervals]).T
        spread = np.array([_largest_plane_angle(np.array(ns)) for ns in normals])
        strong = spread >= np.radians(options.min_plane_angle_deg)
        good = strong & front & (arc_hi > arc_lo)
        depth = np.array([min(np.linalg.norm(c - origins[m] - 0.5 * (arc_lo[m] + arc_hi[m]) * directions[m])
                              for c in centres[m]) if good[m] else 0.0 for m in range(len(tracks))])
        cut_lo, cut_hi = corner_bounds(origins, directions, np.array([seen_twice(np.array(iv)) for iv in
                                                                       guided_intervals]),
                                       np.stack([arc_lo, arc_hi], 1), good,
                                       np.tan(options.corner_px * rad_per_px) * depth)
        intervals = [[(min(a0, max(a, cut_lo[m])), max(b0, min(b, cut_hi[m])))
                      for (a0, b0), (a, b) in zip(arc_intervals[m], guided_intervals[m])] for m in range(len(tracks))]
        flat = [iv for m in range(len(tracks)) for iv in intervals[m]]
        if refit == 0 and options.guided_refit:      # the line adjusted again on the edge pixels of its parts
            obs, index, pixels = _guided_observations(obs_pairs, flat, guided_pixels, views, cameras, lines, cache,
                                                      2 * options.rays_per_arc, options.guided_refit_px)
            lines = bundle_adjust_sphere_lines(R, t, obs, lines, SphereLineBAOptions(refine_poses=False)).lines
    rejected["weak_geometry"] += int(np.sum(~strong))
    rejected["behind_camera"] += int(np.sum(strong & ~front))
    rejected["behind_camera"] += int(np.sum(strong & front & ~(arc_hi > arc_lo)))
    obs_views = [[] for _ in tracks]
    for (m, v, _) in obs_pairs:
        obs_views[m].append(v)

    def extent_of(m: int) -> tuple[float, float]:
        def contradicted(p: int, a: float, b: float) -> bool:
            v = obs_views[m][p]
            return contradicts(lines[m], views[v], cameras[v], a, b, options)

        return segment_extent(np.array(intervals[m]), options.segment_extent, contradicted) if good[m] \
            else seen_twice(np.array(intervals[m]))

    lo, hi = np.array([extent_of(m) for m in range(len(tracks))]).reshape(-1, 2).T
    if options.corner_gap_px > 0:                   # the ends joined at the corners where two lines end
        lo, hi = corner_ends(origins, directions, lo, hi, good, np.tan(options.corner_px * rad_per_px) * depth,
                             np.tan(options.corner_gap_px * rad_per_px) * depth)
    if options.contradicting_views > 0:              # the views outside a track that see its segment without edge
        against = np.array([sum(contradicts(lines[m], views[v], cameras[v], lo[m], hi[m], options)
                                for v in range(len(views)) if v not in tracks[m]) if good[m] and hi[m] > lo[m]
                            else 0 for m in range(len(tracks))], np.int64).reshape(-1)
        contradicted = (against >= options.contradicting_views) & (against >= [len(track) for track in tracks])
        rejected["contradicted"] += int(np.sum(contradicted))
        good = good & ~contradicted
    extents = []                                     # the end rays (2, 3) camera frame of each observation's part
    for (m, v, _), (a, b) in zip(obs_pairs, flat):
        X = origins[m] + np.array([a, b])[:, None] * directions[m]
        q = X @ views[v].R.T + views[v].t
        extents.append(q / np.linalg.norm(q, axis=1, keepdims=True))
    keep_idx = np.flatnonzero(good)
    segments = np.concatenate([origins + lo[:, None] * directions, origins + hi[:, None] * directions], axis=1)
    row_of = np.full(len(tracks), -1, np.int64)
    row_of[keep_idx] = np.arange(len(keep_idx))
    pair_arr = np.array(obs_pairs, np.int64).reshape(-1, 3)
    kept_pairs = np.flatnonzero(row_of[pair_arr[:, 0]] >= 0)
    kept_pairs = kept_pairs[np.argsort(row_of[pair_arr[kept_pairs, 0]], kind="stable")]
    ends = _end_pixels([tuple(pair_arr[p, 1:]) for p in kept_pairs], views, cameras)
    for row, p in enumerate(kept_pairs):             # the guided extents' end pixels where they project
        px, _ = cameras[pair_arr[p, 1]].rays_to_pixels(extents[p])
        if np.all(np.isfinite(px)):
            ends[row] = np.asarray(px, float).reshape(4)
    rows = np.column_stack([row_of[pair_arr[kept_pairs, 0]], pair_arr[kept_pairs, 1], ends]) if len(kept_pairs) \
        else np.zeros((0, 6))
    n = line_moments_in_camera(lines[obs.line], R[obs.view], t[obs.view])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    distances = pixel_distances(obs.rays, obs.ray_jacobians, n)            # rays in the order of their lines
    bounds = np.searchsorted(obs.line, np.arange(len(tracks) + 1))
    line_rms = [float(np.sqrt(np.mean(distances[bounds[m]:bounds[m + 1]] ** 2))) for m in keep_idx]
    n_views = np.bincount(pair_arr[:, 0], minlength=len(tracks))[keep_idx]
    n_rays = np.diff(bounds)[keep_idx]
    overall = float(np.sqrt(np.mean(distances[row_of[obs.line] >= 0] ** 2))) if len(keep_idx) else 0.0
    on_kept = row_of[obs.line] >= 0
    measured = np.column_stack([row_of[obs.line][on_kept], obs.view[on_kept], pixels[on_kept]]).astype(float)
    return LineReconstruction(segments[keep_idx], lines[keep_idx], np.arange(len(keep_idx), dtype=np.int64),
                              np.array(line_rms), np.array(n_views, np.int64),
                              LineTracks(np.array(rows, float).reshape(-1, 6)), rejected, arcs_per_image,
                              pair_matches, overall, empty.n_candidate_tracks, time.perf_counter() - start,
                              source[keep_idx], np.array(n_rays, np.int64), measured)


#: the largest angle (deg) between the directions of two lines :func:`merge_line_tracks` tries to join
MERGE_DIRECTION_DEG = 5.0
#: how far (in units of ``max_residual_px``, RMS) the arcs of one track may lie from the other track's line for
#: :func:`merge_line_tracks` to try the joined line (each line of a few views can be a few pixels off the other's)
MERGE_SEARCH_FACTOR = 8.0


def _pieces_rms(track: dict[int, int], line: np.ndarray, R: np.ndarray, t: np.ndarray, cache: dict) -> np.ndarray:
    """RMS and largest pixel distance (k, 2) of the rays of each observation of ``track`` (``cache`` of
    :func:`_arc_rays`) to the image of ``line`` (6,)."""
    out = []
    for v, k in track.items():
        _, rays, J = cache[(v, k)]
        n = line_moments_in_camera(line, R[v], t[v])
        d = np.abs(pixel_distances(rays, J, np.broadcast_to(n / np.linalg.norm(n), rays.shape)))
        out.append((np.sqrt(np.mean(d * d)), d.max()))
    return np.array(out).reshape(-1, 2)


def merge_line_tracks(tracks: list[dict[int, int]], lines: np.ndarray, R: np.ndarray, t: np.ndarray, cache: dict,
                      max_residual_px: float) -> tuple[list[tuple[dict[int, int], int]], set[tuple[int, int]]]:
    """Tracks of one 3D line joined (step 4): an edge that a junction or texture breaks into two arcs in a view
    gives two tracks (a track holds one arc per view) which share no arc, so the pair matches cannot chain them,
    and each line is triangulated from a part of the views that see it. Tracks a and b (lines (M, 6) unit
    Plücker, poses R (V, 3, 3), t (V, 3) cam_from_world, rays in ``cache`` of :func:`_arc_rays`) are one line
    when one line fits the arcs of both as step 4 requires of a track's: the line QLIN2 triangulates from all
    their rays (both arcs of a view they share) has every observation within ``max_residual_px`` RMS and twice
    that at most. Tried for the pairs whose directions are within :data:`MERGE_DIRECTION_DEG` and whose arcs lie
    within :data:`MERGE_SEARCH_FACTOR` times the bound of each other's line. Joined tracks (connected components)
    take the views of all; in a view two of them hold, the arc of the track with the most views stays and the
    other is released (it joins the line as a piece, :func:`join_line_pieces`).

    Returns (merged track, index of its first member in ``tracks``) per component in the order of their first
    members, and the released (view, arc)."""
    M = len(tracks)
    _, directions = _line_points(lines)
    near = np.abs(directions @ directions.T) >= np.cos(np.radians(MERGE_DIRECTION_DEG))
    loose = MERGE_SEARCH_FACTOR * max_residual_px
    candidates = [(int(a), int(b)) for a, b in zip(*np.nonzero(np.triu(near, 1)))
                  if np.all(_pieces_rms(tracks[a], lines[b], R, t, cache)[:, 0] <= loose)
                  and np.all(_pieces_rms(tracks[b], lines[a], R, t, cache)[:, 0] <= loose)]
    accepted = []
    if candidates:                                   # one QLIN2 over all candidate pairs, each pair one line
        arcs = [[(v, k) for track in (tracks[a], tracks[b]) for v, k in track.items()] for a, b in candidates]
        sizes = [[len(cache[arc][1]) for arc in pair] for pair in arcs]
        obs = RayObservations(np.repeat(np.arange(len(arcs)), [sum(sz) for sz in sizes]),
                              np.concatenate([np.repeat([v for v, _ in pair], sz) for pair, sz in zip(arcs, sizes)]),
                              np.concatenate([cache[arc][1] for pair in arcs for arc in pair]),
                              np.concatenate([cache[arc][2] for pair in arcs for arc in pair]))
        joint = triangulate_lines_from_rays(R, t, obs, "qlin2", SphereTriangulationOptions(residual="pixel")).lines
        for c, (a, b) in enumerate(candidates):
            errors = np.concatenate([_pieces_rms(tracks[m], joint[c], R, t, cache) for m in (a, b)])
            if np.all(errors[:, 0] <= max_residual_px) and np.all(errors[:, 1] <= 2.0 * max_residual_px):
                accepted.append((a, b))
    pairs = np.array(accepted, dtype=np.int64).reshape(-1, 2)
    link = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(M, M))
    labels = connected_components(link, directed=False)[1]
    members: dict[int, list[int]] = {}
    for m in range(M):                       # keyed by the label, listed from the first member on
        members.setdefault(int(labels[m]), []).append(m)
    groups, released = [], set()
    for group in sorted(members.values()):
        first = group[0]
        merged: dict[int, int] = {}
        for m in sorted(group, key=lambda m: (-len(tracks[m]), m)):
            for v, k in tracks[m].items():
                if v not in merged:
                    merged[v] = k
                elif merged[v] != k:
                    released.add((v, k))
        groups.append((merged, first))
    return groups, released


def join_line_pieces(views: list[_ViewArcs], tracks: list[dict[int, int]], lines: np.ndarray, cameras: list[Camera],
                     options: LineStageOptions, owned: set[tuple[int, int]] | None = None, extend: bool = False
                     ) -> tuple[list[_ViewArcs], list[dict[int, int]], int]:
    """The other pieces of each line in the views that see it (step 4): an edge that texture, a junction or a
    low-contrast stretch breaks into several arcs is matched through one of them, and its other arcs belong to no
    track. Every arc of a detected view (not drawn by hand) that is in no track joins the observation of the line
    (L, 6) of ``tracks`` in that view whose image it lies on: the RMS pixel distance of its rays
    (``rays_per_arc`` spread over it) to the image of the line (the great circle of its interpretation plane,
    Bartoli-Sturm eq. 7 on the sphere) at most ``max_residual_px`` and the largest at most twice that, and its
    end rays meeting the line in front of the camera (``min_end_angle_deg``); of several lines, the nearest.
    The observation becomes one arc: the pieces' edge pixels, their great circle refitted (total least
    squares), the extreme end rays along the line (in the order of the matched arc's). ``owned``: the (view, arc)
    that may not join (default: those of ``tracks``; the line stage passes its candidate tracks', rejected ones
    included, as the app's pair matching owns every matched arc). ``extend``: the arcs that lie on the image of a
    line in a view its track does not hold become that view's observation of it (the track extended to every view
    that sees the line as an arc, also views whose planes cut the track's at less than ``min_plane_angle_deg``,
    which no pair match can add; the pieces of one line in such a view make one arc, ordered along the line).
    Returns the views with the joined arcs appended, the tracks pointing at them and how many pieces joined."""
    owned = {(v, k) for track in tracks for v, k in track.items()} if owned is None else owned
    origins, directions = _line_points(lines)
    min_sin2 = np.sin(np.radians(options.min_end_angle_deg)) ** 2
    new_views, new_tracks, joined = list(views), [dict(track) for track in tracks], 0
    for v, view in enumerate(views):
        members = np.array([m for m, track in enumerate(tracks) if extend or v in track], np.int64)
        free = np.array([k for k in range(len(view.normals)) if (v, k) not in owned], np.int64)
        if view.edges is None or len(members) == 0 or len(free) == 0:
            continue
        px = [np.asarray(_subsample(view.pixels[k], options.rays_per_arc), float) for k in free]
        q, J = ray_pixel_jacobians(cameras[v], np.concatenate(px))
        arc_of = np.repeat(np.arange(len(free)), [len(p) for p in px])
        n = line_moments_in_camera(lines[members], view.R, view.t)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d = (q @ n.T) / np.maximum(np.linalg.norm(np.einsum("rck,lc->rlk", J, n), axis=2), 1e-300)   # (rays, L)
        d = np.where(np.isfinite(d), d, np.inf)
        ssq = np.zeros((len(free), len(members)))
        np.add.at(ssq, arc_of, d * d)
        largest = np.zeros((len(free), len(members)))
        np.maximum.at(largest, arc_of, np.abs(d))
        rms = np.sqrt(ssq / np.bincount(arc_of, minlength=len(free))[:, None])
        _, front, _ = _end_parameters(view, np.broadcast_to(free[:, None], rms.shape),
                                      np.broadcast_to(origins[members][None], rms.shape + (3,)),
                                      np.broadcast_to(directions[members][None], rms.shape + (3,)), min_sin2)
        fits = (rms <= options.max_residual_px) & (largest <= 2.0 * options.max_residual_px) & front
        best = np.argmin(np.where(fits, rms, np.inf), axis=1)
        pieces: dict[int, list[int]] = {}
        for f in np.flatnonzero(fits.any(axis=1)):
            pieces.setdefault(int(best[f]), []).append(int(free[f]))
        if not pieces:
            continue
        normals, first, last, pixels = list(view.normals), list(view.first), list(view.last), list(view.pixels)
        for b, extra in pieces.items():
            m = int(members[b])
            ks = ([tracks[m][v]] if v in tracks[m] else []) + extra
            arc_pixels = np.concatenate([view.pixels[k] for k in ks])
            rays = cameras[v].pixels_to_rays(np.asarray(arc_pixels, float))
            ends = np.concatenate([[view.first[k], view.last[k]] for k in ks])
            _, u, _ = ray_line_meeting(view.centre, ends @ view.R, origins[m], directions[m])
            lo, hi = int(np.argmin(u)), int(np.argmax(u))
            if v in tracks[m] and u[0] > u[1]:       # the matched arc runs against the line's direction
                lo, hi = hi, lo
            normals.append(fit_great_circle(rays[np.all(np.isfinite(rays), axis=1)]))
            first.append(ends[lo])
            last.append(ends[hi])
            pixels.append(arc_pixels)
            new_tracks[m][v] = len(normals) - 1
            joined += len(extra)
        new_views[v] = replace(view, normals=np.array(normals), first=np.array(first), last=np.array(last),
                               pixels=pixels)
    return new_views, new_tracks, joined


def _guided_observations(obs_pairs: list, intervals: list, guided_pixels: list, views: list, cameras: list,
                         lines: np.ndarray, cache: dict, n_rays: int, max_px: float):
    """Ray observations (with their observation index and pixels, as :func:`_ray_observations`) of each observation
    (line, view, arc) ``obs_pairs``: up to ``n_rays`` of its guided edge pixels (:func:`guided_extent`) whose rays
    meet the line (``lines`` (L, 6)) inside its part ``intervals`` [u0, u1] within ``max_px`` pixels of its image,
    the arc's own rays (``cache``) where fewer than half of ``n_rays`` are there."""
    origins, directions = _line_points(lines)
    px_all, rays_all, jac_all, index = [], [], [], []
    for p, ((m, v, k), (a, b), px) in enumerate(zip(obs_pairs, intervals, guided_pixels)):
        use = None
        if len(px) >= n_rays // 2:
            q, J = ray_pixel_jacobians(cameras[v], np.asarray(px, float))
            ok = np.all(np.isfinite(q), axis=1)
            _, u, _ = ray_line_meeting(views[v].centre, np.where(ok[:, None], q, 0.0) @ views[v].R, origins[m],
                                       directions[m])
            n = line_moments_in_camera(lines[m], views[v].R, views[v].t)
            near = np.zeros(len(q), bool)
            near[ok] = np.abs(pixel_distances(q[ok], J[ok], np.broadcast_to(n / np.linalg.norm(n), q[ok].shape))) \
                <= max_px
            ok &= (u >= a) & (u <= b) & near
            if ok.sum() >= n_rays // 2:
                pick = np.flatnonzero(ok)[np.linspace(0, ok.sum() - 1, min(n_rays, int(ok.sum()))).round().astype(int)]
                use = (px[pick], q[pick], J[pick])
        if use is None:
            use = cache[(v, k)]
        px_all.append(use[0])
        rays_all.append(use[1])
        jac_all.append(use[2])
        index.append(np.full(len(use[0]), p))
    index = np.concatenate(index)
    pair_arr = np.array(obs_pairs, np.int64).reshape(-1, 3)
    obs = RayObservations(pair_arr[index, 0], pair_arr[index, 1], np.concatenate(rays_all), np.concatenate(jac_all))
    return obs, index, np.concatenate(px_all)


def edge_support(view: _ViewArcs, camera: Camera, q: np.ndarray, n: np.ndarray, options: LineStageOptions):
    """Whether the image of ``view`` shows an edge at the rays q (S, 3) (camera frame) of the great circle of
    normal n (3,): at each ray's pixel the gradient magnitude (``view.support``) is searched over
    ``guided_window_px`` pixels across the circle's image (half-pixel steps); the ray is supported where the
    largest magnitude is inside the window, at least ``guided_min_gradient``, and its gradient runs across the
    circle (within the detection's ``grow_orientation_deg``). Returns the pixels (S, 2) (-1 where not visible),
    visible (S,), support (S,), the magnitudes (S, O) at the ``offsets`` (O,) px across, the index (S,) of the
    largest, the offsets and the unit directions across (S, 2)."""
    rad_per_px = np.radians(camera.fov_deg()) / 2.0 / camera.r_max
    px, visible = camera.rays_to_pixels(np.concatenate([q, q + np.tan(rad_per_px) * n]))
    px, across = np.asarray(px[:len(q)], float), np.asarray(px[len(q):], float) - np.asarray(px[:len(q)], float)
    visible = visible[:len(q)] & visible[len(q):] & np.all(np.isfinite(across), axis=1)
    norm = np.linalg.norm(np.where(visible[:, None], across, 1.0), axis=1)
    visible &= norm > 1e-9
    across = np.where(visible[:, None], across, 0.0) / np.where(visible, norm, 1.0)[:, None]
    px = np.where(visible[:, None], px, -1.0)
    offsets = np.arange(-options.guided_window_px, options.guided_window_px + 1e-9, 0.5)
    samples = px[:, None] + offsets[None, :, None] * across[:, None]                    # (S, O, 2)
    magnitude = _bilinear(view.support, samples.reshape(-1, 2)).reshape(len(q), len(offsets))
    best = np.argmax(magnitude, axis=1)
    peak = samples[np.arange(len(q)), best]
    h, wd = view.support.shape
    ij = np.clip(np.rint(peak).astype(np.int64), 0, [wd - 1, h - 1])
    gradient = view.edges.gradient[ij[:, 1], ij[:, 0]].astype(float)
    aligned = np.abs(np.sum(gradient * across, axis=1)) >= np.cos(np.radians(options.detection.grow_orientation_deg))
    support = visible & (best > 0) & (best < len(offsets) - 1) & aligned \
        & (magnitude[np.arange(len(q)), best] >= options.guided_min_gradient)
    return px, visible, support, magnitude, best, offsets, across


#: a part of a line that a view sees over at least CONTRADICTION_MIN_PX pixels with an edge at fewer than
#: SUPPORTED_FRACTION of its samples contradicts another view's arc there (:func:`contradicts`). Measured with the
#: true edges, camera and poses of the three rendered rooms (first three views): along the edges (112 edge-views
#: over 20 px) the supported fraction is 0.20 / 0.46 / 0.70 at its 5th / 10th / 50th percentile (texture crossing
#: the edges breaks the support), beyond their ends (up to 30 % of their length, 185) 0.05 / 0.26 / 0.31 at the
#: 50th / 90th / 95th
CONTRADICTION_MIN_PX = 8.0
SUPPORTED_FRACTION = 0.3


def contradicts(line: np.ndarray, view: _ViewArcs, camera: Camera, a: float, b: float,
                options: LineStageOptions) -> bool:
    """Whether ``view`` sees the part u in [a, b] of a 3D line (6,) Plücker (world; u along its unit direction from
    its point nearest the origin) without the edge: over at least :data:`CONTRADICTION_MIN_PX` pixels of its
    image in the view field, and fewer than :data:`SUPPORTED_FRACTION` of the half-pixel samples there show an
    edge across the line's image (:func:`edge_support`). A view without an image (arcs drawn by hand) or that
    does not see the part contradicts nothing."""
    if view.support is None or not b > a:
        return False
    origin, direction = _line_points(np.asarray(line, float))
    n = line_moments_in_camera(line, view.R, view.t)
    n = n / np.linalg.norm(n)

    def rays(u: np.ndarray) -> np.ndarray:
        X = (origin + u[:, None] * direction) @ view.R.T + view.t
        return X / np.linalg.norm(X, axis=1, keepdims=True)

    coarse, seen = camera.rays_to_pixels(rays(np.linspace(a, b, 17)))
    coarse = np.asarray(coarse, float)
    steps = np.linalg.norm(np.diff(coarse, axis=0), axis=1)
    length = float(np.sum(np.where(seen[1:] & seen[:-1] & np.isfinite(steps), steps, 0.0)))
    if length < CONTRADICTION_MIN_PX:
        return False
    _, visible, support, *_ = edge_support(view, camera, rays(np.linspace(a, b, int(min(4000, 2 * length)) + 2)),
                                           n, options)
    if 0.5 * visible.sum() < CONTRADICTION_MIN_PX:
        return False
    return bool(support.sum() < SUPPORTED_FRACTION * visible.sum())


def guided_extent(line: np.ndarray, view: _ViewArcs, k: int, camera: Camera, options: LineStageOptions
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The end rays (2, 3) camera frame of the part of a 3D line (6,) Plücker (world) that view ``view`` sees as
    an edge around its arc ``k``: the guided support of step 6. The line's image is the half great circle of its
    interpretation plane from the vanishing ray -d to +d (d its direction in the camera), q(φ) = -cos φ d +
    sin φ w, φ in [min_end_angle, 180 deg - min_end_angle] (w towards the line's nearest point); at every half
    pixel of it, the gradient magnitude (``view.support``) is searched over ``guided_window_px`` pixels across the
    image of the circle: the sample supports the line where the largest magnitude is inside the window, at least
    ``guided_min_gradient`` and its gradient runs across the circle (within the detection's
    ``grow_orientation_deg``). The extent is the arc's, grown over the runs of supporting samples whose gaps along
    the image are at most ``guided_gap_px`` pixels: the parts of the edge the detector missed (low contrast,
    texture crossing it, pieces of it in other arcs). The arc's own end rays where the view has no image. Also
    returned: the supporting edge pixels (p, 2) inside the extent, each at the parabola's vertex through the
    magnitudes around its sample's largest (sub-pixel; empty where the view has no image)."""
    arc_ends = np.array([view.first[k], view.last[k]])
    none = np.zeros((0, 2))
    if view.support is None or options.guided_gap_px <= 0:
        return arc_ends, none
    n = line_moments_in_camera(line, view.R, view.t)
    n = n / np.linalg.norm(n)
    origin, direction = _line_points(line)
    d = view.R @ direction
    x0 = view.R @ origin + view.t
    w = x0 - (x0 @ d) * d
    w = w / np.linalg.norm(w)
    rad_per_px = np.radians(camera.fov_deg()) / 2.0 / camera.r_max
    phi_min = np.radians(options.min_end_angle_deg)
    phi = np.arange(phi_min, np.pi - phi_min, 0.5 * rad_per_px)
    q = -np.cos(phi)[:, None] * d + np.sin(phi)[:, None] * w
    px, visible, support, magnitude, best, offsets, across = edge_support(view, camera, q, n, options)
    linked = visible[1:] & visible[:-1]
    along = np.concatenate([[0.0], np.cumsum(np.where(linked, np.linalg.norm(np.diff(px, axis=0), axis=1), 0.0))])
    piece = np.concatenate([[0], np.cumsum(~linked)])                 # the visible stretch each sample is on
    arc_phi = np.arctan2(arc_ends @ w, -(arc_ends @ d))
    lo_i, hi_i = np.clip(np.searchsorted(phi, [arc_phi.min(), arc_phi.max()]), 0, len(phi) - 1)
    if not (visible[lo_i] and visible[hi_i]):
        return arc_ends, none
    index = np.arange(len(phi))
    first, last = lo_i, hi_i
    for outward, end in ((index > hi_i, hi_i), (index < lo_i, lo_i)):
        idx = np.flatnonzero(support & outward & (piece == piece[end]))
        idx = idx if end == hi_i else idx[::-1]
        gaps = np.abs(np.diff(np.concatenate([[along[end]], along[idx]])))
        cut = int(np.argmax(gaps > options.guided_gap_px)) if np.any(gaps > options.guided_gap_px) else len(idx)
        if cut:
            first, last = (first, idx[cut - 1]) if end == hi_i else (idx[cut - 1], last)
    lo_phi = min(phi[first], arc_phi.min()) if first < lo_i else arc_phi.min()
    hi_phi = max(phi[last], arc_phi.max()) if last > hi_i else arc_phi.max()
    taken = np.flatnonzero(support & (index >= first) & (index <= last))
    m = magnitude[taken[:, None], best[taken, None] + np.arange(-1, 2)[None]]          # (p, 3) around the peak
    curvature = m[:, 0] - 2.0 * m[:, 1] + m[:, 2]
    vertex = np.where(curvature < 0, np.clip(0.5 * (m[:, 0] - m[:, 2]) / np.where(curvature < 0, curvature, -1.0),
                                             -0.5, 0.5), 0.0)
    pixels = px[taken] + ((offsets[best[taken]] + 0.5 * vertex)[:, None] * across[taken])
    return np.array([-np.cos(lo_phi) * d + np.sin(lo_phi) * w, -np.cos(hi_phi) * d + np.sin(hi_phi) * w]), pixels


#: two lines meet in a corner (:func:`corner_bounds`) when their directions are at least this far from parallel
CORNER_MIN_ANGLE_DEG = 20.0


def _line_meetings(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
    """Where lines (origins, unit directions (L, 3)) come closest to each other, all pairs: u (L, L) along line i,
    v (L, L) along line j, sin² of their angle and the distance between the two closest points (L, L)."""
    u, v, sin2 = ray_line_meeting(origins[:, None], directions[:, None], origins[None], directions[None])
    gap = np.linalg.norm((origins[:, None] + u[..., None] * directions[:, None])
                         - (origins[None] + v[..., None] * directions[None]), axis=-1)
    return u, v, sin2, gap


def corner_bounds(origins: np.ndarray, directions: np.ndarray, extents: np.ndarray, arc_extents: np.ndarray,
                  usable: np.ndarray, tolerances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the guided growth of each line (origins, unit directions (L, 3)) has to stop: the parameters (L,),
    (L,) below and above its arcs' extent ``arc_extents`` (L, 2) [u0, u1] at which it meets another usable
    line (``usable`` (L,)) at a corner: their directions at least :data:`CORNER_MIN_ANGLE_DEG` apart, the two
    lines within ``tolerances`` (L,) (m, the first line's) of each other, the meeting point inside the other
    line's grown extent ``extents`` (L, 2) (with that tolerance) and inside the first line's. A room's edge then
    ends where the walls' other edges meet it instead of running on over the texture beyond the corner;
    -inf / inf where no corner bounds it."""
    L = len(origins)
    lo, hi = np.full(L, -np.inf), np.full(L, np.inf)
    if L < 2:
        return lo, hi
    u, v, sin2, gap = _line_meetings(origins, directions)
    tol = tolerances[:, None]
    meets = (sin2 >= np.sin(np.radians(CORNER_MIN_ANGLE_DEG)) ** 2) & (gap <= tol) & usable[:, None] \
        & usable[None] & (v >= extents[None, :, 0] - tol) & (v <= extents[None, :, 1] + tol) \
        & (u >= extents[:, None, 0]) & (u <= extents[:, None, 1])
    np.fill_diagonal(meets, False)
    above = meets & (u > arc_extents[:, None, 1])
    below = meets & (u < arc_extents[:, None, 0])
    hi = np.where(above, u, np.inf).min(axis=1)
    lo = np.where(below, u, -np.inf).max(axis=1)
    return lo, hi


def corner_ends(origins: np.ndarray, directions: np.ndarray, lo: np.ndarray, hi: np.ndarray, usable: np.ndarray,
                tolerances: np.ndarray, gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment ends (parameters lo, hi (L,) along lines of origins, unit directions (L, 3)) joined at the corners
    where two usable lines (``usable`` (L,)) end: their directions at least :data:`CORNER_MIN_ANGLE_DEG` apart,
    the lines within ``tolerances`` (L,) (m, the larger of the two lines') of each other, and an end of each within
    its ``gaps`` (L,) (m) of the meeting point (beyond or short of it): an L or Y junction, where a detector's arcs
    stop short of the corner (junction pixels removed, the corner's blur and texture). The end moves to the meeting
    point; of several corners for one end, the nearest. A line crossing another in its middle (a grid's X junction)
    or ending on one (a T junction) keeps its ends: the other line does not end there. Returns the new (lo, hi)."""
    lo, hi = np.array(lo, float), np.array(hi, float)
    L = len(origins)
    if L < 2:
        return lo, hi
    u, v, sin2, gap = _line_meetings(origins, directions)
    ends = np.stack([lo, hi], axis=1)                                               # (L, 2)
    near_u = np.abs(u[..., None] - ends[:, None, :]) <= gaps[:, None, None]          # (L, L, 2): m's end near
    near_v = np.abs(v[..., None] - ends[None, :, :]) <= gaps[None, :, None]          # the other line's end near
    meets = (sin2 >= np.sin(np.radians(CORNER_MIN_ANGLE_DEG)) ** 2) \
        & (gap <= np.maximum(tolerances[:, None], tolerances[None])) & usable[:, None] & usable[None] \
        & near_v.any(axis=2)
    np.fill_diagonal(meets, False)
    for side, out in ((0, lo), (1, hi)):
        dist = np.where(meets & near_u[..., side], np.abs(u - ends[:, None, side]), np.inf)
        best = np.argmin(dist, axis=1)
        moved = np.isfinite(dist[np.arange(L), best])
        out[moved] = u[np.arange(L), best][moved]
    swapped = lo >= hi                                   # both ends onto one corner: keep the views' parts
    lo[swapped], hi[swapped] = ends[swapped, 0], ends[swapped, 1]
    return lo, hi


def segment_extent(intervals: np.ndarray, rule: str = "supported", contradicted=None) -> tuple[float, float]:
    """The extent [lo, hi] of a line's segment from its views' parts (k, 2) [u0, u1] along it (lo > hi: no
    segment, no two views share a part). ``"seen_twice"``: the part covered by at least two views
    (:func:`seen_twice`); ``"union"``: the union of the parts that overlap that shared part. The line is fixed by
    the views together (its interpretation planes meet in it, Bartoli-Sturm eq. 6), and a point of it one view
    sees is where that view's ray meets it, so the part one view alone sees beyond the others' (the detector broke
    the edge off in the other view, or the other view's field ends there) is as much the edge's as the shared
    part. ``"supported"`` (default): the union, but an end beyond the shared part (one view's part reaches there)
    only when no other view contradicts it: ``contradicted(p, a, b)`` is True when the view of part p sees [a, b]
    (the stretch between that end and its own part or the shared part) without an edge there
    (:func:`contradicts`), i.e. the one view's arc ran on over texture along the line's image; else the shared
    part's end. Without ``contradicted`` it is the union."""
    if rule not in SEGMENT_EXTENTS:
        raise InputError(f"segment_extent must be one of {SEGMENT_EXTENTS}, got {rule!r}")
    lo, hi = seen_twice(intervals)
    if rule == "seen_twice" or not hi > lo:
        return lo, hi
    touching = (intervals[:, 1] >= lo) & (intervals[:, 0] <= hi)
    if rule == "union" or contradicted is None:
        return float(intervals[touching, 0].min()), float(intervals[touching, 1].max())
    # below (above) the shared part only one view's part reaches: two there would share it
    first, last = float(intervals[touching, 0].min()), float(intervals[touching, 1].max())
    others = range(len(intervals))
    if not any(contradicted(p, first, min(lo, intervals[p, 0])) for p in others if intervals[p, 0] > first):
        lo = first
    if not any(contradicted(p, max(hi, intervals[p, 1]), last) for p in others if intervals[p, 1] < last):
        hi = last
    return lo, hi


def seen_twice(intervals: np.ndarray) -> tuple[float, float]:
    """The extent [lo, hi] of the part of a line covered by at least two of the views' intervals (k, 2)
    [u0, u1] (lo > hi where no two overlap)."""
    lo, hi = np.inf, -np.inf
    for a in range(len(intervals)):
        for b in range(a + 1, len(intervals)):
            x0, x1 = max(intervals[a, 0], intervals[b, 0]), min(intervals[a, 1], intervals[b, 1])
            if x1 > x0:
                lo, hi = min(lo, x0), max(hi, x1)
    return lo, hi


def _largest_plane_angle(world_normals: np.ndarray) -> float:
    """Largest angle (rad, up to 90 deg) between the unsigned world plane normals (k, 3) of a line's views."""
    n = world_normals / np.linalg.norm(world_normals, axis=1, keepdims=True)
    c = np.abs(n @ n.T)
    return float(np.arccos(np.clip(c.min(), 0.0, 1.0)))


def replace_rejected(result: LineReconstruction, rejected: dict) -> LineReconstruction:
    from dataclasses import replace

    return replace(result, rejected=dict(rejected))


def joined_lines(first: LineReconstruction, second: LineReconstruction) -> LineReconstruction:
    """The lines of ``first`` then those of ``second`` (its track ids after ``first``'s, its source indices after
    ``first``'s candidate tracks); counts and rejections added, the overall RMS over the rays of both."""
    from dataclasses import replace

    shift = len(first)
    obs = second.tracks.obs.copy()
    obs[:, 0] += shift
    measured = second.measured.copy()
    measured[:, 0] += shift
    rays = np.concatenate([first.n_rays, second.n_rays])
    sq = np.concatenate([first.rms_px, second.rms_px]) ** 2
    overall = float(np.sqrt(np.sum(sq * rays) / np.sum(rays))) if rays.sum() else 0.0
    return replace(first, segments=np.vstack([first.segments, second.segments]),
                   lines=np.vstack([first.lines, second.lines]),
                   track_ids=np.concatenate([first.track_ids, second.track_ids + shift]),
                   rms_px=np.concatenate([first.rms_px, second.rms_px]),
                   n_views=np.concatenate([first.n_views, second.n_views]),
                   tracks=LineTracks(np.vstack([first.tracks.obs, obs])),
                   rejected={k: first.rejected.get(k, 0) + second.rejected.get(k, 0) for k in REJECTION_REASONS},
                   overall_rms_px=overall, n_candidate_tracks=first.n_candidate_tracks + second.n_candidate_tracks,
                   seconds=first.seconds + second.seconds,
                   source_index=np.concatenate([first.source_index, second.source_index + first.n_candidate_tracks]),
                   n_rays=rays, measured=np.vstack([first.measured, measured]))


#: two 3D lines whose directions are within this many degrees of 0° (90°) count as near-parallel
#: (near-perpendicular) in :func:`line_angle_statistics`
NEAR_ANGLE_DEG = 10.0


def line_angle_statistics(directions: np.ndarray, near_deg: float = NEAR_ANGLE_DEG) -> dict:
    """How square a set of 3D lines is: over every pair of the directions (L, 3) (world, any length), the
    unsigned angle between them; the pairs within ``near_deg`` of 0° and of 90° and the median deviation (deg) of
    each group from 0° and 90° (None when a group is empty). A room's edges give small medians."""
    d = np.asarray(directions, float).reshape(-1, 3)
    norm = np.linalg.norm(d, axis=1)
    if np.any(~(norm > 0)):
        raise InputError(f"line direction {d[int(np.flatnonzero(~(norm > 0))[0])].tolist()} has no length")
    d = d / norm[:, None]
    a, b = np.triu_indices(len(d), 1)
    angle = np.degrees(np.arccos(np.clip(np.abs(np.sum(d[a] * d[b], axis=1)), 0.0, 1.0)))
    parallel, perpendicular = angle[angle <= near_deg], 90.0 - angle[angle >= 90.0 - near_deg]
    return {"pairs": int(len(angle)), "near_parallel_pairs": int(len(parallel)),
            "near_perpendicular_pairs": int(len(perpendicular)),
            "median_parallel_deg": float(np.median(parallel)) if len(parallel) else None,
            "median_perpendicular_deg": float(np.median(perpendicular)) if len(perpendicular) else None,
            "near_deg": float(near_deg)}


def _with_seconds(result: LineReconstruction, start: float) -> LineReconstruction:
    from dataclasses import replace

    return replace(result, seconds=time.perf_counter() - start)


# ---- a project's lines --------------------------------------------------------------------------------
def project_cameras(project) -> list[Camera]:
    """The project's calibrated camera in each image's view field (n_images,)."""
    from dataclasses import replace

    if project.calibration is None:
        raise InputError(f"project {project.folder}: the line stage needs a calibration")
    return [project.calibration if im.view_field is None else replace(project.calibration, view_field=im.view_field)
            for im in project.images]


def reconstruct_project_lines(project, options: LineStageOptions = LineStageOptions(),
                              reporter: Reporter = NULL_REPORTER, images: list[np.ndarray] | None = None,
                              executor: Executor | None = None, cache: "ImageCache | None" = None):
    """The line stage on a reconstructed project (:class:`core.scene.project.Project`): its posed images'
    arcs matched over the image pairs :func:`core.pipeline.multi_view.sequence_project.pairs_to_match` gives,
    triangulated with the project's poses and calibration held fixed, and the project's own line tracks (drawn
    by hand, or matched in the app) triangulated with them (:func:`triangulate_line_tracks`). Returns (the
    project with the line tracks and the reconstruction's 3D segments replaced by the new ones (not saved), the
    :class:`LineReconstruction` in the project's image indices and line track ids: the automatic lines first,
    then the project's own). The project's own line tracks (:func:`_own_line_tracks`) are kept before the new
    ones, whose ids follow theirs and which the project records as automatic
    (:attr:`core.scene.project.Project.automatic_line_tracks`): a second run replaces them, whatever the
    calibration did in between. ``images`` (n,) saves reading
    them again; ``executor`` runs the arcs and the pair matching (:func:`match_arcs`; None: in this process);
    ``cache``: the project folder's :class:`core.io.image_cache.ImageCache`, whose arcs a later run reuses (None:
    none)."""
    from dataclasses import replace

    rec = project.reconstruction
    if rec is None:
        raise InputError(f"project {project.folder}: the line stage needs a reconstruction (poses)")
    placed = np.flatnonzero(rec.pose_valid)
    if len(placed) < 2:
        raise InputError(f"project {project.folder}: the line stage needs 2 posed images, it has {len(placed)}")
    every_camera = project_cameras(project)
    cameras = [every_camera[int(k)] for k in placed]
    if images is None:
        images = [read_image(project.image_path(int(k))) for k in placed]
    else:
        images = [images[int(k)] for k in placed]
    R, t = rec.rotations()[placed], rec.translations()[placed]
    result = reconstruct_lines(images, cameras, R, t, options, pairs_to_match(len(placed)).keys, reporter, executor,
                               cache)
    result = replace(result, measured=_in_project_images(result.measured, placed))
    obs = result.tracks.obs.copy()
    obs[:, 1] = placed[obs[:, 1].astype(np.int64)]
    own = _own_line_tracks(project.lines, project.automatic_line_tracks, obs)
    shift = own.next_track_id()
    obs[:, 0] += shift
    result = replace(result, tracks=LineTracks(obs), track_ids=result.track_ids + shift)
    own_ids, own_tracks = _posed_tracks(own, placed, cameras)
    if own_tracks:
        reporter.update(1.0, f"triangulating the project's {len(own_tracks)} own line tracks")
        drawn = triangulate_line_tracks(cameras, R, t, own_tracks, options)
        drawn = replace(drawn, measured=_in_project_images(drawn.measured, placed))
        dobs = drawn.tracks.obs.copy()
        dobs[:, 1] = placed[dobs[:, 1].astype(np.int64)]
        ids = own_ids[drawn.source_index]
        dobs[:, 0] = ids[dobs[:, 0].astype(np.int64)] if len(dobs) else dobs[:, 0]
        joined = joined_lines(result, replace(drawn, tracks=LineTracks(np.zeros((0, 6)))))
        result = replace(joined, track_ids=np.concatenate([result.track_ids, ids]),
                         tracks=LineTracks(np.vstack([result.tracks.obs, dobs])))
    updated = replace(project, lines=LineTracks(np.vstack([own.obs, obs])),
                      automatic_line_tracks=frozenset(int(k) for k in np.unique(obs[:, 0])),
                      reconstruction=replace(rec, lines3d=result.segments, line_track_ids=result.track_ids))
    return updated, result


def _in_project_images(measured: np.ndarray, placed: np.ndarray) -> np.ndarray:
    """Measured pixels (n, 4) [line, posed image position, x, y] with the positions made project image indices."""
    out = measured.copy()
    out[:, 1] = placed[out[:, 1].astype(np.int64)] if len(out) else out[:, 1]
    return out


def _posed_tracks(tracks: LineTracks, placed: np.ndarray, cameras: list[Camera]) -> tuple[np.ndarray, list[dict]]:
    """The ids (T,) and the {posed image position: end points (4,)} of the line tracks seen in two or more of the
    posed images ``placed`` (their project indices; ``cameras`` theirs), an observation counted where both its end
    points map to two different rays of the view field."""
    position = {int(k): p for p, k in enumerate(placed)}
    ids, out = [], []
    for tid in tracks.track_ids:
        rows = tracks.obs[tracks.track_column == tid]
        seen = {}
        for r in rows:
            p = position.get(int(r[1]))
            if p is None:
                continue
            q = cameras[p].pixels_to_rays(r[2:6].reshape(2, 2))
            if np.all(np.isfinite(q)) and cameras[p].rays_to_pixels(q)[1].all() \
                    and np.linalg.norm(np.cross(q[0], q[1])) > 1e-12:
                seen[p] = r[2:6]
        if len(seen) >= 2:
            ids.append(int(tid))
            out.append(seen)
    return np.array(ids, np.int64), out


def _own_line_tracks(tracks: LineTracks, automatic: frozenset[int], new_obs: np.ndarray) -> LineTracks:
    """The user's line tracks among the project's ``tracks``: those of an earlier run (ids ``automatic``) are
    dropped, and so is a track every observation of which is one of the new automatic ones (``new_obs`` rows [id,
    image, x0, y0, x1, y1]; the same image and end pixels to 1e-6 px: what a project of format version 6, which
    did not record the automatic ones, holds from a run with the same calibration); every other (drawn by hand,
    accepted from Auto-match lines, an automatic one the user edited) is kept."""
    if len(tracks) == 0:
        return tracks
    new_rows = {tuple(np.round(r[1:], 6)) for r in new_obs}
    repeated = np.array([tuple(np.round(r[1:], 6)) in new_rows for r in tracks.obs], bool)
    stale = [tid for tid in tracks.track_ids if int(tid) in automatic or repeated[tracks.track_column == tid].all()]
    return LineTracks(tracks.obs[~np.isin(tracks.track_column, stale)])


# ---- the joint adjustment with the points ------------------------------------------------------------------
#: the joint adjustment is kept when the points' RMS over the inliers of the points-only result grows by at most
#: this fraction: lines that agree with the points move them by their noise only (the synthetic 5-view rooms of
#: tests/core/sphere_line_scenes.py, sigma 0.5 px: +0.2 to +0.5 %), lines that disagree pull them further
JOINT_POINT_RMS_SLACK = 0.02
#: ... and when θ(r) moves by at most this many degrees anywhere in the view field (those rooms: up to 0.09 deg,
#: either way against the truth, the noise of a 5-view calibration)
JOINT_THETA_SLACK_DEG = 0.1
#: the joint adjustment's passes end when an iteration lowers the cost by less than this fraction of it (the point
#: adjustment's 1e-9 let fisheye2's 15 views crawl through the 2 x 50 iterations allowed, lowering the cost by
#: 1e-6 of it in the last 85; stopped here after 19, θ against OCamCalib is the same to 0.001 deg, the points' RMS
#: to 1e-4 px, 10 s instead of 230 s; the rendered walk: 6 iterations instead of 12, its printed numbers the same)
JOINT_COST_TOL = 1e-5
#: ... and each pass (robust, refit) takes at most this many iterations (fewer when the point adjustment allowed
#: fewer); a robust pass that needs more is not refitted and the joint result is refused as not converged. It starts
#: at the points' optimum: lines that agree with the points converge in a few iterations (the synthetic 5-view rooms
#: of tests/core/sphere_line_scenes.py, σ 0.5 px, seeds 1-3: 4-9 in the robust pass, 2-7 in the refit; the rendered
#: walk 6 in both passes, the two-view rooms 4-5), lines that pull the points away crawl (fisheye2's 15 views: 44
#: iterations, 13 CPU s, to a result the guard refuses: points 0.81 -> 2.46 px, θ(r) moved 1.0 deg)
JOINT_MAX_ITERATIONS = 10


@dataclass(frozen=True)
class PointAdjustment:
    """How the point reconstruction adjusted its points, which the joint adjustment repeats
    (:func:`core.pipeline.multi_view.sequence.global_bundle`): the Cauchy scale ``loss_scale_sigmas`` x
    ``sigma_px`` (px), the view-field centre free (``refine_centre``) with a prior of ``centre_std_px`` (None:
    the detection's uncertainty, :func:`core.viewfield.joint.centre_std_px`), the lens parameters held at 0
    (``lens_frozen``, indices of the calibration's params) and the iterations of each pass."""

    sigma_px: float = 1.0
    loss_scale_sigmas: float = 2.0
    refine_centre: bool = False
    centre_std_px: float | None = None
    lens_frozen: tuple[int, ...] = ()
    max_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("sigma_px", "loss_scale_sigmas"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise InputError(f"{name} must be a number > 0, got {getattr(self, name)!r}")
        if self.centre_std_px is not None and not (np.isfinite(self.centre_std_px) and self.centre_std_px > 0):
            raise InputError(f"centre_std_px must be None or a number > 0, got {self.centre_std_px!r}")

    @classmethod
    def of_sequence(cls, options, result=None) -> "PointAdjustment":
        """The adjustment of ``omnisfm reconstruct`` with :class:`core.pipeline.multi_view.sequence.SequenceOptions`
        ``options``; ``result`` (its :class:`~core.pipeline.multi_view.sequence.SequenceResult`, None: unknown)
        tells whether the centre was freed although the options did not ask (a lens without a boundary in view,
        whose centre is a guess: :data:`core.pipeline.multi_view.sequence_project.GUESSED_CENTRE_STD_FRACTION`)."""
        from core.pipeline.multi_view.sequence_project import GUESSED_CENTRE_STD_FRACTION

        freed = result is not None and any("centre_std_px" in step for step in result.steps)
        guessed = freed and not options.refine_centre and options.centre_prior_px is None
        std = (GUESSED_CENTRE_STD_FRACTION * result.camera.view_field.r_max) if guessed else options.centre_prior_px
        return cls(float(options.two_view.sigma_px), float(options.loss_scale_sigmas),
                   bool(options.refine_centre or freed), None if std is None else float(std),
                   tuple(result.lens_frozen) if result is not None else (), int(options.max_iterations))


def _point_problem(project, placed: np.ndarray, adjustment: PointAdjustment):
    """The project's points as a :class:`core.optim.bundle.BundleProblem` over the posed images ``placed``: the
    observations of its reconstructed points flagged inliers (``point_inlier``, when it holds one flag per
    observation), the points seen twice; and the indices (P',) of those points in ``reconstruction.points3d``."""
    from core.optim.bundle import BundleProblem, CentrePrior, projectable_observations
    from core.viewfield.joint import centre_std_px

    rec = project.reconstruction
    obs = project.points.obs
    position = np.full(len(project.images), -1, np.int64)
    position[placed] = np.arange(len(placed))
    point_of_track = {int(tid): p for p, tid in enumerate(rec.point_track_ids)}
    p_idx = np.array([point_of_track.get(int(tid), -1) for tid in obs[:, 0]], np.int64) if len(obs) else \
        np.zeros(0, np.int64)
    use = (p_idx >= 0) & (position[obs[:, 1].astype(np.int64)] >= 0) if len(obs) else np.zeros(0, bool)
    if project.point_inlier is not None and len(project.point_inlier) == len(obs):
        use &= np.asarray(project.point_inlier, bool)
    cameras = [project_cameras(project)[int(k)] for k in placed]
    same = all(c.view_field == cameras[0].view_field for c in cameras)
    poses = [rec.cams_from_world[int(k)] for k in placed]
    for _ in range(2):     # the observations the lens can evaluate, then the points seen twice
        counts = np.bincount(p_idx[use], minlength=len(rec.points3d))
        use &= counts[np.maximum(p_idx, 0)] >= 2
        if not use.any():
            raise EstimationError("no reconstructed point is seen twice by the posed images: no joint adjustment")
        used_points = np.flatnonzero(np.bincount(p_idx[use], minlength=len(rec.points3d)) >= 2)
        renumber = np.full(len(rec.points3d), -1, np.int64)
        renumber[used_points] = np.arange(len(used_points))
        rows = np.flatnonzero(use)
        ba_obs = np.column_stack([position[obs[rows, 1].astype(np.int64)], renumber[p_idx[rows]], obs[rows, 2:4]])
        used_cams = cameras[:1] if same else cameras
        prior = None
        if adjustment.refine_centre:
            stds = [centre_std_px(c.view_field) if adjustment.centre_std_px is None
                    else np.full(2, adjustment.centre_std_px) for c in used_cams]
            prior = CentrePrior([c.view_field.center for c in used_cams], stds, adjustment.sigma_px)
        problem = BundleProblem(used_cams[0] if same else used_cams, poses, rec.points3d[used_points], ba_obs,
                                share_model=not same, centre_prior=prior)
        inside = projectable_observations(problem)
        if inside.all():
            return problem, used_points
        use[rows[~inside]] = False
    return problem, used_points


def _line_pixels(result: LineReconstruction, placed: np.ndarray):
    """The measured edge pixels of the lines as :class:`core.optim.sphere_line_ba.LinePixels` over the posed
    images ``placed``."""
    from core.optim.sphere_line_ba import LinePixels

    position = np.full(int(max(placed.max(), result.measured[:, 1].max())) + 1, -1, np.int64)
    position[placed] = np.arange(len(placed))
    m = result.measured
    return LinePixels(m[:, 0].astype(np.int64), position[m[:, 1].astype(np.int64)], m[:, 2:4])


def line_segments(lines: np.ndarray, ends: np.ndarray, cameras: list[Camera], R: np.ndarray, t: np.ndarray,
                  min_end_angle_deg: float, extent: str = "supported",
                  previous: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Segments (L, 6) of lines (L, 6) Plücker (world) from their observations' end pixels ``ends`` rows [line,
    image, x0, y0, x1, y1] (cameras, R (n, 3, 3), t (n, 3) of the images): the views' parts joined by
    :func:`segment_extent` with rule ``extent`` (step 6 of the module docstring; with ``"supported"`` and the
    step's segments ``previous`` (L, 6), their end points moved onto the lines: the end pixels do not say which
    ends another view's image contradicted), and (L,) whether every end ray meets its line in front of its camera
    at ``min_end_angle_deg`` or more and two views overlap."""
    origins, directions = _line_points(lines)
    min_sin2 = np.sin(np.radians(min_end_angle_deg)) ** 2
    ends = np.asarray(ends, float).reshape(-1, 6)
    line_of, view_of = ends[:, 0].astype(np.int64), ends[:, 1].astype(np.int64)
    u = np.zeros((len(ends), 2))
    meets = np.zeros(len(ends), bool)
    for v in np.unique(view_of):                    # the end rays of all of a view's rows in one call
        rows = np.flatnonzero(view_of == v)
        rays = (cameras[v].pixels_to_rays(ends[rows, 2:6].reshape(-1, 2)) @ R[v]).reshape(-1, 2, 3)
        m = line_of[rows]
        s_, u[rows], sin2 = ray_line_meeting(-R[v].T @ t[v], rays, origins[m, None], directions[m, None])
        meets[rows] = np.all((s_ > 0) & (sin2 >= min_sin2), axis=1) & np.all(np.isfinite(rays), axis=(1, 2))
    ok = np.ones(len(lines), bool)
    np.logical_and.at(ok, line_of, meets)
    intervals = [[] for _ in lines]
    for m, (a, b) in zip(line_of, np.sort(u, axis=1)):   # in the rows' order, as segment_extent reads them
        intervals[m].append((float(a), float(b)))
    lo, hi = np.array([segment_extent(np.array(iv).reshape(-1, 2), extent) for iv in intervals]).reshape(-1, 2).T
    ok &= hi > lo
    if extent == "supported" and previous is not None:
        u = np.stack([np.sum((previous[:, :3] - origins) * directions, axis=1),
                      np.sum((previous[:, 3:] - origins) * directions, axis=1)], axis=1)
        lo, hi = u.min(axis=1), u.max(axis=1)
    lo, hi = np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)
    return np.concatenate([origins + lo[:, None] * directions, origins + hi[:, None] * directions], axis=1), ok


def adjust_with_points(project, result: LineReconstruction, adjustment: PointAdjustment = PointAdjustment(),
                       options: LineStageOptions = LineStageOptions(), reporter: Reporter = NULL_REPORTER):
    """Step 7: one bundle adjustment of the project's points and the lines of ``result`` together
    (:func:`core.optim.sphere_line_ba.adjust_points_and_lines`: orthonormal lines, the lens, its view-field
    centre where the point adjustment freed it, and the poses shared; the Cauchy loss, gauge and squared refit on
    the inliers of the point adjustment ``adjustment``), from the points-only result the project holds.

    Guard: the joint result is kept only when its passes converged within :data:`JOINT_MAX_ITERATIONS` each and,
    on the observations the points-only result counts as inliers,
    the points' RMS grows by at most :data:`JOINT_POINT_RMS_SLACK`, θ(r) moves by at most
    :data:`JOINT_THETA_SLACK_DEG` and every line keeps a segment seen twice; else the points-only result stays
    and the lines keep their adjustment with the poses fixed. Returns (the project: with the joint poses, points,
    calibration (and view fields) and segments when kept, else unchanged; ``result`` with its ``joint`` record:
    kept, reason, points_rms_px_before / after, theta_change_deg, line_rms_px_before / after, points,
    observations, iterations, termination, converged, camera (the joint lens of the first posed image, kept or not), seconds;
    with the joint segments, lines and residuals when kept)."""
    from dataclasses import replace

    from core.cameras.base import CameraModelError
    from core.geometry.errors import GeometryError
    from core.geometry.transforms import Rigid3
    from core.optim.bundle import BundleError, BundleOptions
    from core.optim.sphere_line_ba import adjust_points_and_lines
    from core.pipeline.multi_view.sequence import SEQUENCE_POINT_ITERATIONS

    start = time.perf_counter()
    if len(result) == 0:
        return project, replace(result, joint={"kept": False, "reason": "no 3D line to adjust with the points"})
    rec = project.reconstruction
    placed = np.flatnonzero(rec.pose_valid)
    ba_options = BundleOptions(loss="cauchy", loss_scale_px=adjustment.loss_scale_sigmas * adjustment.sigma_px,
                               freeze_intrinsics=() if adjustment.refine_centre else ("centre",),
                               freeze_params=adjustment.lens_frozen,
                               max_iterations=min(adjustment.max_iterations, JOINT_MAX_ITERATIONS),
                               pose_std=False, point_iterations=SEQUENCE_POINT_ITERATIONS, cost_tol=JOINT_COST_TOL)
    try:
        problem, used_points = _point_problem(project, placed, adjustment)
        line_pixels = _line_pixels(result, placed)
        joint = adjust_points_and_lines(problem, line_pixels, result.lines, ba_options, reporter,
                                        line_weighting=options.joint_line_weighting)
    except (BundleError, CameraModelError, GeometryError, EstimationError, np.linalg.LinAlgError) as exc:
        return project, replace(result, joint={"kept": False, "reason": f"the joint adjustment failed: {exc}",
                                               "seconds": time.perf_counter() - start})
    adjusted = replace(problem, cameras=joint.cameras, poses=[Rigid3(R, t) for R, t in zip(joint.R, joint.t)],
                       points3d=joint.points3d)
    before_px = _point_errors(problem)
    after_px = _point_errors(adjusted)
    reproj = np.linalg.norm(before_px, axis=1)
    inliers = np.isfinite(reproj) & (reproj <= ba_options.inlier_threshold)
    inliers &= (np.bincount(problem.point_index[inliers], minlength=len(used_points)) >= 2)[problem.point_index]
    rms_before = float(np.sqrt(np.mean(before_px[inliers] ** 2)))
    rms_after = float(np.sqrt(np.mean(after_px[inliers] ** 2))) if np.all(np.isfinite(after_px[inliers])) \
        else float("inf")
    r = np.linspace(0.0, problem.cameras[0].r_max, 64)
    theta_change = float(np.degrees(np.max(np.abs(joint.cameras[0].theta_of_r(r) - problem.cameras[0].theta_of_r(r)))))
    cameras = [joint.cameras[0] if len(joint.cameras) == 1 else joint.cameras[k] for k in range(len(placed))]
    position = np.full(len(project.images), -1, np.int64)
    position[placed] = np.arange(len(placed))
    row_of = {int(tid): m for m, tid in enumerate(result.track_ids)}
    ends = result.tracks.obs[np.isin(result.tracks.obs[:, 0], result.track_ids)].copy()
    ends[:, 0] = [row_of[int(v)] for v in ends[:, 0]]
    ends[:, 1] = position[ends[:, 1].astype(np.int64)]
    segments, seen = line_segments(joint.lines, ends, cameras, joint.R, joint.t, options.min_end_angle_deg,
                                   options.segment_extent, result.segments)
    line_sq = np.bincount(result.measured[:, 0].astype(np.int64), weights=joint.line_residuals_px ** 2,
                          minlength=len(result))
    line_rms = np.sqrt(line_sq / np.maximum(np.bincount(result.measured[:, 0].astype(np.int64),
                                                        minlength=len(result)), 1))
    line_after = float(np.sqrt(np.mean(joint.line_residuals_px ** 2)))
    record = {"points_rms_px_before": rms_before, "points_rms_px_after": rms_after, "theta_change_deg": theta_change,
              "line_rms_px_before": float(result.overall_rms_px), "line_rms_px_after": line_after,
              "points": int(len(used_points)), "observations": int(inliers.sum()), "iterations": int(joint.iterations),
              "termination": joint.termination, "converged": bool(joint.converged),
              "camera": joint.cameras[0].to_dict(),
              **(joint.line_noise.record(line_pixels) if joint.line_noise is not None else {})}
    refusals = []
    if not joint.converged:
        refusals.append(f"the joint adjustment did not converge within {ba_options.max_iterations} iterations (the "
                        f"lines pull the points away from their optimum)")
    if not rms_after <= (1.0 + JOINT_POINT_RMS_SLACK) * rms_before:
        refusals.append(f"the points' RMS would grow from {rms_before:.4f} to {rms_after:.4f} px (more than "
                        f"{100 * JOINT_POINT_RMS_SLACK:g} %)")
    if not theta_change <= JOINT_THETA_SLACK_DEG:
        refusals.append(f"θ(r) would move by {theta_change:.3f} deg (more than {JOINT_THETA_SLACK_DEG:g} deg)")
    if not seen.all():
        refusals.append(f"{int(np.sum(~seen))} lines would lose their segment seen by two views")
    if refusals:
        reason = ("the points-only result is kept and the lines keep their adjustment with the poses fixed: "
                  + "; ".join(refusals))
        return project, replace(result, joint=dict(record, kept=False, reason=reason,
                                                   seconds=time.perf_counter() - start))
    reason = (f"points and lines adjusted together: the points' RMS {rms_before:.4f} -> {rms_after:.4f} px, θ(r) "
              f"moved by at most {theta_change:.3f} deg, the lines' RMS {result.overall_rms_px:.4f} -> "
              f"{line_after:.4f} px")
    poses = list(rec.cams_from_world)
    for k, p in enumerate(placed):
        poses[int(p)] = Rigid3(joint.R[k], joint.t[k])
    points3d = rec.points3d.copy()
    points3d[used_points] = joint.points3d
    calibration = replace(project.calibration, params=np.asarray(joint.cameras[0].params, float))
    images = list(project.images)
    if adjustment.refine_centre:          # the centres moved with the lines: each posed image's view field
        calibration = replace(calibration, view_field=cameras[0].view_field)
        for k, p in enumerate(placed):
            images[int(p)] = replace(images[int(p)], view_field=cameras[k].view_field)
    updated = replace(project, calibration=calibration, images=tuple(images),
                      reconstruction=replace(rec, cams_from_world=tuple(poses), points3d=points3d,
                                             lines3d=segments))
    return updated, replace(result, lines=joint.lines, segments=segments, rms_px=line_rms, overall_rms_px=line_after,
                            joint=dict(record, kept=True, reason=reason, seconds=time.perf_counter() - start))


def _point_errors(problem) -> np.ndarray:
    """Pixel reprojection residuals (M, 2) of a point problem at its own values (inf outside the lens's domain)."""
    from core.optim.bundle import BundleEvaluator

    evaluator = BundleEvaluator(problem, "pixel")
    return evaluator.errors(evaluator.initial_values())[0]


def add_project_lines(project, reporter: Reporter = NULL_REPORTER, options: LineStageOptions = LineStageOptions(),
                      adjustment: PointAdjustment | None = None, executor: Executor | None = None,
                      cache: "ImageCache | None" = None) -> tuple[object, dict]:
    """The line stage as ``omnisfm reconstruct`` and the walkthrough's Lines step run it after the points: the
    lines detected, matched, triangulated and adjusted with the poses fixed (:func:`reconstruct_project_lines`),
    then adjusted together with the points (:func:`adjust_with_points` with ``adjustment``, the point
    adjustment's settings; None: not run, the poses and the lens stay as ``omnisfm lines`` keeps them). Returns (the project with the line tracks, the 3D segments, the joint
    poses, points and lens where the joint result is kept, and a "lines" step in its log; RESULT.json's line
    keys: ``lines3d`` (count), ``line_rms_px`` and ``lines`` (:meth:`LineReconstruction.summary` plus
    ``segments`` (L, 6) world, ``track_ids``, ``line_rms_px`` per line and ``joint``, the joint adjustment's
    record: whether it was kept and why, the points' RMS before / after, θ(r)'s change, the lines' RMS before /
    after)). A line stage that fails to estimate leaves the project without 3D segments and says why in
    ``lines["error"]`` (the points stand). ``executor``: where the arcs and the pair matching run, one task per
    image and per pair (:func:`match_arcs`; None: in this process; the same result on any). ``cache``: the project
    folder's :class:`core.io.image_cache.ImageCache` (None: none): the images' arcs of an earlier run with the same
    calibration are read from it, the others stored; what went wrong with it (a damaged entry, recomputed) is in
    ``lines["warnings"]``."""
    from dataclasses import replace
    from datetime import datetime, timezone

    from core.scene.project import StepRecord

    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    model = project.calibration.model.name if project.calibration is not None else ""
    reporter.update(0.0, "lines: arcs, matching, triangulation")
    earlier = 0 if cache is None else len(cache.warnings)      # the points' own, said with them
    try:
        updated, result = reconstruct_project_lines(project, options, SubReporter(reporter, 0.0, 0.6),
                                                    executor=executor, cache=cache)
    except EstimationError as exc:
        rec = replace(project.reconstruction, lines3d=np.zeros((0, 6)), line_track_ids=np.zeros(0, np.int64))
        record = StepRecord("lines", model, 0, 0.0, f"line stage failed: {exc}", stamp)
        return replace(project, reconstruction=rec, log=project.log + (record,)), \
            {"lines3d": 0, "lines": {"lines3d": 0, "error": str(exc), **_cache_warnings(cache, earlier)}}
    if adjustment is not None:
        reporter.update(0.6, f"lines: adjusting {len(result)} lines with the points")
        updated, result = adjust_with_points(updated, result, adjustment, options, SubReporter(reporter, 0.6, 1.0))
        result = replace(result, seconds=result.seconds + float(result.joint.get("seconds", 0.0)))
    s = result.summary()
    rejected = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in s["rejected"].items() if v) or "none"
    message = (f"{len(result)} 3D line segments from {s['candidate_tracks']} line tracks "
               f"(rejected: {rejected}), RMS {s['rms_px']:.3f} px"
               + (f"; {result.joint['reason']}" if result.joint else ""))
    reporter.update(1.0, f"lines: {message}")
    numbers = {"rms_px": s["rms_px"], "candidate_tracks": s["candidate_tracks"]}
    numbers.update({k: v for k, v in result.joint.items() if isinstance(v, float) and np.isfinite(v)})
    if result.joint:
        numbers["joint_kept"] = float(bool(result.joint["kept"]))
    record = StepRecord("lines", model, len(result), float(result.seconds), message, stamp, numbers)
    doc = dict(s, segments=[[float(v) for v in row] for row in result.segments],
               track_ids=[int(v) for v in result.track_ids], line_rms_px=[float(v) for v in result.rms_px],
               joint=_json_record(result.joint), verdict=stage_verdict(result, adjustment).to_dict(),
               **_cache_warnings(cache, earlier))
    updated = replace(updated, reconstruction=replace(updated.reconstruction, lines3d=result.segments))
    return replace(updated, log=updated.log + (record,)), {"lines3d": len(result), "line_rms_px": s["rms_px"],
                                                           "lines": doc}


def _cache_warnings(cache: "ImageCache | None", earlier: int) -> dict:
    """``{"warnings": [...]}``: what went wrong with the cache after its first ``earlier`` warnings (a damaged
    entry, a folder not writable); nothing when all went well."""
    new = [] if cache is None else list(cache.warnings[earlier:])
    return {"warnings": new} if new else {}


def stage_verdict(result: LineReconstruction, adjustment: PointAdjustment | None):
    """The line stage's :func:`core.pipeline.verdict.lines_verdict`: its count, rejections and RMS against the
    points' RMS (after the joint adjustment where it was kept, else before it; unknown without one: the assumed
    noise ``adjustment.sigma_px`` is the bound then) and whether the joint adjustment was kept."""
    from core.pipeline.verdict import lines_verdict

    joint = result.joint
    points_rms = joint.get("points_rms_px_after" if joint.get("kept") else "points_rms_px_before", 0.0)
    sigma = (adjustment or PointAdjustment()).sigma_px
    return lines_verdict(len(result), result.n_candidate_tracks, int(sum(result.rejected.values())),
                         float(result.overall_rms_px), float(points_rms), sigma,
                         joint.get("kept") if "points_rms_px_before" in joint else None, joint.get("reason", ""))


def _json_record(record: dict) -> dict:
    """A joint record with JSON values (a non-finite number as None)."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in record.items()}

"""Line correspondences of one image pair, for editing (the app's "Auto-match lines").

Two ways, the first that the data allow:

* **posed** (a calibrated camera and the poses cam_from_world of both images, e.g. a reconstruction): the
  great-circle arcs of both images matched by the line stage's pair matching
  (:func:`core.pipeline.lines.multi_view_lines.match_view_pair`: the interpretation planes cut in a 3D line
  seen in front of both cameras over overlapping intervals (the epipolar constraint on the sphere), the image on
  both sides of it alike), each match with the line's other arcs in either image joined
  (:func:`core.pipeline.lines.multi_view_lines.join_line_pieces`, on the line its two planes meet in). The same
  detection and matching as ``omnisfm reconstruct``'s line stage for that pair.
* **point-guided** (no calibration, or no poses of the pair): straight segments (LSD,
  :func:`core.features.segments.detect_segments`, inside the view fields) matched by their band descriptors
  among the pairs that at least ``min_support`` of the pair's point matches lie near both
  (:func:`core.features.line_matching.match_segments`). Under a fish-eye the segments are the nearly straight
  pieces of the curved lines.

Either gives end points (M, 4) [x0, y0, x1, y1] px in each image, the rows of new line tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter
from core.geometry.lines import plucker_from_planes
from core.pipeline.lines.multi_view_lines import (LineStageOptions, arc_end_pixels, join_line_pieces,
                                                  line_end_pixels, match_view_pair, view_arcs_of_images)
from core.viewfield.precalibration import ViewField

if TYPE_CHECKING:
    from core.io.image_cache import ImageCache

#: the ways :func:`match_pair_lines` matches
METHODS = ("posed", "point-guided")


@dataclass(frozen=True, eq=False)
class PairLineMatches:
    """Matched line segments of images i and j: segments_i, segments_j (M, 4) [x0, y0, x1, y1] px; method (one of
    :data:`METHODS`); candidates (2,) the arcs or segments found in each image; warnings: what went wrong with the
    project's cache of the arcs (a damaged entry, detected again), one sentence each."""

    segments_i: np.ndarray
    segments_j: np.ndarray
    method: str
    candidates: tuple[int, int]
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.segments_i)


def match_posed_pair(image_i: np.ndarray, camera_i: Camera, pose_i: Rigid3, image_j: np.ndarray, camera_j: Camera,
                     pose_j: Rigid3, options: LineStageOptions = LineStageOptions(),
                     reporter: Reporter = NULL_REPORTER, cache: "ImageCache | None" = None) -> PairLineMatches:
    """The posed way (module docstring): camera_i, camera_j calibrated (each image's view field), pose_i,
    pose_j cam_from_world; the arcs of an image that the project's ``cache`` (:class:`core.io.image_cache.ImageCache`)
    holds for its camera are read from it, the others detected and stored (the line stage's step 1,
    :func:`core.pipeline.lines.multi_view_lines.view_arcs_of_images`)."""
    def arcs(image, camera, pose):
        return view_arcs_of_images([image], [camera], pose.R[None], pose.t[None], options, cache)[0]

    reporter.update(0.05, "auto-match lines: arcs of the left image")
    view_i = arcs(image_i, camera_i, pose_i)
    reporter.check_cancelled()
    reporter.update(0.4, "auto-match lines: arcs of the right image")
    view_j = arcs(image_j, camera_j, pose_j)
    reporter.check_cancelled()
    reporter.update(0.75, f"auto-match lines: matching {len(view_i.normals)} and {len(view_j.normals)} arcs")
    m = match_view_pair(image_i, camera_i, view_i, image_j, camera_j, view_j, options)
    tracks = [{0: int(a), 1: int(b)} for a, b in m]
    views, joined = [view_i, view_j], tracks
    lines = plucker_from_planes(view_i.world_planes()[m[:, 0]], view_j.world_planes()[m[:, 1]]).reshape(-1, 6)
    lines = lines / np.linalg.norm(lines, axis=1, keepdims=True) if len(m) else lines
    if options.join_pieces != "off" and len(m):     # the line stage's step 4: a line's other arcs join its match
        views, joined, _ = join_line_pieces(views, tracks, lines, [camera_i, camera_j], options)
    # an arc as matched: its end pixels; one with other arcs joined: its ends on the line, as the line stage's tracks
    segments = [np.array([(arc_end_pixels(views[s], new[s], cam) if new[s] == old[s] else
                           line_end_pixels(line, views[s], new[s], cam)).reshape(4)
                          for old, new, line in zip(tracks, joined, lines)]).reshape(-1, 4)
                for s, cam in enumerate((camera_i, camera_j))]
    seg_i, seg_j = segments
    reporter.update(1.0, f"auto-match lines: {len(m)} line matches")
    return PairLineMatches(seg_i, seg_j, "posed", (len(view_i.normals), len(view_j.normals)),
                           () if cache is None else tuple(cache.warnings))


def match_guided_by_points(image_i: np.ndarray, view_field_i: ViewField | None, image_j: np.ndarray,
                           view_field_j: ViewField | None, point_matches: np.ndarray,
                           reporter: Reporter = NULL_REPORTER) -> PairLineMatches:
    """The point-guided way (module docstring): point_matches (N, 4) [xi, yi, xj, yj] px of the pair."""
    from core.features.line_matching import LineMatchOptions, match_segments
    from core.features.segments import detect_segments

    points = np.asarray(point_matches, float).reshape(-1, 4)
    options = LineMatchOptions()
    if len(points) < options.min_support:
        raise InputError(f"auto-matching lines without a calibration needs at least {options.min_support} point "
                         f"matches of the pair to guide it, the pair has {len(points)}: auto-match points first")
    reporter.update(0.05, "auto-match lines: straight segments of both images")
    seg_i = detect_segments(image_i, view_field=view_field_i)
    reporter.check_cancelled()
    seg_j = detect_segments(image_j, view_field=view_field_j)
    reporter.check_cancelled()
    reporter.update(0.5, f"auto-match lines: matching {len(seg_i)} and {len(seg_j)} segments")
    found = match_segments(image_i, seg_i, image_j, seg_j, options, point_matches=points)
    reporter.update(1.0, f"auto-match lines: {len(found.index1)} line matches")
    return PairLineMatches(seg_i[found.index1].reshape(-1, 4), seg_j[found.index2].reshape(-1, 4), "point-guided",
                           (len(seg_i), len(seg_j)))


def match_pair_lines(image_i: np.ndarray, image_j: np.ndarray, view_field_i: ViewField | None,
                     view_field_j: ViewField | None, point_matches: np.ndarray, calibration: Camera | None = None,
                     poses: tuple[Rigid3, Rigid3] | None = None,
                     reporter: Reporter = NULL_REPORTER, cache: "ImageCache | None" = None) -> PairLineMatches:
    """Line correspondences of images i and j: posed with a ``calibration`` and the ``poses`` (cam_from_world
    of i and j) of both (the arcs through ``cache``, :func:`match_posed_pair`), else guided by the pair's
    ``point_matches`` (N, 4) (module docstring)."""
    from dataclasses import replace

    if calibration is not None and poses is not None:
        cams = [calibration if vf is None else replace(calibration, view_field=vf)
                for vf in (view_field_i, view_field_j)]
        return match_posed_pair(image_i, cams[0], poses[0], image_j, cams[1], poses[1], reporter=reporter,
                                cache=cache)
    return match_guided_by_points(image_i, view_field_i, image_j, view_field_j, point_matches, reporter)


__all__ = ["METHODS", "PairLineMatches", "match_guided_by_points", "match_pair_lines", "match_posed_pair"]

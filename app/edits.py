"""The project edits of the desktop app, as plain functions ``Project -> Project`` (no Qt).

Each function returns a new immutable :class:`Project`; the undo commands of
:mod:`app.commands_undo` keep the old and the new one. The per-observation inlier mask
(``point_inlier``, aligned with the rows of ``points.obs``) stays aligned: deleting a track deletes
its rows of the mask, moving keeps them, a hand-clicked observation is marked inlier (the user
vouches for it), and automatic matching drops the mask (the new tentative matches have no
estimation yet).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from core.geometry.transforms import Rigid3, relative_pose
from core.jobs import SubReporter
from core.pipeline.lines.pair_lines import match_pair_lines
from core.scene.project import Project
from core.scene.tracks import LineTracks, TrackError, Tracks
from core.viewfield.precalibration import ViewField


# ---- view field and nominal field of view ---------------------------------------------------------
def with_view_field(project: Project, image: int, view_field: ViewField | None) -> Project:
    """The project with image ``image``'s view field replaced."""
    images = list(project.images)
    images[image] = replace(images[image], view_field=view_field)
    return replace(project, images=tuple(images))


def with_sensor_view_field(project: Project, sensor: int, view_field: ViewField | None) -> Project:
    """The project with lens ``sensor`` of its rig given ``view_field`` (in that lens's region pixels, as
    :class:`core.scene.rig.RigSensor` keeps it): what the rig calibration takes instead of detecting it."""
    rig = project.rig
    if rig is None:
        raise TrackError("the project has no camera rig: there is no lens view field to set")
    return replace(project, rig=rig.with_sensor(sensor, replace(rig.sensors[sensor], view_field=view_field)))


def lens_of_image(project: Project, image: int) -> int | None:
    """The rig lens whose own file image ``image`` is (a rig of one file per lens), else None."""
    rig, path = project.rig, project.images[image].path
    if rig is None or rig.layout != "files":
        return None
    return next((frame.files.index(path) for frame in project.rig_frames if path in frame.files), None)


def with_fov(project: Project, fov_deg: float | None) -> Project:
    """The project with the nominal field of view (degrees, in (0, 360]) replaced."""
    if fov_deg is not None and not 0.0 < float(fov_deg) <= 360.0:
        raise TrackError(f"the nominal field of view must be in (0, 360] degrees, got {fov_deg}")
    return replace(project, fov_deg=None if fov_deg is None else float(fov_deg))


# ---- point tracks ------------------------------------------------------------------------------------
def _with_points(project: Project, obs: np.ndarray, inlier: np.ndarray | None) -> Project:
    return replace(project, points=Tracks(obs), point_inlier=inlier)


def _check_image(project: Project, image: int) -> int:
    if not 0 <= int(image) < len(project.images):
        raise TrackError(f"image index {image} is not in [0, {len(project.images)})")
    return int(image)


def add_point_track(project: Project, observations: dict[int, tuple[float, float]]) -> tuple[Project, int]:
    """A new track observed at ``{image: (x, y)}`` (two or more images); returns (project, id)."""
    if len(observations) < 2:
        raise TrackError("a new track needs observations in at least two images")
    tid = project.points.next_track_id()
    points = project.points
    for image, xy in observations.items():
        points = points.add(tid, _check_image(project, image), xy)
    return _appended(project, points, len(observations)), tid


def add_point_observation(project: Project, track_id: int, image: int, xy) -> Project:
    """Extend track ``track_id`` with an observation in ``image``."""
    if track_id not in set(project.points.track_ids.tolist()):
        raise TrackError(f"there is no point track {track_id}")
    points = project.points.add(track_id, _check_image(project, image), xy)
    return _appended(project, points, 1)


def _appended(project: Project, points: Tracks, n_new: int) -> Project:
    inlier = project.point_inlier
    if inlier is not None:
        inlier = np.concatenate([inlier, np.ones(n_new, bool)])  # hand-clicked: vouched for
    return replace(project, points=points, point_inlier=inlier)


def move_point(project: Project, track_id: int, image: int, xy) -> Project:
    """Move the observation of ``track_id`` in ``image`` to ``xy`` (the mask is unchanged)."""
    return replace(project, points=project.points.move(track_id, image, xy))


def delete_point_tracks(project: Project, track_ids) -> Project:
    """Remove every observation of the given tracks."""
    ids = np.asarray(list(track_ids), np.int64)
    missing = np.setdiff1d(ids, project.points.track_ids)
    if len(missing):
        raise TrackError(f"there is no point track {int(missing[0])}")
    keep = ~np.isin(project.points.track_column, ids)
    inlier = None if project.point_inlier is None else project.point_inlier[keep]
    return _with_points(project, project.points.obs[keep], inlier)


def duplicate_mask(project: Project, i: int, j: int, matches: np.ndarray, tol_px: float) -> np.ndarray:
    """(N,) True where a match (N, 4) ``[xi, yi, xj, yj]`` lies within ``tol_px`` (in both images) of a
    track already seen in images i and j, or of an earlier match of ``matches``."""
    from scipy.spatial import cKDTree

    m = np.asarray(matches, np.float64).reshape(-1, 4)
    _, xy_i, xy_j = project.points.pair(i, j)
    existing = np.hstack([xy_i, xy_j]).reshape(-1, 4)
    dup = np.zeros(len(m), bool)
    if len(existing) and len(m):
        dist, _ = cKDTree(existing).query(m, p=np.inf, distance_upper_bound=tol_px)
        dup = dist <= tol_px
    if len(m) > 1:  # of two near-identical new matches the earlier one (better scored) stays
        close = cKDTree(m).query_pairs(tol_px, p=np.inf, output_type="ndarray")
        dup[close.max(axis=1)] = True
    return dup


def add_matches(project: Project, i: int, j: int, matches: np.ndarray, *,
                duplicate_px: float | None = None, inlier: bool | None = None) -> tuple[Project, np.ndarray]:
    """New two-view tracks from matches (N, 4) ``[xi, yi, xj, yj]``; returns (project, ids).

    With ``duplicate_px`` the matches that :func:`duplicate_mask` flags at that distance are not added
    (ids are given to the added ones only). Tentative matches (``inlier`` None) drop the inlier mask: they have
    not been through an estimation yet. Matches that were (``inlier`` True or False, e.g. guided matches, all
    on the epipolar curves of the calibration) keep the mask of the other tracks and get that flag.
    """
    i, j = _check_image(project, i), _check_image(project, j)
    if i == j:
        raise TrackError("matches need two different images")
    m = np.asarray(matches, np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(m)):
        raise TrackError("matches must be finite numbers")
    if duplicate_px is not None:
        if not (np.isfinite(duplicate_px) and duplicate_px >= 0):
            raise TrackError(f"duplicate_px must be a distance >= 0, got {duplicate_px!r}")
        m = m[~duplicate_mask(project, i, j, m, float(duplicate_px))]
    ids = project.points.next_track_id() + np.arange(len(m))
    rows_i = np.column_stack([ids, np.full(len(m), i), m[:, :2]])
    rows_j = np.column_stack([ids, np.full(len(m), j), m[:, 2:]])
    obs = np.vstack([project.points.obs, rows_i, rows_j])
    mask = None
    if inlier is not None and project.point_inlier is not None:
        mask = np.concatenate([np.asarray(project.point_inlier, bool), np.full(2 * len(m), bool(inlier))])
    return _with_points(project, obs, mask), ids


# ---- line tracks -----------------------------------------------------------------------------------
def add_line_track(project: Project, segments: dict[int, tuple[float, float, float, float]]
                   ) -> tuple[Project, int]:
    """A new line track with segments ``{image: (x0, y0, x1, y1)}`` (two or more images)."""
    if len(segments) < 2:
        raise TrackError("a new line track needs segments in at least two images")
    tid = project.lines.next_track_id()
    lines = project.lines
    for image, seg in segments.items():
        seg = np.asarray(seg, float).reshape(4)
        if np.hypot(seg[2] - seg[0], seg[3] - seg[1]) < 1e-6:
            raise TrackError("a line segment needs two different endpoints")
        lines = lines.add(tid, _check_image(project, image), seg)
    return replace(project, lines=lines), tid


#: automatic line matches whose end points lie within this distance (px, both ends, in both images) of a line
#: track of the pair are not added again
LINE_DUPLICATE_PX = 1.0


def _same_segments(a: np.ndarray, b: np.ndarray, tol_px: float) -> np.ndarray:
    """(A, B) whether segments a (A, 4) and b (B, 4) have both end points within tol_px (either order)."""
    def ends(x, y):
        return np.maximum(np.linalg.norm(x[:, None, :2] - y[None, :, :2], axis=2),
                          np.linalg.norm(x[:, None, 2:] - y[None, :, 2:], axis=2))
    return np.minimum(ends(a, b), ends(a, b[:, [2, 3, 0, 1]])) <= tol_px


def add_line_matches(project: Project, i: int, j: int, segments_i: np.ndarray, segments_j: np.ndarray,
                     duplicate_px: float = LINE_DUPLICATE_PX) -> tuple[Project, np.ndarray]:
    """New two-view line tracks from matched segments (M, 4) [x0, y0, x1, y1] of images i and j; those that repeat a
    line track of the pair (within ``duplicate_px`` in both images) are left out. Returns (project, new ids)."""
    i, j = _check_image(project, i), _check_image(project, j)
    if i == j:
        raise TrackError("line matches need two different images")
    a, b = (np.asarray(s, np.float64).reshape(-1, 4) for s in (segments_i, segments_j))
    if len(a) != len(b) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise TrackError(f"line matches need finite segments (M, 4) in both images, got {a.shape} and {b.shape}")
    ids_old, old_i, old_j = pair_lines(project, i, j)
    seen = np.all(np.isfinite(old_i), axis=1) & np.all(np.isfinite(old_j), axis=1)
    repeat = (_same_segments(a, old_i[seen], duplicate_px) & _same_segments(b, old_j[seen], duplicate_px)).any(axis=1)
    a, b = a[~repeat], b[~repeat]
    ids = project.lines.next_track_id() + np.arange(len(a))
    rows = np.vstack([np.column_stack([ids, np.full(len(a), i), a]), np.column_stack([ids, np.full(len(b), j), b])])
    return replace(project, lines=LineTracks(np.vstack([project.lines.obs, rows]))), ids


def move_line(project: Project, track_id: int, image: int, segment) -> Project:
    """Move the segment of line track ``track_id`` in ``image``; an automatic track (of a run of the line stage)
    so edited becomes the user's (:attr:`core.scene.project.Project.automatic_line_tracks`): the next run keeps
    it instead of replacing it."""
    return replace(project, lines=project.lines.move(track_id, image, segment),
                   automatic_line_tracks=project.automatic_line_tracks - {int(track_id)})


def delete_line_tracks(project: Project, track_ids) -> Project:
    ids = np.asarray(list(track_ids), np.int64)
    missing = np.setdiff1d(ids, project.lines.track_ids)
    if len(missing):
        raise TrackError(f"there is no line track {int(missing[0])}")
    keep = ~np.isin(project.lines.track_column, ids)
    return replace(project, lines=LineTracks(project.lines.obs[keep]))


# ---- what the pair view and the table show --------------------------------------------------------
#: what the residual column shows when no walkthrough step set the flags
REPROJECTION_SOURCE = ("The reprojection error (px) of the reconstruction's 3D point, RMS over the two images "
                       "(empty without a reconstructed point)")


@dataclass(frozen=True)
class PairRows:
    """The point tracks of an image pair (i, j): ids (N,), xy_i (N, 2), xy_j (N, 2) with NaN where
    a track is not seen in that image (tracks seen in either image are listed), inlier (N,) bool
    or None without a mask, residual (N,) px (NaN where unknown); residual_header and residual_source: the
    residual's column title and what it is (the residual of the step whose flags ``inlier`` are, else the
    reconstruction's reprojection error)."""

    ids: np.ndarray
    xy_i: np.ndarray
    xy_j: np.ndarray
    inlier: np.ndarray | None
    residual: np.ndarray
    residual_header: str = "reprojection px"
    residual_source: str = REPROJECTION_SOURCE

    def __len__(self) -> int:
        return len(self.ids)


def _image_rows(project: Project, image: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row index into points.obs (N,) of each id's observation in ``image`` (-1 where none), found mask."""
    pts = project.points
    rows = np.flatnonzero(pts.image_column == image)
    out = np.full(len(ids), -1, np.int64)
    if not len(rows) or not len(ids):
        return out, out >= 0
    tid = pts.track_column[rows]
    order = np.argsort(tid)
    sorted_tid = tid[order]
    pos = np.minimum(np.searchsorted(sorted_tid, ids), len(sorted_tid) - 1)
    found = sorted_tid[pos] == ids
    out[found] = rows[order[pos[found]]]
    return out, found


def reprojection_errors(project: Project, image: int, track_ids: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Pixel distance (N,) between observations xy (N, 2) of tracks in ``image`` and the reprojected
    reconstructed points (NaN without calibration, a valid pose or a 3D point, or if invisible)."""
    out = np.full(len(track_ids), np.nan)
    rec, cam = project.reconstruction, project.calibration
    if rec is None or cam is None or not len(track_ids) or image >= len(rec.pose_valid) \
            or not rec.pose_valid[image] or not len(rec.point_track_ids):
        return out
    order = np.argsort(rec.point_track_ids)
    sorted_ids = rec.point_track_ids[order]
    pos = np.minimum(np.searchsorted(sorted_ids, track_ids), len(sorted_ids) - 1)
    has = (sorted_ids[pos] == track_ids) & np.all(np.isfinite(xy), axis=1)
    if not has.any():
        return out
    X = rec.points3d[order[pos[has]]]
    X_cam = rec.cams_from_world[image].apply(X)
    pixels, visible = cam.rays_to_pixels(X_cam)
    err = np.linalg.norm(pixels - xy[has], axis=1)
    out[np.flatnonzero(has)] = np.where(visible, err, np.nan)
    return out


def pair_rows(project: Project, i: int, j: int) -> PairRows:
    """The tracks of images i and j (seen in at least one of them), sorted by id. The residual is the one the
    walkthrough step that set the inlier flags classified the pair's matches by (px, the numbers of its
    histogram; NaN for tracks it did not judge), else the RMS over both images of the reprojection error."""
    pts = project.points
    in_pair = np.isin(pts.image_column, [i, j])
    ids = np.unique(pts.track_column[in_pair])
    xy = []
    inl = []
    for image in (i, j):
        rows, found = _image_rows(project, image, ids)
        c = np.full((len(ids), 2), np.nan)
        c[found] = pts.obs[rows[found], 2:]
        xy.append(c)
        if project.point_inlier is not None:
            ok = np.ones(len(ids), bool)
            ok[found] = project.point_inlier[rows[found]]
            inl.append(ok)
    inlier = None if project.point_inlier is None else inl[0] & inl[1]
    step = project.inlier_step_result() if inlier is not None else None
    if step is not None and step.residuals_px is not None and step.track_ids is not None \
            and step.pair is not None and set(step.pair) == {i, j}:
        residual = np.full(len(ids), np.nan)
        judged = np.isin(step.track_ids, ids)
        residual[np.searchsorted(ids, step.track_ids[judged])] = step.residuals_px[judged]
        name = step.title.split(" (")[0]
        threshold = "" if step.threshold_px is None else f"; inliers up to its threshold {step.threshold_px:.2f} px"
        return PairRows(ids, xy[0], xy[1], inlier, residual, f"residual px ({name})",
                        f"The residual (px) by which the walkthrough step '{step.title}' set the inlier flags: the "
                        f"epipolar error of each match (the square root of eq. 11) in pixels{threshold}")
    err_i = reprojection_errors(project, i, ids, xy[0])
    err_j = reprojection_errors(project, j, ids, xy[1])
    with np.errstate(invalid="ignore"):
        stacked = np.stack([err_i, err_j], axis=1)
        n = np.sum(np.isfinite(stacked), axis=1)
        rms = np.sqrt(np.nansum(stacked**2, axis=1) / np.maximum(n, 1))
    residual = np.where(n > 0, rms, np.nan)
    return PairRows(ids, xy[0], xy[1], inlier, residual)


def pair_lines(project: Project, i: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line tracks of images i, j: ids (K,), segments in i (K, 4) and in j (NaN where absent)."""
    lines = project.lines
    ids = np.unique(lines.track_column[np.isin(lines.image_column, [i, j])])
    segs = []
    for image in (i, j):
        s = np.full((len(ids), 4), np.nan)
        tid, c = lines.in_image(image)
        s[np.searchsorted(ids, tid)] = c  # every id seen in image is in ids
        segs.append(s)
    return ids, segs[0], segs[1]


# ---- background jobs (plain functions for the JobRunner: no Qt, no document) -----------------------
def _read_image(path):
    from core.io.images import read_image

    return read_image(path)


def _whole_image_field(img: np.ndarray) -> ViewField:
    h, w = img.shape[:2]
    return ViewField.circle((w - 1) / 2.0, (h - 1) / 2.0, 0.5 * float(np.hypot(w, h)))


@dataclass(frozen=True)
class AutoMatch:
    """What :func:`automatch` found: ``xy`` (N, 4) tentative matches ``[xi, yi, xj, yj]`` px, best score first, and
    ``detected``: the view fields detected for the images that had none (None for an image that had one, or where
    no boundary was found and the whole image was searched)."""

    xy: np.ndarray
    detected: tuple[ViewField | None, ViewField | None]


def automatch(path_i, path_j, view_field_i: ViewField | None, view_field_j: ViewField | None, *,
              detect_missing: bool = True, reporter) -> AutoMatch:
    """Tentative matches between two image files (SIFT with the measured STRONG_FEATURES of
    :mod:`core.features.guided`, docs/matching.md) inside the view fields. With ``detect_missing`` (one lens per
    image: not a rig's frames, whose lenses share a file) an image without a view field gets one detected here
    (:func:`core.viewfield.detect_view_field`), so no match lands in the dark outside the lens's circle; the
    whole image where none is known or found."""
    from core.errors import EstimationError
    from core.features.guided import STRONG_FEATURES
    from core.features.points import match_images
    from core.viewfield import detect_view_field

    reporter.update(0.05, "auto-match: reading images")
    images = (_read_image(path_i), _read_image(path_j))
    reporter.check_cancelled()
    detected, fields = [None, None], []
    for k, (img, given) in enumerate(zip(images, (view_field_i, view_field_j))):
        if given is None and detect_missing:
            reporter.update(0.1, f"auto-match: detecting the view field of image {'ij'[k]}")
            try:
                detected[k] = detect_view_field(img).view_field
            except EstimationError:
                pass
            reporter.check_cancelled()
        fields.append(given or detected[k] or _whole_image_field(img))
    reporter.update(0.2, "auto-match: detecting and matching SIFT points")
    matches = match_images(images[0], images[1], fields[0], fields[1], STRONG_FEATURES)
    reporter.check_cancelled()
    reporter.update(1.0, f"auto-match: {len(matches.xy)} matches")
    return AutoMatch(matches.xy, (detected[0], detected[1]))


def pair_poses(project: Project, i: int, j: int) -> tuple[Rigid3, Rigid3] | None:
    """cam_from_world of images i and j in the project's reconstruction when it poses both apart (the epipolar
    geometry of the pair: :func:`reconstruction_pose`), else None."""
    if reconstruction_pose(project, i, j) is None:
        return None
    rec = project.reconstruction
    return rec.cam_from_world(i), rec.cam_from_world(j)


def automatch_lines(path_i, path_j, view_field_i: ViewField | None, view_field_j: ViewField | None,
                    point_matches: np.ndarray, calibration=None, poses: tuple[Rigid3, Rigid3] | None = None, *,
                    reporter, cache_folder=None):
    """Line correspondences of two image files (:func:`core.pipeline.lines.pair_lines.match_pair_lines`: with the
    calibration and the poses of the pair when given, else guided by its point matches (N, 4)); the images' arcs
    from the cache of the project folder ``cache_folder`` where it holds them for the calibration (the line stage
    of ``omnisfm reconstruct`` and the walkthrough's Lines step share it; :mod:`core.io.image_cache`; None: no
    cache)."""
    from core.io.image_cache import ImageCache

    reporter.update(0.0, "auto-match lines: reading images")
    img_i, img_j = _read_image(path_i), _read_image(path_j)
    reporter.check_cancelled()
    cache = None if cache_folder is None else ImageCache(cache_folder)
    return match_pair_lines(img_i, img_j, view_field_i, view_field_j, point_matches, calibration, poses, reporter,
                            cache)


#: guided matches within this distance (px, in both images) of a match already in the pair are not added
GUIDED_DUPLICATE_PX = 1.0


def reconstruction_pose(project: Project, i: int, j: int) -> Rigid3 | None:
    """cam_j_from_cam_i (X_j = R X_i + t) of the project's reconstruction, or None when it lacks a pose of
    either image or they were taken from one place (a rotation has no epipolar curves:
    :func:`core.pipeline.multi_view.posed_matching.has_baseline`)."""
    from core.pipeline.multi_view.posed_matching import has_baseline

    rec = project.reconstruction
    if rec is None or len(rec.cams_from_world) != len(project.images) or not has_baseline(rec, i, j):
        return None
    return relative_pose(rec.cam_from_world(i), rec.cam_from_world(j))


def guided_match(path_i, path_j, camera, view_field_i: ViewField | None, view_field_j: ViewField | None, *,
                 reporter, pose: Rigid3 | None = None) -> np.ndarray:
    """Matches (N, 4) [xi, yi, xj, yj] along the epipolar curves of a calibration, as the second pass of
    ``omnisfm autocalibrate``: features of STRONG_FEATURES (:mod:`core.features.guided`), the two-view
    search :func:`core.features.guided.match_two_views` (options ``core.pipeline.two_view.autocalibrate.GUIDED``)
    through ``camera`` with its view field replaced by each image's (the camera's own where one is
    None), then least-squares refinement of the guided matches
    (:func:`core.pipeline.two_view.autocalibrate.refine_guided`; skipped for images detected on a reduced copy).
    pose: cam_j_from_cam_i of a reconstruction holding both images (:func:`reconstruction_pose`): the matching
    follows its epipolar curves instead of a first E from the pair's tentative matches
    (:func:`core.features.guided.match_with_pose`; the remedy for pairs those cannot resolve).
    Raises EstimationError when no essential matrix through the calibration explains the matches."""
    from core.cameras.base import Camera
    from core.errors import EstimationError
    from core.features.guided import STRONG_FEATURES, match_two_views, match_with_pose
    from core.features.points import detect_features, match_features
    from core.pipeline.two_view.autocalibrate import GUIDED, refine_guided, refinement_possible

    vf_i = view_field_i or camera.view_field
    vf_j = view_field_j or camera.view_field
    cam_i, cam_j = Camera(camera.model, camera.params, vf_i), Camera(camera.model, camera.params, vf_j)
    reporter.update(0.02, "guided matching: reading images")
    img_i, img_j = _read_image(path_i), _read_image(path_j)
    reporter.check_cancelled()
    reporter.update(0.1, "guided matching: detecting features")
    f_i = detect_features(img_i, vf_i, STRONG_FEATURES)
    reporter.check_cancelled()
    f_j = detect_features(img_j, vf_j, STRONG_FEATURES)
    reporter.check_cancelled()
    if pose is not None:
        reporter.update(0.4, "guided matching: along the epipolar curves of the reconstruction's poses")
        found = match_with_pose((f_i, f_j), cam_i, (pose.R, pose.t), cam_j, GUIDED)
        if not found.guided:
            raise EstimationError("guided matching found no matches along the epipolar curves of the "
                                  "reconstruction's poses (were these images reconstructed with this calibration?)")
    else:
        reporter.update(0.4, "guided matching: tentative matches and the essential matrix")
        tentative = match_features(f_i, f_j, STRONG_FEATURES)
        reporter.check_cancelled()
        found = match_two_views(img_i, img_j, vf_i, cam_i, vf_j, cam_j, GUIDED, features=(f_i, f_j),
                                tentative=tentative)
        if not found.guided:
            raise EstimationError(f"guided matching found no essential matrix through the calibration that "
                                  f"explains the {len(tentative.xy)} tentative matches (is the calibration "
                                  f"of this camera?)")
    reporter.check_cancelled()
    matches = found.matches
    if refinement_possible(vf_i, vf_j, STRONG_FEATURES):
        reporter.update(0.75, f"guided matching: refining {len(matches.xy)} matches")
        matches = refine_guided(matches, f_i, f_j, img_i, img_j, vf_i, vf_j)
    reporter.check_cancelled()
    reporter.update(1.0, f"guided matching: {len(matches.xy)} matches")
    return matches.xy


def detect_in_file(path, *, reporter):
    """:func:`core.viewfield.detect_view_field` on an image file; returns its DetectionResult."""
    from core.viewfield import detect_view_field

    reporter.update(0.02, "view field: reading the image")
    return detect_view_field(_read_image(path), reporter=reporter)


def images_of_lens(project: Project, image: int) -> list[int]:
    """The images (project indices, sorted) taken with the lens of image ``image``: the other files of its rig lens
    (a rig of one file per lens), else the images of its size (one lens, as ``omnisfm reconstruct`` detects)."""
    lens = lens_of_image(project, image)
    if lens is not None:
        return [k for k in range(len(project.images)) if lens_of_image(project, k) == lens]
    size = tuple(project.images[image].size)
    return [k for k, im in enumerate(project.images) if tuple(im.size) == size]


def _read_lens_images(paths, reporter, what: str) -> list:
    """The image files of one lens read, reporting progress over [0, 0.1] as "<what>: reading image k of N"."""
    images = []
    for k, path in enumerate(paths):
        reporter.check_cancelled()
        reporter.update(0.1 * k / len(paths), f"{what}: reading image {k + 1} of {len(paths)}")
        images.append(_read_image(path))
    return images


def detect_lens_in_files(paths, names, *, reporter, cache_folder=None):
    """The view field of one lens over its image files (N >= 2, one size), as ``omnisfm reconstruct`` detects it:
    :func:`core.viewfield.joint.lens_view_fields` (the images' own fits where they agree with the joint one, else
    the joint one, else the image centre and the half diagonal), with a mirror's inner boundary found over them
    (:func:`core.viewfield.inner.with_inner_boundary`); the images' own detections from the cache of the project
    folder ``cache_folder`` where it holds them (:mod:`core.io.image_cache`; None: no cache). Returns
    (LensViewFields, view fields (N,) to use)."""
    from core.io.image_cache import ImageCache
    from core.viewfield.inner import with_inner_boundary
    from core.viewfield.joint import lens_view_fields

    images = _read_lens_images(paths, reporter, "view field")
    cache = None if cache_folder is None else ImageCache(cache_folder)
    lens = lens_view_fields(images, names, reporter=SubReporter(reporter, 0.1, 0.9), cache=cache)
    if cache is not None and cache.warnings:      # a damaged entry, an unwritable folder: said with the result
        lens = replace(lens, message="; ".join([lens.message, *cache.warnings]))
    reporter.update(0.9, "view field: the inner boundary of a mirror")
    return lens, tuple(with_inner_boundary(list(lens.view_fields), images))


@dataclass(frozen=True)
class LensEnvelope:
    """What the view-field editor shows of one lens's images together: the brightness envelope and the edge
    frequency ((H, W) float32 in [0, 1], :func:`core.viewfield.joint.lens_envelopes`), the joint detection
    (:class:`core.viewfield.joint.JointDetection`; None when it found no boundary, ``message`` says why)."""

    envelope: np.ndarray
    edge_frequency: np.ndarray
    joint: object | None
    message: str = ""


def lens_envelope_in_files(paths, names, *, reporter, cache_folder=None) -> LensEnvelope:
    """The envelopes and the joint view field of one lens over its image files (N >= 1, one size):
    :func:`core.viewfield.joint.detect_view_field_jointly` on the images, their own detections from the cache of
    the project folder ``cache_folder`` where it holds them (None: no cache); when it finds no boundary, the
    envelopes alone (:func:`core.viewfield.joint.lens_envelopes`) and the reason."""
    from core.errors import EstimationError
    from core.io.image_cache import ImageCache
    from core.viewfield.joint import detect_view_field_jointly, lens_envelopes, own_detections

    images = _read_lens_images(paths, reporter, "lens envelope")
    cache = None if cache_folder is None else ImageCache(cache_folder)
    detections = own_detections(images, cache=cache, reporter=SubReporter(reporter, 0.1, 0.5))
    try:
        joint = detect_view_field_jointly(images, names=names, detections=detections,
                                          reporter=SubReporter(reporter, 0.5, 1.0))
    except EstimationError as exc:
        envelope, edge_frequency = lens_envelopes(images, reporter=SubReporter(reporter, 0.5, 1.0))
        return LensEnvelope(envelope, edge_frequency, None, str(exc))
    return LensEnvelope(joint.envelope, joint.edge_frequency, joint)


def with_lens_view_fields(project: Project, images, view_fields) -> Project:
    """The project with the view field of each of ``images`` (project indices) replaced by ``view_fields``; a rig
    lens of one file per lens (the images' lens) takes the first of them."""
    lens = lens_of_image(project, images[0])
    if lens is not None:
        return with_sensor_view_field(project, lens, view_fields[0])
    for k, vf in zip(images, view_fields):
        project = with_view_field(project, k, vf)
    return project


def detect_rig_in_file(path, layout: str, *, reporter):
    """:func:`core.viewfield.multi.detect_rig_view_fields` of a rig's ``layout`` on one frame file; returns its
    RigViewFields (each lens's view field in its region's pixels, None where no boundary was found)."""
    from core.viewfield.multi import detect_rig_view_fields

    reporter.update(0.02, "view fields of the rig's lenses: reading the frame")
    return detect_rig_view_fields([_read_image(path)], layout, reporter=reporter)


def with_detected_rig_view_fields(project: Project, found_rig) -> Project:
    """The project with each lens's view field taken from ``found_rig`` (a detected Rig of the same regions);
    a lens where nothing was found keeps its own."""
    for k, sensor in enumerate(found_rig.sensors):
        if sensor.view_field is not None:
            project = with_sensor_view_field(project, k, sensor.view_field)
    return project

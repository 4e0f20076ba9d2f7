"""Guided matching along epipolar curves, once an essential matrix is known.

For a feature of image 1 with ray q1, the scene point lies on the epipolar plane with normal
E q1 in camera 2 (q2ᵀ E q1 = 0); through a wide-angle camera that plane is seen as a curve (the
projection of a great circle). A feature of image 2 is a candidate when the angular error of the
pair, sqrt of eq. (11) (min over epipolar planes of sin²φ1 + sin²φ2, Mičušík–Pajdla), is below
``threshold_rad`` -- the same residual as the RANSAC estimator's, so the thresholds agree. Lowe's
ratio test then runs among the candidates only, which keeps repeated texture (a checkerboard)
whose copies lie off the curve, and a mutual check keeps one-to-one matches. Optionally, pairs
whose midpoint triangulation lies behind either camera of the pose from E are dropped
(``cheirality``): the great circle also holds the antipodal directions.

:func:`match_two_views` chains the steps for the pipeline: tentative matching, a first E on the
rays of an approximate camera (RANSAC, :mod:`core.features.diagnostics`), guided matching, and a
final E on the guided matches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from core.errors import InputError
from core.features.consensus import neighbourhood_support, prosac_scores
from core.features.points import (Features, FeatureOptions, Matches, _one_match_per_place,
                                  descriptor_distance_matrix, detect_features, match_features)
from core.features.diagnostics import DiagnosticsOptions, estimate_first_model
from core.geometry.essential import angular_error, essential_from_pose, normalize_essential, pose_from_essential
from core.geometry.triangulation import midpoint_depths
from core.viewfield.precalibration import ViewField

_CHUNK = 1024  # rows of the (N1, N2) cost matrices handled at once

#: Detection and tentative matching measured best on real fish-eye images (docs/matching.md):
#: CLAHE, a low contrast threshold, 4 layers per octave, a lax edge threshold, RootSIFT, a loose
#: ratio of 0.9.
STRONG_FEATURES = FeatureOptions(contrast_threshold=0.002, octave_layers=4, edge_threshold=40.0,
                                 clahe_clip=5.0, root_sift=True, ratio=0.9)


def _empty() -> Matches:
    return Matches(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros(0, int))


#: the most (N1, N2) entries :func:`match_two_views` keeps as one distance matrix (64 MB of float32)
MAX_SHARED_DISTANCES = 1 << 24


def descriptor_distances(features1: Features, features2: Features) -> np.ndarray | None:
    """(N1, N2) float32 descriptor distances (L2, or Hamming for ORB), or None above
    MAX_SHARED_DISTANCES entries (then each guided matching computes them in blocks)."""
    n1, n2 = len(features1.xy), len(features2.xy)
    if n1 * n2 > MAX_SHARED_DISTANCES or n1 == 0 or n2 == 0:
        return None
    return descriptor_distance_matrix(features1.descriptors, features2.descriptors, features1.detector).astype(
        np.float32, copy=False)


def _eq11_terms(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, dtype=np.float32
                ) -> tuple[np.ndarray, np.ndarray]:
    """A (N1, N2) and B (N1, N2) of eq. (11) for all pairs (E scaled to norm √2)."""
    En = normalize_essential(E).astype(dtype)
    q1, q2 = rays1.astype(dtype), rays2.astype(dtype)
    Eq1 = q1 @ En.T  # (N1, 3)
    Etq2 = q2 @ En  # (N2, 3)
    alg = Eq1 @ q2.T  # (N1, N2) = q2ᵀ E q1
    A = np.einsum("ij,ij->i", Eq1, Eq1)[:, None] + np.einsum("ij,ij->i", Etq2, Etq2)[None, :]
    return A, alg * alg


def epipolar_residuals(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """sqrt of eq. (11) for all pairs: (N1, N2) radians, rays1 (N1, 3), rays2 (N2, 3) unit.

    A = |E q1|² + |Eᵀ q2|², B = (q2ᵀ E q1)², ε = B / (A/2 + sqrt(A²/4 − B)), E of norm √2.
    """
    A, B = _eq11_terms(E, rays1, rays2, np.float64)
    denom = 0.5 * A + np.sqrt(np.maximum(0.25 * A * A - B, 0.0))
    return np.sqrt(np.where(denom > 0, B / np.where(denom > 0, denom, 1.0), 0.0))


def epipolar_candidates(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, threshold_rad: float
                        ) -> np.ndarray:
    """(N1, N2) bool: sqrt(eq. 11) <= threshold, without square roots.

    ε = A/2 − sqrt(A²/4 − B) is the smaller root of x² − A x + B, so with τ² = threshold²:
    ε <= τ²  <=>  B <= τ² (A − τ²)  or  τ² >= A/2.
    """
    En = normalize_essential(E).astype(np.float32)
    Eq1 = rays1.astype(np.float32) @ En.T  # (N1, 3)
    Etq2 = rays2.astype(np.float32) @ En  # (N2, 3)
    a1, a2 = np.einsum("ij,ij->i", Eq1, Eq1), np.einsum("ij,ij->i", Etq2, Etq2)  # A = a1_i + a2_j
    tau2 = np.float32(threshold_rad * threshold_rad)
    B = Eq1 @ rays2.astype(np.float32).T
    np.multiply(B, B, out=B)  # (q2ᵀ E q1)², in place: one (N1, N2) temporary
    out = B <= (tau2 * a1)[:, None] + (tau2 * (a2 - tau2))[None, :]
    near1, near2 = np.flatnonzero(a1 <= 2 * tau2), np.flatnonzero(a2 <= 2 * tau2)  # A <= 2τ² needs both
    if len(near1) and len(near2):
        out[np.ix_(near1, near2)] |= (a1[near1, None] + a2[None, near2]) <= 2 * tau2
    return out


def twin_lists(xy: np.ndarray, twin_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Twins of keypoints xy (N, 2): CSR (indptr (N + 1,), indices) of the keypoints within
    ``twin_px`` of each one, itself included (one KD-tree query; SIFT gives one keypoint per dominant
    orientation at the same place)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    n = len(xy)
    pairs = cKDTree(xy).query_pairs(twin_px, output_type="ndarray") if n > 1 else np.zeros((0, 2), int)
    a = np.concatenate([np.arange(n), pairs[:, 0], pairs[:, 1]])
    b = np.concatenate([np.arange(n), pairs[:, 1], pairs[:, 0]])
    order = np.argsort(a, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
    return indptr, b[order]


def _twin_entries(j: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of all twins of keypoints j (K,): row k of the result holds the twins of j[k]."""
    counts = indptr[j + 1] - indptr[j]
    rows = np.repeat(np.arange(len(j)), counts)
    starts = np.repeat(indptr[j] - np.cumsum(counts) + counts, counts)
    return rows, indices[starts + np.arange(len(rows))]


def _in_front_mask(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, i: np.ndarray, j: np.ndarray,
                   pose: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(K,) bool: candidate pairs (i, j) triangulate (midpoint) in front of both cameras of
    ``pose`` (R, t: cam2_from_cam1), or of the decomposition of E most candidates agree with."""
    if pose is None:
        return pose_from_essential(E, rays1[i], rays2[j])[2]
    R, t = (np.asarray(v, float) for v in pose)
    d1, d2, sin2 = midpoint_depths(rays1[i], -R.T @ t, rays2[j] @ R)
    return (d1 > 0) & (d2 > 0) & (sin2 > 1e-12)


def guided_matches(features1: Features, features2: Features, camera, E: np.ndarray,
                   threshold_rad: float, ratio: float = 0.9, mutual: bool = True,
                   camera2=None, cheirality: bool = True, twin_px: float = 1.0,
                   pose: tuple[np.ndarray, np.ndarray] | None = None,
                   distances: np.ndarray | None = None) -> Matches:
    """Matches along the epipolar curves of E (cam2_from_cam1, q2ᵀ E q1 = 0).

    camera: anything with ``pixels_to_rays`` (N, 2) -> (N, 3) (``camera2`` for image 2, default the
    same); threshold_rad: the largest sqrt(eq. 11) of a candidate pair; ratio: best / second-best
    descriptor distance among the candidates of a feature (a feature with one candidate compares
    with its second-nearest descriptor over all of image 2). Keypoints within ``twin_px`` of the
    best candidate (SIFT gives one keypoint per dominant orientation at the same place) are not
    "second best", and the mutual check accepts a twin; the result is one-to-one on places.
    cheirality: keep pairs that triangulate in front of both cameras of ``pose`` (R, t of E, e.g.
    from :func:`core.geometry.essential.pose_from_essential` on the inliers that gave E). Pass the
    pose: without it the decomposition is the one most *candidates* agree with, and on repeated
    texture (a checkerboard) the wrong-side candidates of the great circles can outnumber the
    right ones and select the twisted pair.
    distances: the (N1, N2) descriptor distances when already computed (:func:`descriptor_distances`;
    several E of one pair share them), else computed here in blocks of rows.
    Score = 1 − ratio, sorted best first.
    """
    if not twin_px > 0:
        raise InputError(f"twin_px must be > 0, got {twin_px!r}")
    if not (math.isfinite(threshold_rad) and threshold_rad > 0):
        raise InputError(f"threshold_rad must be > 0, got {threshold_rad!r}")
    if not 0.0 < ratio <= 1.0:
        raise InputError(f"ratio must be in (0, 1], got {ratio!r}")
    E = np.asarray(E, float)
    if E.shape != (3, 3) or not np.all(np.isfinite(E)) or np.linalg.norm(E) == 0:
        raise InputError(f"E must be a finite non-zero (3, 3) matrix, got shape {E.shape}")
    if features1.detector != features2.detector:
        raise InputError(f"features from different detectors: {features1.detector} vs {features2.detector}")
    n1, n2 = len(features1.xy), len(features2.xy)
    if n1 < 1 or n2 < 2:
        return _empty()
    if distances is not None and np.shape(distances) != (n1, n2):
        raise InputError(f"distances must have shape {(n1, n2)}, got {np.shape(distances)}")
    rays1 = camera.pixels_to_rays(features1.xy)
    rays2 = (camera if camera2 is None else camera2).pixels_to_rays(features2.xy)

    xy1, xy2 = features1.xy, features2.xy
    best_j = np.full(n1, -1)
    best_d = np.full(n1, np.inf)
    second_d = np.full(n1, np.inf)
    global_second = np.full(n1, np.inf)
    col_best_d = np.full(n2, np.inf)
    col_best_i = np.full(n2, -1)
    tw2 = twin_px * twin_px
    twin_ptr, twin_idx = twin_lists(xy2, twin_px)
    for s in range(0, n1, _CHUNK):
        rows = slice(s, min(s + _CHUNK, n1))
        dist = (descriptor_distance_matrix(features1.descriptors[rows], features2.descriptors, features1.detector)
                if distances is None else distances[rows])
        cost = np.where(epipolar_candidates(E, rays1[rows], rays2, threshold_rad), dist, np.inf)
        jb = np.argmin(cost, axis=1)
        db = cost[np.arange(len(jb)), jb]
        cb = np.argmin(cost, axis=0)
        cd = cost[cb, np.arange(n2)]
        better = cd < col_best_d
        col_best_d[better] = cd[better]
        col_best_i[better] = cb[better] + s
        best_j[rows] = np.where(np.isfinite(db), jb, -1)
        best_d[rows] = db
        # twins of the best (itself included): keypoints at (nearly) the same place, e.g. SIFT's
        # extra orientations, are not "second best"; cost is not needed unmasked any more
        has = np.flatnonzero(np.isfinite(db))
        tr, tc = _twin_entries(jb[has], twin_ptr, twin_idx)
        cost[has[tr], tc] = np.inf
        second = cost[has].min(axis=1) if len(has) else np.zeros(0)
        second_d[s + has] = second
        # a best with no other candidate compares with the nearest descriptor at another place
        lone = has[~np.isfinite(second)]
        if len(lone):
            d_lone = np.array(dist[lone], dtype=float)
            lr, lc = _twin_entries(jb[lone], twin_ptr, twin_idx)
            d_lone[lr, lc] = np.inf
            global_second[s + lone] = d_lone.min(axis=1)

    i = np.flatnonzero(best_j >= 0)
    j = best_j[i]
    reference = np.where(np.isfinite(second_d[i]), second_d[i], global_second[i])
    r = np.where(reference > 0, best_d[i] / np.maximum(reference, 1e-12), 1.0)
    keep = r < ratio
    if mutual:  # the best of j among its candidates is i or a twin of i
        back = col_best_i[j]
        keep &= np.sum((xy1[back] - xy1[i]) ** 2, axis=1) <= tw2
    i, j, r = i[keep], j[keep], r[keep]
    if cheirality and len(i) >= 8:
        front = _in_front_mask(E, rays1, rays2, i, j, pose)
        i, j, r = i[front], j[front], r[front]
    scores = np.clip(1.0 - r, 1e-6, 1.0)
    order = np.argsort(-scores, kind="stable")
    i, j, scores = i[order], j[order], scores[order]
    keep = _one_match_per_place(xy1[i], xy2[j], twin_px)
    i, j, scores = i[keep], j[keep], scores[keep]
    xy = np.concatenate([xy1[i], xy2[j]], axis=1)
    return Matches(xy, scores, i, j)


@dataclass(frozen=True)
class GuidedOptions:
    """Options of :func:`match_two_views` (validated).

    features: detection and tentative matching; first_threshold_rad: RANSAC threshold of the first
    E on the camera's rays; guided_threshold_rad / guided_ratio / guided_mutual: of
    :func:`guided_matches` (one-to-one either way); final_threshold_rad: of the E on the guided
    matches;
    rounds: guided-matching rounds (each re-estimates E on the last guided matches);
    first_candidates: RANSAC runs (seeds seed, seed + 1, ...) for the first E; each distinct E
    guides a matching and the one with the most final inliers wins -- on hard pairs (~10 %
    inliers among the tentative matches) a single run often returns a spurious E, and the right
    E gathers more guided inliers than a wrong one (docs/matching.md); candidates with under 60 %
    of the best candidate's first inliers are not guided; the runs after the first are made only
    while the best first E explains under ``retry_below_ratio`` of the tentative matches (an easy
    pair needs one run), with ``retry_iterations`` each;
    min_first_inliers: a first E with fewer inliers is not trusted to guide (the tentative matches
    are returned): guided matching follows whatever E it is given, also a spurious one;
    max_iterations / seed: of each RANSAC run;
    support_radius: PROSAC draws the first-E samples in the order of :func:`support_order`, the
    neighbourhood support (radius: this fraction of each view field's r_max; ties by score) instead of
    the score alone --
    on wide-baseline pairs the score ranks right matches no better than wrong ones near the top,
    the support doubles their share there (docs/matching.md); 0: the score alone.
    anchor_threshold_rad / anchor_ratio: after the rounds, E is re-anchored on distinctive matches: guided
    matching in a band this wide, with this ratio and the mutual check (matches that do not depend on
    the exact curve), E again on them, then the guided matching of the rounds once more from it. The
    narrow, permissive band follows the E it is given, a few degrees off included (the first E comes from
    a few dozen tentative inliers). Made on the chosen candidate of hard pairs only (every first E explains
    under ``retry_below_ratio`` of the tentative matches); on the easy ones the first E is good enough and
    the pass would only cost time. anchor_threshold_rad = 0: off.
    The default thresholds suit a calibrated camera (measured with the OCamCalib calibration of a
    real fish-eye, docs/matching.md); with an approximate camera (the nominal equi-angular one)
    use thresholds of a few degrees.
    """

    features: FeatureOptions = field(default_factory=lambda: STRONG_FEATURES)
    first_threshold_rad: float = math.radians(0.5)
    guided_threshold_rad: float = math.radians(0.4)
    guided_ratio: float = 0.99
    guided_mutual: bool = False
    final_threshold_rad: float = math.radians(0.3)
    rounds: int = 1
    first_candidates: int = 3
    min_first_inliers: int = 25
    max_iterations: int = 500  # per RANSAC run (PROSAC on the scores)
    seed: int = 0
    support_radius: float = 0.15
    retry_below_ratio: float = 0.3
    retry_iterations: int = 500
    anchor_threshold_rad: float = math.radians(1.5)
    anchor_ratio: float = 0.8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.anchor_threshold_rad) and self.anchor_threshold_rad >= 0):
            raise InputError(f"anchor_threshold_rad must be >= 0 (0: off), got {self.anchor_threshold_rad!r}")
        if not 0.0 < self.anchor_ratio <= 1.0:
            raise InputError(f"anchor_ratio must be in (0, 1], got {self.anchor_ratio!r}")
        for name in ("first_threshold_rad", "guided_threshold_rad", "final_threshold_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be > 0, got {v!r}")
        if not 0.0 < self.guided_ratio <= 1.0:
            raise InputError(f"guided_ratio must be in (0, 1], got {self.guided_ratio!r}")
        if self.rounds < 1:
            raise InputError(f"rounds must be >= 1, got {self.rounds!r}")
        if self.first_candidates < 1:
            raise InputError(f"first_candidates must be >= 1, got {self.first_candidates!r}")
        if self.min_first_inliers < 8:
            raise InputError(f"min_first_inliers must be >= 8, got {self.min_first_inliers!r}")
        if not 0.0 <= self.retry_below_ratio <= 1.0:
            raise InputError(f"retry_below_ratio must be in [0, 1], got {self.retry_below_ratio!r}")
        if self.max_iterations < 1 or self.retry_iterations < 1:
            raise InputError(f"max_iterations and retry_iterations must be >= 1, got "
                             f"{self.max_iterations!r}, {self.retry_iterations!r}")
        if not 0.0 <= self.support_radius <= 1.0:
            raise InputError(f"support_radius must be in [0, 1] (0: off), got {self.support_radius!r}")


@dataclass
class TwoViewMatches:
    """tentative: the plain matches; matches: the guided ones (tentative when no E was found);
    E (3, 3) or None and inlier_mask (N,) over ``matches``: the final model on the guided matches;
    pose: (R, t) cam2_from_cam1 of E chosen by cheirality on its inliers (None without E)."""

    tentative: Matches
    matches: Matches
    E: np.ndarray | None
    inlier_mask: np.ndarray
    guided: bool
    pose: tuple[np.ndarray, np.ndarray] | None = None


def support_order(matches: Matches, view_field1: ViewField, view_field2: ViewField | None = None,
                  support_radius: float = 0.15) -> np.ndarray:
    """(M,) PROSAC order key of tentative matches: :func:`core.features.consensus.prosac_scores` with the
    criterion :func:`~core.features.consensus.neighbourhood_support` (radius: ``support_radius`` times each
    view field's r_max), ties broken by the score; ``support_radius`` 0: the score alone."""
    vf2 = view_field1 if view_field2 is None else view_field2
    if support_radius <= 0:
        return prosac_scores(matches.xy, matches.scores, support=None)
    support = partial(neighbourhood_support, radius1_px=support_radius * view_field1.r_max,
                      radius2_px=support_radius * vf2.r_max)
    return prosac_scores(matches.xy, matches.scores, support)


def _pose_of(E: np.ndarray, xy: np.ndarray, camera, camera2) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of E chosen by cheirality on the matches xy (K, 4) that support it."""
    cam2 = camera if camera2 is None else camera2
    R, t, _ = pose_from_essential(E, camera.pixels_to_rays(xy[:, :2]), cam2.pixels_to_rays(xy[:, 2:]))
    return R, t


def _reanchor(result: TwoViewMatches, f1: Features, f2: Features, camera, camera2, options: GuidedOptions,
              final_diag, distances) -> TwoViewMatches:
    """The re-anchoring pass of :class:`GuidedOptions` (``anchor_threshold_rad``, ``anchor_ratio``): distinctive
    guided matches in a wide band, E on them, the rounds' guided matching from that E; ``result`` unchanged
    when the distinctive matches give no E with ``min_first_inliers`` inliers."""
    distinct = guided_matches(f1, f2, camera, result.E, options.anchor_threshold_rad, options.anchor_ratio,
                              mutual=True, camera2=camera2, pose=result.pose, distances=distances)
    E, mask = estimate_first_model(distinct.xy, camera, camera2, distinct.scores, final_diag)
    if E is None or int(mask.sum()) < options.min_first_inliers:
        return result
    pose = _pose_of(E, distinct.xy[mask], camera, camera2)
    guided = guided_matches(f1, f2, camera, E, options.guided_threshold_rad, options.guided_ratio,
                            mutual=options.guided_mutual, camera2=camera2, pose=pose, distances=distances)
    E_new, mask_new = estimate_first_model(guided.xy, camera, camera2, guided.scores, final_diag)
    if E_new is None:
        return result
    return TwoViewMatches(result.tentative, guided, E_new, mask_new, True,
                          _pose_of(E_new, guided.xy[mask_new], camera, camera2))


def _guided_rounds(start: TwoViewMatches, f1: Features, f2: Features, camera, camera2, options: GuidedOptions,
                   final_diag, distances) -> tuple[TwoViewMatches, Matches]:
    """The guided rounds of :class:`GuidedOptions` from ``start``'s E and pose: guided matches along its
    curves, E again on them (RANSAC, ``final_diag``), its pose by cheirality; ``options.rounds`` times.
    A round whose guided matches give no E ends the rounds. Returns (the last good result, the guided matches
    of the last round made)."""
    result, E, pose = start, start.E, start.pose
    for _ in range(options.rounds):
        guided = guided_matches(f1, f2, camera, E, options.guided_threshold_rad, options.guided_ratio,
                                mutual=options.guided_mutual, camera2=camera2, pose=pose, distances=distances)
        E_new, mask_new = estimate_first_model(guided.xy, camera, camera2, guided.scores, final_diag)
        if E_new is None:
            break
        E = E_new
        pose = _pose_of(E, guided.xy[mask_new], camera, camera2)
        result = TwoViewMatches(start.tentative, guided, E, mask_new, True, pose)
    return result, guided


def match_with_pose(features: tuple[Features, Features], camera, pose: tuple[np.ndarray, np.ndarray],
                    camera2=None, options: GuidedOptions = GuidedOptions(), tentative: Matches | None = None,
                    distances: np.ndarray | None = None) -> TwoViewMatches:
    """Guided matching from a known relative pose (R, t), cam2_from_cam1 (X2 = R X1 + t), e.g. the poses of a
    reconstruction of more views: the rounds of :class:`GuidedOptions` from E = [t]x R, without a first-E
    RANSAC or re-anchoring.

    This is the remedy for pairs whose own tentative matches hold no right E (the checkerboard of
    ocamcalib_fisheye2 seen from opposite sides: the coherent wrong matches outnumber the right ones,
    docs/matching.md) when other images link the two views. ``tentative``: reported as the result's
    tentative matches (empty when not given; they are not used). When the guided matches give no E of their
    own, the result keeps the pose's E, its inliers being the guided matches within ``final_threshold_rad``
    of it. ``result.guided`` is False only when no match lies along the curves at all.
    """
    R, t = (np.asarray(v, float) for v in pose)
    if R.shape != (3, 3) or np.shape(t) != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise InputError(f"pose must be a finite rotation (3, 3) and translation (3,), got shapes "
                         f"{R.shape} and {np.shape(t)}")
    if not np.linalg.norm(t) > 0:
        raise InputError("pose: the translation is zero, so the pose has no epipolar geometry")
    f1, f2 = features
    tentative = _empty() if tentative is None else tentative
    E = essential_from_pose(R, t / np.linalg.norm(t))
    final_diag = DiagnosticsOptions(threshold_rad=options.final_threshold_rad,
                                    max_iterations=options.max_iterations, seed=options.seed)
    start = TwoViewMatches(tentative, tentative, E, np.zeros(len(tentative.xy), bool), False, (R, t))
    result, guided = _guided_rounds(start, f1, f2, camera, camera2, options, final_diag, distances)
    if result.guided:
        return result
    # too few guided matches (of the first round) for an E of their own: they are judged by the pose's E
    if len(guided.xy) == 0:
        return start
    cam2 = camera if camera2 is None else camera2
    near = np.sqrt(angular_error(E, camera.pixels_to_rays(guided.xy[:, :2]),
                                 cam2.pixels_to_rays(guided.xy[:, 2:]))) <= options.final_threshold_rad
    return TwoViewMatches(tentative, guided, E, near, True, (R, t))


def match_two_views(image1: np.ndarray, image2: np.ndarray, view_field1: ViewField, camera,
                    view_field2: ViewField | None = None, camera2=None,
                    options: GuidedOptions = GuidedOptions(),
                    features: tuple[Features, Features] | None = None,
                    tentative: Matches | None = None) -> TwoViewMatches:
    """Tentative matches, first E candidates on ``camera``'s rays, guided matches from each, and
    the final E with the most inliers (see :class:`GuidedOptions`).

    camera (camera2 for image 2): anything with ``pixels_to_rays``, e.g. the approximate
    equi-angular camera of the nominal field of view before autocalibration.
    features: already detected (features1, features2), else detected here; tentative: their
    tentative matches (:func:`core.features.points.match_features` with ``options.features``) when
    already made, else made here.
    """
    vf2 = view_field1 if view_field2 is None else view_field2
    if features is None:
        f1 = detect_features(image1, view_field1, options.features)
        f2 = detect_features(image2, vf2, options.features)
    else:
        f1, f2 = features
    if tentative is None:
        tentative = match_features(f1, f2, options.features)
    final_diag = DiagnosticsOptions(threshold_rad=options.final_threshold_rad,
                                    max_iterations=options.max_iterations, seed=options.seed)
    order = support_order(tentative, view_field1, vf2, options.support_radius)
    candidates: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(options.first_candidates):
        best_first = max((int(m.sum()) for _, m in candidates), default=0)
        if k > 0 and best_first >= options.retry_below_ratio * len(tentative.xy):
            break  # an easy pair: one run found a well-supported E
        diag = DiagnosticsOptions(threshold_rad=options.first_threshold_rad, seed=options.seed + k,
                                  max_iterations=options.max_iterations if k == 0 else options.retry_iterations)
        E, mask = estimate_first_model(tentative.xy, camera, camera2, order, diag)
        if E is not None and not any(np.array_equal(mask, m) for _, m in candidates):
            candidates.append((E, mask))
    most = max((int(m.sum()) for _, m in candidates), default=0)
    guided_count = sum(int(m.sum()) >= max(0.6 * most, options.min_first_inliers) for _, m in candidates)
    hard_pair = most < options.retry_below_ratio * len(tentative.xy)
    anchor = options.anchor_threshold_rad > 0 and hard_pair
    shared = (descriptor_distances(f1, f2) if guided_count and guided_count * options.rounds + 2 * anchor > 1
              else None)
    best: TwoViewMatches | None = None
    for E, mask in candidates:
        if int(mask.sum()) < 0.6 * most:  # clearly worse than another candidate: not worth guiding
            continue
        pose = _pose_of(E, tentative.xy[mask], camera, camera2)
        result = TwoViewMatches(tentative, tentative, E, mask, False, pose)
        if int(mask.sum()) >= options.min_first_inliers:
            result = _guided_rounds(result, f1, f2, camera, camera2, options, final_diag, shared)[0]
        if best is None or (result.guided, int(result.inlier_mask.sum())) > (
                best.guided, int(best.inlier_mask.sum())):
            best = result
    if best is None:
        return TwoViewMatches(tentative, tentative, None, np.zeros(len(tentative.xy), bool), False)
    if best.guided and anchor:
        best = _reanchor(best, f1, f2, camera, camera2, options, final_diag, shared)
    return best


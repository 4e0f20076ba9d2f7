"""Synthetic observations with ground truth: projections, noisy tentative matches with outliers, line samples,
and the MATCHES.json / PAIRS.json files of ``docs/conventions.md`` (``omnisfm autocalibrate --matches``,
``omnisfm reconstruct --pairs``).

Projection goes through :meth:`core.cameras.base.Camera.rays_to_pixels` only, so every registry model works.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.geometry.transforms import Rigid3, relative_pose
from core.io.atomic import atomic_write_json
from core.synthetic.scenes import Scene
from core.synthetic.sequences import two_view
from core.viewfield.precalibration import ViewField


class SyntheticDataError(InputError):
    """Synthetic data cannot be generated as asked (e.g. too few visible points)."""


@dataclass(frozen=True)
class Observations:
    """Projections of N points into V views.

    pixels (V, N, 2) noisy pixels, pixels_true (V, N, 2) noise-free, visible (V, N): the noise-free and the
    noisy pixel both lie inside the view field (the true one at least ``4 sigma`` inside). Invisible rows hold
    finite placeholder pixels.
    """

    pixels: np.ndarray
    pixels_true: np.ndarray
    visible: np.ndarray
    sigma: float


def project(camera: Camera, cam_from_world: Rigid3, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free pixels (N, 2) of world points (N, 3) seen from ``cam_from_world`` and visibility (N,)."""
    return camera.rays_to_pixels(cam_from_world.apply(np.atleast_2d(points_world)))


def observe(camera: Camera, poses: Sequence[Rigid3], points_world: np.ndarray, sigma: float = 0.0,
            seed: int | np.random.Generator = 0) -> Observations:
    """Project every point into every view (``poses`` cam_from_world) and add isotropic Gaussian pixel noise
    of std ``sigma`` px."""
    if not (np.isfinite(sigma) and sigma >= 0):
        raise SyntheticDataError(f"noise sigma must be >= 0, got {sigma!r}")
    rng = np.random.default_rng(seed)
    pts = np.atleast_2d(np.asarray(points_world, float))
    vf = camera.view_field
    true, vis = [], []
    for pose in poses:
        px, v = project(camera, pose, pts)
        true.append(px)
        vis.append(v & vf.contains(px, margin=4.0 * sigma))
    pixels_true = np.stack(true) if true else np.zeros((0, len(pts), 2))
    visible = np.stack(vis) if vis else np.zeros((0, len(pts)), bool)
    pixels = pixels_true + sigma * rng.normal(size=pixels_true.shape)
    visible &= vf.contains(pixels.reshape(-1, 2)).reshape(visible.shape)
    return Observations(pixels, pixels_true, visible, float(sigma))


def random_pixels_in_view_field(view_field: ViewField, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) pixels uniform inside the view-field ellipse (uniform in the precalibrated disc)."""
    r = view_field.r_max * np.sqrt(rng.uniform(0.0, 1.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    # shrink by a hair so that the pixels are strictly inside after the round trip
    u = (1 - 1e-9) * np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    return view_field.from_precalibrated(u)


OutlierKind = Literal["random", "swap", "mixed"]


def tentative_matches(obs: Observations, view_field: ViewField, i: int, j: int, outlier_fraction: float,
                      outlier_kind: OutlierKind = "random", max_inliers: int | None = None,
                      seed: int | np.random.Generator = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tentative matches between views i and j: (matches (N, 4) [xi, yi, xj, yj], inlier_mask (N,),
    point_index (N,) index of the scene point of each inlier, -1 for outliers).

    Inliers are the points visible in both views (at most ``max_inliers``, a random subset). Outliers make up
    ``outlier_fraction`` of all matches (count round(K f / (1 - f)) for K inliers): "random" pairs uniform
    pixels inside the view field, "swap" pairs view i's observation of one visible point with view j's
    observation of another one, "mixed" half each. The rows are shuffled.
    """
    if not (0.0 <= outlier_fraction < 1.0):
        raise SyntheticDataError(f"outlier_fraction must be in [0, 1), got {outlier_fraction!r}")
    if outlier_kind not in ("random", "swap", "mixed"):
        raise SyntheticDataError(f"outlier_kind must be random|swap|mixed, got {outlier_kind!r}")
    rng = np.random.default_rng(seed)
    both = np.flatnonzero(obs.visible[i] & obs.visible[j])
    if max_inliers is not None and len(both) > max_inliers:
        both = np.sort(rng.choice(both, size=max_inliers, replace=False))
    k = len(both)
    n_out = int(round(k * outlier_fraction / (1.0 - outlier_fraction)))
    inl = np.concatenate([obs.pixels[i, both], obs.pixels[j, both]], axis=1)
    n_swap = {"random": 0, "swap": n_out, "mixed": n_out // 2}[outlier_kind]
    n_rand = n_out - n_swap
    rand = np.concatenate([random_pixels_in_view_field(view_field, n_rand, rng),
                           random_pixels_in_view_field(view_field, n_rand, rng)], axis=1)
    swap = np.zeros((0, 4))
    if n_swap:
        vis_i = np.flatnonzero(obs.visible[i])
        vis_j = np.flatnonzero(obs.visible[j])
        if len(vis_i) < 2 or len(vis_j) < 2:
            raise SyntheticDataError("too few visible points to build wrong pairings")
        a = rng.choice(vis_i, size=n_swap, replace=len(vis_i) < n_swap)
        b = rng.choice(vis_j, size=n_swap, replace=len(vis_j) < n_swap)
        same = a == b
        while np.any(same):  # redraw the partner of any accidental true pairing
            b[same] = rng.choice(vis_j, size=int(same.sum()))
            same = a == b
        swap = np.concatenate([obs.pixels[i, a], obs.pixels[j, b]], axis=1)
    matches = np.concatenate([inl, rand, swap], axis=0)
    mask = np.concatenate([np.ones(k, bool), np.zeros(n_out, bool)])
    point_index = np.concatenate([both, np.full(n_out, -1)])
    order = rng.permutation(len(matches))
    return matches[order], mask[order], point_index[order]


@dataclass(frozen=True)
class TwoViewData:
    """A synthetic two-view problem with ground truth.

    camera: the true camera (both views); R (3, 3), t (3,): cam2_from_cam1 with |t| = 1 (t = 0 for a pure
    rotation); points3d (K, 3): the true points of ``matches[inlier_mask]`` (in that order) in camera-1
    coordinates, scaled like t (divided by the true baseline); matches (N, 4) [x1, y1, x2, y2]; inlier_mask (N,);
    matches_true (N, 4) noise-free inlier pixels (outlier rows equal ``matches``); sigma px; baseline metres.
    """

    camera: Camera
    R: np.ndarray
    t: np.ndarray
    points3d: np.ndarray
    matches: np.ndarray
    inlier_mask: np.ndarray
    sigma: float
    matches_true: np.ndarray
    baseline: float
    poses: tuple[Rigid3, Rigid3]

    @property
    def outlier_fraction(self) -> float:
        return float(1.0 - self.inlier_mask.mean()) if len(self.inlier_mask) else 0.0


def make_two_view(camera: Camera, scene: Scene, kind: str = "general", baseline: float = 0.6,
                  sigma: float = 0.5, outlier_fraction: float = 0.3, outlier_kind: OutlierKind = "random",
                  n_inliers: int | None = 300, seed: int | np.random.Generator = 0,
                  max_rotation_deg: float = 20.0, min_inliers: int = 15) -> TwoViewData:
    """Two views of ``scene`` through ``camera`` with tentative matches and the ground truth.

    Parameters
    ----------
    camera : Camera
        Both views' camera.
    scene : Scene
        E.g. :func:`core.synthetic.scenes.box_room` (metres).
    kind : {"general", "sideways", "forward", "rotation"}
        The motion (:func:`core.synthetic.sequences.two_view`); ``baseline`` in metres.
    sigma : float
        Gaussian pixel noise (px) of the inliers.
    outlier_fraction, outlier_kind : float, {"random", "swap", "mixed"}
        Share and kind of the wrong matches.
    n_inliers : int or None
        At most this many of the points both views see (None: all); fewer than ``min_inliers`` raises
        SyntheticDataError.
    seed : int or Generator
    max_rotation_deg : float

    Returns
    -------
    TwoViewData
        matches (N, 4) px, inlier_mask (N,), R (3, 3) and t (3,) of cam2_from_cam1 with |t| = 1, points3d
        (K, 3) of the inliers in camera 1 (same scale), the noise-free matches.
    """
    rng = np.random.default_rng(seed)
    pose1, pose2 = two_view(kind, baseline, rng, max_rotation_deg=max_rotation_deg)
    obs = observe(camera, (pose1, pose2), scene.points, sigma, rng)
    matches, mask, idx = tentative_matches(obs, camera.view_field, 0, 1, outlier_fraction, outlier_kind,
                                           n_inliers, rng)
    if int(mask.sum()) < min_inliers:
        raise SyntheticDataError(f"only {int(mask.sum())} points are visible in both views "
                                 f"(need {min_inliers})")
    cam2_from_cam1 = relative_pose(pose1, pose2)
    R, t = cam2_from_cam1.R, cam2_from_cam1.t
    norm = float(np.linalg.norm(t))
    scale = norm if kind != "rotation" else 1.0
    pts_cam1 = pose1.apply(scene.points[idx[mask]]) / scale
    true = matches.copy()
    true[mask] = np.concatenate([obs.pixels_true[0, idx[mask]], obs.pixels_true[1, idx[mask]]], axis=1)
    return TwoViewData(camera, R, t / scale if kind != "rotation" else np.zeros(3), pts_cam1, matches, mask,
                       float(sigma), true, norm, (pose1, pose2))


@dataclass(frozen=True)
class SegmentObservations:
    """Densely sampled 3D segments projected into one view: pixels (L, S, 2) (noisy), visible (L, S).

    For a fish-eye the samples of one straight segment lie on a curve (the image of a great circle).
    """

    pixels: np.ndarray
    pixels_true: np.ndarray
    visible: np.ndarray
    samples3d: np.ndarray


def observe_segments(camera: Camera, cam_from_world: Rigid3, segments: np.ndarray, n_samples: int = 64,
                     sigma: float = 0.0, seed: int | np.random.Generator = 0) -> SegmentObservations:
    """Project ``n_samples`` evenly spaced points along each 3D segment (L, 6) and add pixel noise."""
    if n_samples < 2:
        raise SyntheticDataError(f"n_samples must be >= 2, got {n_samples}")
    rng = np.random.default_rng(seed)
    seg = np.atleast_2d(np.asarray(segments, float))
    s = np.linspace(0.0, 1.0, n_samples)[None, :, None]
    X = seg[:, None, :3] * (1 - s) + seg[:, None, 3:] * s                     # (L, S, 3)
    obs = observe(camera, [cam_from_world], X.reshape(-1, 3), sigma, rng)
    L = len(seg)
    return SegmentObservations(obs.pixels[0].reshape(L, n_samples, 2),
                               obs.pixels_true[0].reshape(L, n_samples, 2),
                               obs.visible[0].reshape(L, n_samples), X)


def visible_polylines(obs: SegmentObservations, min_points: int = 2) -> list[np.ndarray]:
    """The visible runs of each projected segment as image polylines, a list of (K, 2) arrays."""
    out = []
    for px, vis in zip(obs.pixels, obs.visible):
        edges = np.diff(np.concatenate([[0], vis.astype(int), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            if b - a >= min_points:
                out.append(px[a:b])
    return out


# ---- files of the command-line contract ---------------------------------------------------------------
def _fov_value(fov_deg: float | None) -> dict:
    return {} if fov_deg is None else {"fov_deg": float(fov_deg)}


def matches_document(matches: np.ndarray, image_size: tuple[int, int], view_field: ViewField | None,
                     fov_deg: float | None = None) -> dict:
    """The MATCHES.json object: image_size [W, H], view_field, fov_deg, matches [[x1, y1, x2, y2], ...]."""
    m = np.asarray(matches, float)
    if m.ndim != 2 or m.shape[1] not in (4, 5) or not np.all(np.isfinite(m)):
        raise SyntheticDataError(f"matches must be finite (N, 4) or (N, 5), got shape {m.shape}")
    doc = {"image_size": [int(image_size[0]), int(image_size[1])]}
    if view_field is not None:
        doc["view_field"] = view_field.to_dict()
    doc.update(_fov_value(fov_deg))
    doc["matches"] = m.tolist()
    return doc


def write_matches_json(path: str | Path, matches: np.ndarray, image_size: tuple[int, int],
                       view_field: ViewField | None, fov_deg: float | None = None) -> Path:
    """Write MATCHES.json (``docs/conventions.md``, ``omnisfm autocalibrate --matches``) atomically."""
    path = Path(path)
    atomic_write_json(path, matches_document(matches, image_size, view_field, fov_deg))
    return path


def write_pairs_json(path: str | Path, n_images: int, pairs: Sequence[tuple[int, int, np.ndarray]],
                     image_size: tuple[int, int], view_field: ViewField, fov_deg: float | None = None) -> Path:
    """Write PAIRS.json for ``omnisfm reconstruct --pairs``: one entry {"i", "j", "matches"} per pair."""
    entries = []
    for i, j, m in pairs:
        if not (0 <= i < n_images and 0 <= j < n_images and i != j):
            raise SyntheticDataError(f"pair ({i}, {j}) is not a pair of distinct images of {n_images}")
        entries.append({"i": int(i), "j": int(j),
                        "matches": matches_document(m, image_size, None)["matches"]})
    doc = {"n_images": int(n_images), "image_size": [int(image_size[0]), int(image_size[1])],
           "view_field": view_field.to_dict(), **_fov_value(fov_deg), "pairs": entries}
    path = Path(path)
    atomic_write_json(path, doc)
    return path


def sequence_pairs(camera: Camera, poses: Sequence[Rigid3], scene: Scene, sigma: float = 0.5,
                   outlier_fraction: float = 0.2, outlier_kind: OutlierKind = "random",
                   pairs: Sequence[tuple[int, int]] | None = None, max_inliers: int | None = 300,
                   seed: int | np.random.Generator = 0
                   ) -> tuple[Observations, list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]]]:
    """Observations of ``scene`` in every pose and tentative matches for each pair (default: consecutive).

    Returns (observations, [(i, j, matches (N, 4), inlier_mask (N,), point_index (N,)), ...]); the same scene
    point appears in several pairs with the same noisy pixels, as tracks do.
    """
    rng = np.random.default_rng(seed)
    obs = observe(camera, poses, scene.points, sigma, rng)
    if pairs is None:
        pairs = [(k, k + 1) for k in range(len(poses) - 1)]
    out = []
    for i, j in pairs:
        m, mask, idx = tentative_matches(obs, camera.view_field, i, j, outlier_fraction, outlier_kind,
                                         max_inliers, rng)
        out.append((i, j, m, mask, idx))
    return obs, out


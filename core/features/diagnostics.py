"""Diagnostics of tentative matches: counts, inlier ratio under a first model, ring coverage.

The first model is an essential matrix on the rays of a known or approximate camera (anything
with ``pixels_to_rays``), estimated by the generic RANSAC loop with
:class:`core.robust.estimators.EssentialOnRaysEstimator`; its residual is the square root of the
angular error eq. (11), so the threshold is an angle (radians).

Coverage uses the bucketing rings of Mičušík–Pajdla §4.3 (three equal-area zones over the
precalibrated radius, boundaries r_max/√3 and r_max·√(2/3), as
:class:`core.robust.samplers.BucketingSampler`), each cut into ``n_sectors`` equal angular
sectors; a cell is covered when it holds at least one match of image 1 (inliers in
``inlier_cells``). A fish-eye whose view-field circle is clipped by the image frame has cells
of the outer ring partly or wholly outside the image; ``cells_in_image`` says which are visible.

Plane dominance: when most inliers of E are also explained by one homography of the rays
(q2 ∝ H q1, a scene plane such as a floor with a checkerboard), E is poorly determined -- the
matches of the plane fit a family of essential matrices -- and a guided matching that follows
such an E can converge to a self-consistent wrong model. ``plane_fraction`` (the share of the
E-inliers within the threshold of the best homography, RANSAC over 4-point DLT samples on the rays)
measures it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.robust.estimators import EssentialOnRaysEstimator, HomographyOnRaysEstimator
from core.robust.ransac import RansacOptions, ransac
from core.robust.samplers import ZONE_BOUNDARIES, ProsacSampler
from core.viewfield.precalibration import ViewField


@dataclass(frozen=True)
class DiagnosticsOptions:
    """threshold_rad: inlier angle of sqrt(eq. 11); n_sectors: angular cells per ring;
    max_iterations / seed: of the RANSAC run."""

    threshold_rad: float = math.radians(0.3)
    n_sectors: int = 8
    max_iterations: int = 5000
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold_rad) and self.threshold_rad > 0):
            raise InputError(f"threshold_rad must be > 0, got {self.threshold_rad!r}")
        if self.n_sectors < 1:
            raise InputError(f"n_sectors must be >= 1, got {self.n_sectors!r}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations must be >= 1, got {self.max_iterations!r}")


@dataclass
class MatchDiagnostics:
    """n_tentative, n_inliers, inlier_ratio; E (3, 3) or None; inlier_mask (N,);
    ring_tentative (3,), ring_inliers (3,): matches per ring (by image-1 radius);
    inlier_cells (3, S): inliers per (ring, sector); cells_in_image (3, S) bool;
    ring_coverage (3,): fraction of the visible cells of each ring holding an inlier; seconds;
    plane_fraction: share of the inliers one homography of the rays explains (see the module)."""

    n_tentative: int
    n_inliers: int
    inlier_ratio: float
    E: np.ndarray | None
    inlier_mask: np.ndarray
    ring_tentative: np.ndarray
    ring_inliers: np.ndarray
    inlier_cells: np.ndarray
    cells_in_image: np.ndarray
    ring_coverage: np.ndarray
    seconds: float
    plane_fraction: float = 0.0

    @property
    def all_rings_covered(self) -> bool:
        return bool(np.all(self.ring_inliers > 0))


def ring_index(pixels: np.ndarray, view_field: ViewField) -> np.ndarray:
    """Bucketing ring (N,) in {0, 1, 2} of pixels (N, 2) by precalibrated radius (beyond r_max: 2)."""
    r = view_field.precalibrated_radius(np.atleast_2d(pixels))
    edges = view_field.r_max * np.asarray(ZONE_BOUNDARIES)
    return np.searchsorted(edges, r, side="right")


def sector_index(pixels: np.ndarray, view_field: ViewField, n_sectors: int) -> np.ndarray:
    """Angular sector (N,) in 0..n_sectors-1 of the precalibrated point around the centre."""
    u = view_field.to_precalibrated(np.atleast_2d(pixels))
    ang = np.mod(np.arctan2(u[:, 1], u[:, 0]), 2 * np.pi)
    return np.minimum((ang / (2 * np.pi) * n_sectors).astype(int), n_sectors - 1)


def coverage_cells(pixels: np.ndarray, view_field: ViewField, n_sectors: int) -> np.ndarray:
    """Counts (3, n_sectors) of pixels (N, 2) per (ring, sector)."""
    cells = np.zeros((3, n_sectors), dtype=int)
    if len(pixels):
        np.add.at(cells, (ring_index(pixels, view_field), sector_index(pixels, view_field, n_sectors)), 1)
    return cells


def visible_cells(view_field: ViewField, image_size: tuple[int, int], n_sectors: int,
                  samples: int = 64) -> np.ndarray:
    """(3, n_sectors) bool: cells with at least 10% of a polar sampling grid inside the image."""
    w, h = image_size
    edges = np.concatenate([[0.0], ZONE_BOUNDARIES, [1.0]]) * view_field.r_max
    out = np.zeros((3, n_sectors), dtype=bool)
    s = (np.arange(samples) + 0.5) / samples
    for ring in range(3):
        rad = np.sqrt(edges[ring] ** 2 + s * (edges[ring + 1] ** 2 - edges[ring] ** 2))  # area-uniform
        for k in range(n_sectors):
            ang = 2 * np.pi * (k + s) / n_sectors
            rr, aa = np.meshgrid(rad, ang)
            u = np.stack([rr.ravel() * np.cos(aa.ravel()), rr.ravel() * np.sin(aa.ravel())], axis=1)
            p = view_field.from_precalibrated(u)
            inside = (p[:, 0] >= -0.5) & (p[:, 0] <= w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] <= h - 0.5)
            out[ring, k] = inside.mean() >= 0.1
    return out


def plane_fraction(xy: np.ndarray, camera, threshold_rad: float, camera2=None, seed: int = 0,
                   max_iterations: int = 1000) -> float:
    """Share of the matches xy (N, 4) that one ray homography explains within ``threshold_rad``."""
    xy = np.asarray(xy, float).reshape(-1, 4)
    if len(xy) < 8:
        return 0.0
    cam2 = camera if camera2 is None else camera2
    est = HomographyOnRaysEstimator(camera.pixels_to_rays(xy[:, :2]), cam2.pixels_to_rays(xy[:, 2:]))
    res = ransac(est, len(xy), RansacOptions(threshold=threshold_rad, seed=seed,
                                             max_iterations=max_iterations))
    return res.inlier_ratio if res.found else 0.0


def estimate_first_model(xy: np.ndarray, camera, camera2=None, scores: np.ndarray | None = None,
                         options: DiagnosticsOptions = DiagnosticsOptions()):
    """E and inlier_mask (N,) for matches xy (N, 4) through the rays of ``camera`` (``camera2``
    for image 2 when given); PROSAC-ordered by ``scores`` when given. Returns (None, all-False)
    with fewer than 8 matches or when RANSAC finds nothing."""
    xy = np.asarray(xy, float).reshape(-1, 4)
    n = len(xy)
    if n < EssentialOnRaysEstimator.sample_size:
        return None, np.zeros(n, dtype=bool)
    cam2 = camera if camera2 is None else camera2
    est = EssentialOnRaysEstimator(camera.pixels_to_rays(xy[:, :2]), cam2.pixels_to_rays(xy[:, 2:]))
    sampler = ProsacSampler(scores) if scores is not None else None
    res = ransac(est, n, RansacOptions(threshold=options.threshold_rad, seed=options.seed,
                                       max_iterations=options.max_iterations), sampler)
    if not res.found:
        return None, np.zeros(n, dtype=bool)
    return np.asarray(res.model), np.asarray(res.inlier_mask, dtype=bool)


def match_diagnostics(xy: np.ndarray, camera, view_field: ViewField, image_size: tuple[int, int],
                      scores: np.ndarray | None = None,
                      options: DiagnosticsOptions = DiagnosticsOptions()) -> MatchDiagnostics:
    """Counts, inliers of the first model (E on rays) and ring coverage of matches xy (N, 4)."""
    start = time.perf_counter()
    xy = np.asarray(xy, float).reshape(-1, 4)
    E, mask = estimate_first_model(xy, camera, scores=scores, options=options)
    tentative_cells = coverage_cells(xy[:, :2], view_field, options.n_sectors)
    inlier_cells = coverage_cells(xy[mask, :2], view_field, options.n_sectors)
    in_image = visible_cells(view_field, image_size, options.n_sectors)
    covered = (inlier_cells > 0) & in_image
    ring_coverage = covered.sum(axis=1) / np.maximum(in_image.sum(axis=1), 1)
    n = len(xy)
    planar = plane_fraction(xy[mask], camera, options.threshold_rad, seed=options.seed)
    return MatchDiagnostics(n, int(mask.sum()), float(mask.sum() / n) if n else 0.0, E, mask,
                            tentative_cells.sum(axis=1), inlier_cells.sum(axis=1), inlier_cells,
                            in_image, ring_coverage, time.perf_counter() - start, planar)

"""Guided matching of image pairs through a reconstruction of more views: its camera and its poses.

Two views alone fail where their tentative matches hold no right essential matrix: the checkerboard of
``ocamcalib_fisheye2`` seen from opposite sides maps onto itself turned by 180 deg, and those coherent wrong
matches outnumber the right ones, so RANSAC's best first E is wrong (docs/matching.md, "The pairs that
fail"). When other images link the two views, the reconstruction knows their relative pose; guided matching
along its epipolar curves (:func:`core.features.guided.match_with_pose`) then finds the pair's matches. This is
the "third image" remedy, the way COLMAP's matcher can be guided by an existing model.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from core.errors import InputError
from core.features.guided import GuidedOptions, TwoViewMatches, descriptor_distances, match_with_pose
from core.features.points import Features
from core.geometry.transforms import relative_pose
from core.scene.project import Reconstruction
from core.jobs import NULL_REPORTER, Reporter

#: a pair whose camera centres are closer than this fraction of the cameras' spread has no usable epipolar
#: geometry (a pure rotation) and is not matched
MIN_BASELINE_FRACTION = 1e-3


def _min_baseline(reconstruction: Reconstruction) -> float:
    """MIN_BASELINE_FRACTION of the largest distance of a posed centre from their mean."""
    valid = np.flatnonzero(reconstruction.pose_valid)
    if not len(valid):
        return 0.0
    centres = reconstruction.camera_centres()[valid]
    return MIN_BASELINE_FRACTION * float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())


def has_baseline(reconstruction: Reconstruction, i: int, j: int) -> bool:
    """Whether views i and j are both posed and their centres at least MIN_BASELINE_FRACTION of the cameras'
    spread apart (a pure rotation has no epipolar geometry)."""
    if not (reconstruction.pose_valid[i] and reconstruction.pose_valid[j]):
        return False
    centres = reconstruction.camera_centres()
    return bool(np.linalg.norm(centres[i] - centres[j]) > _min_baseline(reconstruction))


def posed_pairs(reconstruction: Reconstruction) -> list[tuple[int, int]]:
    """The pairs (i, j), i < j, of posed views whose centres are at least MIN_BASELINE_FRACTION of the
    cameras' spread apart (:func:`has_baseline`)."""
    valid = np.flatnonzero(reconstruction.pose_valid)
    centres = reconstruction.camera_centres()
    least = _min_baseline(reconstruction)
    return [(int(i), int(j)) for a, i in enumerate(valid) for j in valid[a + 1:]
            if np.linalg.norm(centres[i] - centres[j]) > least]


def match_posed_pairs(features: Sequence[Features], cameras: Sequence, reconstruction: Reconstruction,
                      pairs: Sequence[tuple[int, int]] | None = None, options: GuidedOptions = GuidedOptions(),
                      reporter: Reporter = NULL_REPORTER) -> dict[tuple[int, int], TwoViewMatches]:
    """Guided matches of each pair (default :func:`posed_pairs`) along the epipolar curves of the
    reconstruction's relative pose: features (one per image, one detector), cameras (one per image, with
    ``pixels_to_rays``; each with its image's view field). Progress per pair; cancellable between pairs."""
    n = len(reconstruction.cams_from_world)
    if len(features) != n or len(cameras) != n:
        raise InputError(f"{len(features)} feature sets and {len(cameras)} cameras for a reconstruction of "
                         f"{n} views")
    keys = posed_pairs(reconstruction) if pairs is None else [tuple(map(int, p)) for p in pairs]
    found: dict[tuple[int, int], TwoViewMatches] = {}
    for rank, (i, j) in enumerate(keys):
        reporter.check_cancelled()
        reporter.update(rank / max(len(keys), 1), f"guided matching of images {i} and {j} through the "
                                                  f"reconstruction ({rank + 1} of {len(keys)} pairs)")
        cam_j_from_cam_i = relative_pose(reconstruction.cam_from_world(i), reconstruction.cam_from_world(j))
        distances = descriptor_distances(features[i], features[j]) if options.rounds > 1 else None
        found[(i, j)] = match_with_pose((features[i], features[j]), cameras[i],
                                        (cam_j_from_cam_i.R, cam_j_from_cam_i.t), cameras[j], options,
                                        distances=distances)
    reporter.update(1.0, f"{len(keys)} pair{'' if len(keys) == 1 else 's'} matched through the reconstruction")
    return found

"""Densification of a sequence reconstruction: every pair matched again through it, one more global adjustment.

The sequence (:mod:`core.pipeline.multi_view.sequence`) is built from a chain of pairs, each matched on its own. Once the
cameras are posed, every posed pair is matched along the epipolar curves of its relative pose
(:func:`core.pipeline.multi_view.posed_matching.match_posed_pairs`); this also finds the pairs whose own matches hold no
right model (docs/matching.md). Then:

1. tracks over all pairs (:func:`core.pipeline.multi_view.tracks.build_tracks`, the pairs' final-E inliers, conflicting
   components split by the match scores rather than dropped);
2. per track, the observations that agree with its best two-view point
   (:func:`core.pipeline.multi_view.sequence.consistent_observations`: a wrong match of one pair chained to right ones of
   others is cut off);
3. the global bundle adjustment of the sequence on those tracks, from the sequence's cameras and poses, and the
   same low-parallax filter (:func:`core.pipeline.multi_view.sequence.final_points`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from core.errors import EstimationError, InputError
from core.geometry.errors import GeometryError
from core.features.guided import GuidedOptions
from core.features.points import Features
from core.scene.project import Reconstruction
from core.scene.tracks import Tracks
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.pipeline.multi_view.posed_matching import match_posed_pairs, posed_pairs
from core.pipeline.multi_view.sequence import (SequenceOptions, SequenceResult, cameras_of, consistent_observations,
                                    final_points, gate_record, global_bundle, step_record)
from core.pipeline.multi_view.tracks import build_tracks


@dataclass(frozen=True)
class DensifyOptions:
    """guided: of the guided matching of each pair; consistency_px: the largest angle between an observation's
    ray and its track's point, in pixels at the lens's mean scale (r_max / theta(r_max)); 3 px is the bundle
    adjustment's inlier threshold at the library's default noise (3 x the Cauchy scale 2 x 0.5 px);
    min_inlier_ratio: a densified adjustment with fewer inlier observations is not kept (the sequence's
    own result is, with a warning)."""

    guided: GuidedOptions = GuidedOptions()
    consistency_px: float = 3.0
    min_inlier_ratio: float = 0.5

    def __post_init__(self) -> None:
        if not self.consistency_px > 0:
            raise InputError(f"consistency_px must be > 0, got {self.consistency_px!r}")
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise InputError(f"min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio!r}")


#: (step name, prefix of its warnings) of the densification
DENSIFIED = ("densified: every pair matched through the poses, global bundle adjustment", "densification")
#: (step name, prefix of its warnings) of the final adjustment over all of a project's own tracks
ALL_TRACKS = ("global bundle adjustment over all the project's tracks", "adjustment over all the project's tracks")


def _reconstruction_of(result: SequenceResult) -> Reconstruction:
    return Reconstruction(result.poses, np.ones(len(result.poses), bool))


def _renumbered(obs: np.ndarray) -> Tracks:
    """Tracks of the observation rows ``obs`` with their ids made 0..T-1 (in the order of the old ids)."""
    obs = obs.copy()
    _, obs[:, 0] = np.unique(obs[:, 0], return_inverse=True)
    return Tracks(obs)


def adjust_over_tracks(result: SequenceResult, tracks: Tracks, options: SequenceOptions, label: tuple[str, str],
                       densify_options: DensifyOptions = DensifyOptions(), reporter: Reporter = NULL_REPORTER,
                       extra: dict | None = None, started: float | None = None) -> SequenceResult:
    """The sequence result adjusted once more over ``tracks`` (any ids; observations in the result's images):
    per track the observations that agree with its best two-view point
    (:func:`core.pipeline.multi_view.sequence.consistent_observations`), the global bundle adjustment from the result's
    cameras and poses, the low-parallax filter. ``label``: (step name, prefix of its warnings); ``extra``: more
    entries of the step's record. When the adjustment fails or keeps under ``min_inlier_ratio`` of the
    observations, ``result`` comes back with a warning saying so."""
    t0 = time.perf_counter() if started is None else started
    name, short = label
    n = len(result.poses)
    cams = list(result.cameras)
    cam = cams[0]
    px_per_rad = cam.r_max / float(cam.theta_of_r(np.array([cam.r_max]))[0])
    warnings = list(result.warnings)
    try:
        tracks = _renumbered(tracks.obs)
        agree = consistent_observations(tracks, result.poses, cams, densify_options.consistency_px / px_per_rad,
                                        options.min_parallax_deg)
        kept = _renumbered(tracks.obs[agree])
        reporter.update(0.1, f"{short}: {kept.n_tracks} tracks; global bundle adjustment")
        ba, keep_ids, rows = global_bundle(cams, list(result.poses), kept, options, SubReporter(reporter, 0.1, 1.0),
                                           result.lens_frozen)
        if ba.inlier_mask.mean() < densify_options.min_inlier_ratio:
            raise EstimationError(f"only {ba.inlier_mask.mean():.0%} of its observations are inliers "
                                  f"(need {densify_options.min_inlier_ratio:.0%})")
        ba_cams = cameras_of(ba, [c.view_field for c in cams])
        points3d, keep_ids, inlier = final_points(ba, keep_ids, rows, kept, list(ba.poses), options, warnings,
                                                  f"{short}: ")
    except (EstimationError, GeometryError) as exc:
        return replace(result, warnings=result.warnings + (f"{short} not kept: {exc}",))
    step = {**step_record(name, ba_cams[0], int(ba.inlier_mask.sum()), time.perf_counter() - t0), **(extra or {}),
            "tracks": int(kept.n_tracks), "observations": int(len(kept.obs)),
            "inconsistent_observations": int((~agree).sum()), "rms_reprojection_px": float(ba.rms_px),
            "points3d": int(len(keep_ids)), "iterations": int(ba.iterations), "termination": ba.termination,
            **gate_record(ba)}
    reporter.update(1.0, f"{short}: {len(points3d)} points, RMS {ba.rms_px:.3f} px")
    trajectories = {**result.trajectories, short: np.array([q.center for q in ba.poses[:n]])}
    return replace(result, camera=ba_cams[0], cameras=tuple(ba_cams[:n]), poses=tuple(ba.poses[:n]),
                   trajectories=trajectories, points3d=points3d, point_track_ids=keep_ids, tracks=kept,
                   observation_inlier=inlier, rms_reprojection_px=float(ba.rms_px), steps=result.steps + (step,),
                   warnings=tuple(warnings), seconds=result.seconds + time.perf_counter() - t0)


def densify(result: SequenceResult, features: Sequence[Features], options: SequenceOptions,
            densify_options: DensifyOptions = DensifyOptions(), reporter: Reporter = NULL_REPORTER,
            pairs: Sequence[tuple[int, int]] | None = None) -> SequenceResult:
    """The sequence result with tracks over the posed pairs (see the module; ``pairs``, i < j: those of them,
    e.g. the pairs that were matched for the sequence) and a new global adjustment (:func:`adjust_over_tracks`);
    ``features``: one set per image, as detected for the sequence's matching."""
    t0 = time.perf_counter()
    rec = _reconstruction_of(result)
    wanted = None if pairs is None else {tuple(map(int, k)) for k in pairs}
    keys = [k for k in posed_pairs(rec) if wanted is None or k in wanted]
    found = match_posed_pairs(features, list(result.cameras), rec, keys, options=densify_options.guided,
                              reporter=SubReporter(reporter, 0.0, 0.45))
    used = [k for k, r in found.items() if r.guided and r.inlier_mask.any()]
    pair_tracks = build_tracks([(i, j, found[(i, j)].matches.xy) for i, j in used], len(result.poses),
                               masks=[found[k].inlier_mask for k in used], split_conflicts=True,
                               scores=[found[k].matches.scores for k in used])
    return adjust_over_tracks(result, pair_tracks.tracks, options, DENSIFIED, densify_options,
                              SubReporter(reporter, 0.45, 1.0),
                              {"pairs": len(used), "split_components": int(pair_tracks.n_conflicting)}, t0)

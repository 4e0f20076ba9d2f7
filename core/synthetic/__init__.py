"""Synthetic scenes, cameras, matches and rendered images with ground truth (tests, benchmarks, samples).

Modules: :mod:`~core.synthetic.scenes` (the box room, 3D segments), :mod:`~core.synthetic.sequences`
(cam_from_world :class:`~core.geometry.transforms.Rigid3` poses: two views, paths, the turntable circle),
:mod:`~core.synthetic.matches` (projections, noisy matches with outliers, line samples, MATCHES.json /
PAIRS.json), :mod:`~core.synthetic.render` (cube-map resampling),
:mod:`~core.synthetic.lines` (Bartoli–Sturm §6.1 line scenes, camera perturbation in pixels; import it directly).
"""

from core.synthetic.matches import (Observations, SegmentObservations, SyntheticDataError, TwoViewData,
                                    make_two_view, matches_document, observe, observe_segments, project,
                                    random_pixels_in_view_field, sequence_pairs, tentative_matches,
                                    visible_polylines, write_matches_json, write_pairs_json)
from core.synthetic.render import (CUBE_FACES, FACE_FROM_CUBE, CubemapImage, RenderError, face_coordinates,
                                   resample_cubemap)
from core.synthetic.scenes import RoomGeometry, Scene, SceneError, box_room, room_segments
from core.synthetic.sequences import PoseError, random_rotation, rotation_about, sequence, turntable, two_view

__all__ = [
    "CUBE_FACES", "FACE_FROM_CUBE", "CubemapImage", "Observations", "PoseError", "RenderError",
    "RoomGeometry", "Scene", "SceneError", "SegmentObservations", "SyntheticDataError", "TwoViewData",
    "box_room", "face_coordinates", "make_two_view", "matches_document", "observe", "observe_segments",
    "project", "random_pixels_in_view_field", "random_rotation", "resample_cubemap",
    "room_segments", "rotation_about", "sequence", "sequence_pairs", "tentative_matches", "turntable",
    "two_view", "visible_polylines", "write_matches_json", "write_pairs_json",
]

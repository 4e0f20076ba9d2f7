"""Geometry on rays: rotations, rigid transforms, the essential matrix, triangulation."""

from core.geometry.errors import DegenerateConfigurationError, GeometryError
from core.geometry.essential import (angular_error, angular_error_unit_rays, decompose_essential,
                                     essential_8point, essential_from_pose, normalize_essential, pose_from_essential,
                                     project_to_essential, sampson_error)
from core.geometry.rotations import (angle_between_rotations, matrix_from_quaternion,
                                     nearest_rotation, quaternion_from_matrix, quaternion_multiply,
                                     random_rotations, rotation_angle, skew, so3_exp, so3_log)
from core.geometry.transforms import Rigid3, camera_center, relative_pose
from core.geometry.triangulation import (MultiViewTriangulation, TwoViewTriangulation,
                                         as_unit_rays, triangulate_midpoint, triangulate_midpoint_n,
                                         triangulate_optimal)

__all__ = [
    "DegenerateConfigurationError", "GeometryError", "angular_error", "angular_error_unit_rays",
    "decompose_essential",
    "essential_8point", "essential_from_pose", "normalize_essential", "pose_from_essential",
    "project_to_essential", "sampson_error", "angle_between_rotations", "matrix_from_quaternion",
    "nearest_rotation", "quaternion_from_matrix", "quaternion_multiply", "random_rotations",
    "rotation_angle", "skew", "so3_exp", "so3_log", "Rigid3", "camera_center", "relative_pose",
    "MultiViewTriangulation", "TwoViewTriangulation", "as_unit_rays", "triangulate_midpoint",
    "triangulate_midpoint_n", "triangulate_optimal",
]

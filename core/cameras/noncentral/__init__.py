"""Noncentral catadioptric cameras (Mičušík–Pajdla §5): mirrors, the lens + mirror model of eq. (24)
and the iterative projection of §5.2."""

from core.cameras.noncentral.mirrors import (
    HyperbolicMirror,
    Mirror,
    MirrorError,
    ParabolicMirror,
    SphericalMirror,
    make_mirror,
)
from core.cameras.noncentral.model import (
    MIRROR_FROM_CENTRAL,
    NoncentralCatadioptric,
    NoncentralModelError,
    Rays,
    central_approximation,
    params_from_central,
    pose_from_central,
)
from core.cameras.noncentral.projection import Projection, ProjectionOptions, project
from core.cameras.noncentral.caustic import viewpoint_spread

__all__ = [
    "HyperbolicMirror", "MIRROR_FROM_CENTRAL", "Mirror", "MirrorError", "NoncentralCatadioptric",
    "NoncentralModelError", "ParabolicMirror", "Projection", "ProjectionOptions", "Rays", "SphericalMirror",
    "central_approximation", "make_mirror", "params_from_central", "pose_from_central", "project",
    "viewpoint_spread",
]

"""Camera poses with ground truth: two views, paths and the turntable circle of Mičušík–Pajdla §4.1.3/§4.2.3.

Every pose is a :class:`core.geometry.transforms.Rigid3` cam_from_world, X_cam = R X_world + t; the camera
centre is C = -R^T t (``Rigid3.center``). World frame as in :mod:`core.synthetic.scenes` (Y down).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from core.errors import InputError
from core.geometry.rotations import skew
from core.geometry.transforms import Rigid3


class PoseError(InputError):
    """Invalid motion parameters (the message names the value)."""


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues rotation matrix (3, 3) about a (not necessarily unit) axis."""
    axis = np.asarray(axis, float)
    n = np.linalg.norm(axis)
    if n == 0:
        return np.eye(3)
    k = axis / n
    K = skew(k)
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * (K @ K)


def random_rotation(rng: np.random.Generator, max_angle_deg: float) -> np.ndarray:
    """A rotation (3, 3) about a uniformly random axis by an angle uniform in [0, max_angle_deg]."""
    axis = rng.normal(size=3)
    return rotation_about(axis, np.radians(rng.uniform(0.0, max_angle_deg)))


Baseline = Literal["sideways", "forward", "general", "rotation"]


def two_view(kind: Baseline = "general", baseline: float = 0.6, seed: int | np.random.Generator = 0,
             centre: np.ndarray = (0.0, 0.0, 0.0), max_rotation_deg: float = 20.0) -> tuple[Rigid3, Rigid3]:
    """Two poses in the room; camera 1 is level at ``centre`` looking along +Z (R1 = I).

    ``kind``: "sideways" moves camera 2 along camera 1's x axis, "forward" along its optical axis,
    "general" in a random direction, "rotation" not at all (pure rotation, t = 0). Camera 2 is rotated by a
    random rotation of at most ``max_rotation_deg`` (at least 5 degrees for "rotation").
    """
    rng = np.random.default_rng(seed)
    if kind not in ("sideways", "forward", "general", "rotation"):
        raise PoseError(f"two_view kind must be sideways|forward|general|rotation, got {kind!r}")
    if not (np.isfinite(baseline) and baseline > 0):
        raise PoseError(f"two_view baseline must be positive, got {baseline!r}")
    if not (0 <= max_rotation_deg <= 180):
        raise PoseError(f"two_view max_rotation_deg must be in [0, 180], got {max_rotation_deg!r}")
    c1 = np.asarray(centre, float)
    direction = {"sideways": np.array([1.0, 0, 0]), "forward": np.array([0, 0, 1.0]),
                 "rotation": np.zeros(3)}.get(kind)
    if direction is None:
        d = rng.normal(size=3)
        direction = d / np.linalg.norm(d)
    c2 = c1 + baseline * direction
    if kind == "rotation":
        angle = np.radians(rng.uniform(max(5.0, 0.5 * max_rotation_deg), max(5.0, max_rotation_deg)))
        R2_wc = rotation_about(rng.normal(size=3), angle)
    else:
        R2_wc = random_rotation(rng, max_rotation_deg)
    return Rigid3.from_axes_and_center(np.eye(3), c1), Rigid3.from_axes_and_center(R2_wc, c2)


def sequence(n: int, path: Literal["line", "arc", "random"] = "line", length: float = 2.0,
             seed: int | np.random.Generator = 0, start: np.ndarray = (-1.0, 0.0, -0.5),
             max_rotation_deg: float = 10.0) -> list[Rigid3]:
    """``n`` poses along a path of total ``length`` metres starting at ``start``.

    "line": straight along +X, cameras looking along +Z; "arc": a quarter circle of the given arc length
    with the optical axis turning with the tangent; "random": a random walk of equal steps. Every camera gets a
    random extra rotation of at most ``max_rotation_deg``.
    """
    if n < 1:
        raise PoseError(f"sequence needs n >= 1, got {n}")
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, length, n)
    start = np.asarray(start, float)
    if path == "line":
        centres = start + s[:, None] * np.array([1.0, 0, 0])
        yaws = np.zeros(n)
    elif path == "arc":
        radius = length / (np.pi / 2)
        ang = s / radius
        centres = start + radius * np.stack([1 - np.cos(ang), np.zeros(n), np.sin(ang)], axis=1)
        yaws = ang
    elif path == "random":
        steps = rng.normal(size=(n, 3)) * np.array([1.0, 0.2, 1.0])
        steps /= np.linalg.norm(steps, axis=1, keepdims=True)
        steps[0] = 0
        centres = start + np.cumsum(steps, axis=0) * (length / max(n - 1, 1))
        yaws = np.zeros(n)
    else:
        raise PoseError(f"sequence path must be line|arc|random, got {path!r}")
    poses = []
    for c, yaw in zip(centres, yaws):
        R_wc = rotation_about([0, 1.0, 0], yaw) @ random_rotation(rng, max_rotation_deg)
        poses.append(Rigid3.from_axes_and_center(R_wc, c))
    return poses


def turntable(n: int = 36, radius: float = 0.3, step_deg: float = 10.0,
              axis: Literal["horizontal", "vertical"] = "horizontal",
              centre: np.ndarray = (0.0, 0.0, 0.0)) -> list[Rigid3]:
    """The circular sequence of §4.1.3 / §4.2.3: a camera mounted off-centre on a turntable.

    The table turns about the vertical world axis (Y) through ``centre`` by ``step_deg`` per view; the
    optical centre lies at distance ``radius`` from the axis, on a horizontal circle. With
    ``axis="horizontal"`` the optical axis points radially outwards (view 0 looks along +Z, its centre at
    centre + radius * Z); with ``axis="vertical"`` it points up (-Y, e.g. a para-catadioptric camera with its
    mirror towards the ceiling), image x radial. View k is view 0 turned by k * step_deg about the axis.
    """
    if n < 1:
        raise PoseError(f"turntable needs n >= 1, got {n}")
    if not (np.isfinite(radius) and radius > 0):
        raise PoseError(f"turntable radius must be positive, got {radius!r}")
    if not np.isfinite(step_deg):
        raise PoseError(f"turntable step_deg must be finite, got {step_deg!r}")
    if axis == "horizontal":
        R0_wc = np.eye(3)                                            # camera axes = world axes
    elif axis == "vertical":
        # z -> -Y (up), x -> +Z (radial, outwards), y = z cross x
        z, x = np.array([0, -1.0, 0]), np.array([0, 0, 1.0])
        R0_wc = np.stack([x, np.cross(z, x), z], axis=1)
    else:
        raise PoseError(f"turntable axis must be horizontal|vertical, got {axis!r}")
    c = np.asarray(centre, float)
    offset = np.array([0, 0, radius])
    poses = []
    for k in range(n):
        # a positive angle about +Y turns +Z towards +X
        Rk = rotation_about([0, 1.0, 0], np.radians(k * step_deg))
        poses.append(Rigid3.from_axes_and_center(Rk @ R0_wc, c + Rk @ offset))
    return poses

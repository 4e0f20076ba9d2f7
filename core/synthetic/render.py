"""Rendered images through any camera: resampling a cube map (6 perspective 90-degree faces) by rays.

Cube-map convention (shared with ``sample_projects/render_cubemap.py``): faces in the order
``CUBE_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")``; face k is a pinhole camera at the cube centre with
frame ``FACE_FROM_CUBE[k]`` (x right, y down, z its optical axis along the named cube axis), a square image of
S x S pixels, focal length S / 2 and principal point ((S - 1) / 2, (S - 1) / 2) (pixel (0, 0) is the centre of
the top-left pixel). A direction d (cube frame) lies on the face whose axis is its dominant component; its face
coordinates are q = FACE_FROM_CUBE[k] d and its face pixel (S/2 q_x/q_z + (S-1)/2, S/2 q_y/q_z + (S-1)/2).
A depth face holds q_z (the z-buffer depth along the face axis) of the surface seen in each pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError

CUBE_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")
FACE_FROM_CUBE = np.array([
    [[0, 0, -1], [0, 1, 0], [1, 0, 0]],     # +x: looks along +X, image right = -Z
    [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],     # -x
    [[1, 0, 0], [0, 0, -1], [0, 1, 0]],     # +y: looks along +Y (down in the world), image down = -Z
    [[1, 0, 0], [0, 0, 1], [0, -1, 0]],     # -y: looks up, image down = +Z
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]],      # +z
    [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],    # -z
], dtype=float)


class RenderError(InputError):
    """Invalid cube map or image size (the message names the value)."""


@dataclass(frozen=True)
class CubemapImage:
    """A resampled image: image (H, W) or (H, W, C) in the faces' dtype (black outside the view field);
    mask (H, W) pixel centres inside the view field; points (H, W, 3) the 3D point seen at each pixel centre in
    the cube frame relative to the cube centre (zeros where ``mask`` is False), or None without depth faces."""

    image: np.ndarray
    mask: np.ndarray
    points: np.ndarray | None


def subpixel_offsets(n: int) -> np.ndarray:
    """``n`` sub-pixel offsets (n, 2) px in (-1/2, 1/2) forming an n-rooks pattern: the x offsets are the n
    centres of 1/n-wide bins, and so are the y offsets, paired by a stride coprime to n near sqrt(n) (spread
    over the pixel's square); centred: their mean is (0, 0). n = 1: the pixel centre. A face rendered as the mean
    of its images at these offsets places an edge along its pixel grid (the room's edges in cube faces aligned
    with the room) to 1 / n px, where one sample per pixel rounds it to the nearest pixel boundary."""
    if not (isinstance(n, int) and n >= 1):
        raise RenderError(f"supersample must be an integer >= 1, got {n!r}")
    centres = (np.arange(n) + 0.5) / n - 0.5
    stride = next(a for a in range(max(1, round(np.sqrt(n))), n + 1) if np.gcd(a, n) == 1)
    return np.stack([centres, centres[(np.arange(n) * stride) % n]], axis=1)


def face_coordinates(directions: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions (N, 3) in the cube frame -> face index (N,), face pixels (N, 2), face-axis component q_z (N,)."""
    d = np.asarray(directions, float)
    axis = np.argmax(np.abs(d), axis=1)
    positive = d[np.arange(len(d)), axis] >= 0
    face = 2 * axis + (~positive).astype(int)
    q = np.einsum("nij,nj->ni", FACE_FROM_CUBE[face], d)
    f, c = size / 2.0, (size - 1) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.stack([f * q[:, 0] / q[:, 2] + c, f * q[:, 1] / q[:, 2] + c], axis=1)
    return face, xy, q[:, 2]


def _bilinear(faces: np.ndarray, face: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of faces (6, S, S, C) at face pixels xy (N, 2), edges replicated."""
    S = faces.shape[1]
    x = np.clip(xy[:, 0], 0.0, S - 1.0)
    y = np.clip(xy[:, 1], 0.0, S - 1.0)
    x0 = np.clip(np.floor(x).astype(int), 0, S - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, S - 2)
    wx = (x - x0)[:, None]
    wy = (y - y0)[:, None]
    top = faces[face, y0, x0] * (1 - wx) + faces[face, y0, x0 + 1] * wx
    bottom = faces[face, y0 + 1, x0] * (1 - wx) + faces[face, y0 + 1, x0 + 1] * wx
    return top * (1 - wy) + bottom * wy


def _pad_faces(faces: np.ndarray) -> np.ndarray:
    """Faces (6, S, S, C) -> (6, S + 2, S + 2, C) with a one-pixel border sampled from the neighbouring faces,
    so that bilinear sampling is seamless across the cube edges (padded pixel i is face pixel i - 1)."""
    S = faces.shape[1]
    c, f = (S - 1) / 2.0, S / 2.0
    idx = np.arange(-1, S + 1, dtype=float)
    gx, gy = np.meshgrid(idx, idx, indexing="xy")
    border = (gx < 0) | (gx > S - 1) | (gy < 0) | (gy > S - 1)
    q = np.stack([(gx[border] - c) / f, (gy[border] - c) / f, np.ones(int(border.sum()))], axis=1)
    padded = np.zeros((6, S + 2, S + 2, faces.shape[3]), faces.dtype)
    padded[:, 1:-1, 1:-1] = faces
    for k in range(6):
        d = q @ FACE_FROM_CUBE[k]                                   # FACE_FROM_CUBE^T q, row-wise
        face, xy, _ = face_coordinates(d, S)
        padded[k][border] = _bilinear(faces, face, xy)
    return padded


def _check_faces(faces: np.ndarray, name: str) -> np.ndarray:
    faces = np.asarray(faces)
    if faces.ndim not in (3, 4) or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2] or faces.shape[1] < 2:
        raise RenderError(f"{name} must have shape (6, S, S) or (6, S, S, C), got {faces.shape}")
    return faces


def resample_cubemap(faces: np.ndarray, camera: Camera, image_size: tuple[int, int],
                     cube_from_cam: np.ndarray | None = None, depth: np.ndarray | None = None,
                     supersample: int = 1, rows_per_chunk: int = 64) -> CubemapImage:
    """The image (W, H) = ``image_size`` that ``camera`` sees of a cube map rendered at its optical centre.

    Each pixel p gives the ray ``camera.pixels_to_rays(p)``, rotated into the cube frame by ``cube_from_cam``
    (3, 3) (default I), whose face and face pixel are looked up and bilinearly sampled (seamlessly: each face
    is padded with a border from its neighbours). With ``supersample``
    k > 1 every pixel averages k x k sub-pixel rays (sub-rays outside the view field count as black, so the rim
    is anti-aliased). ``depth`` (6, S, S) z-buffer faces give ``points`` by nearest-pixel lookup of the pixel
    centre's ray: the surface point seen through the centre of the nearest face pixel (exactly on the surface,
    within half a face pixel of the ray), X = FACE_FROM_CUBE^T (depth (x - c) / f, depth (y - c) / f, depth).
    """
    faces = _check_faces(faces, "faces")
    if depth is not None:
        depth = _check_faces(depth, "depth")
        if depth.ndim != 3:
            raise RenderError(f"depth must have shape (6, S, S), got {depth.shape}")
    W, H = (int(v) for v in image_size)
    if W < 1 or H < 1:
        raise RenderError(f"image_size must be positive, got {image_size!r}")
    if supersample < 1:
        raise RenderError(f"supersample must be >= 1, got {supersample}")
    R = np.eye(3) if cube_from_cam is None else np.asarray(cube_from_cam, float).reshape(3, 3)
    gray = faces.ndim == 3
    f4 = (faces[..., None] if gray else faces).astype(np.float32)
    C = f4.shape[3]
    S = faces.shape[1]
    padded = _pad_faces(f4)
    vf = camera.view_field
    k = int(supersample)
    offsets = (np.arange(k) + 0.5) / k - 0.5
    sub = np.stack(np.meshgrid(offsets, offsets, indexing="xy"), axis=-1).reshape(-1, 2)  # (k*k, 2)

    image = np.zeros((H, W, C), np.float32)
    mask = np.zeros((H, W), bool)
    points = np.zeros((H, W, 3)) if depth is not None else None
    xs = np.arange(W, dtype=float)
    for r0 in range(0, H, rows_per_chunk):
        ys = np.arange(r0, min(H, r0 + rows_per_chunk), dtype=float)
        gx, gy = np.meshgrid(xs, ys, indexing="xy")
        centres = np.stack([gx.ravel(), gy.ravel()], axis=1)                     # (P, 2)
        inside_c = vf.contains(centres)
        mask[r0:r0 + len(ys)] = inside_c.reshape(len(ys), W)
        samples = (centres[:, None, :] + sub[None]).reshape(-1, 2)               # (P*k*k, 2)
        inside = vf.contains(samples)
        acc = np.zeros((len(samples), C), np.float32)
        if np.any(inside):
            rays = camera.pixels_to_rays(samples[inside]) @ R.T
            ok = np.all(np.isfinite(rays), axis=1)
            face, xy, _ = face_coordinates(rays[ok], S)
            vals = np.zeros((int(inside.sum()), C), np.float32)
            vals[ok] = _bilinear(padded, face, xy + 1.0)
            acc[inside] = vals
        image[r0:r0 + len(ys)] = acc.reshape(len(ys), W, k * k, C).mean(axis=2).reshape(len(ys), W, C)
        if depth is not None and np.any(inside_c):
            rays = camera.pixels_to_rays(centres[inside_c]) @ R.T
            face, xy, _ = face_coordinates(rays, S)
            ix = np.clip(np.rint(xy[:, 0]).astype(int), 0, S - 1)
            iy = np.clip(np.rint(xy[:, 1]).astype(int), 0, S - 1)
            f, c = S / 2.0, (S - 1) / 2.0
            z = depth[face, iy, ix]
            q = np.stack([(ix - c) / f * z, (iy - c) / f * z, z], axis=1)
            pts = np.einsum("nji,nj->ni", FACE_FROM_CUBE[face], q)      # FACE_FROM_CUBE^T q
            block = np.zeros((len(centres), 3))
            block[inside_c] = pts
            points[r0:r0 + len(ys)] = block.reshape(len(ys), W, 3)
    if np.issubdtype(faces.dtype, np.integer):
        info = np.iinfo(faces.dtype)
        image = np.clip(np.rint(image), info.min, info.max)
    image = image.astype(faces.dtype)
    return CubemapImage(image[..., 0] if gray else image, mask, points)

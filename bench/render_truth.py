"""The renderer's geometric error against the truth (issues 22, 21, 16): where known 3D edges appear in the VTK
cube-map faces (sample_projects/render_cubemap.py) and in the images resampled from them through a camera
(core/synthetic/render.py), to a fraction of a pixel.

The scene is the sample projects' room (:func:`render_cubemap.room_quads`) with every quad painted one uniform grey
(its own), so that each true straight edge (:func:`core.synthetic.scenes.room_segments`: the room's 12 edges, the
door, the window, the table) is a step between two uniform surfaces. Its sub-pixel position is found by a 1D edge
fit across it: the image is sampled (bilinearly) along the normal of the edge's true image over +-``HALF_PROFILE_PX``,
and the step's position is the integral of the normalised profile (unbiased for any symmetric blur); a profile
whose ends are not uniform (another edge, a corner) or whose contrast is below 25 grey levels is left out.

1. The faces' convention (:mod:`core.synthetic.render`: focal S / 2, principal point ((S - 1) / 2, (S - 1) / 2),
   row 0 at the top): per face, the z-buffer depth of the walls fitted by a principal point shift (dx, dy) and
   focal ratios (fx, fy) / (S / 2) against the exact ray-box depth; and the edges' offsets (signed along the
   normal, per edge mean; "centre" within half the face's half-width of its centre, "rim" beyond 0.8 of it).
2. The images resampled through the sample projects' cameras and poses (fisheye190_room, paracatadioptric_room)
   with their supersampling: the per edge-and-view mean offsets of the true edges' images.
3. The VTK-free renderers of the lens zoo (core/synthetic/lens_zoo.py) and of the rigs
   (core/synthetic/video.py), the walls one grey each: the room's edges through two of the zoo's lenses.

Every renderer setting the bench compares (``--face-supersample``, the renderer's anti-aliasing) runs in the same
process. Run (about a minute of CPU per setting at S = 1024):

    .venv/bin/python bench/render_truth.py [--face-size 1024] [--face-supersample 1,8] [--zoo-width 480]
        [--zoo-face-supersample 1,4] [--only-numpy]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "sample_projects"))

from core.synthetic.render import FACE_FROM_CUBE, face_coordinates, resample_cubemap  # noqa: E402
from core.synthetic.scenes import RoomGeometry, room_segments  # noqa: E402
from make_samples import IMAGE_SIZE, SUPERSAMPLE, fisheye_spec, paracatadioptric_spec  # noqa: E402
from render_cubemap import CubemapRenderer, TexturedQuad, room_quads  # noqa: E402

#: half length (px) of the profile across an edge
HALF_PROFILE_PX = 3.0
#: samples per pixel along the profile
PROFILE_STEP_PX = 0.05
#: the least grey step (levels) an edge fit is made on
MIN_CONTRAST = 25.0
#: the greys of the room's quads in room_quads' order: 4 walls, floor, ceiling, door frame, door, window, table top
#: slab (6 faces), legs; adjacent surfaces differ by at least 50 levels
GREYS = (70, 95, 200, 225, 135, 165, 250, 100, 20, 245, 10, 60, 200, 30, 230)


def grey_room_quads(room: RoomGeometry) -> list[TexturedQuad]:
    """The sample projects' room geometry, each quad one uniform grey (GREYS, then 110 for the table's legs)."""
    quads = room_quads(room, seed=0)
    greys = list(GREYS) + [110] * (len(quads) - len(GREYS))
    return [TexturedQuad(q.origin, q.u, q.v, np.full((4, 4, 3), g, np.uint8), q.layer) for q, g in zip(quads, greys)]


def _bilinear_grey(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear grey values (N,) of image (H, W) at xy (N, 2); NaN outside."""
    H, W = image.shape
    x, y = xy[:, 0], xy[:, 1]
    ok = (x >= 0) & (y >= 0) & (x <= W - 1) & (y <= H - 1)
    x0 = np.clip(np.floor(x).astype(int), 0, W - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, H - 2)
    wx, wy = x - x0, y - y0
    v = ((image[y0, x0] * (1 - wx) + image[y0, x0 + 1] * wx) * (1 - wy)
         + (image[y0 + 1, x0] * (1 - wx) + image[y0 + 1, x0 + 1] * wx) * wy)
    return np.where(ok, v, np.nan)


def edge_offsets(image: np.ndarray, pixels: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Signed offsets (N,) px along ``normals`` (N, 2, unit) of the grey step nearest each true edge pixel
    ``pixels`` (N, 2) of ``image`` (H, W) float; NaN where the profile is not a clean step (module docstring)."""
    t = np.arange(-HALF_PROFILE_PX, HALF_PROFILE_PX + 1e-9, PROFILE_STEP_PX)
    pts = pixels[:, None, :] + t[None, :, None] * normals[:, None, :]
    prof = _bilinear_grey(image, pts.reshape(-1, 2)).reshape(len(pixels), len(t))
    end = int(round(1.0 / PROFILE_STEP_PX))
    a, b = prof[:, :end], prof[:, -end:]
    ia, ib = a.mean(axis=1), b.mean(axis=1)
    contrast = ib - ia
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = (prof - ia[:, None]) / contrast[:, None]
        flat = (np.ptp(a, axis=1) < 0.05 * np.abs(contrast)) & (np.ptp(b, axis=1) < 0.05 * np.abs(contrast))
        inside = np.all((norm > -0.05) & (norm < 1.05), axis=1)
        # a step at s: the normalised profile is 0 before s and 1 after; its integral over [-L, L] is L - s
        position = HALF_PROFILE_PX - np.trapezoid(norm, t, axis=1)
    good = np.isfinite(position) & (np.abs(contrast) >= MIN_CONTRAST) & flat & inside
    return np.where(good, position, np.nan)


def edge_samples(room: RoomGeometry, per_metre: float = 100.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N, 3) along the true edges (3 cm from their ends), their unit directions (N, 3), edge ids (N,)."""
    pts, dirs, ids = [], [], []
    for e, seg in enumerate(room_segments(room)):
        a, b = seg[:3], seg[3:]
        length = float(np.linalg.norm(b - a))
        n = max(2, int(length * per_metre))
        s = np.linspace(0.03, length - 0.03, n)
        d = (b - a) / length
        pts.append(a + s[:, None] * d)
        dirs.append(np.repeat(d[None], n, axis=0))
        ids.append(np.full(n, e))
    return np.concatenate(pts), np.concatenate(dirs), np.concatenate(ids)


def _normals(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    tangent = p1 - p0
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def _seen(depth: np.ndarray, face: np.ndarray, xy: np.ndarray, qz: np.ndarray) -> np.ndarray:
    """Samples not hidden: the depth faces' nearest pixels see nothing more than 2 % nearer than q_z."""
    S = depth.shape[1]
    ix = np.clip(np.rint(xy[:, 0]).astype(int), 0, S - 1)
    iy = np.clip(np.rint(xy[:, 1]).astype(int), 0, S - 1)
    near = np.full(len(face), np.inf)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            near = np.minimum(near, depth[face, np.clip(iy + dy, 0, S - 1), np.clip(ix + dx, 0, S - 1)])
    return near >= 0.98 * qz


def wall_depth(room: RoomGeometry, centre: np.ndarray, face: int, S: int, shift=(0.0, 0.0), focal=(1.0, 1.0)
               ) -> np.ndarray:
    """Exact z-buffer depth (S, S) of the room's walls in face ``face`` for the convention with the principal
    point shifted by ``shift`` px and the focal lengths scaled by ``focal``."""
    g = np.arange(S, dtype=float)
    gx, gy = np.meshgrid(g, g, indexing="xy")
    c, f = (S - 1) / 2.0, S / 2.0
    q = np.stack([(gx - c - shift[0]) / (f * focal[0]), (gy - c - shift[1]) / (f * focal[1]), np.ones_like(gx)], -1)
    d = q.reshape(-1, 3) @ FACE_FROM_CUBE[face]
    half = room.half_extents
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (half - centre) / d, np.where(d < 0, (-half - centre) / d, np.inf))
    return t.min(axis=1).reshape(S, S)


def face_convention(room: RoomGeometry, centre: np.ndarray, depth: np.ndarray) -> list[tuple]:
    """Per face (dx, dy, fx ratio, fy ratio, RMS depth residual mm): Gauss-Newton on the walls' pixels (those within
    5 mm of the exact walls' depth, away from the fixtures and depth steps)."""
    S = depth.shape[1]
    out = []
    for k in range(6):
        exact = wall_depth(room, centre, k, S)
        use = np.abs(depth[k] - exact) < 0.005
        use[1:-1, 1:-1] &= (np.abs(np.diff(depth[k], 2, axis=0))[:, 1:-1] < 0.01) & \
                           (np.abs(np.diff(depth[k], 2, axis=1))[1:-1] < 0.01)
        p = np.array([0.0, 0.0, 1.0, 1.0])
        steps = np.array([0.01, 0.01, 1e-5, 1e-5])
        for _ in range(4):
            base = wall_depth(room, centre, k, S, p[:2], p[2:])
            r = (depth[k] - base)[use]
            J = np.stack([((wall_depth(room, centre, k, S, (p + h * e)[:2], (p + h * e)[2:]) - base)[use]) / h
                          for h, e in zip(steps, np.eye(4))], axis=1)
            delta, _, rank, _ = np.linalg.lstsq(J, r, rcond=None)
            p = p + delta
        if rank < 4:          # one plane fills the face (depth constant along an axis): the fit is undetermined
            out.append(None)
            continue
        res = (depth[k] - wall_depth(room, centre, k, S, p[:2], p[2:]))[use]
        out.append((p[0], p[1], p[2], p[3], 1000 * float(np.sqrt(np.mean(res ** 2)))))
    return out


def face_edge_offsets(room: RoomGeometry, centre: np.ndarray, faces: np.ndarray, depth: np.ndarray) -> dict:
    """Edge offsets in the faces: arrays of per (edge, face) mean offsets for all samples, the centre and the rim."""
    S = faces.shape[1]
    grey = faces.astype(float).mean(axis=3)
    X, D, ids = edge_samples(room)
    face, xy, qz = face_coordinates(X - centre, S)
    face1, xy1, _ = face_coordinates(X + 0.01 * D - centre, S)
    border = 2 * HALF_PROFILE_PX + 2
    ok = (face == face1) & np.all((xy > border) & (xy < S - 1 - border), axis=1) & _seen(depth, face, xy, qz)
    offsets = np.full(len(X), np.nan)
    for k in range(6):
        sel = ok & (face == k)
        if np.any(sel):
            offsets[sel] = edge_offsets(grey[k], xy[sel], _normals(xy[sel], xy1[sel]))
    radius = np.max(np.abs(xy - (S - 1) / 2), axis=1) / (S / 2)
    out = {}
    for name, where in (("all", radius >= 0), ("centre", radius < 0.5), ("rim", radius > 0.8)):
        out[name] = _grouped_means(offsets, where, ids * 6 + face)
    out["per_face"] = [_grouped_means(offsets, face == k, ids * 6 + face) for k in range(6)]
    return out


def _grouped_means(offsets: np.ndarray, where: np.ndarray, group: np.ndarray, min_count: int = 10) -> np.ndarray:
    """Mean offsets (G,) of the groups with at least ``min_count`` measured samples under ``where``."""
    sel = where & np.isfinite(offsets)
    means = []
    for g in np.unique(group[sel]):
        v = offsets[sel & (group == g)]
        if len(v) >= min_count:
            means.append(v.mean())
    return np.array(means)


def image_edge_offsets(room: RoomGeometry, spec, faces_per_view: list, depth_per_view: list,
                       supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """Per (edge, view) mean offsets of the true edges' images in the resampled images of ``spec``'s camera and
    poses; and all samples' offsets."""
    from core.cameras.base import Camera
    from core.cameras.registry import make_model
    camera = Camera(make_model(spec.model), np.array(spec.params), spec.view_field)
    X, D, ids = edge_samples(room)
    means, samples = [], []
    for v, (pose, faces, depth) in enumerate(zip(spec.poses, faces_per_view, depth_per_view)):
        out = resample_cubemap(faces, camera, IMAGE_SIZE, cube_from_cam=pose.R.T, supersample=supersample)
        grey = out.image.astype(float).mean(axis=2)
        p0, v0 = camera.rays_to_pixels(pose.apply(X))
        p1, v1 = camera.rays_to_pixels(pose.apply(X + 0.01 * D))
        face, xy, qz = face_coordinates(X - pose.center, depth.shape[1])
        ok = v0 & v1 & camera.view_field.contains(p0, margin=2 * HALF_PROFILE_PX + 2) & _seen(depth, face, xy, qz)
        offsets = np.full(len(X), np.nan)
        offsets[ok] = edge_offsets(grey, p0[ok], _normals(p0[ok], p1[ok]))
        means.append(_grouped_means(offsets, np.ones(len(X), bool), ids))
        samples.append(offsets[np.isfinite(offsets)])
    return np.concatenate(means), np.concatenate(samples)


#: the greys of the numpy renderers' six walls (X-, X+, Y- ceiling, Y+ floor, Z-, Z+), adjacent ones >= 40 apart
WALL_GREYS = (70, 110, 230, 180, 150, 20)


def numpy_renderer_offsets(width: int = 480, n_views: int = 8, zoo_supersamples: tuple[int, ...] = (1,)
                           ) -> list[tuple[str, str, np.ndarray]]:
    """The numpy renderers that the lens zoo and the rigs use (core.synthetic.lens_zoo: a cube map ray-cast at
    its face pixels' centres, resampled; core.synthetic.video.render_room_frames, which the rigs render with: every
    image pixel's ray cast), both with their 0.7 px optical blur, no noise, the walls one grey each: per (edge, view)
    mean offsets of the room's 12 edges through the zoo's circle-inside and clipped top/bottom lenses at ``width``
    px and the zoo's poses; the zoo's cube maps with each of ``zoo_supersamples`` rays per face pixel."""
    from core.synthetic import lens_zoo, video
    room = RoomGeometry()
    textures = [np.full((8, 8, 3), g, np.uint8) for g in WALL_GREYS]
    X, D, ids = edge_samples(room)
    room_edges = ids < 12
    X, D, ids = X[room_edges], D[room_edges], ids[room_edges]
    poses = lens_zoo.zoo_poses(n_views, 0, room)
    original = lens_zoo.room_textures, video.room_textures
    lens_zoo.room_textures = video.room_textures = lambda room, seed: textures
    rows = []
    try:
        for case in lens_zoo.lens_zoo(width)[:2]:
            camera = case.camera
            renders = {f"zoo's cube map x{n}": lens_zoo.render_lens_views(case, n_views, seed=0, noise_grey=0.0,
                                                                         room=room, face_supersample=n)
                       for n in zoo_supersamples}
            renders["rigs' ray cast"] = list(video.render_room_frames(camera, case.image_size, poses, noise_grey=0.0,
                                                                      room=room))
            for name, images in renders.items():
                means = []
                for image, (centre, world_from_cam) in zip(images, poses):
                    p0, v0 = camera.rays_to_pixels((X - centre) @ world_from_cam)
                    p1, v1 = camera.rays_to_pixels((X + 0.01 * D - centre) @ world_from_cam)
                    ok = v0 & v1 & camera.view_field.contains(p0, margin=2 * HALF_PROFILE_PX + 2)
                    offsets = np.full(len(X), np.nan)
                    offsets[ok] = edge_offsets(image.astype(float).mean(axis=2), p0[ok], _normals(p0[ok], p1[ok]))
                    means.append(_grouped_means(offsets, np.ones(len(X), bool), ids))
                rows.append((case.name, name, np.concatenate(means)))
    finally:
        lens_zoo.room_textures, video.room_textures = original
    return rows


def _stats(v: np.ndarray) -> str:
    if len(v) == 0:
        return "none measured"
    a = np.abs(v)
    return (f"n {len(v):3d}  mean {v.mean():+.3f}  median |.| {np.median(a):.3f}  90 % {np.percentile(a, 90):.3f}"
            f"  max |.| {a.max():.3f} px")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--face-size", type=int, default=1024)
    parser.add_argument("--face-supersample", default="1,8",
                        help="comma-separated anti-aliasing factors of the VTK faces to compare")
    parser.add_argument("--zoo-width", type=int, default=480, help="image width of the numpy renderers' part (c)")
    parser.add_argument("--zoo-face-supersample", default="1,4",
                        help="comma-separated rays per face pixel of the zoo's cube maps to compare in part (c)")
    parser.add_argument("--only-numpy", action="store_true", help="part (c) only")
    args = parser.parse_args()
    t0 = time.process_time()
    print(f"(c) the numpy renderers (VTK-free) through the lens zoo's lenses at {args.zoo_width} px, the room's edges:")
    zoo_supersamples = tuple(int(v) for v in args.zoo_face_supersample.split(","))
    for case, renderer, means in numpy_renderer_offsets(args.zoo_width, zoo_supersamples=zoo_supersamples):
        print(f"    {case:>38} {renderer}: per edge and view {_stats(means)}")
    print(f"    ({time.process_time() - t0:.1f} CPU s)", flush=True)
    if args.only_numpy:
        return
    room = RoomGeometry()
    quads = grey_room_quads(room)
    specs = [fisheye_spec(), paracatadioptric_spec()]
    centre = specs[0].poses[0].center
    for k_aa in (int(v) for v in args.face_supersample.split(",")):
        t0 = time.process_time()
        renderer = CubemapRenderer(quads, args.face_size, supersample=k_aa)
        try:
            rendered = {spec.name: [renderer.render(p.center) for p in spec.poses] for spec in specs}
        finally:
            renderer.close()
        print(f"\n=== VTK faces S = {args.face_size}, face supersample {k_aa} "
              f"({time.process_time() - t0:.1f} CPU s to render {sum(len(s.poses) for s in specs)} cube maps) ===")
        faces, depth = rendered[specs[0].name][0]
        print(f"(a) convention from the walls' depth at the centre {np.round(centre, 3).tolist()} m:")
        print("    face   dx px    dy px   fx/(S/2)-1  fy/(S/2)-1  depth RMS mm")
        for name, fit in zip(("+x", "-x", "+y", "-y", "+z", "-z"), face_convention(room, centre, depth)):
            if fit is None:
                print(f"    {name:>4}  (one wall fills the face: undetermined)")
                continue
            dx, dy, fx, fy, rms = fit
            print(f"    {name:>4} {dx:+8.4f} {dy:+8.4f}  {fx - 1:+.2e}   {fy - 1:+.2e}   {rms:.3f}")
        fe = face_edge_offsets(room, centre, faces, depth)
        print("    edges' offsets in the faces (per edge and face, mean along the edge):")
        for name in ("all", "centre", "rim"):
            print(f"      {name:>6}: {_stats(fe[name])}")
        for name, v in zip(("+x", "-x", "+y", "-y", "+z", "-z"), fe["per_face"]):
            print(f"      face {name}: {_stats(v)}")
        print(f"(b) resampled {IMAGE_SIZE[0]} x {IMAGE_SIZE[1]} images (the samples' cameras and poses):")
        for spec in specs:
            for ss in sorted({1, SUPERSAMPLE}):
                means, samples = image_edge_offsets(room, spec, [f for f, _ in rendered[spec.name]],
                                                    [d for _, d in rendered[spec.name]], ss)
                print(f"    {spec.name:>22} resample x{ss}: per edge and view {_stats(means)}")
                print(f"    {'':>22}               samples: {_stats(samples)}")
        print(f"    ({time.process_time() - t0:.1f} CPU s for this setting)", flush=True)


if __name__ == "__main__":
    main()

"""Views of calibrated images (issue 20): straight lines, agreement with a pinhole rendering, panorama coverage
and speed of ``core.remap`` (the library behind ``omnisfm undistort``).

1. Room: the textured room of the sample projects rendered (VTK cube map, ``sample_projects/render_cubemap.py``)
   through the sample's true 190-degree fish-eye, then perspective views of it through the true camera, against a
   pinhole rendering of the same cube map (``core.synthetic.resample_cubemap`` through the registry's perspective
   model with the view's K). Straightness: along every visible 3D edge of the room (box, door and its frame,
   window) the image edge is located at sub-pixel accuracy (peak of the intensity gradient across the projected
   line), a straight line is fitted per edge; the RMS distance of the edge points to their lines, for the view
   and, as the measure's own floor, for the pinhole rendering. PSNR away from the texture's edges: pixels more
   than 2 px from a Canny edge of the rendering.
2. Real fish-eye: the calibration ``omnisfm reconstruct`` finds on the 15 images of ocamcalib_fisheye2 (run here,
   or ``--calibration RESULT.json``); per image a perspective view aimed at the checkerboard,
   ``cv2.findChessboardCornersSB`` and a line fit per row and column of inner corners.
3. Coverage: a 4096 x 2048 panorama's mask against the rays the camera's own projection
   (``Camera.rays_to_pixels``) sees inside the image, per column, and against the analytic cap theta <= theta(r_max)
   for a view field inside the image.
4. Speed: a 4096 x 2048 panorama from a 1280 x 960 image: tables made and applied, tables from the memory cache,
   from the disk cache, against ``cv2.remap`` alone on the same maps (medians of 5 runs, same process).

Run: .venv/bin/python bench/undistort.py [--calibration RESULT.json] [--skip-room] [--skip-real]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "sample_projects"))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import camera_from_dict, make_model  # noqa: E402
from core.remap import (EquirectangularView, PerspectiveView, TablesCache, cached_remap_tables,  # noqa: E402
                        remap_image, remap_tables)
from core.synthetic import RoomGeometry, resample_cubemap  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

FISHEYE2 = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
BOARD = (6, 8)         # inner corners of the fisheye2 checkerboard (found below if not)


def pinhole_of(view: PerspectiveView) -> Camera:
    """The registry's perspective model with the view's K (theta = atan(r / f)), covering the whole image."""
    K = view.K
    return Camera(make_model("perspective"), [K[0, 0]], ViewField.circle(K[0, 2], K[1, 2], math.hypot(*view.size)))


def psnr(a, b, where) -> float:
    mse = float(np.mean((a[where].astype(float) - b[where].astype(float)) ** 2))
    return 10 * math.log10(255.0 ** 2 / max(mse, 1e-12))


# ---- 1. the rendered room ----------------------------------------------------------------------------------
def room_edges(room: RoomGeometry) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, X0, X1) of the straight 3D edges of the room with contrast across them."""
    h = room.half_extents
    corners = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:
                edges.append((f"box {i}-{j}", corners[i], corners[j]))
    frame = 0.08
    for name, quad in (("door", room.door_corners()), ("window", room.window_corners())):
        for k in range(4):
            edges.append((f"{name} {k}", quad[k], quad[(k + 1) % 4]))
    d = room.door_corners()
    outer = [d[0] + [-frame, 0, 0], d[1] + [-frame, -frame, 0], d[2] + [frame, -frame, 0], d[3] + [frame, 0, 0]]
    for k in range(3):
        edges.append((f"door frame {k}", np.asarray(outer[k]), np.asarray(outer[k + 1])))
    return edges


def edge_points(gray: np.ndarray, p0: np.ndarray, p1: np.ndarray, margin: float = 12.0) -> np.ndarray:
    """Sub-pixel points (K, 2) of the image edge near the segment p0-p1: along its normal (+-4 px), the peak of the
    intensity gradient (parabola through the three samples around it), where the step is at least 12 grey levels."""
    length = float(np.linalg.norm(p1 - p0))
    if length < 3 * margin:
        return np.zeros((0, 2))
    t = (p1 - p0) / length
    n = np.array([-t[1], t[0]])
    s = np.arange(margin, length - margin, 3.0)
    offsets = np.arange(-4.0, 4.01, 0.25)
    pts = p0 + s[:, None] * t
    prof = pts[:, None, :] + offsets[None, :, None] * n
    vals = cv2.remap(gray, prof[..., 0].astype(np.float32), prof[..., 1].astype(np.float32), cv2.INTER_CUBIC)
    grad = np.abs(np.gradient(vals, axis=1))
    k = np.clip(np.argmax(grad[:, 1:-1], axis=1) + 1, 1, len(offsets) - 2)
    rows = np.arange(len(s))
    g0, g1, g2 = grad[rows, k - 1], grad[rows, k], grad[rows, k + 1]
    denom = g0 - 2 * g1 + g2
    frac = np.where(np.abs(denom) > 1e-9, 0.5 * (g0 - g2) / np.where(np.abs(denom) > 1e-9, denom, 1.0), 0.0)
    step = np.abs(vals[:, -1] - vals[:, 0])
    ok = (step >= 12.0) & (np.abs(frac) < 1) & (k > 2) & (k < len(offsets) - 3)
    return (pts + (offsets[k] + frac * 0.25)[:, None] * n)[ok]


def line_residuals(points: np.ndarray, gate_px: float = 1.5) -> tuple[np.ndarray, int]:
    """Distances (K,) of points to their total-least-squares line, after dropping points beyond ``gate_px`` of a
    first fit (texture patches touching the edge); the number dropped."""
    def fit(p):
        c = p - p.mean(axis=0)
        normal = np.linalg.svd(c, full_matrices=False)[2][1]
        return c @ normal
    r = fit(points)
    keep = np.abs(r) <= gate_px
    return fit(points[keep]) if keep.sum() >= 5 else np.zeros(0), int((~keep).sum())


def project_to_view(view: PerspectiveView, cam_from_world, X: np.ndarray) -> np.ndarray | None:
    """Pixels (2, 2) of a world segment in the view, clipped to the part in front; None when not in view."""
    q = (cam_from_world.apply(X)) @ view.cam_from_view          # view frame (rows: points)
    if np.all(q[:, 2] < 0.05):
        return None
    if np.any(q[:, 2] < 0.05):
        a, b = q
        t = (0.05 - a[2]) / (b[2] - a[2])
        cut = a + t * (b - a)
        q = np.array([cut, b]) if a[2] < 0.05 else np.array([a, cut])
    K = view.K
    px = (q @ K.T)[:, :2] / q[:, 2:3]
    W, H = view.size
    # clip to the image
    p0, p1 = px
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    for axis, hi in ((0, W - 1.0), (1, H - 1.0)):
        for bound, sign in ((0.0, 1), (hi, -1)):
            if abs(d[axis]) < 1e-12:
                if sign * (p0[axis] - bound) < 0:
                    return None
                continue
            t = (bound - p0[axis]) / d[axis]
            if sign * d[axis] > 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    if t1 <= t0:
        return None
    return np.array([p0 + t0 * d, p0 + t1 * d])


def straightness(image: np.ndarray, view: PerspectiveView, pose, room: RoomGeometry) -> dict[str, tuple[int, float]]:
    """{group: (edges, RMS px over their edge points)} for the groups "fixtures" (door, door frame, window: plain
    surfaces on either side) and "box" (the room's corners, between walls covered with random patches)."""
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    groups: dict[str, list[np.ndarray]] = {}
    for name, X0, X1 in room_edges(room):
        seg = project_to_view(view, pose, np.array([X0, X1]))
        if seg is None:
            continue
        pts = edge_points(gray, seg[0], seg[1])
        if len(pts) < 10:
            continue
        r, _ = line_residuals(pts)
        if len(r):
            groups.setdefault("box" if name.startswith("box") else "fixtures", []).append(r)
    return {k: (len(v), float(np.sqrt(np.mean(np.concatenate(v) ** 2)))) for k, v in groups.items()}


def bench_room() -> None:
    from make_samples import IMAGE_SIZE, SUPERSAMPLE, fisheye_spec
    from render_cubemap import CubemapRenderer, room_quads

    spec = fisheye_spec()
    room = RoomGeometry()
    camera = Camera(make_model(spec.model), np.array(spec.params), spec.view_field)
    pose = spec.poses[0]
    renderer = CubemapRenderer(room_quads(room, seed=0), 1024)
    try:
        faces, _ = renderer.render(pose.center)
    finally:
        renderer.close()
    fisheye = resample_cubemap(faces, camera, IMAGE_SIZE, cube_from_cam=pose.R.T, supersample=SUPERSAMPLE).image
    f_native = 1.0 / float(camera.model.theta_derivatives(np.array([1e-6]), camera.params)[1][0])
    print(f"room: {spec.name} lens ({spec.model}, {camera.fov_deg():.0f} deg, {f_native:.0f} px/rad on the axis), "
          f"{IMAGE_SIZE[0]} x {IMAGE_SIZE[1]} image rendered from 1024 px cube faces, supersample {SUPERSAMPLE}; "
          "views 'native' have the lens's resolution at their centre (f = 1 / theta'(0)), '1024' are 1024 px wide")
    print("  view (yaw, pitch, fov)          size      | fixture edges: RMS px view / pinhole | "
          "box edges: RMS px view / pinhole | PSNR seen | PSNR off edges")

    def towards(X):
        d = pose.apply(np.atleast_2d(X))[0]
        return math.degrees(math.atan2(d[0], d[2])), math.degrees(math.atan2(-d[1], math.hypot(d[0], d[2])))

    door = room.door_corners().mean(axis=0)
    window = room.window_corners().mean(axis=0)
    views = [("ahead", 0.0, 0.0, 100.0), ("door", *towards(door), 70.0), ("window", *towards(window), 70.0),
             ("left 60", -60.0, 0.0, 90.0), ("right 60", 60.0, -10.0, 90.0), ("floor", 0.0, -50.0, 90.0)]
    worst = {"native": 0.0, "1024": 0.0}
    worst_psnr = math.inf
    for name, yaw, pitch, fov in views:
        for label in ("native", "1024"):
            W = 1024 if label == "1024" else int(round(2 * f_native * math.tan(math.radians(fov / 2))))
            view = PerspectiveView(fov_deg=fov, size=(W, int(round(0.75 * W))), yaw_deg=yaw, pitch_deg=pitch)
            tables = remap_tables(camera, view, IMAGE_SIZE)
            out = remap_image(fisheye, tables, method="lanczos")
            ref = resample_cubemap(faces, pinhole_of(view), view.size, cube_from_cam=pose.R.T @ view.cam_from_view,
                                   supersample=SUPERSAMPLE).image
            lines, lines_ref = straightness(out, view, pose, room), straightness(ref, view, pose, room)
            edges = cv2.dilate(cv2.Canny(cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY), 40, 120), np.ones((5, 5), np.uint8))
            seen = tables.mask
            p_all, p_off = psnr(out, ref, seen), psnr(out, ref, seen & (edges == 0))
            worst_psnr = min(worst_psnr, p_off)

            def cell(group):
                if group not in lines:
                    return f"{'-':>33s}"
                n, rms = lines[group]
                return f"{n:2d} edges {rms:6.3f} / {lines_ref.get(group, (0, float('nan')))[1]:6.3f}{'':12s}"
            if "fixtures" in lines:
                worst[label] = max(worst[label], lines["fixtures"][1])
            share = 100 * (seen & (edges == 0)).mean()
            print(f"  {name:8s} ({yaw:6.1f}, {pitch:6.1f}, {fov:5.1f}) {W:5d}x{view.size[1]:<5d} | "
                  f"{cell('fixtures')} | {cell('box')} | {p_all:6.2f} dB | {p_off:6.2f} dB ({share:.0f} %)")
    print(f"  straight fixture edges, goal <= 0.3 px RMS: worst native view {worst['native']:.3f} px -> "
          f"{'met' if worst['native'] <= 0.3 else 'NOT met'} (1024-wide views, magnified up to "
          f"{1024 / (2 * f_native * math.tan(math.radians(35))):.1f} x: worst {worst['1024']:.3f} px); PSNR off the "
          f"texture's edges >= 30 dB: worst {worst_psnr:.2f} dB -> {'met' if worst_psnr >= 30 else 'NOT met'}")


# ---- 2. the real fish-eye ----------------------------------------------------------------------------------
def reconstructed_calibration(path: Path | None) -> tuple[Camera, str]:
    if path is not None:
        return camera_from_dict(json.loads(Path(path).read_text())["camera"]), f"from {path}"
    folder = Path(tempfile.mkdtemp(prefix="omnisfm-undistort-bench-"))
    import shutil

    for image in sorted(FISHEYE2.glob("*.jpg")):
        shutil.copy(image, folder / image.name)
    result = folder / "RESULT.json"
    t0 = time.perf_counter()
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "omnisfm"), "reconstruct", str(folder), "--no-lines",
                           "--quiet", "--out", str(result)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"omnisfm reconstruct failed: {proc.stderr.strip()}")
    return (camera_from_dict(json.loads(result.read_text())["camera"]),
            f"omnisfm reconstruct on the 15 images ({time.perf_counter() - t0:.0f} s)")


def board_rms(corners: np.ndarray, pattern: tuple[int, int]) -> float:
    grid = corners.reshape(pattern[1], pattern[0], 2)
    res = []
    for line in [*grid, *grid.transpose(1, 0, 2)]:
        c = line - line.mean(axis=0)
        res.append(c @ np.linalg.svd(c, full_matrices=False)[2][1])
    return float(np.sqrt(np.mean(np.concatenate(res) ** 2)))


def find_board(image: np.ndarray, pattern) -> np.ndarray | None:
    found, corners = cv2.findChessboardCornersSB(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), pattern,
                                                 flags=cv2.CALIB_CB_ACCURACY)
    return corners.reshape(-1, 2) if found else None


def board_direction(image: np.ndarray, camera: Camera) -> tuple[float, float]:
    """(yaw, pitch) deg of the checkerboard: the ray of the Harris-weighted centroid of the strong corners."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    h = np.maximum(cv2.cornerHarris(gray, 5, 3, 0.04), 0.0)
    ys, xs = np.nonzero(h > 0.05 * h.max())
    keep = camera.view_field.contains(np.stack([xs, ys], axis=1), margin=5.0)
    w = h[ys, xs][keep]
    centre = np.array([[np.average(xs[keep], weights=w), np.average(ys[keep], weights=w)]])
    d = camera.pixels_to_rays(centre)[0]
    return math.degrees(math.atan2(d[0], d[2])), math.degrees(math.atan2(-d[1], math.hypot(d[0], d[2])))


def bench_real(camera: Camera, how: str) -> None:
    from core.io.images import read_image

    print(f"real: ocamcalib_fisheye2, calibration {how}: {camera.model.name}, fov {camera.fov_deg():.1f} deg, "
          f"r_max {camera.r_max:.1f} px; {BOARD[0]} x {BOARD[1]} inner corners, a 1400 x 1050 view aimed at the board")
    print("  image           | view (yaw, pitch, fov) | RMS px view | RMS px in the fish-eye image")
    rms_all = []
    images = sorted(FISHEYE2.glob("*.jpg"), key=lambda p: int(p.stem.split("_")[-1]))
    for path in images:
        image = read_image(path)
        size = (image.shape[1], image.shape[0])
        yaw, pitch = board_direction(image, camera)
        hit = None
        for fov in (120.0, 140.0, 150.0):     # the boards are close: they span up to about 120 deg
            view = PerspectiveView(fov_deg=fov, size=(1400, 1050), yaw_deg=yaw, pitch_deg=pitch)
            corners = find_board(remap_image(image, cached_remap_tables(camera, view, size)), BOARD)
            if corners is not None:
                hit = (view, corners)
                break
        if hit is None:
            print(f"  {path.name:15s} | board not found (aimed at yaw {yaw:.1f}, pitch {pitch:.1f})")
            continue
        view, corners = hit
        raw = find_board(image, BOARD)
        rms = board_rms(corners, BOARD)
        rms_all.append(rms)
        raw_text = f"{board_rms(raw, BOARD):.3f}" if raw is not None else "board not found"
        print(f"  {path.name:15s} | ({view.yaw_deg:6.1f}, {view.pitch_deg:6.1f}, {view.fov_deg:5.1f}) | "
              f"{rms:11.3f} | {raw_text}")
    if rms_all:
        worst = max(rms_all)
        print(f"  {len(rms_all)} of {len(images)} boards found; RMS median {np.median(rms_all):.3f} px, worst "
              f"{worst:.3f} px -> goal <= 1 px {'met' if worst <= 1.0 else 'NOT met'}")


# ---- 3. coverage -------------------------------------------------------------------------------------------
def bench_coverage(camera: Camera, image_size: tuple[int, int], what: str) -> None:
    view = EquirectangularView(size=(4096, 2048))
    tables = remap_tables(camera, view, image_size)
    W, H = view.size
    truth = np.zeros((H, W), bool)
    for r0 in range(0, H, 128):
        rays = view.rays(r0, r0 + 128).reshape(-1, 3)
        px, vis = camera.rays_to_pixels(rays)
        vis &= np.all((px >= -0.5) & (px <= np.array(image_size) - 0.5), axis=1)
        truth[r0:r0 + 128] = vis.reshape(-1, W)
    diff_rows = np.abs(tables.mask.sum(axis=0).astype(int) - truth.sum(axis=0).astype(int))
    cap = camera.fov_deg() / 2
    lon = -math.pi + (np.arange(W) + 0.5) * 2 * math.pi / W
    lat = math.pi / 2 - (np.arange(H) + 0.5) * math.pi / H
    cos_axis = np.cos(lat)[:, None] * np.cos(lon)[None, :]
    analytic = cos_axis >= math.cos(math.radians(cap))
    diff_cap = np.abs(tables.mask.sum(axis=0).astype(int) - analytic.sum(axis=0).astype(int))
    print(f"coverage ({what}): 4096 x 2048 panorama, {100 * tables.mask.mean():.2f} % seen; per column, masked rows "
          f"vs the camera's own projection inside the image: max {diff_rows.max()} rows off, "
          f"{np.count_nonzero(tables.mask != truth)} pixels differ; vs the cap theta <= {cap:.2f} deg: max "
          f"{diff_cap.max()} rows off{' (the image clips the view field)' if diff_cap.max() > 1 else ''}")


# ---- 4. speed ----------------------------------------------------------------------------------------------
def median_time(fn, runs: int = 5) -> tuple[float, float]:
    """Medians of (wall seconds, CPU seconds of this process) over ``runs`` calls: on a loaded machine the wall
    time measures the other processes too, the CPU time (all threads) does not."""
    wall, cpu = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def bench_speed() -> None:
    b, r_max = 0.25, 470.0
    camera = Camera(make_model("fisheye_asin"), [b * r_max / math.sin(b * math.radians(95.0)), b],
                    ViewField((641.3, 478.2), (r_max, 467.0), 12.0))
    image = np.random.default_rng(0).integers(0, 256, (960, 1280, 3), dtype=np.uint8)
    view = EquirectangularView(size=(4096, 2048))
    tables = remap_tables(camera, view, (1280, 960))
    baseline = median_time(lambda: cv2.remap(image, tables.map_x, tables.map_y, cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REPLICATE))
    uncached = median_time(lambda: remap_image(image, remap_tables(camera, view, (1280, 960))), runs=3)
    cache = TablesCache()
    cache.get(camera, view, (1280, 960))
    cached = median_time(lambda: remap_image(image, cache.get(camera, view, (1280, 960))))
    lanczos = median_time(lambda: remap_image(image, cache.get(camera, view, (1280, 960)), method="lanczos"))
    folder = Path(tempfile.mkdtemp(prefix="omnisfm-maps-"))
    TablesCache(folder=folder).get(camera, view, (1280, 960))
    from_disk = median_time(lambda: remap_image(image, TablesCache(folder=folder).get(camera, view, (1280, 960))),
                            runs=3)
    print(f"speed: 4096 x 2048 panorama from a 1280 x 960 image (bilinear), medians; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; cv2.remap alone {baseline[0]:.3f} s wall, "
          f"{baseline[1]:.3f} s CPU")
    for name, t, goal in (("maps from the memory cache", cached, 0.3), ("maps made anew", uncached, 2.0),
                          ("maps from the disk cache", from_disk, None), ("memory cache, Lanczos", lanczos, None)):
        verdict = (f" (goal <= {goal} s: {'met' if t[0] <= goal else 'NOT met'} by the wall time, "
                   f"{'met' if t[1] <= goal else 'NOT met'} by the CPU time)") if goal else ""
        print(f"  {name:28s} {t[0]:6.3f} s wall = {t[0] / baseline[0]:5.2f} x cv2.remap, {t[1]:6.3f} s CPU = "
              f"{t[1] / baseline[1]:5.2f} x{verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibration", type=Path, help="RESULT.json of omnisfm reconstruct on ocamcalib_fisheye2")
    parser.add_argument("--skip-room", action="store_true")
    parser.add_argument("--skip-real", action="store_true")
    args = parser.parse_args()
    if not args.skip_room:
        bench_room()
    if not args.skip_real:
        camera, how = reconstructed_calibration(args.calibration)
        bench_real(camera, how)
        bench_coverage(camera, (748, 480), "the fisheye2 calibration, its view field clipped by the 748 x 480 image")
    b, r_max = 0.25, 470.0
    inside = Camera(make_model("fisheye_asin"), [b * r_max / math.sin(b * math.radians(95.0)), b],
                    ViewField((641.3, 478.2), (r_max, 467.0), 12.0))
    bench_coverage(inside, (1280, 960), "a 190 deg lens whose view field lies inside a 1280 x 960 image")
    bench_speed()


if __name__ == "__main__":
    main()

"""Build the sample projects: the textured synthetic room rendered through a 190-degree fish-eye and a
210-degree para-catadioptric camera, two views each, with ground-truth correspondences as tracks, and a walk
of six fish-eye views around a closed loop with multi-view tracks (noise sigma = 0.5 px).

Run from the repository root:  .venv/bin/python sample_projects/make_samples.py [--only NAME]

Per project: cube maps (VTK, :mod:`render_cubemap`) at both camera centres -> ``core.synthetic.resample_cubemap``
through the registry camera (with depth) -> JPEG images; SIFT keypoints of image 1 give textured spots whose 3D
points (from the depth map) are kept when image 2's depth map sees the same point (no occlusion); their exact
projections into both cameras are the ground-truth tracks. Writes project.json + arrays.npz (core.io.project),
ground_truth.json (camera, poses, 3D points of the tracks) and MATCHES.json (the true matches, cli-contract).

The walk (more than two poses, :func:`walk_tracks`): SIFT spots of every image, kept where every other image
that sees the 3D point agrees with the depth map (no occlusion); a track is the point's projections into all
the images that see it, plus Gaussian noise of ``track_noise_px``; PAIRS.json holds the consecutive and the
closing pairs (``omnisfm reconstruct --pairs``).

The camera rig (:func:`build_rig_sample`, ``stereo_rig_room``): the side-by-side stereo of two 200-degree lenses
of :mod:`core.synthetic.rig_render`, ten frames of a walk through the room, its truth in ground_truth.json.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.geometry.transforms import Rigid3, relative_pose  # noqa: E402
from core.io.atomic import atomic_write_json  # noqa: E402
from core.scene.project import ImageInfo, Project  # noqa: E402
from core.io.project import save_project  # noqa: E402
from core.scene.tracks import Tracks  # noqa: E402
from core.synthetic import (RoomGeometry, resample_cubemap, rotation_about, write_matches_json,  # noqa: E402
                            write_pairs_json)
from core.viewfield.precalibration import ViewField  # noqa: E402
from render_cubemap import CubemapRenderer, room_quads  # noqa: E402

IMAGE_SIZE = (1024, 1024)
FACE_SIZE = 1024
SUPERSAMPLE = 2
JPEG_QUALITY = 92


@dataclass(frozen=True)
class SampleSpec:
    name: str
    camera_type: str
    model: str
    params: tuple[float, ...]
    view_field: ViewField
    fov_deg: float
    poses: tuple[Rigid3, ...]
    seed: int
    track_noise_px: float = 0.0
    n_tracks: int = 600
    jpeg_quality: int = JPEG_QUALITY


def _yaw_pitch(yaw_deg: float, pitch_deg: float, base: np.ndarray = np.eye(3)) -> np.ndarray:
    """world_from_cam rotation: ``base`` turned by pitch about X then yaw about the vertical (Y)."""
    return rotation_about([0, 1.0, 0], np.radians(yaw_deg)) @ rotation_about([1.0, 0, 0], np.radians(pitch_deg)) @ base


def _fisheye190() -> tuple[tuple[float, float], ViewField]:
    """fisheye_asin (eq. 15 second), b = 0.25, theta(480 px) = 95 deg: params (a, b) and the view field."""
    b, r_max, theta_max = 0.25, 480.0, np.radians(95.0)
    a = b * r_max / np.sin(b * theta_max)
    return (float(a), b), ViewField((513.2, 509.6), (480.0, 477.0), 20.0)


def fisheye_spec() -> SampleSpec:
    """fisheye_asin (eq. 15 second), b = 0.25, theta(480 px) = 95 deg: a 190-degree lens, axis horizontal."""
    params, vf = _fisheye190()
    p1 = Rigid3.from_axes_and_center(_yaw_pitch(-10.0, -5.0), [-0.5, 0.1, -0.6])
    p2 = Rigid3.from_axes_and_center(_yaw_pitch(15.0, 3.0), [0.35, 0.2, -0.1])
    return SampleSpec("fisheye190_room", "fisheye", "fisheye_asin", params, vf, 190.0, (p1, p2), 190)


#: views of the walk, and the radius (m) of its loop around the room's middle
WALK_VIEWS = 6
WALK_RADIUS = 0.8


def walk_spec() -> SampleSpec:
    """The 190-degree lens of fisheye190_room carried around a closed loop (radius 0.8 m, 6 views 60 degrees
    apart, the axis along the walking direction, small changes of height and pitch): Mičušík–Pajdla §4.1.3."""
    params, vf = _fisheye190()
    poses = []
    for k in range(WALK_VIEWS):
        phi = 2 * np.pi * k / WALK_VIEWS
        centre = [WALK_RADIUS * np.cos(phi), 0.1 + 0.08 * np.sin(2 * phi), 0.2 + WALK_RADIUS * np.sin(phi)]
        # the tangent of the loop (X, Z) = (-sin, cos) is the axis direction: yaw about Y from +Z
        yaw = np.degrees(np.arctan2(-np.sin(phi), np.cos(phi)))
        poses.append(Rigid3.from_axes_and_center(_yaw_pitch(yaw, 4.0 * np.cos(3 * phi)), centre))
    return SampleSpec("fisheye_room_walk", "fisheye", "fisheye_asin", params, vf, 190.0, tuple(poses), 1906,
                      track_noise_px=0.5, n_tracks=900, jpeg_quality=85)


def paracatadioptric_spec() -> SampleSpec:
    """paracatadioptric (§4.1.1), theta(450 px) = 105 deg: 210 degrees, the mirror axis pointing up."""
    r_max, theta_max = 450.0, np.radians(105.0)
    a = r_max / np.tan(theta_max / 2)
    vf = ViewField((510.8, 514.1), (450.0, 448.0), -35.0)
    up = np.stack([[0, 0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]], axis=1)  # x -> +Z, y -> -X, z -> -Y (up)
    p1 = Rigid3.from_axes_and_center(rotation_about([0, 1.0, 0], np.radians(5.0)) @ up, [-0.4, 0.3, -0.5])
    p2 = Rigid3.from_axes_and_center(
        rotation_about([0, 1.0, 0], np.radians(-20.0)) @ rotation_about([1.0, 0, 0.3], 0.06) @ up, [0.45, 0.25, 0.2])
    return SampleSpec("paracatadioptric_room", "paracatadioptric", "paracatadioptric", (float(a),), vf, 210.0,
                      (p1, p2), 210)


def correspondences(camera: Camera, poses, images, points_world, masks, n_max: int, rng: np.random.Generator):
    """Ground-truth tracks: SIFT spots of image 1 whose 3D point image 2 also sees (depth agrees within 1 %).

    Returns (points3d (K, 3), pixels1 (K, 2), pixels2 (K, 2)) with exact projections of the 3D points.
    """
    gray = cv2.cvtColor(images[0], cv2.COLOR_RGB2GRAY)
    keypoints = cv2.SIFT_create(nfeatures=6 * n_max).detect(gray, (masks[0] * 255).astype(np.uint8))
    px = np.array([k.pt for k in keypoints], float).reshape(-1, 2)
    ij = np.rint(px).astype(int)
    X = points_world[0][ij[:, 1], ij[:, 0]]
    keep = masks[0][ij[:, 1], ij[:, 0]]
    X = X[keep]
    p1, v1 = camera.rays_to_pixels(poses[0].apply(X))
    p2, v2 = camera.rays_to_pixels(poses[1].apply(X))
    vf = camera.view_field
    ok = v1 & v2 & vf.contains(p1, margin=3.0) & vf.contains(p2, margin=3.0)
    q = np.rint(p2).astype(int).clip(0, np.array(IMAGE_SIZE) - 1)
    seen2 = points_world[1][q[:, 1], q[:, 0]]
    dist2 = np.linalg.norm(X - poses[1].center, axis=1)
    ok &= masks[1][q[:, 1], q[:, 0]] & (np.linalg.norm(seen2 - X, axis=1) < 0.01 * dist2 + 0.005)
    idx = np.flatnonzero(ok)
    # one track per 3D point, and no two tracks closer than 4 px in image 1
    _, first = np.unique(np.rint(p1[idx] / 4.0).astype(int), axis=0, return_index=True)
    idx = idx[np.sort(first)]
    if len(idx) > n_max:
        idx = np.sort(rng.choice(idx, size=n_max, replace=False))
    return X[idx], p1[idx], p2[idx]


def walk_tracks(camera: Camera, poses, images, points_world, masks, n_max: int, rng: np.random.Generator):
    """Multi-view ground-truth tracks: SIFT spots of every image; a 3D point is observed by each image whose
    depth map sees it (within 1 %), and kept when at least two images do.

    Returns (points3d (K, 3), pixels (V, K, 2) exact projections, visible (V, K) bool).
    """
    vf, size = camera.view_field, np.array(IMAGE_SIZE)
    sift = cv2.SIFT_create(nfeatures=3 * n_max // len(images))
    found = []
    for k, image in enumerate(images):
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        px = np.array([kp.pt for kp in sift.detect(gray, (masks[k] * 255).astype(np.uint8))], float).reshape(-1, 2)
        _, first = np.unique(np.rint(px / 4.0).astype(int), axis=0, return_index=True)  # >= 4 px apart
        ij = np.rint(px[np.sort(first)]).astype(int)
        found.append(points_world[k][ij[:, 1], ij[:, 0]][masks[k][ij[:, 1], ij[:, 0]]])
    X = np.concatenate(found)
    _, first = np.unique(np.rint(X / 0.02).astype(int), axis=0, return_index=True)  # one track per 2 cm cell
    X = X[np.sort(first)]
    pixels = np.zeros((len(poses), len(X), 2))
    visible = np.zeros((len(poses), len(X)), bool)
    for v, pose in enumerate(poses):
        p, ok = camera.rays_to_pixels(pose.apply(X))
        p = np.where(ok[:, None], p, 0.0)
        ok &= vf.contains(p, margin=3.0)
        q = np.rint(p).astype(int).clip(0, size - 1)
        dist = np.linalg.norm(X - pose.center, axis=1)
        ok &= masks[v][q[:, 1], q[:, 0]] & (np.linalg.norm(points_world[v][q[:, 1], q[:, 0]] - X, axis=1)
                                            < 0.01 * dist + 0.005)
        pixels[v], visible[v] = p, ok
    idx = np.flatnonzero(visible.sum(axis=0) >= 2)
    if len(idx) > n_max:
        idx = np.sort(rng.choice(idx, size=n_max, replace=False))
    return X[idx], pixels[:, idx], visible[:, idx]


def build(spec: SampleSpec, out_root: Path) -> dict:
    t0 = time.time()
    rng = np.random.default_rng(spec.seed)
    room = RoomGeometry()
    camera = Camera(make_model(spec.model), np.array(spec.params), spec.view_field)
    renderer = CubemapRenderer(room_quads(room, seed=0), FACE_SIZE)
    images, points, masks = [], [], []
    try:
        for pose in spec.poses:
            faces, depth = renderer.render(pose.center)
            out = resample_cubemap(faces, camera, IMAGE_SIZE, cube_from_cam=pose.R.T, depth=depth,
                                   supersample=SUPERSAMPLE)
            images.append(out.image)
            points.append(np.where(out.mask[..., None], out.points + pose.center, 0.0))
            masks.append(out.mask)
    finally:
        renderer.close()
    if len(spec.poses) == 2:
        X, p1, p2 = correspondences(camera, spec.poses, images, points, masks, spec.n_tracks, rng)
        pixels, visible = np.stack([p1, p2]), np.ones((2, len(X)), bool)
    else:
        X, pixels, visible = walk_tracks(camera, spec.poses, images, points, masks, spec.n_tracks, rng)
    if spec.track_noise_px > 0:
        pixels = pixels + rng.normal(0.0, spec.track_noise_px, pixels.shape)

    folder = out_root / spec.name
    if folder.exists():
        shutil.rmtree(folder)
    (folder / "images").mkdir(parents=True)
    infos = []
    for k, img in enumerate(images):
        rel = f"images/view_{k}.jpg"
        cv2.imwrite(str(folder / rel), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
        infos.append(ImageInfo(rel, IMAGE_SIZE, spec.view_field))
    ids = np.arange(len(X), dtype=float)
    obs = np.concatenate([np.stack([ids[visible[v]], np.full(visible[v].sum(), float(v)),
                                    pixels[v, visible[v], 0], pixels[v, visible[v], 1]], axis=1)
                          for v in range(len(spec.poses))])
    project = Project(name=spec.name, images=tuple(infos), fov_deg=spec.fov_deg, camera_type=spec.camera_type,
                      points=Tracks(obs), folder=folder)
    save_project(project, folder)

    cam2_from_cam1 = relative_pose(spec.poses[0], spec.poses[1])
    R12, t12 = cam2_from_cam1.R, cam2_from_cam1.t
    baseline = float(np.linalg.norm(t12))
    truth = {
        "description": "ground truth of the synthetic sample (world: X right, Y down, Z forward, metres)",
        "camera": camera.to_dict(),
        "fov_deg": camera.fov_deg(),
        "poses": [{"image": info.path, "R": p.R.tolist(), "t": p.t.tolist(), "centre": p.center.tolist()}
                  for info, p in zip(infos, spec.poses)],
        "relative": {"R": R12.tolist(), "t": (t12 / baseline).tolist(), "baseline_m": baseline},
        "track_ids": ids.astype(int).tolist(),
        "points3d": X.tolist(),
        "room": asdict(room),
        "render": {"face_size": FACE_SIZE, "supersample": SUPERSAMPLE, "jpeg_quality": spec.jpeg_quality,
                   "command": "python sample_projects/make_samples.py"},
    }
    both = visible[0] & visible[1]
    pair01 = np.concatenate([pixels[0, both], pixels[1, both]], axis=1)
    if len(spec.poses) > 2:
        n = len(spec.poses)
        loop = [(k, (k + 1) % n) for k in range(n)]
        centres = np.array([p.center for p in spec.poses])
        truth["track_noise_px"] = spec.track_noise_px
        truth["loop"] = [list(ij) for ij in loop]
        truth["path_length_m"] = float(sum(np.linalg.norm(centres[j] - centres[i]) for i, j in loop))
        pairs = []
        for i, j in loop:
            seen = visible[i] & visible[j]
            pairs.append((i, j, np.concatenate([pixels[i, seen], pixels[j, seen]], axis=1)))
        write_pairs_json(folder / "PAIRS.json", n, pairs, IMAGE_SIZE, spec.view_field, spec.fov_deg)
    atomic_write_json(folder / "ground_truth.json", truth)
    write_matches_json(folder / "MATCHES.json", pair01, IMAGE_SIZE, spec.view_field, spec.fov_deg)
    size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    return {"name": spec.name, "tracks": len(X), "observations": len(obs), "bytes": size,
            "seconds": time.time() - t0, "fov_deg": camera.fov_deg()}


SPECS = {"fisheye190_room": fisheye_spec, "paracatadioptric_room": paracatadioptric_spec,
         "fisheye_room_walk": walk_spec}


#: the rendered camera rig sample: the side-by-side stereo of two 200-degree lenses 12 cm apart
RIG_SAMPLE = "stereo_rig_room"
RIG_FRAMES = 10
RIG_LENS_WIDTH = 480


def build_rig_sample(out_dir: Path, name: str = RIG_SAMPLE) -> dict:
    """The side-by-side stereo rig of ``core.synthetic.rig_render`` (two 200-degree Kannala-Brandt lenses 12 cm
    apart, :data:`RIG_LENS_WIDTH` px per lens) walking through the room for :data:`RIG_FRAMES` frames, ray-cast by
    the project's renderer: ``images/frame_NN.jpg``, project.json with the rig's layout and frames (view fields
    left for the calibration to detect: File > Calibrate the camera rig, or ``omnisfm reconstruct DIR --rig
    side-by-side --baseline-m 0.12``), ground_truth.json (each lens's camera, region and sensor_from_rig, each
    frame's rig_from_world)."""
    from core.io.project import new_project
    from core.pipeline.rig.rig_project import rig_of_layout
    from core.synthetic.rig_render import rendered_rig

    t0 = time.perf_counter()
    folder = out_dir / name
    if folder.exists():
        shutil.rmtree(folder)
    (folder / "images").mkdir(parents=True)
    rendered = rendered_rig("stereo", RIG_FRAMES, RIG_LENS_WIDTH)
    paths = []
    for k, frame in enumerate(rendered.frames):
        path = f"images/frame_{k:02d}.jpg"
        cv2.imwrite(str(folder / path), frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        paths.append(path)
    project = rig_of_layout(new_project(folder, paths, name), "side-by-side")
    save_project(project, folder)
    truth = {"layout": "side-by-side", "baseline_m": 0.12,
             "sensors": [{"name": s.name, "region": list(s.region), "camera": s.camera.to_dict(),
                          "sensor_from_rig": {"R": s.sensor_from_rig.R.tolist(), "t": s.sensor_from_rig.t.tolist()}}
                         for s in rendered.rig.sensors],
             "rigs_from_world": [{"R": p.R.tolist(), "t": p.t.tolist()} for p in rendered.rigs_from_world],
             "note": "X_sensor = R X_rig + t; X_rig = R X_world + t (metres); cameras in each region's own pixels"}
    atomic_write_json(folder / "ground_truth.json", truth)
    size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    return {"name": name, "frames": len(paths), "bytes": size, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(SPECS) + [RIG_SAMPLE])
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args(argv)
    if args.only in (None, RIG_SAMPLE):
        info = build_rig_sample(args.out)
        print(f"{info['name']}: {info['frames']} frames, {info['bytes'] / 1e6:.2f} MB, {info['seconds']:.1f} s")
    for name, make_spec in SPECS.items():
        if args.only and name != args.only:
            continue
        info = build(make_spec(), args.out)
        print(f"{info['name']}: {info['tracks']} tracks ({info['observations']} observations), "
              f"fov {info['fov_deg']:.1f} deg, "
              f"{info['bytes'] / 1e6:.2f} MB, {info['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Time from a 60 s 1080p video to a project of keyframes (issue 20: goal <= 60 s).

The video (rendered once, then cached in ~/.cache/omnisfm/, outside the repository): a 190-degree fish-eye
(equidistant, the view-field circle of radius 530 px inside the 1920 x 1080 frame) carried at walking pace
around the textured room (:mod:`core.synthetic.video`), 30 frames/s; every 10 s it stops and looks around
for 3 s (a rotation on the spot, +-60 degrees of yaw), and about every 40th frame is shaken (blurred, sigma
3 px). To render in minutes on a shared machine, frames are rendered at ``--render-scale`` (default 0.5:
960 x 540) and enlarged to 1920 x 1080 (bicubic): the decoder and the keyframe choice see 1080p frames. The bench times ``create_video_project``'s core steps -- decoding, choosing the keyframes
(:func:`core.pipeline.keyframes.video_keyframes_to_folder`), writing them and saving the project -- and, as
the baseline of the same run, decoding the video alone; it prints both, their ratio, and what was chosen:
keyframes inside the look-around stretches (should be none) and blurred frames taken (should be none).

Run:  .venv/bin/python bench/video_keyframes.py [--seconds 60] [--fps 30] [--rerender]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.io.project import new_project, save_project  # noqa: E402
from core.io.video import VideoReader, write_video  # noqa: E402
from core.pipeline.keyframes import KeyframeOptions, video_keyframes_to_folder  # noqa: E402
from core.synthetic.sequences import rotation_about  # noqa: E402
from core.synthetic.video import render_room_frames  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

SIZE = (1920, 1080)
CACHE = Path.home() / ".cache" / "omnisfm"
GOAL_S = 60.0
#: a stop to look around every this many seconds, lasting LOOK_S seconds
STOP_EVERY_S, LOOK_S = 10.0, 3.0
SPEED_M_S = 0.5
BLUR_EVERY = 40


def bench_camera(scale: float = 1.0) -> Camera:
    """The 190-degree equidistant fish-eye of the 1080p frames, or of frames ``scale`` times that size."""
    model = make_model("fisheye_linear")
    vf = ViewField.circle((961.3 + 0.5) * scale - 0.5, (538.2 + 0.5) * scale - 0.5, 530.0 * scale)
    return Camera(model, model.initial_params(vf.r_max, math.radians(95.0)), vf)


def bench_poses(seconds: float, fps: float):
    """(poses, frame indices of the look-around stretches, blurred frames {index: sigma})."""
    n = int(round(seconds * fps))
    poses, looking, blur = [], [], {}
    s = 0.0                                    # distance walked (m) along an ellipse around the room's middle
    a, b = 1.6, 1.2
    for k in range(n):
        t = k / fps
        in_look = (t % STOP_EVERY_S) >= STOP_EVERY_S - LOOK_S and t > LOOK_S
        if not in_look:
            s += SPEED_M_S / fps
        phi = s / (0.5 * (a + b))
        centre = np.array([a * math.cos(phi), 0.3 + 0.05 * math.sin(3 * phi), b * math.sin(phi)])
        tangent = np.array([-a * math.sin(phi), 0.0, b * math.cos(phi)])
        heading = math.atan2(tangent[0], tangent[2])
        yaw = 0.0
        if in_look:
            u = ((t % STOP_EVERY_S) - (STOP_EVERY_S - LOOK_S)) / LOOK_S          # 0..1 through the stretch
            yaw = math.radians(60.0) * math.sin(2 * math.pi * u)
            looking.append(k)
        R = rotation_about([0, 1.0, 0], heading + yaw) @ rotation_about([1.0, 0, 0], math.radians(-8.0))
        poses.append((centre, R))
        if k % BLUR_EVERY == BLUR_EVERY // 2:
            blur[k] = 3.0
    return poses, looking, blur


def cached_video(seconds: float, fps: float, rerender: bool, scale: float) -> Path:
    path = CACHE / f"video_keyframes_{SIZE[0]}x{SIZE[1]}_{seconds:g}s_{fps:g}fps_render{scale:g}_v1.mp4"
    if path.is_file() and not rerender:
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    poses, _, blur = bench_poses(seconds, fps)
    t0 = time.perf_counter()

    def frames():
        small = (round(SIZE[0] * scale), round(SIZE[1] * scale))
        blur_small = {k: s * scale for k, s in blur.items()}
        for k, frame in enumerate(render_room_frames(bench_camera(scale), small, poses, blur_small)):
            if k % 100 == 0:
                print(f"  rendering frame {k} of {len(poses)} ({time.perf_counter() - t0:.0f} s)", flush=True)
            yield frame if small == SIZE else cv2.resize(frame, SIZE, interpolation=cv2.INTER_CUBIC)

    write_video(path, frames(), fps=fps)
    print(f"rendered {len(poses)} frames in {time.perf_counter() - t0:.0f} s -> {path}")
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--rerender", action="store_true")
    parser.add_argument("--render-scale", type=float, default=0.5)
    args = parser.parse_args(argv)
    video = cached_video(args.seconds, args.fps, args.rerender, args.render_scale)
    _, looking, blur = bench_poses(args.seconds, args.fps)

    t0 = time.perf_counter()
    with VideoReader(video) as reader:
        decoded = sum(1 for _ in reader.frames())
    decode_s = time.perf_counter() - t0

    with tempfile.TemporaryDirectory(prefix="omnisfm-bench-video-") as tmp:
        folder = Path(tmp) / "project"
        t0 = time.perf_counter()
        paths, selection = video_keyframes_to_folder(video, folder, KeyframeOptions())
        project = save_project(new_project(folder, paths))
        total_s = time.perf_counter() - t0
    looks = set(looking)
    # a stretch's first frames still share the walk's last centre: count keyframes well inside the stretches
    inside = [k for k in selection.indices if k in looks and k - 1 in looks]
    print(f"video: {decoded} frames {SIZE[0]}x{SIZE[1]}, {args.seconds:g} s at {args.fps:g} fps ({video})")
    print(f"keyframes: {len(project.images)}; parallax to the previous keyframe: median "
          f"{np.median(selection.parallax_deg[1:]):.2f} deg, min {np.min(selection.parallax_deg[1:]):.2f} deg")
    print(f"blurred frames: {len(blur)} rendered, {len(set(selection.blurred) & set(blur))} refused, "
          f"{len(set(selection.indices) & set(blur))} taken; {len(set(selection.blurred) - set(blur))} sharp "
          f"frames refused")
    print(f"keyframes inside the look-around stretches (rotation only): {len(inside)} {inside[:10]}")
    print(f"decoding alone (baseline): {decode_s:.1f} s; video -> project of keyframes: {total_s:.1f} s "
          f"(ratio {total_s / decode_s:.2f}; goal <= {GOAL_S:g} s: {'met' if total_s <= GOAL_S else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

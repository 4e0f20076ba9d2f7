"""Benchmark: ``omnisfm reconstruct`` of a folder of the 15 real ocamcalib_fisheye2 images, with and without the
densification (core/pipeline/multi_view/densify.py), and reconstructed again from the project it saved.

Each run works on a fresh copy of the images in a temporary folder (a new project in natural name order, as
``omnisfm reconstruct FOLDER`` makes it), with the command's options for images (pixel noise 1 px). Judged against references independent of the run:
- θ(r) of the calibration against OCamCalib's ``calib_results.txt`` along a row through the view-field centre,
  up to 0.85 and 0.95 r_max (OCamCalib's board corners reach 0.89 r_max);
- the relative rotation of every pair of posed views against the checkerboard's (bench/board_reference.py).

    .venv/bin/python bench/reconstruct_folder.py
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.board_reference import rotation_error_deg  # noqa: E402
from core.geometry.transforms import relative_pose  # noqa: E402
from core.io.ocamcalib import read_ocamcalib  # noqa: E402
from core.io.project import images_in_folder, load_project, new_project, save_project  # noqa: E402
from core.pipeline.multi_view.sequence import SequenceOptions  # noqa: E402
from core.pipeline.multi_view.sequence_project import reconstruct_project  # noqa: E402
from core.pipeline.two_view.autocalibrate import TwoViewOptions  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "omni" / "ocamcalib_fisheye2"
#: as ``omnisfm reconstruct`` runs on images (app.cli_io.estimation_sigma: 1 px without --sigma-px)
COMMAND = SequenceOptions(two_view=TwoViewOptions(sigma_px=1.0))


def theta_errors(camera, ocam, fraction: float) -> np.ndarray:
    """|θ - θ_OCamCalib| (deg) at 40 pixels along the row through the view-field centre, to fraction r_max."""
    cx, cy = camera.view_field.center
    px = np.column_stack([cx + np.linspace(10, fraction * camera.view_field.r_max, 40), np.full(40, cy)])
    ours = np.arccos(np.clip(camera.pixels_to_rays(px)[:, 2], -1, 1))
    theirs = np.arccos(np.clip(ocam.pixels_to_rays(px)[:, 2], -1, 1))
    return np.degrees(np.abs(ours - theirs))


def board_errors(project) -> np.ndarray:
    """Rotation error (deg) of every pair of images with a board reference."""
    number = [int(Path(im.path).stem.split("_")[-1]) for im in project.images]
    poses = project.reconstruction.cams_from_world
    out = []
    for a in range(len(number)):
        for b in range(a + 1, len(number)):
            R = relative_pose(poses[a], poses[b]).R
            i, j = number[a], number[b]
            err = rotation_error_deg(R if i < j else R.T, min(i, j), max(i, j))
            if np.isfinite(err):
                out.append(err)
    return np.array(out)


def row(label: str, result, project, ocam, seconds: float) -> str:
    t85, t95 = theta_errors(result.camera, ocam, 0.85), theta_errors(result.camera, ocam, 0.95)
    board = board_errors(project)
    return (f"| {label} | {result.camera.model.name} | {len(result.points3d)} | {result.rms_reprojection_px:.2f} | "
            f"{np.median(t85):.2f} / {t85.max():.2f} | {np.median(t95):.2f} / {t95.max():.2f} | "
            f"{np.median(board):.2f} / {board.max():.2f} ({len(board)}) | {seconds:.1f} |")


def main() -> int:
    ocam = read_ocamcalib(DATA / "calib_results.txt")
    print("| run | model | points | RMS px | θ err to 0.85 r_max, median / max (deg) | to 0.95 r_max | "
          "rotation vs board, median / max (pairs) | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for label, densify in (("without densification", False), ("densified (default)", True)):
            folder = Path(tmp) / label.split()[0]
            folder.mkdir()
            for path in sorted(DATA.glob("Fisheye2_*.jpg")):
                shutil.copy(path, folder / path.name)
            project = new_project(folder, images_in_folder(folder))
            t0 = time.perf_counter()
            result, updated = reconstruct_project(project, replace(COMMAND, densify=densify))
            print(row(label, result, updated, ocam, time.perf_counter() - t0), flush=True)
            if densify:
                save_project(updated, folder)
                again = load_project(folder)
                t0 = time.perf_counter()
                result, updated = reconstruct_project(again, COMMAND)
                print(row("again, from the saved project", result, updated, ocam, time.perf_counter() - t0),
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

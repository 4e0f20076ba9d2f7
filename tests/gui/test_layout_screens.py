"""The main window's layout on a small (1366x768) and a full-HD (1920x1080) screen: each in its own Xvfb of
that size (tests/gui/layout_shot.py, after a full walkthrough run); the screenshots go to
screenshot_folder() (docs/screenshots with OMNISFM_UPDATE_SCREENSHOTS=1)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from pyvista import Color

from tests.conftest import screenshot_folder
from widgets.scene_view import CAMERA_COLOR

pytestmark = [pytest.mark.vtk, pytest.mark.slow]
SCRIPT = Path(__file__).with_name("layout_shot.py")
SHOTS = screenshot_folder()


def shoot(width: int, height: int) -> dict:
    xvfb = shutil.which("xvfb-run")
    assert xvfb is not None, "xvfb-run is needed for the layout screenshots (.ci/run installs it)"
    tag = f"{width}x{height}"
    run = subprocess.run([xvfb, "-a", "-s", f"-screen 0 {width}x{height}x24", sys.executable, str(SCRIPT),
                          str(SHOTS), tag], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


#: the 3D pane's screenshot shows the scene: at least this fraction of its pixels differ from the pane's background
#: (with nothing reconstructed, the world axes alone cover about 1 %), and the cameras' frusta are drawn in their
#: colour on at least this many pixels (none without a reconstruction)
MIN_DRAWN_FRACTION = 0.025
MIN_CAMERA_PIXELS = 200


def _not_blank(path: Path) -> None:
    img = cv2.imread(str(path))
    assert img is not None and img.std() > 20  # a real picture, not one colour


def _scene_drawn(path: Path, background_rgb) -> None:
    """The 3D pane's screenshot is not its background alone: points and grid cover part of it, cameras are drawn."""
    img = cv2.imread(str(path))
    assert img is not None
    rgb = img[..., ::-1].astype(int)
    drawn = np.abs(rgb - np.asarray(background_rgb)).max(axis=2) > 24
    assert drawn.mean() >= MIN_DRAWN_FRACTION, (path.name, drawn.mean())
    camera = np.abs(rgb - Color(CAMERA_COLOR).int_rgb).max(axis=2) < 40
    assert camera.sum() >= MIN_CAMERA_PIXELS, (path.name, camera.sum())


def test_small_screen_gives_the_3d_pane_its_own_tab():
    info = shoot(1366, 768)
    sw, sh = info["screen"]
    assert info["compact"] and info["window"][0] <= sw and info["window"][1] <= sh   # nothing off screen
    assert info["statuses"][:8] == ["done"] * 8
    # the pair view keeps most of the width; the 3D tab gets the same room, far more than a squeezed column
    assert info["pair"][0] >= 0.55 * info["window"][0]
    assert info["scene_3d_tab"]["visible"] and info["scene_3d_tab"]["width"] >= 0.55 * info["window"][0]
    assert info["scene_3d_tab"]["height"] >= 0.6 * info["window"][1]
    assert info["dock"] >= 300 and info["steps_fit"]          # every step visible without scrolling
    assert info["curved_lines"] and min(info["curved_lines"]) > 2   # calibrated: lines drawn curved
    assert info["start_page"] == {"new": True, "recent": 1}
    for name in ("main_window_1366x768.png", "main_window_1366x768_3d.png", "start_page_1366x768.png"):
        _not_blank(SHOTS / name)
    _scene_drawn(SHOTS / "scene_view_1366x768.png", info["scene_background"])


def test_full_hd_screen_shows_images_3d_and_walkthrough_side_by_side():
    info = shoot(1920, 1080)
    sw, sh = info["screen"]
    assert not info["compact"] and info["window"][0] <= sw and info["window"][1] <= sh
    assert info["scene"]["visible"] and info["scene"]["width"] >= 0.25 * info["window"][0]
    assert info["pair"][0] >= 0.3 * info["window"][0] and info["dock"] >= 340 and info["steps_fit"]
    assert info["start_page"] == {"new": True, "recent": 1}
    for name in ("main_window_1920x1080.png", "start_page_1920x1080.png"):
        _not_blank(SHOTS / name)
    _scene_drawn(SHOTS / "scene_view_1920x1080.png", info["scene_background"])

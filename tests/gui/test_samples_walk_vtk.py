"""The multi-view walkthrough screenshot (docs/screenshots/walkthrough_multi_view.png with
OMNISFM_UPDATE_SCREENSHOTS=1): the walk sample opened from the menu and run through, in a real window with
the 3D pane (tests/gui/walk_shot.py under its own Xvfb), the posed cameras of the loop in view."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import screenshot_folder
from tests.gui.test_scene_view_framing import MIN_CAMERA_GAP_PX

pytestmark = [pytest.mark.gui, pytest.mark.vtk, pytest.mark.slow]
SCRIPT = Path(__file__).with_name("walk_shot.py")
N_VIEWS = 6


def test_multi_view_screenshot_shows_the_posed_cameras_of_the_loop():
    xvfb = shutil.which("xvfb-run")
    assert xvfb is not None, "xvfb-run is needed for the 3D pane (.ci/run installs it)"
    shots = screenshot_folder()
    run = subprocess.run([xvfb, "-a", "-s", "-screen 0 1920x1080x24", sys.executable, str(SCRIPT), str(shots)],
                         capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-2000:]
    info = json.loads(run.stdout.strip().splitlines()[-1])
    # every row that applies ran (the rows of the table that do not apply to a fish-eye project with its own matches
    # are "unavailable" or "skipped": guided matching, the mirrors' noncentral step, the bundle passes after the
    # lens-model choice), none failed or was doubtful, the multi-view step last
    statuses = info["statuses"]
    assert not info["failed"] and set(statuses) <= {"done", "skipped", "unavailable"}, (statuses, info["failed"])
    assert statuses[-1] == "done" and statuses.count("done") >= 10, statuses
    assert not info["compact"] and info["scene"]["visible"] and info["scene"]["width"] >= 400
    assert "loop gap after the global bundle adjustment" in info["details"]
    # every view posed and drawn: 8 segments per camera frustum, all six centres inside the 3D pane, each camera
    # told apart from the others (the framing measure of tests/gui/test_scene_view_framing.py: a loop, not one dot)
    # and the loop around the middle of the pane (not off to a corner)
    assert info["posed"] == info["n_views"] == N_VIEWS and info["camera_segments"] == 8 * N_VIEWS
    assert all(info["centres_inside"])
    xy = np.array(info["centres_display"])
    w, h = info["pane_size"]
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(len(xy), 1)]
    assert gaps.min() >= MIN_CAMERA_GAP_PX, gaps
    assert np.all(np.abs(xy.mean(axis=0) - [w / 2, h / 2]) < [0.2 * w, 0.2 * h])
    img = cv2.imread(str(shots / "walkthrough_multi_view.png"))
    assert img is not None and img.shape[1] >= 1600 and img.std() > 20    # a real picture, not one colour

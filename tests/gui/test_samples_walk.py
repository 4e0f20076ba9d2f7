"""The multi-view sample project fisheye_room_walk: what it ships (six views around a closed loop, tracks
that are the noisy projections of its ground truth), where the app offers it (start page, File > Sample
projects, README), and the walkthrough run from the menu to the multi-view step, checked against the truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from app.document import Document
from app.main_window import SAMPLES_DIR, MainWindow, sample_projects
from core.cameras.registry import camera_from_dict
from core.io.project import load_project, save_project
from tests.gui.walk_sample import (WALK, WALK_DIR, ground_truth, loop_gaps, open_from_samples_menu, pose_errors,
                                   samples_copy)

pytestmark = pytest.mark.gui
REPO = Path(__file__).resolve().parents[2]
N_VIEWS = 6
SIGMA_PX = 0.5          # the noise make_samples.py put on the walk's tracks (ground_truth.json says so)


@pytest.fixture(autouse=True)
def no_error_boxes(monkeypatch):
    """A failing job would open a modal box offscreen and hang the test: fail instead."""
    def fail(_parent, title, message, *a, **k):
        raise AssertionError(f"{title}: {message}")
    monkeypatch.setattr(QMessageBox, "critical", fail)


def test_the_walk_ships_six_views_of_a_closed_loop_with_noisy_true_tracks():
    project, truth = load_project(WALK_DIR), ground_truth()
    assert len(project.images) == N_VIEWS and truth["track_noise_px"] == SIGMA_PX
    size = sum(f.stat().st_size for f in WALK_DIR.rglob("*") if f.is_file())
    assert size < 3e6 and all((WALK_DIR / im.path).suffix == ".jpg" for im in project.images)
    # a closed loop: consecutive centres about a loop radius apart, the last next to the first
    centres = np.array([p["centre"] for p in truth["poses"]])
    steps = np.linalg.norm(np.roll(centres, -1, axis=0) - centres, axis=1)
    assert steps.min() > 0.5 and steps.max() < 1.1 and truth["path_length_m"] == pytest.approx(steps.sum())
    # every track is the projection of its 3D point plus N(0, 0.5 px): per-coordinate RMS within 5 %
    # (M ~ 6000 coordinates: the RMS itself scatters by 1/sqrt(2M) ~ 1 %), no residual beyond 6 sigma
    camera = camera_from_dict(truth["camera"])
    obs = project.points.obs
    X = np.array(truth["points3d"])[obs[:, 0].astype(int)]
    residuals = []
    for k, pose in enumerate(truth["poses"]):
        sel = obs[:, 1] == k
        px, visible = camera.rays_to_pixels(X[sel] @ np.array(pose["R"]).T + np.array(pose["t"]))
        assert visible.all()
        residuals.append(obs[sel, 2:4] - px)
    r = np.concatenate(residuals)
    assert abs(np.sqrt(np.mean(r ** 2)) - SIGMA_PX) < 0.05 * SIGMA_PX and np.abs(r).max() < 6 * SIGMA_PX
    # the pairs of the loop share many tracks, and tracks through three consecutive views give the scales
    for i in range(N_VIEWS):
        j, k = (i + 1) % N_VIEWS, (i + 2) % N_VIEWS
        ids_i, ids_j, ids_k = (set(project.points.in_image(v)[0].tolist()) for v in (i, j, k))
        assert len(ids_i & ids_j) >= 200 and len(ids_i & ids_j & ids_k) >= 50, (i, j)
    # PAIRS.json (omnisfm reconstruct --pairs) holds exactly the loop's pairs, MATCHES.json the pair 0-1
    pairs = json.loads((WALK_DIR / "PAIRS.json").read_text())
    assert [(p["i"], p["j"]) for p in pairs["pairs"]] == [(i, (i + 1) % N_VIEWS) for i in range(N_VIEWS)]
    _, c0, c1 = project.points.pair(0, 1)
    matches = np.array(json.loads((WALK_DIR / "MATCHES.json").read_text())["matches"])
    np.testing.assert_allclose(matches, np.hstack([c0, c1]), atol=1e-9)
    np.testing.assert_allclose(np.array(pairs["pairs"][0]["matches"]), matches, atol=1e-9)


def test_the_walk_saves_and_loads_back_unchanged(tmp_path):
    original = load_project(WALK_DIR)
    save_project(original, tmp_path / WALK)
    again = load_project(tmp_path / WALK)
    assert again.images == original.images and again.fov_deg == original.fov_deg
    np.testing.assert_array_equal(again.points.obs, original.points.obs)
    for im in original.images:
        assert (tmp_path / WALK / im.path).read_bytes() == (WALK_DIR / im.path).read_bytes()


def test_the_walk_is_offered_wherever_the_samples_are(qtbot):
    assert WALK in [p.name for p in sample_projects()]
    w = MainWindow(Document(), show_3d=False)
    qtbot.addWidget(w)
    items = [w.start_page.samples.item(k) for k in range(w.start_page.samples.count())]
    item = next(it for it in items if it.text() == WALK)
    assert not item.icon().isNull()                      # the thumbnail of its first image
    w.file_features.samples_menu.aboutToShow.emit()
    assert WALK in [a.text() for a in w.file_features.samples_menu.actions()]
    readme = (REPO / "README.md").read_text() + (SAMPLES_DIR / "README.md").read_text()
    assert readme.count(f"`{WALK}`") + readme.count(f"sample_projects/{WALK}") >= 2


@pytest.mark.slow
def test_walkthrough_of_the_walk_sample_reaches_the_multi_view_result(qtbot, tmp_path):
    w = MainWindow(Document(), show_3d=False, samples_dir=samples_copy(tmp_path))
    qtbot.addWidget(w, before_close_func=lambda win: win.undo_stack.setClean())
    w.resize(1500, 950)
    w.show()
    qtbot.waitExposed(w)
    open_from_samples_menu(w)
    assert w.project is not None and w.project.name == WALK and len(w.project.images) == N_VIEWS
    wt, panel = w.walkthrough, w.walkthrough.panel
    k = wt.walk.index("multi_view")
    assert panel.step_list.item(k).flags() & Qt.ItemFlag.ItemIsEnabled
    qtbot.mouseClick(panel.run_all_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=300000)
    statuses = wt.statuses()
    assert statuses[wt.walk.index("noncentral")] == "unavailable", wt.failed
    # the lens-model choice adjusts the fish-eye (no bundle passes); the matches are the project's (no guided matching)
    assert statuses[k] == "done" and set(statuses) == {"done", "skipped", "unavailable"}, (statuses, wt.failed)
    assert statuses.count("skipped") == 1 and statuses.count("unavailable") == 3
    panel.step_list.setCurrentRow(k)
    text = panel.details.text()
    assert f"{N_VIEWS} views" in text and "closed" in text and f"pair view_{N_VIEWS - 1}.jpg–view_0.jpg" in text
    # the loop gap a user reads: the pairs' own chain drifts; the global bundle adjustment closes it to well
    # under 1 % of the path (angular noise 0.5 px ~ 1.7 mrad per observation, ~500 observations per view)
    gaps = loop_gaps(text)
    bundle = gaps["after the global bundle adjustment"]
    assert bundle < 1.0 and bundle < gaps["chaining the pairs' own poses"], gaps
    # every view posed; after the similarity gauge the centres lie within 0.25 % of the 4.8 m path and the
    # rotations within 0.25 degrees of the truth (about 5x what this noise gives; a wrong chaining scale or a
    # flipped pose is metres and tens of degrees off)
    truth = ground_truth()
    rec = w.document.project.reconstruction
    assert rec.pose_valid.all() and len(rec.cams_from_world) == N_VIEWS and len(rec.points3d) > 700
    centre_err, rot_err = pose_errors(rec.cams_from_world, truth)
    assert centre_err.max() < 0.0025 * truth["path_length_m"], centre_err
    assert rot_err.max() < 0.25, rot_err
    # the residual histogram: per-coordinate RMS at the ML bound sigma sqrt((N - d) / N), N = 2 observations,
    # d = 3 per point + 6 per view - 7 (gauge) + 2 lens parameters
    out = wt.walk.outcomes[k]
    n_obs, n_pts = len(out.result.residuals_px), len(rec.points3d)
    bound = SIGMA_PX * math.sqrt((2 * n_obs - (3 * n_pts + 6 * N_VIEWS - 7 + 2)) / (2 * n_obs))
    per_coordinate = math.sqrt(np.mean(out.result.residuals_px ** 2) / 2)
    assert 0.9 * bound < per_coordinate < 1.1 * bound, (per_coordinate, bound)
    # the calibration: the 190-degree lens of the truth
    cam = w.document.project.calibration
    assert cam.model.name == truth["camera"]["model"] and abs(cam.fov_deg() - truth["fov_deg"]) < 1.0
    # Run all ends with the line step on the six posed views (its segments in the 3D pane), after the multi-view one
    assert w.undo_stack.undoText().startswith("Walkthrough: Lines")
    assert statuses[wt.walk.index("lines")] == "done" and len(rec.lines3d) > 0
    w.undo_stack.undo()
    assert w.undo_stack.undoText().startswith("Walkthrough: Multi-view")

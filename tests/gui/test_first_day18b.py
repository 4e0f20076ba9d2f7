"""Defects a first day on the two real mirror sets left (session 18b, offscreen): each test fails on the code of
commit f1a2ae4 and passes after."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from PySide6.QtGui import QTextDocument

from app.walkthrough import StepOutcome, _describe_multi_view
from core.geometry.transforms import Rigid3
from core.io.project import load_project, save_project
from core.scene.project import StepResult
from core.scene.tracks import Tracks
from tests.gui.editing_helpers import open_window
from tests.gui.walkthrough_samples import copy_sample
from tests.gui.sequence_samples import lens

pytestmark = pytest.mark.gui


def _sequence_result(poses):
    """A multi-view result of len(poses) views and no points: what the Multi-view row's words are made from."""
    cam = lens()
    tracks = Tracks(np.zeros((0, 4)))
    return SimpleNamespace(
        n_images=len(poses), camera=cam, cameras=[cam] * len(poses), poses=list(poses), points3d=np.zeros((0, 3)),
        tracks=tracks, point_track_ids=np.zeros(0, np.int64), observation_inlier=np.zeros(0, bool),
        rms_reprojection_px=0.4, closed=False, gaps={}, structure="incremental", pairs=[], warnings=(),
        averaged=SimpleNamespace(summary=lambda: {"pairs_used": 1, "spread": {}}))


def test_multi_view_camera_centres_have_no_negative_zero():
    """A coordinate that rounds to zero is printed "0.000": a -1e-5 was printed "-0.000" (fisheye190's views)."""
    rotated = Rigid3(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), np.array([1e-5, 0.0, -0.2]))
    result = _sequence_result([Rigid3(np.eye(3), np.zeros(3)), rotated])
    text = _describe_multi_view(dict(key="multi_view", title="Multi-view", options={}, seconds=0.0),
                                SimpleNamespace(sequence=(result, None))).message
    centres = [line for line in text.splitlines() if "camera centre" in line]
    assert len(centres) == 2, text
    assert "-0.000" not in text and centres[0].endswith("camera centre (0.000, 0.000, 0.000)"), centres
    assert centres[1].endswith("camera centre (-0.200, 0.000, 0.000)"), centres     # -R^T t of the second view


STATIC = ("these images cannot calibrate this camera: it did not move (91 % of the inliers stayed within 2 px between "
          "the images, at least 20 % is a static camera); take images from different places")    # omnidir 1-2


def _outcome(key: str, title: str, verdict: str, reasons) -> StepOutcome:
    return StepOutcome(StepResult(key=key, title=title, status="done", message="the step's own words",
                                  verdict=verdict, verdict_reasons=tuple(reasons)))


def test_no_tick_on_rows_run_after_the_images_failed(qtbot, tmp_path):
    """On omnidir_catadioptric's static pair rows 3-6 failed ("it did not move") and the Lens model, Influence check
    and Noncentral rows run after them read "✔ good": a success that is not one. They now say an earlier row failed
    on these images; a failure about a model (not the images) leaves the later ticks alone."""
    folder, _ = copy_sample(tmp_path / "room")
    w = open_window(qtbot, folder, size=(1500, 950), samples_dir=folder.parent)
    wt, walk = w.walkthrough, w.walkthrough.walk
    k_zero, k_lin, k_lens, k_inf = (walk.index(key) for key in ("zero", "linear", "lens_choice", "influence"))
    walk.outcomes[k_zero] = _outcome("zero", walk.specs[k_zero].title, "good", ("far more than chance",))
    walk.outcomes[k_lin] = _outcome("linear", walk.specs[k_lin].title, "failed", (STATIC,))
    walk.outcomes[k_lens] = _outcome("lens_choice", walk.specs[k_lens].title, "good", ("1237 inliers",))
    walk.outcomes[k_inf] = _outcome("influence", walk.specs[k_inf].title, "", ())       # a row without a verdict
    wt.refresh()
    items = [wt.panel.step_list.item(k).text() for k in (k_zero, k_lens, k_inf)]
    assert items[0].endswith("✔"), items                                  # before the failure: its tick stays
    assert all("✔" not in t and "images failed above" in t for t in items[1:]), items
    wt.panel.step_list.setCurrentRow(k_lens)
    wt._show(k_lens)
    doc = QTextDocument()
    doc.setHtml(wt.panel.details.text())
    lines = doc.toPlainText().splitlines()
    assert lines[1].startswith(f"✖ row {k_lin + 1} ") and "it did not move" in lines[1], lines
    assert "not a calibration" in lines[1]
    # the failure was about a model, not the images: the later rows keep their ticks
    walk.outcomes[k_lin] = _outcome("linear", walk.specs[k_lin].title, "failed",
                                    ("the fit is worse than that of the step before: inliers 300 against 576",))
    wt.refresh()
    assert wt.panel.step_list.item(k_lens).text().endswith("✔")


def test_the_view_tab_says_when_its_calibration_is_not_one(qtbot, tmp_path):
    """After the static pair's rows failed ("it did not move"), the View tab showed the images through the last
    row's model as "100 % of the view seen by the camera", like a result; it now says it is not a calibration. A
    project whose walkthrough did not fail on the images keeps the plain text."""
    from tests.gui.test_view_tab import calibrated_copy, open_view_tab, wait_rendered

    folder = calibrated_copy(tmp_path)
    failed = StepResult(key="zero", title="Zero-parameter (equi-angular, 8-point)", status="done",
                        message="1247 inliers of 1519", verdict="failed", verdict_reasons=(STATIC,))
    save_project(replace(load_project(folder), walkthrough=(failed,)), folder)
    w, features, tab = open_view_tab(qtbot, folder)
    wait_rendered(qtbot, features)
    text = tab.status.text()
    assert text.startswith("Not a calibration") and "it did not move" in text, text
    # the same project once the failed row is rerun with a good verdict: no such words
    w.document.set_project(replace(w.document.project, walkthrough=(replace(failed, verdict="good",
                                                                            verdict_reasons=()),),
                                   calibration=replace(w.document.project.calibration)), "all")
    qtbot.waitUntil(lambda: features.settled and "Not a calibration" not in tab.status.text()
                    and "seen by the camera" in tab.status.text(), timeout=60_000)


def test_the_multi_view_failure_names_its_pairs_by_their_images():
    """kaidan's Multi-view row failed with "no initial pair could be calibrated: (13, 14): ...; (0, 16): ..." (the
    indices of the project, not the file names the other rows show)."""
    from app.image_names import with_image_names
    from core.errors import EstimationError
    from core.pipeline.multi_view.incremental import reconstruct_incremental
    from core.viewfield.precalibration import ViewField

    rng = np.random.default_rng(0)
    view_field = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
    radius, angle = 420 * np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
    xy = np.column_stack([500 + radius * np.cos(angle), 470 + radius * np.sin(angle)])
    static = {(0, 1): np.hstack([xy, xy + rng.normal(0, 0.3, xy.shape)])}      # a camera that did not move
    with pytest.raises(EstimationError) as failure:
        reconstruct_incremental(static, 2, [view_field] * 2, (1000, 940), 190.0)
    text = with_image_names(str(failure.value), ["KaidanOmni1.jpg", "KaidanOmni2.jpg"])
    assert "pair KaidanOmni1.jpg–KaidanOmni2.jpg: " in text and "(0, 1)" not in text, text


def test_an_export_of_a_failed_model_says_so(qtbot, tmp_path):
    """kaidan's static pair exported "cloud.ply (135 points, 2 cameras)" like a result."""
    from tests.gui.scene_samples import room_project

    folder = tmp_path / "room3d"
    static = StepResult(key="zero", title="Zero-parameter (equi-angular, 8-point)", status="done", verdict="failed",
                        verdict_reasons=(STATIC,))
    save_project(replace(room_project(folder), walkthrough=(static,)))
    w = open_window(qtbot, folder)
    assert w.export_actions.export_to("ply", tmp_path / "cloud.ply")
    message = w.statusBar().currentMessage()
    assert "600 points" in message and "not a calibration" in message and "it did not move" in message, message
    w.document.set_project(replace(w.document.project, walkthrough=()), "log")
    assert w.export_actions.export_to("ply", tmp_path / "cloud2.ply")
    assert "not a calibration" not in w.statusBar().currentMessage()

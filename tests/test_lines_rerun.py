"""Issue #22: the line stage's tracks are recorded as automatic (core/scene/project.py ``automatic_line_tracks``),
so that a later run of the line stage replaces them, whatever the lens did in between, and keeps the user's (drawn
by hand, accepted from Auto-match lines, or automatic and then edited in the app: app/edits.py ``move_line``); a
project saved before that record (format_version 6) opens with its line tracks the user's."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.edits import add_line_track, move_line
from core.cameras.registry import camera_from_dict
from core.geometry.transforms import Rigid3
from core.io.project import ProjectError, load_project, save_project
from core.pipeline.lines.multi_view_lines import reconstruct_project_lines
from core.scene.project import Reconstruction
from core.scene.tracks import LineTracks

SAMPLES = Path(__file__).resolve().parents[1] / "sample_projects"


def test_a_second_run_after_the_lens_changed_replaces_its_automatic_tracks(tmp_path):
    """Issue #22: a second line stage on the saved project of a first, whose lens changed in between (as the joint
    adjustment changes it), gives the same number of 3D lines and line tracks instead of twice as many; a track drawn
    by hand and an automatic track whose end point the user moved (then the user's) are kept by it."""
    folder = SAMPLES / "paracatadioptric_room"
    gt = json.loads((folder / "ground_truth.json").read_text())
    camera = camera_from_dict(gt["camera"])
    poses = tuple(Rigid3(np.array(p["R"]), np.array(p["t"])) for p in gt["poses"])
    project = replace(load_project(folder), calibration=camera, reconstruction=Reconstruction(poses, np.ones(2, bool)))
    first, result = reconstruct_project_lines(project)
    assert len(result) >= 10 and first.automatic_line_tracks == set(first.lines.track_ids)
    # the lens 0.2 % longer: the arcs' end pixels move by up to ~0.5 px, no longer the first run's to 1e-6 px
    lens = replace(camera, params=camera.params * 1.002)
    first, hand = add_line_track(first, {0: (100.0, 100.0, 150.0, 120.0), 1: (110.0, 100.0, 160.0, 125.0)})
    edited = int(result.track_ids[0])
    segment = first.lines.observation(edited, 0) + np.array([0.5, 0.0, 0.0, 0.0])
    first = move_line(first, edited, 0, segment)
    loaded = load_project(save_project(replace(first, calibration=lens), tmp_path / "copy").folder)
    assert loaded.automatic_line_tracks == first.automatic_line_tracks and hand not in loaded.automatic_line_tracks
    second, again = reconstruct_project_lines(loaded)
    # the user's two tracks are kept (the edited one seen once more by the new run: at most one line more)
    assert len(result) <= len(again) <= len(result) + 2
    assert second.lines.n_tracks <= first.lines.n_tracks + 1
    np.testing.assert_array_equal(second.lines.obs[second.lines.track_column == hand], first.lines.obs[
        first.lines.track_column == hand])
    np.testing.assert_array_equal(second.lines.observation(edited, 0), segment)
    assert {hand, edited}.isdisjoint(second.automatic_line_tracks)
    assert second.automatic_line_tracks == set(second.lines.track_ids) - {hand, edited}


def test_a_version_6_project_opens_with_its_line_tracks_the_users(tmp_path):
    """A project saved by OmniSfM before the line tracks' provenance (format_version 6) opens unchanged: its line
    tracks are all the user's; a version-6 file naming automatic tracks was not written by OmniSfM and is refused."""
    project = replace(load_project(SAMPLES / "paracatadioptric_room"),
                      lines=LineTracks(np.array([[0, 0, 100.0, 100.0, 150.0, 120.0],
                                                 [0, 1, 110.0, 100.0, 160.0, 125.0]])),
                      automatic_line_tracks=frozenset({0}))
    folder = save_project(project, tmp_path / "v6").folder
    doc = json.loads((folder / "project.json").read_text())
    assert doc["automatic_line_tracks"] == [0] and load_project(folder).automatic_line_tracks == {0}
    (folder / "project.json").write_text(json.dumps({k: v for k, v in doc.items() if k != "automatic_line_tracks"}
                                                       | {"format_version": 6}))
    old = load_project(folder)
    np.testing.assert_array_equal(old.lines.obs, project.lines.obs)
    assert old.automatic_line_tracks == frozenset()
    (folder / "project.json").write_text(json.dumps({**doc, "format_version": 6}))
    with pytest.raises(ProjectError, match="automatic_line_tracks.*format_version 6"):
        load_project(folder)

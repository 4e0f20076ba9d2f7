"""The walkthrough's step results in a project folder (format 3): their pair, the track ids of their matches and
whether they added them, the step whose inlier flags the project holds; a version-2 project still opens."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from core.errors import InputError
from core.io.project import ProjectError, load_project, save_project
from core.scene.project import StepResult
from tests.core.project_samples import full_project, test_model  # noqa: F401


def _steps(n: int) -> tuple[StepResult, ...]:
    ids = np.arange(100, 100 + n, dtype=np.int64)[::-1].copy()   # not the row index, not sorted
    mask = np.arange(n) % 3 != 0
    residuals = np.linspace(0.1, 4.0, n)
    return (StepResult("matching", "Matching", message=f"{n} automatic SIFT matches", pair=(0, 2), track_ids=ids,
                       added_tracks=True),
            StepResult("zero", "Zero-parameter (equi-angular, 8-point)", model="equiangular", inlier_mask=mask,
                       residuals_px=residuals, threshold_px=2.5, pair=(0, 2), track_ids=ids))


@pytest.fixture
def folder(tmp_path, test_model):
    folder = tmp_path / "proj"
    project = full_project(folder)
    save_project(replace(project, walkthrough=_steps(12), walkthrough_camera="fisheye", inlier_step="zero"))
    return folder


def test_pair_track_ids_and_the_inlier_step_survive_a_reopen(folder):
    loaded = load_project(folder)
    assert loaded.inlier_step == "zero" and loaded.inlier_step_result().title.startswith("Zero-parameter")
    for want, got in zip(_steps(12), loaded.walkthrough):
        assert (got.pair, got.added_tracks) == (want.pair, want.added_tracks)
        assert got.track_ids.dtype == np.int64 and np.array_equal(got.track_ids, want.track_ids)
    zero = loaded.walkthrough[1]
    assert np.array_equal(zero.inlier_mask, _steps(12)[1].inlier_mask)
    assert np.array_equal(zero.residuals_px, _steps(12)[1].residuals_px)


def test_a_version_2_project_opens_its_matching_step_matched_the_images_when_guided_ran(folder):
    doc = json.loads((folder / "project.json").read_text())
    doc["format_version"] = 2
    walk = doc["walkthrough"]
    walk.pop("inlier_step")
    for sd in walk["steps"]:
        sd.pop("pair")
        sd.pop("added_tracks")
    (folder / "project.json").write_text(json.dumps(doc))
    old = load_project(folder)
    assert old.inlier_step == "" and old.inlier_step_result() is None
    assert [r.pair for r in old.walkthrough] == [None, None]
    assert old.walkthrough[0].added_tracks is False          # no guided step: the matches may have been given
    walk["steps"].append({"key": "guided", "title": "Guided matching and sub-pixel refinement"})
    (folder / "project.json").write_text(json.dumps(doc))
    assert load_project(folder).walkthrough[0].added_tracks is True


def _arrays(folder):
    path = folder / json.loads((folder / "project.json").read_text())["arrays"]
    with np.load(path) as npz:
        return path, dict(npz)


@pytest.mark.parametrize("edit, needle", [
    (lambda a: a.update(step1_track_ids=a["step1_track_ids"][:-1]),
     "step1_track_ids: must have the 12 rows of step1_inlier_mask, got 11"),
    (lambda a: a.update(step1_track_ids=a["step1_track_ids"].astype(float)), "step1_track_ids: must be integers"),
    (lambda a: a.update(step0_track_ids=-a["step0_track_ids"]), "step0_track_ids: must be track ids >= 0, got -111"),
])
def test_bad_track_ids_are_refused_by_name(folder, edit, needle):
    path, arrays = _arrays(folder)
    edit(arrays)
    np.savez(path, **arrays)
    with pytest.raises(ProjectError, match=needle):
        load_project(folder)


@pytest.mark.parametrize("pair", [[0, 0], [0, 3], [1], "0-2"])
def test_a_bad_pair_is_refused_by_name(folder, pair):
    doc = json.loads((folder / "project.json").read_text())
    doc["walkthrough"]["steps"][1]["pair"] = pair
    (folder / "project.json").write_text(json.dumps(doc))
    with pytest.raises(ProjectError, match=r"walkthrough.steps\[1\].pair: must be null or two different image "
                                           r"indices in \[0, 3\)"):
        load_project(folder)


def test_track_ids_must_name_the_rows_of_the_flags():
    with pytest.raises(InputError, match="3 track_ids for 2 rows of inlier_mask"):
        StepResult("zero", "Zero", inlier_mask=np.ones(2, bool), track_ids=np.arange(3))

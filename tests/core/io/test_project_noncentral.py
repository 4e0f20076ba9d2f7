"""Project format 5: the noncentral rig compared with the calibration and the model the project uses
(core.scene.project.NoncentralCalibration) survive a save and a load; a version-4 project migrates to none; a bad
field is refused with its name."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from core.cameras.noncentral.model import NoncentralCatadioptric
from core.errors import InputError
from core.io.project import ProjectError, load_project, save_project
from core.scene.project import NoncentralCalibration
from tests.core.project_samples import full_project, test_model  # noqa: F401


def _rig(kept="noncentral") -> NoncentralCalibration:
    model = NoncentralCatadioptric("parabolic", "perspective", 0.022)
    params = model.make_params(4100.0, (760.0, 750.0), (0.016,), lens_rotvec=(0.03, -0.02, 0.0),
                               lens_centre=(0.005, -0.005, 0.1))
    return NoncentralCalibration(kept, model, params, std={"f": 500.0, "t_x": 5e-4}, held={"w_x": (0.0, 0.04)},
                                 bic={"central": 487.8, "noncentral": 317.3}, rms_px={"central": 0.31, "noncentral": 0.24},
                                 k={"central": 1, "noncentral": 6}, n_matches=286, reason="BIC", pair=(0, 1))


def test_the_noncentral_rig_round_trips(tmp_path, test_model):
    folder = tmp_path / "p"
    project = replace(full_project(folder), noncentral=_rig())
    assert project.model_used == "noncentral"
    save_project(project)
    loaded = load_project(folder)
    nc = loaded.noncentral
    assert loaded.model_used == "noncentral" and nc.kept == "noncentral" and nc.pair == (0, 1)
    assert nc.model.mirror == "parabolic" and nc.model.rim_radius == 0.022
    np.testing.assert_array_equal(nc.params, _rig().params)
    assert nc.std == {"f": 500.0, "t_x": 5e-4} and nc.held == {"w_x": (0.0, 0.04)}
    assert nc.bic == _rig().bic and nc.k == {"central": 1, "noncentral": 6} and nc.n_matches == 286
    assert loaded.calibration.model.name == project.calibration.model.name       # the central one stays
    save_project(replace(loaded, noncentral=_rig("central")))
    assert load_project(folder).model_used == "central"
    save_project(replace(loaded, noncentral=None))
    assert load_project(folder).model_used == "central" and load_project(folder).noncentral is None


def test_version_4_migrates_to_the_central_model_and_bad_fields_are_named(tmp_path, test_model):
    folder = tmp_path / "p"
    save_project(replace(full_project(folder), noncentral=_rig()))
    path = folder / "project.json"
    doc = json.loads(path.read_text())
    v4 = {k: v for k, v in doc.items() if k != "noncentral"}
    v4["format_version"] = 4
    path.write_text(json.dumps(v4))
    assert load_project(folder).noncentral is None
    path.write_text(json.dumps(dict(doc, format_version=4)))
    with pytest.raises(ProjectError, match="noncentral: is not part of format_version 4"):
        load_project(folder)
    for change, field in ((("kept", "both"), "noncentral.kept"), (("params", {"f": 1.0}), "noncentral.params"),
                          (("std", {"zoom": 1.0}), r"noncentral.std.zoom"),
                          (("model", {"mirror": "conical", "lens": "perspective", "rim_radius": 0.02}),
                           "noncentral.model"), (("pair", [0, 9]), "noncentral.pair"),
                          (("bic", {"central": "x"}), "noncentral.bic.central")):
        bad = dict(doc, noncentral=dict(doc["noncentral"], **{change[0]: change[1]}))
        path.write_text(json.dumps(bad))
        with pytest.raises(ProjectError, match=field):
            load_project(folder)


def test_a_calibration_names_what_is_wrong():
    rig = _rig()
    with pytest.raises(InputError, match="kept"):
        replace(rig, kept="hybrid")
    with pytest.raises(InputError, match="zoom"):
        replace(rig, std={"zoom": 1.0})

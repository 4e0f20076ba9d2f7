"""``omnisfm autocalibrate`` says which camera model a mirror result uses (issue 23): the noncentral rig when it
beats the central camera by BIC (the simulated rig of Fig. 13, bench/noncentral_room.py), else the central one
(the para-catadioptric sample); RESULT.json and the saved project keep the other for comparison."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.noncentral_room import RoomConfig, simulate
from core.io.project import load_project
from tests.cli_helpers import REPO, run_omnisfm

PARA_SAMPLE = REPO / "sample_projects" / "paracatadioptric_room" / "MATCHES.json"


@pytest.fixture(scope="module")
def fig13(tmp_path_factory):
    """MATCHES.json of the Fig. 13 rig (a perspective lens tilted 2 deg and 7 mm off the axis of a parabolic
    mirror of a = 16 mm seen from 10 cm; sigma 0.5 px), the simulation, RESULT.json and the saved project."""
    cfg = RoomConfig(n_points=300, seed=3, sigma_px=0.5)
    sim = simulate(cfg)
    folder = tmp_path_factory.mktemp("fig13")
    path = folder / "MATCHES.json"
    path.write_text(json.dumps({"image_size": [1520, 1500], "view_field": sim.model.view_field(sim.params).to_dict(),
                                "fov_deg": 2 * cfg.theta_rim_deg,
                                "matches": np.hstack([sim.pixels1, sim.pixels2]).tolist()}))
    out = folder / "RESULT.json"
    proc = run_omnisfm("autocalibrate", "--matches", path, "--camera", "paracatadioptric", "--out", out,
                       "--save-project", folder / "project", timeout=600)
    assert proc.returncode == 0, proc.stderr
    return sim, json.loads(out.read_text()), folder / "project", proc


@pytest.mark.slow
def test_the_fig13_rig_uses_the_noncentral_model_with_its_lens_offset(fig13):
    sim, doc, _, proc = fig13
    assert doc["model_used"] == "noncentral"
    nc = doc["noncentral"]
    assert nc["kept"] == "noncentral" and nc["bic"]["noncentral"] < nc["bic"]["central"] - 10
    assert "the project uses the noncentral model" in proc.stderr
    # the lens sits 5, -5 mm off the mirror axis (the simulation's truth), found to 1 mm with its deviations
    names = sim.model.param_names
    for name in ("t_x", "t_y"):
        truth = float(sim.params[names.index(name)])
        assert abs(nc["params"][name] - truth) < 1e-3 and nc["std"][name] < 2e-3, name
    # its pose: the baseline's length, the rotation of the simulation (the contract frame flips y)
    assert np.linalg.norm(nc["t"]) == pytest.approx(1.0, rel=1e-9)
    flip = np.diag([1.0, -1.0, 1.0])
    R_true = flip @ sim.R @ flip
    cos = (np.trace(np.asarray(nc["R"]).T @ R_true) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.3
    # the central camera stays in "camera" for comparison, with its worse fit
    assert doc["camera"]["model"] == "paracatadioptric" and nc["rms_px"]["central"] > nc["rms_px"]["noncentral"]
    row = next(s for s in doc["verdict"]["steps"] if s["key"] == "noncentral")
    assert row["status"] == "good" and row["reasons"][0].startswith("the project uses the noncentral model")


@pytest.mark.slow
def test_the_saved_project_records_the_noncentral_model(fig13):
    sim, doc, folder, _ = fig13
    saved = json.loads((folder / "project.json").read_text())
    assert saved["format_version"] == 7 and saved["noncentral"]["kept"] == "noncentral"
    project = load_project(folder)
    assert project.model_used == "noncentral" and project.noncentral.pair == (0, 1)
    assert project.calibration.model.name == "paracatadioptric"        # the central one, for comparison
    assert project.noncentral.param_dict == pytest.approx(doc["noncentral"]["params"], rel=1e-12)
    assert project.noncentral.std == pytest.approx(doc["noncentral"]["std"], rel=1e-12)
    assert set(project.noncentral.held) == set(doc["noncentral"]["held"])
    # an export of the camera says that it writes the central one
    proc = run_omnisfm("export", folder, "--calibration", folder.parent / "calibration.json")
    assert proc.returncode == 0, proc.stderr
    assert "noncentral lens + mirror rig" in proc.stderr and "get its central camera" in proc.stderr
    assert json.loads((folder.parent / "calibration.json").read_text())["camera"]["model"] == "paracatadioptric"


@pytest.mark.slow
def test_the_central_paracatadioptric_sample_keeps_the_central_model(tmp_path):
    """The sample is rendered through an exactly central camera: the rig fits worse with more parameters, BIC
    keeps the central one and RESULT.json says so, the rig kept for comparison with its undetermined image centre
    held at its prior."""
    out = tmp_path / "RESULT.json"
    proc = run_omnisfm("autocalibrate", "--matches", PARA_SAMPLE, "--out", out, "--quiet",
                       "--save-project", tmp_path / "project", timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["model_used"] == "central" and doc["camera"]["model"] == "paracatadioptric"
    nc = doc["noncentral"]
    assert nc["kept"] == "central" and nc["bic"]["central"] < nc["bic"]["noncentral"]
    assert {"cx", "cy"} <= set(nc["held"]) and not {"cx", "cy"} & set(nc["std"])
    assert load_project(tmp_path / "project").model_used == "central"
    # --no-noncentral: the same central result, no comparison
    out2 = tmp_path / "RESULT2.json"
    proc = run_omnisfm("autocalibrate", "--matches", PARA_SAMPLE, "--out", out2, "--quiet", "--no-noncentral",
                       timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc2 = json.loads(out2.read_text())
    assert doc2["model_used"] == "central" and "noncentral" not in doc2
    assert doc2["camera"] == doc["camera"] and doc2["theta_of_r"] == doc["theta_of_r"]


def test_a_fisheye_result_uses_its_central_camera_without_a_comparison(tmp_path):
    out = tmp_path / "RESULT.json"
    proc = run_omnisfm("autocalibrate", "--matches", REPO / "sample_projects" / "fisheye190_room" / "MATCHES.json",
                       "--out", out, "--quiet", timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["model_used"] == "central" and "noncentral" not in doc
    assert all(s["key"] != "noncentral" for s in doc["verdict"]["steps"])

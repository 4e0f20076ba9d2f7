"""``omnisfm lines --vgg DIR`` end to end on the real VGG model_house data, ``omnisfm lines PROJECT_DIR`` on the
reconstructed fish-eye room sample (the line stage of ``omnisfm reconstruct``), and their error handling."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from tests.cli_helpers import reconstructed_copies, run_omnisfm

KEYS = {"method", "rms_px", "lines", "views", "iterations", "seconds", "lines3d"}


def run(*args):
    return run_omnisfm(*args)


@pytest.fixture(scope="module")
def house_results(shared_data, tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("lines")
    results = {}
    for method in ("lin", "qlin2", "nlin", "mle"):
        out = out_dir / f"{method}.json"
        proc = run("lines", "--vgg", str(shared_data / "vgg" / "model_house"), "--method", method, "--out", str(out))
        assert proc.returncode == 0, proc.stderr
        results[method] = json.loads(out.read_text())
    return results


def test_result_format(house_results):
    for method, res in house_results.items():
        assert KEYS <= set(res) and res["method"] == method
        assert res["lines"] == 30 and res["views"] == 10
        segs = np.array(res["lines3d"])
        assert segs.shape == (30, 6) and np.all(np.isfinite(segs))
        assert res["seconds"] >= 0 and res["iterations"] >= 0


def test_rms_values_are_plausible_and_ordered(house_results):
    rms = {m: r["rms_px"] for m, r in house_results.items()}
    # the README: the given l3d reproject with median 0.1-0.4 px; ML methods must be below about 1 px
    for m in ("qlin2", "nlin", "mle"):
        assert 0.05 < rms[m] < 1.0, (m, rms[m])
    assert rms["mle"] < rms["qlin2"] <= rms["lin"]
    assert abs(rms["qlin2"] - rms["nlin"]) <= 0.02 * rms["nlin"]


def test_reconstructed_segments_are_near_the_given_ones(house_results, shared_data):
    """The VGG l3d segments are a reference reconstruction in the same frame: midpoints agree within the
    house's size / 20 (l3d is not an ML estimate, so no tighter)."""
    l3d = np.loadtxt(shared_data / "vgg" / "model_house" / "house.l3d")
    got = np.array(house_results["nlin"]["lines3d"])
    mid_ref = 0.5 * (l3d[:, :3] + l3d[:, 3:])
    mid_got = 0.5 * (got[:, :3] + got[:, 3:])
    size = np.ptp(mid_ref, axis=0).max()
    assert np.median(np.linalg.norm(mid_got - mid_ref, axis=1)) < size / 20


def test_perturbed_cameras_are_repaired_by_mle(shared_data, tmp_path):
    args = ["lines", "--vgg", str(shared_data / "vgg" / "model_house"), "--perturb-cameras", "3", "--seed", "1"]
    run(*args, "--method", "qlin2", "--out", str(tmp_path / "q.json"))
    run(*args, "--method", "mle", "--out", str(tmp_path / "m.json"))
    q = json.loads((tmp_path / "q.json").read_text())["rms_px"]
    m = json.loads((tmp_path / "m.json").read_text())["rms_px"]
    assert q > 1.0          # 3 px of camera noise shows in the triangulation
    assert m < 0.5          # and the joint refinement removes it (unperturbed MLE: about 0.36 px)


def test_stdout_when_no_out(shared_data):
    proc = run("lines", "--vgg", str(shared_data / "vgg" / "merton1"), "--method", "lin")
    assert proc.returncode == 0
    assert json.loads(proc.stdout)["lines"] == 295


def _copy_house(shared_data, dst):
    dst.mkdir()
    for p in (shared_data / "vgg" / "model_house").iterdir():
        if p.is_file():
            shutil.copy(p, dst / p.name)
    return dst


def test_bad_input_exits_2_with_one_line_naming_the_file(shared_data, tmp_path):
    house = _copy_house(shared_data, tmp_path / "house")
    (house / "house.002.lines").unlink()
    proc = run("lines", "--vgg", str(house))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "house.002.lines" in lines[0]

    house2 = _copy_house(shared_data, tmp_path / "house2")
    nview = house2 / "house.nview-lines"
    nview.write_text(nview.read_text() + "1 2 three 4 5 6 7 8 9 0\n")
    proc = run("lines", "--vgg", str(house2), "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "house.nview-lines:31" in lines[0]
    assert not (tmp_path / "r.json").exists()

    proc = run("lines", "--vgg", str(tmp_path / "missing"))
    assert proc.returncode == 2 and str(tmp_path / "missing") in proc.stderr

    proc = run("lines", "--vgg", str(house2), "--method", "svd")
    assert proc.returncode == 2 and proc.stderr.startswith("error: ")


def test_mle_with_shared_intrinsics(shared_data, house_results, tmp_path):
    """One K for all views: fewer parameters than K per view, so the MLE cannot fit better than the per-view
    MLE, and it still refines the cameras below QLIN2 (the given model_house cameras have focal lengths
    594-666 px, so a single K costs accuracy)."""
    out = tmp_path / "shared.json"
    proc = run("lines", "--vgg", str(shared_data / "vgg" / "model_house"), "--method", "mle",
               "--shared-intrinsics", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(out.read_text())
    assert res["shared_intrinsics"] is True
    assert house_results["mle"]["rms_px"] <= res["rms_px"] < house_results["qlin2"]["rms_px"]
    bad = run("lines", "--vgg", str(shared_data / "vgg" / "model_house"), "--method", "mle",
              "--shared-intrinsics", "--camera-model", "projective")
    assert bad.returncode == 2 and bad.stderr.startswith("error:") and len(bad.stderr.strip().splitlines()) == 1


# ---- omnisfm lines PROJECT_DIR ----------------------------------------------------------------------------
ROOM = Path(__file__).resolve().parents[1] / "sample_projects" / "fisheye190_room"


@pytest.fixture(scope="module")
def room_runs(tmp_path_factory):
    """The room sample reconstructed with its lines, and again without them, then ``omnisfm lines`` on it."""
    out = reconstructed_copies(tmp_path_factory, ROOM, {"reconstruct": [], "lines": ["--no-lines"]})
    folder = out["lines"][0]
    proc = run_omnisfm("lines", folder, "--out", folder.parent / "LINES.json", timeout=600)
    out["lines_run"] = (proc, json.loads((folder.parent / "LINES.json").read_text()) if proc.returncode == 0 else None)
    return out


def test_lines_of_a_project_are_those_of_reconstruct(room_runs):
    proc, doc = room_runs["lines_run"]
    assert proc.returncode == 0, proc.stderr
    _, reconstructed = room_runs["reconstruct"]
    assert reconstructed["lines3d"] >= 40
    for key in ("lines3d", "line_rms_px"):
        assert doc[key] == pytest.approx(reconstructed[key], rel=1e-9), key
    np.testing.assert_allclose(doc["lines"]["segments"], reconstructed["lines"]["segments"], atol=1e-9)
    assert set(doc["lines"]["rejected"]) == {"residual", "weak_geometry", "behind_camera", "contradicted"}
    assert "3D line segments" in proc.stderr and "project saved" in proc.stderr


def test_lines_of_a_project_are_saved_into_it_and_exported(room_runs, tmp_path):
    folder, _ = room_runs["lines"]
    _, doc = room_runs["lines_run"]
    from core.io.project import load_project

    project = load_project(folder)
    assert len(project.reconstruction.lines3d) == doc["lines3d"]
    assert project.log[-1].name == "lines"
    proc = run_omnisfm("export", folder, "--obj", tmp_path / "m.obj")
    assert proc.returncode == 0, proc.stderr
    assert sum(line.startswith("l ") for line in (tmp_path / "m.obj").read_text().splitlines()) == doc["lines3d"]


@pytest.mark.parametrize("case, words", [
    ("uncalibrated", "no calibration"),
    ("not_a_project", "no project.json"),
    ("both", "exactly one"),
    ("neither", "exactly one"),
    ("vgg_option", "--method: only with --vgg"),
])
def test_lines_of_a_project_refuses_bad_input(case, words, tmp_path):
    from tests.cli_helpers import one_error_line

    folder = tmp_path / "room"
    shutil.copytree(ROOM, folder)
    args = {"uncalibrated": [folder], "not_a_project": [folder / "images"], "both": [folder, "--vgg", tmp_path],
            "neither": [], "vgg_option": [folder, "--method", "mle"]}[case]
    proc = run_omnisfm("lines", *args)
    assert proc.returncode == 2
    assert words in one_error_line(proc, alone=True)
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        p.name for p in ROOM.iterdir())

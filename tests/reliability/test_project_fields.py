"""Issue 18, defect 15: project.json fields are checked against the images they describe. A view-field centre
of (1e6, -1e6) ran the whole estimation to "no essential matrix" (exit 3), and a recorded size of [10, 10] for
1024 x 1024 images was accepted; both are now exit 2 naming the field."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.reliability.conftest import run_cli

SAMPLE = Path(__file__).resolve().parents[2] / "sample_projects" / "fisheye190_room"


@pytest.fixture
def project(tmp_path):
    folder = tmp_path / "P"
    shutil.copytree(SAMPLE, folder)
    return folder


def _edit(project: Path, edit) -> None:
    doc = json.loads((project / "project.json").read_text())
    edit(doc["images"][1])
    (project / "project.json").write_text(json.dumps(doc))


def _refused(project: Path, field: str) -> str:
    before = (project / "project.json").read_bytes()
    run = run_cli("reconstruct", project, "--quiet")
    assert run.code == 2, run.stderr
    line = run.error_line()
    assert "project.json" in line and field in line, line
    assert (project / "project.json").read_bytes() == before
    return line


def test_a_view_field_centre_far_outside_the_image(project):
    vf = json.loads((project / "project.json").read_text())["images"][1]["view_field"]
    assert vf is not None
    _edit(project, lambda im: im["view_field"].update(center=[1e6, -1e6]))
    assert "outside the 1024 x 1024 image" in _refused(project, "images[1].view_field.center")


def test_a_recorded_size_that_is_not_the_image_size(project):
    _edit(project, lambda im: im.update(size=[10, 10]))
    line = _refused(project, "images[1].size")
    assert "1024 x 1024" in line

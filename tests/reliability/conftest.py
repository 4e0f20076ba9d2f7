"""Fixtures of the reliability tests: the command line run in-process and its refusals, a small synthetic
MATCHES.json, a saved project with every field filled."""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.io.project import save_project
from core.synthetic import box_room, make_two_view, write_matches_json
from core.viewfield.precalibration import ViewField
from tests.core.project_samples import full_project, test_model  # noqa: F401 (the fixture)

#: a 500 x 470 image with a 200 deg equisolid lens (theta = 2 asin(r / 2f), eq. 15 with b = 1/2)
IMAGE_SIZE = (500, 470)
VF = ViewField((250.0, 235.0), (225.0, 225.0), 0.0)


@dataclass(frozen=True)
class CliRun:
    code: int
    stdout: str
    stderr: str

    def error_line(self) -> str:
        """The single ``error:`` line; progress lines may precede it; no traceback."""
        lines = [ln for ln in self.stderr.strip().splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("error:")]
        assert len(errors) == 1 and lines[-1] == errors[0], self.stderr
        assert "Traceback" not in self.stderr
        return errors[0]


def run_cli(*args) -> CliRun:
    """``omnisfm ARGS`` in-process (app.cli.main); a SystemExit is taken as its code."""
    from app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
    return CliRun(int(code), out.getvalue(), err.getvalue())


def refused(run: CliRun, *names) -> str:
    """The ``error:`` line of a run that must be exit 2 and name each of ``names``."""
    assert run.code == 2, run.stderr
    line = run.error_line()
    for name in names:
        assert str(name) in line, line
    return line


@pytest.fixture
def project(tmp_path, test_model):  # noqa: F811
    """A saved project folder of :func:`tests.core.project_samples.full_project` (three images, tracks,
    a reconstruction, a log)."""
    folder = tmp_path / "project"
    save_project(full_project(folder))
    return folder


def synthetic_pair(n_inliers: int = 60, outlier_fraction: float = 0.2, seed: int = 5):
    """(TwoViewData, camera) of a box room seen by the 200 deg lens, 0.5 px noise."""
    model = make_model("equisolid")
    cam = Camera(model, model.initial_params(VF.r_max, math.radians(100.0)), VF)
    data = make_two_view(cam, box_room(seed=2, n_surface=800, n_clutter=200), kind="general", sigma=0.5,
                         outlier_fraction=outlier_fraction, n_inliers=n_inliers, seed=seed)
    return data, cam


@pytest.fixture(scope="session")
def matches_doc(tmp_path_factory):
    """(path, parsed document) of a valid MATCHES.json (60 inliers, 20 % outliers)."""
    data, _ = synthetic_pair()
    path = write_matches_json(tmp_path_factory.mktemp("matches") / "MATCHES.json", data.matches, IMAGE_SIZE,
                              VF, 200.0)
    return Path(path), json.loads(Path(path).read_text())

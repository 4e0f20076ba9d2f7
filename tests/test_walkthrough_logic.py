"""The Qt-free walkthrough state (app/walkthrough.py): step lists, stale flags, settings, applying a
result to the project; on the fish-eye sample project (noise-free true matches)."""

from __future__ import annotations

import numpy as np
import pytest

from app.walkthrough import StepSettings, Walkthrough, WalkthroughError, apply_outcome, pair_input
from core.io.project import load_project
from core.jobs import NULL_REPORTER
from tests.gui.walkthrough_samples import SAMPLE


@pytest.fixture(scope="module")
def project():
    return load_project(SAMPLE)


def run(walk, upto):
    for k in range(upto + 1):
        walk.accept(k, walk.job(k)(reporter=NULL_REPORTER))


def test_settings_validate_themselves():
    with pytest.raises(WalkthroughError, match="threshold_px"):
        StepSettings(threshold_px=0.0)
    with pytest.raises(WalkthroughError, match="iterations"):
        StepSettings(iterations=0)
    with pytest.raises(WalkthroughError, match="seed"):
        StepSettings(seed=-1)
    assert StepSettings(threshold_px=3.03).sigma_px == pytest.approx(1.0, rel=1e-2)


def test_a_step_needs_the_earlier_ones_and_rerunning_makes_later_ones_stale(project):
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(project, 0, 1))
    with pytest.raises(WalkthroughError, match="earlier steps"):
        walk.job(2)
    run(walk, 3)
    assert [walk.status(k) for k in range(5)] == ["done"] * 4 + ["not run"]
    walk.accept(2, walk.job(2)(reporter=NULL_REPORTER))
    assert [walk.status(k) for k in range(5)] == ["done"] * 3 + ["stale", "not run"]
    assert walk.first_needed() == 3
    # the noise-free true matches of the sample: every match is an inlier of the one-parameter model
    # up to the model error of eq. 16 at the threshold
    assert walk.outcomes[3].inliers >= 0.9 * 600


def test_changing_family_keeps_the_shared_steps(project):
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(project, 0, 1))
    run(walk, 4)
    kept = walk.outcomes[:4]
    walk.set_family("paracatadioptric")
    assert [s.key for s in walk.specs][4] == "para"
    assert walk.outcomes[:4] == kept and walk.outcomes[4] is None


def test_apply_outcome_sets_the_inlier_flags_of_the_pair(project):
    walk = Walkthrough("fisheye")
    inp = pair_input(project, 0, 1)
    walk.set_input(inp)
    run(walk, 2)
    out = walk.outcomes[2]
    out = type(out)(**{**out.__dict__, "state": out.state.evolve(
        inlier_mask=np.arange(600) % 3 != 0)})  # a known mask: every third match an outlier
    new, what = apply_outcome(project, inp, out)
    assert what == "points" and new.calibration.model.name == "equiangular"
    pts = new.points
    expected = pts.track_column % 3 != 0  # track id = match index in the sample
    assert np.array_equal(new.point_inlier, expected)
    assert new.log[-1].name.startswith("walkthrough: Zero-parameter")

"""An incremental reconstruction that stops with images it cannot register is started again from the next
best-supported pair before the pairwise structure runs (core/pipeline/multi_view/sequence_project.py,
:func:`_incremental_with_restarts`, INCREMENTAL_STARTS): a start the other images do not take up may be a wrong
lens, and the pairwise structure after it took up the same wrong lens with a good verdict."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import core.pipeline.multi_view.incremental as incremental
from core.io.project import new_project
from core.parallel import SerialExecutor
from core.pipeline.multi_view import sequence_project
from core.pipeline.multi_view.incremental import IncrementalError
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from tests.core.pipeline.two_view.test_real_pairs import ocamcalib_theta


def _fake_incremental(stalling: set, calls: list):
    """A reconstruct_incremental that starts from the best pair not in ``not_initial`` of (2, 3), (0, 2), (1, 2) and
    stops there when that pair is in ``stalling``."""
    def run(matches, n, vfs, size, fov_deg, options, reporter, executor, not_initial=()):
        calls.append(list(not_initial))
        start = next(p for p in ((2, 3), (0, 2), (1, 2)) if p not in not_initial)
        if start in stalling:
            raise IncrementalError(f"images [0, 1] cannot be registered (from {start})", initial_pair=start)
        return f"result from {start}"
    return run


def test_a_start_that_stops_is_made_again_from_the_next_pair_and_said(monkeypatch):
    calls: list = []
    monkeypatch.setattr(incremental, "reconstruct_incremental", _fake_incremental({(2, 3)}, calls))
    notes: list[str] = []
    result, stopped = sequence_project._incremental_with_restarts({}, 4, [], (748, 480), None, SequenceOptions(),
                                                                  notes, None, SerialExecutor())
    assert result == "result from (0, 2)" and stopped is None
    assert calls == [[], [(2, 3)]]                     # the second start leaves the first's pair out
    assert len(notes) == 1 and "from pair (2, 3) stopped (images [0, 1] cannot be registered" in notes[0], notes
    assert "registered every image" in notes[0]


def test_when_every_start_stops_the_first_reason_leads_and_the_pairwise_structure_is_left_to_run(monkeypatch):
    calls: list = []
    monkeypatch.setattr(incremental, "reconstruct_incremental", _fake_incremental({(2, 3), (0, 2), (1, 2)}, calls))
    notes: list[str] = []
    result, stopped = sequence_project._incremental_with_restarts({}, 4, [], (748, 480), None, SequenceOptions(),
                                                                  notes, None, SerialExecutor())
    assert result is None and notes == []
    assert len(calls) == sequence_project.INCREMENTAL_STARTS
    assert stopped.startswith("images [0, 1] cannot be registered (from (2, 3))"), stopped
    assert "started again from pair (0, 2)" in stopped, stopped


#: the many-view goal of issue 16 for real cameras (verdict.THETA_GOAL_DEG): θ within 1 deg of an independent
#: calibration in the median. Measured over r <= 0.85 r_max along the row through the centre: 3.89 deg median
#: (4.81 max) from the pairwise structure after the incremental one stopped from pair (2, 3), 0.76 (1.68) after
#: starting again from pair (0, 2)
MEDIAN_GOAL_DEG = 1.0


@pytest.mark.slow
def test_fisheye2_in_name_order_13_14_15_6_is_no_longer_a_confident_wrong_lens(shared_data, tmp_path):
    """The project of fisheye2 13, 14, 15, 6 in that order (a file dialog's name order), seed 1, as ``omnisfm
    reconstruct`` runs it: about 11 CPU s."""
    src = shared_data / "omni" / "ocamcalib_fisheye2"
    names = [f"Fisheye2_{k}.jpg" for k in (13, 14, 15, 6)]
    for name in names:
        shutil.copy(src / name, tmp_path / name)
    project = new_project(tmp_path, [tmp_path / name for name in names])
    options = SequenceOptions(seed=1, two_view=TwoViewOptions(sigma_px=1.0, seed=1))
    result, done = sequence_project.reconstruct_project(project, options, executor=SerialExecutor())
    assert result.structure == "incremental", result.warnings
    assert any("started again from the next best-supported pair" in w for w in result.warnings), result.warnings
    cam = done.calibration
    cx, cy = cam.view_field.center
    px = np.column_stack([cx + np.linspace(10, 0.85 * cam.r_max, 40), np.full(40, cy)])
    theta = np.degrees(np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1.0, 1.0)))
    err = np.abs(theta - np.degrees(ocamcalib_theta(px, src / "calib_results.txt")))
    assert np.median(err) <= MEDIAN_GOAL_DEG, err

"""The executor of the parallel work (core.parallel): local processes and a Dask cluster give the serial run's
results in the task order; a cancel stops the work before the tasks left are run."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import InputError
from core.jobs import Cancelled, RecordingReporter
from core.parallel import DaskExecutor, ProcessExecutor, SerialExecutor, make_executor
from core.pipeline.multi_view.pair_selection import PairSelectionOptions
from core.pipeline.multi_view.sequence_project import detect_all, match_all_pairs, pairs_to_match
from core.synthetic.walk import render_walk, walk_camera


def _slow_square(x):
    time.sleep(0.05 * (x % 3))        # later tasks may finish first
    return x * x


def _mark_and_wait(folder, k):
    Path(folder, f"{k}.done").touch()
    time.sleep(0.2)
    return k


def _refuse(x):
    raise InputError(f"task refused {x}")


def _refuse_late(x):
    time.sleep(0.5 if x == 0 else 0.0)       # the first task fails last
    raise InputError(f"task refused {x}")


@pytest.fixture(scope="module")
def processes():
    """Two local worker processes, started once for the module's tests."""
    with ProcessExecutor(2) as executor:
        yield executor


@pytest.fixture(scope="module")
def walk_features():
    n, size = 5, (320, 240)
    frames = list(render_walk(n, size, views_per_lap=12))
    return frames, [walk_camera(size).view_field] * n


def _detect_and_match(frames, vfs, executor):
    features = detect_all(frames, vfs, executor=executor)
    selection = pairs_to_match(len(frames), features, PairSelectionOptions(exhaustive_max_images=3,
                                                                           sequential_span=1,
                                                                           retrieval_neighbours=1))
    return features, selection, match_all_pairs(frames, vfs, len(frames), features=features, selection=selection,
                                                executor=executor)


def _assert_same(one, other):
    (f1, s1, m1), (f2, s2, m2) = one, other
    assert all(np.array_equal(a.xy, b.xy) and np.array_equal(a.descriptors, b.descriptors) for a, b in zip(f1, f2))
    assert s1 == s2 and list(m1) == list(m2) and all(np.array_equal(m1[k], m2[k]) for k in m1)


def test_local_processes_and_a_dask_cluster_equal_the_serial_run(walk_features, processes):
    """Feature detection, pair selection (with retrieval) and pair matching of 5 rendered views: identical
    features, pairs and matches on 2 local processes and on a distributed.LocalCluster."""
    distributed = pytest.importorskip("distributed")
    frames, vfs = walk_features
    serial = _detect_and_match(frames, vfs, SerialExecutor())
    assert sum(len(m) for m in serial[2].values()) > 100 * len(serial[2])    # a real matching, not empty
    _assert_same(serial, _detect_and_match(frames, vfs, processes))
    assert processes.map(_slow_square, [(k,) for k in range(7)], list(range(7))) == [k * k for k in range(7)]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) \
            as cluster, distributed.Client(cluster) as client:
        dask = DaskExecutor(client)
        _assert_same(serial, _detect_and_match(frames, vfs, dask))
        assert dask.map(_slow_square, [(k,) for k in range(7)], list(range(7))) == [k * k for k in range(7)]


@pytest.mark.parametrize("kind", ["serial", "processes"])
def test_a_cancel_stops_the_tasks_left_and_a_failure_is_raised(tmp_path, kind, processes):
    ex = SerialExecutor() if kind == "serial" else processes
    n = 30
    reporter = RecordingReporter(cancel_after=3)
    with pytest.raises(Cancelled):
        ex.map(_mark_and_wait, [(0, k) for k in range(1, n + 1)], [str(tmp_path)] + list(range(n)), reporter,
               "pairs matched")
    assert "pairs matched:" in reporter.updates[0][1] and f"{n} left" in reporter.updates[0][1]
    # the next map runs after the tasks that were running (the others were dropped) and raises a task's failure
    with pytest.raises(InputError, match="task refused 0"):
        ex.map(_refuse, [(0,), (1,)], [0, 1])
    assert len(list(tmp_path.glob("*.done"))) < n / 2


def test_of_several_failures_the_first_task_s_is_raised_as_in_the_serial_run(processes):
    """Task 1 fails at once, task 0 half a second later: the error a user sees is task 0's on every executor."""
    for ex in (SerialExecutor(), processes):
        with pytest.raises(InputError, match="task refused 0"):
            ex.map(_refuse_late, [(0,), (1,)], [0, 1])


def test_the_executor_options_are_checked():
    assert isinstance(make_executor(1), SerialExecutor)
    assert isinstance(make_executor(2), ProcessExecutor) and make_executor(2).workers == 2
    with pytest.raises(InputError, match="jobs must be an integer >= 1, got 0"):
        make_executor(0)
    with pytest.raises(InputError, match="give one of them"):
        make_executor(2, "tcp://127.0.0.1:1")
    with pytest.raises(InputError, match="refers outside the table"):
        SerialExecutor().map(abs, [(3,)], [1, 2])

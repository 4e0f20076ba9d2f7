"""The job runner: results applied on the GUI thread, cancel, supersede, a responsive GUI."""

from __future__ import annotations

import os
import threading
import time

import pytest
from PySide6.QtCore import QTimer

from app.job_runner import JobRunner
from core.errors import EstimationError

pytestmark = pytest.mark.gui


def count_to(n, pause=0.0, *, reporter):
    """A small core-style job: n steps, progress and a cancel check in each."""
    total = 0
    for k in range(n):
        reporter.check_cancelled()
        time.sleep(pause)
        total += k
        reporter.update((k + 1) / n, f"step {k + 1}")
    return total, threading.current_thread() is threading.main_thread()


def wait_forever(started: threading.Event, *, reporter):
    started.set()
    while True:
        reporter.check_cancelled()
        time.sleep(0.005)


@pytest.fixture
def runner(qtbot):
    r = JobRunner()
    yield r
    r.shutdown(5000)


def test_result_is_applied_on_the_gui_thread(runner, qtbot):
    applied = []
    progress = []
    runner.progress.connect(lambda f, m: progress.append((f, m)))
    with qtbot.waitSignal(runner.finished, timeout=5000) as blocker:
        runner.start(count_to, 20, 0.001, on_result=lambda r: applied.append(
            (r, threading.current_thread() is threading.main_thread())))
    (total, ran_on_main), on_main = applied[0]
    assert total == sum(range(20)) and blocker.args[0] == (total, ran_on_main)
    assert not ran_on_main and on_main  # computed on a worker, applied on the GUI thread
    qtbot.waitUntil(lambda: len(progress) == 20, timeout=2000)
    assert progress[-1] == (1.0, "step 20") and not runner.busy


def test_cancel_stops_the_job_and_drops_its_result(runner, qtbot):
    started = threading.Event()
    applied = []
    finished = []
    runner.finished.connect(finished.append)
    job = runner.start(wait_forever, started, on_result=applied.append)
    assert started.wait(5)
    with qtbot.waitSignal(runner.cancelled, timeout=3000):
        runner.cancel()
    assert job.reporter.cancelled and job.finished
    assert applied == [] and finished == [] and not runner.busy


def test_new_job_cancels_the_old_one(runner, qtbot):
    started = threading.Event()
    applied, cancelled, superseded = [], [], []
    runner.cancelled.connect(cancelled.append)
    runner.superseded.connect(superseded.append)
    old = runner.start(wait_forever, started, name="old", on_result=lambda r: applied.append("old"))
    assert started.wait(5)
    with qtbot.waitSignal(runner.finished, timeout=5000):
        new = runner.start(count_to, 5, on_result=lambda r: applied.append(r[0]))
    assert old.reporter.cancelled and not new.reporter.cancelled
    assert applied == [10] and superseded == [old]
    # the superseded job's worker ends (it saw the flag), and nothing more is heard of it: no "cancelled"
    assert runner.wait(5000)
    qtbot.wait(50)
    assert old.finished and cancelled == []


def test_a_job_cancelled_before_a_rerun_stays_silent(runner, qtbot):
    """Cancel, then start again before the cancelled worker noticed: its late 'cancelled' is not sent."""
    gate = threading.Event()

    def slow_to_notice(*, reporter):
        gate.wait(5)            # busy in a long computation: the cancel flag is seen only afterwards
        reporter.check_cancelled()
        return "old"

    cancelled, finished = [], []
    runner.cancelled.connect(cancelled.append)
    runner.finished.connect(finished.append)
    old = runner.start(slow_to_notice, name="old")
    runner.cancel()
    new = runner.start(count_to, 3, name="new")
    gate.set()
    qtbot.waitUntil(lambda: old.finished and new.finished, timeout=5000)
    qtbot.wait(50)
    assert cancelled == [] and finished == [(3, False)] and not runner.busy
    # a plain cancel (nothing newer started) is still reported, once
    started = threading.Event()
    runner.start(wait_forever, started, name="third")
    assert started.wait(5)
    with qtbot.waitSignal(runner.cancelled, timeout=3000) as blocker:
        runner.cancel()
    qtbot.wait(50)
    assert blocker.args == ["third"] and cancelled == ["third"]


def test_failure_is_reported_as_a_message(runner, qtbot):
    def fail(*, reporter):
        raise EstimationError("no model with enough inliers")

    with qtbot.waitSignal(runner.failed, timeout=5000) as blocker:
        runner.start(fail)
    assert blocker.args == ["no model with enough inliers"]
    assert not runner.busy


def test_gui_thread_stays_responsive(runner, qtbot):
    ticks = []
    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
    timer.start()
    t0 = time.perf_counter()
    with qtbot.waitSignal(runner.finished, timeout=10000):
        runner.start(count_to, 60, 0.01)  # about 0.6 s of work off the GUI thread
    elapsed = time.perf_counter() - t0
    timer.stop()
    assert elapsed > 0.5
    gaps = [b - a for a, b in zip(ticks, ticks[1:])]
    # a blocked GUI thread would show one gap as long as the job; allow scheduler noise
    assert len(ticks) > 0.3 * elapsed / 0.010 and max(gaps) < 0.25


def test_cancel_after_the_worker_finished_is_still_reported_once(runner, qtbot):
    """The result is already on its way to the GUI thread when the user cancels: dropped, and 'cancelled'."""
    done = threading.Event()

    def quick(*, reporter):
        done.set()
        return 1

    applied, cancelled = [], []
    runner.cancelled.connect(cancelled.append)
    runner.start(quick, name="quick", on_result=applied.append)
    assert done.wait(5) and runner.wait(5000)     # the worker has returned; its result is queued
    runner.cancel()
    qtbot.waitUntil(lambda: cancelled == ["quick"], timeout=3000)
    qtbot.wait(50)
    assert applied == [] and cancelled == ["quick"] and not runner.busy


def affinity_of_job(*, reporter):
    cores = os.sched_getaffinity(0)
    reporter.update(0.5, "running")
    time.sleep(0.2)  # the GUI thread handles the progress meanwhile
    return cores


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs per-thread processor affinity and two processors")
def test_the_gui_thread_shares_the_jobs_core_only_while_jobs_run(runner, qtbot):
    """GUI thread and job threads share one processor while a job runs (on two cores they trade the GIL badly:
    Run all on the room sample stalled the GUI 60-160 ms, 24-26 ms sharing one), and the GUI thread gets its
    own processors back when the jobs are over."""
    before = os.sched_getaffinity(0)
    during, seen = [], []
    runner.progress.connect(lambda f, m: during.append(os.sched_getaffinity(0)))
    with qtbot.waitSignal(runner.finished, timeout=5000):
        runner.start(affinity_of_job, on_result=seen.append)
    job_cores = seen[0]
    assert len(job_cores) == 1 and during and during[0] == job_cores
    qtbot.waitUntil(lambda: not runner.busy, timeout=2000)
    assert os.sched_getaffinity(0) == before


def _lose_a_worker(*, reporter):
    """A job whose process pool loses its worker (it exits at once, as one the system kills for memory does)."""
    import concurrent.futures as cf
    import multiprocessing

    with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver")) as pool:
        return pool.submit(os._exit, 9).result()


def test_a_worker_process_that_dies_is_said_in_words(runner, qtbot):
    """A multi-view step on the real fisheye2 images whose worker died showed only "BrokenProcessPool: A process in
    the process pool was terminated abruptly while the future was running or pending"."""
    with qtbot.waitSignal(runner.failed, timeout=60000) as failed:
        runner.start(_lose_a_worker, name="Multi-view")
    message = failed.args[0]
    assert message.startswith("Multi-view stopped: one of its worker processes ended abruptly"), message
    assert "memory" in message and "run it again" in message, message

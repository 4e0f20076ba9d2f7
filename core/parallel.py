"""One executor for the parallel work of a reconstruction: feature extraction and pair matching as tasks.

A task is a module-level function and a tuple of indices into a table of inputs (images, features); the
function gets the referenced entries as its arguments. :meth:`Executor.map` returns the results in the order of
the tasks, however they finished, so a parallel run equals the serial one for the same seed (each task is
deterministic; the reduction is by task index). Three engines behind one interface:

- :class:`SerialExecutor`: in this process (``--jobs 1``);
- :class:`ProcessExecutor`: local worker processes (``--jobs N``, by default one per core of the process's
  affinity; the workers start from a fork server, not by forking a threaded GUI process, and take back every
  core of the affinity recorded when the executor was made: :func:`default_executor` is made on the GUI thread
  before its job threads are pinned to one core, :mod:`app.job_runner`);
- :class:`DaskExecutor`: a Dask distributed cluster (``--scheduler ADDRESS``; the table is scattered to the
  workers once, each task then fetches only its entries). Dask is the scheduler; nothing here schedules.

Progress goes to a :class:`core.jobs.Reporter` as tasks finish ("12 done, 93 left"); ``check_cancelled`` is
polled while waiting, and a cancel drops the tasks not yet started (those running finish on their own and their
results are discarded). The global bundle adjustment is no task: it stays in the calling process.
"""

from __future__ import annotations

import abc
import atexit
import concurrent.futures as cf
import multiprocessing
import os
import signal
import threading
from typing import Any, Callable, Sequence

from core.errors import InputError
from core.jobs import NULL_REPORTER, Reporter

#: seconds between two polls of ``check_cancelled`` while tasks run
POLL_SECONDS = 0.1

Task = tuple[int, ...]

#: modules the fork server imports once, so that each worker forked from it starts with them; not ``__main__``
#: (Python's default), whose top level (a script, the app) must not run again in the server
FORKSERVER_PRELOAD = ("numpy", "cv2", "core.features.points", "core.pipeline.multi_view.sequence_project",
                      "core.viewfield.joint")


#: the thread counts of the linear-algebra libraries numpy and scipy load (OpenBLAS, MKL, OpenMP)
NUMERIC_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def one_numeric_thread_per_process() -> None:
    """Let the linear algebra of this process, and of the workers it starts, run on one thread.

    The dense problems here are small (a reduced camera system of a few hundred rows, 3 x 3 to 9 x 9 blocks), so
    threaded BLAS gains nothing on them, and on a busy machine its spinning threads make them slower by two orders
    of magnitude (a 158 x 158 Cholesky with a product: 0.75 ms on one thread, 157 ms median with OpenBLAS's
    default threads, at a load average of 13 on 2 cores). The parallel work is the executor's processes instead.
    The results then no longer depend on the machine's core count (threaded BLAS sums in another order). It sets
    each variable of :data:`NUMERIC_THREAD_VARIABLES` that the user has not set to 1, and takes effect only when
    called before numpy is first imported (the command line's entry point does; so do the workers, which inherit
    the environment)."""
    for name in NUMERIC_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


def available_cores() -> set[int]:
    """The processors this thread may run on (all of ``os.cpu_count()`` where affinity is unknown)."""
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set(range(os.cpu_count() or 1))


def _describe(done: int, total: int, label: str) -> str:
    return f"{label}: {done} done, {total - done} left"


class Executor(abc.ABC):
    """Runs ``fn(*[table[k] for k in task])`` for each task (:meth:`map`); subclasses say where."""

    #: how many tasks run at once
    workers: int = 1

    def map(self, fn: Callable, tasks: Sequence[Task], table: Sequence[Any], reporter: Reporter = NULL_REPORTER,
            label: str = "tasks") -> list:
        """The results of ``fn`` over ``tasks`` (tuples of indices into ``table``), in the order of the tasks.
        Progress after each finished task ("<label>: d done, l left"); a :class:`core.jobs.Cancelled` from
        ``reporter.check_cancelled`` stops the work (tasks not started are dropped) and is raised; a task's
        exception is raised as it is."""
        tasks = [tuple(int(k) for k in t) for t in tasks]
        for t in tasks:
            if any(not 0 <= k < len(table) for k in t):
                raise InputError(f"{label}: task {t} refers outside the table of {len(table)} entries")
        reporter.check_cancelled()
        if not tasks:
            return []
        return self._run(fn, tasks, table, reporter, label)

    @abc.abstractmethod
    def _run(self, fn, tasks, table, reporter, label) -> list:
        """The results of the checked, non-empty ``tasks`` in their order."""

    def close(self) -> None:
        """Release the workers (a closed executor may be used again: it starts them anew)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(workers={self.workers})"


class SerialExecutor(Executor):
    """Every task in the calling process, in order."""

    def _run(self, fn, tasks, table, reporter, label) -> list:
        out = []
        for done, t in enumerate(tasks):
            reporter.check_cancelled()
            reporter.update(done / len(tasks), _describe(done, len(tasks), label))
            out.append(fn(*(table[k] for k in t)))
        reporter.update(1.0, _describe(len(tasks), len(tasks), label))
        return out


def _wait_all(futures: list, reporter: Reporter, label: str, cancel: Callable[[], None]) -> list:
    """Results of ``futures`` (concurrent.futures or Dask) in their order, polling cancellation; ``cancel`` drops
    the unfinished ones when waiting stops early (a cancel, a failed task). Of several failed tasks, the first in
    the table's order is raised, as the serial executor would (it is raised once every task before it is done)."""
    pending = set(range(len(futures)))
    out: list = [None] * len(futures)
    failures: dict[int, BaseException] = {}
    total = len(futures)
    reporter.update(0.0, _describe(0, total, label))
    try:
        while pending:
            reporter.check_cancelled()
            finished = [k for k in pending if futures[k].done()]
            if not finished:
                _sleep_on(futures, pending)
                continue
            for k in sorted(finished):
                try:
                    out[k] = futures[k].result()
                except Exception as exc:        # noqa: BLE001 - raised below, in the table's order
                    failures[k] = exc
                pending.discard(k)
            if failures and not any(j < min(failures) for j in pending):
                raise failures[min(failures)]
            reporter.update((total - len(pending)) / total, _describe(total - len(pending), total, label))
    except BaseException:
        cancel()
        raise
    return out


def _sleep_on(futures: list, pending: set[int]) -> None:
    first = futures[next(iter(pending))]
    if isinstance(first, cf.Future):
        cf.wait([futures[k] for k in pending], timeout=POLL_SECONDS, return_when=cf.FIRST_COMPLETED)
    else:
        threading.Event().wait(POLL_SECONDS / 4)


def _worker_start(cores: frozenset[int]) -> None:
    """A worker process takes the cores recorded by its executor (a pinned job thread's fork server would give
    it one), runs OpenCV on one thread (the processes are the parallelism) and leaves Ctrl+C to the calling process,
    which stops the work (a terminal sends it to every process of its group)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if cores and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, cores)
        except OSError:
            pass
    try:
        import cv2
        cv2.setNumThreads(1)
    except ImportError:
        pass


class ProcessExecutor(Executor):
    """Local worker processes (started on first use, kept for the next maps; :meth:`close` ends them).

    jobs: the number of processes, None: one per core of ``cores``; cores: the processors the workers run on,
    None: those of the calling thread now."""

    def __init__(self, jobs: int | None = None, cores: set[int] | None = None) -> None:
        self.cores = frozenset(available_cores() if cores is None else cores)
        if jobs is None:
            jobs = len(self.cores)
        if not (isinstance(jobs, int) and not isinstance(jobs, bool) and jobs >= 1):
            raise InputError(f"jobs must be an integer >= 1, got {jobs!r}")
        self.workers = jobs
        self._pool: cf.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def _get_pool(self) -> cf.ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                context = multiprocessing.get_context("forkserver")
                context.set_forkserver_preload(list(FORKSERVER_PRELOAD))   # (ignored once the server runs)
                self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=context, initializer=_worker_start,
                                                    initargs=(self.cores,))
            return self._pool

    def _run(self, fn, tasks, table, reporter, label) -> list:
        pool = self._get_pool()
        futures = [pool.submit(fn, *(table[k] for k in t)) for t in tasks]

        def cancel() -> None:
            for f in futures:
                f.cancel()

        try:
            return _wait_all(futures, reporter, label, cancel)
        except cf.process.BrokenProcessPool:
            self.close()
            raise

    def worker_pids(self) -> list[int]:
        """The process ids of the running workers (none before the first map or after :meth:`close`)."""
        with self._lock:
            return [] if self._pool is None else sorted(self._pool._processes or {})

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(Executor):
    """The tasks on a Dask distributed cluster: ``address`` of its scheduler ("tcp://host:8786") or a
    ``distributed.Client`` (then not closed here)."""

    def __init__(self, address) -> None:
        try:
            from distributed import Client
        except ImportError as exc:
            raise InputError(f"--scheduler needs dask.distributed (pip install 'omnisfm[cluster]'): {exc}") from None
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout="10s"), True
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"scheduler {address}: cannot connect ({exc})") from None
        self.workers = max(1, sum(self.client.nthreads().values()))

    def _run(self, fn, tasks, table, reporter, label) -> list:
        used = sorted({k for t in tasks for k in t})
        scattered = dict(zip(used, self.client.scatter([table[k] for k in used])))
        futures = [self.client.submit(fn, *(scattered[k] for k in t), pure=False) for t in tasks]

        def cancel() -> None:
            self.client.cancel(futures)

        try:
            return _wait_all(futures, reporter, label, cancel)
        finally:
            self.client.cancel(list(scattered.values()))

    def close(self) -> None:
        if self._own:
            self.client.close()

    def __repr__(self) -> str:
        return f"DaskExecutor({self.client.scheduler.address}, workers={self.workers})"


def make_executor(jobs: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor of ``--jobs`` / ``--scheduler``: Dask at ``scheduler`` when given (``jobs`` must then be None),
    else in this process for jobs = 1, else ``jobs`` local processes (None: one per core)."""
    if scheduler is not None:
        if jobs is not None:
            raise InputError(f"--jobs {jobs} and --scheduler {scheduler}: the cluster's workers are the jobs; give "
                             f"one of them")
        return DaskExecutor(scheduler)
    if jobs is not None and not (isinstance(jobs, int) and not isinstance(jobs, bool) and jobs >= 1):
        raise InputError(f"--jobs must be an integer >= 1, got {jobs!r}")
    if jobs == 1 or (jobs is None and len(available_cores()) == 1):
        return SerialExecutor()
    return ProcessExecutor(jobs)


_DEFAULT: dict[str, Executor] = {}
_DEFAULT_LOCK = threading.Lock()


def default_executor() -> Executor:
    """The process-wide local executor (one process per core of the affinity at its first call), used when a
    caller names none; the app makes it on the GUI thread (:mod:`app.job_runner`)."""
    with _DEFAULT_LOCK:
        if "local" not in _DEFAULT:
            _DEFAULT["local"] = make_executor()
        return _DEFAULT["local"]


@atexit.register
def _close_default_executor() -> None:
    """End the workers of :func:`default_executor` at interpreter exit, before the modules are torn down.

    Left to the teardown, the pool would be collected after ``concurrent.futures.process`` lost its globals
    whenever this module outlives it (a pytest-xdist worker, a daemon thread holding it), and Python printed
    "Exception ignored in ... weakref_cb: 'NoneType' object has no attribute 'util'" on the way out."""
    with _DEFAULT_LOCK:
        executor = _DEFAULT.pop("local", None)
    if executor is not None:
        executor.close()


__all__ = ["DaskExecutor", "Executor", "NUMERIC_THREAD_VARIABLES", "ProcessExecutor", "SerialExecutor", "available_cores",
           "one_numeric_thread_per_process",
           "default_executor", "make_executor"]

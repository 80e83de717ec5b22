"""Executing the runs: rtht's own worker pool (one process per core over a pipe each,
forkserver, own process group, ``PR_SET_PDEATHSIG``) or a Dask scheduler, with SIGINT/SIGTERM
stopping the sweep and the rows of the runs that ended kept.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rtht.sweep.spec import RunTask, SweepError
from rtht.sweep.task import failed_row, remove_run_tmp, run_task

if TYPE_CHECKING:
    from multiprocessing.context import SpawnContext

# --- executing --------------------------------------------------------------------------------

#: Seconds the runs in progress get to stop cleanly (their logs closed, their rows sent) after
#: a SIGINT or SIGTERM, and a worker told to exit gets to do so, before they are killed.
STOP_GRACE_S = 10.0
EXIT_GRACE_S = 5.0
_WAIT_S = 0.5  # the executors look at the stop flag at least this often
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class WorkerDied(RuntimeError):
    """The pool process running a run died under it (a signal, the OOM killer, a crash)."""


class RowsNotSaved(OSError):
    """A row could not be written (a full disk): the sweep stops; ``safe`` rows are in
    ``path``."""

    def __init__(self, path: Path, exc: OSError, safe: int) -> None:
        super().__init__(exc.errno, exc.strerror or str(exc))
        self.path, self.safe = path, safe


class StopSignals:
    """SIGINT and SIGTERM during a sweep set a flag that the executors check between waits,
    so no exception lands in the middle of writing a row. With ``forward`` (the runs go in
    this process) a SIGTERM is passed on as a SIGINT, which :func:`rtht.runner.run_fast` takes
    to stop its run cleanly. Outside the main thread it installs nothing."""

    def __init__(self, forward: bool = False) -> None:
        self.forward = forward
        self.signum: int | None = None
        self.count = 0
        self._old: dict[int, Any] = {}

    @property
    def name(self) -> str | None:
        return signal.Signals(self.signum).name if self.signum is not None else None

    def request(self, signum: int) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum

    def _handler(self, signum: int, frame: object) -> None:
        self.request(signum)
        if self.forward and signum == signal.SIGTERM:
            os.kill(os.getpid(), signal.SIGINT)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def _pool_context() -> SpawnContext:
    import multiprocessing as mp

    # Not fork: the parent has threads (the progress bar's), and a forked lock may be held.
    # Not forkserver: its workers are the forkserver's children, and each holds the pipe whose
    # closing would end the forkserver, so neither goes when a SIGKILLed parent does. Spawned
    # workers are the parent's own children, and PR_SET_PDEATHSIG ties them to it.
    return mp.get_context("spawn")


def execute(
    tasks: Sequence[RunTask],
    on_row: Callable[[dict[str, Any]], None],
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    stop: StopSignals | None = None,
    tmp_dir: str | None = None,
) -> None:
    """Run every task, calling ``on_row`` with each row as it is done (in the order they
    finish): on a Dask scheduler at ``scheduler``, in this process (``workers`` 1), or on a
    local pool of ``workers`` processes (default: every CPU). It returns early, with the rows
    done, once ``stop`` has a signal; an exception from ``on_row`` stops it and propagates.
    Temporary logs go to ``tmp_dir``."""
    stop = stop or StopSignals()
    if scheduler is not None:
        _execute_dask(tasks, on_row, scheduler, stop)
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(tasks) <= 1:
        for t in tasks:
            if stop.signum is not None:
                return
            row = run_task(t, tmp_dir)
            if row.get("fault") == "command.stop":  # a SIGINT, which run_fast took for its run
                stop.request(signal.SIGINT)
            on_row(row)
        return
    _execute_pool(tasks, on_row, workers, stop, tmp_dir)


#: One BLAS/OpenMP thread a worker (unless the environment says otherwise), as Dask's nanny
#: sets for its workers: the runs' matrices are tiny, and OpenBLAS's threads spin, so two
#: workers with a thread per core each ran 2.7 times slower than one (measured, 2 cores).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _starting_workers() -> Iterator[None]:
    """The conditions a worker process is started in, for the block: the
    :data:`WORKER_ENV` threads, and SIGINT ignored. A process started meanwhile inherits SIG_IGN
    and keeps it from its first instruction (Python installs its own handler only over SIG_DFL),
    so a Ctrl-C while a worker is still importing cannot kill it."""
    env = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(env)
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        yield
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
        for k in env:
            os.environ.pop(k, None)


def _exit_now(signum: int, frame: object) -> None:
    """A worker's SIGTERM (its parent's stop, or the parent's death via PR_SET_PDEATHSIG):
    remove the run's temporary log, then go at once."""
    remove_run_tmp()
    os._exit(128 + signum)


def _worker_setup(parent: int) -> None:
    """A pool worker: its own process group (the parent decides what a terminal's Ctrl-C does
    to a run, and kills the group at the end); SIGINT ignored between runs (run_fast's own
    handler stops a run on it, cleanly); SIGTERM exits at once, removing the run's temporary
    log; and the kernel sends that SIGTERM when the process that started this one dies
    (PR_SET_PDEATHSIG), so a SIGKILLed sweep leaves no worker running."""
    import ctypes

    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_now)
    with contextlib.suppress(OSError, AttributeError):  # Linux only
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:  # it died before the prctl: no signal will come
        os._exit(128 + signal.SIGTERM)


def _worker_main(conn: Any, tmp_dir: str | None, parent: int) -> None:
    """A pool worker's loop: a task from the pipe, its row back; it ends on None or when the
    parent's end of the pipe closes (the parent is gone)."""
    _worker_setup(parent)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            break
        if task is None:
            break
        row = run_task(task, tmp_dir)
        try:
            conn.send(row)
        except OSError:
            break


def death_text(exitcode: int | None) -> str:
    """Why a worker process ended, for its run's error."""
    if exitcode is None:
        return "the worker process running it closed its pipe and did not exit"
    if exitcode < 0:
        name = signal.Signals(-exitcode).name if -exitcode in signal.valid_signals() else ""
        why = " (the OOM killer, or kill -9)" if exitcode == -signal.SIGKILL else ""
        return f"the worker process running it was killed by {name or -exitcode}{why}"
    return f"the worker process running it exited with code {exitcode}"


@dataclass(eq=False)
class _Worker:
    proc: Any
    conn: Any
    task: RunTask | None = None


class _Pool:
    """``rtht sweep``'s local processes: each takes one run at a time over its own pipe, so
    the parent knows which run a dead worker had (concurrent.futures' pool fails every run in
    flight and stops every worker when one dies), can stop or kill any of them, and makes no
    POSIX semaphore (a killed parent leaves none in /dev/shm)."""

    def __init__(self, tmp_dir: str | None) -> None:
        self.ctx = _pool_context()
        self.tmp_dir = tmp_dir
        self.workers: list[_Worker] = []

    def start(self) -> _Worker:
        parent, child = self.ctx.Pipe(duplex=True)
        with _starting_workers():
            proc = self.ctx.Process(
                target=_worker_main,
                args=(child, self.tmp_dir, os.getpid()),
                name="rtht-sweep-worker",
            )
            proc.daemon = True
            proc.start()
        child.close()
        w = _Worker(proc, parent)
        self.workers.append(w)
        return w

    def busy(self) -> list[_Worker]:
        return [w for w in self.workers if w.task is not None]

    def give(self, w: _Worker, task: RunTask) -> bool:
        try:
            w.conn.send(task)
        except OSError:  # died before taking it: the run stays queued, the sentinel tells
            return False
        w.task = task
        return True

    def events(self, timeout: float) -> list[tuple[_Worker, dict[str, Any] | None]]:
        """(worker, its row) for each worker that sent a row, (worker, None) for each that
        died, within ``timeout`` s. A dead worker is removed from the pool (its run's
        temporary folder too)."""
        from multiprocessing.connection import wait

        handles = [h for w in self.workers for h in (w.conn, w.proc.sentinel)]
        ready = set(wait(handles, timeout)) if handles else set()
        out: list[tuple[_Worker, dict[str, Any] | None]] = []
        for w in list(self.workers):
            if w.conn not in ready and w.proc.sentinel not in ready:
                continue
            row = None
            with contextlib.suppress(EOFError, OSError):
                if w.conn.poll():
                    row = w.conn.recv()
            if row is not None:
                out.append((w, row))
                continue
            self._bury(w)
            out.append((w, None))
        return out

    def _bury(self, w: _Worker) -> None:
        w.proc.join(EXIT_GRACE_S)
        if w.proc.exitcode is None:
            self._kill(w)
        w.conn.close()
        self.workers.remove(w)
        if w.task is not None and w.task.log is None:
            self.remove_tmp(w.task)

    def remove_tmp(self, task: RunTask) -> None:
        root = Path(self.tmp_dir or tempfile.gettempdir())
        for d in root.glob(f"run-{task.run}-*"):
            shutil.rmtree(d, ignore_errors=True)

    @staticmethod
    def _kill(w: _Worker) -> None:
        for kill in (os.killpg, os.kill):  # its group: anything it started goes with it
            with contextlib.suppress(OSError):
                kill(w.proc.pid, signal.SIGKILL)
        w.proc.join(EXIT_GRACE_S)

    def interrupt(self) -> None:
        """Ask each run in progress to stop cleanly (run_fast's SIGINT handler)."""
        for w in self.busy():
            with contextlib.suppress(OSError):
                os.kill(w.proc.pid, signal.SIGINT)

    def close(self) -> None:
        """Every worker gone: SIGTERM (it removes its run's temporary log), then SIGKILL to
        its process group after :data:`EXIT_GRACE_S`."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                os.kill(w.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + EXIT_GRACE_S
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.exitcode is None:
                self._kill(w)
            with contextlib.suppress(OSError):  # a grandchild left in its group
                os.killpg(w.proc.pid, signal.SIGKILL)
            w.conn.close()
            if w.task is not None and w.task.log is None:
                self.remove_tmp(w.task)
        self.workers.clear()


def _execute_pool(
    tasks: Sequence[RunTask],
    on_row: Callable,
    workers: int,
    stop: StopSignals,
    tmp_dir: str | None,
) -> None:
    """The runs on a :class:`_Pool`. A worker that dies loses only its own run, which is an
    error row naming the cause; a new worker takes its place and the sweep goes on. A signal
    stops the runs in progress cleanly (their rows are written), within
    :data:`STOP_GRACE_S`; a second signal, or an error, kills them at once."""
    queue = deque(tasks)
    pool = _Pool(tmp_dir)
    idle_deaths = 0
    try:
        for _ in range(min(workers, len(tasks))):
            pool.start()
        while stop.signum is None and (queue or pool.busy()):
            for w in pool.workers:
                if w.task is None and queue and pool.give(w, queue[0]):
                    queue.popleft()
            for w, row in pool.events(_WAIT_S):
                task, w.task = w.task, None
                if row is None:  # the worker died
                    if task is None:
                        idle_deaths += 1
                        if idle_deaths > 2 * workers + 2:
                            raise SweepError(
                                f"the sweep's worker processes keep dying before a run "
                                f"({death_text(w.proc.exitcode)})"
                            )
                    else:
                        row = failed_row(task, WorkerDied(death_text(w.proc.exitcode)))
                    if queue:
                        pool.start()
                if row is not None:
                    on_row(row)
        if stop.signum is not None and pool.busy():
            pool.interrupt()
            deadline = time.monotonic() + STOP_GRACE_S
            while pool.busy() and stop.count < 2 and time.monotonic() < deadline:
                for w, row in pool.events(_WAIT_S):
                    w.task = None
                    if row is not None:
                        on_row(row)
    finally:
        pool.close()


def _execute_dask(
    tasks: Sequence[RunTask], on_row: Callable, scheduler: str, stop: StopSignals
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - a dependency
        raise SweepError("--scheduler needs the distributed package") from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    with client:
        futures = client.map(
            run_task, list(tasks), pure=False, key=[f"rtht-run-{t.run}-{id(t)}" for t in tasks]
        )
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        done = as_completed(futures)
        try:
            while not done.is_empty() and stop.signum is None:
                if not done.has_ready():
                    time.sleep(0.05)
                    continue
                for fut in done.next_batch(block=False):
                    try:
                        row = fut.result()
                    except Exception as exc:  # KilledWorker, a worker without rtht, ...
                        row = failed_row(by_key[fut.key], exc)
                    on_row(row)
                    fut.release()
        finally:
            client.cancel(futures)

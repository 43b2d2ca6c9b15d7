"""Where a batch's tasks run: in this process, in a local process pool, or on a Dask cluster.

Every engine takes tasks from the driver's queue (:class:`TaskSource`: ``popleft`` while it
is true), keeps a bounded number in flight (so neither the driver nor
a scheduler ever holds the whole run), and yields each task with its
:class:`~giirs.batch.work.TaskReport` or with the exception that ended it. A task that died
with its worker comes back as :class:`WorkerDied`; the driver (``giirs.batch.run``) decides
whether to run it again or split it.

- :class:`InlineEngine`: ``--workers 1``, the tasks run in this process, one file at a time.
- :class:`PoolEngine`: the local default, one process per worker
  (:class:`concurrent.futures.ProcessPoolExecutor`). A worker killed midway breaks the whole
  pool (every task in flight fails with it); the engine starts a new pool and the driver runs
  those tasks again.
- :class:`DaskEngine`: ``--scheduler tcp://HOST:PORT``, an existing ``dask.distributed``
  cluster. The scheduler itself moves a dead worker's tasks to another worker (up to its
  ``distributed.scheduler.allowed-failures``, 3 by default) before reporting ``KilledWorker``.

Why the pool and not a Dask ``LocalCluster`` by default: ``benchmarks/bench_batch.py`` (see
``docs/batch.md``) measures both; the cluster costs seconds to start and stop and a few
milliseconds per task, the pool a fraction of a second, for the same throughput.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from giirs.batch.work import FileOutcome, Task, TaskReport, run_task

__all__ = ["DaskEngine", "EngineError", "InlineEngine", "PoolEngine", "WorkerDied"]

#: Tasks kept in flight per worker: one running and one queued, so a worker never waits for
#: the driver, and a lost pool or worker takes few tasks with it.
IN_FLIGHT_PER_WORKER = 2

Outcome = TaskReport | BaseException


class TaskSource(Protocol):
    """Where an engine takes its tasks: true while there are more (a deque will do)."""

    def __bool__(self) -> bool: ...

    def popleft(self) -> Task: ...


class WorkerDied(RuntimeError):
    """The process running a task ended without finishing it (killed, out of memory)."""


class EngineError(ValueError):
    """An engine that cannot be used: Dask not installed, a scheduler that does not answer."""


class InlineEngine:
    """Run the tasks in this process, in order (``on_file`` is called after every file)."""

    name = "inline"

    def __init__(self, on_file: Callable[[FileOutcome], None] | None = None) -> None:
        self.workers = 1
        self.on_file = on_file

    def run(self, queue: TaskSource) -> Iterator[tuple[Task, Outcome]]:
        while queue:
            task = queue.popleft()
            try:
                outcome: Outcome = run_task(task, self.on_file)
            except Exception as exc:  # a task's own bug or a full disk: the driver decides
                outcome = exc
            yield task, outcome

    def close(self) -> None:
        pass


class PoolEngine:
    """One local process per worker; a broken pool is replaced and its tasks reported."""

    name = "process pool"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None

    def _executor(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(self.workers)
        return self._pool

    def run(self, queue: TaskSource) -> Iterator[tuple[Task, Outcome]]:
        window = IN_FLIGHT_PER_WORKER * self.workers
        running: dict[cf.Future[TaskReport], Task] = {}
        while queue or running:
            while queue and len(running) < window:
                task = queue.popleft()
                running[self._executor().submit(run_task, task)] = task
            done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            broken = False
            for future in done:
                task = running.pop(future)
                try:
                    yield task, future.result()
                except BrokenProcessPool:
                    broken = True
                    yield task, WorkerDied("a worker process ended abruptly (killed, or out "
                                           "of memory)")
                except Exception as exc:
                    yield task, exc
            if broken:  # every task still in the old pool is lost with it
                for future, task in list(running.items()):
                    future.cancel()
                    yield task, WorkerDied("lost with a broken process pool")
                running.clear()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskEngine:
    """Tasks on a ``dask.distributed`` cluster, each worker reading and writing its own files.

    Parameters
    ----------
    address : str
        The scheduler, e.g. ``tcp://10.0.0.5:8786``.
    client : distributed.Client, optional
        Use this client instead of connecting (it is not closed by :meth:`close`).
    """

    name = "dask"

    def __init__(self, address: str | None = None, client: Any = None) -> None:
        try:
            from distributed import Client
        except ImportError as exc:
            raise EngineError("--scheduler needs dask.distributed: pip install "
                              "'giirs[dask]'") from exc
        self._own = client is None
        try:
            self.client = client if client is not None else Client(address,
                                                                   set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise EngineError(f"{address}: no Dask scheduler answers there ({exc})") from exc
        # A cluster with no worker yet still takes tasks (they wait for workers to join).
        self.workers = max(1, sum(self.client.nthreads().values()))

    def run(self, queue: TaskSource) -> Iterator[tuple[Task, Outcome]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        attempt = collections.Counter()

        def submit(task: Task) -> Any:
            attempt[task.index] += 1
            # pure=False and a key per attempt: a task run again is a new task to Dask
            return self.client.submit(run_task, task, pure=False,
                                      key=f"giirs-{task.run}-{task.index}-{attempt[task.index]}")

        window = IN_FLIGHT_PER_WORKER * self.workers
        running: dict[Any, Task] = {}
        pending = as_completed(loop=self.client.loop)  # this client's, not a default one
        while queue or running:
            while queue and len(running) < window:
                task = queue.popleft()
                future = submit(task)
                running[future] = task
                pending.add(future)
            future = next(pending)
            task = running.pop(future)
            try:
                outcome: Outcome = future.result()
            except KilledWorker as exc:
                outcome = WorkerDied(f"its workers died processing it ({exc})")
            except Exception as exc:
                outcome = exc
            future.release()
            yield task, outcome

    def close(self) -> None:
        if self._own:
            self.client.close()

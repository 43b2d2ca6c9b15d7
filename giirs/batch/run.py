"""The batch driver: what to do, in which chunks, on which engine, and what became of it.

:func:`run_batch` takes the input files, skips those whose result is already complete in the
output folder (resume), cuts the rest into tasks, runs them on an engine
(:mod:`giirs.batch.engines`), runs again the tasks whose worker died (splitting them into one
task per file, so one file that kills its worker cannot take others with it), merges the
results table (:func:`giirs.batch.table.merge`) and reports counts, failures and throughput.

Resume: an input is complete when the table holds a record of it (any status the pipeline
gives: ``ok``, ``no_star``, ``not_recognised``, ``rejected``, ``error``) made with the same
configuration, and its ``<name>.result.json`` exists. Inputs that gave no record (``invalid``,
a reader's ``error``), never finished, or were made with another configuration are done
again; ``force`` does all again.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import math
import os
import secrets
import time
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from giirs.batch import table as results
from giirs.batch.engines import DaskEngine, InlineEngine, PoolEngine, WorkerDied
from giirs.batch.names import input_key, names_folder
from giirs.batch.work import Task, TaskReport, outcome_rows
from giirs.outputs import prepare_output_folder, remove_stale_temporaries
from giirs.pipeline import PipelineConfig

__all__ = ["BatchReport", "OutputNameWarning", "config_digest", "default_chunk",
           "process_files", "run_batch"]

#: Largest number of files per task: ~0.4 s of work at ~25 ms a file, against a few ms per
#: task for the engine and its table part (benchmarks/bench_batch.py measures the overhead).
MAX_CHUNK = 16
#: A task takes this share of the files left per worker (at most MAX_CHUNK): tasks shrink to
#: single files as a run ends, so no worker idles long while another finishes a big task.
TASKS_PER_WORKER = 4
#: Times a task may lose its worker before it is split into one task per file, and a single
#: file before it is given up as an ``error``.
MAX_WORKER_DEATHS = 2
#: On long runs, the driver folds the table's parts into results.parquet this often (s),
#: so a run of months never leaves more than some thousand parts.
MERGE_INTERVAL_S = 600.0
#: Record statuses a rerun does not redo (every status of a result record).
COMPLETE_STATUSES = ("ok", "no_star", "not_recognised", "rejected", "error")


class OutputNameWarning(UserWarning):
    """Two inputs asked for one output name (the same SEQID): one got a hashed name."""


def config_digest(config: PipelineConfig | None) -> str:
    """A short digest of a configuration, stored in every row (resume compares it)."""
    text = json.dumps((config or PipelineConfig()).to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_chunk(n_files: int, workers: int) -> int:
    """Files in the next task when ``n_files`` are left: :data:`MAX_CHUNK`, fewer near the end.

    Guided self-scheduling: the share ``1 / (TASKS_PER_WORKER x workers)`` of what is left,
    so a long run uses full tasks and its last tasks hold one file each.
    """
    return max(1, min(MAX_CHUNK, math.ceil(n_files / (TASKS_PER_WORKER * max(workers, 1)))))


class TaskQueue:
    """The run's tasks, cut from its files as the engine asks (sized by :func:`default_chunk`,
    or ``chunk`` files each); tasks put back (``appendleft``) come first."""

    def __init__(self, files: list[str], make: Any, workers: int, chunk: int | None) -> None:
        self._files, self._make, self._workers, self._chunk = files, make, workers, chunk
        self._next = 0
        self._back: collections.deque[Task] = collections.deque()
        self.made = 0

    def __bool__(self) -> bool:
        return bool(self._back) or self._next < len(self._files)

    def appendleft(self, task: Task) -> None:
        self._back.appendleft(task)

    def popleft(self) -> Task:
        if self._back:
            return self._back.popleft()
        size = self._chunk or default_chunk(len(self._files) - self._next, self._workers)
        files = self._files[self._next:self._next + size]
        self._next += size
        return self.new(files)

    def new(self, files: list[str]) -> Task:
        """A task of ``files`` with the next free index."""
        self.made += 1
        return self._make(self.made - 1, files)


@dataclasses.dataclass
class BatchReport:
    """What a batch did.

    Attributes
    ----------
    run : str
        The run's id (in the ``run`` column of its rows).
    out_dir : Path or None
    engine : str
    workers : int
    chunk : int
        Files in the largest task.
    n_inputs, n_skipped : int
        Inputs given; of them, already complete and skipped.
    statuses : collections.Counter
        Status -> count over the files processed in this run.
    failures : list of (file, status, reason)
        ``invalid`` and ``error`` files of this run.
    warnings : list of str
        Output-name collisions (:class:`OutputNameWarning`).
    wall_seconds : float
        The whole run: start, tasks, merge.
    file_seconds : float
        Sum of the files' own times in the workers (read to written).
    task_seconds : float
        Sum of the tasks' times in the workers (files and table parts).
    cpu_seconds : float
        Sum of the workers' CPU time during their tasks (all their threads).
    start_seconds, merge_seconds : float
        Of ``wall_seconds``: before the first task was handed out (inputs, clean-up, resume,
        engine) and merging the table (a run's fixed costs, the rest scales with its files).
    tail_seconds : float
        Worker time idle at the end of the run: for each worker, from its last task's end to
        the last task's end anywhere (the last tasks cannot be shared out).
    retried : int
        Tasks run again after their worker died.
    table : pandas.DataFrame or None
        The merged table of the folder (all runs), or this run's rows without ``out_dir``.
    """

    run: str
    out_dir: Path | None
    engine: str
    workers: int
    chunk: int
    n_inputs: int
    n_skipped: int
    statuses: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    failures: list[tuple[str, str, str]] = dataclasses.field(default_factory=list)
    warnings: list[str] = dataclasses.field(default_factory=list)
    wall_seconds: float = 0.0
    file_seconds: float = 0.0
    task_seconds: float = 0.0
    cpu_seconds: float = 0.0
    start_seconds: float = 0.0
    merge_seconds: float = 0.0
    tail_seconds: float = 0.0
    retried: int = 0
    table: pd.DataFrame | None = None

    @property
    def n_processed(self) -> int:
        """Files processed in this run."""
        return sum(self.statuses.values())

    @property
    def success_ratio(self) -> float:
        """Share of this run's files with status ``ok`` (NaN when none was processed)."""
        return self.statuses["ok"] / self.n_processed if self.n_processed else math.nan

    @property
    def sequences_per_second(self) -> float:
        """Files processed per second of the whole run."""
        return self.n_processed / self.wall_seconds if self.wall_seconds > 0 else math.nan


def _complete_inputs(out_dir: Path, digest: str) -> set[str]:
    """Inputs whose record in ``out_dir`` is complete for this configuration."""
    table = results.read_results(out_dir, ["name", "status", "has_record", "config"])
    if table.empty:
        return set()
    done = table[table["has_record"].fillna(False).astype(bool)
                 & table["status"].isin(COMPLETE_STATUSES) & (table["config"] == digest)]
    written = {p.name for p in out_dir.iterdir()} if not done.empty else set()
    return {f for f, n in zip(done["file"], done["name"], strict=True)
            if f"{n}.result.json" in written}


def _engine(scheduler: Any, workers: int | None, on_file: Any) -> Any:
    if scheduler is not None:
        if isinstance(scheduler, str):
            return DaskEngine(scheduler)
        return DaskEngine(client=scheduler)
    workers = workers or os.cpu_count() or 1
    return InlineEngine(on_file) if workers <= 1 else PoolEngine(workers)


def run_batch(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str] | None,
    config: PipelineConfig | None = None,
    *,
    record: str = "off",
    workers: int | None = None,
    scheduler: Any = None,
    chunk: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> BatchReport:
    """Process many sequence files on one machine or a Dask cluster, resumably.

    Parameters
    ----------
    paths : iterable of path-like
        Sequence files (see :func:`giirs.batch.find_sequences`); each is identified by its
        resolved path, which every worker must be able to open.
    out_dir : path-like or None
        Output folder (checked and cleaned of dead writers' temporaries first): records,
        recordings, ``results.parquet`` and ``results.csv``. None writes nothing (the rows come
        back in the report).
    config : PipelineConfig, optional
    record : {"off", "summary", "failures", "full"}
        Recording policy for every sequence.
    workers : int, optional
        Local processes (default one per core; 1 runs in this process). Ignored with
        ``scheduler``, whose workers are the cluster's.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://HOST:PORT``) or client: run the tasks there.
    chunk : int, optional
        Files per task (default :func:`default_chunk`).
    force : bool
        Process every input again, complete or not.
    progress : bool
        Show a progress bar (tqdm, standard error) when there are several files.

    Returns
    -------
    BatchReport

    Raises
    ------
    giirs.outputs.OutputFolderError
        When ``out_dir`` is a file, cannot be created or is not writable (before any work).
    """
    from tqdm import tqdm

    started = time.perf_counter()
    keys = list(dict.fromkeys(input_key(p) for p in paths))
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        prepare_output_folder(out)
        for folder in (out, results.parts_folder(out), names_folder(out)):
            remove_stale_temporaries(folder)
    digest = config_digest(config)
    done = set() if out is None or force else _complete_inputs(out, digest)
    todo = [k for k in keys if k not in done]
    run = time.strftime("%Y%m%dT%H%M%S") + "-" + secrets.token_hex(3)
    bar = tqdm(total=len(todo), unit="seq", disable=not progress or len(todo) < 2)
    engine = _engine(scheduler, workers, lambda outcome: bar.update())
    config_dict = config.to_dict() if config is not None else None

    def task(index: int, files: list[str]) -> Task:
        return Task(index, tuple(files), None if out is None else str(out), config_dict, record,
                    run, digest)

    queue = TaskQueue(todo, task, engine.workers, chunk)
    size = chunk or default_chunk(len(todo), engine.workers)
    report = BatchReport(run, out, engine.name, engine.workers, size, len(keys), len(done))
    deaths: collections.Counter[int] = collections.Counter()
    rows: list[dict[str, Any]] = []
    last_end: dict[tuple[str, int], float] = {}
    last_merge = time.monotonic()
    report.start_seconds = time.perf_counter() - started
    try:
        for item, outcome in engine.run(queue):
            if isinstance(outcome, TaskReport):
                _account(report, outcome, rows)
                where = (outcome.host, outcome.pid)
                last_end[where] = max(last_end.get(where, 0.0), outcome.ended_at)
                if not isinstance(engine, InlineEngine):
                    bar.update(len(outcome.statuses))
            else:
                deaths[item.index] += 1
                if deaths[item.index] < MAX_WORKER_DEATHS:
                    queue.appendleft(item)
                elif len(item.files) > 1:  # one file may be killing its worker: isolate it
                    for f in item.files:
                        queue.appendleft(queue.new([f]))
                else:
                    _give_up(report, item, outcome, rows)
                report.retried += 1
            if out is not None and time.monotonic() - last_merge > MERGE_INTERVAL_S:
                t0 = time.perf_counter()
                results.merge(out)
                report.merge_seconds += time.perf_counter() - t0
                last_merge = time.monotonic()
    finally:
        bar.close()
        engine.close()
    if last_end:
        report.tail_seconds = sum(max(last_end.values()) - t for t in last_end.values())
    if out is not None:
        t0 = time.perf_counter()
        report.table = results.merge(out)
        report.merge_seconds += time.perf_counter() - t0
    else:
        report.table = pd.DataFrame(rows, columns=results.SCHEMA.names)
    report.wall_seconds = time.perf_counter() - started
    return report


def _account(report: BatchReport, task_report: TaskReport, rows: list[dict[str, Any]]) -> None:
    report.statuses.update(task_report.statuses)
    report.failures += task_report.failures
    report.warnings += task_report.warnings
    report.file_seconds += task_report.file_seconds
    report.task_seconds += task_report.task_seconds
    report.cpu_seconds += task_report.cpu_seconds
    rows += task_report.rows


def _give_up(report: BatchReport, task: Task, exc: BaseException,
             rows: list[dict[str, Any]]) -> None:
    """A single-file task that kept failing: an ``error`` row for it, written here."""
    from giirs.batch.work import FileOutcome

    kind = "its worker died" if isinstance(exc, WorkerDied) else "it failed"
    reason = (f"{task.files[0]}: {kind} {MAX_WORKER_DEATHS} times processing it "
              f"({type(exc).__name__}: {exc})")
    new = outcome_rows(FileOutcome(task.files[0], "error", reason), task)
    if task.out_dir is not None:
        results.write_part(task.out_dir, new, task.run, task.index)
    else:
        rows += new
    report.statuses["error"] += 1
    report.failures.append((task.files[0], "error", reason))


def process_files(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str] | None,
    config: PipelineConfig | None = None,
    **options: Any,
) -> pd.DataFrame:
    """Process many sequence files; return the table rows of these files.

    :func:`run_batch` (same options), then the rows of ``paths`` from the folder's merged
    table (or this run's rows when ``out_dir`` is None), in the order of ``paths``; an
    :class:`OutputNameWarning` for each pair of inputs that asked for one output name.
    """
    paths = list(paths)
    report = run_batch(paths, out_dir, config, **options)
    for message in report.warnings:
        warnings.warn(message, OutputNameWarning, stacklevel=2)
    order = {k: i for i, k in enumerate(dict.fromkeys(input_key(p) for p in paths))}
    table = report.table
    table = table[table["file"].isin(order)].copy()
    table["_order"] = table["file"].map(order)
    table = table.sort_values(["_order", "star"], kind="stable", na_position="first")
    return table.drop(columns="_order").reset_index(drop=True)

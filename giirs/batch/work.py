"""What a batch worker does: one input file, and one task (a chunk of files) at a time.

A task is small (file names, the output folder, the configuration as plain values) and so is
what it returns (counts, failures, timings): the worker reads its own inputs and writes its
own outputs, so no cube, record or recording goes through the engine. Per file it reads and
validates the sequence, claims its output name (:mod:`giirs.batch.names`), processes it and
records it by policy, and writes ``<name>.result.json``; per task it writes the rows of its
files as one part of the results table (:mod:`giirs.batch.table`), after their records. A
file that breaks the input contract or crashes its reader becomes an ``invalid`` / ``error``
row and the task goes on.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from giirs.batch.names import claim_name, input_key
from giirs.batch.table import failure_rows, result_rows, write_part
from giirs.outputs import write_text
from giirs.pipeline import PipelineConfig, process
from giirs.result import SequenceResult
from giirs.sequence import Sequence, SequenceError, read_sequence, sequence_stem

__all__ = ["FileOutcome", "Task", "TaskReport", "process_file", "process_recorded", "run_task"]


def process_recorded(sequence: Sequence, config: PipelineConfig | None, record: str,
                     out_dir: str | os.PathLike[str], name: str | None = None) -> SequenceResult:
    """Process one sequence and record it by policy into ``<out_dir>/<name>.rrd``.

    ``failures`` is decided here, not in ``viz``: the first run is as cheap as ``summary``
    (its recorder asks the pipeline for no intermediates); a sequence that failed or looks
    anomalous is then run once more with a ``full`` recorder, which stores the first run's
    result (the pipeline is deterministic). Failures are rare, so this costs far less than
    sending every sequence's intermediates to be kept in case.

    Parameters
    ----------
    sequence : Sequence
    config : PipelineConfig or None
    record : {"off", "summary", "failures", "full"}
        Recording policy (``giirs.recorder.POLICY_HELP``).
    out_dir : path-like
        Folder of the recordings.
    name : str, optional
        File name of the recording without ``.rrd`` (default: the SEQID made safe).

    Returns
    -------
    SequenceResult
        The first run's result.
    """
    from viz import make_recorder  # only when recording: the core never needs Rerun

    recorder = make_recorder(record, out_dir, name=name)
    result = process(sequence, config, recorder)
    if getattr(recorder, "wants_full", False):
        # The full file replaces the summary one. Renaming over an existing file makes ext4
        # write the new one out first; the summary is gone for that moment, while the
        # sequence is not complete before its record is written anyway.
        if getattr(recorder, "path", None) is not None:
            recorder.path.unlink(missing_ok=True)
        process(sequence, config, make_recorder("full", out_dir, result=result, name=name))
    return result


@dataclasses.dataclass(frozen=True)
class FileOutcome:
    """What became of one input file.

    Attributes
    ----------
    file : str
        The input's key (resolved path).
    status, reason : str
        The record's, or ``invalid`` / ``error`` for a file that gave no record.
    result : SequenceResult or None
    name : str or None
        Output name (``<name>.result.json``); None when nothing was written.
    recording : str or None
        The recording's file name, when one was written.
    warning : str or None
        The output name the SEQID asked for was another input's (:mod:`giirs.batch.names`).
    date_obs : str or None
    seconds : float
        Wall time of the whole file here: read, process, record, write.
    """

    file: str
    status: str
    reason: str
    result: SequenceResult | None = None
    name: str | None = None
    recording: str | None = None
    warning: str | None = None
    date_obs: str | None = None
    seconds: float = 0.0


def process_file(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None,
    config: PipelineConfig | None = None,
    record: str = "off",
) -> FileOutcome:
    """Read, process and write one sequence (never raises for a bad or crashing input).

    Parameters
    ----------
    path : path-like
        Sequence file (FITS or NPZ).
    out_dir : path-like or None
        Folder for ``<name>.result.json`` (and ``<name>.rrd``), the name claimed there
        (:func:`giirs.batch.names.claim_name`); None writes nothing.
    config : PipelineConfig, optional
    record : {"off", "summary", "failures", "full"}
        Recording policy (:func:`process_recorded`).

    Returns
    -------
    FileOutcome
    """
    started = time.perf_counter()
    key = input_key(path)
    try:
        sequence = read_sequence(key)
    except SequenceError as exc:
        return FileOutcome(key, "invalid", str(exc), seconds=time.perf_counter() - started)
    except Exception as exc:  # a reader's own failure must not end the batch either
        return FileOutcome(key, "error", f"{key}: {type(exc).__name__}: {exc}",
                           seconds=time.perf_counter() - started)
    if out_dir is None:
        result = process(sequence, config)
        return FileOutcome(key, result.status, result.reason, result, date_obs=sequence.date_obs,
                           seconds=time.perf_counter() - started)
    claim = claim_name(out_dir, sequence.seq_id or sequence_stem(key), key)
    warning = None
    if claim.taken_by is not None:
        warning = (f"{key}: SEQID {sequence.seq_id!r} is also that of {claim.taken_by}; "
                   f"its outputs are named {claim.name!r}")
    recording = None
    if record != "off":
        result = process_recorded(sequence, config, record, out_dir, claim.name)
        recording = f"{claim.name}.rrd"
    else:
        result = process(sequence, config)
    write_text(Path(out_dir) / f"{claim.name}.result.json", result.to_json() + "\n")
    return FileOutcome(key, result.status, result.reason, result, claim.name, recording,
                       warning, sequence.date_obs, time.perf_counter() - started)


@dataclasses.dataclass(frozen=True)
class Task:
    """A chunk of input files for one worker.

    Attributes
    ----------
    index : int
        Position of the task in its run (names its table part).
    files : tuple of str
        Input keys (resolved paths, which every worker must see).
    out_dir : str or None
    config : dict or None
        ``PipelineConfig.to_dict()`` (None: the default configuration).
    record : str
        Recording policy.
    run : str
        The run's id (in every row it writes).
    config_digest : str
        Identifies the configuration in the table (resume redoes other configurations).
    """

    index: int
    files: tuple[str, ...]
    out_dir: str | None
    config: dict[str, Any] | None
    record: str
    run: str
    config_digest: str


@dataclasses.dataclass(frozen=True)
class TaskReport:
    """What a task sends back: small, whatever its files held.

    Attributes
    ----------
    index : int
    statuses : tuple of str
        One per file, in order.
    failures : tuple of (file, status, reason)
        The files that ended ``invalid`` or ``error``.
    warnings : tuple of str
    file_seconds : float
        Sum of the files' own wall times (read to written).
    task_seconds : float
        Wall time of the whole task in the worker (the files plus writing the part).
    rows : tuple of dict
        The table rows, only when the task wrote nothing (``out_dir`` None).
    host, pid : str, int
        Where it ran.
    started_at, ended_at : float
        Wall-clock times (``time.time()``) of the task's start and end in the worker.
    cpu_seconds : float
        CPU time of the worker process (all its threads) during the task.
    """

    index: int
    statuses: tuple[str, ...]
    failures: tuple[tuple[str, str, str], ...]
    warnings: tuple[str, ...]
    file_seconds: float
    task_seconds: float
    rows: tuple[dict[str, Any], ...] = ()
    host: str = ""
    pid: int = 0
    started_at: float = 0.0
    ended_at: float = 0.0
    cpu_seconds: float = 0.0


def _config(task: Task) -> PipelineConfig | None:
    return PipelineConfig.from_dict(task.config) if task.config else None


def outcome_rows(outcome: FileOutcome, task: Task) -> list[dict[str, Any]]:
    """The table rows of one outcome, with the task's run-level columns."""
    common = {"date_obs": outcome.date_obs, "file_ms": 1e3 * outcome.seconds,
              "recording": outcome.recording, "config": task.config_digest, "run": task.run,
              "host": socket.gethostname(), "finished_at": dt.datetime.now(dt.UTC)}
    if outcome.result is None:
        return failure_rows(outcome.file, outcome.status, outcome.reason, **common)
    return result_rows(outcome.file, outcome.name, outcome.result, **common)


def run_task(task: Task, on_file: Callable[[FileOutcome], None] | None = None) -> TaskReport:
    """Process a task's files, write their table part, report.

    Parameters
    ----------
    task : Task
    on_file : callable, optional
        Called after each file (progress, when the task runs in the driver's process).

    Returns
    -------
    TaskReport
    """
    started, started_at, cpu = time.perf_counter(), time.time(), time.process_time()
    config = _config(task)
    rows: list[dict[str, Any]] = []
    statuses, failures, warnings = [], [], []
    file_seconds = 0.0
    for path in task.files:
        outcome = process_file(path, task.out_dir, config, task.record)
        rows += outcome_rows(outcome, task)
        statuses.append(outcome.status)
        file_seconds += outcome.seconds
        if outcome.status in ("invalid", "error"):
            failures.append((outcome.file, outcome.status, outcome.reason))
        if outcome.warning:
            warnings.append(outcome.warning)
        if on_file is not None:
            on_file(outcome)
    if task.out_dir is not None:
        write_part(task.out_dir, rows, task.run, task.index)
        rows = []
    return TaskReport(task.index, tuple(statuses), tuple(failures), tuple(warnings),
                      file_seconds, time.perf_counter() - started, tuple(rows),
                      socket.gethostname(), os.getpid(), started_at, time.time(),
                      time.process_time() - cpu)

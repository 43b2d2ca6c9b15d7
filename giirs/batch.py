"""Run the pipeline over many sequence files: one machine by default, one process per core.

Each file is read, processed and written independently (``<out>/<seqid>.result.json``, and a
recording when a policy asks for one), so a crash or a bad file costs only that file. A file
that breaks the input contract (giirs.contract) writes nothing and is reported in the returned
table with status ``invalid`` and the reason; one whose reader fails in an unforeseen way gets
status ``error``. The table has one row per file and is also written as ``<out>/results.csv``.
A run first checks its output folder (giirs.outputs.prepare_output_folder) and removes the
temporaries that killed writers left in it.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from giirs.outputs import atomic_write, prepare_output_folder, remove_stale_temporaries
from giirs.pipeline import PipelineConfig, process
from giirs.result import SequenceResult
from giirs.sequence import Sequence, SequenceError, is_sequence_file, read_sequence

__all__ = ["find_sequences", "process_file", "process_files", "process_recorded"]


def find_sequences(inputs: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Expand files and folders into a sorted list of sequence files (folders: not recursive).

    In a folder, the files whose names end in one of ``giirs.sequence.SEQUENCE_SUFFIXES``
    (hidden files, such as writers' temporaries, left out); a file named directly is taken
    whatever its name.

    Raises
    ------
    FileNotFoundError
        For an input that does not exist.
    """
    found: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found.extend(sorted(
                p for p in path.iterdir()
                if p.is_file() and not p.name.startswith(".") and is_sequence_file(p)
            ))
        elif path.exists():
            found.append(path)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    return found


def _row(path: Path, result: Any = None, error: str = "",
         status: str = "invalid") -> dict[str, Any]:
    row: dict[str, Any] = {"file": str(path), "sequence": None, "status": status,
                           "reason": error, "n_stars": 0, "target": None, "x0": np.nan,
                           "y0": np.nan, "t_ref": np.nan, "residual_rms": np.nan,
                           "flux": np.nan, "method": None, "elapsed_ms": np.nan}
    if result is None:
        return row
    row.update(sequence=result.sequence, status=result.status, reason=result.reason,
               n_stars=len(result.stars), target=result.target,
               elapsed_ms=1e3 * result.extra.get("elapsed_s", np.nan))
    star = result.target_star
    if star is not None:
        row.update(x0=star.fit.x0, y0=star.fit.y0, t_ref=star.fit.t_ref,
                   residual_rms=star.residual_rms, flux=star.flux,
                   method=star.extra.get("method"), catalog_id=star.catalog_id)
    return row


def process_file(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None,
    config: PipelineConfig | None = None,
    record: str = "off",
) -> dict[str, Any]:
    """Read, process and write one sequence; return its summary row (never raises for bad input).

    Parameters
    ----------
    path : path-like
        Sequence file (FITS or NPZ).
    out_dir : path-like or None
        Folder for ``<seqid>.result.json`` (and ``<seqid>.rrd``); None writes nothing.
    config : PipelineConfig, optional
    record : {"off", "summary", "failures", "full"}
        Recording policy (:func:`process_recorded`).
    """
    path = Path(path)
    try:
        sequence = read_sequence(path)
    except SequenceError as exc:
        return _row(path, error=str(exc))
    except Exception as exc:  # a reader's own failure must not end the batch either
        return _row(path, error=f"{path}: {type(exc).__name__}: {exc}", status="error")
    if record != "off" and out_dir is not None:
        result = process_recorded(sequence, config, record, out_dir)
    else:
        result = process(sequence, config)
    if out_dir is not None:
        result.write(out_dir)
    return _row(path, result)


def process_recorded(sequence: Sequence, config: PipelineConfig | None, record: str,
                     out_dir: str | os.PathLike[str]) -> SequenceResult:
    """Process one sequence and record it by policy into ``<out_dir>/<seqid>.rrd``.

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

    Returns
    -------
    SequenceResult
        The first run's result.
    """
    from viz import make_recorder  # only when recording: the core never needs Rerun

    recorder = make_recorder(record, out_dir)
    result = process(sequence, config, recorder)
    if getattr(recorder, "wants_full", False):
        process(sequence, config, make_recorder("full", out_dir, result=result))
    return result


def _work(args: tuple[str, str | None, dict[str, Any] | None, str]) -> dict[str, Any]:
    path, out_dir, config_dict, record = args
    config = PipelineConfig.from_dict(config_dict) if config_dict else None
    return process_file(path, out_dir, config, record)


def process_files(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str] | None,
    config: PipelineConfig | None = None,
    *,
    record: str = "off",
    workers: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Process many sequence files; return (and write to ``<out>/results.csv``) one row each.

    Parameters
    ----------
    paths : iterable of path-like
        Sequence files.
    out_dir : path-like or None
        Output folder (created; temporaries of writers that are gone are removed from it);
        None writes nothing.
    config : PipelineConfig, optional
    record : str
        Recording policy for every sequence.
    workers : int, optional
        Processes to use; default one per core (1 runs in this process).
    progress : bool
        Show a progress bar (tqdm) on standard error.

    Raises
    ------
    giirs.outputs.OutputFolderError
        When ``out_dir`` is a file, cannot be created or is not writable (before any work).
    """
    from tqdm import tqdm

    paths = [Path(p) for p in paths]
    if out_dir is not None:
        prepare_output_folder(out_dir)
        remove_stale_temporaries(out_dir)
    workers = min(workers or os.cpu_count() or 1, max(len(paths), 1))
    config_dict = config.to_dict() if config is not None else None
    jobs = [(str(p), None if out_dir is None else str(out_dir), config_dict, record)
            for p in paths]
    bar = tqdm(total=len(jobs), unit="seq", disable=not progress or len(jobs) < 2)
    rows: list[dict[str, Any]] = []
    try:
        if workers <= 1:
            for job in jobs:
                rows.append(_work(job))
                bar.update()
        else:
            with cf.ProcessPoolExecutor(workers) as pool:
                for row in pool.map(_work, jobs, chunksize=max(1, len(jobs) // (8 * workers))):
                    rows.append(row)
                    bar.update()
    finally:
        bar.close()
    table = pd.DataFrame(rows)
    if out_dir is not None:
        _write_csv(table, Path(out_dir) / "results.csv")
    return table


def _write_csv(table: pd.DataFrame, path: Path) -> None:
    atomic_write(path, lambda tmp: table.to_csv(tmp, index=False))

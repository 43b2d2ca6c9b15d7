"""Run the pipeline over many sequence files: one machine by default, one process per core.

Each file is read, processed and written independently (``<out>/<seqid>.result.json``, and a
recording when a policy asks for one), so a crash or a bad file costs only that file. A file
that cannot be read writes nothing and is reported in the returned table with status
``invalid`` and the reason. The table has one row per file and is also written as
``<out>/results.csv``.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from giirs.outputs import atomic_write
from giirs.pipeline import PipelineConfig, process
from giirs.sequence import SequenceError, read_sequence

__all__ = ["SEQUENCE_SUFFIXES", "find_sequences", "process_file", "process_files"]

SEQUENCE_SUFFIXES: tuple[str, ...] = (".fits", ".fits.fz", ".fit", ".fits.gz", ".npz")


def find_sequences(inputs: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Expand files and folders into a sorted list of sequence files (folders: not recursive).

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
                if p.is_file() and not p.name.startswith(".")
                and p.name.lower().endswith(SEQUENCE_SUFFIXES)
            ))
        elif path.exists():
            found.append(path)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    return found


def _row(path: Path, result: Any = None, error: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {"file": str(path), "sequence": None, "status": "invalid",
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
        Recording policy (see ``viz.make_recorder``).
    """
    path = Path(path)
    try:
        sequence = read_sequence(path)
    except SequenceError as exc:
        return _row(path, error=str(exc))
    recorder = None
    if record != "off" and out_dir is not None:
        from viz import make_recorder  # only when recording: the core never needs Rerun

        # "failures" first runs as cheaply as "summary" and records in full only when needed.
        recorder = make_recorder(record, out_dir, failures_mode="replay")
    result = process(sequence, config, recorder)
    if out_dir is not None:
        result.write(out_dir)
    return _row(path, result)


def _work(args: tuple[str, str | None, dict[str, Any] | None, str]) -> dict[str, Any]:
    path, out_dir, config_dict, record = args
    config = _config_from_dict(config_dict) if config_dict else None
    return process_file(path, out_dir, config, record)


def _config_from_dict(d: dict[str, Any]) -> PipelineConfig:
    from giirs.detection import DetectionConfig
    from giirs.fit import PsfFitConfig

    d = dict(d)
    d["detection"] = DetectionConfig(**d["detection"])
    d["psf"] = PsfFitConfig(**d["psf"])
    if d.get("recognition") is not None:
        from giirs.recognition import RecognitionConfig

        d["recognition"] = RecognitionConfig(**d["recognition"])
    return PipelineConfig(**d)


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
        Output folder (created); None writes nothing.
    config : PipelineConfig, optional
    record : str
        Recording policy for every sequence.
    workers : int, optional
        Processes to use; default one per core (1 runs in this process).
    progress : bool
        Show a progress bar (tqdm) on standard error.
    """
    from tqdm import tqdm

    paths = [Path(p) for p in paths]
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    workers = min(workers or os.cpu_count() or 1, max(len(paths), 1))
    config_dict = dataclasses.asdict(config) if config is not None else None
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

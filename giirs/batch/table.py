"""The results table of a batch: one row per sequence and star, the union of every run.

The per-sequence result records (``<name>.result.json``) are the outputs; the table lists
them. Every batch task writes the rows of the inputs it finished as one *part*, a small
Arrow IPC file ``<out>/.giirs/parts/part-<run>-<task>-<writer>.arrow`` (cheaper than Parquet
to write and read for a few rows, ``docs/batch.md``; the merged table is Parquet), written
under a name unique to its writer and renamed into place, after the records it lists. No writer ever
rewrites another's part, so any number of workers and concurrent batches add rows without
touching each other. :func:`merge` folds the parts into ``<out>/results.parquet`` and
``<out>/results.csv`` (atomic renames) under an exclusive lock of ``<out>/.giirs/lock`` and
only then deletes the parts it folded in; :func:`read_results` takes the same lock shared, so
it always sees every completed row once. A batch merges when it ends (and every
:data:`giirs.batch.run.MERGE_INTERVAL_S` on long runs); the last one to end leaves a table of
every completed sequence, whichever run wrote it.

Rows are keyed by input file (its resolved path): the outcome written last for a file
replaces earlier ones (a ``--force`` rerun, a retried task, two batches given one file), so
no input ever has two outcomes in the table. The schema (:data:`SCHEMA`) is documented in
``docs/batch.md``.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.csv  # noqa: F401  (pa.csv)
import pyarrow.parquet as pq

from giirs.batch.names import STATE_FOLDER
from giirs.outputs import atomic_write, temporary_path

__all__ = ["RESULTS_CSV", "RESULTS_TABLE", "SCHEMA", "failure_rows", "merge", "parts_folder",
           "read_results", "result_rows", "sequence_view", "write_part"]

RESULTS_TABLE = "results.parquet"
RESULTS_CSV = "results.csv"
#: File-name ending of a table part (Arrow IPC file format).
PART_SUFFIX = ".arrow"

#: Columns and types of the table (all nullable but ``file``, ``status``, ``reason``).
SCHEMA = pa.schema([
    pa.field("file", pa.string(), nullable=False),
    pa.field("name", pa.string()),
    pa.field("sequence", pa.string()),
    pa.field("status", pa.string(), nullable=False),
    pa.field("reason", pa.string(), nullable=False),
    pa.field("has_record", pa.bool_()),
    pa.field("star", pa.int32()),
    pa.field("n_stars", pa.int32()),
    pa.field("is_target", pa.bool_()),
    pa.field("catalog_id", pa.string()),
    pa.field("magnitude", pa.float64()),
    pa.field("x0", pa.float64()),
    pa.field("vx", pa.float64()),
    pa.field("y0", pa.float64()),
    pa.field("vy", pa.float64()),
    pa.field("t_ref", pa.float64()),
    pa.field("residual_rms", pa.float64()),
    pa.field("flux", pa.float64()),
    pa.field("method", pa.string()),
    pa.field("psf_sigma", pa.float64()),
    pa.field("psf_sigma_y", pa.float64()),
    pa.field("psf_sigma_err", pa.float64()),
    pa.field("misfit", pa.bool_()),
    pa.field("misfit_p", pa.float64()),
    pa.field("sigma_x0", pa.float64()),
    pa.field("sigma_y0", pa.float64()),
    pa.field("date_obs", pa.string()),
    pa.field("elapsed_ms", pa.float64()),
    pa.field("file_ms", pa.float64()),
    pa.field("recording", pa.string()),
    pa.field("config", pa.string()),
    pa.field("run", pa.string()),
    pa.field("host", pa.string()),
    pa.field("finished_at", pa.timestamp("us", tz="UTC")),
])
_COLUMNS = tuple(SCHEMA.names)
# pandas types for Arrow's nullable integers and booleans (floats keep NaN for null).
_PANDAS_TYPES = {pa.int32(): pd.Int32Dtype(), pa.bool_(): pd.BooleanDtype()}


def parts_folder(out_dir: str | os.PathLike[str]) -> Path:
    """``<out_dir>/.giirs/parts``: the table's parts not yet merged."""
    return Path(out_dir) / STATE_FOLDER / "parts"


def _finite(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if value == value and abs(value) != float("inf") else None


def _base_row(file: str, status: str, reason: str, **common: Any) -> dict[str, Any]:
    row = dict.fromkeys(_COLUMNS)
    row.update(file=file, status=status, reason=reason, **common)
    row.setdefault("finished_at", dt.datetime.now(dt.UTC))
    if row["finished_at"] is None:
        row["finished_at"] = dt.datetime.now(dt.UTC)
    return row


def result_rows(file: str, name: str, result: Any, **common: Any) -> list[dict[str, Any]]:
    """The rows of one result record: one per star, or one with ``star`` null if none.

    Parameters
    ----------
    file : str
        The input's key (resolved path).
    name : str
        Its output name.
    result : giirs.result.SequenceResult
    **common
        Values for the run-level columns (``date_obs``, ``file_ms``, ``recording``,
        ``config``, ``run``, ``host``, ``finished_at``).
    """
    elapsed = result.extra.get("elapsed_s")
    base = _base_row(file, result.status, result.reason, name=name, sequence=result.sequence,
                     has_record=True, n_stars=len(result.stars),
                     elapsed_ms=None if elapsed is None else 1e3 * float(elapsed), **common)
    if not result.stars:
        return [base]
    rows = []
    for k, star in enumerate(result.stars):
        fit = star.fit
        rows.append({**base, "star": k, "is_target": result.target == k,
                     "catalog_id": star.catalog_id, "magnitude": _finite(star.magnitude),
                     "x0": _finite(fit.x0), "vx": _finite(fit.vx), "y0": _finite(fit.y0),
                     "vy": _finite(fit.vy), "t_ref": _finite(fit.t_ref),
                     "residual_rms": _finite(star.residual_rms), "flux": _finite(star.flux),
                     "method": star.extra.get("method"), **_trust_columns(star.extra)})
    return rows


def _trust_columns(extra: dict[str, Any]) -> dict[str, Any]:
    """The scalar columns of the record's ``psf``, ``misfit`` and ``position_sigma`` keys
    (null when the PSF fit did not stand)."""
    psf = extra.get("psf") or {}
    misfit = extra.get("misfit") or {}
    pos = extra.get("position_sigma") or {}
    flagged = misfit.get("flagged")
    return {"psf_sigma": _finite(psf.get("sigma")), "psf_sigma_y": _finite(psf.get("sigma_y")),
            "psf_sigma_err": _finite(psf.get("sigma_err")),
            "misfit": None if flagged is None else bool(flagged),
            "misfit_p": _finite(misfit.get("p_value")), "sigma_x0": _finite(pos.get("x0")),
            "sigma_y0": _finite(pos.get("y0"))}


def failure_rows(file: str, status: str, reason: str, **common: Any) -> list[dict[str, Any]]:
    """The one row of an input that gave no record (``invalid``, or a reader's ``error``)."""
    return [_base_row(file, status, reason, has_record=False, **common)]


def _arrow(rows: Iterable[dict[str, Any]]) -> pa.Table:
    return pa.Table.from_pylist(list(rows), schema=SCHEMA)


def write_part(out_dir: str | os.PathLike[str], rows: list[dict[str, Any]], run: str,
               task: int) -> Path | None:
    """Write ``rows`` as one part of the table (atomically, under a name unique to this writer).

    Returns
    -------
    Path or None
        The part written; None when there are no rows.
    """
    if not rows:
        return None
    folder = parts_folder(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    # The writer tag of a temporary name (host, pid, token) makes the part's name unique too.
    tag = temporary_path(folder / "p").name.split(".")[-2]
    final = folder / f"part-{run}-{task:06d}-{tag}{PART_SUFFIX}"
    table = _arrow(rows)

    def write(tmp: Path) -> None:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, SCHEMA) as writer:
            writer.write_table(table)

    atomic_write(final, write)
    return final


def _read_part(path: Path) -> pa.Table:
    with pa.memory_map(str(path)) as source:
        return pa.ipc.open_file(source).read_all().cast(SCHEMA)


@contextlib.contextmanager
def _locked(out_dir: Path, exclusive: bool) -> Iterator[None]:
    """Hold ``<out>/.giirs/lock`` (flock: released by the kernel if the holder dies)."""
    state = out_dir / STATE_FOLDER
    state.mkdir(parents=True, exist_ok=True)
    with open(state / "lock", "a+b") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _part_paths(out_dir: Path) -> list[Path]:
    folder = parts_folder(out_dir)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.name.startswith("part-")
                  and p.name.endswith(PART_SUFFIX))


def _union(out_dir: Path, columns: list[str] | None = None) -> tuple[pa.Table, list[Path]]:
    """The merged table and every part, deduplicated (call with the lock held)."""
    parts = _part_paths(out_dir)
    if columns is not None:  # what deduplication needs, too
        columns = list(dict.fromkeys([*columns, "file", "star", "finished_at", "run"]))
    schema = SCHEMA if columns is None else pa.schema([SCHEMA.field(c) for c in columns])
    tables = []
    merged = out_dir / RESULTS_TABLE
    if merged.is_file():
        tables.append(pq.read_table(merged, columns=columns, schema=SCHEMA).cast(schema))
    tables += [_read_part(p).select(schema.names) for p in parts]
    if not tables:
        return schema.empty_table(), parts
    table = pa.concat_tables(tables)
    return _latest_per_file(table), parts


def _latest_per_file(table: pa.Table) -> pa.Table:
    """Keep, for each file, only the rows of its latest outcome; sort by file and star."""
    if table.num_rows == 0:
        return table
    df = table.select(["file", "finished_at", "run"]).to_pandas()
    df["_row"] = range(len(df))
    latest = df.groupby("file")["finished_at"].transform("max")
    df = df[df["finished_at"] == latest]
    # Two outcomes of one file finished in the same microsecond: keep one run's rows.
    last_run = df.groupby("file")["run"].transform("max")
    keep = df.loc[df["run"] == last_run, "_row"].to_numpy()
    kept = table.take(pa.array(keep))
    # A file has either one row with star null (no star, no record) or one row per star.
    kept = kept.sort_by([("file", "ascending"), ("star", "ascending")])
    # The same outcome written twice (a task retried after its part was written): one copy.
    df = kept.select(["file", "star", "finished_at", "run"]).to_pandas()
    unique = ~df.duplicated(keep="first")
    return kept.filter(pa.array(unique.to_numpy()))


def _to_pandas(table: pa.Table) -> pd.DataFrame:
    return table.to_pandas(types_mapper=_PANDAS_TYPES.get)


def merge(out_dir: str | os.PathLike[str]) -> pd.DataFrame:
    """Fold every part into ``results.parquet`` and ``results.csv``; return the whole table.

    Under the folder's exclusive lock: read the table and the parts, keep each file's latest
    outcome, write both files through temporaries renamed into place, then delete the parts
    folded in (a merger that dies before that leaves them to the next merge, which finds
    their rows already in the table and keeps one copy).
    """
    out_dir = Path(out_dir)
    with _locked(out_dir, exclusive=True):
        table, parts = _union(out_dir)
        atomic_write(out_dir / RESULTS_TABLE,
                     lambda tmp: pq.write_table(table, tmp, compression="zstd"))
        atomic_write(out_dir / RESULTS_CSV, lambda tmp: pa.csv.write_csv(table, str(tmp)))
        for part in parts:
            part.unlink(missing_ok=True)
    return _to_pandas(table)


def read_results(out_dir: str | os.PathLike[str],
                 columns: list[str] | None = None) -> pd.DataFrame:
    """The table of every completed sequence in a batch output folder, parts included.

    What :func:`merge` would write, without writing (under the shared lock, so a merge in
    progress is waited for). Columns and types: :data:`SCHEMA` (``docs/batch.md``); integers
    and booleans as pandas' nullable types, missing floats as NaN.

    Parameters
    ----------
    out_dir : path-like
    columns : list of str, optional
        Only these columns (and those that identify a row: file, star, finished_at, run).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return _to_pandas(SCHEMA.empty_table())
    with _locked(out_dir, exclusive=False):
        table, _ = _union(out_dir, columns)
    return _to_pandas(table)


def sequence_view(table: pd.DataFrame) -> pd.DataFrame:
    """One row per input file: its target star's row, else its first row (for printing)."""
    if table.empty:
        return table
    target = table["is_target"].fillna(False).astype(bool)
    first = ~table.duplicated("file", keep="first")
    has_target = table["file"].isin(table.loc[target, "file"])
    pick = (target | (first & ~has_target))
    return table[pick].drop_duplicates("file").reset_index(drop=True)

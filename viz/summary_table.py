"""Many recordings at once: find them in folders, and tabulate their summaries.

:func:`summarize` gives one row per recording (the result's status and target fit, and the
anomaly features stored at ``summary/features``) from the ``/summary`` subtree alone: with a
footer, :class:`viz.readers.Recording` then loads only those chunks, never the images.
``engine="server"`` offers the alternative through ``rr.server.Server`` and its dataset query
API (it needs the optional ``datafusion`` package; ``docs/viz.md`` compares the two).
Writers' temporaries (hidden ``*.tmp`` files) are never picked up; a file that cannot be read
gives a row that says why instead of an exception, so one bad file never stops a night's triage.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from viz.readers import Recording
from viz.rows import first_value

__all__ = ["SUMMARY_COLUMNS", "SUMMARY_DTYPES", "recording_paths", "summarize"]


def recording_paths(paths_or_folder: str | os.PathLike[str] | Iterable[Any]) -> list[Path]:
    """The ``.rrd`` files named or found in a folder (sorted), never a writer's temporary.

    Parameters
    ----------
    paths_or_folder : path-like or iterable of path-like
        A folder (searched non-recursively), one file, or several of either.

    Returns
    -------
    list of Path
    """
    items = [paths_or_folder] if isinstance(paths_or_folder, (str, os.PathLike)) else \
        list(paths_or_folder)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out.extend(sorted(q for q in p.glob("*.rrd") if q.is_file()))
        elif p.name.endswith(".rrd"):
            out.append(p)
    return out


#: Columns of :func:`summarize`, in order, with their dtypes (recordings made with more
#: features add columns after these). Counts are nullable integers: a recording made before a
#: feature existed, or an unreadable file, has <NA> there rather than a float NaN.
SUMMARY_DTYPES: dict[str, str] = {
    "sequence": "str", "status": "str", "reason": "str", "file": "str", "target": "Int64",
    "n_stars": "Int64", "catalog_id": "str", "x0": "float64", "y0": "float64",
    "t_ref": "float64", "residual_rms": "float64", "target_residual_rms": "float64",
    "target_distance_px": "float64", "misfit": "boolean", "misfit_p": "float64",
    "misfit_chi2_dof": "float64", "psf_sigma": "float64", "psf_sigma_err": "float64",
    "background": "float64", "background_trend": "float64",
    "saturated_fraction": "float64", "saturated_area_px": "float64",
    "saturated_area_max_px": "Int64", "saturated_growth_px_s": "float64",
    "noise_sigma": "float64", "n_frames": "Int64", "n_segmented": "Int64",
    "n_candidates": "Int64", "n_accepted": "Int64", "n_rejected": "Int64",
    "top_rejection": "str", "rejected_reasons": "str", "n_rejected_near_target": "Int64",
    "anomalous": "boolean", "anomalies": "str", "recorded": "str", "path": "str",
}
SUMMARY_COLUMNS: list[str] = list(SUMMARY_DTYPES)

#: ``file`` column values: the file was read whole; it was cut mid-message and only the
#: messages before the cut were read (:mod:`viz.readers`); it could not be read at all.
FILE_OK, FILE_SALVAGED, FILE_UNREADABLE = "ok", "salvaged", "unreadable"


def _summary_row(summary: dict[str, Any], features: dict[str, Any], path: Path) -> dict[str, Any]:
    """One :func:`summarize` row from the ``summary`` and ``summary/features`` key-values."""
    record = json.loads(summary.get("record") or "{}")
    stars = record.get("stars") or []
    target = record.get("target")
    tstar = stars[target] if target is not None and 0 <= target < len(stars) else {}
    fit = tstar.get("fit") or {}
    row = {"sequence": summary.get("sequence"), "status": summary.get("status"),
           "reason": summary.get("reason"), "file": FILE_OK, "target": target,
           "n_stars": len(stars), "catalog_id": tstar.get("catalog_id"), "x0": fit.get("x0"),
           "y0": fit.get("y0"), "t_ref": fit.get("t_ref"), "path": str(path)}
    for key, value in features.items():
        if key != "policy":
            if isinstance(value, (list, tuple)):  # a component batch: one value, or none (NaN)
                value = value[0] if len(value) else math.nan
            row[key] = value
    return row


def _unreadable_row(path: Path, why: str) -> dict[str, Any]:
    """The row of a file that gave no summary: its name, and why."""
    return {"sequence": path.stem, "status": FILE_UNREADABLE, "reason": why,
            "file": FILE_UNREADABLE, "path": str(path)}


def _read_row(path: Path) -> dict[str, Any]:
    """One file's row; never raises for a bad file (the row says what is wrong)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rec = Recording(path, contents="/summary/**")
        except (OSError, ValueError, RuntimeError) as exc:
            return _unreadable_row(path, f"not a readable recording: {exc}")
    entities = rec.entities()
    if "/summary" not in entities:
        what = "cut before its summary was written" if rec.salvaged else "has no summary"
        return _unreadable_row(path, f"the recording {what}")
    try:
        summary = rec.values("summary")
        features = rec.features() if "/summary/features" in entities else {}
        row = _summary_row(summary, features, path)
    except (KeyError, TypeError, ValueError) as exc:  # a summary that is not giirs'
        return _unreadable_row(path, f"unreadable summary: {type(exc).__name__}: {exc}")
    if rec.salvaged:
        row["file"] = FILE_SALVAGED
        row["reason"] = "; ".join(filter(None, [row.get("reason"), *(
            str(w.message) for w in caught if issubclass(w.category, RuntimeWarning))]))
    return row


def _typed(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """The table of rows with :data:`SUMMARY_DTYPES` (unknown columns keep pandas' guess)."""
    df = pd.DataFrame.from_records(rows)
    cols = SUMMARY_COLUMNS + [c for c in df.columns if c not in SUMMARY_DTYPES]
    df = df.reindex(columns=cols)
    for col, dtype in SUMMARY_DTYPES.items():
        values = df[col]
        if dtype == "Int64":
            values = pd.to_numeric(values, errors="coerce").round()
        elif dtype == "float64":
            values = pd.to_numeric(values, errors="coerce")
        elif dtype == "boolean":
            values = values.map(lambda v: v if isinstance(v, bool) else None)
        else:
            values = values.map(lambda v: None if v is None or (isinstance(v, float)
                                                                 and math.isnan(v)) else str(v))
        df[col] = values.astype(dtype)
    return df.sort_values("sequence", kind="stable").reset_index(drop=True)


def summarize(paths_or_folder: str | os.PathLike[str] | Iterable[Any], *,
              engine: str = "chunks") -> pd.DataFrame:
    """One row per recording: result summary plus stored anomaly features.

    Parameters
    ----------
    paths_or_folder : path-like or iterable
        Recordings, or folders of them (writers' temporaries are ignored).
    engine : {"chunks", "server"}
        ``"chunks"``: :class:`rerun.chunk.RrdReader` per file, reading only ``/summary/**``
        (no extra dependency). ``"server"``: one ``rr.server.Server`` on 127.0.0.1 over all
        files and a single dataset query (needs ``datafusion``; every file must be readable).

    Returns
    -------
    DataFrame
        Columns :data:`SUMMARY_COLUMNS` with :data:`SUMMARY_DTYPES` (feature columns are
        <NA>/NaN for recordings made without them), sorted by ``sequence``. A file that is not
        a readable recording, or lost its summary, gives a row with ``status`` and ``file``
        ``"unreadable"`` and the cause in ``reason``; one cut mid-message but with its summary
        has ``file = "salvaged"``. Column meanings: ``docs/viz.md``.
    """
    paths = recording_paths(paths_or_folder)
    if engine == "server":
        rows = _summarize_server(paths)
    elif engine == "chunks":
        rows = [_read_row(p) for p in paths]
    else:
        raise ValueError(f"engine must be 'chunks' or 'server', got {engine!r}")
    return _typed(rows)


def _summarize_server(paths: list[Path]) -> list[dict[str, Any]]:
    """Summary rows through ``rr.server.Server`` + a static dataset query (one per segment)."""
    import rerun as rr

    if not paths:
        return []
    with rr.server.Server(host="127.0.0.1", datasets={"giirs": [str(p) for p in paths]}) as srv:
        ds = srv.client().get_dataset("giirs")
        df = ds.filter_contents(["/summary", "/summary/features"]).reader(index=None).to_pandas()
    by_id = {p: p for p in paths}
    rows = []
    for _, r in df.iterrows():
        summary = {c.split(":", 1)[1]: first_value(v) for c, v in r.items()
                   if c.startswith("/summary:") and ":" not in c.split(":", 1)[1]}
        features = {c.split(":", 1)[1]: first_value(v) for c, v in r.items()
                    if c.startswith("/summary/features:")}
        seg = r.get("rerun_segment_id")
        path = next((p for p in by_id if p.stem == seg), Path(str(seg)))
        rows.append(_summary_row(summary, features, path))
    return rows

"""Many recordings at once: find them in folders, and tabulate their summaries.

:func:`summarize` gives one row per recording (the result's status and target fit, and the
anomaly features stored at ``summary/features``) from the ``/summary`` subtree alone: with a
footer, :class:`viz.readers.Recording` then loads only those chunks, never the images.
``engine="server"`` offers the alternative through ``rr.server.Server`` and its dataset query
API (it needs the optional ``datafusion`` package; ``docs/viz.md`` compares the two).
Writers' temporaries (hidden ``*.tmp`` files) are never picked up.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd

from viz.readers import Recording
from viz.rows import first_value

__all__ = ["SUMMARY_COLUMNS", "recording_paths", "summarize"]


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


#: Columns of :func:`summarize`, in order (features may add more after these).
SUMMARY_COLUMNS = ["sequence", "status", "reason", "target", "n_stars", "catalog_id", "x0",
                   "y0", "t_ref", "residual_rms", "background", "saturated_fraction",
                   "n_segmented", "n_candidates", "n_rejected_near_target", "anomalous",
                   "anomalies", "recorded", "path"]


def _summary_row(summary: dict[str, Any], features: dict[str, Any], path: Path) -> dict[str, Any]:
    """One :func:`summarize` row from the ``summary`` and ``summary/features`` key-values."""
    record = json.loads(summary.get("record") or "{}")
    stars = record.get("stars") or []
    target = record.get("target")
    tstar = stars[target] if target is not None and 0 <= target < len(stars) else {}
    fit = tstar.get("fit") or {}
    row = {"sequence": summary.get("sequence"), "status": summary.get("status"),
           "reason": summary.get("reason"), "target": target, "n_stars": len(stars),
           "catalog_id": tstar.get("catalog_id"), "x0": fit.get("x0"), "y0": fit.get("y0"),
           "t_ref": fit.get("t_ref"), "path": str(path)}
    for key, value in features.items():
        if key != "policy":
            if isinstance(value, (list, tuple)):  # a component batch: one value, or none (NaN)
                value = value[0] if len(value) else math.nan
            row[key] = value
    return row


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
        files and a single dataset query (needs ``datafusion``).

    Returns
    -------
    DataFrame
        Columns :data:`SUMMARY_COLUMNS` (feature columns may be NaN for recordings made
        without them), sorted by ``sequence``.
    """
    paths = recording_paths(paths_or_folder)
    if engine == "server":
        rows = _summarize_server(paths)
    elif engine == "chunks":
        rows = []
        for p in paths:
            rec = Recording(p, contents="/summary/**")
            rows.append(_summary_row(rec.values("summary"), rec.features()
                                     if "/summary/features" in rec.entities() else {}, p))
    else:
        raise ValueError(f"engine must be 'chunks' or 'server', got {engine!r}")
    df = pd.DataFrame.from_records(rows)
    cols = SUMMARY_COLUMNS + [c for c in df.columns if c not in SUMMARY_COLUMNS]
    df = df.reindex(columns=cols)
    return df.sort_values("sequence", kind="stable").reset_index(drop=True)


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

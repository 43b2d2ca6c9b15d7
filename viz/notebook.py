"""Show a giirs recording inside a Jupyter notebook, with the data kept in the saved notebook.

Trade-off (see ``docs/viz.md`` and the notes on Rerun 0.41):

- ``rr.notebook.Viewer`` / ``rec.notebook_show`` (the anywidget viewer) is interactive and
  streams live, but it saves **no data** in the ``.ipynb``: data waits in the kernel until a
  browser connects, and is gone with the kernel; a notebook executed headless (nbclient, CI)
  therefore shows nothing when opened later.
- ``rr.legacy_notebook_show`` inlines the whole recording as base64 in an HTML output, so the
  saved notebook shows it anywhere, at the price of notebook size (about 1.35x the ``.rrd``)
  and of loading the viewer itself from ``app_url`` (``https://app.rerun.io`` by default,
  which needs internet in the *browser*; pass the URL of ``giirs view``'s local web viewer,
  e.g. ``http://127.0.0.1:9090``, to stay offline).

:func:`show` uses the second: giirs recordings are opened after the fact by analysts, often
from notebooks rendered headless, so persistence matters more than live streaming.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["show", "recording_html"]


def _replay_stream(path: Path) -> Any:
    """A fresh in-memory stream holding the file's recording and blueprint.

    The stream takes the file's recording id (giirs: the sequence id), so that the viewer
    merges it with the replayed data instead of showing an extra empty recording.
    """
    import rerun as rr

    from viz.readers import Recording

    rec_id = Recording(path, contents="/__properties/**").recording_id or path.stem
    rec = rr.RecordingStream("giirs", recording_id=rec_id)
    rec.log_file_from_path(path)
    return rec


def recording_html(path: str | os.PathLike[str], *, width: int = 1100, height: int = 700,
                   app_url: str | None = None, timeout_ms: int = 30_000) -> str:
    """Self-contained HTML showing the recording (data inlined as base64).

    Parameters
    ----------
    path : path-like
        A ``.rrd`` (its saved blueprint is used).
    width, height : int
        Size of the viewer in pixels.
    app_url : str or None
        Where the browser loads the web viewer from; None means ``https://app.rerun.io``.
    timeout_ms : int
        How long the page waits for the viewer before showing an error.

    Returns
    -------
    str
    """
    import rerun as rr

    out = rr.legacy_notebook_show(width=width, height=height, app_url=app_url,
                                  timeout_ms=timeout_ms, recording=_replay_stream(Path(path)))
    return out if isinstance(out, str) else out.data


def show(path: str | os.PathLike[str], *, width: int = 1100, height: int = 700,
         app_url: str | None = None, timeout_ms: int = 30_000) -> Any:
    """Display a recording in the current notebook cell (kept in the saved ``.ipynb``).

    Parameters
    ----------
    path : path-like
        A giirs ``.rrd``.
    width, height : int
        Viewer size in pixels.
    app_url : str or None
        Viewer location for the browser (see :func:`recording_html`).
    timeout_ms : int
        Viewer load timeout.

    Returns
    -------
    IPython.display.HTML
        Display it (the last expression of a cell is displayed automatically).
    """
    from IPython.display import HTML

    return HTML(recording_html(path, width=width, height=height, app_url=app_url,
                               timeout_ms=timeout_ms))

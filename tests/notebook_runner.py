"""Execute the jupytext notebooks headless and write their paired ``.ipynb`` (``make notebooks``).

Run: ``python tests/notebook_runner.py [notebooks/NAME.py ...]`` (default: every notebook).

Each ``notebooks/*.py`` (jupytext percent format, the source of truth) is read with jupytext,
executed by nbclient in a fresh kernel whose working directory is ``notebooks/``, and written
beside it as ``NAME.ipynb`` with its outputs. The kernel gets ``GIIRS_NOTEBOOK_HEADLESS=1`` (the
live-viewer cells are skipped: an embedded viewer saves no data headless) and the repository as
``GIIRS_ROOT``; ``GIIRS_NOTEBOOK_SMALL=1`` in the environment selects the small runs the tests
use. ``tests/test_notebooks.py`` uses the same functions.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
#: Largest executed notebook kept in the repository, bytes (figures at a modest dpi).
MAX_IPYNB_BYTES = 2_000_000
#: Longest a notebook may run, seconds (the full, non-small run of paper_tables is minutes).
TIMEOUT_S = 1800


def notebook_sources() -> list[Path]:
    """The notebooks: ``notebooks/*.py`` (jupytext percent files)."""
    return sorted(NOTEBOOK_DIR.glob("*.py"))


def execute(path: Path, timeout: float = TIMEOUT_S) -> object:
    """Execute one jupytext notebook headless; return the executed ``NotebookNode``.

    Raises
    ------
    nbclient.exceptions.CellExecutionError
        When a cell raises (the message shows the cell and the traceback).
    """
    import jupytext
    from nbclient import NotebookClient

    os.environ.setdefault("GIIRS_NOTEBOOK_HEADLESS", "1")
    os.environ.setdefault("GIIRS_ROOT", str(ROOT))
    nb = jupytext.read(path)
    NotebookClient(nb, timeout=timeout, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    return nb


def write_paired(path: Path, nb: object) -> Path:
    """Write the executed notebook as the ``.ipynb`` paired with ``path`` (atomically)."""
    import nbformat

    sys.path.insert(0, str(ROOT))
    from giirs.outputs import atomic_write

    out = path.with_suffix(".ipynb")
    atomic_write(out, lambda tmp: nbformat.write(nb, str(tmp)))
    return out


def main(argv: list[str]) -> int:
    paths = [Path(a).resolve() for a in argv] or notebook_sources()
    failed = 0
    for path in paths:
        start = time.perf_counter()
        nb = execute(path)
        out = write_paired(path, nb)
        size = out.stat().st_size
        ok = size <= MAX_IPYNB_BYTES
        failed += not ok
        print(f"{out.relative_to(ROOT)}: {time.perf_counter() - start:.0f} s, "
              f"{size / 1e6:.2f} MB" + ("" if ok else f" > {MAX_IPYNB_BYTES / 1e6:g} MB!"),
              flush=True)
    return failed


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

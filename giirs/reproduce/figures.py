"""Figures of the reproductions: matplotlib without a display, every PNG written the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from giirs.outputs import atomic_write

__all__ = ["DPI", "pyplot", "save"]

#: Resolution of the PNG figures, dots per inch (readable in the docs at their natural size).
DPI = 120


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, so that figures are drawn without a display.

    Inside a Jupyter kernel the backend is left alone: switching it to Agg there would stop
    every later figure of the notebook from being shown (the reproductions save their PNGs
    either way).
    """
    import sys

    import matplotlib

    if "ipykernel" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path) -> Path:
    """Lay out ``fig``, write it as a PNG at :data:`DPI` (atomically, creating the folder) and
    close it.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=DPI, format="png"))
    finally:
        pyplot().close(fig)
    return path

"""Paper Fig. 15: centroiding error versus the fractional initial y, for each noise level.

For every sigma_n (0 .. 10) and initial-y fraction (0.00 .. 0.99), eps_o of the paper's method
(COM + LSF, ``PipelineConfig.paper()``) and of ours (trajectory PSF fit) pooled over the
magnitudes, with the Cramer-Rao bound beside. The figure (PNG, log y axis) has one panel per
method; the table (CSV) has one row per (method, sigma_n) and one column per y fraction.
The paper gives the figure only, so there are no paper numbers beside ours.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from giirs.reproduce import figures
from giirs.reproduce.sweep import Sample, Sweep
from giirs.reproduce.table6 import CENTROID_METHODS, CENTROID_NOTES
from giirs.reproduce.tables import centroid_summary, crlb_summary, group_records
from giirs.simulate.subsets import PAPER_MAGNITUDES, PAPER_SIGMAS, PAPER_Y_FRACS, single_star_cases

__all__ = ["SWEEP", "fig15_table", "plot", "sample", "run"]

_SERIES = (("lsf", "Paper's method (COM + LSF)"), ("psf", "Ours (PSF fit)"))


def fig15_table(records) -> pd.DataFrame:
    """eps_o per (estimator, sigma_n) row and y-fraction column; CRLB rows included."""
    rows: dict[str, dict[str, float]] = {}
    for sigma, by_sigma in group_records(records, "sigma_n").items():
        for frac, recs in group_records(by_sigma, "y_frac").items():
            for est, label in _SERIES:
                rows.setdefault(f"{label}, sigma_n = {sigma:g}", {})[f"{frac:.2f}"] = (
                    centroid_summary(recs, est).errors.eps_o)
            rows.setdefault(f"CRLB, sigma_n = {sigma:g}", {})[f"{frac:.2f}"] = (
                crlb_summary(recs).eps_o)
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "eps_o (px) / initial y fraction"
    return table


def plot(table: pd.DataFrame, path: Path) -> Path:
    """Two panels (paper's method, ours) of eps_o vs the y fraction, one line per sigma_n."""
    plt = figures.pyplot()
    fracs = np.array([float(c) for c in table.columns])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    sigmas = sorted({float(i.rsplit("=", 1)[1]) for i in table.index})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(sigmas)))
    for ax, (_, label) in zip(axes, _SERIES, strict=True):
        for color, s in zip(colors, sigmas, strict=True):
            ax.plot(fracs, table.loc[f"{label}, sigma_n = {s:g}"].to_numpy(float), "-o", ms=2.5,
                    color=color, label=f"sigma_n = {s:g}")
            ax.plot(fracs, table.loc[f"CRLB, sigma_n = {s:g}"].to_numpy(float), ":",
                    color=color, lw=1)
        ax.set_yscale("log")
        ax.set_title(label)
        ax.set_xlabel("fractional part of the initial y (px)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("eps_o (px); dotted: CRLB")
    axes[1].legend(fontsize=8, ncol=2)
    fig.suptitle("Fig. 15: centroiding error vs initial y phase")
    return figures.save(fig, path)


def sample(full: bool, seed: int, *, y_step: int = 20, magnitudes: tuple[float, ...] = (6.5,),
           sigmas: tuple[float, ...] = PAPER_SIGMAS) -> Sample:
    """The cases of Fig. 15: with ``full`` the whole grid, 100 y fractions x 6 sigma_n x
    8 magnitudes pooled (4800 sequences).

    Parameters
    ----------
    full, seed
        As in :meth:`giirs.reproduce.sweep.Sweep.run`.
    y_step : int
        Every ``y_step``-th y fraction when not ``full`` (default 20: 5 fractions).
    magnitudes, sigmas : tuple of float
        Magnitudes pooled per point (default M = 6.5: 30 sequences) and noise levels, when
        not ``full``.
    """
    step = 1 if full else y_step
    if full:
        magnitudes = PAPER_MAGNITUDES
    cases = single_star_cases(magnitudes, sigmas, PAPER_Y_FRACS, step=step, seed=seed)
    return Sample(cases, f"{len(cases)} sequences: y fractions every {step / 100:.2f}, "
                         f"magnitudes {', '.join(f'{m:g}' for m in magnitudes)} pooled per point")


def _figures(table: pd.DataFrame, out_dir: Path) -> dict[str, Path]:
    return {"fig15": plot(table, out_dir / "fig15.png")}


SWEEP = Sweep(
    name="fig15",
    title="Fig. 15: eps_o vs fractional initial y, per sigma_n (pixels)",
    sample=sample,
    methods=CENTROID_METHODS,
    table=fig15_table,
    notes=CENTROID_NOTES,
    figures=_figures,
)
#: Reproduce Fig. 15 (:meth:`Sweep.run`; options of :func:`sample`).
run = SWEEP.run

"""The single-star sweeps: Tables 3, 4, 6, 7, Fig. 15 and the limiting magnitude's sweep.

Each of these reproductions is one pass: pick cases of the single-star subset (a
:class:`Sample`: the cases and how they were chosen), evaluate them with some pipelines
(:func:`run_sweep`, through the shared record cache), tabulate the records and write notes.
A :class:`Sweep` holds what differs between the tables, and :meth:`Sweep.run` is the ``run``
of Tables 3, 4, 6, 7 and Fig. 15; the paper's tables group the records by one case field
with the paper's figures beside ours (:class:`GroupedTable`). The limiting magnitude
(:mod:`giirs.reproduce.limiting`) adds hard cases of its own but shares :func:`run_sweep`
and :func:`random_phases`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from giirs.reproduce import Reproduction
from giirs.reproduce.common import SceneRecord, cache_dir_for, run_cases
from giirs.reproduce.tables import Paper, group_records, paper_columns, rows_to_frame
from giirs.simulate.subsets import PAPER_Y_FRACS, SingleStarCase, single_star_cases

__all__ = ["Sample", "Sweep", "GroupedTable", "phase_sample", "random_phases", "run_sweep"]


@dataclasses.dataclass(frozen=True)
class Sample:
    """Cases of a sweep and how they were chosen.

    Attributes
    ----------
    cases : list of SingleStarCase
    description : str
        How they were chosen, for the notes, e.g. ``"M = 6.5, 5 initial y phases per column
        (every 20th of 0.00..0.99), 30 sequences of 24 frames"``.
    """

    cases: list[SingleStarCase]
    description: str


def phase_sample(magnitudes: Sequence[float], sigmas: Sequence[float], step: int, seed: int,
                 fixed: str) -> Sample:
    """Every ``step``-th initial y phase of each (magnitude, sigma_n) cell.

    ``fixed`` names what the sweep holds fixed (e.g. ``"M = 6.5"``) at the head of the
    description.
    """
    cases = single_star_cases(magnitudes, sigmas, PAPER_Y_FRACS, step=step, seed=seed)
    phases = "all" if step == 1 else f"every {step}th"
    return Sample(cases, f"{fixed}, {len(PAPER_Y_FRACS[::step])} initial y phases per column "
                         f"({phases} of 0.00..0.99), {len(cases)} sequences of 24 frames")


def random_phases(cases: Sequence[SingleStarCase], per_cell: int, rng: np.random.Generator
                  ) -> list[SingleStarCase]:
    """``per_cell`` random initial y phases of every (magnitude, sigma_n) cell.

    ``cases`` is a whole grid in grid order (:func:`single_star_cases` with all of
    :data:`PAPER_Y_FRACS`), so each cell is a run of ``len(PAPER_Y_FRACS)`` cases; the phases
    of each cell are drawn without replacement and kept in grid order.
    """
    n_y = len(PAPER_Y_FRACS)
    keep = [cell * n_y + k for cell in range(len(cases) // n_y)
            for k in np.sort(rng.choice(n_y, size=min(per_cell, n_y), replace=False))]
    return [cases[k] for k in keep]


def run_sweep(cases: Sequence[SingleStarCase], methods: tuple[str, ...], *,
              out_dir: Path | None, progress: bool, workers: int | None) -> list[SceneRecord]:
    """Evaluate cases with ``methods``, reusing the records kept under ``out_dir``."""
    return run_cases(cases, methods=methods, progress=progress, workers=workers,
                     cache_dir=cache_dir_for(out_dir))


@dataclasses.dataclass(frozen=True)
class GroupedTable:
    """A paper's table: records grouped by one case field, ours beside the paper's figures.

    Attributes
    ----------
    by : str
        Case field of the columns (``"sigma_n"``, ``"magnitude"``).
    column : str
        Format of a column name from the field's value, e.g. ``"sigma_n = {:g}"``.
    rows : callable
        ``rows(groups, paper, column)`` -> rows (:func:`giirs.reproduce.tables.detection_rows`
        or :func:`~giirs.reproduce.tables.centroid_rows`).
    axis : sequence of float
        The paper's columns (values of ``by``).
    paper : mapping
        The paper's figures, ``paper[method][metric]`` along ``axis``.
    """

    by: str
    column: str
    rows: Callable[..., dict[str, dict[str, float]]]
    axis: Sequence[float]
    paper: Paper

    def __call__(self, records: Sequence[SceneRecord]) -> pd.DataFrame:
        groups = group_records(records, self.by)
        paper = paper_columns(groups, self.axis, self.paper)
        return rows_to_frame(self.rows(groups, paper, self.column.format))


@dataclasses.dataclass(frozen=True)
class Sweep:
    """One reproduction made of a single-star sweep.

    Attributes
    ----------
    name, title : str
        As in :class:`giirs.reproduce.Reproduction`.
    sample : callable
        ``sample(full, seed, **options)`` -> :class:`Sample`; its keyword options are the
        reproduction's own (``y_step``, ``per_cell``, ``magnitudes``, ``sigmas``, ...).
    methods : tuple of str
        Pipelines to evaluate (:data:`giirs.reproduce.common.DETECTION_METHODS`).
    table : callable
        Records -> the table (a :class:`GroupedTable` for the paper's tables).
    notes : str
        How the numbers are computed; the sample's description and the seed come first.
    figures : callable, optional
        ``figures(table, out_dir)`` -> {name: path}, drawn when there is an output folder.
    estimates : callable, optional
        ``estimates(records, sample, full=, seed=, out_dir=, workers=)`` -> records with more
        estimators derived from the evaluated ones (e.g. the S-curve corrected paper's method
        of Tables 6 and 7), applied before the table is made.
    """

    name: str
    title: str
    sample: Callable[..., Sample]
    methods: tuple[str, ...]
    table: Callable[[Sequence[SceneRecord]], pd.DataFrame]
    notes: str
    figures: Callable[[pd.DataFrame, Path], dict[str, Path]] | None = None
    estimates: Callable[..., list[SceneRecord]] | None = None

    def run(self, *, full: bool = False, seed: int = 0, out_dir: Path | None = None,
            progress: bool = True, workers: int | None = None, **options: Any) -> Reproduction:
        """Reproduce the table (the ``run`` of its module, see ``giirs.reproduce``).

        Parameters
        ----------
        full : bool
            The paper's whole grid; otherwise the small sample of ``options``.
        seed : int
            Base seed of the cases.
        out_dir : Path, optional
            Output folder; its ``.cache`` keeps the evaluated cases for the other tables.
        progress : bool
            Progress bar.
        workers : int, optional
            Processes (default: 2 for >= 200 cases).
        **options
            The sample's options (see the module's ``sample`` function).
        """
        sample = self.sample(full, seed, **options)
        records = run_sweep(sample.cases, self.methods, out_dir=out_dir, progress=progress,
                            workers=workers)
        if self.estimates is not None:
            records = self.estimates(records, sample, full=full, seed=seed, out_dir=out_dir,
                                     workers=workers)
        table = self.table(records)
        figures = {}
        if self.figures is not None and out_dir is not None:
            figures = self.figures(table, Path(out_dir))
        return Reproduction(self.name, self.title, table,
                            f"{sample.description}, seed {seed}. {self.notes}", figures)

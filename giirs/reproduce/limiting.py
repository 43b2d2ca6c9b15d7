"""Limiting magnitude and hard cases: our detector against the paper's on the same sequences.

Not a table of the paper: the issue's goal is a detector at least 0.5 mag deeper than the
paper's. Three parts, all scored per frame with the detection protocol of DESIGN.md section 4
(each reported star position in a frame a detection, 1.5 px one-to-one match):

1. *Magnitude sweep* -- single stars (the single-star subset's geometry, y phase drawn per
   cell) on a finer and deeper grid, M = 5.0 .. 10.0 step 0.25, at sigma_n = 6 and 10. The
   limiting magnitude of a method is the faintest M such that precision and recall are both
   >= 99 % at M and at every brighter M of the grid.
2. *Hard cases* the paper leaves out (sigma_n = 6): 40 hot pixels (constant in time, new
   positions per sequence); 30 single-frame impulse hits (cosmic rays, 1-3 px blobs of 200-900
   counts); a second star 2.5 px away in y (M = 6.0 and 6.5); a track entering the lens-hood
   shaded corner (M = 5.5, shading ~0.6 to ~0.3 along the track).
3. *Star-free sequences* at sigma_n = 0, 6, 10, 20, 30 and with midnight stray light
   (strength 1, sigma_n = 6): every reported track is a false trajectory; ours must report 0.

"extra tracks" counts reported tracks beyond the number of true stars in a sequence (on
star-free sequences: the false trajectories).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.parallel import parallel_map
from giirs.reproduce import Reproduction, markdown_table
from giirs.reproduce.common import SceneRecord, evaluate_scene
from giirs.reproduce.sweep import random_phases, run_sweep
from giirs.reproduce.tables import detection_counts, group_records
from giirs.sequence import Sequence
from giirs.simulate import BackgroundConfig, PixelStar, StrayLightConfig, multi_star_scene
from giirs.simulate.subsets import PAPER_Y_FRACS, single_star_cases, single_star_x0
from giirs.truth import Truth

__all__ = ["SWEEP_MAGNITUDES", "SWEEP_SIGMAS", "HardCase", "HARD_KINDS", "EMPTY_KINDS",
           "limiting_magnitude", "simulate_hard_case", "evaluate_hard_case", "sweep_cases",
           "run"]

#: Magnitude grid of the sweep.
SWEEP_MAGNITUDES: tuple[float, ...] = tuple(5.0 + 0.25 * k for k in range(21))
#: Noise levels of the sweep, counts.
SWEEP_SIGMAS: tuple[float, ...] = (6.0, 10.0)
#: Pipelines compared (GPI is far shallower, see Tables 3-4).
METHODS: tuple[str, ...] = ("paper", "ours")
#: Random y phases per (M, sigma_n) cell of the sweep with ``full``.
FULL_PER_CELL: int = 20
#: Second seed word of the draw of the sweep's y phases: a stream of its own.
PHASE_STREAM: int = 99
#: Threshold of the limiting magnitude, on both precision and recall.
REQUIRED: float = 0.99
#: Hard cases with a star, evaluated at sigma_n = 6.
HARD_KINDS: tuple[str, ...] = ("hot_pixels", "cosmic_rays", "close_pair", "shaded_corner")
#: Star-free cases: (name, sigma_n, stray-light strength).
EMPTY_KINDS: tuple[tuple[str, float, float], ...] = (
    ("empty", 0.0, 0.0), ("empty", 6.0, 0.0), ("empty", 10.0, 0.0), ("empty", 20.0, 0.0),
    ("empty", 30.0, 0.0), ("empty_straylight", 6.0, 1.0))


@dataclasses.dataclass(frozen=True)
class HardCase:
    """One sequence of part 2 or 3: ``kind``, noise, stray light and its own seed."""

    kind: str
    sigma_n: float
    seed: int
    straylight: float = 0.0

    @property
    def label(self) -> str:
        extra = " + stray light" if self.straylight else ""
        return f"{self.kind} (sigma_n = {self.sigma_n:g}{extra})"


def simulate_hard_case(case: HardCase) -> tuple[Sequence, Truth]:
    """Simulate the sequence of a :class:`HardCase` and its truth."""
    x0 = single_star_x0()
    rng = np.random.default_rng([case.seed, 7])
    y = 165.0 + float(rng.uniform())
    bg = BackgroundConfig()
    stars: list[PixelStar] = []
    if case.kind == "hot_pixels":
        bg = BackgroundConfig(hot_pixels=40, pattern_seed=1000 + case.seed)
        stars = [PixelStar(x0, y, 6.0, id="S1")]
    elif case.kind == "cosmic_rays":
        bg = BackgroundConfig(cosmic_rays=30)
        stars = [PixelStar(x0, y, 6.0, id="S1")]
    elif case.kind == "close_pair":
        stars = [PixelStar(x0, y, 6.0, id="S1"), PixelStar(x0, y + 2.5, 6.5, id="S2")]
    elif case.kind == "shaded_corner":
        stars = [PixelStar(228.0, 25.0 + float(rng.uniform()), 5.5, id="S1")]
    elif not case.kind.startswith("empty"):
        raise ValueError(f"unknown hard case {case.kind!r}")
    return multi_star_scene(stars, sigma_n=case.sigma_n, seed=np.random.SeedSequence(
        [case.seed, 11, int(10 * case.sigma_n)]), background=bg,
        straylight=StrayLightConfig(strength=case.straylight), target=0 if stars else None,
        seq_id=f"{case.kind}_{case.seed}")


def evaluate_hard_case(case: HardCase) -> SceneRecord:
    """Simulate and evaluate one :class:`HardCase` with the paper's pipeline and ours."""
    sequence, truth = simulate_hard_case(case)
    return evaluate_scene(sequence, truth, sigma_n=case.sigma_n, methods=METHODS,
                          key=dataclasses.asdict(case) | {"label": case.label})


def sweep_cases(full: bool, seed: int, per_cell: int | None = None,
                magnitudes: tuple[float, ...] = SWEEP_MAGNITUDES,
                sigmas: tuple[float, ...] = SWEEP_SIGMAS):
    """Single-star cases of the magnitude sweep: ``per_cell`` random y phases per cell
    (default 20 with ``full``, else 1), drawn apart from the paper's grids (seed + 1)."""
    per_cell = per_cell or (FULL_PER_CELL if full else 1)
    cases = single_star_cases(magnitudes, sigmas, PAPER_Y_FRACS, seed=seed + 1)
    return random_phases(cases, per_cell, np.random.default_rng([seed, PHASE_STREAM]))


def limiting_magnitude(precision: dict[float, float], recall: dict[float, float],
                       required: float = REQUIRED) -> float:
    """Faintest magnitude with precision and recall >= ``required`` there and at every brighter
    magnitude of the grid (NaN when the brightest already fails)."""
    best = float("nan")
    for m in sorted(precision):
        if precision[m] < required or recall[m] < required:
            break
        best = m
    return best


def _sweep_table(records) -> tuple[pd.DataFrame, dict]:
    rows: dict[str, dict[str, float]] = {}
    limits: dict[tuple[str, float], float] = {}
    for sigma, recs in group_records(records, "sigma_n").items():
        groups = group_records(recs, "magnitude")
        for method in METHODS:
            counts = {m: detection_counts(g, method) for m, g in groups.items()}
            p = {m: c.precision for m, c in counts.items()}
            r = {m: c.recall for m, c in counts.items()}
            name = "Ours" if method == "ours" else "Paper's method"
            rows[f"{name} eps_p, sigma_n = {sigma:g}"] = {f"{m:.2f}": 100 * v
                                                          for m, v in p.items()}
            rows[f"{name} eps_r, sigma_n = {sigma:g}"] = {f"{m:.2f}": 100 * v
                                                          for m, v in r.items()}
            limits[(method, sigma)] = limiting_magnitude(p, r)
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "% / magnitude"
    return table, limits


def _false_tracks(rec: SceneRecord, method: str) -> int:
    """Reported tracks beyond the number of true stars (all of them on a star-free sequence)."""
    n_true = max((len(t) for t in rec.truth), default=0)
    return max(rec.n_stars.get(method, 0) - n_true, 0)


def _hard_table(records) -> pd.DataFrame:
    rows: dict[str, dict[str, float]] = {}
    by_label: dict[str, list] = {}
    for rec in records:
        by_label.setdefault(rec.key["label"], []).append(rec)
    for label, recs in by_label.items():
        row: dict[str, float] = {"sequences": float(len(recs))}
        for method in METHODS:
            name = "ours" if method == "ours" else "paper"
            c = detection_counts(recs, method)
            row[f"eps_p {name} (%)"] = 100 * c.precision
            row[f"eps_r {name} (%)"] = 100 * c.recall
            row[f"FP {name}"] = float(c.fp)
            row[f"extra tracks {name}"] = float(sum(_false_tracks(r, method) for r in recs))
        rows[label] = row
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "case"
    return table


def run(
    *,
    full: bool = False,
    seed: int = 0,
    out_dir: Path | None = None,
    progress: bool = True,
    per_cell: int | None = None,
    hard_per_kind: int | None = None,
    magnitudes: tuple[float, ...] = SWEEP_MAGNITUDES,
    sigmas: tuple[float, ...] = SWEEP_SIGMAS,
    workers: int | None = None,
) -> Reproduction:
    """Limiting magnitude (ours vs the paper's detector), hard cases and star-free sequences.

    Parameters
    ----------
    full : bool
        20 y phases per (M, sigma_n) of the sweep and 25 sequences per hard case; otherwise
        ``per_cell`` (default 1) and ``hard_per_kind`` (default 2).
    seed, out_dir, progress, workers
        As in :func:`giirs.reproduce.table3.run`.
    magnitudes, sigmas : tuple of float
        Axes of the sweep (default: 5.0 .. 10.0 step 0.25 at sigma_n = 6 and 10).
    """
    cases = sweep_cases(full, seed, per_cell, magnitudes, sigmas)
    sweep = run_sweep(cases, METHODS, out_dir=out_dir, progress=progress, workers=workers)
    sweep_table, limits = _sweep_table(sweep)
    n_hard = hard_per_kind or (25 if full else 2)
    hard = [HardCase(k, 6.0, 1000 * seed + i) for k in HARD_KINDS for i in range(n_hard)]
    hard += [HardCase(k, s, 1000 * seed + i, straylight=st) for k, s, st in EMPTY_KINDS
             for i in range(n_hard)]
    hard_records = parallel_map(evaluate_hard_case, hard, progress=progress, workers=workers,
                                desc="hard cases")
    hard_table = _hard_table(hard_records)
    lim_rows = {}
    for sigma in sigmas:
        ours, paper = limits[("ours", sigma)], limits[("paper", sigma)]
        lim_rows[f"sigma_n = {sigma:g}"] = {
            "ours": ours, "paper's method": paper, "ours - paper (mag)": ours - paper,
            "goal (>= 0.5 mag deeper)": "met" if ours - paper >= 0.5 else "NOT met"}
    lim_table = pd.DataFrame.from_dict(lim_rows, orient="index")
    lim_table.index.name = "limiting magnitude"
    figures: dict[str, Path] = {}
    if out_dir is not None:  # the two detail tables go beside the main one
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        for name, t in (("sweep", sweep_table), ("hard", hard_table)):
            figures[f"limiting_{name}"] = Path(out_dir) / f"limiting_{name}.csv"
            t.to_csv(figures[f"limiting_{name}"])
    repro = Reproduction(
        "limiting", "Limiting magnitude (precision and recall >= 99 %), ours vs the paper's "
        "detector", lim_table, "", figures)
    per = per_cell or (FULL_PER_CELL if full else 1)
    repro.notes = (
        f"Sweep: M = {magnitudes[0]:g} .. {magnitudes[-1]:g} ({len(magnitudes)} values); "
        f"sigma_n = {', '.join(f'{s:g}' for s in sigmas)}; {per} random y phases per cell "
        f"({len(cases)} sequences), seed {seed}; per-frame detection protocol (1.5 px). Limiting "
        "magnitude: faintest M with eps_p and eps_r >= 99 % there and at every brighter M.\n\n"
        "#### Magnitude sweep (%)\n\n" + _md(sweep_table) + "\n\n"
        f"#### Hard cases and star-free sequences ({n_hard} sequences each)\n\n"
        + _md(hard_table) + "\n\n" + (__doc__ or "").split("\n\n", 1)[1].strip()
    )
    repro.sweep = sweep_table  # type: ignore[attr-defined]
    repro.hard = hard_table  # type: ignore[attr-defined]
    return repro


def _md(table: pd.DataFrame) -> str:
    return markdown_table(table, floatfmt="{:.2f}")

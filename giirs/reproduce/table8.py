"""Paper Table 8: execution success ratio by day, non-midnight and midnight (Section V-A).

Simulated days on the paper's schedule (:func:`giirs.simulate.schedule.paper_day`: one
sequence every ``step`` minutes of local solar time, the paper's stars, the calibrated
midnight stray light) go through both methods: our implementation of the paper's
(``PipelineConfig.paper()``) and ours (``PipelineConfig()``). Per day and method the table gives
the execution success ratio (DESIGN.md section 4) outside and inside local 22:30-01:30, beside
the paper's, and the rate of wrong centroids (status ok, more than 0.5 px off). The goals of
issue 12 are printed as PASS / FAIL lines in the notes. Default: 2 days every 45 minutes;
``--full``: the paper's 6 days every 3 minutes (2880 sequences). Outcomes are cached in
``<out>/.cache`` (:mod:`giirs.reproduce.cache`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.parallel import parallel_map
from giirs.reproduce import Reproduction, cache
from giirs.reproduce.common import cache_dir_for
from giirs.reproduce.table8_eval import METHODS, Outcome, evaluate
from giirs.simulate.schedule import PAPER_DAYS, paper_day_sequence

__all__ = ["PAPER_TABLE8", "GOALS", "Job", "run_jobs", "success_table", "goal_lines", "run"]

#: Paper Table 8: date -> (non-midnight %, midnight %).
PAPER_TABLE8: dict[str, tuple[float, float]] = {
    "2017-04-12": (98.25, 75.78), "2017-04-13": (98.70, 78.62), "2017-04-14": (98.67, 79.27),
    "2017-04-15": (98.56, 78.40), "2017-04-16": (98.72, 73.91), "2017-04-17": (98.14, 66.67),
}
#: Issue 12's goals: (method, period, low %, high %) of the success ratio over all days.
GOALS: tuple[tuple[str, str, float, float], ...] = (
    ("paper", "midnight", 66.0, 80.0), ("paper", "non-midnight", 97.5, 99.5),
    ("ours", "midnight", 98.0, 100.0), ("ours", "non-midnight", 99.8, 100.0),
)
#: Goal on our wrong centroids, percent of the sequences, day or night.
MAX_WRONG_PCT = 0.2
#: Record version of the cached outcomes (bump when :class:`Outcome` changes).
VERSION = 1
#: Small default sample and the full run: (days, minutes between sequences).
SMALL, FULL = (PAPER_DAYS[:2], 45.0), (PAPER_DAYS, 3.0)


@dataclasses.dataclass(frozen=True)
class Job:
    """One simulated sequence of a day: its date, index and the day's step and seed."""

    date: str
    k: int
    step: float
    seed: int

    @property
    def key(self) -> str:
        return f"{self.date}/{self.step:g}/{self.seed}/{self.k}"

    def __call__(self) -> list[dict]:
        seq, truth = paper_day_sequence(self.date, self.k, step_minutes=self.step,
                                        seed=self.seed)
        return [{"key": self.key, "date": self.date, **evaluate(seq, truth, m).to_json()}
                for m in METHODS]


def _call(job: Job) -> list[dict]:
    return job()


def run_jobs(jobs: Sequence[Job], *, cache_dir: Path | None, progress: bool = False,
             workers: int | None = None) -> pd.DataFrame:
    """Outcomes of every job and method (one row each), reusing cached ones."""
    known: dict[str, list[dict]] = {}
    path = key = None
    if cache_dir is not None:
        key = cache.cache_key(VERSION)
        path = Path(cache_dir) / f"table8_{key}.json"
        for rows in cache.read_cache(path, VERSION, key, _decode):
            known[rows[0]["key"]] = rows
    todo = [j for j in jobs if j.key not in known]
    for rows in parallel_map(_call, todo, progress=progress, workers=workers,
                             desc="table8"):
        known[rows[0]["key"]] = rows
    if path is not None and todo:
        cache.write_cache(path, VERSION, key, known.values())
    rows = [r for j in jobs for r in known[j.key]]
    frame = pd.DataFrame(rows)
    frame["error_px"] = frame["error_px"].astype(float)
    return frame


def _decode(doc: object) -> list[dict]:
    if not (isinstance(doc, list) and doc and all(isinstance(r, dict) for r in doc)):
        raise ValueError("not a list of outcomes")
    for r in doc:
        Outcome.from_json({k: v for k, v in r.items() if k not in ("key", "date")})
    return doc


def _pct(values: Iterable[bool]) -> float:
    v = np.asarray(list(values), dtype=float)
    return float(100.0 * v.mean()) if v.size else float("nan")


def success_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Per day (and all days): the paper's, our paper's method's and our success ratios (%),
    wrong centroids (%) and the number of sequences."""
    rows = {}
    for date, day in [*frame.groupby("date"), ("all days", frame)]:
        paper = PAPER_TABLE8.get(date, (float("nan"),) * 2) if date != "all days" else (
            float(np.mean([v[0] for v in PAPER_TABLE8.values()])),
            float(np.mean([v[1] for v in PAPER_TABLE8.values()])))
        row = {"paper: non-midnight": paper[0], "paper: midnight": paper[1]}
        for m in METHODS:
            d = day[day["method"] == m]
            label = "paper's method" if m == "paper" else "ours"
            row[f"{label}: non-midnight"] = _pct(d.loc[~d["midnight"], "success"])
            row[f"{label}: midnight"] = _pct(d.loc[d["midnight"], "success"])
            row[f"{label}: wrong centroids"] = _pct(d["wrong"])
        ours = day[day["method"] == "ours"]
        row["sequences (midnight)"] = f"{len(ours)} ({int(ours['midnight'].sum())})"
        rows[date] = row
    table = pd.DataFrame(rows).T
    table.index.name = "date"
    return table


def goal_lines(frame: pd.DataFrame) -> list[str]:
    """The goals of issue 12 over all days, each a PASS or FAIL line with the figure."""
    lines = []
    for method, period, lo, hi in GOALS:
        d = frame[(frame["method"] == method) & (frame["midnight"] == (period == "midnight"))]
        v = _pct(d["success"])
        ok = lo <= v <= hi
        span = f">= {lo:g} %" if hi >= 100 else f"{lo:g}-{hi:g} %"
        label = "paper's method" if method == "paper" else "ours"
        lines.append(f"{'PASS' if ok else 'FAIL'}: {label}, {period} success {v:.2f} % "
                     f"(goal {span}, {len(d)} sequences)")
    for period, mask in (("non-midnight", ~frame["midnight"]), ("midnight", frame["midnight"])):
        d = frame[(frame["method"] == "ours") & mask]
        v = _pct(d["wrong"])
        lines.append(f"{'PASS' if v <= MAX_WRONG_PCT else 'FAIL'}: ours, {period} wrong "
                     f"centroids {v:.2f} % (goal <= {MAX_WRONG_PCT:g} %)")
    return lines


def run(*, full: bool = False, seed: int = 0, out_dir: Path | None = None,
        progress: bool = True, workers: int | None = None,
        days: Sequence[str] | None = None, step: float | None = None) -> Reproduction:
    """Reproduce Table 8 (see the module docstring); ``days`` and ``step`` override the
    sample."""
    base_days, base_step = FULL if full else SMALL
    days = tuple(days or base_days)
    step = float(step or base_step)
    n = int(1440 // step)
    jobs = [Job(d, k, step, seed) for d in days for k in range(n)]
    frame = run_jobs(jobs, cache_dir=cache_dir_for(out_dir), progress=progress,
                     workers=workers if workers is not None else (2 if len(jobs) >= 100 else 1))
    table = success_table(frame)
    goals = goal_lines(frame)
    notes = (f"{len(days)} day(s), a sequence every {step:g} min of local solar time, seed "
             f"{seed}: the paper's stars (Hipparcos, V < 7.0, |Dec| <= 11.5 deg) at sigma_n = 4 "
             "under the calibrated stray light (docs/simulator.md). Success: status ok, the "
             "predicted star identified, its fitted centroid at t_ref within 0.5 px of the "
             "truth (DESIGN.md section 4); wrong centroids: status ok but more than 0.5 px "
             "off. Midnight: local 22:30-01:30. The paper's figures are from 23,078 in-orbit "
             "centroidings.\n\n" + "\n".join(f"- {g}" for g in goals))
    return Reproduction("table8", "Table 8: execution success ratio (%)", table, notes)

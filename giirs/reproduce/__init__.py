"""Reproductions of the paper's and the chapter's tables, one module per table.

Each module ``giirs.reproduce.<name>`` defines

    run(*, full: bool = False, seed: int = 0, out_dir: Path | None = None,
        progress: bool = True) -> Reproduction

which simulates (a small sample by default, the paper's full grid with ``full=True``), measures
and returns a :class:`Reproduction`; ``Reproduction.write(out_dir)`` stores the markdown and CSV
tables (and figures) next to each other. ``giirs reproduce NAME`` runs one of them.

The single-star reproductions share their machinery: ``common`` evaluates a simulated sequence
with every method into a record and runs many cases (in parallel, through the record cache of
``cache``: versioned JSON in ``<out>/.cache``), ``tables`` turns records into table rows (the
paper's figures beside ours), and ``sweep`` is the one pass of Tables 3, 4, 6, 7 and Fig. 15
(cases, run, group, paper columns, notes). ``figures`` draws and saves their PNGs.
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import pandas as pd

from giirs.outputs import atomic_write, write_text

#: Reproducible items and the module that computes each.
REGISTRY: dict[str, str] = {}


def register(name: str, module: str) -> None:
    """Make ``giirs reproduce NAME`` run ``module.run``."""
    REGISTRY[name] = module


@dataclasses.dataclass
class Reproduction:
    """A reproduced table: ours beside the paper's, with notes on how it was computed."""

    name: str
    title: str
    table: pd.DataFrame
    notes: str = ""
    figures: dict[str, Path] = dataclasses.field(default_factory=dict)

    def to_markdown(self) -> str:
        text = f"### {self.title}\n\n{markdown_table(self.table)}\n"
        if self.notes:
            text += f"\n{self.notes}\n"
        return text

    def write(self, out_dir: str | Path) -> list[Path]:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        md = out / f"{self.name}.md"
        csv = out / f"{self.name}.csv"
        write_text(md, self.to_markdown())
        atomic_write(csv, self.table.to_csv)
        return [md, csv, *self.figures.values()]


def markdown_table(table: pd.DataFrame, floatfmt: str = "{:.4f}") -> str:
    """A GitHub markdown table of ``table`` (index as first column)."""

    def cell(v: object) -> str:
        if isinstance(v, float):
            return "" if v != v else floatfmt.format(v)
        return str(v)

    head = [str(table.index.name or "")] + [str(c) for c in table.columns]
    rows = [[cell(i)] + [cell(v) for v in row]
            for i, row in zip(table.index, table.itertuples(index=False), strict=True)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def load(name: str):
    """The ``run`` function of a registered reproduction."""
    if name not in REGISTRY:
        raise KeyError(f"unknown reproduction {name!r}; choose from {sorted(REGISTRY)}")
    return importlib.import_module(REGISTRY[name]).run


# Paper (Zhang et al. 2019): detection, centroiding. Registered here so --help lists them.
for _name in ("table3", "table4", "table6", "table7", "fig15"):
    register(_name, f"giirs.reproduce.{_name}")
# Paper Table 2 and 5 (catalogue, recognition); chapter 2 figures.
for _name in ("table2", "table5", "chapter"):
    register(_name, f"giirs.reproduce.{_name}")
register("limiting", "giirs.reproduce.limiting")
# Paper Table 8 (in-orbit success by day and midnight) and the stronger stray light.
register("table8", "giirs.reproduce.table8")
register("straylight", "giirs.reproduce.straylight")
register("table8-calibration", "giirs.reproduce.table8_calibration")
# Chapter 2.4-2.5: centroiding methods and the pixel-frequency (S-curve) error.
register("chapter-centroids", "giirs.reproduce.chapter_centroids")
register("chapter-scurve", "giirs.reproduce.chapter_scurve")

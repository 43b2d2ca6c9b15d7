# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The paper's and the chapter's tables, reproduced
#
# Every reproduction registered with `giirs reproduce` (the paper's Tables 2-8 and Fig. 15, the
# book chapter's catalogue, centroiding and S-curve figures, the limiting magnitude), each in
# its small default form, beside the published numbers, with a plot. The same tables come out
# of `giirs reproduce all --out DIR`; `giirs reproduce NAME --full` runs a paper's whole grid.
#
# Set `GIIRS_REPRO_DIR` to a folder written by `giirs reproduce` to read its outputs instead of
# recomputing them.

# %% tags=["parameters"]
import os
from pathlib import Path

ROOT = Path(os.environ.get("GIIRS_ROOT", Path.cwd().parent if Path.cwd().name == "notebooks"
                           else Path.cwd()))
OUT = Path(os.environ.get("GIIRS_OUT", ROOT / "out" / "notebooks")) / "paper_tables"
READ_FROM = os.environ.get("GIIRS_REPRO_DIR")  # a `giirs reproduce` output folder, or None
SMALL = bool(os.environ.get("GIIRS_NOTEBOOK_SMALL"))  # the tests' quick run
SMALL_NAMES = ("table4", "table7")  # the quickest reproductions (a few seconds each)
SEED = 0

# %%
import re

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, Markdown, display

plt.rcParams["figure.dpi"] = 80  # keeps the executed notebook small

from giirs.reproduce import REGISTRY, Reproduction, load

names = sorted(REGISTRY)
print("registered:", ", ".join(names))
if "table8" not in REGISTRY:
    print("Table 8 (in-orbit execution success by local time) is not reproduced in this "
          "version: no 'table8' in the registry")
if SMALL:
    names = [n for n in names if n in SMALL_NAMES]
print("shown here:", ", ".join(names))


# %%
def _png_prefix(name: str) -> str:
    return name.replace("-", "_")


def read_reproduction(name: str, folder: Path) -> Reproduction:
    """A reproduction from the markdown, CSV and PNG files `giirs reproduce` wrote."""
    md = (folder / f"{name}.md").read_text()
    title = md.splitlines()[0].lstrip("# ").strip()
    notes = md.split("\n\n", 2)[2].strip() if md.count("\n\n") >= 2 else ""
    table = pd.read_csv(folder / f"{name}.csv", index_col=0)
    longer = [_png_prefix(n) for n in REGISTRY if n != name and n.startswith(name)]
    figures = {p.stem: p for p in sorted(folder.glob(f"{_png_prefix(name)}*.png"))
               if not any(p.stem.startswith(o) for o in longer)}
    return Reproduction(name, title, table, notes, figures)


def reproduction(name: str) -> Reproduction:
    """Read it from READ_FROM when there, else compute it (small default) into OUT."""
    if READ_FROM and (Path(READ_FROM) / f"{name}.csv").is_file():
        return read_reproduction(name, Path(READ_FROM))
    rep = load(name)(full=False, seed=SEED, out_dir=OUT, progress=False)
    rep.write(OUT)
    return rep


# %% [markdown]
# One plot per table, drawn from the table itself: where the rows come in
# "... (paper)" / "... (ours)" pairs, each pair as two lines over the columns (dashed: the
# paper); otherwise the published column(s) beside ours as bars.

# %%
# Published columns: "paper ...", "chapter ..." (not "paper's method", our implementation).
PAPER = re.compile(r"\b(paper|chapter)\b(?!'s)", re.I)


def _numeric(table: pd.DataFrame) -> pd.DataFrame:
    return table.apply(pd.to_numeric, errors="coerce")


def plot_reproduction(rep: Reproduction, max_series: int = 8):
    """Ours beside the published numbers, from the reproduction's table."""
    table = _numeric(rep.table)
    rows = [str(r) for r in table.index]
    pairs = [(r, r.replace("(paper)", "(ours)")) for r in rows
             if r.endswith("(paper)") and r.replace("(paper)", "(ours)") in rows]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    if pairs:
        x = np.arange(table.shape[1])
        for k, (paper, ours) in enumerate(pairs[:max_series]):
            color = f"C{k}"
            ax.plot(x, table.loc[paper], "--o", color=color, ms=3)
            ax.plot(x, table.loc[ours], "-o", color=color, ms=3,
                    label=ours.replace(" (ours)", ""))
        # The rows of our own pipeline have no published counterpart: solid black.
        mine = [r for r in rows if r.startswith("Ours") and table.loc[r].notna().all()
                and "FP" not in r]
        for k, row in enumerate(mine[:3]):
            ax.plot(x, table.loc[row], "-s", color=str(0.1 + 0.25 * k), ms=3, label=row)
        ax.set_xticks(x, [str(c) for c in table.columns], rotation=30, fontsize=7)
        ax.legend(fontsize=7, ncol=2)
    else:
        cols = [c for c in table.columns if table[c].notna().any()]
        if any("%" in str(c) for c in cols):  # rates beside counts: plot the rates
            cols = [c for c in cols if "%" in str(c)]
        published = [c for c in cols if PAPER.search(str(c))]
        ours = [c for c in cols if c not in published][: max(1, max_series - len(published))]
        shown = table[published + ours].dropna(how="all")
        if shown.empty or len(shown) > 40:
            plt.close(fig)
            return None
        shown.index = [str(i)[:28] for i in shown.index]  # long row names: cut for the axis
        shown.plot.bar(ax=ax, width=0.8, fontsize=7)
        values = shown.to_numpy(dtype=float)
        positive = values[np.isfinite(values) & (values > 0)]
        if positive.size and positive.max() > 100 * positive.min():  # quantities of all sizes
            ax.set_yscale("log")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside the bars
        ax.set_xlabel(str(table.index.name or ""), fontsize=8)
    ax.set_title(rep.title, fontsize=9)
    fig.tight_layout()
    return fig


# %%
reproductions = {}
for name in names:
    rep = reproductions[name] = reproduction(name)
    display(Markdown(rep.to_markdown()))
    if plot_reproduction(rep) is not None:
        plt.show()
    for path in rep.figures.values():  # the reproduction's own figures (and extra tables)
        if Path(path).suffix == ".png":
            display(Image(filename=str(path), width=640))

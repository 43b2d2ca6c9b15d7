"""The PSF-mismatch table, its summary, the issue's goals as PASS / FAIL lines and the figure.

Records of :mod:`giirs.reproduce.psf_mismatch` are grouped into cells (true PSF, sigma_n, M).
Per cell: the bounds' eps_o (true PSF known, and its scale free), each method's eps_o over the
frames it reports (DESIGN.md section 4), its ratio to the known-PSF bound, and the rate of the
misfit flag. A goal over many cells is judged on the mean of the cells' ratios (the sampling
error of one cell's eps_o is ~ 1 / sqrt(2 n) for n sequences, 20 % at n = 12, larger than the
margins of the goals); the worst cell is printed beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.evaluate import crlb_errors
from giirs.reproduce import Reproduction, markdown_table
from giirs.reproduce.figures import pyplot, save
from giirs.reproduce.psf_mismatch import CIRCULAR, TRUE_PSFS, MismatchRecord
from giirs.reproduce.tables import centroid_summary
from giirs.simulate.psf_families import GaussianPsf, parse_psf_spec

__all__ = ["LABELS", "cell_table", "display_table", "summary_table", "goal_lines", "figure",
           "reproduction"]

#: Column labels of the methods.
LABELS: dict[str, str] = {"fixed": "fixed 0.3 px", "estimate": "estimate",
                          "calibrated": "calibrated", "paper": "COM + LSF"}
#: The issue's thresholds: ratios to the known-PSF bound, the noiseless error, flag rates.
ESTIMATE_RATIO, CALIBRATED_RATIO, EXACT_RATIO = 1.3, 1.15, 1.1
CALIBRATED_NOISELESS_PX = 0.005
FLAG_HIT_RATE, FLAG_FALSE_RATE = 0.95, 0.01
#: "30 % off": the listed Gaussians at least this far from 0.3 px in relative width.
OFF_BY = 0.3
#: Where the misfit flag must fire: bright enough and little noise.
FLAG_MAX_MAGNITUDE, FLAG_MAX_SIGMA = 5.5, 6.0


def _cells(records: Sequence[MismatchRecord]) -> dict[tuple[str, float, float], list]:
    order = {p.spec: k for k, p in enumerate(TRUE_PSFS)}
    out: dict[tuple[str, float, float], list] = {}
    for r in records:
        out.setdefault((r.key["psf"], float(r.key["sigma_n"]), float(r.key["magnitude"])),
                       []).append(r)
    return dict(sorted(out.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1:])))


def _bound(recs: Sequence[MismatchRecord], attr: str) -> float:
    s = np.concatenate([getattr(r, attr) for r in recs])
    return crlb_errors(s[:, 0], s[:, 1]).eps_o


def cell_table(records: Sequence[MismatchRecord], methods: Sequence[str]) -> pd.DataFrame:
    """One row per (true PSF, sigma_n, M): bounds, eps_o, ratios, flag rates, misses."""
    rows = []
    for (psf, sigma, mag), recs in _cells(records).items():
        row = {"psf": psf, "sigma_n": sigma, "M": mag, "sequences": len(recs),
               "CRLB": _bound(recs, "crlb"), "CRLB PSF free": _bound(recs, "crlb_free")}
        for m in methods:
            s = centroid_summary(recs, m)
            row[LABELS[m]] = s.errors.eps_o
            row[f"{LABELS[m]} / CRLB"] = s.errors.eps_o / row["CRLB"] if row["CRLB"] > 0 \
                else float("nan")
            row[f"{LABELS[m]} missed"] = s.frames_missed
        for m in methods:
            flags = np.array([r.flagged[m] for r in recs], dtype=float)
            row[f"flag {LABELS[m]} %"] = 100.0 * float(np.nanmean(flags)) \
                if np.isfinite(flags).any() else float("nan")
        rows.append(row)
    table = pd.DataFrame(rows)
    table.index = [f"{r.psf}, s_n={r.sigma_n:g}, M={r.M:g}" for r in table.itertuples()]
    table.index.name = "true PSF, sigma_n, M"
    flag_cols = [c for c in table.columns if c.startswith("flag ")]
    return table.drop(columns=[c for c in flag_cols if table[c].isna().all()])


def display_table(table: pd.DataFrame) -> pd.DataFrame:
    """The cell table as printed: the cell in the index only, miss counts where there are any."""
    drop = ["psf", "sigma_n", "M"] + [c for c in table.columns
                                      if c.endswith(" missed") and not table[c].any()]
    return table.drop(columns=drop)


def summary_table(table: pd.DataFrame, methods: Sequence[str], min_sigma: float = 2.0
                  ) -> pd.DataFrame:
    """Per true PSF, the mean over its cells at sigma_n >= ``min_sigma`` of each method's
    eps_o / CRLB, and of the PSF-free bound over the known one."""
    sub = table[table["sigma_n"] >= min_sigma]
    out = pd.DataFrame({"width (FWHM / 2.355), px": [parse_psf_spec(p).width_px
                                                     for p in sub["psf"].unique()]},
                       index=sub["psf"].unique())
    out["CRLB PSF free / CRLB"] = (sub["CRLB PSF free"] / sub["CRLB"]).groupby(
        sub["psf"], sort=False).mean()
    for m in methods:
        out[f"{LABELS[m]} / CRLB"] = sub.groupby("psf", sort=False)[f"{LABELS[m]} / CRLB"].mean()
    out.index.name = f"true PSF (sigma_n >= {min_sigma:g}, mean over cells)"
    return out


def _ratio_goal(table: pd.DataFrame, method: str, psfs: Sequence[str], limit: float,
                what: str) -> str:
    col = f"{LABELS[method]} / CRLB"
    if col not in table:
        return f"n/a  {what}: method {method!r} not available"
    sub = table[table["psf"].isin(psfs) & (table["sigma_n"] >= 2.0)]
    if sub.empty or sub[col].isna().all():
        return f"n/a  {what}: no cell in this sample"
    per_psf = sub.groupby("psf")[col].mean()
    worst_psf, worst = per_psf.idxmax(), float(per_psf.max())
    cell = sub[col].idxmax()
    verdict = "PASS" if worst <= limit else "FAIL"
    return (f"{verdict} {what}: worst PSF {worst_psf} mean {worst:.3f}x (limit {limit}x); "
            f"worst cell {cell} {float(sub[col].max()):.3f}x; mean over PSFs "
            f"{float(per_psf.mean()):.3f}x")


def _flag_rate(records: Sequence[MismatchRecord], method: str, keep) -> tuple[float, int]:
    flags = np.array([r.flagged.get(method, np.nan) for r in records if keep(r.key)], float)
    flags = flags[np.isfinite(flags)]
    return (float(flags.mean()) if flags.size else float("nan")), int(flags.size)


def goal_lines(table: pd.DataFrame, records: Sequence[MismatchRecord],
               methods: Sequence[str]) -> list[str]:
    """The goals of issue 11 as ``PASS`` / ``FAIL`` / ``n/a`` lines with the measured figures."""
    every = [p.spec for p in TRUE_PSFS]
    exact = GaussianPsf(0.3).spec
    lines = [
        _ratio_goal(table, "estimate", CIRCULAR, ESTIMATE_RATIO,
                    "per-sequence estimate <= 1.3x known-PSF CRLB, circular PSFs, sigma_n >= 2"),
        _ratio_goal(table, "calibrated", every, CALIBRATED_RATIO,
                    "calibrated <= 1.15x known-PSF CRLB, every PSF, sigma_n >= 2"),
    ]
    col = LABELS["calibrated"]
    zero = table[table["sigma_n"] == 0.0]
    if col in table and not zero.empty and zero[col].notna().any():
        worst = float(zero[col].max())
        lines.append(f"{'PASS' if worst <= CALIBRATED_NOISELESS_PX else 'FAIL'} calibrated "
                     f"eps_o <= {CALIBRATED_NOISELESS_PX} px at sigma_n = 0: worst cell "
                     f"{zero[col].idxmax()} {worst:.4f} px")
    else:
        lines.append("n/a  calibrated eps_o <= 0.005 px at sigma_n = 0: not in this sample")
    for m in ("fixed", "estimate"):
        lines.append(_ratio_goal(table, m, [exact], EXACT_RATIO,
                                 f"{LABELS[m]} on the exact 0.3 px Gaussian <= 1.1x CRLB, "
                                 "sigma_n >= 2"))
    off = [p.spec for p in TRUE_PSFS if isinstance(p, GaussianPsf)
           and abs(p.sigma / 0.3 - 1.0) >= OFF_BY - 1e-9]
    rate, n = _flag_rate(records, "fixed", lambda k: k["psf"] in off and k["magnitude"]
                         <= FLAG_MAX_MAGNITUDE and k["sigma_n"] <= FLAG_MAX_SIGMA)
    what = (f"misfit flag with the fixed 0.3 px fit on PSFs >= 30 % off ({', '.join(off)}), "
            f"M <= 5.5, sigma_n <= 6: >= 95 %")
    lines.append(f"n/a  {what}: no misfit key in the records" if rate != rate else
                 f"{'PASS' if rate >= FLAG_HIT_RATE else 'FAIL'} {what}: {100 * rate:.1f} % "
                 f"of {n}")
    gaussians = [p.spec for p in TRUE_PSFS if isinstance(p, GaussianPsf)]
    for m, psfs in (("fixed", [exact]), ("estimate", gaussians), ("calibrated", gaussians)):
        if m not in methods:
            continue
        rate, n = _flag_rate(records, m, lambda k, psfs=psfs: k["psf"] in psfs)
        what = f"misfit false alarms, {LABELS[m]} with the right model ({', '.join(psfs)}): <= 1 %"
        lines.append(f"n/a  {what}: no misfit key in the records" if rate != rate else
                     f"{'PASS' if rate <= FLAG_FALSE_RATE else 'FAIL'} {what}: "
                     f"{100 * rate:.1f} % of {n}")
    return lines


def figure(summary: pd.DataFrame, methods: Sequence[str], path: Path) -> Path:
    """eps_o / known-PSF CRLB per method: against the width of the Gaussian PSFs (left) and for
    the other shapes, of about the 0.3 px core, beside the exact 0.3 px Gaussian (right)."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(9.0, 4.2), sharey=True,
                                      gridspec_kw={"width_ratios": [3, 2]})
    gauss = np.array([parse_psf_spec(p).name == "gaussian" for p in summary.index])
    width = summary["width (FWHM / 2.355), px"]
    shapes = [GaussianPsf(0.3).spec] + list(summary.index[~gauss])
    shapes = [p for p in shapes if p in summary.index]
    for m, marker in zip(methods, "osD^", strict=False):
        col = f"{LABELS[m]} / CRLB"
        line, = left.plot(width[gauss], summary[col][gauss], marker=marker, label=LABELS[m])
        right.plot(range(len(shapes)), summary.loc[shapes, col], marker=marker, ls="none",
                   color=line.get_color())
    bound = summary["CRLB PSF free / CRLB"]
    left.plot(width[gauss], bound[gauss], "k--", lw=0.8, label="CRLB PSF free")
    right.plot(range(len(shapes)), bound[shapes], "k_", ms=14)
    for ax in (left, right):
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
    left.axvline(0.3, color="grey", lw=0.6, ls=":")
    left.set_xlabel("sigma of the true Gaussian PSF, px (the fit assumes 0.3)")
    left.set_ylabel("eps_o / CRLB (true PSF known)")
    right.set_xticks(range(len(shapes)), ["gauss 0.3" if p == GaussianPsf(0.3).spec else
                                          parse_psf_spec(p).name for p in shapes])
    right.set_xlim(-0.5, len(shapes) - 0.5)
    right.set_xlabel("other true PSFs (core width ~0.3 px)")
    left.legend(fontsize=8)
    fig.suptitle("Centroid error vs the true PSF (sigma_n >= 2, mean over cells)", fontsize=10)
    return save(fig, path)


def reproduction(records: Sequence[MismatchRecord], methods: Sequence[str], *, full: bool,
                 seed: int, n_cases: int, out_dir: Path | None) -> Reproduction:
    """The :class:`Reproduction`: the cell table, with the goals and the summary in the notes."""
    table = cell_table(records, methods)
    summary = summary_table(table, methods)
    missing = [m for m in ("estimate", "calibrated") if m not in methods]
    grid = "the full grid" if full else "the small default sample (--full: the whole grid)"
    notes = [
        f"{n_cases} sequences, {grid}, seed {seed}. eps_o in px; CRLB: E|e| of an efficient "
        "unbiased estimator with the true PSF known; 'CRLB PSF free': with its scale a "
        "nuisance parameter (giirs.reproduce.psf_bound); ratios to the known-PSF CRLB.",
        "",
        "Goals (issue 11; a goal over several cells is judged on the mean of the cells' "
        "ratios, the worst cell beside it):",
        "",
        *[f"    {line}" for line in goal_lines(table, records, methods)],
        "",
        markdown_table(summary, "{:.3f}"),
    ]
    if missing:
        notes += ["", f"Not run: {', '.join(missing)} (this installation has no PSF "
                      "estimation or no giirs.psf_calibration)."]
    figures = {}
    if out_dir is not None:
        figures["psf_mismatch"] = figure(summary, methods, Path(out_dir) / "psf_mismatch.png")
    return Reproduction("psf-mismatch", "PSF mismatch: eps_o per true PSF and method vs the "
                        "CRLB (px)", display_table(table), "\n".join(notes), figures)

"""Chapter Section 2.4.3: accuracy of the centroiding methods (Figs. 2.14-2.17), and the same
methods on GIIRS sequences.

The chapter's experiment: 20 x 20 images with one star at (10, 10), PSF radius (sigma) 1 px,
background 20, white noise sigma_N 0-10, magnitudes 1-6 with a centred 5.5 Mv star just
reaching the 8-bit saturation of 255, binary threshold T = 20 + 5 sigma_N, T' = T + 20,
1000 trials per point, deviation e_p and standard deviation sigma_p (2.37):

* Fig. 2.14: e_p against sigma_N (magnitude 5, as in the chapter's quoted figures);
* Fig. 2.15: the same after a 3 x 3 neighbourhood average, T unchanged (the chapter gives no
  other; with T from the filtered noise, sigma_N / 3, the centroid's gain disappears:
  ``chapter_point(..., rescale_threshold=True)``);
* Fig. 2.16: e_p against magnitude at sigma_N = 5;
* Fig. 2.17: the threshold method's e_p against T' = T + 10 ... T + 60 (sigma_N = 8, M 5).

Every point is run twice: with the star exactly on (10, 10), a pixel centre, as the chapter
places it, and at a uniformly random sub-pixel position around it. The methods are
``giirs.starsensor.centroiding``'s, on the whole image (the chapter's sums run over it), plus the
2-D pixel-integrated Gaussian fit, which the chapter does not have.

The GIIRS table runs ``PipelineConfig(refine="lsf", centroid=...)`` on simulated single-star
sequences (``giirs.simulate``) for each method and reports the per-frame centres' and the line
fit's errors against the truth (DESIGN.md section 4), with our default pipeline beside.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.parallel import parallel_map
from giirs.reproduce import Reproduction, markdown_table
from giirs.starsensor.centroiding import CENTROID_METHODS, CentroidConfig, centroid, e_p_sigma_p
from giirs.starsensor.image import (
    CHAPTER_BACKGROUND,
    CHAPTER_PSF_SIGMA,
    ImageConfig,
    digitize,
    render_batch,
    star_energy,
)
from giirs.starsensor.preprocess import THRESHOLD_SIGMAS, mean_filter

__all__ = ["SectionedReproduction", "CHAPTER_FINDINGS", "chapter_point", "chapter_crlb",
           "giirs_cases", "giirs_comparison",
           "run"]

#: The chapter's image side, star position, and the noise of a 3 x 3 mean of white noise.
IMAGE_SIZE: int = 20
STAR_AT: float = 10.0
MEAN3_NOISE_GAIN: float = 1.0 / 3.0
#: Rounding to whole counts adds 1/sqrt(12) count of noise; the threshold's sigma includes it,
#: so that T stays above a noise-free background (and its filtered floating-point copies).
QUANTISATION_NOISE: float = 1.0 / np.sqrt(12.0)
#: Smallest e_p drawn on the log axes (noise-free centred stars give 0 to rounding).
PLOT_FLOOR_PX: float = 5e-4
#: y phases per (M, sigma_n) cell of the GIIRS comparison with ``--full`` (240 sequences).
GIIRS_PHASES_FULL: int = 5
#: The chapter's figures for the threshold method at sigma_N = 8, T' = T + 20, M 5, unfiltered.
CHAPTER_E_P: float = 0.023
CHAPTER_SIGMA_P: float = 0.012
#: The chapter's ranking (Fig. 2.14, conclusion 3), best first.
CHAPTER_RANKING: tuple[str, ...] = ("threshold", "square", "gauss1d", "com")
CHAPTER_FINDINGS: dict[str, str] = {
    "ranking (Fig. 2.14)": "threshold > square > gauss1d > com",
    "3x3 filter (Fig. 2.15)": "improves com most, little effect on the others",
    "magnitude (Fig. 2.16)": "gauss1d first better then worse as spots saturate",
    "best T' (Fig. 2.17)": "about T + 30; nearly flat from T + 10 to T + 60",
}
LABELS: dict[str, str] = {"com": "centroid (2.29)", "square": "square-weighted (2.30)",
                          "threshold": "threshold (2.32)", "gauss1d": "Gaussian fit (2.36)",
                          "psf2d": "2-D PSF fit (ours)"}


@dataclasses.dataclass
class SectionedReproduction(Reproduction):
    """A :class:`Reproduction` with further tables, each written as ``<name>_<key>.csv``.

    ``sections[key] = (title, table)`` are printed; ``data[key]``, when given, is what the CSV
    of that section holds instead (e.g. every e_p, sigma_p and failure count of a sweep).
    """

    sections: dict[str, tuple[str, pd.DataFrame]] = dataclasses.field(default_factory=dict)
    data: dict[str, pd.DataFrame] = dataclasses.field(default_factory=dict)

    def to_markdown(self) -> str:
        text = super().to_markdown()
        for title, table in self.sections.values():
            text += f"\n#### {title}\n\n{markdown_table(table)}\n"
        return text

    def write(self, out_dir: str | Path) -> list[Path]:
        paths = super().write(out_dir)
        for key, (_, table) in self.sections.items():
            path = Path(out_dir) / f"{self.name}_{key}.csv"
            self.data.get(key, table).to_csv(path)
            paths.append(path)
        return paths


def chapter_point(
    *, trials: int, magnitude: float, noise: float, offset: float = 20.0,
    filtered: bool = False, random_position: bool = False, methods=CENTROID_METHODS,
    seed: int | list[int] = 0, rescale_threshold: bool = False,
) -> dict[str, tuple[float, float, int]]:
    """One point of the chapter's experiment: e_p, sigma_p (2.37) and failures per method.

    Parameters
    ----------
    trials : int
        Images (the chapter: 1000).
    magnitude, noise : float
        Star magnitude and sigma_N, counts.
    offset : float
        T' - T of the threshold method, counts.
    filtered : bool
        3 x 3 neighbourhood average before centroiding (T stays 20 + 5 sigma_N).
    rescale_threshold : bool
        With ``filtered``, T = 20 + 5 sigma_N / 3, from the filtered image's noise.
    random_position : bool
        Star at (10, 10) plus a uniform sub-pixel offset in each axis (else exactly (10, 10)).
    methods : iterable of str
    seed : int or list of int
        Seed of the positions and noise.
    """
    rng = np.random.default_rng(seed)
    config = ImageConfig(noise_sigma=noise)
    pos = np.full((trials, 2), STAR_AT)
    if random_position:
        pos += rng.uniform(-0.5, 0.5, size=(trials, 2))
    signal = render_batch((IMAGE_SIZE, IMAGE_SIZE), pos[:, 0], pos[:, 1],
                          np.full(trials, float(star_energy(magnitude, config.zero_point))),
                          CHAPTER_PSF_SIGMA)
    images = digitize(signal, config, rng)
    sigma = float(np.hypot(noise, QUANTISATION_NOISE))
    if filtered:
        images = np.stack([mean_filter(im) for im in images])
        if rescale_threshold:
            sigma *= MEAN3_NOISE_GAIN
    threshold = CHAPTER_BACKGROUND + THRESHOLD_SIGMAS * sigma
    out = {}
    for m in methods:
        cfg = CentroidConfig(method=m, threshold_offset=offset, psf_sigma=CHAPTER_PSF_SIGMA,
                             saturation=config.saturation)
        est = centroid(images, threshold, background=CHAPTER_BACKGROUND, config=cfg)
        out[m] = e_p_sigma_p(est, pos)
    return out


def chapter_crlb(positions: np.ndarray, magnitude: float, noise: float) -> float:
    """Cramer-Rao bound of e_p for the chapter's image: E|e| of an efficient unbiased estimator.

    Fisher information of (x, y, energy, background, sigma) of the pixel-integrated Gaussian
    with noise sigma_N and the rounding's 1/12 count^2, each pixel clipped at the saturation
    (a right-censored normal: weight Phi(z) - z phi(z) + phi(z)^2 / (1 - Phi(z)) with
    z = (255 - mean) / sigma, 1 far below saturation, 0 far above); E|e| =
    ``giirs.evaluate.expected_norm`` averaged over the positions.
    """
    from scipy.special import ndtr

    from giirs.evaluate import expected_norm
    from giirs.psf import profile_and_derivative

    config = ImageConfig()
    energy = float(star_energy(magnitude, config.zero_point))
    variance = noise**2 + QUANTISATION_NOISE**2
    edges = np.arange(IMAGE_SIZE + 1) - 0.5
    out = []
    for x0, y0 in np.asarray(positions, float).reshape(-1, 2):
        px, dpx = profile_and_derivative(np.array([[x0]]), 0.0, edges, CHAPTER_PSF_SIGMA)
        py, dpy = profile_and_derivative(np.array([[y0]]), 0.0, edges, CHAPTER_PSF_SIGMA)
        h = 1e-5
        sp = [profile_and_derivative(np.array([[c]]), 0.0, edges, CHAPTER_PSF_SIGMA + d)[0][0]
              for c in (x0, y0) for d in (h, -h)]
        px, dpx, py, dpy = px[0], dpx[0], py[0], dpy[0]
        model = CHAPTER_BACKGROUND + energy * np.outer(px, py)
        z = (config.saturation - model) / np.sqrt(variance)
        phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
        weight = ndtr(z) - z * phi + phi**2 / np.maximum(ndtr(-z), 1e-300)
        dsigma = energy * (np.outer(sp[0], sp[2]) - np.outer(sp[1], sp[3])) / (2 * h)
        cols = [energy * np.outer(dpx, py), energy * np.outer(px, dpy), np.outer(px, py),
                np.ones_like(model), dsigma]
        jac = np.stack([c.ravel() for c in cols], axis=-1)
        cov = np.linalg.inv(jac.T @ (jac * weight.reshape(-1, 1)) / variance)
        out.append(float(expected_norm(np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1]))))
    return float(np.mean(out))


@dataclasses.dataclass(frozen=True)
class _Point:
    experiment: str
    placement: str
    value: float
    kwargs: tuple

    def __call__(self) -> dict:
        return chapter_point(**dict(self.kwargs))


def _run_point(point: _Point) -> dict:
    return point()


def _points(trials: int, full: bool, seed: int) -> list[_Point]:
    noises = np.arange(0, 11, 1 if full else 2, dtype=float)
    mags = np.arange(1.0, 6.5, 1.0)
    offsets = np.arange(10.0, 61.0, 10.0)
    specs = []
    for s in noises:
        specs.append(("noise", s, {"magnitude": 5.0, "noise": float(s)}))
        specs.append(("noise_filtered", s, {"magnitude": 5.0, "noise": float(s),
                                            "filtered": True}))
    specs += [("magnitude", m, {"magnitude": float(m), "noise": 5.0}) for m in mags]
    specs += [("threshold", o, {"magnitude": 5.0, "noise": 8.0, "offset": float(o),
                                "methods": ("threshold",)}) for o in offsets]
    pts = []
    for k, placement in enumerate(("random", "centred")):
        for j, (exp, value, kw) in enumerate(specs):
            kw = {"trials": trials, "random_position": placement == "random",
                  "seed": [seed, k, j], **kw}
            pts.append(_Point(exp, placement, float(value), tuple(sorted(kw.items()))))
    return pts


def _sweep_tables(points: list[_Point], results: list[dict]) -> dict[str, pd.DataFrame]:
    """One DataFrame per experiment: rows (placement, value), columns e_p / sigma_p per method."""
    tables: dict[str, dict] = {}
    for p, res in zip(points, results, strict=True):
        row = {}
        for m, (e, s, failed) in res.items():
            row[f"{m} e_p"] = e
            row[f"{m} sigma_p"] = s
            if failed:
                row[f"{m} failed"] = failed
        tables.setdefault(p.experiment, {})[(p.placement, p.value)] = row
    out = {}
    for exp, rows in tables.items():
        df = pd.DataFrame.from_dict(rows, orient="index")
        df.index = pd.MultiIndex.from_tuples(df.index, names=["placement", exp])
        out[exp] = df
    return out


def _ranking(row: pd.Series) -> str:
    e = {m: row[f"{m} e_p"] for m in CENTROID_METHODS if f"{m} e_p" in row}
    return " > ".join(sorted(e, key=e.get))


def _display(df: pd.DataFrame, column_name: str, fmt) -> pd.DataFrame:
    """e_p columns of one sweep, placements side by side, for the markdown."""
    out = {}
    for placement in ("random", "centred"):
        if placement not in df.index.get_level_values(0):
            continue
        sub = df.xs(placement, level=0)
        for m in CENTROID_METHODS:
            if f"{m} e_p" in sub:
                out[f"{m} ({placement})"] = sub[f"{m} e_p"]
    table = pd.DataFrame(out)
    table.index = [fmt(v) for v in table.index]
    table.index.name = column_name
    return table


# ---- GIIRS sequences -----------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _GiirsCase:
    case: object

    def __call__(self) -> dict[str, np.ndarray]:
        from giirs.pipeline import PipelineConfig, process
        from giirs.simulate import simulate_single_star

        sequence, truth = simulate_single_star(self.case)
        true = np.stack([truth.stars[0].x, truth.stars[0].y], axis=-1)
        configs = {m: PipelineConfig(refine="lsf", centroid=m) for m in CENTROID_METHODS}
        configs["default"] = PipelineConfig()
        out = {"truth": true}
        for name, cfg in configs.items():
            per_frame = np.full((len(true), 4), np.nan)
            result = process(sequence, cfg)
            for star in result.stars:
                fit = np.array([(f.i, f.x, f.y) for f in star.frames])
                if len(fit) and np.median(np.hypot(*(fit[:, 1:] - true[fit[:, 0].astype(int)]).T)
                                         ) <= 1.5:
                    for f in star.frames:
                        per_frame[f.i] = (np.nan if f.x_com is None else f.x_com,
                                          np.nan if f.y_com is None else f.y_com, f.x, f.y)
                    break
            out[name] = per_frame
        return out


def _run_giirs(job: _GiirsCase) -> dict:
    return job()


def giirs_comparison(cases: list, *, workers: int = 1) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The centroid methods on GIIRS sequences.

    Returns
    -------
    summary : DataFrame
        Per method: per-frame centre eps_x, eps_y, eps_o, frames without a centre (%), and the
        line fit's (Eq. 13-14) eps_x, eps_y, eps_o, over all frames of all cases.
    by_noise : DataFrame
        The line fit's eps_o per method (rows) and sigma_n (columns).
    """
    results = parallel_map(_run_giirs, [_GiirsCase(c) for c in cases], workers=workers)
    sig = np.array([c.sigma_n for c in cases])
    rows, by_noise = {}, {}
    for name in (*CENTROID_METHODS, "default"):
        est = np.stack([r[name] for r in results])
        true = np.stack([r["truth"] for r in results])
        ec = np.abs(est[..., :2] - true)
        el = np.abs(est[..., 2:] - true)
        label = LABELS.get(name, "our default (PSF fit)")
        reported = np.isfinite(el[..., 0])
        row = {}
        if name != "default":
            centred = np.isfinite(ec).all(-1) & reported
            row.update({"centre eps_x": np.nanmean(np.where(centred, ec[..., 0], np.nan)),
                        "centre eps_y": np.nanmean(np.where(centred, ec[..., 1], np.nan)),
                        "centre eps_o": np.nanmean(np.where(centred, np.hypot(*ec.T).T, np.nan)),
                        "frames without centre (%)": 100 * (1 - centred.sum() / reported.sum())})
        row.update({"fit eps_x": np.nanmean(el[..., 0]), "fit eps_y": np.nanmean(el[..., 1]),
                    "fit eps_o": np.nanmean(np.hypot(*el.T).T)})
        rows[label] = row
        by_noise[label] = {f"sigma_n = {s:g}": np.nanmean(np.hypot(*el[sig == s].T).T)
                           for s in np.unique(sig)}
    summary = pd.DataFrame.from_dict(rows, orient="index")
    summary.index.name = "method"
    noise = pd.DataFrame.from_dict(by_noise, orient="index")
    noise.index.name = "line-fit eps_o (px)"
    return summary, noise


def giirs_cases(per_cell: int, seed: int) -> list:
    """``per_cell`` random y phases of every (M, sigma_n) cell of the single-star grid (IV-B-1),
    with the grid's own seeds (those of Tables 6 and 7)."""
    from giirs.simulate import single_star_cases
    from giirs.simulate.subsets import PAPER_MAGNITUDES, PAPER_SIGMAS

    cases = single_star_cases(PAPER_MAGNITUDES, PAPER_SIGMAS, seed=seed)
    rng = np.random.default_rng([seed, 2143])
    keep = set()
    for cell in range(len(cases) // 100):
        keep.update((cell * 100 + rng.choice(100, per_cell, replace=False)).tolist())
    return [c for c in cases if c.index in keep]


def run(
    *, full: bool = False, seed: int = 0, out_dir: Path | None = None, progress: bool = True,
    trials: int | None = None, giirs: bool = True, workers: int | None = None,
) -> Reproduction:
    """Reproduce Section 2.4.3 (Figs. 2.14-2.17) and compare the methods on GIIRS sequences.

    Parameters
    ----------
    full : bool
        1000 trials per point and sigma_N in steps of 1; 5 y phases per (M, sigma_n) cell of
        the GIIRS grid. Default: 100 trials, sigma_N in steps of 2, 1 phase per cell.
    seed, out_dir, progress
        As the other reproductions (``progress`` is unused: the run is short).
    trials : int, optional
        Override the trials per point.
    giirs : bool
        Run the GIIRS comparison.
    workers : int, optional
        Processes (default 2 with ``full``, else 1).
    """
    del progress
    trials = trials or (1000 if full else 100)
    workers = workers if workers is not None else (2 if full else 1)
    points = _points(trials, full, seed)
    results = parallel_map(_run_point, points, workers=workers)
    sweeps = _sweep_tables(points, results)
    noise = sweeps["noise"]
    at8 = {p: noise.loc[(p, 8.0)] for p in ("random", "centred")}
    filt = sweeps["noise_filtered"]
    mag = sweeps["magnitude"]
    thr = sweeps["threshold"].xs("random", level=0)["threshold e_p"]
    rows = {
        "threshold e_p at sigma_N 8, T' = T + 20, M 5 (px)":
            (CHAPTER_E_P, at8["centred"]["threshold e_p"], at8["random"]["threshold e_p"]),
        "threshold sigma_p there (px)":
            (CHAPTER_SIGMA_P, at8["centred"]["threshold sigma_p"],
             at8["random"]["threshold sigma_p"]),
        "ranking at sigma_N 8 (best first)":
            (CHAPTER_FINDINGS["ranking (Fig. 2.14)"], _ranking(at8["centred"]),
             _ranking(at8["random"])),
        "3x3 filter: com e_p at sigma_N 8, unfiltered -> filtered (px)":
            (CHAPTER_FINDINGS["3x3 filter (Fig. 2.15)"],
             *(f"{noise.loc[(p, 8.0)]['com e_p']:.4f} -> {filt.loc[(p, 8.0)]['com e_p']:.4f}"
               for p in ("centred", "random"))),
        "gauss1d e_p at M 6 / 4 / 1, sigma_N 5 (px)":
            (CHAPTER_FINDINGS["magnitude (Fig. 2.16)"],
             *(" / ".join(f"{mag.loc[(p, m)]['gauss1d e_p']:.4f}" for m in (6.0, 4.0, 1.0))
               for p in ("centred", "random"))),
        "Cramer-Rao bound of e_p there (px)":
            ("", chapter_crlb([[STAR_AT, STAR_AT]], 5.0, 8.0),
             chapter_crlb(STAR_AT + np.random.default_rng([seed, 99]).uniform(
                 -0.5, 0.5, size=(50, 2)), 5.0, 8.0)),
        "2-D PSF fit e_p there (px)":
            ("", at8["centred"]["psf2d e_p"], at8["random"]["psf2d e_p"]),
        "best T' - T (Fig. 2.17, random placement)":
            (CHAPTER_FINDINGS["best T' (Fig. 2.17)"], "",
             f"T + {thr.idxmin():g} (e_p {thr.min():.4f}; {thr.max():.4f} at worst)"),
    }
    table = pd.DataFrame.from_dict(rows, orient="index",
                                   columns=["chapter", "ours, at (10, 10)", "ours, random"])
    table.index.name = "Section 2.4.3"
    sections = {
        "noise": ("Fig. 2.14: e_p (px) against sigma_N, M 5, T' = T + 20",
                  _display(noise, "sigma_N", lambda v: f"{v:g}")),
        "noise_filtered": ("Fig. 2.15: the same after the 3 x 3 mean (T unchanged)",
                           _display(filt, "sigma_N", lambda v: f"{v:g}")),
        "magnitude": ("Fig. 2.16: e_p (px) against magnitude, sigma_N = 5",
                      _display(mag, "magnitude", lambda v: f"{v:g}")),
        "threshold": ("Fig. 2.17: threshold method e_p (px) against T' - T, sigma_N 8, M 5",
                      _display(sweeps["threshold"], "T' - T", lambda v: f"{v:g}")),
    }
    n_giirs = 0
    if giirs:
        cases = giirs_cases(GIIRS_PHASES_FULL if full else 1, seed)
        n_giirs = len(cases)
        summary, by_noise = giirs_comparison(cases, workers=workers)
        sections["giirs"] = (f"The methods on {n_giirs} GIIRS sequences (per-frame centres and "
                             "the Eq. 13-14 line through them)", summary)
        sections["giirs_noise"] = ("GIIRS: the line fit's eps_o (px) against sigma_n", by_noise)
    notes = (
        f"{trials} trials per point, seed {seed}. e_p, sigma_p of (2.37). 'at (10, 10)': the star "
        "on a pixel centre as in the chapter; 'random': uniform sub-pixel offsets. Zero point: a "
        "centred 5.5 Mv star peaks at 255 (background 20); images quantised and clipped at 255. "
        "Methods on the whole 20 x 20 image; gauss1d uses the peak's row and column above T; "
        "psf2d fits x, y, energy, background and sigma, leaving saturated pixels out. "
        "The CSV files of the sweeps hold e_p, sigma_p and failures (no centre) per method."
        + (f" GIIRS: {n_giirs} single-star sequences (giirs.simulate, M 3.5-7, sigma_n 0-10, "
           "random y phases), PipelineConfig(refine='lsf', centroid=METHOD) for the methods and "
           "PipelineConfig() for 'our default'; eps over all frames where the star is reported."
           if giirs else "")
    )
    figures = _plot(sweeps, Path(out_dir)) if out_dir is not None else {}
    return SectionedReproduction("chapter-centroids",
                                 "Chapter 2.4.3: centroiding methods (Figs. 2.14-2.17)", table,
                                 notes, figures, sections, sweeps)


def _plot(sweeps: dict[str, pd.DataFrame], out: Path) -> dict[str, Path]:
    from giirs.reproduce.figures import pyplot

    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    panels = (("noise", "sigma_N (Fig. 2.14)"),
              ("noise_filtered", "sigma_N, 3 x 3 mean (Fig. 2.15)"),
              ("magnitude", "magnitude (Fig. 2.16)"), ("threshold", "T' - T (Fig. 2.17)"))
    colors = dict(zip(CENTROID_METHODS, plt.cm.tab10(np.arange(len(CENTROID_METHODS))),
                      strict=True))
    for ax, (exp, xlabel) in zip(axes.ravel(), panels, strict=True):
        df = sweeps[exp]
        for placement, style in (("random", "-o"), ("centred", ":s")):
            sub = df.xs(placement, level=0)
            for m in CENTROID_METHODS:
                if f"{m} e_p" in sub:
                    e = sub[f"{m} e_p"].to_numpy(float)
                    ax.plot(sub.index, np.where(e > PLOT_FLOOR_PX, e, np.nan), style, ms=3,
                            color=colors[m],
                            label=f"{LABELS[m]}" if placement == "random" else None)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("e_p (px)")
        ax.set_yscale("log")
        ax.set_ylim(bottom=PLOT_FLOOR_PX)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Chapter 2.4.3 reproduced: solid = random sub-pixel position, "
                 "dotted = star on (10, 10)", fontsize=9)
    fig.tight_layout()
    path = out / "chapter_centroids.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"sweeps": path}

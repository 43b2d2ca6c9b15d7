"""Chapter Section 2.5: the pixel-frequency (S-curve) error of centroids and its calibration,
and the same calibration for the GIIRS pipeline's centre of mass.

The chapter's experiment (Section 2.5.3): a 0 Mv star, charge saturation at 255, grey noise of
2 % of the saturation, threshold 10 % of it, positional noise 0.01 px, the centroid of the
pixels above the threshold (2.40), the star stepped across a pixel in x in 21 steps of 0.05 px;
the sine (2.41) fitted by least squares (2.42). Chapter: amplitude 0.060 px, phase
1.4e-3 rad, RMS error 0.055 px before and 0.036 px after calibration (34 % better).

Here: the same with a PSF sigma of 1 px (Table 2.3; Section 2.5.3 does not restate it), no
background (the threshold of 10 % of saturation is five noise sigmas above zero), the
magnitude scale of Section 2.4.3 (a centred 5.5 Mv star just saturating) and ``repeats``
noisy samplings per step (the chapter's laboratory takes 100); plus

* Fig. 2.20: noise-free error curves for 0.0 ... 3.5 Mv and their sine fits;
* calibration tables from 0 to 3 Mv, 1 Mv and 0.5 Mv apart, interpolated to stars between
  their magnitudes (fresh noise, random positions), as the chapter proposes;
* a fill factor of 50 % (photosensitive middle half of each pixel in x), Section 2.5.1 (1);
* GIIRS: ``giirs.starsensor.giirs_scurve.calibrate_giirs`` on simulated sequences (seeds apart
  from the evaluation's), then the paper's COM + LSF (``PipelineConfig.paper()``) with and
  without the correction of its y on independent single-star sequences (random y phases of
  Table 6's grid, with its seeds).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from giirs.parallel import parallel_map
from giirs.reproduce import Reproduction
from giirs.reproduce.chapter_centroids import SectionedReproduction, giirs_cases
from giirs.starsensor.centroiding import CentroidConfig, centroid
from giirs.starsensor.image import (
    CHAPTER_PSF_SIGMA,
    CHAPTER_SATURATING_MAGNITUDE,
    CHAPTER_SATURATION,
    ImageConfig,
    digitize,
    render_batch,
    star_energy,
    zero_point_for_peak,
)
from giirs.starsensor.scurve import ScurveCalibration, fit_sine, pixel_phase

__all__ = ["CHAPTER_2_5_3", "pixel_sweep", "giirs_evaluation", "run"]

#: The chapter's results of Section 2.5.3.
CHAPTER_2_5_3: dict[str, float] = {"amplitude_px": 0.060, "phase_rad": 1.4e-3,
                                   "rms_before_px": 0.055, "rms_after_px": 0.036,
                                   "improvement_pct": 34.0}
#: Section 2.5.3: grey noise 2 % of the saturated grey value, threshold 5 noise sigmas.
NOISE_FRACTION: float = 0.02
THRESHOLD_SIGMAS: float = 5.0
#: Section 2.5.3: positional noise of the spot centre, pixels.
POSITION_NOISE_PX: float = 0.01
#: Section 2.5.3 / Fig. 2.22: 21 steps of 0.05 px across one pixel.
STEPS: int = 21
#: Image side and the pixel the star crosses (far from the edges for a 0 Mv spot of radius ~4).
IMAGE_SIZE: int = 24
START_PX: float = 12.0
#: GIIRS with ``--full``: y phases per calibration cell, and evaluation phases per (M, sigma_n)
#: cell (480 sequences; the tables' whole grid is Tables 6 and 7's to run).
CALIBRATION_PHASES_FULL: int = 40
EVALUATION_PHASES_FULL: int = 10
#: A centred 5.5 Mv star peaks at the saturation (no background here).
ZERO_POINT: float = zero_point_for_peak(CHAPTER_SATURATION, CHAPTER_SATURATING_MAGNITUDE,
                                        CHAPTER_PSF_SIGMA)


def pixel_sweep(
    magnitude: float, *, repeats: int = 1, noisy: bool = True, random_positions: int = 0,
    sensitive_x: tuple[float, float] = (0.0, 1.0), seed: int | list[int] = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """x errors of the Section 2.5.3 centroid (2.40) as the star crosses a pixel.

    Parameters
    ----------
    magnitude : float
    repeats : int
        Noisy samplings per step.
    noisy : bool
        Grey noise (2 % of saturation) and positional noise (0.01 px); else noise-free and
        unquantised.
    random_positions : int
        Instead of the 21 steps, this many uniformly random positions in the pixel.
    sensitive_x : (float, float)
        Photosensitive part of each pixel along x (fill factor).
    seed : int or list of int

    Returns
    -------
    p, error : ndarray
        True positions within the pixel and x_centroid - x_true, pixels.
    """
    rng = np.random.default_rng(seed)
    if random_positions:
        frac = rng.uniform(0.0, 1.0, random_positions)
    else:
        frac = np.repeat(np.linspace(0.0, 1.0, STEPS), repeats)
    x_true = START_PX + frac
    y_true = np.full(frac.size, START_PX)
    jitter = rng.normal(0.0, POSITION_NOISE_PX if noisy else 0.0, size=(frac.size, 2))
    config = ImageConfig(zero_point=ZERO_POINT, background=0.0,
                         noise_sigma=NOISE_FRACTION * CHAPTER_SATURATION if noisy else 0.0,
                         saturation=CHAPTER_SATURATION, quantize=noisy,
                         sensitive_x=sensitive_x)
    signal = render_batch((IMAGE_SIZE, IMAGE_SIZE), x_true + jitter[:, 0], y_true + jitter[:, 1],
                          np.full(frac.size, float(star_energy(magnitude, ZERO_POINT))),
                          CHAPTER_PSF_SIGMA, config)
    images = digitize(signal, config, rng)
    threshold = THRESHOLD_SIGMAS * NOISE_FRACTION * CHAPTER_SATURATION
    est = centroid(images, threshold, config=CentroidConfig(method="com"))
    return pixel_phase(x_true), est[:, 0] - x_true


# ---- GIIRS -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _PaperCase:
    case: object

    def __call__(self) -> dict:
        from giirs.pipeline import PipelineConfig, process
        from giirs.simulate import simulate_single_star
        from giirs.starsensor.giirs_scurve import matched_star

        sequence, truth = simulate_single_star(self.case)
        result = process(sequence, PipelineConfig.paper())
        star = matched_star(result, truth)
        n = len(truth.times)
        out = {"times": np.asarray(truth.times), "com": np.full((n, 2), np.nan),
               "lsf": np.full((n, 2), np.nan),
               "truth": np.stack([truth.stars[0].x, truth.stars[0].y], axis=-1),
               "flux": np.nan, "noise": float(result.extra.get("noise_sigma", np.nan))}
        if star is not None:
            for f in star.frames:
                out["lsf"][f.i] = (f.x, f.y)
                if f.x_com is not None and f.y_com is not None:
                    out["com"][f.i] = (f.x_com, f.y_com)
            out["flux"] = float(star.flux)
        return out


def _run_paper_case(job: _PaperCase) -> dict:
    return job()


def giirs_evaluation(cases: list, calibration: ScurveCalibration, *, workers: int = 1
                     ) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """The paper's COM + LSF against the truth, with and without the S-curve correction of y.

    Returns
    -------
    by_noise, by_magnitude : DataFrame
        eps_x, eps_y, eps_o (DESIGN.md section 4) before and after, per sigma_n and per M.
    samples : dict
        Per case: y phase, y error before and after (for the plot).
    """
    from giirs.starsensor.giirs_scurve import correct_paper_track, flux_magnitude

    results = parallel_map(_run_paper_case, [_PaperCase(c) for c in cases], workers=workers)
    rows = []
    for case, r in zip(cases, results, strict=True):
        reported = np.isfinite(r["lsf"][:, 0])
        if reported.sum() < 3 or np.isfinite(r["com"]).all(-1).sum() < 3:
            continue
        err = {"before": r["lsf"] - r["truth"]}
        for name, mag in (("flux M", float(flux_magnitude(r["flux"]))),
                          ("catalogue M", case.magnitude)):
            line = correct_paper_track(r["times"], r["com"][:, 0], r["com"][:, 1],
                                       magnitude=mag, sigma_n=r["noise"],
                                       calibration=calibration, axes=("y",))
            err[name] = np.stack(line.at(r["times"]), axis=-1) - r["truth"]
        for name, e in err.items():
            e = e[reported]
            rows.append({"M": case.magnitude, "sigma_n": case.sigma_n, "y_frac": case.y_frac,
                         "which": name, "eps_x": np.mean(np.abs(e[:, 0])),
                         "eps_y": np.mean(np.abs(e[:, 1])),
                         "eps_o": np.mean(np.hypot(e[:, 0], e[:, 1])), "frames": len(e),
                         "y_error": float(np.mean(e[:, 1]))})
    df = pd.DataFrame(rows)
    if df.empty:
        raise RuntimeError("the paper's pipeline reported none of the evaluation sequences")

    def table(by: str, fmt) -> pd.DataFrame:
        out = {}
        for which, label in (("before", "paper's method, COM + LSF"),
                             ("flux M", "+ S-curve (M from the flux)"),
                             ("catalogue M", "+ S-curve (catalogue M)")):
            sub = df[df.which == which]
            for metric in ("eps_x", "eps_y", "eps_o"):
                # frame-weighted, as the protocol averages over all frames
                g = sub.groupby(by).apply(
                    lambda d, m=metric: np.average(d[m], weights=d.frames), include_groups=False)
                out[f"{label}: {metric}"] = g
        res = pd.DataFrame(out).T
        before = res.loc["paper's method, COM + LSF: eps_y"]
        after = res.loc["+ S-curve (M from the flux): eps_y"]
        res.loc["eps_y improvement (%)"] = 100 * (1 - after / before)
        res.columns = [fmt(c) for c in res.columns]
        res.index.name = "eps (px)"
        return res

    samples = {k: df[df.which == k][["y_frac", "sigma_n", "y_error"]].to_numpy()
               for k in ("before", "flux M")}
    return (table("sigma_n", lambda s: f"sigma_n = {s:g}"),
            table("M", lambda m: f"M = {m:g}"), samples)


def run(
    *, full: bool = False, seed: int = 0, out_dir: Path | None = None, progress: bool = True,
    repeats: int | None = None, giirs: bool = True, workers: int | None = None,
) -> Reproduction:
    """Reproduce Section 2.5 (Figs. 2.20-2.21) and calibrate the GIIRS centre of mass.

    Parameters
    ----------
    full : bool
        100 samplings per step (the chapter's laboratory); the GIIRS calibration with 40 y
        phases per cell and the evaluation on 10 random y phases per (M, sigma_n) cell (480
        sequences). Default: 10 samplings; 8 phases per cell; 1 phase per cell (48).
    seed, out_dir, progress
        As the other reproductions (``progress`` unused).
    repeats : int, optional
        Override the samplings per step.
    giirs : bool
        Run the GIIRS part.
    workers : int, optional
        Processes (default 2 with ``full``, else 1).
    """
    del progress
    repeats = repeats or (100 if full else 10)
    workers = workers if workers is not None else (2 if full else 1)
    # Section 2.5.3: the 0 Mv star
    p, e = pixel_sweep(0.0, repeats=repeats, seed=[seed, 0])
    fit = fit_sine(p, e)
    p2, e2 = pixel_sweep(0.0, repeats=repeats, seed=[seed, 1])
    fresh = float(np.sqrt(np.mean((e2 - fit(p2)) ** 2)))
    rows = {
        "amplitude |A| after calibration (px)": (CHAPTER_2_5_3["amplitude_px"], abs(fit.amplitude)),
        "phase 2 pi B (rad)": (CHAPTER_2_5_3["phase_rad"], fit.phase_rad),
        "RMS error before calibration (px)": (CHAPTER_2_5_3["rms_before_px"], fit.rms_error),
        "RMS error after, same samples (px)": (CHAPTER_2_5_3["rms_after_px"], fit.rms_residual),
        "improvement, same samples (%)": (CHAPTER_2_5_3["improvement_pct"],
                                          100 * fit.improvement),
        "RMS error after, fresh noise (px)": (np.nan, fresh),
    }
    # Fig. 2.20: noise-free curves
    mags = np.arange(0.0, 3.51, 0.5)
    curves, fig20 = {}, {}
    for k, m in enumerate(mags):
        pc, ec = pixel_sweep(float(m), noisy=False, seed=[seed, 2, k])
        f = fit_sine(pc, ec)
        curves[m] = (pc, ec, f)
        fig20[f"M = {m:g}"] = {"A (px)": f.amplitude, "2 pi B (rad)": f.phase_rad,
                               "RMS error (px)": f.rms_error, "RMS after (px)": f.rms_residual}
    # calibration tables over magnitudes (1 and 0.5 Mv apart), interpolated between them
    interp: dict[str, dict[str, float]] = {}
    tests = [(k, m, pixel_sweep(m, random_positions=STEPS * repeats, seed=[seed, 4, k]))
             for k, m in enumerate((0.25, 0.5, 1.25, 1.5, 2.25, 2.5))]
    for step in (1.0, 0.5):
        grid = tuple(np.arange(0.0, 3.01, step))
        cal_fits = [[fit_sine(*pixel_sweep(float(m), repeats=repeats, seed=[seed, 3, k]))]
                    for k, m in enumerate(grid)]
        table_cal = ScurveCalibration.from_fits(grid, (0.0,), {"x": cal_fits}, reference="true",
                                                built_from={"what": "Section 2.5.3 simulation"})
        for _, m, (pt, et) in tests:
            row = interp.setdefault(f"M = {m:g}", {"RMS before (px)":
                                                   float(np.sqrt(np.mean(et**2)))})
            corrected = table_cal.correct(START_PX + pt + et, "x", m) - (START_PX + pt)
            row[f"RMS after, table every {step:g} Mv (px)"] = float(
                np.sqrt(np.mean(corrected**2)))
    # fill factor
    ff = {}
    for label, sx in (("100 %", (0.0, 1.0)), ("50 % (middle half in x)", (0.25, 0.75))):
        pf, ef = pixel_sweep(6.0, noisy=False, sensitive_x=sx, seed=[seed, 5])
        f = fit_sine(pf, ef)
        ff[f"fill factor {label}, 6 Mv"] = {"A (px)": f.amplitude, "RMS error (px)": f.rms_error,
                                            "RMS after (px)": f.rms_residual}
    table = pd.DataFrame.from_dict(rows, orient="index", columns=["chapter", "ours"])
    table.index.name = "Section 2.5.3, 0 Mv star"
    sections = {
        "fig2_20": ("Fig. 2.20: noise-free error curves and their sine fits",
                    pd.DataFrame(fig20).T.rename_axis("magnitude")),
        "interpolated": ("Calibration tables from 0 to 3 Mv interpolated to other magnitudes "
                         "(fresh noise, random positions)",
                         pd.DataFrame(interp).T.rename_axis("star")),
        "fill_factor": ("Fill factor (Section 2.5.1 (1)), noise-free",
                        pd.DataFrame(ff).T.rename_axis("pixel")),
    }
    notes = (
        f"{STEPS} steps x {repeats} noisy samplings, seed {seed}; PSF sigma 1 px, no background, "
        "saturation 255, noise 5.1 counts, threshold 25.5 counts, centroid (2.40) of the pixels "
        "above it. Phase B from the pixel centre. 'fresh noise': the fitted curve applied to an "
        "independent sweep."
    )
    figures: dict[str, Path] = {}
    giirs_samples = None
    if giirs:
        from giirs.starsensor.giirs_scurve import calibrate_giirs

        phases = CALIBRATION_PHASES_FULL if full else 8
        calibration = calibrate_giirs(phases=phases, seed=seed, workers=workers)
        cases = giirs_cases(EVALUATION_PHASES_FULL if full else 1, seed)
        by_noise, by_mag, giirs_samples = giirs_evaluation(cases, calibration, workers=workers)
        sections["giirs_noise"] = ("GIIRS: the paper's COM + LSF with the S-curve removed from "
                                   "its y, against sigma_n", by_noise)
        sections["giirs_magnitude"] = ("GIIRS: the same against magnitude", by_mag)
        amp = pd.DataFrame(np.abs(calibration.amplitude["y"]),
                           index=[f"M = {m:g}" for m in calibration.magnitudes],
                           columns=[f"sigma_n = {s:g}" for s in calibration.noise_levels])
        amp.index.name = "|A_y| (px)"
        sections["giirs_amplitude"] = ("GIIRS calibration: |A| of the line fit's y S-curve", amp)
        notes += (
            f" GIIRS: calibrate_giirs over M 3.5-7.0 x sigma_n 0-10 with {phases} y phases per "
            f"cell (seed {seed} + 7919), evaluated on {len(cases)} other single-star sequences "
            "through PipelineConfig.paper(); the line's y corrected by the calibration at the "
            "measured y phase (reference 'measured'), M from the star's flux (Eq. 19) or from "
            "the catalogue, sigma_n as the pipeline estimates it. eps over the frames the "
            "paper's pipeline reports."
        )
        if out_dir is not None:
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            calibration.write(out / "chapter-scurve_giirs_calibration.json")
    if out_dir is not None:
        figures = _plot(curves, (p, e, fit), giirs_samples, Path(out_dir))
    return SectionedReproduction("chapter-scurve",
                                 "Chapter 2.5: pixel-frequency error calibration", table, notes,
                                 figures, sections)


def _plot(curves: dict, noisy: tuple, giirs_samples: dict | None, out: Path) -> dict[str, Path]:
    from giirs.reproduce.figures import pyplot

    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    n = 3 if giirs_samples is not None else 2
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4))
    grid = np.linspace(0, 1, 201)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(curves)))
    for color, (m, (pc, ec, f)) in zip(colors, curves.items(), strict=True):
        axes[0].plot(pc, ec, "o", ms=2.5, color=color, label=f"{m:g} Mv")
        axes[0].plot(grid, f(grid), "-", lw=0.8, color=color)
    axes[0].set_title("Fig. 2.20: noise-free, with sine fits", fontsize=9)
    axes[0].legend(fontsize=7, ncol=2)
    p, e, fit = noisy
    order = np.argsort(p, kind="stable")
    axes[1].plot(p[order], e[order], "+", ms=3, color="0.5", label="simulation with noise")
    axes[1].plot(grid, fit(grid), "-", color="C0", label=f"sine, A = {fit.amplitude:.3f} px")
    axes[1].plot(p[order], (e - fit(p))[order], ".", ms=2, color="C3", label="residual")
    axes[1].set_title("Fig. 2.21: 0 Mv star, calibration", fontsize=9)
    axes[1].legend(fontsize=7)
    for ax in axes[:2]:
        ax.set_xlabel("true position in the pixel (0 = centre)")
        ax.set_ylabel("x error (px)")
    if giirs_samples is not None:
        ax = axes[2]
        for key, style, label in (("before", "o", "COM + LSF"), ("flux M", "s", "+ S-curve")):
            s = giirs_samples[key]
            ax.scatter(s[:, 0], s[:, 2], s=6, marker=style, c=s[:, 1], cmap="viridis",
                       label=label, alpha=0.8)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("initial y phase (GIIRS)")
        ax.set_ylabel("mean y error (px); colour: sigma_n")
        ax.set_title("GIIRS: the paper's y before / after", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "chapter_scurve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"scurve": path}


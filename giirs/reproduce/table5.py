"""Paper Table 5: success rate of star recognition by number of stars in the field.

Cases are the constellations of Table 2 (every distinct star set one pointing of the field can
hold, Hipparcos V < 7.0 in |Dec| <= 11.5 deg, double stars closer than 2 px merged), with 2..9
stars. For each case a field centre holding exactly that set is the true line of sight at t_ref;
the predicted star (TARGHIP) is a random member. Success (DESIGN.md section 4): the predicted
star is detected and given its correct catalogue id, and no detected star is given a wrong id.

Layer (a), :func:`position_level` -- no images: the measured positions are the true apparent
positions projected with the true line of sight plus Gaussian centroid noise (0.1 px), the
fluxes are Eq. 19 energies with 10 % scatter, and the line of sight given to recognition is off
by a random pointing error (uniform in a disc of ``pointing_px`` pixels, default 5). Both
methods see exactly the same measurements.

Layer (b), :func:`end_to_end` -- simulated sequences (``giirs.simulate.subsets.multi_star_scene``
at sigma_n = 6) through the lead's ``giirs.pipeline.process``; recognition is then applied to the
fitted positions at t_ref and fluxes of the detected stars.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from giirs import instrument, projection
from giirs.catalog.loaders import default_catalog
from giirs.field import FieldPrediction, double_star_groups, merge_double_candidates, predict_field
from giirs.geometry import on_detector
from giirs.recognition import RecognitionConfig, recognise
from giirs.reproduce import Reproduction
from giirs.reproduce.table2 import MERGE_PX, constellations, merged_observable

__all__ = ["PAPER_TABLE5", "Case", "make_cases", "position_level", "end_to_end", "run"]

#: Paper Table 5: star number -> (executions, successes, success rate %).
PAPER_TABLE5: dict[int, tuple[int, int, float]] = {
    2: (30597, 29312, 95.80), 3: (7056, 6732, 95.41), 4: (1320, 1253, 94.92),
    5: (264, 255, 96.59), 6: (216, 205, 94.91), 7: (240, 229, 95.42), 8: (96, 90, 93.75),
    9: (24, 24, 100.00),
}
#: Dates of the cases are drawn from FY-4A's operations so far.
_DATES = ("2017-04-12T04:00:00", "2019-09-23T16:00:00", "2021-03-15T04:00:00",
          "2023-12-21T16:00:00", "2026-06-21T04:00:00")
_T_REF = 4.0  # seconds: centre of a 24-frame sequence at 3 Hz


@dataclasses.dataclass(frozen=True)
class Case:
    """One recognition case.

    Attributes
    ----------
    stars : tuple of int
        Indices into the merged observable list.
    centre : tuple of float
        True line of sight at t_ref (RA, Dec, degrees).
    """

    stars: tuple[int, ...]
    centre: tuple[float, float]


def make_cases(min_stars: int = 2, max_stars: int = 9) -> tuple[list[Case], dict[str, np.ndarray]]:
    """The constellations with ``min_stars``..``max_stars`` stars and the merged star list."""
    ra, dec, mag, hip = merged_observable()
    cons, centres = constellations(ra, dec, centres=True)
    cases = [Case(c, (float(w[0]), float(w[1]))) for c, w in zip(cons, centres, strict=True)
             if min_stars <= len(c) <= max_stars]
    return cases, {"ra": ra, "dec": dec, "mag": mag, "hip": hip}


def _truth_field(centre: tuple[float, float], date: str) -> tuple:
    """True in-frame stars (merged list semantics via the catalogue) at the case's pointing."""
    los0 = (centre[0] - projection.SIDEREAL_RATE_DEG_S * _T_REF, centre[1])
    field = predict_field(los0[0], los0[1], date, _T_REF, mag_limit=7.5, margin_px=0.0)
    return los0, field


def _spots(field: FieldPrediction) -> list[tuple[float, float, float, int, set[int]]]:
    """The spots of a predicted field: stars closer than the spot size merged into one
    (photocentre, summed flux; :func:`giirs.field.merge_double_candidates`), each as
    (x, y, magnitude, HIP of the brightest component, HIPs of all its components)."""
    merged = merge_double_candidates(field, MERGE_PX)
    groups = double_star_groups(field, MERGE_PX)
    return [(float(merged.x[k]), float(merged.y[k]), float(merged.magnitude[k]),
             int(merged.hip[k]), {int(h) for h in field.hip[g]}) for k, g in enumerate(groups)]


def _in_frame(x: float, y: float) -> bool:
    return bool(on_detector(x, y))


def _evaluate(rec, truth_hips: list[set[int]], target_row: int | None) -> tuple[bool, bool]:
    """(success, wrong id) of a Recognition against per-detection acceptable ids."""
    wrong = any(ident.hip not in truth_hips[ident.star] for ident in rec.identifications)
    ok = (rec.target is not None and target_row is not None and rec.target == target_row
          and not wrong)
    return ok, wrong


def position_level(
    cases: list[Case],
    *,
    seed: int = 0,
    trials: int = 1,
    pointing_px: float = 5.0,
    centroid_sigma_px: float = 0.1,
    flux_scatter: float = 0.1,
    spurious_rate: float = 0.0,
    progress: bool = False,
) -> pd.DataFrame:
    """Layer (a): recognition on true positions + noise, both methods on the same data.

    ``spurious_rate`` is the probability that a case gets one extra false detection (a noise
    track) at a random position with a magnitude-7 flux.

    Returns
    -------
    DataFrame
        One row per case and trial: ``n_stars``, and per method ``<m>_ok``, ``<m>_wrong``,
        ``<m>_refused``.
    """
    rng = np.random.default_rng(seed)
    rows = []
    methods = {"paper": RecognitionConfig(method="paper"), "prior": RecognitionConfig()}
    iterator = [(c, t) for c in cases for t in range(trials)]
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="table5 (a)")
    for case, _ in iterator:
        date = _DATES[int(rng.integers(len(_DATES)))]
        los0, field = _truth_field(case.centre, date)
        spots = [s for s in _spots(field)
                 if _in_frame(s[0], s[1]) and s[2] < 7.0]
        if len(spots) < 1:
            continue
        n = len(spots)
        x = np.array([s[0] for s in spots]) + rng.normal(0, centroid_sigma_px, n)
        y = np.array([s[1] for s in spots]) + rng.normal(0, centroid_sigma_px, n)
        mags = np.array([s[2] for s in spots])
        flux = instrument.star_energy(mags) * (1 + rng.normal(0, flux_scatter, n))
        target = int(rng.integers(n))
        target_hip = int(spots[target][3])
        truth_ids = [s[4] for s in spots]
        if rng.uniform() < spurious_rate:
            x = np.append(x, rng.uniform(0, instrument.N_X - 1))
            y = np.append(y, rng.uniform(0, instrument.N_Y - 1))
            flux = np.append(flux, instrument.star_energy(7.0 + rng.uniform(-0.5, 0.5)))
            truth_ids.append(set())
        r, phi = pointing_px * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        nom = projection.pixel_to_radec(instrument.CENTER_XY[0] + r * np.cos(phi),
                                        instrument.CENTER_XY[1] + r * np.sin(phi), *los0)
        row = {"n_stars": n, "date": date}
        for name, cfg in methods.items():
            rec = recognise(x, y, flux, los_ra=float(nom[0]), los_dec=float(nom[1]),
                            date_obs=date, t_ref=_T_REF, target_hip=target_hip, config=cfg)
            ok, wrong = _evaluate(rec, truth_ids, target)
            row.update({f"{name}_ok": ok, f"{name}_wrong": wrong,
                        f"{name}_refused": rec.status != "ok"})
        rows.append(row)
    return pd.DataFrame(rows)


def end_to_end(
    cases: list[Case],
    *,
    seed: int = 0,
    sigma_n: float = 6.0,
    pointing_px: float = 5.0,
    progress: bool = False,
) -> pd.DataFrame:
    """Layer (b): simulated sequences through ``giirs.pipeline.process``, then recognition.

    Raises
    ------
    ImportError
        If the pipeline or the simulator is not available.
    """
    from giirs.pipeline import PipelineConfig, process
    from giirs.simulate.background import vignetting
    from giirs.simulate.scene import SkyStar
    from giirs.simulate.subsets import multi_star_scene

    rng = np.random.default_rng(seed)
    methods = {"paper": RecognitionConfig(method="paper"), "prior": RecognitionConfig()}
    rows = []
    iterator = cases
    if progress:
        from tqdm import tqdm

        iterator = tqdm(cases, desc="table5 (b)")
    cat = default_catalog()
    for k, case in enumerate(iterator):
        date = _DATES[int(rng.integers(len(_DATES)))]
        los0, field = _truth_field(case.centre, date)
        # Render every catalogue star to V 7.5 near the field (apparent places already applied).
        stars = [SkyStar(float(a), float(d), float(m), catalog_id=cat.catalog_id(int(r)))
                 for a, d, m, r in zip(field.ra, field.dec, field.magnitude, field.rows,
                                       strict=True)]
        spots = [s for s in _spots(field)
                 if _in_frame(s[0], s[1]) and s[2] < 7.0]
        if not spots:
            continue
        # The scan mirrors point the instrument at the predicted star, so it is never commanded
        # into the lens-hood shade of a corner, where a V 7 star keeps a few % of its light.
        unshaded = [i for i, s in enumerate(spots) if vignetting(s[0], s[1]) >= 0.9]
        if not unshaded:
            continue
        target = unshaded[int(rng.integers(len(unshaded)))]
        target_hip = int(spots[target][3])
        seq, _ = multi_star_scene(stars, los_ra=los0[0], los_dec=los0[1], sigma_n=sigma_n,
                                  seed=seed * 100_003 + k, date_obs=date, seq_id=f"t5-{k}",
                                  target=None, target_hip=target_hip)
        result = process(seq, PipelineConfig())
        det = list(result.stars)
        row = {"n_stars": len(spots), "date": date, "n_detected": len(det),
               "pipeline_status": result.status, "target_detected": False}
        if not det:
            for name in methods:
                row.update({f"{name}_ok": False, f"{name}_wrong": False, f"{name}_refused": True})
            rows.append(row)
            continue
        t_ref = float(det[0].fit.t_ref)
        xy = np.array([s.fit.at(t_ref) for s in det], dtype=float)
        flux = np.array([s.flux for s in det], dtype=float)
        # Truth at t_ref: the spots' photocentres projected with the LOS at t_ref.
        # (with a margin: a star entering or leaving the frame is detected at x < 0 or > 255).
        f_t = predict_field(los0[0], los0[1], date, t_ref, mag_limit=7.5, margin_px=20.0)
        spots_t = _spots(f_t)
        sx = np.array([s[0] for s in spots_t])
        sy = np.array([s[1] for s in spots_t])
        truth_ids: list[set[int]] = []
        target_row = None
        for j, (xj, yj) in enumerate(xy):
            d = np.hypot(sx - xj, sy - yj)
            i = int(np.argmin(d))
            ids = spots_t[i][4] if d[i] <= 1.5 else set()
            truth_ids.append(ids)
            if target_hip in ids:
                target_row = j
        row["target_detected"] = target_row is not None
        r, phi = pointing_px * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        nom = projection.pixel_to_radec(instrument.CENTER_XY[0] + r * np.cos(phi),
                                        instrument.CENTER_XY[1] + r * np.sin(phi), *los0)
        for name, cfg in methods.items():
            rec = recognise(xy[:, 0], xy[:, 1], flux, los_ra=float(nom[0]), los_dec=float(nom[1]),
                            date_obs=date, t_ref=t_ref, target_hip=target_hip, config=cfg)
            ok, wrong = _evaluate(rec, truth_ids, target_row)
            row.update({f"{name}_ok": ok, f"{name}_wrong": wrong,
                        f"{name}_refused": rec.status != "ok", f"{name}_reason": rec.reason,
                        f"{name}_ids": ";".join(f"{i.star}:{i.hip}" for i in rec.identifications)})
        row["truth_ids"] = ";".join(f"{j}:{sorted(t)}" for j, t in enumerate(truth_ids))
        row["xy"] = ";".join(f"{a:.1f},{b:.1f}" for a, b in xy)
        row["target_hip"] = target_hip
        rows.append(row)
    return pd.DataFrame(rows)


def _summarise(df: pd.DataFrame, label: str) -> pd.DataFrame:
    g = df[(df.n_stars >= 2) & (df.n_stars <= 9)].groupby("n_stars")
    out = pd.DataFrame({
        f"{label} cases": g.size(),
        f"{label} paper-method %": 100 * g.paper_ok.mean(),
        f"{label} ours %": 100 * g.prior_ok.mean(),
        f"{label} ours wrong-id %": 100 * g.prior_wrong.mean(),
        f"{label} ours refused %": 100 * g.prior_refused.mean(),
    })
    if "target_detected" in df:
        det = df[(df.n_stars >= 2) & (df.n_stars <= 9) & df.target_detected].groupby("n_stars")
        out[f"{label} target detected %"] = 100 * g.target_detected.mean()
        out[f"{label} ours % given target detected"] = 100 * det.prior_ok.mean()
    return out


def _sample(cases: list[Case], per_n: int, rng: np.random.Generator) -> list[Case]:
    out = []
    for n in range(2, 10):
        group = [c for c in cases if len(c.stars) == n]
        if len(group) > per_n:
            group = [group[i] for i in rng.choice(len(group), per_n, replace=False)]
        out.extend(group)
    return out


def run(
    *, full: bool = False, seed: int = 0, out_dir: Path | None = None, progress: bool = True,
    end_to_end_cases: int | None = None,
) -> Reproduction:
    """Reproduce Table 5.

    Default: layer (a) on up to 40 constellations per star number, one trial each (seconds).
    and layer (b) on 5 constellations per star number (~6 s). ``full=True``: all
    constellations with 2..9 stars, 24 trials each in (a) (the paper's 24 per constellation)
    and once each in (b). Layer (b) runs only when the pipeline and simulator import
    (``end_to_end_cases`` per star number overrides the number of cases, 0 disables it).
    """
    rng = np.random.default_rng(seed)
    cases, _ = make_cases()
    chosen = cases if full else _sample(cases, 40, rng)
    df_a = position_level(chosen, seed=seed, trials=24 if full else 1, progress=progress)
    paper = pd.DataFrame(
        {"paper executions": [v[0] for v in PAPER_TABLE5.values()],
         "paper success %": [v[2] for v in PAPER_TABLE5.values()]},
        index=pd.Index(list(PAPER_TABLE5), name="Star number"))
    table = paper.join(_summarise(df_a, "(a)"))
    df_s = position_level(chosen, seed=seed + 1, trials=4 if full else 1, pointing_px=15.0,
                          centroid_sigma_px=0.3, spurious_rate=0.2, progress=progress)
    stress = _summarise(df_s, "(a-stress)")
    table = table.join(stress[[c for c in stress.columns if "cases" not in c]])
    n_b = end_to_end_cases if end_to_end_cases is not None else (10_000 if full else 5)
    notes = [
        "(a) position level: true apparent positions + 0.1 px Gaussian centroid noise, Eq. 19 "
        "fluxes with 10 % scatter, pointing error uniform in a 5 px disc; the same "
        "measurements go to the paper-faithful method and ours. Success = predicted star "
        "identified correctly and no wrong id (DESIGN.md section 4).",
        f"(a) overall: paper method {100 * df_a.paper_ok.mean():.2f} %, ours "
        f"{100 * df_a.prior_ok.mean():.2f} % success, ours wrong-id "
        f"{100 * df_a.prior_wrong.mean():.3f} %, refused {100 * df_a.prior_refused.mean():.2f} % "
        f"of {len(df_a)} cases.",
        "(a-stress): pointing error up to 15 px, 0.3 px centroid noise and, in 20 % of the "
        "cases, one false detection at a random place with a magnitude-7 flux: overall paper "
        f"method {100 * df_s.paper_ok.mean():.2f} %, ours {100 * df_s.prior_ok.mean():.2f} %, "
        f"ours wrong-id {100 * df_s.prior_wrong.mean():.3f} %, refused "
        f"{100 * df_s.prior_refused.mean():.2f} %.",
    ]
    if n_b:
        try:
            df_b = end_to_end(_sample(cases, n_b, rng), seed=seed, progress=progress)
        except ImportError as exc:
            notes.append(f"(b) end-to-end not run: {exc}")
        else:
            table = table.join(_summarise(df_b, "(b)"))
            det = df_b[df_b.target_detected]
            notes.append(
                "(b) end to end: multi_star_scene at sigma_n = 6 (every catalogue star to V 7.5 "
                "rendered, apparent places applied) through giirs.pipeline.process with its "
                "default config, then recognition on the fitted positions at t_ref and the "
                "fluxes; the predicted star is drawn among the stars outside the lens-hood "
                "shade (vignetting >= 0.9), where the instrument points it "
                f"({len(df_b)} sequences, pointing error up to 5 px): ours "
                f"{100 * df_b.prior_ok.mean():.2f} %, paper method "
                f"{100 * df_b.paper_ok.mean():.2f} %, ours wrong-id "
                f"{100 * df_b.prior_wrong.mean():.3f} %; predicted star detected in "
                f"{100 * df_b.target_detected.mean():.2f} % and, when detected, identified by "
                f"ours in {100 * det.prior_ok.mean():.2f} % (paper method "
                f"{100 * det.paper_ok.mean():.2f} %).")
    rep = Reproduction("table5", "Table 5: performance of star recognition", table,
                       "\n\n".join(notes))
    if out_dir is not None:
        rep.write(out_dir)
    return rep

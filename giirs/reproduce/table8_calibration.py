"""How the midnight stray light was calibrated to Table 8 (``giirs reproduce table8-calibration``).

The procedure (docs/simulator.md, "Calibration to Table 8"):

1. Fix the shape of the glow (``StrayLightConfig``: source 40 px beyond the low-y edge,
   e-folding 110 px, growing 5 % a second, sliding 3 px/s) and measure the execution success
   S(s) of our implementation of the paper's method (``PipelineConfig.paper()``) against the
   strength s, on sequences like the days' (the paper's stars at seeded places, sigma_n = 4):
   :func:`success_curve`.
2. Take the strength against local time as s(t) = p / (1 + (dt / w)^2), dt the hours from
   local midnight (stray light falls off with the Sun's angle from the line of sight, which
   grows 15 deg an hour), and solve for (p, w) so that the mean of S(s(t)) is 72.5 % over
   22:30-01:30 and 98.5 % over the rest of the day (the middles of Table 8's ranges):
   :func:`fit_strength_curve`.

The constants in use (``CALIBRATED_PEAK``, ``CALIBRATED_WIDTH_H``) are printed beside the fit;
Table 8 itself (``giirs reproduce table8``) is the check on independent days.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from giirs.parallel import parallel_map
from giirs.reproduce import Reproduction
from giirs.reproduce.table8_eval import evaluate
from giirs.simulate.schedule import MIDNIGHT_WINDOW_H, _sequence, paper_stars
from giirs.simulate.straylight import CALIBRATED_PEAK, CALIBRATED_WIDTH_H, StrayLightConfig

__all__ = ["STRENGTHS", "TARGETS", "success_curve", "fit_strength_curve", "run"]

#: Strengths at which S(s) is measured (in units of the ``StrayLightConfig`` amplitude).
STRENGTHS: tuple[float, ...] = (0.0, 0.004, 0.007, 0.01, 0.013, 0.016, 0.02, 0.025, 0.03,
                                0.05, 0.1)
#: The success ratios aimed at: (midnight, non-midnight), the middles of Table 8's ranges.
TARGETS: tuple[float, float] = (0.725, 0.985)
#: Seed key of the calibration's sequences (apart from every day's and night's).
_KEY = 8_0002


@dataclasses.dataclass(frozen=True)
class _Case:
    strength: float
    k: int
    seed: int

    def __call__(self) -> bool:
        rng = np.random.default_rng([self.seed, _KEY, self.k])
        light = StrayLightConfig(strength=self.strength)
        seq, truth = _sequence(rng, paper_stars(), 0.0, "2017-04-12", f"cal_{self.k}",
                               np.random.SeedSequence([self.seed, _KEY, self.k]), self.strength,
                               light, 4.0, {})
        return evaluate(seq, truth, "paper").success


def _call(case: _Case) -> bool:
    return case()


def success_curve(n: int, seed: int = 0, *, progress: bool = False,
                  workers: int | None = None) -> pd.Series:
    """S(s): the paper's method's success ratio at each of :data:`STRENGTHS`, ``n`` each."""
    cases = [_Case(s, k, seed) for s in STRENGTHS for k in range(n)]
    ok = parallel_map(_call, cases, progress=progress, workers=workers, desc="calibration")
    hits = pd.Series(ok, index=[c.strength for c in cases], dtype=float)
    return hits.groupby(level=0).mean()


def fit_strength_curve(curve: pd.Series) -> tuple[float, float, float, float]:
    """(p, w, midnight, non-midnight): the Lorentzian s(t) whose window means of S(s(t))
    (S interpolated linearly in s, 0 beyond the last strength) meet :data:`TARGETS`."""
    s = np.asarray(curve.index, float)
    v = np.asarray(curve.values, float)
    t = np.linspace(-12.0, 12.0, 24 * 600, endpoint=False)
    mid = (t >= MIDNIGHT_WINDOW_H[0]) & (t < MIDNIGHT_WINDOW_H[1])

    def means(params: np.ndarray) -> np.ndarray:
        p, w = params
        ratio = np.interp(p / (1.0 + (t / w) ** 2), s, v, right=0.0)
        return np.array([ratio[mid].mean(), ratio[~mid].mean()])

    fit = least_squares(lambda a: means(a) - TARGETS, [0.015, 3.0],
                        bounds=([1e-4, 0.2], [float(s.max()), 24.0]))
    m, d = means(fit.x)
    return float(fit.x[0]), float(fit.x[1]), float(m), float(d)


def run(*, full: bool = False, seed: int = 0, out_dir: Path | None = None,
        progress: bool = True, workers: int | None = None) -> Reproduction:
    """Measure S(s) and fit the strength curve (module docstring)."""
    n = 100 if full else 12
    curve = success_curve(n, seed, progress=progress,
                          workers=workers if workers is not None else 2)
    p, w, m, d = fit_strength_curve(curve)
    table = pd.DataFrame({"paper's method success %": 100.0 * curve.values,
                          "sequences": n}, index=pd.Index(curve.index, name="strength s"))
    notes = (f"{n} sequences per strength (the paper's stars, sigma_n = 4, seed {seed}). "
             f"Fitted s(t) = p / (1 + (dt / w)^2): p = {p:.4f}, w = {w:.2f} h, giving "
             f"{100 * m:.1f} % at midnight and {100 * d:.2f} % by day; in use: p = "
             f"{CALIBRATED_PEAK:g}, w = {CALIBRATED_WIDTH_H:g} h (the --full fit, seed 0).")
    return Reproduction("table8-calibration", "Table 8 calibration: the paper's method's "
                        "success against the stray-light strength", table, notes)

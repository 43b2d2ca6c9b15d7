"""Benchmark of the default pipeline by day and under the strongest stray light of the setting.

In the same run as one plain pass over the cube (``frames.sum()``, taking turns with the
pipeline: ``bench_pipeline.interleaved_ms``), per sequence: the day's sequences on the
paper's schedule outside local midnight (``giirs.simulate.schedule.paper_day``, calibrated
light), those of its midnight, and a night of the glare at its strongest, G = 2
(``glare_night``, with stars and star-free). Each call meets its sequence as a batch does, the
apparent-place context of its DATE-OBS and the stray-light maps of its cube not cached
(``bench_pipeline.process_first_sight``).
Printed: medians of the time and of the ratio to
the pass, and the goals (by day <= 10 x, strongest stray light <= 20 x).

Run: ``python benchmarks/bench_straylight.py [--repeat N]``. One core, one BLAS thread.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pipeline import interleaved_ms, pin_one_core, process_first_sight  # noqa: E402

from giirs.pipeline import process  # noqa: E402
from giirs.simulate.glare import GLARE_STRENGTHS  # noqa: E402
from giirs.simulate.schedule import glare_night, paper_day  # noqa: E402

#: Goals of issue 12: the default pipeline over one pass over the cube, medians.
GOAL_DAY_RATIO, GOAL_GLARE_RATIO = 10.0, 20.0


def bench(pairs, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """Per sequence: the pipeline's median ms and its ratio to ``frames.sum()``."""
    ms, ratio = [], []
    for seq, _ in pairs:
        t = interleaved_ms({"frames.sum()": lambda s=seq: s.frames.sum(),
                            "pipeline": lambda s=seq: process_first_sight(s)}, repeat)
        ms.append(t["pipeline"])
        ratio.append(t["pipeline"] / t["frames.sum()"])
    return np.asarray(ms), np.asarray(ratio)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="timed calls per sequence")
    parser.add_argument("--step", type=float, default=60.0,
                        help="minutes between the day's sequences (default 60: 24)")
    args = parser.parse_args(argv)
    pinned = pin_one_core()
    day = paper_day("2017-04-12", step_minutes=args.step, seed=0)
    process(day[0][0])  # the catalogue of the recognition loads once, outside the timing
    strongest = max(GLARE_STRENGTHS)
    sets = {
        "day (non-midnight)": [p for p in day if not p[1].params["midnight"]],
        "midnight (calibrated)": [p for p in day if p[1].params["midnight"]],
        f"glare G = {strongest:g}, with stars": glare_night(strongest, step_minutes=30.0),
        f"glare G = {strongest:g}, star-free": glare_night(strongest, step_minutes=30.0,
                                                           stars=False),
    }
    print(f"bench_straylight: default pipeline per sequence ({args.repeat} calls each, "
          f"{pinned}, 1 thread)")
    print(f"{'':34}{'sequences':>10}{'median ms':>11}{'median x sum':>14}{'slowest x':>11}")
    medians = {}
    for name, pairs in sets.items():
        ms, ratio = bench(pairs, args.repeat)
        medians[name] = float(np.median(ratio))
        print(f"{name:34}{len(pairs):10d}{np.median(ms):11.2f}{np.median(ratio):14.1f}"
              f"{ratio.max():11.1f}")
    glare = max(v for k, v in medians.items() if k.startswith("glare"))
    d = medians["day (non-midnight)"]
    print()
    print(f"goal: by day <= {GOAL_DAY_RATIO:g} x frames.sum() (median): {d:.1f} x -> "
          f"{'met' if d <= GOAL_DAY_RATIO else 'NOT met'}")
    print(f"goal: strongest stray light (G = {strongest:g}) <= {GOAL_GLARE_RATIO:g} x "
          f"frames.sum() (median, worse of the two sets): {glare:.1f} x -> "
          f"{'met' if glare <= GOAL_GLARE_RATIO else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

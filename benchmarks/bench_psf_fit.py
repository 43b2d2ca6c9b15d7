"""Benchmark of the trajectory PSF fit with the PSF width estimated (issue 11).

On the pipeline's own seeds (the line fit with its y phase corrected) of simulated single stars
(M = 4, 5.5, 7 at sigma_n = 6, y phase 0.3, and the same with a 0.4 px PSF), and of the star
of a daytime sequence of the paper's schedule (``paper_day_sequence``, 2017-04-12 10:00 local,
its stray light changing over the sequence) fitted with the per-frame background offsets
(``fit_background=True``, what ``"auto"`` turns on when the region's frame levels vary), the
median time per star of ``fit_track_psf`` with the width held (``psf_mode="fixed"``),
estimated with the model choice (the default), estimated always, both widths estimated, and
an effective PSF held (what a tilted or radial calibration runs);
the calls take turns, so a slow spell of the machine weighs on all alike. Goal printed beside:
the fit with PSF estimation <= 2 ms per star (the single stars).

Run: ``python benchmarks/bench_psf_fit.py [--repeat N]``. One core, one BLAS thread.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402

from bench_pipeline import interleaved_ms, pin_one_core  # noqa: E402 (this folder)

from giirs import instrument  # noqa: E402
from giirs.epsf import HeldPsf  # noqa: E402
from giirs.fit import PsfFitConfig, fit_track_psf  # noqa: E402
from giirs.noise_stats import estimate_pixel_noise  # noqa: E402
from giirs.pipeline import PipelineConfig, measure_track, psf_seed  # noqa: E402
from giirs.simulate.schedule import paper_day_sequence  # noqa: E402
from giirs.simulate.subsets import SingleStarCase, simulate_single_star  # noqa: E402
from giirs.tracks import roi_for_track  # noqa: E402

#: Goal of the issue: the fit with PSF estimation, per star.
GOAL_MS = 2.0
CONFIGS = {
    "fixed": PsfFitConfig(psf_mode="fixed"),
    "estimate (default)": PsfFitConfig(),
    "estimate, no choice": PsfFitConfig(width_test_chi2=None),
    "estimate_xy": PsfFitConfig(psf_mode="estimate_xy", width_test_chi2=None),
    # a calibrated tilted or radial PSF, held as its effective PSF (giirs.epsf): the cost of
    # its B-spline stamps against the closed-form Gaussian's
    "effective PSF held": PsfFitConfig(psf_mode="fixed", epsf=HeldPsf(
        "gaussian", float(instrument.drift_velocity(0.0)) / instrument.FRAME_RATE_HZ,
        instrument.PSF_SIGMA_PX, instrument.PSF_SIGMA_PX, 0.0)),
}


#: The daytime sequence of the table: its index on the paper's schedule at 60 min steps.
DAY, DAY_SEQUENCE = "2017-04-12", 10


def fit_calls(seq, background: bool | str = "auto"):
    """Each configuration's fit of the star of ``seq``, as the pipeline seeds and cuts it."""
    from giirs.detection import DetectionConfig, detect_stack

    frames, times = seq.frames, seq.times
    sigma = max(estimate_pixel_noise(frames), instrument.ROUNDING_SIGMA)
    n_s = instrument.frame_threshold(seq.los_dec, instrument.SPOT_SIZE_PX, seq.frame_rate)
    cands = [c for c in detect_stack(frames, times,
                                     velocity=instrument.drift_velocity(seq.los_dec),
                                     n_s=n_s, noise_sigma=sigma,
                                     config=DetectionConfig())[0] if c.accepted]
    m = measure_track(frames, times, cands[0], n_s=n_s, noise_sigma=sigma,
                      config=PipelineConfig(refine="lsf"))
    roi = roi_for_track(*m.candidate.positions(times), frames.shape[1:])
    cut = roi.cut(frames)
    out = {}
    for name, cfg in CONFIGS.items():
        cfg = dataclasses.replace(cfg, fit_background=background)
        seed = psf_seed(m.lsf, cfg)
        out[name] = (lambda cfg=cfg, seed=seed: fit_track_psf(
            cut, times, seed, origin=roi.origin, noise_sigma=sigma, config=cfg,
            frames_mask=m.visible, saturation=float(instrument.SATURATION_COUNTS)))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args(argv)
    print(f"PSF fit per star, median of {args.repeat} calls ({pin_one_core()}), ms")
    names = list(CONFIGS)
    print("star".ljust(26) + "".join(n.rjust(22) for n in names))
    worst = 0.0
    stars = [(f"M {m:g}, PSF {s:g} px", s, m) for s in (0.3, 0.4) for m in (4.0, 5.5, 7.0)]
    for label, psf_sigma, magnitude in stars + [(f"day {DAY} 10:00, offsets", None, None)]:
        if psf_sigma is None:
            calls = fit_calls(paper_day_sequence(DAY, DAY_SEQUENCE, step_minutes=60.0)[0],
                              background=True)
        else:
            calls = fit_calls(simulate_single_star(
                SingleStarCase(1, magnitude, 6.0, 0.3, seed=2), psf_sigma=psf_sigma)[0])
        t = interleaved_ms(calls, args.repeat)
        nfev = {n: calls[n]().nfev for n in names}
        if psf_sigma is not None:
            worst = max(worst, t["estimate (default)"])
        print(label.ljust(26)
              + "".join(f"{t[n]:12.2f} ({nfev[n]:2d} ev.)".rjust(22) for n in names))
    print(f"goal: the fit with PSF estimation <= {GOAL_MS:g} ms per star: worst median "
          f"{worst:.2f} ms -> {'met' if worst <= GOAL_MS else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

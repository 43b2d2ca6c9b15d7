"""Benchmark of the pipeline stages and the whole pipeline on simulated sequences.

Scenes: a bright (M = 4) and a faint (M = 7) single star, a two-star field and an empty field,
all at sigma_n = 6 with the default fixed noise. For each, the median time per sequence of every
stage called directly (Eq. 4 masks, Eq. 5, Eq. 6-7, Eq. 8, the stack detector, the line
detector, COM + LSF of the tracks, the PSF fit), of the whole pipeline (default and paper
configurations) and of one plain pass over the cube (``frames.sum()``), this one and the
default pipeline taking turns in the same run, and the PSF-fit time per star.
The pipeline meets each call's sequence as a batch does (``process_first_sight``: the
apparent-place context of its DATE-OBS and the stray-light maps of its cube not cached).
``frames.sum()`` is also timed back to back ("repeated", the cube staying in cache).
"COM + LSF" is measured from scratch; in the pipeline the stack detector's checks hand their
Eq. 4 region and centres of mass on. Goals printed beside: default pipeline <= 10 ms median
and <= 10 x frames.sum(); PSF fit <= 10 ms per star. Last, the default pipeline over a
simulated day of 48 sequences (median, 90th percentile and slowest: the midnight ones).

Run: ``python benchmarks/bench_pipeline.py [--repeat N]``. One core, one BLAS thread.
"""

from __future__ import annotations

import os

# Before numpy is imported: one thread everywhere, so that timings are per core.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from giirs import instrument  # noqa: E402
from giirs.catalog.apparent import _context  # noqa: E402
from giirs.detection import DetectionConfig, detect_lines, detect_stack  # noqa: E402
from giirs.detection.sky_map import forget_maps  # noqa: E402
from giirs.fit import PsfFitConfig, fit_track_psf  # noqa: E402
from giirs.fusion import fuse  # noqa: E402
from giirs.noise import exclusion_masks, remove_fixed_noise  # noqa: E402
from giirs.noise_stats import estimate_pixel_noise  # noqa: E402
from giirs.pipeline import PipelineConfig, measure_track, process, psf_seed  # noqa: E402
from giirs.segment import segment, segmentation_thresholds  # noqa: E402
from giirs.simulate import PixelStar, multi_star_scene  # noqa: E402
from giirs.simulate.subsets import single_star_x0  # noqa: E402
from giirs.tracks import roi_for_track  # noqa: E402

#: Goals of the issue.
GOAL_PIPELINE_MS = 10.0
GOAL_RATIO_SUM = 10.0
GOAL_PSF_MS = 10.0


def pin_one_core() -> str:
    """Pin this process to one core when the OS allows it."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        return f"pinned to core {min(os.sched_getaffinity(0))}"
    except (AttributeError, OSError):
        return "not pinned"


def process_first_sight(seq, config: PipelineConfig | None = None):
    """``process(seq)`` as a batch meets each sequence: once, so without the apparent-place
    context of its DATE-OBS cached from an earlier call (``giirs.catalog.apparent``; 0.35 ms)
    nor the stray-light maps kept for its cube (``giirs.detection.sky_map``), which timing one
    sequence over and over would otherwise leave out."""
    _context.cache_clear()
    forget_maps()
    return process(seq, config)


def scenes() -> dict[str, tuple]:
    """The benchmark's sequences (with their truths)."""
    x0 = single_star_x0()
    specs = {
        "bright single (M=4)": [PixelStar(x0, 165.3, 4.0)],
        "faint single (M=7)": [PixelStar(x0, 165.3, 7.0)],
        "two stars": [PixelStar(x0, 165.3, 5.5), PixelStar(60.0, 80.7, 6.5)],
        "empty": [],
    }
    return {name: multi_star_scene(stars, sigma_n=6.0, seed=k, target=0 if stars else None)
            for k, (name, stars) in enumerate(specs.items())}


def median_ms(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls (after one warm-up), milliseconds."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def interleaved_ms(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Median wall time of each ``fn()``, milliseconds, the calls taking turns (after one
    warm-up each), so that a slow spell of the machine weighs on all of them alike."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    return {name: 1e3 * float(np.median(v)) for name, v in times.items()}


def bench_scene(seq, repeat: int) -> dict[str, float]:
    """Median milliseconds of every stage, the pipelines and frames.sum() on one sequence."""
    frames, times = seq.frames, seq.times
    velocity = float(instrument.drift_velocity(seq.los_dec))
    n_s = instrument.frame_threshold(seq.los_dec, instrument.SPOT_SIZE_PX, seq.frame_rate)
    length = instrument.trajectory_length(seq.los_dec, seq.n_frames, seq.frame_rate)
    sigma = max(estimate_pixel_noise(frames), instrument.ROUNDING_SIGMA)
    masks = exclusion_masks(frames, n_s)
    denoised = remove_fixed_noise(frames, masks)
    thresholds = segmentation_thresholds(denoised)
    segmented = segment(denoised, thresholds)
    fused = fuse(segmented)
    sat = float(instrument.SATURATION_COUNTS)

    def stack():
        return detect_stack(frames, times, velocity=velocity, n_s=n_s, noise_sigma=sigma,
                            saturation=sat, config=DetectionConfig())

    cands = [c for c in stack()[0] if c.accepted]
    lsf_cfg = PipelineConfig(refine="lsf")

    def com_lsf():
        # From scratch: without the Eq. 4 region and centres the detector hands on.
        return [measure_track(frames, times, dataclasses.replace(c, evidence=None), n_s=n_s,
                              noise_sigma=sigma, config=lsf_cfg) for c in cands]

    # The PSF fit as the pipeline runs it: seeded by the line fit with the y phase corrected.
    psf_config = PsfFitConfig(exposure=1.0 / seq.frame_rate)
    seeds = [(psf_seed(m.lsf, psf_config), m.visible,
              roi_for_track(*m.candidate.positions(times), frames.shape[1:]))
             for m in com_lsf() if m.lsf is not None]

    def psf():
        return [fit_track_psf(roi.cut(frames), times, seed, origin=roi.origin,
                              noise_sigma=sigma, config=psf_config, frames_mask=visible,
                              saturation=sat) for seed, visible, roi in seeds]

    out = {
        "frames.sum(), repeated": median_ms(lambda: frames.sum(), repeat),
        "Eq. 4 masks": median_ms(lambda: exclusion_masks(frames, n_s), repeat),
        "Eq. 5": median_ms(lambda: remove_fixed_noise(frames, masks), repeat),
        "Eq. 6-7": median_ms(lambda: segment(denoised, segmentation_thresholds(denoised)),
                             repeat),
        "Eq. 8": median_ms(lambda: fuse(segmented), repeat),
        "stack detector": median_ms(stack, repeat),
        "line detector": median_ms(lambda: detect_lines(fused, segmented, times,
                                                        velocity=velocity, length=length),
                                   repeat),
        "COM + LSF (ROI)": median_ms(com_lsf, repeat),
        "PSF fit": median_ms(psf, repeat) if seeds else float("nan"),
    }
    # The paper's pipeline apart: its full-frame cubes (tens of MB freed and allocated again
    # per call) would leave the allocator and the caches in a state that no run of the default
    # pipeline meets.
    out |= interleaved_ms({"frames.sum()": lambda: frames.sum(),
                           "pipeline (default)": lambda: process_first_sight(seq)}, repeat)
    out["pipeline (paper)"] = median_ms(lambda: process(seq, PipelineConfig.paper()), repeat)
    n_fit = len(seeds)
    out["stars fitted"] = float(n_fit)
    out["PSF fit per star"] = out["PSF fit"] / n_fit if n_fit else float("nan")
    return out


def bench_day(repeat: int) -> dict[str, float]:
    """A simulated day (``giirs simulate --day``: 48 sequences, stray light 22:00-02:00):
    per-sequence medians of the default pipeline and of frames.sum(), taking turns."""
    from giirs.simulate import PresetOptions, day_sequences

    per_seq, sums, ratios = [], [], []
    for seq, _ in day_sequences(PresetOptions(seed=0)):
        t = interleaved_ms({"frames.sum()": lambda s=seq: s.frames.sum(),
                            "pipeline": lambda s=seq: process_first_sight(s)}, repeat)
        per_seq.append(t["pipeline"])
        sums.append(t["frames.sum()"])
        ratios.append(t["pipeline"] / t["frames.sum()"])
    p = np.asarray(per_seq)
    return {"sequences": float(p.size), "median": float(np.median(p)),
            "90th percentile": float(np.percentile(p, 90)), "slowest": float(p.max()),
            "median ratio": float(np.median(ratios)), "slowest ratio": float(max(ratios))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=21, help="timed calls per figure")
    args = parser.parse_args(argv)
    pinned = pin_one_core()
    results = {name: bench_scene(seq, args.repeat) for name, (seq, _) in scenes().items()}
    names = list(results)
    rows = list(next(iter(results.values())))
    width = max(len(r) for r in rows) + 2
    print(f"bench_pipeline: median ms per sequence ({args.repeat} calls, {pinned}, 1 thread)")
    print("".ljust(width) + "".join(n[:20].rjust(22) for n in names))
    for r in rows:
        fmt = "{:22.0f}" if r == "stars fitted" else "{:22.2f}"
        print(r.ljust(width) + "".join(fmt.format(results[n][r]) for n in names))
    ratio = {n: results[n]["pipeline (default)"] / results[n]["frames.sum()"] for n in names}
    warm = {n: results[n]["pipeline (default)"] / results[n]["frames.sum(), repeated"]
            for n in names}
    ratio_p = {n: results[n]["pipeline (paper)"] / results[n]["frames.sum()"] for n in names}
    print("default / frames.sum()".ljust(width) + "".join(f"{ratio[n]:22.1f}" for n in names))
    print("default / repeated sum".ljust(width) + "".join(f"{warm[n]:22.1f}" for n in names))
    print("paper / frames.sum()".ljust(width) + "".join(f"{ratio_p[n]:22.1f}" for n in names))
    print()
    print("frames.sum() takes turns with the pipelines, so each call finds the cube as the\n"
          "previous one left the cache; 'repeated' sums the cube back to back (in cache).")
    worst = max(results[n]["pipeline (default)"] for n in names)
    worst_ratio = max(ratio.values())
    worst_warm = max(warm.values())
    psf = [results[n]["PSF fit per star"] for n in names]
    psf = [v for v in psf if np.isfinite(v)]
    print()
    print(f"goal: default pipeline <= {GOAL_PIPELINE_MS:g} ms median: worst scene {worst:.2f} ms "
          f"-> {'met' if worst <= GOAL_PIPELINE_MS else 'NOT met'}")
    print(f"goal: default pipeline <= {GOAL_RATIO_SUM:g} x frames.sum(): worst {worst_ratio:.1f} x "
          f"-> {'met' if worst_ratio <= GOAL_RATIO_SUM else 'NOT met'} (against the repeated, "
          f"in-cache sum: worst {worst_warm:.1f} x -> "
          f"{'met' if worst_warm <= GOAL_RATIO_SUM else 'NOT met'})")
    if psf:
        print(f"goal: PSF fit <= {GOAL_PSF_MS:g} ms per star: worst {max(psf):.2f} ms -> "
              f"{'met' if max(psf) <= GOAL_PSF_MS else 'NOT met'}")
    day = bench_day(max(3, args.repeat // 4))
    print()
    print(f"a simulated day ({day['sequences']:.0f} sequences, one every 30 min, stray light "
          "22:00-02:00), default pipeline per sequence:")
    print(f"  median {day['median']:.2f} ms ({day['median ratio']:.1f} x frames.sum()), 90th "
          f"percentile {day['90th percentile']:.2f} ms, slowest {day['slowest']:.2f} ms "
          f"({day['slowest ratio']:.1f} x; stray light makes up to "
          f"{DetectionConfig().max_candidates} candidates to check)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

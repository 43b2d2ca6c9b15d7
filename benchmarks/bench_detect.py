"""Benchmark of the stack detector's stages on the simulated day (issue 12, detection side).

For each of the day's non-midnight sequences (``giirs.simulate.schedule.paper_day``, as
``bench_straylight.py``), the stack detector (``detect_stack``, called as the pipeline calls
it) runs ``--repeat`` times, taking turns with one plain pass over the cube
(``frames.sum()``) and with a run of the detector whose stage functions are wrapped by
timers: each stage is timed in place, on the data and in the cache state the detector gives
it, and a stage called several times per sequence (the per-candidate checks, the two
binomial smoothings) is summed per run. The sky maps' memo (``sky_map._LAST``) is cleared
before every run, so that the detector makes them, as in the pipeline. Printed per stage: the
median over the sequences of its median ms per run, of its ratio to ``frames.sum()`` of the
same cube, and its calls per run; nested stages are indented under their caller.

The same script runs on an older tree (a stage it lacks is left out), so that a change is
measured by running it on both trees back to back.

Run: ``python benchmarks/bench_detect.py [--repeat N] [--all]``. One core, one BLAS thread.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import functools  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pipeline import pin_one_core  # noqa: E402

from giirs import instrument  # noqa: E402
from giirs.detection import DetectionConfig, detect_stack, sky_map, stack, stack_image  # noqa: E402
from giirs.noise_stats import estimate_pixel_noise  # noqa: E402
from giirs.simulate.schedule import paper_day  # noqa: E402

#: The timed stages: (label, module, attribute name, depth in the call tree). A name the
#: module lacks (an older tree) is skipped; ``ndimage.uniform_filter`` is the high-pass.
STAGES = (
    ("sky_level_varies", stack, "sky_level_varies", 0),
    ("normalised_stack", stack, "normalised_stack", 0),
    ("comoving_stack", stack_image, "comoving_stack", 1),
    ("highpass", stack_image, "highpass", 1),
    ("highpass (uniform_filter)", stack_image, "ndimage.uniform_filter", 1),
    ("binomial_smooth (x2)", stack_image, "binomial_smooth", 1),
    ("mad_sigma", stack_image, "mad_sigma", 1),
    ("_noise_ratio_map", sky_map, "_noise_ratio_map", 0),
    ("row_medians", sky_map, "row_medians", 1),
    ("block_medians", sky_map, "block_medians", 1),
    ("_saturation_guard", sky_map, "_saturation_guard", 0),
    ("stack_peaks", stack, "stack_peaks", 0),
    ("predicted_track", stack, "predicted_track", 0),  # one peak a call (older trees)
    ("predicted_tracks", stack, "predicted_tracks", 0),
    ("track_evidence", stack, "track_evidence", 0),
    ("concentration", stack, "concentration", 0),
    ("check_point_source", stack, "check_point_source", 0),
    ("check_motion", stack, "check_motion", 0),
)


def day_cases(step: float, everything: bool) -> list[tuple]:
    """(frames, times, keyword arguments of detect_stack) of the day's sequences, as the
    pipeline calls the detector."""
    cases = []
    for seq, truth in paper_day("2017-04-12", step_minutes=step, seed=0):
        if truth.params["midnight"] and not everything:
            continue
        frames = seq.frames
        kwargs = dict(
            velocity=float(instrument.drift_velocity(seq.los_dec)),
            n_s=instrument.frame_threshold(seq.los_dec, instrument.SPOT_SIZE_PX,
                                           seq.frame_rate),
            noise_sigma=max(estimate_pixel_noise(frames), instrument.ROUNDING_SIGMA),
            saturation=float(instrument.SATURATION_COUNTS), config=DetectionConfig())
        cases.append((frames, seq.times, kwargs))
    return cases


class Timers:
    """Wraps the stage functions by timers that add each call's time to the current run."""

    def __init__(self) -> None:
        self.run: dict[str, list[float]] = {}
        self.patches: list[tuple[object, str, object]] = []

    def _wrap(self, label: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.run.setdefault(label, []).append(time.perf_counter() - t)
        return timed

    def install(self) -> list[tuple[str, int]]:
        """Wrap every stage the tree has; the (label, depth) of those wrapped."""
        present = []
        for label, module, name, depth in STAGES:
            owner, attr = module, name
            if "." in name:  # a function of a module the stage module imports
                sub, attr = name.split(".")
                real = getattr(module, sub, None)
                if real is None or not hasattr(real, attr):
                    continue
                proxy = types.SimpleNamespace(**{k: getattr(real, k) for k in dir(real)
                                                 if not k.startswith("__")})
                self.patches.append((module, sub, real))
                setattr(module, sub, proxy)
                owner = proxy
            elif not hasattr(module, name):
                continue
            else:
                self.patches.append((module, name, getattr(module, name)))
            setattr(owner, attr, self._wrap(label, getattr(owner, attr)))
            present.append((label, depth))
        return present

    def remove(self) -> None:
        for owner, attr, value in reversed(self.patches):
            setattr(owner, attr, value)
        self.patches.clear()


def bench(cases, repeat: int) -> tuple[list[tuple[str, int]], dict[str, np.ndarray], dict]:
    """Per sequence: median ms of every stage, of detect_stack and of frames.sum()."""
    timers = Timers()
    stages = timers.install()
    labels = ["frames.sum()", "detect_stack", "detect_stack (timers on)", "page faults"]
    labels += [s for s, _ in stages]
    per_seq = {name: [] for name in labels}
    calls: dict[str, list[float]] = {name: [] for name, _ in stages}
    try:
        for frames, times, kwargs in cases:
            samples: dict[str, list[float]] = {name: [] for name in labels}
            n_calls: dict[str, list[int]] = {name: [] for name, _ in stages}
            for k in range(repeat + 1):  # the first round warms up
                t = time.perf_counter()
                frames.sum()
                t_sum = time.perf_counter() - t
                sky_map._LAST.clear()
                timers.remove()
                faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                t = time.perf_counter()
                detect_stack(frames, times, **kwargs)
                t_plain = time.perf_counter() - t
                faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
                timers.install()
                sky_map._LAST.clear()
                timers.run = {}
                t = time.perf_counter()
                detect_stack(frames, times, **kwargs)
                t_timed = time.perf_counter() - t
                if k == 0:
                    continue
                samples["frames.sum()"].append(t_sum)
                samples["detect_stack"].append(t_plain)
                samples["page faults"].append(1e-3 * faults)
                samples["detect_stack (timers on)"].append(t_timed)
                for name, _ in stages:
                    got = timers.run.get(name, [])
                    samples[name].append(sum(got))
                    n_calls[name].append(len(got))
            for name in labels:
                per_seq[name].append(1e3 * float(np.median(samples[name])))
            for name, _ in stages:
                calls[name].append(float(np.median(n_calls[name])))
    finally:
        timers.remove()
    return stages, {k: np.asarray(v) for k, v in per_seq.items()}, calls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="timed runs per sequence")
    parser.add_argument("--step", type=float, default=60.0,
                        help="minutes between the day's sequences (default 60: 24)")
    parser.add_argument("--all", action="store_true", help="the midnight sequences too")
    args = parser.parse_args(argv)
    pinned = pin_one_core()
    cases = day_cases(args.step, args.all)
    stages, ms, calls = bench(cases, args.repeat)
    sums = ms["frames.sum()"]
    import giirs

    print(f"bench_detect: detect_stack stages per sequence, {len(cases)} day sequences "
          f"({'all' if args.all else 'non-midnight'}), {args.repeat} runs each, {pinned}, "
          f"1 thread; tree {Path(giirs.__file__).parent.parent}")
    print(f"{'':34}{'median ms':>10}{'x sum':>8}{'calls':>7}")
    rows = [("frames.sum()", 0), ("detect_stack", 0), ("detect_stack (timers on)", 0), *stages]
    faults = np.median(ms["page faults"])
    for name, depth in rows:
        label = "  " * depth + name
        n = f"{np.median(calls[name]):7.1f}" if name in calls else ""
        print(f"{label:34}{np.median(ms[name]):10.3f}{np.median(ms[name] / sums):8.2f}{n}")
    print(f"(minor page faults per detect_stack run: {faults:.0f}; each costs microseconds here,"
          " so a run that makes many measures the allocator, not the code)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

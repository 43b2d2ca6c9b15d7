"""Benchmark of the small kernels whose implementation was chosen for speed.

Each row times giirs's way against the plain library call it stands in for, on the sizes the
pipeline meets, and checks that both give the same numbers: Eq. 4 masks by cumulative sums
against the running window (a track's region and a larger frame), the closed-form line fit
against ``np.linalg.lstsq``, the bare Cholesky against ``np.linalg.solve`` (the PSF fit's
24 x 24 Gram matrix), ``giirs.robust.median`` against ``np.median`` (integer counts, even
size), the binomial smoothing against ``ndimage.correlate1d``, ``flatnonzero`` + ``divmod``
against a 2-D ``np.nonzero``, the int32 co-moving stack against float32 sums, and the
Gauss-Newton PSF fit against ``least_squares(method="lm")`` from the same seed. Prints medians
(microseconds) and ratios measured in the same run.

Run: ``python benchmarks/bench_kernels.py [--repeat N]``. One core, one BLAS thread.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
from bench_pipeline import median_ms, pin_one_core  # noqa: E402 (this folder)
from scipy import ndimage  # noqa: E402
from scipy.linalg.lapack import dposv  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from giirs import instrument, line_fit, noise, track_model, track_solver  # noqa: E402
from giirs.detection.stack_image import BINOMIAL, binomial_smooth  # noqa: E402
from giirs.fit import LineFit, PsfFitConfig, fit_track_psf  # noqa: E402
from giirs.fusion import comoving_stack  # noqa: E402
from giirs.psf import render_spot  # noqa: E402
from giirs.robust import median  # noqa: E402


def median_us(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls (after one warm-up), microseconds."""
    return 1e3 * median_ms(fn, repeat)


def _running_window(frames: np.ndarray, n_s: int) -> np.ndarray:
    """Eq. 4 by the running window of ``noise.exclusion_masks`` whatever the frame size."""
    size = noise._SMALL_FRAME_PIXELS
    noise._SMALL_FRAME_PIXELS = -1
    try:
        return noise.exclusion_masks(frames, n_s)
    finally:
        noise._SMALL_FRAME_PIXELS = size


def rows(repeat: int) -> list[tuple[str, float, float, float]]:
    """(what, giirs us, library us, largest difference) of every comparison."""
    rng = np.random.default_rng(0)
    out = []

    def compare(name, ours, theirs, reps=repeat):
        a, b = ours(), theirs()
        diff = float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
        out.append((name, median_us(ours, reps), median_us(theirs, reps), diff))

    for pixels in (231, 2000):
        frames = rng.integers(180, 260, (24, pixels)).astype(np.uint16)
        compare(f"Eq. 4 masks, 24 frames x {pixels} px: cumulative sums vs running window",
                lambda f=frames: noise._exclusion_masks_small(f.astype(np.float32), 5,
                                                              noise.exclusion_counts(24, 5)),
                lambda f=frames: _running_window(f, 5))
    t = np.arange(12) / 3.0
    v = 100 + 1.3 * t + rng.normal(0, 0.05, 12)
    compare("line fit, 12 points: closed form vs np.linalg.lstsq (with its design matrix)",
            lambda: line_fit._line_lstsq(t, v),
            lambda: np.linalg.lstsq(np.stack([np.ones_like(t), t], axis=1), v)[0])
    a = rng.normal(size=(60, 24))
    gram, rhs = a.T @ a, rng.normal(size=(24, 4))
    compare("normal equations, 24 x 24: LAPACK dposv vs np.linalg.solve",
            lambda: dposv(gram, rhs)[1], lambda: np.linalg.solve(gram, rhs))
    ties = rng.integers(180, 200, 6000).astype(np.float32)
    compare("median of 6 000 integer counts: robust.median vs np.median",
            lambda: median(ties), lambda: np.median(ties))
    small = rng.normal(size=40)
    compare("median of 40 values: robust.median vs np.median",
            lambda: median(small), lambda: np.median(small))
    image = rng.normal(0, 10, (268, 330)).astype(np.float32)
    compare("binomial smoothing along x, 268 x 330: three array operations vs correlate1d",
            lambda: binomial_smooth(image, 0), lambda: ndimage.correlate1d(image, BINOMIAL, 0))
    sparse = image > 35.0
    compare("pixels above a threshold, 268 x 330: flatnonzero + divmod vs 2-D nonzero",
            lambda: np.divmod(np.flatnonzero(sparse), sparse.shape[1]),
            lambda: np.nonzero(sparse))
    cube = rng.integers(180, 260, (24, 256, 330)).astype(np.uint16)
    times = np.arange(24) / 3.0
    velocity = float(instrument.drift_velocity(0.0))
    compare("co-moving stack of 24 uint16 frames: exact int32 sums vs a float32 copy summed",
            lambda: comoving_stack(cube, times, velocity, times.mean(), subtract_mean=True)[0],
            lambda: comoving_stack(cube.astype(np.float32), times, velocity, times.mean(),
                                   subtract_mean=True)[0], reps=max(3, repeat // 10))
    out.extend(_psf_fit_rows(repeat))
    return out


def _psf_fit_rows(repeat: int) -> list[tuple[str, float, float, float]]:
    """The PSF fit from a line-fit-like seed: Gauss-Newton (as run) vs MINPACK from that seed."""
    rng = np.random.default_rng(1)
    times = np.arange(24) / 3.0
    t_ref = float(times.mean())
    v = float(instrument.drift_velocity(0.0))
    cube = np.full((24, 20, 5), 200.0)
    for i, t in enumerate(times):
        render_spot(cube[i], 9.6 + v * (t - t_ref), 2.3, 300.0, 0.3, smear_x=v / 3)
    cube += rng.normal(0, 4.0, cube.shape)
    nan = np.full(24, np.nan)
    seed = LineFit(9.65, v * 1.01, 2.27, 0.0, t_ref, np.ones(24, bool), nan, nan, 0.0)
    config = PsfFitConfig(exposure=1 / 3, fit_background=False, psf_mode="fixed")
    model = track_model.TrackModel(cube, np.ones((20, 5), bool), 0, 0, times - t_ref, config, 4.0)
    model.select(np.ones(24, bool))
    p0 = np.array([seed.x0, seed.vx, seed.y0, seed.vy])

    def gauss_newton():
        model._cache = None
        return track_solver.gauss_newton(model, p0, config)[0]

    def minpack():
        model._cache = None
        return least_squares(model.residuals, p0, jac=model.jacobian, method="lm",
                             x_scale=track_solver.PARAM_SCALE[:4]).x

    gn, lm = gauss_newton(), minpack()
    whole = fit_track_psf(cube, times, seed, noise_sigma=4.0, config=config)
    std = np.sqrt(np.diag(whole.covariance))
    return [("PSF fit, 4 trajectory parameters: Gauss-Newton vs least_squares(lm) "
             "(difference in standard errors)", median_us(gauss_newton, repeat),
             median_us(minpack, repeat), float(np.max(np.abs(gn - lm) / std)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=101, help="timed calls per figure")
    args = parser.parse_args(argv)
    pinned = pin_one_core()
    print(f"bench_kernels: median microseconds ({args.repeat} calls, {pinned}, 1 thread)")
    print(f"{'':96}{'giirs':>9}{'library':>10}{'ratio':>8}{'max diff':>10}")
    for name, ours, theirs, diff in rows(args.repeat):
        print(f"{name:96}{ours:9.1f}{theirs:10.1f}{theirs / ours:7.1f}x{diff:10.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

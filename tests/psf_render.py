"""Star tracks rendered by brute force for the PSF-estimation tests (imported by them).

Any 2-D PSF density f(u, v) (not only a Gaussian) is integrated over each pixel by the
midpoint rule on ``n_sub`` x ``n_sub`` points and over the exposure on ``n_t`` instants, with
pixel i covering [i - 0.5, i + 0.5) (DESIGN.md section 1). Nothing here calls ``giirs.psf``:
the fits see data from a code path other than their own model. The profiles: a Gaussian of any
width or ellipticity, a core + halo Moffat and a centrally obstructed Airy pattern, each
normalised numerically on the render grid's extent (energy outside the stamp is lost, as on a
detector).
"""

import numpy as np
from scipy.special import j1

from giirs import instrument
from giirs.sequence import Sequence

TIMES = np.arange(24) / 3.0
T_REF = float(TIMES.mean())
V = float(instrument.drift_velocity(0.0))
EXPOSURE = 1.0 / 3.0
SHAPE = (30, 11)


def gaussian(sigma_x, sigma_y=None):
    sigma_y = sigma_x if sigma_y is None else sigma_y

    def f(u, v):
        return np.exp(-0.5 * ((u / sigma_x) ** 2 + (v / sigma_y) ** 2)) / (
            2 * np.pi * sigma_x * sigma_y)
    return f


def moffat(fwhm=0.7, beta=2.5):
    """Moffat profile (a Gaussian-like core with power-law wings ~ r^-2 beta)."""
    alpha = fwhm / (2.0 * np.sqrt(2.0 ** (1.0 / beta) - 1.0))

    def f(u, v):
        return (beta - 1) / (np.pi * alpha**2) * (1 + (u * u + v * v) / alpha**2) ** -beta
    return f


def airy(first_zero=0.9, obstruction=0.3):
    """Centrally obstructed Airy pattern whose unobstructed first dark ring is at
    ``first_zero`` pixels."""
    k = 3.8317 / first_zero
    e = obstruction

    def f(u, v):
        x = np.maximum(k * np.hypot(u, v), 1e-9)
        amp = 2 * j1(x) / x - e * e * 2 * j1(e * x) / (e * x)
        return amp**2
    return f


def render_track(x_ref, y0, energy, density, *, n_sub=16, n_t=12, shape=SHAPE,
                 exposure=EXPOSURE, vx=V):
    """Frames (24, *shape) of a star on x(t) = x_ref + vx (t - T_REF), y = y0.

    The density is evaluated on the midpoints of an n_sub x n_sub sub-grid of every pixel,
    at n_t instants of the exposure, and normalised so that the whole grid holds ``energy``
    for a spot at the grid centre.
    """
    sub = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    ux = (np.arange(shape[0])[:, None] + sub[None, :]).ravel()
    uy = (np.arange(shape[1])[:, None] + sub[None, :]).ravel()
    centre = ((shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0)
    norm = density(ux[:, None] - centre[0], uy[None, :] - centre[1]).sum() / n_sub**2
    instants = ((np.arange(n_t) + 0.5) / n_t - 0.5) * exposure
    cube = np.zeros((len(TIMES),) + tuple(shape))
    dv = uy[None, :] - y0
    for i, t in enumerate(TIMES):
        acc = np.zeros((ux.size, uy.size))
        for s in instants:
            acc += density(ux[:, None] - (x_ref + vx * (t + s - T_REF)), dv)
        fine = acc / (n_t * n_sub**2)
        cube[i] = fine.reshape(shape[0], n_sub, shape[1], n_sub).sum(axis=(1, 3))
    return cube * (energy / norm)


#: Where pasted_sequences puts the rendered stamp on the full detector (rows x, columns y).
PASTE_AT = (106, 160)


def pasted_sequences(n, density, energy, *, sigma_n, seed, prefix):
    """``n`` full-size sequences (24, 256, 330) of one star: a background of 200 counts with
    3 counts of fixed noise, the star's track rendered by :func:`render_track` (x at T_REF
    drawn in 14-15 px of the stamp, the y phases spread over one pixel) pasted at
    :data:`PASTE_AT`, white noise ``sigma_n``, rounded to uint16.

    Returns
    -------
    sequences : list of giirs.sequence.Sequence
        SEQIDs ``{prefix}_00``, ``{prefix}_01``, ...
    truth : list of (float, float)
        Each star's detector (x at T_REF, y).
    """
    rng = np.random.default_rng(seed)
    bg = 200.0 + 3.0 * rng.standard_normal((256, 330))
    r0, c0 = PASTE_AT
    out, truth = [], []
    for k in range(n):
        y_phase = (k + rng.uniform()) / n - 0.5
        x_local, y_local = 14.0 + rng.uniform(), 5.0 + y_phase
        stamp = render_track(x_local, y_local, energy, density, n_sub=10, n_t=6)
        frames = np.broadcast_to(bg, (24, 256, 330)).copy()
        frames[:, r0:r0 + SHAPE[0], c0:c0 + SHAPE[1]] += stamp
        frames += sigma_n * rng.standard_normal(frames.shape)
        out.append(Sequence(np.round(frames).astype(np.uint16), TIMES.copy(), 90.0, 0.0,
                            "2017-04-12T04:00:00", seq_id=f"{prefix}_{k:02d}"))
        truth.append((r0 + x_local, c0 + y_local))
    return out, truth


def target_y_errors(sequences, truth, configs):
    """Each named pipeline configuration run on every sequence: the rms error of the first
    star's y against the truth of :func:`pasted_sequences`, and the stars themselves.

    Parameters
    ----------
    sequences, truth
        As :func:`pasted_sequences` returns them.
    configs : dict of str to giirs.pipeline.PipelineConfig

    Returns
    -------
    rms : dict of str to float
        Pixels.
    stars : dict of str to list of giirs.result.StarResult
        In the order of ``sequences``.
    """
    from giirs.pipeline import process

    stars = {name: [process(seq, config).stars[0] for seq in sequences]
             for name, config in configs.items()}
    rms = {name: float(np.sqrt(np.mean([(s.fit.y0 - y) ** 2
                                        for s, (_, y) in zip(found, truth, strict=True)])))
           for name, found in stars.items()}
    return rms, stars

"""Stray light far beyond the paper's midnight ("glare"): a test of the pipeline's honesty.

The calibrated midnight light of :mod:`giirs.simulate.straylight` is what Table 8 saw. This
setting is much stronger, as an instrument may see with the Sun closer to the line of sight
or a worse lens hood: the glow reaches ``G`` times the 12-bit range at the Sun-facing (low-y)
edge of the frame and saturates a large part of it, and several saturated ghost images of the
Sun (:class:`giirs.simulate.straylight.Ghost`) move and grow during the sequence. ``G`` is the
strength knob (:data:`GLARE_STRENGTHS`). Nothing in it is a point source drifting at the
sidereal rate, so every star track reported on a star-free glare sequence is false.
"""

from __future__ import annotations

import math

import numpy as np

from giirs import instrument
from giirs.simulate.straylight import Ghost, StrayLightConfig

__all__ = ["GLARE_STRENGTHS", "glare_config", "glare_saturated_fraction"]

#: The strengths G of the setting: glow at the Sun-facing edge, in units of the 12-bit range.
GLARE_STRENGTHS: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0)
#: e-folding distance of the glare's glow, pixels: wider than midnight's so that at G = 2 it
#: saturates about a third of the frame.
GLARE_SCALE_PX = 140.0
#: Distance of the glow's source beyond the low-y edge, pixels.
GLARE_SOURCE_DEPTH_PX = 40.0
#: Fractional growth of the glow per second (38 % over a sequence, as at midnight) and the
#: source's slide along x, pixels per second.
GLARE_GROWTH_PER_S, GLARE_DRIFT_PX_S = 0.05, 3.0
#: Ghosts per sequence: this many plus one per unit of G (2 .. 4).
GLARE_MIN_GHOSTS = 2
#: Ghost core level, in units of the 12-bit range (all saturate), radius and edge width
#: (pixels), speed (pixels per second) and growth of the radius (per second): ranges drawn
#: uniformly.
GHOST_LEVEL = (1.2, 3.0)
GHOST_RADIUS_PX = (1.5, 6.0)
GHOST_EDGE_PX = (1.0, 3.0)
GHOST_SPEED_PX_S = (0.3, 2.0)
GHOST_GROWTH_PER_S = (0.02, 0.08)


def glare_config(strength: float, rng: np.random.Generator) -> StrayLightConfig:
    """The stray light of one glare sequence at strength ``G`` (source and ghosts drawn).

    Parameters
    ----------
    strength : float
        G > 0: the glow at the Sun-facing edge above the source is G x 4095 counts at t = 0.
    rng : numpy.random.Generator
        Draws the source's x and the ghosts.

    Returns
    -------
    StrayLightConfig
        With ``strength = 1`` and the glow amplitude of G.
    """
    if not (math.isfinite(strength) and strength > 0):
        raise ValueError(f"glare strength must be finite and > 0, got {strength}")
    full = float(instrument.SATURATION_COUNTS)
    amplitude = strength * full * math.exp(GLARE_SOURCE_DEPTH_PX / GLARE_SCALE_PX)
    x_s = float(rng.uniform(40.0, instrument.N_X - 40.0))
    ghosts = []
    for _ in range(GLARE_MIN_GHOSTS + int(strength)):
        angle = rng.uniform(0.0, 2.0 * math.pi)
        speed = rng.uniform(*GHOST_SPEED_PX_S)
        ghosts.append(Ghost(
            x=float(rng.uniform(10.0, instrument.N_X - 10.0)),
            y=float(rng.uniform(10.0, instrument.N_Y - 10.0)),
            amplitude=float(rng.uniform(*GHOST_LEVEL) * full),
            radius_px=float(rng.uniform(*GHOST_RADIUS_PX)),
            edge_px=float(rng.uniform(*GHOST_EDGE_PX)),
            vx=float(speed * math.cos(angle)), vy=float(speed * math.sin(angle)),
            growth_per_s=float(rng.uniform(*GHOST_GROWTH_PER_S))))
    return StrayLightConfig(strength=1.0, amplitude=amplitude, scale_px=GLARE_SCALE_PX,
                            source_xy=(x_s, -GLARE_SOURCE_DEPTH_PX),
                            drift_px_s=GLARE_DRIFT_PX_S, growth_per_s=GLARE_GROWTH_PER_S,
                            ghosts=tuple(ghosts))


def glare_saturated_fraction(frames: np.ndarray, saturation: float = instrument.SATURATION_COUNTS
                             ) -> float:
    """Fraction of the pixel samples at or above ``saturation`` (for docs and tests)."""
    return float(np.count_nonzero(np.asarray(frames) >= saturation) / np.asarray(frames).size)

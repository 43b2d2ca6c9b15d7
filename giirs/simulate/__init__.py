"""The GIIRS star-sensing sequence simulator (Section IV-A of the paper).

Modules
-------
scene
    Stars (sky or pixel positions) drifting across the detector, rendered with the exact
    pixel-integrated Gaussian PSF and exposure smear: :func:`simulate_scene`.
background
    The fixed noise (offset, gradient, fixed pattern, hot pixels), lens-hood shading
    (:func:`vignetting`), white noise, impulse hits and the 12-bit ADC.
straylight
    Midnight stray light and its strength versus local time (:func:`straylight_strength`).
subsets
    The paper's single-star subset (:func:`single_star_cases`, :func:`simulate_single_star`)
    and multi-star scenes (:func:`multi_star_scene`).
psf_families
    The true PSFs beyond the 0.3 px Gaussian (elliptical, core + halo, Moffat, Airy with a
    central obstruction): :func:`parse_psf_spec`.
psf_render
    Their pixel-integrated, exposure-smeared stamps, exact or by quadrature.
presets
    Named scenes for ``giirs simulate`` and the sample data (:func:`make_preset`).

The truth of every simulated sequence is a :class:`giirs.truth.Truth`, written beside the
sequence file as ``<name>.truth.json``.
"""

from giirs.simulate.background import (
    BackgroundConfig,
    VignettingConfig,
    fixed_background,
    vignetting,
    vignetting_map,
)
from giirs.simulate.presets import (
    PRESETS,
    PresetOptions,
    day_sequences,
    make_preset,
    write_outputs,
    write_sample_data,
)
from giirs.simulate.psf_families import (
    AiryPsf,
    EllipticalPsf,
    GaussianPsf,
    HaloPsf,
    MoffatPsf,
    parse_psf_spec,
    psf_from_dict,
)
from giirs.simulate.scene import PixelStar, SceneConfig, SkyStar, simulate_scene, star_tracks
from giirs.simulate.straylight import StrayLightConfig, local_solar_time, straylight_strength
from giirs.simulate.subsets import (
    SingleStarCase,
    multi_star_scene,
    simulate_single_star,
    single_star_cases,
)

__all__ = [
    "GaussianPsf",
    "EllipticalPsf",
    "HaloPsf",
    "MoffatPsf",
    "AiryPsf",
    "parse_psf_spec",
    "psf_from_dict",
    "BackgroundConfig",
    "VignettingConfig",
    "StrayLightConfig",
    "SceneConfig",
    "SkyStar",
    "PixelStar",
    "SingleStarCase",
    "PRESETS",
    "PresetOptions",
    "simulate_scene",
    "star_tracks",
    "simulate_single_star",
    "single_star_cases",
    "multi_star_scene",
    "make_preset",
    "day_sequences",
    "write_outputs",
    "write_sample_data",
    "fixed_background",
    "vignetting",
    "vignetting_map",
    "straylight_strength",
    "local_solar_time",
]

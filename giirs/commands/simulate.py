"""``giirs simulate``: write simulated sequences with their truth sidecars.

    giirs simulate PRESET [options]          one preset (see giirs.simulate.presets)
    giirs simulate --day [--step-minutes M]  a day of sequences at local times across 24 h
    giirs simulate --sample-data DIR         (re)create the sample data set deterministically
    giirs simulate --star-sensor RA DEC ROLL a star sensor's image (chapter Section 2.3)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from giirs.commands.options import (
    add_command,
    add_out_option,
    argument_type,
    count,
    finite,
    non_negative,
    positive_int,
)

#: Kept here (not imported) so that ``giirs --help`` does not import numpy.
PRESET_NAMES: tuple[str, ...] = ("single", "faint", "two-star", "midnight", "corner", "empty",
                                  "glare", "glare-empty")

_EPILOG = """\
presets:
  single     one bright star (mag 5.0) near the centre, sigma_n 2
  faint      one faint star (mag 6.5) at sigma_n 10
  two-star   two stars (mag 5.0 and 5.8) 2.6 px apart in y
  midnight   local midnight: strong, time-varying, saturating stray light (failure case)
  corner     a mag 4.5 star whose track runs into a lens-hood-shaded corner
  empty      no star; 3 hot pixels and 2 single-frame impulse hits
  glare      stray light far beyond the paper's midnight: glow of --strength G (default 2)
             times the 12-bit range at the Sun-facing edge, saturated moving, growing ghosts;
             a mag 6 star (glare-empty: no star)

--day --paper-schedule: the paper's stars (Hipparcos, V < 7) with TARGHIP under the stray light
calibrated to Table 8 (giirs.simulate.schedule.paper_day; docs/simulator.md).

Each sequence is written as <OUT>/<seqid>.fits (Rice tile-compressed uint16) or .npz, with
its ground truth in <OUT>/<seqid>.truth.json (never inside the sequence file).
"""


_step = argument_type(float, "a number", lambda v: 0 < v <= 1440, "in (0, 1440] minutes")


def _iso_date(text: str) -> str:
    import datetime as dt

    dt.date.fromisoformat(text)  # ValueError for anything but YYYY-MM-DD
    return text


_date = argument_type(_iso_date, "a YYYY-MM-DD date")

#: Options that override one field of the preset (giirs.simulate.PresetOptions, same name):
#: flag, argument type, metavar, help.
_OVERRIDES: tuple[tuple[str, Callable[[str], Any], str, str], ...] = (
    ("--magnitude", finite, "M", "magnitude of the target star"),
    ("--sigma-n", non_negative, "S", "standard deviation of the white noise, counts"),
    ("--exposure", non_negative, "TAU",
     "exposure time, seconds, 0 = instantaneous; every preset uses 1/f = 0.333 s"),
    ("--strength", non_negative, "S", "stray-light strength, midnight 1 and the others 0; "
     "with --day a factor on the strength from the local time"),
    ("--hot-pixels", count, "N", "number of hot pixels in the fixed pattern"),
    ("--cosmic-rays", count, "N", "single-frame impulse hits per sequence"),
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` sub-command to the ``giirs`` parser."""
    p = add_command(
        sub, "simulate", run,
        help="write simulated sequences (FITS/NPZ) with truth sidecars",
        description="Simulate GIIRS star-sensing sequences (24 frames of 256 x 330 px at 3 Hz,\n"
        "Section IV-A of the paper): drifting stars with the pixel-integrated Gaussian PSF,\n"
        "fixed noise, lens-hood shading, white noise, optional hot pixels, impulse hits and\n"
        "midnight stray light, 12-bit quantisation.\n"
        "Give exactly one of PRESET, --day, --sample-data DIR or --star-sensor RA DEC ROLL.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("preset", nargs="?", choices=PRESET_NAMES, metavar="PRESET",
                   help="scene to simulate: " + ", ".join(PRESET_NAMES))
    p.add_argument("--day", action="store_true",
                   help="simulate a day: one sequence every --step-minutes of local solar time "
                   "over 24 h, stray-light strength from the local time")
    p.add_argument("--paper-schedule", action="store_true",
                   help="with --day: the paper's stars under the stray light calibrated to "
                   "Table 8 (giirs.simulate.schedule.paper_day)")
    p.add_argument("--sample-data", type=Path, metavar="DIR",
                   help="(re)create the sample data set in DIR deterministically and exit "
                   "(no other option applies)")
    for flag, kind, metavar, text in _OVERRIDES:
        p.add_argument(flag, type=kind, metavar=metavar, help=f"{text} (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="random seed of the per-frame noise (default 0)")
    add_out_option(p, "out/simulate", "the sequences and their truth sidecars")
    p.add_argument("--format", choices=("fits", "npz"), default="fits",
                   help="sequence file format (default fits)")
    p.add_argument("--count", type=positive_int, default=1, metavar="N",
                   help="number of sequences of the preset, with different noise (default 1)")
    p.add_argument("--no-quantize", action="store_true",
                   help="write float32 frames without rounding (no 0.29-count quantisation "
                   "noise)")
    p.add_argument("--date", type=_date, metavar="YYYY-MM-DD",
                   help="UTC date of the sequences (default 2017-04-12)")
    p.add_argument("--step-minutes", type=_step, default=30.0, metavar="M",
                   help="--day: minutes of local time between sequences (default 30 = 48 "
                   "sequences)")
    _add_star_sensor_options(p)
    p.set_defaults(_parser=p)


def _check(args: argparse.Namespace) -> None:
    """Mutually exclusive modes; argparse-style errors (exit code 2)."""
    parser: argparse.ArgumentParser = args._parser
    modes = [bool(args.preset), bool(args.day), args.sample_data is not None,
             args.star_sensor is not None]
    if sum(modes) != 1:
        parser.error("give exactly one of PRESET, --day, --sample-data or --star-sensor")
    if args.star_sensor is not None:
        _check_star_sensor(args, parser)
    if args.step_minutes != 30.0 and not args.day:
        parser.error("--step-minutes applies to --day only")
    if args.day and args.count != 1:
        parser.error("--count does not apply to --day")
    if args.paper_schedule and not args.day:
        parser.error("--paper-schedule applies to --day only")


def run(args: argparse.Namespace) -> int:
    """Run ``giirs simulate``; returns the exit code."""
    _check(args)
    if args.star_sensor is not None:
        return _run_star_sensor(args)
    from giirs.outputs import prepare_output_folder
    from giirs.simulate import presets

    if args.sample_data is not None:
        prepare_output_folder(args.sample_data)
        paths = presets.write_sample_data(args.sample_data, echo=print)
        print(f"sample data: {len(paths)} sequences in {args.sample_data}", file=sys.stderr)
        return 0
    overrides = {dest: getattr(args, dest)
                 for dest in (flag[2:].replace("-", "_") for flag, *_ in _OVERRIDES)}
    options = presets.PresetOptions(
        **overrides, seed=args.seed, count=args.count, quantize=not args.no_quantize,
        date=args.date, step_minutes=args.step_minutes,
    )
    prepare_output_folder(args.out)
    name = "day" if args.day else args.preset
    if args.paper_schedule:
        from giirs.simulate.schedule import paper_day

        results = paper_day(args.date or presets.DEFAULT_DATE, step_minutes=args.step_minutes,
                            seed=args.seed, sigma_n=4.0 if args.sigma_n is None else args.sigma_n,
                            strength_scale=1.0 if args.strength is None else args.strength)
    else:
        results = presets.make_preset(name, options)
    paths = presets.write_outputs(results, args.out, args.format, echo=print)
    print(f"{len(paths)} sequence(s) in {args.out}", file=sys.stderr)
    return 0


# -- star-sensor images (chapter Section 2.3, giirs.starsensor) -----------------------------------

#: Names of ``giirs.starsensor.projection.SENSOR_PRESETS`` (kept here: ``--help`` imports no numpy).
STAR_SENSOR_NAMES: tuple[str, ...] = ("table2.3", "section2.5.3")
#: Options of the GIIRS presets that a star-sensor image does not take, with their defaults.
_GIIRS_ONLY = {"magnitude": None, "count": 1, "exposure": None, "strength": None,
               "hot_pixels": None, "cosmic_rays": None, "format": "fits", "step_minutes": 30.0}


def _add_star_sensor_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "star-sensor image", "a staring star sensor's image at an attitude (chapter Section 2.3): "
        "Hipparcos stars of the field, projection with the sensor's distortion, pixel-integrated "
        "Gaussian PSF, background, white noise (--sigma-n), 8-bit saturation; FITS with a TAN "
        "WCS and a truth sidecar. --seed, --out, --date and --no-quantize apply.")
    g.add_argument("--star-sensor", nargs=3, type=finite, metavar=("RA", "DEC", "ROLL"),
                   help="attitude alpha_0, delta_0, phi_0 in degrees (Fig. 2.11: 249.2104 "
                   "-12.0386 13.3845)")
    g.add_argument("--sensor", choices=STAR_SENSOR_NAMES, default="table2.3",
                   help="sensor preset (default table2.3: 1024 x 1024, 12 x 12 deg, "
                   "f = 58.4536 mm)")
    g.add_argument("--magnitude-limit", type=finite, metavar="MV",
                   help="faintest V imaged (default: the sensor's, 6.0)")


def _check_star_sensor(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    given = [k for k, default in _GIIRS_ONLY.items() if getattr(args, k) != default]
    if given:
        parser.error("--star-sensor does not take " + ", ".join(
            "--" + k.replace("_", "-") for k in given))
    if not -90.0 <= args.star_sensor[1] <= 90.0:
        parser.error(f"--star-sensor DEC must be in [-90, 90], got {args.star_sensor[1]:g}")


def _run_star_sensor(args: argparse.Namespace) -> int:
    from giirs.outputs import prepare_output_folder
    from giirs.starsensor.image import ImageConfig
    from giirs.starsensor.projection import SENSOR_PRESETS, Attitude
    from giirs.starsensor.scene import simulate_star_image, write_star_image

    out = prepare_output_folder(args.out)
    config = ImageConfig(noise_sigma=args.sigma_n or 0.0, quantize=not args.no_quantize)
    image = simulate_star_image(
        Attitude(*args.star_sensor), SENSOR_PRESETS[args.sensor], config,
        magnitude_limit=args.magnitude_limit, seed=args.seed,
        date_obs=f"{args.date}T00:00:00" if args.date else None)
    path, truth = write_star_image(image, out)
    print(f"wrote {path} and {truth.name}: {len(image.truth.stars)} stars")
    return 0

"""``giirs calibrate INPUTS... --out psf.json``: a PSF calibration from many sequences.

Reads the sequences (files, folders, patterns, list files: ``giirs.batch.find_sequences``),
fits each one's stars with both PSF widths free, pools the widths by their information and
chooses the PSF model (``giirs.psf_calibration``; no ground truth needed), and writes the
calibration file that ``giirs process --psf FILE`` applies. Files that break the input
contract are skipped with one line each. Exit code 0 when written, 1 when too few stars could
be fitted, 2 for a usage error.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from giirs.commands.options import (
    add_command,
    add_inputs,
    add_progress_option,
    find_inputs,
    positive_int,
)
from giirs.parallel import PARALLEL_MIN_ITEMS


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "calibrate", run,
        help="calibrate the PSF from many sequences (no truth needed): a JSON file for "
             "giirs process --psf",
        description="Fit every star of the sequences with the PSF's x and y widths free and "
        "pool the widths over all of them by their information: the y width, which one "
        "sequence ties to the y position, is pinned by the stars at every y phase and taken "
        "to the joint likelihood's maximum by refitting them with the widths held; one width "
        "when x and y agree within two standard errors, a core + halo when it fits the median "
        "sequence better, a tilted ellipse (x-y correlation) when the held fits ask for it, "
        "and a circular radial profile of any shape (a sum of 12 Gaussians, an Airy ring "
        "included) when the Bayesian criterion prefers it. Writes a "
        "versioned, human-readable JSON file naming the model, its parameters and what it was "
        "built from (docs/psf.md). Exit code 0 when written, 1 if fewer than 3 stars could be "
        "fitted, 2 for a usage error.",
    )
    add_inputs(p)
    p.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="the calibration file to write, e.g. psf.json")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="local processes for the fits of every sequence (default: one per core "
                        f"from {PARALLEL_MIN_ITEMS} files on, else 1); the result does not "
                        "depend on it")
    add_progress_option(p)


def run(args: argparse.Namespace) -> int:
    from giirs.psf_calibration import calibrate_files

    if not args.inputs and not args.files_from:
        print("giirs calibrate: no input given (SEQ ... or --files-from LIST)", file=sys.stderr)
        return 2
    if args.out.is_dir():
        print(f"giirs calibrate: --out {args.out} is a folder; give the file to write",
              file=sys.stderr)
        return 2
    paths = find_inputs(args, "calibrate")
    if paths is None:
        return 2
    workers = args.workers
    if workers is None:
        workers = (os.cpu_count() or 1) if len(paths) >= PARALLEL_MIN_ITEMS else 1
    skipped: list[str] = []

    def skip(message: str) -> None:
        skipped.append(message)
        print(f"skipped: {message}", file=sys.stderr)

    try:
        # the progress bar follows the first pass (two fits a sequence), most of the time
        calibration = calibrate_files(paths, workers=workers, on_skip=skip,
                                      progress=sys.stderr.isatty() and not args.no_progress)
    except ValueError as exc:
        print(f"giirs calibrate: {exc}", file=sys.stderr)
        return 1
    calibration.save(args.out)
    print(f"{args.out}: {calibration.describe()} from {calibration.n_sequences} stars of "
          f"{len(paths) - len(skipped)} sequences")
    return 0

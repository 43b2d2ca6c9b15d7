"""``giirs process SEQ|DIR|PATTERN ... [--out DIR]``: the batch command.

Runs the pipeline over files, folders, patterns and list files, on this machine (one
process per core) or on a Dask cluster (``--scheduler``); resumes into an existing output
folder; writes ``<name>.result.json`` per sequence, recordings by policy, and the union table
``results.parquet`` / ``results.csv``; prints a summary (``docs/batch.md``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from giirs.commands.options import (
    add_command,
    add_inputs,
    add_out_option,
    add_progress_option,
    find_inputs,
    positive_int,
)
from giirs.recorder import POLICIES, POLICY_HELP

#: Runs of at most this many sequences print one line per sequence before the summary.
SHOW_ROWS_UP_TO = 50


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``process`` and ``demo``: method, recording, workers, progress."""
    p.add_argument("--method", choices=("ours", "paper"), default="ours",
                   help="ours: co-moving matched-filter detection + trajectory PSF fit (default); "
                        "paper: the paper's line search on the fused image + COM + LSF")
    p.add_argument("--record", choices=POLICIES, default="failures",
                   help="Rerun recordings <out>/<name>.rrd: "
                        + "; ".join(f"{k} ({v})" for k, v in POLICY_HELP.items())
                        + ". Default: failures")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="local processes to use (default: one per core; 1 runs in this process)")
    add_progress_option(p)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "process", run,
        help="run the star-sensing pipeline on sequence files (one machine or a Dask cluster)",
        description="Detect, fit (and, with TARGHIP, recognise) the stars of each sequence; "
        "write <out>/<name>.result.json per sequence (name: the SEQID made safe, distinct for "
        "every input), recordings by policy, and the table of every completed sequence in the "
        "folder, <out>/results.parquet and results.csv (one row per sequence and star). "
        "Running the same command again skips the sequences already complete and does the "
        "rest. A file that breaks the input contract is listed as invalid with the reason and "
        "the run goes on. Exit code 0 when every file was processed, 1 if any file was invalid "
        "or any sequence ended in error, 2 for a usage error (no input, an output folder that "
        "is a file or not writable, a Dask scheduler that does not answer).",
    )
    add_inputs(p)
    add_out_option(p, "out", "<name>.result.json, results.parquet, results.csv and recordings")
    add_pipeline_options(p)
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (its workers "
                        "must see the inputs and --out at the same paths); default: this "
                        "machine")
    p.add_argument("--chunk", type=positive_int, default=None, metavar="N",
                   help="sequences per task (default: up to 16, shrinking to 1 as the run "
                        "ends)")
    p.add_argument("--force", action="store_true",
                   help="process every input again, even those whose result is complete")
    p.add_argument("--psf", type=Path, default=None, metavar="FILE",
                   help="a PSF calibration written by giirs calibrate: the trajectory fit "
                        "holds its widths (default: the width is estimated per sequence)")


def config_for(method: str):
    from giirs.pipeline import PipelineConfig

    return PipelineConfig.paper() if method == "paper" else PipelineConfig()


def run(args: argparse.Namespace) -> int:
    from giirs.batch import run_batch

    if not args.inputs and not args.files_from:
        print("giirs process: no input given (SEQ ... or --files-from LIST)", file=sys.stderr)
        return 2
    if args.scheduler is not None and args.workers is not None:
        print("giirs process: --workers is for this machine; with --scheduler the cluster's "
              "workers run the tasks (give one or the other)", file=sys.stderr)
        return 2
    paths = find_inputs(args, "process")
    if paths is None:
        return 2
    if not paths:
        print("giirs process: no sequence files found", file=sys.stderr)
        return 2
    from giirs.batch.engines import EngineError

    config = config_for(args.method)
    if args.psf is not None:
        from giirs.psf_calibration import PsfCalibration, PsfCalibrationError

        try:
            config = PsfCalibration.load(args.psf).apply(config)
        except PsfCalibrationError as exc:
            print(f"giirs process: {exc}", file=sys.stderr)
            return 2
    try:
        report = run_batch(paths, args.out, config, record=args.record,
                           workers=args.workers, scheduler=args.scheduler, chunk=args.chunk,
                           force=args.force, progress=not args.no_progress)
    except EngineError as exc:
        print(f"giirs process: {exc}", file=sys.stderr)
        return 2
    print_report(report)
    return 1 if report.failures else 0


def print_report(report, shown=None) -> None:
    """The end of a run: its sequences (short runs; ``shown``: one row per sequence, default
    this run's rows of the table), failures, counts, success ratio and speed."""
    from giirs.batch import sequence_view

    table = report.table
    if shown is None:
        shown = sequence_view(table[table["run"] == report.run])
    if 0 < report.n_processed <= SHOW_ROWS_UP_TO:
        print_summary(shown)
    for message in report.warnings:
        print(f"giirs process: warning: {message}", file=sys.stderr)
    for file, status, reason in report.failures:
        # a reader's reason names the file already; the pipeline's does not
        where = "" if reason.startswith(file) else f"{file}: "
        print(f"giirs process: {status}: {where}{reason}", file=sys.stderr)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(report.statuses.items())) or "none"
    print(f"status: {counts}")
    skipped = f", {report.n_skipped} skipped (complete already)" if report.n_skipped else ""
    ratio = (f"; ok {report.statuses['ok']} of {report.n_processed} "
             f"({100 * report.success_ratio:.1f} %)") if report.n_processed else ""
    print(f"{report.n_processed} sequences in {report.wall_seconds:.2f} s: "
          f"{report.sequences_per_second:.2f} sequences/s ({report.workers} "
          f"worker{'s' * (report.workers != 1)}, {report.engine}){ratio}{skipped}", flush=True)
    if report.out_dir is not None:
        n_seq = table["file"].nunique() if len(table) else 0
        print(f"results: {report.out_dir}/<name>.result.json; {report.out_dir}/results.parquet "
              f"and results.csv ({n_seq} sequences, {len(table)} rows)", file=sys.stderr)


def print_summary(table) -> None:
    """One line per sequence (``table``: one row per sequence, e.g. ``sequence_view``)."""
    import pandas as pd

    cols = ["sequence", "status", "n_stars", "x0", "y0", "residual_rms", "elapsed_ms", "reason"]
    cols += [c for c in table.columns if c not in cols and c == "error_px"]
    shown = table.assign(sequence=table["sequence"].fillna(table["file"]))[cols]
    with pd.option_context("display.width", 160, "display.max_colwidth", 60):
        print(shown.to_string(index=False, float_format=lambda v: f"{v:.3f}"))

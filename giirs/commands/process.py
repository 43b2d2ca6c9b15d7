"""``giirs process SEQ [SEQ ...] [--out DIR]``: run the pipeline, write result records."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from giirs.commands.options import add_command, add_out_option, add_progress_option, positive_int
from giirs.recorder import POLICIES, POLICY_HELP
from giirs.sequence import SEQUENCE_SUFFIXES


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``process`` and ``demo``: method, recording, workers, progress."""
    p.add_argument("--method", choices=("ours", "paper"), default="ours",
                   help="ours: co-moving matched-filter detection + trajectory PSF fit (default); "
                        "paper: the paper's line search on the fused image + COM + LSF")
    p.add_argument("--record", choices=POLICIES, default="failures",
                   help="Rerun recordings <out>/<seqid>.rrd: "
                        + "; ".join(f"{k} ({v})" for k, v in POLICY_HELP.items())
                        + ". Default: failures")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="processes to use (default: one per core)")
    add_progress_option(p)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "process", run,
        help="run the star-sensing pipeline on sequence files",
        description="Detect, fit (and, with TARGHIP, recognise) the stars of each sequence; "
        "write <out>/<seqid>.result.json per sequence and <out>/results.csv with one row each. "
        "A file that breaks the input contract writes nothing and is listed as invalid with "
        "the reason, and the run goes on. Exit code 0 when every file was processed, 1 if any "
        "file was invalid or any sequence ended in error, 2 for a usage error (no input, an "
        "output folder that is a file or not writable).",
    )
    p.add_argument("inputs", nargs="+", type=Path, metavar="SEQ",
                   help=f"sequence files ({', '.join(SEQUENCE_SUFFIXES)}) or folders of them")
    add_out_option(p, "out", "<seqid>.result.json, results.csv and recordings")
    add_pipeline_options(p)


def config_for(method: str):
    from giirs.pipeline import PipelineConfig

    return PipelineConfig.paper() if method == "paper" else PipelineConfig()


def run(args: argparse.Namespace) -> int:
    from giirs.batch import find_sequences, process_files

    try:
        paths = find_sequences(args.inputs)
    except FileNotFoundError as exc:
        print(f"giirs process: {exc}", file=sys.stderr)
        return 2
    if not paths:
        print("giirs process: no sequence files found", file=sys.stderr)
        return 2
    table = process_files(paths, args.out, config_for(args.method), record=args.record,
                          workers=args.workers, progress=not args.no_progress)
    print_summary(table)
    print(f"results: {args.out}/<seqid>.result.json, {args.out}/results.csv", file=sys.stderr)
    bad = table["status"].isin(["invalid", "error"])
    for _, row in table[bad].iterrows():
        # a reader's reason names the file already; the pipeline's does not
        where = "" if str(row["reason"]).startswith(row["file"]) else f"{row['file']}: "
        print(f"giirs process: {row['status']}: {where}{row['reason']}", file=sys.stderr)
    return 1 if bad.any() else 0


def print_summary(table) -> None:
    cols = ["sequence", "status", "n_stars", "x0", "y0", "residual_rms", "elapsed_ms", "reason"]
    shown = table.assign(sequence=table["sequence"].fillna(table["file"]))[cols]
    with __import__("pandas").option_context("display.width", 160, "display.max_colwidth", 60):
        print(shown.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    counts = table["status"].value_counts().to_dict()
    print("status: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), flush=True)

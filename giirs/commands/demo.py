"""``giirs demo``: the main job on sample_data/ — simulate it if missing, process it, compare
with the ground truth, write results and recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from giirs.commands.options import add_command, add_out_option
from giirs.commands.process import add_pipeline_options, config_for, print_report


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "demo", run,
        help="process sample_data/ (simulated first if missing) and compare with the truth",
        description="Run the pipeline on every sequence of the sample data folder, write "
        "<out>/<seqid>.result.json, <out>/results.csv and Rerun recordings <out>/<seqid>.rrd, "
        "and print each target's centroid error against its .truth.json sidecar.",
    )
    p.add_argument("--data", type=Path, default=Path("sample_data"),
                   help="folder of sequences (default: sample_data; simulated when empty)")
    add_out_option(p, "out", "results and recordings")
    add_pipeline_options(p)
    p.set_defaults(record="full")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from giirs.batch import find_sequences, run_batch, sequence_view
    from giirs.outputs import prepare_output_folder
    from giirs.result import SequenceResult
    from giirs.truth import TruthError, read_truth

    prepare_output_folder(args.out)
    paths = find_sequences([args.data]) if args.data.is_dir() else []
    if not paths:
        from giirs.simulate.presets import write_sample_data

        prepare_output_folder(args.data)
        print(f"no sequences in {args.data}: simulating the sample data set", file=sys.stderr)
        write_sample_data(args.data)
        paths = find_sequences([args.data])
    report = run_batch(paths, args.out, config_for(args.method), record=args.record,
                       workers=args.workers, progress=not args.no_progress, force=True)
    table = sequence_view(report.table[report.table["run"] == report.run])
    errors = []
    for _, row in table.iterrows():
        err = np.nan
        try:
            truth = read_truth(row["file"])
        except (TruthError, FileNotFoundError, OSError):
            truth = None
        if truth is not None and row["status"] == "ok" and truth.stars:
            result = SequenceResult.read(Path(args.out) / f"{row['name']}.result.json")
            star = result.target_star
            err = min(_mean_error(star, t) for t in truth.stars)
        errors.append(err)
    table["error_px"] = errors
    print_report(report, table)
    print("centroid error of the target against the truth (mean over frames, px):")
    for _, row in table.iterrows():
        err = "-" if np.isnan(row["error_px"]) else f"{row['error_px']:.4f} px"
        print(f"  {row['sequence'] or row['file']:24s} {row['status']:14s} error {err}")
    print(f"results and recordings in {args.out}/", file=sys.stderr)
    return 1 if report.failures else 0


def _mean_error(star, truth_star) -> float:
    import numpy as np

    tx, ty = np.asarray(truth_star.x), np.asarray(truth_star.y)
    d = [np.hypot(f.x - tx[f.i], f.y - ty[f.i]) for f in star.frames]
    return float(np.mean(d)) if d else float("nan")

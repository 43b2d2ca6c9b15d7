"""``giirs reproduce NAME``: recompute one of the paper's tables beside the paper's numbers."""

from __future__ import annotations

import argparse
import sys

from giirs.commands.options import add_command, add_out_option, add_progress_option


def register(sub: argparse._SubParsersAction) -> None:
    from giirs.reproduce import REGISTRY

    p = add_command(
        sub, "reproduce", run,
        help="reproduce a table of the paper (ours beside the paper's numbers)",
        description="Simulate, measure and print one of the paper's tables beside the paper's "
        "own figures. A small sample runs in seconds; --full runs the paper's whole grid.",
    )
    p.add_argument("name", choices=[*sorted(REGISTRY), "all"],
                   help="which table or figure; 'all' runs every one in turn and writes "
                        "<out>/results.md with all of them")
    p.add_argument("--full", action="store_true", help="the paper's full grid (slow)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_out_option(p, "out/reproduce", "the markdown, CSV and PNG outputs")
    add_progress_option(p)


def run(args: argparse.Namespace) -> int:
    from giirs.outputs import prepare_output_folder, write_text
    from giirs.reproduce import REGISTRY, load

    prepare_output_folder(args.out)
    names = sorted(REGISTRY) if args.name == "all" else [args.name]
    sections = []
    for name in names:
        result = load(name)(full=args.full, seed=args.seed, out_dir=args.out,
                            progress=not args.no_progress)
        paths = result.write(args.out)
        print(result.to_markdown(), flush=True)
        print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
        sections.append(result.to_markdown())
    if args.name == "all":
        from datetime import UTC, datetime

        from giirs import __version__

        stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        grid = "the full grids (--full)" if args.full else "the small default samples"
        head = (f"# Reproduced tables\n\n`giirs reproduce all{' --full' if args.full else ''}`"
                f", giirs {__version__}, seed {args.seed}, {grid}, {stamp}.\n\n")
        out = args.out / "results.md"
        write_text(out, head + "\n".join(sections))
        print(f"wrote {out}", file=sys.stderr)
    return 0

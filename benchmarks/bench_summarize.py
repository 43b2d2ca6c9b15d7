"""Time of ``viz.summarize`` over many summary recordings, on one core (issue 12: < 5 s for 500).

Run: ``.venv/bin/python benchmarks/bench_summarize.py [--n 500] [--reps 5] [--core 0]``

The recordings: a simulated day (``giirs.simulate.day_sequences``, one sequence every 30
minutes of local time: 48 sequences, the ones around midnight under stray light) is run through
the pipeline with the ``summary`` policy, each sequence recorded under ``n / 48`` distinct names
(its content repeats, each file has its own recording id; reading speed does not depend on
which sequence a file holds). The timed call is the one a notebook makes,
``viz.summarize(folder)``, in this process after a first untimed call (imports, caches); the
median of ``--reps`` calls is printed, with the first call and the file sizes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def make_recordings(folder: Path, n: int, step_minutes: float = 30.0) -> float:
    """``n`` summary recordings of a simulated day in ``folder``; returns the seconds taken."""
    import viz
    from giirs.pipeline import process
    from giirs.simulate import PresetOptions, day_sequences

    seqs = [seq for seq, _ in day_sequences(PresetOptions(step_minutes=step_minutes))]
    start = time.perf_counter()
    for k in range(n):
        seq = seqs[k % len(seqs)]
        process(seq, recorder=viz.make_recorder("summary", folder,
                                                name=f"{seq.seq_id}_{k // len(seqs):03d}"))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="number of recordings (500)")
    parser.add_argument("--reps", type=int, default=5, help="timed calls (5)")
    parser.add_argument("--core", type=int, default=0, help="CPU to pin to (0)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    with tempfile.TemporaryDirectory(prefix="giirs-bench-summarize-") as tmp:
        folder = Path(tmp)
        made = make_recordings(folder, args.n)
        files = sorted(folder.glob("*.rrd"))
        size = sum(p.stat().st_size for p in files)
        import viz

        start = time.perf_counter()
        table = viz.summarize(folder)
        first = time.perf_counter() - start
        times = []
        for _ in range(args.reps):
            start = time.perf_counter()
            table = viz.summarize(folder)
            times.append(time.perf_counter() - start)
    assert len(table) == args.n and (table.file == "ok").all()
    med = statistics.median(times)
    print(f"summarize over {args.n} summary recordings ({size / 1e6:.1f} MB, "
          f"{size / len(files) / 1e3:.1f} kB each; made in {made:.1f} s), one core:")
    print(f"  first call {first:.2f} s; median of {args.reps}: {med:.2f} s "
          f"({1e3 * med / args.n:.2f} ms per file; goal < 5 s: {'met' if med < 5 else 'NOT met'})")
    print(f"  {len(table.columns)} columns; statuses: "
          + ", ".join(f"{k} {v}" for k, v in table.status.value_counts().items()))


if __name__ == "__main__":
    main()

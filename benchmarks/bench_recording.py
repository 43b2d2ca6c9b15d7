"""Cost of recording: bytes on disk and time added to ``giirs.pipeline.process`` per policy.

Run: ``.venv/bin/python benchmarks/bench_recording.py [--n 6] [--reps 5] [--core N | --all-cores]
[--modes null,summary,full] [--quick]``

Everything is measured in one process, interleaved (each repetition runs every mode on every
sequence, in a new random order each time), pinned to one core by default, and reported as
medians per sequence:

- ``null``: ``process`` with the default NullRecorder (the unrecorded pipeline);
- ``memory``: ``process`` with giirs' MemoryRecorder: the pipeline computing and handing over
  all full-frame intermediates, without Rerun (what any recorder costs the pipeline);
- ``summary``, ``failures`` (ok sequences, so the summary only: a failing one is run again
  by ``giirs.batch.process_recorded``, timed apart), ``full``: viz recorders;

It also prints what ``failures`` costs on failing sequences (the first run and the full
second one), the cost per FITS file end to end (``giirs.batch.process_file``: read, process,
write the result, record) per policy, Rerun's encoder alone on every chunk of a full recording
(the floor of ``full``), the read-back error of every cube, frame-by-frame logging against one
``send_columns`` call, and the time of ``viz.summarize`` over 20 files with both engines.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def _sequences(n: int) -> list[Any]:
    """``n`` simulated single-star sequences (different noise), with distinct ids."""
    from giirs.simulate import PresetOptions, make_preset

    return [seq for seq, _ in make_preset("single", PresetOptions(count=n, seed=1))]


def _modes(out: Path | Callable[[], Path]) -> dict[str, Callable[[], Any]]:
    import viz
    from giirs.recorder import MemoryRecorder, NullRecorder

    if callable(out):  # a folder chosen per call (e.g. one per repetition)
        return {
            "null": NullRecorder,
            "memory": MemoryRecorder,
            "summary": lambda: viz.make_recorder("summary", out()),
            "failures": lambda: viz.make_recorder("failures", out()),
            "full": lambda: viz.make_recorder("full", out()),
        }
    return {
        "null": NullRecorder,
        "memory": MemoryRecorder,
        "summary": lambda: viz.make_recorder("summary", out),
        "failures": lambda: viz.make_recorder("failures", out),
        "full": lambda: viz.make_recorder("full", out),
    }


def bench_policies(seqs: list[Any], reps: int, out: Path, only: list[str] | None = None,
                   overwrite: bool = False) -> dict[str, float]:
    """Median seconds per sequence of ``process`` with each recorder (``only``: a subset).

    Each repetition writes into a new folder, as a run over new sequences does: replacing an
    existing ``<seqid>.rrd`` costs ~8 ms more on ext4, whose rename over an existing file
    writes the new file's ~9 MB out first (``auto_da_alloc``). ``overwrite`` measures that.
    """
    from giirs.pipeline import process

    folder = [out / "rep-warmup"]
    modes = _modes(out if overwrite else (lambda: folder[0]))
    if only:
        modes = {m: modes[m] for m in only}
    times: dict[str, list[float]] = {m: [] for m in modes}
    for make in modes.values():  # warm-up: imports, Rerun's one-time setup, caches
        process(seqs[0], recorder=make())
    order = random.Random(0)
    for rep in range(reps):
        folder[0] = out / f"rep-{rep}"
        for seq in seqs:
            # A new order for every sequence: the mode that runs right after another pays
            # for the caches that one left (up to ~0.5 ms here), so no mode keeps a place.
            names = list(modes)
            order.shuffle(names)
            for name in names:
                make = modes[name]
                rec = make()
                t0 = time.perf_counter()
                process(seq, recorder=rec)
                times[name].append(time.perf_counter() - t0)
    return {m: statistics.median(v) for m, v in times.items()}


def bench_failing(seqs: list[Any], reps: int, out: Path) -> None:
    """Failing sequences (target predicted far from the star): ``failures`` against ``full``.

    ``failures`` is what the batch runner does (``process_recorded``): a first run as cheap as
    ``summary``, then a second run with a ``full`` recorder.
    """
    import viz
    from giirs.batch import process_recorded
    from giirs.pipeline import process

    bad = [s.replace(seq_id=f"bad-{k}", target_xy=(10.0, 10.0)) for k, s in enumerate(seqs)]
    runs = {"failures (2 runs)": lambda seq: process_recorded(seq, None, "failures", out),
            "full (1 run)": lambda seq: process(seq, recorder=viz.make_recorder("full", out))}
    times: dict[str, list[float]] = {m: [] for m in runs}
    for _ in range(max(1, reps // 2)):
        for seq in bad:
            for name, run in runs.items():
                t0 = time.perf_counter()
                result = run(seq)
                times[name].append(time.perf_counter() - t0)
    print(f"\nfailing sequences (status {result.status!r}, recorded in full):")
    for name, ts in times.items():
        print(f"  {name:18s} {1e3 * statistics.median(ts):7.1f} ms per sequence")


def bench_size_and_exactness(seq: Any, out: Path) -> None:
    """Bytes on disk per policy and the read-back error of every cube."""
    import viz
    from giirs.pipeline import process
    from giirs.recorder import MemoryRecorder

    raw_bytes = seq.frames.nbytes
    print(f"\nraw cube {seq.frames.shape} {seq.frames.dtype}: {raw_bytes:,} B")
    for policy in ("full", "summary"):
        rec = viz.make_recorder(policy, out)
        process(seq, recorder=rec)
        size = rec.path.stat().st_size
        print(f"  {policy:8s} recording: {size:>11,} B = {size / raw_bytes:.3f} x raw")
    mem = MemoryRecorder()
    process(seq, recorder=mem)
    rec = viz.make_recorder("full", out)  # the summary run overwrote the file: redo full
    process(seq, recorder=rec)
    r = viz.open_recording(rec.path)
    raw = r.cube("frames/raw")
    print(f"  frames/raw read back bit-exact: {np.array_equal(raw, seq.frames)} "
          f"(dtype {raw.dtype})")
    pairs = [("frames/noise_mask", mem.stages["noise"][0]["mask"]),
             ("frames/denoised", mem.stages["noise"][0]["denoised"]),
             ("frames/segmented", mem.stages["segment"][0]["segmented"])]
    for entity, cube in pairs:
        err = float(np.max(np.abs(r.cube(entity) - cube)))
        print(f"  {entity:18s} max |read back - payload| = {err:.2e} counts")
    err = float(np.max(np.abs(r.image("fused") - mem.stages["fusion"][0]["fused"])))
    print(f"  {'fused':18s} max |read back - payload| = {err:.2e} counts")


def bench_columns_vs_frames(seq: Any, out: Path, reps: int) -> None:
    """One ``send_columns`` call per cube against one ``log`` per frame (raw cube only)."""
    import rerun as rr

    from viz.writer import StageWriter

    def per_frame() -> None:
        rec = rr.RecordingStream("giirs", recording_id="bench-frames")
        rec.save(out / "frames.rrd")
        for i, frame in enumerate(seq.frames):
            rec.set_time("frame", sequence=i)
            rec.log("frames/raw", rr.Image(frame))
        rec.flush()
        rec.disconnect()

    def columns() -> None:
        rec = rr.RecordingStream("giirs", recording_id="bench-columns")
        rec.save(out / "columns.rrd")
        StageWriter(rec, seq.times).cube_image("frames/raw", seq.frames)
        rec.flush()
        rec.disconnect()

    for name, fn in (("log per frame", per_frame), ("send_columns", columns)):
        fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        print(f"  raw cube, {name:14s}: {1e3 * statistics.median(ts):6.1f} ms")


def bench_summarize(seqs: list[Any], out: Path, n_files: int = 20) -> None:
    """``viz.summarize`` over ``n_files`` recordings (half full, half summary), both engines."""
    import viz
    from giirs.pipeline import process

    folder = out / "many"
    folder.mkdir()
    for k in range(n_files):
        seq = seqs[k % len(seqs)].replace(seq_id=f"many-{k:03d}")
        process(seq, recorder=viz.make_recorder("full" if k % 2 else "summary", folder))
    total = sum(p.stat().st_size for p in folder.glob("*.rrd"))
    print(f"\nsummarize over {n_files} files ({total / 1e6:.1f} MB):")
    for engine in ("chunks", "server"):
        try:
            viz.summarize(folder, engine=engine)
        except ImportError as exc:
            print(f"  engine={engine:6s}: not available ({exc})")
            continue
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            table = viz.summarize(folder, engine=engine)
            ts.append(time.perf_counter() - t0)
        print(f"  engine={engine:6s}: {1e3 * statistics.median(ts):6.1f} ms "
              f"({len(table)} rows)")


def bench_end_to_end(seqs: list[Any], reps: int, out: Path) -> None:
    """What ``giirs process`` does per file (read FITS, process, write the result JSON, record),
    per policy, against ``--record off``."""
    from giirs.batch import process_file
    from giirs.sequence import write_sequence

    fits = out / "fits"
    paths = [write_sequence(seq, fits / f"{seq.seq_id}.fits") for seq in seqs]
    policies = ["off", "summary", "failures"]
    times: dict[str, list[float]] = {p: [] for p in policies}
    for policy in policies:  # warm-up
        process_file(paths[0], out / f"e2e-warmup-{policy}", None, policy)
    order = random.Random(1)
    for rep in range(reps):
        for path in paths:
            order.shuffle(policies)
            for policy in policies:
                t0 = time.perf_counter()
                process_file(path, out / f"e2e-{rep}-{policy}", None, policy)
                times[policy].append(time.perf_counter() - t0)
    base = statistics.median(times["off"])
    print("\nend to end per file (giirs.batch.process_file: read FITS, process, write result):")
    for policy in ("off", "summary", "failures"):
        t = statistics.median(times[policy])
        print(f"  --record {policy:9s} {1e3 * t:6.2f} ms  added {1e3 * (t - base):5.2f} ms  "
              f"x{t / base:.2f}")


def bench_encoder(seq: Any, out: Path, reps: int) -> None:
    """Rerun's own encoding time for each chunk of a ``full`` recording, alone.

    Every chunk of the file is read back and written again with ``LazyChunkStream.write_rrd``
    (Arrow IPC, LZ4, footer), with no stream, batcher or Python conversion around it: the
    sum is what any lossless ``full`` recording of these cubes costs on this core, however
    the SDK is driven.
    """
    from rerun.chunk import LazyChunkStream, RrdReader

    import viz
    from giirs.pipeline import process

    rec = viz.make_recorder("full", out / "encoder")
    process(seq, recorder=rec)
    chunks = list(RrdReader(rec.path).stream())
    rows = []
    for chunk in chunks:
        ts = []
        for k in range(reps):
            t0 = time.perf_counter()
            LazyChunkStream.from_iter([chunk]).write_rrd(
                out / "encoder" / "one.rrd", application_id="giirs", recording_id=f"one-{k}")
            ts.append(time.perf_counter() - t0)
        rows.append((chunk.entity_path, statistics.median(ts),
                     (out / "encoder" / "one.rrd").stat().st_size))
    rows.sort(key=lambda r: -r[1])
    total = sum(r[1] for r in rows)
    print(f"\nRerun's encoder alone on the {len(rows)} chunks of a full recording "
          f"(write_rrd per chunk, median of {reps}):")
    for entity, t, size in rows[:6]:
        print(f"  {entity:22s} {1e3 * t:6.2f} ms  {size / 1e6:5.2f} MB on disk")
    print(f"  all chunks            {1e3 * total:6.2f} ms  (the floor of a full recording here)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=6, help="sequences (default 6)")
    parser.add_argument("--reps", type=int, default=5, help="repetitions (default 5)")
    parser.add_argument("--core", type=int, default=0,
                        help="pin the process (and Rerun's threads) to this core (default 0)")
    parser.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    parser.add_argument("--modes", default="",
                        help="comma-separated subset of the modes (null is always included)")
    parser.add_argument("--overwrite", action="store_true",
                        help="rewrite the same files every repetition (ext4 then flushes them)")
    parser.add_argument("--quick", action="store_true",
                        help="policy timings only (no failing/size/summarize sections)")
    args = parser.parse_args()
    if not args.all_cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})  # threads started later inherit it
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    only = ["null", *[m for m in args.modes.split(",") if m and m != "null"]]
    seqs = _sequences(args.n)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"{args.n} sequences x {args.reps} repetitions, core(s) {cores}")
        med = bench_policies(seqs, args.reps, out, only if len(only) > 1 else None,
                             overwrite=args.overwrite)
        print("files " + ("overwritten every repetition" if args.overwrite
                          else "new every repetition (--overwrite: rewrite the same files)"))
        base = med["null"]
        print(f"\n{'mode':18s} {'median ms':>10s} {'added ms':>9s} {'x null':>7s}")
        for name, t in med.items():
            print(f"{name:18s} {1e3 * t:10.1f} {1e3 * (t - base):9.1f} {t / base:7.2f}")
        if "full" in med and "memory" in med:
            print(f"  viz's own share of full: {1e3 * (med['full'] - med['memory']):.1f} ms "
                  "(full minus memory: the pipeline's intermediates excluded)")
        if args.quick:
            return
        bench_end_to_end(seqs, args.reps, out)
        bench_encoder(seqs[0], out, args.reps)
        bench_failing(seqs, args.reps, out)
        bench_size_and_exactness(seqs[0], out)
        print("\nraw cube logging:")
        bench_columns_vs_frames(seqs[0], out, args.reps)
        bench_summarize(seqs, out)


if __name__ == "__main__":
    main()

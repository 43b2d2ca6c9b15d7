"""Batch throughput end to end: workers, engines, the per-file stages and the recording goals.

Run: ``.venv/bin/python benchmarks/bench_batch.py [--days 2] [--reps 3] [--quick]``

Everything is measured in one run, the modes taking turns in every repetition (the machine
may be shared: compare ratios of the same run, medians over repetitions, and the load printed
beside them):

1. **Workers and engines** over simulated days (``giirs simulate --day``: 48 sequences a
   day, stray light 22:00-02:00, RICE FITS with one tile per frame), ``--record failures``
   (the default) and ``off``: sequences per second with 1 worker (in this process), 2 in the
   local process pool, and 2 on a Dask ``LocalCluster`` (started once; its start and stop
   are timed apart), each into a new output folder. The engine's overhead per sequence is
   ``workers x wall - sum of the files' own times`` over the sequences: everything that is
   not reading, processing, recording and writing a file (start, tasks, table parts, merge);
   the workers' CPU time per file (all their threads) shows whether two workers do more work
   per file than one or only wait longer.
2. **Stages of one file** (in this process): read, ``process()``, the summary recording, the
   result record, for plain, RICE-per-frame and RICE-per-row FITS; end to end against
   ``process()`` alone, and the floor of reading (the RICE decoder alone).
3. **Recording goals**: a ``full`` recording's cost against Rerun's own encoder on the same
   chunks; the ``failures`` policy over the day against the day without recording.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} / {five:.2f} (1 / 5 min) on {os.cpu_count()} cores"


def _day_files(folder: Path, days: int) -> list[Path]:
    from giirs.sequence import write_sequence
    from giirs.simulate.presets import PresetOptions, day_sequences

    paths = []
    for day in range(days):
        for seq, _ in day_sequences(PresetOptions(seed=day, date=f"2017-04-{12 + day:02d}")):
            paths.append(write_sequence(seq, folder / f"d{day}-{seq.seq_id}.fits"))
    return paths


def bench_engines(paths: list[Path], tmp: Path, reps: int, policies: list[str]) -> None:
    """Sequences per second and engine overhead: 1 worker, 2 in the pool, 2 on Dask."""
    import concurrent.futures as cf

    from distributed import Client, LocalCluster


    pool = cf.ProcessPoolExecutor(2)
    list(pool.map(_spin, [1, 1]))
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=50)
    client = Client(cluster)
    client.run(lambda: __import__("giirs.batch.work"))  # imports in the workers, as a run would
    started = time.perf_counter() - t0
    modes = {"1 worker (this process)": {"workers": 1},
             "1 worker, pinned to 1 core": {"workers": 1, "pin": True},
             "2 workers, process pool": {"workers": 2},
             "2 workers, Dask LocalCluster": {"scheduler": client}}
    print(f"\n{len(paths)} sequences per run, {reps} repetitions, modes taking turns; "
          f"{_load()}")
    print(f"Dask LocalCluster (2 worker processes): {started:.2f} s to start and import giirs")
    for policy in policies:
        stats: dict[str, dict[str, list[float]]] = {
            m: {"rate": [], "over": [], "steady": [], "file": [], "task": [], "fixed": [],
                "tail": [], "cpu": []}
            for m in modes}
        ceiling = []
        for rep in range(reps + 1):  # the first repetition warms every mode up
            if rep:
                ceiling.append(_machine_ratio(pool))
            for name, options in modes.items():
                out = tmp / f"out-{policy}-{rep}-{len(stats[name]['rate'])}-{name[:1]}"
                report = _run_pinned(paths, out, policy, **options)
                assert report.n_processed == len(paths), report.statuses
                n = report.n_processed
                if rep:
                    stats[name]["rate"].append(report.sequences_per_second)
                    stats[name]["over"].append(
                        (report.workers * report.wall_seconds - report.file_seconds) / n)
                    busy = report.wall_seconds - report.start_seconds - report.merge_seconds
                    stats[name]["steady"].append(
                        (report.workers * busy - report.file_seconds - report.tail_seconds) / n)
                    stats[name]["tail"].append(report.tail_seconds)
                    stats[name]["fixed"].append(report.start_seconds + report.merge_seconds)
                    stats[name]["file"].append(report.file_seconds / n)
                    stats[name]["cpu"].append(report.cpu_seconds / n)
                    stats[name]["task"].append((report.task_seconds - report.file_seconds) / n)
                shutil.rmtree(out)
        print(f"\n--record {policy}: median over {reps} ({_load()})")
        print(f"  {'mode':30s} {'seq/s':>7s} {'x 1 worker':>10s} {'file ms':>8s} "
              f"{'overhead ms/seq':>15s} {'of file':>8s} {'steady ms/seq':>13s} "
              f"{'of file':>8s} {'in tasks':>9s} {'start+merge s':>13s} {'tail s':>7s} "
              f"{'CPU ms/file':>11s}")
        base = statistics.median(stats["1 worker (this process)"]["rate"])
        for name, s in stats.items():
            rate, over = statistics.median(s["rate"]), statistics.median(s["over"])
            per_file = statistics.median(s["file"])
            steady = statistics.median(s["steady"])
            print(f"  {name:30s} {rate:7.2f} {rate / base:10.2f} {1e3 * per_file:8.2f} "
                  f"{1e3 * over:15.2f} {100 * over / per_file:7.1f}% {1e3 * steady:13.2f} "
                  f"{100 * steady / per_file:7.1f}% {1e3 * statistics.median(s['task']):9.2f} "
                  f"{statistics.median(s['fixed']):13.2f} {statistics.median(s['tail']):7.2f} "
                  f"{1e3 * statistics.median(s['cpu']):11.2f}")
        rates = stats["2 workers, process pool"]["rate"]
        ones = stats["1 worker (this process)"]["rate"]
        ratios = [a / b for a, b in zip(rates, ones, strict=True)]
        print("  2 / 1 workers (process pool) per repetition: "
              + ", ".join(f"{r:.2f}" for r in ratios))
        print("  the machine's own 2 / 1 processes (process() in a loop, no files, no engine) "
              "in the same repetitions: " + ", ".join(f"{c:.2f}" for c in ceiling))
        pinned = stats["1 worker, pinned to 1 core"]["rate"]
        against_pinned = [a / b for a, b in zip(rates, pinned, strict=True)]
        print("  2 workers (process pool) / 1 worker pinned to 1 core, per repetition: "
              + ", ".join(f"{r:.2f}" for r in against_pinned)
              + f" (median {statistics.median(against_pinned):.2f})")
        efficiency = [r / c for r, c in zip(ratios, ceiling, strict=True)]
        print("  batch scaling / machine scaling, per repetition: "
              + ", ".join(f"{e:.2f}" for e in efficiency)
              + f" (median {statistics.median(efficiency):.2f})")
    pool.shutdown()
    t0 = time.perf_counter()
    client.close()
    cluster.close()
    print(f"Dask LocalCluster: {time.perf_counter() - t0:.2f} s to stop")


_SEQ: Any = None


def _spin(calls: int) -> float:
    """``process()`` of one simulated sequence ``calls`` times in a worker: seconds taken."""
    global _SEQ
    from giirs.pipeline import process

    if _SEQ is None:
        from giirs.simulate import make_preset

        _SEQ = make_preset("single")[0][0]
        process(_SEQ)
    t0 = time.perf_counter()
    for _ in range(calls):
        process(_SEQ)
    return time.perf_counter() - t0


def _run_pinned(paths: list[Path], out: Path, policy: str, pin: bool = False,
                **options: Any) -> Any:
    """``run_batch``; with ``pin``, this process (and the threads it starts, Rerun's writers
    among them) held to one core: a 1-worker run otherwise borrows the idle second core."""
    from giirs.batch import run_batch

    cores = os.sched_getaffinity(0)
    if pin:
        _set_affinity({min(cores)})
    try:
        return run_batch(paths, out, record=policy, progress=False, **options)
    finally:
        _set_affinity(cores)


def _set_affinity(cores: set[int]) -> None:
    """Every thread of this process, not only the calling one (Rerun's pools live on)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass


def _machine_ratio(pool: Any, calls: int = 30) -> float:
    """What 2 processes get against 1 on this machine now, with no engine and no files:
    ``process()`` in a loop in one worker, then in two at once (the ceiling of any batch)."""
    one = calls / pool.submit(_spin, calls).result()
    t0 = time.perf_counter()
    list(pool.map(_spin, [calls, calls]))
    return 2 * calls / (time.perf_counter() - t0) / one


def _timed(fn: Any, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_stages(seqs: list[Any], tmp: Path, reps: int) -> None:
    """Per file: read, process, summary recording, record; three kinds of FITS file."""
    from astropy.io import fits
    from astropy.io.fits.hdu.compressed._compression import decompress_rice_1_c

    import viz
    from giirs.batch import process_file
    from giirs.pipeline import process
    from giirs.sequence import read_sequence, write_sequence

    kinds: dict[str, list[Path]] = {"plain": [], "RICE per frame": [], "RICE per row": []}
    seqs = [s.replace(seq_id=f"stage{k}") for k, s in enumerate(seqs)]
    for seq in seqs:
        kinds["plain"].append(write_sequence(seq, tmp / "plain" / f"{seq.seq_id}.fits",
                                             compress=False))
        kinds["RICE per frame"].append(write_sequence(seq, tmp / "frame" / f"{seq.seq_id}.fits"))
        primary = fits.PrimaryHDU()
        for key, value in seq.header().items():
            primary.header[key] = value
        row = tmp / "row" / f"{seq.seq_id}.fits"
        row.parent.mkdir(exist_ok=True)
        fits.HDUList([primary, fits.CompImageHDU(seq.frames, compression_type="RICE_1")]
                     ).writeto(row)  # astropy's default tiles: one image row each
        kinds["RICE per row"].append(row)
    print(f"\nstages per file, {len(seqs)} sequences x {reps}, this process, median ms "
          f"({_load()}):")
    print(f"  {'file':15s} {'read':>6s} {'process':>8s} {'summary':>8s} {'record':>7s} "
          f"{'end to end':>10s} {'/ process()':>11s}   read = decode floor + rest")
    shares: list[str] = []
    for kind, paths in kinds.items():
        parts: dict[str, list[float]] = {k: [] for k in ("read", "process", "summary", "json",
                                                         "e2e", "floor")}
        for k, path in enumerate(paths):  # warm-up
            process_file(path, tmp / f"stage-warm-{kind[:5]}-{k}", None, "summary")
        for rep in range(reps):  # every stage of a file in turn, then the next file
            for k, (path, seq) in enumerate(zip(paths, seqs, strict=True)):
                out = tmp / f"stage-{kind[:5]}-{rep}-{k}"
                parts["read"].append(_once(lambda p=path: read_sequence(p)))
                parts["process"].append(_once(lambda s=seq: process(s)))
                parts["summary"].append(_once(lambda s=seq, o=out: process(
                    s, None, viz.make_recorder("summary", o))) - parts["process"][-1])
                result = process(seq)
                parts["json"].append(_once(lambda r=result, o=out: r.write(o)))
                parts["e2e"].append(_once(lambda p=path, o=out / "e2e": process_file(
                    p, o, None, "summary")))
        parts["floor"] = [_decode_floor(p, decompress_rice_1_c) if "RICE" in kind else 0.0
                          for p in paths]
        med = {k: 1e3 * statistics.median(v) for k, v in parts.items()}
        ratios = [e / p for e, p in zip(parts["e2e"], parts["process"], strict=True)]
        print(f"  {kind:15s} {med['read']:6.2f} {med['process']:8.2f} {med['summary']:8.2f} "
              f"{med['json']:7.2f} {med['e2e']:10.2f} {statistics.median(ratios):10.2f}x   "
              f"{med['floor']:.2f} + {med['read'] - med['floor']:.2f}")
        rest = med["e2e"] - sum(med[k] for k in ("read", "process", "summary", "json"))
        shares.append(f"  {kind:15s} " + ", ".join(
            f"{label} {100 * med[key] / med['e2e']:.0f} %" for key, label in (
                ("read", "read"), ("process", "process()"), ("summary", "summary recording"),
                ("json", "record"))) + f", the rest {100 * rest / med['e2e']:.0f} %")
    print("  shares of the end-to-end time:")
    print("\n".join(shares))


def _once(fn: Any) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _decode_floor(path: Path, decode: Any) -> float:
    """The C RICE decoder alone on every tile of the file (bytes already in memory)."""
    from astropy.io import fits

    with fits.open(path, disable_image_compression=True) as hdul:
        header = hdul[1].header
        tiles = [bytes(t) for t in hdul[1].data["COMPRESSED_DATA"]]
    size = int(np.prod([header.get(f"ZTILE{k}", 1) for k in (1, 2, 3)]))
    block = int(header.get("ZVAL1", 32))
    return _timed(lambda: [decode(t, block, 2, size) for t in tiles], 5)


def bench_recording_goals(seqs: list[Any], day: list[Path], tmp: Path, reps: int) -> None:
    """``full`` against Rerun's encoder; ``failures`` over the day against ``off``."""
    from rerun.chunk import LazyChunkStream, RrdReader

    import viz
    from giirs.batch import process_file
    from giirs.pipeline import process

    # Wall and CPU time (this process, all its threads: Rerun encodes on its own). CPU time
    # is what a recording costs a busy batch, whose cores have no time to spare; wall time
    # is what a lone sequence waits when Rerun's threads find an idle core.
    from giirs.recorder import MemoryRecorder

    times: dict[str, dict[str, list[float]]] = {
        c: {"null": [], "memory": [], "full": [], "encoder": []} for c in ("wall", "cpu")}
    originals = [s.seq_id for s in seqs]
    seqs = [s.replace(seq_id=f"full{k}") for k, s in enumerate(seqs)]
    for seq in seqs:  # warm-up, and the chunks to re-encode
        process(seq, None, viz.make_recorder("full", tmp / "full-warm"))
    chunks = {s.seq_id: list(RrdReader(tmp / "full-warm" / f"{s.seq_id}.rrd").stream())
              for s in seqs}

    def encode(seq: Any, out: Path) -> None:
        for j, chunk in enumerate(chunks[seq.seq_id]):
            LazyChunkStream.from_iter([chunk]).write_rrd(
                out / f"one-{j}.rrd", application_id="giirs", recording_id=f"one-{j}")

    for rep in range(reps):
        for k, seq in enumerate(seqs):  # in turn: the pipeline, full, Rerun's encoder
            out = tmp / f"full-{rep}-{k}"
            runs = {"null": lambda s=seq: process(s),
                    "memory": lambda s=seq: process(s, None, MemoryRecorder()),
                    "full": lambda s=seq, o=out: process(s, None, viz.make_recorder("full", o)),
                    "encoder": lambda s=seq, o=out: encode(s, o)}
            for name, fn in runs.items():
                wall, cpu = _once_cpu(fn)
                times["wall"][name].append(wall)
                times["cpu"][name].append(cpu)
    print(f"\nfull recording, {len(seqs)} sequences x {reps}, one process, in turn "
          f"({_load()}): added to process() / Rerun's encoder alone on the same chunks")
    for clock, t in times.items():
        ratios = [(f - n) / e for f, n, e in zip(t["full"], t["null"], t["encoder"],
                                                  strict=True)]
        cells = []
        for k, name in enumerate(originals):  # rows of sequence k: k, k + len(seqs), ...
            pick = slice(k, None, len(seqs))
            added = statistics.median(f - n for f, n in zip(t["full"][pick], t["null"][pick],
                                                            strict=True))
            enc = statistics.median(t["encoder"][pick])
            cells.append(f"{name} {1e3 * added:.0f} / {1e3 * enc:.0f} ms = "
                         f"{statistics.median(ratios[pick]):.2f}")
        print(f"  {clock:4s}: " + "; ".join(cells)
              + f"; all {statistics.median(ratios):.2f} (goal <= 1.5)")
        parts = {k: statistics.median(v) for k, v in t.items()}
        print(f"        of which the pipeline's full-frame intermediates (MemoryRecorder) "
              f"{1e3 * (parts['memory'] - parts['null']):.0f} ms, the encoder "
              f"{1e3 * parts['encoder']:.0f} ms, the rest (viz's conversions, the SDK) "
              f"{1e3 * (parts['full'] - parts['memory'] - parts['encoder']):.0f} ms")
    totals: dict[str, dict[str, list[float]]] = {c: {"off": [], "failures": []}
                                                 for c in ("wall", "cpu")}
    fulls = 0
    for rep in range(reps):
        for policy in ("off", "failures"):
            out = tmp / f"day-{policy}-{rep}"
            wall, cpu = _once_cpu(lambda o=out, p=policy: [process_file(f, o, None, p)
                                                           for f in day])
            totals["wall"][policy].append(wall)
            totals["cpu"][policy].append(cpu)
            if policy == "failures":
                fulls = sum(1 for p in out.glob("*.rrd") if p.stat().st_size > 1_000_000)
    print(f"  the day ({len(day)} files) end to end, one process, {fulls} of them recorded in "
          "full by failures:")
    for clock, t in totals.items():
        off, fail = statistics.median(t["off"]), statistics.median(t["failures"])
        print(f"  {clock:4s}: off {off:.2f} s, failures {fail:.2f} s "
              f"(+{100 * (fail / off - 1):.1f} %, goal <= 10 %)")


def _once_cpu(fn: Any) -> tuple[float, float]:
    """Wall and CPU seconds (all threads of this process) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def bench_table(tmp: Path, n: int = 117_000, parts: int = 100) -> None:
    """The results table of a month (~117,000 sequences): its size, a merge of ``parts`` new
    parts of 16 rows into it, and the read a resume makes."""
    import datetime as dt

    import pyarrow as pa
    import pyarrow.parquet as pq

    from giirs.batch import table

    out = tmp / "table"
    out.mkdir()
    rng = np.random.default_rng(0)
    names = [f"seq_{k:07d}" for k in range(n)]
    columns: dict[str, Any] = {c: [None] * n for c in table.SCHEMA.names}
    columns.update(
        file=[f"/data/2026-04/{k // 3850:02d}/{name}.fits" for k, name in enumerate(names)],
        name=names, sequence=names, status=["ok"] * n, reason=[""] * n, has_record=[True] * n,
        star=[0] * n, n_stars=[1] * n, is_target=[True] * n, method=["psf"] * n,
        date_obs=["2026-04-01T00:00:00.000"] * n, recording=[f"{m}.rrd" for m in names],
        config=["d19c9afcf6aa"] * n, run=["20260401T000000-abcdef"] * n, host=["node01"] * n,
        finished_at=[dt.datetime.now(dt.UTC)] * n)
    for c in ("x0", "vx", "y0", "vy", "t_ref", "residual_rms", "flux", "elapsed_ms", "file_ms"):
        columns[c] = rng.normal(100, 10, n).tolist()
    whole = pa.Table.from_pydict(columns, schema=table.SCHEMA)
    pq.write_table(whole, out / table.RESULTS_TABLE, compression="zstd")
    size = (out / table.RESULTS_TABLE).stat().st_size
    new = whole.slice(0, 16 * parts).to_pylist()
    for k in range(parts):
        table.write_part(out, new[16 * k:16 * (k + 1)], "bench", k)
    merge_s = _once(lambda: table.merge(out))
    resume_s = _once(lambda: table.read_results(out, ["name", "status", "has_record", "config"]))
    print(f"\nresults table of {n} sequences: {size / 1e6:.1f} MB Parquet, "
          f"{(out / table.RESULTS_CSV).stat().st_size / 1e6:.1f} MB CSV; merging {parts} parts "
          f"into it {merge_s:.2f} s; the resume's read {resume_s:.2f} s ({_load()})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=2, help="simulated days (default 2)")
    parser.add_argument("--reps", type=int, default=3, help="repetitions (default 3)")
    parser.add_argument("--quick", action="store_true",
                        help="one day, --record failures only, fewer repetitions")
    args = parser.parse_args()
    if args.quick:
        args.days, args.reps = 1, 2
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        paths = _day_files(tmp / "day", args.days)
        print(f"simulated {args.days} day(s): {len(paths)} RICE FITS files, "
              f"{sum(p.stat().st_size for p in paths) / 1e6:.1f} MB")
        bench_engines(paths, tmp, args.reps, ["failures"] if args.quick else ["failures", "off"])
        from giirs.sequence import read_sequence

        sample = [read_sequence(p) for p in paths[:: max(1, len(paths) // 6)][:6]]
        bench_stages(sample, tmp, args.reps + 2)
        bench_recording_goals(sample[:3], paths[:48], tmp, args.reps)
        bench_table(tmp)


if __name__ == "__main__":
    main()

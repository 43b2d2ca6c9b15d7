"""The batch runner: inputs, safe and stable output names, the union table, resume, engines.

The fault tests run for real: a local Dask cluster of two worker processes with one killed
mid-batch, a process pool with one worker killed, a corrupted input among good ones, and two
batches into one folder at once. After each, every good sequence has exactly one complete
record (equal to what the pipeline gives for it) and one entry in the table.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from giirs.batch import (
    OutputNameWarning,
    find_sequences,
    process_files,
    read_results,
    run_batch,
)
from giirs.batch.names import claim_name, input_key
from giirs.batch.table import SCHEMA, parts_folder
from giirs.cli import main
from giirs.outputs import is_temporary
from giirs.pipeline import PipelineConfig, process
from giirs.sequence import read_sequence, write_sequence
from giirs.simulate import PresetOptions, make_preset

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
#: The shortest sequence the contract allows (2 N^s + 2): quick to read and process.
FRAMES = 12


@pytest.fixture(scope="module")
def templates():
    """Two simulated single-star sequences cut to FRAMES frames."""
    seqs = [s for s, _ in make_preset("single", PresetOptions(count=2, seed=3))]
    return [s.replace(frames=s.frames[:FRAMES].copy(), times=s.times[:FRAMES].copy())
            for s in seqs]


def make_inputs(folder: Path, templates, n: int, prefix: str = "s") -> list[Path]:
    """``n`` small sequence files (FITS and NPZ alternating), SEQID = file stem."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        seq = templates[k % 2].replace(seq_id=f"{prefix}{k:02d}")
        suffix = ".fits" if k % 2 else ".npz"
        paths.append(write_sequence(seq, folder / f"{prefix}{k:02d}{suffix}"))
    return paths


def expected_record(path: Path) -> dict:
    """The record the pipeline gives for a file, without its timing."""
    return _timeless(process(read_sequence(path)).to_dict())


def _timeless(record: dict) -> dict:
    return {k: v for k, v in record.items() if k != "elapsed_s"}


def check_complete(out: Path, good: list[Path], bad: list[Path] = ()) -> pd.DataFrame:
    """Every good input: one record, complete and right, one table entry; no leftovers."""
    table = read_results(out)
    merged = pd.read_parquet(out / "results.parquet")
    assert len(merged) == len(table)  # the last merge saw every part
    keys = {input_key(p): p for p in good}
    assert set(table["file"]) == set(keys) | {input_key(p) for p in bad}
    for key, path in keys.items():
        rows = table[table["file"] == key]
        assert rows["name"].nunique() == 1 and rows["run"].nunique() == 1
        assert not rows.duplicated(["file", "star"]).any()
        name = rows["name"].iloc[0]
        record = json.loads((out / f"{name}.result.json").read_text())
        assert _timeless(record) == expected_record(path), path
        assert len(rows) == max(1, len(record["stars"]))
    for path in bad:
        row = table[table["file"] == input_key(path)]
        assert len(row) == 1 and row["status"].iloc[0] == "invalid"
    names = [p.name for p in out.glob("*.result.json")]
    assert len(names) == len(good)  # nothing duplicated under another name
    return table


def leftovers(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if is_temporary(p)]


# ----------------------------------------------------------------------------- inputs


def test_inputs_from_files_folders_patterns_and_lists(tmp_path, templates):
    top = make_inputs(tmp_path / "data", templates, 2, "a")
    deep = make_inputs(tmp_path / "data" / "2026" / "01", templates, 2, "b")
    make_inputs(tmp_path / "data" / ".hidden", templates, 1, "h")
    (tmp_path / "data" / "notes.txt").write_text("not a sequence")
    assert find_sequences([tmp_path / "data"]) == top
    assert find_sequences([tmp_path / "data"], recursive=True) == sorted(top + deep)
    assert find_sequences([tmp_path / "data" / "**" / "b*.fits"]) == [deep[1]]
    listing = tmp_path / "list.txt"
    listing.write_text(f"# a comment\n\ndata/a00.npz\n{deep[0]}\n  data/a00.npz  \n")
    assert find_sequences([top[1]], list_files=[listing]) == [top[1], top[0], deep[0]]
    with pytest.raises(FileNotFoundError, match="no file matches"):
        find_sequences([tmp_path / "data" / "*.nope"])
    with pytest.raises(FileNotFoundError, match="no such list file"):
        find_sequences([], list_files=[tmp_path / "missing.txt"])


def test_the_command_takes_a_list_file_and_a_pattern(tmp_path, templates, capsys):
    paths = make_inputs(tmp_path / "in", templates, 3)
    listing = tmp_path / "in" / "list.txt"
    listing.write_text(f"{paths[0].name}\n")
    out = tmp_path / "out"
    code = main(["process", str(tmp_path / "in" / "*.fits"), "--files-from", str(listing),
                 "--out", str(out), "--record", "off", "--workers", "1", "--no-progress"])
    assert code == 0
    assert sorted(p.name for p in out.glob("*.result.json")) == ["s00.result.json",
                                                                  "s01.result.json"]
    printed = capsys.readouterr().out
    assert "status: ok 2" in printed and "sequences/s" in printed and "ok 2 of 2" in printed
    assert main(["process", "--out", str(out)]) == 2
    assert main(["process", str(paths[0]), "--workers", "2", "--scheduler", "tcp://x:1"]) == 2


# ----------------------------------------------------------------------------- names


def test_a_seqid_never_chooses_a_folder(tmp_path, templates):
    evil = ["../escape", "/etc/passwd", "..", "a/../../b", ".hidden", ""]
    paths = []
    for k, seq_id in enumerate(evil):
        path = tmp_path / "in" / f"e{k}.npz"
        write_sequence(templates[0].replace(seq_id=seq_id or "x"), path)
        paths.append(path)
    out = tmp_path / "deep" / "out"
    table = process_files(paths, out, record="summary", workers=1, progress=False)
    written = [p for p in tmp_path.rglob("*") if p.is_file() and "in" not in p.parts]
    assert all(out in p.parents for p in written)  # nothing outside --out
    top = [p for p in out.iterdir() if p.is_file()]
    assert all(not p.name.startswith(".") for p in top)
    assert len(set(table["name"])) == len(evil) == len(list(out.glob("*.rrd")))


def test_one_seqid_twice_gets_two_stable_names_and_a_warning(tmp_path, templates):
    a = write_sequence(templates[0].replace(seq_id="same"), tmp_path / "a" / "x.fits")
    b = write_sequence(templates[1].replace(seq_id="same"), tmp_path / "b" / "x.fits")
    out = tmp_path / "out"
    with pytest.warns(OutputNameWarning, match="SEQID 'same' is also that of"):
        first = process_files([a, b], out, record="summary", workers=1, progress=False)
    names = dict(zip(first["file"], first["name"], strict=True))
    assert names[input_key(a)] == "same" and names[input_key(b)].startswith("same-")
    assert sorted(p.name for p in out.glob("*.rrd")) == sorted(f"{n}.rrd" for n in
                                                               names.values())
    for path, name in ((a, "same"), (b, names[input_key(b)])):
        record = json.loads((out / f"{name}.result.json").read_text())
        assert _timeless(record) == expected_record(path)
    # Reruns, in either order and forced, give each input the same name again.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutputNameWarning)
        again = process_files([b, a], out, record="off", workers=1, progress=False, force=True)
    assert dict(zip(again["file"], again["name"], strict=True)) == names
    assert claim_name(out, "same", input_key(b)).name == names[input_key(b)]


# ----------------------------------------------------------------------------- the table


def test_the_table_has_one_typed_row_per_sequence_and_star(tmp_path):
    paths = [SAMPLE / "two_stars.fits", SAMPLE / "empty.fits"]
    bad = tmp_path / "bad.fits"
    bad.write_bytes((SAMPLE / "empty.fits").read_bytes()[:5000])
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the truncation
        report = run_batch([*paths, bad], out, workers=1, progress=False)
    table = read_results(out)
    assert list(table.columns) == SCHEMA.names
    two = table[table["sequence"] == "two_stars"]
    record = json.loads((out / "two_stars.result.json").read_text())
    assert list(two["star"]) == [0, 1] and list(two["is_target"]) == [
        record["target"] == 0, record["target"] == 1]
    for k, star in enumerate(record["stars"]):
        row = two.iloc[k]
        assert row["x0"] == star["fit"]["x0"] and row["flux"] == star["flux"]
        assert row["n_stars"] == 2 and row["method"] == star["method"]
    empty = table[table["sequence"] == "empty"]
    assert len(empty) == 1 and pd.isna(empty["star"].iloc[0]) and empty["n_stars"].iloc[0] == 0
    invalid = table[table["status"] == "invalid"]
    assert len(invalid) == 1 and invalid["has_record"].iloc[0] == False  # noqa: E712
    assert invalid["reason"].iloc[0].startswith(input_key(bad))
    assert str(table["star"].dtype) == "Int32" and str(table["is_target"].dtype) == "boolean"
    assert str(table["finished_at"].dtype).startswith("datetime64")
    csv = pd.read_csv(out / "results.csv")
    assert len(csv) == len(table) and list(csv.columns) == SCHEMA.names
    assert report.failures == [(input_key(bad), "invalid", invalid["reason"].iloc[0])]
    assert not list(parts_folder(out).iterdir())  # folded into results.parquet


def test_the_table_is_the_union_of_every_run(tmp_path, templates):
    paths = make_inputs(tmp_path / "in", templates, 4)
    out = tmp_path / "out"
    run_batch(paths[:2], out, workers=1, progress=False)
    run_batch(paths[2:], out, workers=1, progress=False)
    table = check_complete(out, paths)
    assert table["run"].nunique() == 2
    forced = run_batch(paths[:1], out, workers=1, progress=False, force=True)
    table = check_complete(out, paths)  # replaced, not added
    assert (table.loc[table["file"] == input_key(paths[0]), "run"] == forced.run).all()


# ----------------------------------------------------------------------------- resume


def test_a_rerun_does_only_what_is_missing(tmp_path, templates):
    paths = make_inputs(tmp_path / "in", templates, 5)
    out = tmp_path / "out"
    first = run_batch(paths, out, workers=1, progress=False, record="summary")
    assert first.n_skipped == 0 and first.n_processed == 5
    (out / "s01.result.json").unlink()  # lost
    # s03 left incomplete: its worker was killed after the record, before the table's part
    # (and left a temporary of another file)
    (out / ".s03.rrd.host-999999-00000000.tmp").write_text("{")
    table = pd.read_parquet(out / "results.parquet")
    table[table["name"] != "s03"].to_parquet(out / "results.parquet")
    again = run_batch(paths, out, workers=1, progress=False, record="summary")
    assert again.n_skipped == 3 and again.n_processed == 2
    table = check_complete(out, paths)
    redone = set(table.loc[table["run"] == again.run, "name"])
    assert redone == {"s01", "s03"}
    other = run_batch(paths, out, PipelineConfig.paper(), workers=1, progress=False)
    assert other.n_skipped == 0 and other.n_processed == 5  # another configuration
    assert run_batch(paths, out, PipelineConfig.paper(), workers=1,
                     progress=False).n_processed == 0


# ----------------------------------------------------------------------------- faults


def _kill_when(out: Path, n_done: int, kill, timeout_s: float = 60.0) -> threading.Thread:
    """Call ``kill()`` once ``n_done`` records exist in ``out`` (in a thread)."""

    def watch() -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if out.is_dir() and len(list(out.glob("*.result.json"))) >= n_done:
                kill()
                return
            time.sleep(0.005)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def test_a_dask_cluster_survives_a_killed_worker_and_a_corrupted_input(tmp_path, templates):
    distributed = pytest.importorskip("distributed")
    paths = make_inputs(tmp_path / "in", templates, 24)
    corrupt = tmp_path / "in" / "s99.fits"
    corrupt.write_bytes(paths[1].read_bytes()[:20000])
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=50) as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:  # as the CLI has none
        pids = client.run(os.getpid)
        killed = {}

        def kill() -> None:
            busy = {w: t for w, t in client.processing().items() if t}
            victim = next(iter(busy))
            killed["tasks"] = busy[victim]
            os.kill(pids[victim], signal.SIGKILL)
            killed["pid"] = pids[victim]

        watcher = _kill_when(out, 2, kill)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            report = run_batch([*paths, corrupt], out, scheduler=cluster.scheduler_address,
                               chunk=1, progress=False)
        watcher.join(timeout=1)
    assert killed.get("tasks"), "the worker was not killed while it had tasks"
    assert report.engine == "dask" and report.workers == 2
    check_complete(out, paths, [corrupt])
    assert report.statuses["invalid"] == 1 and report.n_processed == 25
    # The killed worker's temporaries (if any) are all that is left; the next run removes them.
    assert all(f"-{killed['pid']}-" in p.name for p in leftovers(out))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the truncation
        rerun = run_batch([*paths, corrupt], out, workers=1, progress=False)
    assert rerun.n_skipped == 24 and rerun.n_processed == 1  # only the invalid one again
    assert not leftovers(out)


def test_a_process_pool_survives_a_killed_worker(tmp_path, templates):
    import multiprocessing

    paths = make_inputs(tmp_path / "in", templates, 24)
    out = tmp_path / "out"
    killed = []

    def kill() -> None:
        children = multiprocessing.active_children()
        if children:
            os.kill(children[0].pid, signal.SIGKILL)
            killed.append(children[0].pid)

    watcher = _kill_when(out, 3, kill)
    report = run_batch(paths, out, workers=2, chunk=2, progress=False)
    watcher.join(timeout=1)
    assert killed and report.retried >= 1
    check_complete(out, paths)
    assert report.n_processed == 24 + sum(1 for _ in ()) and report.statuses["ok"] == 24


def test_two_batches_into_one_folder_at_once(tmp_path, templates):
    paths = make_inputs(tmp_path / "in", templates, 30)
    twin_a = write_sequence(templates[0].replace(seq_id="twin"), tmp_path / "a" / "twin.npz")
    twin_b = write_sequence(templates[1].replace(seq_id="twin"), tmp_path / "b" / "twin.npz")
    corrupt = tmp_path / "in" / "zz.npz"
    corrupt.write_bytes(b"PK\x03\x04 not a zip")
    out = tmp_path / "out"
    lists = {"one": [*paths[:20], twin_a, corrupt], "two": [*paths[10:], twin_b, corrupt]}
    procs = []
    for name, files in lists.items():
        listing = tmp_path / f"{name}.txt"
        listing.write_text("".join(f"{p}\n" for p in files))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "giirs.cli", "process", "--files-from", str(listing),
             "--out", str(out), "--record", "summary", "--workers", "2", "--chunk", "2",
             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [1, 1], results  # 1: the corrupted input
    table = check_complete(out, [*paths, twin_a, twin_b], [corrupt])
    twins = table[table["sequence"] == "twin"]
    assert twins["name"].nunique() == 2 and "twin" in set(twins["name"])
    assert sum("SEQID 'twin' is also that of" in err for _, err in results) == 1
    assert len(list(out.glob("*.rrd"))) == 32
    assert not leftovers(out)


def test_worker_processes_write_what_one_process_writes(tmp_path, templates):
    paths = make_inputs(tmp_path / "in", templates, 6)
    one = process_files(paths, tmp_path / "one", workers=1, progress=False)
    two = process_files(paths, tmp_path / "two", workers=2, progress=False)
    cols = ["file", "name", "status", "star", "x0", "y0", "vx", "vy", "residual_rms"]
    assert one[cols].equals(two[cols])
    for p in (tmp_path / "one").glob("*.result.json"):
        a = json.loads(p.read_text())
        b = json.loads((tmp_path / "two" / p.name).read_text())
        assert _timeless(a) == _timeless(b)
    assert np.all(one["file_ms"] > 0)


# ----------------------------------------------------------------------------- the driver


def test_tasks_shrink_to_single_files_as_a_run_ends():
    from giirs.batch.run import MAX_CHUNK, TaskQueue

    files = [f"f{k}" for k in range(1000)]
    queue = TaskQueue(files, lambda index, fs: (index, fs), workers=4, chunk=None)
    sizes = []
    while queue:
        index, fs = queue.popleft()
        assert index == len(sizes)
        sizes.append(len(fs))
    assert sum(sizes) == 1000 and max(sizes) == MAX_CHUNK
    assert sizes == sorted(sizes, reverse=True) and sizes[-8:] == [1] * 8


def test_a_file_that_kills_its_worker_is_isolated_and_given_up(tmp_path, templates,
                                                               monkeypatch):
    """The driver's retry policy, with an engine whose worker dies on one file every time."""
    import giirs.batch.run as run
    from giirs.batch.engines import InlineEngine, WorkerDied
    from giirs.batch.work import run_task

    paths = make_inputs(tmp_path / "in", templates, 8)
    poison = input_key(paths[5])
    attempts = []

    class DyingEngine(InlineEngine):
        def run(self, queue):
            while queue:
                task = queue.popleft()
                attempts.append(task.files)
                yield task, (WorkerDied("killed") if poison in task.files else run_task(task))

    monkeypatch.setattr(run, "_engine", lambda *a: DyingEngine())
    out = tmp_path / "out"
    report = run_batch(paths, out, chunk=4, progress=False)
    table = read_results(out)
    dead = table[table["file"] == poison]
    assert list(dead["status"]) == ["error"] and "its worker died 2 times" in dead["reason"].iloc[0]
    good = table[table["file"] != poison]
    assert len(good) == 7 and set(good["status"]) == {"ok"} and good["file"].is_unique
    # twice as a task of 4, then alone twice; its companions once more each, alone
    assert sum(poison in a for a in attempts) == 4 and max(map(len, attempts)) == 4
    assert report.failures == [(poison, "error", dead["reason"].iloc[0])]


@pytest.mark.slow  # ~20 s: three command-line processes start and stop (the engine's path
# is tested by the LocalCluster test above, also without a default client)
def test_the_readme_cluster_recipe_runs(tmp_path):
    """``dask scheduler``, ``dask worker --nworkers 2 --nthreads 1``, ``giirs process
    --scheduler``, as README.md says, on this machine's loopback."""
    distributed = pytest.importorskip("distributed")
    dask = Path(sys.executable).with_name("dask")
    if not dask.exists():
        pytest.skip("no dask command beside this Python")
    address_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(address_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        end = time.monotonic() + 60
        while not address_file.exists() and time.monotonic() < end:
            time.sleep(0.05)
        procs.append(subprocess.Popen(
            [str(dask), "worker", "--scheduler-file", str(address_file), "--nworkers", "2",
             "--nthreads", "1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        address = json.loads(address_file.read_text())["address"]
        with distributed.Client(address, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=120)
        out = tmp_path / "out"
        files = [SAMPLE / "two_stars.fits", SAMPLE / "empty.fits"]
        done = subprocess.run(
            [sys.executable, "-m", "giirs.cli", "process", *map(str, files), "--out", str(out),
             "--scheduler", address, "--record", "off", "--no-progress"],
            capture_output=True, text=True, timeout=180)
        assert done.returncode == 0, done.stderr
        assert "(2 workers, dask)" in done.stdout
        check_complete(out, files)
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=30)

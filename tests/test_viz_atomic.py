"""viz: killed writers and damaged files.

A recorder killed mid-sequence leaves no ``<seqid>.rrd``, only a temporary the readers skip
and the next run into the folder deletes (never a live writer's); a file cut mid-message is
read up to the cut.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from viz import make_recorder, open_recording, summarize
from viz.readers import Recording
from viz.summary_table import recording_paths
from viz.synthetic import drive, simulated_sequence

WRITER = textwrap.dedent(
    """
    import sys, time
    import viz
    from viz.synthetic import simulated_sequence

    seq = simulated_sequence(sys.argv[2])
    rec = viz.make_recorder("full", sys.argv[1])
    rec.begin(seq, None)
    rec.stage("raw", frames=seq.frames, times=seq.times)
    rec.log("about to hang inside a stage")
    rec._writer.rec.flush()        # make sure some chunks reached the temp file
    print("inside stage", flush=True)
    time.sleep(60)                  # the parent kills us here
    """
)

NEXT_RUN = textwrap.dedent(
    """
    import sys
    import viz
    from viz.synthetic import drive, simulated_sequence

    drive(viz.make_recorder("summary", sys.argv[1]), simulated_sequence("next-seq"))
    """
)


def _start_writer(folder: Path, seq_id: str) -> subprocess.Popen[str]:
    """A full recorder in another process, stopped inside a stage with its temporary open."""
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder), seq_id],
                            stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "inside stage", line
    return proc


def _kill(proc: subprocess.Popen[str]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()


def test_sigkill_mid_sequence_leaves_only_the_temp_file(tmp_path: Path) -> None:
    proc = _start_writer(tmp_path, "killed-seq")
    _kill(proc)
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed-seq.rrd").exists()
    (tmp,) = tmp_path.glob(".killed-seq.rrd.*.tmp")
    assert f"-{proc.pid}-" in tmp.name and tmp.stat().st_size > 0
    # Readers and summaries never pick the temp file up ...
    assert recording_paths(tmp_path) == []
    assert summarize(tmp_path).empty
    # ... yet an analyst can still salvage the chunks written before the crash.
    assert "/frames/raw" in Recording(tmp).entities()


def test_next_run_removes_a_killed_writers_temporary_but_not_a_live_ones(
        tmp_path: Path) -> None:
    killed = _start_writer(tmp_path, "killed-seq")
    _kill(killed)
    (dead_tmp,) = tmp_path.glob(".killed-seq.rrd.*.tmp")
    live = _start_writer(tmp_path, "live-seq")
    try:
        (live_tmp,) = tmp_path.glob(".live-seq.rrd.*.tmp")
        size = live_tmp.stat().st_size
        subprocess.run([sys.executable, "-c", NEXT_RUN, str(tmp_path)], check=True, timeout=120)
        assert (tmp_path / "next-seq.rrd").is_file()
        assert not dead_tmp.exists()
        assert live_tmp.is_file() and live_tmp.stat().st_size >= size
        assert live.poll() is None  # the live writer was still writing all along
    finally:
        _kill(live)


def _full_recording(folder: Path) -> Path:
    rec = make_recorder("full", folder)
    drive(rec, simulated_sequence("torn-seq", x0=100.0, y0=150.0, amplitude=3000.0))
    return rec.path


@pytest.mark.parametrize("fraction", [0.5, 0.97])
def test_a_file_cut_mid_message_is_read_up_to_the_cut(tmp_path: Path, fraction: float) -> None:
    path = _full_recording(tmp_path)
    whole = open_recording(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(fraction * len(data))])
    with warnings.catch_warnings(), pytest.raises(RuntimeError):  # really torn: Rerun's
        warnings.simplefilter("ignore")                             # reader refuses it all
        list(RrdReader(cut).stream())
    with pytest.warns(RuntimeWarning, match="ends inside a message"):
        torn = open_recording(cut)
    assert torn.salvaged and not whole.salvaged
    assert torn.recording_id == whole.recording_id == "torn-seq"
    assert torn.properties() == whole.properties()
    kept = set(torn.entities())
    assert kept < set(whole.entities())  # something before the cut, not everything
    assert "/frames/raw" in kept
    for entity in kept & {"/frames/raw", "/frames/noise_mask", "/frames/denoised",
                          "/frames/segmented"}:
        back, truth = torn.cube(entity), whole.cube(entity)
        assert back.dtype == truth.dtype and np.array_equal(back, truth), entity


def test_a_file_with_no_complete_message_is_a_clear_error(tmp_path: Path) -> None:
    path = _full_recording(tmp_path)
    cut = tmp_path / "header-only.rrd"
    cut.write_bytes(path.read_bytes()[:5])
    with pytest.raises(ValueError, match="header-only.rrd: not a readable Rerun recording"):
        open_recording(cut)

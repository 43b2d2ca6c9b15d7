"""viz: a recorder killed mid-sequence leaves no ``<seqid>.rrd``, only a temp file readers skip."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from viz import summarize
from viz.readers import Recording
from viz.summary_table import recording_paths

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

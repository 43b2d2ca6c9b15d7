"""viz: a recorder killed mid-sequence leaves no ``<seqid>.rrd``, only a temp file readers skip."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("rerun")

from viz import summarize  # noqa: E402
from viz.readers import Recording, recording_paths  # noqa: E402

SCRIPT = textwrap.dedent(
    """
    import sys, time
    import viz
    from viz.synthetic import simulated_sequence

    seq = simulated_sequence("killed-seq")
    rec = viz.make_recorder("full", sys.argv[1])
    rec.begin(seq, None)
    rec.stage("raw", frames=seq.frames, times=seq.times)
    rec.log("about to hang inside a stage")
    rec._writer.rec.flush()        # make sure some chunks reached the temp file
    print("inside stage", flush=True)
    time.sleep(60)                  # the parent kills us here
    """
)


def test_sigkill_mid_sequence_leaves_only_the_temp_file(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "inside stage", line
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed-seq.rrd").exists()
    (tmp,) = tmp_path.glob(".killed-seq.rrd.*.tmp")
    assert f"-{proc.pid}-" in tmp.name and tmp.stat().st_size > 0
    # Readers and summaries never pick the temp file up ...
    assert recording_paths(tmp_path) == []
    assert summarize(tmp_path).empty
    # ... yet an analyst can still salvage the chunks written before the crash.
    assert "/frames/raw" in Recording(tmp).entities()

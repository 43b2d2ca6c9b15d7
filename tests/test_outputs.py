"""giirs.outputs: safe names, writer-unique temporaries, atomic writes, stale-temporary cleanup."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from giirs.outputs import (
    STALE_AFTER_S,
    OutputFolderError,
    atomic_write,
    is_temporary,
    prepare_output_folder,
    remove_stale_temporaries,
    safe_name,
    temporary_path,
    write_text,
)


@pytest.mark.parametrize(("raw", "safe"), [
    ("seq-001", "seq-001"),
    ("../x", "_x"),
    ("/etc/passwd", "_etc_passwd"),
    ("..", "sequence"),
    ("", "sequence"),
    (".hidden", "hidden"),
    ("a b\tc\nd", "a_b_c_d"),
    ("C:\\win\\path", "C_win_path"),
    ("2017-06-01T00:00 +08", "2017-06-01T00_00_+08"),
])
def test_safe_name_gives_one_harmless_component(raw: str, safe: str) -> None:
    assert safe_name(raw) == safe
    assert Path(safe).name == safe and not safe.startswith(".")


def test_safe_name_is_capped_in_length() -> None:
    assert len(safe_name("x" * 1000)) <= 120


def test_temporaries_are_hidden_unique_and_beside_the_final_file(tmp_path: Path) -> None:
    final = tmp_path / "s.result.json"
    a, b = temporary_path(final), temporary_path(final)
    assert a != b and a.parent == b.parent == tmp_path
    assert is_temporary(a) and not is_temporary(final)
    assert a.name.startswith(".s.result.json.") and f"-{os.getpid()}-" in a.name


def test_atomic_write_keeps_the_old_file_when_the_writer_fails(tmp_path: Path) -> None:
    final = write_text(tmp_path / "r.json", "old\n")

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(final, broken)
    assert final.read_text() == "old\n"
    assert list(tmp_path.iterdir()) == [final]


def test_stale_temporaries_of_dead_writers_are_removed_live_ones_kept(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    live = temporary_path(tmp_path / "live.rrd")
    live.write_bytes(b"RRF2")
    dead_tmp = tmp_path / live.name.replace(f"-{os.getpid()}-", f"-{dead.stdout.strip()}-")
    dead_tmp.write_bytes(b"RRF2")
    assert dead_tmp != live
    other_host_new = tmp_path / ".a.rrd.otherhost-1-ab.tmp"
    other_host_old = tmp_path / ".b.rrd.otherhost-1-ab.tmp"
    legacy_old = tmp_path / ".c.rrd.tmp"
    for p in (other_host_new, other_host_old, legacy_old):
        p.write_bytes(b"x")
    old = time.time() - STALE_AFTER_S - 60
    for p in (other_host_old, legacy_old):
        os.utime(p, (old, old))
    (tmp_path / "done.rrd").write_bytes(b"RRF2")
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(removed) == sorted([dead_tmp, other_host_old, legacy_old])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live.name, other_host_new.name, "done.rrd"])
    assert remove_stale_temporaries(tmp_path / "missing") == []


def test_output_folder_problems_are_one_line_errors(tmp_path: Path) -> None:
    made = prepare_output_folder(tmp_path / "a" / "b")
    assert made.is_dir() and list(made.iterdir()) == []
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(OutputFolderError, match="is a file") as exc:
        prepare_output_folder(afile)
    assert str(afile) in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(OutputFolderError, match="cannot create"):
        prepare_output_folder(afile / "below")

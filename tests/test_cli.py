"""The giirs command line: process and demo on real sequence files."""

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pandas as pd
import pytest

from giirs.cli import main
from giirs.outputs import temporary_path

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ("simulate", "process", "reproduce", "demo", "view"):
        assert name in out


def test_process_writes_result_records(tmp_path, capsys):
    code = main(["process", str(SAMPLE / "bright_single.fits"), str(SAMPLE / "empty.fits"),
                 "--out", str(tmp_path), "--record", "off", "--workers", "1", "--no-progress"])
    assert code == 0
    ok = json.loads((tmp_path / "bright_single.result.json").read_text())
    assert ok["status"] == "ok" and ok["target"] == 0 and len(ok["stars"]) == 1
    empty = json.loads((tmp_path / "empty.result.json").read_text())
    assert empty["status"] == "no_star" and empty["stars"] == []
    table = pd.read_csv(tmp_path / "results.csv")
    assert sorted(table["status"]) == ["no_star", "ok"]
    assert "bright_single" in capsys.readouterr().out


def test_bad_file_writes_nothing_and_fails(tmp_path, capsys):
    broken = tmp_path / "in" / "broken.fits"
    broken.parent.mkdir()
    data = (SAMPLE / "bright_single.fits").read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the truncation before failing
        code = main(["process", str(broken.parent), "--out", str(out), "--record", "off",
                     "--workers", "1", "--no-progress"])
    assert code == 1
    assert not list(out.glob("*.result.json"))
    err = capsys.readouterr().err
    assert "broken.fits" in err and "invalid" in err
    table = pd.read_csv(out / "results.csv")
    assert list(table["status"]) == ["invalid"]


def test_missing_input_is_a_usage_error(tmp_path, capsys):
    assert main(["process", str(tmp_path / "nope.fits"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_demo_compares_with_truth(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for name in ("bright_single", "two_stars"):
        shutil.copy(SAMPLE / f"{name}.fits", data)
        shutil.copy(SAMPLE / f"{name}.truth.json", data)
    code = main(["demo", "--data", str(data), "--out", str(tmp_path / "out"), "--record", "off",
                 "--workers", "1", "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "centroid error" in out
    line = next(ln for ln in out.splitlines() if "bright_single" in ln and " error " in ln)
    assert float(line.split("error")[1].split()[0]) < 0.01


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder no file can be created in, even by root (who ignores permission bits)."""
    if os.geteuid() != 0:
        folder = tmp_path / "locked"
        folder.mkdir()
        folder.chmod(0o500)
        return folder
    for candidate in (Path("/sys"), Path("/proc")):  # kernel file systems refuse new files
        probe = candidate / ".giirs-write-check"
        try:
            probe.touch()
        except OSError:
            return candidate
        probe.unlink()
    pytest.skip("no folder here refuses writes to root")


@pytest.mark.parametrize("argv", [
    ["process", str(SAMPLE / "bright_single.fits"), "--record", "off", "--no-progress"],
    ["simulate", "single"],
    ["simulate", "--sample-data"],
    ["reproduce", "table2", "--no-progress"],
    ["demo", "--data", str(SAMPLE), "--record", "off", "--no-progress"],
], ids=["process", "simulate", "sample-data", "reproduce", "demo"])
@pytest.mark.parametrize("kind", ["file", "below-a-file", "not-writable"])
def test_an_unusable_output_folder_is_one_line_and_exit_2(tmp_path, capsys, argv, kind):
    afile = tmp_path / "taken"
    afile.write_text("x")
    folder = {"file": afile, "below-a-file": afile / "sub",
              "not-writable": _unwritable_folder(tmp_path)}[kind]
    argv = [*argv, str(folder)] if argv[-1] == "--sample-data" else [*argv, "--out", str(folder)]
    before = sorted(tmp_path.rglob("*"))
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"giirs {argv[0]}: {folder}: "), captured.err
    assert {"file": "is a file", "below-a-file": "cannot create",
            "not-writable": "not writable"}[kind] in lines[0]
    assert captured.out == "" and sorted(tmp_path.rglob("*")) == before  # no work was done


def test_a_batch_removes_the_temporaries_of_dead_writers(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    dead_pid = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout.strip()
    live = temporary_path(out / "a.result.json")  # this process: a live writer
    dead = live.with_name(live.name.replace(f"-{os.getpid()}-", f"-{dead_pid}-"))
    for p in (live, dead):
        p.write_text("{")
    code = main(["process", str(SAMPLE / "empty.fits"), "--out", str(out), "--record", "off",
                 "--workers", "1", "--no-progress"])
    assert code == 0
    assert live.exists() and not dead.exists()
    assert (out / "empty.result.json").exists()

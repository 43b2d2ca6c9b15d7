"""viz: ``giirs view`` serves the web viewer over HTTP on the loopback interface."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import urllib.request
from pathlib import Path

from viz import make_recorder
from viz.synthetic import drive, simulated_sequence
from viz.view import viewer_url

# Runs the ``view`` sub-command exactly as ``giirs view`` does, without importing the other
# command modules (some may not exist yet in a partial checkout).
RUNNER = textwrap.dedent(
    """
    import argparse, sys
    from giirs.commands import view
    parser = argparse.ArgumentParser(prog="giirs")
    view.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(sys.argv[1:])
    sys.exit(args.func(args))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_command_is_registered() -> None:
    from giirs.cli import COMMAND_MODULES

    assert "giirs.commands.view" in COMMAND_MODULES


def test_giirs_view_serves_the_viewer_on_loopback(tmp_path: Path) -> None:
    rec = make_recorder("summary", tmp_path)
    drive(rec, simulated_sequence("view-seq"))
    port, web_port = _free_port(), _free_port()
    log = (tmp_path / "rerun.log").open("w")  # the rerun binary's own chatter
    proc = subprocess.Popen(
        [sys.executable, "-c", RUNNER, "view", str(rec.path), "--port", str(port),
         "--web-port", str(web_port)],
        stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        printed = proc.stdout.readline() + proc.stdout.readline()
        assert f"127.0.0.1:{web_port}" in printed, printed
        assert "renderer=webgl" in printed
        url = next(w for w in printed.split() if w.startswith("http://"))
        assert url == viewer_url(port, web_port)
        with urllib.request.urlopen(url, timeout=10) as r:  # up before the URL was printed
            assert r.status == 200
            html = r.read()
        assert b"<html" in html.lower() and b"rerun" in html.lower()
        # The viewer is bound to loopback only, never to every interface.
        out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout \
            if _has("ss") else ""
        for line in out.splitlines():
            if f":{web_port} " in line or f":{port} " in line:
                assert "127.0.0.1" in line, line
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()
        log.close()


def _has(tool: str) -> bool:
    import shutil

    return shutil.which(tool) is not None


def test_viewer_url_points_at_the_grpc_proxy() -> None:
    url = viewer_url(9877, 9090)
    assert url.startswith("http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9877")
    assert url.endswith("&renderer=webgl")


def _run_view(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", RUNNER, "view", *args], capture_output=True,
                          text=True, timeout=60)


def test_a_file_that_is_not_a_recording_is_refused_before_serving(tmp_path: Path) -> None:
    bad = tmp_path / "notes.rrd"
    bad.write_text("not a recording")
    port, web_port = _free_port(), _free_port()
    done = _run_view(str(bad), "--port", str(port), "--web-port", str(web_port))
    assert done.returncode == 2
    assert str(bad) in done.stderr and "not a readable" in done.stderr
    assert "serving" not in done.stdout
    for p in (port, web_port):  # nothing was started on either port
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", p)) != 0
    missing = _run_view(str(tmp_path / "gone.rrd"))
    assert missing.returncode == 2 and "gone.rrd" in missing.stderr


def test_a_port_in_use_is_refused_before_serving(tmp_path: Path) -> None:
    rec = make_recorder("summary", tmp_path)
    drive(rec, simulated_sequence("busy-seq"))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        done = _run_view(str(rec.path), "--port", str(_free_port()), "--web-port", str(taken))
    assert done.returncode == 2
    assert f"port {taken}" in done.stderr and "in use" in done.stderr
    assert "serving" not in done.stdout

"""Serve recordings to the Rerun web viewer on the loopback interface (no desktop needed).

``giirs view FILE.rrd`` runs the ``rerun`` binary bundled with rerun-sdk as
``rerun --serve-web FILES --bind 127.0.0.1 --port P --web-viewer-port W``: the CLI variant
takes a bind address, whereas ``RecordingStream.serve_grpc`` and ``rr.serve_web_viewer``
always listen on 0.0.0.0, which would expose the recordings to the whole network.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable
from pathlib import Path

__all__ = ["ViewError", "check_ports", "check_recordings", "rerun_binary", "viewer_url",
           "serve", "wait_until_serving"]

HOST = "127.0.0.1"

#: Exit status of ``giirs view`` for a bad file or a busy port (a usage error, like argparse's).
EXIT_USAGE = 2


class ViewError(ValueError):
    """A recording that cannot be served, or a port that cannot be bound; names which."""


def check_recordings(paths: Iterable[str | os.PathLike[str]]) -> None:
    """Refuse what is not a readable giirs recording, before anything is served.

    Each file is opened with :class:`viz.readers.Recording`, reading only its summary: the
    footer (or, without one, the chunk stream) must decode. A file cut mid-message is accepted
    (the viewer shows what was written before the cut).

    Raises
    ------
    ViewError
        Naming the first file that is missing or not a readable Rerun recording.
    """
    import warnings

    from viz.readers import Recording

    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise ViewError(f"{path}: no such recording")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # salvaged: still viewable
                Recording(path, contents="/summary/**")
        except (OSError, ValueError, RuntimeError) as exc:
            raise ViewError(f"{path}: not a readable Rerun recording ({exc})") from exc


def check_ports(*ports: int) -> None:
    """Refuse ports that another process already listens on (or that cannot be bound).

    Binding each port on 127.0.0.1 for a moment is the test the server itself will face;
    without it, a viewer already running on the web port would answer the readiness probe
    and ``giirs view`` would print a URL served by someone else.

    Raises
    ------
    ViewError
        Naming the first port in use.
    """
    import socket

    if len(set(ports)) != len(ports):
        raise ViewError(f"the gRPC and web-viewer ports must differ, got {ports}")
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            # As a server binds (SO_REUSEADDR): a port left in TIME_WAIT by a viewer that
            # just stopped is free, one that something listens on is not.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((HOST, int(port)))
            except OSError as exc:
                raise ViewError(f"port {port} on {HOST} is in use ({exc.strerror})") from exc


def rerun_binary() -> str:
    """Path of the ``rerun`` executable shipped inside the rerun-sdk wheel (``rerun_cli``).

    Returns
    -------
    str
    """
    import rerun_cli

    return os.environ.get("RERUN_CLI_PATH") or str(Path(rerun_cli.__file__).with_name("rerun"))


def viewer_url(port: int, web_port: int, *, webgl: bool = True) -> str:
    """The URL that opens the web viewer connected to the served recordings.

    Parameters
    ----------
    port : int
        gRPC port of the recording server.
    web_port : int
        HTTP port of the web viewer.
    webgl : bool
        Append ``&renderer=webgl``: software-rendered browsers (SwiftShader, headless
        Chromium) crash on the default WebGPU path.

    Returns
    -------
    str
    """
    grpc = urllib.parse.quote(f"rerun+http://{HOST}:{port}/proxy", safe="")
    return f"http://{HOST}:{web_port}/?url={grpc}" + ("&renderer=webgl" if webgl else "")


def serve(paths: Iterable[str | os.PathLike[str]], *, port: int = 9877, web_port: int = 9090,
          memory_limit: str = "1GiB") -> subprocess.Popen[bytes]:
    """Start the web viewer and its recording server for ``paths`` on 127.0.0.1.

    Parameters
    ----------
    paths : iterable of path-like
        ``.rrd`` files (they must exist).
    port, web_port : int
        gRPC and HTTP ports (both bound to 127.0.0.1 only).
    memory_limit : str
        ``--server-memory-limit`` of the gRPC server.

    Returns
    -------
    subprocess.Popen
        The running ``rerun`` process; terminate it to stop serving.

    Raises
    ------
    FileNotFoundError
        If a path does not exist.
    """
    files = [str(Path(p)) for p in paths]
    for f in files:
        if not Path(f).is_file():
            raise FileNotFoundError(f"{f}: no such recording")
    cmd = [rerun_binary(), "--serve-web", *files, "--bind", HOST, "--port", str(port),
           "--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)


def _die_with_parent() -> None:
    """In the child, before exec: ask Linux to SIGTERM it when its parent dies.

    Without this a ``giirs view`` that is itself killed would leave the server running.
    Elsewhere it is a no-op.
    """
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))


def wait_until_serving(web_port: int, timeout: float = 30.0,
                       proc: subprocess.Popen[bytes] | None = None,
                       url: str | None = None) -> bool:
    """Poll the viewer until ``url`` (default: its root page) answers with HTTP 200.

    Parameters
    ----------
    web_port : int
        HTTP port of the web viewer.
    timeout : float
        Seconds to wait.
    proc : subprocess.Popen, optional
        Stop waiting early if this process exits.
    url : str, optional
        The URL to probe (``giirs view`` probes the one it is about to print).

    Returns
    -------
    bool
        True once the URL returned 200 (and ``proc``, if given, is still running).
    """
    url = url or f"http://{HOST}:{web_port}/"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            return False
        try:
            with urllib.request.urlopen(url, timeout=2) as resp:
                if resp.status == 200:
                    return proc is None or proc.poll() is None
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            time.sleep(0.2)
    return False


def _accepts_connections(port: int, proc: subprocess.Popen[bytes], timeout: float = 10.0
                         ) -> bool:
    """True once the recording server's gRPC port takes a TCP connection (``proc`` alive)."""
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with socket.create_connection((HOST, port), timeout=1):
                return proc.poll() is None
        except OSError:
            time.sleep(0.1)
    return False


def _interrupt(signum: int, frame: object) -> None:
    """Signal handler: stop like Ctrl-C."""
    raise KeyboardInterrupt


def main(paths: list[str], port: int = 9877, web_port: int = 9090) -> int:
    """Serve until Ctrl-C (or SIGTERM); print the URL once the viewer answers.

    Parameters
    ----------
    paths : list of str
        Recordings to serve.
    port, web_port : int
        gRPC and HTTP ports on 127.0.0.1.

    Returns
    -------
    int
        Exit code: 0 after Ctrl-C or SIGTERM; 2 (before anything is served or printed on
        stdout) when a file is not a readable recording or a port is in use; 1 when the
        viewer does not come up.
    """
    import signal

    try:
        check_recordings(paths)
        check_ports(port, web_port)
    except ViewError as exc:
        print(f"giirs view: {exc}", file=sys.stderr)
        return EXIT_USAGE
    # SIGTERM would otherwise end Python without running ``finally``: turn it into the same
    # clean stop as Ctrl-C so that the rerun server is terminated too.
    signal.signal(signal.SIGTERM, _interrupt)
    proc = serve(paths, port=port, web_port=web_port)
    try:
        url = viewer_url(port, web_port)
        if not (wait_until_serving(web_port, proc=proc, url=url)
                and _accepts_connections(port, proc)):
            print(f"giirs view: the viewer did not start on {HOST}:{web_port} (web) and "
                  f"{HOST}:{port} (gRPC)", file=sys.stderr)
            proc.terminate()
            return 1
        print(f"serving {len(paths)} recording(s); open\n  {url}\n"
              "(drop '&renderer=webgl' on a GPU browser; Ctrl-C stops)", flush=True)
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()

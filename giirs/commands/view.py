"""``giirs view FILE.rrd [...]``: serve recordings to the Rerun web viewer on 127.0.0.1."""

from __future__ import annotations

import argparse
from pathlib import Path

from giirs.commands.options import add_command


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "view", run,
        help="serve .rrd recordings to the web viewer on 127.0.0.1 (no desktop needed)",
        description="Serve Rerun recordings of giirs sequences to the Rerun web viewer, on the "
        "loopback interface only, and print the URL to open. Runs until Ctrl-C. Exit status 2, "
        "before anything is served, when a file is not a readable recording or a port is in "
        "use. Through an "
        "SSH session, forward both ports (ssh -L W:127.0.0.1:W -L P:127.0.0.1:P).",
    )
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.rrd", help="recordings")
    p.add_argument("--port", type=int, default=9877,
                   help="gRPC port of the recording server (default 9877)")
    p.add_argument("--web-port", type=int, default=9090,
                   help="HTTP port of the web viewer (default 9090)")


def run(args: argparse.Namespace) -> int:
    from viz.view import main

    return main([str(f) for f in args.files], port=args.port, web_port=args.web_port)

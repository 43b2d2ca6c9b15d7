"""The ``giirs`` command line: one sub-command per module in ``giirs.commands``.

Each command module defines ``register(subparsers)``, which adds its parser and sets
``func`` to the function that runs it (returning an exit code; shared pieces are in
``giirs.commands.options``). Command modules import heavy dependencies inside their run
function, so ``giirs --help`` stays fast.

Exit codes: 0 success; 1 some input was invalid or some sequence ended in error (``process``,
``demo``); 2 a usage error: bad options (argparse), no input, or an output folder that is a
file or not writable (one line on standard error naming it); 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from giirs import __version__
from giirs.outputs import OutputFolderError

#: Command modules, in the order ``giirs --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "giirs.commands.simulate",
    "giirs.commands.process",
    "giirs.commands.calibrate",
    "giirs.commands.reproduce",
    "giirs.commands.demo",
    "giirs.commands.view",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="giirs",
        description="Star sensing for GIIRS on Fengyun-4A: simulate, process, reproduce, view.",
    )
    parser.add_argument("--version", action="version", version=f"giirs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except OutputFolderError as exc:
        print(f"giirs {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

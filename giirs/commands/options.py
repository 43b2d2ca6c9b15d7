"""Pieces the ``giirs`` commands share: adding a command, the sequence inputs, the ``--out`` and
``--no-progress`` options, and argument types that check their values (argparse errors, exit
code 2).

A command that writes checks its ``--out`` folder with ``giirs.outputs.prepare_output_folder``
before any work; ``giirs.cli`` turns its ``OutputFolderError`` into one line and exit code 2.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "add_command",
    "add_inputs",
    "find_inputs",
    "add_out_option",
    "add_progress_option",
    "argument_type",
    "count",
    "finite",
    "non_negative",
    "positive_int",
]

T = TypeVar("T")


def add_command(
    sub: argparse._SubParsersAction, name: str, run: Callable[[argparse.Namespace], int], *,
    help: str, description: str, **kwargs: Any,
) -> argparse.ArgumentParser:
    """Add sub-command ``name`` whose ``run(args)`` returns the exit code; return its parser."""
    parser = sub.add_parser(name, help=help, description=description, **kwargs)
    parser.set_defaults(func=run)
    return parser


def add_inputs(parser: argparse.ArgumentParser) -> None:
    """The sequence inputs of a command that reads many (``giirs.batch.find_sequences``): files,
    folders, quoted glob patterns, ``-r`` and ``--files-from``."""
    from giirs.sequence import SEQUENCE_SUFFIXES

    parser.add_argument("inputs", nargs="*", type=Path, metavar="SEQ",
                        help=f"sequence files ({', '.join(SEQUENCE_SUFFIXES)}), folders of them, "
                             "or quoted glob patterns ('data/2026-*/*.fits', ** for any depth)")
    parser.add_argument("-r", "--recursive", action="store_true",
                        help="search the folders given at every depth")
    parser.add_argument("--files-from", type=Path, action="append", default=[], metavar="LIST",
                        help="a text file naming one input per line (relative to its folder; "
                             "# comments); may be repeated")


def find_inputs(args: argparse.Namespace, command: str) -> list[Path] | None:
    """The sequence files named by :func:`add_inputs`'s arguments, or None after printing why
    they cannot be listed (a missing file or list, an unreadable list) as ``giirs COMMAND: ...``
    on standard error (the caller exits 2)."""
    import sys

    from giirs.batch import find_sequences

    try:
        return find_sequences(args.inputs, recursive=args.recursive, list_files=args.files_from)
    except (FileNotFoundError, UnicodeDecodeError) as exc:
        print(f"giirs {command}: {exc}", file=sys.stderr)
        return None


def add_out_option(parser: argparse.ArgumentParser, default: str, what: str) -> None:
    """``--out DIR``: the folder the command writes ``what`` into."""
    parser.add_argument("--out", type=Path, default=Path(default), metavar="DIR",
                        help=f"folder for {what} (default {default})")


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bar on standard error."""
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def argument_type(
    convert: Callable[[str], T], what: str, check: Callable[[T], bool] = lambda value: True,
    need: str = "",
) -> Callable[[str], T]:
    """An argparse ``type=``: ``convert`` the text (``ValueError``: not ``what``), then require
    ``check`` of the value (else it must be ``need``); the error quotes the text."""

    def parse(text: str) -> T:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if not check(value):
            raise argparse.ArgumentTypeError(f"must be {need}, got {text!r}")
        return value

    return parse


finite = argument_type(float, "a number", math.isfinite, "finite")
non_negative = argument_type(float, "a number", lambda v: math.isfinite(v) and v >= 0,
                             "finite and >= 0")
count = argument_type(int, "an integer", lambda v: v >= 0, ">= 0")
positive_int = argument_type(int, "an integer", lambda v: v >= 1, ">= 1")

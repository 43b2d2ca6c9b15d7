"""The inputs of a batch: files, folders (recursive on request), glob patterns and list files.

A file named directly is taken whatever its name; in a folder, the files whose names end in
one of ``giirs.sequence.SEQUENCE_SUFFIXES`` are taken, hidden files and folders (writers'
temporaries, a batch's ``.giirs`` state) left out. A pattern (``*``, ``?``, ``[``) that is not
itself an existing path is expanded by :func:`glob.glob` (``**`` matches folders at any
depth), so a quoted pattern works where the shell's expansion would exceed its limits. Each
file is taken once, however many inputs name it.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from giirs.sequence import is_sequence_file

__all__ = ["find_sequences", "read_list_file"]

_GLOB_CHARS = frozenset("*?[")


def _hidden(path: Path, root: Path) -> bool:
    return any(part.startswith(".") for part in path.relative_to(root).parts)


def _folder(folder: Path, recursive: bool) -> Iterator[Path]:
    found = folder.rglob("*") if recursive else folder.iterdir()
    yield from sorted(p for p in found if p.is_file() and not _hidden(p, folder)
                      and is_sequence_file(p))


def read_list_file(path: str | os.PathLike[str]) -> list[Path]:
    """The paths listed in a text file, one per line (blank lines and ``#`` comments skipped).

    Relative paths are taken relative to the list file's folder.

    Raises
    ------
    FileNotFoundError
        When the list file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such list file")
    listed = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            listed.append(path.parent / line)
    return listed


def find_sequences(inputs: Iterable[str | os.PathLike[str]], *, recursive: bool = False,
                   list_files: Iterable[str | os.PathLike[str]] = ()) -> list[Path]:
    """Expand files, folders, patterns and list files into the sequence files to process.

    Parameters
    ----------
    inputs : iterable of path-like
        Files, folders or glob patterns.
    recursive : bool
        Search folders at every depth (default: their own files only).
    list_files : iterable of path-like
        Text files listing more inputs (:func:`read_list_file`), expanded like ``inputs``.

    Returns
    -------
    list of Path
        In the order given (a folder's or pattern's files sorted), each file once.

    Raises
    ------
    FileNotFoundError
        For an input that does not exist or a pattern that matches nothing.
    """
    items = [Path(i) for i in inputs]
    for listed in list_files:
        items += read_list_file(listed)
    found: list[Path] = []
    seen: set[str] = set()

    def add(path: Path) -> None:
        key = str(path.resolve())
        if key not in seen:
            seen.add(key)
            found.append(path)

    for path in items:
        if path.is_dir():
            for p in _folder(path, recursive):
                add(p)
        elif path.exists():
            add(path)
        elif _GLOB_CHARS & set(str(path)):
            matches = sorted(glob.glob(str(path), recursive=True))
            if not matches:
                raise FileNotFoundError(f"{path}: no file matches the pattern")
            for m in map(Path, matches):
                if m.is_dir():
                    for p in _folder(m, recursive):
                        add(p)
                elif m.is_file():
                    add(m)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    return found

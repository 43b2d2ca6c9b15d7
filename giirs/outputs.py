"""Writing outputs safely: names from sequence ids, writer-unique temporaries, atomic renames.

Every file giirs writes (result records, tables, recordings, sequences, truth sidecars) appears
under its final name only when it is complete. It is first written to a hidden temporary in
the same folder, named for its writer (host, process and a random token, so that two writers
never share one), and then renamed into place: ``os.replace`` within one file system is atomic,
so a reader sees the old file or the new one, never half of one. A writer killed midway leaves
only its temporary, which :func:`remove_stale_temporaries` deletes on a later run into the same
folder once that writer is known to be gone.

Names that come from input files (a SEQID) are data: :func:`safe_name` turns them into one
path component that cannot climb out of, or hide in, the output folder.
"""

from __future__ import annotations

import functools
import os
import re
import secrets
import socket
import time
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "OutputFolderError",
    "TEMPORARY_SUFFIX",
    "atomic_write",
    "is_temporary",
    "prepare_output_folder",
    "remove_stale_temporaries",
    "safe_name",
    "temporary_path",
    "write_text",
]

TEMPORARY_SUFFIX = ".tmp"
# Another host's temporary cannot be checked for a live writer; no single output takes more
# than minutes to write, so one this old was abandoned.
STALE_AFTER_S = 6 * 3600.0
# Well below the 255-byte file-name limit of common file systems, leaving room for suffixes
# such as ".result.json" and for a temporary's writer tag.
MAX_NAME_CHARS = 120

_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")
_TEMPORARY = re.compile(r"^\.(?P<final>.+)\.(?P<host>[A-Za-z0-9_-]+)-(?P<pid>\d+)-[0-9a-f]+\.tmp$")


class OutputFolderError(ValueError):
    """An output folder that cannot be used (a file, not writable, not creatable)."""


def safe_name(text: str, fallback: str = "sequence") -> str:
    """One safe path component made from an untrusted name (a SEQID, a file stem).

    Parameters
    ----------
    text : str
        The name as read from outside.
    fallback : str
        Used when nothing of ``text`` survives.

    Returns
    -------
    str
        Letters, digits and ``._+-`` only (every other run of characters becomes ``_``), no
        leading dot (no hidden files, no ``..``), at most :data:`MAX_NAME_CHARS` characters.
        ``"../x"`` gives ``"_x"``, ``"/etc/passwd"`` gives ``"_etc_passwd"``.
    """
    name = _UNSAFE.sub("_", str(text)).lstrip(".")[:MAX_NAME_CHARS]
    return name if name.strip("_") else fallback


@functools.cache
def _host_tag() -> str:
    return _UNSAFE.sub("_", socket.gethostname()).replace(".", "_").replace("-", "_") or "host"


def temporary_path(final: str | os.PathLike[str]) -> Path:
    """The temporary name a writer uses for ``final`` before renaming it into place.

    Parameters
    ----------
    final : path-like
        The file's final path.

    Returns
    -------
    Path
        ``<folder>/.<name>.<host>-<pid>-<token>.tmp``: hidden, in the same folder (so the rename
        is atomic), unique to this writer and this call.
    """
    final = Path(final)
    tag = f"{_host_tag()}-{os.getpid()}-{secrets.token_hex(4)}"
    return final.with_name(f".{final.name}.{tag}{TEMPORARY_SUFFIX}")


def is_temporary(path: str | os.PathLike[str]) -> bool:
    """True for a writer's temporary (hidden and ending in ``.tmp``): readers skip these."""
    name = Path(path).name
    return name.startswith(".") and name.endswith(TEMPORARY_SUFFIX)


def atomic_write(final: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Write a file through a temporary and rename it into place.

    Parameters
    ----------
    final : path-like
        Destination; its folder must exist.
    write : callable
        ``write(tmp)`` creates the file at ``tmp``.

    Returns
    -------
    Path
        ``final``. On any exception the temporary is removed and the exception propagates;
        an existing ``final`` is then left as it was.
    """
    final = Path(final)
    tmp = temporary_path(final)
    try:
        write(tmp)
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return final


def write_text(final: str | os.PathLike[str], text: str) -> Path:
    """:func:`atomic_write` of a UTF-8 text file (created with the usual umask permissions)."""

    def write(tmp: Path) -> None:
        with open(tmp, "x", encoding="utf-8") as fh:
            fh.write(text)

    return atomic_write(final, write)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporaries of writers that are gone; leave those of live writers alone.

    A temporary of this host is stale when its process no longer exists; one of another host
    (a shared folder of a cluster) when it is older than :data:`STALE_AFTER_S`; one in an
    older naming scheme (no writer tag) likewise by age.

    Parameters
    ----------
    folder : path-like
        Output folder (not searched recursively). A missing folder has nothing to clean.

    Returns
    -------
    list of Path
        The files removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    now = time.time()
    for path in folder.iterdir():
        if not is_temporary(path) or not path.is_file():
            continue
        match = _TEMPORARY.match(path.name)
        try:
            if match and match["host"] == _host_tag():
                stale = not _process_alive(int(match["pid"]))
            else:
                stale = now - path.stat().st_mtime > STALE_AFTER_S
            if stale:
                path.unlink()
                removed.append(path)
        except FileNotFoundError:  # its writer renamed or removed it meanwhile
            continue
    return removed


def prepare_output_folder(folder: str | os.PathLike[str]) -> Path:
    """Create an output folder if needed and check that files can be written into it.

    Parameters
    ----------
    folder : path-like

    Returns
    -------
    Path

    Raises
    ------
    OutputFolderError
        One line naming the folder and the problem: it is a file, it cannot be created, or it
        is not writable.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputFolderError(f"{folder}: output folder is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputFolderError(f"{folder}: cannot create the output folder "
                                f"({exc.strerror or exc})") from exc
    probe = temporary_path(folder / "write-check")
    try:  # a real write: permissions, read-only mounts and quotas all show here
        probe.touch(exist_ok=False)
    except OSError as exc:
        raise OutputFolderError(f"{folder}: output folder is not writable "
                                f"({exc.strerror or exc})") from exc
    probe.unlink(missing_ok=True)
    return folder

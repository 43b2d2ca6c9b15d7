"""Output names of a batch: one safe, stable name per input file, distinct for every input.

A sequence's outputs (``<name>.result.json``, ``<name>.rrd``) are named from its SEQID made
one safe path component (:func:`giirs.outputs.safe_name`), so nothing read from a file
chooses a folder. Two inputs may carry one SEQID (or two SEQIDs may sanitise to one name);
each input then needs its own name, and the same one on every rerun, or resume would mistake
one input's result for another's.

A name is *claimed* for an input in the output folder: ``<out>/.giirs/names/<name>`` holds the
input's key (its resolved path), created atomically and only if absent (a hard link of a
complete temporary: two writers racing for one name cannot both win, and a reader never sees
a claim without its key). The first input to claim a name keeps it; any other input gets
``<name>-<hash>``, where the hash is of its own key, so it too is the same on every run into
the folder, and the batch warns. Claims live as long as the folder, so reruns, concurrent
batches and workers on other hosts all see the same assignment.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

from giirs.outputs import MAX_NAME_CHARS, safe_name, temporary_path

__all__ = ["NameClaim", "claim_name", "input_key", "names_folder"]

#: Bookkeeping folder of a batch inside its output folder (claims, table parts, the lock).
STATE_FOLDER = ".giirs"
#: Hex digits of an input's key hash added to a name another input holds: 2^-40 odds that
#: two inputs of one name also share these, and then more digits are taken.
HASH_DIGITS = 10


@dataclasses.dataclass(frozen=True)
class NameClaim:
    """The output name of one input.

    Attributes
    ----------
    name : str
        One safe path component: outputs are ``<name>.result.json`` and ``<name>.rrd``.
    taken_by : str or None
        When the plain name of the SEQID was already held by another input, that input's key
        (the batch warns); None otherwise.
    """

    name: str
    taken_by: str | None = None


def input_key(path: str | os.PathLike[str]) -> str:
    """The identity of an input file across runs and hosts: its resolved absolute path."""
    return str(Path(path).resolve())


def names_folder(out_dir: str | os.PathLike[str]) -> Path:
    """``<out_dir>/.giirs/names``: one claim file per output name."""
    return Path(out_dir) / STATE_FOLDER / "names"


def _claim(folder: Path, name: str, key: str) -> str | None:
    """Claim ``name`` for ``key``; return None when it is ours now, else the key holding it."""
    claim = folder / name
    try:  # the common case on a rerun: the claim exists already
        holder = claim.read_text(encoding="utf-8")
        return None if holder == key else holder
    except FileNotFoundError:
        pass
    tmp = temporary_path(claim)
    try:
        tmp.write_text(key, encoding="utf-8")
        try:
            os.link(tmp, claim)  # creates the claim only if no one has: atomic, no overwrite
            return None
        except FileExistsError:
            holder = claim.read_text(encoding="utf-8")
            return None if holder == key else holder
    finally:
        tmp.unlink(missing_ok=True)


def claim_name(out_dir: str | os.PathLike[str], seq_id: str, key: str) -> NameClaim:
    """The output name of the input ``key`` whose SEQID is ``seq_id``, claimed in ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        The batch's output folder (the claims go to :func:`names_folder`).
    seq_id : str
        The sequence's SEQID (or file stem), untrusted.
    key : str
        The input's identity (:func:`input_key`).

    Returns
    -------
    NameClaim
        ``safe_name(seq_id)`` if free or already this input's; otherwise
        ``<that>-<hash of key>``, with ``taken_by`` naming the input that holds the plain name.
    """
    folder = names_folder(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    base = safe_name(seq_id)
    holder = _claim(folder, base, key)
    if holder is None:
        return NameClaim(base)
    digest = hashlib.sha256(key.encode("utf-8")).hexdigest()
    for digits in range(HASH_DIGITS, len(digest) + 1, HASH_DIGITS):
        name = f"{base[: MAX_NAME_CHARS - digits - 1]}-{digest[:digits]}"
        if _claim(folder, name, key) is None:
            return NameClaim(name, taken_by=holder)
    raise RuntimeError(f"{key}: no free output name for SEQID {seq_id!r}")  # 2^-256 odds

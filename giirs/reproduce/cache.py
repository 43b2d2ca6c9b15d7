"""The record cache of the reproductions: evaluated cases kept on disk, as data only.

The tables that share the paper's grid (Tables 3 and 4, 6 and 7, Fig. 15) simulate and
evaluate each case once: :func:`giirs.reproduce.common.run_cases` keeps the records in
``<out>/.cache/records_<key>.json``, where the key is a hash of the package's source (or
``GIIRS_RECORD_CACHE_KEY``), so that any change to the code computing them starts afresh.

A cache file is one JSON document, ``{"format": FORMAT, "version": <record version>,
"key": <key>, "records": [...]}``; arrays inside the records are :func:`encode_array` objects
(the little-endian float64 bytes in base64 with their shape: exact, and far quicker to write
and parse than lists of numbers on the full grids). Reading it runs no code. It is
written through :func:`giirs.outputs.write_text` (a temporary renamed into place), so a
reader sees a whole file or none. A file that cannot be parsed or decoded, or holds another
format, version or key, is not used: its cases are computed again (with a warning) and the
file replaced.
"""

from __future__ import annotations

import base64
import binascii
import functools
import hashlib
import json
import math
import os
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from giirs.outputs import safe_name, write_text

__all__ = ["FORMAT", "KEY_ENV", "encode_array", "decode_array", "source_hash", "cache_key",
           "cache_path", "read_cache", "write_cache"]

#: The ``format`` member of a cache file.
FORMAT = "giirs.reproduce.records"
#: Environment variable that pins the cache key, so that a series of reproductions shares one
#: set of records even if the source changes between them (their notes must then say so).
KEY_ENV = "GIIRS_RECORD_CACHE_KEY"
#: Hex digits of the source hash in the key: 48 bits, no collision among a few versions.
_KEY_DIGITS = 12
#: Arrays are stored as little-endian float64, the dtype of every record array.
_DTYPE = np.dtype("<f8")
#: What a damaged or foreign file can raise while being parsed and decoded.
_UNREADABLE = (OSError, ValueError, KeyError, TypeError, IndexError, binascii.Error)


def encode_array(a: np.ndarray) -> dict[str, Any]:
    """A float array as JSON data: ``{"shape": [...], "f8": <base64 of its float64 bytes>}``."""
    a = np.ascontiguousarray(a, dtype=_DTYPE)
    return {"shape": list(a.shape), "f8": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_array(doc: Any) -> np.ndarray:
    """The array of :func:`encode_array` (a new, writeable float64 array).

    Raises
    ------
    ValueError
        When ``doc`` is not such an object: other members, a shape that is not a list of
        non-negative integers, or bytes that do not fill the shape exactly.
    """
    if not isinstance(doc, dict) or set(doc) != {"shape", "f8"}:
        raise ValueError("not an encoded array")
    shape = doc["shape"]
    if not (isinstance(shape, list)
            and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise ValueError(f"bad array shape {shape!r}")
    if not isinstance(doc["f8"], str):
        raise ValueError("array bytes are not a base64 string")
    raw = base64.b64decode(doc["f8"], validate=True)
    if len(raw) != _DTYPE.itemsize * math.prod(shape):
        raise ValueError(f"{len(raw)} bytes do not fill an array of shape {shape}")
    return np.frombuffer(raw, dtype=_DTYPE).reshape(shape).astype(float)


@functools.lru_cache(maxsize=4)
def source_hash(version: int) -> str:
    """Hash of the record version and of the package's source outside ``giirs.reproduce``
    (the reproduction modules only read the records; the version covers their content)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1(str(version).encode())
    for path in sorted(root.rglob("*.py")):
        if "reproduce" in path.relative_to(root).parts:
            continue
        h.update(path.read_bytes())
    return h.hexdigest()[:_KEY_DIGITS]


def cache_key(version: int) -> str:
    """The key of the cache: ``GIIRS_RECORD_CACHE_KEY`` if set (made a safe file-name part),
    else the hash of the source this process imported (:func:`source_hash`)."""
    pinned = os.environ.get(KEY_ENV)
    return safe_name(pinned, fallback="pinned") if pinned else source_hash(version)


def cache_path(cache_dir: str | os.PathLike[str], key: str) -> Path:
    """The cache file of ``key`` in ``cache_dir``."""
    return Path(cache_dir) / f"records_{key}.json"


def read_cache(path: Path, version: int, key: str, decode: Callable[[Any], Any]) -> list:
    """The records of a cache file, or none when it cannot be trusted.

    Parameters
    ----------
    path : Path
        The cache file; a missing one holds no records.
    version : int
        The record version the caller writes; a file of another version is not used.
    key : str
        The cache key; a file written under another key is not used.
    decode : callable
        Makes one record of its JSON data; raises ``ValueError`` (or ``KeyError``,
        ``TypeError``) on data it cannot take.

    Returns
    -------
    list
        The decoded records, or an empty list (with a ``RuntimeWarning`` naming the file and
        the reason) when the file is damaged or of another format, version or key.
    """
    if not path.exists():
        return []
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError("not a record cache")
        if doc.get("version") != version or doc.get("key") != key:
            raise ValueError(f"version {doc.get('version')!r}, key {doc.get('key')!r} "
                             f"(this code: version {version}, key {key})")
        if not isinstance(doc.get("records"), list):
            raise ValueError("no list of records")
        return [decode(r) for r in doc["records"]]
    except _UNREADABLE as exc:
        warnings.warn(f"{path}: record cache not used, its cases are computed again "
                      f"({type(exc).__name__}: {exc})", RuntimeWarning, stacklevel=2)
        return []


def write_cache(path: Path, version: int, key: str, records: Iterable[dict[str, Any]]) -> Path:
    """Write the JSON data of ``records`` as the cache file ``path`` (atomically)."""
    doc = {"format": FORMAT, "version": version, "key": key, "records": list(records)}
    text = json.dumps(doc, allow_nan=False, separators=(",", ":"))
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, text)

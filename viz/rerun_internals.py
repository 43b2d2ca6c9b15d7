"""Every use of Rerun's private or unstable API in giirs, behind one version check.

The recorder needs four things Rerun's public API does not give cheaply:

- building a chunk straight from ready Arrow arrays (``rerun_bindings.ChunkInternal``), where
  the public ``Chunk.from_columns`` first wraps every array in a ``ComponentColumn``;
- writing a file from chunks alone (``LazyChunkStream.write_rrd``, young API), without a
  ``RecordingStream`` and its batcher and sink threads;
- saving a default blueprint and then disconnecting the helper stream that carries it
  (``RecordingStream.save(default_blueprint=...)`` never disconnects it, so its native
  threads live until the process ends);
- stopping the threads of streams nobody references any more
  (``rerun_bindings.flush_and_cleanup_orphaned_recordings``, which ``rr.init`` also runs).

:data:`PRIVATE_API` is True only on the rerun-sdk release these calls were written and tested
against (:data:`PINNED`, the one ``pyproject.toml`` pins) and when every name they use exists.
Otherwise each function takes its fallback, built from public API only: the same file
contents, at some cost in speed (or, for :func:`reap_orphaned_streams`, idle threads that
stay until the process ends). ``tests/test_viz_internals.py`` checks both paths against each
other.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import Chunk, LazyChunkStream

try:
    import rerun_bindings as _bindings
except ImportError:  # a release that renamed its native module: public API only
    _bindings = None

__all__ = ["PINNED", "PRIVATE_API", "chunk_from_arrow", "property_entity", "reap_orphaned_streams",
           "save_with_blueprint", "write_rrd"]

#: The rerun-sdk release (major, minor) whose private API this module uses.
PINNED: tuple[int, int] = (0, 41)

#: (owner, attribute) pairs the private paths call; all must exist for :data:`PRIVATE_API`.
_REQUIRED = (("bindings", "ChunkInternal"), ("bindings", "new_property_entity_path"),
             ("bindings", "new_blueprint"), ("bindings", "save"),
             ("bindings", "flush_and_cleanup_orphaned_recordings"),
             ("stream", "_from_native"), ("stream", "to_native"),
             ("stream", "memory_recording"), ("blueprint", "_log_to_stream"),
             ("lazy", "from_iter"), ("lazy", "write_rrd"))


def release(version: str) -> tuple[int, int] | None:
    """``(major, minor)`` of a version string such as ``"0.41.0"`` (None if unreadable)."""
    parts = version.split(".")
    try:
        return int(parts[0]), int(parts[1])
    except (IndexError, ValueError):
        return None


def _private_api_available() -> bool:
    if _bindings is None or release(rr.__version__) != PINNED:
        return False
    owners = {"bindings": _bindings, "stream": rr.RecordingStream, "blueprint": rrb.Blueprint,
              "lazy": LazyChunkStream}
    return all(hasattr(owners[owner], name) for owner, name in _REQUIRED)


#: Whether the private paths are used (read at every call, so tests can switch it off).
PRIVATE_API: bool = _private_api_available()


class _Arrow:
    """A ready Arrow array as a component batch (what ``rr.ComponentColumn`` partitions)."""

    __slots__ = ("array",)

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def chunk_from_arrow(entity: str, timelines: Mapping[str, pa.Array],
                     columns: Mapping[Any, pa.ListArray]) -> Chunk:
    """A chunk from Arrow arrays: one list cell per row and component.

    Parameters
    ----------
    entity : str
        Entity path.
    timelines : mapping
        Timeline name to an int64 array of sequence values, one per row; empty for a static
        chunk.
    columns : mapping
        ``rr.ComponentDescriptor`` to a list array of the component's Arrow type, one cell
        (a component batch) per row.

    Returns
    -------
    rerun.chunk.Chunk
        The same chunk either way; the private path skips the public API's per-column
        wrapping (``docs/viz.md`` has the figures).
    """
    if PRIVATE_API:
        return Chunk(_bindings.ChunkInternal.from_columns(entity, dict(timelines), dict(columns)))
    indexes = [rr.TimeColumn(name, sequence=values.to_numpy()) for name, values in
               timelines.items()]
    comps = []
    for desc, cells in columns.items():
        offsets = cells.offsets.to_numpy().astype(np.int32)
        comps.append(rr.ComponentColumn(desc, _Arrow(cells.flatten()),
                                        offsets=offsets - offsets[0]))
    return Chunk.from_columns(entity, indexes, comps)


def property_entity(name: str) -> str:
    """The entity path of the recording property ``name`` (``rec.send_property(name, ...)``)."""
    if PRIVATE_API:
        return str(_bindings.new_property_entity_path([name]))
    return f"/__properties/{name}"


def write_rrd(path: str | os.PathLike[str], chunks: Iterable[Chunk], *, application_id: str,
              recording_id: str) -> None:
    """Write a complete ``.rrd`` (with footer) holding ``chunks``.

    Parameters
    ----------
    path : path-like
        Destination (overwritten).
    chunks : iterable of rerun.chunk.Chunk
    application_id, recording_id : str
        The recording's identity.

    Notes
    -----
    The private path encodes the chunks in one call; the fallback sends them through a
    ``RecordingStream`` (no automatic properties, no wall-clock timeline) and disconnects it,
    which stores the same chunks.
    """
    if PRIVATE_API:
        LazyChunkStream.from_iter(chunks).write_rrd(path, application_id=application_id,
                                                    recording_id=recording_id)
        return
    rec = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False)
    rec.set_log_time_enabled(False)
    rec.save(path)
    rr.send_chunks(list(chunks), recording=rec)
    rec.flush()
    rec.disconnect()


def save_with_blueprint(rec: rr.RecordingStream, path: str | os.PathLike[str],
                        blueprint: rrb.Blueprint, application_id: str) -> None:
    """``rec.save(path, default_blueprint=blueprint)``, then stop the blueprint's stream.

    ``save`` logs the blueprint into a helper blueprint stream whose memory sink it hands to
    the file sink, and never disconnects that stream, so its native threads outlive it. The
    private path makes the same calls as ``save`` (``rerun.blueprint.api``) and disconnects
    the helper once its messages are in the file sink.

    Parameters
    ----------
    rec : rerun.RecordingStream
        The recording stream to point at the file.
    path : path-like
        The file to write.
    blueprint : rerun.blueprint.Blueprint
        Stored as the file's default layout.
    application_id : str
        Application id of the blueprint store (the recording's own).
    """
    if not PRIVATE_API:
        rec.save(path, default_blueprint=blueprint)
        return
    stream = rr.RecordingStream._from_native(_bindings.new_blueprint(
        application_id=application_id, make_default=False, make_thread_default=False,
        default_enabled=True))
    stream.set_time("blueprint", sequence=0)
    blueprint._log_to_stream(stream)
    storage = stream.memory_recording().storage
    _bindings.save(path=str(path), default_blueprint=storage, recording=rec.to_native())
    stream.disconnect()


def reap_orphaned_streams() -> None:
    """Stop the native threads of disconnected streams nobody references any more.

    A dropped ``RecordingStream`` keeps its batcher and file-sink threads until this sweep
    (which ``rr.init`` also runs); live streams, such as a user's own, are left alone. The
    fallback does nothing: the threads then stay idle until the process ends.
    """
    if PRIVATE_API:
        _bindings.flush_and_cleanup_orphaned_recordings()

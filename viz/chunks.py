"""The text and key-value parts of a recording, built as ready Rerun chunks.

Everything a recording holds besides the image cubes and overlays: the recording properties
(:func:`sequence_properties`, :func:`property_chunks`), the decision log (:func:`log_chunk`)
and the summary of the result with its anomaly features (:func:`summary_chunks`, made of
:func:`summary_values` and :func:`summary_markdown`). Summary-only files consist of these
chunks alone; full files send the same chunks through their stream, so both hold the same
components.

The chunks are built straight from Arrow arrays (:func:`key_value_chunk`) with the types
``rr.AnyValues`` would give, without its per-value type inference, which would otherwise be
a large part of a summary-only file's cost (figures in ``docs/viz.md``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
from rerun.chunk import Chunk

from viz.rerun_internals import chunk_from_arrow, property_entity

__all__ = ["jsonable", "key_value_chunk", "log_chunk", "property_chunks", "sequence_properties",
           "summary_chunks", "summary_markdown", "summary_values", "to_json"]

#: Arrow types of the key-value components, as ``rr.AnyValues`` infers them.
_VALUE_TYPES = {bool: pa.list_(pa.bool_()), int: pa.list_(pa.int64()),
                float: pa.list_(pa.float64()), str: pa.list_(pa.string())}
_TEXT = pa.list_(pa.string())
_INT64 = pa.int64()


def jsonable(value: Any) -> Any:
    """A JSON-safe copy of ``value`` (dataclasses, numpy, paths; NaN and inf become None)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def to_json(value: Any) -> str:
    """Compact, key-sorted JSON of ``value`` after :func:`jsonable`.

    Parameters
    ----------
    value : Any
        Anything; unknown objects are stringified.

    Returns
    -------
    str
    """
    try:  # plain JSON values (most are) need no walk, and encode the same either way
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(jsonable(value), sort_keys=True, allow_nan=False)


@functools.lru_cache(maxsize=16)
def _hashable_config_json(config: Any) -> str:
    return to_json(config)


def _config_json(config: Any) -> str:
    """:func:`to_json` of a configuration, remembered for frozen (hashable) ones: every
    sequence of a batch carries the same configuration, and encoding it walks a dataclass."""
    try:
        return _hashable_config_json(config)
    except TypeError:  # unhashable, e.g. a dict
        return to_json(config)


def _finite_or_none(value: Any) -> float | None:
    """``float(value)``, or None for None, NaN and infinities (left out of the key-values)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _text_column(text: str) -> pa.Array:
    return pa.array([[text]], _TEXT)


def key_value_chunk(entity: str, values: dict[str, Any],
                    components: dict[Any, pa.Array] | None = None) -> Chunk:
    """One static row at ``entity``: key-values stored as ``rr.AnyValues`` stores them.

    Every key becomes a component named after it holding a one-element batch, with the Arrow
    type ``AnyValues`` would give it; None values are left out, as ``AnyValues`` leaves them
    out. Unlike ``AnyValues``, an empty string is kept.

    Parameters
    ----------
    entity : str
        Entity path.
    values : dict
        Keys to scalars (bool, int, float, str) or None; anything else is stored as JSON.
    components : dict, optional
        Further ready columns (descriptor to a one-row Arrow list array).

    Returns
    -------
    rerun.chunk.Chunk
    """
    columns = dict(components or {})
    by_type: dict[pa.DataType, tuple[list[str], list[list[Any]]]] = {}
    for key, value in values.items():
        if value is None:
            continue
        if isinstance(value, np.generic):
            value = value.item()
        arrow_type = _VALUE_TYPES.get(type(value))
        if arrow_type is None:
            value, arrow_type = to_json(value), _TEXT
        keys, cells = by_type.setdefault(arrow_type, ([], []))
        keys.append(key)
        cells.append([value])
    # One Arrow array per type, sliced per key: building an array costs ~50 us whatever its
    # length, a slice ~3 us (a summary has ~50 keys of 3-4 types).
    for arrow_type, (keys, cells) in by_type.items():
        array = pa.array(cells, arrow_type)
        for k, key in enumerate(keys):
            columns[rr.ComponentDescriptor(key)] = array.slice(k, 1)
    return chunk_from_arrow(entity, {}, columns)


def sequence_properties(sequence: Any, config: Any) -> dict[str, Any]:
    """Recording properties of a sequence: id, line of sight, date, config JSON, versions.

    Parameters
    ----------
    sequence : giirs.Sequence
    config : Any
        Pipeline configuration (dataclass, dict, None, ...), JSON-encoded.

    Returns
    -------
    dict
        Flat key-values (read back as ``property:sequence:<key>``).
    """
    import giirs

    get = lambda name, default=None: getattr(sequence, name, default)  # noqa: E731
    target_hip = get("target_hip")
    return {
        "seq_id": str(get("seq_id", "sequence")),
        "los_ra": _finite_or_none(get("los_ra")),
        "los_dec": _finite_or_none(get("los_dec")),
        "date_obs": str(get("date_obs", "")),
        "n_frames": int(get("n_frames", 0) or 0),
        "frame_rate": _finite_or_none(get("frame_rate")),
        "target_hip": -1 if target_hip is None else int(target_hip),
        "target_xy": to_json(get("target_xy")),
        "source": str(get("source") or ""),
        "config": _config_json(config),
        "giirs_version": giirs.__version__,
        "rerun_version": rr.__version__,
    }


def property_chunks(seq_id: str, properties: dict[str, Any]) -> list[Chunk]:
    """The recording name and the ``sequence`` properties, as Rerun's own calls store them.

    ``rec.send_recording_name(seq_id)`` and ``rec.send_property("sequence", AnyValues(...))``
    write the same components (``property:RecordingInfo:name``, ``property:sequence:<key>``).

    Parameters
    ----------
    seq_id : str
    properties : dict
        :func:`sequence_properties`.

    Returns
    -------
    list of rerun.chunk.Chunk
    """
    name = {rr.archetypes.RecordingInfo.descriptor_name(): _text_column(seq_id)}
    return [key_value_chunk("/__properties", {}, name),
            key_value_chunk(property_entity("sequence"), properties)]


def log_chunk(messages: list[tuple[str, str]], first_step: int = 0) -> Chunk | None:
    """The ``log`` TextLog rows of decisions: timelines ``step`` and ``frame`` = 0.

    ``step`` numbers the messages, so that several decisions never share one index value
    (a dataframe query keeps one row per index value).

    Parameters
    ----------
    messages : list of (message, level)
    first_step : int
        ``step`` of the first message (the number already logged).

    Returns
    -------
    rerun.chunk.Chunk or None
        None for no message.
    """
    n = len(messages)
    if not n:
        return None
    timelines = {"step": pa.array(np.arange(first_step, first_step + n), _INT64),
                 "frame": pa.array(np.zeros(n, np.int64), _INT64)}
    columns = {
        rr.TextLog.descriptor_text(): pa.array([[m] for m, _ in messages], _TEXT),
        rr.TextLog.descriptor_level(): pa.array([[lvl.upper()] for _, lvl in messages], _TEXT),
    }
    return chunk_from_arrow("log", timelines, columns)


def summary_chunks(record: dict[str, Any], features: dict[str, Any], policy: str
                   ) -> list[Chunk]:
    """``summary`` (markdown report + key-values of the record) and ``summary/features``.

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.
    features : dict
        Anomaly features.
    policy : str
        The recorder's policy, stored beside the features.

    Returns
    -------
    list of rerun.chunk.Chunk
        Two static chunks.
    """
    values = summary_values(record)
    document = {
        rr.TextDocument.descriptor_text(): _text_column(
            summary_markdown(record, features, values)),
        rr.TextDocument.descriptor_media_type(): _text_column(str(rr.MediaType.MARKDOWN)),
    }
    return [key_value_chunk("summary", values, document),
            key_value_chunk("summary/features", jsonable({**features, "policy": policy}))]


def summary_values(record: dict[str, Any]) -> dict[str, Any]:
    """Flat key-values of a result record; nested values JSON-encoded (AnyValues pitfall).

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.

    Returns
    -------
    dict
        ``sequence``, ``status``, ``reason``, ``target`` (-1 for none), ``identification``,
        ``centroid`` and ``navigation`` (JSON), ``n_stars`` and ``record`` (the whole record as
        JSON, which is what :meth:`viz.readers.Recording.result` parses).
    """
    stars = record.get("stars") or []
    target = record.get("target")
    tstar = stars[target] if target is not None and 0 <= target < len(stars) else None
    ident = [{"star": k, "catalog_id": s.get("catalog_id"), "magnitude": s.get("magnitude"),
              "confidence": s.get("confidence")} for k, s in enumerate(stars)]
    centroid = None if tstar is None else {**(tstar.get("fit") or {}),
                                           "residual_rms": tstar.get("residual_rms")}
    nav = {k: v for k, v in record.items() if "nav" in k or "offset" in k}
    if tstar is not None:
        nav.update({k: v for k, v in tstar.items() if "nav" in k or "offset" in k})
    return {
        "sequence": str(record.get("sequence")),
        "status": str(record.get("status")),
        "reason": str(record.get("reason") or ""),
        "target": -1 if target is None else int(target),
        "n_stars": len(stars),
        "identification": to_json(ident),
        "centroid": to_json(centroid),
        "navigation": to_json(nav or None),
        # SequenceResult.to_dict() is JSON-clean already: no jsonable() walk needed.
        "record": json.dumps(record, sort_keys=True, default=str),
    }


def summary_markdown(record: dict[str, Any], features: dict[str, Any],
                     values: dict[str, Any] | None = None) -> str:
    """A short markdown report of one sequence for the viewer's text panel.

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.
    features : dict
        The anomaly features (:meth:`viz.features.FeatureAccumulator.result`).
    values : dict, optional
        :func:`summary_values` of ``record``, when already computed.

    Returns
    -------
    str
    """
    vals = values if values is not None else summary_values(record)
    lines = [f"# {vals['sequence']}: **{vals['status']}**", ""]
    if vals["reason"]:
        lines += [f"> {vals['reason']}", ""]
    lines += [f"- target star: {record.get('target')}", f"- stars: {vals['n_stars']}"]
    for k, s in enumerate(record.get("stars") or []):
        fit = s.get("fit") or {}
        lines.append(
            f"  - star {k}: {s.get('catalog_id') or 'unidentified'}, x0 = {_fmt(fit.get('x0'))}, "
            f"y0 = {_fmt(fit.get('y0'))} at t_ref = {_fmt(fit.get('t_ref'))} s, residual RMS = "
            f"{_fmt(s.get('residual_rms'))} px")
    if vals["navigation"] != "null":
        lines.append(f"- navigation: `{vals['navigation']}`")
    lines += ["", "## Features", ""]
    lines += [f"- {k}: {_fmt(v)}" for k, v in sorted(features.items())]
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    """Numbers to 4 significant digits, the rest as str."""
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)

"""viz.rerun_internals: the private paths run on the pinned Rerun, and the public fallbacks
write recordings that read back the same."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import viz.rerun_internals as internals
from viz import make_recorder, open_recording
from viz.chunks import key_value_chunk, log_chunk, property_chunks
from viz.synthetic import drive, simulated_sequence

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def public_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every function of viz.rerun_internals takes its public fallback."""
    monkeypatch.setattr(internals, "PRIVATE_API", False)


def test_the_private_paths_are_taken_on_the_pinned_release() -> None:
    pins = [d for d in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
            ["dependencies"] if d.startswith("rerun-sdk")]
    assert pins == [f"rerun-sdk[catalog,notebook]=={internals.PINNED[0]}.{internals.PINNED[1]}.*"]
    assert internals.release(rr.__version__) == internals.PINNED
    assert internals.PRIVATE_API  # otherwise recording is slower and leaks threads


def test_another_release_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    assert internals.release("0.41.2") == (0, 41) and internals.release("dev") is None
    monkeypatch.setattr(rr, "__version__", "0.42.0")
    assert internals._private_api_available() is False


def _batch(chunk: Any) -> tuple[Any, ...]:
    batch = chunk.to_record_batch()
    cols = {f.name: (str(f.type), f.metadata, batch.column(f.name).to_pylist())
            for f in batch.schema if f.name != "rerun.controls.RowId"}
    return chunk.entity_path, chunk.is_static, sorted(chunk.timeline_names), cols


def _chunks() -> list[Any]:
    values = {"status": "ok", "target": 3, "rms": 0.25, "anomalous": False, "cfg": {"a": 1}}
    log = log_chunk([("first", "info"), ("second", "warn"), ("third", "error")], first_step=4)
    return [key_value_chunk("summary", values), log,
            *property_chunks("seq-1", {"seq_id": "seq-1", "los_ra": 10.5})]


def test_fallback_chunks_equal_the_private_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    private = [_batch(c) for c in _chunks()]
    monkeypatch.setattr(internals, "PRIVATE_API", False)
    public = [_batch(c) for c in _chunks()]
    assert public == private
    assert private[1][2] == ["frame", "step"] and not private[1][1]  # the log is temporal
    assert private[3][0] == "/__properties/sequence"


def _read_all(path: Path) -> dict[str, Any]:
    """Every reader output of a recording, keyed by what produced it."""
    r = open_recording(path)
    out: dict[str, Any] = {"entities": r.entities(), "result": r.result(),
                           "features": r.features(), "log": r.log(), "props": r.properties(),
                           "id": r.recording_id}
    for e in r.entities():
        for name in ("cube", "image", "points", "lines", "scalars", "values"):
            try:
                out[f"{e}:{name}"] = getattr(r, name)(e)
            except (KeyError, ValueError, TypeError):
                pass
    return out


def _assert_same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for key, x in a.items():
        y = b[key]
        if isinstance(x, pd.DataFrame):
            pd.testing.assert_frame_equal(x, y, check_exact=True)
        elif isinstance(x, pd.Series):
            pd.testing.assert_series_equal(x, y, check_exact=True)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), key
        elif isinstance(x, list) and x and isinstance(x[0], np.ndarray):
            assert all(np.array_equal(u, v) for u, v in zip(x, y, strict=True)), key
        else:
            assert x == y, key


@pytest.mark.parametrize("policy", ["full", "summary"])
def test_fallback_recordings_read_back_the_same(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                policy: str) -> None:
    seq = simulated_sequence("fallback-seq", x0=100.0, y0=150.0, amplitude=3000.0)
    paths = {}
    for private in (True, False):
        monkeypatch.setattr(internals, "PRIVATE_API", private)
        rec = make_recorder(policy, tmp_path / str(private))
        drive(rec, seq)
        paths[private] = rec.path
    _assert_same(_read_all(paths[True]), _read_all(paths[False]))
    reader = RrdReader(paths[False])
    assert [s.recording_id for s in reader.recordings()] == ["fallback-seq"]
    assert bool(reader.blueprints()) == (policy == "full")  # the fallback saves the layout too
    assert not [p for p in (tmp_path / "False").iterdir() if p.name != "fallback-seq.rrd"]


def test_fallback_reap_is_harmless(public_only: None) -> None:
    internals.reap_orphaned_streams()  # does nothing, raises nothing
    assert internals.property_entity("sequence") == "/__properties/sequence"

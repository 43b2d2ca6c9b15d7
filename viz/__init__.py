"""viz: Rerun recordings of every giirs intermediate, their layout, readers and viewers.

Only this package imports Rerun; the core ``giirs`` package never does, and nothing here
imports the pipeline or the batch runner (``giirs.pipeline``, ``giirs.batch``): they call viz.

The pipeline hook (``giirs process --record POLICY --out DIR``), once per sequence::

    import viz
    # policy: "off" | "summary" | "failures" | "full" (giirs.recorder.POLICY_HELP)
    recorder = viz.make_recorder(policy, out_dir)
    result = giirs.pipeline.process(sequence, config, recorder=recorder)
    # -> <out_dir>/<seqid>.rrd (nothing for "off", which returns giirs' NullRecorder)

A recorder is for one sequence at a time (make a new one per sequence; it is cheap).
``recorder.enabled`` is True only for "full": otherwise the pipeline skips the full-frame
intermediates. "failures" records like "summary" and then sets ``recorder.wants_full`` for a
sequence that failed or looks anomalous; ``giirs.batch.process_recorded`` (what
``giirs process`` runs) then records it in full with a second run.

Modules, in the order data flows through them: :mod:`viz.recorder` (the hook and its
policies), :mod:`viz.features` (anomaly features), :mod:`viz.writer` (stages to entities),
:mod:`viz.codecs` (how cube values are stored and read back), :mod:`viz.chunks` (properties,
log, summary), :mod:`viz.rerun_internals` (Rerun's private API, version-checked),
:mod:`viz.blueprint` (the layout), :mod:`viz.coords` (pixel to overlay coordinates);
:mod:`viz.readers` (one recording back), :mod:`viz.summary_table` (many: the triage table),
:mod:`viz.figures` (static matplotlib views of a recording), :mod:`viz.view` and
:mod:`viz.notebook` (viewing), :mod:`viz.synthetic` (a stand-in pipeline for tests).

Reading back, headless::

    rec = viz.open_recording("out/seq-001.rrd")
    rec.cube("frames/raw"); rec.points("stars/0/com"); rec.result(); rec.log()
    table = viz.summarize("out/")                    # one row per recording

Viewing without a desktop: ``giirs view out/seq-001.rrd`` (web viewer on 127.0.0.1) or
``viz.notebook.show("out/seq-001.rrd")`` in a notebook. See ``docs/viz.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["RerunRecorder", "make_recorder", "open_recording", "summarize", "xy_to_uv",
           "POLICIES", "default_blueprint"]

if TYPE_CHECKING:
    from viz.blueprint import default_blueprint
    from viz.coords import xy_to_uv
    from viz.readers import open_recording
    from viz.recorder import POLICIES, RerunRecorder, make_recorder
    from viz.summary_table import summarize

_LAZY = {
    "RerunRecorder": "viz.recorder", "make_recorder": "viz.recorder", "POLICIES": "viz.recorder",
    "open_recording": "viz.readers", "summarize": "viz.summary_table", "xy_to_uv": "viz.coords",
    "default_blueprint": "viz.blueprint",
}


def __getattr__(name: str) -> Any:
    """Import submodules on first use, so ``import viz`` alone stays cheap."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'viz' has no attribute {name!r}")

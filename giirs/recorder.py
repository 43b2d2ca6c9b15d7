"""The recorder hook: how the pipeline hands every intermediate to an observer.

The core never imports Rerun. ``giirs.pipeline.process`` calls a recorder at each stage; the
default :class:`NullRecorder` has ``enabled = False`` and the pipeline skips building anything
for it, so recording costs nothing when it is off. ``viz.RerunRecorder`` writes the same calls
to a Rerun recording; :class:`MemoryRecorder` keeps them in memory for tests and notebooks.

The contract (stage names and payload keys; arrays are numpy, positions are pixels in the
``[x, y]`` convention of DESIGN.md section 1, times are seconds):

``begin(sequence, config)``
    Once, before any stage. ``config`` is the frozen ``PipelineConfig``.
``stage(name, **payload)``, with ``name`` one of (``detect`` and ``recognise`` go to every
recorder, enabled or not: they are small and already built; the others only when
``enabled``)

    - ``"raw"``: ``frames`` (C, 256, 330) as read, ``times`` (C,)
    - ``"noise"``: ``mask`` (C, 256, 330) float32, the per-frame fixed-noise mask (Eq. 4, or
      Eq. 1 broadcast when the global mask is chosen), ``denoised`` (C, 256, 330) float32
      (Eq. 5), ``n_s`` int, ``method`` str
    - ``"segment"``: ``thresholds`` (C,) float (Eq. 7), ``segmented`` (C, 256, 330) float32
      (Eq. 6)
    - ``"fusion"``: ``fused`` (256, 330) float32 (Eq. 8)
    - ``"detect"``: ``candidates`` list of :class:`giirs.tracks.TrackCandidate` (every line
      scored, accepted or rejected with its reason), ``expected_length`` float (Eq. 9),
      ``expected_velocity`` float (px/s, Eq. 2)
    - ``"centroid"``: ``star`` int (index into the result's stars), ``t`` (C,), ``x_com``,
      ``y_com`` (C,) per-frame centre of mass (Eq. 12, NaN where the frame gave none),
      ``flux`` (C,) counts in the 3 x 3 region
    - ``"fit"``: ``star`` int, ``method`` str (``"lsf"`` Eq. 13-14 or ``"psf"``), ``x0``, ``vx``,
      ``y0``, ``vy``, ``t_ref`` floats, ``x_fit``, ``y_fit`` (C,) fitted positions at t_i,
      ``residual_x``, ``residual_y`` (C,) COM minus fit, ``inliers`` (C,) bool
    - ``"recognise"``: ``identifications`` list of dict (star index, catalogue id, confidence),
      ``reason`` str

    Stages may send more keys; recorders ignore what they do not know.
``log(message, level="INFO")``
    One decision in plain words (thresholds used, candidates rejected and why, ...).
``end(result)``
    Once, with the final ``SequenceResult`` (also on failure, with status ``"error"``).

The recording policies (:data:`POLICY_HELP`, what ``giirs process --record`` offers and
``viz.make_recorder`` implements) are defined here, in the core, so that the command line and
the batch runner name them without importing Rerun.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Recorder", "NullRecorder", "MemoryRecorder", "POLICIES", "POLICY_HELP"]

#: The recording policies, from least to most recorded, with what each writes per sequence
#: (``<out>/<seqid>.rrd``). The one definition: the CLI help, the batch runner and ``viz``
#: all use it.
POLICY_HELP: dict[str, str] = {
    "off": "nothing",
    "summary": "the result record, anomaly features and decision log",
    "failures": "everything for sequences that fail or look anomalous, the summary for the rest",
    "full": "everything",
}
#: The policy names, in the order of :data:`POLICY_HELP`.
POLICIES: tuple[str, ...] = tuple(POLICY_HELP)


@runtime_checkable
class Recorder(Protocol):
    """What the pipeline calls. See the module docstring for stage names and payloads."""

    #: When False the pipeline neither builds nor sends intermediates.
    enabled: bool

    def begin(self, sequence: Any, config: Any) -> None: ...

    def stage(self, name: str, **payload: Any) -> None: ...

    def log(self, message: str, level: str = "INFO") -> None: ...

    def end(self, result: Any) -> None: ...


class NullRecorder:
    """The default recorder: records nothing and costs nothing."""

    enabled = False

    def begin(self, sequence: Any, config: Any) -> None:
        pass

    def stage(self, name: str, **payload: Any) -> None:
        pass

    def log(self, message: str, level: str = "INFO") -> None:
        pass

    def end(self, result: Any) -> None:
        pass


class MemoryRecorder:
    """Keeps every call in memory: ``stages[name]`` is the list of payloads sent under ``name``.

    Examples
    --------
    >>> rec = MemoryRecorder()
    >>> # result = process(sequence, recorder=rec)
    >>> # rec.stages["fusion"][0]["fused"].shape  -> (256, 330)
    """

    enabled = True

    def __init__(self) -> None:
        self.sequence: Any = None
        self.config: Any = None
        self.stages: dict[str, list[dict[str, Any]]] = {}
        self.messages: list[tuple[str, str]] = []
        self.result: Any = None

    def begin(self, sequence: Any, config: Any) -> None:
        self.sequence, self.config = sequence, config

    def stage(self, name: str, **payload: Any) -> None:
        self.stages.setdefault(name, []).append(payload)

    def log(self, message: str, level: str = "INFO") -> None:
        self.messages.append((level, message))

    def end(self, result: Any) -> None:
        self.result = result

"""The Rerun recorder of the giirs pipeline hook (``giirs/recorder.py``) and its policies.

One ``.rrd`` per sequence, written through an explicit :class:`rerun.RecordingStream` (never
the global one) or, for a summary, encoded from ready chunks; always under a temporary name of
its writer, renamed into place once the file's footer is written, so a crash never leaves a
half-written ``<seqid>.rrd``. The first recorder of a process that writes into a folder
deletes the temporaries that dead writers left there (:func:`prepare_folder`).

The policies (their one definition is ``giirs.recorder.POLICY_HELP``):

``full``
    every intermediate (:class:`viz.writer.StageWriter`), streamed to the file as it comes;
``failures``
    a first run as cheap as ``summary``; the recorder then tells whether the sequence failed
    or looks anomalous (:attr:`RerunRecorder.wants_full`), and the batch runner
    (``giirs.batch.process_recorded``) runs it again with a ``full`` recorder that stores the
    first run's result (``make_recorder("full", out_dir, result=...)``);
``summary``
    the result record, anomaly features, decision log and properties (:mod:`viz.chunks`);
``off``
    nothing (giirs' ``NullRecorder``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from giirs.outputs import remove_stale_temporaries, safe_name, temporary_path
from giirs.recorder import POLICIES
from viz import features as feat
from viz.chunks import log_chunk, property_chunks, sequence_properties, summary_chunks
from viz.rerun_internals import reap_orphaned_streams, save_with_blueprint, write_rrd
from viz.writer import StageWriter

__all__ = ["APPLICATION_ID", "POLICIES", "RerunRecorder", "final_path_for", "make_recorder",
           "prepare_folder", "tmp_path_for"]

#: Application id of every recording (and of its blueprint).
APPLICATION_ID = "giirs"

#: The policies that write a file (all but "off").
_WRITING = tuple(p for p in POLICIES if p != "off")

#: Folders this process has prepared (see :func:`prepare_folder`).
_PREPARED: set[str] = set()


def final_path_for(out_dir: str | os.PathLike[str], seq_id: str) -> Path:
    """Path of the finished recording of ``seq_id``: ``<out_dir>/<seq_id>.rrd``.

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings.
    seq_id : str
        Sequence identifier.

    Returns
    -------
    Path
        The id is made one safe path component first (:func:`giirs.outputs.safe_name`).
    """
    return Path(out_dir) / f"{safe_name(seq_id)}.rrd"


def tmp_path_for(out_dir: str | os.PathLike[str], seq_id: str) -> Path:
    """Where a recording is written before it is complete (a new name at every call).

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings (the temporary file lives there too, so that the final
        ``os.replace`` is an atomic rename on one file system).
    seq_id : str
        Sequence identifier.

    Returns
    -------
    Path
        ``.<seq_id>.rrd.<host>-<pid>-<token>.tmp`` (:func:`giirs.outputs.temporary_path`):
        hidden, skipped by the readers, unique to its writer, so that two workers given the
        same sequence never write into one file.
    """
    return temporary_path(final_path_for(out_dir, seq_id))


def prepare_folder(out_dir: str | os.PathLike[str]) -> Path:
    """Create the recordings folder; the first time in a process, clean it of dead writers.

    Writers killed midway (SIGKILL, a lost node) leave their temporaries behind; this
    deletes those whose writer is gone (:func:`giirs.outputs.remove_stale_temporaries`),
    never one whose process still runs. Once per folder and process, so a batch lists the
    folder once, not once per sequence.

    Parameters
    ----------
    out_dir : path-like

    Returns
    -------
    Path
    """
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    key = os.path.abspath(folder)
    if key not in _PREPARED:
        remove_stale_temporaries(folder)
        _PREPARED.add(key)
    return folder


def _result_dict(result: Any) -> dict[str, Any]:
    """The result record as a dict, whatever the pipeline handed to ``end``."""
    if result is None:
        return {"sequence": None, "status": "error", "reason": "end() called without a result",
                "target": None, "stars": []}
    if hasattr(result, "to_dict"):
        return result.to_dict()
    return dict(result)


class RerunRecorder:
    """Writes a sequence's intermediates to ``<out_dir>/<seqid>.rrd`` (giirs recorder hook).

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings (created if missing).
    policy : {"full", "failures", "summary"}
        See the module docstring. ``failures`` and ``summary`` report ``enabled = False``,
        so the pipeline skips the full-frame intermediates it only computes for a recorder;
        ``begin``, ``log`` and ``end`` are still called.
    blueprint : bool
        Save the default layout (:func:`viz.blueprint.default_blueprint`) in every full file
        (summary files never carry one: two text entities need no layout).
    result : giirs.result.SequenceResult or dict, optional
        ``full`` only: the result to store instead of the one ``end()`` receives, for a
        sequence run again to be recorded (the pipeline is deterministic, but the record of
        the run the batch reports is the one to keep).
    name : str, optional
        The file's name without ``.rrd`` and the recording id, one safe path component (a
        batch gives each input its own, ``giirs.batch.names``); default: the SEQID made safe.

    Attributes
    ----------
    path : Path or None
        The finished recording, set by ``end()``.
    wants_full : bool
        Set by ``end()``: True when the policy is ``failures`` and the sequence is not ok or
        looks anomalous (:func:`viz.features.anomalies`), i.e. it should be recorded in full.

    Notes
    -----
    A recorder is for one sequence at a time; make a new one per sequence (it is cheap).
    """

    def __init__(self, out_dir: str | os.PathLike[str], policy: str = "full", *,
                 blueprint: bool = True, result: Any = None, name: str | None = None) -> None:
        if policy not in _WRITING:
            raise ValueError(f"policy must be one of {', '.join(_WRITING)}; got {policy!r}")
        if result is not None and policy != "full":
            raise ValueError(f"result= is for full recordings, not {policy!r}")
        self.out_dir = Path(out_dir)
        self.policy = policy
        self.enabled = policy == "full"
        self.blueprint = blueprint
        self.path: Path | None = None
        self.wants_full = False
        self._stored_result = result
        self._name = None if name is None else safe_name(name)
        self._reset()

    def _reset(self) -> None:
        self._seq: Any = None
        self._props: dict[str, Any] = {}
        self._times = np.zeros(0)
        self._writer: StageWriter | None = None
        self._tmp: Path | None = None
        self._messages: list[tuple[str, str]] = []
        self._features = feat.FeatureAccumulator()

    # -- hook ---------------------------------------------------------------------------------
    def begin(self, sequence: Any, config: Any) -> None:
        """Start a sequence: remember its metadata; ``full`` opens the temporary file now.

        Parameters
        ----------
        sequence : giirs.Sequence
            The sequence about to be processed.
        config : PipelineConfig or None
            The frozen pipeline configuration, stored as JSON in the recording properties.
        """
        self._reset()
        self._seq = sequence
        self._times = np.asarray(getattr(sequence, "times", np.zeros(0)), dtype=float)
        self._props = sequence_properties(sequence, config)
        self._features = feat.FeatureAccumulator(getattr(sequence, "target_xy", None))
        self._features.from_sequence(sequence)  # every policy: the same frame features
        if self.enabled:
            self._writer = self._open()

    def stage(self, name: str, **payload: Any) -> None:
        """One pipeline stage (see ``giirs/recorder.py`` for names and payload keys)."""
        self._features.update(name, payload)
        if self._writer is not None:
            self._writer.stage(name, payload)

    def log(self, message: str, level: str = "INFO") -> None:
        """One decision in plain words (streamed in ``full``, kept for the summary otherwise)."""
        if self._writer is not None:
            self._writer.log(message, level)
        else:
            self._messages.append((str(message), str(level)))

    def end(self, result: Any) -> None:
        """Finish the sequence: write summary and features, finalise and rename the file.

        Parameters
        ----------
        result : giirs.result.SequenceResult or dict or None
            The final result (status ``"error"`` when the pipeline raised). None is recorded
            as an error.
        """
        stored = self._stored_result if self._stored_result is not None else result
        record = _result_dict(stored)
        features = self._features.result(record)
        reasons = feat.anomalies(features)
        features["anomalous"] = bool(reasons)
        features["anomalies"] = "; ".join(reasons) or "none"  # AnyValues drops ""
        features["recorded"] = "full" if self.enabled else "summary"
        self.wants_full = self.policy == "failures" and (
            record.get("status") != "ok" or bool(reasons))
        if self._writer is None:
            self.path = self._write_summary(record, features)
            self._reset()
            return
        self._writer.summary(record, features, self.policy)
        self.path = self._close()
        self._reset()
        reap_orphaned_streams()  # the stream is unreferenced now

    # -- files --------------------------------------------------------------------------------
    @property
    def seq_id(self) -> str:
        """Identifier of the current sequence (``"sequence"`` when unknown)."""
        return str(getattr(self._seq, "seq_id", None) or "sequence")

    @property
    def name(self) -> str:
        """The recording's file name without ``.rrd`` (also its recording id)."""
        return self._name if self._name is not None else safe_name(self.seq_id)

    def _write_summary(self, record: dict[str, Any], features: dict[str, Any]) -> Path:
        """A summary-only file: properties, log and summary, encoded at once, no stream."""
        chunks = property_chunks(self.seq_id, self._props)
        log = log_chunk(self._messages)
        if log is not None:
            chunks.append(log)
        chunks += summary_chunks(record, features, self.policy)
        prepare_folder(self.out_dir)
        tmp, final = tmp_path_for(self.out_dir, self.name), final_path_for(self.out_dir,
                                                                           self.name)
        try:
            write_rrd(tmp, chunks, application_id=APPLICATION_ID, recording_id=self.name)
            os.replace(tmp, final)
        finally:
            tmp.unlink(missing_ok=True)
        return final

    def _open(self) -> StageWriter:
        """Create the stream, point it at a new temporary file, send the properties."""
        from viz.blueprint import default_blueprint

        prepare_folder(self.out_dir)
        self._tmp = tmp_path_for(self.out_dir, self.name)
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.name)
        rec.set_log_time_enabled(False)  # deterministic content, smaller files
        target = getattr(self._seq, "target_xy", None)
        target = None if target is None else (float(target[0]), float(target[1]))
        if self.blueprint:
            save_with_blueprint(rec, self._tmp, default_blueprint(target), APPLICATION_ID)
        else:
            rec.save(self._tmp)
        rr.send_chunks(property_chunks(self.seq_id, self._props), recording=rec)
        return StageWriter(rec, self._times)

    def _close(self) -> Path:
        """Finalise the footer, then atomically rename the temporary file into place."""
        assert self._writer is not None and self._tmp is not None
        self._writer.rec.flush()
        self._writer.rec.disconnect()
        final = final_path_for(self.out_dir, self.name)
        os.replace(self._tmp, final)
        return final


def make_recorder(policy: str, out_dir: str | os.PathLike[str], *, result: Any = None,
                  name: str | None = None) -> Any:
    """The recorder for a policy: what ``giirs process --record POLICY`` makes per sequence.

    Parameters
    ----------
    policy : {"off", "summary", "failures", "full"}
        What to record (``giirs.recorder.POLICY_HELP``; see :class:`RerunRecorder`).
    out_dir : path-like
        Folder receiving ``<seqid>.rrd``.
    result : giirs.result.SequenceResult or dict, optional
        For ``full``: the result to store instead of the one the run ends with (the second
        run of a ``failures`` sequence keeps the first run's record).
    name : str, optional
        File name without ``.rrd`` (default: the SEQID made safe); see :class:`RerunRecorder`.

    Returns
    -------
    giirs.recorder.Recorder
        :class:`RerunRecorder`, or :class:`giirs.recorder.NullRecorder` for ``"off"``.

    Raises
    ------
    ValueError
        For an unknown policy, or ``result`` with another policy than ``full``.
    """
    if policy == "off":
        from giirs.recorder import NullRecorder

        return NullRecorder()
    if policy not in POLICIES:
        raise ValueError(f"unknown recording policy {policy!r}; choose one of "
                         f"{', '.join(POLICIES)}")
    return RerunRecorder(out_dir, policy, result=result, name=name)

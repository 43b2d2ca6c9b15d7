"""viz: Rerun recordings of the pipeline, written to disk and read back headless."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import rerun as rr
from rerun.chunk import Chunk, RrdReader

from giirs.batch import process_recorded
from giirs.recorder import MemoryRecorder, NullRecorder
from giirs.result import SequenceResult
from viz import make_recorder, open_recording, summarize
from viz.chunks import key_value_chunk
from viz.codecs import frame_scale
from viz.coords import uv_to_xy, xy_to_uv
from viz.recorder import RerunRecorder
from viz.summary_table import recording_paths
from viz.synthetic import drive, simulated_sequence


@pytest.fixture(autouse=True)
def _strict() -> Any:
    """Rerun logging errors raise instead of warning (a bad shape must fail the test)."""
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


class Tee:
    """Sends every hook call to several recorders (to compare a file with the payloads)."""

    enabled = True

    def __init__(self, *recorders: Any) -> None:
        self.recorders = recorders

    def begin(self, sequence: Any, config: Any) -> None:
        for r in self.recorders:
            r.begin(sequence, config)

    def stage(self, name: str, **payload: Any) -> None:
        for r in self.recorders:
            r.stage(name, **payload)

    def log(self, message: str, level: str = "INFO") -> None:
        for r in self.recorders:
            r.log(message, level)

    def end(self, result: Any) -> None:
        for r in self.recorders:
            r.end(result)


def _pipeline():
    """giirs.pipeline.process and a simulated single-star sequence."""
    from giirs.pipeline import PipelineConfig, process
    from giirs.simulate import make_preset

    seq = make_preset("single")[0][0]
    return process, PipelineConfig(), seq


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One full recording of the real pipeline, with the payloads kept beside it."""
    out = tmp_path_factory.mktemp("full")
    process, config, seq = _pipeline()
    mem = MemoryRecorder()
    rec = make_recorder("full", out)
    rr.set_strict_mode(True)
    result = process(seq, config, recorder=Tee(rec, mem))
    return {"path": rec.path, "mem": mem, "result": result, "seq": seq, "config": config,
            "out": out}


# -- coordinates ---------------------------------------------------------------------------------
def test_xy_to_uv_maps_row_column_to_column_row_pixel_corners() -> None:
    assert xy_to_uv(10, 20).tolist() == [20.5, 10.5]
    uv = xy_to_uv(np.array([0.0, 255.0]), np.array([0.0, 329.0]))
    assert uv.tolist() == [[0.5, 0.5], [329.5, 255.5]]  # pixel centres of the corner pixels
    x, y = uv_to_xy(uv)
    assert x.tolist() == [0.0, 255.0] and y.tolist() == [0.0, 329.0]


def test_logged_com_point_lies_in_the_brightest_raw_pixel(tmp_path: Path) -> None:
    seq = simulated_sequence("known-star", x0=100.0, y0=150.0, amplitude=3000.0)
    rec = make_recorder("full", tmp_path)
    drive(rec, seq)
    r = open_recording(rec.path)
    raw = r.cube("frames/raw")
    pts = r.points("stars/0/com")
    checked = 0
    for _, p in pts.iterrows():
        i, j = np.unravel_index(int(np.argmax(raw[int(p.frame)])), raw.shape[1:])
        frac = np.abs(np.array([p.x, p.y]) - np.round([p.x, p.y]))
        if (frac < 0.35).all():  # COM well inside a pixel: it must be the brightest one
            # Image of 256 rows x 330 columns: pixel a[i, j] covers u in [j, j+1), v in [i, i+1).
            assert (int(np.floor(p.u)), int(np.floor(p.v))) == (j, i)
            checked += 1
    assert checked >= 8


# -- full recording read back --------------------------------------------------------------------
def test_full_recording_reads_back_exactly(full_run: dict[str, Any]) -> None:
    r = open_recording(full_run["path"])
    mem, seq = full_run["mem"], full_run["seq"]
    raw = r.cube("frames/raw")
    assert raw.dtype == seq.frames.dtype and np.array_equal(raw, seq.frames)
    assert np.array_equal(r.image("frames/raw", frame=7), seq.frames[7])
    noise, segment = mem.stages["noise"][0], mem.stages["segment"][0]
    for entity, cube in (("frames/noise_mask", noise["mask"]),
                         ("frames/denoised", noise["denoised"]),
                         ("frames/segmented", segment["segmented"])):
        back = r.cube(entity)
        assert back.shape == cube.shape
        assert np.max(np.abs(back - cube)) <= 1e-3, entity
    fused = mem.stages["fusion"][0]["fused"]
    assert np.max(np.abs(r.image("fused") - fused)) <= 1e-3


def test_points_lines_and_scalars_match_the_payloads(full_run: dict[str, Any]) -> None:
    r = open_recording(full_run["path"])
    mem = full_run["mem"]
    cen = mem.stages["centroid"][0]
    pts = r.points("stars/0/com")
    ok = np.isfinite(cen["x_com"]) & np.isfinite(cen["y_com"])
    assert pts.frame.tolist() == np.flatnonzero(ok).tolist()
    np.testing.assert_allclose(pts.x, cen["x_com"][ok], atol=1e-4)  # stored as float32
    np.testing.assert_allclose(pts.y, cen["y_com"][ok], atol=1e-4)
    np.testing.assert_allclose(pts.time, full_run["seq"].times[ok], atol=1e-9)
    fits = mem.stages["fit"]
    final = fits[-1]
    fit_pts = r.points("stars/0/fit")
    np.testing.assert_allclose(fit_pts.x, final["x_fit"], atol=1e-4)
    for f in fits:
        assert len(r.points(f"stars/0/fit_{f['method']}")) == len(f["x_fit"])
    res_x = r.scalars("stars/0/residual/x")
    good = np.isfinite(final["residual_x"])
    np.testing.assert_allclose(res_x.to_numpy(), final["residual_x"][good], atol=1e-12)
    (line,) = r.lines("stars/0/line")
    np.testing.assert_allclose(line[0], [final["x_fit"][0], final["y_fit"][0]], atol=1e-4)
    cands = mem.stages["detect"][0]["candidates"]
    assert len(r.lines("fused/candidates")) == len(cands)
    scores = r.values("fused/candidates")["score"]
    np.testing.assert_allclose(np.atleast_1d(scores), [c.score for c in cands])
    assert len(r.lines("fused/trajectories")) == sum(c.accepted for c in cands)


def test_summary_log_and_properties(full_run: dict[str, Any]) -> None:
    r = open_recording(full_run["path"])
    result: SequenceResult = full_run["result"]
    assert r.result() == json.loads(result.to_json())
    assert r.recording_id == full_run["seq"].seq_id
    logged = r.log()
    for _level, message in full_run["mem"].messages:
        assert message in set(logged.text)
    assert logged.step.is_monotonic_increasing
    props = r.properties()
    seq = full_run["seq"]
    assert props["seq_id"] == seq.seq_id and props["date_obs"] == seq.date_obs
    assert props["los_ra"] == pytest.approx(seq.los_ra)
    assert props["config"] == json.loads(json.dumps(full_run["config"].to_dict()))
    import giirs

    assert props["giirs_version"] == giirs.__version__
    feats = r.features()
    assert {"background", "saturated_fraction", "n_segmented", "residual_rms"} <= set(feats)
    assert "# " in r.summary_markdown()


def test_blueprint_is_saved_in_the_file(full_run: dict[str, Any]) -> None:
    rd = RrdReader(full_run["path"])
    assert rd.blueprints(), "no blueprint store in the recording"
    assert [s.recording_id for s in rd.recordings()] == [full_run["seq"].seq_id]


def test_full_recording_size_is_within_three_raw_cubes(full_run: dict[str, Any]) -> None:
    assert full_run["path"].stat().st_size <= 3 * full_run["seq"].frames.nbytes


# -- policies -----------------------------------------------------------------------------------
def test_policy_off_writes_nothing(tmp_path: Path) -> None:
    rec = make_recorder("off", tmp_path)
    assert isinstance(rec, NullRecorder)
    drive(rec, simulated_sequence("off-seq"))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError):
        make_recorder("everything", tmp_path)


def test_policy_summary_has_no_frames(tmp_path: Path) -> None:
    process, config, seq = _pipeline()
    rec = make_recorder("summary", tmp_path)
    assert rec.enabled is False  # the pipeline skips the full-frame intermediates
    result = process(seq, config, recorder=rec)
    r = open_recording(rec.path)
    assert not [e for e in r.entities() if e.startswith(("/frames", "/stars", "/fused"))]
    assert r.result() == json.loads(result.to_json())
    assert r.features()["recorded"] == "summary"
    assert not r.log().empty
    assert not RrdReader(rec.path).blueprints()  # nothing to lay out: viewer defaults


def test_summary_only_file_holds_what_a_full_file_holds(tmp_path: Path) -> None:
    # Summary-only files are encoded from ready chunks, full ones through a stream: the
    # properties, summary key-values and log must come out the same either way.
    process, config, seq = _pipeline()
    recs = {p: make_recorder(p, tmp_path / p) for p in ("summary", "full")}
    results = {p: process(seq, config, recorder=rec) for p, rec in recs.items()}
    short, full = (open_recording(recs[p].path) for p in ("summary", "full"))
    assert short.properties() == full.properties()
    assert short.properties()["seq_id"] == seq.seq_id
    summary = short.values("summary")
    assert set(summary) == set(full.values("summary"))
    assert summary["status"] == results["summary"].status and summary["reason"] == ""
    assert short.result() == json.loads(results["summary"].to_json())
    assert short.summary_markdown().splitlines()[0] == full.summary_markdown().splitlines()[0]
    assert list(short.log().text) == [m for m in full.log().text if m in set(short.log().text)]
    entry = RrdReader(recs["summary"].path).recordings()[0]
    assert (entry.application_id, entry.recording_id) == ("giirs", seq.seq_id)


def test_key_value_chunks_are_stored_as_rerun_anyvalues_stores_them() -> None:
    values = {"status": "ok", "target": 3, "rms": 0.25, "anomalous": False, "n": -1}
    theirs = Chunk.from_columns("summary", indexes=[], columns=rr.AnyValues.columns(
        **{k: [v] for k, v in values.items()})).to_record_batch()

    def columns(batch: Any) -> dict[str, Any]:
        return {f.name: (str(f.type), batch.column(f.name).to_pylist())
                for f in batch.schema if f.name in values}

    as_numpy = {"status": "ok", "target": np.int64(3), "rms": np.float64(0.25),
                "anomalous": np.bool_(False), "n": np.int32(-1)}
    for given in (values, as_numpy):
        ours = key_value_chunk("summary", {**given, "missing": None}).to_record_batch()
        assert columns(ours) == columns(theirs)
        assert set(values) <= set(ours.schema.names) and "missing" not in ours.schema.names
        assert ours.schema.field("status").metadata == theirs.schema.field("status").metadata


def test_policy_failures_records_ok_sequences_as_summary(tmp_path: Path) -> None:
    rec = make_recorder("failures", tmp_path)
    assert rec.enabled is False  # as cheap for the pipeline as an unrecorded run
    drive(rec, simulated_sequence("ok-seq"))
    assert rec.wants_full is False
    r = open_recording(tmp_path / "ok-seq.rrd")
    assert "/frames/raw" not in r.entities()
    assert r.result()["status"] == "ok" and r.features()["recorded"] == "summary"


def test_policy_failures_asks_for_a_full_recording_of_failing_sequences(tmp_path: Path) -> None:
    seq = simulated_sequence("bad-seq")
    first = make_recorder("failures", tmp_path)
    failed = drive(first, seq, status="rejected", reason="target too far")
    assert first.wants_full is True
    summary = open_recording(first.path)  # a summary is there even if no second run follows
    assert summary.result()["status"] == "rejected" and "/frames/raw" not in summary.entities()
    # The second run ends "ok", but the full recording keeps the record it was given.
    again = make_recorder("full", tmp_path, result=failed)
    drive(again, seq, status="ok")
    assert again.path == first.path
    r = open_recording(again.path)
    assert np.array_equal(r.cube("frames/raw"), seq.frames)
    assert r.result()["status"] == "rejected" and r.result()["reason"] == "target too far"
    assert r.features()["recorded"] == "full"
    with pytest.raises(ValueError):
        make_recorder("summary", tmp_path, result=failed)


def test_failures_policy_records_anomalous_ok_sequences_in_full(tmp_path: Path) -> None:
    process, config, _ = _pipeline()
    seq = simulated_sequence("hot-seq", amplitude=6000.0)  # clipped at 4095
    result = process_recorded(seq, config, "failures", tmp_path)
    assert result.status == "ok"
    r = open_recording(tmp_path / "hot-seq.rrd")
    feats = r.features()
    assert feats["saturated_fraction"] > 0 and feats["anomalous"]
    assert "/frames/raw" in r.entities() and feats["recorded"] == "full"


def test_failures_policy_reruns_only_failing_sequences(tmp_path: Path) -> None:
    process, config, seq = _pipeline()
    process_recorded(seq, config, "failures", tmp_path)
    assert "/frames/raw" not in open_recording(tmp_path / f"{seq.seq_id}.rrd").entities()
    bad = seq.replace(seq_id="far-target", target_xy=(10.0, 10.0))  # no star near: rejected
    result = process_recorded(bad, config, "failures", tmp_path)
    assert result.status == "rejected"
    r = open_recording(tmp_path / "far-target.rrd")
    assert np.array_equal(r.cube("frames/raw"), bad.frames)
    assert r.result() == json.loads(result.to_json())  # the first run's record, not the replay's
    assert r.features()["recorded"] == "full"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"{seq.seq_id}.rrd", "far-target.rrd"])


def test_error_status_is_recorded(tmp_path: Path) -> None:
    seq = simulated_sequence("err-seq")
    rec = RerunRecorder(tmp_path, "failures")
    rec.begin(seq, None)
    rec.stage("raw", frames=seq.frames, times=seq.times)
    rec.log("error: RuntimeError: boom", "ERROR")
    rec.end(SequenceResult(seq.seq_id, "error", "RuntimeError: boom"))
    assert rec.wants_full
    r = open_recording(tmp_path / "err-seq.rrd")
    assert r.result()["status"] == "error"
    assert r.log().level.tolist() == ["ERROR"]
    assert not [p for p in tmp_path.iterdir() if p.name != "err-seq.rrd"]


def test_noise_cubes_are_stored_as_scaled_integers_and_read_back(
        full_run: dict[str, Any]) -> None:
    """Eq. 4 mask: uint16 sums with meter = C_i, bit-exact; denoised, segmented within 2**-11."""
    r = open_recording(full_run["path"])
    noise, segment = full_run["mem"].stages["noise"][0], full_run["mem"].stages["segment"][0]
    counts = frame_scale(noise["mask"].shape[0], noise["n_s"], noise["method"])
    assert counts is not None and counts.max() > 1
    assert np.array_equal(r.cube("frames/noise_mask"), noise["mask"])  # bit-exact
    for entity, cube in (("frames/denoised", noise["denoised"]),
                         ("frames/segmented", segment["segmented"])):
        assert np.max(np.abs(r.cube(entity) - cube)) <= 2.0**-11, entity
    cs = RrdReader(full_run["path"]).stream().filter(content="/frames/noise_mask").collect()
    df = cs.reader("frame", contents="/frames/noise_mask").to_pandas()
    meters = [m[0] for m in df["/frames/noise_mask:DepthImage:meter"]]
    assert meters == counts.tolist()
    fmt = df["/frames/noise_mask:DepthImage:format"].iloc[0][0]
    assert int(fmt["channel_datatype"]) == 8  # U16 (Rerun ChannelDatatype code)


def test_unscalable_noise_cube_falls_back_to_floats(tmp_path: Path) -> None:
    """A mask that is no ratio of integer sums (unknown method) is stored as float32."""
    seq = simulated_sequence("fallback", x0=100.0, y0=150.0, amplitude=3000.0)
    rng = np.random.default_rng(3)
    mask = (200 + rng.normal(0, 3, seq.frames.shape)).astype(np.float32)
    rec = make_recorder("full", tmp_path)
    rec.begin(seq, None)
    rec.stage("raw", frames=seq.frames, times=seq.times)
    rec.stage("noise", mask=mask, denoised=np.maximum(seq.frames - mask, 0), n_s=5,
              method="custom")
    rec.end({"sequence": "fallback", "status": "ok", "reason": "", "target": None,
             "stars": []})
    back = open_recording(rec.path).cube("frames/noise_mask")
    assert back.dtype == np.float32 and np.max(np.abs(back - mask)) <= 2.0**-11


def test_recorders_leave_no_rerun_threads_behind(tmp_path: Path) -> None:
    """Each finished recording (and its blueprint stream) stops its native threads."""
    import os

    def tasks() -> int:
        return len(os.listdir("/proc/self/task"))

    if not os.path.isdir("/proc/self/task"):
        pytest.skip("needs /proc")
    seq = simulated_sequence("threads", x0=100.0, y0=150.0, amplitude=3000.0)
    drive(make_recorder("full", tmp_path / "warm"), seq)
    before = tasks()
    for k in range(4):
        for policy in ("full", "summary"):
            drive(make_recorder(policy, tmp_path / f"{policy}-{k}"), seq)
    assert tasks() <= before + 1

    assert RrdReader(tmp_path / "full-3" / "threads.rrd").blueprints()


# -- many recordings ----------------------------------------------------------------------------
def test_summarize_folder_gives_one_row_per_recording(tmp_path: Path) -> None:
    statuses = {"s-a": "ok", "s-b": "no_star", "s-c": "ok"}
    for k, (name, status) in enumerate(statuses.items()):
        drive(make_recorder("full", tmp_path), simulated_sequence(name, seed=k),
              status=status, reason="" if status == "ok" else "nothing found")
    (tmp_path / ".s-d.rrd.host-1-ab.tmp").write_bytes(b"RRF2 torn")  # a crashed writer's leftover
    table = summarize(tmp_path)
    assert table.sequence.tolist() == sorted(statuses)
    assert dict(zip(table.sequence, table.status, strict=True)) == statuses
    assert table.background.notna().all() and (table.n_segmented > 0).all()
    assert table.residual_rms.lt(0.3).all()
    assert [p.name for p in recording_paths(tmp_path)] == ["s-a.rrd", "s-b.rrd", "s-c.rrd"]



def test_summarize_engines_agree_on_streamed_and_encoded_files(tmp_path: Path) -> None:
    # Rerun's local server (datafusion) must load the summary-only files, which are
    # encoded without a stream, as well as the streamed full ones.
    drive(make_recorder("summary", tmp_path), simulated_sequence("e-summary", seed=1))
    drive(make_recorder("full", tmp_path), simulated_sequence("e-full", seed=2))
    chunks, server = (summarize(tmp_path, engine=e) for e in ("chunks", "server"))
    assert chunks.sequence.tolist() == ["e-full", "e-summary"]
    columns = ["sequence", "status", "recorded", "background", "residual_rms"]
    pd.testing.assert_frame_equal(chunks[columns].reset_index(drop=True),
                                  server[columns].reset_index(drop=True), check_dtype=False)

# -- notebooks ----------------------------------------------------------------------------------
def _embedded_rrd(html: str) -> bytes:
    import base64
    import re

    match = re.search(r'data-rrd="([^"]+)"', html)
    assert match, "no inlined recording in the HTML"
    return base64.b64decode(match.group(1))


def test_notebook_html_inlines_the_recording_and_its_blueprint(tmp_path: Path) -> None:
    from viz.notebook import recording_html

    rec = make_recorder("full", tmp_path)  # summary-only files carry no blueprint
    drive(rec, simulated_sequence("nb-seq"))
    html = recording_html(rec.path, width=640, height=480, app_url="http://127.0.0.1:9090")
    assert 'width="640"' in html and "http://127.0.0.1:9090" in html
    copy = tmp_path / "embedded.rrd"
    copy.write_bytes(_embedded_rrd(html))
    reader = RrdReader(copy)
    assert "nb-seq" in [s.recording_id for s in reader.recordings()]
    assert reader.blueprints()


def test_notebook_show_persists_in_a_headless_saved_notebook(tmp_path: Path) -> None:
    import nbclient
    import nbformat

    rec = make_recorder("summary", tmp_path)
    drive(rec, simulated_sequence("nb-saved"))
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(
        f"import viz.notebook\nviz.notebook.show({str(rec.path)!r}, width=600, height=400)")]
    nbclient.NotebookClient(nb, timeout=60, kernel_name="python3").execute()
    saved = tmp_path / "nb.ipynb"
    nbformat.write(nb, saved)
    outputs = nbformat.read(saved, as_version=4).cells[0].outputs
    html = "".join(o.get("data", {}).get("text/html", "") for o in outputs)
    assert len(_embedded_rrd(html)) > 1000  # the data itself, not a widget reference

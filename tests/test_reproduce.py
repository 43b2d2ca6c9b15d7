"""The detection and centroiding reproductions run on tiny samples and show real properties.

Samples are set through the ``run`` parameters so that the whole file stays well under a
minute; a shared output folder lets Tables 6, 7 and Fig. 15 reuse the evaluated cases.
"""

from __future__ import annotations

import json
import math
import pathlib
import pickle

import numpy as np
import pytest
from scipy.stats import norm

from giirs import instrument
from giirs.evaluate import count_detections
from giirs.reproduce import REGISTRY, Reproduction, cache, load
from giirs.reproduce.common import (
    DETECTION_METHODS,
    RECORD_VERSION,
    cache_dir_for,
    run_cases,
)
from giirs.reproduce.limiting import HardCase, limiting_magnitude, simulate_hard_case
from giirs.reproduce.table3 import sample as table3_sample
from giirs.reproduce.table6 import CENTROID_METHODS
from giirs.reproduce.table6 import sample as table6_sample
from giirs.reproduce.tables import paper_columns
from giirs.simulate.subsets import single_star_cases

SIGMAS = (0.0, 2.0, 6.0, 10.0)
#: The Table 6 sample of these tests: 5 random y phases x 2 magnitudes per sigma_n.
TABLE6_SAMPLE = {"per_cell": 5, "magnitudes": (5.0, 6.5), "sigmas": SIGMAS}


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("reproduce")


@pytest.fixture(scope="module")
def table6(out_dir) -> Reproduction:
    # 5 random y phases x 2 magnitudes = 10 sequences per sigma_n.
    return load("table6")(out_dir=out_dir, progress=False, workers=2, **TABLE6_SAMPLE)


def test_registered() -> None:
    for name in ("table3", "table4", "table6", "table7", "fig15", "limiting"):
        assert name in REGISTRY


def test_run_cases_is_deterministic_and_worker_independent() -> None:
    cases = single_star_cases([6.0], [4.0], step=50)
    one = run_cases(cases, methods=("ours",), progress=False, workers=1)
    two = run_cases(cases, methods=("ours",), progress=False, workers=2)
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a.estimates["psf"], b.estimates["psf"])


def _column_counts(records, field: str, value: float, method: str):
    """TP / FP / FN of ``method`` over all frames of one column's records, pooled."""
    column = [rec for rec in records if rec.key[field] == value]
    return count_detections([f for rec in column for f in rec.detections[method]],
                            [f for rec in column for f in rec.truth])


def test_table3_is_the_detection_protocol_per_column(out_dir) -> None:
    options = {"y_step": 50, "sigmas": (0.0, 6.0)}
    r = load("table3")(out_dir=out_dir, progress=False, **options)
    assert list(r.table.columns) == ["sigma_n = 0", "sigma_n = 6"]
    # The paper's figures stand beside ours for the methods it reports.
    for row in ("GPI eps_p (paper)", "Paper's method eps_r (paper)"):
        assert row in r.table.index
    # Each cell of ours is precision / recall of that column's frames (DESIGN.md section 4),
    # recomputed here from the same records (the cache of the output folder).
    records = run_cases(table3_sample(False, 0, **options).cases, progress=False,
                        cache_dir=cache_dir_for(out_dir))
    for method, label in (("gpi", "GPI eps_p (ours)"), ("gpi_seg", "GPI on Eq. 6 frames eps_p"),
                          ("paper", "Paper's method eps_p (ours)"),
                          ("ours", "Ours (stack + PSF fit) eps_p")):
        for sigma in (0.0, 6.0):
            c = _column_counts(records, "sigma_n", sigma, method)
            assert r.table.loc[label, f"sigma_n = {sigma:g}"] == 100 * c.precision
            recall = label.replace("eps_p", "eps_r")
            assert r.table.loc[recall, f"sigma_n = {sigma:g}"] == 100 * c.recall
    # M = 6.5 is far above our detector's limit: every frame found, nothing false.
    assert (r.table.loc["Ours (stack + PSF fit) eps_r"] == 100).all()
    assert (r.table.loc["Ours (stack + PSF fit) eps_p"] == 100).all()
    assert "sequences" in r.to_markdown()


def test_table4_finds_a_bright_star_everywhere(out_dir) -> None:
    r = load("table4")(out_dir=out_dir, progress=False, y_step=100, magnitudes=(3.5, 7.0))
    assert list(r.table.columns) == ["mag = 3.5", "mag = 7.0"]
    assert "Paper's method eps_p (paper)" in r.table.index
    # A bright star is found by every method in every frame.
    for m in ("GPI", "Paper's method", "Ours (stack + PSF fit)"):
        key = f"{m} eps_r" + ("" if m.startswith("Ours") else " (ours)")
        assert r.table.loc[key, "mag = 3.5"] == 100
    assert (r.table.loc["sequences"] == 1).all()


def test_table6_columns(table6) -> None:
    assert list(table6.table.columns) == [f"sigma_n = {s:g}" for s in SIGMAS]
    for row in ("COM eps_o (paper)", "COM eps_o (ours)", "Paper's method (COM + LSF) eps_y (ours)",
                "Ours (PSF fit) eps_o", "CRLB eps_o", "Ours eps_o / CRLB eps_o",
                "Ours (PSF fit): frames missed"):
        assert row in table6.table.index
    assert (table6.table.loc["sequences"] == 10).all()


def test_psf_fit_reaches_the_crlb(table6) -> None:
    t = table6.table
    for s in SIGMAS[1:]:
        col = f"sigma_n = {s:g}"
        # 10 sequences: eps_o of one sequence is ~1 draw of the fitted trajectory's error,
        # so the sample ratio scatters by ~15 %; 1.5x is the property asked for.
        assert t.loc["Ours eps_o / CRLB eps_o", col] < 1.5, col
    for s in SIGMAS:
        assert t.loc["Ours (PSF fit): frames missed", f"sigma_n = {s:g}"] == 0


def _com_phase_bias(d: np.ndarray) -> np.ndarray:
    """Eq. 12's error on a noiseless spot: the 3 x 3 centre of mass of the pixel-integrated
    Gaussian PSF at phase ``d`` (offset from the pixel centre) minus ``d``."""
    j = np.arange(-1, 2)
    s = instrument.PSF_SIGMA_PX
    f = norm.cdf((j + 0.5 - d[..., None]) / s) - norm.cdf((j - 0.5 - d[..., None]) / s)
    return (f * j).sum(axis=-1) / f.sum(axis=-1) - d


def test_com_error_without_noise_is_the_pixel_phase_bias(table6, out_dir) -> None:
    # Without noise Eq. 12's y error is the pixel-phase bias of the 3 x 3 centre of mass (y is
    # constant along the track): computed here from the PSF alone, for the true y of every
    # frame of the sample's sigma_n = 0 sequences.
    records = [r for r in run_cases(table6_sample(False, 0, **TABLE6_SAMPLE).cases,
                                    methods=CENTROID_METHODS, progress=False,
                                    cache_dir=cache_dir_for(out_dir))
               if r.key["sigma_n"] == 0]
    y = np.concatenate([r.true_xy[:, 1] for r in records])
    bias = float(np.mean(np.abs(_com_phase_bias(y - np.floor(y + 0.5)))))
    # The frames are rounded to whole counts: 1/12 count^2 per pixel moves a 3 x 3 centre of
    # mass by sqrt(6 / 12) / E px, the same in every frame (y does not change), so a
    # sequence's mean error is off by up to that; 3 sigma of its mean over the sequences.
    energy = np.array([instrument.star_energy(r.key["magnitude"]) for r in records])
    rounding = float(np.sqrt(np.sum((np.sqrt(6 / 12) / energy) ** 2)) / len(records))
    t = table6.table
    assert t.loc["COM eps_y (ours)", "sigma_n = 0"] == pytest.approx(bias, abs=3 * rounding)
    # COM + LSF fits a line to those biased positions: the bias stays.
    lsf = t.loc["Paper's method (COM + LSF) eps_y (ours)", "sigma_n = 0"]
    assert lsf == pytest.approx(bias, abs=3 * rounding)
    # The PSF fit models the pixel integration: the bias is gone (an order of magnitude less).
    assert t.loc["Ours (PSF fit) eps_y", "sigma_n = 0"] < bias / 10


def test_scurve_correction_removes_most_of_the_pixel_phase_bias(table6, out_dir) -> None:
    t = table6.table
    records = [r for r in run_cases(table6_sample(False, 0, **TABLE6_SAMPLE).cases,
                                    methods=CENTROID_METHODS, progress=False,
                                    cache_dir=cache_dir_for(out_dir))
               if r.key["sigma_n"] == 0]
    y = np.concatenate([r.true_xy[:, 1] for r in records])
    d = y - np.floor(y + 0.5)
    bias = _com_phase_bias(d)
    # The calibration is a sine of the *measured* phase (2.41), fitted by least squares: on a
    # noiseless spot it leaves bias(d) - A sin(2 pi (d + bias(d))), computed here with the
    # continuous least-squares amplitude of that sine over all phases.
    grid = np.linspace(-0.5, 0.5, 20001)[:-1]
    b = _com_phase_bias(grid)
    basis = np.sin(2 * np.pi * (grid + b))
    amplitude = float(basis @ b / (basis @ basis))
    left = float(np.mean(np.abs(bias - amplitude * np.sin(2 * np.pi * (d + bias)))))
    after = t.loc["Paper's method + S-curve eps_y", "sigma_n = 0"]
    before = t.loc["Paper's method (COM + LSF) eps_y (ours)", "sigma_n = 0"]
    assert left < float(np.mean(np.abs(bias))) / 4  # the model's own promise
    # Eight calibration phases per cell and the rounding to whole counts move the fitted
    # amplitude by a few per cent of 0.055 px: 0.003 px of slack around what the model leaves.
    assert after == pytest.approx(left, abs=0.003)
    assert after < before / 3
    # With noise the correction still takes off the bias without adding scatter of its own.
    for s in SIGMAS:
        col = f"sigma_n = {s:g}"
        assert (t.loc["Paper's method + S-curve eps_y", col]
                < t.loc["Paper's method (COM + LSF) eps_y (ours)", col]), col
    # x is left as the paper's method has it (the correction is of y only).
    assert (t.loc["Paper's method + S-curve eps_x"]
            == t.loc["Paper's method (COM + LSF) eps_x (ours)"]).all()


def test_table7_and_fig15(out_dir, table6, tmp_path) -> None:
    r = load("table7")(out_dir=out_dir, progress=False, **TABLE6_SAMPLE)
    assert list(r.table.columns) == ["mag = 5.0", "mag = 6.5"]
    assert "COM eps_x (paper)" in r.table.index
    # The same records as Table 6, grouped the other way: every sequence once.
    assert r.table.loc["sequences"].sum() == table6.table.loc["sequences"].sum()
    f = load("fig15")(out_dir=tmp_path, progress=False, y_step=50, sigmas=(0.0, 6.0))
    assert list(f.table.columns) == ["0.00", "0.50"]
    assert "Ours (PSF fit), sigma_n = 6" in f.table.index
    assert f.figures["fig15"].exists() and f.figures["fig15"].stat().st_size > 1000
    paths = f.write(tmp_path)
    assert all(p.exists() for p in paths)


def test_limiting_magnitude_definition() -> None:
    p = {5.0: 1.0, 6.0: 1.0, 7.0: 0.995, 8.0: 0.98, 9.0: 1.0}
    r = {5.0: 1.0, 6.0: 0.999, 7.0: 1.0, 8.0: 1.0, 9.0: 1.0}
    assert limiting_magnitude(p, r) == 7.0  # 9.0 passes again but 8.0 broke the run
    assert math.isnan(limiting_magnitude({5.0: 0.5}, {5.0: 1.0}))


def test_limiting_small(tmp_path) -> None:
    r = load("limiting")(out_dir=tmp_path, progress=False, per_cell=1, hard_per_kind=1,
                         magnitudes=(6.0, 7.0, 8.0), sigmas=(6.0,), workers=2)
    lim = r.table.loc["sigma_n = 6"]
    assert lim["ours"] >= lim["paper's method"]
    hard = r.hard
    empty = [i for i in hard.index if i.startswith("empty")]
    assert len(empty) == 6
    # Not one false trajectory from our detector on star-free sequences, stray light included.
    assert (hard.loc[empty, "extra tracks ours"] == 0).all()
    assert (hard.loc[empty, "FP ours"] == 0).all()


# Regressions the limiting hard cases once found; each must stay fixed.
@pytest.mark.parametrize(("kind", "seed", "straylight"), [
    ("empty_straylight", 19, 1.0),  # false track at (44.4, 15.0), score 6.59
    ("cosmic_rays", 3, 0.0),  # a one-frame hit at the edge taken for an entering track
    ("cosmic_rays", 1, 0.0),  # LinAlgError in the PSF fit: status "error", star lost
])
def test_hard_case_regressions(kind: str, seed: int, straylight: float) -> None:
    from giirs.pipeline import process

    sequence, truth = simulate_hard_case(HardCase(kind, 6.0, seed, straylight=straylight))
    result = process(sequence)
    assert result.status == ("ok" if truth.stars else "no_star"), result.reason
    assert len(result.stars) == len(truth.stars)


def test_reproduce_all_writes_one_results_file(tmp_path, monkeypatch):
    # 'all' runs every registered reproduction; stub them to test the command's own work.
    import giirs.reproduce as rp
    from giirs.cli import main

    def fake(name):
        def run(*, full, seed, out_dir, progress):
            import pandas as pd

            return rp.Reproduction(name, f"Title {name}", pd.DataFrame({"a": [1.0]}))
        return run

    monkeypatch.setattr(rp, "load", fake)
    assert main(["reproduce", "all", "--out", str(tmp_path), "--no-progress"]) == 0
    text = (tmp_path / "results.md").read_text()
    for name in rp.REGISTRY:
        assert f"Title {name}" in text
        assert (tmp_path / f"{name}.csv").exists()


def test_paper_columns_pick_the_run_columns_or_none():
    table = {"lsf": {"eps_o": (0.1, 0.2, 0.3)}}
    picked = paper_columns({4.0: [], 0.0: []}, (0.0, 2.0, 4.0), table)
    assert picked == {"lsf": {"eps_o": [0.3, 0.1]}}
    assert paper_columns({1.0: []}, (0.0, 2.0, 4.0), table) == {}  # a grid of our own


# -- the record cache ------------------------------------------------------------------------
CACHE_CASES = single_star_cases([6.0], [4.0], step=50)  # 2 sequences


def _assert_same_records(a, b) -> None:
    """Every member of two record lists equal, arrays to the bit (NaN where NaN)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert (ra.key, ra.status, ra.n_stars) == (rb.key, rb.status, rb.n_stars)
        assert set(ra.detections) == set(rb.detections)
        for fa, fb in [(ra.truth, rb.truth)] + [(ra.detections[m], rb.detections[m])
                                                for m in ra.detections]:
            assert len(fa) == len(fb)
            for xa, xb in zip(fa, fb, strict=True):
                assert xa.dtype == xb.dtype and xa.shape == xb.shape
                np.testing.assert_array_equal(xa, xb)
        for name in ra.estimates:
            np.testing.assert_array_equal(ra.estimates[name], rb.estimates[name])
        np.testing.assert_array_equal(ra.crlb, rb.crlb)
        np.testing.assert_array_equal(ra.true_xy, rb.true_xy)


@pytest.fixture(scope="module")
def fresh_records():
    """The cache cases evaluated without a cache (every detection method)."""
    return run_cases(CACHE_CASES, methods=DETECTION_METHODS, progress=False)


def _no_evaluation(monkeypatch) -> None:
    """Make any evaluation fail, so that a run can only be served by the cache."""
    import giirs.reproduce.common as common

    def fail(*args, **kwargs):
        raise AssertionError("a case was evaluated again")

    monkeypatch.setattr(common, "evaluate_case", fail)


def test_record_cache_is_versioned_json_and_read_back_exactly(tmp_path, monkeypatch,
                                                              fresh_records) -> None:
    first = run_cases(CACHE_CASES, methods=DETECTION_METHODS, progress=False, cache_dir=tmp_path)
    _assert_same_records(first, fresh_records)
    files = list(tmp_path.iterdir())
    assert [p.suffix for p in files] == [".json"]  # nothing else left, no temporaries
    doc = json.loads(files[0].read_text())
    assert (doc["format"], doc["version"]) == (cache.FORMAT, RECORD_VERSION)
    assert len(doc["records"]) == len(CACHE_CASES)
    _no_evaluation(monkeypatch)
    again = run_cases(CACHE_CASES, methods=DETECTION_METHODS, progress=False, cache_dir=tmp_path)
    _assert_same_records(again, fresh_records)


class _Touch:
    """A pickle that creates a file when unpickled: what a cache must never do."""

    def __init__(self, path: pathlib.Path) -> None:
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (self.path,))


def _damaged_caches(doc: dict, sentinel: pathlib.Path) -> dict[str, bytes]:
    """Ways a cache file can be wrong, from a good cache document ``doc``."""
    text = json.dumps(doc)
    record = doc["records"][0]
    short = dict(record, crlb={"shape": [24, 2], "f8": record["crlb"]["f8"][:40]})
    return {
        "truncated": text[: len(text) // 2].encode(),
        "not text": bytes(range(256)),
        "a pickle that runs code": pickle.dumps(_Touch(sentinel)),
        "other version": json.dumps(dict(doc, version=RECORD_VERSION - 1)).encode(),
        "other key": json.dumps(dict(doc, key="0123456789ab")).encode(),
        "array short of its shape": json.dumps(dict(doc, records=[short])).encode(),
        "not a record": json.dumps(dict(doc, records=[[1, 2, 3]])).encode(),
    }


def test_damaged_or_foreign_cache_is_recomputed_not_trusted(tmp_path, monkeypatch,
                                                            fresh_records) -> None:
    good_dir = tmp_path / "good"
    run_cases(CACHE_CASES, methods=DETECTION_METHODS, progress=False, cache_dir=good_dir)
    (good,) = good_dir.iterdir()
    sentinel = tmp_path / "code-ran"
    for what, content in _damaged_caches(json.loads(good.read_text()), sentinel).items():
        folder = tmp_path / what.replace(" ", "_")
        folder.mkdir()
        (folder / good.name).write_bytes(content)
        with pytest.warns(RuntimeWarning, match="record cache not used"):
            records = run_cases(CACHE_CASES, methods=DETECTION_METHODS, progress=False,
                                cache_dir=folder)
        _assert_same_records(records, fresh_records)
        assert not sentinel.exists(), what
        # The damaged file is replaced by a good one.
        assert (folder / good.name).read_text() == good.read_text(), what


def test_pinned_cache_key_stays_a_file_in_the_cache_folder(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(cache.KEY_ENV, "../../elsewhere/x")
    cases = CACHE_CASES[:1]
    run_cases(cases, methods=("ours",), progress=False, cache_dir=tmp_path / "cache")
    assert [p.parent for p in tmp_path.rglob("*.json")] == [tmp_path / "cache"]
    _no_evaluation(monkeypatch)  # the pinned key finds its records again
    run_cases(cases, methods=("ours",), progress=False, cache_dir=tmp_path / "cache")


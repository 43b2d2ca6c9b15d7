"""The star-sensor toolkit's entry points: giirs simulate --star-sensor, PipelineConfig.centroid,
and small runs of giirs reproduce chapter-centroids / chapter-scurve."""

from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from giirs.cli import main
from giirs.commands.simulate import STAR_SENSOR_NAMES
from giirs.pipeline import PipelineConfig, process
from giirs.reproduce import REGISTRY
from giirs.sequence import read_sequence
from giirs.starsensor.projection import SENSOR_PRESETS
from giirs.truth import read_truth

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_simulate_writes_a_star_sensor_image(tmp_path, capsys):
    code = main(["simulate", "--star-sensor", "249.2104", "-12.0386", "13.3845", "--sigma-n",
                 "2", "--seed", "4", "--out", str(tmp_path)])
    assert code == 0
    (path,) = tmp_path.glob("*.fits")
    truth = read_truth(path)
    with fits.open(path) as hdul:
        data, header = hdul[0].data, hdul[0].header
    assert data.shape == (1024, 1024) and data.dtype.kind == "u"
    assert header["ATT_ROLL"] == 13.3845 and header["NSTARS"] == len(truth.stars) >= 5
    assert 19 < np.median(data) < 21  # the background of 20 with sigma_N = 2
    star = truth.stars[0]
    i, j = int(round(star.x[0])), int(round(star.y[0]))
    assert data[i, j] == 255  # a V 2.6 star saturates the 8 bits
    assert "10 stars" in capsys.readouterr().out or len(truth.stars) != 10


def test_simulate_star_sensor_refuses_giirs_options(tmp_path):
    for extra in (["--count", "2"], ["--format", "npz"], ["single"]):
        with pytest.raises(SystemExit) as exc:
            main(["simulate", "--star-sensor", "10", "20", "0", "--out", str(tmp_path), *extra])
        assert exc.value.code == 2
    assert sorted(STAR_SENSOR_NAMES) == sorted(SENSOR_PRESETS)


def test_pipeline_centroid_option():
    assert PipelineConfig().centroid == "com"
    with pytest.raises(ValueError, match="centroid"):
        PipelineConfig(centroid="median")
    seq = read_sequence(SAMPLE / "bright_single.fits")
    truth = read_truth(SAMPLE / "bright_single.fits").stars[0]
    err = {}
    for method in ("com", "psf2d"):
        result = process(seq, PipelineConfig(refine="lsf", centroid=method))
        assert result.status == "ok"
        frames = result.stars[result.target].frames
        err[method] = np.mean([abs(f.y_com - truth.y[f.i]) for f in frames])
    # Eq. 12 keeps its pixel-phase error along y; the per-frame PSF fit does not
    assert err["psf2d"] < 0.5 * err["com"]


def test_reproductions_are_registered():
    assert {"chapter-centroids", "chapter-scurve"} <= set(REGISTRY)


def test_chapter_centroids_small(tmp_path):
    from giirs.reproduce import chapter_centroids
    from giirs.simulate import SingleStarCase

    rep = chapter_centroids.run(trials=12, giirs=False, out_dir=tmp_path)
    assert "threshold e_p at sigma_N 8, T' = T + 20, M 5 (px)" in rep.table.index
    assert rep.table.loc["threshold e_p at sigma_N 8, T' = T + 20, M 5 (px)", "chapter"] == 0.023
    assert set(rep.sections) == {"noise", "noise_filtered", "magnitude", "threshold"}
    paths = rep.write(tmp_path)
    assert (tmp_path / "chapter_centroids.png").stat().st_size > 10_000
    assert any(p.name == "chapter-centroids_noise.csv" for p in paths)
    assert "Fig. 2.17" in rep.to_markdown()
    cases = [SingleStarCase(k, 5.0, 2.0, 0.1 + 0.3 * k, 0) for k in range(2)]
    summary, by_noise = chapter_centroids.giirs_comparison(cases)
    assert summary.loc["2-D PSF fit (ours)", "centre eps_y"] < summary.loc["centroid (2.29)",
                                                                         "centre eps_y"]
    assert by_noise.shape == (6, 1)


def test_chapter_scurve_small(tmp_path):
    from giirs.reproduce import chapter_scurve
    from giirs.simulate import SingleStarCase
    from giirs.starsensor.giirs_scurve import calibrate_giirs

    rep = chapter_scurve.run(repeats=2, giirs=False, out_dir=tmp_path)
    assert rep.table.loc["RMS error before calibration (px)", "chapter"] == 0.055
    ours = rep.table["ours"]
    assert ours["RMS error after, same samples (px)"] < ours["RMS error before calibration (px)"]
    assert (tmp_path / "chapter_scurve.png").exists()
    cal = calibrate_giirs((4.0, 6.0), (2.0,), phases=4)
    cases = [SingleStarCase(k, 5.0, 2.0, 0.2 + 0.25 * k, 0) for k in range(3)]
    by_noise, by_mag, _ = chapter_scurve.giirs_evaluation(cases, cal)
    col = "sigma_n = 2"
    assert by_noise.loc["+ S-curve (M from the flux): eps_y", col] < 0.5 * by_noise.loc[
        "paper's method, COM + LSF: eps_y", col]
    assert list(by_mag.columns) == ["M = 5"]

"""``giirs reproduce table8`` and ``straylight``: the success ratios against simulation truth.

The small samples run here; the goals they print are checked on the full runs (README,
docs/results.md). What is tested: the evaluation follows DESIGN.md section 4 (checked against
hand-made records), the schedule and midnight window, the cache returns the same table, and
the printed goals are computed from the outcomes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from giirs.cli import main
from giirs.reproduce import REGISTRY, load
from giirs.reproduce.table8 import PAPER_TABLE8, goal_lines, success_table
from giirs.reproduce.table8_eval import SUCCESS_RADIUS_PX, evaluate
from giirs.simulate.schedule import paper_day
from giirs.simulate.straylight import CALIBRATED_PEAK


def test_registered():
    assert {"table8", "straylight"} <= set(REGISTRY)


def test_paper_day_follows_the_schedule_and_the_calibrated_light():
    day = paper_day("2017-04-13", step_minutes=180.0, seed=1)
    hours = [t.params["local_time_h"] for _, t in day]
    assert np.allclose(hours, np.arange(0, 24, 3))
    assert [t.params["midnight"] for _, t in day] == [True] + [False] * 7
    strength = [t.params["straylight_strength"] for _, t in day]
    assert strength[0] == pytest.approx(CALIBRATED_PEAK) and strength[4] == min(strength)
    for seq, truth in day:
        assert seq.target_hip is not None and truth.stars[0].catalog_id == f"HIP {seq.target_hip}"
        assert truth.stars[0].magnitude < 7.0


def test_evaluation_is_design_section_4():
    seq, truth = paper_day("2017-04-12", step_minutes=720.0, seed=2)[1]  # noon
    good = evaluate(seq, truth, "ours")
    assert good.success and not good.wrong and good.error_px < 0.05
    # the same sequence, the truth moved by 0.6 px: the centroid is now wrong
    star = dataclasses.replace(truth.stars[0], x=tuple(np.asarray(truth.stars[0].x) + 0.6))
    moved = dataclasses.replace(truth, stars=(star,))
    bad = evaluate(seq, moved, "ours")
    assert bad.error_px > SUCCESS_RADIUS_PX and bad.wrong and not bad.success


def _frame(rows):
    return pd.DataFrame(rows, columns=["date", "method", "midnight", "success", "wrong"])


def test_table_and_goals_are_the_outcomes():
    rows = ([("2017-04-12", "paper", False, k < 99, False) for k in range(100)]
            + [("2017-04-12", "paper", True, k < 7, False) for k in range(10)]
            + [("2017-04-12", "ours", False, True, False) for k in range(100)]
            + [("2017-04-12", "ours", True, k < 9, k == 9) for k in range(10)])
    frame = _frame(rows)
    table = success_table(frame)
    assert table.loc["2017-04-12", "paper's method: non-midnight"] == pytest.approx(99.0)
    assert table.loc["2017-04-12", "paper's method: midnight"] == pytest.approx(70.0)
    assert table.loc["2017-04-12", "paper: midnight"] == PAPER_TABLE8["2017-04-12"][1]
    lines = goal_lines(frame)
    assert lines[0].startswith("PASS: paper's method, midnight success 70.00")
    assert lines[1].startswith("PASS: paper's method, non-midnight success 99.00")
    assert lines[2].startswith("FAIL: ours, midnight success 90.00")
    assert lines[-1].startswith("FAIL: ours, midnight wrong centroids 10.00")


def test_table8_small_run_and_cache(tmp_path):
    run = load("table8")
    first = run(out_dir=tmp_path, progress=False, days=("2017-04-12",), step=180.0)
    again = run(out_dir=tmp_path, progress=False, days=("2017-04-12",), step=180.0)
    pd.testing.assert_frame_equal(first.table, again.table)
    assert "PASS" in first.notes or "FAIL" in first.notes
    assert first.table.loc["2017-04-12", "sequences (midnight)"] == "8 (1)"


@pytest.mark.slow
def test_straylight_ablation_small_run(tmp_path):
    from giirs.reproduce.straylight import VARIANTS
    from giirs.simulate.glare import GLARE_STRENGTHS

    rep = load("straylight")(out_dir=tmp_path, progress=False, step=90.0)
    table = rep.table
    assert table.loc["G = 2, all checks", "false tracks, star-free"].startswith("0 (")
    assert "goal 0" in rep.notes and table.shape[0] == len(GLARE_STRENGTHS) * len(VARIANTS)


def test_cli_reproduce_table8(tmp_path, monkeypatch, capsys):
    import giirs.reproduce.table8 as t8

    monkeypatch.setattr(t8, "SMALL", (("2017-04-12",), 360.0))
    assert main(["reproduce", "table8", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "Table 8" in out and "98.25" in out and (tmp_path / "table8.csv").exists()


def test_cli_simulates_the_paper_schedule_and_glare(tmp_path):
    from giirs import read_sequence
    from giirs.truth import read_truth, truth_path_for

    assert main(["simulate", "--day", "--paper-schedule", "--step-minutes", "720",
                 "--out", str(tmp_path / "day")]) == 0
    paths = sorted((tmp_path / "day").glob("*.fits"))
    assert [p.name for p in paths] == ["2017-04-12_0000.fits", "2017-04-12_1200.fits"]
    assert read_sequence(paths[0]).target_hip is not None
    assert read_truth(truth_path_for(paths[0])).params["midnight"] is True
    assert main(["simulate", "glare-empty", "--strength", "1.5", "--out",
                 str(tmp_path / "g")]) == 0
    truth = read_truth(truth_path_for(tmp_path / "g" / "glare_empty.fits"))
    assert truth.params["glare_strength"] == 1.5 and truth.stars == ()
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "single", "--paper-schedule", "--out", str(tmp_path)])
    assert exc.value.code == 2

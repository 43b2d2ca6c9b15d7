# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Midnight triage: a day of sequences, the failures ranked by why
#
# Around local midnight the Sun is behind the Earth, close to the instrument's line of sight,
# and stray light floods the detector (the paper's Table 8: execution success falls from
# about 98.5 % by day to 67-79 % around midnight). This notebook does what an analyst does
# with such a night:
#
# 1. simulate a day of sequences (one every `STEP_MINUTES` of local time) and, when the
#    simulator has it, a night of stronger stray light than the paper's;
# 2. batch-process them with the `failures` recording policy (what
#    `giirs process DIR --record failures --out OUT` does): every sequence gets a summary
#    recording, the failed or anomalous ones a full one;
# 3. plot success by local time, for our pipeline and the paper's method;
# 4. rank the failures by the anomaly features `viz.summarize` reads from the recordings;
# 5. drill into the worst cases: masks, segmented and fused images side by side, read back
#    from their recordings, with the `giirs view` command that opens each.

# %% tags=["parameters"]
import os
from pathlib import Path

ROOT = Path(os.environ.get("GIIRS_ROOT", Path.cwd().parent if Path.cwd().name == "notebooks"
                           else Path.cwd()))
OUT = Path(os.environ.get("GIIRS_OUT", ROOT / "out" / "notebooks")) / "midnight_triage"
SMALL = bool(os.environ.get("GIIRS_NOTEBOOK_SMALL"))  # the tests' quick run
STEP_MINUTES = 90.0 if SMALL else 20.0  # local-time step of the simulated day
GLARE_STRENGTH = 2.0  # the stronger stray light (if the simulator has it)
GLARE_STEP_MINUTES = 45.0 if SMALL else 10.0  # the night is 22:30-01:30
N_DRILL = 2 if SMALL else 3  # worst cases drilled into
SEED = 0

# %%
import importlib
import json
import shutil
import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

plt.rcParams["figure.dpi"] = 80  # keeps the executed notebook small

import viz
import viz.figures
from giirs.batch import find_sequences, process_files
from giirs.pipeline import PipelineConfig
from giirs.simulate import PresetOptions, day_sequences
from giirs.simulate.presets import write_outputs
from giirs.simulate.straylight import local_solar_time

# %% [markdown]
# ## Simulate a day, and a night of stronger light
#
# Each sequence is written as FITS with its truth sidecar, as real data would arrive.

# %%
def simulator(name: str):
    """A simulator function of this version of giirs, or None (older versions lack some)."""
    for module in ("giirs.simulate", "giirs.simulate.schedule"):
        try:
            found = getattr(importlib.import_module(module), name, None)
        except ImportError:
            found = None
        if found is not None:
            return found
    return None


paper_day, glare_night = simulator("paper_day"), simulator("glare_night")
if paper_day is not None:  # the paper's stars and schedule, the calibrated midnight light
    sets = {"day": paper_day(step_minutes=STEP_MINUTES, seed=SEED)}
else:  # one synthetic star per sequence under the simulator's midnight light
    sets = {"day": day_sequences(PresetOptions(step_minutes=STEP_MINUTES, seed=SEED))}
if glare_night is not None:  # stronger stray light than the paper's
    sets["glare"] = glare_night(strength=GLARE_STRENGTH, step_minutes=GLARE_STEP_MINUTES,
                                seed=SEED, stars=True)
else:
    print("this simulator has no stronger stray-light setting yet: the day only")
shutil.rmtree(OUT, ignore_errors=True)  # this notebook's folder: no recording of an older run
truth, files = {}, {}
for name, pairs in sets.items():
    files[name] = write_outputs(pairs, OUT / "data" / name)
    for seq, tr in pairs:
        truth[(name, seq.seq_id)] = {
            "local_time_h": local_solar_time(seq.date_obs), "truth": tr,
            "strength": tr.params.get("straylight_strength", tr.params.get("strength"))}
print({name: len(f) for name, f in files.items()}, "sequences")

# %% [markdown]
# ## Batch-process with the `failures` policy
#
# Our pipeline (the default configuration) and the paper's method (line detection on the
# fused image, `detector="line"`), each into its own folder.

# %%
# A PSF fit that runs off on a glare blob overflows an exponential before it is refused; the
# pipeline handles it (the log says which fit stands), the warning would only clutter this page.
warnings.filterwarnings("ignore", message="overflow encountered", category=RuntimeWarning)
METHODS = {"ours": PipelineConfig(), "paper": PipelineConfig(detector="line")}
results = []
for name in sets:
    for method, config in METHODS.items():
        out = OUT / method / name
        table = process_files(find_sequences([OUT / "data" / name]), out, config,
                              record="failures", workers=1, progress=False)
        table = table.drop_duplicates("sequence").assign(set=name, method=method)
        results.append(table)
results = pd.concat(results, ignore_index=True)
results["local_time_h"] = [truth[(s, q)]["local_time_h"] for s, q in
                           zip(results["set"], results["sequence"], strict=True)]
results["ok"] = results["status"] == "ok"
results.groupby(["set", "method"])["ok"].mean().rename("execution success").to_frame()


# %% [markdown]
# A success is only worth counting if the centroid is right: the target's fitted position at
# its reference time against the simulation's truth (more than 0.5 px off is a wrong
# centroid, DESIGN.md section 4).

# %%
def centroid_error(row: pd.Series) -> float:
    """Distance of the fitted target to its true position at t_ref, pixels (NaN: no fit)."""
    star = truth[(row["set"], row["sequence"])]["truth"].stars
    if not row["ok"] or not star or not np.isfinite(row.get("x0", np.nan)):
        return np.nan
    times = np.asarray(truth[(row["set"], row["sequence"])]["truth"].times)
    tx = np.interp(row["t_ref"], times, star[0].x)
    ty = np.interp(row["t_ref"], times, star[0].y)
    return float(np.hypot(row["x0"] - tx, row["y0"] - ty))


results["centroid_error_px"] = results.apply(centroid_error, axis=1)
results["wrong_centroid"] = results["centroid_error_px"] > 0.5
results.groupby(["set", "method"])[["ok", "wrong_centroid"]].sum()

# %% [markdown]
# ## Success by local time

# %%
fig, axes = plt.subplots(1, len(sets), figsize=(6 * len(sets), 3), squeeze=False)
for ax, name in zip(axes[0], sets, strict=True):
    part = results[results["set"] == name]
    # hours from local midnight, so that the night is one stretch in the middle of the plot
    from_midnight = (part["local_time_h"] + 12.0) % 24.0 - 12.0
    for k, (method, group) in enumerate(part.groupby("method")):
        hours = from_midnight[group.index]
        ax.plot(hours, group["ok"].astype(int) + 0.05 * (k - 0.5), "o", ms=3, alpha=0.7,
                label=method)
    strength = [truth[(name, q)]["strength"] for q in part["sequence"]]
    if any(s is not None for s in strength):
        ax2 = ax.twinx()
        ax2.plot(from_midnight, strength, ".", color="0.6", ms=3)
        ax2.set_ylabel("stray-light strength (grey)", fontsize=8)
    ax.set_ylim(-0.2, 1.2)
    ax.set_yticks([0, 1], ["failed", "ok"])
    ax.set_xlabel("hours from local midnight")
    ax.set_title(f"{name}: success by local time", fontsize=10)
    ax.legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# ## The failures, ranked by their anomaly features
#
# `viz.summarize` reads the summary of every recording (never the images) into one row per
# sequence. Sorting by the saturated area and the background's trend during the sequence puts
# the stray-light cases first; the rejected candidates and their reasons tell what the
# detector threw away, the target's distance to its predicted position tells a wrong track.

# %%
summaries = []
for name in sets:
    for method in METHODS:
        summaries.append(viz.summarize(OUT / method / name).assign(set=name, method=method))
summary = pd.concat(summaries, ignore_index=True)
print(summary["file"].value_counts().to_dict(), "files;",
      summary["recorded"].value_counts().to_dict())
failed = summary[(summary["status"] != "ok") | summary["anomalous"].fillna(False)]
ranked = failed.assign(failed=failed["status"] != "ok").sort_values(
    ["failed", "saturated_area_px", "background_trend"], ascending=False)
COLUMNS = ["set", "method", "sequence", "status", "saturated_area_px", "saturated_growth_px_s",
           "background", "background_trend", "n_rejected", "top_rejection",
           "target_distance_px", "target_residual_rms", "recorded"]
ranked[COLUMNS].head(12)

# %%
fig, ax = plt.subplots(figsize=(5.5, 3.5))
for status, group in summary.groupby("status"):
    ax.scatter(group["saturated_area_px"], group["background_trend"], s=14, label=status)
ax.set_xlabel("saturated area (px per frame)")
ax.set_ylabel("background trend (counts/s)")
ax.set_title("every sequence, both methods", fontsize=10)
ax.legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# Why candidates were rejected, summed over the failed sequences:

# %%
reasons: dict[str, int] = {}
for text in ranked["rejected_reasons"].dropna():
    for reason, count in json.loads(text).items():
        reasons[reason] = reasons.get(reason, 0) + count
pd.Series(reasons, name="rejected candidates").sort_values(ascending=False).to_frame()

# %% [markdown]
# ## Drill-down: the worst cases
#
# The recordings of failed or anomalous sequences hold every intermediate; each is read back
# with `viz.open_recording` and shown as a static figure (the raw frame, the fixed-noise mask,
# the segmented frame, the fused image with the candidate lines). The printed command opens the
# same recording in the Rerun viewer.

# %%
worst = ranked[ranked["recorded"] == "full"].head(N_DRILL)
for _, row in worst.iterrows():
    rec = viz.open_recording(row["path"])
    result = rec.result()
    print(f"{row['set']}/{row['method']}/{row['sequence']}: {result['status']}"
          f" {result.get('reason') or ''}")
    print(f"  saturated {row['saturated_area_px']:.0f} px/frame "
          f"(+{row['saturated_growth_px_s']:.0f} px/s), background {row['background']:.0f} "
          f"counts ({row['background_trend']:+.1f}"
          f" counts/s), {row['n_rejected']} rejected ({row['top_rejection']})")
    path = Path(row["path"])
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    print(f"  open it:  giirs view {shown}")
    viz.figures.stages_figure(rec)
    plt.show()
    log = rec.log()
    for text in log[log["level"] == "WARN"]["text"].head(4):
        print("  log:", text[:110])

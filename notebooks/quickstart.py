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
# # Quickstart: one sequence through the pipeline, its recording read back
#
# Load a sequence (a sample FITS file of the repository, or a simulated one), run the
# pipeline on it with a `full` recorder, and look at what it did: frames, fixed-noise masks,
# segmented and fused images, candidate lines, the fitted trajectory. Every figure below is
# drawn from the recording, read back through `viz`'s readers: what you see is what an
# analyst opening the `.rrd` later sees.

# %% tags=["parameters"]
import os
from pathlib import Path

ROOT = Path(os.environ.get("GIIRS_ROOT", Path.cwd().parent if Path.cwd().name == "notebooks"
                           else Path.cwd()))
OUT = Path(os.environ.get("GIIRS_OUT", ROOT / "out" / "notebooks")) / "quickstart"
SAMPLE = ROOT / "sample_data" / "two_stars.fits"  # two close stars: a good first look
HEADLESS = bool(os.environ.get("GIIRS_NOTEBOOK_HEADLESS"))  # set by `make notebooks`, tests

# %%
import matplotlib.pyplot as plt

plt.rcParams["figure.dpi"] = 80  # keeps the executed notebook small

import viz
import viz.figures
from giirs.pipeline import process
from giirs.sequence import read_sequence

if SAMPLE.is_file():
    sequence = read_sequence(SAMPLE)
else:  # no sample data (e.g. an installed package): simulate the same scene
    from giirs.simulate import make_preset

    sequence = make_preset("two-star")[0][0]
print(sequence.seq_id, sequence.frames.shape, sequence.frames.dtype,
      f"LOS ({sequence.los_ra:.3f}, {sequence.los_dec:.3f}) deg, predicted target",
      sequence.target_xy)

# %% [markdown]
# ## Run the pipeline, recording everything
#
# `viz.make_recorder("full", OUT)` is what `giirs process --record full --out OUT` makes per
# sequence; the result is the record `giirs process` writes as JSON.

# %%
recorder = viz.make_recorder("full", OUT)
result = process(sequence, recorder=recorder)
shown_path = (recorder.path.relative_to(ROOT) if recorder.path.is_relative_to(ROOT)
              else recorder.path)
print(result.status, result.reason or "", "->", shown_path)
for k, star in enumerate(result.stars):
    print(f"star {k}: x0 = {star.fit.x0:.3f}, y0 = {star.fit.y0:.3f} px at "
          f"t_ref = {star.fit.t_ref:.2f} s, residual RMS {star.residual_rms:.3f} px")

# %% [markdown]
# ## Read the recording back
#
# `viz.open_recording` gives numpy arrays and pandas tables: cubes, points, scalar series,
# the result record, the decision log.

# %%
rec = viz.open_recording(recorder.path)
print(len(rec.entities()), "entities, e.g.", ", ".join(rec.entities()[:6]))
raw = rec.cube("frames/raw")
print("raw frames read back bit-exact:", bool((raw == sequence.frames).all()))
rec.log().tail(8)

# %% [markdown]
# ## Frames

# %%
figure = viz.figures.frames_figure(rec)

# %% [markdown]
# ## Stages side by side
#
# The middle frame as read, the per-frame fixed-noise mask (Eq. 4), the segmented frame
# (Eq. 6) and the fused image (Eq. 8) with every candidate line the detector scored
# (green: accepted; grey: rejected, with its reason in `fused/candidates`).

# %%
figure = viz.figures.stages_figure(rec)

# %%
import pandas as pd

candidates = rec.values("fused/candidates")
pd.DataFrame({k: candidates[k] for k in ("score", "accepted", "support", "reason")})

# %% [markdown]
# ## Trajectory and fit
#
# Per-frame centres of mass (Eq. 12) and the fitted straight track (Eq. 13-14 or the PSF fit),
# with the residuals.

# %%
figure = viz.figures.track_figure(rec)

# %% [markdown]
# ## The summary an analyst tabulates
#
# `viz.summarize` reads only the `summary` entities of each file (never the images): one row
# per recording with the anomaly features (columns: `docs/viz.md`).

# %%
viz.summarize(OUT).T

# %% [markdown]
# ## The live viewer (when you run this notebook yourself)
#
# The embedded Rerun viewer keeps no data in a notebook executed headless, so it is skipped
# then (every view above is also a static figure). Run by hand, this cell serves the viewer
# from this machine (`giirs view`'s server on 127.0.0.1: no internet needed) and embeds it.

# %%
if not HEADLESS:
    import socket

    import viz.notebook
    import viz.view

    def _free_port() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    grpc_port, web_port = _free_port(), _free_port()
    server = viz.view.serve([recorder.path], port=grpc_port, web_port=web_port)
    viz.view.wait_until_serving(web_port, proc=server)
    display(viz.notebook.show(recorder.path, app_url=f"http://127.0.0.1:{web_port}"))  # noqa: F821
else:
    print(f"headless: open it with  giirs view {shown_path}")

"""Static matplotlib views of one recording, read back through :mod:`viz.readers`.

A notebook executed headless keeps matplotlib figures but not an embedded Rerun viewer
(``docs/viz.md``), so the views an analyst needs to judge a sequence exist as figures too:
:func:`stages_figure` (raw frame, fixed-noise mask, segmented frame and fused image side by side,
with the candidate lines), :func:`frames_figure` (a few raw frames) and :func:`track_figure`
(each star's centres of mass, fitted trajectory and residuals). Images are drawn with x to the
right and y up (DESIGN.md section 1: arrays are indexed ``[x, y]``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from viz.readers import Recording

__all__ = ["frames_figure", "stages_figure", "track_figure"]

#: Panel size, inches: a frame is 256 x 330 pixels, shown with x horizontal.
PANEL_INCHES = (3.0, 3.6)
#: Percentiles of the display range of the images (the glow near midnight would otherwise
#: make every star invisible).
DISPLAY_PERCENTILES = (1.0, 99.7)


def _show(ax: Any, image: np.ndarray, title: str, cmap: str = "gray") -> None:
    """One image panel, x to the right, y up, display range from percentiles."""
    image = np.asarray(image, dtype=float)
    finite = image[np.isfinite(image)]
    lo, hi = np.percentile(finite, DISPLAY_PERCENTILES) if finite.size else (0.0, 1.0)
    ax.imshow(image.T, origin="lower", cmap=cmap, vmin=lo, vmax=max(hi, lo + 1e-6),
              interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (px)", fontsize=8)
    ax.tick_params(labelsize=7)


def _figure(n: int, rows: int = 1) -> tuple[Any, np.ndarray]:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, n, figsize=(PANEL_INCHES[0] * n, PANEL_INCHES[1] * rows),
                             squeeze=False)
    return fig, axes


def _candidates(rec: Recording, ax: Any) -> None:
    """Overlay the candidate lines (accepted green, rejected grey) if they were recorded."""
    if "/fused/candidates" not in rec.entities():
        return
    accepted = rec.values("fused/candidates").get("accepted")
    lines = rec.lines("fused/candidates")
    flags = accepted if isinstance(accepted, list) and len(accepted) == len(lines) \
        else [True] * len(lines)
    for line, ok in zip(lines, flags, strict=True):
        ax.plot(line[:, 0], line[:, 1], color="lime" if ok else "0.6", lw=1.2 if ok else 0.6)


def stages_figure(rec: Recording, frame: int | None = None) -> Any:
    """Raw frame, noise mask, segmented frame and fused image of a full recording.

    The candidate lines are drawn on the fused image (green: accepted, grey: rejected) and
    the predicted target position (TARG_X/TARG_Y, at t = 0) as a cyan cross on every panel.

    Parameters
    ----------
    rec : Recording
        A full recording (``frames/raw``; the other panels appear when recorded).
    frame : int, optional
        Frame to show (default: the middle one).

    Returns
    -------
    matplotlib.figure.Figure
    """
    have = set(rec.entities())
    raw = rec.cube("frames/raw")
    k = raw.shape[0] // 2 if frame is None else int(frame)
    panels: list[tuple[np.ndarray, str, str]] = [(raw[k], f"raw, frame {k}", "gray")]
    for entity, title, cmap in (("frames/noise_mask", "fixed-noise mask (Eq. 4)", "magma"),
                                ("frames/segmented", "segmented (Eq. 6)", "gray")):
        if f"/{entity}" in have:
            panels.append((rec.image(entity, frame=k), title, cmap))
    if "/fused" in have:
        panels.append((rec.image("fused"), "fused (Eq. 8) + candidates", "inferno"))
    fig, axes = _figure(len(panels))
    for ax, (image, title, cmap) in zip(axes[0], panels, strict=True):
        _show(ax, image, title, cmap)
    axes[0][0].set_ylabel("y (px)", fontsize=8)
    if "/fused" in have:
        _candidates(rec, axes[0][-1])
    target = rec.properties().get("target_xy")
    if isinstance(target, (list, tuple)) and len(target) == 2:  # the predicted t = 0 position
        for ax in axes[0]:
            ax.plot(*target, "+", color="cyan", ms=10, mew=1.2)
    fig.suptitle(str(rec.recording_id), fontsize=10)
    fig.tight_layout()
    return fig


def frames_figure(rec: Recording, frames: tuple[int, ...] | None = None) -> Any:
    """A few raw frames of a full recording (default: first, middle, last).

    Returns
    -------
    matplotlib.figure.Figure
    """
    raw = rec.cube("frames/raw")
    picks = frames or (0, raw.shape[0] // 2, raw.shape[0] - 1)
    fig, axes = _figure(len(picks))
    for ax, k in zip(axes[0], picks, strict=True):
        _show(ax, raw[k], f"raw frame {k}")
    fig.tight_layout()
    return fig


def track_figure(rec: Recording) -> Any:
    """Each star's per-frame centre of mass and fitted trajectory, x(t), y(t) and residuals.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels: x against time, y against time, residual (COM minus fit) against frame.
    """
    import matplotlib.pyplot as plt

    stars = sorted({e.split("/")[2] for e in rec.entities()
                    if e.startswith("/stars/") and e.endswith("/com")}, key=int)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3))
    for k in stars:
        com, fit = rec.points(f"stars/{k}/com"), rec.points(f"stars/{k}/fit")
        axes[0].plot(com.time, com.x, "o", ms=3, label=f"star {k} COM")
        axes[0].plot(fit.time, fit.x, "-", lw=1, label=f"star {k} fit")
        axes[1].plot(com.time, com.y, "o", ms=3)
        axes[1].plot(fit.time, fit.y, "-", lw=1)
        for axis in ("x", "y"):
            entity = f"stars/{k}/residual/{axis}"
            if f"/{entity}" in rec.entities():
                r = rec.scalars(entity)
                axes[2].plot(r.index, r.values, ".-", lw=0.8, label=f"star {k} {axis}")
    for ax, label in zip(axes, ("x (px)", "y (px)", "residual (px)"), strict=True):
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_xlabel("t (s)", fontsize=8)
    axes[1].set_xlabel("t (s)", fontsize=8)
    axes[2].set_xlabel("frame", fontsize=8)
    if stars:
        axes[0].legend(fontsize=7)
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    return fig

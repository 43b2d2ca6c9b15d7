"""Fusion of a sequence into one trajectory image (Section III-B, Eq. 8) and the co-moving stack.

Eq. 8 sums the segmented frames, so a star leaves an l-pixel-long trail (Eq. 9) that the paper
searches for. :func:`comoving_stack` instead adds the frames shifted back along the expected
drift, so the whole track of a star lands on one spot: a matched filter for a point moving at
the known velocity (Eq. 2), with a signal-to-noise ratio sqrt(C) times that of one frame.
"""

from __future__ import annotations

import numpy as np

from giirs.geometry import pixel_index

__all__ = ["fuse", "frame_shifts", "comoving_stack"]


def fuse(segmented: np.ndarray) -> np.ndarray:
    """Trajectory image I^traj = sum_i I_i^seg (Eq. 8), float32."""
    return segmented.sum(axis=0, dtype=np.float32)


def frame_shifts(times: np.ndarray, velocity: float, t_ref: float) -> np.ndarray:
    """Integer x shift of each frame that brings a star drifting at ``velocity`` px/s back to
    its position at ``t_ref``: the drift velocity * (t_i - t_ref) rounded as a position is
    (:func:`giirs.geometry.pixel_index`)."""
    return pixel_index(velocity * (np.asarray(times, dtype=float) - t_ref))


def comoving_stack(
    frames: np.ndarray,
    times: np.ndarray,
    velocity: float,
    t_ref: float,
    background: np.ndarray | None = None,
    pad: int = 0,
    subtract_mean: bool = False,
    peak: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the frames shifted along x to follow a star drifting at ``velocity``.

    ``stack[x + pad, y] = sum_i (I_i[x + s_i, y] - B[x + s_i, y])`` with ``s_i`` from
    :func:`frame_shifts`: a star at (x, y) at time ``t_ref`` adds its energy of every frame at
    (x, y). Frames whose shifted row falls outside the detector add nothing there; ``pad``
    extra rows on both sides hold stars that are outside the detector at ``t_ref`` but inside
    it in some frames (entering or leaving during the sequence).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw or denoised frames.
    times : ndarray, shape (C,)
        Frame times, seconds.
    velocity : float
        Drift along +x, pixels per second (Eq. 2).
    t_ref : float
        Time the stack refers to, seconds.
    background : ndarray, shape (N_x, N_y), optional
        A fixed-noise mask to subtract from every frame (e.g. Eq. 1). It is subtracted through
        its own shifted sum, one 2-D addition per distinct shift instead of one per frame.
    pad : int
        Rows added before and after the detector rows.
    subtract_mean : bool
        Use the mean frame (Eq. 1) as ``background``.
    peak : float, optional
        ``frames.max()`` when the caller has it (saves a pass over the cube).

    Returns
    -------
    stack : ndarray, shape (N_x + 2 pad, N_y), float32
        The co-moving sum, counts; row r is detector row r - pad at ``t_ref``.
    coverage : ndarray, shape (N_x + 2 pad,), int
        Number of frames that contributed to each row of the stack.
    """
    n, n_x = frames.shape[:2]
    shifts = frame_shifts(times, velocity, t_ref)
    # Integer frames are summed exactly in int32 (no float32 copy of the cube, no rounding),
    # and the Eq. 1 mean taken off as C * stack - sum_s c_s shift_s(total), exact while that
    # fits.
    exact = (frames.dtype.kind in "iu" and frames.dtype.itemsize <= 2
             and n * n * (1 << 16) <= np.iinfo(np.int32).max)
    acc = np.int32 if exact else np.float32
    stack = np.zeros((n_x + 2 * pad, frames.shape[2]), dtype=acc)
    coverage = np.zeros(n_x + 2 * pad, dtype=int)

    def rows(s: int) -> tuple[int, int]:
        # destination rows r with source row r - pad + s inside the detector
        return max(0, pad - s), min(n_x + 2 * pad, n_x + pad - s)

    # Consecutive frames share a shift (a few pixels of drift over the sequence): each run is
    # summed in place first, one pass over the cube, and only the run sums are shifted; they
    # also add up to the total the Eq. 1 mean needs, which then costs no second pass.
    starts = np.flatnonzero(np.r_[True, shifts[1:] != shifts[:-1]])
    runs = [(int(shifts[a]), int(a), int(b))
            for a, b in zip(starts, np.r_[starts[1:], n], strict=True)]
    total = np.zeros(frames.shape[1:], dtype=acc) if subtract_mean else None
    run_sum = np.empty(frames.shape[1:], dtype=acc)
    # Unsigned counts of up to 16 bits are added in uint16 while the sum cannot overflow
    # (``limit`` frames): the runs frame by frame (quicker than np.sum's cast to int32 on runs
    # of 2-3 frames), and the shifted runs into uint16 partial sums (quicker than adding
    # uint16 into int32), flushed into the int32 sums every ``limit`` frames. Exact
    # (docs/performance.md).
    longest = max(b - a for _, a, b in runs)
    if exact and frames.dtype.kind == "u":
        limit = np.iinfo(np.uint16).max // max(int(frames.max() if peak is None else peak), 1)
    else:
        limit = 0
    short = limit >= 2 * longest  # else flushes would cost more than they save
    short_sum = stack16 = total16 = None
    if short:
        short_sum = np.empty(frames.shape[1:], dtype=np.uint16)
        stack16 = np.zeros(stack.shape, dtype=np.uint16)
        total16 = np.zeros(frames.shape[1:], dtype=np.uint16) if subtract_mean else None
    held = 0  # frames in the partial sums

    def flush() -> None:
        stack[...] += stack16
        stack16.fill(0)
        if total is not None:
            total[...] += total16
            total16.fill(0)

    shift_counts: dict[int, int] = {}
    for s, a, b in runs:
        if not short:
            run = np.sum(frames[a:b], axis=0, dtype=acc, out=run_sum)
        elif b - a == 1:
            run = frames[a]
        else:
            run = np.add(frames[a], frames[a + 1], out=short_sum, dtype=np.uint16)
            for i in range(a + 2, b):
                np.add(run, frames[i], out=run, dtype=np.uint16)
        into, into_total = stack, total
        if short:
            if held + b - a > limit:
                flush()
                held = 0
            held += b - a
            into, into_total = stack16, total16
        shift_counts[s] = shift_counts.get(s, 0) + b - a
        if into_total is not None:
            into_total += run
        lo, hi = rows(s)
        if lo >= hi:
            continue
        src = lo - pad + s
        into[lo:hi] += run[src : src + hi - lo]
        coverage[lo:hi] += b - a
    if short:
        flush()
    if subtract_mean and exact:
        stack *= n
        part = np.empty_like(total)
        for s, c in shift_counts.items():
            lo, hi = rows(s)
            if lo < hi:
                src = lo - pad + s
                np.multiply(total[src : src + hi - lo], c, out=part[: hi - lo])
                stack[lo:hi] -= part[: hi - lo]
        stack = stack.astype(np.float32)
        stack *= np.float32(1.0 / n)
        return stack, coverage
    stack = stack.astype(np.float32, copy=False)
    if subtract_mean:
        background = total / np.float32(n)
    if background is not None:
        for s, c in shift_counts.items():
            lo, hi = rows(s)
            if lo < hi:
                src = lo - pad + s
                stack[lo:hi] -= np.float32(c) * background[src : src + hi - lo]
    return stack, coverage

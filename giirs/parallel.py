"""Mapping a function over many items in worker processes, in order, for simulations and
calibrations (the reproductions, the S-curve calibration).

Results come back in item order, so numbers never depend on the number of workers. The batch
runner of real sequences has its own engine (``giirs.batch``): it writes results as they come
and survives lost workers, which a map of simulated cases does not need.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from tqdm import tqdm

__all__ = ["PARALLEL_MIN_ITEMS", "parallel_imap", "parallel_map"]

#: Items at or above which :func:`parallel_map` uses two processes when not told: below it,
#: starting the workers (an import of numpy, scipy and astropy each) costs more than it saves.
PARALLEL_MIN_ITEMS: int = 200
#: Items a worker takes at a time: few enough to balance uneven cases, enough to keep the
#: per-task pickling small against a case's simulation.
CHUNK_ITEMS: int = 4


def parallel_imap(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int | None = None,
    progress: bool = False,
    desc: str = "cases",
) -> Iterator[Any]:
    """``fn(item)`` for each item, yielded in item order as the ``workers`` processes finish.

    Parameters
    ----------
    fn : callable
        A picklable module-level callable (or an instance of a module-level class).
    items : iterable
    workers : int, optional
        Processes; 1 or fewer runs in this process. Default: 2 for at least
        :data:`PARALLEL_MIN_ITEMS` items, else 1.
    progress : bool
        Show a tqdm progress bar on standard error.
    desc : str
        The progress bar's label.

    Yields
    ------
    Any
        The results, in item order (the workers stop when the generator is closed).
    """
    items = list(items)
    if workers is None:
        workers = 2 if len(items) >= PARALLEL_MIN_ITEMS else 1
    with contextlib.ExitStack() as stack:
        if workers <= 1:
            results = map(fn, items)
        else:
            pool = stack.enter_context(concurrent.futures.ProcessPoolExecutor(workers))
            stack.callback(pool.shutdown, cancel_futures=True)  # closed early: stop queued work
            results = pool.map(fn, items, chunksize=CHUNK_ITEMS)
        yield from tqdm(results, total=len(items), desc=desc, disable=not progress,
                        leave=False)


def parallel_map(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int | None = None,
    progress: bool = False,
    desc: str = "cases",
) -> list:
    """``[fn(item) for item in items]``, over ``workers`` processes (:func:`parallel_imap`).

    Returns
    -------
    list
        The results, in item order.
    """
    return list(parallel_imap(fn, items, workers=workers, progress=progress, desc=desc))

"""giirs.parallel: a map over worker processes, results in item order."""

import math
import time

from giirs.parallel import parallel_imap, parallel_map


def _slow_square(k: int) -> int:
    time.sleep(0.02 * (k % 3))  # uneven items finish out of order
    return k * k


def test_results_come_in_item_order_whatever_the_workers():
    items = list(range(23))
    expected = [k * k for k in items]
    assert parallel_map(_slow_square, items, workers=1) == expected
    assert parallel_map(_slow_square, items, workers=2) == expected
    assert parallel_map(math.sqrt, [], workers=2) == []


def test_a_generator_closed_early_stops_its_workers():
    started = time.perf_counter()
    results = parallel_imap(_slow_square, range(2000), workers=2)
    assert [next(results) for _ in range(5)] == [0, 1, 4, 9, 16]
    results.close()  # the queued items are cancelled, not run to the end
    assert time.perf_counter() - started < 10.0

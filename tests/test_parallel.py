"""map_long_first: the long items start first, the results come back in the items' order."""

import time

import pytest

from hrp_pipeline.parallel import map_long_first


def stamped(item: int) -> tuple[int, int]:
    """The item squared and when it ran (module level: it runs in spawned workers too)."""
    time.sleep(0.01)
    return item * item, time.monotonic_ns()


def is_odd(item: int) -> bool:
    return item % 2 == 1


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_input_order_whatever_ran_first(workers):
    items = [0, 1, 2, 3, 4, 5, 6]
    results = map_long_first(stamped, items, is_odd, workers, "test")
    assert [value for value, _ in results] == [i * i for i in items]
    if workers == 1:  # one process: the long (odd) ones ran first, each group in input order
        ran = sorted(items, key=lambda i: results[i][1])
        assert ran == [1, 3, 5, 0, 2, 4, 6]


def test_no_items_no_work():
    assert map_long_first(stamped, [], is_odd, 2, "test") == []

"""map_long_first: the long items start first; each result comes with its index in the items."""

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
def test_long_items_first_and_each_result_with_its_index(workers):
    items = [0, 1, 2, 3, 4, 5, 6]
    pairs = list(map_long_first(stamped, items, is_odd, workers, "test"))
    assert [i for i, _ in pairs] == [1, 3, 5, 0, 2, 4, 6]  # started in this order, each group in input order
    assert {i: value for i, (value, _) in pairs} == {i: i * i for i in items}
    if workers == 1:  # one process: they also ran in that order
        assert [ran for _, (_, ran) in pairs] == sorted(ran for _, (_, ran) in pairs)


def test_no_items_no_work():
    assert list(map_long_first(stamped, [], is_odd, 2, "test")) == []

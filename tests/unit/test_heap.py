"""The collector's tuning (services.common.heap): what is alive is frozen, later objects are not."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import pytest

from services.common.heap import MIDDLE_THRESHOLD, YOUNG_THRESHOLD, tune_collector


@pytest.fixture
def collector() -> Iterator[None]:
    """Undo the tuning after the test: the rest of the test run keeps the defaults."""
    thresholds = gc.get_threshold()
    try:
        yield
    finally:
        gc.unfreeze()
        gc.set_threshold(*thresholds)


class Node:
    def __init__(self) -> None:
        self.peer: Node | None = None


def test_objects_alive_at_the_call_are_frozen_and_thresholds_set(collector: None) -> None:
    table = [[i] for i in range(1000)]
    frozen = tune_collector()
    assert frozen >= len(table)
    assert gc.get_freeze_count() == frozen
    assert gc.get_threshold()[:2] == (YOUNG_THRESHOLD, MIDDLE_THRESHOLD)
    # A full collection no longer walks the frozen table.
    assert not any(o is table for o in gc.get_objects())


def test_cyclic_garbage_made_after_the_call_is_still_collected(collector: None) -> None:
    tune_collector()
    a, b = Node(), Node()
    a.peer, b.peer = b, a
    del a, b
    assert gc.collect() >= 2  # the two nodes of the cycle

"""The collector's tuning (services.common.heap): what is alive is frozen, later objects are
not, until the refreezer freezes them too."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator

import pytest

from services.common.heap import MIDDLE_THRESHOLD, YOUNG_THRESHOLD, Refreezer, tune_collector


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


def test_a_refreezer_freezes_what_survived_every_interval_of_its_clock(collector: None) -> None:
    tune_collector()
    refreezer = Refreezer(every_s=60.0)
    assert refreezer.maybe(100.0) is False, "the first call starts the clock"
    later = [[i] for i in range(1000)]
    frozen = gc.get_freeze_count()
    assert refreezer.maybe(159.0) is False
    assert refreezer.maybe(160.0) is True
    assert gc.get_freeze_count() >= frozen + len(later)
    assert not any(o is later for o in gc.get_objects())
    assert refreezer.maybe(170.0) is False
    assert refreezer.maybe(10.0) is False, "a clock gone back starts afresh"
    assert refreezer.maybe(70.0) is True
    assert refreezer.freezes == 2
    with pytest.raises(ValueError, match="every_s"):
        Refreezer(every_s=0)


def test_cyclic_garbage_made_before_a_refreeze_is_collected_by_it(collector: None) -> None:
    tune_collector()
    refreezer = Refreezer(every_s=1.0)
    refreezer.maybe(0.0)
    a, b = Node(), Node()
    a.peer, b.peer = b, a
    witness = weakref.ref(a)
    del a, b
    refreezer.maybe(1.0)
    assert witness() is None, "found by the young collection before the freeze"

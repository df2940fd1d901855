"""The sim clock a participant follows: duplicates, implausible jumps, a new timeline."""

from __future__ import annotations

from services.common.clock import MAX_TICK_JUMP, RESYNC_TICKS, SimClock
from services.common.pb.aisle.v1 import aisle_pb2 as pb


def tick(number: int) -> pb.ClockTick:
    return pb.ClockTick(tick=number, sim_ms=min(number * 100, 2**62), period_ms=100)


def test_new_ticks_count_and_duplicates_do_not():
    clock = SimClock()
    assert clock.update(tick(5)) and clock.tick == 5 and clock.now_ms == 500
    assert not clock.update(tick(5))
    assert clock.update(tick(6)) and clock.tick == 6
    assert clock.implausible == 0


def test_a_tick_from_the_far_future_is_ignored_and_real_ticks_go_on():
    clock = SimClock()
    assert clock.update(tick(10))
    assert not clock.update(tick(2**63))
    assert not clock.update(tick(10 + MAX_TICK_JUMP + 1))
    assert clock.implausible == 2
    assert clock.update(tick(11)) and clock.tick == 11
    assert clock.update(tick(11 + MAX_TICK_JUMP))


def test_a_forged_first_tick_is_left_behind_once_the_real_timeline_shows():
    clock = SimClock()
    assert clock.update(tick(2**63))  # nothing to judge the very first tick against
    results = [clock.update(tick(100 + i)) for i in range(RESYNC_TICKS)]
    assert results == [False] * (RESYNC_TICKS - 1) + [True]
    assert clock.tick == 100 + RESYNC_TICKS - 1
    assert clock.update(tick(100 + RESYNC_TICKS))


def test_scattered_implausible_ticks_never_make_a_timeline():
    clock = SimClock()
    clock.update(tick(1))
    for i in range(3 * RESYNC_TICKS):
        assert not clock.update(tick(10**9 + 2 * i))  # never consecutive
    assert clock.tick == 1

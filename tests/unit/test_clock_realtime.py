"""LockstepParticipant: ticks in lockstep are handed over one by one; a participant that fell
behind the real-time clock skips to the newest tick, keeping every input."""

from __future__ import annotations

from services.common.bus import Received
from services.common.clock import LockstepParticipant
from services.common.pb.aisle.v1 import aisle_pb2 as pb


def _participant() -> LockstepParticipant:
    return LockstepParticipant(bus=None, name="test")  # type: ignore[arg-type]  # no bus used


def _tick(n: int, lockstep: bool) -> Received:
    return Received("t/clock/tick", pb.ClockTick(tick=n, sim_ms=100 * n, lockstep=lockstep))


def _states(n: int) -> Received:
    return Received("t/robots/states", pb.RobotStates(sim_ms=100 * n))


def test_realtime_participant_behind_skips_to_the_newest_tick() -> None:
    participant = _participant()
    for n in (1, 2, 3):
        participant._inbox.put(_states(n))
        participant._inbox.put(_tick(n, lockstep=False))
    participant._inbox.put(_states(4))  # published before tick 4, which has not come yet
    step = participant.next_tick(timeout=0)
    assert step is not None
    tick, inputs = step
    assert tick.tick == 3, "the stale ticks 1 and 2 were not skipped"
    assert [i.message.sim_ms for i in inputs] == [100, 200, 300], "inputs lost or reordered"
    assert participant.skipped == 2
    participant._inbox.put(_tick(4, lockstep=False))
    step = participant.next_tick(timeout=0)
    assert step is not None
    assert step[0].tick == 4
    assert [i.message.sim_ms for i in step[1]] == [400], "tick 4's states went to tick 3"


def test_lockstep_ticks_are_never_skipped() -> None:
    participant = _participant()
    for n in (1, 2):
        participant._inbox.put(_states(n))
        participant._inbox.put(_tick(n, lockstep=True))
    first = participant.next_tick(timeout=0)
    second = participant.next_tick(timeout=0)
    assert first is not None and second is not None
    assert [first[0].tick, second[0].tick] == [1, 2]
    assert [i.message.sim_ms for i in first[1]] == [100]
    assert [i.message.sim_ms for i in second[1]] == [200]
    assert participant.skipped == 0


class _Publishes:
    """A stand-in bus that keeps what is published."""

    def __init__(self) -> None:
        from services.common.keys import Keys

        self.keys = Keys("test")
        self.published: list[tuple[str, object]] = []

    def publish(self, key: str, message: object, _qos: object) -> None:
        self.published.append((key, message))


def test_only_lockstep_ticks_are_acknowledged_on_the_bus() -> None:
    bus = _Publishes()
    participant = LockstepParticipant(bus=bus, name="test")  # type: ignore[arg-type]
    participant.ack(pb.ClockTick(tick=1, sim_ms=100, lockstep=False))
    assert bus.published == [], "a real-time tick waits for nobody: no acknowledgement"
    participant.ack(pb.ClockTick(tick=2, sim_ms=200, lockstep=True))
    assert [m.tick for _k, m in bus.published] == [2]  # type: ignore[attr-defined]


def test_a_lockstep_tick_hands_over_what_it_carries_after_what_came_before_it() -> None:
    bus = _Publishes()
    keys = bus.keys
    routes = [
        (keys.clock_tick(), pb.ClockTick),
        (keys.robot_states(), pb.RobotStates),
        (keys.events("rack_delivered"), pb.Event),
        (keys.orders_new(), pb.Order),
    ]
    participant = LockstepParticipant(bus=bus, name="fleet", inputs=routes)  # type: ignore[arg-type]
    order = Received(keys.orders_new(), pb.Order(id="o1"))
    participant._inbox.put(order)
    tick = pb.ClockTick(tick=1, sim_ms=200, period_ms=200, lockstep=True)
    tick.robot_states.sim_ms = 200
    tick.human_states.add(sim_ms=100)  # not one of this participant's inputs
    tick.human_states.add(sim_ms=200)
    tick.events.add(sim_ms=150).rack_delivered.robot_id = "r1"
    tick.events.add(sim_ms=150).encounter.robot_id = "r2"  # nor is this
    participant._inbox.put(Received(keys.clock_tick(), tick))
    step = participant.next_tick(timeout=0)
    assert step is not None
    _tick, inputs = step
    assert [item.key for item in inputs] == [
        keys.orders_new(),
        keys.robot_states(),
        keys.events("rack_delivered"),
    ]
    assert inputs[1].message.sim_ms == 200 and inputs[2].message.rack_delivered.robot_id == "r1"
    # Re-sent (not yet acknowledged), the same tick is a duplicate: nothing handed over twice.
    participant._inbox.put(Received(keys.clock_tick(), tick))
    assert participant.next_tick(timeout=0) is None
    assert [m.tick for _k, m in bus.published] == []  # type: ignore[attr-defined]


def test_tick_contents_keep_the_simulators_order() -> None:
    from services.common.clock import tick_contents
    from services.common.keys import Keys

    keys = Keys("test")
    tick = pb.ClockTick(tick=3, lockstep=True)
    assert tick_contents(tick, keys) == []
    tick.robot_states.sim_ms = 600
    tick.human_states.add(sim_ms=500)
    tick.human_states.add(sim_ms=600)
    tick.events.add(sim_ms=550).safety_stop.robot_id = "r1"
    contents = tick_contents(tick, keys)
    assert [item.key for item in contents] == [
        keys.robot_states(),
        keys.human_states(),
        keys.human_states(),
        keys.events("safety_stop"),
    ]
    assert [item.message.sim_ms for item in contents] == [600, 500, 600, 550]

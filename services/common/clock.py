"""Sim time for every service, and taking part in the simulator's lockstep clock.

All services take time from the simulator's ClockTick stream, never from the wall clock.
In lockstep mode the simulator publishes tick *k* and waits until every registered
participant has acknowledged it before it moves the world on; a participant registers by
declaring a liveliness token ``clock/participants/<name>`` (so a participant that dies stops
being waited for at once) and acknowledges each tick *after* publishing everything it
decided for that tick: zenoh keeps one session's messages of one priority in order, so the
simulator has them all by the time the acknowledgement arrives.

The simulator re-sends a tick it is still waiting on every second; :class:`LockstepParticipant`
answers duplicates with an acknowledgement only, so that a participant that joined just as a
tick went out cannot stall the clock.

A lockstep tick carries the simulator's states and events of that tick (they go out on no
other key: see ``ClockTick`` in the proto); :meth:`LockstepParticipant.next_tick` hands them
over as inputs received on their usual keys, right after everything else that arrived
before the tick, so a participant's code does not depend on how they travelled.
:func:`tick_contents` does the same for anyone else who wants them (the gateway).

Lockstep runs are reproducible as long as the set of participants does not change during the
run: a participant leaving (its token vanishing) is an event at a wall-clock moment.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import zenoh
from google.protobuf.message import Message

from services.common.bus import Accept, Bus, Inbox, QoS, Received
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb

MAX_TICK_JUMP = 600
"""The furthest a tick may lie ahead of the last one (a minute of sim time at 10 Hz): a tick
from further ahead is implausible (a forged or corrupt one would otherwise make every real
tick look old, and the participant deaf for good)."""
RESYNC_TICKS = 30
"""This many consecutive ticks (each the previous one + 1) outside the window are a new
timeline (the simulator restarted, or this participant was far behind) and are followed."""


class SimClock:
    """The latest sim time seen on the clock stream (thread-safe).

    A tick counts when it is newer than the last one by at most :data:`MAX_TICK_JUMP`;
    older ticks are duplicates (re-sent by a waiting simulator). Ticks further ahead, or
    behind, are ignored (``implausible`` counts them) unless :data:`RESYNC_TICKS` of them
    follow each other one by one: then the clock follows that new timeline.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tick = -1
        self._sim_ms = 0
        self._candidate = -1
        self._streak = 0
        self.implausible = 0

    def update(self, tick: pb.ClockTick) -> bool:
        """Record ``tick``; returns False for a duplicate, an older or an implausible tick."""
        with self._lock:
            number = int(tick.tick)
            if self._tick < 0 or self._tick < number <= self._tick + MAX_TICK_JUMP:
                self._accept(tick)
                return True
            if number == self._tick:
                return False  # a re-sent tick
            self._streak = self._streak + 1 if number == self._candidate + 1 else 1
            self._candidate = number
            if self._streak >= RESYNC_TICKS:
                self._accept(tick)
                return True
            if number > self._tick:
                self.implausible += 1
            return False

    def _accept(self, tick: pb.ClockTick) -> None:
        self._tick, self._sim_ms = int(tick.tick), int(tick.sim_ms)
        self._candidate, self._streak = -1, 0

    @property
    def now_ms(self) -> int:
        """The sim time of the latest tick, in milliseconds."""
        with self._lock:
            return self._sim_ms

    @property
    def tick(self) -> int:
        """The latest tick number (-1 before the first)."""
        with self._lock:
            return self._tick


def tick_contents(tick: pb.ClockTick, keys: Keys) -> list[Received[Message]]:
    """What a lockstep tick carries, as if received on the keys it would otherwise have gone
    out on, in the simulator's order: the robots' states, the workers' states (one per world
    step), the events. Empty for a tick that carries nothing (real time)."""
    contents: list[Received[Message]] = []
    if tick.HasField("robot_states"):
        contents.append(Received(keys.robot_states(), tick.robot_states))
    contents.extend(Received(keys.human_states(), states) for states in tick.human_states)
    contents.extend(
        Received(keys.events(event.WhichOneof("kind") or "unknown"), event) for event in tick.events
    )
    return contents


def _carries(tick: pb.ClockTick) -> bool:
    return tick.HasField("robot_states") or bool(tick.human_states) or bool(tick.events)


class _Routes:
    """Whether a participant's input routes take a (key, message) pair, as its subscriber
    would (the first route whose key expression includes the key decides), cached per key:
    the keys a tick carries are few, and matching a key expression is a call into zenoh."""

    def __init__(self, routes: Sequence[tuple[str, Accept]]) -> None:
        self._routes = [(zenoh.KeyExpr(pattern), accept) for pattern, accept in routes]
        self._by_key: dict[str, tuple[bool, Accept]] = {}

    def take(self, item: Received[Message]) -> bool:
        """Whether ``item`` is one of this participant's inputs."""
        found = self._by_key.get(item.key)
        if found is None:
            key = zenoh.KeyExpr(item.key)
            accepts = [accept for pattern, accept in self._routes if pattern.includes(key)]
            found = self._by_key[item.key] = (bool(accepts), accepts[0] if accepts else None)
        routed, accept = found
        if not routed:
            return False
        if accept is None:
            return True
        return isinstance(item.message, accept if isinstance(accept, type) else tuple(accept))


_WAKE: Received[Message] = Received("", pb.ClockTick())
"""Put into a participant's inbox by :meth:`LockstepParticipant.wake` (compared by identity)."""


class LockstepParticipant:
    """Take part in the lockstep clock as ``name``.

    ``inputs`` are the (key expression, accepted types) the service consumes; they arrive on
    the same subscriber as the ticks, so :meth:`next_tick` can hand over, with each tick,
    exactly the messages that were published before it (the simulator publishes its states,
    then the tick). Call :meth:`start` once, then loop: ``next_tick`` → work → :meth:`ack`.
    The same loop works with the real-time clock (acknowledgements are then ignored).
    """

    def __init__(self, bus: Bus, name: str, inputs: Sequence[tuple[str, Accept]] = ()) -> None:
        self.bus = bus
        self.name = name
        self.inputs = list(inputs)
        self.clock = SimClock()
        self._routes = _Routes(self.inputs)
        self._inbox: Inbox[Received[Message]] = Inbox(maxlen=1_000_000)
        self._pending: list[Received[Message]] = []
        self._acked = -1
        self.skipped = 0
        """Real-time ticks skipped because a newer one had already arrived."""

    def start(self) -> None:
        """Subscribe to ticks and inputs, then register (in this order: see the module doc)."""
        keys = self.bus.keys
        self.bus.subscribe_routes(
            [(keys.clock_tick(), pb.ClockTick), *self.inputs], self._inbox.put, remote_only=True
        )
        self.bus.declare_alive(keys.clock_participant(self.name))

    def next_tick(
        self, timeout: float | None = None
    ) -> tuple[pb.ClockTick, list[Received[Message]]] | None:
        """The next new tick with the inputs received before it, or None after ``timeout``
        or when :meth:`wake` was called.

        Duplicate ticks (re-sent by a waiting simulator) are acknowledged here.
        """
        while True:
            item = self._inbox.get(timeout)
            if item is None or item is _WAKE:
                return None
            message = item.message
            if not isinstance(message, pb.ClockTick):
                self._pending.append(item)
                continue
            implausible = self.clock.implausible
            if self.clock.update(message):
                self._acked = min(self._acked, int(message.tick) - 1)  # a new timeline
                later: list[Received[Message]] = []
                if not message.lockstep:
                    message, later = self._catch_up(message)
                inputs, self._pending = self._pending, later
                if _carries(message):
                    contents = tick_contents(message, self.bus.keys)
                    inputs.extend(item for item in contents if self._routes.take(item))
                return message, inputs
            if self.clock.implausible > implausible:
                self.bus.stats.reject("implausible_tick")
                continue
            if message.tick <= self._acked:
                self._send_ack(message.tick)

    def wake(self) -> None:
        """Make the current (or next) :meth:`next_tick` return None at once, e.g. for a
        request to answer while waiting for a tick. Safe from any thread."""
        self._inbox.put(_WAKE)

    def _catch_up(self, tick: pb.ClockTick) -> tuple[pb.ClockTick, list[Received[Message]]]:
        """Real-time clock: skip to the newest tick already received, if any.

        A participant whose cycle took longer than the clock's period would otherwise work
        through a growing queue of stale ticks (each with stale robot states), falling
        further behind real time and holding ever more messages. The inputs of the skipped
        ticks are all kept, in order; only the ticks themselves are dropped (counted in
        :attr:`skipped`). Lockstep ticks are never skipped: the simulator waits for each.
        Returns the newest tick and what arrived after it (inputs of the next tick).
        """
        queued = self._inbox.drain()
        last = max(
            (i for i, item in enumerate(queued) if isinstance(item.message, pb.ClockTick)),
            default=-1,
        )
        for item in queued[: last + 1]:
            message = item.message
            if isinstance(message, pb.ClockTick):
                if self.clock.update(message):
                    self.skipped += 1
                    tick = message
            else:
                self._pending.append(item)
        return tick, queued[last + 1 :]

    def ack(self, tick: pb.ClockTick) -> None:
        """Acknowledge ``tick``: everything this participant decided for it is published.

        A real-time tick waits for nobody, so it is not acknowledged on the bus.
        """
        self._acked = max(self._acked, tick.tick)
        if tick.lockstep:
            self._send_ack(tick.tick)

    def _send_ack(self, tick: int) -> None:
        keys = self.bus.keys
        ack = pb.TickAck(tick=tick, participant=self.name)
        self.bus.publish(keys.clock_ack(self.name), ack, QoS.COMMAND)


def run_participant(
    bus: Bus,
    name: str,
    on_tick: Callable[[pb.ClockTick, list[Received[Message]]], None],
    stopping: threading.Event,
    inputs: Sequence[tuple[str, Accept]] = (),
) -> None:
    """Loop: for each new tick call ``on_tick(tick, inputs)`` then acknowledge, until stopped."""
    participant = LockstepParticipant(bus, name, inputs)
    participant.start()
    while not stopping.is_set():
        step = participant.next_tick(timeout=0.2)
        if step is not None:
            on_tick(*step)
            participant.ack(step[0])

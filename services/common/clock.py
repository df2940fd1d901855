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
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from services.common.bus import Bus, Inbox, QoS, Received
from services.common.pb.aisle.v1 import aisle_pb2 as pb


class SimClock:
    """The latest sim time seen on the clock stream (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tick = -1
        self._sim_ms = 0

    def update(self, tick: pb.ClockTick) -> bool:
        """Record ``tick``; returns False for a duplicate or an older tick."""
        with self._lock:
            if tick.tick <= self._tick:
                return False
            self._tick, self._sim_ms = tick.tick, tick.sim_ms
            return True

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


class LockstepParticipant:
    """Take part in the lockstep clock as ``name``.

    Call :meth:`start` once the service's other subscriptions exist. The service's loop calls
    :meth:`next_tick` to get the next tick to work on, does that tick's work (publishing its
    messages), then calls :meth:`ack`.
    """

    def __init__(self, bus: Bus, name: str) -> None:
        self.bus = bus
        self.name = name
        self.clock = SimClock()
        self._ticks: Inbox[Received[pb.ClockTick]] = Inbox(maxlen=100_000)
        self._acked = -1

    def start(self) -> None:
        """Subscribe to ticks, then register (in this order: see the module docstring)."""
        keys = self.bus.keys
        self.bus.subscribe_inbox(keys.clock_tick(), pb.ClockTick, self._ticks)  # type: ignore[arg-type]
        self.bus.declare_alive(keys.clock_participant(self.name))

    def next_tick(self, timeout: float | None = None) -> pb.ClockTick | None:
        """The next new tick, or None after ``timeout``. Duplicates are acknowledged here."""
        while True:
            item = self._ticks.get(timeout)
            if item is None:
                return None
            tick = item.message
            if self.clock.update(tick):
                return tick
            if tick.tick <= self._acked:
                self._send_ack(tick.tick)

    def ack(self, tick: pb.ClockTick) -> None:
        """Acknowledge ``tick``: everything this participant decided for it is published."""
        self._acked = max(self._acked, tick.tick)
        self._send_ack(tick.tick)

    def _send_ack(self, tick: int) -> None:
        keys = self.bus.keys
        self.bus.publish(
            keys.clock_ack(self.name), pb.TickAck(tick=tick, participant=self.name), QoS.COMMAND
        )


def run_participant(
    bus: Bus, name: str, on_tick: Callable[[pb.ClockTick], None], stopping: threading.Event
) -> None:
    """Loop: for each new tick call ``on_tick`` then acknowledge, until ``stopping`` is set."""
    participant = LockstepParticipant(bus, name)
    participant.start()
    while not stopping.is_set():
        tick = participant.next_tick(timeout=0.2)
        if tick is not None:
            on_tick(tick)
            participant.ack(tick)

"""The cyclic garbage collector, tuned for a service's long-lived tables and busy loop.

A service builds its big tables once, at start: a large layout's graph, the fleet's route
and goal-distance tables, hap's k-d trees, the simulator's world. On the MovingAI map with
800 robots that is about 400,000 tracked objects in the fleet, never freed. A running fleet then
allocates plans, steps, timelines and intervals by the hundred thousand; most live for
seconds, long enough to survive CPython's young generations (collected every 700 net
allocations by default), so they pile into the oldest, and every time it has grown by a
quarter a full collection walks every object in the process, the start-up tables included:
in the fleet manager alone in lockstep (``python -m benchmarks fleet_cpu --collector
default``, 800 robots, 150 s) 13 full collections took 4.2 s, up to 665 ms each, a loop
standing still each time.

:func:`tune_collector`, called once a service is built:

* freezes what is alive (:func:`gc.freeze`): the start-up tables are never scanned again.
  Objects alive at the freeze that later become cyclic garbage are not reclaimed, hence once,
  after start-up, when what exists is what lives as long as the process;
* collects the youngest generation every ``YOUNG_THRESHOLD`` net allocations instead of 700,
  so that objects living for a planning cycle die young, by reference counting, instead of
  being promoted; and the middle one every ``MIDDLE_THRESHOLD`` young collections (not 10),
  so that it stays small and a collection of it stays short.

Measured with the same benchmark (``python -m benchmarks fleet_cpu``, its ``collector``
figures), the same plans (digest) either way: 1.35 s in the collector instead of 5.5, the
longest pause 132 ms instead of 665, 49 instead of 56 ms of the fleet's CPU per plan. The
price is up to ``YOUNG_THRESHOLD`` objects of cyclic garbage waiting a little longer for
their collection, and a somewhat higher peak: the fleet's was 1,084 to 1,176 MB in 300 s
runs at 800 robots with it, 1,083 to 1,098 MB without.

A busy service's heap keeps growing long after start-up, though: the fleet manager's
plans, timelines and intervals grow with the work in progress (1.4 million tracked objects
in the process of ``fleet_cpu``, world and fleet, after 900 s at 800 robots), and full
collections of them paused that process for up to 1.9 s (``python -m benchmarks.fleet_cpu
--duration 900 --baseline-robots 0 --collector frozen-once``: 3 of them, 4.9 s in all),
every robot late on its plan by as much. They found nothing to free: 0 objects in that
run, once the fleet held no exception in a frame (a reference cycle through the traceback,
see :func:`services.fleet.planner.timed_route`). :class:`Refreezer`, which the fleet
service runs, therefore freezes again, every ``REFREEZE_S`` of the service's time: it
collects the two younger generations (the cyclic garbage made since the last time is
still found there), then freezes what survived, so no collection walks the long-lived
heap again. Objects frozen are still freed by reference counting; only an object that
becomes cyclic garbage after it was frozen stays, which is why the fleet's code keeps no
such cycles, and the benchmark counts what the collector finds (``collector``:
``collected`` per generation). The same run with it (the two side by side on the two
cores): no full collection, the longest pause 413 ms (the middle generation's) instead of
1,950, 26.1 s in the collector instead of 29.6, the same plans (digest), the process's
peak 852 MB against 857.
"""

from __future__ import annotations

import gc

__all__ = ["MIDDLE_THRESHOLD", "REFREEZE_S", "YOUNG_THRESHOLD", "Refreezer", "tune_collector"]

YOUNG_THRESHOLD = 50_000
"""Net allocations of tracked objects between two collections of the youngest generation."""
MIDDLE_THRESHOLD = 5
"""Collections of the youngest generation between two of the middle one."""


def tune_collector() -> int:
    """Collect once, freeze every object alive now, and set the thresholds above; returns
    how many objects were frozen. Call it once a service has built its long-lived state."""
    gc.collect()
    gc.freeze()
    _young, _middle, oldest = gc.get_threshold()
    gc.set_threshold(YOUNG_THRESHOLD, MIDDLE_THRESHOLD, oldest)
    return gc.get_freeze_count()


REFREEZE_S = 60.0
"""Service time (seconds) between two freezes of what survived (see :class:`Refreezer`)."""


class Refreezer:
    """Freeze again what survived, every ``every_s`` of a service's time (see the module
    docs); call :meth:`maybe` from the service's loop with its clock (sim time in the fleet
    manager, so that lockstep runs freeze at the same points)."""

    def __init__(self, every_s: float = REFREEZE_S) -> None:
        if every_s <= 0:
            raise ValueError(f"every_s must be > 0, got {every_s}")
        self.every_s = every_s
        self.freezes = 0
        self._last_s: float | None = None

    def maybe(self, now_s: float) -> bool:
        """Collect the young generations and freeze the survivors if ``every_s`` has passed
        since the last freeze (the first call only starts the clock); True if it did. A
        clock that went backwards (a simulator started again) starts it afresh."""
        if self._last_s is None or now_s < self._last_s:
            self._last_s = now_s
            return False
        if now_s - self._last_s < self.every_s:
            return False
        self._last_s = now_s
        gc.collect(1)
        gc.freeze()
        self.freezes += 1
        return True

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
"""

from __future__ import annotations

import gc

__all__ = ["MIDDLE_THRESHOLD", "YOUNG_THRESHOLD", "tune_collector"]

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

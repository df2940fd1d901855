"""The reservation table's expiry heap under replanning: one entry per write against one per
robot, kind and bucket of time.

**Setup.** The MovingAI map ``warehouse-20-40-10-2-2`` (the scale benchmark's) is imported and
its resource graph built. ``ROBOTS`` robots each hold a plan: a walk of ``PLAN_STEPS`` nodes
without turning back, each node and lane ``STEP_MS`` long, reserved as the fleet reserves a
plan (the physical timeline of each step's resource and the conflicting timeline of every
resource near it). Every sim second ``REPLANS_PER_S`` robots, taken in turn, are replanned:
their reservations removed and a new walk reserved from where they are, starting now (the
fleet replans robots for new jobs, delays, workers; at 800 robots on this map it made about
10 plans a second, each with most of its plan ahead: half of that, and of the robots,
here). Every ``PRUNE_EVERY_MS`` the table forgets what ended ``PRUNE_KEEP_MS`` before (the
fleet's constants). The same walks, from one
seed, for both variants.

**Baseline in the same run**: the table with an expiry quantum of 1 ms (one heap entry per
write, as before 2026-12-23) against the fleet's quantum
(:attr:`~services.fleet.planner.PlannerConfig.expiry_quantum_ms`).

**Measured**, per variant, after ``DURATION_S`` sim seconds: the expiry heap's entries and the
intervals held (:meth:`~services.fleet.timeline.ResourceTimelines.sizes`), the memory the table
holds (``tracemalloc``: allocated during the run and still held at its end, in a traced run of
its own), and the CPU seconds of the reservations and of the prunes (an untraced run). The two
tables are checked to offer the same windows from the last prune time on (``CHECKED``
resources).

Run: ``python -m benchmarks reservation_expiry``; writes
``benchmarks/results/reservation_expiry.json``. About three minutes. At 800 robots, 10
replans a second and 240 s (the first version of this benchmark; seven minutes): 36,320
heap entries against 327,200, 212 against 368 MB, reservations 20.3 against 38.5 CPU
seconds, prunes 20.9 against 23.5.
"""

from __future__ import annotations

import random
import time
import tracemalloc
from typing import Any

from benchmarks.common import calibrate, write_result
from benchmarks.scale import LARGE_MAP, STATIONS
from services.common.importers import import_movingai
from services.common.resources import ResourceGraph
from services.fleet.manager import PRUNE_EVERY_MS, PRUNE_KEEP_MS
from services.fleet.planner import MotionModel, PlannerConfig
from services.fleet.timeline import ResourceTimelines

ROBOTS = 400
PLAN_STEPS = 100
"""Nodes per plan: 200 steps (nodes and lanes), 140 s at ``STEP_MS`` (a job's legs took 108
to 191 s on average at 800 robots on this map)."""
STEP_MS = 700
"""A step's time (a 1 m lane at 1.5 m/s, with the margin, is about this)."""
REPLANS_PER_S = 5
DURATION_S = 200
CHECKED = 20_000
"""Resources whose windows are compared between the two tables (a sample, seeded)."""
SEED = 7


class Walks:
    """Random walks over the map's nodes, without turning back (deterministic per seed)."""

    def __init__(self, model: MotionModel, seed: int) -> None:
        self.neighbors = model.neighbors
        self.rng = random.Random(seed)

    def steps(self, start: str, start_ms: int) -> list[tuple[str, int, int]]:
        """A plan of ``PLAN_STEPS`` nodes from ``start``: (resource, enter, exit) per step."""
        steps, node, previous, t = [], start, None, start_ms
        for _ in range(PLAN_STEPS):
            steps.append((node, t, t + STEP_MS))
            t += STEP_MS
            moves = [m for m in self.neighbors[node] if m[0] != previous] or self.neighbors[node]
            nxt, lane = moves[self.rng.randrange(len(moves))]
            steps.append((lane, t, t + STEP_MS))
            t += STEP_MS
            previous, node = node, nxt
        return steps


def run(graph: ResourceGraph, model: MotionModel, quantum_ms: int) -> dict[str, Any]:
    """Replan and prune for ``DURATION_S`` sim seconds; returns the table and its timings."""
    table = ResourceTimelines(graph.conflicts, PlannerConfig().margin_ms, quantum_ms)
    walks = Walks(model, SEED)
    nodes = sorted(model.neighbors)
    rng = random.Random(SEED)
    plans = {f"r{i:03d}": walks.steps(rng.choice(nodes), 0) for i in range(ROBOTS)}
    reserve_s = prune_s = 0.0
    pruned_ms = 0
    clock = time.process_time
    started = clock()
    for owner, steps in plans.items():
        for resource, enter, leave in steps:
            table.reserve(owner, resource, enter, leave)
    reserve_s += clock() - started
    owners = sorted(plans)
    turn = 0
    peak_heap = 0
    for second in range(1, DURATION_S + 1):
        now = second * 1000
        started = clock()
        for _ in range(REPLANS_PER_S):
            owner = owners[turn % ROBOTS]
            turn += 1
            old = plans[owner]
            here = next((r for r, _e, x in old if x > now and r in model.neighbors), old[-1][0])
            table.remove_owner(owner)
            plans[owner] = walks.steps(here, now)
            for resource, enter, leave in plans[owner]:
                table.reserve(owner, resource, enter, leave)
        reserve_s += clock() - started
        if now - pruned_ms >= PRUNE_EVERY_MS:
            pruned_ms = now
            started = clock()
            table.prune(now - PRUNE_KEEP_MS)
            prune_s += clock() - started
        peak_heap = max(peak_heap, table.sizes()["writes_pending"])
    return {
        "table": table,
        "pruned_ms": pruned_ms,
        "reserve_cpu_s": round(reserve_s, 2),
        "prune_cpu_s": round(prune_s, 2),
        "sizes": table.sizes(),
        "peak_writes_pending": peak_heap,
    }


def traced_mb(graph: ResourceGraph, model: MotionModel, quantum_ms: int) -> float:
    """Megabytes allocated during a run and still held by its table at the end."""
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    outcome = run(graph, model, quantum_ms)
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    del outcome
    return round(held / 1e6, 1)


def _same_from(a: ResourceTimelines, b: ResourceTimelines, t: int, resources: list[str]) -> bool:
    for resource in resources:
        for slow in (False, True):
            wa, wb = a.windows(resource, include_slow=slow), b.windows(resource, include_slow=slow)
            clip_a = [(max(s, t), e) for s, e in zip(wa.starts, wa.lasts, strict=True) if e >= t]
            clip_b = [(max(s, t), e) for s, e in zip(wb.starts, wb.lasts, strict=True) if e >= t]
            if _merged(clip_a) != _merged(clip_b):
                return False
    return True


def _merged(windows: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Clipped windows without the ones inside another (an interval that ended by ``t``
    can leave an empty window at ``t`` beside the one that begins there)."""
    return sorted(
        w
        for w in set(windows)
        if not any(o != w and o[0] <= w[0] and w[1] <= o[1] for o in windows)
    )


def main() -> dict[str, Any]:
    if not LARGE_MAP.exists():
        return write_result("reservation_expiry", {"skipped": f"{LARGE_MAP} not found"})  # type: ignore[return-value]
    calibration = calibrate()
    layout = import_movingai(LARGE_MAP, stations=STATIONS, chargers=50)
    graph = ResourceGraph.from_layout(layout)
    model = MotionModel(graph)
    variants = {"per_write": 1, "bucketed": PlannerConfig().expiry_quantum_ms}
    result: dict[str, Any] = {
        "map": LARGE_MAP.name,
        "robots": ROBOTS,
        "plan_steps": 2 * PLAN_STEPS,
        "replans_per_s": REPLANS_PER_S,
        "duration_s": DURATION_S,
        "variants": {},
    }
    tables = {}
    for name, quantum in variants.items():
        outcome = run(graph, model, quantum)
        tables[name] = (outcome.pop("table"), outcome.pop("pruned_ms"))
        outcome["expiry_quantum_ms"] = quantum
        outcome["table_mb"] = traced_mb(graph, model, quantum)
        result["variants"][name] = outcome
        print(name, outcome, flush=True)
    (base, t), (bucketed, _t) = tables["per_write"], tables["bucketed"]
    resources = random.Random(SEED).sample(sorted(graph.conflicts), CHECKED)
    result["same_windows_from_last_prune"] = _same_from(
        base, bucketed, t - PRUNE_KEEP_MS, resources
    )
    per_write, buckets = result["variants"]["per_write"], result["variants"]["bucketed"]
    result["heap_ratio"] = round(
        per_write["sizes"]["writes_pending"] / max(1, buckets["sizes"]["writes_pending"]), 1
    )
    result["calibration"] = calibration
    result["summary"] = (
        f"{ROBOTS} robots, {REPLANS_PER_S} replans/s, {DURATION_S} s: expiry heap "
        f"{buckets['sizes']['writes_pending']:,} entries against "
        f"{per_write['sizes']['writes_pending']:,} one per write; "
        f"table {buckets['table_mb']} MB against {per_write['table_mb']}; "
        f"reserve + prune CPU {buckets['reserve_cpu_s']} + {buckets['prune_cpu_s']} s against "
        f"{per_write['reserve_cpu_s']} + {per_write['prune_cpu_s']}; same windows: "
        f"{result['same_windows_from_last_prune']}"
    )
    write_result("reservation_expiry", result)
    print(result["summary"])
    return result


if __name__ == "__main__":
    main()

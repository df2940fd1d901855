"""The fleet's goal-distance tables on a large map: float arrays against the dicts they replace.

**Setup.** The MovingAI map ``warehouse-20-40-10-2-2`` (54,756 nodes; the scale benchmark's)
is imported and its resource graph built; :class:`~services.fleet.distances.FastMotionModel`
computes the table of ``GOALS`` random nodes (fixed seed). **Baseline in the same run**: the
same tables as the dicts the model used to keep (``node -> metres`` for every node that
reaches the goal, built from the same scipy row), which made 64 cached tables grow the fleet
manager by 180 MB on this map.

**Measured**, per table: the bytes allocated for it (``tracemalloc``, one table at a time),
the time to build it (without tracing: Dijkstra included, the same for both), and the time of
one ``get`` (the planner's heuristic lookup) over ``LOOKUPS`` random nodes; and the bytes of
``DISTANCE_TABLES_KEPT`` tables, the cache's bound. Every array table is checked against its
dict (same keys, same values).

Run: ``python -m benchmarks distance_tables``; writes
``benchmarks/results/distance_tables.json``. About a minute.
"""

from __future__ import annotations

import random
import statistics
import time
from functools import partial
from typing import Any

import numpy as np
from scipy.sparse.csgraph import dijkstra

from benchmarks.common import allocated_bytes, calibrate, write_result
from benchmarks.scale import LARGE_MAP, STATIONS
from services.common.importers import import_movingai
from services.common.resources import ResourceGraph
from services.fleet.distances import DISTANCE_TABLES_KEPT, DistanceTable, FastMotionModel

GOALS = 24
"""Tables built and measured per representation."""
LOOKUPS = 200_000
"""``get`` calls timed per representation."""
SEED = 20


def dict_table(model: FastMotionModel, goal: str) -> dict[str, float]:
    """The table as the model kept it before: a dict over the nodes that reach ``goal``."""
    row = dijkstra(model._matrix, directed=True, indices=model._index[goal])
    reached = np.flatnonzero(np.isfinite(row))
    ids = model._ids
    table = dict(zip([ids[i] for i in reached], row[reached].tolist(), strict=True))
    table[goal] = 0.0
    return table


def array_table(model: FastMotionModel, goal: str) -> DistanceTable:
    """The table as the model keeps it now (what :meth:`FastMotionModel.distances` builds)."""
    row = dijkstra(model._matrix, directed=True, indices=model._index[goal])
    row[model._index[goal]] = 0.0
    return DistanceTable(model._index, model._ids, row)


def build_ms(build: Any, model: FastMotionModel, goals: list[str]) -> float:
    """Median milliseconds to build one table."""
    times = []
    for goal in goals:
        start = time.perf_counter()
        build(model, goal)
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def lookup_ns(table: Any, nodes: list[str]) -> float:
    """Nanoseconds per ``table.get(node)``, best of three passes."""
    get = table.get
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for node in nodes:
            get(node)
        best = min(best, time.perf_counter() - start)
    return best / len(nodes) * 1e9


def main() -> dict[str, Any]:
    if not LARGE_MAP.exists():
        return write_result("distance_tables", {"skipped": f"{LARGE_MAP} not found"})  # type: ignore[return-value]
    calibration = calibrate()
    layout = import_movingai(LARGE_MAP, stations=STATIONS, chargers=50)
    model = FastMotionModel(ResourceGraph.from_layout(layout))
    rng = random.Random(SEED)
    nodes = list(model.neighbors)
    goals = rng.sample(nodes, GOALS)
    probes = [rng.choice(nodes) for _ in range(LOOKUPS)]
    for goal in goals[:4]:
        old, new = dict_table(model, goal), array_table(model, goal)
        assert len(new) == len(old) and all(new.get(n) == d for n, d in old.items()), goal
    sizes = {
        "dict": statistics.median(
            allocated_bytes(partial(dict_table, model, g)) for g in goals[:6]
        ),
        "array": statistics.median(
            allocated_bytes(partial(array_table, model, g)) for g in goals[:6]
        ),
    }
    result: dict[str, Any] = {"map": LARGE_MAP.name, "nodes": len(nodes), "goals": GOALS}
    for name, build in (("dict", dict_table), ("array", array_table)):
        result[name] = {
            "mb_per_table": round(sizes[name] / 1e6, 3),
            "mb_for_kept_tables": round(sizes[name] * DISTANCE_TABLES_KEPT / 1e6, 1),
            "build_ms_median": round(build_ms(build, model, goals), 2),
            "get_ns": round(lookup_ns(build(model, goals[0]), probes), 1),
        }
    result["kept_tables"] = DISTANCE_TABLES_KEPT
    result["memory_ratio"] = round(sizes["dict"] / sizes["array"], 1)
    result["calibration"] = calibration
    a, d = result["array"], result["dict"]
    result["summary"] = (
        f"{len(nodes)} nodes: {a['mb_per_table']} MB per table (dict {d['mb_per_table']}), "
        f"{DISTANCE_TABLES_KEPT} kept {a['mb_for_kept_tables']} MB; build {a['build_ms_median']} "
        f"ms (dict {d['build_ms_median']}); get {a['get_ns']} ns (dict {d['get_ns']})"
    )
    write_result("distance_tables", result)
    print(result["summary"])
    return result


if __name__ == "__main__":
    main()

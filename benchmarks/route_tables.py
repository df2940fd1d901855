"""The planner's per-speed route tables on a large map: lane options shared per lane length
against one tuple per lane.

**Setup.** The MovingAI map ``warehouse-20-40-10-2-2`` (54,756 nodes; the scale benchmark's)
is imported and its resource graph built. For each route speed the fleet searches at
(:attr:`~services.fleet.planner.PlannerConfig.route_speeds`, then stop-and-go: ``None``), the
:class:`~services.fleet.planner.MotionModel` builds the lane times (per lane, its traversal
options) and the adjacency the search walks (per node, its moves with their options).
**Baseline in the same run**: the same tables built as the model used to, one options tuple
per lane, which on this map made each speed's tables 60 MB; the fleet built them lazily at
a speed's first search, so its resident memory stepped up mid-run.

**Measured**, per speed: the bytes allocated for the tables (``tracemalloc``) and the time to
build them (without tracing), for both; every table is checked equal to its baseline.

Run: ``python -m benchmarks route_tables``; writes ``benchmarks/results/route_tables.json``.
About half a minute.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

from benchmarks.common import allocated_bytes, calibrate, write_result
from benchmarks.scale import LARGE_MAP, STATIONS
from services.common.importers import import_movingai
from services.common.resources import ResourceGraph
from services.fleet.planner import MotionModel, PlannerConfig

REPEATS = 3
"""Builds timed per speed and representation (the median is reported)."""

Tables = tuple[dict[str, Any], dict[str, Any], dict[str, Any]]


def per_lane_tables(model: MotionModel, factor: float | None) -> Tables:
    """The tables as the model built them before: an options tuple per lane."""
    options = {lane: model._options(factor, length) for lane, length in model.lengths.items()}
    single = {lane: ((choices[0][0], False),) for lane, choices in options.items()}
    adjacency = {
        node: tuple((nxt, lane, options[lane], single[lane]) for nxt, lane in moves)
        for node, moves in model.neighbors.items()
    }
    return options, single, adjacency


def shared_tables(model: MotionModel, factor: float | None) -> Tables:
    """The tables as the model builds them now (caches emptied first)."""
    model._lane_times.clear()
    model._adjacency.clear()
    lane_times = model.lane_times(factor)
    return lane_times.options, lane_times.single, model.adjacency(lane_times)


def tables_bytes(build: Callable[[MotionModel, float | None], Tables], model, factor) -> int:
    """Bytes allocated for one speed's tables (the model's caches emptied afterwards)."""
    size = allocated_bytes(lambda: build(model, factor))
    model._lane_times.clear()
    model._adjacency.clear()
    return size


def build_s(build: Callable[[MotionModel, float | None], Tables], model, factor) -> float:
    """Median seconds to build one speed's tables."""
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        build(model, factor)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> dict[str, Any]:
    if not LARGE_MAP.exists():
        return write_result("route_tables", {"skipped": f"{LARGE_MAP} not found"})  # type: ignore[return-value]
    calibration = calibrate()
    layout = import_movingai(LARGE_MAP, stations=STATIONS, chargers=50)
    model = MotionModel(ResourceGraph.from_layout(layout))
    speeds: tuple[float | None, ...] = (*PlannerConfig().route_speeds, None)
    result: dict[str, Any] = {
        "map": LARGE_MAP.name,
        "nodes": len(model.neighbors),
        "lanes": len(model.lengths),
        "speeds": {},
    }
    totals = {"per_lane": 0, "shared": 0}
    for factor in speeds:
        assert per_lane_tables(model, factor) == shared_tables(model, factor), factor
        row: dict[str, Any] = {}
        for name, build in (("per_lane", per_lane_tables), ("shared", shared_tables)):
            size = tables_bytes(build, model, factor)
            totals[name] += size
            row[name] = {
                "mb": round(size / 1e6, 1),
                "build_s": round(build_s(build, model, factor), 3),
            }
        result["speeds"][str(factor)] = row
    result["mb_all_speeds"] = {name: round(size / 1e6, 1) for name, size in totals.items()}
    result["memory_ratio"] = round(totals["per_lane"] / totals["shared"], 1)
    result["calibration"] = calibration
    first = result["speeds"][str(speeds[0])]
    result["summary"] = (
        f"{result['nodes']} nodes, {len(speeds)} speeds: {result['mb_all_speeds']['shared']} MB "
        f"in all (per lane {result['mb_all_speeds']['per_lane']}); speed {speeds[0]} built in "
        f"{first['shared']['build_s']} s (per lane {first['per_lane']['build_s']})"
    )
    write_result("route_tables", result)
    print(result["summary"])
    return result


if __name__ == "__main__":
    main()

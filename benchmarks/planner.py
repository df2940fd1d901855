"""Per-agent planning time of the fleet planner, against a plain space-time A* baseline.

**Instances** (fixed seed): on the shipped ``default`` layout, 10, 50 and 200 agents are
reserved one after the other (prioritised planning, no repair) from random distinct start
nodes to random distinct goals, starting at random times in the first 30 s and holding their
goals for the default 10 s. Then 40 *probe* agents (random start free at its start time,
random goal) are planned against those reservations without being reserved. The same on the
MovingAI map ``warehouse-10-20-10-2-1`` (imported with
:func:`~services.common.importers.import_movingai`; skipped if the file is missing) with 200
and 800 agents from its ``random-1`` scenario and 40 probes.

**Measured per probe**: ``plan_ms``, the whole :meth:`ReservationTable.plan` (route search,
kinematic timing, fallbacks; the reservation-free optimum is searched only when read, after
the clock stops, since it is lazy); ``route_ms``, the route search
alone (FTW-A*, :func:`~services.fleet.planner.ftw_astar`, lanes at 0.8 x top speed).
The per-goal distance table behind both heuristics is built before the clock starts (it is
cached per goal in service) and reported as ``heuristic_ms``.

**Noise.** The benchmark runs on shared machines, so each probe is planned ``REPEATS`` times
from exactly the same state (the table's window cache restored, the reservation-free optimum
cache emptied, so every run does the same work) and ``plan_ms`` keeps the fastest run;
``plan_ms_first`` is the first run alone, ``plan_cpu_ms`` the process CPU time of the fastest
(what the planner itself spent, however busy the machine). A full garbage collection is done
once between reserving the agents and the probes (outside the clock), so a probe does not pay
for the collection the reservations' garbage would trigger (the collector stays on).

**Baseline in the same run**: plain space-time A* on the time-expanded graph (states
``(node, t)``, wait 100 ms or drive a lane), same lane times, same heuristic, same reservation
checks (:meth:`ResourceTimelines.is_free`), capped at 300k expansions, on every probe of the
default layout and the first ``MOVINGAI_BASELINE_PROBES`` MovingAI ones (seconds per probe
with 800 agents). ``speedup`` is the baseline's time over the route search's on those probes
(median, and over their sum); both find the same arrival up to the baseline's 100 ms waiting
grid (``same_arrival`` counts probes where they agree within it).

**Goal bound, same run**: every probe is also planned (and timed the same way) by a table
with :attr:`~services.fleet.planner.PlannerConfig.goal_bound` off sharing the same
timelines: the route search as it was before the raised heuristic. ``no_goal_bound`` gives
its times, how many probes got the very same plan, the same arrival, and the mean ratio of
the plans' costs (with / without).

**Targets** (issue #4): ``targets`` compares the wall-clock p95 to them, ``cpu_targets`` the
CPU p95 (the steadier figure on a shared machine).

Run: ``python -m benchmarks planner`` (or ``python -m benchmarks.planner``); writes
``benchmarks/results/planner.json``. About five minutes, mostly the baseline.
"""

from __future__ import annotations

import dataclasses
import gc
import heapq
import random
import statistics
import time
from pathlib import Path
from typing import Any

from benchmarks.common import calibrate, write_result
from services.common.importers import import_movingai
from services.common.layout import Layout, load_layout
from services.common.resources import ResourceGraph
from services.fleet.planner import (
    LaneTimes,
    MotionModel,
    NoPlan,
    PlanRequest,
    ReservationTable,
    ftw_astar,
)

NAME = "planner"
SEED = 7
SIZES = (10, 50, 200)
PROBES = 40
MOVINGAI_MAP = Path(
    "/work/shared/data/movingai_mapf/warehouse-10-20-10-2-1/warehouse-10-20-10-2-1.map"
)
MOVINGAI_SIZES = (200, 800)
MOVINGAI_PROBES = 40
MOVINGAI_BASELINE_PROBES = 20
REPEATS = 3
ROUTE_SPEED = 0.8
START_WINDOW_MS = 30_000
BASELINE_WAIT_MS = 100
BASELINE_MAX_EXPANSIONS = 300_000


def space_time_astar(
    table: ReservationTable, lane_times: LaneTimes, request: PlanRequest
) -> tuple[int | None, int]:
    """Earliest arrival of ``request`` by A* over ``(node, t)``: wait ``BASELINE_WAIT_MS`` on
    a node or drive a lane in its fixed time; every step checked against the table. Returns
    (arrival or None, expansions)."""
    query = table.query(request)
    model, free = table.model, table.timelines.is_free
    ignore = {request.owner}
    dist, rate = model.distances(request.goal), lane_times.ms_per_m
    start, goal, t0, dwell = request.start, request.goal, request.start_ms, query.goal_dwell_ms
    if start not in dist or not free(start, t0, t0, ignore):
        return None, 0
    heap = [(t0 + int(dist[start] * rate), t0, start)]
    closed: set[tuple[str, int]] = set()
    expansions = 0
    while heap:
        _, t, node = heapq.heappop(heap)
        if (node, t) in closed:
            continue
        closed.add((node, t))
        if node == goal and free(node, t, t + dwell, ignore):
            return t, expansions
        expansions += 1
        if expansions > BASELINE_MAX_EXPANSIONS:
            return None, expansions
        if free(node, t, t + BASELINE_WAIT_MS, ignore):
            later = t + BASELINE_WAIT_MS
            heapq.heappush(heap, (later + int(dist[node] * rate), later, node))
        for nxt, lane in model.neighbors[node]:
            if nxt not in dist:
                continue
            d = lane_times.options[lane][0][0]
            if free(lane, t, t + d, ignore) and free(nxt, t + d, t + d, ignore):
                heapq.heappush(heap, (t + d + int(dist[nxt] * rate), t + d, nxt))
    return None, expansions


def _quantiles(values: list[float]) -> dict[str, float]:
    ordered = sorted(values)
    if not ordered:
        return {}

    def at(q: float) -> float:
        return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))], 3)

    return {
        "p50": at(0.5),
        "p95": at(0.95),
        "max": round(ordered[-1], 3),
        "mean": round(statistics.fmean(ordered), 3),
    }


def reserve_agents(
    table: ReservationTable, pairs: list[tuple[str, str]], rng: random.Random
) -> dict[str, Any]:
    """Plan and reserve one agent per (start, goal) pair, in order; returns counts."""
    started = time.perf_counter()
    failed = 0
    for k, (start, goal) in enumerate(pairs):
        try:
            table.plan_and_reserve(
                f"a{k}", start, goal, 100 * rng.randrange(START_WINDOW_MS // 100), repair=False
            )
        except NoPlan:
            failed += 1
    return {
        "agents": len(pairs),
        "reserved": len(pairs) - failed,
        "failed": failed,
        "reserve_s": round(time.perf_counter() - started, 2),
    }


def probe_requests(
    table: ReservationTable, nodes: list[str], count: int, rng: random.Random
) -> list[PlanRequest]:
    """``count`` probe requests whose start node is free at their start time."""
    requests: list[PlanRequest] = []
    while len(requests) < count:
        start, goal = rng.sample(nodes, 2)
        start_ms = 100 * rng.randrange(START_WINDOW_MS // 100)
        if table.timelines.is_free(start, start_ms, start_ms):
            requests.append(PlanRequest("probe", start, goal, start_ms))
    return requests


def time_plan(
    table: ReservationTable, request: PlanRequest
) -> tuple[list[float], list[float], Any]:
    """Plan ``request`` ``REPEATS`` times from the same table state; returns the wall-clock
    and the CPU times (ms) of the runs and the plan (or the :class:`NoPlan`) of the first."""
    windows = table.timelines.window_cache()
    saved = dict(windows)
    wall: list[float] = []
    cpu: list[float] = []
    outcome: Any = None
    for _ in range(REPEATS):
        windows.clear()
        windows.update(saved)
        table._free.clear()  # the reservation-free optimum: read after each run, searched again
        started, started_cpu = time.perf_counter(), time.process_time()
        try:
            result: Any = table.plan(request)
        except NoPlan as exc:
            result = exc
        cpu.append((time.process_time() - started_cpu) * 1000)
        wall.append((time.perf_counter() - started) * 1000)
        outcome = result if outcome is None else outcome
    return wall, cpu, outcome


def _unbounded(table: ReservationTable) -> ReservationTable:
    """A table sharing ``table``'s timelines and model whose route search has no goal bound."""
    config = dataclasses.replace(table.config, goal_bound=False)
    other = ReservationTable(table.graph, config, model=table.model)
    other.timelines = table.timelines
    return other


def _steps(outcome: Any) -> Any:
    if isinstance(outcome, NoPlan):
        return None
    return [(s.resource, s.enter_ms, s.exit_ms, s.action) for s in outcome.steps]


def measure(
    table: ReservationTable, requests: list[PlanRequest], baseline_probes: int
) -> dict[str, Any]:
    """Time the planner and its route search on every probe, the space-time baseline on the
    first ``baseline_probes``, and the planner without the goal bound on every probe."""
    model = table.model
    lane_times = model.lane_times(ROUTE_SPEED)
    plan_ms, first_ms, cpu_ms, route_ms, base_ms, heur_ms = [], [], [], [], [], []
    route_exp, base_exp, cost_ratio = [], [], []
    same = capped = failed = 0
    unbounded = _unbounded(table)
    old_ms, old_cpu_ms, old_cost = [], [], []
    same_plan = same_plan_arrival = old_failed = 0
    gc.collect()
    for k, request in enumerate(requests):
        started = time.perf_counter()
        model.distances(request.goal)
        heur_ms.append((time.perf_counter() - started) * 1000)
        times, cpu, plan = time_plan(table, request)
        plan_ms.append(min(times))
        first_ms.append(times[0])
        cpu_ms.append(min(cpu))
        if isinstance(plan, NoPlan):
            failed += 1
        else:
            cost_ratio.append(plan.cost_ms / max(1, plan.free_optimum_ms))
        times, cpu, old = time_plan(unbounded, request)
        old_ms.append(min(times))
        old_cpu_ms.append(min(cpu))
        old_failed += isinstance(old, NoPlan)
        same_plan += _steps(plan) == _steps(old)
        if not isinstance(plan, NoPlan) and not isinstance(old, NoPlan):
            same_plan_arrival += plan.arrival_ms == old.arrival_ms
            old_cost.append(plan.cost_ms / max(1, old.cost_ms))
        started = time.perf_counter()
        try:
            route = ftw_astar(model, lane_times, table.windows(request), table.query(request))
            arrival: int | None = route.arrival_ms
            route_exp.append(route.expansions)
        except NoPlan:
            arrival = None
        route_ms.append((time.perf_counter() - started) * 1000)
        if k >= baseline_probes:
            continue
        started = time.perf_counter()
        baseline, expansions = space_time_astar(table, lane_times, request)
        base_ms.append((time.perf_counter() - started) * 1000)
        base_exp.append(expansions)
        capped += expansions > BASELINE_MAX_EXPANSIONS
        if arrival is None or baseline is None:
            same += arrival is None and baseline is None
        else:
            same += arrival <= baseline <= arrival + BASELINE_WAIT_MS
    compared = route_ms[: len(base_ms)]
    return {
        "probes": len(requests),
        "baseline_probes": len(base_ms),
        "repeats": REPEATS,
        "plan_failed": failed,
        "plan_ms": _quantiles(plan_ms),
        "plan_ms_first": _quantiles(first_ms),
        "plan_cpu_ms": _quantiles(cpu_ms),
        "route_ms": _quantiles(route_ms),
        "baseline_ms": _quantiles(base_ms),
        "heuristic_ms": _quantiles(heur_ms),
        "speedup_p50": round(statistics.median(base_ms) / statistics.median(compared), 1),
        "speedup_total": round(sum(base_ms) / sum(compared), 1),
        "route_expansions_p50": statistics.median(route_exp) if route_exp else None,
        "baseline_expansions_p50": statistics.median(base_exp),
        "baseline_capped": capped,
        "same_arrival": same,
        "cost_over_free_optimum_mean": round(statistics.fmean(cost_ratio), 3)
        if cost_ratio
        else None,
        "no_goal_bound": {
            "plan_ms": _quantiles(old_ms),
            "plan_cpu_ms": _quantiles(old_cpu_ms),
            "plan_failed": old_failed,
            "same_plan": same_plan,
            "same_arrival": same_plan_arrival,
            "cost_ratio_mean": round(statistics.fmean(old_cost), 4) if old_cost else None,
            "cost_ratio_max": round(max(old_cost), 3) if old_cost else None,
            "cost_ratio_min": round(min(old_cost), 3) if old_cost else None,
        },
    }


def default_runs(layout: Layout) -> dict[str, Any]:
    """The 10 / 50 / 200-agent runs on ``layout``."""
    graph = ResourceGraph.from_layout(layout)
    model = MotionModel(graph)
    nodes = sorted(layout.nodes)
    runs: dict[str, Any] = {}
    for size in SIZES:
        rng = random.Random(SEED * 1000 + size)
        table = ReservationTable(graph, model=model)
        picks = rng.sample(nodes, 2 * size)
        reserved = reserve_agents(table, list(zip(picks[:size], picks[size:], strict=True)), rng)
        runs[str(size)] = reserved | measure(
            table, probe_requests(table, nodes, PROBES, rng), PROBES
        )
        print(f"default, {size} agents: {_line(runs[str(size)])}", flush=True)
    return runs


def movingai_pairs(layout: Layout, scen: Path) -> list[tuple[str, str]]:
    """The scenario's (start, goal) pairs whose cells are nodes of the imported layout."""
    pairs = []
    for line in scen.read_text().splitlines()[1:]:
        fields = line.split("\t")
        start, goal = f"c{fields[4]}_r{fields[5]}", f"c{fields[6]}_r{fields[7]}"
        if start in layout.nodes and goal in layout.nodes and start != goal:
            pairs.append((start, goal))
    return pairs


def movingai_run(size: int) -> dict[str, Any]:
    """``size`` agents of the MovingAI scenario, then probes from its next pairs."""
    if not MOVINGAI_MAP.is_file():
        return {"skipped": f"{MOVINGAI_MAP} not found"}
    started = time.perf_counter()
    layout = import_movingai(MOVINGAI_MAP)
    graph = ResourceGraph.from_layout(layout)
    table = ReservationTable(graph)
    setup_s = time.perf_counter() - started
    pairs = movingai_pairs(layout, MOVINGAI_MAP.with_name(f"{MOVINGAI_MAP.stem}-random-1.scen"))
    rng = random.Random(SEED)
    used: set[str] = set()
    agents = []
    for start, goal in pairs:
        if start not in used and goal not in used:
            used |= {start, goal}
            agents.append((start, goal))
        if len(agents) == size:
            break
    reserved = reserve_agents(table, agents, rng)
    probes = []
    for start, goal in pairs[len(agents) :]:
        start_ms = 100 * rng.randrange(START_WINDOW_MS // 100)
        if start not in used and table.timelines.is_free(start, start_ms, start_ms):
            probes.append(PlanRequest("probe", start, goal, start_ms))
        if len(probes) == MOVINGAI_PROBES:
            break
    result = {
        "map": MOVINGAI_MAP.name,
        "nodes": len(layout.nodes),
        "lanes": len(layout.lanes),
        "setup_s": round(setup_s, 1),
        **reserved,
        **measure(table, probes, MOVINGAI_BASELINE_PROBES),
    }
    print(f"{MOVINGAI_MAP.stem}, {size} agents: {_line(result)}", flush=True)
    return result


def _line(run: dict[str, Any]) -> str:
    cpu, old = run["plan_cpu_ms"], run["no_goal_bound"]["plan_cpu_ms"]
    return (
        f"plan p50 {run['plan_ms']['p50']} ms, p95 {run['plan_ms']['p95']} ms, "
        f"max {run['plan_ms']['max']} ms; CPU p50/p95/max {cpu['p50']}/{cpu['p95']}/"
        f"{cpu['max']} ms (no goal bound {old['p50']}/{old['p95']}/{old['max']}); "
        f"route search {run['route_ms']['p50']} ms vs "
        f"space-time A* {run['baseline_ms']['p50']} ms (x{run['speedup_p50']})"
    )


def main() -> dict[str, Any]:
    """Run every case, write ``benchmarks/results/planner.json``, return the figures."""
    started = time.perf_counter()
    before = calibrate()
    runs = default_runs(load_layout("default"))
    large = {str(size): movingai_run(size) for size in MOVINGAI_SIZES}
    plans = ", ".join(f"{n}: {r['plan_ms']['p50']}" for n, r in runs.items())
    speedups = ", ".join(f"{n}: x{r['speedup_p50']}" for n, r in runs.items())
    summary = f"plan p50 ms {plans}; route search vs space-time A* {speedups}"
    for size, run in large.items():
        if "skipped" not in run:
            summary += f"; {run['map']} {size} agents p50 {run['plan_ms']['p50']} ms"
    measured = {f"default-{n}": r for n, r in runs.items()} | {
        f"movingai-{n}": r for n, r in large.items() if "skipped" not in r
    }
    result = {
        "summary": summary,
        "latency_ms": {k: r["plan_ms"] for k, r in measured.items()},
        "baseline_latency_ms": {k: r["baseline_ms"] for k, r in measured.items()},
        "cpu_latency_ms": {k: r["plan_cpu_ms"] for k, r in measured.items()},
        "targets": {
            "p95_ms_at_50": [runs["50"]["plan_ms"]["p95"], 5.0],
            "p95_ms_at_800": [large["800"]["plan_ms"]["p95"], 50.0]
            if "skipped" not in large["800"]
            else None,
            "speedup_at_50": [runs["50"]["speedup_p50"], 20.0],
        },
        "cpu_targets": {
            "p95_ms_at_50": [runs["50"]["plan_cpu_ms"]["p95"], 5.0],
            "p95_ms_at_800": [large["800"]["plan_cpu_ms"]["p95"], 50.0]
            if "skipped" not in large["800"]
            else None,
        },
        "cpu_latency_ms_no_goal_bound": {
            k: r["no_goal_bound"]["plan_cpu_ms"] for k, r in measured.items()
        },
        "seed": SEED,
        "default": runs,
        "movingai": large,
        "baseline": {
            "algorithm": "space-time A* on (node, t)",
            "wait_ms": BASELINE_WAIT_MS,
            "max_expansions": BASELINE_MAX_EXPANSIONS,
            "lane_speed_factor": ROUTE_SPEED,
        },
        "calibration": before,
        "total_s": round(time.perf_counter() - started, 1),
    }
    write_result(NAME, result)
    print(summary)
    return result


if __name__ == "__main__":
    main()

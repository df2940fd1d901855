"""One-shot MAPF on ``warehouse-10-20-10-2-1``: success rate, sum of costs, runtime, by N.

The planner is :func:`services.fleet.mapf.plan` (prioritised SIPP, shortest-first order,
failed-first restarts; what ``aisle plan`` runs) on the first N agents of the first 5
``random-*.scen`` files, N in 50, 100, 200, 400 (protocol (b) of
``/work/shared/data/README.md``), with a per-instance time limit of :data:`TIME_LIMIT_S`.

**Measured per N:** the success rate (every agent planned *and* the output verified by the
independent checker ``tests/unit/fleet/mapf_check.py``, which shares no code with the
planner), the mean SoC / lower bound over the solved instances (the lower bound is the sum of
4-connected BFS distances), the median and IQR wall-clock runtime over solved instances (and
the median CPU time, steadier on a shared machine), and the mean number of prioritised
passes. The same for the other initial orders (``scen``, ``longest``) with restarts, and for
the default order in a single pass (``restarts=False``), to show what the restarts buy.

**Baseline in the same run:** plain prioritised space-time A* (states ``(cell, t)``, a
reservation table of occupied ``(cell, t)``, reserved moves and parked goals; one pass)
against one SIPP pass in the same order on the same instances, N in :data:`BASELINE_N`, in
the default order (few waits: SoC/LB near 1) and in scen order (more waiting), with a time
limit of :data:`BASELINE_TIME_LIMIT_S` each. The speed-ups are the ratios of the median and
of the total runtimes (a timed-out baseline counts with the limit, so the ratio is then a
lower bound). Both plan each agent optimally given the earlier ones, so their sums of costs
differ only where ties between equally short plans fall differently. Space-time A* has no
finite state space: an agent that cannot be planned makes it search up to its horizon (or
the time limit), where SIPP exhausts the finite ``(cell, interval)`` graph.

Run: ``python -m benchmarks mapf`` (or ``python -m benchmarks.mapf``); writes
``benchmarks/results/mapf.json``. About 3 minutes on an idle 2020s server core.
:func:`order_sweep` compares the orders on harder instances (not run by :func:`main`; about
30 minutes)::

    python -c "from benchmarks.mapf import order_sweep; order_sweep((500, 600), 10, 60.0)"
"""

from __future__ import annotations

import heapq
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.common import calibrate, write_result
from services.fleet.mapf import (
    DEFAULT_ORDER,
    FOREVER,
    ORDERS,
    Grid,
    PlanningTimeout,
    Task,
    Visit,
    initial_order,
    plan,
    read_scen,
)
from tests.unit.fleet.mapf_check import check, read_map, read_tasks

NAME = "mapf"
DATA = Path("/work/shared/data/movingai_mapf/warehouse-10-20-10-2-1")
MAP = DATA / "warehouse-10-20-10-2-1.map"
SCENS = tuple(DATA / f"warehouse-10-20-10-2-1-random-{k}.scen" for k in range(1, 26))
"""The 25 random scens; :func:`main` uses the first :data:`SCEN_COUNT`."""
SCEN_COUNT = 5
AGENTS = (50, 100, 200, 400)
TIME_LIMIT_S = 30.0
BASELINE_N = (50, 100, 200)
BASELINE_ORDERS = (DEFAULT_ORDER, "scen")
"""Few waits (the default order) and many waits (scen order, higher sums of costs)."""
BASELINE_TIME_LIMIT_S = 10.0


class SpaceTimeTable:
    """The baseline's reservation table: occupied ``(cell, t)``, moves and parked goals."""

    def __init__(self, grid: Grid) -> None:
        self.n = len(grid)
        self.occupied: set[int] = set()  # t * n + cell
        self.moves: set[int] = set()  # (t * n + a) * n + b: a to b, entering b at t
        self.parked: dict[int, int] = {}  # cell -> step from which it is held forever
        self.last_busy: dict[int, int] = {}  # cell -> last step of a finite occupation
        self.horizon = 0  # the last reserved step of any finite occupation

    def reserve(self, path: Sequence[Visit]) -> None:
        """Write every step of ``path``."""
        n = self.n
        for k, (cell, enter, exit_) in enumerate(path):
            if k:
                self.moves.add((enter * n + path[k - 1][0]) * n + cell)
            if exit_ is None:
                self.parked[cell] = enter
                continue
            self.occupied.update(t * n + cell for t in range(enter, exit_))
            self.last_busy[cell] = max(self.last_busy.get(cell, -1), exit_ - 1)
            self.horizon = max(self.horizon, exit_ - 1)


def space_time_astar(
    grid: Grid,
    table: SpaceTimeTable,
    start: int,
    goal: int,
    heuristic: Sequence[int],
    deadline: float,
) -> tuple[list[Visit] | None, int]:
    """A* over ``(cell, t)`` (move or wait each step) to stay on ``goal`` forever.

    Steps beyond the table's horizon plus the number of cells are never needed (the world is
    static then), which bounds the search. Returns ``(plan or None, expansions)``.
    """
    n = len(grid)
    neighbours = grid.neighbours
    occupied, moves, parked = table.occupied, table.moves, table.parked
    goal_free_from = table.last_busy.get(goal, -1) + 1
    limit = table.horizon + n
    if start in parked or heuristic[start] >= n:
        return None, 0
    parent: dict[int, int] = {start: -1}  # key t * n + cell
    heap = [(heuristic[start], 0, start)]
    expansions = 0
    while heap:
        _, neg_t, cell = heapq.heappop(heap)
        t = -neg_t
        if cell == goal and t >= goal_free_from and goal not in parked:
            return _visits(t * n + cell, parent, n), expansions
        expansions += 1
        if not expansions % 1024 and time.perf_counter() > deadline:
            raise PlanningTimeout("space-time A* passed its deadline")
        if t >= limit:
            continue
        t1 = t + 1
        for nxt in (cell, *neighbours[cell]):
            key = t1 * n + nxt
            if key in parent or key in occupied or parked.get(nxt, FOREVER) <= t1:
                continue
            if nxt != cell and (t1 * n + nxt) * n + cell in moves:
                continue  # swap
            parent[key] = t * n + cell
            heapq.heappush(heap, (t1 + heuristic[nxt], -t1, nxt))
    return None, expansions


def _visits(key: int, parent: dict[int, int], n: int) -> list[Visit]:
    """The path ending at space-time state ``key``, merged into stays."""
    cells = []
    while key >= 0:
        cells.append(key % n)
        key = parent[key]
    cells.reverse()
    visits: list[Visit] = []
    for t, cell in enumerate(cells):
        if visits and visits[-1][0] == cell:
            continue
        if visits:
            visits[-1] = (visits[-1][0], visits[-1][1], t)
        visits.append((cell, t, None))
    return visits


def baseline_pass(
    grid: Grid, tasks: Sequence[Task], time_limit_s: float, order: str = DEFAULT_ORDER
) -> dict[str, Any]:
    """One prioritised pass of space-time A* in the priority order ``order``; its figures."""
    started, cpu = time.perf_counter(), time.process_time()
    deadline = started + time_limit_s
    goals = [grid.index[t.goal] for t in tasks]
    rows = grid.distances(goals)
    distance = [int(rows[i, grid.index[t.start]]) for i, t in enumerate(tasks)]
    table = SpaceTimeTable(grid)
    paths: list[list[Visit] | None] = [None] * len(tasks)
    expansions = 0
    timed_out = False
    for i in initial_order(distance, order):
        try:
            path, count = space_time_astar(
                grid, table, grid.index[tasks[i].start], goals[i], rows[i].tolist(), deadline
            )
        except PlanningTimeout:
            timed_out = True
            break
        expansions += count
        if path is not None:
            table.reserve(path)
            paths[i] = path
    return {
        "runtime_s": _round(time.perf_counter() - started),
        "cpu_s": _round(time.process_time() - cpu),
        "planned": sum(p is not None for p in paths),
        "sum_of_costs": sum(p[-1][1] for p in paths if p is not None),
        "lower_bound": sum(distance),
        "expansions": expansions,
        "timed_out": timed_out,
    }


def run_instance(
    grid: Grid, rows: list[str], scen: Path, agents: int, **kwargs: Any
) -> dict[str, Any]:
    """Plan one instance with :func:`plan` (``kwargs``), verify it independently; its figures."""
    tasks = read_scen(scen, agents, grid)
    cpu = time.process_time()
    result = plan(grid, tasks, **kwargs)
    cpu = time.process_time() - cpu
    problems = check(rows, read_tasks(scen, agents), result.to_json())
    if problems:
        print(f"  INVALID {scen.name} N={agents}: {problems[:3]}", flush=True)
    return {
        "scen": scen.name,
        "solved": not problems and result.planned == agents,
        "valid": not problems,
        "planned": result.planned,
        "sum_of_costs": result.sum_of_costs,
        "lower_bound": result.lower_bound,
        "soc_ratio": _round(result.sum_of_costs / result.lower_bound),
        "makespan": result.makespan,
        "runtime_s": _round(result.runtime_s),
        "cpu_s": _round(cpu),
        "passes": result.passes,
        "expansions": result.expansions,
        "timed_out": result.timed_out,
    }


def summarise(runs: list[dict[str, Any]], agents: int) -> dict[str, Any]:
    """Success rate, SoC ratio and runtime figures of the runs of one configuration and N."""
    solved = [r for r in runs if r["solved"]]
    times = sorted(r["runtime_s"] for r in solved)
    quartiles = statistics.quantiles(times, n=4, method="inclusive") if len(times) > 1 else None
    return {
        "agents": agents,
        "instances": len(runs),
        "solved": len(solved),
        "success_rate": len(solved) / len(runs),
        "soc_ratio_mean": _mean([r["soc_ratio"] for r in solved]),
        "runtime_median_s": _round(statistics.median(times)) if times else None,
        "runtime_iqr_s": [_round(quartiles[0]), _round(quartiles[2])] if quartiles else None,
        "cpu_median_s": _round(statistics.median(r["cpu_s"] for r in solved)) if solved else None,
        "passes_mean": _mean([r["passes"] for r in runs]),
        "planned_mean": _mean([r["planned"] for r in runs]),
    }


def _mean(values: list[float]) -> float | None:
    return _round(statistics.fmean(values)) if values else None


def _round(x: float) -> float:
    return round(x, 4)


def table(title: str, stats: list[dict[str, Any]]) -> str:
    """A printable table of :func:`summarise` rows."""
    lines = [
        title,
        f"{'N':>5}  {'success':>7}  {'SoC/LB':>7}  {'median s':>8}  {'cpu s':>6}  {'passes':>6}",
    ]
    for r in stats:
        ratio = "-" if r["soc_ratio_mean"] is None else f"{r['soc_ratio_mean']:.3f}"
        median = "-" if r["runtime_median_s"] is None else f"{r['runtime_median_s']:.2f}"
        cpu = "-" if r["cpu_median_s"] is None else f"{r['cpu_median_s']:.2f}"
        lines.append(
            f"{r['agents']:>5}  {r['solved']:>3}/{r['instances']:<3}  {ratio:>7}  {median:>8}  "
            f"{cpu:>6}  {r['passes_mean']:>6.1f}"
        )
    return "\n".join(lines)


def sweep(
    configs: dict[str, dict[str, Any]], agents: Sequence[int], scens: Sequence[Path]
) -> tuple[dict[str, dict[str, list]], dict[str, list[dict[str, Any]]]]:
    """Run every configuration (``plan`` keyword arguments) at every N on every scen.

    Returns the runs (by configuration, then N) and the summaries (by configuration).
    """
    grid = Grid.from_file(MAP)
    rows = read_map(MAP)
    started = time.perf_counter()
    runs: dict[str, dict[str, list]] = {name: {} for name in configs}
    for n in agents:
        for name, kwargs in configs.items():
            runs[name][str(n)] = [run_instance(grid, rows, scen, n, **kwargs) for scen in scens]
        print(f"N={n} done ({time.perf_counter() - started:.0f} s)", flush=True)
    stats = {name: [summarise(per_n[str(n)], n) for n in agents] for name, per_n in runs.items()}
    return runs, stats


def order_sweep(
    agents: Sequence[int] = (500, 600), scen_count: int = 10, time_limit_s: float = 60.0
) -> dict[str, list[dict[str, Any]]]:
    """Compare the initial orders (with restarts) on harder instances; prints the tables."""
    configs = {
        f"{order}+restarts": {"order": order, "time_limit_s": time_limit_s} for order in ORDERS
    }
    _, stats = sweep(configs, agents, SCENS[:scen_count])
    for name, rows in stats.items():
        print(table(f"\n{name} (time limit {time_limit_s:g} s per instance)", rows))
    return stats


def baseline(grid: Grid, agents: int, scens: Sequence[Path], order: str) -> dict[str, Any]:
    """Space-time A* against one SIPP pass, in the same order, on the same instances.

    A baseline run cut by the time limit counts with the limit, so the speed-up is then a
    lower bound.
    """
    base_runs, sipp_runs = [], []
    for scen in scens:
        tasks = read_scen(scen, agents, grid)
        base_runs.append(baseline_pass(grid, tasks, BASELINE_TIME_LIMIT_S, order))
        cpu = time.process_time()
        one = plan(grid, tasks, order=order, time_limit_s=BASELINE_TIME_LIMIT_S, restarts=False)
        sipp_runs.append(
            {
                "runtime_s": _round(one.runtime_s),
                "cpu_s": _round(time.process_time() - cpu),
                "planned": one.planned,
                "sum_of_costs": one.sum_of_costs,
                "expansions": one.expansions,
            }
        )
    base_median = statistics.median(r["runtime_s"] for r in base_runs)
    sipp_median = statistics.median(r["runtime_s"] for r in sipp_runs)
    base_cpu = statistics.median(r["cpu_s"] for r in base_runs)
    sipp_cpu = statistics.median(r["cpu_s"] for r in sipp_runs)
    return {
        "agents": agents,
        "order": order,
        "baseline_timeouts": sum(r["timed_out"] for r in base_runs),
        "runtime_median_s": _round(base_median),
        "sipp_runtime_median_s": _round(sipp_median),
        "speedup": round(base_median / sipp_median, 1),
        "total_speedup": round(
            sum(r["runtime_s"] for r in base_runs) / sum(r["runtime_s"] for r in sipp_runs), 1
        ),
        "cpu_speedup": round(base_cpu / sipp_cpu, 1),
        "expansion_ratio": round(
            sum(r["expansions"] for r in base_runs) / sum(r["expansions"] for r in sipp_runs), 1
        ),
        "planned": [r["planned"] for r in base_runs],
        "sipp_planned": [r["planned"] for r in sipp_runs],
        "sum_of_costs": [r["sum_of_costs"] for r in base_runs],
        "sipp_sum_of_costs": [r["sum_of_costs"] for r in sipp_runs],
        "runs": base_runs,
        "sipp_runs": sipp_runs,
    }


def main() -> dict[str, Any]:
    """Run every configuration and the baseline; returns the result document (by N)."""
    started = time.perf_counter()
    before = calibrate()
    print(f"calibration: {before['best_s']} s", flush=True)
    scens = SCENS[:SCEN_COUNT]
    configs = {f"{DEFAULT_ORDER}+restarts": {"order": DEFAULT_ORDER}}
    configs[f"{DEFAULT_ORDER}, one pass"] = {"order": DEFAULT_ORDER, "restarts": False}
    configs.update({f"{o}+restarts": {"order": o} for o in ORDERS if o != DEFAULT_ORDER})
    for kwargs in configs.values():
        kwargs["time_limit_s"] = TIME_LIMIT_S
    runs, stats = sweep(configs, AGENTS, scens)
    for name, rows in stats.items():
        print(table(f"\n{name} (time limit {TIME_LIMIT_S:g} s per instance)", rows))

    grid = Grid.from_file(MAP)
    print(f"\nbaseline: space-time A* vs one SIPP pass (time limit {BASELINE_TIME_LIMIT_S:g} s)")
    baselines: dict[str, dict[str, Any]] = {}
    for order in BASELINE_ORDERS:
        for n in BASELINE_N:
            b = baselines[f"{order}/{n}"] = baseline(grid, n, scens, order)
            print(
                f"{order:>8} N={n:<3}: space-time A* median {b['runtime_median_s']:.2f} s "
                f"({b['baseline_timeouts']} timed out, planned {b['planned']}) vs SIPP "
                f"{b['sipp_runtime_median_s']:.3f} s (planned {b['sipp_planned']}): "
                f"{b['speedup']}x (total {b['total_speedup']}x), {b['cpu_speedup']}x in CPU, "
                f"{b['expansion_ratio']}x the expansions",
                flush=True,
            )
    main_stats = {str(r["agents"]): r for r in stats[f"{DEFAULT_ORDER}+restarts"]}
    summary = "; ".join(
        f"N={n}: {r['success_rate']:.0%} solved, SoC/LB {r['soc_ratio_mean']}, "
        f"{r['runtime_median_s']} s"
        for n, r in main_stats.items()
    )
    speedups = ", ".join(f"{b['speedup']}x at {key}" for key, b in baselines.items())
    return {
        "summary": f"{summary}; vs space-time A*: {speedups}",
        "map": MAP.name,
        "scens": [s.name for s in scens],
        "time_limit_s": TIME_LIMIT_S,
        "planner": f"prioritised SIPP, {DEFAULT_ORDER} first, failed-first restarts",
        "by_n": main_stats,
        "configs": stats,
        "baseline": {
            "planner": "prioritised space-time A* over (cell, t), one pass, vs one SIPP pass",
            "time_limit_s": BASELINE_TIME_LIMIT_S,
            "by_order_and_n": baselines,
        },
        "runs": runs,
        "calibration": before,
        "calibration_after": calibrate(),
        "total_s": round(time.perf_counter() - started, 1),
    }


if __name__ == "__main__":
    write_result(NAME, main())

"""How many times faster than real time the simulator's cycle runs, by fleet size.

A free-running :class:`~services.sim.world.World` (no bus, no clock) with 3 workers and 10,
50, 200 and 800 robots: the shipped ``default`` layout (59 chargers) for 10 and 50 robots, the
MovingAI ``warehouse-20-40-10-2-2`` map (55k nodes) beyond, where the robots start on distinct
random road nodes.

**Measured per cycle** (the sim service's own work every cycle): ``world.step()`` plus building
and serialising the state messages, ``world.robot_states().SerializeToString()`` and
``world.human_states().SerializeToString()``. ``realtime_factor`` = simulated seconds / wall
seconds of that work, in one thread.

**Kept out of it** and reported separately, per cycle: the stand-in fleet manager
(:class:`RandomFleet`) that keeps every robot driving: between two steps it gives each robot
that stopped at the end of its plan the next of a chain of random shortest paths, as a
kinematically timed plan (:func:`~services.common.kinematics.timed_plan`). The paths are
searched before the timing starts (scipy); ``fleet_ms_per_cycle`` is the time spent turning
them into timed plans, ``apply_ms_per_cycle`` the world's ``apply_plan`` (plan validation:
sim work in the real service, but driven by the fleet's plan rate rather than the cycle;
``realtime_factor_with_apply`` includes it). A robot blocked at a node for 3 s (a robot
stands ahead: there is no planner here) gets a detour through a free neighbour, searched on
the spot (counted in ``fleet_ms_per_cycle``). Each case starts after a ``gc.collect()``.

Baselines in the same run: :func:`~benchmarks.common.calibrate` (before and after), and the
factor of an *empty* world (no robots, 3 workers) on each layout: the fixed overhead.

Run: ``python -m benchmarks sim_speed`` (or ``python -m benchmarks.sim_speed``); writes
``benchmarks/results/sim_speed.json``. Target: at least 50x real time with 50 robots.
"""

from __future__ import annotations

import dataclasses
import gc
import itertools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, dijkstra

from benchmarks.common import calibrate, write_result
from services.common.importers import import_movingai
from services.common.kinematics import timed_plan
from services.common.layout import Layout, NodeKind, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import is_lane
from services.sim.scenario import RobotSpec, generate_scenario
from services.sim.world import SimConfig, World

NAME = "sim_speed"
WORKERS = 3
SEED = 11
TARGET_ROBOTS = 50
TARGET_FACTOR = 50.0
STUCK_MS = 3000
"""A robot blocked at a node this long gets a detour."""
LARGE_MAP = Path(
    "/work/shared/data/movingai_mapf/warehouse-20-40-10-2-2/warehouse-20-40-10-2-2.map"
)


@dataclass(frozen=True, slots=True)
class Case:
    """One measured run: a fleet size, its layout and how much sim time it covers."""

    robots: int
    layout: str  # "default" or "large"
    sim_s: float


CASES = (
    Case(0, "default", 300.0),
    Case(10, "default", 300.0),
    Case(50, "default", 300.0),
    Case(0, "large", 60.0),
    Case(200, "large", 180.0),
    Case(800, "large", 90.0),
)


class RandomFleet:
    """A stand-in fleet manager: every robot drives random shortest paths, back to back.

    It reads only what a fleet manager receives (the RobotStates message) and acts only
    through ``World.apply_plan``. Paths are searched in :meth:`__init__` for ``horizon_s``:
    a chain of legs between random nodes per robot, long enough for top speed all the time.
    """

    def __init__(self, world: World, horizon_s: float, seed: int) -> None:
        self.world = world
        self.layout = world.layout
        self.rng = np.random.default_rng(seed)
        self.ids = list(self.layout.nodes)
        self.index = {n: i for i, n in enumerate(self.ids)}
        self.matrix, self.unit = _lane_matrix(self.layout, self.index)
        self.active: dict[str, list[str]] = {}  # robot -> path of the plan it drives
        self.blocked_since: dict[str, int] = {}
        self.issued = self.detours = self.extra_legs = 0
        self.plan_s = self.apply_s = 0.0
        budget = self.layout.robot.max_speed * horizon_s * 1.2 + 10.0
        self.chains: dict[str, list[list[str]]] = {}
        for rid, robot in world.robots.items():
            legs, node, driven = [], robot.node, 0.0
            while driven < budget:
                legs.append(self._random_leg(node))
                node, driven = legs[-1][-1], driven + _length(self.layout, legs[-1])
            self.chains[rid] = legs[::-1]  # popped from the end

    def _search(self, source: str) -> np.ndarray:
        """Predecessors of the shortest-path tree from ``source`` (BFS when lanes are equal)."""
        i = self.index[source]
        if self.unit:
            return breadth_first_order(self.matrix, i, directed=False)[1]
        return dijkstra(self.matrix, indices=i, return_predecessors=True)[1]

    def _path(self, source: str, target: str) -> list[str]:
        """The shortest node path from ``source`` to ``target`` (both included)."""
        pred, j, path = self._search(target), self.index[source], [source]
        while path[-1] != target:
            j = int(pred[j])
            path.append(self.ids[j])
        return path

    def _random_leg(self, source: str) -> list[str]:
        """The shortest path from ``source`` to a random other node."""
        target = source
        while target == source:
            target = self.ids[int(self.rng.integers(len(self.ids)))]
        return self._path(source, target)

    def dispatch(self, states: pb.RobotStates) -> None:
        """Between two steps: plan every robot that stopped; detour the ones stuck."""
        now = self.world.t_ms
        for state in states.robots:
            if state.motion == pb.MOTION_STATE_BLOCKED:
                since = self.blocked_since.setdefault(state.id, now)
                if now - since >= STUCK_MS:
                    self._detour(state, states)
                continue
            self.blocked_since.pop(state.id, None)
            if state.motion == pb.MOTION_STATE_STOPPED and not is_lane(state.node):
                chain = self.chains[state.id]
                if chain and chain[-1][0] == state.node:
                    leg = chain.pop()
                else:
                    start = time.perf_counter()
                    leg = self._random_leg(state.node)
                    self.plan_s += time.perf_counter() - start
                    self.extra_legs += 1
                self._issue(state.id, leg)

    def _detour(self, state: pb.RobotState, states: pb.RobotStates) -> None:
        """Leave the node a robot is stuck on through a free neighbour, then on to its goal.

        Off the plan's next node (the way to the obstacle); a robot stuck on a lane waits.
        """
        self.blocked_since[state.id] = self.world.t_ms
        if is_lane(state.node):
            return
        start = time.perf_counter()
        path = self.active[state.id]
        ahead = path[state.plan_step // 2 + 1]  # node steps are the even plan steps
        occupied = {s.node for s in states.robots if not is_lane(s.node)}
        neighbours = self.layout.neighbors(state.node)
        free = [n for n in neighbours if n not in occupied and n != ahead]
        nodes = []
        if free:
            side = free[int(self.rng.integers(len(free)))]
            nodes = [state.node, *([side] if side == path[-1] else self._path(side, path[-1]))]
        self.plan_s += time.perf_counter() - start
        if nodes:
            self.detours += 1
            self._issue(state.id, nodes)

    def _issue(self, robot_id: str, nodes: list[str]) -> None:
        """Time ``nodes`` from now and hand the plan to the world (timing the two apart)."""
        start = time.perf_counter()
        self.issued += 1
        plan = timed_plan(
            self.layout,
            nodes,
            self.world.t_ms,
            robot_id=robot_id,
            plan_id=f"{robot_id}-p{self.issued}",
        )
        applied = time.perf_counter()
        if self.world.apply_plan(plan):
            self.active[robot_id] = nodes
        self.apply_s += time.perf_counter() - applied
        self.plan_s += applied - start


def _lane_matrix(layout: Layout, index: dict[str, int]) -> tuple[csr_matrix, bool]:
    """The symmetric lane-length matrix, and whether every lane has the same length."""
    rows = [index[lane.a] for lane in layout.lanes]
    cols = [index[lane.b] for lane in layout.lanes]
    weights = [layout.lane_length(lane.a, lane.b) for lane in layout.lanes]
    n = len(index)
    matrix = csr_matrix((weights + weights, (rows + cols, cols + rows)), shape=(n, n))
    return matrix, len(set(weights)) <= 1


def _length(layout: Layout, nodes: list[str]) -> float:
    return sum(layout.lane_length(a, b) for a, b in itertools.pairwise(nodes))


def build_world(layout: Layout, robots: int, seed: int) -> World:
    """A world with ``WORKERS`` workers and ``robots`` robots.

    Robots start on chargers when there are enough, else on distinct random road nodes.
    """
    scenario = generate_scenario(
        layout, seed, robots=0, humans=WORKERS, duration_s=3600.0, layout_ref=layout.name
    )
    if robots <= len(layout.chargers):
        starts = sorted(layout.chargers)[:robots]
    else:
        roads = sorted(n.id for n in layout.nodes.values() if n.kind == NodeKind.ROAD)
        rng = np.random.default_rng(seed)
        starts = [roads[i] for i in rng.choice(len(roads), size=robots, replace=False)]
    specs = tuple(RobotSpec(id=f"r{i + 1:03d}", node=node) for i, node in enumerate(starts))
    return World(layout, dataclasses.replace(scenario, robots=specs), SimConfig())


def measure(layout: Layout, case: Case) -> dict[str, Any]:
    """Run one case and return its figures (see the module docstring)."""
    start = time.perf_counter()
    world = build_world(layout, case.robots, SEED)
    fleet = RandomFleet(world, case.sim_s, SEED)
    setup_s = time.perf_counter() - start
    gc.collect()  # the garbage of the previous case is not this one's cost
    period_ms = world.config.period_ms
    cycles = int(case.sim_s * 1000 / period_ms)
    step_s = np.empty(cycles)
    serial_s = np.empty(cycles)
    cpu_s = 0.0
    moving, speed = 0, 0.0
    states = world.robot_states()
    for k in range(cycles):
        fleet.dispatch(states)
        cpu0, t0 = time.process_time(), time.perf_counter()
        world.step()
        t1 = time.perf_counter()
        states = world.robot_states()
        states.SerializeToString()
        world.human_states().SerializeToString()
        t2 = time.perf_counter()
        cpu_s += time.process_time() - cpu0
        step_s[k], serial_s[k] = t1 - t0, t2 - t1
        moving += sum(1 for r in states.robots if r.speed > 0)
        speed += sum(r.speed for r in states.robots)
    cycle_s = step_s + serial_s
    sim_s = cycles * period_ms / 1000
    wall = float(cycle_s.sum())
    robots = max(case.robots, 1)
    counters = world.counter_values()
    return {
        "robots": case.robots,
        "workers": WORKERS,
        "layout": layout.name,
        "nodes": len(layout.nodes),
        "sim_s": sim_s,
        "cycles": cycles,
        "setup_s": round(setup_s, 2),
        "wall_s": round(wall, 3),
        "realtime_factor": round(sim_s / wall, 2),
        "realtime_factor_cpu": round(sim_s / cpu_s, 2),
        "ms_per_cycle": _quantiles(cycle_s),
        "step_ms": _quantiles(step_s),
        "serialise_ms": _quantiles(serial_s),
        "fleet_ms_per_cycle": round(fleet.plan_s * 1000 / cycles, 4),
        "apply_ms_per_cycle": round(fleet.apply_s * 1000 / cycles, 4),
        "realtime_factor_with_apply": round(sim_s / (wall + fleet.apply_s), 2),
        "plans_issued": fleet.issued,
        "plans_rejected": counters["plans_rejected"],
        "detours": fleet.detours,
        "legs_searched_during_run": fleet.extra_legs,
        "moving_fraction": round(moving / (cycles * robots), 3),
        "mean_speed_mps": round(speed / (cycles * robots), 3),
        "counters": counters,
    }


def _quantiles(seconds: np.ndarray) -> dict[str, float]:
    ms = seconds * 1000
    return {
        "p50": round(float(np.percentile(ms, 50)), 4),
        "p95": round(float(np.percentile(ms, 95)), 4),
        "mean": round(float(ms.mean()), 4),
        "max": round(float(ms.max()), 4),
    }


def main() -> dict[str, Any]:
    """Measure every case; returns the result document (``realtime_factor`` by robot count)."""
    started = time.perf_counter()
    before = calibrate()
    print(f"calibration: {before['best_s']} s", flush=True)
    layouts = {"default": load_layout("default")}
    start = time.perf_counter()
    layouts["large"] = import_movingai(LARGE_MAP)
    import_s = time.perf_counter() - start
    runs: dict[str, dict[str, Any]] = {}
    empty: dict[str, dict[str, Any]] = {}
    for case in CASES:
        result = measure(layouts[case.layout], case)
        ms = result["ms_per_cycle"]
        print(
            f"{case.robots:4d} robots on {result['layout']}: {result['realtime_factor']:8.1f}x"
            f"  p50 {ms['p50']:.3f} ms  p95 {ms['p95']:.3f} ms  "
            f"moving {result['moving_fraction']:.0%}  (setup {result['setup_s']} s)",
            flush=True,
        )
        if case.robots:
            runs[str(case.robots)] = result
        else:
            empty[result["layout"]] = result
    after = calibrate()
    factor = runs[str(TARGET_ROBOTS)]["realtime_factor"]
    met = factor >= TARGET_FACTOR
    verdict = "met" if met else "NOT met"
    print(f"target >= {TARGET_FACTOR:g}x at {TARGET_ROBOTS} robots: {verdict} ({factor}x)")
    sizes = ", ".join(f"{n}: {r['realtime_factor']:.1f}x" for n, r in runs.items())
    return {
        "summary": f"realtime factor {sizes}; target {TARGET_FACTOR:g}x@{TARGET_ROBOTS}: {verdict}",
        "realtime_factor": {n: r["realtime_factor"] for n, r in runs.items()},
        "ms_per_cycle": {n: r["ms_per_cycle"] for n, r in runs.items()},
        "target": {"robots": TARGET_ROBOTS, "realtime_factor": TARGET_FACTOR, "met": met},
        "baseline": {
            "calibration": before,
            "calibration_after": after,
            "empty_world": {name: r["realtime_factor"] for name, r in empty.items()},
            "empty_world_ms_per_cycle": {name: r["ms_per_cycle"] for name, r in empty.items()},
        },
        "runs": runs,
        "empty_runs": empty,
        "large_map": {"file": str(LARGE_MAP), "import_s": round(import_s, 2)},
        "measured": "world.step() + robot_states/human_states built and serialised",
        "excluded": "fleet manager (timed_plan, path picking) and apply_plan: reported apart",
        "total_s": round(time.perf_counter() - started, 1),
        "period_ms": SimConfig().period_ms,
    }


if __name__ == "__main__":
    write_result(NAME, main())

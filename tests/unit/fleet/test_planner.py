"""The reservation table and its planner: optimality, safety, kinematics, repair, simulation."""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import heapq
import itertools
import random
from collections import defaultdict

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from services.common.kinematics import timed_plan
from services.common.layout import Lane, Layout, Node, NodeKind, Rack, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph, is_lane, lane_id
from services.fleet.planner import (
    MotionModel,
    NoPlan,
    PlannerConfig,
    PlanRequest,
    ReservationConflict,
    ReservationTable,
    ftw_astar,
    goal_arrivals,
    retime,
    to_timed_plan,
)
from services.fleet.timeline import Kind
from services.sim.robots import validate_plan
from services.sim.scenario import RobotSpec, Scenario
from services.sim.world import World
from tests.unit.fleet.checker import block_entries, overlaps, shape_problems
from tests.unit.sim.corridor import corridor

LIFT_MS = 3000
FAR = 10**9


def grid(
    width: int,
    height: int,
    holes: frozenset[str] = frozenset(),
    racks: dict[str, str] | None = None,
) -> Layout:
    """A ``width`` x ``height`` grid of 1 m cells named ``g{x}_{y}`` without ``holes``;
    ``racks`` maps rack ids to the (storage) nodes they stand on."""
    racks = racks or {}
    nodes = {}
    for x, y in itertools.product(range(width), range(height)):
        name = f"g{x}_{y}"
        if name not in holes:
            kind = NodeKind.STORAGE if name in racks.values() else NodeKind.ROAD
            nodes[name] = Node(name, float(x), float(y), kind)
    lanes = []
    for x, y in itertools.product(range(width), range(height)):
        for nx, ny in ((x + 1, y), (x, y + 1)):
            a, b = f"g{x}_{y}", f"g{nx}_{ny}"
            if a in nodes and b in nodes:
                lanes.append(Lane(a, b))
    return Layout(
        name="grid",
        nodes=nodes,
        lanes=tuple(lanes),
        racks={rid: Rack(rid, node, ("SKU",)) for rid, node in racks.items()},
        stations={},
        chargers=(),
        entries=(),
        human_nodes=(),
        human_edges=(),
        human_goals=(),
    )


def connected(layout: Layout) -> bool:
    nodes = list(layout.nodes)
    seen, todo = {nodes[0]}, [nodes[0]]
    while todo:
        for nb in layout.neighbors(todo.pop()):
            if nb not in seen:
                seen.add(nb)
                todo.append(nb)
    return len(seen) == len(nodes)


def random_grid(rng: random.Random) -> Layout:
    while True:
        width, height = rng.choice([(3, 3), (3, 4), (4, 4), (5, 3)])
        cells = [f"g{x}_{y}" for x in range(width) for y in range(height)]
        layout = grid(width, height, frozenset(rng.sample(cells, rng.randint(0, 2))))
        if connected(layout):
            return layout


def step_tuples(plan):
    return [(s.resource, s.enter_ms, s.exit_ms, s.action) for s in plan.steps]


# ------------------------------------------------------------------ brute force (independent)


def busy_spans(table: ReservationTable, owner: str, blocks) -> dict[str, list[tuple[int, int]]]:
    """What the robot ``owner`` must keep out of, straight from the other plans' steps and the
    conflict relation (not from the timelines)."""
    margin = table.config.margin_ms
    busy: dict[str, list[tuple[int, int]]] = defaultdict(list)
    for other, plan in table.plans.items():
        if other == owner:
            continue
        for step in plan.steps:
            span = (step.enter_ms, step.exit_ms + margin)
            for resource in (step.resource, *table.graph.conflicts[step.resource]):
                busy[resource].append(span)
    for resource, start, end in blocks:
        busy[resource].append((start, end))
    return busy


def _free(busy, resource: str, start: int, end: int) -> bool:
    return all(not (start < e and s < end) for s, e in busy.get(resource, ()))


def brute_force_route(model, lane_times, busy, start, goal, start_ms, dwell, margin, horizon):
    """Earliest arrival over the time-expanded graph: wait one quantum on a node, or drive a
    lane in its fixed time (Dijkstra on (node, t))."""
    q = model.quantum_ms
    if not _free(busy, start, start_ms, start_ms + margin):
        return None
    heap, seen = [(start_ms, start)], set()
    while heap:
        t, node = heapq.heappop(heap)
        if (node, t) in seen or t > horizon:
            continue
        seen.add((node, t))
        if node == goal and _free(busy, node, t, t + dwell + margin):
            return t
        if _free(busy, node, t, t + q + margin):
            heapq.heappush(heap, (t + q, node))
        for nxt, lane in model.neighbors[node]:
            d = lane_times.options[lane][0][0]
            if _free(busy, lane, t, t + d + margin) and _free(busy, nxt, t + d, t + d + margin):
                heapq.heappush(heap, (t + d, nxt))
    return None


def brute_force_timing(model, busy, nodes, lanes, start_ms, dwell, margin, horizon):
    """Earliest arrival along a fixed node sequence over (position, speed level, exact, t):
    standing robots wait one quantum, moving ones take any allowed lane transition (the
    slow-zone crawling level only exists where there are slow zones: none here)."""
    q = model.quantum_ms
    if not _free(busy, nodes[0], start_ms, start_ms + margin):
        return None
    last = len(nodes) - 1
    heap, seen = [(start_ms, 0, 0, True)], set()
    while heap:
        state = heapq.heappop(heap)
        t, i, level, exact = state
        if state in seen or t > horizon:
            continue
        seen.add(state)
        if i == last and level == 0 and _free(busy, nodes[i], t, t + dwell + margin):
            return t
        if level == 0 and _free(busy, nodes[i], t, t + q + margin):
            heapq.heappush(heap, (t + q, i, 0, True))
        if i == last:
            continue
        for level2, d, _fast, needs_exact, exact2 in model.moves[lanes[i]][level]:
            if (needs_exact and not exact) or level2 == model.crawl_level:
                continue
            if _free(busy, lanes[i], t, t + d + margin) and _free(
                busy, nodes[i + 1], t + d, t + d + margin
            ):
                heapq.heappush(heap, (t + d, i + 1, level2, exact2 or level2 == 0))
    return None


def random_instance(seed: int):
    """A small grid with a few robots reserved and a block, all on a 100 ms time grid."""
    rng = random.Random(seed)
    layout = random_grid(rng)
    config = PlannerConfig(
        margin_ms=200, time_quantum_ms=100, slack_tolerance_ms=0, default_goal_hold_ms=2000
    )
    table = ReservationTable(ResourceGraph.from_layout(layout), config)
    nodes = sorted(layout.nodes)
    for k in range(rng.randint(1, 4)):
        start, goal = rng.sample(nodes, 2)
        with contextlib.suppress(NoPlan):
            table.plan_and_reserve(
                f"r{k}",
                start,
                goal,
                100 * rng.randint(0, 50),
                goal_hold_ms=100 * rng.randint(0, 80),
                repair=False,
            )
    blocks = []
    for _ in range(rng.randint(0, 2)):
        resource = rng.choice(sorted(table.graph.lengths))
        start = 100 * rng.randint(0, 80)
        blocks.append((resource, start, start + 100 * rng.randint(1, 40)))
        table.block("human:h", *blocks[-1])
    start, goal = rng.sample(nodes, 2)
    request = PlanRequest("probe", start, goal, 100 * rng.randint(0, 60), goal_hold_ms=1000)
    return table, blocks, request


def assert_route_search_optimal(table, blocks, request, query, speed_factor) -> None:
    """FTW-A* on ``query`` arrives when the brute-force space-time search does (or neither
    finds a route)."""
    model = table.model
    lane_times = model.lane_times(speed_factor)
    busy = busy_spans(table, request.owner, blocks)
    horizon = max((e for spans in busy.values() for _, e in spans), default=0) + 60_000
    expected = brute_force_route(
        model,
        lane_times,
        busy,
        request.start,
        request.goal,
        request.start_ms,
        query.goal_dwell_ms,
        table.config.margin_ms,
        horizon,
    )
    try:
        found = ftw_astar(model, lane_times, table.windows(request), query).arrival_ms
    except NoPlan:
        found = None
    assert found == expected


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([1.0, 0.55, None]))
def test_ftw_astar_finds_the_space_time_optimum(seed, speed_factor):
    table, blocks, request = random_instance(seed)
    query = table.query(request)
    assert_route_search_optimal(table, blocks, request, query, speed_factor)


def parked_goal_instance(seed: int):
    """:func:`random_instance` with the probe's goal taken for a while (a robot parked on it
    or a block), so that the route search's goal bound matters."""
    table, blocks, request = random_instance(seed)
    rng = random.Random(seed + 1)
    start = request.start_ms + 100 * rng.randint(0, 20)
    end = start + 100 * rng.randint(10, 120)
    if rng.random() < 0.5:
        with contextlib.suppress(ReservationConflict):
            table.park("parked", request.goal, start, end)
    else:
        table.block("human:g", request.goal, start, end)
        blocks.append((request.goal, start, end))
    return table, blocks, request


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([1.0, 0.55, None]), st.booleans())
def test_the_goal_bound_keeps_the_route_search_optimal(seed, speed_factor, bound):
    """With and without the raised heuristic the route search finds the brute-force optimum
    when the goal is taken for a while."""
    table, blocks, request = parked_goal_instance(seed)
    query = dataclasses.replace(table.query(request), goal_bound=bound)
    assert_route_search_optimal(table, blocks, request, query, speed_factor)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([1.0, 0.55, None]))
def test_goal_arrivals_hold_every_arrival_a_lane_into_the_goal_allows(seed, speed_factor):
    """Every arrival time (on the instance's 100 ms grid) at which some lane into the goal and
    the goal with its dwell are free, checked on the other plans' steps directly, lies in
    one of the ranges :func:`goal_arrivals` gives (so the raised heuristic is admissible)."""
    table, blocks, request = parked_goal_instance(seed)
    model, query = table.model, table.query(request)
    lane_times = model.lane_times(speed_factor)
    source = table.windows(request)
    margin = table.config.margin_ms
    moves = model.adjacency(lane_times)[request.goal]
    los, his, open_from = goal_arrivals(source, moves, request.goal, query.goal_dwell_ms)
    assert all(lo <= hi for lo, hi in zip(los, his, strict=True))
    assert all(hi < lo for hi, lo in zip(his, los[1:], strict=False))
    busy = busy_spans(table, request.owner, blocks)
    horizon = max((e for spans in busy.values() for _, e in spans), default=0) + 5_000
    for t in range(0, horizon, 100):
        if not _free(busy, request.goal, t, t + query.goal_dwell_ms + margin):
            continue
        for _, lane, options, _ in moves:
            d = options[0][0]
            if _free(busy, lane, t - d, t + margin):
                k = bisect.bisect_right(los, t) - 1
                assert t >= open_from or (k >= 0 and t <= his[k]), (t, lane, los, his)


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6))
def test_retime_finds_the_kinematic_optimum_along_the_route(seed):
    table, blocks, request = random_instance(seed)
    model, query, source = table.model, table.query(request), table.windows(request)
    try:
        route = ftw_astar(model, model.lane_times(1.0), source, query)
    except NoPlan:
        return
    busy = busy_spans(table, request.owner, blocks)
    horizon = max((e for spans in busy.values() for _, e in spans), default=0) + 60_000
    expected = brute_force_timing(
        model,
        busy,
        route.nodes,
        route.lanes,
        request.start_ms,
        query.goal_dwell_ms,
        table.config.margin_ms,
        horizon,
    )
    try:
        found = retime(model, source, route.nodes, route.lanes, query).arrival_ms
    except NoPlan:
        found = None
    assert found == expected


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6))
def test_plans_do_not_depend_on_what_earlier_searches_cached(seed):
    """Searches share the table's window cache: after other requests (with their own blocks
    and ignored owners) and a change to the table, a plan equals the one a fresh table with
    the same reservations gives."""
    table, _, request = random_instance(seed)
    rng = random.Random(seed)
    nodes = sorted(table.graph.layout.nodes)
    for k in range(4):
        start, goal = rng.sample(nodes, 2)
        resource = rng.choice(sorted(table.graph.lengths))
        other = PlanRequest(
            f"r{k}" if k % 2 else "probe",
            start,
            goal,
            100 * rng.randint(0, 60),
            blocks={resource: [(0, 100 * rng.randint(1, 60))]},
            ignore_owners=frozenset({"human:h"}) if k == 3 else frozenset(),
        )
        with contextlib.suppress(NoPlan):
            table.plan(other)
        if k == 1 and table.plans:
            table.release(sorted(table.plans)[0])
    fresh = ReservationTable(table.graph, table.config)
    for plan in table.plans.values():
        fresh.reserve(plan)
    for owner in table.timelines.owners() - set(table.plans):
        for entry in table.timelines.entries(owner):
            fresh.block(owner, entry.resource, entry.interval.start, entry.interval.end)
    outcomes = []
    for planner in (table, fresh):
        try:
            outcomes.append(step_tuples(planner.plan(request)))
        except NoPlan as exc:
            outcomes.append(exc.reason)
    assert outcomes[0] == outcomes[1]


# ------------------------------------------------------------------ kinematics and shape


def test_a_free_run_is_the_rest_to_rest_trapezoid_of_kinematics():
    layout = corridor()
    table = ReservationTable(ResourceGraph.from_layout(layout))
    path = [f"a{i}" for i in range(8)]
    plan = table.plan(PlanRequest("r1", "a0", "a7", 500, goal_hold_ms=0))
    reference = timed_plan(layout, path, 500, robot_id="r1", plan_id="x")
    assert [s.resource for s in plan.steps] == [s.resource for s in reference.steps]
    for mine, theirs in zip(plan.steps, reference.steps, strict=True):
        assert 0 <= mine.enter_ms - theirs.enter_ms <= 7  # at most 1 ms of rounding per lane
    assert plan.cost_ms == plan.free_optimum_ms
    assert plan.steps[0].action == pb.STEP_ACTION_HOLD
    assert plan.steps[-1].action == pb.STEP_ACTION_HOLD


def planned_grid(seed: int, robots: int, config: PlannerConfig | None = None):
    """Robots parked on distinct nodes of a random grid, then planned one by one to distinct
    goals (held until far in the future), as a fleet would."""
    rng = random.Random(seed)
    layout = random_grid(rng)
    while len(layout.nodes) < 2 * robots:
        layout = random_grid(rng)
    table = ReservationTable(ResourceGraph.from_layout(layout), config)
    picks = rng.sample(sorted(layout.nodes), 2 * robots)
    starts, goals = picks[:robots], picks[robots:]
    ids = [f"r{i}" for i in range(robots)]
    for rid, start in zip(ids, starts, strict=True):
        table.park(rid, start, 0, FAR)
    for rid, start, goal in zip(ids, starts, goals, strict=True):
        with contextlib.suppress(NoPlan):
            table.plan_and_reserve(
                rid, start, goal, 100 * rng.randint(0, 20), goal_hold_ms=FAR, max_expansions=20_000
            )
    return layout, table, dict(zip(ids, starts, strict=True))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6))
def test_plans_are_connected_time_monotone_and_start_where_the_robot_is(seed):
    _layout, table, starts = planned_grid(seed, 4)
    for owner, plan in table.plans.items():
        request = plan.request
        assert shape_problems(plan.steps, table.graph, starts[owner], request.start_ms) == []
        assert plan.steps[-1].resource == request.goal
        validate_plan(to_timed_plan(plan, plan_id="p"), table.graph, starts[owner], None)
        assert plan.arrival_ms - plan.start_ms >= plan.free_optimum_ms
    assert overlaps({o: p.steps for o, p in table.plans.items()}, table.graph, 1000) == []


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10**6))
def test_robots_wait_only_standing_on_nodes(seed):
    _, table, _ = planned_grid(seed, 4)
    for plan in table.plans.values():
        for step in plan.steps:
            if is_lane(step.resource):
                durations = {m[1] for moves in table.model.moves[step.resource] for m in moves}
                assert step.exit_ms - step.enter_ms in durations  # driven, never stretched
            elif step.exit_ms > step.enter_ms:
                assert step.action != pb.STEP_ACTION_MOVE  # a wait is a hold the robot sees


# ------------------------------------------------------------------ reservations stay consistent


ROBOTS = ["r1", "r2", "r3", "r4"]
HUMANS = ["human:h1", "human:h2"]
MACHINE_LAYOUT = grid(4, 3, frozenset({"g1_1"}))
MACHINE_NODES = sorted(MACHINE_LAYOUT.nodes)
MACHINE_GRAPH = ResourceGraph.from_layout(MACHINE_LAYOUT)
MACHINE_MODEL = MotionModel(MACHINE_GRAPH)


class TableMachine(RuleBasedStateMachine):
    """Random reservations, removals, replans, parks, holds and blocks, then invariants."""

    @initialize()
    def start(self):
        config = PlannerConfig(margin_ms=300, default_goal_hold_ms=4000, max_expansions=5000)
        self.table = ReservationTable(MACHINE_GRAPH, config, MACHINE_MODEL)
        self.blocks: dict[str, list[tuple[str, int, int]]] = defaultdict(list)
        self.blocks_seen: dict[str, list[tuple[str, int, int]]] = {}

    def _note_new_plans(self, before):
        for owner, plan in self.table.plans.items():
            if before.get(owner) is not plan:
                self.blocks_seen[owner] = [b for spans in self.blocks.values() for b in spans]

    @rule(
        owner=st.sampled_from(ROBOTS),
        start=st.sampled_from(MACHINE_NODES),
        goal=st.sampled_from(MACHINE_NODES),
        start_ms=st.integers(0, 40).map(lambda k: 250 * k),
        repair=st.booleans(),
    )
    def plan(self, owner, start, goal, start_ms, repair):
        before = dict(self.table.plans)
        try:
            self.table.plan_and_reserve(owner, start, goal, start_ms, repair=repair)
        except NoPlan:
            assert self.table.plans.get(owner) is before.get(owner)  # the old one is kept
        self._note_new_plans(before)

    @rule(owner=st.sampled_from(ROBOTS), start_ms=st.integers(0, 40).map(lambda k: 250 * k))
    def replan(self, owner, start_ms):
        if owner not in self.table.plans:
            return
        before = dict(self.table.plans)
        try:
            self.table.replan(owner, start_ms=start_ms)
        except NoPlan:
            assert self.table.plans[owner] is before[owner]
        self._note_new_plans(before)

    @rule(owner=st.sampled_from(ROBOTS))
    def release(self, owner):
        self.table.release(owner)
        assert owner not in self.table.plans
        assert self.table.timelines.entries(owner) == []

    @rule(
        owner=st.sampled_from(ROBOTS),
        node=st.sampled_from(MACHINE_NODES),
        start_ms=st.integers(0, 20).map(lambda k: 500 * k),
        length=st.integers(1, 20).map(lambda k: 500 * k),
    )
    def park(self, owner, node, start_ms, length):
        before = dict(self.table.plans)
        try:
            self.table.park(owner, node, start_ms, start_ms + length)
        except ReservationConflict:
            assert self.table.plans.get(owner) is before.get(owner)
        self._note_new_plans(before)

    @rule(owner=st.sampled_from(ROBOTS), extra=st.integers(1, 20).map(lambda k: 500 * k))
    def hold_longer(self, owner, extra):
        if owner not in self.table.plans:
            return
        plan = self.table.plans[owner]
        until = plan.end_ms + extra
        try:
            self.table.hold_until(owner, until)
        except ReservationConflict:
            assert self.table.plans[owner] is plan
            return
        # Not a new plan (blocks since it was made are the replanning's business): only the
        # extension is checked, against every block there is now.
        extension = dataclasses.replace(plan.steps[-1], enter_ms=plan.end_ms, exit_ms=until)
        now_blocked = [b for spans in self.blocks.values() for b in spans]
        assert block_entries([extension], now_blocked, self.table.config.margin_ms) == []
        seen = self.blocks_seen.get(owner, [])
        self.blocks_seen[owner] = [b for b in seen if b in now_blocked]  # cleared ones are gone

    @rule(
        human=st.sampled_from(HUMANS),
        resource=st.sampled_from(sorted(MACHINE_GRAPH.lengths)),
        start_ms=st.integers(0, 20).map(lambda k: 500 * k),
        length=st.integers(1, 10).map(lambda k: 500 * k),
    )
    def block(self, human, resource, start_ms, length):
        self.table.block(human, resource, start_ms, start_ms + length)
        self.blocks[human].append((resource, start_ms, start_ms + length))

    @rule(human=st.sampled_from(HUMANS))
    def clear(self, human):
        self.table.release(human)
        self.blocks.pop(human, None)

    @invariant()
    def no_two_robots_in_conflicting_resources_at_once(self):
        if not hasattr(self, "table"):
            return
        plans = {o: p.steps for o, p in self.table.plans.items()}
        assert overlaps(plans, MACHINE_GRAPH, self.table.config.margin_ms) == []

    @invariant()
    def plans_never_enter_blocks_known_when_planned(self):
        if not hasattr(self, "table"):
            return
        margin = self.table.config.margin_ms
        for owner, plan in self.table.plans.items():
            assert block_entries(plan.steps, self.blocks_seen.get(owner, []), margin) == []

    @invariant()
    def timelines_hold_exactly_the_plans_and_blocks(self):
        if not hasattr(self, "table"):
            return
        store, margin = self.table.timelines, self.table.config.margin_ms
        assert store.owners() <= set(self.table.plans) | set(self.blocks)
        for owner, plan in self.table.plans.items():
            expected = []
            for step in plan.steps:
                span = (step.enter_ms, step.exit_ms + margin)
                expected.append((step.resource, Kind.PHYSICAL, span))
                expected += [
                    (c, Kind.CONFLICTING, span) for c in MACHINE_GRAPH.conflicts[step.resource]
                ]
            found = [
                (e.resource, e.kind, (e.interval.start, e.interval.end))
                for e in store.entries(owner)
            ]
            assert sorted(found) == sorted(expected)
        for human, spans in self.blocks.items():
            found = [(e.resource, e.interval.start, e.interval.end) for e in store.entries(human)]
            assert sorted(found) == sorted(spans)


TestTableMachine = TableMachine.TestCase
TestTableMachine.settings = settings(
    max_examples=100,
    stateful_step_count=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


# ------------------------------------------------------------------ goals, blocks, options


def corridor_table(**config) -> ReservationTable:
    return ReservationTable(ResourceGraph.from_layout(corridor()), PlannerConfig(**config))


def test_blocks_are_never_entered():
    table = corridor_table()
    table.block("human:h1", "a4", 0, 20_000)
    table.block("human:h1", "a3|a4", 0, 20_000)
    plan = table.plan_and_reserve("r1", "a0", "a8", 0, repair=False)
    blocked = [("a4", 0, 20_000), ("a3|a4", 0, 20_000)]
    assert block_entries(plan.steps, blocked, table.config.margin_ms) == []
    assert min(s.enter_ms for s in plan.steps if s.resource == "a3|a4") >= 20_000
    # The wait happens standing on a node before the block, never on a lane.
    waits = [s for s in plan.steps if s.exit_ms - s.enter_ms > 3000]
    assert waits and all(not is_lane(s.resource) for s in waits)
    into_block = PlanRequest("r2", "a6", "a4", 5000, goal_hold_ms=1000)
    assert table.plan(into_block).arrival_ms >= 20_000
    table.release("human:h1")
    after = table.plan(into_block)
    assert after.cost_ms == after.free_optimum_ms  # the block is gone with its owner


def test_a_robot_cannot_plan_into_its_own_start_block_but_ignores_its_own_region():
    table = corridor_table()
    table.block("robot:r1", "a0", 0, 50_000)  # r1's own safety region
    with pytest.raises(NoPlan, match="not free"):
        table.plan(PlanRequest("r1", "a0", "a3", 1000))
    plan = table.plan(PlanRequest("r1", "a0", "a3", 1000, ignore_owners=frozenset({"robot:r1"})))
    assert plan.cost_ms == plan.free_optimum_ms


def test_the_goal_needs_a_window_long_enough_for_the_hold():
    table = corridor_table(margin_ms=500)
    table.park("r1", "a5", 6000, 20_000)
    early = table.plan(PlanRequest("r3", "a3", "a5", 0, goal_hold_ms=1000))
    assert early.cost_ms == early.free_optimum_ms == 4000  # 2 m: fits in before r1
    late = table.plan(PlanRequest("r2", "a0", "a5", 0, goal_hold_ms=2000))
    # Free, it would arrive at ~6.3 s: too late to hold a5 before r1 parks there.
    assert late.free_optimum_ms < 6500 and late.arrival_ms >= 20_000 + 500


def test_a_parked_goal_is_held_for_a_while_not_forever():
    table = corridor_table(margin_ms=500, default_goal_hold_ms=8000)
    first = table.plan_and_reserve("r1", "b3", "a3", 0, repair=False)
    assert first.end_ms == first.arrival_ms + 8000
    longer = table.hold_until("r1", first.end_ms + 5000)
    assert longer.end_ms == first.end_ms + 5000 and longer.request.goal_hold_ms == 13_000
    through = table.plan_and_reserve("r2", "a0", "a8", 0, repair=False)
    passing = [s for s in through.steps if s.resource == "a3"]
    assert passing and passing[0].enter_ms >= longer.end_ms + 500
    with pytest.raises(ReservationConflict):
        table.hold_until("r1", FAR)  # r2 drives through a3 later
    assert table.plans["r1"] is longer


def test_extending_a_hold_rewrites_the_last_step_only():
    """The steps the table has forgotten stay forgotten, the others are not written again."""
    table = corridor_table(margin_ms=500, default_goal_hold_ms=8000, expiry_quantum_ms=1)
    first = table.plan_and_reserve("r1", "a0", "a3", 0, repair=False)
    written = len(table.timelines.entries("r1"))
    table.prune(first.arrival_ms)  # the way to a3 is behind the robot
    at_goal = first.steps[-1].enter_ms
    before = table.timelines.entries("r1")
    assert 0 < len(before) < written  # some forgotten
    longer = table.hold_until("r1", first.end_ms + 5000)
    after = table.timelines.entries("r1")
    assert [e for e in after if e.interval.start != at_goal] == [
        e for e in before if e.interval.start != at_goal
    ]
    rewritten = [e for e in after if e.interval.start == at_goal]
    assert len(rewritten) == len([e for e in before if e.interval.start == at_goal]) > 1
    assert {e.interval.end for e in rewritten} == {longer.end_ms + 500}


def test_park_replaces_the_reservation_and_keeps_it_when_the_node_is_taken():
    table = corridor_table()
    table.park("r1", "a2", 0, 10_000)
    table.park("r2", "a4", 0, 10_000)
    with pytest.raises(ReservationConflict):
        table.park("r2", "a2", 0, 5000)
    assert table.plans["r2"].steps[0].resource == "a4"
    moved = table.park("r2", "a6", 0, 5000)
    assert table.plans["r2"] is moved


def test_avoided_resources_are_not_used_and_budgets_are_kept():
    layout = grid(4, 3)
    table = ReservationTable(ResourceGraph.from_layout(layout))
    direct = table.plan(PlanRequest("r1", "g0_1", "g3_1", 0))
    plan = table.plan(PlanRequest("r1", "g0_1", "g3_1", 0, avoid=frozenset({"g1_1", "g2_1"})))
    assert not {"g1_1", "g2_1"} & set(plan.nodes)
    assert plan.cost_ms > direct.cost_ms
    with pytest.raises(NoPlan, match="no route"):
        table.plan(PlanRequest("r1", "g0_1", "g3_1", 0, avoid=frozenset({"g1_0", "g1_1", "g1_2"})))
    table.block("human:h", "g0_0|g0_1", 0, 30_000)
    table.block("human:h", "g0_1|g1_1", 0, 30_000)
    table.block("human:h", "g0_1|g0_2", 0, 30_000)
    with pytest.raises(NoPlan, match="budget"):
        table.plan(PlanRequest("r1", "g0_1", "g3_1", 0, max_expansions=1))


def test_a_search_that_gives_up_on_its_budget_spends_it_once_not_once_per_route_speed():
    wall = frozenset(f"g15_{y}" for y in range(29))  # the way round is at the far end
    table = ReservationTable(ResourceGraph.from_layout(grid(30, 30, holes=wall)))
    assert len(table.config.route_speeds) >= 1, "then stop-and-go: at least two searches"
    request = PlanRequest("r1", "g0_0", "g29_0", 0, max_expansions=100)
    with pytest.raises(NoPlan, match="expansion budget") as failed:
        table.plan(request)
    # One route search and its timing, each stopped at the budget (before: 564, every route
    # speed's searches spending it again).
    assert 100 < failed.value.expansions <= 2 * 101
    assert table.plan(dataclasses.replace(request, max_expansions=100_000)).nodes[-1] == "g29_0"


def test_a_loaded_robot_keeps_off_rack_nodes_an_unloaded_one_drives_under():
    layout = grid(4, 3, racks={"R1": "g1_1", "R2": "g2_1"})
    table = ReservationTable(ResourceGraph.from_layout(layout))
    racks = frozenset({"g1_1", "g2_1"})
    free = table.plan(PlanRequest("r1", "g0_1", "g3_1", 0))
    assert "g1_1" in free.nodes
    loaded = table.plan(PlanRequest("r1", "g0_1", "g3_1", 0, carrying=True, loaded_forbidden=racks))
    assert not racks & set(loaded.nodes)
    start_on_rack = table.plan(
        PlanRequest(
            "r1",
            "g1_1",
            "g3_2",
            0,
            start_action=pb.STEP_ACTION_LIFT,
            carrying=True,
            loaded_forbidden=racks,
        )
    )
    assert start_on_rack.steps[0].action == pb.STEP_ACTION_LIFT
    assert start_on_rack.steps[0].exit_ms >= LIFT_MS
    assert "g2_1" not in start_on_rack.nodes


def test_a_loaded_robot_may_end_on_a_forbidden_goal_and_the_set_is_shared_not_copied():
    layout = grid(4, 3, racks={"R1": "g1_1", "R2": "g2_1"})
    table = ReservationTable(ResourceGraph.from_layout(layout))
    racks = frozenset({"g1_1", "g2_1", "g3_1"})
    request = PlanRequest("r1", "g0_1", "g3_1", 0, carrying=True, loaded_forbidden=racks)
    plan = table.plan(request)
    assert plan.nodes[-1] == "g3_1"
    assert not {"g1_1", "g2_1"} & set(plan.nodes)
    query = table.query(request)
    assert query.avoid is racks, "one set for every loaded robot, not a copy per request"
    assert query.exempt == {"g0_1", "g3_1"}
    avoided = PlanRequest(
        "r1", "g0_1", "g3_1", 0, carrying=True, loaded_forbidden=racks, avoid=frozenset({"g3_1"})
    )
    assert "g3_1" not in table.query(avoided).exempt, "an avoided goal stays avoided"


def _loaded_robot_reading_racks_live() -> tuple[ReservationTable, set[str], PlanRequest]:
    """A table, the racks in it (none yet), and a loaded robot's request reading them."""
    table = ReservationTable(ResourceGraph.from_layout(grid(4, 3, racks={"R1": "g1_1"})))
    racks: set[str] = set()
    request = PlanRequest(
        "r1", "g0_1", "g3_1", 0, carrying=True, loaded_forbidden=lambda: frozenset(racks)
    )
    return table, racks, request


def test_a_loaded_robots_request_given_a_function_reads_the_racks_each_time_it_is_planned():
    table, racks, request = _loaded_robot_reading_racks_live()
    first = table.submit(request)
    assert "g1_1" in first.nodes, "no rack in the way yet: straight through"
    racks.add("g1_1")  # a rack set down there since
    again = table.replan("r1")
    assert "g1_1" not in again.nodes
    assert again.request.loaded_forbidden is request.loaded_forbidden
    unloaded = dataclasses.replace(request, carrying=False)
    assert "g1_1" not in table.query(unloaded).avoid, "only a loaded robot keeps off racks"


def test_a_plans_free_optimum_read_later_sees_the_racks_then_not_the_set_of_its_query():
    # The optimum's search was kept as a closure over the plan's query, and with it the rack
    # nodes of the plan's time: each plan kept in the table held a set of its own.
    table, racks, loaded = _loaded_robot_reading_racks_live()
    plan = table.plan(loaded)
    straight = table.plan(PlanRequest("r2", "g0_1", "g3_1", 0)).free_optimum_ms
    racks.add("g1_1")
    assert plan.free_optimum_ms > straight, "searched when read, around the rack set down since"


def test_a_slow_zone_makes_the_robot_crawl_through_it_only_while_it_lasts():
    table = corridor_table()
    zone = ["a3|a4", "a4", "a4|a5"]
    fast = table.plan(PlanRequest("r1", "a0", "a8", 0))
    for resource in zone:
        table.slow_zone("human:h1", resource, 0, 60_000)
    slow = table.plan(PlanRequest("r1", "a0", "a8", 0))
    lane_ms = {s.resource: s.exit_ms - s.enter_ms for s in slow.steps}
    assert lane_ms["a3|a4"] >= 2000 and lane_ms["a4|a5"] >= 2000  # at most 0.5 m/s
    assert slow.arrival_ms > fast.arrival_ms
    assert slow.free_optimum_ms == fast.free_optimum_ms
    later = table.plan(PlanRequest("r1", "a0", "a8", 70_000))
    assert later.cost_ms == fast.cost_ms
    table.release("human:h1")
    per_request = table.plan(
        PlanRequest("r1", "a0", "a8", 0, slow={r: ((0, 60_000),) for r in zone})
    )
    assert step_tuples(per_request) == step_tuples(slow)


def test_a_plan_can_start_on_the_lane_the_robot_is_driving_along():
    table = corridor_table()
    plan = table.plan(PlanRequest("r1", "a0|a1", "a4", 1000, heading_to="a1"))
    assert plan.steps[0].resource == "a0|a1" and plan.steps[1].resource == "a1"
    assert shape_problems(plan.steps, table.graph, "a0|a1", 1000, heading_to="a1") == []
    with pytest.raises(ValueError, match="not an end"):
        table.plan(PlanRequest("r1", "a0|a1", "a4", 1000, heading_to="a5"))


def _kept_ahead(table: ReservationTable) -> tuple[PlanRequest, tuple]:
    """r1's plan a0 -> a8, reserved, and a request planning it again to a3 that keeps its
    steps up to a2 and searches on from the lane a2|a3."""
    first = table.plan_and_reserve("r1", "a0", "a8", 0, repair=False)
    lane = next(i for i, s in enumerate(first.steps) if s.resource == "a2|a3")
    prefix = first.steps[:lane]
    request = PlanRequest(
        "r1", "a2|a3", "a3", first.steps[lane].enter_ms, heading_to="a3", prefix=prefix
    )
    return request, prefix


def test_a_plan_keeps_the_steps_it_is_committed_to_and_searches_on_from_their_end():
    table = corridor_table()
    request, prefix = _kept_ahead(table)
    plan = table.submit(request, repair=False)
    assert plan.steps[: len(prefix)] == prefix
    rest = plan.steps[len(prefix) :]
    assert rest[0].resource == "a2|a3" and rest[0].enter_ms == request.start_ms
    assert shape_problems(plan.steps, table.graph, "a0", 0) == []
    assert plan.steps[-1].resource == "a3"
    assert table.plans["r1"] is plan
    assert table.steps_free("r2", prefix) is False  # reserved for r1


def test_kept_steps_that_are_no_longer_free_give_no_plan_and_bad_ones_an_error():
    table = corridor_table()
    request, prefix = _kept_ahead(table)
    table.block("human:h1", "a1", prefix[2].enter_ms, prefix[2].exit_ms + 1)
    with pytest.raises(NoPlan, match="committed"):
        table.submit(request, repair=False)
    assert table.plans["r1"].request.goal == "a8"  # the old plan is kept
    table.release("human:h1")
    with pytest.raises(ValueError, match="not start_ms"):
        table.plan(dataclasses.replace(request, start_ms=request.start_ms + 1))
    with pytest.raises(ValueError, match="ends on"):
        table.plan(dataclasses.replace(request, prefix=prefix[:-2]))
    with pytest.raises(ValueError, match="does not follow"):
        gap = dataclasses.replace(prefix[1], enter_ms=prefix[1].enter_ms - 1)
        table.plan(dataclasses.replace(request, prefix=(prefix[0], gap, *prefix[2:])))
    # Planned again from where the kept steps begin (the repair's victims are).
    again = request.without_prefix(now_ms=0)
    assert (again.start, again.heading_to, again.start_ms, again.prefix) == ("a0", None, 0, ())


def test_a_plan_can_keep_a_robot_s_lane_and_start_from_the_node_it_stops_at():
    """A late robot the simulator will stop at the node ahead: the plan keeps its lane,
    starts on that node when the robot reaches it, and leaves it no earlier than
    ``depart_ms``, when the plan will have reached the robot."""
    table = corridor_table()
    first = table.plan_and_reserve("r1", "a0", "a8", 0, repair=False)
    lane = next(i for i, s in enumerate(first.steps) if s.resource == "a2|a3")
    prefix = first.steps[: lane + 1]
    arrival = prefix[-1].exit_ms
    request = PlanRequest("r1", "a3", "a6", arrival, prefix=prefix, depart_ms=arrival + 2_000)
    plan = table.submit(request, repair=False)
    assert plan.steps[: len(prefix)] == prefix
    stop = plan.steps[len(prefix)]
    assert (stop.resource, stop.enter_ms) == ("a3", arrival)
    assert stop.exit_ms >= arrival + 2_000
    assert shape_problems(plan.steps, table.graph, "a0", 0) == []
    assert plan.steps[-1].resource == "a6"
    with pytest.raises(ValueError, match="ends on a lane into it"):
        table.plan(dataclasses.replace(request, start="a4"))
    # Planned again from where the kept steps begin: a0, standing.
    again = request.without_prefix(now_ms=0)
    assert (again.start, again.heading_to, again.prefix) == ("a0", None, ())
    on_lane = dataclasses.replace(request, prefix=prefix[lane:]).without_prefix(now_ms=0)
    assert (on_lane.start, on_lane.heading_to) == ("a2|a3", "a3")


def test_to_timed_plan_copies_steps_and_ids():
    table = corridor_table()
    plan = table.plan(PlanRequest("r1", "a0", "a2", 0, goal_action=pb.STEP_ACTION_LIFT))
    message = to_timed_plan(plan, plan_id="p1", job_id="o-1", created_ms=5)
    assert (message.plan_id, message.robot_id, message.job_id) == ("p1", "r1", "o-1")
    assert message.created_ms == 5
    assert [(s.resource, s.enter_ms, s.exit_ms, s.action) for s in message.steps] == step_tuples(
        plan
    )
    assert message.steps[-1].action == pb.STEP_ACTION_LIFT
    assert message.steps[-1].exit_ms - message.steps[-1].enter_ms == LIFT_MS + 10_000


# ------------------------------------------------------------------ the warehouse extension


def blocking_parker(table: ReservationTable) -> None:
    """r1 comes out of the side lane b3 at 2 s to park on a3 for a minute, right across the
    corridor a0..a9 (no way round)."""
    table.plan_and_reserve("r1", "b3", "a3", 2000, goal_hold_ms=60_000, repair=False)


def test_repair_replans_the_robot_in_the_way_when_the_total_drops():
    table = corridor_table(margin_ms=500)
    blocking_parker(table)
    parker_before = table.plans["r1"]
    plain = table.plan(PlanRequest("r2", "a0", "a9", 0))
    assert plain.cost_ms > 60_000  # waits for the parked robot
    plan = table.plan_and_reserve("r2", "a0", "a9", 0)
    assert plan.cost_ms == plan.free_optimum_ms  # straight through
    parker = table.plans["r1"]
    assert parker is not parker_before and parker.arrival_ms > parker_before.arrival_ms
    assert plan.arrival_ms + parker.arrival_ms < plain.arrival_ms + parker_before.arrival_ms
    plans = {o: p.steps for o, p in table.plans.items()}
    assert overlaps(plans, table.graph, 500) == []


def test_the_repair_budget_is_counted_in_states_not_seconds():
    """A repair gets so many expanded states, whatever the machine's speed or load (a
    wall-clock budget made lockstep runs differ from one run to the next under load)."""
    outcomes = []
    for budget in (1, 4_000):
        table = corridor_table(margin_ms=500, repair_expansions=budget)
        blocking_parker(table)
        plan = table.plan_and_reserve("r2", "a0", "a9", 0)
        outcomes.append(plan.cost_ms == plan.free_optimum_ms)
    # One state is not enough to replan anyone: r2 waits for the parked robot. The default
    # budget replans the parker out of the way, as in the test above.
    assert outcomes == [False, True]


def test_repair_never_moves_protected_or_moving_robots():
    table = corridor_table(margin_ms=500)
    blocking_parker(table)
    parker = table.plans["r1"]
    plan = table.plan_and_reserve("r2", "a0", "a9", 0, protected={"r1"})
    assert table.plans["r1"] is parker and plan.cost_ms > 60_000
    table.release("r2")
    departure = parker.steps[1].enter_ms
    plan = table.plan_and_reserve("r2", "a0", "a9", 0, now_ms=departure)
    assert table.plans["r1"] is parker  # already under way at now_ms


def test_repair_rolls_back_when_nobody_gains():
    table = corridor_table(margin_ms=500)
    table.plan_and_reserve("r1", "a0", "a9", 1000, repair=False)
    before = dict(table.plans)
    # r2 must let r1 pass a3 first; if r1 went after r2 it would wait for r2's goal hold.
    plain = table.plan(PlanRequest("r2", "b3", "a8", 0))
    assert plain.cost_ms > 1.5 * plain.free_optimum_ms
    plan = table.plan_and_reserve("r2", "b3", "a8", 0)
    assert table.plans["r1"] is before["r1"]
    assert step_tuples(plan) == step_tuples(plain)
    assert overlaps({o: p.steps for o, p in table.plans.items()}, table.graph, 500) == []


def test_a_failed_request_restores_the_previous_reservation():
    table = corridor_table()
    table.park("r2", "a5", 0, FAR)
    parked = table.park("r1", "a0", 0, FAR)
    with pytest.raises(NoPlan, match="not reachable"):
        table.plan_and_reserve("r1", "a0", "h0", 0)  # the human walkway
    assert table.plans["r1"] is parked
    assert table.timelines.entries("r1")


# ------------------------------------------------------------------ driven by the simulator


def run_world(layout: Layout, table: ReservationTable, starts: dict[str, str]) -> tuple[World, int]:
    """Send every plan to a simulated world and run it until the robots are done (but for
    those waiting for a robot parked for good); returns the world and the worst lateness."""
    scenario = Scenario(
        "fleet-test", 1, layout.name, 600, tuple(RobotSpec(r, n) for r, n in starts.items())
    )
    world = World(layout, scenario)
    for owner, plan in table.plans.items():
        message = to_timed_plan(plan, plan_id=f"{owner}-1")
        validate_plan(message, world.graph, starts[owner], None)
        assert world.apply_plan(message)
    end = max((p.arrival_ms for p in table.plans.values() if p.arrival_ms < FAR), default=0)
    late = 0
    while world.t_ms < min(end + 5000, 120_000):
        world.step()
        late = max(late, *(r.delay_ms for r in world.robots.values() if r.has_plan))
    return world, late


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10**6), st.integers(3, 6))
def test_simulated_robots_follow_the_plans_without_collisions(seed, robots):
    layout, table, starts = planned_grid(seed, robots)
    world, late = run_world(layout, table, starts)
    assert world.counters.collisions == 0
    assert late < table.config.margin_ms
    assert world.counters.plans_rejected == 0
    for owner, plan in table.plans.items():
        if plan.arrival_ms < FAR:  # not waiting for a robot parked for good
            assert world.robots[owner].resource == plan.steps[-1].resource


@pytest.mark.parametrize("seed", [1, 2])
def test_a_fleet_on_the_default_layout_runs_without_collisions_and_stays_on_time(seed):
    layout = load_layout("default")
    table = ReservationTable(ResourceGraph.from_layout(layout))
    rng = random.Random(seed)
    picks = rng.sample(sorted(layout.nodes), 50)
    starts = {f"r{i:02d}": node for i, node in enumerate(picks[:25])}
    for rid, node in starts.items():
        table.park(rid, node, 0, FAR)
    for (rid, node), goal in zip(starts.items(), picks[25:], strict=True):
        table.plan_and_reserve(rid, node, goal, 0, goal_hold_ms=FAR)
    world, late = run_world(layout, table, starts)
    assert world.counters.collisions == 0
    assert late < table.config.margin_ms  # lateness stays inside the clearance margin
    done = [o for o, p in table.plans.items() if p.arrival_ms < FAR]
    assert len(done) >= 20
    assert all(world.robots[o].resource == table.plans[o].request.goal for o in done)


def test_a_loaded_robot_lifts_carries_round_racks_and_sets_down():
    layout = grid(4, 3, racks={"R1": "g0_1", "R2": "g2_1"})
    graph = ResourceGraph.from_layout(layout)
    table = ReservationTable(graph)
    table.park("r2", "g3_0", 0, FAR)
    table.plan_and_reserve(
        "r1",
        "g0_1",
        "g3_1",
        0,
        start_action=pb.STEP_ACTION_LIFT,
        goal_action=pb.STEP_ACTION_SET_DOWN,
        goal_hold_ms=FAR,
        carrying=True,
        loaded_forbidden={"g2_1"},
    )
    table.plan_and_reserve("r2", "g3_0", "g1_2", 0, goal_hold_ms=FAR)
    world, _ = run_world(layout, table, {"r1": "g0_1", "r2": "g3_0"})
    assert world.rack_at.get("g3_1") == "R1"
    assert world.counters.rack_violations == 0 and world.counters.collisions == 0


def test_a_robot_stopped_mid_lane_is_replanned_from_the_lane():
    layout = corridor()
    graph = ResourceGraph.from_layout(layout)
    table = ReservationTable(graph)
    world = World(layout, Scenario("mid-lane", 1, "corridor", 60, (RobotSpec("r1", "a0"),)))
    first = table.plan_and_reserve("r1", "a0", "a7", 0, goal_hold_ms=FAR)
    world.apply_plan(to_timed_plan(first, plan_id="p1"))
    while world.t_ms < 1500:
        world.step()
    world.stop_all_robots()
    while world.t_ms < 3000:
        world.step()
    robot = world.robots["r1"]
    assert robot.resource == lane_id("a0", "a1")
    again = table.replan("r1", start=robot.resource, heading_to="a1", start_ms=world.t_ms)
    assert again.request.goal == "a7"
    assert world.apply_plan(to_timed_plan(again, plan_id="p2"))
    while world.t_ms < again.arrival_ms + 1000:
        world.step()
    assert robot.resource == "a7"


def test_the_free_timing_cache_is_bounded_and_keeps_the_recent_requests(monkeypatch):
    import services.fleet.planner as planner_module

    monkeypatch.setattr(planner_module, "_FREE_CACHE_SIZE", 3)
    table = corridor_table()
    requests = [PlanRequest("r1", "a0", goal, 1000) for goal in ("a1", "a2", "a3", "a4")]
    first = table.plan(requests[0]).free_optimum_ms
    for request in requests[1:3]:
        table.plan(request).free_optimum_ms  # noqa: B018 (searched when read)
    table.plan(requests[0]).free_optimum_ms  # noqa: B018 (used again: now the most recent)
    table.plan(requests[3]).free_optimum_ms  # noqa: B018 (one too many: a2, the oldest, goes)
    goals = [key[2] for key in table._free]
    assert goals == ["a3", "a1", "a4"]
    assert table.plan(requests[0]).free_optimum_ms == first


def test_the_free_optimum_is_searched_only_when_its_lower_bound_cannot_decide():
    table = corridor_table()
    request = PlanRequest("r1", "a0", "a4", 1000)
    plan = table.plan(request)
    assert not table._free  # not searched yet
    bound = plan.free_optimum.lower_bound_ms
    assert 0 < bound <= plan.free_optimum_ms
    assert table._free  # searched when read
    assert bound < plan.cost_ms == plan.free_optimum_ms  # an empty corridor: accelerating
    lazy = table.plan(request)
    table._free.clear()
    assert not lazy.costs_over(1.5)  # the bound alone tells
    assert not table._free
    assert not lazy.costs_over(1.0)  # above the bound: searched to tell
    assert table._free
    assert lazy.costs_over(0.99)


def test_a_lower_bound_of_the_free_optimum_holds_on_a_grid_with_a_mid_lane_start():
    """Against the searched optimum, from nodes and from mid-lane (either way)."""
    layout = grid(6, 4)
    table = ReservationTable(ResourceGraph.from_layout(layout))
    nodes = sorted(layout.nodes)
    lane = sorted(table.graph.ends)[3]
    requests = [PlanRequest("r1", start, goal, 500) for start in nodes[:6] for goal in nodes[-6:]]
    requests += [
        PlanRequest("r1", lane, goal, 0, heading_to=end)
        for end in table.graph.ends[lane]
        for goal in nodes
        if goal != end
    ]
    gaps = []
    for request in requests:
        plan = table.plan(request)
        gaps.append(plan.free_optimum_ms - plan.free_optimum.lower_bound_ms)
        assert gaps[-1] >= 0, request
    assert min(gaps) <= 5  # and tight: straight runs from rest to rest


def test_the_free_timing_cache_also_bounds_the_avoided_nodes_it_holds(monkeypatch):
    import services.fleet.planner as planner_module

    monkeypatch.setattr(planner_module, "_FREE_CACHE_NODES", 5)
    table = corridor_table()
    for goal in ("a2", "a3", "a4"):  # each avoids 2 nodes: the third pushes the first out
        request = PlanRequest("r1", "a0", goal, 1000, avoid=frozenset({"b1", "b2"}))
        table.plan(request).free_optimum_ms  # noqa: B018 (searched when read)
        assert table._free_nodes == sum(len(entry[2].avoid) for entry in table._free.values())
        assert table._free_nodes <= 5
    assert [key[2] for key in table._free] == ["a3", "a4"]


def test_lanes_of_one_length_share_their_lane_options_at_every_speed():
    """Interned per length: each speed's tables were 60 MB on the MovingAI map, now 21."""
    model = MotionModel(ResourceGraph.from_layout(grid(4, 3)))
    for factor in (0.8, 0.55, None):
        lane_times = model.lane_times(factor)
        by_length = defaultdict(set)
        for lane, length in model.lengths.items():
            by_length[round(length, 9)].add(id(lane_times.options[lane]))
            assert lane_times.single[lane] == ((lane_times.options[lane][0][0], False),)
        assert all(len(ids) == 1 for ids in by_length.values())


def test_prepare_builds_the_route_tables_a_search_would_build_on_first_use():
    model = MotionModel(ResourceGraph.from_layout(grid(4, 3)))
    model.prepare((0.8, None))
    built = model.lane_times(0.8)
    assert model.adjacency(built) is model.adjacency(model.lane_times(0.8))
    assert model.lane_times(None) is model.lane_times(None)
    fresh = MotionModel(ResourceGraph.from_layout(grid(4, 3)))
    assert model.adjacency(built) == fresh.adjacency(fresh.lane_times(0.8))


def test_the_start_is_exempt_from_avoid_on_a_node_and_on_a_lane():
    table = corridor_table()
    on_lane = table.plan(
        PlanRequest("r1", "a0|a1", "a4", 1000, heading_to="a1", avoid=frozenset({"a0|a1"}))
    )
    assert on_lane.nodes[-1] == "a4"
    on_node = table.plan(PlanRequest("r1", "a1", "a4", 1000, avoid=frozenset({"a1"})))
    assert on_node.nodes[0] == "a1" and on_node.nodes[-1] == "a4"
    with pytest.raises(NoPlan):
        table.plan(PlanRequest("r1", "a1", "a4", 1000, avoid=frozenset({"a2|a3"})))

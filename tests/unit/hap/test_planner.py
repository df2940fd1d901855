"""The human-aware planner with a real fleet manager and the simulated world (no bus)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.layout import Lane, Layout, Node, NodeKind, Rack, Station, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph
from services.fleet.manager import FleetManager
from services.hap.planner import (
    SAFETY_RELEASE_MARGIN_M,
    HapConfig,
    HumanAwarePlanner,
    HumanGeometry,
    HumanTrack,
    longest_common_segment,
    velocity_windows,
)
from services.sim.scenario import AssignmentSpec, HumanSpec, generate_scenario
from services.sim.world import SimConfig, World
from tests.unit.sim.corridor import corridor, scenario


class DirectFleet:
    """The fleet manager answering requests in-process, as its service does between ticks."""

    def __init__(self, manager: FleetManager, world: World) -> None:
        self.manager, self.world, self.down = manager, world, False

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        if self.down:
            raise TimeoutError("no reply")
        self.manager.observe(self.world.robot_states(), [])
        reply = self.manager.handle(request)
        out = self.manager.flush()  # published before the reply, applied before the next step
        for command in out.commands:
            self.world.apply_command(command)
        for plan in out.plans:
            assert self.world.apply_plan(plan), plan
        return reply


class Stack:
    """World + fleet + hap stepped in the services' lockstep order."""

    def __init__(self, layout, sc, mode="phir", interrupt="all"):
        self.world = World(layout, sc, SimConfig(human_plans="hap"))
        self.fleet = FleetManager(layout, graph=self.world.graph)
        self.fleet.sync_world(self.world.snapshot())
        self.client = DirectFleet(self.fleet, self.world)
        self.hap = HumanAwarePlanner(
            layout, self.client, HapConfig(mode=mode, interrupt=interrupt), graph=self.world.graph
        )
        self.events: list[pb.Event] = []
        self.instructions: list[pb.HumanInstruction] = []
        self.hap_events: list[pb.Event] = []

    def until(self, t_ms: int) -> None:
        world = self.world
        while world.t_ms < t_ms:
            self.fleet.observe(world.robot_states(), self.events)
            out = self.fleet.step(world.t_ms)
            for command in out.commands:
                world.apply_command(command)
            for plan in out.plans:
                assert world.apply_plan(plan)
            self.hap.observe(world.human_states(), world.robot_states())
            hap_out = self.hap.step(world.t_ms)
            self.instructions += hap_out.instructions
            self.hap_events += hap_out.events
            for instruction in hap_out.instructions:
                world.apply_instruction(instruction)
            step = world.step()
            self.events = step.events
            for order in step.orders:
                self.fleet.add_order(order)
            for assignment in step.assignments:
                self.hap.assign(assignment)


def test_longest_common_segment():
    assert longest_common_segment([list("abcdef"), list("xbcdy"), list("bcdz")]) == list("bcd")
    assert longest_common_segment([list("abc"), list("xyz")]) == []
    assert longest_common_segment([list("abcd")]) == list("abcd")
    assert longest_common_segment([list("abxcd"), list("cdab")]) == list("ab")


def _longest_common_segment_by_search(paths):
    """The definition, searched: every run of the first path, longest first per start."""
    first, others, best = list(paths[0]), [list(p) for p in paths[1:]], []
    for i in range(len(first)):
        for j in range(len(first), i + len(best), -1):
            run = first[i:j]
            if all(
                any(p[k : k + len(run)] == run for k in range(len(p) - len(run) + 1))
                for p in others
            ):
                best = run
                break
    return best


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.sampled_from("abcdef"), max_size=12), min_size=1, max_size=4))
def test_longest_common_segment_matches_the_search_it_replaced(paths):
    """Nodes may repeat (a path that loops back): the recurrence keeps every occurrence."""
    assert longest_common_segment(paths) == _longest_common_segment_by_search(paths)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 40), st.floats(-5, 15)), max_size=20),
    st.sampled_from([0.5, 1.0, 2.0, 3.0]),
)
def test_human_nodes_near_match_a_full_scan(points, radius):
    """Grid points on the boundary included: strictly closer than the radius, as a scan."""
    layout = load_layout("default")
    geometry = _default_geometry(layout)
    points += [(layout.nodes[n].x + radius, layout.nodes[n].y) for n in layout.human_nodes[:5]]
    expected = {
        n
        for n in layout.human_nodes
        for x, y in points
        if np.hypot(layout.nodes[n].x - x, layout.nodes[n].y - y) < radius
    }
    assert geometry.human_nodes_near(points, radius) == expected


_INDEXED: dict[str, HumanGeometry] = {}


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 40), st.floats(-5, 15)), min_size=1, max_size=10),
    st.sampled_from([0.5, 1.0, 2.0, 3.0]),
)
def test_resources_near_from_the_midpoint_index_match_the_full_scan(points, radius):
    """The index of a large map (forced on here) gives the scan's resources, in its order,
    boundary cases included (points a radius away from a node or a lane's end)."""
    layout = load_layout("default")
    scan = _default_geometry(layout)
    if "indexed" not in _INDEXED:
        import services.hap.planner as hap_planner

        saved = hap_planner._INDEXED_RESOURCES
        hap_planner._INDEXED_RESOURCES = 0
        try:
            _INDEXED["indexed"] = HumanGeometry(layout, ResourceGraph.from_layout(layout))
        finally:
            hap_planner._INDEXED_RESOURCES = saved
    indexed = _INDEXED["indexed"]
    assert indexed._mid_tree is not None and scan._mid_tree is None
    points += [(scan.p[k][0] + radius, scan.p[k][1]) for k in range(0, len(scan.p), 97)]
    for x, y in points:
        assert indexed.resources_near(x, y, radius) == scan.resources_near(x, y, radius)


@pytest.mark.parametrize(
    ("interrupt", "path", "expected"),
    [
        ("near", None, ["at_goal", "beside", "halfway"]),  # the straight line to the goal
        ("near", ["p0", "p1"], ["beside", "on_path"]),  # the path, when there is one
        ("local", None, ["beside"]),
        ("local", ["p0", "p1"], ["beside"]),
    ],
)
def test_the_robots_interrupted_near_a_worker(interrupt, path, expected):
    """``near``: within 8 m of the worker or of their path (or straight line to the goal);
    ``local``: within 8 m of the worker only (the rest meet the worker's windows)."""
    layout = load_layout("default")
    hap = HumanAwarePlanner(
        layout, None, HapConfig(interrupt=interrupt), graph=ResourceGraph.from_layout(layout)
    )
    goal = min(layout.human_nodes, key=lambda n: (-layout.nodes[n].x, n))  # far to the east
    gx, gy = layout.nodes[goal].x, layout.nodes[goal].y
    track = HumanTrack("w1", x=gx - 40.0, y=gy, goal=goal)
    places = {
        "beside": (track.x + 3.0, gy),
        "halfway": (gx - 20.0, gy + 7.0),
        "at_goal": (gx, gy - 2.0),
        "on_path": (track.x + 3.0, gy + 20.0),
        "far": (gx - 20.0, gy + 30.0),
    }
    hap.robots = {
        rid: pb.RobotState(id=rid, pose=pb.Pose2D(x=x, y=y)) for rid, (x, y) in places.items()
    }
    if path is not None:  # a path north, off the straight line
        layout = dataclasses.replace(
            layout,
            nodes={
                **layout.nodes,
                "p0": Node("p0", track.x, gy + 10.0, NodeKind.ROAD),
                "p1": Node("p1", track.x, gy + 20.0, NodeKind.ROAD),
            },
        )
        hap.layout = layout
    assert hap._robots_near(track, path) == expected


_GEOMETRY: dict[str, HumanGeometry] = {}


def _default_geometry(layout):
    if "default" not in _GEOMETRY:
        _GEOMETRY["default"] = HumanGeometry(layout, ResourceGraph.from_layout(layout))
    return _GEOMETRY["default"]


def test_velocity_windows_follow_fast_entry_and_slow_exit():
    layout = corridor(human_y=4.0)
    geometry = HumanGeometry(layout, World(layout, scenario({})).graph)
    # The walkway h0..h9 lies 4 m from the robot corridor: region 2 (2 m) touches nothing.
    assert (
        velocity_windows(geometry, [f"h{i}" for i in range(10)], 0.0, 4.0, 0, 0.8, 1.4, 60_000)
        == []
    )
    near = corridor(human_y=1.5)
    geometry = HumanGeometry(near, World(near, scenario({})).graph)
    windows = {
        w.resource: (w.enter_ms, w.exit_ms)
        for w in velocity_windows(
            geometry, [f"h{i}" for i in range(10)], 0.0, 1.5, 1000, 0.8, 1.4, 60_000
        )
    }
    # a8 lies within region 2 (2 m) of h7, h8 and h9 (1.5 m below h8), 7 to 9 m along the
    # walk: blocked from (7 - 2) / 1.4 s at the fastest to (9 + 2) / 0.8 s at the slowest.
    start, end = windows["a8"]
    assert start == pytest.approx(1000 + 5 / 1.4 * 1000, abs=2)
    assert end == pytest.approx(1000 + 11 / 0.8 * 1000, abs=2)
    # The horizon bounds the windows.
    short = velocity_windows(geometry, [f"h{i}" for i in range(10)], 0.0, 1.5, 1000, 0.8, 1.4, 3000)
    assert max(w.exit_ms for w in short) <= 4000
    assert "a8" not in {w.resource for w in short}


def test_a_human_plan_makes_the_robots_yield_and_no_encounter_happens():
    layout = load_layout("default")
    base = generate_scenario(layout, 21, robots=12, humans=1, duration_s=300)
    sc = type(base)(
        name="t",
        seed=21,
        layout="default",
        duration_s=300,
        robots=base.robots,
        orders=base.orders,
        humans=base.humans,
        deviations=(),
    )
    stack = Stack(layout, sc)
    stack.until(200_000)
    counters = stack.world.counters
    follows = [i for i in stack.instructions if i.kind == pb.INSTRUCTION_KIND_FOLLOW]
    assert follows, "the worker got plans"
    assert counters.human_deliveries >= 2
    assert counters.robot_deliveries >= 5
    assert counters.collisions == 0
    assert counters.encounters <= 1, "robots keep out of the planned worker's way"
    replans = [e.human_replan for e in stack.hap_events]
    assert {r.cause for r in replans} >= {pb.REPLAN_CAUSE_HUMAN_PLAN}
    assert all(r.mode == "phir" for r in replans)


def shared_aisle() -> Layout:
    """A 20 m aisle e0..e19 that robots and the worker share, a side branch f1..f4 going
    south from e14, chargers at e0/e1 (robots) and the worker's task at e19."""
    nodes = {f"e{i}": Node(f"e{i}", float(i), 0.0, NodeKind.ROAD) for i in range(20)}
    nodes["e0"] = Node("e0", 0.0, 0.0, NodeKind.CHARGER)
    nodes["e1"] = Node("e1", 1.0, 0.0, NodeKind.CHARGER)
    nodes["e5"] = Node("e5", 5.0, 0.0, NodeKind.STORAGE)
    nodes["e8"] = Node("e8", 8.0, 0.0, NodeKind.STATION)
    nodes.update({f"f{i}": Node(f"f{i}", 14.0, -float(i), NodeKind.ROAD) for i in range(1, 5)})
    lanes = [Lane(f"e{i}", f"e{i + 1}") for i in range(19)]
    lanes += [Lane("e14", "f1"), *(Lane(f"f{i}", f"f{i + 1}") for i in range(1, 4))]
    return Layout(
        name="aisle",
        nodes=nodes,
        lanes=tuple(lanes),
        racks={"R1": Rack("R1", "e5", ("S",))},
        stations={"S1": Station("S1", "e8", (), 2.0)},
        chargers=("e0", "e1"),
        entries=(),
        human_nodes=tuple(f"e{i}" for i in range(2, 20)),
        human_edges=tuple((f"e{i}", f"e{i + 1}") for i in range(2, 19)),
        human_goals=("e2", "e19"),
    )


def test_the_evasive_manoeuvre_moves_a_robot_off_the_aisle_the_human_needs():
    layout = shared_aisle()
    sc = scenario(
        {"r1": "e14"},
        humans=(HumanSpec("w1", "e2", (AssignmentSpec("go", "maintenance", "e19", 5.0),)),),
    )
    stack = Stack(layout, sc)
    stack.fleet.decommission("r1")  # it stays parked on e14 until the worker needs the aisle
    stack.fleet.recommission("r1")
    stack.until(60_000)
    kinds = [(e.human_replan.cause, e.human_replan.instruction) for e in stack.hap_events]
    assert (pb.REPLAN_CAUSE_EVASION, pb.INSTRUCTION_KIND_FOLLOW) in kinds
    assert stack.world.counters.human_deliveries == 1
    assert stack.world.counters.collisions == 0
    assert stack.world.counters.encounters == 0


def test_when_the_fleet_does_not_answer_the_worker_is_told_to_stop():
    layout = load_layout("default")
    base = generate_scenario(layout, 4, robots=4, humans=1, duration_s=60)
    stack = Stack(layout, base)
    stack.client.down = True
    stack.until(3_000)
    stops = [i for i in stack.instructions if i.kind == pb.INSTRUCTION_KIND_STOP]
    assert stops and "does not answer" in stops[0].reason
    assert stack.hap.fleet_failures >= 1


def test_a_worker_left_without_a_plan_is_planned_again():
    """E.g. a deviating worker who accepted a plan to where they were going and got there:
    they stand waiting, and the planner, which still thinks they follow, plans their task."""
    layout = load_layout("default")
    base = generate_scenario(layout, 4, robots=4, humans=1, duration_s=120)
    stack = Stack(layout, base)
    stack.until(2_000)
    human = base.humans[0].id
    follows = [i for i in stack.instructions if i.kind == pb.INSTRUCTION_KIND_FOLLOW]
    assert follows and stack.hap.humans[human].phase == "following"
    stack.world.apply_instruction(
        pb.HumanInstruction(human_id=human, kind=pb.INSTRUCTION_KIND_WAIT, reason="test")
    )
    stack.until(stack.world.t_ms + 100)
    assert stack.world.humans[human].activity == pb.HUMAN_ACTIVITY_WAITING
    stack.until(stack.world.t_ms + 6_000)
    again = [i for i in stack.instructions if i.kind == pb.INSTRUCTION_KIND_FOLLOW]
    assert len(again) > len(follows), "the waiting worker got a new plan"
    assert stack.world.humans[human].activity != pb.HUMAN_ACTIVITY_WAITING


def test_failed_attempts_back_off_so_the_robots_can_move_in_between():
    layout = load_layout("default")
    hap = HumanAwarePlanner(layout, DirectFleet(None, None), HapConfig())  # type: ignore[arg-type]
    track = HumanTrack("w1")
    waits = [hap._backoff(track) for _ in range(6)]
    assert waits == [3_000, 6_000, 12_000, 24_000, 24_000, 24_000]


class ScriptedFleet:
    """A fleet client answering from a script: records requests, replies ok unless told."""

    def __init__(self, evade_ok: bool = True) -> None:
        self.requests: list[pb.FleetRequest] = []
        self.evade_ok = evade_ok

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        self.requests.append(request)
        kind = request.WhichOneof("kind")
        if kind == "evade" and not self.evade_ok:
            return pb.FleetReply(request_id=request.request_id, ok=False, failed=["r1"])
        stopped = ["r1"] if kind == "interrupt" else []
        return pb.FleetReply(request_id=request.request_id, ok=True, robot_ids=stopped)


def _states(
    worker_at: tuple[float, float],
    robot_at: tuple[float, float] | None,
    motion: int = pb.MOTION_STATE_UNSPECIFIED,
) -> tuple[pb.HumanStates, pb.RobotStates]:
    """Worker w1 waiting at ``worker_at``; robot r1 standing at ``robot_at`` (if any)."""
    humans = pb.HumanStates(sim_ms=0)
    worker = humans.humans.add(id="w1", activity=pb.HUMAN_ACTIVITY_WAITING)
    worker.pose.x, worker.pose.y = worker_at
    robots = pb.RobotStates(sim_ms=0)
    if robot_at is not None:
        robot = robots.robots.add(id="r1", speed=0.0, motion=motion)  # type: ignore[arg-type]
        robot.pose.x, robot.pose.y = robot_at
    return humans, robots


def _corridor_worker(
    fleet: ScriptedFleet,
    robot_at: tuple[float, float] | None,
    target: str,
    human_y: float = 4.0,
    config: HapConfig | None = None,
):
    layout = corridor(human_y=human_y)
    hap = HumanAwarePlanner(layout, fleet, config or HapConfig(mode="phir"))
    hap.observe(*_states((0.0, human_y), robot_at))  # the worker at h0
    hap.assign(pb.HumanAssignment(id="a1", human_id="w1", target=target))
    outputs = [hap.step(t) for t in range(0, 400, 100)]
    return hap, [i for o in outputs for i in o.instructions]


class SilentFleet(ScriptedFleet):
    """A fleet that does not answer the first ``silent[kind]`` requests of a kind (the
    client's timeout), and stops the robots of ``interrupted`` in turn (the last repeated)."""

    def __init__(self, silent: dict[str, int], interrupted: list[list[str]]) -> None:
        super().__init__()
        self.silent, self.interrupted, self.interrupts = dict(silent), interrupted, 0

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        kind = request.WhichOneof("kind") or ""
        if self.silent.get(kind, 0) > 0:
            self.silent[kind] -= 1
            raise TimeoutError(f"no reply to {kind}")
        reply = super().request(request)
        if kind == "interrupt":
            self.interrupts += 1
            stopped = self.interrupted[min(self.interrupts, len(self.interrupted)) - 1]
            reply.ClearField("robot_ids")
            reply.robot_ids.extend(stopped)
        return reply

    def released(self) -> list[list[str]]:
        return [list(r.replan.robot_ids) for r in self.requests if r.HasField("replan")]


def test_robots_held_by_an_attempt_the_fleet_did_not_answer_are_released_by_the_next():
    """The first attempt stopped r1, then the fleet did not answer (the worker stops and
    retries); the retry stops r2: its release names both."""
    fleet = SilentFleet({"human_windows": 1}, [["r1"], ["r2"]])
    hap, instructions = _corridor_worker(fleet, None, target="h9")
    assert instructions[0].kind == pb.INSTRUCTION_KIND_STOP
    assert fleet.released() == []
    for t in range(400, 5_000, 100):
        instructions += hap.step(t).instructions
        if fleet.released():
            break
    assert fleet.interrupts == 2
    assert fleet.released() == [["r1", "r2"]]
    assert instructions[-1].kind == pb.INSTRUCTION_KIND_FOLLOW


def test_a_worker_with_no_walking_path_is_told_to_wait_and_retried_later():
    fleet = ScriptedFleet()
    hap, instructions = _corridor_worker(fleet, None, target="b3")  # not a walkable node
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_WAIT]
    assert "no walking path" in instructions[0].reason
    track = hap.humans["w1"]
    assert track.phase == "waiting" and track.retry_at_ms > hap.now_ms


def test_an_evasion_that_fails_for_a_robot_makes_the_worker_wait():
    fleet = ScriptedFleet(evade_ok=False)
    # A stopped robot on the walkway (its region 2 covers h3..h7): no path around it.
    hap, instructions = _corridor_worker(fleet, (5.0, 4.0), target="h9")
    kinds = [r.WhichOneof("kind") for r in fleet.requests]
    assert "evade" in kinds, kinds
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_WAIT]
    assert "evasion failed for r1" in instructions[0].reason
    assert hap.humans["w1"].phase == "waiting"
    assert kinds[-1] == "replan", "the interrupted robots are released"


def two_walkways() -> Layout:
    """The corridor with a second walkway g0..g9 at y = 8, joined to h0..h9 at both ends."""
    base = corridor()
    nodes = dict(base.nodes)
    nodes.update({f"g{i}": Node(f"g{i}", float(i), 8.0, NodeKind.ROAD) for i in range(10)})
    edges = (*base.human_edges, *((f"g{i}", f"g{i + 1}") for i in range(9)))
    return dataclasses.replace(
        base,
        nodes=nodes,
        human_nodes=(*base.human_nodes, *(f"g{i}" for i in range(10))),
        human_edges=(*edges, ("h0", "g0"), ("h9", "g9")),
    )


class EvasionScript(ScriptedFleet):
    """Evasions answered in turn from ``failures`` (the robots that find no refuge; empty:
    every robot moved), the last answer repeated."""

    def __init__(self, *failures: list[str]) -> None:
        super().__init__()
        self.failures = list(failures)
        self.evasions: list[pb.EvadeHuman] = []

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        if request.WhichOneof("kind") != "evade":
            return super().request(request)
        self.requests.append(request)
        self.evasions.append(request.evade)
        failed = self.failures[min(len(self.evasions), len(self.failures)) - 1]
        return pb.FleetReply(request_id=request.request_id, ok=not failed, failed=failed)


def _two_robot_worker(fleet: ScriptedFleet, evasion: str) -> tuple[HumanAwarePlanner, list]:
    """w1 at h0 to h9; r1 stands on the walkway h (at h5), r2 on the walkway g (at g5): no
    path clear of both, so the planner must evade."""
    hap = HumanAwarePlanner(two_walkways(), fleet, HapConfig(mode="phir", evasion=evasion))
    humans, robots = _states((0.0, 4.0), (5.0, 4.0))
    other = robots.robots.add(id="r2", speed=0.0)
    other.pose.x, other.pose.y = 5.0, 8.0
    hap.observe(humans, robots)
    hap.assign(pb.HumanAssignment(id="a1", human_id="w1", target="h9"))
    return hap, [i for t in range(0, 400, 100) for i in hap.step(t).instructions]


def test_the_papers_evasion_is_all_or_nothing_the_worker_waits_for_any_robot_in_the_way():
    fleet = EvasionScript(["r1"], [])
    _hap, instructions = _two_robot_worker(fleet, "all")
    assert len(fleet.evasions) == 1
    assert fleet.evasions[0].first_failure_only, "no round after it: the first failure tells"
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_WAIT]
    assert "evasion failed for r1" in instructions[0].reason


def test_a_partial_evasion_plans_the_worker_around_the_robots_that_cannot_move():
    fleet = EvasionScript(["r1"], [])  # r1 finds no refuge; for the detour, r2 moves
    hap, instructions = _two_robot_worker(fleet, "partial")
    assert len(fleet.evasions) == 2, "the shortest path past r1, then the detour past r2"
    assert not any(e.first_failure_only for e in fleet.evasions), "rounds left: every failure"
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_FOLLOW]
    follow = instructions[0]
    assert follow.plan.nodes[0] == "h0" and follow.plan.nodes[-1] == "h9"
    assert "g5" in follow.plan.nodes, "past r2, who moved"
    assert not set(follow.plan.nodes) & {f"h{i}" for i in range(3, 8)}, "clear of r1's region 2"
    assert follow.reason.endswith("around r1")
    assert hap.humans["w1"].phase == "following"
    assert [r.WhichOneof("kind") for r in fleet.requests][-1] == "replan", "robots released"


def test_a_partial_evasion_waits_when_no_path_avoids_the_robots_that_cannot_move():
    fleet = EvasionScript(["r1"], ["r2"])  # the detour's evasion fails too: no third path
    hap, instructions = _two_robot_worker(fleet, "partial")
    assert len(fleet.evasions) == 2
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_WAIT]
    assert "evasion failed for r2" in instructions[0].reason
    assert hap.humans["w1"].phase == "waiting"


def test_a_partial_evasion_stops_asking_when_the_same_robots_fail_again():
    fleet = EvasionScript(["r1"], ["r1"])  # the detour's windows still meet r1's plan
    _hap, instructions = _two_robot_worker(fleet, "partial")
    assert len(fleet.evasions) == 2, "no third request for the same detour"
    assert [i.kind for i in instructions] == [pb.INSTRUCTION_KIND_WAIT]


def test_a_worker_told_to_wait_keeps_their_spot_before_the_robots_are_released():
    # A failed evasion takes the worker's windows with it: without new ones, the released
    # robots were planned straight through where the worker stands ("waiting / moving").
    fleet = ScriptedFleet(evade_ok=False)
    # The walkway 1.1 m from the robots' corridor: a0 is within the worker's region 1.
    hap, _instructions = _corridor_worker(fleet, (5.0, 1.1), target="h9", human_y=1.1)
    kinds = [r.WhichOneof("kind") for r in fleet.requests]
    held = kinds.index("human_windows", kinds.index("evade"))
    assert held < len(kinds) - 1 and kinds[-1] == "replan", kinds
    windows = fleet.requests[held].human_windows
    assert windows.human_id == "w1" and windows.windows
    region1 = hap.layout.safety.region1 + SAFETY_RELEASE_MARGIN_M
    here = hap.geometry.resources_near(0.0, 1.1, region1)
    assert "a0" in here and "a1" not in here, "a0 is 1.1 m away, a1 1.5 m"
    assert {w.resource for w in windows.windows} == set(here), "region 1 around the worker"
    horizon = hap.config.horizon_ms
    assert all(w.exit_ms - w.enter_ms == horizon for w in windows.windows), "the whole horizon"


def test_a_waiting_worker_does_not_hold_the_place_a_robot_stands_on():
    # Held, it would trap the robot there: it could not plan its way out, and every evasion
    # failed for it while the worker waited for it to go.
    fleet = ScriptedFleet(evade_ok=False)
    hap, _instructions = _corridor_worker(fleet, (5.0, 1.1), target="h9", human_y=1.1)
    track = hap.humans["w1"]
    robot = hap.robots["r1"]
    robot.pose.x, robot.pose.y, robot.node = 0.0, 0.0, "a0"  # a0: within the held spot
    hap._hold_spot(track)
    held = {w.resource for w in fleet.requests[-1].human_windows.windows}
    assert "a0" not in held and "a0|a1" in held
    # On the lane towards a0 it cannot turn back: a0 stays free, the lane it is on too.
    robot.pose.x, robot.node, robot.heading_to = 0.5, "a0|a1", "a0"
    hap._hold_spot(track)
    held = {w.resource for w in fleet.requests[-1].human_windows.windows}
    assert "a0" not in held and "a0|a1" not in held


def test_a_waiting_worker_keeps_their_spot_until_the_retry():
    fleet = ScriptedFleet(evade_ok=False)
    config = HapConfig(mode="phir", refresh_ms=1_000)  # the first retry comes after 3 s
    hap, _instructions = _corridor_worker(fleet, (5.0, 1.1), "h9", human_y=1.1, config=config)
    track = hap.humans["w1"]
    assert track.phase == "waiting"
    sent_at, refresh = track.windows_at_ms, config.refresh_ms
    assert sent_at + refresh < track.retry_at_ms
    before = len(fleet.requests)
    for t in range(hap.now_ms + 100, sent_at + refresh, 100):
        hap.step(t)
    assert len(fleet.requests) == before, "nothing is sent before the refresh is due"
    hap.step(sent_at + refresh)
    refreshed = fleet.requests[before:]
    assert [r.WhichOneof("kind") for r in refreshed] == ["human_windows"]
    assert min(w.enter_ms for w in refreshed[0].human_windows.windows) == sent_at + refresh


def test_a_worker_holding_a_robot_in_its_safety_stop_steps_back_instead_of_waiting():
    # Found in the soak: the robot cannot move while the worker is this close, and the worker
    # was told to wait for it, again and again: both waited for 48 minutes.
    fleet = ScriptedFleet(evade_ok=False)
    hap = HumanAwarePlanner(corridor(), fleet, HapConfig(mode="phir"))
    stop = pb.MOTION_STATE_SAFETY_STOP
    hap.observe(*_states((4.2, 4.0), (5.0, 4.0), stop))  # at h4, 0.8 m: inside region 1
    hap.assign(pb.HumanAssignment(id="a1", human_id="w1", target="h9"))
    track = hap.humans["w1"]

    def steps(start: int, end: int) -> list[pb.HumanInstruction]:
        return [i for t in range(start, end, 100) for i in hap.step(t).instructions]

    first = steps(0, 400)
    assert [i.kind for i in first] == [pb.INSTRUCTION_KIND_WAIT], "a first failure: wait once"
    assert track.phase == "waiting"
    again = steps(400, track.retry_at_ms + 400)
    assert [i.kind for i in again] == [pb.INSTRUCTION_KIND_FOLLOW]
    step_back = again[0]
    assert "step back: r1" in step_back.reason
    assert list(step_back.plan.nodes) == ["h4", "h3"], "the nearest node clear of region 2"
    assert any(r.WhichOneof("kind") == "human_windows" for r in fleet.requests)
    assert track.phase == "following" and track.failures == 1
    # There, the worker waits (backing off) for the released robot to leave, then the task
    # is planned again; the robot no longer held, waiting for it is right.
    hap.observe(*_states((3.0, 4.0), (5.0, 4.0), stop))
    now = hap.now_ms
    assert steps(now + 100, now + 400) == [] and track.phase == "waiting"
    later = steps(now + 400, track.retry_at_ms + 400)
    assert [i.kind for i in later] == [pb.INSTRUCTION_KIND_WAIT]
    assert "evasion failed for r1" in later[0].reason


def test_an_assignment_to_a_place_the_layout_lacks_is_ignored_and_counted():
    fleet = ScriptedFleet()
    hap, _instructions = _corridor_worker(fleet, None, target="h9")
    before = hap.humans["w1"].assignment
    assert not hap.assign(pb.HumanAssignment(id="a2", human_id="w1", target="nowhere"))
    assert not hap.assign(pb.HumanAssignment(id="a3", human_id="ghost", target="nowhere"))
    assert hap.ignored_inputs == 2
    assert hap.humans["w1"].assignment is before and "ghost" not in hap.humans


def test_a_hir_report_with_a_path_through_unknown_nodes_is_ignored_and_counted():
    fleet = ScriptedFleet()
    hap, _instructions = _corridor_worker(fleet, None, target="h9")
    track = hap.humans["w1"]
    assert track.phase == "following"
    plan = list(track.plan_nodes)
    report = pb.HirReport(human_id="w1", deviating=True, mode="phir", sim_ms=hap.now_ms)
    report.paths.add(goal="nowhere", nodes=["h3", "nowhere"], probability=1.0)
    report.paths.add(goal="h9", nodes=["h3", "h4", "nowhere"], probability=0.5)
    hap.on_hir(report)
    assert hap.ignored_inputs == 1
    assert track.plan_nodes == plan and track.last_report is None
    assert hap.step(hap.now_ms + 100).instructions == []  # nothing said because of it


def test_an_assignment_for_a_worker_nobody_has_seen_stops_no_robot():
    fleet = ScriptedFleet()
    hap = HumanAwarePlanner(corridor(), fleet, HapConfig(mode="phir"))
    hap.observe(pb.HumanStates(sim_ms=0), pb.RobotStates(sim_ms=0))
    assert hap.assign(pb.HumanAssignment(id="a1", human_id="ghost", target="h9"))
    outputs = [hap.step(t) for t in range(0, 400, 100)]
    assert fleet.requests == [] and not any(o.instructions for o in outputs)


def test_a_deviation_report_for_a_worker_at_work_on_their_task_is_not_acted_on():
    fleet = ScriptedFleet()
    hap, _instructions = _corridor_worker(fleet, None, target="h9")
    track = hap.humans["w1"]
    plan = list(track.plan_nodes)
    track.activity = pb.HUMAN_ACTIVITY_DWELLING  # e.g. picking beside the rack, off the nodes
    report = pb.HirReport(human_id="w1", deviating=True, mode="phir", sim_ms=hap.now_ms)
    report.paths.add(goal="h9", nodes=["h3", "h4", "h5"], probability=1.0)
    hap.on_hir(report)
    assert track.plan_nodes == plan, "a new plan would start the task over"
    assert hap.step(hap.now_ms + 100).instructions == []

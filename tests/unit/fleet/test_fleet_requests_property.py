"""Random sequences of the human-aware planner's requests against a busy fleet: the fleet
manager answers every one (never raises), and the robots it plans never overlap."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.fleet.manager import FleetManager
from services.sim.scenario import generate_scenario
from services.sim.world import World
from tests.unit.fleet.checker import overlaps

LAYOUT = load_layout("default")
HUMANS = ("w1", "w2", "w3")

# One request: (kind, human index, which robots (by index), window start offset, length,
# how many resources of the chosen robot's plan the windows cover).
requests = st.lists(
    st.tuples(
        st.sampled_from(["evade", "windows", "interrupt", "replan", "clear"]),
        st.integers(0, len(HUMANS) - 1),
        st.lists(st.integers(0, 7), max_size=4, unique=True),
        st.integers(0, 20_000),
        st.integers(1_000, 40_000),
        st.integers(1, 30),
    ),
    min_size=1,
    max_size=8,
)


class Busy:
    """The default warehouse with 8 robots doing jobs, stepped as the services do."""

    def __init__(self) -> None:
        scenario = generate_scenario(LAYOUT, 5, robots=8, humans=0, duration_s=600)
        self.world = World(LAYOUT, scenario)
        self.fleet = FleetManager(LAYOUT, graph=self.world.graph)
        self.fleet.sync_world(self.world.snapshot())
        self.events: list[pb.Event] = []

    def cycles(self, n: int) -> None:
        for _ in range(n):
            self.fleet.observe(self.world.robot_states(), self.events)
            self.apply(self.fleet.step(self.world.t_ms))
            step = self.world.step()
            self.events = step.events
            for order in step.orders:
                self.fleet.add_order(order)

    def apply(self, out) -> None:
        for command in out.commands:
            self.world.apply_command(command)
        for plan in out.plans:
            self.world.apply_plan(plan)

    def windows(self, robot_id: str, offset: int, length: int, count: int) -> list[pb.PlanStep]:
        plan = self.fleet.table.plans.get(robot_id)
        resources = [s.resource for s in plan.steps][:count] if plan else []
        start = self.world.t_ms + offset
        return [pb.PlanStep(resource=r, enter_ms=start, exit_ms=start + length) for r in resources]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequence=requests)
def test_every_request_is_answered_and_robot_plans_never_overlap(sequence):
    run = Busy()
    run.cycles(150)  # 15 s: every robot has a job or is on its way
    robots = sorted(run.fleet.robots)
    for kind, human, picks, offset, length, count in sequence:
        chosen = [robots[i] for i in picks if i < len(robots)]
        windows = run.windows(chosen[0] if chosen else robots[0], offset, length, count)
        human_id = HUMANS[human]
        if kind == "evade":
            request = pb.FleetRequest(
                evade=pb.EvadeHuman(human_id=human_id, windows=windows, robot_ids=chosen)
            )
        elif kind == "windows":
            request = pb.FleetRequest(
                human_windows=pb.HumanWindows(human_id=human_id, windows=windows)
            )
        elif kind == "interrupt":
            request = pb.FleetRequest(
                interrupt=pb.InterruptRobots(robot_ids=chosen, all=not chosen, reason="human")
            )
        elif kind == "replan":
            request = pb.FleetRequest(replan=pb.ReplanRobots(robot_ids=chosen, all_held=True))
        else:
            request = pb.FleetRequest(clear_human=pb.ClearHuman(human_id=human_id))
        run.fleet.observe(run.world.robot_states(), [])
        reply = run.fleet.handle(request)
        assert reply.ok or reply.error, "a failure names its reason"
        run.apply(run.fleet.flush())
        plans = {o: p.steps for o, p in run.fleet.table.plans.items() if o in run.fleet.robots}
        assert not overlaps(plans, run.fleet.graph, 0), kind
        run.cycles(5)
    run.cycles(100)
    assert run.world.counters.collisions == 0

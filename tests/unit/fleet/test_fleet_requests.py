"""The requests the human-aware planner makes of the fleet manager (a real planner, no bus)."""

from __future__ import annotations

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import lane_id
from services.fleet.manager import FleetManager
from services.fleet.planner import NoPlan
from services.sim.world import World
from tests.unit.sim.corridor import corridor, scenario


def setup(robots: dict[str, str]):
    layout = corridor()
    world = World(layout, scenario(robots))
    fleet = FleetManager(layout, graph=world.graph)
    fleet.sync_world(world.snapshot())
    return layout, world, fleet


def cycle(world: World, fleet: FleetManager, n: int = 1) -> list:
    outs = []
    events: list = []
    for _ in range(n):
        fleet.observe(world.robot_states(), events)
        out = fleet.step(world.t_ms)
        for command in out.commands:
            world.apply_command(command)
        for plan in out.plans:
            assert world.apply_plan(plan), plan
        events = world.step().events
        outs.append(out)
    return outs


def windows(resources: list[str], start: int, end: int) -> list[pb.PlanStep]:
    return [pb.PlanStep(resource=r, enter_ms=start, exit_ms=end) for r in resources]


def request(fleet: FleetManager, world: World, **kind) -> pb.FleetReply:
    """A request as the service handles it: between two cycles, with the fleet's view of the
    world as of the last published states."""
    fleet.observe(world.robot_states(), [])
    return fleet.handle(pb.FleetRequest(request_id="q", **kind))


def evade_r1(fleet: FleetManager, world: World, aisle: list[str]) -> pb.FleetReply:
    """Ask the fleet to move r1 out of the way of worker w1, who needs ``aisle`` from 8 s
    to 30 s from now."""
    now = world.t_ms
    evade = pb.EvadeHuman(
        human_id="w1", windows=windows(aisle, now + 8000, now + 30000), robot_ids=["r1"]
    )
    return request(fleet, world, evade=evade)


def test_interrupt_holds_robots_until_told_to_replan():
    _layout, world, fleet = setup({"r1": "a3"})
    cycle(world, fleet, 5)  # r1 is not at a charger: it is planned home
    assert fleet.robots["r1"].plan_id
    reply = request(fleet, world, interrupt=pb.InterruptRobots(all=True, reason="human"))
    assert reply.ok and list(reply.robot_ids) == ["r1"]
    outs = cycle(world, fleet, 30)
    assert not any(o.plans for o in outs), "held robots get no plan"
    assert world.robots["r1"].plan_id == "" and world.robots["r1"].speed == 0.0
    reply = request(fleet, world, replan=pb.ReplanRobots(all_held=True))
    assert reply.ok and list(reply.robot_ids) == ["r1"]
    cycle(world, fleet, 100)
    assert world.robots["r1"].node in ("a0", "a1")


def test_a_hold_expires_held_release_ms_after_the_last_interruption(caplog):
    """The human-aware planner releases the robots it holds within seconds; one it never
    released (its request timed out after the fleet had carried it out, or it restarted)
    would stand for good. Each interruption renews the hold; past ``held_release_ms`` the
    fleet releases the robot itself, says so, and plans it."""
    _layout, world, fleet = setup({"r1": "a3"})
    cycle(world, fleet, 2)
    request(fleet, world, interrupt=pb.InterruptRobots(robot_ids=["r1"], reason="plan for w1"))
    cycle(world, fleet, 100)
    request(fleet, world, interrupt=pb.InterruptRobots(robot_ids=["r1"], reason="plan for w2"))
    held_ms = fleet.config.held_release_ms
    outs = cycle(world, fleet, held_ms // 100 - 5)
    assert fleet.robots["r1"].held and not any(o.plans for o in outs), "renewed at 10 s"
    assert "held for a worker" not in caplog.text
    outs = cycle(world, fleet, 20)
    assert not fleet.robots["r1"].held
    assert any(p.robot_id == "r1" for o in outs for p in o.plans), "planned once released"
    warnings = [
        r for r in caplog.records if r.getMessage() == "robot held for a worker for long: released"
    ]
    assert len(warnings) == 1
    assert warnings[0].robot == "r1" and warnings[0].held_s == held_ms // 1000
    assert warnings[0].__dict__["for"] == "plan for w2", "the latest interruption's"
    cycle(world, fleet, 100)
    assert world.robots["r1"].node in ("a0", "a1"), "home, as before the interruptions"


def test_a_robot_without_a_plan_for_long_is_logged_once_per_episode(caplog, monkeypatch):
    """A robot the planner finds no way for is retried every ``retry_ms``; past
    ``failing_warn_ms`` that is said once, with the attempts and the last reason, and again
    only after it had a plan in between."""
    _layout, world, fleet = setup({"r1": "a3"})  # not at a charger: it is planned home
    submit = fleet.table.submit

    def boxed_in(request, **kwargs):
        raise NoPlan(request.owner, "boxed in")

    def warnings():
        return [r for r in caplog.records if r.getMessage() == "no plan for a robot for long"]

    monkeypatch.setattr(fleet.table, "submit", boxed_in)
    bound_ms, retry_ms = fleet.config.failing_warn_ms, fleet.config.retry_ms
    cycle(world, fleet, (bound_ms - retry_ms) // 100)
    assert warnings() == [] and fleet.robots["r1"].mode == "failed"
    cycle(world, fleet, 2 * retry_ms // 100)
    assert len(warnings()) == 1
    said = warnings()[0]
    assert said.robot == "r1" and said.reason == "boxed in" and said.resource == "a3"
    assert said.failing_s == bound_ms // 1000 and said.attempts == bound_ms // retry_ms + 1
    cycle(world, fleet, 2 * retry_ms // 100)
    assert len(warnings()) == 1, "once per episode"
    monkeypatch.setattr(fleet.table, "submit", submit)
    cycle(world, fleet, retry_ms // 100 + 1)
    assert fleet.robots["r1"].failing_since_ms is None, "planned again"
    monkeypatch.setattr(fleet.table, "submit", boxed_in)
    request(fleet, world, interrupt=pb.InterruptRobots(robot_ids=["r1"], reason="plan for w1"))
    request(fleet, world, replan=pb.ReplanRobots(robot_ids=["r1"]))
    cycle(world, fleet, (bound_ms + retry_ms) // 100)
    assert len(warnings()) == 2, "a new episode"


def test_a_robot_left_without_a_plan_is_said_and_planned_by_the_watchdog(caplog):
    """Standing firm (as when a robot's goal hold cannot be extended) stops a robot and
    leaves it to its caller to plan; one left so would stand for good. After
    ``planless_ms`` the watchdog says how it stood and plans it."""
    _layout, world, fleet = setup({"r1": "a6"})
    cycle(world, fleet, 3)
    view = fleet.robots["r1"]
    assert view.mode == "free" and view.plan_id, "driving home"
    fleet._stand_firm(view, pb.REPLAN_CAUSE_DELAY)
    cycle(world, fleet, fleet.config.planless_ms // 100 - 2)
    assert not view.plan_id and "standing without a plan" not in caplog.text
    outs = cycle(world, fleet, 5)
    said = [r for r in caplog.records if r.getMessage() == "robot standing without a plan"]
    assert len(said) == 1 and said[0].robot == "r1" and said[0].mode == "free"
    replans = [e.replan for o in outs for e in o.events if e.HasField("replan")]
    assert [(r.robot_id, r.cause) for r in replans] == [("r1", pb.REPLAN_CAUSE_RESTART)]
    cycle(world, fleet, 100)
    assert world.robots["r1"].node in ("a0", "a1")


def test_a_human_window_makes_a_robot_yield():
    _layout, world, fleet = setup({"r1": "a8"})
    cycle(world, fleet, 2)
    plan = fleet.table.plans["r1"]
    through = [s for s in plan.steps if s.resource == "a5"]
    assert through, "r1 drives home through a5"
    start, end = through[0].enter_ms - 2000, through[0].exit_ms + 4000
    human = windows(["a4", lane_id("a4", "a5"), "a5", lane_id("a5", "a6"), "a6"], start, end)
    reply = request(fleet, world, human_windows=pb.HumanWindows(human_id="w1", windows=human))
    assert reply.ok and list(reply.robot_ids) == ["r1"]
    new = fleet.table.plans["r1"]
    for step in new.steps:
        if step.resource in {w.resource for w in human}:
            assert step.exit_ms <= start or step.enter_ms >= end, step
    cycle(world, fleet, 150)
    assert world.counters.collisions == 0
    request(fleet, world, clear_human=pb.ClearHuman(human_id="w1"))


def test_evasion_moves_a_robot_off_the_aisle_the_human_needs():
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    aisle = [
        "a3",
        "a4",
        "a5",
        "a6",
        "a7",
        lane_id("a3", "a4"),
        lane_id("a4", "a5"),
        lane_id("a5", "a6"),
        lane_id("a6", "a7"),
    ]
    reply = evade_r1(fleet, world, aisle)
    assert reply.ok, reply.error
    goal = fleet.robots["r1"].goal
    assert goal not in aisle
    assert goal not in {c for r in aisle for c in fleet.graph.conflicts[r]}
    cycle(world, fleet, 80)
    assert world.robots["r1"].node == goal


def test_a_late_evading_robot_is_replanned_to_its_refuge_from_where_it_is():
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    aisle = ["a4", "a5", "a6", lane_id("a4", "a5"), lane_id("a5", "a6")]
    reply = evade_r1(fleet, world, aisle)
    assert reply.ok, reply.error
    refuge, first_plan = fleet.robots["r1"].goal, fleet.robots["r1"].plan_id
    cycle(world, fleet, 3)
    # The robot is slowed down (a worker close by): 3 s behind its plan.
    states = world.robot_states()
    states.robots[0].delay_ms = 3000
    fleet.observe(states, [])
    out = fleet.step(world.t_ms)
    replans = [e.replan for e in out.events if e.WhichOneof("kind") == "replan"]
    assert [(r.robot_id, r.cause) for r in replans] == [("r1", pb.REPLAN_CAUSE_EVASION)]
    assert fleet.robots["r1"].evading and fleet.robots["r1"].goal == refuge
    assert fleet.robots["r1"].plan_id != first_plan
    plan = fleet.table.plans["r1"]
    assert plan.steps[0].resource == world.robots["r1"].node or "|" in plan.steps[0].resource
    assert plan.steps[0].enter_ms <= world.t_ms + 1000, "it is reserved from now on"
    for command in out.commands:
        world.apply_command(command)
    for timed in out.plans:
        assert world.apply_plan(timed)
    world.step()
    cycle(world, fleet, 80)
    assert world.robots["r1"].node == refuge


def test_a_robot_that_loses_its_fresh_evasion_plan_is_stopped_not_left_driving_it():
    # Found in the experiment: an interrupted robot was sent out of a worker's way, then, in
    # the same cycle, a replan request found no plan for it. Its reservations were given up
    # but no stop was sent (the simulator had not reported the evasion plan yet), so it drove
    # an unreserved path into another robot's.
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    request(fleet, world, interrupt=pb.InterruptRobots(all=True, reason="worker"))
    cycle(world, fleet, 1)
    assert world.robots["r1"].plan_id == ""
    aisle = ["a4", "a5", "a6", lane_id("a4", "a5"), lane_id("a5", "a6")]
    assert evade_r1(fleet, world, aisle).ok
    published = [fleet.flush()]
    assert [p.robot_id for p in published[0].plans] == ["r1"]
    now = world.t_ms
    everything = windows(list(fleet.graph.lengths), now, now + 60_000)
    request(fleet, world, human_windows=pb.HumanWindows(human_id="w2", windows=everything))
    published.append(fleet.flush())
    stops = [c for c in published[1].commands if c.robot_id == "r1"]
    assert [c.kind for c in stops] == [pb.ROBOT_COMMAND_KIND_STOP]
    assert not published[1].plans
    for out in published:  # in the order published, as the simulator applies one robot's
        for plan in out.plans:
            assert world.apply_plan(plan)
        for command in out.commands:
            world.apply_command(command)
    for _ in range(20):
        world.step()
    assert world.robots["r1"].node == "a5", "it stays where its place is reserved"
    view = fleet.robots["r1"]
    assert view.mode == "failed" and not view.evading, "retried later as a failed robot"
    assert fleet.table.plans["r1"].steps[0].resource == "a5"


def test_an_evading_robot_whose_plan_is_rejected_is_planned_again():
    # Found in the soak: the simulator refused a stale evasion plan and stopped the robot;
    # the fleet marked it interrupted but, still "evading", it was never replanned (208 s).
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    aisle = ["a4", "a5", "a6", lane_id("a4", "a5"), lane_id("a5", "a6")]
    assert evade_r1(fleet, world, aisle).ok
    plan_id = fleet.robots["r1"].plan_id
    fleet.flush()  # never applied: the simulator rejects it
    rejected = pb.Event(plan_rejected=pb.PlanRejected(plan_id=plan_id, robot_id="r1"))
    fleet.observe(world.robot_states(), [rejected])
    assert fleet.robots["r1"].mode == "interrupted" and not fleet.robots["r1"].evading
    out = fleet.step(world.t_ms + 100)
    replans = [e.replan for e in out.events if e.WhichOneof("kind") == "replan"]
    assert [(r.robot_id, r.cause) for r in replans] == [("r1", pb.REPLAN_CAUSE_RESTART)]
    assert [p.robot_id for p in out.plans] == ["r1"]


def test_one_outbox_holds_only_the_latest_instruction_per_robot():
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    view = fleet.robots["r1"]
    fleet._stand_firm(view, pb.REPLAN_CAUSE_DELAY)  # a stop ...
    assert fleet._plan_current(view, None, pb.REPLAN_CAUSE_DELAY)  # ... then a plan: it wins
    out = fleet.flush()
    assert [p.robot_id for p in out.plans] == ["r1"] and not out.commands
    assert fleet._plan_current(view, None, pb.REPLAN_CAUSE_DELAY)  # a plan ...
    fleet._stand_firm(view, pb.REPLAN_CAUSE_DELAY)  # ... then a stop: it wins
    out = fleet.flush()
    assert not out.plans
    assert [(c.robot_id, c.kind) for c in out.commands] == [("r1", pb.ROBOT_COMMAND_KIND_INTERRUPT)]


def test_evasion_is_all_or_nothing():
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    before = fleet.table.plans["r1"]
    everything = list(fleet.graph.lengths)
    now = world.t_ms
    reply = request(
        fleet,
        world,
        evade=pb.EvadeHuman(
            human_id="w1", windows=windows(everything, now, now + 60000), robot_ids=["r1"]
        ),
    )
    assert not reply.ok and list(reply.failed) == ["r1"] and "r1" in reply.error
    assert fleet.table.plans["r1"] is before
    assert "human:w1" not in fleet.table.timelines.owners()


def test_an_evasion_asked_for_its_first_failure_only_stops_there(monkeypatch):
    _layout, world, fleet = setup({"r1": "a5", "r2": "a7"})
    cycle(world, fleet, 1)
    before = dict(fleet.table.plans)
    everything = list(fleet.graph.lengths)
    tried: list[str] = []
    evade_one = fleet._evade_one
    monkeypatch.setattr(
        fleet, "_evade_one", lambda view, near: tried.append(view.id) or evade_one(view, near)
    )
    replies = {}
    for first_only in (False, True):
        tried.clear()
        now = world.t_ms
        evade = pb.EvadeHuman(
            human_id="w1",
            windows=windows(everything, now, now + 60000),
            robot_ids=["r1", "r2"],
            first_failure_only=first_only,
        )
        replies[first_only] = (request(fleet, world, evade=evade), list(tried))
    (every, every_tried), (first, first_tried) = replies[False], replies[True]
    assert not every.ok and list(every.failed) == ["r1", "r2"] and every_tried == ["r1", "r2"]
    assert not first.ok and list(first.failed) == ["r1"] and first_tried == ["r1"]
    assert fleet.table.plans == before, "nothing moved either way"
    assert "human:w1" not in fleet.table.timelines.owners()


def test_a_robots_refuge_searches_stop_at_their_budget_or_when_it_cannot_leave(monkeypatch):
    """Refuges are tried nearest first until the searches have spent ``refuge_expansions``
    in all, or ``refuge_blocked`` of them found no route at all (the worker's windows close
    the robot in); a start that is not free fails every refuge alike, so the first says it."""
    _layout, world, fleet = setup({"r1": "a2"})
    cycle(world, fleet, 1)
    budget, blocked = fleet.config.refuge_expansions, fleet.config.refuge_blocked
    everything: list[str] = []  # the refuges in the order tried, when none stops the search
    for reason, each, expected in (
        ("expansion budget exhausted", 1, None),  # every refuge is tried
        ("expansion budget exhausted", budget // 4, 4),  # four searches spend it all
        ("no route in the free time windows", 1, blocked),
        ("the route cannot be timed in the free windows", 1, blocked),
        ("start 'a2' is not free at 100", 0, 1),
    ):
        tried: list[str] = []

        def fail(request, now_ms, repair, reason=reason, each=each, tried=tried):
            tried.append(request.goal)
            raise NoPlan(request.owner, reason, each)

        monkeypatch.setattr(fleet.table, "submit", fail)
        now = world.t_ms
        evade = pb.EvadeHuman(human_id="w1", windows=windows(["a2"], now, now + 60000))
        evade.robot_ids.append("r1")
        reply = request(fleet, world, evade=evade)
        assert not reply.ok and list(reply.failed) == ["r1"]
        assert len(tried) == len(set(tried)), "each refuge once"
        if expected is None:
            everything = tried
        else:
            assert tried == everything[:expected], reason
    assert len(everything) > max(4, blocked)


def test_unknown_things_get_an_explicit_failure():
    _layout, world, fleet = setup({"r1": "a5"})
    reply = request(
        fleet, world, human_windows=pb.HumanWindows(human_id="w1", windows=windows(["zz"], 0, 10))
    )
    assert not reply.ok and "zz" in reply.error
    reply = request(fleet, world, replan=pb.ReplanRobots(robot_ids=["nobody"]))
    assert not reply.ok and "nobody" in reply.error
    assert not fleet.handle(pb.FleetRequest(request_id="e")).ok


def test_requests_are_counted_by_kind_with_their_failures_and_time():
    _layout, world, fleet = setup({"r1": "a5"})
    cycle(world, fleet, 1)
    now = world.t_ms
    everything = list(fleet.graph.lengths)
    request(fleet, world, interrupt=pb.InterruptRobots(robot_ids=["r1"], reason="w1"))
    request(fleet, world, replan=pb.ReplanRobots(robot_ids=["r1"]))
    request(fleet, world, replan=pb.ReplanRobots(robot_ids=["nobody"]))
    evade = pb.EvadeHuman(
        human_id="w1", windows=windows(everything, now, now + 60000), robot_ids=["r1"]
    )
    request(fleet, world, evade=evade)
    fleet.handle(pb.FleetRequest(request_id="e"))
    assert fleet.requests == {"interrupt": 1, "replan": 2, "evade": 1, "empty": 1}
    assert fleet.requests_failed == {"replan": 1, "evade": 1, "empty": 1}
    assert set(fleet.requests_ms) == set(fleet.requests)
    assert all(ms >= 0 for ms in fleet.requests_ms.values())
    assert fleet.requests_ms["evade"] > 0


def test_an_evasion_rolled_back_leaves_a_robot_evading_since_before_still_evading(
    monkeypatch,
):
    """r1 is on its way to a refuge; a second evasion asks for r1 and r2, and r2 finds none:
    the rollback restores r1's plan, the way to its refuge, and must leave it evading.
    It used to clear the flag: r1 then reached the refuge and, its job's goal elsewhere and
    nobody to plan it, stood there for good (494 s in a 900 s run at 800 robots)."""
    _layout, world, fleet = setup({"r1": "a5", "r2": "a9"})
    cycle(world, fleet, 1)
    aisle = ["a4", "a5", "a6", lane_id("a4", "a5"), lane_id("a5", "a6")]
    assert evade_r1(fleet, world, aisle).ok
    refuge, plan = fleet.robots["r1"].goal, fleet.table.plans["r1"]
    cycle(world, fleet, 2)
    evade_one = fleet._evade_one
    monkeypatch.setattr(
        fleet, "_evade_one", lambda view, near: view.id != "r2" and evade_one(view, near)
    )
    now = world.t_ms
    evade = pb.EvadeHuman(
        human_id="w2", windows=windows(["a8"], now + 8000, now + 30000), robot_ids=["r1", "r2"]
    )
    reply = request(fleet, world, evade=evade)
    assert not reply.ok and list(reply.failed) == ["r2"]
    view = fleet.robots["r1"]
    assert fleet.table.plans["r1"] is plan and view.goal == refuge
    assert view.evading, "still on its way out of w1's way"
    replans: list[tuple[str, int]] = []
    for out in cycle(world, fleet, 120):
        replans += [
            (e.replan.robot_id, e.replan.cause)
            for e in out.events
            if e.WhichOneof("kind") == "replan"
        ]
    assert ("r1", pb.REPLAN_CAUSE_EVASION) in replans, "planned on once at its refuge"
    assert not fleet.robots["r1"].evading

"""Robots following timed plans: timing, kinematics, actions, rejection."""

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common.kinematics import timed_plan
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.sim.world import World
from tests.unit.sim.corridor import corridor, scenario

PERIOD = 100


def run_until(world: World, t_ms: int, trace: list | None = None) -> None:
    while world.t_ms < t_ms:
        world.step()
        if trace is not None:
            r = world.robots["r1"]
            trace.append((world.t_ms, r.s, r.speed, r.resource, r.motion))


def test_robot_arrives_where_and_when_its_plan_says():
    layout = corridor()
    world = World(layout, scenario())
    path = [f"a{i}" for i in range(0, 8)]
    plan = timed_plan(layout, path, 500, robot_id="r1", plan_id="p1")
    assert world.apply_plan(plan)
    arrival = plan.steps[-1].enter_ms
    trace: list = []
    run_until(world, arrival + 2000, trace)
    robot = world.robots["r1"]
    assert (robot.node, robot.x, robot.y) == ("a7", 7.0, 0.0)
    arrived = next(t for t, _s, _v, res, _m in trace if res == "a7")
    assert arrival <= arrived <= arrival + 2 * PERIOD  # 10 Hz control: within 2 cycles
    assert robot.motion == pb.MOTION_STATE_STOPPED
    assert robot.delay_ms == 0


def test_robot_never_enters_a_resource_before_its_plan_says():
    layout = corridor()
    world = World(layout, scenario())
    # A slow plan: 4 s per lane, much slower than the robot could drive.
    plan = pb.TimedPlan(plan_id="slow", robot_id="r1")
    t = 0
    for i in range(5):
        plan.steps.add(resource=f"a{i}", enter_ms=t, exit_ms=t + 1000)
        if i < 4:
            plan.steps.add(resource=f"a{i}|a{i + 1}", enter_ms=t + 1000, exit_ms=t + 5000)
        t += 5000
    assert world.apply_plan(plan)
    enter = {s.resource: s.enter_ms for s in plan.steps}
    seen: dict[str, int] = {}
    for _ in range(260):
        res_before = world.robots["r1"].resource
        world.step()
        res = world.robots["r1"].resource
        if res != res_before:
            seen.setdefault(res, world.t_ms)
    for res, first in seen.items():
        assert first >= enter[res], f"entered {res} at {first}, plan says {enter[res]}"
    assert world.robots["r1"].node == "a4"


def test_speed_respects_acceleration_and_top_speed():
    layout = corridor()
    world = World(layout, scenario())
    plan = timed_plan(layout, [f"a{i}" for i in range(10)], 0, robot_id="r1", plan_id="p")
    world.apply_plan(plan)
    trace: list = []
    run_until(world, 20_000, trace)
    speeds = [v for _t, _s, v, _r, _m in trace]
    assert max(speeds) <= layout.robot.max_speed + 1e-9
    assert max(speeds) > 1.4, "a 9 m run reaches (almost) full speed"
    dv = layout.robot.accel * PERIOD / 1000
    rises = [b - a for a, b in itertools.pairwise(speeds)]
    assert max(rises) <= dv + 1e-9


def test_lift_takes_lift_time_and_loads_the_rack():
    layout = corridor()
    world = World(layout, scenario({"r1": "a3"}))
    plan = timed_plan(
        layout, ["a3", "a4", "a5"], 0, robot_id="r1", plan_id="p", actions={2: pb.STEP_ACTION_LIFT}
    )
    world.apply_plan(plan)
    arrive = plan.steps[-1].enter_ms
    run_until(world, arrive + 2000)
    assert world.robots["r1"].motion == pb.MOTION_STATE_LIFTING
    assert world.robots["r1"].carried_rack == ""
    run_until(world, arrive + 3200)
    assert world.robots["r1"].carried_rack == "R1"
    assert "a5" not in world.rack_at


def test_delivery_counts_after_the_picking_time():
    layout = corridor(pick_time_s=2.0)
    world = World(layout, scenario({"r1": "a5"}))
    lift = timed_plan(
        layout, ["a5"], 0, robot_id="r1", plan_id="lift", actions={0: pb.STEP_ACTION_LIFT}
    )
    world.apply_plan(lift)
    run_until(world, 3500)
    assert world.robots["r1"].carried_rack == "R1"
    go = timed_plan(
        layout,
        ["a5", "a6", "a7", "a8", "a9"],
        world.t_ms,
        robot_id="r1",
        plan_id="go",
        job_id="o-1",
        hold_end_ms=10_000,
    )
    assert world.apply_plan(go)
    arrive = go.steps[-1].enter_ms
    run_until(world, arrive + 1500)
    assert world.counters.robot_deliveries == 0
    delivered = []
    while world.t_ms < arrive + 2500:
        delivered += [e for e in world.step().events if e.HasField("rack_delivered")]
    assert world.counters.robot_deliveries == 1
    assert delivered[0].rack_delivered.order_id == "o-1"
    run_until(world, arrive + 8000)
    assert world.counters.robot_deliveries == 1, "a rack is delivered once per visit"


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda p: p.steps.add(resource="zz", enter_ms=99999, exit_ms=99999), "unknown resource"),
        (lambda p: setattr(p.steps[2], "enter_ms", -5), "backwards in time"),
        (lambda p: setattr(p.steps[0], "resource", "a3"), "robot is on"),
        (lambda p: setattr(p.steps[2], "resource", "a4"), "lane before it"),
        (lambda p: p.steps.pop(), "ends on a lane"),
        (lambda p: setattr(p.steps[1], "exit_ms", -1), "exits before it enters"),
    ],
)
def test_bad_plans_are_rejected_and_the_robot_stops_where_it_is(mutate, reason):
    layout = corridor()
    world = World(layout, scenario())
    good = timed_plan(layout, ["a0", "a1", "a2"], 0, robot_id="r1", plan_id="good")
    assert world.apply_plan(good)
    bad = timed_plan(layout, ["a0", "a1", "a2", "a3"], 0, robot_id="r1", plan_id="bad")
    mutate(bad)
    assert not world.apply_plan(bad)
    events = world.step().events
    rejected = [e.plan_rejected for e in events if e.HasField("plan_rejected")]
    assert len(rejected) == 1 and "bad" in rejected[0].reason and reason in rejected[0].reason
    assert world.counters.plans_rejected == 1
    # Not on along the old plan either: the fleet gave its reservations to the rejected one.
    robot = world.robots["r1"]
    assert not robot.has_plan and robot.mode == pb.ROBOT_MODE_INTERRUPTED
    run_until(world, 5000)
    assert robot.node == "a0" and robot.speed == 0.0


def test_unknown_robot_plan_is_rejected():
    world = World(corridor(), scenario())
    assert not world.apply_plan(pb.TimedPlan(plan_id="x", robot_id="nobody"))
    assert world.counters.plans_rejected == 1


def test_stop_command_and_fleet_loss_stop_the_robot_where_it_is():
    layout = corridor()
    world = World(layout, scenario())
    world.apply_plan(timed_plan(layout, [f"a{i}" for i in range(8)], 0, robot_id="r1", plan_id="p"))
    run_until(world, 1500)
    robot = world.robots["r1"]
    assert robot.resource == "a0|a1"  # mid-lane
    world.stop_all_robots()
    x, v = robot.x, robot.speed
    run_until(world, 6000)
    # It brakes at its deceleration, never reaching the next node.
    assert x < robot.x <= x + v * v / (2 * layout.robot.decel) + 0.01
    assert robot.resource == "a0|a1"
    assert robot.plan_id == ""
    assert robot.motion == pb.MOTION_STATE_STOPPED
    # A new plan from mid-lane must start on that lane, heading where the robot was going.
    resume = pb.TimedPlan(plan_id="resume", robot_id="r1")
    resume.steps.add(resource="a0|a1", enter_ms=world.t_ms, exit_ms=world.t_ms + 3000)
    resume.steps.add(resource="a1", enter_ms=world.t_ms + 3000, exit_ms=world.t_ms + 3000)
    assert world.apply_plan(resume)
    run_until(world, world.t_ms + 4000)
    assert robot.node == "a1" and robot.resource == "a1"


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 9), st.integers(0, 3000), st.integers(0, 2000))
def test_any_timed_plan_is_followed_without_delay(length, start, hold):
    layout = corridor()
    world = World(layout, scenario())
    plan = timed_plan(
        layout,
        [f"a{i}" for i in range(length)],
        start,
        robot_id="r1",
        plan_id="p",
        hold_end_ms=hold,
    )
    world.apply_plan(plan)
    delays = []
    while world.t_ms < plan.steps[-1].exit_ms + 500:
        world.step()
        delays.append(world.robots["r1"].delay_ms)
    assert world.robots["r1"].node == f"a{length - 1}"
    assert max(delays) <= 3 * PERIOD


def _driving(world: World, path: list[str], until_ms: int) -> pb.TimedPlan:
    layout = world.layout
    plan = timed_plan(layout, path, 0, robot_id="r1", plan_id="first")
    assert world.apply_plan(plan)
    run_until(world, until_ms)
    return plan


def _continued(old: pb.TimedPlan, keep: int, last: str, plan_id: str) -> pb.TimedPlan:
    """A plan beginning with ``old``'s first ``keep`` steps (ending on a corridor node), then
    on along the corridor, slower, to ``a6`` and on to ``last``."""
    new = pb.TimedPlan(plan_id=plan_id, robot_id="r1")
    new.steps.extend(old.steps[:keep])
    t = old.steps[keep - 1].exit_ms
    node = old.steps[keep - 1].resource
    tail = [f"a{i}" for i in range(int(node[1:]) + 1, 7)] + ([last] if last != "a6" else [])
    for nxt in tail:
        new.steps.add(resource=f"{min(node, nxt)}|{max(node, nxt)}", enter_ms=t, exit_ms=t + 2000)
        new.steps.add(resource=nxt, enter_ms=t + 2000, exit_ms=t + 2000)
        t, node = t + 2000, nxt
    new.steps[-1].exit_ms = t + 5000
    return new


def test_a_plan_beginning_with_steps_the_robot_has_driven_is_adopted_where_it_is():
    """A fleet manager in real time keeps the steps a robot drives while its new plan is on
    the way: the simulator skips those it has left and drives on without stopping."""
    world = World(corridor(), scenario())
    old = _driving(world, [f"a{i}" for i in range(8)], 3500)
    robot = world.robots["r1"]
    here = robot.resource
    assert here.count("|") == 1 and robot.speed > 0.5  # mid-lane, moving
    current = next(i for i, s in enumerate(old.steps) if s.resource == here)
    # The old plan up to and including the current lane's start, then its own route on.
    kept = _continued(old, current + 2, "c7", "kept")
    speed = robot.speed
    assert world.apply_plan(kept), world.step().events
    assert robot.plan_id == "kept" and robot.resource == here and robot.speed == speed
    run_until(world, kept.steps[-1].exit_ms)
    assert robot.node == "c7"


def test_the_driven_steps_may_be_timed_as_they_were_driven_not_as_planned():
    world = World(corridor(), scenario())
    old = _driving(world, [f"a{i}" for i in range(8)], 3500)
    current = next(i for i, s in enumerate(old.steps) if s.resource == world.robots["r1"].resource)
    late = _continued(old, current + 2, "a6", "late")
    for step in late.steps:  # the fleet manager's guess: the robot 300 ms late all along
        step.enter_ms, step.exit_ms = step.enter_ms + 300, step.exit_ms + 300
    assert world.apply_plan(late)
    assert world.robots["r1"].plan_id == "late"


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ("other route", "robot is on"),  # the first steps are not where the robot came from
        ("early", "before the plan enters it"),  # driven on to where it is not reserved yet
    ],
)
def test_a_plan_whose_first_steps_the_robot_did_not_drive_is_rejected(change, reason):
    world = World(corridor(), scenario())
    old = _driving(world, [f"a{i}" for i in range(8)], 3500)
    robot = world.robots["r1"]
    current = next(i for i, s in enumerate(old.steps) if s.resource == robot.resource)
    plan = _continued(old, current + 2, "a6", "bad")
    if change == "other route":
        plan.steps[0].resource = "b3"
    else:
        shift = 2 * 1000  # the lane it is on entered 2 s from now
        for step in plan.steps[current:]:
            step.enter_ms, step.exit_ms = step.enter_ms + shift, step.exit_ms + shift
        for step in plan.steps[:current]:
            step.exit_ms += shift if step is plan.steps[current - 1] else 0
    assert not world.apply_plan(plan)
    rejected = [e.plan_rejected for e in world.step().events if e.HasField("plan_rejected")]
    assert reason in rejected[0].reason


def test_a_lane_driven_there_and_back_is_matched_by_the_way_the_robot_drives_it():
    """On the way back along a lane, a plan beginning with the way out is the robot's past."""
    world = World(corridor(), scenario())
    layout = world.layout
    there = timed_plan(layout, ["a2", "a3", "b3"], 0, robot_id="r1", plan_id="there")
    world.robots["r1"].node = "a2"
    world.robots["r1"].x = 2.0
    assert world.apply_plan(there)
    arrive = there.steps[-1].enter_ms
    back = pb.TimedPlan(plan_id="back", robot_id="r1")
    back.steps.extend(there.steps)
    back.steps[-1].exit_ms = arrive
    back.steps.add(resource="a3|b3", enter_ms=arrive, exit_ms=arrive + 3000)
    back.steps.add(resource="a3", enter_ms=arrive + 3000, exit_ms=arrive + 9000)
    assert world.apply_plan(back)  # the robot is at a2: the whole plan is ahead of it
    robot = world.robots["r1"]
    while not (robot.resource == "a3|b3" and robot.heading_to == "a3"):
        world.step()
    again = pb.TimedPlan(plan_id="again", robot_id="r1")
    again.steps.extend(back.steps)
    assert robot.resource == again.steps[3].resource  # the way out: a3|b3 towards b3
    assert world.apply_plan(again)
    assert robot.plan_id == "again" and robot.heading_to == "a3"
    run_until(world, arrive + 4000)
    assert robot.node == "a3"


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 2500), min_size=1, max_size=8))
def test_a_plans_hold_points_and_enter_times_are_indexed_as_its_steps_say(waits):
    """``ActivePlan``'s lookups (the next hold point, the node and lane enter times), which
    ``Robot.advance`` reads every cycle, agree with its steps and holds."""
    layout = corridor()
    world = World(layout, scenario())
    plan = pb.TimedPlan(plan_id="p", robot_id="r1")
    t = 0
    for i, wait in enumerate(waits):  # node a<i>, held ``wait`` ms, then the lane to a<i+1>
        plan.steps.add(resource=f"a{i}", enter_ms=t, exit_ms=t + wait)
        t += wait
        plan.steps.add(resource=f"a{i}|a{i + 1}", enter_ms=t, exit_ms=t + 2000)
        t += 2000
    plan.steps.add(resource=f"a{len(waits)}", enter_ms=t, exit_ms=t)
    assert world.apply_plan(plan)
    active = world.robots["r1"].plan
    count = len(active.node_ids)
    for j in range(count):
        after = [i for i in range(j, count) if active.hold[i]]
        assert active.next_hold[j] == (after[0] if after else count)
        assert active.node_enter[j] == active.steps[active.node_steps[j]].enter_ms
    assert active.lane_enter == [active.steps[i + 1].enter_ms for i in active.node_steps[:-1]]
    assert active.next_hold[-1] == count - 1  # the end of the path is always a hold point

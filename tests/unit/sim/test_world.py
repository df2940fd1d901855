"""The simulated world: workers, safety, the judge's counters, determinism."""

import json
import logging
import math

import numpy as np
import pytest

from services.common.kinematics import timed_plan
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import is_lane
from services.sim.humans import Human
from services.sim.scenario import AssignmentSpec, DeviationSpec, HumanSpec, generate_scenario
from services.sim.service import Recorder
from services.sim.world import SimConfig, World
from tests.unit.sim.corridor import corridor, scenario


def walker(assignments=(("go", "h9", 5.0),), start="h0"):
    specs = tuple(AssignmentSpec(i, "maintenance", t, d) for i, t, d in assignments)
    return HumanSpec("w1", start, specs)


def step_until(world, t_ms):
    events = []
    while world.t_ms < t_ms:
        events += world.step().events
    return events


# ---------------------------------------------------------------- workers


def test_sway_is_lateral_bounded_and_real():
    human = Human("w", 0.0, 0.0, np.random.default_rng(3), 1.0, 1.0)
    human.start_walk([(20.0, 0.0)], ["x"])
    ys = []
    for _ in range(100):
        human.walk(0.1)
        ys.append(human.y)
    assert max(abs(y) for y in ys) <= 0.10 + 1e-9, "sway stays inside the 0.25 m switch radius"
    assert max(ys) > 0.02 and min(ys) < -0.02, "people do not walk straight lines"
    assert human.base_y == 0.0 and human.base_x == pytest.approx(10.0)


def test_walking_speed_is_drawn_per_walk_within_limits():
    human = Human("w", 0.0, 0.0, np.random.default_rng(5), 0.8, 1.4)
    speeds = set()
    for _ in range(20):
        human.start_walk([(100.0, 0.0)], ["x"])
        speeds.add(human.walk_speed)
    assert all(0.8 <= s <= 1.4 for s in speeds)
    assert len(speeds) == 20


def test_worker_walks_dwells_and_delivers():
    world = World(corridor(), scenario({}, humans=(walker((("t1", "h9", 5.0),)),)))
    events = step_until(world, 8_000)
    human = world.humans["w1"]
    assert human.activity == pb.HUMAN_ACTIVITY_WALKING
    assert human.current_node and human.next_node
    events += step_until(world, 30_000)
    done = [e.human_task_done for e in events if e.HasField("human_task_done")]
    assert [d.assignment_id for d in done] == ["t1"]
    assert world.counters.human_deliveries == 1
    # 9 m at 0.8-1.4 m/s, then 5 s of work.
    t_done = next(e.sim_ms for e in events if e.HasField("human_task_done"))
    assert 9 / 1.4 + 5 - 0.2 <= t_done / 1000 <= 9 / 0.8 + 5 + 0.3


def test_deviation_leaves_the_plan_reaches_the_secret_target_and_rejoins():
    dev = DeviationSpec("w1", at_s=2.0, targets=("h2",), linger_s=3.0)
    world = World(
        corridor(), scenario({}, humans=(walker((("t1", "h9", 1.0),)),), deviations=(dev,))
    )
    step_until(world, 1_500)
    human = world.humans["w1"]
    assert not human.deviating
    # It starts once the worker walks past 2 s and leads back to h2 (behind them).
    step_until(world, 2_600)
    assert human.deviating and human.deviation_target == "h2"
    step_until(world, 12_000)
    assert not human.deviating
    assert world.counters.human_deliveries == 0
    step_until(world, 40_000)
    assert world.counters.human_deliveries == 1, "after the deviation the task is done"
    states = world.human_states()
    assert "h2" not in str(states), "the deviation target is never published"


def test_change_of_mind_switches_the_target():
    dev = DeviationSpec("w1", at_s=1.0, targets=("h0", "h8"), change_after_s=2.0)
    world = World(
        corridor(), scenario({}, humans=(walker((("t1", "h5", 1.0),)),), deviations=(dev,))
    )
    step_until(world, 1_500)
    assert world.humans["w1"].deviation_target == "h0"
    step_until(world, 3_500)
    assert world.humans["w1"].deviation_target == "h8"


def test_stop_and_resume_instructions():
    world = World(corridor(), scenario({}, humans=(walker(),)))
    step_until(world, 2_000)
    human = world.humans["w1"]
    world.apply_instruction(pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_STOP))
    x = human.base_x
    step_until(world, 5_000)
    assert human.base_x == x and human.activity == pb.HUMAN_ACTIVITY_STOPPED
    world.apply_instruction(pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_RESUME))
    step_until(world, 6_000)
    assert human.base_x > x and human.activity == pb.HUMAN_ACTIVITY_WALKING


def test_hap_mode_waits_for_a_plan_then_follows_it():
    world = World(corridor(), scenario({}, humans=(walker(),)), SimConfig(human_plans="hap"))
    out = world.step()
    assert [a.id for a in out.assignments] == ["go"]
    step_until(world, 2_000)
    human = world.humans["w1"]
    assert human.activity == pb.HUMAN_ACTIVITY_WAITING and human.base_x == 0.0
    plan = pb.HumanPlan(plan_id="hp1", human_id="w1", nodes=[f"h{i}" for i in range(10)])
    world.apply_instruction(
        pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_FOLLOW, plan=plan)
    )
    step_until(world, 4_000)
    assert human.activity == pb.HUMAN_ACTIVITY_WALKING and human.plan_id == "hp1"


def test_a_deviating_worker_ignores_a_plan_that_leads_elsewhere():
    dev = DeviationSpec("w1", at_s=1.0, targets=("h0",), linger_s=30.0)
    world = World(corridor(), scenario({}, humans=(walker(),), deviations=(dev,)))
    step_until(world, 1_500)
    human = world.humans["w1"]
    assert human.deviating
    elsewhere = pb.HumanPlan(plan_id="x", human_id="w1", nodes=["h1", "h2", "h3"])
    world.apply_instruction(
        pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_FOLLOW, plan=elsewhere)
    )
    assert human.deviating and human.ignored_instructions == 1
    towards = pb.HumanPlan(plan_id="y", human_id="w1", nodes=["h1", "h0"])
    world.apply_instruction(
        pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_FOLLOW, plan=towards)
    )
    assert not human.deviating and human.plan_id == "y"


# ---------------------------------------------------------------- safety and the judge


def test_region1_stops_the_robot_and_counts_one_encounter_per_approach():
    # The walkway is 0.8 m from the corridor: the worker passes every robot within region 1.
    layout = corridor(human_y=0.8)
    world = World(layout, scenario({"r1": "a5"}, humans=(walker((("t", "h9", 1.0),)),)))
    events = step_until(world, 4_000)
    robot = world.robots["r1"]
    assert world.counters.encounters == 0
    events += step_until(world, 20_000)
    encounters = [e.encounter for e in events if e.HasField("encounter")]
    assert len(encounters) == 1, "one approach, one encounter"
    assert encounters[0].robot_id == "r1" and encounters[0].distance < 1.0
    stops = [e.safety_stop for e in events if e.HasField("safety_stop")]
    assert [s.released for s in stops] == [False, True]
    assert world.counters.safety_stops == 1
    assert robot.motion != pb.MOTION_STATE_SAFETY_STOP


def test_a_safety_stop_halts_a_driving_robot_and_it_reports_the_delay():
    layout = corridor(human_y=0.8)
    dwell = (("t", "h4", 20.0),)
    world = World(
        layout,
        scenario({"r1": "a0"}, humans=(walker(dwell, start="h4"),)),
        SimConfig(late_stop_ms=0),  # no fleet here to replan it once slowed near the worker
    )
    world.step()
    plan = timed_plan(layout, [f"a{i}" for i in range(9)], world.t_ms, robot_id="r1", plan_id="p")
    world.apply_plan(plan)
    events = step_until(world, 15_000)
    robot = world.robots["r1"]
    assert robot.motion == pb.MOTION_STATE_SAFETY_STOP
    assert robot.speed == 0.0
    assert math.hypot(robot.x - 4.0, robot.y - 0.8) >= 1.0 - 1.5 * 0.1, "stopped at region 1"
    delays = [e.robot_delay for e in events if e.HasField("robot_delay")]
    assert delays and delays[-1].reason == "safety stop" and delays[-1].plan_id == "p"
    assert world.counters.encounters == 1


def test_region3_slows_the_robot():
    layout = corridor(human_y=2.5)  # inside region 3 (3 m), outside region 1
    world = World(
        layout,
        scenario({"r1": "a0"}, humans=(walker((("t", "h0", 60.0),)),)),
        SimConfig(late_stop_ms=0),  # slowed, it falls behind its plan; no fleet replans it
    )
    world.apply_plan(
        timed_plan(layout, [f"a{i}" for i in range(10)], 0, robot_id="r1", plan_id="p")
    )
    speeds = []
    while world.t_ms < 12_000:
        world.step()
        speeds.append((world.robots["r1"].x, world.robots["r1"].speed))
    near = [v for x, v in speeds if x < 1.5]
    far = [v for x, v in speeds if x > 4.0]
    assert max(near) <= 0.5 + 1e-9
    assert max(far) > 0.5


def slowed_run(late_stop_ms: int) -> tuple[World, list[str]]:
    """r1 drives a0 -> a9 past a worker standing inside region 3 (slowed to 0.5 m/s, it falls
    behind its plan); returns the world after 20 s and the resources r1 was on, per cycle."""
    layout = corridor(human_y=2.5)
    world = World(
        layout,
        scenario({"r1": "a0"}, humans=(walker((("t", "h0", 60.0),)),)),
        SimConfig(late_stop_ms=late_stop_ms),
    )
    world.apply_plan(
        timed_plan(layout, [f"a{i}" for i in range(10)], 0, robot_id="r1", plan_id="p")
    )
    resources = []
    while world.t_ms < 20_000:
        world.step()
        resources.append(world.robots["r1"].resource)
    return world, resources


def test_a_robot_late_past_its_reservations_stops_at_the_next_node_and_waits():
    world, resources = slowed_run(late_stop_ms=SimConfig().late_stop_ms)
    robot = world.robots["r1"]
    assert robot.resource in {f"a{i}" for i in range(1, 9)}, "short of its goal, on a node"
    assert robot.motion == pb.MOTION_STATE_BLOCKED and robot.speed == 0.0
    assert robot.delay_ms > 10_000, "and it says how late it is, for the fleet to replan it"
    assert resources[-50:] == [robot.resource] * 50, "it waits there"
    # The fleet plans it again from where it stands: it drives on.
    layout = world.layout
    stop = int(robot.resource[1:])
    world.apply_plan(
        timed_plan(
            layout, [f"a{i}" for i in range(stop, 10)], world.t_ms, robot_id="r1", plan_id="q"
        )
    )
    step_until(world, 60_000)
    assert robot.resource == "a9" and robot.motion == pb.MOTION_STATE_STOPPED


def test_with_late_stops_off_a_late_robot_drives_on_to_its_goal():
    world, _ = slowed_run(late_stop_ms=0)
    assert world.robots["r1"].resource == "a9"


def test_a_robot_late_on_a_lane_gets_off_it_at_the_node_ahead():
    world, resources = slowed_run(late_stop_ms=SimConfig().late_stop_ms)
    stop = world.robots["r1"].resource
    first = resources.index(stop)
    before = resources[first - 1]
    assert is_lane(before) and stop in before.split("|"), "it came off a lane onto its stop"
    limit = SimConfig().late_stop_ms
    plan = world.robots["r1"].plan
    assert plan is not None
    enter = {st.resource: st.enter_ms for st in plan.steps}
    # It was too late already on the lane before its stop, and drove on to the node.
    assert first * 100 - enter[stop] > limit, "it was on the lane, already too late"


def test_collision_monitor_reports_a_deliberately_conflicting_pair():
    layout = corridor()
    world = World(layout, scenario({"r1": "a0", "r2": "c7"}))
    # r2 stands on c7, 0.6 m from a7: r1's plan drives through a7. The robots' sensors only
    # watch the nodes on their own path, so it is the planner's job, and the judge sees it.
    world.apply_plan(
        timed_plan(layout, [f"a{i}" for i in range(10)], 0, robot_id="r1", plan_id="through")
    )
    events = step_until(world, 15_000)
    collisions = [e.collision for e in events if e.HasField("collision")]
    assert world.counters.collisions == 1, "counted once per pair and overlap"
    assert {collisions[0].robot_a, collisions[0].robot_b} == {"r1", "r2"}
    assert {collisions[0].resource_a, collisions[0].resource_b} & {"c7"}


def test_a_collision_is_logged_with_what_each_robot_was_doing(caplog):
    layout = corridor()
    world = World(layout, scenario({"r1": "a0", "r2": "c7"}))
    world.apply_plan(
        timed_plan(layout, [f"a{i}" for i in range(10)], 0, robot_id="r1", plan_id="through")
    )
    with caplog.at_level(logging.WARNING, logger="aisle.sim"):
        step_until(world, 15_000)
    [record] = [r for r in caplog.records if r.getMessage() == "collision"]
    mover, stander = sorted(record.robots, key=lambda r: r["id"])
    assert mover["plan"] == "through" and mover["motion"] == "MOTION_STATE_MOVING"
    assert mover["due"] == mover["resource"], "on time: where its plan has it"
    assert stander == {
        "id": "r2", "resource": "c7", "motion": "MOTION_STATE_STOPPED", "plan": "",
        "next": "", "due": "", "delay_ms": 0, "halted": False,
    }  # fmt: skip
    assert "c7" in record.resources


def test_robots_do_not_drive_into_each_other_head_on():
    layout = corridor()
    world = World(layout, scenario({"r1": "a0", "r2": "a6"}))
    world.apply_plan(
        timed_plan(layout, ["a0", "a1", "a2", "a3", "a4"], 0, robot_id="r1", plan_id="east")
    )
    world.apply_plan(
        timed_plan(layout, ["a6", "a5", "a4", "a3", "a2"], 0, robot_id="r2", plan_id="west")
    )
    step_until(world, 10_000)
    robots = world.robots
    assert robots["r2"].x - robots["r1"].x >= 1.0, "their sensors stop them"
    assert pb.MOTION_STATE_BLOCKED in (robots["r1"].motion, robots["r2"].motion)


def test_no_collision_for_robots_far_apart():
    layout = corridor()
    world = World(layout, scenario({"r1": "a0", "r2": "a9"}))
    world.apply_plan(timed_plan(layout, ["a0", "a1", "a2"], 0, robot_id="r1", plan_id="a"))
    world.apply_plan(timed_plan(layout, ["a9", "a8", "a7"], 0, robot_id="r2", plan_id="b"))
    step_until(world, 10_000)
    assert world.counters.collisions == 0


def test_a_loaded_robot_refuses_to_drive_into_a_rack():
    layout = corridor()
    world = World(layout, scenario({"r1": "a3"}))
    world.rack_at["a3"] = "R2"  # a second rack where the robot stands: lift it
    world.rack_node["R2"] = "a3"
    world.apply_plan(
        timed_plan(
            layout, ["a3"], 0, robot_id="r1", plan_id="lift", actions={0: pb.STEP_ACTION_LIFT}
        )
    )
    step_until(world, 4_000)
    assert world.robots["r1"].carried_rack == "R2"
    world.apply_plan(
        timed_plan(layout, ["a3", "a4", "a5", "a6"], world.t_ms, robot_id="r1", plan_id="into-rack")
    )
    events = step_until(world, 15_000)
    robot = world.robots["r1"]
    assert robot.node == "a4" and robot.motion == pb.MOTION_STATE_BLOCKED
    assert world.counters.rack_violations == 1
    assert [e.rack_violation.rack for e in events if e.HasField("rack_violation")] == ["R1"]


def test_a_robot_waits_for_a_robot_standing_on_its_next_node():
    layout = corridor()
    world = World(layout, scenario({"r1": "a0", "r2": "a2"}))
    world.apply_plan(timed_plan(layout, ["a0", "a1", "a2", "a3"], 0, robot_id="r1", plan_id="p"))
    step_until(world, 10_000)
    assert world.robots["r1"].node == "a1"
    assert world.robots["r1"].motion == pb.MOTION_STATE_BLOCKED


# ---------------------------------------------------------------- determinism and outputs


def _record(tmp_path, name, seed):
    layout = load_layout("default")
    sc = generate_scenario(layout, seed, robots=10, humans=3, duration_s=60)
    world = World(layout, sc)
    path = tmp_path / name
    recorder = Recorder(path, world, sc, "lockstep")
    while world.t_ms < 60_000:
        recorder.cycle(world.step().events)
    recorder.close()
    return path.read_bytes()


def test_same_scenario_same_bytes(tmp_path):
    first, second = _record(tmp_path, "a.jsonl", 4), _record(tmp_path, "b.jsonl", 4)
    assert first == second
    assert _record(tmp_path, "c.jsonl", 5) != first
    end = json.loads(first.splitlines()[-1])
    assert end["kind"] == "end" and end["counters"]["human_deliveries"] >= 1


def test_orders_are_released_at_their_time():
    layout = load_layout("default")
    sc = generate_scenario(layout, 1, robots=2, humans=0, duration_s=120)
    world = World(layout, sc)
    released = []
    while world.t_ms < 120_000:
        released += [(world.t_ms, o) for o in world.step().orders]
    assert [o.id for _t, o in released] == [o.id for o in sc.orders]
    for (t, order), spec in zip(released, sc.orders, strict=True):
        assert spec.at_s * 1000 <= t + 100 and order.rack == spec.rack


def test_snapshot_has_everything_a_late_joiner_needs():
    layout = load_layout("default")
    world = World(layout, generate_scenario(layout, 2, robots=5, humans=1, duration_s=60))
    world.step()
    snap = world.snapshot()
    assert len(snap.robots.robots) == 5 and len(snap.humans.humans) == 1
    assert len(snap.racks) == len(layout.racks)
    assert snap.tick == 1 and snap.layout_name == layout.name


def test_an_assignment_from_outside_is_queued_once_and_done():
    world = World(corridor(), scenario(humans=(walker(assignments=(("go", "h3", 1.0),)),)))
    given = pb.HumanAssignment(id="rest-1", human_id="w1", target="h8", dwell_s=1.0)
    assert world.add_assignment(given)
    assert not world.add_assignment(given), "the same id twice is one task"
    assert not world.add_assignment(pb.HumanAssignment(id="x", human_id="nobody", target="h8"))
    assert not world.add_assignment(pb.HumanAssignment(id="y", human_id="w1", target="zz"))
    assert not world.add_assignment(pb.HumanAssignment(id="go", human_id="w1", target="h1"))
    events = step_until(world, 40_000)
    done = [e.human_task_done.assignment_id for e in events if e.HasField("human_task_done")]
    assert done == ["go", "rest-1"]

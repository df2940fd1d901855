"""Bounds checked on every decoded message (services.common.validate, via codec.decode)."""

from __future__ import annotations

import pytest

from services.common import codec, validate
from services.common.errors import InvalidMessage
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.sim.service import SimSettings, build_world


def _robot_states(**pose: float) -> pb.RobotStates:
    states = pb.RobotStates(sim_ms=100)
    robot = states.robots.add(id="r001", node="n1", speed=1.0)
    for name, value in pose.items():
        setattr(robot.pose, name, value)
    return states


def _rejected(message) -> str:
    with pytest.raises(InvalidMessage) as caught:
        codec.decode(*codec.encode(message))
    return str(caught.value)


def test_what_the_simulator_sends_passes():
    world, _scenario, _layout = build_world(SimSettings(robots=6, humans=2, seed=1))
    for _ in range(50):
        world.step()
    snapshot = world.snapshot()
    assert codec.decode(*codec.encode(snapshot)) == snapshot


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_a_pose_that_is_not_a_number_is_rejected(value):
    assert "not a finite number" in _rejected(_robot_states(x=value))
    assert "not a finite number" in _rejected(_robot_states(theta=value))


def test_a_pose_outside_any_warehouse_is_rejected_and_one_inside_passes():
    assert "outside any warehouse" in _rejected(_robot_states(y=-2e6))
    ok = _robot_states(x=validate.MAX_COORDINATE_M, y=-12.5)
    assert codec.decode(*codec.encode(ok)) == ok


def test_negative_and_absurd_times_are_rejected():
    assert "time -1 ms" in _rejected(pb.RobotStates(sim_ms=-1))
    assert "outside" in _rejected(pb.Order(id="o1", created_ms=validate.MAX_TIME_MS + 1))
    assert "outside [0," in _rejected(pb.ClockTick(tick=1, sim_ms=100, period_ms=-100))
    step_backwards = pb.TimedPlan(robot_id="r001")
    step_backwards.steps.add(resource="n1", enter_ms=2000, exit_ms=1000)
    assert "exit_ms before enter_ms" in _rejected(step_backwards)


def test_speeds_probabilities_and_durations_have_bounds():
    states = _robot_states()
    states.robots[0].speed = -3.0
    assert "speed" in _rejected(states)
    report = pb.HirReport(human_id="h1")
    report.goals.add(goal="g", probability=1.5)
    assert "probability" in _rejected(report)
    assert "duration" in _rejected(pb.HumanAssignment(id="a", human_id="h1", dwell_s=-1.0))


def test_a_plan_longer_than_the_bound_is_rejected_and_one_at_the_bound_passes():
    plan = pb.TimedPlan(plan_id="p", robot_id="r001")
    for i in range(validate.MAX_PLAN_STEPS):
        plan.steps.add(resource=f"n{i}", enter_ms=i, exit_ms=i + 1)
    assert codec.decode(*codec.encode(plan)) == plan
    plan.steps.add(resource="one-too-many", enter_ms=0, exit_ms=1)
    assert "at most" in _rejected(plan)


@pytest.mark.parametrize("bad", ["a/b", "*", "$*", "with space", "x" * 200, ".."])
def test_ids_that_cannot_be_key_chunks_are_rejected(bad):
    assert "id" in _rejected(pb.Order(id=bad, rack="R001"))
    assert "id" in _rejected(pb.RobotCommand(robot_id=bad))
    request = pb.FleetRequest(request_id="q")
    request.interrupt.robot_ids.extend(["r001", bad])
    assert "robot_ids" in _rejected(request)


@pytest.mark.parametrize(
    "message",
    [
        pb.Order(rack="R001"),
        pb.OrderCancel(reason="x"),
        pb.TimedPlan(plan_id="p"),
        pb.HumanAssignment(id="a1", target="n1"),
        pb.TickAck(tick=3),
    ],
)
def test_messages_without_the_id_they_are_about_are_rejected(message):
    assert "must not be empty" in _rejected(message)


def test_a_string_too_long_is_rejected_and_map_values_are_checked():
    assert "string of" in _rejected(pb.OrderCancel(order_id="o1", reason="x" * 5000))
    health = pb.ServiceHealth(service="sim", counters={"bus_rejected": 3}, uptime_ms=10)
    assert codec.decode(*codec.encode(health)) == health


def test_an_oversized_payload_is_refused_before_parsing():
    with pytest.raises(InvalidMessage, match="exceeds"):
        codec.decode(b"\x00" * (validate.MAX_PAYLOAD_BYTES + 1), codec.encoding_of(pb.RobotStates))

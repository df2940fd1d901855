"""Bounds checked on every decoded message (services.common.validate, via codec.decode)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


_FLOATS = [0.0, 1.5, -1.0, 0.5, 200.0, 2e6, -2e6, float("nan"), float("inf"), 1e300]
_INTS = [0, 5, 100, 2**40, validate.MAX_TIME_MS, validate.MAX_TIME_MS + 1]
_TEXTS = ["", "r001", "n1_2", "a|b", "bad key*", "x" * 5000, "é", "o-7"]


def _random_message(descriptor, draw, depth: int = 0):
    """A message of ``descriptor`` with some fields set to values near and beyond bounds."""
    from google.protobuf import message_factory
    from google.protobuf.descriptor import FieldDescriptor as F

    message = message_factory.GetMessageClass(descriptor)()
    for field in descriptor.fields:
        if not draw(st.booleans()):
            continue
        count = draw(st.integers(0, 3)) if field.is_repeated else 1
        for _ in range(count):
            if field.cpp_type == F.CPPTYPE_MESSAGE:
                if field.message_type.GetOptions().map_entry or depth > 3:
                    break
                value = _random_message(field.message_type, draw, depth + 1)
                if field.is_repeated:
                    getattr(message, field.name).add().CopyFrom(value)
                else:
                    getattr(message, field.name).CopyFrom(value)
                continue
            if field.cpp_type in (F.CPPTYPE_DOUBLE, F.CPPTYPE_FLOAT):
                value = draw(st.sampled_from(_FLOATS))
            elif field.cpp_type == F.CPPTYPE_STRING and field.type == F.TYPE_STRING:
                value = draw(st.sampled_from(_TEXTS))
            elif field.cpp_type == F.CPPTYPE_BOOL:
                value = draw(st.booleans())
            elif field.cpp_type == F.CPPTYPE_ENUM:
                value = draw(st.sampled_from([v.number for v in field.enum_type.values]))
            elif field.cpp_type in (F.CPPTYPE_INT32, F.CPPTYPE_INT64):
                value = draw(st.sampled_from(_INTS))
                if field.cpp_type == F.CPPTYPE_INT32:
                    value = min(value, 2**31 - 1)
                value = -value if draw(st.booleans()) else value
            elif field.cpp_type in (F.CPPTYPE_UINT32, F.CPPTYPE_UINT64):
                value = draw(st.sampled_from(_INTS))
                if field.cpp_type == F.CPPTYPE_UINT32:
                    value = min(value, 2**32 - 1)
            else:
                break
            if field.is_repeated:
                getattr(message, field.name).append(value)
            else:
                setattr(message, field.name, value)
    return message


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_the_compiled_fast_check_answers_as_the_interpreted_one(data):
    """Every message type of the schema, fields near and beyond every bound: the compiled
    check (check_message's fast path) says "certainly valid" exactly when _fast_ok does,
    and never for a message the walk rejects."""
    types = sorted(pb.DESCRIPTOR.message_types_by_name.values(), key=lambda d: d.name)
    descriptor = data.draw(st.sampled_from(types))
    message = _random_message(descriptor, data.draw)
    compiled = validate._compiled(descriptor)(message, 0)
    assert compiled == validate._fast_ok(message, 0)
    if compiled:
        validate._check(message, 0)  # raises if the walk rejects it

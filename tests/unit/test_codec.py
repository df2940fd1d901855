import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.common import codec
from services.common.errors import CodecError, DecodeError, UnexpectedMessage
from services.common.pb.aisle.v1 import aisle_pb2 as pb


def test_every_schema_message_is_registered():
    for name in (
        "ClockTick",
        "TickAck",
        "RobotStates",
        "HumanStates",
        "TimedPlan",
        "HumanPlan",
        "HumanInstruction",
        "HirReport",
        "Order",
        "OrderStatus",
        "HumanAssignment",
        "Event",
        "ServiceHealth",
        "WorldSnapshot",
        "RobotCommand",
    ):
        assert f"aisle.v1.{name}" in codec.MESSAGE_TYPES


def test_round_trip_of_a_timed_plan():
    plan = pb.TimedPlan(plan_id="p1", robot_id="r1", job_id="j")
    plan.steps.add(resource="n1", enter_ms=0, exit_ms=700, action=pb.STEP_ACTION_MOVE)
    plan.steps.add(resource="n1|n2", enter_ms=700, exit_ms=1400)
    payload, encoding = codec.encode(plan)
    assert encoding == "application/protobuf;aisle.v1.TimedPlan"
    assert codec.decode(payload, encoding, pb.TimedPlan) == plan


@given(
    ids=st.lists(st.from_regex(r"[A-Za-z0-9_\-]{1,12}", fullmatch=True), max_size=5),
    xs=st.lists(st.floats(-1e6, 1e6), max_size=5),
    seq=st.integers(0, 2**64 - 1),
)
def test_round_trip_of_robot_states(ids, xs, seq):
    states = pb.RobotStates(seq=seq, sim_ms=5)
    for rid, x in zip(ids, xs, strict=False):
        states.robots.add(id=rid, pose=pb.Pose2D(x=x), motion=pb.MOTION_STATE_MOVING)
    assert codec.decode(*codec.encode(states)) == states


def test_event_oneof_survives():
    event = pb.Event(seq=3, sim_ms=10, encounter=pb.Encounter(robot_id="r", human_id="h"))
    back = codec.decode(*codec.encode(event), accept=pb.Event)
    assert back.WhichOneof("kind") == "encounter"


def test_wrong_type_is_unexpected_even_if_bytes_would_parse():
    payload, encoding = codec.encode(pb.Order(id="o1", rack="R1"))
    with pytest.raises(UnexpectedMessage, match=r"expected aisle\.v1\.TimedPlan"):
        codec.decode(payload, encoding, pb.TimedPlan)


@pytest.mark.parametrize(
    ("payload", "encoding", "match"),
    [
        (b"\x01\x02", "text/plain", "not an aisle protobuf encoding"),
        (b"", "application/protobuf;aisle.v1.Nope", "unknown message type"),
        (b"\xff\xff\xff\xff", "application/protobuf;aisle.v1.TimedPlan", "not a valid"),
        (b"\x0a\x05ab", "application/protobuf;aisle.v1.TimedPlan", "not a valid"),
        (b"\x0a\x02\xff\xfe", "application/protobuf;aisle.v1.TimedPlan", "not a valid"),
    ],
)
def test_garbage_is_a_decode_error(payload, encoding, match):
    with pytest.raises(DecodeError, match=match):
        codec.decode(payload, encoding)


@given(st.binary(max_size=64))
def test_random_bytes_never_raise_anything_but_codec_errors(data):
    with contextlib.suppress(CodecError):
        codec.decode(data, codec.encoding_of(pb.RobotStates), pb.RobotStates)

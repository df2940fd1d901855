"""The simulator service's pure parts: the order it applies a cycle's inputs in, its record."""

from __future__ import annotations

import json

from services.common.bus import Received
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.sim.service import Recorder, input_order
from services.sim.world import World
from tests.unit.sim.corridor import corridor, scenario

KEYS = Keys("test")


def test_a_robots_plans_and_commands_keep_their_publication_order():
    plan = Received(KEYS.plan("r1"), pb.TimedPlan(robot_id="r1", plan_id="p1"))
    stop = Received(
        KEYS.robot_command("r1"), pb.RobotCommand(robot_id="r1", kind=pb.ROBOT_COMMAND_KIND_STOP)
    )
    later_plan = Received(KEYS.plan("r1"), pb.TimedPlan(robot_id="r1", plan_id="p2"))
    other = Received(KEYS.plan("r0"), pb.TimedPlan(robot_id="r0", plan_id="q1"))
    instruction = Received(KEYS.human_instruction("w1"), pb.HumanInstruction(human_id="w1"))
    arrived = [instruction, stop, later_plan, other, plan]
    applied = sorted(arrived, key=input_order)
    mine = [item.message for item in applied if getattr(item.message, "robot_id", "") == "r1"]
    assert [type(m).__name__ for m in mine] == ["RobotCommand", "TimedPlan", "TimedPlan"]
    assert [m.plan_id for m in mine[1:]] == ["p2", "p1"], "arrival order, not key order"
    # Other publishers' messages interleaving differently change nothing.
    interleaved = [stop, other, later_plan, instruction, plan]
    assert sorted(interleaved, key=input_order) == applied


def test_the_record_holds_applied_plans_only_when_asked(tmp_path):
    layout = corridor()
    world = World(layout, scenario({"r1": "a5"}))
    path = tmp_path / "run.jsonl"
    recorder = Recorder(path, world, scenario({"r1": "a5"}), "lockstep")
    step = pb.PlanStep(resource="a5", enter_ms=0, exit_ms=100, action=pb.STEP_ACTION_HOLD)
    plan = pb.TimedPlan(robot_id="r1", plan_id="r1-1", job_id="o1", steps=[step])
    recorder.cycle([], (), [plan])
    recorder.cycle([], (), [])
    recorder.close()
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert rows[1]["plans"] == [["r1", "r1-1", "o1", [["a5", 0, 100, pb.STEP_ACTION_HOLD]]]]
    assert "plans" not in rows[2]


def test_a_real_time_simulator_keeps_no_acknowledgements():
    """Nobody waits for them in real time: kept, they piled up for hours in the soak."""

    from services.sim.service import SimLoop

    loop = SimLoop.__new__(SimLoop)  # only the ack book is exercised
    loop._sent = 5  # the last tick sent
    loop.acks, loop.pending = {}, []
    ack = Received(KEYS.clock_ack("fleet"), pb.TickAck(tick=4, participant="fleet"))
    loop.lockstep = False
    loop._sort_in([ack])
    assert loop.acks == {} and loop.pending == []
    loop.lockstep = True
    loop._sort_in([ack])
    assert loop.acks == {4: {"fleet"}}

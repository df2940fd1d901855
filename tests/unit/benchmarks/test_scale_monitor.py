"""The scale benchmark's monitor: who counts as stuck, and what it says of them."""

import os
from types import SimpleNamespace

from benchmarks.scale import Monitor, _cpu_share, proc_cpu_s
from services.common.pb.aisle.v1 import aisle_pb2 as pb


def states(sim_ms: int, x: float, motion: int = pb.MOTION_STATE_BLOCKED) -> SimpleNamespace:
    robot = pb.RobotState(
        id="r1",
        node="n4",
        motion=motion,
        mode=pb.ROBOT_MODE_BUSY,
        plan_id="r1-7",
        delay_ms=900,
        carried_rack="R12",
        plan_step=1,
    )
    robot.pose.x = x
    return SimpleNamespace(message=pb.RobotStates(robots=[robot], sim_ms=sim_ms))


def test_a_robot_holding_a_job_and_still_past_the_bound_is_stuck_with_its_last_state():
    monitor = Monitor(stuck_s=5.0)
    monitor.on_message(states(0, 1.0))
    status = pb.OrderStatus(
        order_id="o1", status=pb.ORDER_STATUS_CODE_FETCHING, robot_id="r1", sim_ms=0
    )
    monitor.on_message(SimpleNamespace(message=status))
    for second in range(1, 5):
        monitor.on_message(states(second * 1000, 1.0))
        if second == 2:  # replanned where it stands: a wait of a minute at n4
            replan = pb.Replan(robot_id="r1", cause=pb.REPLAN_CAUSE_DELAY, detail="late 9 s")
            monitor.on_message(SimpleNamespace(message=pb.Event(replan=replan)))
            steps = [
                pb.PlanStep(resource="n3|n4", enter_ms=1000, exit_ms=2000),
                pb.PlanStep(resource="n4", enter_ms=2000, exit_ms=62_000),
                pb.PlanStep(resource="n4|n5", enter_ms=62_000, exit_ms=63_000),
            ]
            plan = pb.TimedPlan(plan_id="r1-7", robot_id="r1", steps=steps, created_ms=2000)
            monitor.on_message(SimpleNamespace(message=plan))
    assert not monitor.stuck, "still for 4 s: not yet"
    for second in range(5, 8):
        monitor.on_message(states(second * 1000, 1.0))
    assert monitor.stuck == {"r1"}
    assert monitor.stuck_state["r1"] == {
        "id": "r1",
        "node": "n4",
        "motion": "BLOCKED",
        "mode": "BUSY",
        "plan": "r1-7",
        "delay_ms": 900,
        "carried_rack": "R12",
        "order_status": "FETCHING",
        "still_s": 7.0,
        "speed": 0.0,
        "plans_while_still": 1,
        "plan_age_s": 5.0,
        "step": "1/3 n4 in -5.0 s, out +55.0 s",
        "next": "n4|n5 at +55.0 s",
        "last_replans": ["DELAY: late 9 s"],
    }


def test_a_robot_that_moves_is_not_stuck():
    monitor = Monitor(stuck_s=5.0)
    status = pb.OrderStatus(
        order_id="o1", status=pb.ORDER_STATUS_CODE_FETCHING, robot_id="r1", sim_ms=0
    )
    monitor.on_message(SimpleNamespace(message=status))
    for second in range(0, 20):
        monitor.on_message(states(second * 1000, 1.0 + second * 0.5, pb.MOTION_STATE_MOVING))
    assert not monitor.stuck and monitor.longest_still_s == 0.0


def _status(order: str, code: int, sim_ms: int) -> SimpleNamespace:
    return SimpleNamespace(
        message=pb.OrderStatus(order_id=order, status=code, robot_id="r1", sim_ms=sim_ms)
    )


def test_job_legs_run_from_the_first_report_of_a_status_to_the_first_of_the_next():
    S = pb.OrderStatusCode
    monitor = Monitor()
    for code, at in (
        (S.ORDER_STATUS_CODE_QUEUED, 0),
        (S.ORDER_STATUS_CODE_ASSIGNED, 4_000),
        (S.ORDER_STATUS_CODE_FETCHING, 4_000),
        (S.ORDER_STATUS_CODE_FETCHING, 9_000),  # replanned: a second report, not a new leg
        (S.ORDER_STATUS_CODE_DELIVERING, 64_000),
        (S.ORDER_STATUS_CODE_RETURNING, 150_000),
        (S.ORDER_STATUS_CODE_DONE, 210_000),
    ):
        monitor.on_message(_status("o1", code, at))
    for code, at in ((S.ORDER_STATUS_CODE_QUEUED, 1_000), (S.ORDER_STATUS_CODE_ASSIGNED, 3_000)):
        monitor.on_message(_status("o2", code, at))  # still fetching when the run ends
    legs = monitor.job_legs()
    assert legs["waiting"] == {"count": 2, "mean_s": 3.0, "p50_s": 4.0, "max_s": 4.0}
    assert legs["fetching"] == {"count": 1, "mean_s": 60.0, "p50_s": 60.0, "max_s": 60.0}
    assert legs["delivering"]["mean_s"] == 86.0
    assert legs["returning"]["mean_s"] == 60.0
    assert legs["job"] == {"count": 1, "mean_s": 206.0, "p50_s": 206.0, "max_s": 206.0}


def test_cpu_share_is_cpu_seconds_over_wall_seconds_of_the_second_half():
    half = [
        {"t_s": 100.0, "cpu_s": {"fleet": 50.0, "sim": 20.0}},
        {"t_s": 150.0, "cpu_s": {"fleet": 90.0, "sim": 30.0}},
        {"t_s": 200.0, "cpu_s": {"fleet": 140.0, "sim": 45.0, "hap": 3.0}},
    ]
    assert _cpu_share(half) == {"fleet": 0.9, "sim": 0.25}
    assert _cpu_share(half[:1]) == {}


def test_proc_cpu_s_reads_this_process_and_none_for_a_gone_one():
    before = proc_cpu_s(os.getpid())
    sum(range(2_000_000))
    after = proc_cpu_s(os.getpid())
    assert before is not None and after is not None and after >= before > 0
    assert proc_cpu_s(2**22 + 12345) is None


def test_an_unplanned_order_waits_for_its_rack_while_another_order_holds_it():
    monitor = Monitor()

    def offer(order_id: str, rack: str) -> None:
        monitor.on_message(SimpleNamespace(message=pb.Order(id=order_id, rack=rack)))

    def report(order_id: str, status: int) -> None:
        monitor.on_message(
            SimpleNamespace(message=pb.OrderStatus(order_id=order_id, status=status))
        )

    offer("o1", "R1")
    report("o1", pb.ORDER_STATUS_CODE_FETCHING)
    offer("o2", "R1")  # the same rack: out on o1
    offer("o3", "R2")  # a free rack: the fleet's backlog
    counts = monitor.counts()
    assert (counts["unplanned"], counts["waiting_for_rack"]) == (2, 1)
    report("o1", pb.ORDER_STATUS_CODE_DONE)
    assert monitor.counts()["waiting_for_rack"] == 0
    report("o2", pb.ORDER_STATUS_CODE_FETCHING)
    report("o3", pb.ORDER_STATUS_CODE_FAILED)
    counts = monitor.counts()
    assert (counts["unplanned"], counts["waiting_for_rack"]) == (0, 0)

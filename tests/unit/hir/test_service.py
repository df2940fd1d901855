"""The hir service's pure part: which workers it watches, and the reports it makes."""

from __future__ import annotations

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.hir.service import IntentionService
from tests.unit.sim.corridor import corridor


def _states(x: float, y: float, activity: int) -> pb.HumanStates:
    states = pb.HumanStates(sim_ms=0)
    human = states.humans.add(id="w1", activity=activity)  # type: ignore[call-overload]
    human.pose.x, human.pose.y = x, y
    return states


def _service() -> IntentionService:
    layout = corridor()
    service = IntentionService(layout, "phir")
    walkway = sorted(n for n in layout.nodes if n.startswith("h"))
    plan = pb.HumanPlan(human_id="w1", nodes=walkway[:4])
    service.follow(pb.HumanInstruction(human_id="w1", kind=pb.INSTRUCTION_KIND_FOLLOW, plan=plan))
    return service


def test_a_worker_off_their_path_deviates_but_not_while_at_work_on_their_task():
    service = _service()
    far = [service.humans(_states(0.0, 40.0, pb.HUMAN_ACTIVITY_WALKING)) for _ in range(8)]
    assert far[-1] and far[-1][0].deviating, "walking far off the path is a deviation"
    at_work = service.humans(_states(0.0, 40.0, pb.HUMAN_ACTIVITY_DWELLING))
    assert [r.deviating for r in at_work] == [False], "one report: the alarm clears"
    assert service.humans(_states(0.0, 40.0, pb.HUMAN_ACTIVITY_DWELLING)) == []

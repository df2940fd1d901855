"""The ``hir`` service: human intention recognition for every worker, on the bus.

It takes part in the simulator's clock as ``hir``. It learns each worker's plan from the
instructions the human-aware planner sends (``humans/<id>/instruction``, FOLLOW), watches
the workers' positions every cycle, and for each worker on a plan runs the estimator of its
mode: ``phir`` (the paper's HIR: deviation detection, HMM goal estimation, decision rule) or
``shir`` (the simple baseline). While a worker deviates it publishes a ``HirReport`` every
cycle (deviating flag, per-goal probabilities, predicted paths, sim stamp) on
``hir/<human>``, and one more when the alarm clears. A worker dwelling at their task is not
watched (they are at work, not walking anywhere): their alarm clears. Reports use the
reliable high-priority profile, so in lockstep the planner has tick *k*'s reports before
tick *k+1*.

A robot standing still on a lane that is also a walkway removes that edge from the road
graph (the distance matrix F is recomputed) until it moves on.
"""

from __future__ import annotations

from pydantic import Field

from services.common.bus import BusInputs, QoS
from services.common.clock import LockstepParticipant
from services.common.heap import tune_collector
from services.common.keys import Keys
from services.common.layout import Layout, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import is_lane
from services.common.runtime import ServiceContext, service_context
from services.common.settings import ServiceSettings
from services.hir.estimator import HumanIntentionRecognizer, Prediction, RoadGraph, SimpleHIR

_STANDING = frozenset(
    {
        pb.MOTION_STATE_STOPPED,
        pb.MOTION_STATE_WAITING,
        pb.MOTION_STATE_BLOCKED,
        pb.MOTION_STATE_SAFETY_STOP,
        pb.MOTION_STATE_LIFTING,
        pb.MOTION_STATE_SETTING_DOWN,
    }
)


class HirSettings(ServiceSettings):
    """Settings of the intention recognition service (env prefix ``AISLE_``)."""

    layout: str = Field("default", description="the warehouse layout (the simulator's)")
    hir_mode: str = Field("phir", pattern="^(shir|phir)$", description="phir or shir")


class IntentionService:
    """Per-worker estimators, the road graph and the reports (pure apart from messages)."""

    def __init__(self, layout: Layout, mode: str) -> None:
        self.layout, self.mode = layout, mode
        self.graph = RoadGraph.from_layout(layout)
        self.goals = list(layout.human_goals)
        self.estimators: dict[str, HumanIntentionRecognizer | SimpleHIR] = {}
        self.deviating: dict[str, bool] = {}
        self.human_edges = {frozenset(e) for e in layout.human_edges}
        self.blocked: set[frozenset[str]] = set()
        self.seq = 0

    def follow(self, instruction: pb.HumanInstruction) -> None:
        """A worker got a new plan: (re)start watching them on it."""
        nodes = [n for n in instruction.plan.nodes if n in self.graph.index]
        if instruction.kind != pb.INSTRUCTION_KIND_FOLLOW or len(nodes) < 2:
            return
        estimator = self.estimators.get(instruction.human_id)
        if estimator is None:
            self.estimators[instruction.human_id] = (
                HumanIntentionRecognizer(self.graph, self.goals, nodes)
                if self.mode == "phir"
                else SimpleHIR(self.graph, nodes)
            )
        else:
            estimator.set_path(nodes)

    def robots(self, states: pb.RobotStates) -> None:
        """Block walkway edges where robots stand on them; unblock those they left."""
        now = {
            frozenset(r.node.split("|"))
            for r in states.robots
            if is_lane(r.node) and r.motion in _STANDING
        } & self.human_edges
        for edge in sorted(now - self.blocked, key=sorted):
            self.graph.block_edge(*sorted(edge))
        for edge in sorted(self.blocked - now, key=sorted):
            self.graph.unblock_edge(*sorted(edge))
        self.blocked = now

    def humans(self, states: pb.HumanStates) -> list[pb.HirReport]:
        """One cycle for every watched worker; the reports to publish."""
        reports = []
        for state in states.humans:
            estimator = self.estimators.get(state.id)
            if estimator is None:
                continue
            was = self.deviating.get(state.id, False)
            if state.activity == pb.HUMAN_ACTIVITY_DWELLING:
                # At work on their task (often beside the walkway, off the path's nodes): not
                # walking anywhere, so not deviating. Without this a pick beside a rack read
                # as a deviation, and each reaction's new plan restarted the pick, for good.
                self.deviating[state.id] = False
                if was:
                    reports.append(self._report(state, Prediction(False, {}, True, [])))
                continue
            prediction = estimator.update(state.pose.x, state.pose.y)
            self.deviating[state.id] = prediction.deviating
            if prediction.deviating or was:
                reports.append(self._report(state, prediction))
        return reports

    def _report(self, state: pb.HumanState, prediction: Prediction) -> pb.HirReport:
        self.seq += 1
        report = pb.HirReport(
            human_id=state.id,
            deviating=prediction.deviating,
            original_goal_likely=prediction.original_goal_likely,
            mode=self.mode,
            seq=self.seq,
            sim_ms=state.sim_ms,
        )
        for goal, probability in sorted(prediction.probabilities.items()):
            report.goals.add(goal=goal, probability=probability)
        for path in prediction.paths:
            report.paths.add(goal=path.goal, nodes=list(path.nodes), probability=path.probability)
        return report


def bus_inputs(keys: Keys) -> BusInputs:
    """What intention recognition takes from the bus (its tick inputs)."""
    return BusInputs(
        service="hir",
        subscribes=(
            (keys.human_states(), pb.HumanStates),
            (keys.robot_states(), pb.RobotStates),
            (keys.human_instruction(), pb.HumanInstruction),
        ),
        lockstep=True,
    )


def run_hir(settings: HirSettings) -> int:
    """Run the intention recognition service until stopped."""
    with service_context("hir", settings) as ctx:
        service = IntentionService(load_layout(settings.layout), settings.hir_mode)
        ctx.log.info("collector tuned", extra={"frozen_objects": tune_collector()})
        return _loop(ctx, service)


def _loop(ctx: ServiceContext, service: IntentionService) -> int:
    keys = ctx.keys
    participant = LockstepParticipant(ctx.bus, "hir", inputs=bus_inputs(keys).subscribes)
    ctx.health_counters = lambda: {
        "watched": len(service.estimators),
        "deviating": sum(service.deviating.values()),
        "blocked_edges": len(service.blocked),
    }
    participant.start()
    while not ctx.stopping.is_set():
        step = participant.next_tick(timeout=0.5)
        if step is None:
            continue
        tick, inputs = step
        # In arrival order, every worker state (one per world step: a tick may bring several,
        # see the simulator's steps_per_tick): the deviation rule counts samples.
        for item in inputs:
            message = item.message
            if isinstance(message, pb.HumanInstruction):
                service.follow(message)
            elif isinstance(message, pb.RobotStates):
                service.robots(message)
            elif isinstance(message, pb.HumanStates):
                for report in service.humans(message):
                    ctx.bus.publish(keys.hir(report.human_id), report, QoS.COMMAND)
        participant.ack(tick)
    return 0

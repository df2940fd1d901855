"""The live view of the warehouse the gateway keeps in memory (thread-safe, pure).

The bus bridge writes it (robot and worker states, plans, instructions, HIR reports, events);
the HTTP handlers and the SSE stream read it. Nothing here is durable: after a restart it is
rebuilt from the bus within a cycle (states are published every cycle).

For the stream, every change bumps a version number: robots and workers are "latest value"
(``robots_version``, ``humans_version``), and discrete changes (orders, assignments, events)
go into a bounded feed of ``(seq, kind, data)`` that a stream client reads from the
position it last saw (:meth:`LiveState.feed_since`).

Service health comes from the services' liveliness tokens (``alive/<service>/<instance>``):
zenoh announces a token when it is declared and withdraws it within milliseconds of its
session ending, so the dashboard's health panel needs no polling.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from typing import Any

from google.protobuf.json_format import MessageToDict
from google.protobuf.message import Message

from services.common.pb.aisle.v1 import aisle_pb2 as pb

EXPECTED_SERVICES = ("sim", "fleet", "hir", "hap", "gateway")
"""The services a site runs; each is listed (alive or not) even before its token is seen."""


def enum_name(enum: Any, value: int, prefix: str) -> str:
    """``ROBOT_MODE_BUSY`` -> ``busy`` (``unspecified`` for unknown values)."""
    try:
        name: str = enum.Name(value)
    except ValueError:
        return "unspecified"
    return name.removeprefix(prefix).lower()


def robot_dict(state: pb.RobotState) -> dict[str, Any]:
    """The JSON form of one robot state."""
    return {
        "id": state.id,
        **_motion(state),
        "mode": enum_name(pb.RobotMode, state.mode, "ROBOT_MODE_"),
        "motion": enum_name(pb.MotionState, state.motion, "MOTION_STATE_"),
        "node": state.node,
        "heading_to": state.heading_to,
        "carried_rack": state.carried_rack,
        "plan_id": state.plan_id,
        "plan_step": state.plan_step,
        "delay_ms": state.delay_ms,
        "sim_ms": state.sim_ms,
    }


def _motion(state: pb.RobotState | pb.HumanState) -> dict[str, float]:
    """Pose and speed of a robot or worker state, rounded to the millimetre."""
    pose = state.pose
    return {
        "x": round(pose.x, 3),
        "y": round(pose.y, 3),
        "theta": round(pose.theta, 3),
        "speed": round(state.speed, 3),
    }


def human_dict(state: pb.HumanState) -> dict[str, Any]:
    """The JSON form of one worker state."""
    return {
        "id": state.id,
        **_motion(state),
        "activity": enum_name(pb.HumanActivity, state.activity, "HUMAN_ACTIVITY_"),
        "plan_id": state.plan_id,
        "assignment_id": state.assignment_id,
        "current_node": state.current_node,
        "next_node": state.next_node,
        "sim_ms": state.sim_ms,
    }


def instruction_dict(instruction: pb.HumanInstruction) -> dict[str, Any]:
    """The JSON form of a worker instruction (with its plan's nodes)."""
    return {
        "kind": enum_name(pb.InstructionKind, instruction.kind, "INSTRUCTION_KIND_"),
        "reason": instruction.reason,
        "deviated": instruction.deviated,
        "plan_id": instruction.plan.plan_id,
        "plan": list(instruction.plan.nodes),
        "assignment_id": instruction.plan.assignment_id,
        "sim_ms": instruction.sim_ms,
    }


def hir_dict(report: pb.HirReport) -> dict[str, Any]:
    """The JSON form of an intention-recognition report."""
    return {
        "deviating": report.deviating,
        "goals": [{"goal": g.goal, "probability": round(g.probability, 4)} for g in report.goals],
        "paths": [
            {"goal": p.goal, "nodes": list(p.nodes), "probability": round(p.probability, 4)}
            for p in report.paths
        ],
        "original_goal_likely": report.original_goal_likely,
        "mode": report.mode,
        "sim_ms": report.sim_ms,
    }


def event_dict(event: pb.Event, n: int) -> dict[str, Any]:
    """The JSON form of a bus event; ``robots`` / ``humans`` name who it concerns."""
    kind = event.WhichOneof("kind") or "unknown"
    body: Message | None = getattr(event, kind) if kind != "unknown" else None
    data = (
        MessageToDict(
            body, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )
        if body is not None
        else {}
    )
    robots = [str(data[k]) for k in ("robot_id", "robot_a", "robot_b") if data.get(k)]
    humans = [str(data["human_id"])] if data.get("human_id") else []
    return {
        "n": n,
        "kind": kind,
        "seq": event.seq,
        "sim_ms": event.sim_ms,
        "at": time.time(),
        "robots": robots,
        "humans": humans,
        "data": data,
    }


class LiveState:
    """Latest robots, workers, plans, instructions, HIR reports and recent events."""

    def __init__(self, events_kept: int = 2000, feed_kept: int = 5000) -> None:
        self._lock = threading.Lock()
        self._versions = itertools.count(1)
        self.version = 0
        self.sim_ms = 0
        self._robot_states: pb.RobotStates | None = None
        self._robots: dict[str, dict[str, Any]] | None = {}
        self.robots_version = 0
        self.humans: dict[str, dict[str, Any]] = {}
        self.humans_version = 0
        self.plans: dict[str, dict[str, Any]] = {}
        self.racks: dict[str, dict[str, str]] = {}
        self.counters: dict[str, int] = {}
        self.world_version = 0
        self.instructions: dict[str, dict[str, Any]] = {}
        self.hir: dict[str, dict[str, Any]] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=events_kept)
        self._event_n = itertools.count(1)
        self.feed: deque[tuple[int, str, dict[str, Any]]] = deque(maxlen=feed_kept)
        self.feed_seq = 0
        self.services: dict[str, dict[str, float]] = {name: {} for name in EXPECTED_SERVICES}
        """Alive instances of each service, with the wall time each token appeared."""

    def _bump(self) -> int:
        self.version = next(self._versions)
        return self.version

    # writers (the bus bridge) ------------------------------------------------------------
    def set_robots(self, states: pb.RobotStates) -> None:
        """Replace the robot states with one cycle's (kept as received: their JSON form is
        made when first read, so ten cycles a second of 800 robots cost nothing unread)."""
        with self._lock:
            self._robot_states, self._robots = states, None
            self.sim_ms = max(self.sim_ms, int(states.sim_ms))
            self.robots_version = self._bump()

    @property
    def robots(self) -> dict[str, dict[str, Any]]:
        """The latest robot states by id, in their JSON form (readers hold the lock)."""
        robots = self._robots
        if robots is None:
            states = self._robot_states
            robots = {} if states is None else {s.id: robot_dict(s) for s in states.robots}
            self._robots = robots
        return robots

    def set_humans(self, states: pb.HumanStates) -> None:
        """Replace the worker states with one cycle's."""
        humans = {s.id: human_dict(s) for s in states.humans}
        with self._lock:
            self.humans = humans
            self.sim_ms = max(self.sim_ms, int(states.sim_ms))
            self.humans_version = self._bump()

    def set_world(self, snapshot: pb.WorldSnapshot) -> None:
        """Take the racks and the judge's counters from the simulator's world state."""
        racks = {
            r.id: {"id": r.id, "node": r.node, "carried_by": r.carried_by} for r in snapshot.racks
        }
        counters = MessageToDict(
            snapshot.counters,
            preserving_proto_field_name=True,
            always_print_fields_with_no_presence=True,
        )
        with self._lock:
            changed = racks != self.racks or counters != self.counters
            self.racks, self.counters = racks, {k: int(v) for k, v in counters.items()}
            self.sim_ms = max(self.sim_ms, int(snapshot.sim_ms))
            if changed:
                self.world_version = self._bump()

    def world(self) -> dict[str, Any]:
        """Racks (where each stands or who carries it) and the simulator's counters."""
        with self._lock:
            return {"racks": list(self.racks.values()), "counters": dict(self.counters)}

    def set_plan(self, plan: pb.TimedPlan) -> None:
        """Remember a robot's latest plan (its resources in order)."""
        entry = {
            "plan_id": plan.plan_id,
            "job_id": plan.job_id,
            "resources": [step.resource for step in plan.steps],
            "end_ms": plan.steps[-1].exit_ms if plan.steps else 0,
        }
        with self._lock:
            self.plans[plan.robot_id] = entry
            self.robots_version = self._bump()

    def set_instruction(self, instruction: pb.HumanInstruction) -> None:
        """Remember a worker's latest instruction."""
        entry = instruction_dict(instruction)
        with self._lock:
            self.instructions[instruction.human_id] = entry
            self.humans_version = self._bump()

    def set_hir(self, report: pb.HirReport) -> None:
        """Remember a worker's latest intention-recognition report."""
        entry = hir_dict(report)
        with self._lock:
            self.hir[report.human_id] = entry
            self.humans_version = self._bump()

    def add_event(self, event: pb.Event) -> dict[str, Any]:
        """Keep a bus event; returns its JSON form."""
        with self._lock:
            entry = event_dict(event, next(self._event_n))
            self.events.append(entry)
            self._feed("event", entry)
        return entry

    def set_alive(self, service: str, instance: str, alive: bool) -> None:
        """Note that ``service``'s ``instance`` declared (or lost) its liveliness token; a
        change is announced to stream clients as a ``service`` entry (its new state)."""
        with self._lock:
            instances = self.services.setdefault(service, {})
            if alive == (instance in instances):
                return
            if alive:
                instances[instance] = time.time()
            else:
                del instances[instance]
            self._feed("service", self._service(service))

    def forget_liveliness(self) -> None:
        """Forget every token (the bus is gone: nothing is known to be alive), announcing
        each service that was alive as not."""
        with self._lock:
            for service, instances in self.services.items():
                if instances:
                    instances.clear()
                    self._feed("service", self._service(service))

    def service_list(self) -> list[dict[str, Any]]:
        """Every known service: whether any instance is alive, and its instances."""
        with self._lock:
            return [self._service(name) for name in sorted(self.services)]

    def _service(self, service: str) -> dict[str, Any]:
        instances = self.services.get(service, {})
        return {
            "service": service,
            "alive": bool(instances),
            "instances": [
                {"instance": name, "since": since} for name, since in sorted(instances.items())
            ],
        }

    def push(self, kind: str, data: dict[str, Any]) -> None:
        """Announce a discrete change (``order``, ``assignment``) to stream clients."""
        with self._lock:
            self._feed(kind, data)

    def _feed(self, kind: str, data: dict[str, Any]) -> None:
        self._bump()
        self.feed_seq += 1
        self.feed.append((self.feed_seq, kind, data))

    # readers -----------------------------------------------------------------------------
    def robot_list(self) -> list[dict[str, Any]]:
        """Every robot with its current plan."""
        with self._lock:
            return [
                {**robot, "plan": self.plans.get(robot_id)}
                for robot_id, robot in sorted(self.robots.items())
            ]

    def robot(self, robot_id: str) -> dict[str, Any] | None:
        """One robot with its plan, or None."""
        with self._lock:
            robot = self.robots.get(robot_id)
            return None if robot is None else {**robot, "plan": self.plans.get(robot_id)}

    def human_list(self) -> list[dict[str, Any]]:
        """Every worker with their instruction and HIR report."""
        with self._lock:
            return [self._human(h) for h in sorted(self.humans)]

    def human(self, human_id: str) -> dict[str, Any] | None:
        """One worker with their instruction and HIR report, or None."""
        with self._lock:
            return self._human(human_id) if human_id in self.humans else None

    def _human(self, human_id: str) -> dict[str, Any]:
        instruction = self.instructions.get(human_id)
        hir = self.hir.get(human_id)
        return {
            **self.humans[human_id],
            "plan": instruction["plan"] if instruction else [],
            "instruction": instruction,
            "deviating": bool(hir and hir["deviating"])
            or bool(instruction and instruction["deviated"]),
            "hir": hir,
        }

    def recent_events(
        self,
        kinds: set[str] | None = None,
        robot: str | None = None,
        human: str | None = None,
        since_ms: int | None = None,
        limit: int = 100,
    ) -> list[dict[str, Any]]:
        """Recent events, newest first, filtered."""
        with self._lock:
            events = list(self.events)
        out: list[dict[str, Any]] = []
        for event in reversed(events):
            if kinds and event["kind"] not in kinds:
                continue
            if robot is not None and robot not in event["robots"]:
                continue
            if human is not None and human not in event["humans"]:
                continue
            if since_ms is not None and event["sim_ms"] < since_ms:
                continue
            out.append(event)
            if len(out) >= limit:
                break
        return out

    def feed_since(self, seq: int) -> tuple[list[tuple[int, str, dict[str, Any]]], bool]:
        """Feed entries after feed position ``seq``, and whether some of them were already
        dropped (the client fell too far behind and must start from a fresh snapshot)."""
        with self._lock:
            entries = [e for e in self.feed if e[0] > seq]
            lost = bool(self.feed) and self.feed[0][0] > seq + 1
            return entries, lost

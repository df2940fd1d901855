"""What the gateway does with each message from the bus (pure: no zenoh).

:class:`Ingest` is called by the bus bridge's worker thread (never on a zenoh thread) with
each decoded message, and by unit tests directly. It writes orders, statuses and assignments
to the :class:`Store`, keeps the :class:`LiveState` current, counts events in the metrics
and announces changes to stream clients.
"""

from __future__ import annotations

import logging
from typing import Any

from google.protobuf.message import Message

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.live import LiveState
from services.gateway.metrics import GatewayMetrics
from services.gateway.store import Store

log = logging.getLogger("aisle.gateway")


def order_out(order: dict[str, Any]) -> dict[str, Any]:
    """The JSON form of a stored order for the stream (no log)."""
    return {k: v for k, v in order.items() if k != "log"}


class Ingest:
    """Apply bus messages to the store, the live state and the metrics."""

    def __init__(self, store: Store, live: LiveState, metrics: GatewayMetrics) -> None:
        self.store, self.live, self.metrics = store, live, metrics
        self._active: set[str] = set()  # assignments already marked active

    def handle(self, message: Message) -> None:
        """Apply one decoded message (unknown types are ignored)."""
        if isinstance(message, pb.RobotStates):
            self.live.set_robots(message)
        elif isinstance(message, pb.HumanStates):
            self.live.set_humans(message)
            for human in message.humans:
                if human.assignment_id and human.assignment_id not in self._active:
                    self._active.add(human.assignment_id)
                    if self.store.set_assignment_status(human.assignment_id, "active"):
                        self._announce_assignment(human.assignment_id)
        elif isinstance(message, pb.OrderStatus):
            self.apply_status(message)
        elif isinstance(message, pb.Order):
            if self.store.record_bus_order(message):
                order = self.store.get_order(message.id)
                if order is not None:
                    log.debug("order seen on the bus", extra={"order": message.id})
                    self.live.push("order", order_out(order))
        elif isinstance(message, pb.Event):
            self.live.add_event(message)
            self.metrics.observe_event(message)
            if message.WhichOneof("kind") == "human_task_done":
                done = message.human_task_done
                if self.store.set_assignment_status(done.assignment_id, "done", done.node):
                    self._announce_assignment(done.assignment_id)
        elif isinstance(message, pb.WorldSnapshot):
            self.live.set_world(message)
        elif isinstance(message, pb.TimedPlan):
            self.live.set_plan(message)
        elif isinstance(message, pb.HumanInstruction):
            self.live.set_instruction(message)
        elif isinstance(message, pb.HirReport):
            self.live.set_hir(message)
        elif isinstance(message, pb.HumanAssignment) and self.store.record_bus_assignment(message):
            self._announce_assignment(message.id)

    def apply_status(self, status: pb.OrderStatus) -> bool:
        """Write one order status (idempotently); True if it changed anything."""
        order = self.store.apply_status(status)
        if order is None:
            return False
        self.live.push("order", order_out(order))
        return True

    def _announce_assignment(self, assignment_id: str) -> None:
        assignment = self.store.get_assignment(assignment_id)
        if assignment is not None:
            self.live.push("assignment", assignment)

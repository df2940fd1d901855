"""Orders, jobs and their life cycle (pure: no zenoh).

An order names a rack, or a SKU (any rack holding it will do), and optionally a picking
station (else the least loaded one when it is assigned, and, once its rack is lifted, the
station the robot would reach first: see :mod:`services.fleet.manager`). It becomes a
*job* for one robot, which goes through the phases of the paper's planner:

==========  ===============================================  ========================
phase       the robot's plan                                 order status
==========  ===============================================  ========================
FETCH       drive to the rack's node, lift it                fetching
DELIVER     carry it through the station queue to the        delivering, then
            station and stand there for the pick             at_station on arrival
RETURN      carry it to a free storage node, set it down     returning
(done)      the robot is free and drives to a charger        done
==========  ===============================================  ========================

Queue slots are resources like any other node, so robots queue in front of a busy station
by waiting in their reserved windows. The return node is the free storage node nearest to
the station (not necessarily the rack's old one). A cancelled order whose rack is already
lifted still takes the rack back to storage (its status is ``cancelled`` at once, with the
reason). Every status change is kept in the job's log with its sim time and reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from services.common.pb.aisle.v1 import aisle_pb2 as pb

OPEN_STATUSES = frozenset(
    {
        pb.ORDER_STATUS_CODE_QUEUED,
        pb.ORDER_STATUS_CODE_ASSIGNED,
        pb.ORDER_STATUS_CODE_FETCHING,
        pb.ORDER_STATUS_CODE_DELIVERING,
        pb.ORDER_STATUS_CODE_AT_STATION,
        pb.ORDER_STATUS_CODE_RETURNING,
    }
)
"""Statuses of an order that is not finished."""


class Phase(StrEnum):
    """Where a job is."""

    WAITING = "waiting"  # not assigned yet
    FETCH = "fetch"
    DELIVER = "deliver"
    RETURN = "return"
    DONE = "done"


@dataclass
class Job:
    """One order's work and its history."""

    order: pb.Order
    rack: str = ""
    station: str = ""
    robot: str = ""
    phase: Phase = Phase.WAITING
    storage: str = ""  # where the rack goes back
    status: int = pb.ORDER_STATUS_CODE_QUEUED
    reason: str = ""
    cancelled: bool = False
    synthetic: bool = False  # a recovery job (a rack found on a robot), not an order
    log: list[pb.OrderStatus] = field(default_factory=list)

    @property
    def id(self) -> str:
        """The order id (a job is named after its order)."""
        return self.order.id

    @property
    def open(self) -> bool:
        """Whether the order is still in progress (or waiting)."""
        return self.status in OPEN_STATUSES

    def set_status(self, status: int, now_ms: int, reason: str = "") -> pb.OrderStatus:
        """Move to ``status``; returns the status message to publish."""
        self.status = status
        self.reason = reason
        message = pb.OrderStatus(
            order_id=self.id,
            status=status,  # type: ignore[arg-type]
            robot_id=self.robot,
            rack=self.rack,
            station=self.station,
            reason=reason,
            seq=len(self.log) + 1,
            sim_ms=now_ms,
        )
        self.log.append(message)
        return message

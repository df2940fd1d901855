"""Request and response models of the REST API (they are what ``/docs`` shows)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

NO_NUL = r"^[^\x00]*$"
"""Free text that is stored: no NUL character (PostgreSQL text cannot hold one)."""


def utc(timestamp: float) -> datetime:
    """A unix timestamp as an aware UTC datetime."""
    return datetime.fromtimestamp(timestamp, UTC)


class ErrorItem(BaseModel):
    """One problem with a request; ``loc`` names the field (``["body", "rack"]``)."""

    loc: list[str | int]
    msg: str
    type: str


class ErrorOut(BaseModel):
    """An error: ``detail`` is a message, or a list of problems naming their fields."""

    detail: str | list[ErrorItem]
    message: str | None = None


# ---------------------------------------------------------------------------------- orders
class OrderIn(BaseModel):
    """A new order: exactly one of ``rack`` or ``sku`` (with ``quantity``)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"rack": "R001"}, {"sku": "SKU-0001", "quantity": 2}]},
    )

    rack: str | None = Field(None, min_length=1, max_length=128, description="a rack id")
    sku: str | None = Field(None, min_length=1, max_length=128, description="a SKU")
    quantity: int = Field(1, ge=1, le=1_000_000, description="units of the SKU")
    station: str | None = Field(
        None,
        min_length=1,
        max_length=128,
        description="a station id; default: the one the robot reaches first",
    )
    priority: int = Field(0, ge=-1000, le=1000, description="higher goes first")


class OrderAccepted(BaseModel):
    """What ``POST /v1/orders`` returns once the order is on disk."""

    id: str
    status: str


class OrderLogEntry(BaseModel):
    """One status change of an order, with its reason."""

    status: str
    robot: str
    reason: str
    source: Literal["gateway", "fleet", "bus"] | str
    seq: int = Field(description="the fleet manager's sequence number (0 for the gateway's)")
    sim_ms: int
    at: datetime


class OrderOut(BaseModel):
    """An order and where it stands."""

    id: str
    rack: str
    sku: str
    quantity: int
    station: str
    priority: int
    status: str
    robot: str
    reason: str
    source: str = Field(description="'api' (posted here) or 'bus' (e.g. a scenario's)")
    cancel_requested: bool
    created_at: datetime
    updated_at: datetime
    log: list[OrderLogEntry] | None = None

    @classmethod
    def of(cls, order: dict[str, Any]) -> OrderOut:
        """From a store row."""
        data = dict(order)
        data["created_at"] = utc(order["created_at"])
        data["updated_at"] = utc(order["updated_at"])
        if "log" in order:
            data["log"] = [{**e, "at": utc(e["at"])} for e in order["log"]]
        return cls(**data)


class OrderPage(BaseModel):
    """A page of orders, newest first."""

    items: list[OrderOut]
    total: int
    offset: int
    limit: int
    next_offset: int | None


class CancelIn(BaseModel):
    """An optional reason for a cancellation."""

    model_config = ConfigDict(extra="forbid")

    reason: str = Field("cancelled by the API", max_length=500, pattern=NO_NUL)


# ---------------------------------------------------------------------------------- humans
class AssignmentIn(BaseModel):
    """A task for a worker: ``pick`` at a rack or ``maintenance`` at a node."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"kind": "pick", "target": "R010", "dwell_s": 20}]},
    )

    kind: Literal["pick", "maintenance"]
    target: str = Field(min_length=1, max_length=128, description="a node id or a rack id")
    dwell_s: float = Field(
        10.0, ge=0, le=3600, allow_inf_nan=False, description="time to work at the target"
    )


class AssignmentOut(BaseModel):
    """A worker's assignment and its outcome."""

    id: str
    human: str
    kind: str
    target: str
    dwell_s: float
    status: str = Field(description="accepted, sent, active or done")
    source: str
    node: str = Field(description="where the worker finished it (once done)")
    created_at: datetime
    updated_at: datetime

    @classmethod
    def of(cls, assignment: dict[str, Any]) -> AssignmentOut:
        """From a store row."""
        return cls(
            **{
                **assignment,
                "created_at": utc(assignment["created_at"]),
                "updated_at": utc(assignment["updated_at"]),
            }
        )


class GoalOut(BaseModel):
    """A predicted goal of a worker."""

    goal: str
    probability: float


class PathOut(BaseModel):
    """A predicted path of a worker."""

    goal: str
    nodes: list[str]
    probability: float


class HirOut(BaseModel):
    """The latest intention-recognition report of a worker."""

    deviating: bool
    goals: list[GoalOut]
    paths: list[PathOut]
    original_goal_likely: bool
    mode: str
    sim_ms: int


class InstructionOut(BaseModel):
    """The latest instruction the human-aware planner gave a worker."""

    kind: str
    reason: str
    deviated: bool
    plan_id: str
    plan: list[str]
    assignment_id: str
    sim_ms: int


class HumanOut(BaseModel):
    """A worker: position, current plan and instruction, deviating flag, predicted goals."""

    id: str
    x: float
    y: float
    theta: float
    speed: float
    activity: str
    plan_id: str
    assignment_id: str
    current_node: str
    next_node: str
    sim_ms: int
    plan: list[str]
    instruction: InstructionOut | None
    deviating: bool
    hir: HirOut | None
    assignments: list[AssignmentOut] | None = None


# ---------------------------------------------------------------------------------- robots
class RobotPlanOut(BaseModel):
    """A robot's latest timed plan (the resources it reserved, in order)."""

    plan_id: str
    job_id: str
    resources: list[str]
    end_ms: int


class RobotOut(BaseModel):
    """A robot as the simulator reports it, with its plan and order."""

    id: str
    x: float
    y: float
    theta: float
    speed: float
    mode: str
    motion: str
    node: str
    heading_to: str
    carried_rack: str
    plan_id: str
    plan_step: int
    delay_ms: int
    sim_ms: int
    plan: RobotPlanOut | None
    order: str | None = Field(None, description="the open order the robot works on")


class CommandIn(BaseModel):
    """An optional reason for a robot command."""

    model_config = ConfigDict(extra="forbid")

    reason: str = Field("", max_length=500, pattern=NO_NUL)


class CommandOut(BaseModel):
    """A robot command the gateway published."""

    robot: str
    command: Literal["decommission", "recommission"]
    reason: str


# ---------------------------------------------------------------------------------- events
class EventOut(BaseModel):
    """A bus event (delivery, encounter, collision, replan ...)."""

    n: int = Field(description="the gateway's running number of the event")
    kind: str
    seq: int
    sim_ms: int
    at: float = Field(description="unix time the gateway received it")
    robots: list[str]
    humans: list[str]
    data: dict[str, Any]


class EventsOut(BaseModel):
    """Recent events, newest first."""

    items: list[EventOut]


class HealthOut(BaseModel):
    """Liveness or readiness."""

    status: str
    bus: bool | None = None
    database: bool | None = None


class ServiceInstanceOut(BaseModel):
    """One running instance of a service (its liveliness token)."""

    instance: str = Field(description="the instance name (the host's name by default)")
    since: float = Field(description="unix time the gateway saw its token appear")


class ServiceOut(BaseModel):
    """A service of the site and whether it is alive, from the liveliness tokens."""

    service: str
    alive: bool = Field(description="whether at least one instance holds a liveliness token")
    instances: list[ServiceInstanceOut]


def split_csv(values: list[str] | None) -> list[str]:
    """``?status=a,b&status=c`` -> ``["a", "b", "c"]``."""
    out: list[str] = []
    for value in values or []:
        out += [v.strip() for v in value.split(",") if v.strip()]
    return out

"""``/v1/layout`` and ``/v1/events``: the floor and what happened recently."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from services.gateway.api.deps import GatewayDep
from services.gateway.api.schemas import EventOut, EventsOut, split_csv

router = APIRouter(tags=["layout and events"])


@router.get("/v1/layout", summary="The warehouse layout (aisle-layout/1)")
def get_layout(gw: GatewayDep) -> dict[str, Any]:
    """Nodes, lanes, racks with their SKUs, stations, chargers, the human graph and the
    safety radii, in the ``aisle-layout/1`` format (docs/layout-format.md)."""
    return gw.layout_json


@router.get("/v1/events", response_model=EventsOut, summary="Recent events, newest first")
def list_events(
    gw: GatewayDep,
    kind: Annotated[
        list[str] | None,
        Query(
            description="event kinds, repeatable or comma-separated: rack_delivered, "
            "human_task_done, encounter, collision, safety_stop, replan, human_replan, "
            "robot_delay, plan_rejected, rack_violation"
        ),
    ] = None,
    robot: Annotated[str | None, Query(max_length=128)] = None,
    human: Annotated[str | None, Query(max_length=128)] = None,
    since_ms: Annotated[int | None, Query(ge=0, le=2**62, description="sim time (ms)")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> EventsOut:
    """The events the gateway has seen since it started (the last ``AISLE_EVENTS_KEPT``)."""
    kinds = set(split_csv(kind)) or None
    items = gw.live.recent_events(kinds, robot, human, since_ms, limit)
    return EventsOut(items=[EventOut.model_validate(e) for e in items])

"""``/v1/stream``: Server-Sent Events, the current state first, then every change.

Events (``event:`` field; ``data:`` is JSON):

* ``snapshot``: ``{"sim_ms", "robots", "humans", "world", "orders", "events", "services"}``
  (``world``: racks and the simulator's counters; open orders and the most recent ones,
  recent events, each service's liveliness), sent first, and again if a client fell so far
  behind that changes were dropped;
* ``robots`` / ``humans``: ``{"sim_ms", "robots"|"humans": [...]}``, the latest states, at
  most every ``period`` (0.2 s);
* ``world``: ``{"racks", "counters"}`` when they change (read every 2 s);
* ``order``, ``assignment``, ``event``, ``robot_command``, ``service`` (a service came or
  went, as in ``GET /v1/services``): one change each, with ``id:`` its position in the
  gateway's feed;
* a ``: keepalive`` comment every 15 s.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from services.gateway.api.deps import Gateway, GatewayDep
from services.gateway.api.schemas import AssignmentOut, OrderOut
from services.gateway.store import OrderFilter

router = APIRouter(tags=["stream"])


def sse(kind: str, data: Any, event_id: int | None = None) -> str:
    """One Server-Sent Event."""
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {json.dumps(data, separators=(',', ':'), default=str)}\n\n"


def _public(kind: str, data: dict[str, Any]) -> Any:
    """Orders and assignments as the REST API shows them."""
    if kind == "order":
        return OrderOut.of(data).model_dump(mode="json")
    if kind == "assignment":
        return AssignmentOut.of(data).model_dump(mode="json")
    return data


def snapshot(gw: Gateway) -> dict[str, Any]:
    """Everything a new stream client (or the dashboard) starts from."""
    live = gw.live
    recent, _ = gw.store.list_orders(OrderFilter(), limit=100)
    by_id = {o["id"]: o for o in recent}
    for order in gw.store.open_orders():
        by_id.setdefault(order["id"], order)
    orders = sorted(by_id.values(), key=lambda o: (o["created_at"], o["id"]), reverse=True)
    return {
        "sim_ms": live.sim_ms,
        "robots": live.robot_list(),
        "humans": live.human_list(),
        "world": live.world(),
        "orders": [OrderOut.of(o).model_dump(mode="json") for o in orders],
        "events": live.recent_events(limit=100),
        "services": live.service_list(),
    }


async def sse_events(
    gw: Gateway,
    is_disconnected: Callable[[], Awaitable[bool]],
    period_s: float = 0.2,
    heartbeat_s: float = 15.0,
) -> AsyncIterator[str]:
    """The event stream of one client (see the module docstring)."""
    live = gw.live

    async def fresh() -> tuple[str, int, int, int, int]:
        seq, robots_v, humans_v = live.feed_seq, live.robots_version, live.humans_version
        world_v = live.world_version
        data = await run_in_threadpool(snapshot, gw)
        return sse("snapshot", data, seq), seq, robots_v, humans_v, world_v

    text, seq, robots_v, humans_v, world_v = await fresh()
    yield text
    last_beat = time.monotonic()
    while not await is_disconnected():
        await asyncio.sleep(period_s)
        entries, lost = live.feed_since(seq)
        if lost:
            text, seq, robots_v, humans_v, world_v = await fresh()
            yield text
            continue
        for entry_seq, kind, data in entries:
            yield sse(kind, _public(kind, data), entry_seq)
            seq = entry_seq
        if live.robots_version != robots_v:
            robots_v = live.robots_version
            yield sse("robots", {"sim_ms": live.sim_ms, "robots": live.robot_list()})
        if live.humans_version != humans_v:
            humans_v = live.humans_version
            yield sse("humans", {"sim_ms": live.sim_ms, "humans": live.human_list()})
        if live.world_version != world_v:
            world_v = live.world_version
            yield sse("world", live.world())
        if time.monotonic() - last_beat > heartbeat_s:
            last_beat = time.monotonic()
            yield ": keepalive\n\n"


@router.get(
    "/v1/stream",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}, "description": "SSE stream"}},
    summary="Live updates (Server-Sent Events)",
)
async def stream(gw: GatewayDep, request: Request) -> StreamingResponse:
    """The current state first (``snapshot``), then every change; see the module docs."""
    return StreamingResponse(
        sse_events(gw, request.is_disconnected),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )

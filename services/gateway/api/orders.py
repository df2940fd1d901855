"""``/v1/orders``: create (idempotent with ``Idempotency-Key``), list, get, cancel."""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Body, Depends, HTTPException, Query, Response

from services.common.bus import QoS
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.api.deps import (
    AUTH_RESPONSES,
    BODY_RESPONSES,
    IDEMPOTENCY_RESPONSES,
    FieldError,
    Gateway,
    GatewayDep,
    IdempotencyKey,
    require_token,
)
from services.gateway.api.schemas import (
    CancelIn,
    ErrorOut,
    OrderAccepted,
    OrderIn,
    OrderOut,
    OrderPage,
    split_csv,
)
from services.gateway.ingest import order_out
from services.gateway.store import (
    ORDER_STATUSES,
    AlreadyFinished,
    IdempotencyConflict,
    NotFound,
    OrderFilter,
    order_message,
    request_hash,
)

log = logging.getLogger("aisle.gateway")
router = APIRouter(prefix="/v1/orders", tags=["orders"])


def _check_order(gw: Gateway, body: OrderIn) -> None:
    layout = gw.layout
    if (body.rack is None) == (body.sku is None):
        raise FieldError(
            422, ("body", "rack"), "give exactly one of 'rack' or 'sku'", "value_error"
        )
    if body.rack is not None and body.rack not in layout.racks:
        raise FieldError(422, ("body", "rack"), f"unknown rack {body.rack!r}", "unknown_rack")
    if body.sku is not None and body.sku not in layout.sku_index():
        raise FieldError(422, ("body", "sku"), f"unknown SKU {body.sku!r}", "unknown_sku")
    if body.station is not None and body.station not in layout.stations:
        raise FieldError(
            422, ("body", "station"), f"unknown station {body.station!r}", "unknown_station"
        )


@router.post(
    "",
    status_code=202,
    response_model=OrderAccepted,
    dependencies=[Depends(require_token)],
    responses={
        202: {
            "description": "stored; the order's id and status",
            "links": {
                "GetOrder": {
                    "operationId": "get_order",
                    "parameters": {"order_id": "$response.body#/id"},
                },
                "CancelOrder": {
                    "operationId": "cancel_order",
                    "parameters": {"order_id": "$response.body#/id"},
                },
            },
        },
        **AUTH_RESPONSES,
        **BODY_RESPONSES,
        **IDEMPOTENCY_RESPONSES,
    },
    summary="Place an order (a rack, or a SKU and quantity)",
)
def create_order(
    gw: GatewayDep,
    response: Response,
    body: Annotated[OrderIn, Body()],
    idempotency_key: IdempotencyKey = None,
) -> OrderAccepted:
    """Store the order durably, then hand it to the fleet manager; ``202`` once on disk.

    With an ``Idempotency-Key`` a retry (same key, same body) returns the same order and
    creates nothing; the same key with another body is a ``409``.
    """
    _check_order(gw, body)
    try:
        order, created = gw.store.create_order(
            rack=body.rack or "",
            sku=body.sku or "",
            quantity=body.quantity,
            station=body.station or "",
            priority=body.priority,
            created_ms=gw.live.sim_ms,
            idempotency_key=idempotency_key,
            body_hash=request_hash(body.model_dump()),
        )
    except IdempotencyConflict as exc:
        raise HTTPException(409, detail=str(exc)) from None
    if created:
        gw.bridge.submit(gw.keys.orders_new(), order_message(order), QoS.COMMAND)
        gw.live.push("order", order_out(order))
        log.info(
            "order accepted",
            extra={"order": order["id"], "rack": order["rack"], "sku": order["sku"]},
        )
    else:
        response.headers["Idempotent-Replayed"] = "true"
    return OrderAccepted(id=order["id"], status=order["status"])


def _time(value: datetime | None) -> float | None:
    if value is None:
        return None
    if value.tzinfo is None:
        value = value.replace(tzinfo=UTC)
    return value.timestamp()


@router.get("", response_model=OrderPage, summary="List orders, newest first")
def list_orders(
    gw: GatewayDep,
    status: Annotated[
        list[str] | None,
        Query(
            description=f"status filter, repeatable or comma-separated: {', '.join(ORDER_STATUSES)}"
        ),
    ] = None,
    station: Annotated[str | None, Query(max_length=128)] = None,
    robot: Annotated[str | None, Query(max_length=128)] = None,
    since: Annotated[datetime | None, Query(description="created at or after (ISO 8601)")] = None,
    until: Annotated[datetime | None, Query(description="created before (ISO 8601)")] = None,
    offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> OrderPage:
    """Orders matching every filter given, a page at a time (``offset``, ``limit``)."""
    statuses = split_csv(status)
    unknown = [s for s in statuses if s not in ORDER_STATUSES]
    if unknown:
        raise FieldError(
            422,
            ("query", "status"),
            f"unknown status {unknown[0]!r}; use one of {', '.join(ORDER_STATUSES)}",
            "unknown_status",
        )
    try:
        where = OrderFilter(
            statuses=tuple(statuses),
            station=station,
            robot=robot,
            since=_time(since),
            until=_time(until),
        )
    except (OverflowError, ValueError, OSError):
        raise FieldError(422, ("query", "since"), "time out of range", "value_error") from None
    items, total = gw.store.list_orders(where, offset=offset, limit=limit)
    next_offset = offset + len(items) if offset + len(items) < total else None
    return OrderPage(
        items=[OrderOut.of(o) for o in items],
        total=total,
        offset=offset,
        limit=limit,
        next_offset=next_offset,
    )


@router.get(
    "/{order_id}",
    operation_id="get_order",
    response_model=OrderOut,
    responses={404: {"description": "no such order", "model": ErrorOut}},
    summary="One order with its status log",
)
def get_order(gw: GatewayDep, order_id: str) -> OrderOut:
    """Status, robot, timestamps and the log of status changes with their reasons."""
    order = gw.store.get_order(order_id)
    if order is None:
        raise FieldError(404, ("path", "order_id"), f"unknown order id {order_id!r}", "not_found")
    return OrderOut.of(order)


@router.post(
    "/{order_id}/cancel",
    operation_id="cancel_order",
    status_code=202,
    response_model=OrderOut,
    dependencies=[Depends(require_token)],
    responses={
        **AUTH_RESPONSES,
        **BODY_RESPONSES,
        404: {"description": "no such order", "model": ErrorOut},
        409: {"description": "the order is already finished", "model": ErrorOut},
    },
    summary="Cancel an order",
)
def cancel_order(
    gw: GatewayDep,
    order_id: str,
    body: Annotated[CancelIn | None, Body()] = None,
) -> OrderOut:
    """Ask the fleet manager to cancel; ``cancel_requested`` is set until it confirms (an
    order it never took is cancelled at once). A lifted rack still goes back to storage."""
    reason = (body or CancelIn()).reason
    try:
        gw.store.request_cancel(order_id, reason)
    except NotFound:
        raise FieldError(
            404, ("path", "order_id"), f"unknown order id {order_id!r}", "not_found"
        ) from None
    except AlreadyFinished as exc:
        raise HTTPException(409, detail=str(exc)) from None
    gw.bridge.submit(gw.keys.orders_cancel(), pb.OrderCancel(order_id=order_id, reason=reason))
    order = gw.store.get_order(order_id)
    assert order is not None
    gw.live.push("order", order_out(order))
    log.info("order cancel requested", extra={"order": order_id})
    return OrderOut.of(order)

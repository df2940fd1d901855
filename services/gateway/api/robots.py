"""``/v1/robots``: the robots (live) and their decommissioning."""

from __future__ import annotations

import logging
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.api.deps import (
    AUTH_RESPONSES,
    BODY_RESPONSES,
    FieldError,
    Gateway,
    GatewayDep,
    require_token,
)
from services.gateway.api.schemas import CommandIn, CommandOut, ErrorOut, RobotOut
from services.gateway.store import OrderFilter

log = logging.getLogger("aisle.gateway")
router = APIRouter(prefix="/v1/robots", tags=["robots"])

_NOT_FOUND = {404: {"description": "no such robot", "model": ErrorOut}}
_OPEN_WORK = ("assigned", "fetching", "delivering", "at_station", "returning")


def _orders_by_robot(gw: Gateway) -> dict[str, str]:
    items, _ = gw.store.list_orders(OrderFilter(statuses=_OPEN_WORK), limit=500)
    return {o["robot"]: o["id"] for o in items if o["robot"]}


def _out(robot: dict[str, Any], orders: dict[str, str]) -> RobotOut:
    return RobotOut.model_validate({**robot, "order": orders.get(robot["id"])})


@router.get("", response_model=list[RobotOut], summary="Every robot, live")
def list_robots(gw: GatewayDep) -> list[RobotOut]:
    """Pose, mode, motion, carried rack, delay, current plan and order of every robot."""
    orders = _orders_by_robot(gw)
    return [_out(r, orders) for r in gw.live.robot_list()]


@router.get("/{robot_id}", response_model=RobotOut, responses=_NOT_FOUND, summary="One robot, live")
def get_robot(gw: GatewayDep, robot_id: str) -> RobotOut:
    """One robot as :func:`list_robots` shows it."""
    robot = gw.live.robot(robot_id)
    if robot is None:
        raise _unknown(robot_id)
    return _out(robot, _orders_by_robot(gw))


def _unknown(robot_id: str) -> FieldError:
    return FieldError(
        404,
        ("path", "robot_id"),
        f"unknown robot id {robot_id!r} (the simulator reports no such robot)",
        "not_found",
    )


def _command(
    gw: Gateway, robot_id: str, command: Literal["decommission", "recommission"], reason: str
) -> CommandOut:
    if gw.live.robot(robot_id) is None:
        raise _unknown(robot_id)
    kind = (
        pb.ROBOT_COMMAND_KIND_DECOMMISSION
        if command == "decommission"
        else pb.ROBOT_COMMAND_KIND_RECOMMISSION
    )
    reason = reason or f"{command}ed through the gateway"
    message = pb.RobotCommand(robot_id=robot_id, kind=kind, reason=reason, sim_ms=gw.live.sim_ms)
    gw.bridge.submit(gw.keys.robot_command(robot_id), message)
    gw.live.push("robot_command", {"robot": robot_id, "command": command, "reason": reason})
    log.info("robot command", extra={"robot": robot_id, "command": command})
    return CommandOut(robot=robot_id, command=command, reason=reason)


def _command_route(action: str, summary: str) -> Any:
    """The route of a robot command endpoint (``POST /v1/robots/{id}/<action>``)."""
    return router.post(
        f"/{{robot_id}}/{action}",
        status_code=202,
        response_model=CommandOut,
        dependencies=[Depends(require_token)],
        responses={**AUTH_RESPONSES, **BODY_RESPONSES, **_NOT_FOUND},
        summary=summary,
    )


@_command_route("decommission", "Take a robot out of service")
def decommission(
    gw: GatewayDep,
    robot_id: str,
    body: Annotated[CommandIn | None, Body()] = None,
) -> CommandOut:
    """Publish a ``DECOMMISSION`` robot command: the fleet manager gives the robot no more
    work and puts its job back in the queue (reassigned to another robot)."""
    return _command(gw, robot_id, "decommission", (body or CommandIn()).reason)


@_command_route("recommission", "Put a robot back into service")
def recommission(
    gw: GatewayDep,
    robot_id: str,
    body: Annotated[CommandIn | None, Body()] = None,
) -> CommandOut:
    """Publish a ``RECOMMISSION`` robot command."""
    return _command(gw, robot_id, "recommission", (body or CommandIn()).reason)

"""``/v1/humans``: the workers (live), their assignments (stored), new assignments."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Body, Depends, HTTPException, Response

from services.gateway.api.deps import (
    AUTH_RESPONSES,
    BODY_RESPONSES,
    IDEMPOTENCY_RESPONSES,
    FieldError,
    GatewayDep,
    IdempotencyKey,
    require_token,
)
from services.gateway.api.schemas import AssignmentIn, AssignmentOut, ErrorOut, HumanOut
from services.gateway.bridge import assignment_message
from services.gateway.store import IdempotencyConflict, request_hash

log = logging.getLogger("aisle.gateway")
router = APIRouter(prefix="/v1/humans", tags=["humans"])

_NOT_FOUND = {404: {"description": "no such worker", "model": ErrorOut}}


def _unknown(human_id: str) -> FieldError:
    return FieldError(
        404,
        ("path", "human_id"),
        f"unknown human id {human_id!r} (the simulator reports no such worker)",
        "not_found",
    )


@router.get("", response_model=list[HumanOut], summary="Every worker, live")
def list_humans(gw: GatewayDep) -> list[HumanOut]:
    """Position, activity, current plan and instruction, deviating flag and predicted goals."""
    return [HumanOut.model_validate(h) for h in gw.live.human_list()]


@router.get(
    "/{human_id}", response_model=HumanOut, responses=_NOT_FOUND, summary="One worker, live"
)
def get_human(gw: GatewayDep, human_id: str) -> HumanOut:
    """A worker as :func:`list_humans` shows them, with their recent assignments."""
    human = gw.live.human(human_id)
    if human is None:
        raise _unknown(human_id)
    assignments = [AssignmentOut.of(a) for a in gw.store.assignments(human=human_id, limit=20)]
    return HumanOut.model_validate({**human, "assignments": assignments})


@router.post(
    "/{human_id}/assignments",
    status_code=202,
    response_model=AssignmentOut,
    dependencies=[Depends(require_token)],
    responses={**AUTH_RESPONSES, **BODY_RESPONSES, **_NOT_FOUND, **IDEMPOTENCY_RESPONSES},
    summary="Give a worker a task",
)
def create_assignment(
    gw: GatewayDep,
    human_id: str,
    response: Response,
    body: Annotated[AssignmentIn, Body()],
    idempotency_key: IdempotencyKey = None,
) -> AssignmentOut:
    """Store the assignment, then send it to the human-aware planner; ``202`` once on disk.

    The target is a node or a rack of the layout. ``Idempotency-Key`` works as for orders.
    """
    if gw.live.human(human_id) is None:
        raise _unknown(human_id)
    if body.target not in gw.layout.nodes and body.target not in gw.layout.racks:
        raise FieldError(
            422,
            ("body", "target"),
            f"unknown target {body.target!r}: give a node id or a rack id of the layout",
            "unknown_target",
        )
    try:
        assignment, created = gw.store.create_assignment(
            human=human_id,
            kind=body.kind,
            target=body.target,
            dwell_s=body.dwell_s,
            idempotency_key=idempotency_key,
            body_hash=request_hash({"human": human_id, **body.model_dump()}),
        )
    except IdempotencyConflict as exc:
        raise HTTPException(409, detail=str(exc)) from None
    if created:
        message = assignment_message(assignment)
        message.created_ms = gw.live.sim_ms
        gw.bridge.submit(gw.keys.human_assignment(human_id), message)
        gw.live.push("assignment", assignment)
        log.info("assignment accepted", extra={"assignment": assignment["id"], "human": human_id})
    else:
        response.headers["Idempotent-Replayed"] = "true"
    return AssignmentOut.of(assignment)

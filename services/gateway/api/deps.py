"""What every router shares: the gateway's parts, authentication and error helpers."""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Header, HTTPException, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.common.keys import Keys
from services.common.layout import Layout
from services.gateway.api.schemas import ErrorOut
from services.gateway.bridge import Bridge
from services.gateway.db import Database
from services.gateway.ingest import Ingest
from services.gateway.live import LiveState
from services.gateway.metrics import GatewayMetrics
from services.gateway.settings import GatewaySettings
from services.gateway.store import Store


@dataclass
class Gateway:
    """The parts of one running gateway (``app.state.gateway``)."""

    settings: GatewaySettings
    db: Database
    store: Store
    live: LiveState
    metrics: GatewayMetrics
    ingest: Ingest
    bridge: Bridge
    layout: Layout
    keys: Keys
    token: str = field(repr=False)
    layout_json: dict[str, Any] = field(default_factory=dict, repr=False)


def gateway(request: Request) -> Gateway:
    """The running gateway (a FastAPI dependency)."""
    return request.app.state.gateway  # type: ignore[no-any-return]


GatewayDep = Annotated[Gateway, Depends(gateway)]
"""A handler parameter that receives the running gateway."""


class FieldError(Exception):
    """A request value that names something unknown or breaks a rule (422 or 404).

    Rendered like FastAPI's own validation errors, so clients parse one shape:
    ``{"detail": [{"loc": [...], "msg": ..., "type": ...}], "message": "<loc>: <msg>"}``.
    """

    def __init__(self, status_code: int, loc: tuple[str, ...], msg: str, kind: str) -> None:
        super().__init__(msg)
        self.status_code, self.loc, self.msg, self.kind = status_code, loc, msg, kind


def error_body(errors: list[dict[str, Any]]) -> dict[str, Any]:
    """The JSON body of a 4xx naming the fields at fault."""
    message = "; ".join(
        f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" if e["loc"] else e["msg"]
        for e in errors
    )
    return {"detail": errors, "message": message}


_bearer = HTTPBearer(
    auto_error=False,
    description="the gateway's API token (AISLE_API_TOKEN): `Authorization: Bearer <token>`",
)


def require_token(
    credentials: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
    gw: GatewayDep,
) -> None:
    """401 without a bearer token, 403 with a wrong one. The token is never logged."""
    if credentials is None or not credentials.credentials:
        raise HTTPException(
            401,
            detail="missing bearer token: send 'Authorization: Bearer <token>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    given = credentials.credentials.encode("utf-8", "surrogateescape")
    if not hmac.compare_digest(given, gw.token.encode("utf-8")):
        raise HTTPException(403, detail="invalid bearer token")


AUTH_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"description": "no bearer token", "model": ErrorOut},
    403: {"description": "wrong bearer token", "model": ErrorOut},
}
BODY_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"description": "malformed JSON body", "model": ErrorOut},
    413: {"description": "request body over 64 KiB", "model": ErrorOut},
    422: {
        "description": "invalid or unknown values; `detail[].loc` names the field",
        "model": ErrorOut,
    },
}

IDEMPOTENCY_RESPONSES: dict[int | str, dict[str, Any]] = {
    409: {"description": "Idempotency-Key reused with another body", "model": ErrorOut},
}

IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        pattern=r"^[^\x00-\x1f\x7f]+$",
        description="retry-safe key: the same key and body return the same resource",
    ),
]
"""The ``Idempotency-Key`` header of the creating endpoints (orders, assignments)."""

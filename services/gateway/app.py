"""The FastAPI application of the gateway: :func:`create_app`.

``create_app(settings, bridge)`` opens (and migrates) the database, loads the layout and
wires the routers; the bridge (the real :class:`BusBridge` by default, a fake in unit tests)
is started by the application's lifespan and stopped at shutdown. OpenAPI is at ``/docs``.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.common.errors import ConfigError
from services.common.keys import Keys
from services.common.layout import layout_to_dict, load_layout
from services.gateway.api import events, health, humans, orders, robots, stream
from services.gateway.api.deps import FieldError, Gateway, error_body
from services.gateway.bridge import Bridge, BusBridge
from services.gateway.db import Database, DatabaseError, driver_errors
from services.gateway.ingest import Ingest
from services.gateway.live import LiveState
from services.gateway.metrics import GatewayMetrics
from services.gateway.settings import GatewaySettings
from services.gateway.store import Store

log = logging.getLogger("aisle.gateway")
STATIC = Path(__file__).resolve().with_name("static")
MAX_BODY_BYTES = 64 * 1024
"""The largest request body accepted (an order or an assignment is well under 1 KiB)."""

DESCRIPTION = """\
The REST API of aisle: orders and human assignments, the live warehouse, health and metrics.

Mutating endpoints need `Authorization: Bearer <token>` (`AISLE_API_TOKEN`). Errors are
`{"detail": ..., "message": ...}`; for bad values `detail` lists each problem with `loc`
naming the field. Malformed JSON is a `400`.
"""


def create_app(settings: GatewaySettings, bridge: Bridge | None = None) -> FastAPI:
    """The gateway application for ``settings`` (``settings.api_token`` is required)."""
    if settings.api_token is None or not settings.api_token.get_secret_value():
        raise ConfigError("the gateway needs an API token (AISLE_API_TOKEN)")
    db = Database(settings.database)
    applied = db.migrate()
    if applied:
        log.info("database migrated", extra={"database": db.name, "version": db.version})
    store = Store(db)
    live = LiveState(events_kept=settings.events_kept)
    metrics = GatewayMetrics()
    ingest = Ingest(store, live, metrics)
    bus: Bridge = bridge if bridge is not None else BusBridge(settings)
    metrics.attach(store.counts_by_status, bus.bus_counters)
    layout = load_layout(settings.layout)
    gw = Gateway(
        settings=settings,
        db=db,
        store=store,
        live=live,
        metrics=metrics,
        ingest=ingest,
        bridge=bus,
        layout=layout,
        keys=Keys(settings.site),
        token=settings.api_token.get_secret_value(),
        layout_json=layout_to_dict(layout),
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        bus.start(ingest, store)
        try:
            yield
        finally:
            bus.stop()
            db.close()

    app = FastAPI(
        title="aisle gateway",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url="/docs",
    )
    app.state.gateway = gw
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    for module in (orders, humans, robots, events, stream, health):
        app.include_router(module.router)
    _install_error_handlers(app)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    return app


class BodyLimit:
    """ASGI middleware: a request body over ``limit`` bytes is answered with a ``413``.

    A declared ``Content-Length`` over the limit is refused before anything is read; a body
    sent without one is counted as it arrives and refused once it passes the limit.
    """

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, its body metered."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length", b"0")
        if declared.isdigit() and int(declared) > self.limit:
            await self._too_large()(scope, receive, send)
            return
        received = 0

        async def metered() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    # FastAPI passes an HTTPException raised while reading the body through.
                    raise HTTPException(413, detail=self._message())
            return message

        await self.app(scope, metered, send)

    def _message(self) -> str:
        return f"request body larger than {self.limit} bytes"

    def _too_large(self) -> JSONResponse:
        return JSONResponse(
            {"detail": self._message(), "message": "request body too large"}, status_code=413
        )


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        problems: list[dict[str, Any]] = []
        for error in exc.errors():
            if error.get("type") == "json_invalid":
                detail = str(error.get("ctx", {}).get("error", "invalid JSON"))
                return JSONResponse(
                    {"detail": f"malformed JSON body: {detail}", "message": "malformed JSON body"},
                    status_code=400,
                )
            problems.append(
                {
                    "loc": [p if isinstance(p, int) else str(p) for p in error.get("loc", ())],
                    "msg": str(error.get("msg", "invalid")),
                    "type": str(error.get("type", "value_error")),
                }
            )
        return JSONResponse(error_body(problems), status_code=422)

    @app.exception_handler(FieldError)
    async def field_error(_request: Request, exc: FieldError) -> JSONResponse:
        body = error_body([{"loc": list(exc.loc), "msg": exc.msg, "type": exc.kind}])
        return JSONResponse(body, status_code=exc.status_code)

    async def database_down(_request: Request, exc: Exception) -> JSONResponse:
        log.error("database error", extra={"error": str(exc)[:200]})
        return JSONResponse({"detail": "the database is unavailable"}, status_code=503)

    for error in (DatabaseError, *driver_errors()):
        app.add_exception_handler(error, database_down)

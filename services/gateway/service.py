"""The ``gateway`` service: the FastAPI app under uvicorn, with the bus bridge.

Unlike the tick-driven services the gateway is not a lockstep participant: it serves HTTP
from the start (``/livez``), opens its zenoh session in the bridge's thread (``/readyz`` is
503 until the router answers) and stops on SIGTERM / Ctrl-C through uvicorn's graceful
shutdown (the lifespan stops the bridge, which closes the session, then the database).
"""

from __future__ import annotations

import logging
import secrets
import sys

import uvicorn
from pydantic import SecretStr

from services.common.logs import setup_logging
from services.gateway.app import create_app
from services.gateway.bridge import bus_inputs
from services.gateway.db import redacted
from services.gateway.settings import GatewaySettings

log = logging.getLogger("aisle.gateway")

__all__ = ["bus_inputs", "resolve_token", "run_gateway"]


def resolve_token(settings: GatewaySettings) -> tuple[GatewaySettings, bool]:
    """Settings with an API token: ``AISLE_API_TOKEN``, or a fresh one (True if generated)."""
    if settings.api_token is not None and settings.api_token.get_secret_value():
        return settings, False
    token = secrets.token_urlsafe(24)
    return settings.model_copy(update={"api_token": SecretStr(token)}), True


class _NoColour(logging.Filter):
    """Drop uvicorn's ``color_message`` field from structured log lines."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.__dict__.pop("color_message", None)
        return True


def run_gateway(settings: GatewaySettings) -> int:
    """Run the gateway until stopped; returns an exit code."""
    setup_logging(settings.log_level, settings.log_format)
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logging.getLogger(name).addFilter(_NoColour())
    settings, generated = resolve_token(settings)
    app = create_app(settings)
    if generated:
        # Printed for the person who started it, never sent to the log.
        assert settings.api_token is not None
        print(
            "aisle gateway: AISLE_API_TOKEN is not set; the API token of this run is "
            f"{settings.api_token.get_secret_value()}",
            file=sys.stderr,
            flush=True,
        )
    log.info(
        "starting",
        extra={
            "url": f"http://{settings.host}:{settings.port}",
            "site": settings.site,
            "database": redacted(settings.database),
            "connect": settings.connect,
        },
    )
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_config=None,
        log_level=settings.log_level.lower(),
        access_log=settings.log_level == "DEBUG",
        timeout_graceful_shutdown=2,
        lifespan="on",
    )
    server = uvicorn.Server(config)
    server.run()
    return 0 if server.started else 1

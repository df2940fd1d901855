"""aisle gateway: the REST API (orders, human assignments, robots, layout, events), the
durable store of orders (SQLite or PostgreSQL), the live dashboard at / and health and metrics.

Mutating endpoints need 'Authorization: Bearer <token>' with AISLE_API_TOKEN; without it a
token is generated and printed at start. OpenAPI at /docs; see docs/gateway.md.
"""

from __future__ import annotations

import argparse

HELP = "run the gateway: REST API, storage, dashboard, health and metrics"
LIVE_ARGS: list[str] = []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The gateway's own options."""
    parser.add_argument("--host", help="HTTP address to bind (AISLE_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="HTTP port (AISLE_PORT, default 8000)")
    parser.add_argument(
        "--database-url",
        help="sqlite:///relative.db, sqlite:////abs.db or postgresql://user@host/db "
        "(AISLE_DATABASE_URL, default sqlite:///.aisle/{site}/gateway.db)",
    )
    parser.add_argument("--layout", help="warehouse layout, the simulator's (default 'default')")


def run(args: argparse.Namespace) -> int:
    """Run the gateway with the given options (the token only from AISLE_API_TOKEN)."""
    from services.cli import settings_from_args
    from services.gateway.service import run_gateway
    from services.gateway.settings import GatewaySettings

    return run_gateway(settings_from_args(GatewaySettings, args))

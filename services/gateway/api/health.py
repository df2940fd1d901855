"""``/livez``, ``/readyz``, ``/metrics`` and ``/v1/services``."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from services.gateway.api.deps import GatewayDep
from services.gateway.api.schemas import HealthOut, ServiceOut
from services.gateway.metrics import CONTENT_TYPE

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=HealthOut, summary="The process is up")
def livez() -> HealthOut:
    """Always ``200`` while the process serves HTTP; checks no dependency."""
    return HealthOut(status="ok")


@router.get(
    "/readyz",
    response_model=HealthOut,
    responses={503: {"description": "the bus or the database is unavailable", "model": HealthOut}},
    summary="The gateway can do its work",
)
def readyz(gw: GatewayDep) -> Response:
    """``200`` when the bus reaches the router and the database answers, else ``503``."""
    bus, database = gw.bridge.connected, gw.db.ping()
    ok = bus and database
    body = HealthOut(status="ready" if ok else "unavailable", bus=bus, database=database)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
    summary="Prometheus metrics",
)
def metrics(gw: GatewayDep) -> Response:
    """Orders by status, deliveries, encounters, collisions, replans, plan latency, bus
    errors (see services/gateway/metrics.py)."""
    return Response(gw.metrics.render(), media_type=CONTENT_TYPE)


@router.get("/v1/services", response_model=list[ServiceOut], summary="Which services are alive")
def list_services(gw: GatewayDep) -> list[ServiceOut]:
    """Each service of the site (sim, fleet, hir, hap, gateway, and any other seen) with its
    live instances, from their liveliness tokens; every service is shown not alive while the
    gateway cannot reach the router."""
    return [ServiceOut.model_validate(s) for s in gw.live.service_list()]

"""Fault tests across containers: the compose stack, driven through the gateway's REST API.

Run with ``make compose-test`` (and by ``make test`` when a Docker engine answers). The tests
share one stack (see conftest.py) and run in this order; each leaves it healthy.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import pytest

from tests.compose.conftest import REPO, Stack, docker

pytestmark = [pytest.mark.compose, pytest.mark.timeout(1800)]

IMAGE = "aisle:local"
ORDER_TIMEOUT_S = 300.0


@pytest.fixture(scope="module")
def racks(stack: Stack) -> Iterator[str]:
    """Rack ids of the layout, each handed out once (no two tests order the same rack)."""
    layout = stack.api("GET", "/v1/layout")
    return iter([r["id"] for r in layout["racks"]][::7])


def _health_in_container(stack: Stack, *args: str, user: str | None, password: str | None):
    """``aisle health`` from a fresh container on the bus network, with given credentials."""
    argv = ["docker", "run", "--rm", "--network", stack.network("router", "bus")]
    if user is not None:
        argv += ["-e", f"AISLE_USER={user}"]
    if password is not None:
        secret = REPO / "deploy" / "secrets" / f"zenoh_password_{password}"
        argv += ["-e", "AISLE_PASSWORD_FILE=/run/secrets/pw", "-v", f"{secret}:/run/secrets/pw:ro"]
    argv += [IMAGE, "health", "--connect", "tcp/router:7447", "--site", "ctest", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=120)


def _delivered_per_order(stack: Stack) -> Counter[str]:
    return Counter(e["data"].get("order_id", "") for e in stack.events("rack_delivered"))


def _assert_no_collisions(stack: Stack) -> None:
    counters = stack.sim_counters()
    assert counters["collisions"] == 0, f"the simulator counted collisions: {counters}"
    assert stack.events("collision") == []


def _dashboard_snapshot(stack: Stack) -> dict[str, Any]:
    """The first message of the dashboard's live feed (/v1/stream): the whole state."""
    with stack.http.stream("GET", "/v1/stream", timeout=20.0) as response:
        assert response.status_code == 200
        kind = None
        for line in response.iter_lines():
            if line.startswith("event:"):
                kind = line.split(":", 1)[1].strip()
            elif line.startswith("data:") and kind == "snapshot":
                return json.loads(line.split(":", 1)[1])
    raise AssertionError("the stream ended without a snapshot")


def test_the_router_refuses_a_client_without_credentials(stack: Stack):
    anonymous = _health_in_container(stack, user=None, password=None)
    assert anonymous.returncode == 1, anonymous.stdout + anonymous.stderr
    wrong = _health_in_container(stack, user="operator", password="fleet")
    assert wrong.returncode == 1, wrong.stdout + wrong.stderr
    operator = _health_in_container(stack, "fleet", "--any", user="operator", password="operator")
    assert operator.returncode == 0, operator.stdout + operator.stderr
    assert "alive/fleet/" in operator.stdout
    # And the image holds no secret: they are only where compose mounts them.
    password = (REPO / "deploy" / "secrets" / "zenoh_password_fleet").read_text().strip()
    grep = ["grep", "-rlF", password, "/etc", "/opt/aisle", "/var/lib/aisle"]
    search = subprocess.run(
        ["docker", "run", "--rm", "--user", "0", "--entrypoint", *grep[:1], IMAGE, *grep[1:]],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert search.returncode == 1 and search.stdout == "", search.stdout + search.stderr


def test_orders_posted_through_rest_complete(stack: Stack, racks):
    assert stack.api("GET", "/livez")["status"] == "ok"
    assert stack.api("GET", "/readyz")["status"] == "ready"
    orders = [stack.post_order(next(racks)) for _ in range(3)]
    stack.wait_done(orders, ORDER_TIMEOUT_S)
    delivered = _delivered_per_order(stack)
    assert all(delivered[o] == 1 for o in orders), delivered
    _assert_no_collisions(stack)


def test_killing_the_fleet_manager_stops_robots_and_loses_no_order(stack: Stack, racks):
    orders = [stack.post_order(next(racks)) for _ in range(3)]
    stack.wait_for(
        "an order under way",
        lambda: any(s in ("fetching", "delivering") for s in stack.orders(orders).values()),
        ORDER_TIMEOUT_S,
    )

    # 1. A crash: the restart policy brings the fleet manager back on its own.
    restarts = stack.restarts("fleet")
    stack.crash("fleet")
    stack.wait_for("Docker to restart fleet", lambda: stack.restarts("fleet") > restarts, 60)
    stack.wait_healthy(("fleet",), timeout=120)
    assert "fleet manager gone: every robot stops where it is" in stack.logs("sim")

    # 2. A longer outage (`docker kill`: Docker leaves a killed container down): the robots
    # stand still and orders are still accepted meanwhile.
    docker("kill", stack.container("fleet"))

    def robots_still() -> list[dict[str, Any]] | None:
        robots = stack.api("GET", "/v1/robots")
        return robots if robots and all(r["speed"] == 0 for r in robots) else None

    before = stack.wait_for("every robot to stop", robots_still, 30, period=0.5)
    during = [stack.post_order(next(racks)) for _ in range(2)]
    assert all(s in ("accepted", "queued") for s in stack.orders(during).values())
    time.sleep(3)
    after = stack.api("GET", "/v1/robots")
    assert [(r["id"], r["x"], r["y"]) for r in after] == [(r["id"], r["x"], r["y"]) for r in before]
    assert all(r["speed"] == 0 for r in after)
    docker("start", stack.container("fleet"))
    stack.wait_healthy(("fleet",), timeout=120)

    # Every accepted order is done, exactly once, without a collision.
    everything = orders + during
    stack.wait_done(everything, ORDER_TIMEOUT_S)
    listed = stack.api("GET", "/v1/orders", params={"limit": 500})["items"]
    ids = Counter(o["id"] for o in listed)
    assert all(ids[o] == 1 for o in everything), ids
    delivered = _delivered_per_order(stack)
    assert all(delivered[o] == 1 for o in everything), {o: delivered[o] for o in everything}
    _assert_no_collisions(stack)


def _hir_alerts(stack: Stack, since_n: int, *, cleared: bool) -> list[dict[str, Any]]:
    """Alerts newer than event ``since_n`` about the intention recognition service."""
    return [
        e
        for e in stack.events("alert")
        if e["n"] > since_n
        and e["data"].get("dependency") == "hir"
        and bool(e["data"].get("cleared", False)) is cleared
    ]


def test_losing_hir_makes_hap_fall_back_to_nhir_and_raise_an_alert(stack: Stack):
    newest = max((e["n"] for e in stack.events()), default=0)
    docker("kill", stack.container("hir"))

    def raised() -> list[dict[str, Any]]:
        alerts = _hir_alerts(stack, newest, cleared=False)
        return [a for a in alerts if "nhir" in a["data"].get("message", "")]

    down = stack.wait_for("hap's alert that hir is gone (nhir fallback)", raised, 60)[0]
    assert down["data"]["service"] == "hap"
    assert stack.health("hap") == "healthy"
    snapshot = _dashboard_snapshot(stack)
    assert any(e["n"] == down["n"] for e in snapshot["events"]), "the alert is not on the dashboard"

    docker("start", stack.container("hir"))
    stack.wait_healthy(("hir",), timeout=120)

    def cleared() -> list[dict[str, Any]]:
        alerts = _hir_alerts(stack, down["n"], cleared=True)
        return [a for a in alerts if "phir" in a["data"].get("message", "")]

    stack.wait_for("hap's notice that hir is back (phir resumed)", cleared, 60)


def test_a_gateway_cut_off_from_the_bus_stores_orders_and_delivers_them_later(stack: Stack, racks):
    bus = stack.network("gateway", "bus")
    gateway = stack.container("gateway")
    docker("network", "disconnect", bus, gateway)
    try:

        def not_ready() -> bool:
            response = stack.http.get("/readyz")
            return response.status_code == 503 and response.json()["bus"] is False

        stack.wait_for("/readyz to say 503", not_ready, 60)
        stored = [stack.post_order(next(racks)) for _ in range(2)]
        time.sleep(3)
        assert set(stack.orders(stored).values()) == {"accepted"}
    finally:
        docker("network", "connect", bus, gateway)
    stack.wait_for("/readyz to say 200", lambda: stack.http.get("/readyz").status_code == 200, 90)
    stack.wait_done(stored, ORDER_TIMEOUT_S)
    delivered = _delivered_per_order(stack)
    assert all(delivered[o] == 1 for o in stored), {o: delivered[o] for o in stored}
    _assert_no_collisions(stack)


RECONNECT_BOUND_S = 30.0
"""How long every service may take to be back on the bus after the router restarts: zenoh
clients retry with a back-off capped at a few seconds; Docker restarts the router first."""


def test_every_service_reconnects_by_itself_after_the_router_restarts(stack: Stack, racks):
    workers = ("sim", "fleet", "hir", "hap", "gateway")
    restarts = {s: stack.restarts(s) for s in (*workers, "router")}

    def everyone_alive() -> bool:
        services = stack.api("GET", "/v1/services")
        return {s["service"] for s in services if s["alive"]} >= set(workers)

    assert stack.wait_for("every service alive", everyone_alive, 60)
    crashed = time.monotonic()
    stack.crash("router")
    stack.wait_for(
        "Docker to restart the router",
        lambda: stack.restarts("router") > restarts["router"],
        60,
    )
    stack.wait_for("every service back on the bus", everyone_alive, RECONNECT_BOUND_S, 0.25)
    stack.measured["router crash to every service back"] = time.monotonic() - crashed
    # They reconnected by themselves: none of them was restarted.
    assert {s: stack.restarts(s) for s in workers} == {s: restarts[s] for s in workers}
    orders = [stack.post_order(next(racks))]
    stack.wait_done(orders, ORDER_TIMEOUT_S)
    _assert_no_collisions(stack)


def test_a_human_assignment_posted_through_rest_completes(stack: Stack, racks):
    # Last: a worker who never finishes their task would keep robots out of their way.
    humans = stack.api("GET", "/v1/humans")
    assert [h["id"] for h in humans] == ["h1"]
    assignment = stack.api(
        "POST",
        "/v1/humans/h1/assignments",
        json={"kind": "pick", "target": next(racks), "dwell_s": 5},
        expect=202,
    )

    def status() -> str:
        human = stack.api("GET", "/v1/humans/h1")
        mine = [a for a in human["assignments"] if a["id"] == assignment["id"]]
        return mine[0]["status"] if mine else "missing"

    stack.wait_for(f"assignment {assignment['id']} to be done", lambda: status() == "done", 180)
    done = [e for e in stack.events("human_task_done") if e["data"].get("assignment_id")]
    assert [e["data"]["assignment_id"] for e in done].count(assignment["id"]) == 1

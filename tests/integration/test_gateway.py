"""The gateway over a real router with the real sim and fleet: REST orders reach done, and a
gateway killed and restarted loses nothing."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.common.bus import Bus, QoS, open_session, zenoh_config
from services.common.keys import Keys
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from services.sim.scenario import OrderSpec, generate_scenario, save_scenario
from tests.conftest import REPO, aisle_cmd, free_port, spawn, stop, wait_for_port

pytestmark = pytest.mark.integration

TOKEN = "integration-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def wait_until(what: str, check: Callable[[], Any], timeout: float, *logs: subprocess.Popen) -> Any:
    """Poll ``check`` until it returns something truthy; fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            value = check()
        except httpx.HTTPError:
            value = None
        if value:
            return value
        time.sleep(0.2)
    dead = [p.args for p in logs if p.poll() is not None]
    raise AssertionError(f"timed out waiting for {what}; exited: {dead}")


def start_gateway(router: str, site: str, port: int, db: Path) -> subprocess.Popen[str]:
    """``aisle gateway`` on ``port`` with the test token and database."""
    env = {
        **os.environ,
        "AISLE_API_TOKEN": TOKEN,
        "AISLE_RECONCILE_DELAY_S": "0.5",
        "PYTHONUNBUFFERED": "1",
    }
    return subprocess.Popen(
        aisle_cmd(
            "gateway",
            "--connect",
            router,
            "--site",
            site,
            "--port",
            str(port),
            "--database-url",
            f"sqlite:///{db}",
        ),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env=env,
    )


def ready(base: str) -> bool:
    """Whether the gateway says it is ready."""
    return httpx.get(f"{base}/readyz", timeout=2).status_code == 200


def statuses(base: str, ids: list[str]) -> dict[str, str]:
    """The status of each order."""
    return {i: httpx.get(f"{base}/v1/orders/{i}", timeout=5).json()["status"] for i in ids}


def test_rest_orders_reach_done_across_a_gateway_restart(router, site, tmp_path):
    layout = load_layout("default")
    scenario = generate_scenario(layout, 3, robots=4, humans=0, duration_s=900)
    scenario = dataclasses.replace(
        scenario, orders=(OrderSpec(at_s=1.0, id="scenario-1", rack="R100"),)
    )
    scenario_file = save_scenario(scenario, tmp_path / "scenario.json")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    db = tmp_path / "gateway.db"
    fleet = spawn(aisle_cmd("fleet", "--connect", router, "--site", site))
    gateway = start_gateway(router, site, port, db)
    procs = [fleet, gateway]
    try:
        wait_for_port(port, timeout=20)
        wait_until("the gateway to be ready", lambda: ready(base), 20, *procs)
        # The simulator's own order is published once: the gateway must already listen.
        sim = spawn(
            aisle_cmd(
                "sim", "--connect", router, "--site", site, "--scenario", str(scenario_file),
                "--speed", "8",
            )
        )  # fmt: skip
        procs = [fleet, sim, gateway]
        wait_until("robots on the bus", lambda: httpx.get(f"{base}/v1/robots").json(), 20, *procs)
        ids = []
        for rack, key in (("R010", "k1"), ("R075", "k2"), ("R120", "k3")):
            headers = {**AUTH, "Idempotency-Key": key}
            response = httpx.post(f"{base}/v1/orders", json={"rack": rack}, headers=headers)
            assert response.status_code == 202, response.text
            ids.append(response.json()["id"])
        # Killed at once: accepted orders must survive even if never published.
        os.killpg(gateway.pid, signal.SIGKILL)
        gateway.communicate(timeout=5)
        gateway = start_gateway(router, site, port, db)
        procs[2] = gateway
        wait_for_port(port, timeout=20)
        wait_until("the restarted gateway", lambda: ready(base), 20, *procs)
        retry = httpx.post(
            f"{base}/v1/orders", json={"rack": "R010"}, headers={**AUTH, "Idempotency-Key": "k1"}
        )
        assert retry.status_code == 202 and retry.json()["id"] == ids[0], "no duplicate"
        done = wait_until(
            "every REST order done",
            lambda: (s := statuses(base, ids)) and all(v == "done" for v in s.values()) and s,
            45,
            *procs,
        )
        assert set(done) == set(ids)
        order = httpx.get(f"{base}/v1/orders/{ids[0]}").json()
        steps = [e["status"] for e in order["log"]]
        # (statuses published while the gateway was down are caught up from the fleet's
        # @rpc/fleet_orders: the latest one of each open order, not every intermediate one)
        # (so on a loaded machine, where the restart takes long, some steps may be missing;
        # those recorded keep the order's one sequence)
        sequence = ["accepted", "queued", "assigned", "fetching", "delivering", "at_station"]
        sequence += ["returning", "done"]
        assert steps[0] == "accepted" and steps[-1] == "done", steps
        assert steps == sorted(steps, key=sequence.index), steps
        assert order["robot"].startswith("r00")
        listed = httpx.get(f"{base}/v1/orders", params={"limit": 500}).json()["items"]
        assert sum(o["source"] == "api" for o in listed) == 3
        assert any(o["id"] == "scenario-1" for o in listed), "orders seen on the bus are kept"
        metrics = httpx.get(f"{base}/metrics").text
        assert "aisle_deliveries_total" in metrics and 'aisle_orders{status="done"}' in metrics
        with httpx.stream("GET", f"{base}/v1/stream", timeout=10) as stream:
            lines = stream.iter_lines()
            head = [next(lines) for _ in range(3)]  # id, event, data
            assert head[1] == "event: snapshot", head[:2]
            snapshot = json.loads(head[2].removeprefix("data: "))
            assert {o["id"] for o in snapshot["orders"]} >= set(ids)
            assert len(snapshot["robots"]) == 4
    finally:
        outputs = [stop(p) for p in reversed(procs)]
    assert "Traceback" not in outputs[0], outputs[0][-3000:]


def test_open_orders_queryable_readiness_and_bad_payloads(site, tmp_path):
    """No fleet: the gateway serves the open orders for one; 503 until the router is there."""
    router_port, port = free_port(), free_port()
    router = f"tcp/127.0.0.1:{router_port}"
    base = f"http://127.0.0.1:{port}"
    gateway = start_gateway(router, site, port, tmp_path / "g.db")
    router_proc = None
    try:
        wait_for_port(port, timeout=20)
        assert httpx.get(f"{base}/livez").status_code == 200
        not_ready = httpx.get(f"{base}/readyz")
        assert not_ready.status_code == 503 and not_ready.json()["bus"] is False
        accepted = httpx.post(f"{base}/v1/orders", json={"rack": "R007"}, headers=AUTH)
        assert accepted.status_code == 202, "orders are accepted while the bus is down"
        order_id = accepted.json()["id"]
        router_proc = spawn(aisle_cmd("router", "--listen", router))
        wait_for_port(router_port)
        wait_until("readiness", lambda: ready(base), 20, gateway)
        session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
        try:
            bus = Bus(session, Keys(site))

            def open_orders() -> list[str]:
                replies = bus.query(bus.keys.rpc("open_orders"), pb.OrderList, timeout=1.0)
                return [o.id for r in replies for o in r.message.orders]

            assert wait_until("open orders", open_orders, 10, gateway) == [order_id]
            bus.put_raw(
                bus.keys.orders_new(), b"\x00garbage", "application/protobuf;aisle.v1.Order"
            )
            bus.put_raw(bus.keys.order_status("x"), b"{}", "application/json", QoS.EVENT)
            bus.publish(
                bus.keys.order_status(order_id),
                pb.OrderStatus(order_id=order_id, status=pb.ORDER_STATUS_CODE_CANCELLED, seq=1),
                QoS.EVENT,
            )

            def rejected() -> bool:
                text = httpx.get(f"{base}/metrics").text
                lines = [ln for ln in text.splitlines() if ln.startswith("aisle_bus_errors_total")]
                total = sum(float(ln.rsplit(" ", 1)[1]) for ln in lines)
                return total >= 2

            wait_until("bad payloads counted", rejected, 10, gateway)
            wait_until("the status written", lambda: open_orders() == [], 10, gateway)
            got = httpx.get(f"{base}/v1/orders/{order_id}").json()
            assert got["status"] == "cancelled"
        finally:
            session.close()
        assert gateway.poll() is None
    finally:
        out = stop(gateway)
        if router_proc is not None:
            stop(router_proc)
    assert "Traceback" not in out, out[-3000:]
    assert TOKEN not in out, "the token is never logged"

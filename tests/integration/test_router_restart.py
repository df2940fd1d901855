"""Every service over a real router: the router dies and comes back, and every service
reconnects by itself (measured), the gateway's health view follows, and work goes on."""

from __future__ import annotations

import os
import signal
import time

import httpx
import pytest

from services.common.layout import load_layout
from services.sim.scenario import generate_scenario, save_scenario
from tests.conftest import aisle_cmd, free_port, spawn, stop, wait_for_port
from tests.integration.test_gateway import AUTH, start_gateway, statuses, wait_until

pytestmark = pytest.mark.integration

SERVICES = ["fleet", "gateway", "hap", "hir", "sim"]
RECONNECT_BOUND_S = 15.0
"""Zenoh clients retry the router with a back-off capped at a few seconds (connect/retry);
15 s leaves room for a loaded CI machine. The measured time is printed."""


def alive_services(base: str) -> list[str]:
    """The services the gateway sees alive (their liveliness tokens)."""
    return [s["service"] for s in httpx.get(f"{base}/v1/services", timeout=2).json() if s["alive"]]


def test_every_service_reconnects_after_the_router_restarts(site, tmp_path):
    scenario = generate_scenario(load_layout("default"), 5, robots=4, humans=1, duration_s=900)
    scenario_file = save_scenario(scenario, tmp_path / "scenario.json")
    router_port, port = free_port(), free_port()
    router = f"tcp/127.0.0.1:{router_port}"
    base = f"http://127.0.0.1:{port}"
    bus = ["--connect", router, "--site", site]
    sim = ["sim", *bus, "--scenario", str(scenario_file), "--speed", "4", "--human-plans", "hap"]
    router_proc = spawn(aisle_cmd("router", "--listen", router))
    procs = [
        spawn(aisle_cmd("fleet", *bus)),
        spawn(aisle_cmd("hir", *bus)),
        spawn(aisle_cmd("hap", *bus)),
        spawn(aisle_cmd(*sim)),
        start_gateway(router, site, port, tmp_path / "gateway.db"),
    ]
    try:
        wait_for_port(router_port)
        wait_for_port(port, timeout=20)
        wait_until("every service alive", lambda: alive_services(base) == SERVICES, 30, *procs)

        os.kill(router_proc.pid, signal.SIGKILL)
        router_proc.communicate(timeout=5)
        wait_until("/readyz to say 503", lambda: httpx.get(f"{base}/readyz").status_code == 503, 10)
        assert alive_services(base) == [], "with no router no service is known to be alive"
        # Orders are taken while the bus is down.
        accepted = httpx.post(f"{base}/v1/orders", json={"rack": "R042"}, headers=AUTH)
        assert accepted.status_code == 202, accepted.text

        time.sleep(2.0)  # a real outage, not a blip
        restarted = time.monotonic()
        router_proc = spawn(aisle_cmd("router", "--listen", router))
        wait_until(
            "every service back", lambda: alive_services(base) == SERVICES, RECONNECT_BOUND_S,
            *procs,
        )  # fmt: skip
        took = time.monotonic() - restarted
        print(f"every service reconnected {took:.1f} s after the router restarted")
        assert all(p.poll() is None for p in procs), "no service exited"

        order_id = accepted.json()["id"]
        wait_until(
            "the order taken during the outage done",
            lambda: statuses(base, [order_id]) == {order_id: "done"},
            90,
            *procs,
        )
    finally:
        outputs = {p.args[3] if len(p.args) > 3 else "?": stop(p) for p in reversed(procs)}
        stop(router_proc)
    for name, out in outputs.items():
        assert "Traceback" not in out, f"{name}: {out[-3000:]}"

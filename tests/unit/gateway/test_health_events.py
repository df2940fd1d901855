"""Health, metrics, layout, events, the SSE stream and the dashboard page."""

from __future__ import annotations

import asyncio
import json

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.api.stream import sse_events
from tests.unit.gateway.conftest import Harness, status


def test_livez_and_readyz(harness: Harness):
    client = harness.client
    assert client.get("/livez").json() == {"status": "ok", "bus": None, "database": None}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["bus"] and ready.json()["database"]
    harness.bridge.connected = False
    down = client.get("/readyz")
    assert down.status_code == 503 and down.json() == {
        "status": "unavailable",
        "bus": False,
        "database": True,
    }
    assert client.get("/livez").status_code == 200


def test_metrics(harness: Harness):
    order_id = harness.order()
    harness.order(rack="R002")
    harness.feed(
        status(order_id, pb.ORDER_STATUS_CODE_DONE, 1, 10),
        pb.Event(rack_delivered=pb.RackDelivered(robot_id="r001", rack="R001", station="P1")),
        pb.Event(encounter=pb.Encounter(robot_id="r001", human_id="h1", distance=0.8)),
        pb.Event(replan=pb.Replan(robot_id="r002", cause=pb.REPLAN_CAUSE_NEW_JOB, latency_us=2500)),
    )
    response = harness.client.get("/metrics")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/plain")
    text = response.text
    for line in (
        'aisle_orders{status="accepted"} 1.0',
        'aisle_orders{status="done"} 1.0',
        "aisle_deliveries_total 1.0",
        "aisle_encounters_total 1.0",
        'aisle_replans_total{cause="new_job"} 1.0',
        "aisle_plan_latency_seconds_count 1.0",
        'aisle_bus_errors_total{reason="DecodeError"} 2.0',
        "aisle_bus_up 1.0",
        'aisle_bus_messages_total{direction="received"} 7.0',
    ):
        assert line in text, line


def test_layout_and_events(harness: Harness):
    layout = harness.client.get("/v1/layout").json()
    assert layout["format"] == "aisle-layout/1" and len(layout["racks"]) == 144
    harness.feed(
        pb.Event(seq=1, sim_ms=10, encounter=pb.Encounter(robot_id="r001", human_id="h1")),
        pb.Event(seq=2, sim_ms=20, collision=pb.Collision(robot_a="r002", robot_b="r003")),
        pb.Event(seq=3, sim_ms=30, replan=pb.Replan(robot_id="r001", cause=pb.REPLAN_CAUSE_DELAY)),
    )
    client = harness.client
    items = client.get("/v1/events").json()["items"]
    assert [e["kind"] for e in items] == ["replan", "collision", "encounter"]
    assert items[1]["robots"] == ["r002", "r003"]
    assert items[0]["data"]["cause"] == "REPLAN_CAUSE_DELAY"

    def kinds(**params: object) -> list[str]:
        return [e["kind"] for e in client.get("/v1/events", params=params).json()["items"]]

    assert kinds(kind="collision,encounter") == ["collision", "encounter"]
    assert kinds(robot="r001") == ["replan", "encounter"]
    assert kinds(human="h1") == ["encounter"]
    assert kinds(since_ms=15) == ["replan", "collision"]
    assert kinds(limit=1) == ["replan"]


def test_the_stream_sends_the_state_first_then_changes(harness: Harness):
    order_id = harness.order()

    async def first_events(count: int) -> list[tuple[str, dict]]:
        seen: list[tuple[str, dict]] = []

        async def never() -> bool:
            return False

        stream = sse_events(harness.gw, never, period_s=0.01)
        async for chunk in stream:
            if chunk.startswith(":"):
                continue
            lines = dict(line.split(": ", 1) for line in chunk.strip().splitlines())
            seen.append((lines["event"], json.loads(lines["data"])))
            if len(seen) == 1:  # after the snapshot: a change of each kind
                harness.feed(status(order_id, pb.ORDER_STATUS_CODE_QUEUED, 1, 5))
                harness.feed(pb.RobotStates(sim_ms=2000, robots=[pb.RobotState(id="r001")]))
            if len(seen) >= count:
                await stream.aclose()
                break
        return seen

    seen = asyncio.run(first_events(3))
    kind, snapshot = seen[0]
    assert kind == "snapshot"
    assert [o["id"] for o in snapshot["orders"]] == [order_id]
    assert [r["id"] for r in snapshot["robots"]] == ["r001", "r002", "r003"]
    assert snapshot["humans"][0]["id"] == "h1"
    assert [s["service"] for s in snapshot["services"]] == ["fleet", "gateway", "hap", "hir", "sim"]
    assert ("order", "queued") in [(k, d.get("status")) for k, d in seen[1:]]
    robots = [d for k, d in seen[1:] if k == "robots"]
    assert robots and [r["id"] for r in robots[0]["robots"]] == ["r001"]


def test_the_dashboard_and_docs_are_served(harness: Harness):
    page = harness.client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "EventSource" in harness.client.get("/static/app.js").text
    assert harness.client.get("/docs").status_code == 200


def test_services_come_and_go_with_their_liveliness_tokens(harness: Harness):
    live = harness.gw.live

    def alive() -> dict[str, list[str]]:
        body = harness.client.get("/v1/services").json()
        return {s["service"]: [i["instance"] for i in s["instances"]] for s in body if s["alive"]}

    listed = [s["service"] for s in harness.client.get("/v1/services").json()]
    assert listed == ["fleet", "gateway", "hap", "hir", "sim"]
    assert alive() == {}
    live.set_alive("fleet", "host-a", True)
    live.set_alive("fleet", "host-b", True)
    live.set_alive("sim", "host-a", True)
    live.set_alive("fleet", "host-b", True)  # a repeated announcement changes nothing
    assert alive() == {"fleet": ["host-a", "host-b"], "sim": ["host-a"]}
    seq = live.feed_seq
    live.set_alive("fleet", "host-a", False)
    assert alive() == {"fleet": ["host-b"], "sim": ["host-a"]}
    entries, _ = live.feed_since(seq)
    assert [(kind, data["service"], data["alive"]) for _, kind, data in entries] == [
        ("service", "fleet", True)
    ]
    live.forget_liveliness()  # the router is gone: nobody is known to be alive
    assert alive() == {}
    assert harness.client.get("/v1/services").json()[0]["alive"] is False

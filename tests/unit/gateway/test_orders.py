"""REST orders on each database backend: auth, validation, idempotency, cancel, status log."""

from __future__ import annotations

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.db import Database
from tests.unit.gateway.conftest import AUTH, TOKEN, Harness, status


def test_mutating_endpoints_need_the_token(harness: Harness):
    client = harness.client
    no_token = client.post("/v1/orders", json={"rack": "R001"})
    assert no_token.status_code == 401
    assert no_token.headers["www-authenticate"] == "Bearer"
    basic = client.post("/v1/orders", json={"rack": "R001"}, headers={"Authorization": "Basic x"})
    assert basic.status_code == 401
    wrong = client.post("/v1/orders", json={"rack": "R001"}, headers={"Authorization": "Bearer no"})
    assert wrong.status_code == 403
    assert TOKEN not in wrong.text
    assert client.get("/v1/orders").status_code == 200  # reads need no token
    assert harness.bridge.sent == []
    assert client.get("/v1/orders").json()["total"] == 0


def test_an_order_is_on_disk_when_accepted_then_published(harness: Harness):
    response = harness.client.post(
        "/v1/orders", json={"rack": "R001", "station": "P2", "priority": 3}, headers=AUTH
    )
    assert response.status_code == 202
    body = response.json()
    assert set(body) == {"id", "status"} and body["status"] == "accepted"
    other = Database(harness.database_url)  # another connection sees it committed
    [row] = other.query("SELECT rack, station, priority FROM orders WHERE id = ?", (body["id"],))
    other.close()
    assert (row["rack"], row["station"], row["priority"]) == ("R001", "P2", 3)
    [(key, message)] = harness.bridge.of_type(pb.Order)
    assert key == harness.gw.keys.orders_new()
    assert (message.id, message.rack, message.station, message.priority) == (
        body["id"],
        "R001",
        "P2",
        3,
    )
    order = harness.client.get(f"/v1/orders/{body['id']}").json()
    assert order["status"] == "accepted" and order["source"] == "api"
    assert [e["status"] for e in order["log"]] == ["accepted"]


def test_sku_orders(harness: Harness):
    sku = next(iter(harness.gw.layout.sku_index()))
    order_id = harness.order(sku=sku, quantity=4)
    [(_, message)] = harness.bridge.of_type(pb.Order)
    assert message.sku == sku and message.quantity == 4 and not message.rack
    assert harness.client.get(f"/v1/orders/{order_id}").json()["sku"] == sku


def test_idempotency_key_makes_retries_safe(harness: Harness):
    client = harness.client
    headers = {**AUTH, "Idempotency-Key": "abc-1"}
    first = client.post("/v1/orders", json={"rack": "R002"}, headers=headers)
    again = client.post("/v1/orders", json={"rack": "R002"}, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert len(harness.bridge.of_type(pb.Order)) == 1
    other_body = client.post("/v1/orders", json={"rack": "R003"}, headers=headers)
    assert other_body.status_code == 409
    assert client.get("/v1/orders").json()["total"] == 1
    harness.order(rack="R002")  # no key: a second order
    assert client.get("/v1/orders").json()["total"] == 2


def _problem(response) -> tuple[list, str]:
    body = response.json()
    return body["detail"][0]["loc"], body["message"]


def test_bad_values_are_422_naming_the_field(harness: Harness):
    client = harness.client
    cases = {
        "rack": {"rack": "NO-SUCH-RACK"},
        "sku": {"sku": "NO-SUCH-SKU"},
        "station": {"rack": "R001", "station": "P99"},
        "quantity": {"sku": "SKU-0001", "quantity": 0},
        "priority": {"rack": "R001", "priority": 10**12},
    }
    for field, body in cases.items():
        response = client.post("/v1/orders", json=body, headers=AUTH)
        assert response.status_code == 422, (field, response.text)
        loc, message = _problem(response)
        assert loc == ["body", field], (field, loc)
        assert field in message.lower()
    both = client.post("/v1/orders", json={"rack": "R001", "sku": "SKU-0001"}, headers=AUTH)
    assert both.status_code == 422 and "exactly one" in both.json()["message"]
    neither = client.post("/v1/orders", json={}, headers=AUTH)
    assert neither.status_code == 422
    typed = client.post("/v1/orders", json={"rack": 7}, headers=AUTH)
    assert typed.status_code == 422 and _problem(typed)[0] == ["body", "rack"]
    extra = client.post("/v1/orders", json={"rack": "R001", "colour": "red"}, headers=AUTH)
    assert extra.status_code == 422 and _problem(extra)[0] == ["body", "colour"]
    assert harness.bridge.sent == []


def test_malformed_json_is_400_and_documented(harness: Harness):
    client = harness.client
    headers = {**AUTH, "Content-Type": "application/json"}
    for text in ['{"rack": ', "not json", '{"rack": "R001",}', "\xff\xfe"]:
        response = client.post("/v1/orders", content=text.encode("latin-1"), headers=headers)
        assert response.status_code == 400, (text, response.text)
        assert "malformed JSON" in response.json()["detail"]
    spec = client.get("/openapi.json").json()
    responses = spec["paths"]["/v1/orders"]["post"]["responses"]
    assert {"202", "400", "401", "403", "409", "422"} <= set(responses)


def test_cancel(harness: Harness):
    client, feed = harness.client, harness.feed
    unconfirmed = harness.order()
    response = client.post(f"/v1/orders/{unconfirmed}/cancel", headers=AUTH)
    assert response.status_code == 202 and response.json()["status"] == "cancelled"
    taken = harness.order(rack="R005")
    feed(status(taken, pb.ORDER_STATUS_CODE_QUEUED, 1, 100))
    response = client.post(
        f"/v1/orders/{taken}/cancel", json={"reason": "no longer needed"}, headers=AUTH
    )
    assert response.status_code == 202
    assert response.json()["status"] == "queued" and response.json()["cancel_requested"]
    cancels = [m for _, m in harness.bridge.of_type(pb.OrderCancel)]
    assert [(c.order_id, c.reason) for c in cancels] == [
        (unconfirmed, "cancelled by the API"),
        (taken, "no longer needed"),
    ]
    assert taken not in {o.id for o in harness.gw.store.open_order_list.orders}
    feed(status(taken, pb.ORDER_STATUS_CODE_CANCELLED, 2, 200))
    assert client.get(f"/v1/orders/{taken}").json()["status"] == "cancelled"
    assert client.post(f"/v1/orders/{taken}/cancel", headers=AUTH).status_code == 409
    assert client.post("/v1/orders/nope/cancel", headers=AUTH).status_code == 404
    assert client.post(f"/v1/orders/{taken}/cancel").status_code == 401


def test_status_changes_are_written_idempotently(harness: Harness):
    order_id = harness.order()
    queued = status(order_id, pb.ORDER_STATUS_CODE_QUEUED, 1, 100, robot="")
    assigned = status(order_id, pb.ORDER_STATUS_CODE_ASSIGNED, 2, 200)
    harness.feed(queued, assigned, queued, assigned)  # replayed events change nothing
    order = harness.client.get(f"/v1/orders/{order_id}").json()
    assert order["status"] == "assigned" and order["robot"] == "r001"
    assert [(e["status"], e["source"]) for e in order["log"]] == [
        ("accepted", "gateway"),
        ("queued", "fleet"),
        ("assigned", "fleet"),
    ]
    # A restarted fleet manager counts seq from 1 again, at a later sim time: recorded.
    harness.feed(status(order_id, pb.ORDER_STATUS_CODE_QUEUED, 1, 5000, robot=""))
    order = harness.client.get(f"/v1/orders/{order_id}").json()
    assert order["status"] == "queued" and len(order["log"]) == 4
    harness.feed(status(order_id, pb.ORDER_STATUS_CODE_DONE, 7, 9000))
    harness.feed(status(order_id, pb.ORDER_STATUS_CODE_RETURNING, 6, 8000))  # late, not final
    order = harness.client.get(f"/v1/orders/{order_id}").json()
    assert order["status"] == "done", "a finished order stays finished"
    assert order_id not in {o.id for o in harness.gw.store.open_order_list.orders}


def test_orders_seen_on_the_bus_are_recorded_once(harness: Harness):
    own = harness.order()
    scenario = pb.Order(id="o1-0001", rack="R010", station="P1", created_ms=3000)
    harness.feed(scenario, scenario, pb.Order(id=own, rack="R001"))
    listed = harness.client.get("/v1/orders").json()
    assert listed["total"] == 2
    seen = harness.client.get("/v1/orders/o1-0001").json()
    assert seen["source"] == "bus" and seen["rack"] == "R010" and seen["station"] == "P1"
    harness.feed(status("o9-0009", pb.ORDER_STATUS_CODE_QUEUED, 1, 10))  # status, no order
    assert harness.client.get("/v1/orders/o9-0009").json()["status"] == "queued"


def test_list_filters_and_pagination(harness: Harness):
    client = harness.client
    ids = [harness.order(rack=f"R00{i}", station="P1" if i % 2 else "P2") for i in range(1, 6)]
    harness.feed(status(ids[0], pb.ORDER_STATUS_CODE_ASSIGNED, 1, 10, robot="r002"))
    page = client.get("/v1/orders", params={"limit": 2}).json()
    assert page["total"] == 5 and len(page["items"]) == 2 and page["next_offset"] == 2
    assert [o["id"] for o in page["items"]] == ids[::-1][:2], "newest first"
    last = client.get("/v1/orders", params={"limit": 2, "offset": 4}).json()
    assert [o["id"] for o in last["items"]] == [ids[0]] and last["next_offset"] is None
    assert client.get("/v1/orders", params={"station": "P1"}).json()["total"] == 3
    assert client.get("/v1/orders", params={"robot": "r002"}).json()["total"] == 1
    assert client.get("/v1/orders", params={"status": "assigned"}).json()["total"] == 1
    both = client.get("/v1/orders", params=[("status", "assigned,accepted")]).json()
    assert both["total"] == 5
    assert client.get("/v1/orders", params={"since": "2999-01-01T00:00:00Z"}).json()["total"] == 0
    assert client.get("/v1/orders", params={"until": "2999-01-01T00:00:00"}).json()["total"] == 5
    bad = client.get("/v1/orders", params={"status": "lost"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "status"]
    assert client.get("/v1/orders", params={"limit": 0}).status_code == 422
    assert client.get("/v1/orders/nope").status_code == 404

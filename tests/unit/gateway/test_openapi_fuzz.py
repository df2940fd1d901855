"""The OpenAPI description holds against a real HTTP server: schemathesis generates requests
for every operation (valid and invalid ones), one by one and as sequences (stateful), and
every answer must be documented and match its schema; hand-written hostile requests get no
5xx and store nothing they should not.

The server is the real app under uvicorn on 127.0.0.1, in a thread of this process, with a
fake bus that reports three robots and one worker. The schemathesis runs use a SQLite file;
the hostile requests run on both backends. The run is bounded: a few examples per operation.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import httpx
import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis.checks import positive_data_acceptance

from services.gateway.app import create_app
from services.gateway.db import Database
from services.gateway.ingest import Ingest
from tests.conftest import free_port
from tests.unit.gateway.conftest import AUTH, FakeBridge, settings_for, world

# positive_data_acceptance expects every schema-valid body to succeed, but a rack, SKU,
# station or worker must also exist in the layout or the live world, which a schema cannot
# say: a valid-looking unknown rack is rightly a 422 (or a 404 for an unknown worker).
EXCLUDED_CHECKS = [positive_data_acceptance]
EXAMPLES = int(os.environ.get("AISLE_FUZZ_EXAMPLES", "12"))
"""Examples per operation (the stateful run makes twice as many sequences); set
``AISLE_FUZZ_EXAMPLES=500`` for a long run."""
FUZZ_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=list(HealthCheck),
)


@dataclass
class LiveGateway:
    """A gateway serving HTTP on a free port of 127.0.0.1."""

    base: str
    database_url: str
    bridge: FakeBridge

    def clear(self) -> None:
        """Delete every order and assignment (the live world stays)."""
        db = Database(self.database_url)
        try:
            with db.transaction() as conn:
                for table in ("order_log", "orders", "assignments"):
                    conn.execute(f"DELETE FROM {table}")
        finally:
            db.close()

    def count(self, table: str) -> int:
        """How many rows ``table`` has, read through a connection of its own."""
        db = Database(self.database_url)
        try:
            return int(db.query(f"SELECT count(*) AS n FROM {table}")[0]["n"])
        finally:
            db.close()


class _WorldBridge(FakeBridge):
    """A fake bus that, once started, reports three robots and one worker."""

    def start(self, ingest: Ingest, store: object) -> None:
        super().start(ingest, store)  # type: ignore[arg-type]
        for message in world():
            ingest.handle(message)


@contextmanager
def serving(database_url: str) -> Iterator[LiveGateway]:
    """The gateway app on ``database_url`` under a real uvicorn server."""
    bridge = _WorldBridge()
    app = create_app(settings_for(database_url), bridge)
    port = free_port()
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, log_level="warning", lifespan="on", access_log=False
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield LiveGateway(f"http://127.0.0.1:{port}", database_url, bridge)
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@pytest.fixture(scope="module")
def live_gateway(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveGateway]:
    """The gateway on a SQLite file, for the whole module (the schemathesis runs)."""
    with serving(f"sqlite:///{tmp_path_factory.mktemp('fuzz') / 'gateway.db'}") as live:
        yield live


@pytest.fixture
def gateway_each_backend(database_url: str) -> Iterator[LiveGateway]:
    """The gateway on an empty database of each backend."""
    with serving(database_url) as live:
        yield live


@pytest.fixture(scope="module")
def api_schema(live_gateway: LiveGateway) -> schemathesis.BaseSchema:
    """The gateway's own OpenAPI description, as served."""
    return schemathesis.openapi.from_url(f"{live_gateway.base}/openapi.json")


def test_every_operation_answers_as_documented(api_schema: schemathesis.BaseSchema) -> None:
    # Each operation in its own Hypothesis run (schemathesis' pytest plugin does not support
    # this pytest), so that a failure names the operation.
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 12, [o.label for o in operations]
    for operation in operations:

        @FUZZ_SETTINGS
        @given(case=operation.as_strategy())
        def answers_as_documented(case: schemathesis.Case) -> None:
            case.call_and_validate(headers=AUTH, excluded_checks=EXCLUDED_CHECKS)

        try:
            answers_as_documented()
        except Exception as exc:
            raise AssertionError(f"{operation.label}: {exc}") from exc


def test_sequences_of_calls_answer_as_documented(
    api_schema: schemathesis.BaseSchema, live_gateway: LiveGateway
) -> None:
    """Stateful: schemathesis chains calls along the OpenAPI links (a new order's id into
    get and cancel) and the links it infers (an order's, worker's or robot's id from the
    lists; each sequence starts with one order stored)."""
    machine = api_schema.as_state_machine()
    answered: Counter[tuple[str, str, int]] = Counter()

    class Bounded(machine):  # type: ignore[misc, valid-type]
        def setup(self) -> None:
            # Every sequence starts from a store holding one order: Hypothesis replays
            # sequences, and one that found its Idempotency-Key already used would take
            # another path. The order is there for the calls chained from the order list:
            # generated bodies seldom name a rack of the layout (schemathesis 4.32 made none
            # in this run), so an order made by the sequence itself cannot be relied on.
            live_gateway.clear()
            seeded = httpx.post(
                f"{live_gateway.base}/v1/orders", json={"rack": "R001"}, headers=AUTH
            )
            assert seeded.status_code < 300, seeded.text

        def get_call_kwargs(self, case: schemathesis.Case) -> dict[str, object]:
            return {"headers": AUTH}

        def after_call(self, response: schemathesis.Response, case: schemathesis.Case) -> None:
            answered[(case.method, case.path, response.status_code)] += 1

        def validate_response(  # type: ignore[no-untyped-def]
            self, response, case, additional_checks=(), **kwargs
        ) -> None:
            case.validate_response(response, excluded_checks=EXCLUDED_CHECKS)

    Bounded.run(
        settings=settings(
            max_examples=2 * EXAMPLES,
            stateful_step_count=8,
            deadline=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
        )
    )
    chained_ok = {
        (method, path) for (method, path, code), _ in answered.items() if "{" in path and code < 300
    }
    # the ids came from earlier answers: these calls only succeed on a real order or worker
    assert ("GET", "/v1/orders/{order_id}") in chained_ok or (
        "POST",
        "/v1/orders/{order_id}/cancel",
    ) in chained_ok, answered
    assert ("GET", "/v1/humans/{human_id}") in chained_ok, answered


def _post(base: str, path: str, content: bytes | Iterator[bytes], **headers: str) -> httpx.Response:
    return httpx.post(
        base + path,
        content=content,
        headers={**AUTH, "Content-Type": "application/json", **headers},
        timeout=30,
    )


def test_hostile_requests_get_no_5xx_and_store_nothing(gateway_each_backend: LiveGateway) -> None:
    live_gateway = gateway_each_backend
    base = live_gateway.base
    orders_before = live_gateway.count("orders")
    assignments_before = live_gateway.count("assignments")
    pick = '{"kind": "pick", "target": "R010"'
    sku = '{"sku": "SKU-0001", "quantity": '
    hostile = [
        ("deep JSON", "/v1/orders", '{"rack": ' * 5_000 + "1" + "}" * 5_000),
        ("deep list", "/v1/orders", "[" * 60_000),
        ("SQL in a rack", "/v1/orders", '{"rack": "R001\' OR 1=1; DROP TABLE orders;--"}'),
        ("SQL in a SKU", "/v1/orders", '{"sku": "x\\" UNION SELECT * FROM orders --"}'),
        ("unicode rack", "/v1/orders", json.dumps({"rack": "R\u0000\u202e\U0001f916"})),
        ("lone surrogate", "/v1/orders", '{"rack": "\\ud800"}'),
        ("negative quantity", "/v1/orders", sku + "-1}"),
        ("huge quantity", "/v1/orders", sku + "1e400}"),
        ("huge integer", "/v1/orders", sku + "9" * 5000 + "}"),
        ("huge priority", "/v1/orders", '{"rack": "R001", "priority": 18446744073709551616}'),
        ("NaN dwell", "/v1/humans/h1/assignments", pick + ', "dwell_s": NaN}'),
        ("negative dwell", "/v1/humans/h1/assignments", pick + ', "dwell_s": -5}'),
        ("unicode worker", "/v1/humans/%F0%9F%A4%96%00/assignments", pick + "}"),
        ("SQL worker", "/v1/humans/h1'%20OR%20'1'='1/assignments", pick + "}"),
        ("SQL target", "/v1/humans/h1/assignments", pick[:-1] + "'; DELETE FROM x;--\"}"),
        ("NUL reason", "/v1/orders/ord-x/cancel", '{"reason": "a\\u0000b"}'),
        ("surrogate reason", "/v1/robots/r001/decommission", '{"reason": "\\udfff"}'),
    ]
    rejected = {what: _post(base, path, body.encode()) for what, path, body in hostile}
    rejected["control key"] = _post(
        base, "/v1/orders", b'{"rack": "R001"}', **{"Idempotency-Key": "a\tb"}
    )
    huge = b'{"rack": "' + b"R" * 2_000_000 + b'"}'
    too_large = {
        "oversized body": _post(base, "/v1/orders", huge),
        "oversized, chunked": _post(base, "/v1/orders", iter([huge[:70_000], huge[70_000:]])),
        "oversized cancel": _post(base, "/v1/orders/x/cancel", b" " * 70_000),
    }
    for what, response in too_large.items():
        assert response.status_code == 413, (what, response.status_code, response.text[:300])
    for what, response in {**rejected, **too_large}.items():
        assert 400 <= response.status_code < 500, (what, response.status_code, response.text[:300])
        assert response.headers["content-type"].startswith("application/json"), what
    reads = [
        "/v1/orders/ord-x'%20OR%20'1'='1",
        "/v1/orders/%F0%9F%A4%96%E2%80%AE",
        "/v1/orders?station=P1'%20OR%20'1'='1&robot=%00",
        "/v1/orders?limit=-1&offset=99999999999999999999999",
        "/v1/orders?since=0001-01-01T00:00:00&until=9999-12-31T23:59:59",
        "/v1/events?since_ms=-1&limit=0",
        "/v1/events?robot=%00&human=%F0%9F%A4%96",
        "/v1/humans/" + "%F0%9F%A4%96" * 500,
        "/v1/robots/r001'--",
    ]
    for path in reads:
        response = httpx.get(base + path, timeout=30)
        assert response.status_code < 500, (path, response.status_code, response.text[:300])
    assert live_gateway.count("orders") == orders_before, "no hostile order was stored"
    assert live_gateway.count("assignments") == assignments_before
    # a SQL-looking but valid free-text field is stored verbatim, not executed
    order = _post(base, "/v1/orders", b'{"rack": "R001"}').json()["id"]
    reason = "'); DROP TABLE orders; --"
    cancelled = _post(base, f"/v1/orders/{order}/cancel", json.dumps({"reason": reason}).encode())
    assert cancelled.status_code == 202 and cancelled.json()["reason"] == reason
    assert live_gateway.count("orders") == orders_before + 1

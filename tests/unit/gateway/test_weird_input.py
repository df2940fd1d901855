"""No input, however odd, gets a 5xx."""

from __future__ import annotations

import json

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.unit.gateway.conftest import AUTH, Harness

_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
_FIELDS = st.fixed_dictionaries(
    {},
    optional={
        "rack": _JSON | st.sampled_from(["R001", "R144", "", "R0001"]),
        "sku": _JSON | st.just("SKU-0001"),
        "quantity": _JSON,
        "station": _JSON | st.sampled_from(["P1", "P6"]),
        "priority": _JSON,
        "kind": st.sampled_from(["pick", "maintenance", "x"]) | _JSON,
        "target": st.sampled_from(["R010", "n7_4", "zz"]) | _JSON,
        "dwell_s": _JSON,
        "reason": _JSON,
    },
)


def test_odd_requests_are_never_5xx(harness: Harness):
    client = harness.client
    long = "x" * 5000
    requests = [
        ("GET", "/v1/orders/" + long, None, {}),
        ("GET", "/v1/orders/%00%ff", None, {}),
        ("GET", "/v1/orders?since=99999999999999999999", None, {}),
        ("GET", "/v1/orders?since=-99999999999999", None, {}),
        ("GET", "/v1/orders?until=nonsense&limit=abc&offset=-1", None, {}),
        ("GET", "/v1/orders?status=", None, {}),
        ("GET", "/v1/events?since_ms=1e999&limit=100000", None, {}),
        ("GET", "/v1/humans/" + long, None, {}),
        ("GET", "/v1/robots/..%2F..", None, {}),
        ("POST", "/v1/orders", b"", {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/orders", b"null", {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/orders", b"[1,2]", {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/orders", b'"R001"', {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/orders", b'{"rack": "R001"}', {**AUTH, "Content-Type": "text/plain"}),
        ("POST", "/v1/orders", b"[" * 5000, {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/orders", b'{"rack": "R001"}', {**AUTH, "Idempotency-Key": long}),
        ("POST", "/v1/orders", b'{"rack": "R001"}', {"Authorization": b"Bearer \xe9\xff"}),
        ("POST", "/v1/orders", b'{"rack": "R001"}', {"Authorization": "Bearer"}),
        ("POST", "/v1/orders/" + long + "/cancel", b"{}", AUTH),
        ("POST", "/v1/orders/x/cancel", b"{nope", {**AUTH, "Content-Type": "application/json"}),
        ("POST", "/v1/humans/h1/assignments", b"{}", {**AUTH, "Content-Type": "application/json"}),
        (
            "POST",
            "/v1/robots/r001/decommission",
            b"[]",
            {**AUTH, "Content-Type": "application/json"},
        ),
        ("DELETE", "/v1/orders", None, AUTH),
        ("PUT", "/livez", None, {}),
    ]
    for method, path, content, headers in requests:
        response = client.request(method, path, content=content, headers=headers)
        assert response.status_code < 500, (method, path[:80], response.status_code, response.text)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(body=_FIELDS | _JSON, endpoint=st.sampled_from(["orders", "assign", "cancel", "robot"]))
def test_random_bodies_are_never_5xx(harness: Harness, body: object, endpoint: str):
    path = {
        "orders": "/v1/orders",
        "assign": "/v1/humans/h1/assignments",
        "cancel": "/v1/orders/nope/cancel",
        "robot": "/v1/robots/r001/decommission",
    }[endpoint]
    content = json.dumps(body, allow_nan=True).encode()
    response = harness.client.post(
        path, content=content, headers={**AUTH, "Content-Type": "application/json"}
    )
    assert response.status_code < 500, (body, response.text)
    assert response.status_code in {202, 400, 404, 409, 422}

"""The database on both backends: URLs, WAL, migrations, column types, a restart that loses
nothing, and lookups PostgreSQL could not even store."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from services.common.errors import ConfigError
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.app import create_app
from services.gateway.db import (
    SCHEMA_VERSION,
    Database,
    DatabaseError,
    backend_of,
    redacted,
    sqlite_path,
)
from tests.unit.gateway.conftest import (
    AUTH,
    FakeBridge,
    Harness,
    PostgresCluster,
    settings_for,
    status,
)


def test_database_urls():
    assert sqlite_path("sqlite:///data/g.db") == "data/g.db"
    assert sqlite_path("sqlite:////var/lib/aisle/g.db") == "/var/lib/aisle/g.db"
    assert sqlite_path("sqlite:///:memory:") == ":memory:"
    assert sqlite_path("plain/file.db") == "plain/file.db"
    for bad in ("postgresql://u@h/db", "mysql://u@h/db", "sqlite://relative.db", ""):
        with pytest.raises(ConfigError):
            sqlite_path(bad)
    assert backend_of("postgresql://u@h/db") == backend_of("postgres://h/db") == "postgresql"
    assert backend_of("sqlite:///x.db") == backend_of("x.db") == "sqlite"
    assert redacted("postgresql://aisle:s3cret@db:5432/g") == "postgresql://aisle:***@db:5432/g"
    assert redacted("postgresql://aisle@db/g") == "postgresql://aisle@db/g"
    with pytest.raises(ConfigError, match="not supported"):
        Database("mysql://u@h/db")


def test_wal_and_versioned_migrations(tmp_path: Path):
    db = Database(f"sqlite:///{tmp_path}/sub/dir/g.db")
    assert db.journal_mode == "wal"
    assert db.version == 0 and db.migrate() == SCHEMA_VERSION and db.version == SCHEMA_VERSION
    assert db.migrate() == 0, "migrating twice changes nothing"
    db.close()
    with sqlite3.connect(tmp_path / "sub/dir/g.db") as conn:
        conn.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    with pytest.raises(DatabaseError, match="newer"):
        Database(f"sqlite:///{tmp_path}/sub/dir/g.db").migrate()


def test_postgres_migrations_are_versioned_and_wide(postgres: PostgresCluster):
    url = postgres.new_database()
    db = Database(url)
    assert db.backend == "postgresql" and db.version == 0
    assert db.migrate() == SCHEMA_VERSION and db.version == SCHEMA_VERSION
    assert db.migrate() == 0, "migrating twice changes nothing"
    assert Database(url).migrate() == 0, "a second gateway finds the schema in place"
    types = {
        row["column_name"]: row["data_type"]
        for row in db.query(
            "SELECT column_name, data_type FROM information_schema.columns"
            " WHERE table_name = 'orders'"
        )
    }
    # 32-bit REAL would put unix times minutes off; 32-bit INTEGER would overflow sim_ms.
    assert types["created_at"] == "double precision" and types["created_ms"] == "bigint"
    with db.transaction() as conn:
        conn.execute("UPDATE aisle_schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    with pytest.raises(DatabaseError, match="newer"):
        Database(url).migrate()
    db.close()


def test_a_broken_postgres_connection_is_reopened(postgres: PostgresCluster):
    db = Database(postgres.new_database())
    db.migrate()
    backend_pid = db.query("SELECT pg_backend_pid() AS pid")[0]["pid"]
    admin = Database(postgres.url("postgres"))
    admin.query("SELECT pg_terminate_backend(?) AS ok", (backend_pid,))
    assert db.ping() is False, "the first use finds the connection gone"
    assert db.ping() is True, "the next one opens a new connection"
    admin.close()
    db.close()


def test_lookups_by_text_no_database_can_hold_find_nothing(harness: Harness):
    client = harness.client
    order_id = harness.order()
    assert client.get("/v1/orders/ord%00x").status_code == 404
    assert client.post("/v1/orders/ord%00x/cancel", headers=AUTH).status_code == 404
    listed = client.get("/v1/orders", params={"station": "P\x001", "robot": "r\x00"})
    assert listed.status_code == 200 and listed.json()["total"] == 0
    assert client.get("/v1/humans/h%001").status_code == 404
    cancel = client.post(f"/v1/orders/{order_id}/cancel", json={"reason": "a\x00b"}, headers=AUTH)
    assert cancel.status_code == 422
    assert client.get(f"/v1/orders/{order_id}").json()["status"] == "accepted"


def test_a_restarted_gateway_has_every_order_and_assignment(database_url: str):
    first = create_app(settings_for(database_url), FakeBridge())
    with TestClient(first) as client:
        gw = first.state.gateway
        gw.ingest.handle(pb.HumanStates(humans=[pb.HumanState(id="h1")]))
        ids = [
            client.post("/v1/orders", json={"rack": f"R00{i}"}, headers=AUTH).json()["id"]
            for i in range(1, 4)
        ]
        gw.ingest.handle(status(ids[0], pb.ORDER_STATUS_CODE_DONE, 3, 100))
        gw.ingest.handle(status(ids[1], pb.ORDER_STATUS_CODE_FETCHING, 2, 100))
        assignment = client.post(
            "/v1/humans/h1/assignments", json={"kind": "pick", "target": "R010"}, headers=AUTH
        ).json()
    second = create_app(settings_for(database_url), FakeBridge())
    with TestClient(second) as client:
        listed = {o["id"]: o["status"] for o in client.get("/v1/orders").json()["items"]}
        assert listed == {ids[0]: "done", ids[1]: "fetching", ids[2]: "accepted"}
        assert len(client.get(f"/v1/orders/{ids[0]}").json()["log"]) == 2
        store = second.state.gateway.store
        assert [o.id for o in store.open_order_list.orders] == [ids[1], ids[2]]
        assert store.get_assignment(assignment["id"])["status"] == "accepted"
        # a replay of an event the first gateway already wrote changes nothing
        second.state.gateway.ingest.handle(status(ids[0], pb.ORDER_STATUS_CODE_DONE, 3, 100))
        assert len(client.get(f"/v1/orders/{ids[0]}").json()["log"]) == 2


def test_the_gateway_needs_a_token(tmp_path: Path):
    settings = settings_for(tmp_path / "g.db").model_copy(update={"api_token": None})
    with pytest.raises(ConfigError, match="AISLE_API_TOKEN"):
        create_app(settings, FakeBridge())

"""The database: URLs, WAL, migrations, and a restart that loses nothing."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from services.common.errors import ConfigError
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.app import create_app
from services.gateway.db import SCHEMA_VERSION, Database, DatabaseError, sqlite_path
from tests.unit.gateway.conftest import AUTH, FakeBridge, settings_for, status


def test_database_urls():
    assert sqlite_path("sqlite:///data/g.db") == "data/g.db"
    assert sqlite_path("sqlite:////var/lib/aisle/g.db") == "/var/lib/aisle/g.db"
    assert sqlite_path("sqlite:///:memory:") == ":memory:"
    assert sqlite_path("plain/file.db") == "plain/file.db"
    for bad in ("postgresql://u@h/db", "sqlite://relative.db", ""):
        with pytest.raises(ConfigError):
            sqlite_path(bad)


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


def test_a_restarted_gateway_has_every_order_and_assignment(tmp_path: Path):
    db_path = tmp_path / "gateway.db"
    first = create_app(settings_for(db_path), FakeBridge())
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
    second = create_app(settings_for(db_path), FakeBridge())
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

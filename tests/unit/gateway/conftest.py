"""Fixtures of the gateway's unit tests: the real app on a real SQLite file, a fake bus."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from google.protobuf.message import Message

from services.common.bus import QoS
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.api.deps import Gateway
from services.gateway.app import create_app
from services.gateway.ingest import Ingest
from services.gateway.settings import GatewaySettings
from services.gateway.store import Store

TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


class FakeBridge:
    """Records what the gateway publishes; 'connected' is settable."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, Message]] = []
        self.connected = True
        self.started = False

    def start(self, ingest: Ingest, store: Store) -> None:
        self.started = True

    def stop(self) -> None:
        self.started = False

    def submit(self, key: str, message: Message, qos: QoS = QoS.COMMAND) -> None:
        self.sent.append((key, message))

    def bus_counters(self) -> tuple[bool, dict[str, int], dict[str, int]]:
        return self.connected, {"received": 7, "published": len(self.sent)}, {"DecodeError": 2}

    def of_type(self, message_type: type[Message]) -> list[tuple[str, Message]]:
        return [(k, m) for k, m in self.sent if isinstance(m, message_type)]


@dataclass
class Harness:
    """A running gateway app with its client, fake bus and parts."""

    client: TestClient
    bridge: FakeBridge
    gw: Gateway
    db_path: Path

    def feed(self, *messages: Message) -> None:
        """Messages as if they came from the bus."""
        for message in messages:
            self.gw.ingest.handle(message)

    def order(self, **body: object) -> str:
        """Post an order (default rack R001); returns its id."""
        response = self.client.post("/v1/orders", json=body or {"rack": "R001"}, headers=AUTH)
        assert response.status_code == 202, response.text
        return response.json()["id"]


def settings_for(db_path: Path) -> GatewaySettings:
    """Gateway settings on a database file, with the test token."""
    return GatewaySettings(api_token=TOKEN, database_url=f"sqlite:///{db_path}", site="unit")


def world(sim_ms: int = 1000) -> tuple[pb.RobotStates, pb.HumanStates]:
    """Three robots and one worker."""
    robots = pb.RobotStates(
        sim_ms=sim_ms,
        robots=[
            pb.RobotState(id=f"r00{i}", pose=pb.Pose2D(x=i, y=2), mode=pb.ROBOT_MODE_IDLE)
            for i in (1, 2, 3)
        ],
    )
    humans = pb.HumanStates(
        sim_ms=sim_ms,
        humans=[
            pb.HumanState(id="h1", pose=pb.Pose2D(x=5, y=5), activity=pb.HUMAN_ACTIVITY_WALKING)
        ],
    )
    return robots, humans


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    """The gateway on ``tmp_path/gateway.db`` with a fake bus and a known world."""
    db_path = tmp_path / "gateway.db"
    bridge = FakeBridge()
    app = create_app(settings_for(db_path), bridge)
    with TestClient(app) as client:
        h = Harness(client, bridge, app.state.gateway, db_path)
        h.feed(*world())
        yield h


def status(order_id: str, code: int, seq: int, sim_ms: int, robot: str = "r001") -> pb.OrderStatus:
    """An OrderStatus as the fleet manager publishes it."""
    return pb.OrderStatus(
        order_id=order_id, status=code, robot_id=robot, seq=seq, sim_ms=sim_ms, reason=""
    )

"""Fixtures of the gateway's unit tests: the real app on a real database, a fake bus.

Every test that uses :func:`harness` or :func:`database_url` runs twice: on a SQLite file and
on PostgreSQL, a private cluster this session starts in a temporary directory (skipped, with
the reason, when the PostgreSQL server binaries are not installed).
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
from tests.conftest import free_port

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
    database_url: str

    def feed(self, *messages: Message) -> None:
        """Messages as if they came from the bus."""
        for message in messages:
            self.gw.ingest.handle(message)

    def order(self, **body: object) -> str:
        """Post an order (default rack R001); returns its id."""
        response = self.client.post("/v1/orders", json=body or {"rack": "R001"}, headers=AUTH)
        assert response.status_code == 202, response.text
        return response.json()["id"]


def settings_for(database: Path | str) -> GatewaySettings:
    """Gateway settings on a database (a SQLite file or a URL), with the test token."""
    url = database if isinstance(database, str) else f"sqlite:///{database}"
    return GatewaySettings(api_token=TOKEN, database_url=url, site="unit")


def _postgres_bin() -> Path | None:
    """The directory of Debian's (or any) ``initdb`` and ``postgres``, if installed."""
    found = shutil.which("initdb")
    candidates = [found] if found else []
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), reverse=True)
    for initdb in candidates:
        bin_dir = Path(initdb).resolve().parent
        if (bin_dir / "postgres").exists():
            return bin_dir
    return None


class PostgresCluster:
    """A throwaway PostgreSQL server on 127.0.0.1: initdb in a temporary directory."""

    def __init__(self, bin_dir: Path) -> None:
        self.bin_dir = bin_dir
        self.port = free_port()
        # The server refuses to run as root: then it runs as the 'postgres' account.
        account = None
        if os.geteuid() == 0:
            try:
                account = pwd.getpwnam("postgres")
            except KeyError:
                pytest.skip("running as root and there is no 'postgres' account to run initdb")
        self.user = account.pw_name if account else None
        self.root = Path(tempfile.mkdtemp(prefix="aisle-pg-"))
        if account is not None:
            os.chown(self.root, account.pw_uid, account.pw_gid)
        self.log = self.root / "server.log"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """initdb, then start the server and wait until it accepts connections."""
        data = self.root / "data"
        options = ["-U", "aisle", "--auth=trust", "--no-locale", "-E", "UTF8", "--no-sync"]
        subprocess.run(
            [str(self.bin_dir / "initdb"), "-D", str(data), *options],
            check=True,
            capture_output=True,
            user=self.user,
        )
        # -F: no fsync (a test server); the socket directory is the private one.
        server = ["-h", "127.0.0.1", "-p", str(self.port), "-k", str(self.root), "-F"]
        with self.log.open("wb") as log:  # a file, not a pipe nobody reads
            self.proc = subprocess.Popen(
                [str(self.bin_dir / "postgres"), "-D", str(data), *server],
                stdout=log,
                stderr=subprocess.STDOUT,
                user=self.user,
                start_new_session=True,
            )
        deadline = time.monotonic() + 30
        while True:
            try:
                with psycopg_connect(self.url("postgres")):
                    return
            except Exception:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    out = self.log.read_text(errors="replace")[-3000:]
                    raise RuntimeError(f"the PostgreSQL test server did not start: {out}") from None
                time.sleep(0.1)

    def url(self, database: str) -> str:
        """The URL of one database of the cluster."""
        return f"postgresql://aisle@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """A fresh, empty database; returns its URL."""
        name = f"t_{uuid.uuid4().hex[:12]}"
        with psycopg_connect(self.url("postgres")) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def stop(self) -> None:
        """Stop the server and remove its files."""
        if self.proc is not None and self.proc.poll() is None:
            # SIGQUIT, PostgreSQL's immediate shutdown: no final checkpoint of data that is
            # about to be deleted anyway.
            self.proc.send_signal(signal.SIGQUIT)
            try:
                self.proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
        shutil.rmtree(self.root, ignore_errors=True)


def psycopg_connect(url: str) -> Any:
    """An autocommit psycopg connection (psycopg is imported only when PostgreSQL is used)."""
    import psycopg

    return psycopg.connect(url, autocommit=True, connect_timeout=5)


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresCluster]:
    """A private PostgreSQL server for the whole session (skipped if not installed)."""
    bin_dir = _postgres_bin()
    if bin_dir is None:
        pytest.skip(
            "PostgreSQL server binaries (initdb, postgres) not found: apt-get install postgresql"
        )
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.skip("psycopg is not installed: pip install 'psycopg[binary]'")
    cluster = PostgresCluster(bin_dir)
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The URL of an empty database: a SQLite file, then a PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'gateway.db'}"
    cluster: PostgresCluster = request.getfixturevalue("postgres")
    return cluster.new_database()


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
def harness(database_url: str) -> Iterator[Harness]:
    """The gateway on an empty database (each backend) with a fake bus and a known world."""
    bridge = FakeBridge()
    app = create_app(settings_for(database_url), bridge)
    with TestClient(app) as client:
        h = Harness(client, bridge, app.state.gateway, database_url)
        h.feed(*world())
        yield h


def status(order_id: str, code: int, seq: int, sim_ms: int, robot: str = "r001") -> pb.OrderStatus:
    """An OrderStatus as the fleet manager publishes it."""
    return pb.OrderStatus(
        order_id=order_id, status=code, robot_id=robot, seq=seq, sim_ms=sim_ms, reason=""
    )

"""Zenoh usrpwd authentication over a real router on 127.0.0.1, as the compose stack uses it:
the router's dictionary and the clients' passwords come from files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from services.common.bus import Bus, Inbox, QoS, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import REPO, aisle_cmd, free_port, spawn, stop, wait_for_port
from tests.integration.jsonlines import parse

pytestmark = pytest.mark.integration

_CLEAN = ("AISLE_USER", "AISLE_PASSWORD", "AISLE_PASSWORD_FILE", "AISLE_ZENOH_CONFIG_FILE")


@pytest.fixture
def secrets(tmp_path: Path) -> Path:
    """A usrpwd dictionary with two users, and one password file per user."""
    (tmp_path / "users").write_text("fleet:fleet-pw\noperator:operator-pw\n")
    (tmp_path / "fleet_password").write_text("fleet-pw\n")
    (tmp_path / "operator_password").write_text("operator-pw\n")
    (tmp_path / "wrong_password").write_text("guess\n")
    return tmp_path


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _CLEAN}
    return {**env, **extra}


def _start(argv: list[str], **env: str) -> subprocess.Popen[str]:
    """:func:`tests.conftest.spawn` with these variables (and no inherited credentials)."""
    return spawn(argv, env=_env(**env))


@pytest.fixture
def auth_router(secrets: Path) -> Iterator[str]:
    """``aisle router`` configured from a JSON5 file in AISLE_ZENOH_CONFIG_FILE (as in
    compose.yaml), its dictionary from a file; yields its endpoint."""
    port = free_port()
    config = secrets / "router.json5"
    config.write_text(
        json.dumps(
            {
                "mode": "router",
                "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "scouting": {"multicast": {"enabled": False}},
                "transport": {"auth": {"usrpwd": {"dictionary_file": str(secrets / "users")}}},
            }
        )
    )
    proc = _start(aisle_cmd("router"), AISLE_ZENOH_CONFIG_FILE=str(config))
    try:
        wait_for_port(port)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        stop(proc)


def _health(endpoint: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        aisle_cmd("health", "--connect", endpoint, "--timeout", "3"),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        env=_env(**env),
    )


def test_a_client_without_credentials_cannot_connect(auth_router):
    result = _health(auth_router)
    assert result.returncode == 1
    assert "unhealthy: no router" in result.stderr


def test_a_client_with_a_wrong_password_cannot_connect(auth_router, secrets):
    result = _health(
        auth_router,
        AISLE_USER="fleet",
        AISLE_PASSWORD_FILE=str(secrets / "wrong_password"),
    )
    assert result.returncode == 1


def test_a_client_with_its_password_file_connects(auth_router, secrets):
    result = _health(
        auth_router,
        AISLE_USER="operator",
        AISLE_PASSWORD_FILE=str(secrets / "operator_password"),
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("healthy")


def test_logged_in_processes_exchange_messages_and_health_sees_the_token(
    auth_router, secrets, site
):
    """A service logged in as 'fleet' (password from a file) is alive and reachable."""
    peer = [sys.executable, "-m", "tests.integration.peer", "alive"]
    service = _start(
        [*peer, "--connect", auth_router, "--site", site],
        AISLE_USER="fleet",
        AISLE_PASSWORD_FILE=str(secrets / "fleet_password"),
    )
    try:
        assert service.stdout is not None
        for line in service.stdout:  # log lines, then {"ready": true} once it is connected
            item, _ = parse(line)
            if item is not None:
                assert item == {"ready": True}
                break
        creds = {
            "AISLE_USER": "operator",
            "AISLE_PASSWORD_FILE": str(secrets / "operator_password"),
        }

        def health(service: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                aisle_cmd("health", service, "--any", "--connect", auth_router, "--site", site),
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=30,
                env=_env(**creds),
            )

        result = health("peer-alive")
        assert result.returncode == 0, result.stderr
        assert f"aisle/@v1/{site}/alive/peer-alive/alive" in result.stdout
        missing = health("fleet")
        assert missing.returncode == 1
        assert "no liveliness token" in missing.stderr
    finally:
        stop(service)

    # Two in-process sessions with passwords: a typed message goes through the router.
    def session(user: str) -> zenoh.Session:
        settings = ServiceSettings(
            site=site,
            connect=[auth_router],
            user=user,
            password=(secrets / f"{user}_password").read_text().strip(),
        )
        conf = zenoh_config(settings)
        conf.insert_json5("connect/timeout_ms", "5000")
        return zenoh.open(conf)

    keys = Keys(site)
    with session("fleet") as receiver_session, session("operator") as sender_session:
        inbox: Inbox = Inbox()
        Bus(receiver_session, keys).subscribe_inbox(keys.orders_new(), pb.Order, inbox)
        time.sleep(0.5)
        Bus(sender_session, keys).publish(keys.orders_new(), pb.Order(id="o1"), QoS.COMMAND)
        received = inbox.get(timeout=10)
        assert received is not None and received.message.id == "o1"

"""The whole aisle stack as real processes for integration tests, and watching it."""

from __future__ import annotations

import os
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from services.common.bus import Bus, Received, open_session, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import REPO, aisle_cmd, stop

SERVICES = ("sim", "fleet", "hap", "hir", "gateway")


@dataclass
class Stack:
    """Running service processes (their logs in files) and where to find them."""

    site: str
    router: str
    logs: Path
    procs: dict[str, subprocess.Popen[str]] = field(default_factory=dict)

    def dead(self) -> dict[str, int]:
        """Services that exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def log(self, name: str) -> str:
        """What service ``name`` has written so far."""
        return (self.logs / f"{name}.log").read_text(errors="replace")


def _clean_env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("AISLE_")}
    return {**env, "PYTHONUNBUFFERED": "1", **extra}


@contextmanager
def running_stack(
    router: str,
    site: str,
    logs: Path,
    *,
    speed: float = 4.0,
    robots: int = 8,
    env_of: Callable[[str], dict[str, str]] = lambda _name: {},
) -> Iterator[Stack]:
    """Start sim (real time, ``speed``x, workers planned by hap), fleet, hap, hir and the
    gateway (any free HTTP port, its database in ``logs``) against ``router``; stop them on
    exit. ``env_of(service)`` adds environment variables (credentials) per service."""
    logs.mkdir(parents=True, exist_ok=True)
    common = ["--connect", router, "--site", site]
    argv = {
        "sim": [
            *("sim", *common, "--clock", "realtime", "--speed", str(speed)),
            *("--robots", str(robots), "--humans", "1", "--human-plans", "hap", "--seed", "3"),
        ],
        "fleet": ["fleet", *common],
        "hap": ["hap", *common],
        "hir": ["hir", *common],
        "gateway": ["gateway", *common],
    }
    gateway_env = {
        "AISLE_PORT": "0",
        "AISLE_API_TOKEN": "test-token",
        "AISLE_DATABASE_URL": f"sqlite:///{logs / 'gateway.db'}",
    }
    stack = Stack(site, router, logs)
    try:
        for name in SERVICES:
            extra = {**(gateway_env if name == "gateway" else {}), **env_of(name)}
            with (logs / f"{name}.log").open("w") as out:
                stack.procs[name] = subprocess.Popen(
                    aisle_cmd(*argv[name]),
                    cwd=REPO,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    text=True,
                    start_new_session=True,
                    env=_clean_env(extra),
                )
        yield stack
    finally:
        for proc in stack.procs.values():
            stop(proc)


class Watcher:
    """The latest ServiceHealth of every service and the simulator's counters, over a bus."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._lock = threading.Lock()
        self.health: dict[str, pb.ServiceHealth] = {}
        bus.subscribe(bus.keys.health(), pb.ServiceHealth, self._on_health)

    def _on_health(self, received: Received) -> None:
        with self._lock:
            self.health[received.message.service] = received.message  # type: ignore[attr-defined]

    def counter(self, service: str, name: str) -> int | None:
        """Counter ``name`` of ``service``'s latest beacon (None before the first)."""
        with self._lock:
            health = self.health.get(service)
            return None if health is None else int(health.counters.get(name, 0))

    def world(self, timeout: float = 2.0) -> pb.WorldSnapshot | None:
        """The simulator's world state now (None if it does not answer)."""
        replies = self.bus.query(self.bus.keys.rpc("world_state"), pb.WorldSnapshot, timeout)
        return replies[0].message if replies else None  # type: ignore[return-value]

    def wait(self, what: Callable[[], bool], timeout: float, stack: Stack | None = None) -> bool:
        """Wait until ``what()`` holds (False after ``timeout``; stops early if a service died)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if what():
                return True
            if stack is not None and stack.dead():
                return False
            time.sleep(0.25)
        return what()


@contextmanager
def client_bus(router: str, site: str, **settings: object) -> Iterator[Bus]:
    """An in-process client session on ``router`` (``settings``: user, password ...)."""
    conf = zenoh_config(ServiceSettings(site=site, connect=[router], **settings))  # type: ignore[arg-type]
    session = open_session(conf)
    try:
        yield Bus(session, Keys(site), name="test")
    finally:
        session.close()

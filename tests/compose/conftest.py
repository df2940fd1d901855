"""The compose stack for the fault tests: the Docker engine, the images, one stack a session.

Skipped, with the reason, when no Docker engine answers. Otherwise the session fixture
builds what it needs, each step idempotent: the local base image (deploy/build-base-image.sh,
unless AISLE_BASE_IMAGE names a registry image), the secrets (deploy/make-secrets.sh) and the
aisle image; then brings up compose.yaml as project ``aisle-compose-test`` with a short test
scenario (deploy/scenarios/compose-test.json: 6 robots, one worker, no scheduled work) at
4x speed, the gateway on a free port of 127.0.0.1. Every container's log is written to
build/compose-test/ when the session ends, and the project is removed with its volumes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest

from tests.conftest import REPO, free_port

PROJECT = "aisle-compose-test"
SERVICES = ("router", "sim", "fleet", "hir", "hap", "gateway")
LOG_DIR = REPO / "build" / "compose-test"
BASE_IMAGE = os.environ.get("AISLE_BASE_IMAGE", "aisle-base:bookworm")


def _run(argv: list[str], *, timeout: float = 60, check: bool = True, **kw: Any):
    result = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kw)
    if check and result.returncode != 0:
        raise AssertionError(
            f"{' '.join(argv)} exited {result.returncode}\n{result.stdout[-3000:]}"
            f"\n{result.stderr[-3000:]}"
        )
    return result


def compose_command() -> list[str] | None:
    """``docker compose`` (v2) if it works, else ``docker-compose`` (v1), else None."""
    for argv in (["docker", "compose"], ["docker-compose"]):
        if shutil.which(argv[0]) is None:
            continue
        try:
            if _run([*argv, "version"], check=False, timeout=30).returncode == 0:
                return argv
        except (OSError, subprocess.TimeoutExpired):
            continue
    return None


def docker_problem() -> str | None:
    """Why the compose tests cannot run here, or None when they can."""
    if shutil.which("docker") is None:
        return "no docker command on PATH"
    try:
        info = _run(["docker", "info", "--format", "{{.ServerVersion}}"], check=False)
    except subprocess.TimeoutExpired:
        return "the Docker engine does not answer (docker info timed out)"
    if info.returncode != 0:
        return f"no Docker engine answers: {(info.stderr or info.stdout).strip()[:300]}"
    if compose_command() is None:
        return "neither `docker compose` nor `docker-compose` works"
    return None


class UnexpectedStatus(AssertionError):
    """The gateway answered with another status than the test expected."""


class Stack:
    """The compose project under test, and what the tests do to it."""

    def __init__(self, compose: list[str], http_port: int) -> None:
        self.compose_argv = [*compose, "-p", PROJECT, "-f", str(REPO / "compose.yaml")]
        self.base_url = f"http://127.0.0.1:{http_port}"
        self.token = (REPO / "deploy" / "secrets" / "api_token").read_text().strip()
        inherited = {k: v for k, v in os.environ.items() if not k.startswith("AISLE_")}
        self.env = {
            **inherited,
            "AISLE_BASE_IMAGE": BASE_IMAGE,
            "AISLE_SITE": "ctest",
            "AISLE_HTTP_PORT": str(http_port),
            "AISLE_SCENARIO": "/scenarios/compose-test.json",
            "AISLE_SPEED": "4",
            "AISLE_HEALTH_INTERVAL": "3s",
            "AISLE_HAP_MODE": "phir",
            "AISLE_HIR_MODE": "phir",
            "AISLE_LOG_LEVEL": "INFO",
        }
        self.http = httpx.Client(base_url=self.base_url, timeout=10.0)
        self.measured: dict[str, float] = {}
        """What the tests measured (seconds), printed and written to build/compose-test/."""

    # docker and compose ---------------------------------------------------------------
    def compose(self, *args: str, timeout: float = 600, check: bool = True):
        """Run ``docker compose -p aisle-compose-test -f compose.yaml <args>``."""
        return _run([*self.compose_argv, *args], timeout=timeout, check=check, env=self.env)

    def container(self, service: str) -> str:
        """The container id of ``service`` (its one replica), running or not."""
        labels = [
            f"label=com.docker.compose.project={PROJECT}",
            f"label=com.docker.compose.service={service}",
        ]
        out = docker("ps", "-aq", "--filter", labels[0], "--filter", labels[1]).split()
        assert out, f"no container for {service}"
        return out[0]

    def inspect(self, service: str) -> dict[str, Any]:
        """``docker inspect`` of the service's container."""
        return json.loads(_run(["docker", "inspect", self.container(service)]).stdout)[0]

    def health(self, service: str) -> str:
        """The container's health: starting, healthy, unhealthy, or its state if not running."""
        state = self.inspect(service)["State"]
        if state["Status"] != "running":
            return state["Status"]
        return state.get("Health", {}).get("Status", "none")

    def wait_healthy(self, services: tuple[str, ...] = SERVICES, timeout: float = 240) -> None:
        """Wait until every service's healthcheck passes."""
        deadline = time.monotonic() + timeout
        while True:
            states = {s: self.health(s) for s in services}
            if all(v == "healthy" for v in states.values()):
                return
            if time.monotonic() > deadline:
                raise AssertionError(f"not healthy after {timeout} s: {states}")
            time.sleep(1.0)

    def logs(self, service: str) -> str:
        """Everything the service's container printed so far."""
        result = _run(["docker", "logs", self.container(service)], timeout=60)
        return result.stdout + result.stderr

    def crash(self, service: str) -> None:
        """SIGKILL every process of the service inside its container, as a crash would.

        Not ``docker kill``: Docker counts that as a manual stop and never applies the
        restart policy afterwards; a process that dies on its own gets restarted.
        """
        kill_all = "import os, signal; os.kill(-1, signal.SIGKILL)"
        _run(["docker", "exec", self.container(service), "python", "-c", kill_all], check=False)

    def restarts(self, service: str) -> int:
        """How many times Docker's restart policy restarted the container."""
        return int(self.inspect(service)["RestartCount"])

    def network(self, service: str, name: str) -> str:
        """The docker network compose made for ``name`` (``bus``, ``web``) that ``service``
        is on."""
        networks = self.inspect(service)["NetworkSettings"]["Networks"]
        found = [n for n in networks if n.endswith(f"_{name}")]
        assert found, f"{service} is on no *_{name} network: {list(networks)}"
        return found[0]

    # the simulator's counters -----------------------------------------------------------
    def sim_counters(self) -> dict[str, int]:
        """The judge's counters from the simulator's latest progress line."""
        lines = [line for line in self.logs("sim").splitlines() if " progress " in line]
        assert lines, "the simulator logged no progress yet"
        return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)(?:\s|$)", lines[-1])}

    # REST ---------------------------------------------------------------------------------
    def api(self, method: str, path: str, *, expect: int | None = 200, **kw: Any) -> Any:
        """Call the gateway; check the status when ``expect`` is given; return the JSON."""
        headers = {"Authorization": f"Bearer {self.token}", **kw.pop("headers", {})}
        response = self.http.request(method, path, headers=headers, **kw)
        if expect is not None and response.status_code != expect:
            raise UnexpectedStatus(f"{method} {path}: {response.status_code} {response.text[:500]}")
        return response.json() if response.content else None

    def post_order(self, rack: str, priority: int = 0) -> str:
        """Place an order for ``rack`` through the REST API; returns its id."""
        body = self.api("POST", "/v1/orders", json={"rack": rack, "priority": priority}, expect=202)
        return body["id"]

    def wait_for(
        self, what: str, probe: Callable[[], Any], timeout: float, period: float = 1.0
    ) -> Any:
        """Poll ``probe()`` until it returns something truthy; fail naming ``what``."""
        deadline = time.monotonic() + timeout
        last: Any = None
        while time.monotonic() < deadline:
            try:
                last = probe()
            except (httpx.HTTPError, UnexpectedStatus) as exc:  # while things restart
                last = exc
            if last and not isinstance(last, Exception):
                return last
            time.sleep(period)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last: {last!r}")

    def orders(self, ids: list[str]) -> dict[str, str]:
        """Status of each order."""
        return {i: self.api("GET", f"/v1/orders/{i}")["status"] for i in ids}

    def wait_done(self, ids: list[str], timeout: float) -> None:
        """Wait until every order is done (fail at once on failed or cancelled)."""

        statuses: dict[str, str] = {}

        def probe() -> bool:
            statuses.update(self.orders(ids))
            bad = {i: s for i, s in statuses.items() if s in ("failed", "cancelled")}
            assert not bad, f"orders ended badly: {bad}"
            return all(s == "done" for s in statuses.values())

        try:
            self.wait_for("the orders to be done", probe, timeout, period=2.0)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; statuses: {statuses}") from None

    def events(self, kind: str | None = None, limit: int = 1000) -> list[dict[str, Any]]:
        """Recent events the gateway saw, newest first."""
        params: dict[str, Any] = {"limit": limit}
        if kind:
            params["kind"] = kind
        return self.api("GET", "/v1/events", params=params)["items"]

    # lifecycle ----------------------------------------------------------------------------
    def down(self) -> None:
        """Remove the project, its volumes and networks."""
        self.compose("down", "-v", "--remove-orphans", "-t", "10", check=False)

    def save_logs(self) -> None:
        """Write each service's log to build/compose-test/<service>.log."""
        LOG_DIR.mkdir(parents=True, exist_ok=True)
        for service in SERVICES:
            try:
                (LOG_DIR / f"{service}.log").write_text(self.logs(service))
            except Exception as exc:  # best effort: the stack may be half gone
                (LOG_DIR / f"{service}.log").write_text(f"no log: {exc}\n")


def _build(compose: list[str]) -> dict[str, float]:
    """Base image, secrets, aisle image; returns how long each step took (s)."""
    times: dict[str, float] = {}
    started = time.monotonic()
    if BASE_IMAGE.startswith("aisle-base"):
        have = _run(["docker", "image", "inspect", BASE_IMAGE], check=False).returncode == 0
        if not have and os.geteuid() != 0:
            pytest.skip(
                f"no base image {BASE_IMAGE}, and building it (debootstrap) needs root: run "
                "`sudo deploy/build-base-image.sh` once, or set AISLE_BASE_IMAGE to an image "
                "a registry serves (python:3.11-slim)"
            )
        env = {**os.environ, "AISLE_BASE_IMAGE": BASE_IMAGE, "PYTHON": sys.executable}
        _run([str(REPO / "deploy" / "build-base-image.sh")], timeout=1800, env=env)
    times["base image"] = time.monotonic() - started
    _run([str(REPO / "deploy" / "make-secrets.sh")])
    started = time.monotonic()
    env = {**os.environ, "AISLE_BASE_IMAGE": BASE_IMAGE}
    build = [*compose, "-p", PROJECT, "-f", str(REPO / "compose.yaml"), "build", "sim"]
    _run(build, timeout=1800, env=env)
    times["aisle image"] = time.monotonic() - started
    return times


def docker(*args: str, timeout: float = 60) -> str:
    """Run ``docker <args>``; fail with its output if it fails; return its stdout."""
    return _run(["docker", *args], timeout=timeout).stdout


@pytest.fixture(scope="session")
def stack(request: pytest.FixtureRequest) -> Iterator[Stack]:
    """The whole compose stack, up and healthy, for the session; removed afterwards."""
    problem = docker_problem()
    if problem is not None:
        pytest.skip(f"compose tests need a Docker engine with Compose: {problem}")
    compose = compose_command()
    assert compose is not None
    times = _build(compose)
    stack = Stack(compose, free_port())
    stack.down()  # a previous run's leftovers
    started = time.monotonic()
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    try:
        stack.compose("up", "-d", timeout=600)
        stack.wait_healthy()
        times["up and healthy"] = time.monotonic() - started
        line = f"compose stack ready: {', '.join(f'{k} {v:.0f} s' for k, v in times.items())}"
        if reporter is not None:
            reporter.write_line(f"\n{line}")
        yield stack
    finally:
        if reporter is not None and stack.measured:
            measured = ", ".join(f"{k} {v:.1f} s" for k, v in stack.measured.items())
            reporter.write_line(f"\ncompose tests measured: {measured}")
        times.update(stack.measured)
        LOG_DIR.mkdir(parents=True, exist_ok=True)
        (LOG_DIR / "timings.json").write_text(json.dumps(times, indent=1) + "\n")
        stack.save_logs()
        stack.down()
        stack.http.close()

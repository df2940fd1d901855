"""Shared fixtures: free ports, a real zenoh router process, process helpers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.net import free_port, wait_for_port

__all__ = ["REPO", "aisle_cmd", "free_port", "spawn", "stop", "wait_for_port"]

REPO = Path(__file__).resolve().parents[1]


def aisle_cmd(*args: str) -> list[str]:
    """The command line running ``aisle <args>`` with this interpreter."""
    return [sys.executable, "-m", "services.cli", *args]


def spawn(
    argv: list[str], env: dict[str, str] | None = None, **kwargs: object
) -> subprocess.Popen[str]:
    """Start a child in its own process group, output captured as text; ``env`` replaces
    the inherited environment (unbuffered output is always on)."""
    return subprocess.Popen(
        argv,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env={**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"},
        **kwargs,  # type: ignore[arg-type]
    )


def stop(proc: subprocess.Popen[str], timeout: float = 5.0) -> str:
    """SIGTERM ``proc`` (kill its group if it lingers); returns its output."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
    return out or ""


@pytest.fixture
def site() -> str:
    """A site name unique to the test, so runs sharing a router never see each other."""
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def router() -> Iterator[str]:
    """A real zenoh router (``aisle router``) on a free port; yields its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = spawn(aisle_cmd("router", "--listen", endpoint))
    try:
        wait_for_port(port)
        yield endpoint
    finally:
        stop(proc)

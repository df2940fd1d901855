"""`aisle up` starts the stack and stops it cleanly, leaving no process behind."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from services.up import ChildSpec, supervise
from tests.conftest import aisle_cmd, free_port, spawn

pytestmark = pytest.mark.integration


def processes_mentioning(text: str) -> list[int]:
    """PIDs of live processes whose command line contains ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


def test_up_starts_and_ctrl_c_stops_everything_within_5s(site):
    port = free_port()
    proc = spawn(aisle_cmd("up", "--listen", f"tcp/127.0.0.1:{port}", "--site", site))
    output: list[str] = []
    ready = threading.Event()

    def reader():
        for line in proc.stdout:
            output.append(line)
            if "press Ctrl-C" in line:
                ready.set()

    threading.Thread(target=reader, daemon=True).start()
    try:
        assert ready.wait(30), "".join(output)
        time.sleep(1.0)
        children = processes_mentioning(site)
        assert len(children) >= 2, "the supervisor and at least the router"
        started = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        assert proc.wait(timeout=10) == 0, "".join(output)
        assert time.monotonic() - started < 5.0
        time.sleep(0.2)
        assert processes_mentioning(site) == [], "orphan processes left behind"
        assert any("aisle up: stopped" in line for line in output)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_child_that_dies_is_reported_with_code_and_last_lines(capsys):
    quitter = ChildSpec(
        "quitter", [sys.executable, "-c", "print('step 1'); print('it broke'); raise SystemExit(3)"]
    )
    sleeper = ChildSpec("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    started = time.monotonic()
    assert supervise(None, [sleeper, quitter]) == 1
    assert time.monotonic() - started < 10
    out = capsys.readouterr().out
    assert "quitter exited with code 3" in out
    assert "it broke" in out.split("exited with code 3")[1]
    assert "aisle up: stopped" in out

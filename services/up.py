"""``aisle up``: run the router and every service as child processes, and stop them all.

The supervisor starts each child in its own session (process group) so that Ctrl-C reaches
only the supervisor, which then stops the services first (SIGTERM; they close their zenoh
sessions), the router last, and SIGKILLs whatever is still there after the grace period. A
child that dies on its own is reported with its exit code and its last log lines, and takes
the stack down: a half-running warehouse is worse than a stopped one.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

TAIL_LINES = 20


@dataclass
class ChildSpec:
    """A process to supervise: a display name and its command line."""

    name: str
    argv: list[str]


@dataclass
class _Child:
    spec: ChildSpec
    proc: subprocess.Popen[str]
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=TAIL_LINES))
    reader: threading.Thread | None = None


def _pump(child: _Child, width: int, out_lock: threading.Lock) -> None:
    assert child.proc.stdout is not None
    for line in child.proc.stdout:
        line = line.rstrip("\n")
        child.tail.append(line)
        with out_lock:
            print(f"{child.spec.name:>{width}} | {line}", flush=True)


def _signal_group(proc: subprocess.Popen[str], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def _stop(children: list[_Child], grace_s: float) -> None:
    """SIGTERM each child's group, wait up to ``grace_s`` in all, then SIGKILL the rest."""
    for child in children:
        if child.proc.poll() is None:
            _signal_group(child.proc, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"aisle up: {child.spec.name} did not stop in time; killing it", flush=True)
        # Kill the whole group either way: a service's own children must not outlive it.
        _signal_group(child.proc, signal.SIGKILL)
        child.proc.wait()


def supervise(router: ChildSpec | None, services: list[ChildSpec], banner: str = "") -> int:
    """Run ``router`` and ``services`` until Ctrl-C/SIGTERM or until one of them dies.

    Returns 0 after a requested stop, 1 if a child died on its own.
    """
    stop_requested = threading.Event()

    def request_stop(_signum: int, _frame: object) -> None:
        stop_requested.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    specs = ([router] if router else []) + services
    width = max((len(s.name) for s in specs), default=6)
    out_lock = threading.Lock()
    children: list[_Child] = []
    failed: _Child | None = None
    try:
        for spec in specs:
            proc = subprocess.Popen(
                spec.argv,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                text=True,
                bufsize=1,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
            child = _Child(spec, proc)
            child.reader = threading.Thread(
                target=_pump, args=(child, width, out_lock), daemon=True
            )
            child.reader.start()
            children.append(child)
        pids = ", ".join(f"{c.spec.name} pid {c.proc.pid}" for c in children)
        with out_lock:
            print(f"aisle up: started {pids}", flush=True)
            if banner:
                print(banner, flush=True)
            print("aisle up: press Ctrl-C to stop everything", flush=True)
        while not stop_requested.wait(0.2):
            failed = next((c for c in children if c.proc.poll() is not None), None)
            if failed is not None:
                break
    finally:
        if failed is not None:
            if failed.reader is not None:
                failed.reader.join(timeout=1.0)
            with out_lock:
                print(
                    f"aisle up: {failed.spec.name} exited with code {failed.proc.returncode}; "
                    f"its last {len(failed.tail)} log lines:",
                    flush=True,
                )
                for line in failed.tail:
                    print(f"    {line}", flush=True)
                print("aisle up: stopping the rest of the stack", flush=True)
        services_running = [c for c in children if c.spec is not router]
        _stop(services_running, grace_s=3.0)
        _stop([c for c in children if c.spec is router], grace_s=1.5)
        for child in children:
            if child.reader is not None:
                child.reader.join(timeout=1.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        print("aisle up: stopped", flush=True)
    return 1 if failed is not None else 0


def python_child(name: str, *args: str) -> ChildSpec:
    """A child running ``aisle <args>`` with this interpreter."""
    return ChildSpec(name, [sys.executable, "-m", "services.cli", *args])

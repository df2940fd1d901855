"""The life cycle every aisle process shares: signals, logging, session, token, health.

A service's ``main`` is::

    with service_context("sim", settings) as ctx:
        ... ctx.bus.subscribe(...); loop until ctx.stopping.is_set() ...

On entry: SIGTERM becomes ``SystemExit`` (so ``with`` blocks unwind and the zenoh session is
closed: a process with live callback subscribers otherwise hangs at exit), logging is
structured, the session opens (waiting for the router if needed), a liveliness token
``alive/<service>/<instance>`` is declared and a ServiceHealth beacon starts. On exit, all of
it is undone in reverse order.

With ``AISLE_PROFILE_DIR`` set in the environment, the service's main thread runs under
:mod:`cProfile` and writes ``<dir>/<service>-<pid>.prof`` when it stops (read it with
``python -m pstats``): how the experiment's per-tick costs were found. With
``AISLE_TRACEMALLOC_DIR`` set, :mod:`tracemalloc` traces the service's allocations and a
snapshot ``<dir>/<service>-<pid>-<n>.snap`` is written every ``AISLE_TRACEMALLOC_EVERY_S``
wall seconds (default 60) and when it stops: compare two with
``tracemalloc.Snapshot.load(...).compare_to(...)`` to find what grows in a soak. Tracing
starts ``AISLE_TRACEMALLOC_AFTER_S`` wall seconds after the service is ready (default 0): on
a large map, tracing the start-up (loading the layout) slows it several times over, and
what grows later is what a soak looks for.
"""

from __future__ import annotations

import cProfile
import faulthandler
import logging
import os
import signal
import threading
import time
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from services.common.bus import Bus, QoS, open_session, zenoh_config
from services.common.keys import Keys
from services.common.logs import setup_logging
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings


def _raise_system_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _start_tracemalloc(name: str, stopping: threading.Event) -> threading.Thread | None:
    """With ``AISLE_TRACEMALLOC_DIR`` set: trace allocations and write snapshots there,
    every ``AISLE_TRACEMALLOC_EVERY_S`` seconds and once more when ``stopping`` is set."""
    folder = os.environ.get("AISLE_TRACEMALLOC_DIR")
    if not folder:
        return None
    every_s = float(os.environ.get("AISLE_TRACEMALLOC_EVERY_S", "60"))
    after_s = float(os.environ.get("AISLE_TRACEMALLOC_AFTER_S", "0"))
    os.makedirs(folder, exist_ok=True)
    if after_s <= 0:
        tracemalloc.start(8)

    def write_snapshots() -> None:
        if after_s > 0:
            if stopping.wait(after_s):
                return
            tracemalloc.start(8)
        count = 0
        while True:
            done = stopping.wait(every_s)
            path = os.path.join(folder, f"{name}-{os.getpid()}-{count:03d}.snap")
            tracemalloc.take_snapshot().dump(path)
            count += 1
            if done:
                return

    thread = threading.Thread(target=write_snapshots, name="tracemalloc", daemon=True)
    thread.start()
    return thread


def install_signal_handlers() -> None:
    """Turn SIGTERM into SystemExit (Ctrl-C already raises KeyboardInterrupt); SIGUSR1 dumps
    every thread's stack to stderr (to see where a live process is stuck)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_system_exit)
        faulthandler.register(signal.SIGUSR1, all_threads=True)


@dataclass
class ServiceContext:
    """What a running service has: its settings, bus, keys, logger and a stop flag."""

    name: str
    settings: ServiceSettings
    bus: Bus
    log: logging.Logger
    stopping: threading.Event = field(default_factory=threading.Event)
    started: float = field(default_factory=time.monotonic)
    health_counters: Callable[[], dict[str, int]] | None = None
    status: int = pb.HEALTH_STATUS_OK
    detail: str = ""

    @property
    def keys(self) -> Keys:
        """The key expressions of this service's site."""
        return self.bus.keys

    def health(self, seq: int = 0) -> pb.ServiceHealth:
        """This service's ServiceHealth message now."""
        counters = {f"bus_{k}": v for k, v in self.bus.stats.snapshot().items()}
        if self.health_counters is not None:
            counters.update(self.health_counters())
        return pb.ServiceHealth(
            service=self.name,
            instance=self.settings.instance,
            status=self.status,  # type: ignore[arg-type]
            detail=self.detail,
            counters=counters,
            uptime_ms=int((time.monotonic() - self.started) * 1000),
            seq=seq,
        )


def _beacon(ctx: ServiceContext) -> None:
    key = ctx.keys.health(ctx.name, ctx.settings.instance)
    seq = 0
    while not ctx.stopping.wait(ctx.settings.health_period_s):
        seq += 1
        try:
            ctx.bus.publish(key, ctx.health(seq), QoS.STREAM)
        except Exception:  # a beacon must never take the service down
            ctx.log.exception("health beacon failed")


@contextmanager
def service_context(name: str, settings: ServiceSettings) -> Iterator[ServiceContext]:
    """Run the body as service ``name``: see the module docstring for what this sets up."""
    install_signal_handlers()
    setup_logging(settings.log_level, settings.log_format)
    log = logging.getLogger(f"aisle.{name}")
    keys = Keys(settings.site)
    log.info(
        "starting",
        extra={"site": settings.site, "instance": settings.instance, "connect": settings.connect},
    )
    session = open_session(zenoh_config(settings))
    try:
        bus = Bus(session, keys, name=name)
        ctx = ServiceContext(name=name, settings=settings, bus=bus, log=log)
        bus.declare_alive(keys.alive(name, settings.instance))
        beacon = threading.Thread(target=_beacon, args=(ctx,), name="health", daemon=True)
        beacon.start()
        log.info("ready")
        snapshots = _start_tracemalloc(name, ctx.stopping)
        profile_dir = os.environ.get("AISLE_PROFILE_DIR")
        profiler = cProfile.Profile() if profile_dir else None
        try:
            if profiler is not None:
                profiler.enable()
            yield ctx
        except Exception:
            # Whatever escapes a service's loop is a bug: keep its traceback in the log.
            log.exception("service failed")
            raise
        finally:
            if profiler is not None and profile_dir:
                profiler.disable()
                os.makedirs(profile_dir, exist_ok=True)
                profiler.dump_stats(os.path.join(profile_dir, f"{name}-{os.getpid()}.prof"))
            ctx.stopping.set()
            beacon.join(timeout=2.0)
            if snapshots is not None:
                snapshots.join(timeout=5.0)
    finally:
        session.close()
        log.info("stopped")

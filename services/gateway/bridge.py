"""The gateway's bus adapter: one zenoh session in a background thread.

:class:`BusBridge` opens the session in its own worker thread (the HTTP server runs
meanwhile; ``/readyz`` says 503 until the router answers), then:

* subscribes to orders, order statuses, assignments, events, robot and worker states, plans,
  instructions and HIR reports, and to clock ticks (a lockstep tick carries the simulator's
  states and events: :func:`services.common.clock.tick_contents`; each tick once). Zenoh
  callbacks only decode (in :meth:`Bus.subscribe`, which logs, counts and drops anything
  malformed) and put the message into an :class:`Inbox`; the worker thread takes it from
  there and hands it to :class:`Ingest` (database writes never happen on a zenoh thread);
* publishes what the HTTP handlers submit (orders, cancellations, assignments, robot
  commands) from the worker thread, in submission order, retrying while the bus is down;
* serves ``@rpc/open_orders`` (an :class:`pb.OrderList` of the open orders, which a
  (re)starting fleet manager asks for) from the store's ready-made snapshot;
* reconciles with the fleet manager when the session opens and whenever a fleet manager's
  liveliness token appears: it asks ``@rpc/fleet_orders``, writes the statuses it missed
  (idempotently), re-publishes the open orders the fleet does not list (the fleet ignores an
  order id it already has), cancels the cancellation requests the fleet no longer knows, and
  publishes the assignments that were accepted while the bus was down;
* reads the racks and the simulator's counters from ``@rpc/world_state`` every 2 s;
* declares ``alive/gateway/<instance>`` and publishes a ServiceHealth beacon;
* watches every service's liveliness token (``alive/*/*``) for the health panel and
  ``GET /v1/services``; while the router is unreachable no service counts as alive.

Anything with the :class:`Bridge` interface can stand in (unit tests use a fake one).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Protocol

import zenoh
from google.protobuf.message import Message

from services.common.bus import Bus, BusInputs, Inbox, QoS, Received, open_session, zenoh_config
from services.common.clock import SimClock, tick_contents
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import ServiceContext
from services.gateway.ingest import Ingest
from services.gateway.settings import GatewaySettings
from services.gateway.store import Store, order_message

log = logging.getLogger("aisle.gateway.bus")

SERVICE = "gateway"
WORLD_PERIOD_S = 2.0
"""How often the racks and the judge's counters are read from ``@rpc/world_state``."""


def bus_inputs(keys: Keys) -> BusInputs:
    """What the gateway takes from the bus: what it stores and shows, and its queryable."""
    return BusInputs(
        service=SERVICE,
        subscribes=(
            (keys.orders_new(), pb.Order),
            (keys.order_status(), pb.OrderStatus),
            (keys.human_assignment(), pb.HumanAssignment),
            (keys.events(), pb.Event),
            (keys.robot_states(), pb.RobotStates),
            (keys.human_states(), pb.HumanStates),
            (keys.plan(), pb.TimedPlan),
            (keys.human_instruction(), pb.HumanInstruction),
            (keys.hir(), pb.HirReport),
            (keys.clock_tick(), pb.ClockTick),
        ),
        serves=((keys.rpc("open_orders"), None),),
    )


class Bridge(Protocol):
    """What the HTTP side needs from the bus."""

    def start(self, ingest: Ingest, store: Store) -> None:
        """Start moving messages between the bus and ``ingest`` / ``store``."""

    def stop(self) -> None:
        """Stop and close the session."""

    @property
    def connected(self) -> bool:
        """Whether the bus is reachable now."""

    def submit(self, key: str, message: Message, qos: QoS = QoS.COMMAND) -> None:
        """Publish ``message`` on ``key`` as soon as possible (never blocks)."""

    def bus_counters(self) -> tuple[bool, dict[str, int], dict[str, int]]:
        """(connected, counters, rejects by reason) for the metrics."""


class BusBridge:
    """The real bridge over zenoh (see the module docstring)."""

    def __init__(self, settings: GatewaySettings) -> None:
        self.settings = settings
        self.keys = Keys(settings.site)
        self._inbox: Inbox[Received[Message]] = Inbox(maxlen=200_000)
        self._outbox: queue.Queue[tuple[str, Message, QoS]] = queue.Queue()
        self._retry: list[tuple[str, Message, QoS]] = []
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._bus: Bus | None = None
        self._ingest: Ingest | None = None
        self._store: Store | None = None
        self._reconcile_at: float | None = None
        self._publish_errors = 0
        self._clock = SimClock()  # to take each lockstep tick's contents once (ticks are re-sent)

    # the Bridge interface ----------------------------------------------------------------
    def start(self, ingest: Ingest, store: Store) -> None:
        """Start the worker thread (it opens the session, waiting for the router)."""
        self._ingest, self._store = ingest, store
        self._thread = threading.Thread(target=self._run, name="gateway-bus", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the worker thread; it closes the session."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    @property
    def connected(self) -> bool:
        """Whether the session is open and (in client mode) a router is connected."""
        return self._connected

    def submit(self, key: str, message: Message, qos: QoS = QoS.COMMAND) -> None:
        """Queue ``message`` for publication by the worker thread."""
        self._outbox.put((key, message, qos))

    def bus_counters(self) -> tuple[bool, dict[str, int], dict[str, int]]:
        """(connected, counters, rejects by reason)."""
        bus = self._bus
        if bus is None:
            return self._connected, {"publish_errors": self._publish_errors}, {}
        counts = bus.stats.snapshot()
        counts["publish_errors"] = self._publish_errors
        return self._connected, counts, dict(bus.stats.rejects_by_reason)

    # the worker thread -------------------------------------------------------------------
    def _run(self) -> None:
        try:
            session = open_session(zenoh_config(self.settings))
        except Exception:
            log.exception("cannot open the zenoh session")
            return
        try:
            if self._stopping.is_set():
                return
            self._serve(session)
        except Exception:
            log.exception("bus bridge failed")
        finally:
            self._connected = False
            session.close()

    def _serve(self, session: zenoh.Session) -> None:
        bus = Bus(session, self.keys, name=SERVICE)
        self._bus = bus
        keys, store = self.keys, self._store
        assert store is not None
        ctx = ServiceContext(name=SERVICE, settings=self.settings, bus=bus, log=log)
        ctx.health_counters = lambda: {"inbox": len(self._inbox), "outbox": self._outbox.qsize()}
        put = self._inbox.put
        inputs = bus_inputs(keys)
        in_orders = f"{keys.base}/orders/"
        orders = [route for route in inputs.subscribes if route[0].startswith(in_orders)]
        bus.subscribe_routes(orders, put, key=f"{keys.base}/orders/**")
        for key, accept in inputs.subscribes:
            if (key, accept) not in orders:
                bus.subscribe(key, accept, put)
        ((open_orders_rpc, _none),) = inputs.serves
        bus.serve(open_orders_rpc, lambda _params: store.open_order_list)
        bus.declare_alive(keys.alive(SERVICE, self.settings.instance))
        bus.watch_alive(keys.alive("fleet"), self._on_fleet)
        bus.watch_alive(keys.alive(), self._on_alive)
        self._check_connected(session)
        log.info("bus connected", extra={"site": self.settings.site})
        self._schedule_reconcile(0.0)
        next_health = next_check = next_world = time.monotonic()
        health_seq = 0
        while not self._stopping.is_set():
            item = self._inbox.get(timeout=0.05)
            items = [item, *self._inbox.drain()] if item is not None else []
            for received in items:
                self._apply(received)
            self._flush_outbox(bus)
            now = time.monotonic()
            if now >= next_check:
                next_check = now + 0.5
                self._check_connected(session)
            if now >= next_world and self._connected:
                next_world = now + WORLD_PERIOD_S
                self._poll_world(bus)
            if self._reconcile_at is not None and now >= self._reconcile_at and self._connected:
                self._reconcile_at = None
                self._reconcile(bus)
            if now >= next_health:
                next_health = now + self.settings.health_period_s
                health_seq += 1
                try:
                    bus.publish(
                        keys.health(SERVICE, self.settings.instance),
                        ctx.health(health_seq),
                        QoS.STREAM,
                    )
                except Exception:
                    log.exception("health beacon failed")

    def _poll_world(self, bus: Bus) -> None:
        try:
            replies = bus.query(self.keys.rpc("world_state"), pb.WorldSnapshot, timeout=0.5)
        except Exception:
            log.exception("world_state query failed")
            return
        for reply in replies[:1]:
            self._apply(reply)

    def _apply(self, received: Received[Message]) -> None:
        message = received.message
        if isinstance(message, pb.ClockTick):
            if self._clock.update(message):
                for item in tick_contents(message, self.keys):
                    self._apply(item)
            return
        assert self._ingest is not None
        try:
            self._ingest.handle(received.message)
        except Exception:
            if self._bus is not None:
                self._bus.stats.add("handler_errors")
            log.exception("cannot apply a bus message", extra={"key": received.key})

    def _flush_outbox(self, bus: Bus) -> None:
        pending = self._retry
        self._retry = []
        while True:
            try:
                pending.append(self._outbox.get_nowait())
            except queue.Empty:
                break
        for index, (key, message, qos) in enumerate(pending):
            if not self._connected:
                self._retry = pending[index:]
                return
            try:
                bus.publish(key, message, qos)
            except Exception:
                self._publish_errors += 1
                log.exception("publish failed; will retry", extra={"key": key})
                self._retry = pending[index:]
                return

    def _check_connected(self, session: zenoh.Session) -> None:
        try:
            if self.settings.mode == "client":
                up = any(True for _ in session.info.routers_zid())
            else:
                up = True
        except Exception:
            up = False
        if up != self._connected:
            log.info("bus " + ("reachable" if up else "unreachable"))
            if up:
                self._schedule_reconcile(0.0)
            elif self._ingest is not None:
                self._ingest.live.forget_liveliness()
        self._connected = up

    def _on_fleet(self, key: str, alive: bool) -> None:
        # On a zenoh thread: only note the time; the worker thread does the work.
        log.info("fleet manager " + ("up" if alive else "gone"), extra={"key": key})
        if alive:
            self._schedule_reconcile(self.settings.reconcile_delay_s)

    def _on_alive(self, key: str, alive: bool) -> None:
        # On a zenoh thread: LiveState only takes its lock for a dictionary update.
        head = f"{self.keys.base}/alive/"
        service, _, instance = key.removeprefix(head).partition("/")
        if self._ingest is not None and key.startswith(head) and service and instance:
            self._ingest.live.set_alive(service, instance, alive)

    def _schedule_reconcile(self, delay_s: float) -> None:
        at = time.monotonic() + delay_s
        if self._reconcile_at is None or at > self._reconcile_at:
            self._reconcile_at = at

    def _reconcile(self, bus: Bus) -> None:
        store, ingest = self._store, self._ingest
        assert store is not None and ingest is not None
        keys = self.keys
        for assignment in store.assignments(statuses=("accepted",), limit=10_000):
            bus.publish(keys.human_assignment(assignment["human"]), assignment_message(assignment))
        try:
            replies = bus.query(keys.rpc("fleet_orders"), pb.OrderStatusList, timeout=2.0)
        except Exception:
            log.exception("fleet_orders query failed")
            return
        if not replies:
            log.info("no fleet manager answers yet; it will ask for the open orders itself")
            return
        listed: set[str] = set()
        caught_up = 0
        for reply in replies:
            for status in reply.message.statuses:  # type: ignore[attr-defined]
                listed.add(status.order_id)
                caught_up += ingest.apply_status(status)
        resent, cancel_gone = 0, []
        for order in store.open_orders():
            if order["id"] in listed:
                continue
            if order["cancel_requested"]:
                cancel_gone.append(order["id"])
            else:
                bus.publish(keys.orders_new(), order_message(order), QoS.COMMAND)
                resent += 1
        cancelled = store.cancel_unknown_to_fleet(cancel_gone)
        log.info(
            "reconciled with the fleet manager",
            extra={
                "fleet_open": len(listed),
                "statuses_caught_up": caught_up,
                "orders_resent": resent,
                "cancelled": len(cancelled),
            },
        )


def assignment_message(assignment: dict[str, object]) -> pb.HumanAssignment:
    """The bus message of a stored assignment."""
    kinds = {"pick": pb.ASSIGNMENT_KIND_PICK, "maintenance": pb.ASSIGNMENT_KIND_MAINTENANCE}
    return pb.HumanAssignment(
        id=str(assignment["id"]),
        human_id=str(assignment["human"]),
        kind=kinds.get(str(assignment["kind"]), pb.ASSIGNMENT_KIND_UNSPECIFIED),  # type: ignore[arg-type]
        target=str(assignment["target"]),
        dwell_s=float(assignment["dwell_s"]),  # type: ignore[arg-type]
    )

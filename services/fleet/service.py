"""The ``fleet`` service: the :class:`FleetManager` on the bus.

It takes part in the simulator's clock as ``fleet`` (so lockstep runs wait for it); each
tick it receives the robot states and simulator events published before the tick, the new
orders and cancellations, runs one manager cycle and publishes the plans (reliable,
blocking), the order statuses and its replan events, then acknowledges the tick.

On start it asks the simulator for the world state (``@rpc/world_state``; the simulator may
start later, so it keeps asking) and the gateway for the open orders (``@rpc/open_orders``;
optional), so a restarted fleet manager re-plans every robot from where it stands and loses
no order the gateway holds. It answers ``@rpc/fleet_orders`` with the status of every open
order it knows.
"""

from __future__ import annotations

import gc
import time
from collections import deque

import zenoh
from pydantic import Field

from services.common.bus import BusInputs, QoS
from services.common.clock import LockstepParticipant
from services.common.heap import Refreezer, tune_collector
from services.common.keys import Keys
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import ServiceContext, service_context
from services.common.settings import ServiceSettings
from services.fleet.manager import FleetConfig, FleetManager, Outbox, RealTime

MAX_REQUEST_LEAD_MS = 60_000
"""A request stamped further ahead of this manager's sim time is answered at once (a forged
or stale stamp must not hold it, or every request queued behind it, for ever)."""

SLOW_S = 1.0
"""A cycle or request that takes longer (wall time) is logged: the simulator drives on
meanwhile, and the requester may time out."""


class FleetSettings(ServiceSettings):
    """Settings of the fleet manager (env prefix ``AISLE_``)."""

    layout: str = Field("default", description="the warehouse layout (the simulator's)")
    world_timeout_s: float = Field(
        0, ge=0, description="give up if the simulator does not answer in this time (0: wait)"
    )
    cycle_budget_ms: float = Field(
        250,
        ge=0,
        description="real time only: wall time per cycle after which the robots not reached, "
        "and queued orders, wait for the next cycle (0: no budget; lockstep never has one)",
    )
    plan_ack_ms: int = Field(
        2000,
        ge=0,
        description="real time only: sim ms a stopped robot may take to report the plan last "
        "sent to it before it is taken to have lost it (lockstep: the next state)",
    )
    commit_ms: int = Field(
        1000,
        ge=0,
        description="real time only: sim ms of its current plan a robot planned again keeps "
        "(the time a plan may take to reach it; 0: planned from where it was seen, as in "
        "lockstep)",
    )


def bus_inputs(keys: Keys) -> BusInputs:
    """What the fleet manager takes from the bus: its tick inputs and its two queryables."""
    return BusInputs(
        service="fleet",
        subscribes=(
            (keys.robot_states(), pb.RobotStates),
            (keys.events("rack_delivered"), pb.Event),
            (keys.events("plan_rejected"), pb.Event),
            (keys.orders_new(), pb.Order),
            (keys.orders_cancel(), pb.OrderCancel),
            (keys.robot_command(), pb.RobotCommand),  # (de)commissions from the gateway
        ),
        serves=((keys.rpc("fleet"), pb.FleetRequest), (keys.rpc("fleet_orders"), None)),
        lockstep=True,
    )


def run_fleet(settings: FleetSettings) -> int:
    """Run the fleet manager until stopped."""
    with service_context("fleet", settings) as ctx:
        layout = load_layout(settings.layout)
        manager = FleetManager(layout, FleetConfig())
        ctx.log.info("collector tuned", extra={"frozen_objects": tune_collector()})
        return FleetLoop(ctx, settings, manager).run()


class FleetLoop:
    """The tick loop of the fleet service."""

    def __init__(self, ctx: ServiceContext, settings: FleetSettings, manager: FleetManager):
        self.ctx, self.settings, self.manager = ctx, settings, manager
        keys = ctx.keys
        inputs = bus_inputs(keys)
        self.participant = LockstepParticipant(ctx.bus, "fleet", inputs=inputs.subscribes)
        self._open_orders = pb.OrderStatusList()
        (fleet_rpc, self._request_types), (orders_rpc, _none) = inputs.serves
        self.requests = ctx.bus.serve_requests(fleet_rpc, on_request=self.participant.wake)
        self._waiting: deque[tuple[zenoh.Query, pb.FleetRequest]] = deque()
        self.refreezer = Refreezer()  # what survives is frozen again now and then
        ctx.bus.serve(orders_rpc, lambda _params: self._open_orders)
        ctx.health_counters = self._health

    def _health(self) -> dict[str, int]:
        manager = self.manager
        return {
            "robots": len(manager.robots),
            **manager.robot_counts(),
            "open_orders": len(self._open_orders.statuses),
            "queued_orders": len(manager.queue),
            "jobs_kept": len(manager.jobs),
            "plans": manager.plans_made,
            "ticks_skipped": self.participant.skipped,
            "ignored_states": manager.ignored_states,
            "withdrawn_plans": manager.withdrawn_plans,
            "plans_kept_ahead": manager.plans_kept_ahead,
            "resumed_plans": manager.resumed_plans,
            "short_cycles": manager.short_cycles,
            "deferred_robots": manager.deferred_robots,
            "urgent_robots": manager.urgent_robots,
            "plan_lead_ms": manager.lead_ms,
            "plan_lead_max_ms": manager.lead_max_ms,
            "collector_freezes": self.refreezer.freezes,
            **{f"searches_{k}": n for k, n in manager.searches.items()},
            **{f"searches_{k}_ms": int(ms) for k, ms in manager.searches_ms.items()},
            **{f"requests_{k}": n for k, n in manager.requests.items()},
            **{f"requests_{k}_failed": n for k, n in manager.requests_failed.items()},
            **{f"requests_{k}_ms": int(ms) for k, ms in manager.requests_ms.items()},
            **{f"table_{name}": n for name, n in manager.table.timelines.sizes().items()},
        }

    def run(self) -> int:
        ctx, manager = self.ctx, self.manager
        self.participant.start()
        snapshot = self._world_state()
        if snapshot is None:
            return 1
        manager.sync_world(snapshot)
        # Long-lived state (layout, graph, caches) out of the collector's way: full collections
        # over it took tens of milliseconds and landed inside whichever plan was running.
        gc.collect()
        gc.freeze()
        for reply in ctx.bus.query(ctx.keys.rpc("open_orders"), pb.OrderList, timeout=1.0):
            for order in reply.message.orders:
                manager.add_order(order)
        ctx.log.info(
            "world synced", extra={"robots": len(manager.robots), "orders": len(manager.jobs)}
        )
        states = snapshot.robots
        settings = self.settings
        real_time = RealTime(
            budget_s=settings.cycle_budget_ms / 1000 if settings.cycle_budget_ms > 0 else None,
            plan_ack_ms=int(settings.plan_ack_ms),
            commit_ms=int(settings.commit_ms),
        )
        while not ctx.stopping.is_set():
            # Requests made during tick k (stamped k) are answered after tick k's work and
            # before tick k+1 (which cannot come before the requester acknowledged k):
            # deterministic. Their plans are published before the reply, so before the
            # requester's ack. A request arriving wakes the wait for the next tick.
            self._serve_requests()
            step = self.participant.next_tick(timeout=0.02)
            if step is None:
                continue
            tick, inputs = step
            events: list[pb.Event] = []
            for item in inputs:
                message = item.message
                if isinstance(message, pb.RobotStates):
                    states = message
                elif isinstance(message, pb.Event):
                    events.append(message)
                elif isinstance(message, pb.Order):
                    manager.add_order(message)
                elif isinstance(message, pb.OrderCancel):
                    manager.cancel(message.order_id, message.reason or "cancelled")
                elif isinstance(message, pb.RobotCommand):
                    self._command(message)
            manager.observe(states, events)
            started, plans = time.perf_counter(), manager.plans_made
            self._publish(manager.step(int(tick.sim_ms), None if tick.lockstep else real_time))
            self.refreezer.maybe(manager.now_ms / 1000)
            if (took := time.perf_counter() - started) > SLOW_S:
                ctx.log.warning(
                    "slow cycle",
                    extra={
                        "sim_ms": tick.sim_ms,
                        "s": round(took, 2),
                        "plans": manager.plans_made - plans,
                    },
                )
            self.participant.ack(tick)
        return 0

    def _command(self, command: pb.RobotCommand) -> None:
        """Decommission / recommission from the gateway (stops and interrupts on the same
        key are the fleet's own commands, heard back)."""
        if command.kind == pb.ROBOT_COMMAND_KIND_DECOMMISSION:
            done = self.manager.decommission(command.robot_id)
        elif command.kind == pb.ROBOT_COMMAND_KIND_RECOMMISSION:
            done = self.manager.recommission(command.robot_id)
        else:
            return
        self.ctx.log.info(
            "robot command",
            extra={
                "robot": command.robot_id,
                "kind": pb.RobotCommandKind.Name(command.kind),
                "done": done,
            },
        )

    def _serve_requests(self) -> None:
        """Answer the requests that are due, in arrival order: a request stamped with a tick
        this manager has not done yet waits for it (see :attr:`pb.FleetRequest.sim_ms`); one
        stamped implausibly far ahead is answered at once rather than held for ever."""
        bus = self.ctx.bus
        while (taken := bus.next_request(self.requests, self._request_types)) is not None:
            self._waiting.append(taken)  # type: ignore[arg-type]
        now = self.manager.now_ms
        while self._waiting:
            stamped = int(self._waiting[0][1].sim_ms)
            if now < stamped <= now + MAX_REQUEST_LEAD_MS:
                return  # its tick comes first; the ones behind it wait with it (order)
            query, request = self._waiting.popleft()
            started, plans = time.perf_counter(), self.manager.plans_made
            try:
                reply = self.manager.handle(request)  # type: ignore[arg-type]
            except Exception as exc:  # a bug: answer it, keep the trace, keep running
                self.ctx.log.exception("request handler failed")
                self.ctx.bus.stats.add("request_errors")
                reply = pb.FleetReply(
                    request_id=request.request_id,  # type: ignore[attr-defined]
                    ok=False,
                    error=f"internal error: {type(exc).__name__}: {exc}",
                )
            self._publish(self.manager.flush())  # before the reply: see FleetManager.flush
            bus.reply(query, reply)
            if (took := time.perf_counter() - started) > SLOW_S:
                self.ctx.log.warning(
                    "slow request",
                    extra={
                        "kind": request.WhichOneof("kind"),  # type: ignore[attr-defined]
                        "s": round(took, 2),
                        "plans": self.manager.plans_made - plans,
                        "robots": len(reply.robot_ids) + len(reply.failed),
                    },
                )
            if not reply.ok:
                self.ctx.log.info(
                    "request failed",
                    extra={"kind": request.WhichOneof("kind"), "error": reply.error},
                )

    def _world_state(self) -> pb.WorldSnapshot | None:
        ctx = self.ctx
        deadline = time.monotonic() + (self.settings.world_timeout_s or float("inf"))
        while not ctx.stopping.is_set() and time.monotonic() < deadline:
            replies = ctx.bus.query(ctx.keys.rpc("world_state"), pb.WorldSnapshot, timeout=1.0)
            if replies:
                return replies[0].message  # type: ignore[return-value]
            ctx.log.info("waiting for the simulator's world state")
            ctx.stopping.wait(0.5)
        ctx.log.error("the simulator never answered")
        return None

    def _publish(self, out: Outbox) -> None:
        bus, keys = self.ctx.bus, self.ctx.keys
        for command in out.commands:
            bus.publish(keys.robot_command(command.robot_id), command, QoS.COMMAND)
        for plan in out.plans:
            bus.publish(keys.plan(plan.robot_id), plan, QoS.COMMAND)
        for status in out.statuses:
            bus.publish(keys.order_status(status.order_id), status, QoS.EVENT)
        for event in out.events:
            bus.publish(keys.events(event.WhichOneof("kind") or "unknown"), event, QoS.EVENT)
        if out.statuses:
            self._open_orders = pb.OrderStatusList(
                statuses=[job.log[-1] for job in self.manager.open_orders() if job.log]
            )

"""Prometheus metrics of the gateway (``GET /metrics``), on a registry of its own.

=====================================  =======  =============================================
metric                                 type     what
=====================================  =======  =============================================
``aisle_orders{status}``               gauge    orders in the database by status
``aisle_deliveries_total``             counter  racks delivered at a station (robot deliveries)
``aisle_human_deliveries_total``       counter  worker tasks finished
``aisle_encounters_total``             counter  robot-worker encounters
``aisle_collisions_total``             counter  robot-robot collisions
``aisle_safety_stops_total``           counter  safety stops begun
``aisle_events_total{kind}``           counter  bus events seen, by kind
``aisle_replans_total{cause}``         counter  robot replans, by cause
``aisle_plan_latency_seconds``         summary  planner latency of each replan (histogram)
``aisle_bus_up``                       gauge    1 while the zenoh session reaches the router
``aisle_bus_messages_total{direction}`` counter  messages received / published by the gateway
``aisle_bus_errors_total{reason}``     counter  malformed or rejected payloads, handler and
                                                publish errors
=====================================  =======  =============================================

Counters count what this gateway process has seen since it started (Prometheus handles
restarts); the order gauge is read from the database at scrape time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.gateway.live import enum_name

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

disable_created_metrics()  # no *_created series: Prometheus does not need them

_LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


class _Scraped(Collector):
    """Values read at scrape time: order counts and bus counters."""

    def __init__(
        self,
        orders: Callable[[], dict[str, int]],
        bus: Callable[[], tuple[bool, dict[str, int], dict[str, int]]],
    ) -> None:
        self._orders, self._bus = orders, bus

    def collect(self) -> Iterator[Metric]:
        gauge = GaugeMetricFamily("aisle_orders", "Orders by status", labels=["status"])
        try:
            counts = self._orders()
        except Exception:  # a scrape must not fail because the database is down
            counts = {}
        for status, count in counts.items():
            gauge.add_metric([status], count)
        yield gauge
        up, counts, rejects = self._bus()
        yield GaugeMetricFamily("aisle_bus_up", "1 while the bus is reachable", value=int(up))
        messages = CounterMetricFamily(
            "aisle_bus_messages", "Bus messages of the gateway", labels=["direction"]
        )
        messages.add_metric(["received"], counts.get("received", 0))
        messages.add_metric(["published"], counts.get("published", 0))
        yield messages
        errors = CounterMetricFamily(
            "aisle_bus_errors", "Rejected payloads and bus failures", labels=["reason"]
        )
        for reason, count in sorted(rejects.items()):
            errors.add_metric([reason], count)
        for name in ("handler_errors", "query_errors", "publish_errors"):
            errors.add_metric([name], counts.get(name, 0))
        yield errors


class GatewayMetrics:
    """Every metric of one gateway; :meth:`observe_event` feeds them from bus events."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.deliveries = Counter("aisle_deliveries", "Racks delivered at stations", registry=r)
        self.human_deliveries = Counter(
            "aisle_human_deliveries", "Worker tasks finished", registry=r
        )
        self.encounters = Counter("aisle_encounters", "Robot-worker encounters", registry=r)
        self.collisions = Counter("aisle_collisions", "Robot-robot collisions", registry=r)
        self.safety_stops = Counter("aisle_safety_stops", "Safety stops begun", registry=r)
        self.events = Counter("aisle_events", "Bus events by kind", ["kind"], registry=r)
        self.replans = Counter("aisle_replans", "Robot replans by cause", ["cause"], registry=r)
        self.plan_latency = Histogram(
            "aisle_plan_latency_seconds",
            "Planner latency of each replan",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self._scraped: _Scraped | None = None

    def attach(
        self,
        orders: Callable[[], dict[str, int]],
        bus: Callable[[], tuple[bool, dict[str, int], dict[str, int]]],
    ) -> None:
        """Read order counts and bus counters from these callables at each scrape."""
        if self._scraped is not None:
            self.registry.unregister(self._scraped)
        self._scraped = _Scraped(orders, bus)
        self.registry.register(self._scraped)

    def observe_event(self, event: pb.Event) -> None:
        """Count one bus event."""
        kind = event.WhichOneof("kind") or "unknown"
        self.events.labels(kind).inc()
        if kind == "rack_delivered":
            self.deliveries.inc()
        elif kind == "human_task_done":
            self.human_deliveries.inc()
        elif kind == "encounter":
            self.encounters.inc()
        elif kind == "collision":
            self.collisions.inc()
        elif kind == "safety_stop" and not event.safety_stop.released:
            self.safety_stops.inc()
        elif kind == "replan":
            cause = enum_name(pb.ReplanCause, event.replan.cause, "REPLAN_CAUSE_")
            self.replans.labels(cause).inc()
            if event.replan.latency_us > 0:
                self.plan_latency.observe(event.replan.latency_us / 1e6)

    def render(self) -> bytes:
        """The text exposition of every metric."""
        return generate_latest(self.registry)

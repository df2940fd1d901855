"""The whole stack under a bus fuzzer: every service keeps running, counts what it rejects,
and the warehouse keeps delivering (issue #10, hostile input)."""

from __future__ import annotations

import threading

import pytest

from services.common.bus import Inbox, QoS
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.tools.fuzz_bus import fuzz, learn_world
from services.tools.hostile import HostilePayloads, targets
from tests.integration.stack import SERVICES, Watcher, client_bus, running_stack

pytestmark = pytest.mark.integration

_DELIVERED = {
    pb.ORDER_STATUS_CODE_AT_STATION,
    pb.ORDER_STATUS_CODE_RETURNING,
    pb.ORDER_STATUS_CODE_DONE,
}
_FAILED = {pb.ORDER_STATUS_CODE_FAILED, pb.ORDER_STATUS_CODE_CANCELLED}


def _fuzz_the_running_stack(router: str, site: str, tmp_path, fuzz_s: float, rate: float):
    with (
        running_stack(router, site, tmp_path / "logs") as stack,
        client_bus(router, site) as bus,
    ):
        watch = Watcher(bus)
        ready = watch.wait(
            lambda: (
                all(watch.counter(s, "bus_rejected") is not None for s in SERVICES)
                and watch.world(timeout=0.5) is not None
            ),
            timeout=60,
            stack=stack,
        )
        assert ready, f"not every service is up: dead={stack.dead()}"
        world = watch.world()
        assert world is not None
        before = {s: watch.counter(s, "bus_rejected") or 0 for s in SERVICES}
        delivered_before = world.counters.robot_deliveries

        payloads = HostilePayloads(bus.keys, seed=7)
        assert learn_world(bus, payloads)
        all_targets = targets(bus.keys)
        assert {t.service for t in all_targets} == set(SERVICES)
        sent = {}
        fuzzer = threading.Thread(
            target=lambda: sent.update(fuzz(bus, payloads, all_targets, fuzz_s, rate))
        )
        fuzzer.start()
        fuzzer.join(timeout=fuzz_s + 60)
        assert not fuzzer.is_alive(), "the fuzzer itself hung"
        assert sum(sent.values()) >= len(all_targets) * 7, sent

        assert stack.dead() == {}, {n: stack.log(n)[-3000:] for n in stack.dead()}
        rose = watch.wait(
            lambda: all((watch.counter(s, "bus_rejected") or 0) > before[s] for s in SERVICES),
            timeout=15,
            stack=stack,
        )
        after = {s: watch.counter(s, "bus_rejected") for s in SERVICES}
        assert rose, f"rejects before {before}, after {after}"
        # The warehouse keeps delivering: an order posted after the fuzzing is delivered.
        world = watch.world()
        assert world is not None
        rack = next(r.id for r in world.racks if r.node and not r.carried_by)
        statuses: Inbox = Inbox()
        bus.subscribe_inbox(bus.keys.order_status("after-fuzz"), pb.OrderStatus, statuses)
        order = pb.Order(id="after-fuzz", rack=rack, priority=100, created_ms=world.sim_ms)
        bus.publish(bus.keys.orders_new(), order, QoS.COMMAND)
        seen: list[int] = []

        def delivered() -> bool:
            seen.extend(r.message.status for r in statuses.drain())
            return any(code in _DELIVERED for code in seen)

        done = watch.wait(delivered, timeout=120, stack=stack)
        assert not set(seen) & _FAILED, seen
        final = watch.world()
        assert done, f"the order posted after fuzzing was not delivered: {seen}"
        assert final is not None and final.counters.robot_deliveries > delivered_before
        assert stack.dead() == {}, {n: stack.log(n)[-3000:] for n in stack.dead()}
        for name in SERVICES:
            log = stack.log(name)
            assert "Traceback" not in log, f"{name}:\n{log[-4000:]}"
        assert "dropped a bad payload" in stack.log("sim")
        return sent


def test_every_service_survives_a_short_fuzz_and_deliveries_continue(router, site, tmp_path):
    _fuzz_the_running_stack(router, site, tmp_path, fuzz_s=12.0, rate=120.0)


@pytest.mark.slow
def test_every_service_survives_a_long_fuzz_and_deliveries_continue(router, site, tmp_path):
    _fuzz_the_running_stack(router, site, tmp_path, fuzz_s=120.0, rate=300.0)

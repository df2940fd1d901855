"""The fleet manager and the simulator over a real router, in lockstep."""

from __future__ import annotations

import json

import pytest

from services.common.bus import Bus, Inbox, Received, open_session, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import aisle_cmd, spawn, stop

pytestmark = pytest.mark.integration


def test_orders_are_delivered_without_collision_and_statuses_are_published(router, site, tmp_path):
    session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
    try:
        bus = Bus(session, Keys(site))
        statuses: Inbox[Received] = Inbox()
        replans: Inbox[Received] = Inbox()
        bus.subscribe_inbox(bus.keys.order_status(), pb.OrderStatus, statuses)
        bus.subscribe_inbox(bus.keys.events("replan"), pb.Event, replans)
        fleet = spawn(aisle_cmd("fleet", "--connect", router, "--site", site))
        record = tmp_path / "run.jsonl"
        sim = spawn(
            aisle_cmd(
                "sim",
                "--connect",
                router,
                "--site",
                site,
                "--clock",
                "lockstep",
                "--duration",
                "180",
                "--robots",
                "8",
                "--humans",
                "1",
                "--seed",
                "2",
                "--wait-for",
                "fleet",
                "--record",
                str(record),
            )
        )
        try:
            out, _ = sim.communicate(timeout=240)
            assert sim.returncode == 0, out
        finally:
            stop(sim)
            fleet_out = stop(fleet)
        end = json.loads(record.read_text().splitlines()[-1])["counters"]
        assert end["robot_deliveries"] >= 5, (end, fleet_out[-3000:])
        assert end["collisions"] == 0 and end["plans_rejected"] == 0
        seen = statuses.drain()
        by_order: dict[str, list[int]] = {}
        for item in seen:
            by_order.setdefault(item.message.order_id, []).append(item.message.status)
        done = [o for o, codes in by_order.items() if pb.ORDER_STATUS_CODE_DONE in codes]
        assert len(done) >= 3
        for order in done:
            assert by_order[order][0] == pb.ORDER_STATUS_CODE_QUEUED
        causes = {item.message.replan.cause for item in replans.drain()}
        assert pb.REPLAN_CAUSE_NEW_JOB in causes
    finally:
        session.close()

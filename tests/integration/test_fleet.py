"""The fleet manager and the simulator over a real router, in lockstep."""

from __future__ import annotations

import json
import time

import pytest

from services.common.bus import Bus, Inbox, Received, RequestFailed, open_session, zenoh_config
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


def test_requests_get_replies_and_malformed_ones_an_error(router, site):
    session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
    fleet = spawn(aisle_cmd("fleet", "--connect", router, "--site", site))
    sim = spawn(
        aisle_cmd(
            "sim",
            "--connect",
            router,
            "--site",
            site,
            "--robots",
            "4",
            "--humans",
            "0",
            "--speed",
            "2",
        )
    )
    try:
        bus = Bus(session, Keys(site))
        key = bus.keys.rpc("fleet")
        reply = None
        for _ in range(40):  # the fleet answers once it has the world state
            try:
                reply = bus.request(
                    key,
                    pb.FleetRequest(
                        request_id="1", interrupt=pb.InterruptRobots(all=True, reason="test")
                    ),
                    pb.FleetReply,
                    timeout=1.0,
                )
                break
            except RequestFailed:
                time.sleep(0.25)  # no queryable yet: zenoh answers "nobody" at once
        assert reply is not None and reply.ok and reply.request_id == "1"
        assert sorted(reply.robot_ids) == ["r001", "r002", "r003", "r004"]
        # A request stamped with a tick the fleet has not done waits for it (lockstep
        # determinism); one stamped implausibly far ahead is answered at once.
        clear = pb.ClearHuman(human_id="w1")
        ahead = reply.sim_ms + 1_000  # 0.5 s at --speed 2 (the timeout leaves room for load)
        request = pb.FleetRequest(request_id="4", sim_ms=ahead, clear_human=clear)
        reply = bus.request(key, request, pb.FleetReply, timeout=15.0)
        assert reply.ok and reply.sim_ms >= ahead
        forged = reply.sim_ms + 3_600_000
        reply = bus.request(
            key, pb.FleetRequest(request_id="5", sim_ms=forged, clear_human=clear), pb.FleetReply
        )
        assert reply.ok and reply.sim_ms < forged - 3_000_000
        reply = bus.request(
            key,
            pb.FleetRequest(request_id="2", replan=pb.ReplanRobots(robot_ids=["nobody"])),
            pb.FleetReply,
        )
        assert not reply.ok and "nobody" in reply.error
        with pytest.raises(RequestFailed, match="bad request"):
            bus.request(key, pb.Order(id="not a request"), pb.FleetReply)
        assert fleet.poll() is None
    finally:
        stop(sim)
        stop(fleet)
        session.close()
    with pytest.raises(RequestFailed, match="no reply"):
        other = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
        try:
            Bus(other, Keys(site)).request(
                key, pb.FleetRequest(request_id="3"), pb.FleetReply, timeout=0.5
            )
        finally:
            other.close()

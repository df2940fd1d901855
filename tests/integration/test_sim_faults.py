"""The simulator under faults: garbage on its keys, its fleet manager dying."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

from services.common.bus import Bus, open_session, zenoh_config
from services.common.keys import Keys
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from tests.conftest import aisle_cmd, spawn, stop

pytestmark = pytest.mark.integration


@pytest.fixture
def bus(router, site):
    session = open_session(zenoh_config(ServiceSettings(site=site, connect=[router])))
    try:
        yield Bus(session, Keys(site))
    finally:
        session.close()


def world_state(bus: Bus, timeout: float = 30.0) -> pb.WorldSnapshot:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        replies = bus.query(bus.keys.rpc("world_state"), pb.WorldSnapshot, timeout=1.0)
        if replies:
            return replies[0].message
        time.sleep(0.1)
    raise TimeoutError("no world state")


def robot(snapshot: pb.WorldSnapshot, rid: str) -> pb.RobotState:
    return next(r for r in snapshot.robots.robots if r.id == rid)


def test_garbage_is_counted_and_dropped_and_the_sim_keeps_running(router, site, bus):
    sim = spawn(
        aisle_cmd(
            "sim",
            "--connect",
            router,
            "--site",
            site,
            "--speed",
            "5",
            "--robots",
            "2",
            "--humans",
            "0",
        )
    )
    try:
        first = world_state(bus)
        keys = bus.keys
        bus.put_raw(
            keys.plan("r001"), b"\x00\xffnot protobuf", "application/protobuf;aisle.v1.TimedPlan"
        )
        bus.put_raw(keys.plan("r001"), b"hello", "text/plain")
        bus.put_raw(
            keys.human_instruction("h1"), b"\x08\x01", "application/protobuf;aisle.v1.Order"
        )
        bad_plan = pb.TimedPlan(plan_id="bad", robot_id="r001")
        bad_plan.steps.add(resource="nowhere", enter_ms=0, exit_ms=1)
        bus.publish(keys.plan("r001"), bad_plan)
        deadline = time.monotonic() + 10
        snap = first
        while time.monotonic() < deadline:
            snap = world_state(bus)
            if snap.counters.bus_rejects >= 3 and snap.counters.plans_rejected >= 1:
                break
            time.sleep(0.2)
        assert snap.counters.bus_rejects == 3
        assert snap.counters.plans_rejected == 1
        assert snap.tick > first.tick, "still cycling"
        assert sim.poll() is None
    finally:
        out = stop(sim)
    assert "dropped a bad payload" in out


def test_robots_stop_where_they_are_when_the_fleet_manager_dies(router, site, bus):
    sim = spawn(
        aisle_cmd("sim", "--connect", router, "--site", site, "--robots", "3", "--humans", "0")
    )
    script = spawn(
        [
            sys.executable,
            "-m",
            "tests.integration.scripted_fleet",
            "--connect",
            router,
            "--site",
            site,
            "--goal",
            "n16_9",
            "--until-ms",
            "10000000",
        ]
    )
    try:
        planned = threading.Event()

        def watch():
            for line in script.stdout:
                if line.startswith('{"plan"'):
                    planned.set()

        threading.Thread(target=watch, daemon=True).start()
        assert planned.wait(30)
        deadline = time.monotonic() + 20
        while robot(world_state(bus), "r001").speed < 0.5 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert robot(world_state(bus), "r001").plan_id == "scripted-1"
        os.killpg(script.pid, signal.SIGKILL)
        time.sleep(4.0)  # liveliness loss, then braking at 0.5 m/s²
        a = robot(world_state(bus), "r001")
        time.sleep(1.0)
        b = robot(world_state(bus), "r001")
        assert a.plan_id == "" and b.speed == 0.0, stop(sim)
        assert (a.pose.x, a.pose.y) == (b.pose.x, b.pose.y)
        assert b.motion == pb.MOTION_STATE_STOPPED
    finally:
        stop(script)
        out = stop(sim)
    assert "fleet manager gone" in out

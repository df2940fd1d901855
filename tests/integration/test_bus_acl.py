"""Zenoh access control as deployed: the router runs ``deploy/zenoh/router.json5`` itself
(usrpwd logins and its ``access_control`` rules; only the listen endpoint and the dictionary
file are replaced), and each client logs in as one role (issue #10, access)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.bus import Bus, Inbox, QoS
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from tests.conftest import REPO, aisle_cmd, free_port, spawn, stop, wait_for_port
from tests.integration.stack import SERVICES, Watcher, client_bus, running_stack

pytestmark = pytest.mark.integration

USERS = ("router", "sim", "fleet", "hir", "hap", "gateway", "operator")
"""The users deploy/make-secrets.sh creates."""
SILENCE_S = 1.5
"""How long a denied message is given to (not) arrive."""


@pytest.fixture
def credentials(tmp_path: Path) -> Path:
    """A usrpwd dictionary with every deployment user, and one password file per user."""
    lines = []
    for user in USERS:
        (tmp_path / f"{user}.pw").write_text(f"{user}-secret\n")
        lines.append(f"{user}:{user}-secret")
    (tmp_path / "users").write_text("\n".join(lines) + "\n")
    return tmp_path


@pytest.fixture
def acl_router(credentials: Path) -> Iterator[str]:
    """``aisle router`` with the deployment's router.json5; yields its endpoint."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("AISLE_")}
    env |= {
        "AISLE_ZENOH_CONFIG_FILE": str(REPO / "deploy" / "zenoh" / "router.json5"),
        "AISLE_LISTEN": endpoint,
        "AISLE_CREDENTIALS_FILE": str(credentials / "users"),
    }
    proc = spawn(aisle_cmd("router"), env=env)
    try:
        wait_for_port(port)
        yield endpoint
    finally:
        out = stop(proc)
        assert "Traceback" not in out, out


def _login(router: str, site: str, user: str):
    return client_bus(router, site, user=user, password=f"{user}-secret")


def _listen(bus: Bus, key: str, accept) -> Inbox:
    inbox: Inbox = Inbox()
    bus.subscribe_inbox(key, accept, inbox)
    return inbox


def _received(inbox: Inbox, timeout: float) -> list:
    deadline = time.monotonic() + timeout
    got = []
    while time.monotonic() < deadline:
        item = inbox.get(timeout=0.1)
        if item is not None:
            got.append(item.message)
    return got


def test_each_role_publishes_only_on_the_keys_it_owns(acl_router, site):
    with (
        _login(acl_router, site, "sim") as sim,
        _login(acl_router, site, "fleet") as fleet,
        _login(acl_router, site, "gateway") as gateway,
        _login(acl_router, site, "hir") as hir,
        _login(acl_router, site, "operator") as operator,
    ):
        keys = sim.keys
        plans = _listen(sim, keys.plan(), pb.TimedPlan)
        commands = _listen(sim, keys.robot_command(), pb.RobotCommand)
        orders = _listen(fleet, keys.orders_new(), pb.Order)
        ticks = _listen(fleet, keys.clock_tick(), pb.ClockTick)
        time.sleep(0.5)  # let the subscriptions reach the router

        # The gateway puts orders and (de)commissions, never plans.
        gateway.publish(keys.orders_new(), pb.Order(id="o1", rack="R001"))
        gateway.publish(keys.plan("r001"), pb.TimedPlan(plan_id="from-gateway", robot_id="r001"))
        gateway.publish(
            keys.robot_command("r001"),
            pb.RobotCommand(robot_id="r001", kind=pb.ROBOT_COMMAND_KIND_DECOMMISSION),
        )
        # hir commands no robot; the operator orders nothing; only the simulator ticks.
        hir.publish(
            keys.robot_command("r002"),
            pb.RobotCommand(robot_id="r002", kind=pb.ROBOT_COMMAND_KIND_STOP),
        )
        operator.publish(keys.orders_new(), pb.Order(id="from-operator", rack="R002"))
        gateway.publish(keys.clock_tick(), pb.ClockTick(tick=10**6, sim_ms=1, period_ms=100))
        # The fleet manager is the one that plans and stops robots; the simulator ticks.
        fleet.publish(keys.plan("r001"), pb.TimedPlan(plan_id="from-fleet", robot_id="r001"))
        fleet.publish(
            keys.robot_command("r003"),
            pb.RobotCommand(robot_id="r003", kind=pb.ROBOT_COMMAND_KIND_STOP),
        )
        sim.publish(keys.clock_tick(), pb.ClockTick(tick=1, sim_ms=100, period_ms=100))

        assert [p.plan_id for p in _received(plans, SILENCE_S)] == ["from-fleet"]
        assert sorted(c.robot_id for c in _received(commands, 0.5)) == ["r001", "r003"]
        assert [o.id for o in _received(orders, 0.5)] == ["o1"]
        assert [t.tick for t in _received(ticks, 0.5)] == [1]


def test_only_the_owner_serves_its_queryable_and_declares_its_token(acl_router, site):
    with (
        _login(acl_router, site, "sim") as sim,
        _login(acl_router, site, "gateway") as gateway,
        _login(acl_router, site, "operator") as operator,
    ):
        keys = sim.keys
        snapshot = pb.WorldSnapshot(tick=7, layout_name="real")
        sim.serve(keys.rpc("world_state"), lambda _params: snapshot)
        forged = pb.WorldSnapshot(tick=666, layout_name="forged")
        gateway.serve(keys.rpc("world_state"), lambda _params: forged)
        gateway.declare_alive(keys.alive("fleet", "impostor"))
        gateway.declare_alive(keys.alive("gateway", "gw1"))
        time.sleep(0.5)
        replies = operator.query(keys.rpc("world_state"), pb.WorldSnapshot, timeout=2.0)
        assert [r.message.layout_name for r in replies] == ["real"]
        assert operator.alive_now(keys.alive("fleet")) == []
        assert operator.alive_now(keys.alive("gateway")) == [keys.alive("gateway", "gw1")]


def test_the_whole_stack_runs_and_delivers_under_access_control(
    acl_router, credentials, site, tmp_path
):
    """Each service logged in as itself (as in compose.yaml): it still works end to end."""

    def env_of(name: str) -> dict[str, str]:
        return {"AISLE_USER": name, "AISLE_PASSWORD_FILE": str(credentials / f"{name}.pw")}

    with (
        running_stack(acl_router, site, tmp_path / "logs", env_of=env_of) as stack,
        _login(acl_router, site, "operator") as operator,
    ):
        watch = Watcher(operator)
        up = watch.wait(
            lambda: (
                all(watch.counter(s, "bus_received") for s in SERVICES)
                and (watch.counter("hap", "hir_unavailable") == 0)
            ),
            timeout=60,
            stack=stack,
        )
        assert up, {s: watch.health.get(s) for s in SERVICES}
        delivered = watch.wait(
            lambda: (w := watch.world()) is not None and w.counters.robot_deliveries >= 1,
            timeout=90,
            stack=stack,
        )
        world = watch.world()
        assert delivered, world and world.counters
        assert world is not None
        assert stack.dead() == {}, {n: stack.log(n)[-2000:] for n in stack.dead()}
        for name in SERVICES:
            assert "Traceback" not in stack.log(name), stack.log(name)[-3000:]
        # The gateway's own publication path (REST -> bus) reaches the fleet manager.
        statuses: Inbox = Inbox()
        operator.subscribe_inbox(operator.keys.order_status("acl-order"), pb.OrderStatus, statuses)
        with _login(acl_router, site, "gateway") as gateway:
            rack = next(r.id for r in world.racks if r.node and not r.carried_by)
            gateway.publish(
                gateway.keys.orders_new(), pb.Order(id="acl-order", rack=rack), QoS.COMMAND
            )
            assert statuses.get(timeout=20) is not None, "the fleet never heard the order"

"""The fleet manager driving the simulated world in-process (the lockstep order, no bus)."""

from __future__ import annotations

import dataclasses
import itertools
from collections import defaultdict

import pytest

from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import is_lane
from services.fleet import manager as manager_module
from services.fleet.jobs import Phase
from services.fleet.manager import (
    LEAD_CYCLES,
    FleetConfig,
    FleetManager,
    Outbox,
    RealTime,
    RobotView,
)
from services.fleet.planner import FreeOptimum, NoPlan, Plan, Step
from services.sim.scenario import OrderSpec, Scenario, generate_scenario
from services.sim.world import World

S = pb.OrderStatusCode


@pytest.fixture(scope="module")
def layout():
    return load_layout("default")


class Run:
    """World + FleetManager stepped together as the services do over the bus."""

    def __init__(
        self,
        layout,
        scenario: Scenario,
        manager: FleetManager | None = None,
        real_time: RealTime | None = None,
    ):
        self.real_time = real_time
        self.world = World(layout, scenario)
        self.fleet = manager or FleetManager(layout, graph=self.world.graph)
        self.fleet.sync_world(self.world.snapshot())
        self.events: list[pb.Event] = []
        self.all_events: list[pb.Event] = []  # the world's
        self.fleet_events: list[pb.Event] = []  # the fleet's (replans)
        self.statuses: dict[str, list[pb.OrderStatus]] = defaultdict(list)
        self.rejected = 0

    def until(self, t_ms: int) -> None:
        while self.world.t_ms < t_ms:
            self.fleet.observe(self.world.robot_states(), self.events)
            out = self.fleet.step(self.world.t_ms, self.real_time)
            for status in out.statuses:
                self.statuses[status.order_id].append(status)
            self.fleet_events += out.events
            for command in out.commands:
                self.world.apply_command(command)
            for plan in out.plans:
                self.rejected += not self.world.apply_plan(plan)
            step = self.world.step()
            self.events = step.events
            self.all_events += step.events
            for order in step.orders:
                self.fleet.add_order(order)

    def codes(self, order_id: str) -> list[int]:
        return [s.status for s in self.statuses[order_id]]


def few_robots(orders, robots=4, humans=0):
    layout = load_layout("default")
    base = generate_scenario(layout, 11, robots=robots, humans=humans, duration_s=600)
    return Scenario(
        name="t",
        seed=11,
        layout="default",
        duration_s=600,
        robots=base.robots,
        orders=tuple(orders),
        humans=base.humans,
        deviations=(),
    )


def test_an_order_goes_through_every_status_in_order(layout):
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    run.until(150_000)
    assert run.codes("o1") == [
        S.ORDER_STATUS_CODE_QUEUED,
        S.ORDER_STATUS_CODE_ASSIGNED,
        S.ORDER_STATUS_CODE_FETCHING,
        S.ORDER_STATUS_CODE_DELIVERING,
        S.ORDER_STATUS_CODE_AT_STATION,
        S.ORDER_STATUS_CODE_RETURNING,
        S.ORDER_STATUS_CODE_DONE,
    ]
    statuses = run.statuses["o1"]
    assert [s.sim_ms for s in statuses] == sorted(s.sim_ms for s in statuses)
    assert all(s.robot_id for s in statuses[1:]) and statuses[-1].station
    assert run.world.counters.robot_deliveries == 1
    assert run.world.counters.collisions == 0 and run.rejected == 0
    # The rack went back to a storage node and the robot home to a charger.
    robot = run.world.robots[statuses[-1].robot_id]
    assert robot.carried_rack == "" and robot.node in layout.chargers
    assert run.world.rack_node["R001"] in {
        n for n, v in layout.nodes.items() if v.kind == "storage"
    }


def test_a_robot_whose_return_trip_finds_no_plan_is_planned_again(layout):
    # Found in the soak: the plan back to storage failed right after the delivery while the
    # robot still held its (finished) delivery plan; it was left "driving on" at the station
    # with the rack, and nothing ever planned it again.
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    table, failures = run.fleet.table, []
    submit = table.submit

    def no_plan_back_once(request, **kwargs):
        job = run.fleet.jobs.get("o1")
        if job is not None and job.phase.name == "RETURN" and not failures:
            failures.append(run.world.t_ms)
            raise NoPlan(request.owner, "blocked for the test")
        return submit(request, **kwargs)

    table.submit = no_plan_back_once  # type: ignore[method-assign]
    run.until(150_000)
    assert failures, "the return trip was refused once"
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE, "planned again, and done"


def test_a_return_trip_that_finds_no_plan_is_retried_after_retry_ms_not_every_cycle(layout):
    """At the station after the pick, the robot's plan there still reserved, its return trip
    is refused for 5 s: it is tried again every ``retry_ms``, as planned, not every cycle
    (the watchdog for robots at a goal not their job's took it for stranded)."""
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    table, refused = run.fleet.table, []
    submit = table.submit

    def no_plan_back_for_5_s(request, **kwargs):
        job = run.fleet.jobs.get("o1")
        returning = job is not None and job.phase.name == "RETURN"
        if returning and (not refused or run.world.t_ms < refused[0] + 5_000):
            refused.append(run.world.t_ms)
            raise NoPlan(request.owner, "blocked for the test")
        return submit(request, **kwargs)

    table.submit = no_plan_back_for_5_s  # type: ignore[method-assign]
    run.until(150_000)
    assert 2 <= len(refused) <= 3, refused
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE


def _budgets_tried(run: Run) -> list[tuple[str, int]]:
    """Records the search budget of every robot's plan request, with its robot."""
    tried, submit = [], run.fleet.table.submit

    def recording(request, **kwargs):
        tried.append((request.owner, request.max_expansions))
        return submit(request, **kwargs)

    run.fleet.table.submit = recording  # type: ignore[method-assign]
    return tried


@pytest.mark.parametrize("ceiling", [10_000, 4])
def test_a_search_that_gave_up_on_its_budget_is_retried_with_twice_the_budget(layout, ceiling):
    """The search budget, doubled after each attempt that gave up, up to the ceiling, and
    back to the base once a plan is found (a trip on this map needs 8 expansions); with a
    ceiling below that, the robot is retried at the ceiling and never planned."""
    config = FleetConfig(plan_expansions=2, max_plan_expansions=ceiling)
    scenario = few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")], robots=1)
    run = Run(layout, scenario, FleetManager(layout, config))
    tried = _budgets_tried(run)
    run.until(150_000)
    budgets = [b for _, b in tried]
    assert budgets[:3] == [min(2 * 2**k, ceiling) for k in range(3)]
    assert max(budgets) <= ceiling and run.fleet.searches["budget"] >= 2
    if ceiling == 4:
        assert run.fleet.plans_made == 0 and set(budgets[1:]) == {4}
        return
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE
    # Each plan found (fetch, delivery, return, home) sends the next search back to the base.
    assert all(b == 2 or b == 2 * a for a, b in itertools.pairwise(budgets))
    assert budgets.count(2) >= 4


def test_the_robots_are_counted_by_state_for_the_health_beacon(layout):
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")], robots=4))
    run.until(3_000)
    fleet = run.fleet
    counts = fleet.robot_counts()
    assert counts["busy_robots"] == 1 and counts["held_robots"] == 0
    first, second, third = sorted(fleet.robots)[:3]
    fleet.interrupt([first], False, "a worker")
    fleet._interrupt(fleet.robots[second])
    fleet.robots[third].mode, fleet.robots[third].plan_id = "busy", ""
    counts = fleet.robot_counts()
    assert counts["held_robots"] == 1 and counts["interrupted_robots"] == 1
    assert counts["planless_robots"] == 1, "busy without a plan, not held: the third only"
    assert counts["failed_robots"] == counts["evading_robots"] == 0


def test_searches_are_counted_by_outcome_with_the_time_they_took(layout):
    """A search that gave up on its budget and one that found no way are told apart from
    the plans found (the fleet's health carries them: where a congested fleet's time goes)."""
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    table, refused = run.fleet.table, []
    submit = table.submit

    def refuse_the_return_twice(request, **kwargs):
        job = run.fleet.jobs.get("o1")
        if job is not None and job.phase.name == "RETURN" and len(refused) < 2:
            reason = "expansion budget exhausted" if not refused else "no route in the windows"
            refused.append(reason)
            raise NoPlan(request.owner, reason)
        return submit(request, **kwargs)

    table.submit = refuse_the_return_twice  # type: ignore[method-assign]
    run.until(150_000)
    searches = run.fleet.searches
    assert searches["budget"] == 1 and searches["blocked"] == 1
    assert searches["planned"] == run.fleet.plans_made > 0
    assert all(ms >= 0 for ms in run.fleet.searches_ms.values())
    assert run.fleet.searches_ms["planned"] > 0


@pytest.mark.parametrize("station_hold_ms", [None, 3_000])
def test_robots_follow_each_other_at_a_station_a_pick_and_the_station_hold_apart(
    layout, station_hold_ms
):
    # Found at 800 robots: a station was held for the pick and a full goal hold (25 s a visit),
    # so 40 stations took 1.6 robots a second, under the order rate, and the warehouse jammed.
    # The next robot is now planned in as soon as the pick and station_hold_ms are over, and
    # a robot picking on time never has its hold extended into the next one's (with a hold
    # shorter than hold_refresh_ms too).
    orders = [OrderSpec(at_s=0.5, id=f"o{k}", rack=f"R00{k}", station="P3") for k in range(1, 5)]
    config = manager_module.FleetConfig()
    if station_hold_ms is not None:
        config = dataclasses.replace(config, station_hold_ms=station_hold_ms)
    run = Run(layout, few_robots(orders), manager=FleetManager(layout, config))
    assert config.station_hold_ms < config.goal_hold_ms
    run.until(300_000)
    arrivals = sorted(
        s.sim_ms
        for o in orders
        for s in run.statuses[o.id]
        if s.status == S.ORDER_STATUS_CODE_AT_STATION
    )
    assert len(arrivals) == 4
    assert all(run.codes(o.id)[-1] == S.ORDER_STATUS_CODE_DONE for o in orders)
    pick_ms = int(layout.stations["P3"].pick_time_s * 1000)
    gaps = [b - a for a, b in itertools.pairwise(arrivals)]
    assert all(gap >= pick_ms for gap in gaps), gaps
    assert min(gaps) < pick_ms + config.goal_hold_ms, gaps  # not a full goal hold apart
    assert max(gaps) <= pick_ms + config.station_hold_ms + 5_000, gaps
    station_node = layout.stations["P3"].node
    around = [
        e.replan
        for e in run.fleet_events
        if e.HasField("replan") and e.replan.detail.endswith(f" at {station_node}")
    ]
    assert not around, "a robot on time at its station made room for nobody"
    assert run.world.counters.collisions == 0 and run.rejected == 0


def _delivered_to(run: Run, order_id: str) -> str:
    (status,) = [s for s in run.statuses[order_id] if s.status == S.ORDER_STATUS_CODE_AT_STATION]
    return status.station


def test_a_delivery_goes_to_the_station_it_reaches_first(layout):
    # The station is chosen when the rack is lifted: the nearest, unless its bookings end
    # later than another station can be reached. Chosen by count at assignment, deliveries
    # crossed the 800-robot map from end to end and waited in line in front of the stations.
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="low", rack="R001")]))
    run.until(150_000)
    assert run.codes("low")[-1] == S.ORDER_STATUS_CODE_DONE
    assert _delivered_to(run, "low") == "P1"  # rack at y = 4, P1 at y = 5
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="high", rack="R127")]))
    run.until(150_000)
    assert _delivered_to(run, "high") == "P5"  # rack at y = 17, P5 at y = 13
    delivering = [s for s in run.statuses["high"] if s.status == S.ORDER_STATUS_CODE_DELIVERING]
    assert delivering[0].station == "P5", "the status says where it goes"


def test_deliveries_lifted_together_spread_over_the_stations_near_them(layout):
    orders = [OrderSpec(at_s=0.5, id=f"o{k}", rack=f"R00{k}") for k in range(1, 5)]
    run = Run(layout, few_robots(orders))
    run.until(300_000)
    assert all(run.codes(o.id)[-1] == S.ORDER_STATUS_CODE_DONE for o in orders)
    stations = [_delivered_to(run, o.id) for o in orders]
    assert len(set(stations)) >= 2, stations  # not four in line at P1
    assert "P5" not in stations, stations  # the farthest from y = 4: none sent across


def test_many_orders_many_robots_no_collision(layout):
    scenario = generate_scenario(layout, 3, robots=12, humans=0, duration_s=240)
    run = Run(layout, scenario)
    run.until(240_000)
    counters = run.world.counters
    assert counters.collisions == 0 and counters.rack_violations == 0
    assert run.rejected == 0 and counters.plans_rejected == 0
    assert counters.robot_deliveries >= 15
    replans = [e.replan for e in run.fleet_events if e.HasField("replan")]
    assert len(replans) >= 3 * 15, "each delivery's three phases were planned at least"
    assert all(r.cause != pb.REPLAN_CAUSE_UNSPECIFIED for r in replans)


def test_bad_orders_fail_with_a_reason_and_duplicates_are_ignored(layout):
    fleet = FleetManager(layout)
    fleet.add_order(pb.Order(id="a", rack="NOPE"))
    fleet.add_order(pb.Order(id="b", sku="SKU-NOPE"))
    fleet.add_order(pb.Order(id="c", rack="R001", station="P9"))
    fleet.add_order(pb.Order(id="d", rack="R001", sku="SKU-0001"))
    fleet.add_order(pb.Order(id="e", rack="R002"))
    fleet.add_order(pb.Order(id="e", rack="R003"))
    out = fleet.step(0)
    reasons = {s.order_id: (s.status, s.reason) for s in out.statuses}
    assert reasons["a"] == (S.ORDER_STATUS_CODE_FAILED, "unknown rack 'NOPE'")
    assert reasons["b"] == (S.ORDER_STATUS_CODE_FAILED, "unknown sku 'SKU-NOPE'")
    assert reasons["c"] == (S.ORDER_STATUS_CODE_FAILED, "unknown station 'P9'")
    assert "exactly one" in reasons["d"][1]
    assert reasons["e"][0] == S.ORDER_STATUS_CODE_QUEUED
    assert fleet.jobs["e"].order.rack == "R002", "the retry did not replace the order"


def test_sku_orders_pick_a_rack_holding_the_sku_and_the_least_loaded_station(layout):
    sku = next(s for s, racks in layout.sku_index().items() if len(racks) >= 2)
    orders = [OrderSpec(at_s=0.5, id=f"s{i}", sku=sku) for i in range(2)]
    run = Run(layout, few_robots(orders))
    run.until(20_000)
    jobs = [run.fleet.jobs["s0"], run.fleet.jobs["s1"]]
    assert all(j.rack in layout.sku_index()[sku] for j in jobs)
    assert jobs[0].rack != jobs[1].rack, "one rack, one job at a time"
    assert jobs[0].station != jobs[1].station, "the second goes to a less loaded station"


def test_cancel_before_and_after_the_lift(layout):
    orders = [
        OrderSpec(at_s=0.5, id="early", rack="R010"),
        OrderSpec(at_s=0.5, id="late", rack="R020"),
    ]
    run = Run(layout, few_robots(orders, robots=2))
    run.until(1_000)
    assert run.fleet.cancel("early", "customer changed their mind")
    run.until(run.world.t_ms + 100)  # published with the next cycle
    assert run.codes("early")[-1] == S.ORDER_STATUS_CODE_CANCELLED
    assert run.statuses["early"][-1].reason == "customer changed their mind"
    while run.fleet.jobs["late"].status != S.ORDER_STATUS_CODE_DELIVERING:
        run.until(run.world.t_ms + 500)
        assert run.world.t_ms < 120_000
    assert run.fleet.cancel("late")
    run.until(run.world.t_ms + 90_000)
    job = run.fleet.jobs["late"]
    assert job.status == S.ORDER_STATUS_CODE_CANCELLED
    assert not any(r.carried_rack for r in run.world.robots.values()), "the rack went back"
    assert run.world.counters.robot_deliveries == 0
    assert not run.fleet.cancel("late"), "a finished order cannot be cancelled again"


def test_a_restarted_fleet_manager_recovers_racks_and_replans_robots(layout):
    scenario = generate_scenario(layout, 5, robots=8, humans=0, duration_s=300)
    run = Run(layout, scenario)
    run.until(60_000)
    carrying = {r.id: r.carried_rack for r in run.world.robots.values() if r.carried_rack}
    open_before = [j.order for j in run.fleet.open_orders()]
    # The old manager dies: the simulator stops every robot where it is.
    run.world.stop_all_robots()
    fresh = FleetManager(layout, graph=run.world.graph)
    fresh.sync_world(run.world.snapshot())
    for order in open_before:  # what the gateway's open_orders query would give back
        if order.id not in {j for j, v in fresh.jobs.items()}:
            fresh.add_order(order)
    run.fleet = fresh
    run.until(200_000)
    assert run.world.counters.collisions == 0
    assert run.rejected == 0
    for robot_id in carrying:
        assert run.world.robots[robot_id].carried_rack == "" or run.fleet.robots[robot_id].job
    done = [o.id for o in open_before if fresh.jobs[o.id].status == S.ORDER_STATUS_CODE_DONE]
    assert done, "orders open at the restart are finished by the new manager"


def test_decommissioned_robot_gets_no_work(layout):
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R{i + 1:03d}") for i in range(4)]
    run = Run(layout, few_robots(orders, robots=2))
    run.fleet.decommission("r001")
    run.until(60_000)
    assert all(j.robot != "r001" for j in run.fleet.jobs.values())
    assert run.fleet.recommission("r001")


def test_an_order_sent_again_changes_nothing_but_its_status_is_published_again(layout):
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R001")]
    run = Run(layout, few_robots(orders, robots=2))
    run.until(5_000)
    before = len(run.fleet.jobs), list(run.fleet.queue), run.fleet.jobs["o1"].status
    run.fleet.add_order(run.fleet.jobs["o1"].order)  # e.g. a restarted gateway re-sends it
    out = run.fleet.flush()
    assert (len(run.fleet.jobs), list(run.fleet.queue), run.fleet.jobs["o1"].status) == before
    assert [s.order_id for s in out.statuses] == ["o1"]
    assert out.statuses[0].status == before[2]


def test_states_of_phantom_robots_and_unknown_places_are_ignored_and_counted(layout):
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    robots = set(run.fleet.robots)
    forged = pb.RobotStates(sim_ms=100)
    forged.robots.add(id="phantom", node="n1_1", motion=pb.MOTION_STATE_STOPPED)
    real = next(iter(sorted(robots)))
    where = run.fleet.robots[real].resource
    forged.robots.add(id=real, node="nowhere|else")
    run.fleet.observe(forged, [])
    assert set(run.fleet.robots) == robots and run.fleet.ignored_states == 2
    assert run.fleet.robots[real].resource == where
    # The phantom never gets the order: a real robot delivers it.
    run.until(150_000)
    assert S.ORDER_STATUS_CODE_DONE in run.codes("o1")
    assert "phantom" not in {s.robot_id for s in run.statuses["o1"]}


def test_finished_orders_are_retired_and_the_oldest_forgotten(layout, monkeypatch):
    import services.fleet.manager as manager_module

    monkeypatch.setattr(manager_module, "FINISHED_KEPT", 2)
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R{i + 1:03d}") for i in range(4)]
    run = Run(layout, few_robots(orders, robots=4))
    run.until(400_000)
    assert all(run.codes(f"o{i}")[-1] == S.ORDER_STATUS_CODE_DONE for i in range(4))
    assert run.fleet.open_orders() == [] and run.fleet._active == {}
    kept = sorted(run.fleet.jobs)
    assert len(kept) == 2, "only the latest FINISHED_KEPT finished orders are remembered"
    job = run.fleet.jobs[kept[0]]
    assert [s.status for s in job.log] == [S.ORDER_STATUS_CODE_DONE], "the last status only"
    run.fleet.add_order(job.order)  # re-sent: answered with its status, not run again
    assert [s.status for s in run.fleet.flush().statuses] == [S.ORDER_STATUS_CODE_DONE]
    assert run.fleet.queue == []


def test_a_robot_found_loaded_after_an_interruption_goes_on_to_deliver(layout):
    """Its fetch plan's end went unseen: planning the lift again was rejected for good."""
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R001")]
    run = Run(layout, few_robots(orders, robots=2))
    while run.codes("o1")[-1:] != [S.ORDER_STATUS_CODE_FETCHING]:
        run.until(run.world.t_ms + 100)
    robot = run.fleet.jobs["o1"].robot
    while not run.world.robots[robot].carried_rack:  # the world goes on, the fleet's view
        run.world.step()  # goes stale
    run.fleet._interrupt(run.fleet.robots[robot])  # e.g. a plan rejected as stale
    run.until(run.world.t_ms + 200_000)
    assert run.rejected == 0
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE


def test_a_robot_found_unloaded_in_storage_after_an_interruption_is_done(layout):
    """Its return plan's end went unseen (found at 800 robots: a robot replanned as its
    set-down finished, planned to set down again, rejected "not loaded", 24 times in four
    minutes). Plans reach the simulator 0.3 s after they are made, as in real time: a plan
    to set down where the robot stands is then tried at once, and rejected."""
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R001")]
    real_time = RealTime(budget_s=None)
    run = Run(layout, few_robots(orders, robots=2), real_time=real_time)
    while run.codes("o1")[-1:] != [S.ORDER_STATUS_CODE_RETURNING]:
        run.until(run.world.t_ms + 100)
    world, fleet = run.world, run.fleet
    robot = fleet.jobs["o1"].robot
    while world.robots[robot].carried_rack:  # the world goes on, the fleet's view goes stale
        world.step()
    storage = world.rack_node["R001"]
    fleet._interrupt(fleet.robots[robot])  # e.g. a plan rejected as stale
    in_flight: list[tuple[int, pb.TimedPlan]] = []
    rejected = 0
    while world.t_ms < 100_000:
        fleet.observe(world.robot_states(), run.events)
        out = fleet.step(world.t_ms, real_time)
        for status in out.statuses:
            run.statuses[status.order_id].append(status)
        in_flight, count = _apply_late(run, out, in_flight, delay_steps=3)
        rejected += count + sum(e.HasField("plan_rejected") for e in run.events)
    assert rejected == 0
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE
    assert world.rack_node["R001"] == storage, "the rack stays where it was set down"
    assert world.robots[robot].node in layout.chargers, "and the robot went home"


def test_the_rack_nodes_follow_the_racks_as_robots_carry_them(layout):
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R001")]
    run = Run(layout, few_robots(orders, robots=2))
    before = run.fleet._occupied_rack_nodes()
    assert before == frozenset(run.world.rack_at)
    node = layout.racks["R001"].node
    while run.codes("o1")[-1:] != [S.ORDER_STATUS_CODE_DELIVERING]:
        run.until(run.world.t_ms + 100)
    assert node not in run.fleet._occupied_rack_nodes(), "lifted: no longer in the way"
    run.until(400_000)
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE
    assert run.fleet._occupied_rack_nodes() == frozenset(run.world.rack_at)


def _forbidden_now(request) -> frozenset[str]:
    forbidden = request.loaded_forbidden
    return forbidden() if callable(forbidden) else forbidden


def test_loaded_robots_plans_kept_in_the_table_read_the_racks_where_they_stand_now(layout):
    # Each loaded robot's plan used to keep the rack nodes of its own time, a set rebuilt
    # after every rack moved: memory that grew with the loaded robots (92 MB at 800).
    run = Run(layout, generate_scenario(layout, 3, robots=12, humans=0, duration_s=240))
    seen: dict[str, tuple[object, frozenset[str]]] = {}  # owner: (plan, racks when first seen)
    outlived_a_rack_move = 0
    while run.world.t_ms < 200_000:
        run.until(run.world.t_ms + 1_000)
        racks_now = run.fleet._occupied_rack_nodes()
        for owner, plan in run.fleet.table.plans.items():
            if not plan.request.carrying:
                continue
            assert _forbidden_now(plan.request) == racks_now, owner
            earlier = seen.get(owner)
            if earlier is not None and earlier[0] is plan and earlier[1] != racks_now:
                outlived_a_rack_move += 1
            elif earlier is None or earlier[0] is not plan:
                seen[owner] = (plan, racks_now)
    assert outlived_a_rack_move >= 10, "plans kept while racks moved were checked"


def _fetching_run(layout) -> tuple[Run, str]:
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R001")]
    run = Run(layout, few_robots(orders, robots=2))
    while run.codes("o1")[-1:] != [S.ORDER_STATUS_CODE_FETCHING]:
        run.until(run.world.t_ms + 100)
    return run, run.fleet.jobs["o1"].robot


def _finish(run: Run) -> None:
    run.until(run.world.t_ms + 300_000)
    assert run.rejected == 0
    assert run.codes("o1")[-1] == S.ORDER_STATUS_CODE_DONE
    assert run.world.counters.collisions == 0


def test_a_plan_whose_reservations_go_before_it_is_published_is_replaced_by_a_stop(layout):
    run, robot = _fetching_run(layout)
    fleet = run.fleet
    view = fleet.robots[robot]
    fleet._plan_current(view, fleet.jobs[view.job], pb.REPLAN_CAUSE_DELAY)  # queued...
    assert [p.robot_id for p in fleet._out.plans] == [robot]
    fleet.table.release(robot)  # ...and its reservations given up later in the same cycle
    out = fleet.flush()
    assert out.plans == [], "a plan the table does not hold is never published"
    assert [(c.robot_id, c.kind) for c in out.commands] == [(robot, pb.ROBOT_COMMAND_KIND_STOP)]
    assert fleet.withdrawn_plans == 1 and view.mode == "failed"
    for command in out.commands:
        run.world.apply_command(command)
    _finish(run)  # planned again next cycle


def test_robots_released_deep_in_a_cascade_of_holds_are_stopped(layout):
    """Found in the experiment: a robot released where the cascade stops replanning drove on
    along a plan queued a moment before, without reservations, into a robot planned there."""
    run, robot = _fetching_run(layout)
    fleet = run.fleet
    view = fleet.robots[robot]
    ahead = [s.resource for s in fleet.table.plans[robot].steps if "|" not in s.resource][2]
    other = next(v for v in fleet.robots.values() if v.id != robot)
    fleet._holding = 3  # as deep as the cascade goes
    fleet._hold_place(other, ahead)  # the other robot holds a node on this one's way
    fleet._holding = 0
    assert robot not in fleet.table.plans, "released to make room"
    out = fleet.flush()
    assert (robot, pb.ROBOT_COMMAND_KIND_STOP) in [(c.robot_id, c.kind) for c in out.commands]
    assert all(p.robot_id != robot for p in out.plans) and view.mode == "failed"


def test_the_fleet_builds_every_route_speeds_tables_at_start(layout):
    """So that its memory does not step up mid-run when a speed is first searched."""
    manager = FleetManager(layout)
    speeds = (*manager.config.planner.route_speeds, None)
    assert set(manager.model._adjacency) == set(speeds)


def _owners_near_by_scan(fleet: FleetManager, resource: str, start: int, end: int, exclude: str):
    """What ``_owners_near`` must return: every plan step on or next to ``resource``."""
    near = {resource, *fleet.graph.conflicts.get(resource, ())}
    margin = fleet.config.planner.margin_ms
    return sorted(
        owner
        for owner, plan in fleet.table.plans.items()
        if owner != exclude
        and any(
            s.resource in near and s.enter_ms < end and s.exit_ms + margin > start
            for s in plan.steps
        )
    )


def test_the_owners_near_a_resource_are_read_from_its_timelines(layout):
    """``_owners_near`` reads the physical timelines (fast) and must find exactly the robots a
    scan over every plan's steps finds, on every resource, at several moments of a busy run."""
    scenario = generate_scenario(layout, 5, robots=10, humans=0, duration_s=120)
    run = Run(layout, scenario)
    resources = sorted(run.fleet.graph.lengths)
    checked = found = 0
    for t_ms in (20_000, 45_000, 70_000):
        run.until(t_ms)
        fleet = run.fleet
        for i, resource in enumerate(resources[::3]):
            start, end = t_ms + (i % 7) * 1000, t_ms + (i % 7) * 1000 + (i % 5 + 1) * 2000
            exclude = f"r{i % 10 + 1:03d}"
            expected = _owners_near_by_scan(fleet, resource, start, end, exclude)
            assert fleet._owners_near(resource, start, end, exclude) == expected, resource
            checked += 1
            found += bool(expected)
    assert checked > 100 and found > 20, (checked, found)


def test_a_budgeted_cycle_defers_robots_to_the_next_and_still_assigns(layout, monkeypatch):
    """A wall clock that moves a second per reading and a 2.5 s budget: each cycle moves on
    a robot or two and assigns an order; every robot is still reached within a few cycles
    (round-robin), so every order gets done, without a collision."""
    readings = itertools.count()
    monkeypatch.setattr(manager_module.time, "perf_counter", lambda: float(next(readings)))
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R00{i + 1}") for i in range(4)]
    run = Run(layout, few_robots(orders, robots=6), real_time=RealTime(budget_s=2.5))
    run.until(240_000)
    fleet = run.fleet
    assert fleet.short_cycles > 100 and fleet.deferred_robots >= 2 * fleet.short_cycles
    for order in orders:
        assert run.codes(order.id)[-1] == S.ORDER_STATUS_CODE_DONE, order.id
    assert run.world.counters.collisions == 0 and run.rejected == 0


def test_a_budgeted_cycle_takes_a_late_robot_before_the_others(layout, monkeypatch):
    """A cycle with room for about two robots, the round-robin at the first: the last robot,
    2 s late on its plan, is still replanned in this cycle (``DELAY``), not when its turn
    comes: waiting for it, robots 1.7 to 2.4 s late ran into others at 800 robots."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R00{i + 1}") for i in range(6)]
    run = Run(layout, few_robots(orders, robots=6))
    run.until(8_000)
    fleet, world = run.fleet, run.world
    late = max(v.id for v in fleet.robots.values() if v.plan_id and v.sim_plan_id == v.plan_id)
    states = world.robot_states()
    for state in states.robots:
        if state.id == late:
            state.delay_ms = 2_000
    fleet.observe(states, [])
    fleet._next_robot = 0
    readings = itertools.count()
    monkeypatch.setattr(manager_module.time, "perf_counter", lambda: float(next(readings)))
    out = fleet.step(world.t_ms, RealTime(budget_s=2.5))
    assert fleet.short_cycles == 1, "the budget cut the cycle short"
    replanned = {e.replan.robot_id: e.replan.cause for e in out.events if e.HasField("replan")}
    assert replanned.get(late) == pb.REPLAN_CAUSE_DELAY
    assert fleet.urgent_robots == 1


def test_late_robots_that_fill_every_cycle_leave_the_round_robin_its_share(layout, monkeypatch):
    """Three robots late in every cycle, each taking a second, and a 2.5 s budget: they get
    half of it, and the round-robin still reaches every other robot within a few cycles.
    (Taken first with the whole budget, they stopped it: at 800 robots on half a core, robots
    that had reached their goal waited minutes for their next plan.)"""
    run = Run(layout, few_robots([], robots=8))
    run.until(2_000)
    fleet, world = run.fleet, run.world
    late = set(sorted(fleet.robots)[-3:])
    monkeypatch.setattr(fleet, "_urgent", lambda view: view.id in late)
    reached: list[str] = []
    monkeypatch.setattr(fleet, "_progress", lambda view: reached.append(view.id))
    readings = itertools.count()
    monkeypatch.setattr(manager_module.time, "perf_counter", lambda: float(next(readings)))
    cycles = []
    for _ in range(6):
        reached.clear()
        fleet.step(world.t_ms, RealTime(budget_s=2.5))
        cycles.append(list(reached))
    assert all(set(c) & late for c in cycles), "a late robot first in every cycle"
    assert all(len(set(c) & late) < 3 for c in cycles), "late ones within their share"
    on_time = {r for c in cycles for r in c} - late
    assert on_time == set(fleet.robots) - late, "every other robot reached"
    assert fleet.short_cycles == 6 and fleet.urgent_robots == 18


def test_without_a_budget_every_robot_is_moved_on_each_cycle(layout):
    run = Run(layout, few_robots([OrderSpec(at_s=0.5, id="o1", rack="R001")]))
    run.until(60_000)
    assert run.fleet.short_cycles == 0 and run.fleet.deferred_robots == 0


def test_the_world_snapshot_racks_follow_lifts_and_set_downs(layout):
    """The simulator keeps the snapshot's racks between snapshots and writes again those that
    moved since: at every moment they must be what the world holds (on a node, or carried by
    a robot)."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R00{i + 1}") for i in range(3)]
    run = Run(layout, few_robots(orders))
    seen_carried = 0
    for t_ms in range(5_000, 150_001, 5_000):
        run.until(t_ms)
        world = run.world
        carriers = {r.carried_rack: r.id for r in world.robots.values() if r.carried_rack}
        expected = [
            (rack, node, "" if node else carriers[rack])
            for rack, node in sorted(world.rack_node.items())
        ]
        snap = world.snapshot()
        assert [(r.id, r.node, r.carried_by) for r in snap.racks] == expected, t_ms
        seen_carried += bool(carriers)
    assert seen_carried >= 3 and run.world.counters.robot_deliveries == 3


def _apply_late(
    run: Run, out: Outbox, in_flight: list[tuple[int, pb.TimedPlan]], delay_steps: int
) -> tuple[list[tuple[int, pb.TimedPlan]], int]:
    """One cycle's output reaching the simulator: the commands now, the plans ``delay_steps``
    cycles later (with those due now), then a world step. Returns the plans still on their
    way and how many the simulator rejected."""
    world = run.world
    for command in out.commands:
        world.apply_command(command)
    in_flight = in_flight + [(world.tick + delay_steps, plan) for plan in out.plans]
    rejected = sum(not world.apply_plan(plan) for due, plan in in_flight if due <= world.tick)
    still = [(due, plan) for due, plan in in_flight if due > world.tick]
    step = world.step()
    run.events = step.events
    for order in step.orders:
        run.fleet.add_order(order)
    return still, rejected


def _restarts_with_plans_delayed(layout, real_time: RealTime | None, delay_steps: int) -> int:
    """Plans reach the simulator ``delay_steps`` cycles after they are made (a busy bus and
    a fleet running late); returns how many replans took a robot to have lost its plan."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R00{i + 1}") for i in range(3)]
    run = Run(layout, few_robots(orders), real_time=real_time)
    world, fleet = run.world, run.fleet
    in_flight: list[tuple[int, pb.TimedPlan]] = []
    restarts = 0
    while world.t_ms < 120_000:
        fleet.observe(world.robot_states(), run.events)
        out = fleet.step(world.t_ms, real_time)
        restarts += sum(
            e.replan.cause == pb.REPLAN_CAUSE_RESTART for e in out.events if e.HasField("replan")
        )
        in_flight, _rejected = _apply_late(run, out, in_flight, delay_steps)
    assert world.counters.collisions == 0
    return restarts


def test_a_plan_on_its_way_is_not_taken_for_a_lost_one(layout):
    """Plans 0.5 s late: with the real-time allowance the robots wait for them; without it
    (lockstep's rule: the next state shows the plan) every stopped robot given a plan is
    taken to have lost it, and planned again, and again."""
    patient = _restarts_with_plans_delayed(layout, RealTime(budget_s=None), delay_steps=5)
    assert patient == 0
    hasty = _restarts_with_plans_delayed(layout, RealTime(budget_s=None, plan_ack_ms=0), 5)
    assert hasty > 5


def _human_replans_with_plans_delayed(layout, commit_ms: int, delay_steps: int) -> Run:
    """Plans reach the simulator ``delay_steps`` cycles late, and every 3 s a worker's
    window lands on a lane 2.5 s or more ahead of each moving robot: each is planned again
    around it while it drives on."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R0{i + 10}") for i in range(8)]
    real_time = RealTime(budget_s=None, commit_ms=commit_ms)
    run = Run(layout, few_robots(orders), real_time=real_time)
    world, fleet = run.world, run.fleet
    in_flight: list[tuple[int, pb.TimedPlan]] = []
    while world.t_ms < 120_000:
        fleet.observe(world.robot_states(), run.events)
        if world.tick % 30 == 5:
            for view in fleet._robots():
                plan = view.reserved
                if view.motion != pb.MOTION_STATE_MOVING or plan is None or view.held:
                    continue
                ahead = [
                    s for s in plan.steps if "|" in s.resource and s.enter_ms >= world.t_ms + 2500
                ]
                if ahead:
                    window = pb.PlanStep(
                        resource=ahead[0].resource,
                        enter_ms=ahead[0].enter_ms - 500,
                        exit_ms=ahead[0].exit_ms + 3000,
                    )
                    fleet.set_human_windows(f"h-{view.id}", [window])
        out = fleet.step(world.t_ms, real_time)
        in_flight, rejected = _apply_late(run, out, in_flight, delay_steps)
        run.rejected += rejected
    assert world.counters.collisions == 0
    return run


@pytest.mark.parametrize("delay_steps", [5, 8])
def test_robots_planned_again_while_they_drive_keep_their_plan_until_the_new_one_comes(
    layout, delay_steps
):
    """Plans 0.5 or 0.8 s late: planned from where they were seen, robots had driven on by
    then, and the simulator rejected the plan (the robot stopped and was planned again);
    keeping the plan they drive for ``commit_ms`` they take the new one where they are."""
    seen = _human_replans_with_plans_delayed(layout, commit_ms=0, delay_steps=delay_steps)
    assert seen.fleet.plans_kept_ahead == 0
    assert seen.rejected > 20
    kept = _human_replans_with_plans_delayed(layout, commit_ms=1000, delay_steps=delay_steps)
    assert kept.fleet.plans_kept_ahead > 20
    assert kept.rejected <= 1


def _replans_with_a_slow_fleet(layout, real_time: RealTime, every_steps: int) -> Run:
    """The fleet comes to a cycle every ``every_steps`` world steps (it runs late), and its
    plans reach the simulator as late: when it comes to the next one."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R00{i + 1}") for i in range(4)]
    run = Run(layout, few_robots(orders), real_time=real_time)
    world, fleet = run.world, run.fleet
    while world.t_ms < 90_000:
        fleet.observe(world.robot_states(), run.events)
        out = fleet.step(world.t_ms, real_time)
        run.fleet_events += out.events
        run.events = []
        for _ in range(every_steps):
            step = world.step()
            run.events += step.events
            for order in step.orders:
                fleet.add_order(order)
        for command in out.commands:
            world.apply_command(command)
        for plan in out.plans:
            run.rejected += not world.apply_plan(plan)
    assert world.counters.collisions == 0
    return run


def _delay_replans(run: Run) -> int:
    return sum(
        e.replan.cause == pb.REPLAN_CAUSE_DELAY for e in run.fleet_events if e.HasField("replan")
    )


def test_a_fleet_running_late_starts_its_plans_when_they_arrive(layout):
    """Cycles 0.8 s apart, plans arriving as late: started ``lead_ms`` (0.1 s) after the
    cycle's states, a standing robot set off 0.7 s late, past ``delay_replan_ms``, and was
    planned again, as late; started after the gap between cycles, it is on time."""
    fixed = _replans_with_a_slow_fleet(layout, RealTime(budget_s=None, max_lead_ms=0), 8)
    assert fixed.fleet.lead_max_ms == fixed.fleet.config.lead_ms == 100
    assert _delay_replans(fixed) >= 4
    adaptive = _replans_with_a_slow_fleet(layout, RealTime(budget_s=None), 8)
    assert adaptive.fleet.lead_ms == adaptive.fleet.lead_max_ms == 800
    assert _delay_replans(adaptive) == 0
    assert adaptive.world.counters.robot_deliveries >= fixed.world.counters.robot_deliveries


def test_the_lead_follows_the_gaps_between_cycles_within_its_bound(layout):
    """In real time the lead is the longest of the last gaps between cycles (not under
    ``lead_ms``, not over ``max_lead_ms``); a simulator started again starts it afresh;
    lockstep always has ``lead_ms``."""
    fleet = FleetManager(layout)
    real_time = RealTime(budget_s=None, max_lead_ms=1_500)
    for now in (1_000, 1_100, 1_200):
        fleet.step(now, real_time)
    assert fleet.lead_ms == 100
    fleet.step(1_700, real_time)
    assert (fleet.lead_ms, fleet._commit_ms) == (500, 1_000)
    fleet.step(4_700, real_time)
    assert (fleet.lead_ms, fleet._commit_ms) == (1_500, 1_500), "bounded; commit raised"
    for k in range(1, LEAD_CYCLES + 1):
        fleet.step(4_700 + 100 * k, real_time)
    assert fleet.lead_ms == 100, "the long gaps have left the window"
    fleet.step(200, real_time)
    fleet.step(300, real_time)
    assert fleet.lead_ms == 100
    fleet.step(900, None)
    assert (fleet.lead_ms, fleet._commit_ms, fleet.lead_max_ms) == (100, 0, 1_500)


def test_a_robot_standing_while_late_is_planned_from_where_it_stands(layout):
    """Kept steps are for robots driving their plan: one standing late (held by a worker, an
    obstacle, or its simulator's stop at the end of its reservations) would be given steps
    already past, and be late again as soon as the plan came."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R0{i + 10}") for i in range(4)]
    real_time = RealTime(budget_s=None, commit_ms=1000)
    run = Run(layout, few_robots(orders), real_time=real_time)
    driving = None
    while driving is None and run.world.t_ms < 60_000:
        run.until(run.world.t_ms + 100)
        for view in run.fleet._robots():
            moving = view.motion == pb.MOTION_STATE_MOVING and not is_lane(view.resource)
            if moving and run.fleet._committed(view, None):
                driving = view
                break
    assert driving is not None, "a robot driving its plan keeps steps of it"
    driving.delay_ms, driving.motion = 1500, pb.MOTION_STATE_BLOCKED
    assert run.fleet._committed(driving, None) == ()


def test_a_robot_driving_later_than_the_simulator_lets_it_is_planned_from_the_node_ahead(
    layout,
):
    """Past ``late_stop_ms`` the simulator stops a robot at the node ahead: its plan keeps
    only the lane it is on, and starts from that node, left once the plan has come. Kept as
    if it drove on, it had stood at that node while the plan was on its way, and was late
    again when it came."""
    orders = [OrderSpec(at_s=0.5 + i, id=f"o{i}", rack=f"R0{i + 10}") for i in range(4)]
    real_time = RealTime(budget_s=None, commit_ms=1000)
    run = Run(layout, few_robots(orders), real_time=real_time)
    fleet, driving = run.fleet, None
    while driving is None and run.world.t_ms < 60_000:
        run.until(run.world.t_ms + 100)
        for view in fleet._robots():
            on_lane = view.motion == pb.MOTION_STATE_MOVING and is_lane(view.resource)
            if on_lane and len(fleet._committed(view, fleet._heading_to(view))) > 1:
                driving = view
                break
    assert driving is not None, "a robot driving along a lane keeps steps of its plan"
    driving.delay_ms = real_time.late_stop_ms + 100
    ahead = fleet._heading_to(driving)
    kept = fleet._committed(driving, ahead)
    assert [s.resource for s in kept] == [driving.resource]
    request = fleet._request(driving, fleet.jobs.get(driving.job))
    assert request is not None
    assert (request.start, request.heading_to, request.prefix) == (ahead, None, kept)
    assert request.start_ms == kept[-1].exit_ms
    assert request.depart_ms == fleet.now_ms + fleet.lead_ms
    driving.delay_ms = 0
    assert len(fleet._committed(driving, ahead)) > 1, "on time it is kept beyond the node"


def _two_idle_robots(layout) -> tuple[FleetManager, RobotView, RobotView]:
    run = Run(layout, few_robots([], robots=2))
    run.until(2_000)
    fleet = run.fleet
    first, second = (fleet.robots[r] for r in sorted(fleet.robots))
    return fleet, first, second


def test_an_idle_robot_on_its_charger_stays_there_around_a_workers_windows(layout):
    """A worker's windows cover the charger an idle robot stands on (its safety region
    reaches the chargers beside the aisle it walks): the robot stays home, idle, its place
    held (a worker's windows do not bind where a robot is). Before, the search for a plan
    that stays found the charger "not free", and the robot was marked failed, given no work
    until a retry found the worker gone."""
    fleet, first, second = _two_idle_robots(layout)
    home, now = first.resource, fleet.now_ms
    assert home in fleet._charger_nodes and first.mode == "idle"
    window = pb.PlanStep(resource=home, enter_ms=now + 2_000, exit_ms=now + 6_000)
    blocked = fleet.searches["blocked"]
    assert first.id in fleet.set_human_windows("h1", [window])
    assert (first.mode, first.plan_id, first.goal) == ("idle", "", home)
    assert fleet.searches["blocked"] == blocked, "nothing searched"
    assert fleet.robot_counts()["failed_robots"] == 0
    (step,) = fleet.table.plans[first.id].steps
    assert (step.resource, step.enter_ms) == (home, now)
    assert step.exit_ms >= now + 6_000, "where a robot is, is a fact: held across the window"
    out = fleet.flush()
    assert not [p for p in out.plans if p.robot_id == first.id]
    assert not [c for c in out.commands if c.robot_id == first.id], "it stands: no stop"
    assert second.mode == "idle"


def _through(fleet: FleetManager, robot: RobotView, place: str, after_ms: int) -> None:
    """Give ``robot`` a plan that holds ``place`` for half a second, ``after_ms`` from now."""
    start = fleet.now_ms + after_ms
    fleet.table.release(robot.id)
    fleet.table.reserve(fleet._place_plan(robot.id, place, start, start + 500, frozenset()))


def _holds_only_for(fleet, first: RobotView, second: RobotView, hold: int, stand) -> None:
    """``stand()`` makes ``first`` hold its place for ``hold`` ms: a robot due through the
    place after the hold keeps its plan, one due within it is planned around it."""
    place, now = first.resource, fleet.now_ms
    fleet.table.release(first.id)  # (its plan, whatever it was, is given up)
    _through(fleet, second, place, hold + 2_000)
    later = fleet.table.plans[second.id]
    stand()
    assert fleet.table.plans[second.id] is later, "due after the hold: left as it was"
    (step,) = fleet.table.plans[first.id].steps
    assert (step.resource, step.enter_ms, step.exit_ms) == (place, now, now + hold)
    fleet.table.release(first.id)
    _through(fleet, second, place, hold // 2)
    sooner = fleet.table.plans[second.id]
    stand()
    assert fleet.table.plans.get(second.id) is not sooner, "due within it: planned around it"
    assert fleet.table.timelines.is_free(place, now, now + hold, ignore={first.id})


def test_a_late_robot_stands_firm_only_until_it_is_planned_again(layout):
    """A robot standing firm to be planned again at once holds its place ``late_hold_ms``,
    not ``park_ms``: only the robots due through the place meanwhile are planned around it.
    Held for the park, every robot due there in the next minute was, though the late robot
    leaves as soon as its new plan comes (their due times spread evenly over the minute)."""
    fleet, first, second = _two_idle_robots(layout)
    hold = fleet.config.late_hold_ms
    assert hold < fleet.config.park_ms
    _holds_only_for(
        fleet, first, second, hold, lambda: fleet._stand_firm(first, pb.REPLAN_CAUSE_DELAY, hold)
    )


def test_a_failed_robot_holds_its_place_until_its_retry_not_for_the_park(layout):
    """A robot no plan was found for holds its place ``failed_hold_ms``, not ``park_ms``:
    only the robots due through the place meanwhile are planned around it. Held for the
    park, every robot due there in the next minute was, though the failed robot is tried
    again after ``retry_ms`` and mostly leaves then."""
    fleet, first, second = _two_idle_robots(layout)
    hold = fleet.config.failed_hold_ms
    assert fleet.config.retry_ms < hold < fleet.config.park_ms

    def fail() -> None:
        fleet._failed(first, "no route in the free time windows", "somewhere")
        assert first.mode == "failed"

    _holds_only_for(fleet, first, second, hold, fail)


def test_a_failed_robot_keeps_its_place_for_as_long_as_it_stands_failed(layout):
    """A failed robot whose retries wait (here: never due) stands where it is: its place is
    extended as a goal's, past ``failed_hold_ms`` and past ``park_ms``, so nobody is
    planned into it."""
    config = FleetConfig(retry_ms=10**9)
    run = Run(layout, few_robots([], robots=2), FleetManager(layout, config))
    run.until(2_000)
    fleet = run.fleet
    robot = fleet.robots[sorted(fleet.robots)[0]]
    fleet._failed(robot, "no route in the free time windows", "somewhere")
    run.until(run.world.t_ms + fleet.config.park_ms + 10_000)
    assert robot.mode == "failed"
    now = fleet.now_ms
    assert not fleet.table.timelines.is_free(robot.resource, now, now + 6_000, set())


def _waiting_on_a_plan(fleet: FleetManager, robot: RobotView, wait_ms: int) -> Plan:
    """Send ``robot`` a plan that waits ``wait_ms`` where it stands, then drives to a
    neighbouring node and holds it; the robot reports it is waiting on it."""
    home, now = robot.resource, fleet.now_ms
    lane, (a, b) = next((lane, e) for lane, e in sorted(fleet.graph.ends.items()) if home in e)
    there = b if a == home else a
    leave = now + wait_ms
    steps = (
        Step(home, now - 1_000, leave, pb.STEP_ACTION_HOLD),
        Step(lane, leave, leave + 2_000),
        Step(there, leave + 2_000, leave + 20_000, pb.STEP_ACTION_HOLD),
    )
    request = fleet._place_plan(robot.id, home, now, now + 1, frozenset()).request
    request = dataclasses.replace(request, goal=there)
    plan = Plan(robot.id, steps, leave + 2_000, now - 1_000, FreeOptimum.known(0), 0, request)
    fleet.table.release(robot.id)
    fleet.table.reserve(plan)
    fleet._send(robot, plan, pb.REPLAN_CAUSE_NEW_JOB, "", 0, None)
    fleet.flush()
    robot.sim_plan_id, robot.motion, robot.mode = robot.plan_id, pb.MOTION_STATE_WAITING, "free"
    return plan


def test_a_robot_held_while_it_waited_is_released_onto_the_rest_of_its_plan(layout):
    """Interrupted while it waited on a node, a robot is released onto the rest of the
    plan it waited on, from where it stands: no search, the same steps from the node on."""
    fleet, first, _second = _two_idle_robots(layout)
    plan = _waiting_on_a_plan(fleet, first, 20_000)
    fleet.interrupt([first.id], False, "a worker")
    first.motion = pb.MOTION_STATE_STOPPED  # the interruption reached it
    fleet.now_ms += 2_000
    searches = sum(fleet.searches.values())
    assert fleet.replan_robots([first.id], False, pb.REPLAN_CAUSE_HUMAN_PLAN) == ([first.id], [])
    assert sum(fleet.searches.values()) == searches, "no search"
    assert fleet.resumed_plans == 1 and not first.held
    held = fleet.table.plans[first.id]
    start = fleet.now_ms + fleet.lead_ms
    assert held.steps[0] == dataclasses.replace(plan.steps[0], enter_ms=start)
    assert held.steps[1:] == plan.steps[1:]
    (sent,) = fleet.flush().plans
    assert sent.plan_id == first.plan_id
    assert [(s.resource, s.enter_ms) for s in sent.steps] == [
        (s.resource, s.enter_ms) for s in held.steps
    ]


def test_a_released_robot_whose_plan_meets_the_workers_windows_is_planned_again(layout):
    """The rest of the plan it waited on crosses the worker's windows (the reason it was
    held), or its wait is over: the released robot is planned again, not resumed."""
    fleet, first, _second = _two_idle_robots(layout)
    plan = _waiting_on_a_plan(fleet, first, 20_000)
    fleet.interrupt([first.id], False, "a worker")
    there = plan.steps[2]
    window = pb.PlanStep(resource=there.resource, enter_ms=there.enter_ms, exit_ms=there.exit_ms)
    fleet.set_human_windows("h1", [window])
    fleet.now_ms += 2_000
    fleet.replan_robots([first.id], False, pb.REPLAN_CAUSE_HUMAN_PLAN)
    assert fleet.resumed_plans == 0
    assert all(s.resource != there.resource for s in fleet.table.plans[first.id].steps)
    fleet, first, _second = _two_idle_robots(layout)
    _waiting_on_a_plan(fleet, first, 3_000)
    fleet.interrupt([first.id], False, "a worker")
    fleet.now_ms += 3_000  # its wait there is over
    fleet.replan_robots([first.id], False, pb.REPLAN_CAUSE_HUMAN_PLAN)
    assert fleet.resumed_plans == 0


def test_robots_that_stop_to_be_planned_again_hold_their_places_briefly(layout, monkeypatch):
    """A robot whose plan is gone (stopped, rejected) is planned again at once, and one in a
    safety stop as soon as the worker has gone: each holds its place ``late_hold_ms``, not
    ``park_ms`` (extended while it still stands so: the next test)."""
    fleet, first, _second = _two_idle_robots(layout)
    parks: list[int | None] = []
    monkeypatch.setattr(fleet, "_park", lambda view, hold_ms=None: parks.append(hold_ms))
    first.plan_id, first.sim_plan_id, first.motion = "lost", "", pb.MOTION_STATE_STOPPED
    first.mode, first.plan_sent_ms = "busy", fleet.now_ms - 10_000
    fleet._progress(first)
    assert (first.mode, parks) == ("interrupted", [fleet.config.late_hold_ms])
    holds: list[tuple[int, int | None]] = []
    monkeypatch.setattr(
        fleet, "_stand_firm", lambda view, cause, hold_ms=None: holds.append((cause, hold_ms))
    )
    first.mode, first.motion = "busy", pb.MOTION_STATE_SAFETY_STOP
    fleet._progress(first)
    assert holds == [(pb.REPLAN_CAUSE_SAFETY_REGION, fleet.config.late_hold_ms)]


def test_a_robot_in_a_long_safety_stop_keeps_its_place(layout):
    """A robot stays in its safety stop past its brief hold and past a park (the worker
    stays close): its place is extended as a goal's for as long, so nobody is planned into
    it (held for the park, it was left unreserved after a minute)."""
    fleet, first, _second = _two_idle_robots(layout)
    first.mode, first.motion, first.goal = "busy", pb.MOTION_STATE_SAFETY_STOP, "elsewhere"
    fleet._progress(first)
    assert first.safety_stopped
    place = first.resource
    for _ in range((fleet.config.park_ms + 20_000) // 1_000):
        fleet.now_ms += 1_000
        fleet._keep_reserved(first)
    now = fleet.now_ms
    assert not fleet.table.timelines.is_free(place, now, now + 6_000, set())


def test_a_late_robot_is_stood_firm_for_the_late_hold(layout, monkeypatch):
    """The delay replan of a stopped late robot stands it firm for ``late_hold_ms``; a
    robot held for a worker, for ``held_hold_ms``."""
    fleet, first, _second = _two_idle_robots(layout)
    holds: list[tuple[int, int | None]] = []
    monkeypatch.setattr(
        fleet, "_stand_firm", lambda view, cause, hold_ms=None: holds.append((cause, hold_ms))
    )
    first.delay_ms, first.motion = 2 * fleet.config.delay_replan_ms, pb.MOTION_STATE_STOPPED
    fleet._progress(first)
    assert holds == [(pb.REPLAN_CAUSE_DELAY, fleet.config.late_hold_ms)]
    holds.clear()
    fleet.interrupt([first.id], False, "worker")
    assert holds == [(pb.REPLAN_CAUSE_HUMAN_PLAN, fleet.config.held_hold_ms)]


def test_a_plan_through_a_place_in_its_holds_last_second_makes_room(layout, caplog):
    """The table checks a hold with its clearance margin: a plan through the place in that
    last second (here 0.2 s after the park ends) is moved too, not left to keep the robot
    standing there unreserved."""
    fleet, first, second = _two_idle_robots(layout)
    place, now, park = first.resource, fleet.now_ms, fleet.config.park_ms
    fleet.table.release(first.id)  # it stands there unreserved (its reservations ran out)
    _through(fleet, second, place, park + 200)
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        fleet._hold_place(first, place)
    (step,) = fleet.table.plans[first.id].steps
    assert (step.resource, step.enter_ms, step.exit_ms) == (place, now, now + park)
    assert all(s.resource != place for s in fleet.table.plans[second.id].steps), "moved"
    assert not [r for r in caplog.records if r.getMessage().startswith("cannot reserve")]


def test_a_place_a_held_robots_plan_passes_later_is_held_until_then(layout, caplog):
    """A held robot's plan (an evasion the human-aware planner asked for) passes the place
    in 20 s: it is not moved, and the robot standing there holds the place until then."""
    fleet, first, second = _two_idle_robots(layout)
    place, now, margin = first.resource, fleet.now_ms, fleet.table.config.margin_ms
    second.held = True
    fleet.table.release(first.id)  # it stands there unreserved (its reservations ran out)
    _through(fleet, second, place, 20_000)
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        fleet._hold_place(first, place)
    (step,) = fleet.table.plans[first.id].steps
    assert (step.resource, step.enter_ms, step.exit_ms) == (place, now, now + 20_000 - margin)
    assert fleet.table.plans[second.id].steps[0].enter_ms == now + 20_000, "not moved"
    (record,) = [r for r in caplog.records if r.getMessage().startswith("cannot reserve")]
    assert record.held_until == str(now + 20_000 - margin)


def test_a_robot_that_can_hold_nothing_gives_up_its_previous_plan(layout, caplog):
    """A held robot's plan takes the place half a second from now: nothing can be held
    there. The robot's previous plan (it stood still, late: its step here is past, the
    rest ahead of it) is not kept: those steps will not be driven, and kept they took other
    robots' places."""
    fleet, first, second = _two_idle_robots(layout)
    place, now = first.resource, fleet.now_ms
    conflicts = fleet.graph.conflicts
    far = next(
        n
        for n in sorted(fleet.layout.nodes)
        if n not in (place, second.resource) and place not in conflicts[n] and n != place
    )
    fleet.table.release(first.id)
    request = fleet._place_plan(first.id, place, now - 3000, now - 1500, frozenset()).request
    steps = (
        Step(place, now - 3000, now - 1500, pb.STEP_ACTION_MOVE),
        Step(far, now + 20_000, now + 20_500, pb.STEP_ACTION_HOLD),
    )
    fleet.table.reserve(
        Plan(first.id, steps, now + 20_000, now - 3000, FreeOptimum.known(0), 0, request)
    )
    second.held = True
    _through(fleet, second, place, 500)
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        fleet._hold_place(first, place)
    assert first.id not in fleet.table.plans
    assert fleet.table.timelines.is_free(far, now + 20_000, now + 20_500, set())
    assert fleet.table.plans[second.id].steps[0].enter_ms == now + 500, "not moved"
    (record,) = [r for r in caplog.records if r.getMessage().startswith("cannot reserve")]
    assert record.held_until == ""


def test_a_place_held_by_a_held_robot_is_not_taken_and_the_log_says_by_whom(layout, caplog):
    """A robot reported where a held robot's reservation is: the held robot keeps it (only
    the human-aware planner moves it), and the warning names who holds the place."""
    run = Run(layout, few_robots([], robots=2))
    run.until(2_000)
    fleet = run.fleet
    first, second = (fleet.robots[r] for r in sorted(fleet.robots))
    second.held = True
    place = second.resource
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        fleet._hold_place(first, place)
    assert fleet.table.plans[second.id].steps[0].resource == place, "the held robot keeps it"
    (record,) = [
        r for r in caplog.records if r.getMessage() == "cannot reserve where a robot stands"
    ]
    assert any(h.startswith(f"{second.id} physical") and "held=True" in h for h in record.taken_by)


def test_robots_interrupted_together_hold_their_places_whatever_the_others_drove(layout, caplog):
    """One request interrupts two robots; the second one's plan passes the first one's
    place within the hold. Marked held with the others before standing, it kept that plan while
    the first one's place was held, which was then held only until then (in a 900 s run
    at 800 robots, each of the 86 places that could not be reserved was taken by robots
    marked held, standing elsewhere)."""
    fleet, first, second = _two_idle_robots(layout)
    place, now, hold = first.resource, fleet.now_ms, fleet.config.held_hold_ms
    fleet.table.release(first.id)  # it was driving; its plan had passed here
    _through(fleet, second, place, hold - 2_000)
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        fleet.interrupt([first.id, second.id], False, "a worker")
    (step,) = fleet.table.plans[first.id].steps
    assert (step.resource, step.enter_ms, step.exit_ms) == (place, now, now + hold)
    (step,) = fleet.table.plans[second.id].steps
    assert (step.resource, step.enter_ms) == (second.resource, now)
    assert not [r for r in caplog.records if r.getMessage().startswith("cannot reserve")]


def test_a_robot_held_for_a_worker_longer_than_a_park_keeps_its_place_reserved(layout):
    """A held robot waits for the human-aware planner, however long (its hold made to
    outlast ``park_ms`` here): the place it stands on stays reserved past ``park_ms``
    (others would be planned into it)."""
    park_ms = FleetConfig().park_ms
    config = FleetConfig(held_release_ms=park_ms + 60_000)
    run = Run(layout, few_robots([], robots=2), FleetManager(layout, config))
    run.until(2_000)
    fleet = run.fleet
    robot = fleet.robots[sorted(fleet.robots)[0]]
    fleet.interrupt([robot.id], False, "a worker")
    run.until(run.world.t_ms + fleet.config.park_ms + 10_000)
    assert robot.held
    now = fleet.now_ms
    assert not fleet.table.timelines.is_free(robot.resource, now, now + 30_000, set())


def test_a_busy_robot_at_the_end_of_a_plan_not_to_its_jobs_goal_is_planned_on(layout, caplog):
    """A robot fetching a rack is sent a few nodes away (as an evasion sends it to a
    refuge) but is not marked evading: at that goal, nothing else would plan it. The
    watchdog does (``RESTART``), and the order goes on."""
    orders = [OrderSpec(at_s=0.5, id="o1", rack="R010")]
    run = Run(layout, few_robots(orders, robots=1))
    run.until(2_000)
    fleet = run.fleet
    (view,) = fleet.robots.values()
    job = fleet.jobs[view.job]
    assert job.phase == Phase.FETCH and view.resource != fleet.rack_node[job.rack]
    request = fleet._request(view, job)
    assert request is not None
    robot = run.world.robots[view.id]
    nodes = fleet.layout.nodes
    refuge = sorted(
        (n for n in nodes if n not in (*request.start.split("|"), fleet.rack_node[job.rack])),
        key=lambda n: (nodes[n].x - robot.x) ** 2 + (nodes[n].y - robot.y) ** 2,
    )[3]
    plan = fleet.table.submit(
        fleet._refuge_request(request, refuge), now_ms=fleet.now_ms, repair=False
    )
    fleet._send(view, plan, pb.REPLAN_CAUSE_EVASION, f"out of the way, to {refuge}", 0, job)
    with caplog.at_level("WARNING", logger="aisle.fleet"):
        run.until(run.world.t_ms + 120_000)
    assert [r for r in caplog.records if r.getMessage().startswith("robot at the end of a plan")]
    restarts = [
        e.replan.detail
        for e in run.fleet_events
        if e.WhichOneof("kind") == "replan" and e.replan.cause == pb.REPLAN_CAUSE_RESTART
    ]
    assert restarts == ["at a goal not its job's"]
    assert S.ORDER_STATUS_CODE_DELIVERING in run.codes("o1"), "it fetched its rack"

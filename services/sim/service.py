"""The ``sim`` service: the pure :class:`World` on the bus, with its clock and recorder.

Per cycle, in this order (the order is what makes lockstep runs reproducible):

1. publish the world's states and the events of the last cycle, then ClockTick *k*;
2. lockstep: wait until every registered participant acknowledged *k* (re-sending *k* every
   second); real time: sleep until the cycle's wall-clock deadline;
3. apply every plan, robot command and human instruction received, grouped (each robot's
   plans and commands together, every other key on its own: :func:`input_order`) and in
   arrival order within a group;
4. step the world by one period, ``steps_per_tick`` times (default once).

``steps_per_tick`` separates the control rate from the physics: the world (motion, safety
stops, encounters, collisions, the record) always advances by ``period_ms``, but the other
services see robot states and a tick, and act, every ``steps_per_tick`` periods. The
workers' states still go out after every step, so that intention recognition samples them
at the world's period (its deviation rule counts those samples). Every tick costs
each service a round of messages and work, so 2 (a 5 Hz control loop over 10 Hz physics)
cost a quarter less CPU than 1 in the experiment's runs; ``aisle experiment`` uses it (see
its ``--steps-per-tick``).
Tick numbers count ticks (0, 1, 2 ...), not world steps; a tick's ``period_ms`` is the time
between two ticks.

In lockstep the states and events of tick *k* travel inside tick *k* (see ``ClockTick``;
:meth:`services.common.clock.LockstepParticipant.next_tick` hands them over as inputs), and
every other publication uses the reliable, blocking, high-priority profile, so a participant
has the orders and assignments released before tick *k* by the time tick *k* arrives.
Robots stop where they are when the last ``fleet`` liveliness token disappears (fail safe).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from google.protobuf.json_format import MessageToDict
from pydantic import Field

from services.common.bus import BusInputs, Inbox, QoS, Received
from services.common.heap import tune_collector
from services.common.keys import Keys
from services.common.layout import Layout, load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import ServiceContext, service_context
from services.common.settings import ServiceSettings
from services.sim.scenario import Scenario, generate_scenario, load_scenario
from services.sim.world import SimConfig, StepOutput, World


class SimSettings(ServiceSettings):
    """Settings of the simulator (env prefix ``AISLE_``)."""

    scenario: str | None = Field(None, description="scenario file; default: generated")
    layout: str = Field("default", description="layout for a generated scenario")
    clock: Literal["lockstep", "realtime"] = "realtime"
    speed: float = Field(1.0, gt=0, description="real-time clock: sim seconds per wall second")
    duration_s: float | None = Field(None, gt=0, description="stop after this much sim time")
    seed: int = 0
    robots: int = Field(20, ge=0, description="robots of a generated scenario")
    humans: int = Field(1, ge=0, description="workers of a generated scenario")
    period_ms: int = Field(100, gt=0, description="world step in sim milliseconds")
    steps_per_tick: int = Field(
        1, ge=1, le=100, description="world steps per clock tick (the control period)"
    )
    record: str | None = Field(None, description="write every cycle to this JSONL file")
    record_plans: bool = Field(
        False, description="also record every plan applied (large; for finding why robots met)"
    )
    human_plans: Literal["self", "hap"] = "self"
    late_stop_ms: int = Field(
        800,
        ge=0,
        description="a robot this late on its plan stops at the next node until replanned (0: off)",
    )
    wait_for: list[str] = Field(
        default_factory=list, description="lockstep participants to wait for before tick 0"
    )
    wait_timeout_s: float = 60.0


def bus_inputs(keys: Keys) -> BusInputs:
    """What the simulator takes from the bus: one subscriber for every input (see
    :class:`SimLoop`) and its world-state queryable."""
    return BusInputs(
        service="sim",
        subscribes=(
            (keys.plan(), pb.TimedPlan),
            (keys.robot_command(), pb.RobotCommand),
            (keys.human_instruction(), pb.HumanInstruction),
            (keys.human_assignment(), pb.HumanAssignment),  # from the gateway
            (keys.clock_ack(), pb.TickAck),
            (keys.events("human_replan"), pb.Event),
            (keys.events("replan"), pb.Event),
            (keys.hir(), pb.HirReport),
        ),
        serves=((keys.rpc("world_state"), None),),
    )


def build_world(settings: SimSettings) -> tuple[World, Scenario, Layout]:
    """The world a settings object describes (scenario file, or generated from the seed)."""
    if settings.scenario:
        scenario, layout = load_scenario(settings.scenario)
    else:
        layout = load_layout(settings.layout)
        duration = settings.duration_s or 24 * 3600.0
        scenario = generate_scenario(
            layout,
            settings.seed,
            robots=settings.robots,
            humans=settings.humans,
            duration_s=duration,
            assignments_per_human=max(30, int(duration / 20)),
            layout_ref=settings.layout,
        )
    config = SimConfig(
        period_ms=settings.period_ms,
        human_plans=settings.human_plans,
        late_stop_ms=settings.late_stop_ms,
    )
    return World(layout, scenario, config), scenario, layout


class Recorder:
    """Writes a run as JSON lines: a header, one line per cycle, the final counters.

    Floats are rounded to millimetres and keys sorted, so identical runs give identical
    bytes. The record is the simulator's own truth: it includes each worker's ``deviating``
    flag and deviation target, which never go on the bus.
    """

    def __init__(
        self,
        path: str | Path,
        world: World,
        scenario: Scenario,
        clock: str,
        steps_per_tick: int = 1,
    ) -> None:
        self.file = Path(path).open("w")  # noqa: SIM115 - closed in close()
        self.world = world
        self._write(
            {
                "kind": "header",
                "scenario": scenario.name,
                "seed": scenario.seed,
                "layout": scenario.layout,
                "period_ms": world.config.period_ms,
                "steps_per_tick": steps_per_tick,
                "clock": clock,
                "robots": sorted(world.robots),
                "humans": sorted(world.humans),
            }
        )

    def _write(self, data: dict[str, object]) -> None:
        self.file.write(json.dumps(data, sort_keys=True, separators=(",", ":")) + "\n")

    def cycle(
        self,
        events: list[pb.Event],
        hir: Sequence[pb.HirReport] = (),
        plans: Sequence[pb.TimedPlan] = (),
    ) -> None:
        """Record the world as it is after a cycle, with that cycle's events (the simulator's
        and other services' replans), the HIR reports it received and (with
        ``record_plans``) the plans it applied, each as ``[robot, plan, job, [[resource,
        enter_ms, exit_ms, action], ...]]``."""
        world = self.world
        # Millimetres; + 0.0 turns -0.0 into 0.0.
        self._write(
            {
                "kind": "cycle",
                "t": world.t_ms,
                "robots": [
                    [
                        r.id,
                        round(r.x, 3) + 0.0,
                        round(r.y, 3) + 0.0,
                        round(r.heading, 3) + 0.0,
                        r.motion,
                        r.resource,
                        r.carried_rack,
                        r.plan_id,
                    ]
                    for r in world.robots.values()
                ],
                "humans": [
                    [
                        h.id,
                        round(h.x, 3) + 0.0,
                        round(h.y, 3) + 0.0,
                        h.activity,
                        h.deviating,
                        h.deviation_target if h.deviating else "",
                        h.plan_id,
                    ]
                    for h in world.humans.values()
                ],
                "events": [MessageToDict(e, preserving_proto_field_name=True) for e in events],
                **(
                    {"hir": [MessageToDict(r, preserving_proto_field_name=True) for r in hir]}
                    if hir
                    else {}
                ),
                **({"plans": [_plan_row(p) for p in plans]} if plans else {}),
            }
        )

    def close(self) -> None:
        """Write the final counters and close the file."""
        counters = self.world.counter_values()
        self._write({"kind": "end", "t": self.world.t_ms, "counters": counters})
        self.file.close()


def input_order(item: Received) -> str:
    """The group an input is applied in: sorted by group, and in arrival order within one.

    A robot's plans and commands form one group (they come from the fleet manager's one
    session, in the order it decided them: a stop sent after a plan in the same cycle must
    win, and a plan sent after a stop too); every other input is grouped by its key (each
    key has one publisher). Sorting by group makes the order independent of how messages of
    different publishers interleaved on the way.
    """
    message = item.message
    if isinstance(message, (pb.TimedPlan, pb.RobotCommand)):
        return f"robot/{message.robot_id}"
    return item.key


def _plan_row(plan: pb.TimedPlan) -> list[object]:
    steps = [[s.resource, s.enter_ms, s.exit_ms, s.action] for s in plan.steps]
    return [plan.robot_id, plan.plan_id, plan.job_id, steps]


class _Participants:
    """Who takes part in the lockstep clock (their liveliness tokens), thread-safe."""

    def __init__(self, wake: Inbox[Received]) -> None:
        self._lock = threading.Lock()
        self._names: set[str] = set()
        self._wake = wake

    def on_token(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        with self._lock:
            (self._names.add if alive else self._names.discard)(name)
        self._wake.put(Received(key, pb.TickAck(tick=_MEMBERSHIP_CHANGED)))

    def names(self) -> set[str]:
        with self._lock:
            return set(self._names)


_MEMBERSHIP_CHANGED = 2**64 - 1  # a pseudo acknowledgement that wakes the waiting loop


def run_sim(settings: SimSettings) -> int:
    """Run the simulator service until the duration is reached or it is stopped."""
    with service_context("sim", settings) as ctx:
        world, scenario, _layout = build_world(settings)
        # The layout and world are long-lived: keep them out of the cyclic collector's full
        # passes, which otherwise cost 100+ ms cycles on large maps (services.common.heap).
        frozen = tune_collector()
        ctx.log.info(
            "world ready",
            extra={
                "scenario": scenario.name,
                "robots": len(world.robots),
                "humans": len(world.humans),
                "clock": settings.clock,
                "period_ms": settings.period_ms,
                "steps_per_tick": settings.steps_per_tick,
                "frozen_objects": frozen,
            },
        )
        return SimLoop(ctx, settings, world, scenario).run()


class SimLoop:
    """The cycle loop of the sim service (see the module docstring)."""

    def __init__(
        self, ctx: ServiceContext, settings: SimSettings, world: World, scenario: Scenario
    ) -> None:
        self.ctx, self.settings, self.world, self.scenario = ctx, settings, world, scenario
        self.keys = ctx.keys
        self.lockstep = settings.clock == "lockstep"
        self.inbox: Inbox[Received] = Inbox(maxlen=100_000)
        self.participants = _Participants(self.inbox)
        self.foreign_events: list[pb.Event] = []  # other services' events, for the record
        self.hir_reports: list[pb.HirReport] = []  # for the record: detection delay, accuracy
        self.applied_plans: list[pb.TimedPlan] = []  # for the record, with record_plans
        self.pending: list[Received] = []  # inputs received while waiting for acknowledgements
        self.acks: dict[int, set[str]] = {}
        self.fleets: set[str] = set()
        self.fleet_lost = False
        self.haps: set[str] = set()
        self.hap_lost = False
        self._fleet_lock = threading.Lock()
        # The world changes only under this lock (inputs and step); the world_state queryable
        # builds its snapshot under it, on demand: a full snapshot (every rack) per cycle
        # cost more than the rest of the cycle on large layouts.
        self._world_lock = threading.Lock()
        self._sent = -1  # the number of the last clock tick sent
        self._step_humans: list[pb.HumanStates] = []  # lockstep: between ticks, for the next
        # Real-time clock health: a cycle overruns when its work (publishing, inputs, the
        # step) ends after the next cycle's wall-clock deadline.
        self.cycles = self.overruns = self.resyncs = 0
        self.max_late_s = 0.0
        self.state_qos, self.event_qos = QoS.STREAM, QoS.EVENT  # real time (lockstep: in ticks)
        self.recorder = (
            Recorder(settings.record, world, scenario, settings.clock, settings.steps_per_tick)
            if settings.record
            else None
        )
        bus, keys = ctx.bus, self.keys
        # One subscriber for every input, so that a participant's plans are always handled
        # before the acknowledgement it sent after them (see Bus.subscribe_routes).
        inputs = bus_inputs(keys)
        bus.subscribe_routes(inputs.subscribes, self.inbox.put, remote_only=True)
        bus.watch_alive(keys.clock_participant(), self.participants.on_token)
        bus.watch_alive(keys.alive("fleet"), self._on_fleet)
        bus.watch_alive(keys.alive("hap"), self._on_hap)
        ((world_rpc, _none),) = inputs.serves
        bus.serve(world_rpc, lambda _params: self.world_snapshot())
        ctx.health_counters = self._health

    def _health(self) -> dict[str, int]:
        return {
            "tick": max(self._sent, 0),
            "cycles": self.cycles,
            "cycle_overruns": self.overruns,
            "cycle_max_late_ms": int(self.max_late_s * 1000),
            "cycle_resyncs": self.resyncs,
            **self.world.counter_values(),
        }

    def world_snapshot(self) -> pb.WorldSnapshot:
        """The whole world as it is between two steps (answers ``@rpc/world_state``)."""
        with self._world_lock:
            return self.world.snapshot()

    def _on_fleet(self, key: str, alive: bool) -> None:
        self.ctx.log.info("fleet manager " + ("up" if alive else "gone"), extra={"key": key})
        with self._fleet_lock:
            if alive:
                self.fleets.add(key)
                self.fleet_lost = False
            else:
                self.fleets.discard(key)
                if not self.fleets:
                    self.fleet_lost = True

    def _on_hap(self, key: str, alive: bool) -> None:
        self.ctx.log.info("human-aware planner " + ("up" if alive else "gone"), extra={"key": key})
        with self._fleet_lock:
            if alive:
                self.haps.add(key)
                self.hap_lost = False
            else:
                self.haps.discard(key)
                self.hap_lost = not self.haps

    def run(self) -> int:
        """Cycle until the scenario's (or the configured) duration; returns an exit code."""
        settings, world = self.settings, self.world
        duration_ms = int((settings.duration_s or self.scenario.duration_s) * 1000)
        if self.lockstep and settings.wait_for:
            self._wait_for_participants(settings.wait_for, settings.wait_timeout_s)
        tick_ms = settings.period_ms * settings.steps_per_tick
        period_wall = tick_ms / 1000.0 / settings.speed
        next_deadline = time.monotonic()
        last_progress = time.monotonic()
        events: list[pb.Event] = []
        try:
            while world.t_ms < duration_ms and not self.ctx.stopping.is_set():
                tick = self._publish(events, tick_ms)
                if self.lockstep:
                    self._await_acks(tick)
                else:
                    next_deadline += period_wall
                    delay = next_deadline - time.monotonic()
                    self.cycles += 1
                    if delay > 0:
                        time.sleep(delay)
                    else:
                        self.overruns += 1
                        self.max_late_s = max(self.max_late_s, -delay)
                        if delay < -1.0:
                            self.resyncs += 1
                            next_deadline = time.monotonic()  # do not catch up forever
                with self._world_lock:
                    self._apply_inputs()
                events = []
                for step in range(settings.steps_per_tick):
                    with self._world_lock:
                        out = world.step()
                    events.extend(out.events)
                    self._publish_step(out)
                    if world.t_ms >= duration_ms:
                        break
                    if step < settings.steps_per_tick - 1:
                        # The workers' positions at every step, not only at ticks: intention
                        # recognition's deviation rule counts cycles of the world's period.
                        if self.lockstep:
                            self._step_humans.append(world.human_states())
                        else:
                            self.ctx.bus.publish(
                                self.keys.human_states(), world.human_states(), self.state_qos
                            )
                if time.monotonic() - last_progress > 10.0:
                    last_progress = time.monotonic()
                    self.ctx.log.info(
                        "progress",
                        extra={
                            "sim_s": world.t_ms / 1000,
                            "of_s": duration_ms / 1000,
                            "robot_deliveries": world.counters.robot_deliveries,
                            "human_deliveries": world.counters.human_deliveries,
                            "encounters": world.counters.encounters,
                            "collisions": world.counters.collisions,
                        },
                    )
            self._publish(events, tick_ms)  # the last states and events (nobody waits)
        finally:
            if self.recorder:
                self.recorder.close()
        self.ctx.log.info(
            "finished",
            extra={
                "sim_s": world.t_ms / 1000,
                **world.counter_values(),
            },
        )
        return 0

    def _publish_step(self, out: StepOutput) -> None:
        """What one world step released at once (orders, assignments) and its record line."""
        for order in out.orders:
            self.ctx.bus.publish(self.keys.orders_new(), order, QoS.COMMAND)
        for assignment in out.assignments:
            self.ctx.bus.publish(
                self.keys.human_assignment(assignment.human_id), assignment, QoS.COMMAND
            )
        if self.recorder:
            self.recorder.cycle(
                [*out.events, *self.foreign_events], self.hir_reports, self.applied_plans
            )
        self.foreign_events, self.hir_reports, self.applied_plans = [], [], []

    def _publish(self, events: list[pb.Event], tick_ms: int) -> pb.ClockTick:
        """Publish the world's states, the events since the last tick and the next tick
        (returned): in lockstep all in the tick, in real time each on its own key."""
        bus, keys, world = self.ctx.bus, self.keys, self.world
        world.counters.bus_rejects = bus.stats.get("rejected")
        tick = pb.ClockTick(
            tick=self._sent + 1, sim_ms=world.t_ms, period_ms=tick_ms, lockstep=self.lockstep
        )
        if self.lockstep:
            tick.robot_states.CopyFrom(world.robot_states())
            tick.human_states.extend([*self._step_humans, world.human_states()])
            tick.events.extend(events)
        else:
            bus.publish(keys.robot_states(), world.robot_states(), self.state_qos)
            bus.publish(keys.human_states(), world.human_states(), self.state_qos)
            for event in events:
                bus.publish(
                    keys.events(event.WhichOneof("kind") or "unknown"), event, self.event_qos
                )
        self._step_humans = []
        bus.publish(keys.clock_tick(), tick, QoS.COMMAND)
        self._sent = tick.tick
        return tick

    def _apply_inputs(self) -> None:
        world = self.world
        with self._fleet_lock:
            lost, self.fleet_lost = self.fleet_lost, False
            hap_lost, self.hap_lost = self.hap_lost, False
        if lost:
            self.ctx.log.warning("fleet manager gone: every robot stops where it is")
            world.stop_all_robots()
        if hap_lost and self.settings.human_plans == "hap":
            # The workers' screens say so: with nobody planning around them, they stop.
            self.ctx.log.warning("human-aware planner gone: every worker stops")
            world.stop_all_humans("the human-aware planner is gone")
        self._sort_in(self.inbox.drain())
        items, self.pending = self.pending, []
        for item in sorted(items, key=input_order):  # stable: arrival order kept per group
            message = item.message
            if isinstance(message, pb.TimedPlan):
                world.apply_plan(message)
                if self.settings.record_plans:
                    self.applied_plans.append(message)
            elif isinstance(message, pb.RobotCommand):
                world.apply_command(message)
            elif isinstance(message, pb.HumanInstruction):
                world.apply_instruction(message)
            elif isinstance(message, pb.HumanAssignment):
                world.add_assignment(message)  # its own (already known) are ignored
            elif isinstance(message, pb.Event):
                self.foreign_events.append(message)
            elif isinstance(message, pb.HirReport):
                self.hir_reports.append(message)

    def _sort_in(self, items: list[Received]) -> None:
        """Acknowledgements to the ack book, everything else to the pending inputs."""
        for item in items:
            if isinstance(item.message, pb.TickAck):
                if item.message.tick == _MEMBERSHIP_CHANGED or not self.lockstep:
                    continue  # a real-time clock waits for nobody: kept, they would pile up
                if item.message.tick > self._sent:
                    # Nobody can acknowledge a tick not yet sent: kept, it would stay forever.
                    self.ctx.bus.stats.reject("future_ack")
                    continue
                self.acks.setdefault(item.message.tick, set()).add(item.message.participant)
            else:
                self.pending.append(item)

    def _missing(self, tick: int) -> set[str]:
        return self.participants.names() - self.acks.get(tick, set())

    def _await_acks(self, tick: pb.ClockTick) -> None:
        last_send = time.monotonic()
        while not self.ctx.stopping.is_set():
            self._sort_in(self.inbox.drain())
            missing = self._missing(tick.tick)
            if not missing:
                self.acks = {k: v for k, v in self.acks.items() if k > tick.tick}
                return
            item = self.inbox.get(timeout=0.2)
            if item is not None:
                self._sort_in([item])
            if time.monotonic() - last_send > 1.0 and self._missing(tick.tick):
                last_send = time.monotonic()
                self.ctx.log.debug(
                    "re-sending tick", extra={"tick": tick.tick, "waiting_for": sorted(missing)}
                )
                self.ctx.bus.publish(self.keys.clock_tick(), tick, QoS.COMMAND)

    def _wait_for_participants(self, names: list[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(names) <= self.participants.names():
            if time.monotonic() > deadline:
                missing = sorted(set(names) - self.participants.names())
                raise SystemExit(f"sim: lockstep participants never came: {missing}")
            item = self.inbox.get(timeout=0.2)
            if item is not None:
                self._sort_in([item])
        self.ctx.log.info("all participants registered", extra={"participants": sorted(names)})

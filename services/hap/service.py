"""The ``hap`` service: the :class:`HumanAwarePlanner` on the bus.

It takes part in the simulator's clock as ``hap``. Each tick it takes the worker and robot
states, new assignments and HIR reports published before the tick, runs one planner cycle
(which asks the fleet manager over ``@rpc/fleet``, request/reply with a timeout), publishes
the workers' instructions and its ``human_replan`` events, then acknowledges the tick.

Without ``hir`` (in ``shir`` / ``phir`` mode): ``hap`` watches the liveliness tokens of
``hir``; while none is alive it plans as in ``nhir`` (reports cannot come) and says so with an
``alert`` event (``ServiceAlert``, on ``events/alert``; the gateway shows it on ``/v1/events``
and its dashboard); when ``hir`` is back it publishes the alert cleared and reacts to reports
again.

Failures, and who notices them: if ``fleet`` does not answer, the planner says it cannot plan
and tells the worker to stop (it never guesses); if ``hap`` dies, robots keep their plans and
the simulator (which watches ``hap``'s liveliness token first) tells every worker to stop; a
restarted ``hap`` rebuilds its state from the simulator's world state (workers' positions
and current assignments) and plans every worker afresh.
"""

from __future__ import annotations

from pydantic import Field

from services.common.bus import Bus, BusInputs, Inbox, QoS
from services.common.clock import LockstepParticipant
from services.common.heap import tune_collector
from services.common.keys import Keys
from services.common.layout import load_layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.runtime import ServiceContext, service_context
from services.common.settings import ServiceSettings
from services.hap.planner import HapConfig, HapOutput, HumanAwarePlanner


class HapSettings(ServiceSettings):
    """Settings of the human-aware planner (env prefix ``AISLE_``)."""

    layout: str = Field("default", description="the warehouse layout (the simulator's)")
    hir_mode: str = Field(
        "phir",
        pattern="^(nhir|shir|phir)$",
        description="nhir: ignore HIR; shir / phir: react to its reports",
    )
    interrupt: str = Field(
        "all",
        pattern="^(all|near|local)$",
        description="interrupt every robot (the paper), only those near the worker or their "
        "path (near), or only those near the worker (local)",
    )
    evasion: str = Field(
        "all",
        pattern="^(all|partial)$",
        description="evasive manoeuvre: all or nothing (the paper) or partial (around the "
        "robots that cannot move)",
    )
    fleet_timeout_s: float = Field(10.0, gt=0, description="how long to wait for the fleet")


class BusFleetClient:
    """Requests to the fleet manager over ``@rpc/fleet``."""

    def __init__(self, bus: Bus, timeout_s: float) -> None:
        self.bus, self.timeout_s = bus, timeout_s

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        """Send one request; raises RequestFailed when the fleet does not answer in time."""
        reply = self.bus.request(
            self.bus.keys.rpc("fleet"), request, pb.FleetReply, timeout=self.timeout_s
        )
        return reply  # type: ignore[return-value]


def bus_inputs(keys: Keys) -> BusInputs:
    """What the human-aware planner takes from the bus (its tick inputs)."""
    return BusInputs(
        service="hap",
        subscribes=(
            (keys.human_states(), pb.HumanStates),
            (keys.robot_states(), pb.RobotStates),
            (keys.human_assignment(), pb.HumanAssignment),
            (keys.hir(), pb.HirReport),
        ),
        lockstep=True,
    )


def run_hap(settings: HapSettings) -> int:
    """Run the human-aware planner until stopped."""
    with service_context("hap", settings) as ctx:
        layout = load_layout(settings.layout)
        config = HapConfig(
            mode=settings.hir_mode,  # type: ignore[arg-type]
            interrupt=settings.interrupt,  # type: ignore[arg-type]
            evasion=settings.evasion,  # type: ignore[arg-type]
        )
        planner = HumanAwarePlanner(
            layout, BusFleetClient(ctx.bus, settings.fleet_timeout_s), config
        )
        ctx.log.info("collector tuned", extra={"frozen_objects": tune_collector()})
        return HapLoop(ctx, planner).run()


class HapLoop:
    """The tick loop of the hap service."""

    def __init__(self, ctx: ServiceContext, planner: HumanAwarePlanner) -> None:
        self.ctx, self.planner = ctx, planner
        keys = ctx.keys
        self.participant = LockstepParticipant(ctx.bus, "hap", inputs=bus_inputs(keys).subscribes)
        self._hir_tokens: set[str] = set()
        self._hir_changes: Inbox[tuple[str, bool]] = Inbox()
        if planner.config.mode != "nhir":
            ctx.bus.watch_alive(
                keys.alive("hir"), lambda key, alive: self._hir_changes.put((key, alive))
            )
        ctx.health_counters = lambda: {
            "hir_unavailable": int(planner.hir_unavailable),
            "humans": len(planner.humans),
            "fleet_failures": planner.fleet_failures,
            "ignored_inputs": planner.ignored_inputs,
            "human_replans": sum(t.replans for t in planner.humans.values()),
        }

    def run(self) -> int:
        ctx, planner = self.ctx, self.planner
        self.participant.start()
        self._rebuild()
        humans: pb.HumanStates | None = None
        robots: pb.RobotStates | None = None
        while not ctx.stopping.is_set():
            step = self.participant.next_tick(timeout=0.5)
            if step is None:
                continue
            tick, inputs = step
            self._watch_hir(int(tick.sim_ms))
            reports: list[pb.HirReport] = []
            for item in inputs:
                message = item.message
                if isinstance(message, pb.HumanStates):
                    humans = message
                elif isinstance(message, pb.RobotStates):
                    robots = message
                elif isinstance(message, pb.HumanAssignment):
                    planner.assign(message)
                elif isinstance(message, pb.HirReport):
                    reports.append(message)
            planner.observe(humans, robots)
            for report in reports:
                planner.on_hir(report)
            self._publish(planner.step(int(tick.sim_ms), int(tick.period_ms)))
            self.participant.ack(tick)
        return 0

    def _watch_hir(self, sim_ms: int) -> None:
        """Fall back to ``nhir`` while no ``hir`` is alive, and raise / clear the alert."""
        if self.planner.config.mode == "nhir":
            return
        for key, alive in self._hir_changes.drain():
            if alive:
                self._hir_tokens.add(key)
            else:
                self._hir_tokens.discard(key)
        lost = not self._hir_tokens
        if lost == self.planner.hir_unavailable:
            return
        self.planner.hir_unavailable = lost
        mode = self.planner.config.mode
        text = (
            f"hir is gone: planning without intention recognition (nhir) instead of {mode}"
            if lost
            else f"hir is back: {mode} resumed"
        )
        (self.ctx.log.warning if lost else self.ctx.log.info)(text)
        alert = pb.ServiceAlert(service="hap", dependency="hir", message=text, cleared=not lost)
        self.ctx.bus.publish(
            self.ctx.keys.events("alert"), pb.Event(sim_ms=sim_ms, alert=alert), QoS.EVENT
        )

    def _rebuild(self) -> None:
        """A (re)started planner learns the workers and their tasks from the simulator."""
        ctx = self.ctx
        for _ in range(20):
            replies = ctx.bus.query(ctx.keys.rpc("world_state"), pb.WorldSnapshot, timeout=1.0)
            if replies:
                snapshot: pb.WorldSnapshot = replies[0].message  # type: ignore[assignment]
                self.planner.observe(snapshot.humans, snapshot.robots)
                for assignment in snapshot.assignments:
                    self.planner.assign(assignment)
                ctx.log.info(
                    "state rebuilt",
                    extra={
                        "humans": len(snapshot.humans.humans),
                        "assignments": len(snapshot.assignments),
                    },
                )
                return
            if ctx.stopping.wait(0.5):
                return
        ctx.log.warning("no world state yet: starting empty")

    def _publish(self, out: HapOutput) -> None:
        bus, keys = self.ctx.bus, self.ctx.keys
        for instruction in out.instructions:
            bus.publish(keys.human_instruction(instruction.human_id), instruction, QoS.COMMAND)
        for event in out.events:
            bus.publish(keys.events("human_replan"), event, QoS.COMMAND)

"""The fleet short of CPU, emulated in-process: how an 800-robot warehouse degrades.

**Why.** The whole stack in real time (:mod:`benchmarks.scale`) tips into congestion when
the machine is short of CPU (on one core shared with a busy loop: orders done fall from
about 500 to between 23 and 298, robots stand for minutes without a plan), but such runs
depend on the machine and on what else runs on it. This benchmark gives the fleet manager
a fixed *share* of a core instead, and lets the warehouse move on meanwhile, so that
commits can be compared on how the fleet copes.

**Setup.** The scale benchmark's scenario (the MovingAI map ``warehouse-20-40-10-2-2``,
``robots`` robots on their chargers, 10 workers, Poisson orders at
:func:`benchmarks.scale.default_rate`, seed ``seed``) with a
:class:`~services.sim.world.World`, a :class:`~services.fleet.manager.FleetManager` and a
:class:`~services.hap.planner.HumanAwarePlanner` (``--interrupt local``, as the scale
benchmark runs it; by default ``--mode nhir``, without intention recognition; ``--hap-mode
phir`` or ``shir`` adds an :class:`~services.hir.service.IntentionService` fed every step,
whose reports the planner reacts to, as the scale benchmark's stack does) in one process. Each
fleet cycle gets a real-time budget of ``share`` times :attr:`RealTime.budget_s`; the wall
time ``w`` it took stands for ``w / share`` of real time, so the world and the human-aware
planner then advance that long (in 100 ms steps, at least one) before the cycle's plans and
commands reach the robots, as a fleet given ``share`` of a core would see them. The human-aware
planner's requests are answered at once; by default their time is not charged to the
fleet (``--requests free``); ``--requests charged`` charges it as the fleet's service pays
it, which answers them between its cycles in the same process: the world moves on a
further ``w / share`` for each request's wall time ``w``, the next cycle that much later.
The other services get all the CPU they need. **Baseline in the same run**: the same with
``baseline_share`` (default 1.0: the fleet on a whole core, which at 800 robots it uses
about half of).

**Reported**, per run and every ``WINDOW_S`` sim seconds: orders done, collisions, the
fleet's robots by state (:meth:`FleetManager.robot_counts`: failed, interrupted, standing
without a plan...), orders queued, plans the simulator rejected, the late robots taken first
(``urgent_robots``) and the cycles cut short by the budget; at the end the robots that stood
still for over ``stuck_s`` while holding a job, and the longest such stand, the fleet's
replans by cause (``replans_by_cause``), the requests it answered by kind (``requests``,
``requests_failed``, ``requests_s``: their wall time) and the longest a cycle's plans
started after its states (``plan_lead_max_ms``: see "A plan starts when it arrives" in
:mod:`services.fleet.manager`). A seed's run is
not exactly repeatable (the budget is wall time), so compare commits by several seeds.

Run: ``python -m benchmarks fleet_starved`` (800 robots, 900 s, shares 0.25 and 1.0: about
15 minutes), or ``python -m benchmarks.fleet_starved --share 0.35 --seed 2``; options also
read ``AISLE_FLEET_STARVED_<OPTION>``. Writes ``benchmarks/results/fleet_starved.json``
(``--out`` elsewhere).
"""

from __future__ import annotations

import json
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from benchmarks.common import calibrate, parse_dataclass_options, write_result_or_out
from benchmarks.scale import build_layout, default_rate, scale_scenario
from services.common.heap import Refreezer, tune_collector
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.fleet.manager import FleetManager, Outbox, RealTime
from services.hap.planner import HapConfig, HumanAwarePlanner
from services.hir.service import IntentionService
from services.sim.world import SimConfig, World

NAME = "fleet_starved"
WINDOW_S = 30.0
"""Sim seconds per reported window."""
STEP_S = 0.1
"""The world's step."""


@dataclass(frozen=True)
class Options:
    """What to run (see the module docstring)."""

    robots: int = 800
    workers: int = 10
    duration: float = 900.0
    share: float = 0.25  # of a core for the fleet
    baseline_share: float = 1.0  # the same run with this share (0: none)
    seed: int = 1
    stuck_s: float = 120.0  # a robot still this long while holding a job is stuck
    layout: str = "large"  # "large" (MovingAI) or "default" (the short variant)
    hap_mode: str = "nhir"  # the human-aware planner's mode: "nhir", "shir" or "phir" (with HIR)
    requests: str = "free"  # "free": its requests cost the fleet nothing; "charged": their time
    out: str = ""  # result file; default benchmarks/results/fleet_starved.json


class _InProcessFleet:
    """The fleet answering the human-aware planner at once, as its service does between
    cycles (plans and commands published before the reply)."""

    def __init__(self, fleet: FleetManager, world: World) -> None:
        self.fleet, self.world = fleet, world
        self.replans: Counter[str] = Counter()  # the fleet's replans by cause, in all
        self.spent_s = 0.0  # wall time the fleet took answering, in all

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        started = time.perf_counter()
        self.fleet.observe(self.world.robot_states(), [])
        reply = self.fleet.handle(request)
        out = self.fleet.flush()
        self.spent_s += time.perf_counter() - started
        self.count(out)
        for command in out.commands:
            self.world.apply_command(command)
        for plan in out.plans:
            self.world.apply_plan(plan)
        return reply

    def count(self, out: Outbox) -> None:
        """Count the replans among ``out``'s events."""
        for event in out.events:
            if event.HasField("replan"):
                self.replans[pb.ReplanCause.Name(event.replan.cause)] += 1


class _Stillness:
    """How long each robot holding a job has stood on the same resource."""

    def __init__(self) -> None:
        self.since: dict[str, tuple[str, int]] = {}
        self.longest_s = 0.0

    def observe(self, states: pb.RobotStates, fleet: FleetManager, now_ms: int) -> None:
        for state in states.robots:
            view = fleet.robots.get(state.id)
            if view is None or not view.job:
                self.since.pop(state.id, None)
                continue
            where, since = self.since.get(state.id, ("", now_ms))
            if where != state.node:
                self.since[state.id] = (state.node, now_ms)
                continue
            self.longest_s = max(self.longest_s, (now_ms - since) / 1000)

    def stuck(self, now_ms: int, bound_s: float) -> list[str]:
        return sorted(r for r, (_w, t) in self.since.items() if now_ms - t > bound_s * 1000)


def run(share: float, options: Options, workdir: Path) -> dict[str, Any]:
    """The fleet on ``share`` of a core for ``options.duration`` sim seconds."""
    if not 0 < share <= 1:
        raise SystemExit(f"a share must be in (0, 1], not {share}")
    if options.hap_mode not in ("nhir", "shir", "phir"):
        raise SystemExit(f"--hap-mode must be nhir, shir or phir, not {options.hap_mode!r}")
    if options.requests not in ("free", "charged"):
        raise SystemExit(f"--requests must be free or charged, not {options.requests!r}")
    workdir.mkdir(parents=True, exist_ok=True)
    _path, layout = build_layout(options.layout, options.robots, workdir)
    rate = default_rate(options.robots, options.layout)
    scenario = scale_scenario(
        layout, options.robots, options.workers, options.duration, options.seed, rate
    )
    world = World(layout, scenario, SimConfig(human_plans="hap"))
    fleet = FleetManager(layout, graph=world.graph)
    fleet.sync_world(world.snapshot())
    in_process = _InProcessFleet(fleet, world)
    hap = HumanAwarePlanner(
        layout,
        in_process,
        HapConfig(mode=options.hap_mode, interrupt="local"),  # type: ignore[arg-type]
        graph=world.graph,
    )
    hir = IntentionService(layout, options.hap_mode) if options.hap_mode != "nhir" else None
    charged = options.requests == "charged"
    tune_collector()
    refreezer = Refreezer()  # as the fleet service runs it
    real_time = RealTime(budget_s=RealTime().budget_s * share)
    events: list[pb.Event] = []
    done: set[str] = set()
    stillness = _Stillness()
    windows: list[dict[str, Any]] = []
    end_ms, window_end_ms = int(options.duration * 1000), int(WINDOW_S * 1000)
    cycles = steps = 0
    fleet_s = 0.0
    while world.t_ms < end_ms:
        states = world.robot_states()
        stillness.observe(states, fleet, world.t_ms)
        started = time.perf_counter()
        fleet.observe(states, events)
        out = fleet.step(world.t_ms, real_time)
        refreezer.maybe(world.t_ms / 1000)
        spent = time.perf_counter() - started
        in_process.count(out)
        fleet_s += spent
        cycles += 1
        for status in out.statuses:
            if status.status == pb.ORDER_STATUS_CODE_DONE:
                done.add(status.order_id)
        events = []
        # The world moves on for as long as the cycle took on the share (at least a step),
        # and, with charged requests, as long as the requests answered meanwhile took.
        owed_s = max(STEP_S, spent / share)
        while owed_s > 1e-9:
            owed_s -= STEP_S
            answered_s = in_process.spent_s
            humans, robots = world.human_states(), world.robot_states()
            if hir is not None:
                hir.robots(robots)
                for report in hir.humans(humans):
                    hap.on_hir(report)
            hap.observe(humans, robots)
            for instruction in hap.step(world.t_ms).instructions:
                world.apply_instruction(instruction)
                if hir is not None:
                    hir.follow(instruction)
            if charged:
                owed_s += (in_process.spent_s - answered_s) / share
            step = world.step()
            steps += 1
            events += step.events
            for order in step.orders:
                fleet.add_order(order)
            for assignment in step.assignments:
                hap.assign(assignment)
        for command in out.commands:
            world.apply_command(command)
        for plan in out.plans:
            world.apply_plan(plan)
        if world.t_ms >= window_end_ms:
            window_end_ms += int(WINDOW_S * 1000)
            windows.append(_window(world, fleet, done, stillness, options.stuck_s))
            print(f"fleet_starved: share {share}: {json.dumps(windows[-1])}", flush=True)
    final = _window(world, fleet, done, stillness, options.stuck_s)
    return {
        "share": share,
        "robots": options.robots,
        "workers": options.workers,
        "sim_s": options.duration,
        "seed": options.seed,
        "fleet_cycles": cycles,
        "sim_steps_per_cycle": round(steps / max(1, cycles), 2),
        "fleet_wall_s": round(fleet_s, 1),
        "hap_mode": options.hap_mode,
        "requests_charged": charged,
        # the human-aware planner's requests by kind: how many, failed, wall time (s)
        "requests": dict(fleet.requests),
        "requests_failed": dict(fleet.requests_failed),
        "requests_s": {k: round(ms / 1000, 2) for k, ms in fleet.requests_ms.items()},
        "resumed_plans": getattr(fleet, "resumed_plans", None),
        **final,
        "longest_still_with_job_s": round(stillness.longest_s, 1),
        "searches": dict(fleet.searches),
        "searches_s": {k: round(ms / 1000, 2) for k, ms in fleet.searches_ms.items()},
        "deferred_robots": fleet.deferred_robots,
        "replans_by_cause": dict(in_process.replans.most_common()),
        # how long after a cycle's states its plans started, at most (see FleetManager._lead)
        "plan_lead_max_ms": getattr(fleet, "lead_max_ms", None),
        "windows": windows,
    }


def _window(
    world: World, fleet: FleetManager, done: set[str], stillness: _Stillness, stuck_s: float
) -> dict[str, Any]:
    return {
        "sim_s": round(world.t_ms / 1000, 1),
        "done": len(done),
        "collisions": int(world.counters.collisions),
        "plans_rejected": int(world.counters.plans_rejected),
        "queued_orders": len(fleet.queue),
        **fleet.robot_counts(),
        "stuck_robots": len(stillness.stuck(world.t_ms, stuck_s)),
        "urgent_robots": fleet.urgent_robots,
        "short_cycles": fleet.short_cycles,
        "requests_answered": sum(fleet.requests.values()),
        "requests_wall_s": round(sum(fleet.requests_ms.values()) / 1000, 1),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the fleet on its share and on the baseline share; write the result."""
    options = parse_dataclass_options(
        Options, "AISLE_FLEET_STARVED_", "python -m benchmarks.fleet_starved", __doc__, argv
    )
    calibration = calibrate()
    with tempfile.TemporaryDirectory(prefix="aisle-fleet-starved-") as tmp:
        load = run(options.share, options, Path(tmp) / "load")
        baseline = (
            run(options.baseline_share, options, Path(tmp) / "baseline")
            if options.baseline_share
            else None
        )

    def said(r: dict[str, Any]) -> str:
        return (
            f"share {r['share']}: {r['done']} orders done, {r['collisions']} collisions, "
            f"{r['stuck_robots']} robots still over {options.stuck_s:.0f} s with a job, "
            f"{r['failed_robots']} failed and {r['planless_robots']} without a plan at the end"
        )

    summary = f"{options.robots} robots, {options.duration:.0f} s, seed {options.seed}: "
    summary += said(load) + ("; baseline " + said(baseline) if baseline else "")
    result = {
        "summary": summary,
        "options": asdict(options),
        "calibration": calibration,
        "load": load,
        "baseline": baseline,
    }
    write_result_or_out(NAME, result, options.out)
    return result


if __name__ == "__main__":
    main()

"""The fleet manager's CPU at 800 robots, in-process and in lockstep: what it needs to keep up.

**Setup.** The scale benchmark's scenario (:mod:`benchmarks.scale`: the MovingAI map
``warehouse-20-40-10-2-2`` with a charger per robot, ``robots`` robots, 10 workers walking
their own assignments, Poisson orders at :func:`benchmarks.scale.default_rate`, seed 1), but no
bus and no other service: a :class:`~services.sim.world.World` and a
:class:`~services.fleet.manager.FleetManager` stepped together in one process, as the
services are in lockstep (``tests/unit/fleet/test_manager.py`` does the same at small
scale). No human-aware planner, so no worker replans: this is the fleet's own load, orders
and their phases. The simulator waits for the fleet, so the same code gives the same plans
on any machine (``plans_digest``, a hash of every plan and command, tells whether two
commits decided the same).

**Measured**: the process CPU time of the fleet's part of each step (``observe`` and
``step``), in all and per window of ``WINDOW_S`` sim seconds; ``cpu_per_sim_s`` of the last
window is what the fleet would need of one core to keep up in real time at that point of
the run (under 1.0, and the other services' share besides); plans made, and the fleet's
CPU per plan. ``--plan-delay-steps N`` applies the fleet's output N world steps (100 ms
each) late, as a slow real-time fleet's plans reach the robots, and reports the plans the
simulator rejects because the robot had moved on, and the plans made in all; the fleet then
runs with the real-time allowances (no cycle budget), ``--commit-ms`` (default
``RealTime.commit_ms``) the time ahead a robot's current plan is kept when it is planned
again (0: planned from where it was seen, as before that allowance). ``--cycle-steps N``
has the fleet come to a cycle only every N world steps, and its plans reach the robots
when it comes to the next one, as a fleet whose cycles take N ticks in real time (the
real-time allowances, no budget): still the same plans on any machine; reported with the
fleet's replans by cause (``replans_by_cause``: ``REPLAN_CAUSE_DELAY``, robots late on
their plans) and the longest a cycle's plans started after its states (``plan_lead_max_ms``:
see "A plan starts when it arrives" in :mod:`services.fleet.manager`). ``collector``: the
garbage collector's time and longest pause per generation, with it tuned as the services
run it (:mod:`services.common.heap`: frozen after start-up and again every ``REFREEZE_S`` of
sim time), ``--collector frozen-once`` without the later freezes, or ``--collector
default`` with CPython's defaults; ``collected``, per generation, the objects it found
to free (cyclic garbage).
``large_sets_at_end``: the frozensets of over ``LARGE_SET`` members the process holds at
the end (count and MB), beside ``loaded_plans_at_end``, the loaded robots' plans in the
table: the rack-node sets (``python -m benchmarks.fleet_cpu --duration 400
--baseline-robots 0``: 9 sets, 4.7 MB, for 288 loaded robots; 171 sets, 89.7 MB, before
d7933b5, the same plans). Each window also counts the orders done by its end and the
deliveries under way then (``done``, ``delivering``): the warehouse's throughput, and where
it piles up. ``job_legs_s``: how long the jobs took, leg by leg
(:func:`benchmarks.scale.job_legs`); a run of 1,500 s at 100 robots measures the job cycle
that :data:`benchmarks.scale.JOB_CYCLE_S` assumes. **Baseline in
the same run**: the same at ``baseline_robots`` robots (default 50).

Run: ``python -m benchmarks fleet_cpu`` (800 robots, 150 s: about two minutes), or
``python -m benchmarks.fleet_cpu --robots 400 --duration 300`` (``--layout default`` for
the shipped layout); options also read ``AISLE_FLEET_CPU_<OPTION>``. Writes
``benchmarks/results/fleet_cpu.json`` (``--out`` elsewhere).
"""

from __future__ import annotations

import gc
import hashlib
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from benchmarks.common import calibrate, parse_dataclass_options, write_result_or_out
from benchmarks.scale import build_layout, default_rate, job_legs, scale_scenario
from services.common.heap import Refreezer, tune_collector
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.fleet.jobs import Phase
from services.fleet.manager import FleetManager, RealTime
from services.sim.world import World

NAME = "fleet_cpu"
WINDOW_S = 30.0
"""Sim seconds per CPU window."""
DONE = pb.ORDER_STATUS_CODE_DONE
LARGE_SET = 1000
"""Members above which :func:`large_sets` counts a frozenset."""


@dataclass(frozen=True)
class Options:
    """What to run (see the module docstring)."""

    robots: int = 800
    workers: int = 10
    duration: float = 150.0
    baseline_robots: int = 50
    seed: int = 1
    plan_delay_steps: int = 0
    cycle_steps: int = 1  # the fleet comes to a cycle every N world steps (a fleet running late)
    commit_ms: int = RealTime().commit_ms  # with a delay: how far ahead plans keep (0: none)
    layout: str = "large"  # "large" (MovingAI) or "default" (the short variant)
    collector: str = "tuned"  # as the services run (services.common.heap), "frozen-once", "default"
    out: str = ""  # result file; default benchmarks/results/fleet_cpu.json


class CollectorPauses:
    """A :data:`gc.callbacks` hook: the collector's pauses, per generation (world and fleet
    alike: a pause stops whichever is running)."""

    def __init__(self) -> None:
        self._started = 0.0
        self.pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self.collected: dict[int, int] = {0: 0, 1: 0, 2: 0}

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._started = time.perf_counter()
        else:
            self.pauses[info["generation"]].append(time.perf_counter() - self._started)
            self.collected[info["generation"]] += info["collected"]

    def summary(self) -> dict[str, Any]:
        """Collections, seconds, the longest pause (ms) and the objects collected (cyclic garbage
        found) per generation, and in all."""
        every = [p for pauses in self.pauses.values() for p in pauses]
        return {
            "s": round(sum(every), 2),
            "max_pause_ms": round(1000 * max(every, default=0.0), 1),
            "by_generation": {
                str(g): {
                    "collections": len(p),
                    "s": round(sum(p), 2),
                    "max_pause_ms": round(1000 * max(p, default=0.0), 1),
                    "collected": self.collected[g],
                }
                for g, p in self.pauses.items()
            },
        }


def run(robots: int, options: Options, workdir: Path) -> dict[str, Any]:
    """Step a world and a fleet manager together for ``options.duration`` sim seconds."""
    workdir.mkdir(parents=True, exist_ok=True)
    _layout_path, layout = build_layout(options.layout, robots, workdir)
    rate = default_rate(robots, options.layout)
    scenario = scale_scenario(layout, robots, options.workers, options.duration, options.seed, rate)
    world = World(layout, scenario)
    fleet = FleetManager(layout, graph=world.graph)
    fleet.sync_world(world.snapshot())
    if options.collector != "default":
        tune_collector()  # as the services do once they are built
    refreezer = Refreezer() if options.collector == "tuned" else None
    pauses = CollectorPauses()
    # With plans arriving late the fleet needs the plan acknowledgement allowance (without it
    # every stopped robot would be taken for one that lost its plan); no wall-clock budget.
    late = options.plan_delay_steps or options.cycle_steps > 1
    real_time = RealTime(budget_s=None, commit_ms=options.commit_ms) if late else None
    if options.cycle_steps < 1:
        raise SystemExit(f"--cycle-steps must be 1 or more, not {options.cycle_steps}")
    replans: Counter[str] = Counter()
    digest = hashlib.sha256()
    events: list[pb.Event] = []
    in_flight: list[Any] = []
    windows: list[dict[str, float]] = []
    cpu = window_cpu = 0.0
    rejected = 0
    window_end_ms = int(WINDOW_S * 1000)
    window_plans = 0
    reached: dict[tuple[str, int], int] = {}
    end_ms = int(options.duration * 1000)
    gc.callbacks.append(pauses)  # removed after the loop (a failed run ends the process)
    while world.t_ms < end_ms:
        started = time.process_time()
        fleet.observe(world.robot_states(), events)
        out = fleet.step(world.t_ms, real_time)
        if refreezer is not None:  # in the fleet's loop, as the service does
            refreezer.maybe(world.t_ms / 1000)
        spent = time.process_time() - started
        for event in out.events:
            if event.HasField("replan"):
                replans[pb.ReplanCause.Name(event.replan.cause)] += 1
        events = []
        for _ in range(options.cycle_steps - 1):  # the world moves on while the fleet works
            step = world.step()
            events += step.events
            for order in step.orders:
                fleet.add_order(order)
        cpu += spent
        window_cpu += spent
        for status in out.statuses:
            reached.setdefault((status.order_id, int(status.status)), int(status.sim_ms))
        in_flight.append(out)
        arrived = in_flight.pop(0) if len(in_flight) > options.plan_delay_steps else None
        if arrived is not None:
            for command in arrived.commands:
                digest.update(command.SerializeToString(deterministic=True))
                world.apply_command(command)
            for plan in arrived.plans:
                digest.update(plan.SerializeToString(deterministic=True))
                rejected += not world.apply_plan(plan)
        step = world.step()
        events += step.events
        for order in step.orders:
            fleet.add_order(order)
        if world.t_ms >= window_end_ms:
            windows.append(
                {
                    "until_sim_s": round(world.t_ms / 1000, 1),
                    "cpu_s": round(window_cpu, 2),
                    "cpu_per_sim_s": round(window_cpu / WINDOW_S, 3),
                    "plans": fleet.plans_made - window_plans,
                    # The orders done so far and those on their way to a station now.
                    "done": sum(1 for _order, code in reached if code == DONE),
                    "delivering": sum(
                        1 for job in fleet.open_orders() if job.phase == Phase.DELIVER
                    ),
                }
            )
            print(
                f"fleet_cpu: {robots} robots, sim {world.t_ms / 1000:.0f} s, "
                f"fleet CPU {cpu:.1f} s, plans {fleet.plans_made}, done {windows[-1]['done']}",
                flush=True,
            )
            window_cpu, window_plans = 0.0, fleet.plans_made
            window_end_ms += int(WINDOW_S * 1000)
    gc.callbacks.remove(pauses)
    return {
        "robots": robots,
        "workers": options.workers,
        "sim_s": options.duration,
        "plan_delay_steps": options.plan_delay_steps,
        "commit_ms": options.commit_ms if late else 0,
        "fleet_cpu_s": round(cpu, 2),
        "cpu_per_sim_s": round(cpu / options.duration, 3),
        "cpu_per_sim_s_last_window": windows[-1]["cpu_per_sim_s"] if windows else None,
        "plans": fleet.plans_made,
        "cpu_ms_per_plan": round(1000 * cpu / max(1, fleet.plans_made), 1),
        "plans_rejected": rejected,
        "plans_kept_ahead": fleet.plans_kept_ahead,
        "cycle_steps": options.cycle_steps,
        "replans_by_cause": dict(replans.most_common()),
        # The fleet's searches by outcome (planned, gave up on budget, blocked), and their
        # wall time: what its CPU went on, beside the plans it sent.
        "searches": dict(fleet.searches),
        "searches_s": {k: round(ms / 1000, 2) for k, ms in fleet.searches_ms.items()},
        "plan_lead_max_ms": getattr(fleet, "lead_max_ms", None),
        "orders_queued_at_end": len(fleet.queue),
        "collisions": int(world.counters.collisions),
        "collector": pauses.summary(),
        "job_legs_s": job_legs(reached),
        "windows": windows,
        "plans_digest": digest.hexdigest()[:16],
        "large_sets_at_end": large_sets(),
        "loaded_plans_at_end": sum(1 for p in fleet.table.plans.values() if p.request.carrying),
    }


def large_sets(members: int = LARGE_SET) -> dict[str, float]:
    """The frozensets of over ``members`` nodes the process holds, and their size: on the
    MovingAI map the rack nodes a loaded robot may not enter are such a set (16,000 nodes,
    half a megabyte), and each loaded robot's plan kept one of its own time before d7933b5
    (171 sets, 89.7 MB, for 288 loaded robots at 400 s)."""
    gc.collect()
    found = [o for o in gc.get_objects() if type(o) is frozenset and len(o) > members]
    return {"count": len(found), "mb": round(sum(sys.getsizeof(o) for o in found) / 1e6, 1)}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the fleet at ``robots`` and at the baseline; write the result."""
    options = parse_dataclass_options(
        Options, "AISLE_FLEET_CPU_", "python -m benchmarks.fleet_cpu", __doc__, argv
    )
    if options.collector not in ("tuned", "frozen-once", "default"):
        raise SystemExit(
            f"--collector must be tuned, frozen-once or default, not {options.collector!r}"
        )
    calibration = calibrate()
    with tempfile.TemporaryDirectory(prefix="aisle-fleet-cpu-") as tmp:
        load = run(options.robots, options, Path(tmp) / "load")
        baseline = (
            run(options.baseline_robots, options, Path(tmp) / "baseline")
            if options.baseline_robots
            else None
        )
    summary = (
        f"{options.robots} robots, {options.duration:.0f} s in lockstep: fleet CPU "
        f"{load['cpu_per_sim_s']:.2f} s per sim s ({load['cpu_per_sim_s_last_window']} in the "
        f"last {WINDOW_S:.0f} s), {load['plans']} plans, {load['cpu_ms_per_plan']} ms each, "
        f"{load['plans_rejected']} rejected; in the collector {load['collector']['s']} s, "
        f"pauses up to {load['collector']['max_pause_ms']} ms ({options.collector})"
    )
    if baseline is not None:
        summary += (
            f"; baseline {options.baseline_robots} robots: {baseline['cpu_per_sim_s']:.3f} s "
            f"per sim s, {baseline['cpu_ms_per_plan']} ms per plan"
        )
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

"""The whole stack under load: many robots and workers in real time at x1.

**Setup.** A large layout is imported from the MovingAI map ``warehouse-20-40-10-2-2``
(340 x 164 cells, 54,756 nodes, 16,000 racks) with ``STATIONS`` picking stations and one
charger per robot; a scenario with ``robots`` robots on the chargers, ``workers`` workers and
a Poisson stream of orders for random racks at ``rate`` orders per second (default
:func:`default_rate`: ``LOAD`` times what the robots can carry, ``robots / JOB_CYCLE_S``, a
job taking ``JOB_CYCLE_S`` s from assignment to done on this map, as measured at 100
robots; on the shipped layout, ``--layout default``, ``JOB_CYCLE_S_DEFAULT``: the soak and
the short smoke variant).

The real services run as processes over a real router, as ``aisle up`` starts them: an
``aisle router`` on a free 127.0.0.1 port, then ``fleet``, ``hap``, ``hir`` and ``gateway``
(uvicorn, its own SQLite file) under a site key of their own; the simulator (``--clock
realtime --speed 1``, workers following ``hap``) starts once the other three are registered
on its clock. It releases the scenario's orders on the bus at their times, like any order
source. ``hap`` runs with ``--interrupt local`` (``--interrupt all`` or ``near`` to change
it): with the paper's default every worker replan interrupts and replans *every* robot, 800
plans on this map for one worker's step aside, which no fleet of this size can absorb in
real time; ``near`` interrupts the robots near the worker or their path, which on this map
can be 350 robots, released in one request that took the fleet up to 10 s; ``local`` only
those near the worker (the others meet the worker's windows and are replanned around them).
At 3e51a4c, one run each: ``local`` planned 574 of 585 orders, each waiting 0.5 s on average
(5.5 s at most), with 21 encounters; ``near`` 559, 3.2 s (15.8 s), 33 encounters.

A monitor in this process (one more zenoh client) follows the order statuses, every
``replan`` event (with its planning latency), the health beacons and the robot states, and
samples each service's resident memory from ``/proc`` every ``SAMPLE_S`` seconds.

**Reported** for the run: robots, workers, duration; orders offered, planned (got their
first plan: ``fetching``), done, failed; the orders not yet planned (``unplanned``:
offered, not yet planned, not failed) over time, and among them those waiting for their
rack (``waiting_for_rack``: its rack is out on another order, which a robot is fetching,
carrying or bringing back: no fleet can start them before it is back); the *backlog*, the
unplanned orders less those waiting for their rack, and its slope over the second half of
the run (orders per sim minute; the fleet *keeps up* when that slope stays under 2 % of the
offered rate and under 30 s worth of orders are in the backlog at the end), and the slope of
all unplanned orders beside it. Orders pick random racks, so the orders waiting for their
rack grow with the square of the orders in progress (about ``n**2 / (2 * racks)``: 10 of
585 on the large map), and at 800 robots they were every order left unplanned at the end
of a run at 3e51a4c. The fleet's own count of queued orders is next to them; plan latency
p50/p95/max of the fleet's own plans (the ``latency_us`` of its replan events, the repair
step's moved robots excluded); the simulator's cycle overruns (cycles whose work ended past
the next cycle's wall-clock deadline), its worst lateness and the achieved sim seconds per
wall second;
ticks the fleet skipped to catch up; peak memory (VmHWM) per service and resident memory in
the middle and at the end of the run (and its growth over the second half); the share of a
core each service used over the second half (``cpu_share_second_half``); collisions,
encounters (a robot's safety stop for a worker within region 1) and deliveries; and
*stuck robots*: a robot that holds a job (an order it is fetching, delivering or returning)
and has not moved for more than ``stuck_s`` sim seconds (the longest such stillness is
reported too). The monitor reads robot states once per sim second. Each sample of the
series also has the fleet's reservation table sizes from its health beacon
(``fleet_table``: timelines, owners, intervals, writes pending expiry, timelines due for
pruning), to tell memory that follows the work in progress from memory that grows with time,
the robots without a plan (``failed_robots``), those held for a worker, interrupted (to be
planned again), evading a worker, and busy without a plan (``fleet_robots``), and the fleet's
searches for plans so far by
outcome (``fleet_searches``: ``planned``, ``budget``: gave up, its budget spent, ``blocked``:
none in the free windows), each with the wall time they took (``_ms``), the human-aware
planner's requests the fleet answered so far by kind (``fleet_requests``: ``evade``,
``interrupt``, ``replan``, ``human_windows``, ``clear_human``, each with those that failed,
``_failed``, and their wall time, ``_ms``), and how long after
a cycle's states its plans start (``fleet_lead_ms``: longer while the fleet runs late; the
longest in the run is ``plan_lead_max_ms``).

**Baseline in the same run**: the same stack and map at ``baseline_robots`` robots (default
50) with the order rate scaled in proportion, same duration; and, in each run, the offered
order rate against the completed one.

**Soak**: ``--layout default --robots 20 --workers 1 --speed 10 --duration 3600
--baseline-robots 0`` (an hour of sim time in six minutes; ``tests/integration/
test_load_benchmarks.py`` has it as a slow test and a short variant).

Run: ``python -m benchmarks scale`` (800 robots, 10 workers, 900 s, baseline 50 robots:
about 35 minutes), or ``python -m benchmarks.scale --robots 200 --duration 120`` for a
variant; every option also reads ``AISLE_SCALE_<OPTION>`` from the environment (e.g.
``AISLE_SCALE_ROBOTS=400``). Writes ``benchmarks/results/scale.json`` (``--out`` elsewhere).
"""

from __future__ import annotations

import os
import re
import secrets
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmarks.common import REPO, calibrate, parse_dataclass_options, write_result
from services.common.bus import Bus, open_session, zenoh_config
from services.common.importers import import_movingai
from services.common.keys import Keys
from services.common.layout import Layout, load_layout, save_layout
from services.common.net import free_port, wait_for_port
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.settings import ServiceSettings
from services.sim.scenario import Scenario, generate_scenario, save_scenario

NAME = "scale"
LARGE_MAP = Path(
    "/work/shared/data/movingai_mapf/warehouse-20-40-10-2-2/warehouse-20-40-10-2-2.map"
)
STATIONS = 40
"""Picking stations on the large map (10 s per pick: at most 4 orders per second)."""
LOAD = 0.6
"""The share of what the robots can carry that the default rate offers (1.14 orders a second
at 800 robots). At 1.0 (1.9 a second) every robot held a job by about 480 s, before this
round's station fixes (a 900 s run finished 9 orders) and, in lockstep, after them: at 800
robots a job takes longer than at 100, the deliveries waiting for each other in front of
the stations."""
JOB_CYCLE_S = 420.0
"""Seconds a job takes on the large map, for the default order rate: assignment to done
took 416 s on average (p50 415 s, 267 jobs) in ``python -m benchmarks.fleet_cpu --robots 100
--duration 1500 --baseline-robots 0`` (its ``job_legs_s``: fetching 105 s, delivering and
the pick 182 s, returning 127 s). It was 300 s, assumed: that offered 1.4 times what the
robots can carry, so in any run longer than a job the backlog grew whatever the planner."""
JOB_CYCLE_S_DEFAULT = 150.0
"""Seconds a job takes on the shipped layout with every robot busy: 152 s on average (p50
132 s, 423 jobs) in the soak (``--layout default --robots 20 --workers 1 --speed 10
--duration 3600``) at 8e15008 offered 0.154 orders a second (0.6 of what 20 robots carry at
76 s a job, the soak's mean at 29ab5ed with two robots busy): at that rate the 565-node map
saturated (112 orders unplanned at the end). Until 29ab5ed the large map's cycle set the
soak's rate too: 0.029 orders a second for 20 robots, two of them busy on average."""
SAMPLE_S = 2.0
"""Sampling period of the backlog and memory time series (wall seconds)."""
SERVICES = ("fleet", "hap", "hir", "gateway")
"""Started before the simulator, in this order."""
S = pb.OrderStatusCode


@dataclass(slots=True)
class Options:
    """What one benchmark invocation measures."""

    robots: int = 800
    workers: int = 10
    duration: float = 900.0  # past one job cycle: racks come back, robots take new jobs
    rate: float = 0.0  # orders per second; 0: default_rate(robots, layout)
    baseline_robots: int = 50  # 0: no baseline run
    layout: str = "large"  # "large" (MovingAI) or "default"
    seed: int = 1
    speed: float = 1.0  # sim seconds per wall second (the soak runs at 10)
    stuck_s: float = 120.0  # a robot holding a job and still for longer (sim s) is stuck
    interrupt: str = "local"  # hap --interrupt: "local" (the worker), "near" (or their path), "all"
    steps_per_tick: int = 1  # sim --steps-per-tick: the services act every N 100 ms steps
    out: str = ""  # result file; default benchmarks/results/scale.json
    keep: str = ""  # keep each run's folder (service logs, scenario, layout) under this one
    log_level: str = "WARNING"  # the services' log level (INFO: every plan not found, ...)


def parse_options(argv: list[str] | None = None) -> Options:
    """Options from the command line, defaulting to ``AISLE_SCALE_<NAME>`` variables."""
    return parse_dataclass_options(
        Options, "AISLE_SCALE_", "python -m benchmarks.scale", __doc__, argv
    )


# --------------------------------------------------------------------------- processes


@dataclass
class Child:
    """A service process with its log file."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def tail(self, lines: int = 15) -> str:
        """The last lines of its log."""
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])


def _spawn(name: str, args: list[str], workdir: Path, env: dict[str, str]) -> Child:
    log = workdir / f"{name}.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", *args],
        cwd=REPO,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env={**os.environ, **env, "PYTHONUNBUFFERED": "1"},
    )
    return Child(name, proc, log)


def _stop(children: list[Child], grace_s: float = 5.0) -> None:
    for child in children:
        if child.proc.poll() is None:
            os.killpg(child.proc.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(child.proc.pid, signal.SIGKILL)
            child.proc.wait()


def proc_memory_mb(pid: int) -> dict[str, float]:
    """Resident (``rss``) and peak resident (``hwm``) memory of a process, in MB."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(("VmRSS:", "VmHWM:")):
                key = "rss" if line.startswith("VmRSS") else "hwm"
                out[key] = round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return out


def proc_cpu_s(pid: int) -> float | None:
    """CPU seconds (user and system) a process has used so far, or None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return None
    # utime and stime are the 14th and 15th fields, counting the pid and the name
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- the monitor


@dataclass
class Monitor:
    """What one more bus client sees of the run (callbacks on zenoh threads, locked)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    status: dict[str, int] = field(default_factory=dict)  # order -> latest status code
    planned: set[str] = field(default_factory=set)  # orders that got their first plan
    offered: int = 0
    latencies_us: list[int] = field(default_factory=list)
    replans: Counter[str] = field(default_factory=Counter)
    replan_reasons: Counter[str] = field(default_factory=Counter)  # cause: detail, ids elided
    human_replans: Counter[str] = field(default_factory=Counter)
    commands: Counter[str] = field(default_factory=Counter)  # robot commands by kind
    health: dict[str, dict[str, int]] = field(default_factory=dict)
    first_tick: tuple[float, int] | None = None  # (wall, sim_ms)
    last_tick: tuple[float, int] | None = None
    stuck_s: float = 120.0
    holder: dict[str, str] = field(default_factory=dict)  # robot -> order it works on
    still_since: dict[str, int] = field(default_factory=dict)  # robot -> sim ms
    position: dict[str, tuple[float, float]] = field(default_factory=dict)
    longest_still_s: float = 0.0  # the longest a robot holding a job stood still
    stuck: set[str] = field(default_factory=set)  # robots that stood still over stuck_s
    stuck_state: dict[str, dict[str, Any]] = field(default_factory=dict)  # as last seen stuck
    reached_ms: dict[tuple[str, int], int] = field(default_factory=dict)  # (order, status) ->
    # sim ms it was first reported: the legs of each job (:meth:`job_legs`)
    offered_ids: list[str] = field(default_factory=list)  # orders in the order offered
    rack_of: dict[str, str] = field(default_factory=dict)  # order -> its rack ("" for a SKU)
    plans: dict[str, pb.TimedPlan] = field(default_factory=dict)  # robot -> its latest plan
    plans_while_still: Counter[str] = field(default_factory=Counter)  # since it last moved
    last_replans: dict[str, deque[str]] = field(default_factory=dict)  # robot -> latest few
    _states_ms: int = -(10**9)

    def on_message(self, received: Any) -> None:
        """Take in one message of the site."""
        message = received.message
        with self.lock:
            if isinstance(message, pb.RobotStates):
                self._robots(message)
            elif isinstance(message, pb.OrderStatus):
                self._holders(message)
                self.status[message.order_id] = int(message.status)
                self.reached_ms.setdefault(
                    (message.order_id, int(message.status)), int(message.sim_ms)
                )
                if message.status in (S.ORDER_STATUS_CODE_FETCHING, S.ORDER_STATUS_CODE_DONE):
                    self.planned.add(message.order_id)
            elif isinstance(message, pb.Order):
                self.offered += 1
                self.offered_ids.append(message.id)
                self.rack_of[message.id] = message.rack
            elif isinstance(message, pb.Event) and message.WhichOneof("kind") == "replan":
                replan = message.replan
                cause = pb.ReplanCause.Name(replan.cause).removeprefix("REPLAN_CAUSE_")
                self.replans[pb.ReplanCause.Name(replan.cause)] += 1
                self.replan_reasons[f"{cause}: {_elide_ids(replan.detail)}"] += 1
                if replan.latency_us > 0:  # the repair step's moved robots carry 0
                    self.latencies_us.append(int(replan.latency_us))
                self.last_replans.setdefault(replan.robot_id, deque(maxlen=4)).append(
                    f"{cause}: {replan.detail[:160]}"
                )
            elif isinstance(message, pb.TimedPlan):
                self.plans[message.robot_id] = message
                self.plans_while_still[message.robot_id] += 1
            elif isinstance(message, pb.Event) and message.WhichOneof("kind") == "human_replan":
                self.human_replans[pb.ReplanCause.Name(message.human_replan.cause)] += 1
            elif isinstance(message, pb.RobotCommand):
                self.commands[pb.RobotCommandKind.Name(message.kind)] += 1
            elif isinstance(message, pb.ServiceHealth):
                self.health[message.service] = dict(message.counters)
            elif isinstance(message, pb.ClockTick):
                now = (time.monotonic(), int(message.sim_ms))
                if self.first_tick is None:
                    self.first_tick = now
                self.last_tick = now

    def _holders(self, status: pb.OrderStatus) -> None:
        working = status.status in (
            S.ORDER_STATUS_CODE_FETCHING,
            S.ORDER_STATUS_CODE_DELIVERING,
            S.ORDER_STATUS_CODE_AT_STATION,
            S.ORDER_STATUS_CODE_RETURNING,
        )
        robot = status.robot_id
        if working and robot and self.holder.get(robot) != status.order_id:
            self.holder[robot] = status.order_id
            self.still_since[robot] = int(status.sim_ms)  # idle time before does not count
        elif not working and robot and self.holder.get(robot) == status.order_id:
            del self.holder[robot]

    def _robots(self, states: pb.RobotStates) -> None:
        """Once per sim second: who moved, and for how long each job holder stood still."""
        now = int(states.sim_ms)
        if now - self._states_ms < 1000:
            return
        self._states_ms = now
        for robot in states.robots:
            here = (robot.pose.x, robot.pose.y)
            before = self.position.get(robot.id)
            if before is None or abs(here[0] - before[0]) + abs(here[1] - before[1]) > 0.05:
                self.position[robot.id] = here
                self.still_since[robot.id] = now
                self.plans_while_still[robot.id] = 0
            elif robot.id in self.holder:
                still = (now - self.still_since.get(robot.id, now)) / 1000
                self.longest_still_s = max(self.longest_still_s, still)
                if still > self.stuck_s:
                    self.stuck.add(robot.id)
                    self.stuck_state[robot.id] = {
                        "id": robot.id,
                        "node": robot.node,
                        "motion": pb.MotionState.Name(robot.motion).removeprefix("MOTION_STATE_"),
                        "mode": pb.RobotMode.Name(robot.mode).removeprefix("ROBOT_MODE_"),
                        "plan": robot.plan_id,
                        "delay_ms": int(robot.delay_ms),
                        "carried_rack": robot.carried_rack,
                        "order_status": pb.OrderStatusCode.Name(
                            self.status.get(self.holder[robot.id], 0)
                        ).removeprefix("ORDER_STATUS_CODE_"),
                        "still_s": round(still, 1),
                        "speed": round(robot.speed, 4),
                        "plans_while_still": self.plans_while_still[robot.id],
                        **self._plan_view(robot, now),
                        "last_replans": list(self.last_replans.get(robot.id, ())),
                    }

    def _plan_view(self, robot: pb.RobotState, now: int) -> dict[str, Any]:
        """Where a robot's latest plan has it now and next: a planned wait or not."""
        plan = self.plans.get(robot.id)
        if plan is None or plan.plan_id != robot.plan_id or not plan.steps:
            return {}
        i = min(int(robot.plan_step), len(plan.steps) - 1)
        step = plan.steps[i]
        enter, leave = (step.enter_ms - now) / 1000, (step.exit_ms - now) / 1000
        view: dict[str, Any] = {
            "plan_age_s": round((now - plan.created_ms) / 1000, 1),
            "step": f"{i}/{len(plan.steps)} {step.resource} in {enter:+.1f} s, out {leave:+.1f} s",
        }
        if i + 1 < len(plan.steps):
            after = plan.steps[i + 1]
            view["next"] = f"{after.resource} at {(after.enter_ms - now) / 1000:+.1f} s"
        return view

    def job_legs(self) -> dict[str, dict[str, float | int | None]]:
        """How long the jobs of the run took, leg by leg (:func:`job_legs`)."""
        with self.lock:
            return job_legs(dict(self.reached_ms))

    def counts(self) -> dict[str, int]:
        """Orders by latest status, and the totals."""
        with self.lock:
            by = Counter(self.status.values())
            return {
                "offered": self.offered,
                "planned": len(self.planned),
                # Offered and neither planned nor failed: the backlog of unplanned jobs (also
                # orders whose first status has not come back yet).
                "unplanned": self.offered
                - len(self.planned)
                - by[S.ORDER_STATUS_CODE_FAILED]
                - by[S.ORDER_STATUS_CODE_CANCELLED],
                "in_progress": sum(
                    by[c]
                    for c in (
                        S.ORDER_STATUS_CODE_FETCHING,
                        S.ORDER_STATUS_CODE_DELIVERING,
                        S.ORDER_STATUS_CODE_AT_STATION,
                        S.ORDER_STATUS_CODE_RETURNING,
                    )
                ),
                "waiting_for_rack": self._waiting_for_rack(),
                "done": by[S.ORDER_STATUS_CODE_DONE],
                "failed": by[S.ORDER_STATUS_CODE_FAILED],
                "unseen": self.offered - len(self.status),
            }

    def _waiting_for_rack(self) -> int:
        """Unplanned orders whose rack another order holds (planned, not finished)."""
        ended = (
            S.ORDER_STATUS_CODE_DONE,
            S.ORDER_STATUS_CODE_FAILED,
            S.ORDER_STATUS_CODE_CANCELLED,
        )
        out = {
            self.rack_of[o]
            for o in self.planned
            if self.rack_of.get(o) and self.status.get(o) not in ended
        }
        return sum(
            1
            for o in self.offered_ids
            if o not in self.planned
            and self.status.get(o) not in ended
            and self.rack_of.get(o) in out
        )


_LEGS = {
    "waiting": (S.ORDER_STATUS_CODE_QUEUED, S.ORDER_STATUS_CODE_ASSIGNED),
    "fetching": (S.ORDER_STATUS_CODE_ASSIGNED, S.ORDER_STATUS_CODE_DELIVERING),
    "delivering": (S.ORDER_STATUS_CODE_DELIVERING, S.ORDER_STATUS_CODE_RETURNING),
    "returning": (S.ORDER_STATUS_CODE_RETURNING, S.ORDER_STATUS_CODE_DONE),
    "job": (S.ORDER_STATUS_CODE_ASSIGNED, S.ORDER_STATUS_CODE_DONE),
}
"""The legs :func:`job_legs` reports: from one order status to another."""


def job_legs(reached_ms: dict[tuple[str, int], int]) -> dict[str, dict[str, float | int | None]]:
    """How long jobs took, leg by leg, from ``reached_ms`` (the sim ms each order first
    reported each status): waiting for a robot, fetching the rack, taking it to the station
    and the pick, returning it, and the whole job from assignment to done (sim s; from the
    first report of one status to the first of the next; only jobs that got that far). A job
    that ends past the run is not counted, so the legs of a run shorter than a job are biased
    towards the short ones."""
    legs: dict[str, dict[str, float | int | None]] = {}
    for name, (a, b) in _LEGS.items():
        spans = sorted(
            (reached_ms[order, b] - at) / 1000
            for (order, status), at in reached_ms.items()
            if status == a and (order, b) in reached_ms
        )
        legs[name] = {
            "count": len(spans),
            "mean_s": round(statistics.fmean(spans), 1) if spans else None,
            "p50_s": _round(_percentile(spans, 0.5)),
            "max_s": _round(spans[-1] if spans else None),
        }
    return legs


def _elide_ids(detail: str) -> str:
    """A replan's detail with robot, worker, node and lane names and numbers elided, so
    that details of one kind count together."""
    detail = re.sub(r"\b[rh]\d+\b", "<id>", detail)
    detail = re.sub(r"\bc\d+_r\d+(\|c\d+_r\d+)?\b", "<place>", detail)
    return re.sub(r"\d+", "<n>", detail)


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _slope_per_min(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of (seconds, value) points, per minute."""
    if len(points) < 3:
        return None
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return None
    return round(60 * sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx, 2)


# --------------------------------------------------------------------------- one run


def default_rate(robots: int, layout: str = "large") -> float:
    """The default order rate, orders per second: ``LOAD`` times what ``robots`` can carry
    on ``layout`` (``large`` or ``default``: :data:`JOB_CYCLE_S`, :data:`JOB_CYCLE_S_DEFAULT`)."""
    cycle_s = JOB_CYCLE_S_DEFAULT if layout == "default" else JOB_CYCLE_S
    return LOAD * robots / cycle_s


def build_layout(kind: str, robots: int, workdir: Path) -> tuple[Path, Layout]:
    """The run's layout file: the large imported map (a charger per robot) or the default."""
    if kind == "default":
        layout = load_layout("default")
    elif kind == "large":
        layout = import_movingai(LARGE_MAP, stations=STATIONS, chargers=max(robots, 50))
    else:
        raise SystemExit(f"unknown layout {kind!r}: large or default")
    path = save_layout(layout, workdir / "layout.json")
    return path, layout


def scale_scenario(
    layout: Layout,
    robots: int,
    workers: int,
    duration_s: float,
    seed: int,
    rate: float,
    layout_ref: str = "",
) -> Scenario:
    """The run's scenario: ``robots`` on the chargers, ``workers`` with enough assignments
    for the run, and Poisson orders for random racks at ``rate`` per second."""
    return generate_scenario(
        layout,
        seed,
        robots=robots,
        humans=workers,
        duration_s=duration_s,
        order_interval_s=1.0 / rate,
        assignments_per_human=max(30, int(duration_s / 20)),
        layout_ref=layout_ref,
        name=f"scale-r{robots}-h{workers}",
    )


def run_stack(robots: int, options: Options, workdir: Path) -> dict[str, Any]:
    """Run the whole stack once with ``robots`` robots; the measured figures."""
    workdir.mkdir(parents=True, exist_ok=True)
    layout_path, layout = build_layout(options.layout, robots, workdir)
    rate = (
        options.rate * robots / options.robots
        if options.rate
        else default_rate(robots, options.layout)
    )
    scenario = scale_scenario(
        layout, robots, options.workers, options.duration, options.seed, rate, str(layout_path)
    )
    scenario_path = save_scenario(scenario, workdir / "scenario.json")
    site = f"scale{secrets.token_hex(4)}"
    router_port, http_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{router_port}"
    env = {
        "AISLE_SITE": site,
        "AISLE_CONNECT": endpoint,
        "AISLE_LAYOUT": str(layout_path),
        "AISLE_LOG_LEVEL": options.log_level,
        "AISLE_API_TOKEN": secrets.token_hex(16),
        "AISLE_DATABASE_URL": f"sqlite:///{workdir / 'gateway.db'}",
        "AISLE_PORT": str(http_port),
    }
    router = _spawn("router", ["router", "--listen", endpoint], workdir, env)
    children: list[Child] = []
    monitor = Monitor(stuck_s=options.stuck_s)
    session = None
    try:
        wait_for_port(router_port, 20.0)
        session = open_session(zenoh_config(ServiceSettings(site=site, connect=[endpoint])))
        keys = Keys(site)
        bus = Bus(session, keys, name="scale-monitor")
        bus.subscribe_routes(
            [
                (keys.order_status(), pb.OrderStatus),
                (keys.orders_new(), pb.Order),
                (keys.events("replan"), pb.Event),
                (keys.events("human_replan"), pb.Event),
                (keys.robot_command(), pb.RobotCommand),
                (keys.health(), pb.ServiceHealth),
                (keys.clock_tick(), pb.ClockTick),
                (keys.robot_states(), pb.RobotStates),
                (keys.plan(), pb.TimedPlan),
            ],
            monitor.on_message,
        )
        for name in SERVICES:
            args = [name, "--interrupt", options.interrupt] if name == "hap" else [name]
            children.append(_spawn(name, args, workdir, env))
        _wait_registered(bus, children, ("fleet", "hap", "hir"), timeout=180.0)
        wait_for_port(http_port, 60.0)
        sim_args = ["sim", "--scenario", str(scenario_path), "--clock", "realtime"]
        sim_args += ["--speed", str(options.speed), "--human-plans", "hap"]
        sim_args += ["--steps-per-tick", str(options.steps_per_tick)]
        sim = _spawn("sim", sim_args, workdir, env)
        children.insert(0, sim)
        return _measure(monitor, children, sim, robots, rate, options)
    finally:
        _stop(children)
        if session is not None:
            session.close()
        _stop([router])


def _wait_registered(
    bus: Bus, children: list[Child], names: tuple[str, ...], timeout: float
) -> None:
    """Wait until every one of ``names`` declared its clock participant token."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = {key.rsplit("/", 1)[-1] for key in bus.alive_now(bus.keys.clock_participant())}
        if set(names) <= alive:
            return
        for child in children:
            if child.proc.poll() is not None:
                raise RuntimeError(f"{child.name} exited early:\n{child.tail()}")
        time.sleep(0.5)
    raise TimeoutError(f"services not registered on the clock after {timeout} s: {names}")


def _measure(
    monitor: Monitor, children: list[Child], sim: Child, robots: int, rate: float, o: Options
) -> dict[str, Any]:
    """Sample until the simulator finishes its duration; then the figures."""
    started = time.monotonic()
    series: list[dict[str, Any]] = []
    memory: dict[str, list[float]] = {c.name: [] for c in children}
    peak: dict[str, float] = {}
    limit = o.duration / o.speed * 3 + 120  # the simulator stops itself; this is a safety net
    while sim.proc.poll() is None:
        if time.monotonic() - started > limit:
            raise TimeoutError(f"the simulator did not finish in {limit:.0f} s")
        for child in children:
            if child.proc.poll() is not None and child is not sim:
                raise RuntimeError(f"{child.name} died during the run:\n{child.tail()}")
        time.sleep(SAMPLE_S)
        row: dict[str, Any] = {"t_s": round(time.monotonic() - started, 1)}
        with monitor.lock:
            tick = monitor.last_tick
            fleet = dict(monitor.health.get("fleet", {}))
        row["sim_s"] = round(tick[1] / 1000, 1) if tick else 0.0
        row.update(monitor.counts())
        row["fleet_queued"] = fleet.get("queued_orders")
        row["busy_robots"] = fleet.get("busy_robots")
        row["failed_robots"] = fleet.get("failed_robots")
        row["fleet_lead_ms"] = fleet.get("plan_lead_ms")
        row["fleet_robots"] = {
            k.removesuffix("_robots"): fleet.get(k)
            for k in ("held_robots", "interrupted_robots", "evading_robots", "planless_robots")
        }
        row["fleet_searches"] = {
            k.removeprefix("searches_"): v for k, v in fleet.items() if k.startswith("searches_")
        }
        row["fleet_requests"] = {
            k.removeprefix("requests_"): v for k, v in fleet.items() if k.startswith("requests_")
        }
        row["fleet_table"] = {
            k.removeprefix("table_"): v for k, v in fleet.items() if k.startswith("table_")
        }
        for child in children:
            mem = proc_memory_mb(child.proc.pid)
            if "rss" in mem:
                memory[child.name].append(mem["rss"])
                peak[child.name] = max(peak.get(child.name, 0.0), mem.get("hwm", 0.0))
        row["rss_mb"] = {name: values[-1] for name, values in memory.items() if values}
        row["cpu_s"] = {
            child.name: cpu for child in children if (cpu := proc_cpu_s(child.proc.pid)) is not None
        }
        series.append(row)
    time.sleep(3 * SAMPLE_S)  # the last statuses and health beacons
    for child in children:  # the sim has exited: its peak is the last sampled one
        mem = proc_memory_mb(child.proc.pid)
        if "hwm" in mem:
            peak[child.name] = mem["hwm"]
    return _figures(monitor, series, memory, peak, robots, rate, o, sim)


def _figures(
    monitor: Monitor,
    series: list[dict[str, Any]],
    memory: dict[str, list[float]],
    peak: dict[str, float],
    robots: int,
    rate: float,
    o: Options,
    sim: Child,
) -> dict[str, Any]:
    counts = monitor.counts()
    with monitor.lock:
        latencies = [us / 1000 for us in monitor.latencies_us]
        health = {k: dict(v) for k, v in monitor.health.items()}
        replans = dict(monitor.replans)
        first, last = monitor.first_tick, monitor.last_tick
        stuck, longest_still = sorted(monitor.stuck), monitor.longest_still_s
        stuck_states = [monitor.stuck_state[r] for r in stuck]
    sim_health = health.get("sim", {})
    cycles = sim_health.get("cycles", 0)
    half = [r for r in series if r["sim_s"] >= o.duration / 2]
    done_half = [(r["sim_s"], r["done"]) for r in half]
    backlog_slope = _slope_per_min(
        [(r["sim_s"], r["unplanned"] - r["waiting_for_rack"]) for r in half]
    )
    unplanned_slope = _slope_per_min([(r["sim_s"], r["unplanned"]) for r in half])
    completed_rate = None
    if len(done_half) >= 2 and done_half[-1][0] > done_half[0][0]:
        span = done_half[-1][0] - done_half[0][0]
        completed_rate = round((done_half[-1][1] - done_half[0][1]) / span, 3)
    wall = last[0] - first[0] if first and last else 0.0
    sim_factor = round((last[1] - first[1]) / 1000 / wall, 3) if first and last and wall else None
    final_backlog = counts["unplanned"] - counts["waiting_for_rack"]
    keeps_up = (
        backlog_slope is not None
        and backlog_slope <= max(1.0, 0.02 * rate * 60)
        and final_backlog <= max(10, rate * 30)
    )
    return {
        "robots": robots,
        "workers": o.workers,
        "layout": o.layout,
        "duration_s": o.duration,
        "speed": o.speed,
        "offered_rate_per_s": round(rate, 3),
        "completed_rate_per_s_second_half": completed_rate,
        "orders": counts,
        "keeps_up": keeps_up,
        "backlog_slope_per_min_second_half": backlog_slope,
        "unplanned_slope_per_min_second_half": unplanned_slope,
        "plan_latency_ms": {
            "count": len(latencies),
            "p50": _round(_percentile(latencies, 0.50)),
            "p95": _round(_percentile(latencies, 0.95)),
            "max": _round(max(latencies) if latencies else None),
        },
        "replans_by_cause": replans,
        "replans_by_reason": dict(monitor.replan_reasons.most_common(15)),
        "human_replans_by_cause": dict(monitor.human_replans),
        "robot_commands": dict(monitor.commands),
        "job_legs_s": monitor.job_legs(),
        "robots_stuck": {
            "bound_s": o.stuck_s,
            "count": len(stuck),
            "ids": stuck[:20],
            "longest_still_with_job_s": round(longest_still, 1),
            # what the simulator said of each when last seen stuck, to tell why
            "by_motion": dict(Counter(s["motion"] for s in stuck_states)),
            "states": stuck_states[:40],
        },
        "sim": {
            "exit_code": sim.proc.returncode,
            "cycles": cycles,
            "cycle_overruns": sim_health.get("cycle_overruns"),
            "overrun_fraction": round(sim_health.get("cycle_overruns", 0) / cycles, 4)
            if cycles
            else None,
            "cycle_max_late_ms": sim_health.get("cycle_max_late_ms"),
            "cycle_resyncs": sim_health.get("cycle_resyncs"),
            "sim_s_per_wall_s": sim_factor,
            "collisions": sim_health.get("collisions"),
            # a robot's safety stop for a worker within region 1: what --interrupt trades
            "encounters": sim_health.get("encounters"),
            "robot_deliveries": sim_health.get("robot_deliveries"),
            "human_deliveries": sim_health.get("human_deliveries"),
            "plans_rejected": sim_health.get("plans_rejected"),
        },
        "fleet": {
            k: health.get("fleet", {}).get(k)
            for k in (
                "ticks_skipped",
                "plans",
                "jobs_kept",
                "queued_orders",
                "busy_robots",
                "short_cycles",
                "deferred_robots",
                "urgent_robots",
                "plan_lead_max_ms",
                "withdrawn_plans",
                "plans_kept_ahead",
                "resumed_plans",
                "held_robots",
                "failed_robots",
                "interrupted_robots",
                "evading_robots",
                "safety_stopped_robots",
                "planless_robots",
                *(
                    k
                    for k in health.get("fleet", {})
                    if k.startswith(("table_", "searches_", "requests_"))
                ),
            )
        },
        "peak_memory_mb": peak,
        "memory_mb": {
            name: {
                "middle": values[len(values) // 2] if values else None,
                "end": values[-1] if values else None,
                "growth_second_half": round(values[-1] - values[len(values) // 2], 1)
                if values
                else None,
            }
            for name, values in memory.items()
        },
        "cpu_share_second_half": _cpu_share(half),
        "series": series,
    }


def _cpu_share(half: list[dict[str, Any]]) -> dict[str, float]:
    """Per service, the share of one core it used over the second half (wall-clock)."""
    if len(half) < 2 or half[-1]["t_s"] <= half[0]["t_s"]:
        return {}
    first, last = half[0]["cpu_s"], half[-1]["cpu_s"]
    wall = half[-1]["t_s"] - half[0]["t_s"]
    return {name: round((last[name] - first[name]) / wall, 2) for name in last if name in first}


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark (and its baseline) and write the result file."""
    options = parse_options(argv)
    calibration = calibrate()
    with tempfile.TemporaryDirectory(prefix="aisle-scale-") as tmp:
        work = Path(options.keep or tmp)
        runs = {}
        if options.baseline_robots:
            runs["baseline"] = run_stack(options.baseline_robots, options, work / "base")
        runs["load"] = run_stack(options.robots, options, work / "load")
    load = runs["load"]
    lat = load["plan_latency_ms"]
    summary = (
        f"{load['robots']} robots / {load['workers']} workers, {load['duration_s']:.0f} s: "
        f"keeps up {load['keeps_up']}, planned {load['orders']['planned']} of "
        f"{load['orders']['offered']}, unplanned at end {load['orders']['unplanned']} "
        f"({load['orders']['waiting_for_rack']} waiting for their rack), "
        f"plan p95 {lat['p95']} ms max {lat['max']} ms, "
        f"sim overruns {load['sim']['cycle_overruns']}/{load['sim']['cycles']}"
    )
    if "baseline" in runs:
        base = runs["baseline"]
        summary += (
            f"; baseline {base['robots']} robots: plan p95 {base['plan_latency_ms']['p95']} ms, "
            f"overruns {base['sim']['cycle_overruns']}/{base['sim']['cycles']}"
        )
    data = {
        "summary": summary,
        "options": {k: getattr(options, k) for k in Options.__dataclass_fields__},
        "calibration": calibration,
        **runs,
    }
    if options.out:
        import json

        Path(options.out).write_text(json.dumps(data, indent=1) + "\n")
    else:
        write_result(NAME, data)
    print(summary, flush=True)
    return data


if __name__ == "__main__":
    main()

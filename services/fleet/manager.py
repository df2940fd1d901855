"""The fleet manager: orders to robot jobs, robots planned on one reservation table (pure).

:class:`FleetManager` holds the only reservation table of the system (``ReservationTable``
of :mod:`services.fleet.planner`) and the fleet's view of the world. It is driven once per
cycle: :meth:`FleetManager.observe` with the simulator's robot states and events, then
:meth:`FleetManager.step`, which returns what to publish (timed plans, order statuses,
replan events). The bus adapter (:mod:`services.fleet.service`) only moves messages.

Robot internal states (the paper's): ``IDLE`` at a charger without a job; ``BUSY`` with a
job; ``FREE`` without a job, driving to a charger; ``INTERRUPTED`` must be replanned (by a
human action, a delay, a lost plan); ``FAILED`` no plan was found, retried every
``retry_ms``. ``DECOMMISSIONED`` robots get no work and keep their node reserved.

Choices where the notes leave room:

* **Assignment**: travel-cost greedy. Orders are taken by priority, then arrival; each goes
  to the available robot (idle, or free and driving home) with the shortest reservation-free
  driving distance to the rack (for a SKU, over every free rack holding it).
* **Stations**: an order without a station is given the least loaded one when it is
  assigned, and its delivery goes, once the rack is lifted, to the station the robot would
  reach first: the later of its driving time there (at top speed) and the end of the
  station's bookings (robots planned to stand there for a pick). Robots delivering to the
  station chosen at assignment crossed the 800-robot map from end to end, and stood in line
  in front of it while nearer stations were free.
* **Search budget**: a robot's search stops after ``plan_expansions`` states (counted, not
  timed, so that lockstep runs do not depend on the machine), so that a robot with no way
  to its goal costs a cycle little. A search that gave up on its budget is retried with
  twice the budget, up to ``max_plan_expansions``, until one finds a plan: a loaded robot's
  route across the large map from a station to storage far away needed 9,200 expansions,
  and with 8,000 at every attempt the robot stood at the station for minutes (one robot of
  the 50-robot baseline for 491 s), retried every ``retry_ms`` at the cost of a whole budget
  each time, while the robots queued behind it waited for the station.
* **When to replan** (each is published as a Replan event with its cause): a new phase of a
  job (``NEW_JOB``); a robot more than ``delay_replan_ms`` late on its plan (``DELAY``, at
  most once per ``delay_replan_ms``; below the planner's 1 s margin, since a robot later than
  the margin runs into the next robot's reservation; a late robot evading a worker, slowed
  down near them, is replanned to the same refuge, ``EVASION``: see "Late robots"); a plan
  the simulator rejected or lost (``RESTART``); a failed robot's retry (``FAILED_RETRY``);
  robots moved by the repair step of the planner when planning another one (``NEW_JOB``
  with a detail naming the robot it made room for).
* **Late robots**: a late robot driving on is planned from where it is; only if no plan is
  found so does it stand firm (:meth:`FleetManager._stand_firm`: stopped, its place held,
  the robots whose plans pass through or beside that place in the next ``park_ms``
  planned again around it) and get planned from there. A robot standing while late, in a
  safety stop or evading stands firm first, as before. Standing firm first every time,
  each delay replan had cost the plans of every robot due through the late one's place in
  the next minute: in lockstep (``python -m benchmarks.fleet_cpu --duration 900
  --baseline-robots 0``, 800 robots) 4,681 plans, 1,177 delay replans, 135 retries of
  failed robots and 547 orders done before, 4,275, 753, 53 and 562 after, with 5 % less
  of the fleet's CPU (the two side by side on the two cores). A robot standing firm to be
  planned again at once holds its place only ``late_hold_ms`` (10 s), and only the robots
  due there meanwhile are planned around it: by then it has left, or no plan was found
  for it and it fails, its place held for the park as a failed robot's is. A robot held
  for a worker holds its place for ``held_hold_ms`` (12 s; held longer, its place is
  extended as a goal's, from ``hold_refresh_ms`` before the end, for as long as it is
  held): the human-aware planner releases it once the worker is planned, within its
  ``stop_timeout_ms`` (3 s) and a request or two. Held for ``held_release_ms`` (30 s),
  each interruption planned again every robot due through its held places in that half
  minute: with intention recognition and the requests charged to the fleet
  (``python -m benchmarks.fleet_starved --share 0.5 --baseline-share 0 --duration 900
  --hap-mode phir --requests charged``, side by side), an interruption took the fleet
  27 ms before (522 of them), 17 ms after (442). Held for the park, each had
  moved every robot due through its place in the next minute, their due times spread
  evenly over it; at half a core (``python -m benchmarks.fleet_starved --share 0.5
  --baseline-share 0 --duration 900``, the two side by side) 5,843 plans, 1,846 delay
  replans, 456 orders done, 67 robots failed and 25 still for over 120 s before, 5,505,
  1,511, 468, 45 and 8 after. A robot no plan was found for holds its place for
  ``failed_hold_ms`` (12 s, past its retry after ``retry_ms``), renewed by each retry that
  fails and extended as a goal's while it stands failed: held for the park, each failure
  had every robot due through its place in the next minute planned again (in the
  real-time 1800 s run at 800 robots, 14 % of the fleet's profile samples from 700 s on),
  though the robot mostly left at a retry long before. So do, for ``late_hold_ms``, a
  robot whose plan is gone (stopped by someone, rejected), planned again at once as an
  interrupted robot, and one in a safety stop, planned again once the worker has gone;
  each place is extended as a goal's while the robot still stands so (held for the park,
  a safety stop that outlasted it left the robot standing unreserved), and a robot whose
  extension is taken (someone was planned through where it stands) stands firm for
  ``goal_hold_ms``, as long as an extension would have held it, not for the park.
* **Released onto the plan it waited on**: a robot interrupted for a worker while it
  waited on a node, on the plan it reports, is released (:meth:`replan_robots`, or its hold
  expiring) onto the rest of that plan from where it stands, if it stands there still,
  its wait there is not over by the time the plan arrives, and every step left is still
  free, the worker's windows included; only otherwise is it planned again (its plan was
  made before the worker's windows, and a robot due through its place meanwhile is planned
  around it: the table holds). No search: in the 1800 s real-time run at 800 robots the
  releases, every released robot planned again, were 18 % of the fleet's profile samples
  from 700 s on, single requests for 17 to 46 robots taking 1 to 6.6 s, all other
  robots waiting meanwhile. Counted as ``resumed_plans``; their plans are sent as
  ``HUMAN_PLAN`` replans with the detail "released onto the plan it waited on", and are not
  searches, so not in the plan latencies.
* **Real time** (:class:`RealTime`, given to :meth:`FleetManager.step` by the service when
  the clock is not lockstep; lockstep runs have neither allowance: the simulator waits for
  the fleet, and results must not depend on the machine):

  - *A cycle's budget*: the cycle stops moving robots on once ``budget_s`` of wall time is
    spent (half of it while orders wait), and then assigns orders until the budget is
    spent (at least one robot and one order per cycle); every robot still keeps its
    reservations. The next cycle starts with the robots not reached (round-robin).
    Whatever a robot waits for (its next phase, a delay replan, a retry) is a condition of
    its state, checked again each cycle, so deferring it loses nothing; but robots late
    enough to be replanned go first, before the round-robin (``urgent_robots`` counts
    them): waiting for their turn, they ran into others' reservations. They get at most
    ``URGENT_SHARE`` of the robots' time (at least one robot), and the round-robin the rest
    (at least one robot), so that it always moves on: taking every late robot first, a
    fleet short of CPU (800 robots, the stack on half a core) spent whole cycles on late
    robots and their neighbours' replans, the round-robin stood still, and robots that had
    reached their goal, been interrupted or failed waited minutes for their next plan: 325
    robots still for over two minutes while holding a job, and the late robots they held
    up made the next cycles' late ones. With the fleet on a quarter of a core
    (``benchmarks/fleet_starved.py``, 800 robots, 900 s, seeds 1 and 2), late robots first
    without a bound got 62 and 109 orders done, 181 and 272 robots failed at the end; within
    half of the time 164 and 118, 107 and 148; within three quarters 169 and 157, 127 and
    133. Collisions were few either way (1 and 0, 2 and 2, 1 and 3), so the late robots keep
    the larger share. The robots then are
    planned from states at most a cycle old: an overloaded fleet that worked through every
    robot in one cycle took seconds, and planned robots from where they had been (the
    simulator rejected those plans, which made more work). Orders get their share of each
    cycle: given one turn per lap over the robots, they had waited for seconds per
    assignment at 800 robots, and the backlog grew by 140 orders a minute.
  - *A robot drives on while it is planned*: a robot following the plan last sent to it
    is planned again from where that plan puts it ``commit_ms`` later, not from where it
    was seen. The new plan begins with the steps of the current one up to the first lane
    the robot may still be on then (kept as they are: reserved, timed alike), and the
    search starts on that lane; the simulator adopts the plan where the robot is, the
    steps it has already driven skipped. Planned from where they had been seen, robots
    had driven on by the time their plans came (500 of 3,600 plans rejected at 800
    robots, each robot then stopped and planned again). The kept steps must still be free
    (a worker's block may have come since); if they are not, or the plan cannot be
    followed that far ahead, the robot is planned from where it is, as in lockstep. The
    robots the planner's repair may move are then those not under way by that time.
  - *A plan starts when it arrives*: a plan starts ``lead_ms`` after the cycle's states,
    which covers its way to the simulator while the fleet keeps up (a cycle a tick, 100 ms).
    A fleet running late comes to the next cycle later, and that cycle's plans reach the
    robots as late: in real time a plan starts after the longest of the last
    ``LEAD_CYCLES`` gaps between cycles (in sim time) instead, if that is longer, up to
    ``RealTime.max_lead_ms``, and a robot planned again keeps its current plan that far
    ahead at least (``commit_ms`` raised to it). A robot standing on a node when it is
    planned then waits for its plan's start instead of starting late on it (one on a lane
    keeps ``lead_ms``: its plan from the lane is timed from rest, and it would reach the next
    node early). Starting ``lead_ms`` after states that were 0.8 s old by the time its plan
    came, it was late by the time it reached the next node, past ``delay_replan_ms``, and
    was planned again, as late (8 robots, cycles 0.8 s apart: 12 delay replans and 2
    deliveries in 90 s, now none and 4, in the test
    ``test_a_fleet_running_late_starts_its_plans_when_they_arrive``). At 800 robots most
    delay replans of a late fleet have another cause (``python -m benchmarks.fleet_cpu
    --cycle-steps 8``: 2,400 with the lead, 2,429 without). ``lead_ms`` and
    ``lead_max_ms`` (the longest so far) are in the health beacon. Lockstep keeps
    ``lead_ms``: there, plans reach the simulator before its next step (the same plans as
    before: ``fleet_cpu``'s digest).
  - *A late robot stops at the next node*: the simulator lets a robot more than its
    ``late_stop_ms`` late on its plan go no further than the next node (its reservations
    beyond were made for earlier times), and the fleet knows that bound
    (``RealTime.late_stop_ms``). Such a robot driving along a lane is planned again from
    that node: its plan keeps the lane, as late as the robot is, and then leaves the node
    once the plan has reached it (the cycle's lead from now; ``PlanRequest.depart_ms``).
    Kept as far ahead as a robot on time, its plan had it drive on past the node while the
    plan was on its way; the robot, stopped there meanwhile, was late again when it came,
    and most of a late fleet's delay replans were such robots, planned again and again. A
    fleet coming to a cycle every 0.8 s (``python -m benchmarks.fleet_cpu --cycle-steps 8
    --duration 900 --baseline-robots 0``) made 6,009 plans, 2,400 of them delay replans,
    for 507 orders done; with this 5,194, 1,683 and 544 (and with "Late robots" too 4,831,
    1,268 and 534), at the price of 21 plans the simulator rejected against 6 (robots
    that drove on past the node after all: each is planned again, ``RESTART``).
  - *A plan's way to the robot*: a stopped robot that does not report the plan last sent
    to it is taken to have lost it (and is replanned, ``RESTART``) only ``plan_ack_ms``
    after it was sent. States published before the plan reached the simulator still
    name the old one; at 800 robots, taking those for a lost plan made a third of all
    replans. A plan the simulator rejects is reported at once (``plan_rejected``).
  - *Released robots are planned inside the request*, even in real time: a worker's
    interruption holds up to 200 robots at 800 (those near the worker's path), and planning
    them takes the fleet seconds, in which it publishes nothing (logged as a ``slow
    request``). Planned instead in the cycles, within the budget, the robots waited, and
    were interrupted again before their turn: 286 robots held at the end of a 300 s run,
    48 and 36 robots stuck for over two minutes in two runs.
* **Goals are held, not forever**: a plan holds its goal for ``goal_hold_ms``; a robot that
  is still standing there when fewer than ``hold_refresh_ms`` remain gets its hold extended.
  A picking station is held for the pick and ``station_hold_ms`` more (its hold is extended
  when fewer than half of that remain): its robot's return plan is made as soon as the pick
  is reported done, so a longer hold only keeps the next robot out. Holding a station for
  the pick and ``goal_hold_ms`` (25 s a visit) let the 40 stations of the large map take
  1.6 robots a second, fewer than the 1.9 orders a second of the 800-robot benchmark: robots
  were planned to stations up to 13 minutes ahead, waited for them in the aisles, and by
  480 s every robot held a delivery and the warehouse stood still.
  Idle robots at chargers keep a rolling reservation of their charger, and a robot held
  for a worker keeps the place it was stopped on for as long as it is held. An idle robot
  planned again on its charger (around a worker's windows, after a safety stop) stays
  there without a search (see :meth:`FleetManager._stay_home`).
* **Holds expire**: a robot interrupted for a worker is held until the human-aware planner
  releases it (:meth:`FleetManager.replan_robots`), which it does within a few seconds, once
  the worker is planned; each interruption renews the hold. One still held
  ``held_release_ms`` after its last interruption is released by the fleet itself (logged),
  planned around whatever the table holds for the workers. Without it, a robot whose
  release never came (the planner's interrupt request timed out after the fleet had carried
  it out, so the planner never learnt which robots it held; or the planner restarted)
  stood for good.
* **An interruption stops its robots together**: the plans of every robot in one request
  are released before any of them holds its place. Each standing firm in turn, the plans
  of those after it (already held, so not moved) kept its place from it from where they
  would have passed it: in a 900 s run at 800 robots, each of the 86 places that could not
  be reserved was taken by held robots standing elsewhere.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from services.common.layout import Layout, NodeKind, Station
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph, is_lane
from services.fleet.distances import DistanceTable, FastMotionModel
from services.fleet.jobs import Job, Phase
from services.fleet.planner import (
    FreeOptimum,
    NoPlan,
    Plan,
    PlannerConfig,
    PlanRequest,
    ReservationConflict,
    ReservationTable,
    Step,
    to_timed_plan,
)
from services.fleet.timeline import BUSY_KINDS, FOREVER, Kind

log = logging.getLogger("aisle.fleet")

LATENCIES_KEPT = 10_000  # plan latencies kept for inspection (memory stays bounded)
FINISHED_KEPT = 20_000  # finished orders remembered (their last status only), the oldest
# forgotten first: enough to answer a re-sent order with its status rather than run it again
PRUNE_KEEP_MS = 10_000  # reservations that ended this long ago are forgotten ...
PRUNE_EVERY_MS = 15_000  # ... this often. An interval that ended cannot conflict with a plan
# starting now, so pruning only saves memory and the time of reading long timelines. Each
# prune visits every timeline written by something that has ended since the last one, and a
# timeline near a busy aisle is written by many plans: every 5 s, each was visited up to three
# times as often, and pruning was a tenth of the fleet's CPU at 800 robots (same plans either
# way: benchmarks/fleet_cpu.py's digest)
PRUNE_SHARE = 0.2  # of a real-time cycle's budget, at most, for pruning (the rest: next cycles)
LEAD_CYCLES = 10  # a real-time plan's lead covers the longest of this many gaps between cycles
URGENT_SHARE = 0.75  # of a real-time cycle's time for robots, at most, for the late ones first
_EVASION_CANDIDATES = 12  # nodes tried per robot in the evasive manoeuvre, nearest first
_PHYSICAL = (Kind.PHYSICAL,)
_STANDING = (pb.MOTION_STATE_STOPPED, pb.MOTION_STATE_WAITING)
_WAITS = (pb.STEP_ACTION_MOVE, pb.STEP_ACTION_HOLD)  # steps a robot may wait on, no action


def _failure_class(reason: str) -> str:
    """``budget`` when a search gave up (its expansion, time or repair budget spent: a plan
    may exist), else ``blocked`` (none exists in the free windows)."""
    return "budget" if "budget exhausted" in reason else "blocked"


def _human_owner(human_id: str) -> str:
    return f"human:{human_id}"


MODE = {
    "idle": pb.ROBOT_MODE_IDLE,
    "busy": pb.ROBOT_MODE_BUSY,
    "free": pb.ROBOT_MODE_FREE,
    "interrupted": pb.ROBOT_MODE_INTERRUPTED,
    "failed": pb.ROBOT_MODE_FAILED,
    "decommissioned": pb.ROBOT_MODE_DECOMMISSIONED,
}


@dataclass(frozen=True, slots=True)
class FleetConfig:
    """Knobs of the fleet manager (ms)."""

    lead_ms: int = 100  # a plan starts this long after the cycle it is made in
    goal_hold_ms: int = 15_000
    hold_refresh_ms: int = 6_000
    station_hold_ms: int = 6_000  # a station, after the pick (see "Goals are held")
    delay_replan_ms: int = 600  # under the planner's 1 s margin: later, others' plans are hit
    retry_ms: int = 3_000
    park_ms: int = 60_000  # rolling reservation of a robot standing without a plan
    late_hold_ms: int = 10_000  # ... of a late robot stopped to be planned again at once
    failed_hold_ms: int = 12_000  # ... of a failed robot (then extended while it stays failed)
    held_release_ms: int = 30_000  # a hold this old (since its last interruption) expires
    held_hold_ms: int = 12_000  # the place of a robot interrupted for a worker (then extended)
    failing_warn_ms: int = 60_000  # a robot no plan was found for this long is logged, once
    planless_ms: int = 10_000  # a robot with work standing this long without a plan is planned
    plan_expansions: int = 8_000  # search budget per robot (states expanded, not seconds:
    # lockstep runs must not depend on the machine's speed); a robot that gets no plan within
    # it fails and is retried, instead of a failing search exploring for seconds
    max_plan_expansions: int = 64_000  # ... doubled at each retry after giving up, up to this
    refuge_expansions: int = 16_000  # the evasive manoeuvre: a robot's refuge searches stop
    # once they have spent this in all (each search gets plan_expansions / 4, for up to four
    # route speeds, at up to _EVASION_CANDIDATES refuges: 96,000, and at 800 robots a robot
    # that found no refuge cost the fleet about a second)
    refuge_blocked: int = 3  # ... or once this many found no route at all (see _evade_one)
    planner: PlannerConfig = field(default_factory=PlannerConfig)


@dataclass(frozen=True, slots=True)
class RealTime:
    """The allowances of a real-time cycle (see "Real time" in the module docs)."""

    budget_s: float | None = 0.25
    """Wall time after which the robots not reached, and queued orders, wait (None: none)."""
    plan_ack_ms: int = 2_000
    """Sim time a robot may take to report the plan last sent to it."""
    commit_ms: int = 1_000
    """How far ahead a robot's current plan is kept when it is planned again: the time a
    plan may take to reach it (see "Real time" in the module docs; 0: not kept). Raised to
    the cycle's lead when that is longer (see "A plan starts when it arrives")."""
    max_lead_ms: int = 2_000
    """The most a plan's start is put off for a fleet running late (see "A plan starts when
    it arrives")."""
    late_stop_ms: int = 800
    """The simulator's ``late_stop_ms``: a robot later than this on its plan goes no further
    than the next node (see "A late robot stops at the next node"; 0: not known)."""


@dataclass
class RobotView:
    """What the fleet knows of one robot."""

    id: str
    resource: str = ""
    heading_to: str = ""  # on a lane: the node it drives towards
    motion: int = pb.MOTION_STATE_UNSPECIFIED
    carried_rack: str = ""
    sim_plan_id: str = ""  # the plan the robot says it executes
    reserved: Plan | None = None  # the table's plan behind ``plan_id``
    delay_ms: int = 0
    mode: str = "idle"
    job: str = ""  # order id
    plan_id: str = ""  # the last plan we sent
    plan_sent_ms: int = 0  # the sim time of the cycle that sent it
    goal: str = ""
    goal_action: int = pb.STEP_ACTION_HOLD
    retry_at_ms: int = 0
    last_delay_replan_ms: int = -(10**9)
    safety_stopped: bool = False
    replan_at_ms: int | None = None  # no plan found while it drove on: try again then
    held: bool = False  # interrupted by a human action: stays until told to replan
    held_since_ms: int = 0  # ... since then ...
    held_for: str = ""  # ... for this (the interruption's reason)
    planless_since_ms: int | None = None  # busy or free, yet without a plan, since then
    failing_since_ms: int | None = None  # no plan found for it since then (None: it has one)
    failures: int = 0  # ... in that many attempts
    expansions: int = 0  # the search budget of its next plan (0: plan_expansions)
    failing_warned: bool = False
    evading: bool = False  # driving to a node out of a human's way
    published: Plan | None = None  # the plan last published for it (None after a stop) ...
    published_id: str = ""  # ... its id ...
    published_ms: int = 0  # ... and the sim time of the cycle that published it
    resumable: Plan | None = None  # held while waiting on a node: the plan it waited on


@dataclass
class Outbox:
    """What one cycle of the fleet manager produced."""

    plans: list[pb.TimedPlan] = field(default_factory=list)
    commands: list[pb.RobotCommand] = field(default_factory=list)
    statuses: list[pb.OrderStatus] = field(default_factory=list)
    events: list[pb.Event] = field(default_factory=list)


class FleetManager:
    """Orders, jobs, robots and the reservation table (see the module docstring)."""

    def __init__(
        self, layout: Layout, config: FleetConfig | None = None, graph: ResourceGraph | None = None
    ) -> None:
        self.layout = layout
        self.config = config or FleetConfig()
        self.graph = graph or ResourceGraph.from_layout(layout)
        planner = self.config.planner
        # Goal-distance tables from scipy, bounded in number (see services.fleet.distances);
        # the assignment's travel costs use the same tables.
        self.model = FastMotionModel(
            self.graph, slow_speed=planner.slow_speed, quantum_ms=planner.time_quantum_ms
        )
        self.table = ReservationTable(self.graph, planner, model=self.model)
        self.model.prepare((*planner.route_speeds, None))  # None: stop-and-go (timed_route)
        self.robots: dict[str, RobotView] = {}
        self._in_order: list[RobotView] = []
        self.jobs: dict[str, Job] = {}  # every order known: the active and the finished kept
        self._active: dict[str, Job] = {}  # open, or finished but still held by a robot
        self._finished: deque[str] = deque()  # retired orders, oldest first
        self.queue: list[str] = []  # order ids waiting for a robot, in arrival order
        self.rack_at: dict[str, str] = {r.node: r.id for r in layout.racks.values()}
        self._rack_nodes: frozenset[str] | None = None  # rack_at's keys, until a rack moves
        self.rack_node: dict[str, str] = {r.id: r.node for r in layout.racks.values()}
        self.busy_racks: set[str] = set()
        self.storage_targets: set[str] = set()
        self.storage_nodes = sorted(
            n for n, node in layout.nodes.items() if node.kind == NodeKind.STORAGE
        )
        self.chargers = sorted(layout.chargers)
        # For membership: the layout's tuple made each _charger_for call 800 x 800 tests at
        # 800 robots, 8 % of the fleet's CPU in a profile of the scale benchmark.
        self._charger_nodes = frozenset(layout.chargers)
        self._station_nodes = frozenset(st.node for st in layout.stations.values())
        self.now_ms = 0
        self._pruned_ms = -(10**12)
        self.ignored_states = 0  # robot states of unknown robots or on unknown resources
        self.latencies_us: deque[int] = deque(maxlen=LATENCIES_KEPT)  # the latest plans
        self.plans_made = 0
        # Searches for a robot's plan, by outcome: how many, and the wall time they took (ms,
        # summed). A search that finds nothing spends its whole budget: under congestion the
        # failed searches are where a cycle's time goes.
        self.searches_ms = {"planned": 0.0, "budget": 0.0, "blocked": 0.0}
        self.searches = {"planned": 0, "budget": 0, "blocked": 0}
        # The human-aware planner's requests, by kind: how many, how many failed, and the
        # wall time they took (ms, summed). The fleet answers them between its cycles, in the
        # same process: their time is taken from the cycles'.
        self.requests: dict[str, int] = {}
        self.requests_failed: dict[str, int] = {}
        self.requests_ms: dict[str, float] = {}
        self.withdrawn_plans = 0  # queued plans whose reservations were gone (see flush)
        self.plans_kept_ahead = 0  # plans beginning with the robot's current plan (real time)
        self.resumed_plans = 0  # held robots released onto the plan they waited on
        self._holding = 0  # nesting of _hold_place replanning others
        self._plan_ack_ms = 0  # this cycle's RealTime.plan_ack_ms (0 in lockstep)
        self._commit_ms = 0  # this cycle's RealTime.commit_ms, or its lead (0 in lockstep)
        self._late_stop_ms = 0  # this cycle's RealTime.late_stop_ms (0 in lockstep)
        self.lead_ms = self.config.lead_ms  # this cycle's: how long after now a plan starts
        self.lead_max_ms = self.lead_ms  # the longest so far
        self._cycle_gaps: deque[int] = deque(maxlen=LEAD_CYCLES)  # sim ms between cycles
        self._last_cycle_ms: int | None = None
        self._next_robot = 0  # where the next cycle starts (a budgeted cycle's round-robin)
        self.deferred_robots = 0  # robots a budgeted cycle did not reach, summed over cycles
        self.short_cycles = 0  # cycles cut short by their budget
        self.urgent_robots = 0  # late robots a budgeted cycle took first, summed over cycles
        self._plan_ids = itertools.count(1)
        self._event_seq = itertools.count(1)
        self._out = Outbox()

    def robot_counts(self) -> dict[str, int]:
        """The robots by state, for the health beacon: with a job (``busy_robots``), held for
        a worker, failed (no plan found, retried), interrupted (to be planned again), evading
        a worker, in a safety stop, and with work but neither a plan nor a hold
        (``planless_robots``: the watchdog's). Where robots that stand without a plan are."""
        views = self.robots.values()
        return {
            "busy_robots": sum(1 for v in views if v.job),
            "held_robots": sum(1 for v in views if v.held),
            "failed_robots": sum(1 for v in views if v.mode == "failed"),
            "interrupted_robots": sum(1 for v in views if v.mode == "interrupted"),
            "evading_robots": sum(1 for v in views if v.evading),
            "safety_stopped_robots": sum(1 for v in views if v.safety_stopped),
            "planless_robots": sum(
                1 for v in views if v.mode in ("busy", "free") and not v.plan_id and not v.held
            ),
        }

    # inputs -----------------------------------------------------------------------------
    def sync_world(self, snapshot: pb.WorldSnapshot) -> None:
        """Adopt the simulator's world state (at start, or after a restart of either).

        Robots away from a charger are replanned (to a charger, or with their job once one
        is assigned); a robot found carrying a rack first takes it back to storage (a
        recovery job, not an order: nothing is published for it).
        """
        self.rack_at = {r.node: r.id for r in snapshot.racks if r.node}
        self.rack_node = {r.id: r.node for r in snapshot.racks}
        self._rack_nodes = None
        self.observe(snapshot.robots, [], adopt=True)
        for view in self._robots():
            if view.job:
                continue
            if view.carried_rack:
                station = min(self.layout.stations)
                job = Job(
                    order=pb.Order(id=f"recover-{view.carried_rack}"),
                    rack=view.carried_rack,
                    station=station,
                    robot=view.id,
                    phase=Phase.RETURN,
                    synthetic=True,
                )
                self.jobs[job.id] = self._active[job.id] = job
                self.busy_racks.add(job.rack)
                view.job, view.mode = job.id, "interrupted"
            elif view.resource not in self._charger_nodes:
                view.mode = "interrupted"

    def observe(
        self, states: pb.RobotStates, events: Iterable[pb.Event], *, adopt: bool = False
    ) -> None:
        """Take in the robots' states and the simulator's events of the last cycle.

        The fleet is the simulator's: robots are adopted from its world state
        (:meth:`sync_world`, ``adopt``) or, before any is known, from the first states. Later
        states of a robot never seen before, and states on a resource the layout does not
        have, are ignored and counted in ``ignored_states`` (a phantom robot would be given
        orders it can never deliver, and reservations where nothing stands).
        """
        self.now_ms = max(self.now_ms, int(states.sim_ms))
        adopt = adopt or not self.robots
        robots, known = self.robots, self.graph.lengths  # (every resource: ResourceGraph)
        for state in states.robots:
            # Each field read builds a new Python object from the message: read once.
            node, robot_id = state.node, state.id
            view = robots.get(robot_id)
            if node not in known or (view is None and not adopt):
                self.ignored_states += 1
                continue
            if view is None:
                view = robots[robot_id] = RobotView(robot_id)
            view.resource = node
            view.heading_to = state.heading_to
            view.motion = int(state.motion)
            view.sim_plan_id = state.plan_id
            view.delay_ms = int(state.delay_ms)
            carried = state.carried_rack
            if view.carried_rack and not carried and not is_lane(node):
                self.rack_at[node] = view.carried_rack
                self.rack_node[view.carried_rack] = node
                self._rack_nodes = None
            if carried and not view.carried_rack:
                self.rack_at.pop(self.rack_node.get(carried, ""), None)
                self.rack_node[carried] = ""
                self._rack_nodes = None
            view.carried_rack = carried
        for event in events:
            kind = event.WhichOneof("kind")
            if kind == "rack_delivered":
                self._rack_delivered(event.rack_delivered.robot_id)
            elif kind == "plan_rejected":
                view = self.robots.get(event.plan_rejected.robot_id)
                if view is not None and event.plan_rejected.plan_id == view.plan_id:
                    log.warning(
                        "plan rejected",
                        extra={"robot": view.id, "reason": event.plan_rejected.reason},
                    )
                    self._interrupt(view)

    def add_order(self, order: pb.Order) -> None:
        """Accept an order (or fail it at once, with the reason, if it names unknown things)."""
        known = self.jobs.get(order.id)
        if known is not None:  # a retry of an order we have: idempotent, but say where it is
            if known.log and not known.synthetic:
                self._out.statuses.append(known.log[-1])
            return
        job = Job(order=pb.Order())
        job.order.CopyFrom(order)
        job.station = order.station
        self.jobs[order.id] = self._active[order.id] = job
        problem = ""
        if bool(order.rack) == bool(order.sku):
            problem = "give exactly one of rack or sku"
        elif order.rack and order.rack not in self.layout.racks:
            problem = f"unknown rack {order.rack!r}"
        elif order.sku and order.sku not in self.layout.sku_index():
            problem = f"unknown sku {order.sku!r}"
        elif order.station and order.station not in self.layout.stations:
            problem = f"unknown station {order.station!r}"
        if problem:
            self._status(job, pb.ORDER_STATUS_CODE_FAILED, problem)
            return
        job.rack = order.rack
        self._status(job, pb.ORDER_STATUS_CODE_QUEUED)
        self.queue.append(order.id)

    def cancel(self, order_id: str, reason: str = "cancelled") -> bool:
        """Cancel an open order; a lifted rack still goes back to storage. False if unknown
        or already finished."""
        job = self.jobs.get(order_id)
        if job is None or not job.open:
            return False
        job.cancelled = True
        if job.phase == Phase.WAITING:
            self.queue.remove(order_id)
        elif job.phase == Phase.FETCH:
            view = self.robots[job.robot]
            self._finish_job(job, view)
            self._go_home(view)
        elif job.phase == Phase.DELIVER:
            self._start_return(job, self.robots[job.robot])
        self._status(job, pb.ORDER_STATUS_CODE_CANCELLED, reason)
        return True

    def decommission(self, robot_id: str) -> bool:
        """Take a robot out of service. A job still fetching its rack goes back to the queue;
        one whose rack the robot carries waits for the robot's recommission (the rack is on
        it)."""
        view = self.robots.get(robot_id)
        if view is None:
            return False
        job = self.jobs.get(view.job)
        if job is not None and job.phase == Phase.FETCH:
            self._requeue(job, "robot decommissioned")
        view.mode = "decommissioned"
        self._park(view)
        return True

    def recommission(self, robot_id: str) -> bool:
        """Put a decommissioned robot back into service."""
        view = self.robots.get(robot_id)
        if view is None or view.mode != "decommissioned":
            return False
        view.mode = "interrupted"
        return True

    # requests from the human-aware planner --------------------------------------------------
    def handle(self, request: pb.FleetRequest) -> pb.FleetReply:
        """Carry out one request of the human-aware planner; always returns a reply."""
        started = time.perf_counter()
        kind = request.WhichOneof("kind")
        reply = self._handle(request, kind)
        name = kind or "empty"
        self.requests[name] = self.requests.get(name, 0) + 1
        self.requests_ms[name] = (
            self.requests_ms.get(name, 0.0) + (time.perf_counter() - started) * 1000
        )
        if not reply.ok:
            self.requests_failed[name] = self.requests_failed.get(name, 0) + 1
        return reply

    def _handle(self, request: pb.FleetRequest, kind: str | None) -> pb.FleetReply:
        reply = pb.FleetReply(request_id=request.request_id, ok=True, sim_ms=self.now_ms)
        try:
            if kind == "interrupt":
                reply.robot_ids.extend(
                    self.interrupt(
                        list(request.interrupt.robot_ids),
                        request.interrupt.all,
                        request.interrupt.reason,
                    )
                )
            elif kind == "human_windows":
                windows = request.human_windows
                reply.robot_ids.extend(self.set_human_windows(windows.human_id, windows.windows))
            elif kind == "replan":
                planned, failed = self.replan_robots(
                    list(request.replan.robot_ids),
                    request.replan.all_held,
                    int(request.replan.cause) or pb.REPLAN_CAUSE_HUMAN_PLAN,
                )
                reply.robot_ids.extend(planned)
                reply.failed.extend(failed)
                reply.ok = not failed
            elif kind == "evade":
                evade = request.evade
                planned, failed = self.evade(
                    evade.human_id,
                    evade.windows,
                    list(evade.robot_ids),
                    first_failure_only=evade.first_failure_only,
                )
                reply.robot_ids.extend(planned)
                reply.failed.extend(failed)
                reply.ok = not failed
            elif kind == "clear_human":
                self.table.release(_human_owner(request.clear_human.human_id))
            else:
                reply.ok, reply.error = False, "empty request"
        except KeyError as exc:
            reply.ok, reply.error = False, f"unknown {exc}"
        if not reply.ok and not reply.error:
            reply.error = "no plan for " + ", ".join(reply.failed)
        return reply

    def interrupt(self, robot_ids: list[str], everyone: bool, reason: str) -> list[str]:
        """Stop robots where they are and hold them until :meth:`replan_robots`."""
        chosen = (
            [v.id for v in self._robots() if v.mode != "decommissioned"]
            if everyone
            else (robot_ids)
        )
        for robot_id in chosen:
            view = self.robots[robot_id]
            if not view.held:
                view.resumable = self._waiting_on(view)
            # Each interruption renews the hold (see "Holds expire").
            view.held, view.held_since_ms, view.held_for = True, self.now_ms, reason
        # All of them stop: none of their plans will be driven. Released one by one as each
        # stood firm, the plans of those after it (held, so not moved) kept its place from it
        # from where they would have passed it on.
        for robot_id in chosen:
            self.table.release(robot_id)
        # Each stands firm for ``held_hold_ms`` (see "Late robots"); one held longer has its
        # place extended as a goal is, for as long as it is held.
        for robot_id in chosen:
            view = self.robots[robot_id]
            self._stand_firm(view, pb.REPLAN_CAUSE_HUMAN_PLAN, self.config.held_hold_ms)
        return chosen

    def set_human_windows(self, human_id: str, windows: Iterable[pb.PlanStep]) -> list[str]:
        """Hard-block a human's windows (replacing the earlier ones); robots whose
        reservations meet them are replanned around them (held robots wait to be told).
        Returns the robots affected."""
        owner = _human_owner(human_id)
        self.table.release(owner)
        spans = [(w.resource, int(w.enter_ms), int(w.exit_ms)) for w in windows]
        affected: set[str] = set()
        for resource, start, end in spans:
            if resource not in self.graph:
                raise KeyError(f"resource {resource!r}")
            affected.update(self._owners_near(resource, start, end, exclude=owner))
        for resource, start, end in spans:
            self.table.block(owner, resource, start, end)
        for robot_id in sorted(affected):
            view = self.robots.get(robot_id)
            if view is not None and not view.held:
                self._plan_current(
                    view, self.jobs.get(view.job), pb.REPLAN_CAUSE_HUMAN_PLAN, f"around {human_id}"
                )
        return sorted(affected)

    def replan_robots(
        self, robot_ids: list[str], all_held: bool, cause: int
    ) -> tuple[list[str], list[str]]:
        """Release held robots and plan their current phases; returns (planned, failed)."""
        chosen = [v.id for v in self._robots() if v.held] if all_held else robot_ids
        planned, failed = [], []
        for robot_id in chosen:
            view = self.robots[robot_id]
            if self._release(view, cause):
                planned.append(robot_id)
            else:
                failed.append(robot_id)
        return planned, failed

    def _release(self, view: RobotView, cause: int, detail: str = "") -> bool:
        """A held robot is released: onto the plan it waited on when it was interrupted,
        if that still fits (see "Released onto the plan it waited on"), else planned."""
        view.held = False
        job = self.jobs.get(view.job)
        if self._resume(view, job, cause):
            return True
        return self._plan_current(view, job, cause, detail)

    def _waiting_on(self, view: RobotView) -> Plan | None:
        """The plan a robot is waiting on, on a node, before it drives on (None if it is
        not): the one it reports, reserved as sent."""
        plan = view.reserved
        if (
            plan is None
            or view.motion != pb.MOTION_STATE_WAITING
            or not view.plan_id
            or view.sim_plan_id != view.plan_id
            or self.table.plans.get(view.id) is not plan
            or is_lane(view.resource)
        ):
            return None
        return plan

    def _resume(self, view: RobotView, job: Job | None, cause: int) -> bool:
        """Send a released robot the rest of the plan it waited on when it was interrupted,
        from where it stands, if it still waits there by then and the rest is still free
        (the worker's windows included); True if sent."""
        plan, view.resumable = view.resumable, None
        if (
            plan is None
            or view.evading
            or view.motion not in _STANDING
            or is_lane(view.resource)
            or not view.resource
        ):
            return False
        start = self.now_ms + self.lead_ms
        index = next(
            (
                i
                for i, step in enumerate(plan.steps[:-1])
                if step.resource == view.resource
                and step.action in _WAITS
                and step.enter_ms <= self.now_ms
                and step.exit_ms > start
            ),
            None,
        )
        if index is None:
            return False  # it would have left by now, or it has reached its goal
        waited = plan.steps[index]
        steps = (dataclasses.replace(waited, enter_ms=start), *plan.steps[index + 1 :])
        request = dataclasses.replace(
            plan.request,
            start=view.resource,
            heading_to=None,
            start_ms=start,
            prefix=(),
            depart_ms=0,
        )
        rest = dataclasses.replace(plan, steps=steps, start_ms=start, request=request)
        previous = self.table.release(view.id)
        try:
            self.table.reserve(rest)
        except ReservationConflict:
            if previous is not None:
                with contextlib.suppress(ReservationConflict):
                    self.table.reserve(previous)
            return False
        self.resumed_plans += 1
        view.mode = "busy" if job is not None and job.phase != Phase.DONE else "free"
        self._send(view, rest, cause, "released onto the plan it waited on", 0, job)
        return True

    def evade(
        self,
        human_id: str,
        windows: Iterable[pb.PlanStep],
        robot_ids: list[str],
        *,
        first_failure_only: bool = False,
    ) -> tuple[list[str], list[str]]:
        """The evasive manoeuvre: block the human's windows, then move each robot to the node
        closest to its goal that does not conflict with them. All or nothing: returns the
        robots moved, or none and those that found no refuge (only the first of them with
        ``first_failure_only``: the robots after it are not searched)."""
        owner = _human_owner(human_id)
        spans = [(w.resource, int(w.enter_ms), int(w.exit_ms)) for w in windows]
        touched = {r for r, _s, _e in spans}
        near = touched | {c for r in touched for c in self.graph.conflicts.get(r, ())}
        if not robot_ids:
            robot_ids = sorted({o for r, a, b in spans for o in self._owners_near(r, a, b, owner)})
        saved = {rid: self.table.plans.get(rid) for rid in robot_ids}
        saved_out = list(self._out.plans), list(self._out.commands), list(self._out.events)
        saved_views = {
            rid: (
                self.robots[rid].plan_id,
                self.robots[rid].goal,
                self.robots[rid].goal_action,
                self.robots[rid].evading,
            )
            for rid in robot_ids
        }
        self.table.release(owner)
        for resource, start, end in spans:
            self.table.block(owner, resource, start, end)
        planned, failed = [], []
        for robot_id in robot_ids:
            view = self.robots[robot_id]
            if self._evade_one(view, near):
                planned.append(robot_id)
            else:
                failed.append(robot_id)
                if first_failure_only:
                    break
        if failed:  # roll back: nobody moves, the human's windows go too
            self.table.release(owner)
            for robot_id in saved:  # all first: one's old plan may cross another's new one
                self.table.release(robot_id)
            for robot_id, plan in saved.items():
                view = self.robots[robot_id]
                if plan is not None:
                    try:
                        self.table.reserve(plan)
                    except ReservationConflict as exc:
                        log.warning(
                            "cannot restore a plan after a failed evasion",
                            extra={"robot": robot_id, "detail": str(exc)},
                        )
                        self._park(view)
                # As it was, evading included: one on its way to a refuge since an earlier
                # evasion, left not evading, stood at the refuge for good (its goal there,
                # not its job's, and nothing to plan it on).
                view.plan_id, view.goal, view.goal_action, view.evading = saved_views[robot_id]
            self._out.plans, self._out.commands, self._out.events = saved_out
            return [], failed
        for robot_id in planned:
            self.robots[robot_id].held = False
        return planned, []

    def _evade_one(self, view: RobotView, near: set[str]) -> bool:
        request = self._request(view, self.jobs.get(view.job))
        if request is None:
            return False
        distances = self._distances_to(request.goal)
        excluded = near | self._occupied_rack_nodes() if view.carried_rack else near
        candidates = (
            distances.nearest(_EVASION_CANDIDATES, excluded)
            if isinstance(distances, DistanceTable)
            else None
        )
        if candidates is None:  # fewer nodes reach the goal: the unreachable ones by name
            candidates = sorted(
                (n for n in self.layout.nodes if n not in excluded),
                key=lambda n: (distances.get(n, float("inf")), n),
            )[:_EVASION_CANDIDATES]
        # A search that finds no route at all (not one that gave up on its budget) mostly
        # means the worker's windows close the robot in: the other refuges fail alike. At
        # 800 robots (fleet_starved, half a core, with intention recognition, 600 s) 105 of
        # the 165 robots without a refuge had every one of the 12 refuges fail so, and of
        # the 384 that found one, a single robot found it after such a failure; those
        # searches were 10.7 s of the 29 s the fleet spent on evasions.
        spent = blocked = 0
        for goal in candidates:
            if spent >= self.config.refuge_expansions:
                break
            try:
                plan = self.table.submit(
                    self._refuge_request(request, goal), now_ms=self.now_ms, repair=False
                )
            except ReservationConflict:
                continue
            except NoPlan as exc:
                if exc.reason.startswith("start "):
                    break  # not free where it is: no refuge can help
                spent += exc.expansions
                if _failure_class(exc.reason) == "blocked":
                    blocked += 1
                    if blocked >= self.config.refuge_blocked:
                        break
                continue
            view.evading = True
            self._send(
                view,
                plan,
                pb.REPLAN_CAUSE_EVASION,
                f"out of the way, to {goal}",
                0,
                self.jobs.get(view.job),
            )
            return True
        return False

    def _refuge_request(self, request: PlanRequest, refuge: str) -> PlanRequest:
        """``request`` (a robot's job phase from where it is) sent to ``refuge`` instead, to
        wait there out of a worker's way, with a smaller search budget."""
        return PlanRequest(
            owner=request.owner,
            start=request.start,
            heading_to=request.heading_to,
            goal=refuge,
            start_ms=request.start_ms,
            goal_hold_ms=self.config.goal_hold_ms,
            carrying=request.carrying,
            loaded_forbidden=request.loaded_forbidden,
            max_expansions=self.config.plan_expansions // 4,
            prefix=request.prefix,
        )

    # the cycle ----------------------------------------------------------------------------
    def step(self, now_ms: int, real_time: RealTime | None = None) -> Outbox:
        """Advance the jobs and plans at sim time ``now_ms``; returns what to publish.

        ``real_time``: the allowances of a real-time cycle (None in lockstep; see "Real
        time" in the module docs).
        """
        self.now_ms = now_ms
        self._plan_ack_ms = real_time.plan_ack_ms if real_time is not None else 0
        self.lead_ms = self._lead(now_ms, real_time)
        self._commit_ms = 0
        if real_time is not None and real_time.commit_ms > 0:
            self._commit_ms = max(real_time.commit_ms, self.lead_ms)
        self._late_stop_ms = real_time.late_stop_ms if real_time is not None else 0
        budget_s = real_time.budget_s if real_time is not None else None
        deadline = None if budget_s is None else time.perf_counter() + budget_s
        # In real time a prune takes at most a fifth of the cycle's budget; what is left is
        # pruned in the next cycles (the intervals left have all ended: see ReservationTable.prune).
        prune_until = None if budget_s is None else time.perf_counter() + budget_s * PRUNE_SHARE
        if now_ms - self._pruned_ms >= PRUNE_EVERY_MS or now_ms < self._pruned_ms:
            self._pruned_ms = now_ms
            self.table.prune(now_ms - PRUNE_KEEP_MS, prune_until)
            self._retire_finished()
        elif self.table.pruning:
            self.table.prune(self._pruned_ms - PRUNE_KEEP_MS, prune_until)
        # The robots from where the last budgeted cycle stopped, then the order queue; while
        # orders wait, the robots get half of the budget (and at least one robot each).
        robots_until = deadline
        if deadline is not None and budget_s is not None and self.queue:
            robots_until = deadline - budget_s / 2
        robots = self._robots()
        count = len(robots)
        first = self._next_robot % count if count else 0
        lap = [(first + k) % count for k in range(count)]
        reached = 0
        if robots_until is not None:
            # Late robots first: past delay_replan_ms a robot runs into places reserved for
            # others, and waiting for its turn it had been 1.7 to 2.4 s late in each of the
            # five collisions of a 900 s run at 800 robots. But within a share of the time
            # (see "Real time").
            urgent = [i for i in lap if self._urgent(robots[i])]
            if urgent:
                chosen = set(urgent)
                lap = [i for i in lap if i not in chosen]
                self.urgent_robots += len(urgent)
                urgent_until = time.perf_counter()
                urgent_until += (robots_until - urgent_until) * URGENT_SHARE
                for k, index in enumerate(urgent):
                    if k and time.perf_counter() > urgent_until:
                        break
                    self._progress(robots[index])
                    reached += 1
        for k, index in enumerate(lap):
            if robots_until is not None and k and time.perf_counter() > robots_until:
                self._next_robot = index
                break
            self._progress(robots[index])
            reached += 1
        if reached < count:
            self.deferred_robots += count - reached
            self.short_cycles += 1
        self._assign(deadline)
        for view in self._robots():
            self._keep_reserved(view)
        return self.flush()

    def _lead(self, now_ms: int, real_time: RealTime | None) -> int:
        """How long after ``now_ms`` this cycle's plans start: ``lead_ms``, or in real time
        the longest of the last ``LEAD_CYCLES`` gaps between cycles, up to ``max_lead_ms``
        (see "A plan starts when it arrives")."""
        last, self._last_cycle_ms = self._last_cycle_ms, now_ms
        base = self.config.lead_ms
        if real_time is None:
            return base
        if last is not None and now_ms > last:
            self._cycle_gaps.append(now_ms - last)
        elif last is not None and now_ms < last:
            self._cycle_gaps.clear()  # the simulator started again
        lead = min(max(base, *self._cycle_gaps, 0), max(base, real_time.max_lead_ms))
        self.lead_max_ms = max(self.lead_max_ms, lead)
        return lead

    def _retire_finished(self) -> None:
        """Finished jobs no robot holds any more leave the active set, keeping their last
        status only; beyond :data:`FINISHED_KEPT` the oldest are forgotten. Scans of the
        open orders then stay as long as the work in progress, not the whole history."""
        held = {view.job for view in self.robots.values() if view.job}
        for job_id, job in list(self._active.items()):
            if job.open or job_id in held:
                continue
            del self._active[job_id]
            del job.log[:-1]
            if job.synthetic:  # a recovery job: nobody will ask for it
                del self.jobs[job_id]
                continue
            self._finished.append(job_id)
        while len(self._finished) > FINISHED_KEPT:
            self.jobs.pop(self._finished.popleft(), None)

    def flush(self) -> Outbox:
        """What was produced since the last flush (by :meth:`step` or :meth:`handle`).

        The service publishes it at once, so that plans made for a request reach the
        simulator before the requester acknowledges the tick.
        """
        self._withdraw_unreserved()
        out, self._out = self._out, Outbox()
        for message in out.plans:
            view = self.robots.get(message.robot_id)
            if view is not None:
                view.published, view.published_id = view.reserved, message.plan_id
                view.published_ms = self.now_ms
        for command in out.commands:
            view = self.robots.get(command.robot_id)
            if view is not None and command.kind != pb.ROBOT_COMMAND_KIND_RECOMMISSION:
                view.published, view.published_id = None, ""
        return out

    def _withdraw_unreserved(self) -> None:
        """The invariant behind every published plan: the table holds its reservations. A
        queued plan whose steps the table no longer holds for its robot (released later in
        the same cycle) is replaced by a stop, logged and counted in ``withdrawn_plans``."""
        for plan in list(self._out.plans):
            held = self.table.plans.get(plan.robot_id)
            if held is not None and [(s.resource, s.enter_ms) for s in held.steps] == [
                (s.resource, s.enter_ms) for s in plan.steps
            ]:
                continue
            self.withdrawn_plans += 1
            log.warning(
                "plan withdrawn: its reservations are gone",
                extra={"robot": plan.robot_id, "plan": plan.plan_id},
            )
            view = self.robots.get(plan.robot_id)
            if view is None:
                self._out.plans.remove(plan)
            else:
                self._drop_plan(view, "its reservations are gone")

    def _queue_plan(self, plan: pb.TimedPlan) -> None:
        """Queue ``plan``; it supersedes what this outbox already holds for its robot.

        One outbox holds at most one instruction per robot, the latest, so the order in
        which the simulator applies plans and commands of one cycle cannot undo it. (Across
        outboxes it applies each robot's in the order they were published.)
        """
        robot = plan.robot_id
        self._out.plans = [p for p in self._out.plans if p.robot_id != robot]
        self._out.commands = [c for c in self._out.commands if c.robot_id != robot]
        self._out.plans.append(plan)

    def _queue_stop(self, robot_id: str, kind: int, reason: str) -> None:
        """Queue a stop or interrupt; it supersedes a plan queued for the robot earlier (whose
        reservations the caller has just given up: the robot must not drive it)."""
        self._out.plans = [p for p in self._out.plans if p.robot_id != robot_id]
        self._out.commands = [c for c in self._out.commands if c.robot_id != robot_id]
        self._out.commands.append(
            pb.RobotCommand(robot_id=robot_id, kind=kind, reason=reason, sim_ms=self.now_ms)  # type: ignore[arg-type]
        )

    def _robots(self) -> list[RobotView]:
        """Every robot, in id order (built again only when a robot was added: a cycle asks
        three times, and sorting 800 ids each time was 2 % of the fleet's CPU)."""
        if len(self._in_order) != len(self.robots):
            self._in_order = [self.robots[r] for r in sorted(self.robots)]
        return list(self._in_order)

    def _progress(self, view: RobotView) -> None:
        """Move a robot's job or state on when its current plan is done, late, or lost."""
        job = self.jobs.get(view.job)
        if view.held:
            held_ms = self.now_ms - view.held_since_ms
            if held_ms < self.config.held_release_ms:
                return
            log.warning(
                "robot held for a worker for long: released",
                extra={"robot": view.id, "held_s": held_ms // 1000, "for": view.held_for},
            )
            self._release(view, pb.REPLAN_CAUSE_HUMAN_PLAN, "hold expired")
            return
        if view.mode == "decommissioned":
            return
        if view.mode in ("failed", "interrupted"):
            if view.mode == "failed" and self.now_ms < view.retry_at_ms:
                return
            cause = (
                pb.REPLAN_CAUSE_FAILED_RETRY if view.mode == "failed" else (pb.REPLAN_CAUSE_RESTART)
            )
            self._plan_current(view, job, cause)
            return
        if view.evading:
            if view.resource == view.goal and view.sim_plan_id == view.plan_id:
                view.evading = False
                self._plan_current(view, job, pb.REPLAN_CAUSE_EVASION, "out of the way")
            elif self._late(view):
                # Slowed down near the worker it evades, its reservations no longer cover
                # where it is: hold that, move the others, and evade again from there.
                self._stand_firm(view, pb.REPLAN_CAUSE_DELAY, self.config.late_hold_ms)
                self._evade_again(view, job)
            return
        if view.replan_at_ms is not None and self.now_ms >= view.replan_at_ms:
            self._plan_current(view, job, pb.REPLAN_CAUSE_FAILED_RETRY, "retry")
            return
        arrived = view.resource == view.goal and view.sim_plan_id == view.plan_id
        if job is not None and job.phase == Phase.FETCH and arrived and view.carried_rack:
            job.phase = Phase.DELIVER
            job.station = self._station_for(view, job)
            self._status(job, pb.ORDER_STATUS_CODE_DELIVERING)
            self._plan_current(view, job, pb.REPLAN_CAUSE_NEW_JOB)
            return
        if (
            job is not None
            and job.phase == Phase.DELIVER
            and arrived
            and (job.status != pb.ORDER_STATUS_CODE_AT_STATION)
        ):
            self._status(job, pb.ORDER_STATUS_CODE_AT_STATION)
        if job is not None and job.phase == Phase.RETURN and arrived and not view.carried_rack:
            self._complete(job, view)
            return
        if view.mode == "free" and arrived and view.goal in self._charger_nodes:
            view.mode = "idle"
        if (
            view.plan_id
            and view.sim_plan_id != view.plan_id
            and view.motion in (pb.MOTION_STATE_STOPPED,)
            and not arrived
            and self.now_ms - view.plan_sent_ms >= self._plan_ack_ms
        ):
            self._interrupt(view)  # our plan is gone (stopped by someone, rejected)
            return
        if view.motion == pb.MOTION_STATE_SAFETY_STOP:
            if not view.safety_stopped:
                # It stays where it is while the worker is close: hold that, move the others.
                view.safety_stopped = True
                self._stand_firm(view, pb.REPLAN_CAUSE_SAFETY_REGION, self.config.late_hold_ms)
            return
        if view.safety_stopped:
            view.safety_stopped = False
            self._plan_current(view, job, pb.REPLAN_CAUSE_SAFETY_REGION, "safety stop released")
            return
        if self._abandoned(view, job) or self._stranded(view, job, arrived):
            return
        if self._late(view):
            detail = f"{view.delay_ms} ms late"
            # A robot driving on is planned from where it is, if it can be, and only
            # otherwise stands firm (see "Late robots").
            moving = view.motion == pb.MOTION_STATE_MOVING
            if moving and self._plan_current(view, job, pb.REPLAN_CAUSE_DELAY, detail, quiet=True):
                return
            self._stand_firm(view, pb.REPLAN_CAUSE_DELAY, self.config.late_hold_ms)
            self._plan_current(view, job, pb.REPLAN_CAUSE_DELAY, detail=detail)

    def _abandoned(self, view: RobotView, job: Job | None) -> bool:
        """The watchdog: a robot with work (``busy``, or ``free`` going home) that has stood
        without a plan for ``planless_ms``, with nothing in its state to get it one (not held,
        failed, interrupted, evading or in a safety stop, all of which lead to a plan), is
        logged and planned (``RESTART``); True then. Standing firm leaves planning the robot
        to its caller, and one caller (a goal hold that cannot be extended, see
        :meth:`_keep_reserved`) plans only the others; robots found stopped for minutes at
        800 robots raised the question of others. The warning says how the robot stood."""
        if view.plan_id or view.mode not in ("busy", "free") or view.evading:
            view.planless_since_ms = None
            return False
        if view.planless_since_ms is None:
            view.planless_since_ms = self.now_ms
        standing_ms = self.now_ms - view.planless_since_ms
        if standing_ms < self.config.planless_ms:
            return False
        log.warning(
            "robot standing without a plan",
            extra={
                "robot": view.id,
                "standing_s": standing_ms // 1000,
                "mode": view.mode,
                "resource": view.resource,
                "motion": pb.MotionState.Name(view.motion),
                "phase": job.phase.name if job is not None else "",
                "sim_plan": view.sim_plan_id,
            },
        )
        view.planless_since_ms = None  # said once per planless_ms while it gets no plan
        self._plan_current(view, job, pb.REPLAN_CAUSE_RESTART, "standing without a plan")
        return True

    def _stranded(self, view: RobotView, job: Job | None, arrived: bool) -> bool:
        """The other watchdog: a busy robot that reached the goal of its plan, not evading,
        where that goal is not its job phase's (a refuge it was sent to, say), would stand
        there for good, nothing else planning it: it is logged and planned (``RESTART``);
        True then. A robot sent to a refuge whose evading flag a rolled-back evasion had
        cleared stood at it for 494 s in a 900 s run at 800 robots. A robot whose next plan
        was not found and is retried (``replan_at_ms``: one at its charger given a job, one
        at a station after the pick) is not stranded; taken for one, it was planned every
        cycle (213 times in the next such run)."""
        if not arrived or job is None or view.mode != "busy" or view.evading:
            return False
        if view.replan_at_ms is not None:
            return False
        goal = self._phase_goal(job)
        if not goal or view.goal == goal:
            return False
        log.warning(
            "robot at the end of a plan not to its job's goal",
            extra={"robot": view.id, "resource": view.resource, "phase": job.phase.name},
        )
        self._plan_current(view, job, pb.REPLAN_CAUSE_RESTART, "at a goal not its job's")
        return True

    def _phase_goal(self, job: Job) -> str:
        """Where the job's current phase takes its robot ("" when not known yet)."""
        if job.phase == Phase.FETCH:
            return self.rack_node.get(job.rack, "")
        if job.phase == Phase.DELIVER:
            return self.layout.stations[job.station].node if job.station else ""
        if job.phase == Phase.RETURN:
            return job.storage
        return ""

    def _urgent(self, view: RobotView) -> bool:
        """Whether a budgeted cycle takes the robot before the others: it follows a plan and
        is late enough to be replanned now (see :meth:`_late`; held, failed, interrupted and
        decommissioned robots wait for something else)."""
        return (
            bool(view.plan_id)
            and not view.held
            and view.mode in ("busy", "free")
            and view.delay_ms >= self.config.delay_replan_ms
            and self.now_ms - view.last_delay_replan_ms >= self.config.delay_replan_ms
        )

    def _late(self, view: RobotView) -> bool:
        """Whether the robot is so late on its plan that it must be replanned now (at most
        once per ``delay_replan_ms``)."""
        if view.delay_ms < self.config.delay_replan_ms:
            return False
        if self.now_ms - view.last_delay_replan_ms < self.config.delay_replan_ms:
            return False
        view.last_delay_replan_ms = self.now_ms
        return True

    def _evade_again(self, view: RobotView, job: Job | None) -> None:
        """Plan a late evading robot from where it stands to the same refuge (the human's
        windows still bind it); if there is no way, plan its job as usual."""
        request = self._request(view, job)
        if request is not None:
            try:
                plan = self.table.submit(
                    self._refuge_request(request, view.goal), now_ms=self.now_ms, repair=False
                )
            except (NoPlan, ReservationConflict):
                pass
            else:
                detail = f"{view.delay_ms} ms late, still to {view.goal}"
                self._send(view, plan, pb.REPLAN_CAUSE_EVASION, detail, 0, job)
                return
        view.evading = False
        self._plan_current(view, job, pb.REPLAN_CAUSE_DELAY, detail=f"{view.delay_ms} ms late")

    def _assign(self, deadline: float | None = None) -> None:
        """Travel-cost greedy: each queued order to the nearest available robot (until the
        ``perf_counter`` deadline, if any: the rest wait in the queue)."""
        if not self.queue:
            return
        available = [
            v
            for v in self._robots()
            if v.mode in ("idle", "free")
            and not v.job
            and not is_lane(v.resource)
            and not v.carried_rack
        ]
        orders = sorted(
            self.queue,
            key=lambda oid: (-self.jobs[oid].order.priority, self.jobs[oid].order.created_ms),
        )
        tried = 0
        for order_id in orders:
            if not available:
                return
            if deadline is not None and tried and time.perf_counter() > deadline:
                return  # the rest wait for the next lap
            tried += 1
            job = self.jobs[order_id]
            racks = (
                [job.order.rack] if job.order.rack else list(self.layout.sku_index()[job.order.sku])
            )
            racks = [r for r in racks if r not in self.busy_racks and self.rack_node.get(r)]
            best: tuple[float, str, RobotView] | None = None
            for rack in racks:
                distances = self._distances_to(self.rack_node[rack])
                for view in available:
                    d = distances.get(view.resource, float("inf"))
                    if best is None or (d, rack, view.id) < (best[0], best[1], best[2].id):
                        best = (d, rack, view)
            if best is None or best[0] == float("inf"):
                continue
            _d, rack, view = best
            available.remove(view)
            self.queue.remove(order_id)
            job.rack, job.robot, job.phase = rack, view.id, Phase.FETCH
            job.station = job.order.station or self._least_loaded_station()
            self.busy_racks.add(rack)
            view.job, view.mode = order_id, "busy"
            self._status(job, pb.ORDER_STATUS_CODE_ASSIGNED)
            if self._plan_current(view, job, pb.REPLAN_CAUSE_NEW_JOB):
                self._status(job, pb.ORDER_STATUS_CODE_FETCHING)

    # planning ---------------------------------------------------------------------------
    def _request(self, view: RobotView, job: Job | None) -> PlanRequest | None:
        """The plan request for the robot's current phase, from where it is now (or, in
        real time, from where its current plan puts it by the time a new plan reaches it)."""
        start_ms = self.now_ms + self.lead_ms
        start, heading_to = view.resource, None
        if is_lane(start):
            # Driving on: planned from the lane (timed from rest, a bound), it would reach
            # the next node before that node's step began, by as much more as the lead.
            start_ms = self.now_ms + self.config.lead_ms
            heading_to = self._heading_to(view)
            if heading_to is None:
                return None
        prefix: tuple[Step, ...] = ()
        depart_ms = 0
        committed = self._committed(view, heading_to)
        if committed and is_lane(committed[-1].resource):
            # It stops at the node ahead (see "A late robot stops at the next node"), and
            # waits there for this plan.
            assert heading_to is not None
            prefix, start, heading_to = committed, heading_to, None
            start_ms, depart_ms = committed[-1].exit_ms, self.now_ms + self.lead_ms
        elif committed:
            prefix = committed[:-2]
            lane, after = committed[-2], committed[-1]
            start, heading_to, start_ms = lane.resource, after.resource, lane.enter_ms
        carrying = bool(view.carried_rack)
        # The function, not the set: the plan kept in the table refers to the fleet's current
        # rack nodes rather than to a set of its own time (see PlanRequest).
        forbidden = self._occupied_rack_nodes if carrying else frozenset()
        hold = self.config.goal_hold_ms
        if job is None or job.phase == Phase.DONE:
            goal = self._charger_for(view)
            action = pb.STEP_ACTION_HOLD
            hold = self.config.park_ms
        elif job.phase == Phase.FETCH:
            goal, action = self.rack_node[job.rack], pb.STEP_ACTION_LIFT
            if carrying:
                return None
        elif job.phase == Phase.DELIVER:
            station = self.layout.stations[job.station]
            goal, action = station.node, pb.STEP_ACTION_HOLD
            hold = int(station.pick_time_s * 1000) + self.config.station_hold_ms
        else:
            if not job.storage:
                job.storage = self._free_storage(self.layout.stations[job.station].node)
                self.storage_targets.add(job.storage)
            goal, action = job.storage, pb.STEP_ACTION_SET_DOWN
        return PlanRequest(
            owner=view.id,
            start=start,
            heading_to=heading_to,
            goal=goal,
            start_ms=start_ms,
            goal_action=action,
            goal_hold_ms=hold,
            carrying=carrying,
            loaded_forbidden=forbidden,
            max_expansions=view.expansions or self.config.plan_expansions,
            prefix=prefix,
            depart_ms=depart_ms,
        )

    def _committed(self, view: RobotView, heading_to: str | None) -> tuple[Step, ...]:
        """The steps of the robot's current plan from where it was seen through the first
        lane it may still be on ``commit_ms`` from now, and the node after that lane (see
        "Real time"); empty when nothing is to be kept: in lockstep, a robot not following
        the plan last published for it (nor about to), a plan ending before then, steps no
        longer free.

        A robot late on its plan is taken to drive it as late as it is now: the steps kept
        are delayed alike; later than ``late_stop_ms``, only as far as the node ahead, where
        the simulator stops it (the steps end with its lane: see "A late robot stops at the
        next node"). A robot standing while late does not drive its plan (a worker, an
        obstacle or its expired reservations hold it): it is planned from where it stands.
        The plan may be released already (to plan the robot around another one, or replaced
        by a plan queued this cycle and never published): the steps kept must then be free
        of what took its place."""
        plan = view.published
        if self._commit_ms <= 0 or plan is None:
            return ()
        if (
            view.sim_plan_id != view.published_id
            and self.now_ms - view.published_ms >= self._plan_ack_ms
        ):
            return ()  # (a plan on its way is followed once it arrives, as the one kept)
        here = _step_at(plan.steps, view.resource, heading_to)
        if here is None:
            return ()
        late = view.delay_ms
        if late > 0 and view.motion != pb.MOTION_STATE_MOVING:
            return ()  # standing while late (held up, or stopped past its reservations)
        steps = [
            dataclasses.replace(s, enter_ms=s.enter_ms + late, exit_ms=s.exit_ms + late)
            for s in plan.steps[here:]
        ]
        if 0 < self._late_stop_ms < late:
            # The simulator stops it at the node ahead (on a node: where it is): kept as far
            # as that node.
            if heading_to is None:
                return ()
            lane_only = (steps[0],)
            return lane_only if self.table.steps_free(view.id, lane_only) else ()
        horizon = self.now_ms + self._commit_ms
        lane = next(
            (
                c
                for c in range(len(steps) - 1)
                if is_lane(steps[c].resource) and steps[c].exit_ms >= horizon
            ),
            None,
        )
        if lane is None or lane == 0:  # on that lane already: planned from there
            return ()
        kept = tuple(steps[: lane + 2])
        if not self.table.steps_free(view.id, kept[:-2]):
            return ()
        return kept

    def _plan_current(
        self, view: RobotView, job: Job | None, cause: int, detail: str = "", quiet: bool = False
    ) -> bool:
        """Plan the robot's current phase and queue the plan; False (robot failed) if none.
        ``quiet``: a robot no plan is found for is left as it was, its plan kept (False: the
        caller does something else)."""
        if (
            job is not None
            and job.phase == Phase.FETCH
            and view.carried_rack
            and view.carried_rack == job.rack
        ):
            # The rack is on the robot, but the end of its fetch plan went unseen (the plan
            # was interrupted or rejected as stale just as the lift finished). Planning the
            # lift again could only be rejected ("already loaded"), forever: deliver it.
            job.phase = Phase.DELIVER
            job.station = self._station_for(view, job)
            self._status(job, pb.ORDER_STATUS_CODE_DELIVERING)
        if self._returned(view, job):
            # The rack stands in storage, but the end of its return plan went unseen (the
            # robot was replanned around another one as the set-down finished). Planning the
            # set-down again could only be rejected ("not loaded"), forever: a robot at 800
            # robots was, 26 times in four minutes. The job is done: go home.
            assert job is not None
            return self._complete(job, view)
        if job is None and view.resource and view.resource == self._charger_for(view):
            return self._stay_home(view, cause, detail)
        request = self._request(view, job)
        if request is None:
            return False
        before = dict(self.table.plans)
        protected = {v.id for v in self._robots() if is_lane(v.resource) or v.id == view.id}
        started = time.perf_counter()
        try:
            # The robots the repair may move: those not under way by the time plans arrive.
            moved_after = self.now_ms + self._commit_ms
            plan = self.table.submit(request, protected=protected, now_ms=moved_after)
        except NoPlan as exc:
            outcome = _failure_class(exc.reason)
            self._searched(outcome, started)
            if outcome == "budget":
                config = self.config
                doubled = min(2 * request.max_expansions, config.max_plan_expansions)
                view.expansions = max(doubled, config.plan_expansions)
            if not quiet:
                self._failed(view, exc.reason, request.goal)
            return False
        except ReservationConflict as exc:  # its old reservation no longer fits either
            self._searched("blocked", started)
            previous = before.get(view.id)
            if quiet and previous is not None and view.id not in self.table.plans:
                with contextlib.suppress(ReservationConflict):
                    self.table.reserve(previous)
            if not quiet:
                self._failed(view, str(exc), request.goal)
            return False
        self._searched("planned", started)
        latency_us = int((time.perf_counter() - started) * 1e6)
        self.latencies_us.append(latency_us)
        self.plans_made += 1
        view.mode = "busy" if job is not None and job.phase != Phase.DONE else "free"
        view.evading = False  # its job's plan now, not a way out of a worker's path
        self._send(view, plan, cause, detail, latency_us, job)
        for owner, moved in self.table.plans.items():
            if owner != view.id and before.get(owner) is not moved and owner in self.robots:
                other = self.robots[owner]
                self._send(
                    other,
                    moved,
                    pb.REPLAN_CAUSE_NEW_JOB,
                    f"room for {view.id}",
                    0,
                    self.jobs.get(other.job),
                )
        return True

    def _stay_home(self, view: RobotView, cause: int, detail: str) -> bool:
        """A robot without a job, standing on its charger, is planned to stay there: it
        holds its place (a worker's windows do not bind it, see :meth:`_hold_place`) and is
        idle. No search: the search for a plan that stays found the charger "not free"
        whenever a worker's windows (safety region included) covered it, and the robot was
        marked failed, given no work until a retry found the worker gone; over half of the
        failed searches of an 800-robot fleet short of CPU were such robots, on the chargers
        beside the aisle a worker walks. Published as a replan (the decision is one), no
        plan sent: the robot stands. True (it is planned)."""
        self._out.plans = [p for p in self._out.plans if p.robot_id != view.id]
        plan = view.published
        if view.sim_plan_id and plan is not None and plan.steps[-1].resource != view.resource:
            # Its plan would take it away (an evasion, say): it must not drive on along it.
            self._queue_stop(view.id, pb.ROBOT_COMMAND_KIND_STOP, "stays home")
        view.mode, view.evading, view.plan_id = "idle", False, ""
        view.goal, view.goal_action = view.resource, pb.STEP_ACTION_HOLD
        view.failing_since_ms, view.failures, view.failing_warned = None, 0, False
        view.replan_at_ms = None
        self._hold_place(view, view.resource)
        self._event(replan=pb.Replan(robot_id=view.id, cause=cause, detail=detail))  # type: ignore[arg-type]
        return True

    def _searched(self, outcome: str, started: float) -> None:
        self.searches[outcome] += 1
        self.searches_ms[outcome] += (time.perf_counter() - started) * 1000

    def _send(
        self,
        view: RobotView,
        plan: Plan,
        cause: int,
        detail: str,
        latency_us: int,
        job: Job | None,
    ) -> None:
        view.plan_id = f"{view.id}-{next(self._plan_ids)}"
        view.resumable = None  # a new plan: the one it waited on is over
        self.plans_kept_ahead += bool(plan.request.prefix)
        view.plan_sent_ms = self.now_ms
        view.reserved = plan
        view.failing_since_ms, view.failures, view.failing_warned = None, 0, False
        view.expansions = 0
        view.replan_at_ms = None
        view.goal = plan.request.goal
        view.goal_action = plan.request.goal_action
        self._queue_plan(
            to_timed_plan(
                plan, plan_id=view.plan_id, job_id=job.id if job else "", created_ms=self.now_ms
            )
        )
        self._event(
            replan=pb.Replan(
                robot_id=view.id,
                cause=cause,
                detail=detail,  # type: ignore[arg-type]
                latency_us=latency_us,
            )
        )

    def _failed(self, view: RobotView, reason: str, goal: str) -> None:
        log.info("no plan", extra={"robot": view.id, "reason": reason, "goal": goal})
        if view.failing_since_ms is None:
            view.failing_since_ms = self.now_ms
        view.failures += 1
        failing_ms = self.now_ms - view.failing_since_ms
        if failing_ms >= self.config.failing_warn_ms and not view.failing_warned:
            view.failing_warned = True  # said once, until it gets a plan
            log.warning(
                "no plan for a robot for long",
                extra={
                    "robot": view.id,
                    "failing_s": failing_ms // 1000,
                    "attempts": view.failures,
                    "resource": view.resource,
                    "goal": goal,
                    "loaded": bool(view.carried_rack),
                    "reason": reason,
                },
            )
        if (
            view.plan_id
            and view.plan_id == view.sim_plan_id
            and (self.table.plans.get(view.id) is view.reserved)
        ):
            # It drives on along its current plan, still reserved, and is planned again
            # later: nothing else would, when the plan that failed was its job's next phase
            # (a robot with a delivered rack stood at the station for good).
            view.replan_at_ms = self.now_ms + self.config.retry_ms
            return
        view.mode = "failed"
        view.evading = False  # retried as a failed robot (an evading one is never retried)
        view.retry_at_ms = self.now_ms + self.config.retry_ms
        if view.sim_plan_id or view.plan_id:
            # Its plan's reservations are gone (released to make room for another robot):
            # it must not drive on along it, nor along one sent this cycle and not yet
            # applied. Stop it where it is and hold that.
            self._queue_stop(view.id, pb.ROBOT_COMMAND_KIND_STOP, f"no plan: {reason}")
        view.plan_id = ""
        if view.resource:
            # Until its retry (see "Late robots"), renewed at each retry that fails and
            # extended while it stands failed (_keep_reserved).
            self._hold_place(view, view.resource, self.config.failed_hold_ms)

    def _drop_plan(self, view: RobotView, reason: str) -> None:
        """A robot whose reservations were released to make room, and which is not planned
        again now: stop it where it stands (its plan, applied or queued this cycle, has no
        reservations any more; another robot may be planned through them) and plan it again
        next cycle. Found in the experiment: a robot released at the depth where a cascade
        of holds stops replanning drove on along a plan queued a moment before, unreserved,
        into a robot planned through it."""
        view.mode = "failed"
        view.evading = False
        view.retry_at_ms = self.now_ms
        self._queue_stop(view.id, pb.ROBOT_COMMAND_KIND_STOP, f"no plan: {reason}")
        view.plan_id = ""

    def _interrupt(self, view: RobotView) -> None:
        view.mode = "interrupted"
        view.evading = False  # planned again as an interrupted robot (see _progress)
        view.plan_id = ""
        self._park(view, self.config.late_hold_ms)  # it is planned again at once

    def _park(self, view: RobotView, hold_ms: int | None = None) -> None:
        """Keep the node a robot stands on reserved (it is not going anywhere now), for
        ``hold_ms`` (default ``park_ms``)."""
        if is_lane(view.resource) or not view.resource:
            return
        self._hold_place(view, view.resource, hold_ms)

    def _hold_place(self, view: RobotView, resource: str, hold_ms: int | None = None) -> None:
        """Reserve ``resource`` for a robot that is physically there now. Humans' windows do
        not bind it (where a robot *is* is a fact; the human-aware planner moves it), and
        neither do other robots' plans: robots planned through the place are replanned
        around it (the robot there wins; a plan through it would drive into it).

        The robots looked for are those holding the place until the hold's end *and its
        clearance margin*, the span the table checks: looked for until the end only, a plan
        through the place in that last second (a minute ahead) kept the robot standing there
        unreserved, and other robots were planned into it (38 of the 115 times a place could
        not be reserved in a 900 s run at 800 robots). Held robots are not moved (the
        human-aware planner releases them); when one's plan (an evasion, or its hold) takes
        the place later on, the place is held until then. Either way the robot's previous
        plan is given up; a place taken now holds nothing for it. ``hold_ms``: how long
        (default ``park_ms``; see "Late robots")."""
        start, end = self.now_ms, self.now_ms + (hold_ms or self.config.park_ms)
        margin = self.table.config.margin_ms
        humans = frozenset(o for o in self.table.timelines.owners() if o.startswith("human:"))
        plan = self._place_plan(view.id, resource, start, end, humans)
        self.table.release(view.id)
        try:
            self.table.reserve(plan)
            return
        except ReservationConflict:
            pass
        victims = {
            owner: self.table.plans[owner]
            for owner in self._owners_near(resource, start, end + margin, exclude=view.id)
            if owner in self.robots and not self.robots[owner].held
        }
        for owner in victims:
            self.table.release(owner)
        try:
            self.table.reserve(plan)
        except ReservationConflict as exc:
            taken_from = min(
                (
                    interval.start
                    for interval in self.table.timelines.overlapping(resource, start, end + margin)
                    if interval.owner != view.id and interval.owner not in humans
                ),
                default=start,
            )
            short = self._place_plan(view.id, resource, start, taken_from - margin, humans)
            held_until = ""
            if taken_from - margin > start:
                with contextlib.suppress(ReservationConflict):
                    self.table.reserve(short)
                    held_until = str(taken_from - margin)
            log.warning(
                "cannot reserve where a robot stands",
                extra={
                    "robot": view.id,
                    "resource": resource,
                    "detail": str(exc),
                    "taken_by": self._holders(resource, start, end + margin, exclude=view.id),
                    "held_until": held_until,
                },
            )
            if not held_until:
                # The others get their plans back; the robot's own previous plan does not:
                # it stands (stopped, failed or held), so those steps will not be driven, and
                # the place is taken from now on, so none of them kept it. Kept, they held
                # other robots' places: in a saturated soak, each of the 318 places that could
                # not be reserved was taken by held robots, standing elsewhere.
                for old in victims.values():
                    with contextlib.suppress(ReservationConflict):
                        self.table.reserve(old)
                return
        if self._holding > 2:  # a cascade: stop the others; they are planned next cycle
            for owner in sorted(victims):
                self._drop_plan(self.robots[owner], f"released for {view.id} at {resource}")
            return
        self._holding += 1
        try:
            for owner in sorted(victims):
                other = self.robots[owner]
                self._plan_current(
                    other, self.jobs.get(other.job), pb.REPLAN_CAUSE_DELAY, f"around {view.id}"
                )
        finally:
            self._holding -= 1

    @staticmethod
    def _place_plan(
        owner: str, resource: str, start: int, end: int, ignore: frozenset[str]
    ) -> Plan:
        """A plan holding ``resource`` for ``owner`` during ``[start, end)`` (humans'
        windows, ``ignore``, not binding it)."""
        request = PlanRequest(
            owner, resource, resource, start, goal_hold_ms=end - start, ignore_owners=ignore
        )
        steps = (Step(resource, start, end, pb.STEP_ACTION_HOLD),)
        return Plan(owner, steps, start, start, FreeOptimum.known(0), 0, request)

    def _holders(self, resource: str, start: int, end: int, exclude: str) -> list[str]:
        """Who keeps ``resource`` taken in ``[start, end)``, for the log: owner, timeline,
        from when, and for a robot whether it is held and where it is."""
        found = []
        for kind in BUSY_KINDS:
            for interval in self.table.timelines.overlapping(resource, start, end, (kind,)):
                if interval.owner == exclude:
                    continue
                other = self.robots.get(interval.owner)
                where = f" held={other.held} at={other.resource}" if other is not None else ""
                found.append(f"{interval.owner} {kind} from={interval.start}{where}")
        return sorted(set(found))[:6]

    def _stand_firm(self, view: RobotView, cause: int, hold_ms: int | None = None) -> None:
        """The robot stays where it physically is for now: stop it, reserve its resource
        for ``hold_ms`` (default ``park_ms``), and replan every robot whose reservations run
        through (or next to) it meanwhile."""
        resource = view.resource
        if not resource:
            return
        hold_ms = hold_ms or self.config.park_ms
        start, end = self.now_ms, self.now_ms + hold_ms
        victims = [
            owner
            for owner in self._owners_near(resource, start, end, exclude=view.id)
            if not self.robots.get(owner, view).held
        ]
        for owner in victims:
            self.table.release(owner)
        self._hold_place(view, resource, hold_ms)  # where it stands, whatever was planned there
        self._queue_stop(view.id, pb.ROBOT_COMMAND_KIND_INTERRUPT, pb.ReplanCause.Name(cause))
        view.plan_id = ""
        for owner in victims:
            other = self.robots.get(owner)
            if other is not None:
                self._plan_current(
                    other, self.jobs.get(other.job), cause, f"around {view.id} at {resource}"
                )

    def _owners_near(self, resource: str, start: int, end: int, exclude: str) -> list[str]:
        """Owners with a reservation on ``resource`` or a conflicting one in [start, end).

        A plan step ``[enter, exit)`` is reserved as ``[enter, exit + margin)`` on its
        resource's physical timeline, so this reads the physical timelines of ``resource``
        and its conflicting resources instead of scanning every plan (at 800 robots that
        scan was a quarter of the fleet manager's time)."""
        timelines, plans = self.table.timelines, self.table.plans
        found: set[str] = set()
        for near in (resource, *self.graph.conflicts.get(resource, ())):
            for interval in timelines.overlapping(near, start, end, _PHYSICAL):
                owner = interval.owner
                if owner != exclude and owner in plans:
                    found.add(owner)
        return sorted(found)

    def _keep_reserved(self, view: RobotView) -> None:
        """Extend a goal hold that runs out while the robot still stands there, and the
        place of a robot held for a worker, however long the human-aware planner holds it
        (its place ran out after ``park_ms``, and others were planned into it)."""
        plan = self.table.plans.get(view.id)
        failed = view.mode == "failed"
        if plan is None:
            if not is_lane(view.resource) and view.resource:
                self._park(view, self.config.failed_hold_ms if failed else None)
            return
        refresh_ms = self.config.hold_refresh_ms
        left_ms = plan.steps[-1].exit_ms - self.now_ms
        if left_ms >= refresh_ms:
            return  # most robots, most cycles: nothing to check
        if view.goal in self._station_nodes:
            refresh_ms = min(refresh_ms, self.config.station_hold_ms // 2)
        # A held robot stands where it was stopped, off its goal, until the human-aware
        # planner releases it, a failed one until a retry finds it a plan, an interrupted
        # one until it is planned again, one in a safety stop until the worker has gone:
        # its place (held for a short while, see "Late robots") is kept as a goal's is.
        stopped = view.held or failed or view.safety_stopped or view.mode == "interrupted"
        standing = view.resource == view.goal or (
            stopped and plan.steps[-1].resource == view.resource
        )
        if left_ms < refresh_ms and standing:
            try:
                self.table.hold_until(view.id, self.now_ms + self.config.goal_hold_ms)
            except ReservationConflict:
                # Someone was planned through the node this robot still stands on: held
                # as long as an extension would have held it (the next one follows).
                hold_ms = self.config.failed_hold_ms if failed else self.config.goal_hold_ms
                self._stand_firm(view, pb.REPLAN_CAUSE_DELAY, hold_ms)

    def _go_home(self, view: RobotView) -> bool:
        view.mode = "free"
        view.job = ""
        return self._plan_current(view, None, pb.REPLAN_CAUSE_NEW_JOB)

    # job helpers ---------------------------------------------------------------------------
    def _rack_delivered(self, robot_id: str) -> None:
        view = self.robots.get(robot_id)
        job = self.jobs.get(view.job) if view else None
        if view is None or job is None or job.phase != Phase.DELIVER:
            return
        self._start_return(job, view)

    def _start_return(self, job: Job, view: RobotView) -> None:
        job.phase = Phase.RETURN
        if not job.cancelled:
            self._status(job, pb.ORDER_STATUS_CODE_RETURNING)
        self._plan_current(view, job, pb.REPLAN_CAUSE_NEW_JOB)

    def _returned(self, view: RobotView, job: Job | None) -> bool:
        """Whether the robot's job is a return whose rack the robot has set down in its
        storage node (seen in the robot's states, whatever became of the plan)."""
        return (
            job is not None
            and job.phase == Phase.RETURN
            and not view.carried_rack
            and bool(job.storage)
            and self.rack_node.get(job.rack) == job.storage
        )

    def _complete(self, job: Job, view: RobotView) -> bool:
        """The rack is back in storage: the order is done and the robot goes home (False:
        no plan home was found; it is retried)."""
        self._finish_job(job, view)
        if not job.cancelled:
            self._status(job, pb.ORDER_STATUS_CODE_DONE)
        return self._go_home(view)

    def _finish_job(self, job: Job, view: RobotView) -> None:
        job.phase = Phase.DONE
        self.busy_racks.discard(job.rack)
        self.storage_targets.discard(job.storage)
        view.job = ""

    def _requeue(self, job: Job, reason: str) -> None:
        self.busy_racks.discard(job.rack)
        job.robot, job.phase = "", Phase.WAITING
        job.rack = job.order.rack
        self._status(job, pb.ORDER_STATUS_CODE_QUEUED, reason)
        self.queue.insert(0, job.id)

    def _occupied_rack_nodes(self) -> frozenset[str]:
        """The nodes a rack stands on (a loaded robot may not drive under them), built again
        only after a rack moved: on a large map it is thousands of nodes per plan request."""
        if self._rack_nodes is None:
            self._rack_nodes = frozenset(self.rack_at)
        return self._rack_nodes

    def _station_for(self, view: RobotView, job: Job) -> str:
        """The station a robot that has lifted its rack delivers to (see "Stations"): the
        order's, else the one it would reach first: the later of its driving time there and
        the end of the station's bookings."""
        if job.order.station:
            return job.order.station
        here = view.heading_to if is_lane(view.resource) else view.resource
        ms_per_m = 1000 / self.layout.robot.max_speed
        best: tuple[float, float, str] | None = None
        for station_id, station in sorted(self.layout.stations.items()):
            distance = self._distances_to(station.node).get(here, math.inf)
            if distance == math.inf:
                continue
            arrival = max(self.now_ms + distance * ms_per_m, self._booked_until(station))
            if best is None or (arrival, distance, station_id) < best:
                best = (arrival, distance, station_id)
        return best[2] if best is not None else job.station

    def _booked_until(self, station: Station) -> int:
        """When the last robot booked to stand on ``station`` for a pick leaves it (now if
        none): robots passing over the station node are not bookings."""
        pick_ms = int(station.pick_time_s * 1000)
        until = self.now_ms
        for interval in self.table.timelines.overlapping(
            station.node, self.now_ms, FOREVER, _PHYSICAL
        ):
            if interval.end - interval.start >= pick_ms:
                until = max(until, interval.end)
        return until

    def _least_loaded_station(self) -> str:
        load = {s: 0 for s in self.layout.stations}
        for job in self._active.values():
            if job.open and job.station and job.phase in (Phase.FETCH, Phase.DELIVER):
                load[job.station] += 1
        return min(sorted(load), key=lambda s: load[s])

    def _free_storage(self, near: str) -> str:
        distances = self._distances_to(near)
        free = [
            n for n in self.storage_nodes if n not in self.rack_at and n not in self.storage_targets
        ]
        return min(free, key=lambda n: (distances.get(n, float("inf")), n))

    def _charger_for(self, view: RobotView) -> str:
        taken = {
            v.goal
            for v in self.robots.values()
            if v.id != view.id and v.goal in self._charger_nodes
        } | {v.resource for v in self.robots.values() if v.id != view.id}
        here = view.resource if not is_lane(view.resource) else (self._heading_to(view) or "")
        if here in self._charger_nodes and here not in taken:
            return here  # distance 0: the nearest (and no distance table from here needed)
        distances = self._distances_to(here) if here else {}
        free = [c for c in self.chargers if c not in taken] or self.chargers
        return min(free, key=lambda c: (distances.get(c, float("inf")), c))

    def _heading_to(self, view: RobotView) -> str | None:
        return view.heading_to or None

    def _distances_to(self, target: str) -> Mapping[str, float]:
        """Driving distance from every node to ``target`` (the planner's goal-distance
        table: Dijkstra over the lanes, a bounded number cached)."""
        return self.model.distances(target)

    # outputs ----------------------------------------------------------------------------
    def _status(self, job: Job, status: int, reason: str = "") -> None:
        message = job.set_status(status, self.now_ms, reason)
        if not job.synthetic:
            self._out.statuses.append(message)

    def _event(self, **kind: object) -> None:
        self._out.events.append(
            pb.Event(seq=next(self._event_seq), sim_ms=self.now_ms, **kind)  # type: ignore[arg-type]
        )

    def open_orders(self) -> list[Job]:
        """Every order not finished yet."""
        return [j for j in self._active.values() if j.open and not j.synthetic]


def _step_at(steps: Sequence[Step], resource: str, heading_to: str | None) -> int | None:
    """The index of the first step on ``resource`` (on a lane: driven towards
    ``heading_to``), or None."""
    for i, step in enumerate(steps):
        if step.resource != resource:
            continue
        if heading_to is None or (i + 1 < len(steps) and steps[i + 1].resource == heading_to):
            return i
    return None

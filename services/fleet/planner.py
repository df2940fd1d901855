"""Robot route planning on free time windows: CARP / SIPP with robot kinematics (pure).

:class:`ReservationTable` holds the reservations of every robot (the timelines of
:mod:`services.fleet.timeline`) and plans one robot at a time against them (prioritised,
online), with the warehouse extension of Hvězda et al. (2018): when a new robot gets no plan,
or one far above its reservation-free optimum, the robots whose reservations lie on its
optimal route are replanned after it, and the result is kept only if the sum of costs drops.

Planning a request takes two searches (design and reasons: ``docs/planner.md``):

1. **Route: FTW-A*** (:func:`ftw_astar`), SIPP's A* over ``(node, free window)`` states with
   earliest-arrival labels. Robots wait only standing on nodes, never on lanes: a move is a
   lane and the node after it, so departure times are scanned inside the current node's
   window. Every lane takes a fixed time (:class:`LaneTimes`): at a constant route speed, or
   from rest to rest (*stop-and-go*, which the robot can always drive as found). The
   heuristic is the reservation-free travel time (one reverse Dijkstra per goal, cached).
2. **Timing** (:func:`retime`): along the route's node sequence, the earliest kinematically
   exact timing: the robot accelerates and brakes at the layout's limits between speed levels
   at the nodes (:class:`MotionModel`), stops wherever it must wait, and crawls at the slow
   speed through region-3 slow zones. A robot passing a node at speed cannot wait there, so a
   chain of passes is rigid: labels carry the interval ``[lo, hi]`` of times the chain can be
   shifted to (interval projection); standing labels keep SIPP's earliest-arrival dominance.

:func:`timed_route` tries the configured route speeds from fast to slow, then stop-and-go,
and stops at the first route whose timing arrives about when the route search predicted; the
earliest timed arrival wins. A stop-and-go route can always be timed, so a plan is found
whenever one exists in the stop-and-go model.

**Plans** alternate node and lane steps ``[enter_ms, exit_ms)``, start where the robot is and
end standing on the goal for its action plus ``goal_hold_ms``. Reserving a plan writes exactly
its steps, each extended by the clearance margin.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import functools
import heapq
import itertools
import math
import time
from collections import OrderedDict, defaultdict
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from services.common.errors import AisleError
from services.common.layout import RobotLimits
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph, is_lane
from services.fleet.timeline import (
    ALWAYS_FREE,
    DEFAULT_MARGIN_MS,
    FOREVER,
    Kind,
    ResourceTimelines,
    Windows,
)

_EPS = 1e-9
_MAX_LEVELS = 8
_DEADLINE_CHECK_EVERY = 256
_ACTIONS = (pb.STEP_ACTION_HOLD, pb.STEP_ACTION_LIFT, pb.STEP_ACTION_SET_DOWN)
_FREE_CACHE_SIZE = 1024  # least recently used first out; each entry holds an ``avoid`` set,
_FREE_CACHE_NODES = 250_000  # and those sets hold this many nodes at most in all (a loaded
# robot avoids every rack node: 16,000 on the MovingAI map, nearly a megabyte per entry; an
# entry with the rack nodes of before a rack moved is not asked for again, and at 800 robots
# racks move twice a second: a million nodes were 60 sets, 55 MB, almost all of them dead)
_STOP_CACHE_SIZE = 65536
_VIRTUAL = FOREVER + 1  # window key of the virtual origin of a plan starting mid-lane
_RETIME_SLACK_MS = 3000  # a timed route this much later than its route search predicted: try more

_RIDE_TOLERANCE = 0.1  # m/s a robot held to a plan's lane average may fall short of its exit speed

Transition = tuple[int, int, bool, bool, bool]
"""A lane traversal: (speed level at the far node, duration ms, exceeds the slow speed,
needs the robot exactly on its profile, leaves it exactly on its profile)."""

_Around = tuple[
    tuple[Windows, Windows],
    tuple[Windows, Windows],
    tuple[tuple[tuple[Transition, ...], ...], tuple[tuple[Transition, ...], ...]],
]
"""Timing search, per route position: lane windows, next node windows, and the allowed
transitions per level for a robot off and exactly on its profile."""

Spans = Mapping[str, Sequence[tuple[int, int]]]
"""Time spans ``[start, end)`` in ms per resource."""

_Move = tuple[str, str, tuple[tuple[int, bool], ...], tuple[tuple[int, bool], ...]]
"""A route-search move: next node, lane, the lane's options, its fastest option alone."""


class NoPlan(AisleError):
    """No plan satisfies a request; ``reason`` says why, ``expansions`` how hard we tried."""

    def __init__(self, owner: str, reason: str, expansions: int = 0) -> None:
        super().__init__(f"no plan for {owner!r}: {reason}")
        self.owner = owner
        self.reason = reason
        self.expansions = expansions


class ReservationConflict(AisleError):
    """A plan overlaps reservations or blocks of other owners and cannot be reserved."""


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """Knobs of the planner (times in ms unless the name says otherwise)."""

    margin_ms: int = DEFAULT_MARGIN_MS
    """Clearance added past every reserved step's exit."""
    slow_speed: float = 0.5
    """Top speed in region-3 slow zones, m/s (the simulator's ``region3_speed``)."""
    time_quantum_ms: int = 1
    """Lane traversal times are rounded up to a multiple of this (tests use coarse quanta)."""
    default_goal_hold_ms: int = 10_000
    """How long a goal is held after its action when a request does not say (parking)."""
    max_expansions: int = 100_000
    """Search budget (states expanded per search) when the request does not give one."""
    route_speeds: tuple[float, ...] = (0.8, 0.55)
    """Route searches to try, as fractions of the top speed (then stop-and-go)."""
    goal_bound: bool = True
    """Route search: raise the heuristic to the first time the goal can be reached at all
    (:func:`goal_arrivals`). Same arrival either way; far fewer states expanded when the goal
    is taken for a while, but equally early routes may be broken differently."""
    slack_tolerance_ms: int = 100
    """Timing search: drop a moving label if another arrives no later and can be shifted at
    most this much less late (0: exact dominance)."""
    repair_factor: float = 1.5
    """Replan others when a new plan costs more than this times its reservation-free optimum."""
    repair_k: int = 2
    """Robots added to the replanned set per repair iteration."""
    repair_iterations: int = 3
    """Repair iterations (the replanned set grows by ``repair_k`` each time)."""
    repair_expansions: int = 4_000
    """Search budget of one repair: states expanded over all its plans. Counted, not timed
    (it was 0.1 s of wall clock), so that a repair, and so a lockstep run, does not depend on
    the machine's speed or load: under load the wall-clock budget cut repairs at different
    points, and the same seed gave different runs. 4,000 is about what 0.1 s allowed (about
    32,000 states a second in a 300 s experiment run; repairs used 134 on average, 4,471 at
    most)."""
    expiry_quantum_ms: int = 5_000
    """Expiry buckets of the reservation table (see "Expiry buckets" in
    :mod:`services.fleet.timeline`): a prune forgets what ended by its time rounded down to
    this, keeping ended intervals up to this much longer, and the table keeps one expiry
    entry per robot, kind and this much time rather than one per write."""


@dataclass(frozen=True, slots=True)
class Step:
    """One plan step: ``resource`` is occupied for ``[enter_ms, exit_ms)``."""

    resource: str
    enter_ms: int
    exit_ms: int
    action: int = pb.STEP_ACTION_MOVE


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """What to plan for one robot.

    ``start`` is the node the robot stands on at ``start_ms``, or the lane it is driving along
    towards ``heading_to`` (then the plan starts on that lane, timed from rest as a bound).
    ``start_action`` (LIFT / SET_DOWN) is done on the start node before leaving; ``goal_action``
    on the goal, which is then held ``goal_hold_ms`` more (None: the configured default).
    ``carrying``: the robot is loaded while it moves, so it may not enter ``loaded_forbidden``
    (the nodes holding racks; the start and goal nodes are exempt, so one set serves every
    loaded robot: on the MovingAI map it holds 16,000 nodes, and a copy per request kept in
    every loaded robot's plan was tens of megabytes per hundred loaded robots). It may also
    be a function returning that set, called each time a search for the request starts: the
    fleet manager passes its current rack nodes so, and a request the table plans again
    later (the repair step replanning robots it moves) sees the racks where they stand then.
    Given the set itself, each loaded robot's plan kept the set of its own time, rebuilt
    after every rack moved: 171 sets of 16,000 nodes, 90 MB, for 288 loaded robots at 800
    robots (``benchmarks/fleet_cpu.py``, 400 s; 9 sets with the function). ``avoid``:
    resources never to use (the start node is exempt).
    ``blocks``: extra hard blocks for this search; ``slow``: extra slow zones (region 3).
    ``ignore_owners``: owners whose intervals do not bind this robot (its own region-2 block).
    ``max_expansions`` / ``deadline_s``: search budget (states expanded / wall-clock seconds).
    ``prefix``: steps of the robot's current plan it is committed to before ``start`` (a
    moving robot, planned in real time, will have driven on by the time the plan reaches it):
    they are kept as they are, the plan's steps begin with them, and the search starts where
    they end. The last prefix step is either a node, an end of the lane ``start``, left at
    ``start_ms``, or a lane into the node ``start`` (``heading_to`` None), left at
    ``start_ms``: the robot stops there (see ``depart_ms``). The prefix must still be free of
    other owners and blocks.
    ``depart_ms``: the robot does not leave its start node before then (0: as soon as its
    start action is done): a robot driving on to ``start`` while its plan is on its way waits
    there for the plan instead of being late on it.
    """

    owner: str
    start: str
    goal: str
    start_ms: int
    goal_action: int = pb.STEP_ACTION_HOLD
    goal_hold_ms: int | None = None
    start_action: int = pb.STEP_ACTION_HOLD
    heading_to: str | None = None
    carrying: bool = False
    loaded_forbidden: frozenset[str] | Callable[[], frozenset[str]] = frozenset()
    avoid: frozenset[str] = frozenset()
    blocks: Spans = field(default_factory=dict)
    slow: Spans = field(default_factory=dict)
    ignore_owners: frozenset[str] = frozenset()
    max_expansions: int | None = None
    deadline_s: float | None = None
    prefix: tuple[Step, ...] = ()
    depart_ms: int = 0

    def without_prefix(self, now_ms: int) -> PlanRequest:
        """The same request from where its prefix begins, at ``now_ms`` at the earliest (a
        request without one is returned as it is, ``start_ms`` raised to ``now_ms``)."""
        if not self.prefix:
            return dataclasses.replace(self, start_ms=max(self.start_ms, now_ms))
        first = self.prefix[0]
        heading_to = None
        if is_lane(first.resource):
            # (a lane alone leads to the start node when the plan begins there)
            after = self.prefix[1].resource if len(self.prefix) > 1 else self.heading_to
            heading_to = after or self.start
        return dataclasses.replace(
            self,
            start=first.resource,
            heading_to=heading_to,
            start_ms=max(first.enter_ms, now_ms),
            prefix=(),
        )


class FreeOptimum:
    """A plan's reservation-free travel time (no robots, blocks, slow zones), searched only
    when first read, with a lower bound known at once.

    The planner needs the optimum only to decide whether a plan costs more than
    ``repair_factor`` times it (:meth:`Plan.costs_over`), and the bound (the start action,
    then the goal distance from rest to rest at the robot's limits) nearly always decides
    that alone: on the 800-robot map the optimum was 3 % above it for the median plan, one
    plan in 271 needed the search, and that search, one more route and timing search per
    plan, had been a tenth of the fleet manager's time there.
    """

    __slots__ = ("_compute", "_ms", "lower_bound_ms")

    def __init__(self, lower_bound_ms: int, compute: Callable[[], int]) -> None:
        self.lower_bound_ms = lower_bound_ms
        self._compute: Callable[[], int] | None = compute
        self._ms: int | None = None

    @classmethod
    def known(cls, ms: int) -> FreeOptimum:
        """An optimum known already (e.g. a robot holding its place: 0)."""
        found = cls(ms, lambda: ms)
        found._ms, found._compute = ms, None
        return found

    @property
    def ms(self) -> int:
        """The optimum itself (searched at the first read; raises :class:`NoPlan` if that
        search finds nothing, and again at every read)."""
        if self._ms is None:
            assert self._compute is not None
            self._ms = self._compute()
            self._compute = None
        return self._ms


@dataclass(frozen=True, slots=True)
class Plan:
    """A planned route: its steps, when it reaches the goal and what that costs."""

    owner: str
    steps: tuple[Step, ...]
    arrival_ms: int
    """When the robot reaches the goal node (before its goal action)."""
    start_ms: int
    free_optimum: FreeOptimum
    """The reservation-free travel time of the same request (see :class:`FreeOptimum`)."""
    expansions: int
    request: PlanRequest

    @property
    def free_optimum_ms(self) -> int:
        """The reservation-free travel time of the same request (searched when first read)."""
        return self.free_optimum.ms

    @property
    def cost_ms(self) -> int:
        """Travel time: arrival at the goal minus the start time."""
        return self.arrival_ms - self.start_ms

    def costs_over(self, factor: float) -> bool:
        """Whether the plan costs more than ``factor`` times its reservation-free optimum
        (the optimum is searched only if its lower bound cannot tell)."""
        cost = self.cost_ms
        return cost > factor * self.free_optimum.lower_bound_ms and cost > factor * (
            self.free_optimum.ms
        )

    @property
    def end_ms(self) -> int:
        """When the plan's last step (the goal hold) ends."""
        return self.steps[-1].exit_ms

    @property
    def nodes(self) -> list[str]:
        """The node steps' resources in order."""
        return [s.resource for s in self.steps if not is_lane(s.resource)]


# --------------------------------------------------------------------------- motion model


def lane_time_s(v0: float, v1: float, length: float, limits: RobotLimits, cap: float) -> float:
    """Fastest time to drive ``length`` metres entering at ``v0`` and leaving at ``v1`` m/s.

    Accelerate at ``limits.accel`` up to at most ``cap``, then brake at ``limits.decel``. The
    caller ensures the speeds are reachable (see :func:`reachable`).
    """
    a, b = limits.accel, limits.decel
    peak = math.sqrt((2 * a * b * length + b * v0 * v0 + a * v1 * v1) / (a + b))
    peak = max(min(cap, peak), v0, v1)
    if peak <= 0:
        return 0.0
    d_acc = (peak * peak - v0 * v0) / (2 * a)
    d_dec = (peak * peak - v1 * v1) / (2 * b)
    return (peak - v0) / a + (peak - v1) / b + max(0.0, length - d_acc - d_dec) / peak


def reachable(v0: float, v1: float, length: float, limits: RobotLimits) -> bool:
    """Whether a robot entering a lane at ``v0`` can leave it at ``v1`` (m/s)."""
    return (
        v1 * v1 <= v0 * v0 + 2 * limits.accel * length + _EPS
        and v1 * v1 >= v0 * v0 - 2 * limits.decel * length - _EPS
    )


def stop_time_s(v: float, distance: float, limits: RobotLimits) -> float:
    """Least time to come to rest having covered at least ``distance`` m, starting at ``v``."""
    a, b = limits.accel, limits.decel
    d = max(distance, v * v / (2 * b))
    peak = min(limits.max_speed, math.sqrt((2 * a * b * d + b * v * v) / (a + b)))
    peak = max(peak, v)
    if peak <= 0:
        return 0.0
    d_acc = (peak * peak - v * v) / (2 * a)
    d_dec = peak * peak / (2 * b)
    return (peak - v) / a + peak / b + max(0.0, d - d_acc - d_dec) / peak


def speed_levels(graph: ResourceGraph, slow_speed: float) -> tuple[float, ...]:
    """The speeds a robot may have when passing a node: 0, the slow speed, the top speed, and
    the speeds reached after accelerating over 1, 2, ... typical (median) lanes from rest."""
    limits = graph.layout.robot
    lengths = sorted(graph.lengths[lane] for lane in graph.ends)
    levels = {0.0, limits.max_speed, min(slow_speed, limits.max_speed)}
    if lengths:
        typical = lengths[len(lengths) // 2]
        j = 1
        while len(levels) < _MAX_LEVELS:
            v = math.sqrt(2 * limits.accel * j * typical)
            if v >= limits.max_speed - 1e-6:
                break
            levels.add(v)
            j += 1
    return tuple(sorted(levels))


@dataclass(frozen=True, slots=True)
class LaneTimes:
    """Fixed lane times for the route search.

    ``options[lane]`` lists ``(duration ms, fast)`` choices: a fast one is not allowed in a
    slow zone, the other crawls at the slow speed. ``ms_per_m`` is the least time per metre
    over all lanes (the heuristic's rate). ``speed_factor``: the route speed as a fraction of
    the top speed, or None for stop-and-go (rest to rest on every lane).
    """

    speed_factor: float | None
    options: dict[str, tuple[tuple[int, bool], ...]]
    ms_per_m: float
    single: dict[str, tuple[tuple[int, bool], ...]] = field(default_factory=dict)
    """Per lane, its fastest option alone (for lanes without slow zones) as
    ``((duration, False),)``: outside a slow zone every option's windows are the same."""


class MotionModel:
    """How robots move on a resource graph: lane times, speed levels, heuristics.

    ``neighbors[node]`` lists ``(next node, lane)``. ``moves[lane][level]`` lists the timing
    search's :data:`Transition` s from ``level``, fastest first; :meth:`lane_times` gives the
    route search's. Durations are rounded up to multiples of ``quantum_ms``, so plans are never
    faster than the robot. Lane times and goal distances are cached.
    """

    def __init__(self, graph: ResourceGraph, *, slow_speed: float = 0.5, quantum_ms: int = 1):
        if quantum_ms < 1:
            raise ValueError(f"quantum_ms must be >= 1, got {quantum_ms}")
        self.graph = graph
        self.limits = graph.layout.robot
        self.quantum_ms = quantum_ms
        self.slow_speed = min(slow_speed, self.limits.max_speed)
        self.levels = speed_levels(graph, self.slow_speed)
        self.fast_level = tuple(v > self.slow_speed + 1e-6 for v in self.levels)
        # The level that only exists for slow zones (None if it is also a natural one).
        natural = speed_levels(graph, 0.0)
        slow = self.slow_speed
        self.crawl_level = None if slow in natural else self.levels.index(slow)
        neighbors: dict[str, list[tuple[str, str]]] = {n: [] for n in graph.layout.nodes}
        by_length: dict[float, tuple[tuple[Transition, ...], ...]] = {}
        self.moves: dict[str, tuple[tuple[Transition, ...], ...]] = {}
        self.lengths: dict[str, float] = {}
        for lane in sorted(graph.ends):
            a, b = graph.ends[lane]
            length = graph.lengths[lane]
            key = round(length, 9)
            if key not in by_length:
                by_length[key] = self._transitions(length)
            self.moves[lane] = by_length[key]
            self.lengths[lane] = length
            neighbors[a].append((b, lane))
            neighbors[b].append((a, lane))
        self.neighbors = {n: tuple(v) for n, v in neighbors.items()}
        self._lane_times: dict[float | None, LaneTimes] = {}
        self._adjacency: dict[float | None, dict[str, tuple[_Move, ...]]] = {}
        self._stop_rows: dict[float, tuple[tuple[int, ...], tuple[bool, ...]]] = {}
        # Keyed by id() of a table in ``moves``, which lives as long as the model.
        self._allowed: dict[
            tuple[int, tuple[bool, ...], int | None], tuple[tuple[Transition, ...], ...]
        ] = {}
        self._timing_moves: dict[
            tuple[int, tuple[bool, ...], int | None, bool],
            tuple[tuple[tuple[Transition, ...], ...], tuple[tuple[Transition, ...], ...]],
        ] = {}
        self._distances: dict[str, dict[str, float]] = {}
        self._distance_arrays: dict[str, tuple[dict[str, int], list[float]]] = {}

    def _ms(self, seconds: float) -> int:
        q = self.quantum_ms
        return math.ceil(seconds * 1000 / q - 1e-6) * q

    def lane_times(self, speed_factor: float | None) -> LaneTimes:
        """Route-search lane times at ``speed_factor`` times the top speed (at most the slow
        speed in slow zones), or rest to rest on every lane for None (cached)."""
        found = self._lane_times.get(speed_factor)
        if found is None:
            if speed_factor is not None and not 0 < speed_factor <= 1:
                raise ValueError(f"speed_factor must be in (0, 1], got {speed_factor}")
            # One options tuple per lane length, shared by the lanes of that length (on a grid
            # map nearly all lanes): the tables of every speed are kept, 55k nodes each.
            by_length: dict[float, tuple[tuple[int, bool], ...]] = {}
            singles: dict[float, tuple[tuple[int, bool], ...]] = {}
            options, single = {}, {}
            for lane, length in self.lengths.items():
                found_options = by_length.get(length)
                if found_options is None:
                    found_options = by_length[length] = self._options(speed_factor, length)
                    singles[length] = ((found_options[0][0], False),)
                options[lane], single[lane] = found_options, singles[length]
            rate = min((options[lane][0][0] / self.lengths[lane] for lane in options), default=0)
            found = LaneTimes(speed_factor, options, rate, single)
            self._lane_times[speed_factor] = found
        return found

    def adjacency(self, lane_times: LaneTimes) -> dict[str, tuple[_Move, ...]]:
        """Per node, its moves ``(next node, lane, lane options, fastest option alone)`` under
        ``lane_times`` (one of :meth:`lane_times`; cached)."""
        found = self._adjacency.get(lane_times.speed_factor)
        if found is None or self._lane_times.get(lane_times.speed_factor) is not lane_times:
            options, single = lane_times.options, lane_times.single
            found = {
                node: tuple((nxt, lane, options[lane], single[lane]) for nxt, lane in moves)
                for node, moves in self.neighbors.items()
            }
            if self._lane_times.get(lane_times.speed_factor) is lane_times:
                self._adjacency[lane_times.speed_factor] = found
        return found

    def prepare(self, speed_factors: Iterable[float | None]) -> None:
        """Build the lane times and adjacency of these route speeds now rather than at their
        first search: a long-running fleet then holds them from the start (on the MovingAI
        map, 21 MB and 0.3 s each; built lazily, they showed as memory growing mid-run)."""
        for factor in speed_factors:
            self.adjacency(self.lane_times(factor))

    def _options(self, speed_factor: float | None, length: float) -> tuple[tuple[int, bool], ...]:
        limits, slow = self.limits, self.slow_speed
        if speed_factor is None:
            fast = lane_time_s(0.0, 0.0, length, limits, limits.max_speed)
            crawl = lane_time_s(0.0, 0.0, length, limits, slow)
        else:
            speed = speed_factor * limits.max_speed
            fast, crawl = length / speed, length / min(speed, slow)
        fast_ms, crawl_ms = self._ms(fast), self._ms(crawl)
        return ((fast_ms, True), (crawl_ms, False)) if crawl_ms > fast_ms else ((fast_ms, False),)

    def _transitions(self, length: float) -> tuple[tuple[Transition, ...], ...]:
        """Per level, the lane traversals a robot following a plan can actually drive.

        The simulated robot holds itself to the plan's schedule, which is linear along each
        lane: after a lane it has at least the lane's average speed, or exactly the plan's
        speed if it accelerated at full rate all along (from rest or from such a lane). So a
        traversal either accelerates at full rate (and needs the robot exactly on profile) or
        averages at least its exit speed (less a small tolerance); nothing else is offered.
        """
        limits, slow, top = self.limits, self.slow_speed, self.limits.max_speed
        table = []
        for v0 in self.levels:
            options: list[Transition] = []
            for k1, v1 in enumerate(self.levels):
                if not reachable(v0, v1, length, limits):
                    continue
                full_rate = v1 > v0 and v1 * v1 >= v0 * v0 + 2 * limits.accel * length - 1e-6
                exact = full_rate or v1 == 0 or v1 >= top - 1e-6
                at_top = lane_time_s(v0, v1, length, limits, top)
                variants = [(at_top, max(v0, v1) > slow + 1e-6)]
                if not variants[0][1]:
                    crawling = lane_time_s(v0, v1, length, limits, slow)
                    if crawling > at_top + 1e-9:
                        variants = [(at_top, True), (crawling, False)]
                for seconds, fast in variants:
                    if full_rate or length / seconds >= v1 - _RIDE_TOLERANCE:
                        options.append((k1, self._ms(seconds), fast, full_rate, exact))
            table.append(tuple(sorted(options, key=lambda t: (t[1], t[0]))))
        return tuple(table)

    def allowed_moves(
        self, lane: str, stoppable: Sequence[bool], crawl: int | None
    ) -> tuple[tuple[Transition, ...], ...]:
        """``moves[lane]`` without the transitions to a level the robot cannot stop from in
        time (``stoppable``) or to the level ``crawl`` (cached)."""
        table = self.moves[lane]
        key = (id(table), tuple(stoppable), crawl)
        found = self._allowed.get(key)
        if found is None:
            found = tuple(
                tuple(t for t in row if stoppable[t[0]] and t[0] != crawl) for row in table
            )
            self._allowed[key] = found
        return found

    def timing_moves(
        self, lane: str, stoppable: Sequence[bool], crawl: int | None, from_rest: bool
    ) -> tuple[tuple[tuple[Transition, ...], ...], tuple[tuple[Transition, ...], ...]]:
        """The timing search's transitions over ``lane``, per level, as ``(loose, exact)``:
        :meth:`allowed_moves`, only from rest if ``from_rest`` (a robot caught mid-lane),
        and in ``loose`` without the full-rate transitions a robot off its exact speed
        profile cannot take (cached: building them was a tenth of a large fleet's time)."""
        table = self.moves[lane]
        key = (id(table), tuple(stoppable), crawl, from_rest)
        found = self._timing_moves.get(key)
        if found is None:
            allowed = self.allowed_moves(lane, stoppable, crawl)
            if from_rest:
                allowed = tuple(tuple(t for t in row if not t[0]) for row in allowed)
            loose = tuple(tuple(t for t in row if not t[3]) for row in allowed)
            found = self._timing_moves[key] = (loose, allowed)
        return found

    def stop_row(self, remaining: float) -> tuple[tuple[int, ...], tuple[bool, ...]]:
        """For ``remaining`` metres to go: per speed level, the least time (ms) to come to rest
        having covered them, and whether the robot can still stop within them (cached)."""
        found = self._stop_rows.get(remaining)
        if found is None:
            limits = self.limits
            found = (
                tuple(int(stop_time_s(v, remaining, limits) * 1000) for v in self.levels),
                tuple(v * v / (2 * limits.decel) <= remaining + 1e-6 for v in self.levels),
            )
            if len(self._stop_rows) >= _STOP_CACHE_SIZE:
                self._stop_rows.clear()
            self._stop_rows[remaining] = found
        return found

    def distances(self, goal: str) -> Mapping[str, float]:
        """Graph distance in metres from every node that can reach ``goal`` (cached)."""
        found = self._distances.get(goal)
        if found is None:
            found = self._distances[goal] = self._dijkstra(goal)
        return found

    def distance_arrays(self, goal: str) -> tuple[Mapping[str, int], Sequence[float]]:
        """:meth:`distances` as ``(index, row)``: ``row[index[node]]`` is the distance from
        ``node`` (``inf``, or no index, if it cannot reach ``goal``). The searches read it
        inline, two lookups and no call per neighbour: a call per neighbour was about 4 % of
        the fleet manager's profile at 800 robots in real time."""
        found = self._distance_arrays.get(goal)
        if found is None:
            dist = self.distances(goal)
            index = {node: i for i, node in enumerate(dist)}
            found = self._distance_arrays[goal] = (index, list(dist.values()))
        return found

    def _dijkstra(self, goal: str) -> dict[str, float]:
        dist = {goal: 0.0}
        heap = [(0.0, goal)]
        lengths = self.lengths
        while heap:
            d, node = heapq.heappop(heap)
            if d > dist[node]:
                continue
            for nxt, lane in self.neighbors[node]:
                nd = d + lengths[lane]
                if nd < dist.get(nxt, math.inf):
                    dist[nxt] = nd
                    heapq.heappush(heap, (nd, nxt))
        return dist


# --------------------------------------------------------------------------- searches


_INF = math.inf

_FREE_WINDOWS: dict[str, Windows] = {}
"""Every resource's windows with no reservations (:data:`ALWAYS_FREE`), filled as searches
look resources up."""


class WindowSource:
    """Free windows of resources for one search, cached for its duration.

    ``get(resource, fast)`` gives the usable windows; with ``fast``, slow-zone intervals count
    as busy (a robot faster than the slow speed must stay out of them). ``slowed`` holds the
    resources with slow zones. The base class has no reservations at all.
    """

    slowed: frozenset[str] = frozenset()

    def get(self, resource: str, fast: bool) -> Windows:
        """The usable free windows of ``resource``."""
        return ALWAYS_FREE

    def shared_cache(self) -> dict[str, Windows]:
        """A dict a search may use to cache ``get(resource, False)`` by resource (it may be
        shared between searches, so only ever store what ``get`` returned)."""
        return {}


class _NoReservations(WindowSource):
    """No reservations at all, with one cache for every search."""

    def shared_cache(self) -> dict[str, Windows]:
        """A cache shared by every search: all its windows are :data:`ALWAYS_FREE`."""
        return _FREE_WINDOWS


class _TableWindows(WindowSource):
    """Windows from a table's timelines, ignoring some owners, with per-request extras.

    Resources the request changes (held by an ignored owner, or with a request block) get
    their own windows, cached here; every other resource's are the table's shared ones."""

    def __init__(
        self, store: ResourceTimelines, ignore: Collection[str], blocks: Spans, slow: Spans
    ) -> None:
        self._store = store
        self._ignore = ignore
        self._own = store.resources_of(ignore)
        self._special = self._own | set(blocks)
        self._blocks = blocks
        self._slow = slow
        self.slowed = frozenset(slow) | store.resources_with(Kind.SLOW)
        self._plain: dict[str, Windows] = {}
        self._fast: dict[str, Windows] = {}
        self._shared = store.free_windows

    def shared_cache(self) -> dict[str, Windows]:
        """The table's own window cache when this request changes no resource's windows."""
        return {} if self._special else self._store.window_cache()

    def get(self, resource: str, fast: bool) -> Windows:
        """The usable free windows of ``resource`` (slow zones busy when ``fast``)."""
        fast = fast and resource in self.slowed
        if not fast and resource not in self._special:
            return self._shared(resource)
        cache = self._fast if fast else self._plain
        found = cache.get(resource)
        if found is None:
            extra = list(self._blocks.get(resource, ()))
            if fast:
                extra += self._slow.get(resource, ())
            found = cache[resource] = self._store.windows(
                resource,
                ignore=self._ignore if resource in self._own else (),
                extra=extra,
                include_slow=fast,
            )
        return found


_NO_RESERVATIONS = _NoReservations()


@dataclass(frozen=True, slots=True)
class Query:
    """One search: where from, where to, how long the goal is held, what to avoid, budget.

    ``ready_ms``: the earliest departure from the start (after a start action);
    ``goal_dwell_ms``: how long the goal must stay free after arrival; ``deadline``:
    ``time.perf_counter()`` value after which the search gives up; ``goal_bound``: see
    :attr:`PlannerConfig.goal_bound`.
    """

    owner: str
    start: str
    goal: str
    start_ms: int
    ready_ms: int
    goal_dwell_ms: int
    heading_to: str | None = None
    avoid: frozenset[str] = frozenset()
    exempt: frozenset[str] = frozenset()  # resources of ``avoid`` usable all the same
    max_expansions: int = 100_000
    deadline: float | None = None
    slack_ms: int = 0
    goal_bound: bool = True


@dataclass(frozen=True, slots=True)
class Route:
    """A route found by :func:`ftw_astar`: the nodes, the lanes between them, and the
    search's arrival and departure time at each node. With a mid-lane start the first node
    is the lane's origin, which the robot has already left."""

    nodes: tuple[str, ...]
    lanes: tuple[str, ...]
    arrive_ms: tuple[int, ...]
    depart_ms: tuple[int, ...]
    expansions: int

    @property
    def arrival_ms(self) -> int:
        """When the route reaches its last node."""
        return self.arrive_ms[-1]


def _start_window(source: WindowSource, query: Query) -> tuple[int, int]:
    """The start node's window holding ``[start_ms, ready_ms)``: (start, last)."""
    starts, lasts = source.get(query.start, False)
    i = bisect.bisect_left(lasts, query.ready_ms)
    if i == len(lasts) or starts[i] > query.start_ms:
        raise NoPlan(query.owner, f"start {query.start!r} is not free at {query.start_ms}")
    return starts[i], lasts[i]


def _origin(model: MotionModel, query: Query) -> str:
    """The node a mid-lane robot has left."""
    assert query.heading_to is not None
    a, b = model.graph.ends[query.start]
    return a if b == query.heading_to else b


def goal_arrivals(
    source: WindowSource,
    moves: Sequence[_Move],
    goal: str,
    dwell_ms: int,
    slowed: Collection[str] = frozenset(),
) -> tuple[list[int], list[int], int]:
    """When a route search can possibly arrive at ``goal``: ``(los, his, open_from)``.

    An arrival ``a`` needs a goal window holding ``[a, a + dwell_ms]`` and one lane into the
    goal (``moves``: the goal's moves, each lane with its route-search options) free for
    ``[a - d, a)``; the next node's own window is not checked, so this is a superset of the
    real arrivals. Returned as the sorted disjoint ranges ``[los[k], his[k]]``, and the time
    from which every arrival passes (``FOREVER`` if none), for the heuristic of
    :func:`ftw_astar`."""
    g_starts, g_lasts = source.get(goal, False)
    spans: list[tuple[int, int]] = []
    for _, lane, options, single in moves:
        for duration, fast in options if lane in slowed else single:
            l_starts, l_lasts = source.get(lane, fast)
            for g_start, g_last in zip(g_starts, g_lasts, strict=True):
                latest = g_last - dwell_ms
                if latest < g_start:
                    continue
                k = bisect.bisect_left(l_lasts, g_start)
                while k < len(l_starts) and l_starts[k] + duration <= latest:
                    lo = max(g_start, l_starts[k] + duration)
                    hi = min(latest, l_lasts[k])
                    if lo <= hi:
                        spans.append((lo, hi))
                    k += 1
    spans.sort()
    los: list[int] = []
    his: list[int] = []
    for lo, hi in spans:
        if his and lo <= his[-1] + 1:
            his[-1] = max(his[-1], hi)
        else:
            los.append(lo)
            his.append(hi)
    open_from = los[-1] if los and his[-1] >= FOREVER // 2 else FOREVER
    return los, his, open_from


def ftw_astar(
    model: MotionModel, lane_times: LaneTimes, source: WindowSource, query: Query
) -> Route:
    """The earliest-arrival route for ``query`` when lanes take ``lane_times``.

    SIPP: states are ``(node, free window)``, labelled with the earliest arrival; from a node
    standing in ``[arrive, last]``, a move departs at the earliest ``t >= ready`` with the
    lane free for ``[t, t + d)`` (plus margin) and the next node's window holding ``t + d``.
    Optimal for one robot given the reservations (no waiting on lanes). Raises NoPlan.

    The heuristic is the reservation-free travel time ``h`` to the goal, raised to the earliest
    time the goal can be reached at all (:func:`goal_arrivals`): ``f = max(t + h, first
    possible goal arrival >= t + h)``, admissible as both are lower bounds. Where the goal is
    taken for a while (a robot parked on it, traffic on its lanes), every state would
    otherwise have ``f`` below the real arrival and be expanded; raised, they tie at that
    arrival, and ties go to the state nearest the goal (smaller ``h``), so the search walks
    straight there. A state from which the goal cannot be reached in time is not queued.
    """
    dist = model.distances(query.goal)
    d_index, d_row = model.distance_arrays(query.goal)
    rate = lane_times.ms_per_m
    slowed, windows = source.slowed, source.get
    adjacency = model.adjacency(lane_times)
    avoid, exempt, goal, dwell = query.avoid, query.exempt, query.goal, query.goal_dwell_ms
    owner, max_expansions, deadline = query.owner, query.max_expansions, query.deadline
    first_moves: tuple[_Move, ...] | None = None
    if query.heading_to is None:
        window, last = _start_window(source, query)
        start = query.start
    else:
        start, window, last = _origin(model, query), _VIRTUAL, query.start_ms
        lane = query.start
        first_moves = ((query.heading_to, lane, lane_times.options[lane], lane_times.single[lane]),)
    if start not in dist:
        raise NoPlan(owner, f"goal {goal!r} is not reachable from {query.start!r}")
    # Window caches for this search: the table's shared cache where the request changes
    # nothing, so most lookups are one dict access and no call.
    plain = source.shared_cache()
    fast_windows: dict[str, Windows] = {}
    key0 = (start, window)
    # state -> (earliest arrival, previous state, lane, departure from the previous state)
    labels: dict[tuple[str, int], tuple[int, tuple[str, int] | None, str, int]] = {
        key0: (query.start_ms, None, "", 0)
    }
    h0 = int(dist[start] * rate)
    heap = [(query.start_ms + h0, h0, query.start_ms, key0, last, query.ready_ms)]
    push, pop, bisect_left = heapq.heappush, heapq.heappop, bisect.bisect_left
    if start == goal or not query.goal_bound:
        # (the start state itself may be the goal, reached by no lane: no raised heuristic)
        arrive_los: list[int] = []
        arrive_his: list[int] = []
        open_from = -FOREVER
    else:
        arrive_los, arrive_his, open_from = goal_arrivals(
            source, adjacency[goal], goal, dwell, slowed
        )
    bisect_right = bisect.bisect_right
    expansions = 0
    while heap:
        _, _, arrive, key, last, ready = pop(heap)
        if arrive > labels[key][0]:
            continue  # a better label of this state was pushed after this one
        node = key[1] != _VIRTUAL and key[0]
        if node == goal and arrive + dwell <= last:
            return _route_to(key, labels, expansions)
        expansions += 1
        # The budget checks stay inline in both searches (no helper): they run once per
        # expanded state, where a call costs a measurable share of the search.
        if expansions > max_expansions:
            raise NoPlan(owner, "expansion budget exhausted", expansions)
        if (
            deadline is not None
            and not expansions % _DEADLINE_CHECK_EVERY
            and time.perf_counter() > deadline
        ):
            raise NoPlan(owner, "time budget exhausted", expansions)
        moves = adjacency[node] if node else first_moves
        for nxt, lane, options, single in moves:  # type: ignore[union-attr]
            at = d_index.get(nxt)
            if at is None:
                continue
            d_next = d_row[at]
            if d_next == _INF or (
                avoid
                and ((nxt in avoid and nxt not in exempt) or (lane in avoid and lane not in exempt))
            ):
                continue
            found = plain.get(nxt)
            if found is None:
                found = plain[nxt] = windows(nxt, False)
            n_starts, n_lasts = found
            n_count = len(n_starts)
            h = -1
            for duration, fast in options if lane in slowed else single:
                cache = fast_windows if fast else plain
                found = cache.get(lane)
                if found is None:
                    found = cache[lane] = windows(lane, fast)
                l_starts, l_lasts = found
                l_count = len(l_starts)
                i = bisect_left(l_lasts, ready + duration)
                while i < l_count:
                    t_lo = l_starts[i]
                    if t_lo > last:
                        break
                    t_hi = l_lasts[i] - duration
                    i += 1
                    if t_lo < ready:
                        t_lo = ready
                    if t_hi > last:
                        t_hi = last
                    if t_lo > t_hi:
                        continue
                    reach_lo = t_lo + duration
                    reach_hi = t_hi + duration
                    j = bisect_left(n_lasts, reach_lo)
                    while j < n_count:
                        n_start = n_starts[j]
                        if n_start > reach_hi:
                            break
                        reach = reach_lo if reach_lo > n_start else n_start
                        new = (nxt, n_start)
                        old = labels.get(new)
                        if old is None or reach < old[0]:
                            labels[new] = (reach, key, lane, reach - duration)
                            if h < 0:
                                h = int(d_next * rate)
                            f = reach + h
                            if f < open_from:  # raise f to the first possible goal arrival
                                k = bisect_right(arrive_los, f) - 1
                                if k < 0 or f > arrive_his[k]:
                                    if k + 1 == len(arrive_los):
                                        j += 1
                                        continue  # the goal cannot be reached from here
                                    f = arrive_los[k + 1]
                            push(heap, (f, h, reach, new, n_lasts[j], reach))
                        j += 1
    raise NoPlan(owner, "no route in the free time windows", expansions)


def _route_to(
    key: tuple[str, int],
    labels: dict[tuple[str, int], tuple[int, tuple[str, int] | None, str, int]],
    expansions: int,
) -> Route:
    reach, previous, lane, leave = labels[key]
    nodes, lanes, arrive, depart = [key[0]], [], [reach], [reach]
    while previous is not None:
        nodes.append(previous[0])
        lanes.append(lane)
        depart.append(leave)
        reach, previous, lane, leave = labels[previous]
        arrive.append(reach)
    return Route(
        nodes=tuple(reversed(nodes)),
        lanes=tuple(reversed(lanes)),
        arrive_ms=tuple(reversed(arrive)),
        depart_ms=tuple(reversed(depart)),
        expansions=expansions,
    )


class _Label:
    """A timing-search state: at route position ``index``, in the window starting at
    ``window``, at speed level ``level``.

    Standing (level 0): arrived at ``lo``, may leave from ``ready`` up to ``hi`` (the window's
    last exit). Moving: passes the node at any time in ``[lo, hi]`` (the chain since the last
    stop shifts rigidly); ``exact``: the robot is known to be at exactly this speed (not
    faster). ``duration`` is the lane traversal that led here.
    """

    __slots__ = ("alive", "duration", "exact", "hi", "index", "level", "lo", "parent", "ready")

    def __init__(
        self,
        index: int,
        level: int,
        exact: bool,
        lo: int,
        hi: int,
        parent: _Label | None = None,
        duration: int = 0,
    ) -> None:
        self.index = index
        self.level = level
        self.exact = exact
        self.lo = lo
        self.hi = hi
        self.ready = lo
        self.parent = parent
        self.duration = duration
        self.alive = True


@dataclass(frozen=True, slots=True)
class Timed:
    """A route timed by :func:`retime`: node arrival / departure times, speed levels."""

    nodes: tuple[str, ...]
    lanes: tuple[str, ...]
    arrive_ms: tuple[int, ...]
    depart_ms: tuple[int, ...]
    levels: tuple[int, ...]
    expansions: int

    @property
    def arrival_ms(self) -> int:
        """When the robot reaches the last node."""
        return self.arrive_ms[-1]


def retime(
    model: MotionModel,
    source: WindowSource,
    nodes: Sequence[str],
    lanes: Sequence[str],
    query: Query,
) -> Timed:
    """The earliest kinematically exact timing of the node sequence ``nodes`` (joined by
    ``lanes``) that fits the free windows and ends standing on the last node for
    ``query.goal_dwell_ms``. Raises NoPlan if there is none.

    A* over ``(position, window, speed level)`` with interval labels (see :class:`_Label`);
    the heuristic is the 1-D rest-to-rest time over the remaining length.
    """
    last_index = len(nodes) - 1
    remaining = [0.0] * (last_index + 1)
    for i in range(last_index - 1, -1, -1):
        remaining[i] = remaining[i + 1] + model.lengths[lanes[i]]
    # Per position: the least time to stop from each level, and which levels can stop in time.
    stops = [model.stop_row(r) for r in remaining]
    slowed = source.slowed
    crawl = model.crawl_level
    if crawl is not None and any(r in slowed for r in itertools.chain(nodes, lanes)):
        crawl = None  # the route has slow zones: crawling may be needed
    get, fast_level = source.get, model.fast_level
    # Per position, filled when first expanded: the lane's and the next node's windows, each
    # as (plain, fast) so a transition's flag indexes them, and the transitions per level
    # that end at a speed the robot can still stop from.
    around: list[_Around | None] = [None] * (last_index + 1)
    owner, max_expansions, deadline = query.owner, query.max_expansions, query.deadline
    expansions = 0
    standing: dict[tuple[int, int], _Label] = {}
    passing: dict[tuple[int, int, int, bool], list[_Label]] = {}
    if query.heading_to is None:
        window, last = _start_window(source, query)
        first = _Label(0, 0, True, query.start_ms, last)
        first.ready = query.ready_ms
        standing[0, window] = first
    else:
        first = _Label(0, 0, True, query.start_ms, query.start_ms)
    counter = itertools.count()
    heap = [(query.start_ms + stops[0][0][0], 0, next(counter), first)]
    push, pop, bisect_left = heapq.heappush, heapq.heappop, bisect.bisect_left
    dwell, slack = query.goal_dwell_ms, query.slack_ms
    while heap:
        label = pop(heap)[3]
        if not label.alive:
            continue
        i = label.index
        if i == last_index:
            if label.level == 0 and label.lo + dwell <= label.hi:
                return _timed(label, nodes, lanes, dwell, expansions)
            continue
        expansions += 1
        if expansions > max_expansions:
            raise NoPlan(owner, "expansion budget exhausted", expansions)
        if (
            deadline is not None
            and not expansions % _DEADLINE_CHECK_EVERY
            and time.perf_counter() > deadline
        ):
            raise NoPlan(owner, "time budget exhausted", expansions)
        near = around[i]
        if near is None:
            lane, nxt = lanes[i], nodes[i + 1]
            # A robot caught mid-lane is timed from rest and stops at the lane's end. The
            # pair is indexed by ``exact``: a robot off its profile cannot take full-rate
            # transitions.
            from_rest = i == 0 and query.heading_to is not None
            near = around[i] = (
                (get(lane, False), get(lane, True)),
                (get(nxt, False), get(nxt, True)),
                model.timing_moves(lane, stops[i + 1][1], crawl, from_rest),
            )
        lane_windows, node_windows, by_profile = near
        next_row = stops[i + 1][0]
        dep_lo = label.ready if label.level == 0 else label.lo
        dep_hi = label.hi
        index = i + 1
        for level, duration, fast, _, exact in by_profile[label.exact][label.level]:
            l_starts, l_lasts = lane_windows[fast]
            n_starts, n_lasts = node_windows[fast_level[level]]
            l_count, n_count = len(l_starts), len(n_starts)
            a = bisect_left(l_lasts, dep_lo + duration)
            while a < l_count:
                t_lo = l_starts[a]
                if t_lo > dep_hi:
                    break
                t_hi = l_lasts[a] - duration
                a += 1
                if t_lo < dep_lo:
                    t_lo = dep_lo
                if t_hi > dep_hi:
                    t_hi = dep_hi
                if t_lo > t_hi:
                    continue
                a_lo, a_hi = t_lo + duration, t_hi + duration
                b = bisect_left(n_lasts, a_lo)
                while b < n_count:
                    n_start = n_starts[b]
                    if n_start > a_hi:
                        break
                    lo = a_lo if a_lo > n_start else n_start
                    b += 1
                    if level == 0:
                        old = standing.get((index, n_start))
                        if old is not None:
                            if old.lo <= lo:
                                continue
                            old.alive = False
                        new = _Label(index, 0, True, lo, n_lasts[b - 1], label, duration)
                        standing[index, n_start] = new
                    else:
                        hi = a_hi if a_hi < n_lasts[b - 1] else n_lasts[b - 1]
                        # Interval dominance among the moving labels of this state.
                        state = (index, n_start, level, exact)
                        group = passing.get(state)
                        if group is None:
                            group = passing[state] = []
                        else:
                            dominated = beaten = False
                            for other in group:
                                if other.lo <= lo and other.hi + slack >= hi:
                                    dominated = True
                                    break
                                if lo <= other.lo and hi + slack >= other.hi:
                                    beaten = True
                            if dominated:
                                continue
                            if beaten:
                                kept = []
                                for other in group:
                                    if lo <= other.lo and hi + slack >= other.hi:
                                        other.alive = False
                                    else:
                                        kept.append(other)
                                group[:] = kept
                        new = _Label(index, level, exact, lo, hi, label, duration)
                        group.append(new)
                    push(heap, (lo + next_row[level], -lo, next(counter), new))
    raise NoPlan(owner, "the route cannot be timed in the free windows", expansions)


def _timed(
    goal: _Label, nodes: Sequence[str], lanes: Sequence[str], dwell: int, expansions: int
) -> Timed:
    arrive: list[int] = []
    depart: list[int] = []
    levels: list[int] = []
    leave = goal.lo + dwell
    label: _Label | None = goal
    while label is not None:
        reach = label.lo if label.level == 0 else leave
        arrive.append(reach)
        depart.append(leave)
        levels.append(label.level)
        leave = reach - label.duration
        label = label.parent
    return Timed(
        nodes=tuple(nodes),
        lanes=tuple(lanes),
        arrive_ms=tuple(reversed(arrive)),
        depart_ms=tuple(reversed(depart)),
        levels=tuple(reversed(levels)),
        expansions=expansions,
    )


def _steps(timed: Timed, query: Query, start_action: int, goal_action: int) -> list[Step]:
    """The plan steps of a timed route: node, lane, node, ... (a mid-lane start: lane first)."""
    steps: list[Step] = []
    last = len(timed.nodes) - 1
    for i, node in enumerate(timed.nodes):
        if i == 0 and query.heading_to is not None:
            steps.append(Step(timed.lanes[0], timed.depart_ms[0], timed.arrive_ms[1]))
            continue
        if i == last:
            action = goal_action
        elif i == 0:
            action = start_action
        else:
            action = pb.STEP_ACTION_HOLD if timed.levels[i] == 0 else pb.STEP_ACTION_MOVE
        steps.append(Step(node, timed.arrive_ms[i], timed.depart_ms[i], action))
        if i < last:
            steps.append(Step(timed.lanes[i], timed.depart_ms[i], timed.arrive_ms[i + 1]))
    return steps


def timed_route(
    model: MotionModel,
    source: WindowSource,
    query: Query,
    route_speeds: Sequence[float] = PlannerConfig.route_speeds,
) -> Timed:
    """Route and time ``query``: a route search per speed of ``route_speeds`` (fractions of
    the top speed) then stop-and-go, each timed by :func:`retime`, until a timing arrives
    within a few seconds of its route's prediction; the earliest timed arrival wins.

    A search that gives up on its budget (expansions or time) ends the tries: the next
    speeds' searches cover the same states, and each spent the whole budget again (a robot
    whose route needed 9,200 expansions, given 8,000, spent 24,000 per attempt)."""
    best: Timed | None = None
    spent = 0
    # The reason, not the exception: a frame holding an exception caught in it is a
    # reference cycle (through the traceback), and took its locals to the cyclic collector.
    failure = ""
    for factor in (*route_speeds, None):
        try:
            route = ftw_astar(model, model.lane_times(factor), source, query)
            spent += route.expansions
            timed = retime(model, source, route.nodes, route.lanes, query)
        except NoPlan as exc:
            spent += exc.expansions
            failure = exc.reason
            if exc.reason.endswith("budget exhausted"):
                break
            continue
        spent += timed.expansions
        if best is None or timed.arrival_ms < best.arrival_ms:
            best = timed
        if timed.arrival_ms <= route.arrival_ms + _RETIME_SLACK_MS:
            break
    if best is None:
        raise NoPlan(query.owner, failure, spent)
    return dataclasses.replace(best, expansions=spent)


# --------------------------------------------------------------------------- reservations


class ReservationTable:
    """The reservations of every robot, and planning against them (prioritised, online).

    ``plans`` maps each owner to its reserved :class:`Plan`. Blocks (region 2) and slow zones
    (region 3) of humans or robots are kept by owner too; :meth:`release` removes anything
    an owner holds. Share one :class:`MotionModel` between tables of the same graph to share
    its caches.
    """

    def __init__(
        self,
        graph: ResourceGraph,
        config: PlannerConfig | None = None,
        model: MotionModel | None = None,
    ) -> None:
        self.graph = graph
        self.config = config or PlannerConfig()
        self.model = model or MotionModel(
            graph, slow_speed=self.config.slow_speed, quantum_ms=self.config.time_quantum_ms
        )
        self.timelines = ResourceTimelines(
            graph.conflicts, self.config.margin_ms, self.config.expiry_quantum_ms
        )
        self.plans: dict[str, Plan] = {}
        self._action_ms = math.ceil(graph.layout.robot.lift_time_s * 1000)
        self._free: OrderedDict[tuple[object, ...], tuple[int, Timed, Query]] = OrderedDict()
        self._free_nodes = 0  # the avoided nodes the cached entries hold

    # planning ------------------------------------------------------------------------------
    def plan(self, request: PlanRequest) -> Plan:
        """The plan for ``request`` against the table (see the module docstring); nothing is
        written. The owner's own reservations and ``request.ignore_owners`` do not bind it.
        Raises :class:`NoPlan` when there is none within the budget."""
        return self._plan(request)

    def free_optimum(self, request: PlanRequest) -> tuple[int, tuple[Step, ...]]:
        """The reservation-free travel time (ms) and steps of ``request``: no other robots,
        blocks or slow zones; ``avoid`` and the loaded-robot rule still apply."""
        arrival_ms, timed, free_query = self._free_timing(self.query(request))
        steps = _steps(timed, free_query, request.start_action, request.goal_action)
        shift = request.start_ms
        return arrival_ms, tuple(
            Step(s.resource, s.enter_ms + shift, s.exit_ms + shift, s.action) for s in steps
        )

    def _free_timing(self, query: Query) -> tuple[int, Timed, Query]:
        """The reservation-free timing of ``query`` shifted to start at 0 (cached per request
        shape): its travel time, the timing and the shifted query."""
        key = (query.start, query.heading_to, query.goal, query.ready_ms - query.start_ms)
        key += (query.goal_dwell_ms, query.avoid, query.exempt)
        found = self._free.get(key)
        if found is not None:
            self._free.move_to_end(key)
            return found
        free_query = dataclasses.replace(query, start_ms=0, ready_ms=key[3], deadline=None)
        timed = timed_route(self.model, _NO_RESERVATIONS, free_query, self.config.route_speeds)
        self._free_nodes += len(query.avoid)
        while self._free and (
            len(self._free) >= _FREE_CACHE_SIZE or self._free_nodes > _FREE_CACHE_NODES
        ):
            self._free_nodes -= len(self._free.popitem(last=False)[1][2].avoid)
        found = self._free[key] = (timed.arrival_ms, timed, free_query)
        return found

    def windows(self, request: PlanRequest) -> WindowSource:
        """The free windows ``request``'s robot sees: the table without its own intervals
        and ``ignore_owners``, plus the request's extra blocks and slow zones."""
        return _TableWindows(
            self.timelines,
            {request.owner, *request.ignore_owners},
            request.blocks,
            request.slow,
        )

    def _plan(self, request: PlanRequest, budget: _Budget | None = None) -> Plan:
        query = self.query(request)
        if request.prefix and not self.steps_free(request.owner, request.prefix, request):
            raise NoPlan(request.owner, "the steps it is committed to are taken")
        # Searched only when read (see FreeOptimum), with the request's own budget, not the
        # repair's narrower one below; from the request, not this query, which holds the
        # loaded robot's rack nodes as they are now: every plan kept in the table held the
        # set of its own time so (see PlanRequest).
        free = FreeOptimum(
            self._free_lower_bound(query), functools.partial(self._free_ms_of, request)
        )
        if budget is not None:
            if budget.left <= 0:
                raise NoPlan(request.owner, "repair budget exhausted")
            query = dataclasses.replace(
                query, max_expansions=min(query.max_expansions, budget.left)
            )
        try:
            timed = timed_route(self.model, self.windows(request), query, self.config.route_speeds)
        except NoPlan as exc:
            if budget is not None:
                budget.left -= max(exc.expansions, 1)
            raise
        if budget is not None:
            budget.left -= max(timed.expansions, 1)
        goal_action = request.goal_action
        return Plan(
            owner=request.owner,
            steps=(*request.prefix, *_steps(timed, query, request.start_action, goal_action)),
            arrival_ms=timed.arrival_ms,
            start_ms=request.start_ms,
            free_optimum=free,
            expansions=timed.expansions,
            request=request,
        )

    def steps_free(
        self, owner: str, steps: Iterable[Step], request: PlanRequest | None = None
    ) -> bool:
        """Whether ``steps`` (each plus the margin) are free of every owner's reservations and
        blocks but ``owner``'s own (and ``request``'s ``ignore_owners``), and of ``request``'s
        extra blocks."""
        ignore = {owner, *(request.ignore_owners if request is not None else ())}
        blocks = request.blocks if request is not None else {}
        margin = self.config.margin_ms
        for step in steps:
            if not self.timelines.is_free(step.resource, step.enter_ms, step.exit_ms, ignore):
                return False
            for start, end in blocks.get(step.resource, ()):
                if start < step.exit_ms + margin and step.enter_ms < end:
                    return False
        return True

    def _free_ms(self, query: Query) -> int:
        return self._free_timing(query)[0]

    def _free_ms_of(self, request: PlanRequest) -> int:
        return self._free_ms(self.query(request))

    def _free_lower_bound(self, query: Query) -> int:
        """A lower bound of the reservation-free travel time of ``query``: the start action,
        then the goal distance from rest to rest at the robot's limits (for a mid-lane start,
        from the lane's far end at top speed; 0 if the goal cannot be reached: the search
        will say so)."""
        heading_to = query.heading_to
        distance = self.model.distances(query.goal).get(heading_to or query.start)
        if distance is None:
            return 0
        limits = self.model.limits
        if heading_to is None:
            drive_s = stop_time_s(0.0, distance, limits)
        else:
            drive_s = distance / limits.max_speed
        return query.ready_ms - query.start_ms + max(0, int(drive_s * 1000) - 1)

    def query(self, request: PlanRequest, deadline: float | None = None) -> Query:
        """The search query of ``request`` (validated; raises ValueError if malformed)."""
        self._check(request)
        hold = request.goal_hold_ms
        if hold is None:
            hold = self.config.default_goal_hold_ms
        # The avoided sets are referenced, not copied (see PlanRequest): exemptions go apart.
        avoid, exempt = request.avoid, frozenset({request.start})
        forbidden = request.loaded_forbidden if request.carrying else frozenset()
        if callable(forbidden):
            forbidden = forbidden()
        if forbidden:
            avoid = forbidden | avoid if avoid else forbidden
            if request.goal not in request.avoid:
                exempt = frozenset({request.start, request.goal})
        if request.deadline_s is not None:
            own = time.perf_counter() + request.deadline_s
            deadline = own if deadline is None else min(deadline, own)
        return Query(
            owner=request.owner,
            start=request.start,
            goal=request.goal,
            start_ms=request.start_ms,
            ready_ms=max(
                request.start_ms + self._action_time(request.start_action), request.depart_ms
            ),
            goal_dwell_ms=self._action_time(request.goal_action) + hold,
            heading_to=request.heading_to,
            avoid=frozenset(avoid),
            exempt=exempt,
            max_expansions=request.max_expansions or self.config.max_expansions,
            deadline=deadline,
            slack_ms=self.config.slack_tolerance_ms,
            goal_bound=self.config.goal_bound,
        )

    def _action_time(self, action: int) -> int:
        return 0 if action == pb.STEP_ACTION_HOLD else self._action_ms

    def _check(self, request: PlanRequest) -> None:
        graph = self.graph
        if request.goal not in graph.layout.nodes:
            raise ValueError(f"goal {request.goal!r} is not a node")
        if request.heading_to is None:
            if request.start not in graph.layout.nodes:
                raise ValueError(f"start {request.start!r} is not a node (give heading_to?)")
        elif request.heading_to not in graph.ends.get(request.start, ()):
            raise ValueError(f"{request.heading_to!r} is not an end of lane {request.start!r}")
        if request.start_action not in _ACTIONS or request.goal_action not in _ACTIONS:
            raise ValueError("actions must be STEP_ACTION_HOLD, _LIFT or _SET_DOWN")
        if request.start_action != pb.STEP_ACTION_HOLD and (
            request.heading_to is not None or request.start == request.goal
        ):
            raise ValueError("a start action needs a start node other than the goal")
        if request.goal_hold_ms is not None and request.goal_hold_ms < 0:
            raise ValueError(f"goal_hold_ms must be >= 0, got {request.goal_hold_ms}")
        if request.prefix:
            self._check_prefix(request)

    def _check_prefix(self, request: PlanRequest) -> None:
        prefix, graph = request.prefix, self.graph
        last = prefix[-1]
        if request.heading_to is None:
            if not is_lane(last.resource) or request.start not in graph.ends.get(last.resource, ()):
                raise ValueError(
                    f"a prefix before the node {request.start!r} ends on a lane into it"
                )
        elif is_lane(last.resource):
            raise ValueError("a prefix before a lane ends on a node, an end of that lane")
        elif request.heading_to == last.resource or last.resource not in graph.ends[request.start]:
            raise ValueError(f"the prefix ends on {last.resource!r}, not at {request.start!r}")
        if last.exit_ms != request.start_ms:
            raise ValueError(f"the prefix leaves {last.resource!r} at {last.exit_ms}, not start_ms")
        for before, after in itertools.pairwise(prefix):
            if after.resource not in graph or after.enter_ms != before.exit_ms:
                raise ValueError(f"prefix step {after.resource!r} does not follow its step before")

    # reserving -----------------------------------------------------------------------------
    def reserve(self, plan: Plan) -> None:
        """Write ``plan``'s steps (each plus the margin); raises :class:`ReservationConflict`
        if a step overlaps another owner's reservation or block, or the owner holds a plan."""
        owner = plan.owner
        if owner in self.plans:
            raise ReservationConflict(f"{owner!r} already holds a plan; release it first")
        ignore = {owner, *plan.request.ignore_owners}
        for step in plan.steps:
            if not self.timelines.is_free(step.resource, step.enter_ms, step.exit_ms, ignore):
                raise ReservationConflict(
                    f"{owner!r}: {step.resource} [{step.enter_ms}, {step.exit_ms}) is taken"
                )
        self._write(plan)

    def _write(self, plan: Plan) -> None:
        """Write ``plan``'s steps unchecked (to restore a plan just removed)."""
        for step in plan.steps:
            self.timelines.reserve(plan.owner, step.resource, step.enter_ms, step.exit_ms)
        self.plans[plan.owner] = plan

    def release(self, owner: str) -> Plan | None:
        """Remove everything ``owner`` holds (plan, blocks, slow zones); returns its plan."""
        self.timelines.remove_owner(owner)
        return self.plans.pop(owner, None)

    def block(self, owner: str, resource: str, start_ms: int, end_ms: int) -> None:
        """Hard-block ``resource`` for ``[start_ms, end_ms)`` (safety region 2 of ``owner``).

        Existing reservations are not checked: the caller replans the robots it affects.
        """
        self.timelines.block(owner, resource, start_ms, end_ms)

    def slow_zone(self, owner: str, resource: str, start_ms: int, end_ms: int) -> None:
        """Limit robots on ``resource`` to the slow speed during ``[start_ms, end_ms)``."""
        self.timelines.slow(owner, resource, start_ms, end_ms)

    def park(self, owner: str, node: str, from_ms: int, until_ms: int) -> Plan:
        """Reserve ``node`` for a robot standing there during ``[from_ms, until_ms)``, replacing
        its reservations; raises :class:`ReservationConflict` (keeping the old) if taken."""
        request = PlanRequest(owner, node, node, from_ms, goal_hold_ms=until_ms - from_ms)
        step = Step(node, from_ms, until_ms, pb.STEP_ACTION_HOLD)
        plan = Plan(owner, (step,), from_ms, from_ms, FreeOptimum.known(0), 0, request)
        self._replace(owner, plan)
        return plan

    def hold_until(self, owner: str, until_ms: int) -> Plan:
        """Extend the goal hold of ``owner``'s plan to ``until_ms`` (e.g. the next task's
        start); raises :class:`ReservationConflict` (keeping the old) if the goal is taken.

        Only the extension ``[exit, until_ms)`` of the last step is checked, and only the last
        step is written again. Releasing and reserving the whole plan again, as before, wrote
        every step anew, the past ones the table had already forgotten too: at 800 robots the
        refreshes of standing robots' holds made a quarter of the fleet manager's time, in
        writes and in pruning them."""
        plan = self.plans[owner]
        last = plan.steps[-1]
        if until_ms <= last.exit_ms:
            return plan
        ignore = {owner, *plan.request.ignore_owners}
        if not self.timelines.is_free(last.resource, last.exit_ms, until_ms, ignore):
            raise ReservationConflict(
                f"{owner!r}: {last.resource} [{last.exit_ms}, {until_ms}) is taken"
            )
        action_ms = self._action_time(plan.request.goal_action)
        request = dataclasses.replace(
            plan.request, goal_hold_ms=until_ms - plan.arrival_ms - action_ms
        )
        longer = dataclasses.replace(
            plan,
            steps=(*plan.steps[:-1], dataclasses.replace(last, exit_ms=until_ms)),
            request=request,
        )
        self.timelines.unreserve(owner, last.resource, last.enter_ms, last.exit_ms)
        self.timelines.reserve(owner, last.resource, last.enter_ms, until_ms)
        self.plans[owner] = longer
        return longer

    def _replace(self, owner: str, plan: Plan) -> None:
        previous = self.plans.get(owner)
        self.release(owner)
        try:
            self.reserve(plan)
        except ReservationConflict:
            if previous is not None:
                self._write(previous)
            raise

    def prune(self, before_ms: int, deadline: float | None = None) -> list[str]:
        """Forget plans finished (with margin) and intervals ended by ``before_ms``; returns
        the owners whose plans were dropped. With a :func:`time.perf_counter` ``deadline``
        the timelines may be left part-pruned (:attr:`pruning`; see
        :meth:`ResourceTimelines.prune`): call again to go on."""
        margin = self.config.margin_ms
        done = sorted(o for o, p in self.plans.items() if p.end_ms + margin <= before_ms)
        for owner in done:
            self.release(owner)
        self.timelines.prune(before_ms, deadline)
        return done

    @property
    def pruning(self) -> bool:
        """Whether the last prune stopped at its deadline with timelines left to visit."""
        return self.timelines.pruning

    # prioritised planning with repair --------------------------------------------------------
    def plan_and_reserve(
        self,
        owner: str,
        start: str,
        goal: str,
        start_ms: int,
        *,
        goal_action: int = pb.STEP_ACTION_HOLD,
        goal_hold_ms: int | None = None,
        start_action: int = pb.STEP_ACTION_HOLD,
        heading_to: str | None = None,
        carrying: bool = False,
        loaded_forbidden: Collection[str] = (),
        avoid: Collection[str] = (),
        blocks: Spans | None = None,
        slow: Spans | None = None,
        ignore_owners: Collection[str] = (),
        max_expansions: int | None = None,
        deadline_s: float | None = None,
        protected: Collection[str] = (),
        now_ms: int | None = None,
        repair: bool = True,
    ) -> Plan:
        """Plan ``owner`` from ``start`` to ``goal`` and reserve it (see :class:`PlanRequest`
        for the options and :meth:`submit` for ``protected``, ``now_ms`` and ``repair``)."""
        request = PlanRequest(
            owner=owner,
            start=start,
            goal=goal,
            start_ms=start_ms,
            goal_action=goal_action,
            goal_hold_ms=goal_hold_ms,
            start_action=start_action,
            heading_to=heading_to,
            carrying=carrying,
            loaded_forbidden=frozenset(loaded_forbidden),
            avoid=frozenset(avoid),
            blocks=dict(blocks or {}),
            slow=dict(slow or {}),
            ignore_owners=frozenset(ignore_owners),
            max_expansions=max_expansions,
            deadline_s=deadline_s,
        )
        return self.submit(request, protected=protected, now_ms=now_ms, repair=repair)

    def submit(
        self,
        request: PlanRequest,
        *,
        protected: Collection[str] = (),
        now_ms: int | None = None,
        repair: bool = True,
    ) -> Plan:
        """Replace the owner's reservations by a new plan for ``request`` and return it.

        With ``repair``, a failed plan or one costing more than ``repair_factor`` times the
        reservation-free optimum triggers the Hvězda et al. extension: robots whose
        reservations overlap the new robot's optimal route are replanned after it (never the
        ``protected`` owners, parked robots, or robots already under way at ``now_ms``,
        default ``request.start_ms``); kept only if the sum of arrival times drops. On
        failure the owner's previous reservations are restored and :class:`NoPlan` raised.
        """
        previous = self.release(request.owner)
        plan: Plan | None = None
        failure: NoPlan | None = None
        costly = False
        try:
            plan = self._plan(request)
            self.reserve(plan)
        except NoPlan as exc:
            failure = exc
        if repair and plan is not None:
            # A reservation-free search that finds nothing where the real one found a plan
            # (its expansion budget) leaves the plan as it is.
            with contextlib.suppress(NoPlan):
                costly = plan.costs_over(self.config.repair_factor)
        if repair and (plan is None or costly):
            now = request.start_ms if now_ms is None else now_ms
            plan = self._repair(request, plan, frozenset(protected), now)
        if plan is None:
            if previous is not None:
                self._write(previous)
            assert failure is not None
            try:
                raise failure
            finally:
                # Held by this frame, the exception (its traceback holds the frame) made a
                # reference cycle, which kept every plan the caller's frame refers to alive
                # until the cyclic collector came: 25,000 objects in 200 s at 800 robots.
                del failure
        return plan

    def replan(
        self,
        owner: str,
        *,
        start: str | None = None,
        start_ms: int | None = None,
        heading_to: str | None = None,
        protected: Collection[str] = (),
        repair: bool = False,
    ) -> Plan:
        """Plan ``owner``'s request again, from ``start`` at ``start_ms`` if given (e.g. where
        the robot is now); keeps the old plan and raises :class:`NoPlan` if there is none.
        KeyError if ``owner`` holds no plan."""
        request = self.plans[owner].request
        if start is not None:
            request = dataclasses.replace(request, start=start, heading_to=heading_to, prefix=())
        if start_ms is not None:
            request = dataclasses.replace(request, start_ms=start_ms)
        return self.submit(request, protected=protected, now_ms=start_ms, repair=repair)

    def _repair(
        self, request: PlanRequest, current: Plan | None, protected: frozenset[str], now_ms: int
    ) -> Plan | None:
        config = self.config
        budget = _Budget(config.repair_expansions)
        try:
            _, footprint = self.free_optimum(request)
        except NoPlan:
            return current
        tried: set[tuple[str, ...]] = set()
        for iteration in range(1, config.repair_iterations + 1):
            if budget.left <= 0:
                break
            ranked = self.influencers(footprint, request.owner, protected, now_ms)
            victims = tuple(ranked[: iteration * config.repair_k])
            if not victims or victims in tried:
                break
            tried.add(victims)
            better = self._replan_with(request, current, victims, now_ms, budget)
            if better is not None:
                current = better
                try:
                    costly = current.costs_over(config.repair_factor)
                except NoPlan:  # (as in submit: no reservation-free optimum, no repair)
                    costly = False
                if not costly:
                    break
        return current

    def influencers(
        self,
        footprint: Iterable[Step],
        owner: str,
        protected: Collection[str] = (),
        now_ms: int = -FOREVER,
    ) -> list[str]:
        """Owners whose reservations overlap ``footprint`` (steps of a route), most overlap
        time first; only robots that may be replanned (see :meth:`submit`)."""
        margin = self.config.margin_ms
        score: dict[str, int] = defaultdict(int)
        for step in footprint:
            start, end = step.enter_ms, step.exit_ms + margin
            for iv in self.timelines.overlapping(
                step.resource, start, end, (Kind.PHYSICAL, Kind.CONFLICTING)
            ):
                if iv.owner != owner:
                    score[iv.owner] += min(end, iv.end) - max(start, iv.start)
        movable = [o for o in score if self._movable(o, protected, now_ms)]
        return sorted(movable, key=lambda o: (-score[o], o))

    def _movable(self, owner: str, protected: Collection[str], now_ms: int) -> bool:
        plan = self.plans.get(owner)
        if plan is None or owner in protected or len(plan.steps) < 3:
            return False
        return not is_lane(plan.steps[0].resource) and plan.steps[1].enter_ms > now_ms

    def _replan_with(
        self,
        request: PlanRequest,
        current: Plan | None,
        victims: Sequence[str],
        now_ms: int,
        budget: _Budget,
    ) -> Plan | None:
        """Replan ``victims`` after the new robot; commit and return its plan if the sum of
        arrival times drops, else restore the table and return None."""
        saved = [self.plans[v] for v in victims]
        before = sum(p.arrival_ms for p in saved)
        before += current.arrival_ms if current is not None else FOREVER
        for victim in victims:
            self.release(victim)
        if current is not None:
            self.release(request.owner)
        best: list[Plan] | None = None
        first: Plan | None = None
        try:
            first = self._plan(request, budget)
        except NoPlan:
            first = None
        if first is not None:
            self.reserve(first)
            for order in _orders(saved):
                plans = self._replan_in_order(order, now_ms, budget)
                if plans is not None and (best is None or _arrivals(plans) < _arrivals(best)):
                    best = plans
                if budget.left <= 0:
                    break
            self.release(request.owner)
        if first is not None and best is not None and first.arrival_ms + _arrivals(best) < before:
            for plan in (first, *best):
                self.reserve(plan)
            return first
        for plan in saved:
            self._write(plan)
        if current is not None:
            self._write(current)
        return None

    def _replan_in_order(
        self, order: Sequence[Plan], now_ms: int, budget: _Budget
    ) -> list[Plan] | None:
        """Plan each of ``order`` again in turn; the table is left as found."""
        made: list[Plan] = []
        try:
            for old in order:
                again = old.request.without_prefix(now_ms)
                plan = self._plan(again, budget)
                self.reserve(plan)
                made.append(plan)
        except NoPlan:
            return None
        finally:
            for plan in made:
                self.release(plan.owner)
        return made


@dataclass(slots=True)
class _Budget:
    """What is left of a repair's search budget (states to expand)."""

    left: int


def _arrivals(plans: Iterable[Plan]) -> int:
    return sum(p.arrival_ms for p in plans)


def _orders(saved: Sequence[Plan]) -> list[tuple[Plan, ...]]:
    """Replanning orders to try: all of them for up to three robots, else the influence order
    and the original start order."""
    if len(saved) <= 3:
        return list(itertools.permutations(saved))
    by_start = tuple(sorted(saved, key=lambda p: (p.request.start_ms, p.owner)))
    return [tuple(saved)] if by_start == tuple(saved) else [tuple(saved), by_start]


def to_timed_plan(
    plan: Plan,
    *,
    plan_id: str,
    robot_id: str | None = None,
    job_id: str = "",
    created_ms: int | None = None,
) -> pb.TimedPlan:
    """The protobuf TimedPlan of ``plan`` for robot ``robot_id`` (default: the owner)."""
    message = pb.TimedPlan(
        plan_id=plan_id,
        robot_id=robot_id if robot_id is not None else plan.owner,
        job_id=job_id,
        created_ms=plan.start_ms if created_ms is None else created_ms,
    )
    for step in plan.steps:
        message.steps.add(
            resource=step.resource,
            enter_ms=step.enter_ms,
            exit_ms=step.exit_ms,
            action=step.action,  # type: ignore[arg-type]
        )
    return message

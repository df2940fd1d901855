"""The human-aware planner: plans for workers first, makes robots yield, reacts to HIR (pure).

:class:`HumanAwarePlanner` keeps one :class:`HumanTrack` per worker and is driven once per
cycle (:meth:`HumanAwarePlanner.step`) with the latest worker and robot states. It talks to
the fleet manager (the one writer of the reservation table) through a :class:`FleetClient`,
request/reply; the bus adapter (:mod:`services.hap.service`) or a test supplies it.

Planning for a worker (the paper's procedure, with its open points resolved):

1. A worker with an assignment and no plan (a new task, or a finished one): interrupt the
   robots (``interrupt="all"`` as in the paper; ``"near"``: only robots within
   ``near_radius_m`` of the worker or of their path, or of the straight line to the goal;
   ``"local"``: only robots within ``near_radius_m`` of the worker, for large fleets, where
   a path across the floor passes dozens of robots), then wait until they have stopped, at
   most ``stop_timeout_ms``. Robots not interrupted are still replanned around the worker's
   velocity windows (step 2) when their reservations meet them.
2. Plan the worker's path on the human walkable graph with the stopped robots as obstacles:
   no node within safety region 2 of a robot. Found: give it to the worker and have the fleet
   plan every interrupted robot around the worker's velocity windows (hard blocks).
3. Not found: the **evasive manoeuvre**. Plan the worker ignoring robots and ask the fleet
   to move every robot in the way to the node nearest its goal off the worker's windows, all
   or nothing. Done: give the worker the path. Failed: tell the worker to wait, hold their
   spot (safety region 1 around them, see :meth:`HumanAwarePlanner._hold_spot`), release the
   robots, retry after a back-off. A worker stopped after a deviation holds their spot too.
   Ours, ``evasion="partial"``: before waiting, plan the worker around the robots that found
   no refuge and ask the evasion again for that path (see :meth:`HumanAwarePlanner._evade`).

**Velocity windows** (:func:`velocity_windows`): every robot resource within safety region 2
of a point of the worker's path is blocked from when the worker could first be near it
(walking at the maximum speed) to when they could last be there (minimum speed), clipped to
a rolling horizon of ``horizon_ms`` and refreshed every ``refresh_ms`` from where the worker
is, so blocks stay bounded. A worker standing (dwelling, stopped) blocks region 2 around
them for the horizon.

**Reacting to HIR** (``shir`` and ``phir`` modes; ``nhir`` ignores HIR, and robots only
react through their own safety stop and the fleet's replanning of stopped robots): on a
report that the worker deviates, interrupt the robots, take the longest common segment of
the predicted paths, and plan the worker from its first to its last node over the segment's
nodes only (without the stopped robots' region 2). Success: tell the worker they deviated and
give the segment as the new plan, robots replanned around it. Failure: tell the worker to
stop at once; after ``retry_ms`` they get a fresh plan to their task. When HIR says the worker
is probably still heading to their original goal, they get a fresh plan there from where
they are.

Every instruction to a worker is published as a ``HumanReplan`` event with its cause.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from scipy.spatial import cKDTree

from services.common.layout import Layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph

log = logging.getLogger("aisle.hap")

SAFETY_RELEASE_MARGIN_M = 0.25
"""A robot in its safety stop within safety region 1 plus this margin of a worker is taken to
be held there by that worker (it stops while a worker is inside region 1; the margin covers
the worker's sway)."""

Mode = Literal["nhir", "shir", "phir"]


class FleetClient(Protocol):
    """How the planner reaches the fleet manager: one request, one reply (or an exception)."""

    def request(self, request: pb.FleetRequest) -> pb.FleetReply:
        """Send ``request``; return the fleet's reply. Raises when nobody answers."""
        ...


@dataclass(frozen=True, slots=True)
class HapConfig:
    """Knobs of the human-aware planner (ms, m/s, m)."""

    mode: Mode = "phir"
    interrupt: Literal["all", "near", "local"] = "all"
    near_radius_m: float = 8.0
    evasion: Literal["all", "partial"] = "all"
    evasion_rounds: int = 3  # partial evasion: evasions tried, each around more robots
    horizon_ms: int = 15_000
    refresh_ms: int = 5_000  # windows cover 15 s ahead: refreshing every 5 s keeps them ahead
    stop_timeout_ms: int = 3_000
    retry_ms: int = 3_000
    max_retry_ms: int = 24_000  # the longest back-off after failed attempts in a row
    hir_cooldown_ms: int = 2_000  # ignore further deviation reports this long after a reaction
    period_ms: int = 100  # the clock's tick, until ticks tell (how fresh a "current" report is)
    hir_retries: int = 2  # then the stopped worker resumes (robots' safety stops take over)


@dataclass
class HumanTrack:
    """What the planner knows and does for one worker."""

    id: str
    x: float = 0.0
    y: float = 0.0
    activity: int = pb.HUMAN_ACTIVITY_UNSPECIFIED
    assignment: pb.HumanAssignment | None = None
    goal: str = ""  # the human-graph node of the assignment
    plan_nodes: list[str] = field(default_factory=list)
    plan_id: str = ""
    phase: Literal["idle", "stopping", "following", "waiting", "stopped"] = "idle"
    interrupted: list[str] = field(default_factory=list)
    stop_deadline_ms: int = 0
    retry_at_ms: int = 0
    windows_at_ms: int = -(10**9)
    last_hir_ms: int = -(10**9)
    pending_cause: int = pb.REPLAN_CAUSE_HUMAN_PLAN
    pending_path: list[str] = field(default_factory=list)  # a path to give once robots stopped
    replans: int = 0
    last_report: pb.HirReport | None = None  # the latest deviation report, and when it came
    last_report_ms: int = -(10**9)
    stopped_by_hir: bool = False
    hir_retries: int = 0  # reactions retried for the same deviation while the worker stood
    followed_at_ms: int = -(10**9)  # when the worker was last given a plan
    failures: int = 0  # planning attempts failed in a row (see HumanAwarePlanner._backoff)
    stepping_back: bool = False  # following a step back (see HumanAwarePlanner._step_back)


@dataclass
class HapOutput:
    """What one cycle produced: instructions for workers, events to publish."""

    instructions: list[pb.HumanInstruction] = field(default_factory=list)
    events: list[pb.Event] = field(default_factory=list)


def longest_common_segment(paths: Sequence[Sequence[str]]) -> list[str]:
    """The longest run of consecutive nodes that every path contains, in path order.

    Ties go to the run that appears first in the first path. Empty if the paths share no node.

    For each other path and each start ``i`` in the first, the longest run from ``i`` it
    contains (the common-substring recurrence, evaluated only where nodes match: linear in
    the paths' lengths, as nodes seldom repeat in a path); a start's common run is the
    shortest of those.
    """
    if not paths:
        return []
    first = list(paths[0])
    reach = [len(first) - i for i in range(len(first))]
    for other in paths[1:]:
        positions: dict[str, list[int]] = {}
        for k, node in enumerate(other):
            positions.setdefault(node, []).append(k)
        longest = [0] * len(first)
        after: dict[int, int] = {}  # k -> the run length matching first[i + 1:] at other[k:]
        for i in range(len(first) - 1, -1, -1):
            here = {k: after.get(k + 1, 0) + 1 for k in positions.get(first[i], ())}
            longest[i] = max(here.values(), default=0)
            after = here
        reach = [min(a, b) for a, b in zip(reach, longest, strict=True)]
    best_at, best = 0, 0
    for i, length in enumerate(reach):
        if length > best:
            best_at, best = i, length
    return first[best_at : best_at + best]


_INDEXED_RESOURCES = 20_000
"""Above this many robot resources, :meth:`HumanGeometry.resources_near` looks only at those
a k-d tree finds near (at 800 robots on the 55k-node map its scans of all 164k were 40 % of
the planner's time)."""


class HumanGeometry:
    """Distances between human-graph points and robot resources, cached (pure numpy)."""

    def __init__(self, layout: Layout, graph: ResourceGraph) -> None:
        self.layout = layout
        self.graph = graph
        self.radius = layout.safety.region2
        # Only what robots can use: lanes and nodes with a lane (human-only nodes are not).
        self.resources = [r for r in graph.lengths if r in graph.ends or graph.lanes_at.get(r)]
        ends = [graph.shape(r) for r in self.resources]
        self.p = np.array([e[0] for e in ends])
        self.q = np.array([e[1] for e in ends])
        self._near: dict[str, tuple[str, ...]] = {}
        self.adjacency: dict[str, list[tuple[str, float]]] = {n: [] for n in layout.human_nodes}
        for a, b in layout.human_edges:
            na, nb = layout.nodes[a], layout.nodes[b]
            d = math.hypot(na.x - nb.x, na.y - nb.y)
            self.adjacency[a].append((b, d))
            self.adjacency[b].append((a, d))
        self.human_xy = np.array(
            [(layout.nodes[n].x, layout.nodes[n].y) for n in layout.human_nodes]
        ).reshape(-1, 2)
        self._tree = cKDTree(self.human_xy)
        # On a large map a k-d tree of the resources' midpoints narrows resources_near down
        # to the few that can be near (on a small one the scan of them all is as quick).
        self._mid_tree: cKDTree | None = None
        self._half_max = 0.0
        if len(self.resources) > _INDEXED_RESOURCES:
            self._mid_tree = cKDTree((self.p + self.q) / 2)
            self._half_max = float(np.hypot(*(self.q - self.p).T).max()) / 2

    def resources_near(self, x: float, y: float, radius: float | None = None) -> list[str]:
        """Robot resources (nodes and lanes) within ``radius`` (default region 2) of (x, y)."""
        r = self.radius if radius is None else radius
        point = np.array([x, y])
        p, q = self.p, self.q
        candidates: np.ndarray | None = None
        if self._mid_tree is not None:
            # Every point of a segment is within half its length of its midpoint: a
            # resource within r has its midpoint within r + the longest half (a hair more).
            found = self._mid_tree.query_ball_point(point, (r + self._half_max) * (1 + 1e-9))
            candidates = np.array(sorted(found), dtype=np.intp)
            p, q = p[candidates], q[candidates]
        d = q - p
        denom = np.einsum("ij,ij->i", d, d)
        t = np.where(denom > 0, np.einsum("ij,ij->i", point - p, d) / np.maximum(denom, 1e-12), 0)
        closest = p + np.clip(t, 0.0, 1.0)[:, None] * d
        dist = np.hypot(*(closest - point).T)
        near = np.flatnonzero(dist < r)
        if candidates is not None:
            near = candidates[near]
        return [self.resources[i] for i in near]

    def near_node(self, node: str) -> tuple[str, ...]:
        """Robot resources within region 2 of a human-graph node (cached)."""
        found = self._near.get(node)
        if found is None:
            n = self.layout.nodes[node]
            found = self._near[node] = tuple(self.resources_near(n.x, n.y))
        return found

    def human_nodes_near(self, points: Iterable[tuple[float, float]], radius: float) -> set[str]:
        """Human-graph nodes within ``radius`` of any of ``points`` (strictly closer).

        A k-d tree gives the candidates (a hair wider, as it counts the boundary in); each
        is then kept by the same distance test as a full scan, so the set is the scan's. With
        800 robots on a 55k-node map the scans were 40 % of the planner's time."""
        xy = np.asarray(list(points), dtype=float).reshape(-1, 2)
        if not len(xy):
            return set()
        nodes, human_xy = self.layout.human_nodes, self.human_xy
        found: set[int] = set()
        for (x, y), candidates in zip(
            xy, self._tree.query_ball_point(xy, radius * (1 + 1e-9) + 1e-9), strict=True
        ):
            if candidates:
                near = np.asarray(candidates, dtype=np.intp)
                dist = np.hypot(human_xy[near, 0] - x, human_xy[near, 1] - y)
                found.update(near[dist < radius].tolist())
        return {nodes[i] for i in found}

    def nearest_human_node(self, x: float, y: float) -> str:
        """The human-graph node nearest to (x, y)."""
        dist = np.hypot(self.human_xy[:, 0] - x, self.human_xy[:, 1] - y)
        return self.layout.human_nodes[int(np.argmin(dist))]

    def path(
        self,
        start: str,
        goal: str,
        forbidden: set[str] = frozenset(),
        allowed: set[str] | None = None,
    ) -> list[str] | None:
        """Shortest walking path avoiding ``forbidden`` (and staying in ``allowed`` if given);
        the start is always allowed (the worker stands there)."""

        def usable(node: str) -> bool:
            return node not in forbidden and (allowed is None or node in allowed)

        return self._shortest(start, lambda node: node == goal, usable)

    def path_out_of(self, start: str, crowded: set[str]) -> list[str] | None:
        """The shortest walking path from ``start`` to the nearest node not in ``crowded``
        (None when every reachable node is crowded or the start itself is not)."""
        if start not in crowded:
            return None
        return self._shortest(start, lambda node: node not in crowded, lambda _node: True)

    def _shortest(
        self, start: str, done: Callable[[str], bool], usable: Callable[[str], bool]
    ) -> list[str] | None:
        """Dijkstra on the walkway from ``start`` to the first node that is ``done``, through
        ``usable`` nodes only."""
        dist = {start: 0.0}
        previous: dict[str, str] = {}
        heap = [(0.0, start)]
        while heap:
            d, node = heapq.heappop(heap)
            if done(node):
                path = [node]
                while path[-1] != start:
                    path.append(previous[path[-1]])
                return path[::-1]
            if d > dist[node]:
                continue
            for other, length in self.adjacency[node]:
                if not usable(other):
                    continue
                nd = d + length
                if nd < dist.get(other, math.inf):
                    dist[other] = nd
                    previous[other] = node
                    heapq.heappush(heap, (nd, other))
        return None


def velocity_windows(
    geometry: HumanGeometry,
    path: Sequence[str],
    x: float,
    y: float,
    now_ms: int,
    v_min: float,
    v_max: float,
    horizon_ms: int,
) -> list[pb.PlanStep]:
    """The human's hard blocks: each robot resource within region 2 of the path (walked from
    (x, y)) from the earliest time the worker could be near it (at ``v_max``) to the latest
    (at ``v_min``), clipped to ``[now, now + horizon]``; plus region 2 around the worker now.
    One merged window per resource."""
    radius = geometry.radius
    end_of_horizon = now_ms + horizon_ms
    spans: dict[str, list[int]] = {}

    def add(resources: Iterable[str], start: float, end: float) -> None:
        start_ms, end_ms = max(now_ms, int(start)), min(end_of_horizon, math.ceil(end))
        if end_ms <= start_ms:
            return
        for resource in resources:
            span = spans.get(resource)
            if span is None:
                spans[resource] = [start_ms, end_ms]
            else:
                span[0], span[1] = min(span[0], start_ms), max(span[1], end_ms)

    # Where the worker is: held until they could have walked out of region 2 at v_min.
    add(geometry.resources_near(x, y), now_ms, now_ms + 1000 * (radius / v_min))
    nodes = geometry.layout.nodes
    arc, px, py = 0.0, x, y
    for node_id in path:
        node = nodes[node_id]
        arc += math.hypot(node.x - px, node.y - py)
        px, py = node.x, node.y
        earliest = now_ms + 1000 * max(0.0, arc - radius) / v_max
        if earliest >= end_of_horizon:
            break
        latest = now_ms + 1000 * (arc + radius) / v_min
        add(geometry.near_node(node_id), earliest, latest)
    if not path:  # standing: the whole horizon
        add(geometry.resources_near(x, y), now_ms, end_of_horizon)
    return [pb.PlanStep(resource=r, enter_ms=s, exit_ms=e) for r, (s, e) in sorted(spans.items())]


class HumanAwarePlanner:
    """Plans for every worker and makes the robots yield (see the module docstring)."""

    def __init__(
        self,
        layout: Layout,
        fleet: FleetClient,
        config: HapConfig | None = None,
        graph: ResourceGraph | None = None,
    ) -> None:
        self.layout = layout
        self.fleet = fleet
        self.config = config or HapConfig()
        self.graph = graph or ResourceGraph.from_layout(layout)
        self.geometry = HumanGeometry(layout, self.graph)
        self.humans: dict[str, HumanTrack] = {}
        self.robots: dict[str, pb.RobotState] = {}
        self.now_ms = 0
        self.period_ms = self.config.period_ms
        self.fleet_failures = 0
        self.ignored_inputs = 0  # assignments and reports naming places the layout lacks
        self._seen: set[str] = set()  # workers the simulator has reported
        self.hir_unavailable = False  # set by the service while no hir instance is alive
        self._plans = 0
        self._requests = 0
        self._events = 0
        self._out = HapOutput()

    # inputs -----------------------------------------------------------------------------
    def observe(self, humans: pb.HumanStates | None, robots: pb.RobotStates | None) -> None:
        """Take in the latest worker and robot states."""
        if robots is not None:
            self.robots = {r.id: r for r in robots.robots}
            self.now_ms = max(self.now_ms, int(robots.sim_ms))
        if humans is None:
            return
        self.now_ms = max(self.now_ms, int(humans.sim_ms))
        for state in humans.humans:
            track = self.humans.get(state.id)
            if track is None:
                track = self.humans[state.id] = HumanTrack(state.id)
            track.x, track.y, track.activity = state.pose.x, state.pose.y, int(state.activity)
            self._seen.add(state.id)

    def assign(self, assignment: pb.HumanAssignment) -> bool:
        """A new task for a worker: it will be planned on the next cycle. An assignment whose
        target is neither a rack nor a node of the layout is ignored (and counted): False."""
        target = assignment.target
        if target not in self.layout.racks and target not in self.layout.nodes:
            self.ignored_inputs += 1
            return False
        track = self.humans.setdefault(assignment.human_id, HumanTrack(assignment.human_id))
        track.assignment = assignment
        if target in self.layout.racks:
            rack = self.layout.nodes[self.layout.racks[target].node]
            target = self.geometry.nearest_human_node(rack.x, rack.y)
        track.goal = target
        track.plan_nodes, track.plan_id = [], ""
        if track.phase in ("idle", "following"):
            track.phase = "idle"
        track.pending_cause = pb.REPLAN_CAUSE_HUMAN_PLAN
        return True

    @property
    def mode(self) -> Mode:
        """The mode in effect: the configured one, or ``nhir`` while HIR is unavailable."""
        return "nhir" if self.hir_unavailable else self.config.mode

    def on_hir(self, report: pb.HirReport) -> None:
        """React to an intention-recognition report (ignored in ``nhir`` mode, and ignored and
        counted when a predicted path goes through a node the walkable graph lacks)."""
        if self.mode == "nhir":
            return
        track = self.humans.get(report.human_id)
        if track is None:
            return
        known = self.geometry.adjacency
        if any(n not in known for p in report.paths for n in p.nodes):
            self.ignored_inputs += 1
            return
        track.last_report = report if report.deviating else None
        track.last_report_ms = self.now_ms
        if not report.deviating or track.phase != "following":
            return
        if track.activity == pb.HUMAN_ACTIVITY_DWELLING:
            return  # at work on the task: a new plan would only start the task over
        if self.now_ms - track.last_hir_ms < self.config.hir_cooldown_ms:
            return
        track.last_hir_ms = self.now_ms
        path = self._hir_path(track, report)
        if path is None:
            self._hold_spot(track)
            self._instruct(
                track,
                pb.INSTRUCTION_KIND_STOP,
                pb.REPLAN_CAUSE_HIR,
                "no common segment of the predicted paths",
                deviated=True,
            )
            track.phase, track.retry_at_ms = "stopped", self.now_ms + self.config.retry_ms
            track.stopped_by_hir = True
            return
        self._begin(track, pb.REPLAN_CAUSE_HIR, path)

    def _hir_path(self, track: HumanTrack, report: pb.HirReport) -> list[str] | None:
        """What a deviation report says to plan: the way to the original goal when HIR
        thinks the worker still heads there, else the predicted paths' longest common
        segment (None when it is shorter than two nodes)."""
        if report.original_goal_likely or not report.paths:
            here = self.geometry.nearest_human_node(track.x, track.y)
            return self.geometry.path(here, track.goal) if track.goal else None
        segment = longest_common_segment([list(p.nodes) for p in report.paths])
        return segment if len(segment) >= 2 else None

    # the cycle ----------------------------------------------------------------------------
    def step(self, now_ms: int, period_ms: int | None = None) -> HapOutput:
        """One cycle at sim time ``now_ms``: plan, refresh windows, retry; returns the output.

        ``period_ms``: the time between two cycles (the clock tick's), when known.
        """
        self.now_ms = now_ms
        if period_ms:
            self.period_ms = period_ms
        for track in [self.humans[h] for h in sorted(self.humans)]:
            self._progress(track)
        out, self._out = self._out, HapOutput()
        return out

    def _progress(self, track: HumanTrack) -> None:
        config = self.config
        if track.phase == "stopping":
            stopped = all(
                self.robots.get(r) is None or self.robots[r].speed == 0.0 for r in track.interrupted
            )
            if stopped or self.now_ms >= track.stop_deadline_ms:
                self._plan(track)
            return
        if track.phase in ("waiting", "stopped") and self.now_ms < track.retry_at_ms:
            if self.now_ms - track.windows_at_ms >= config.refresh_ms:
                self._hold_spot(track)
            return
        if track.phase in ("waiting", "stopped"):
            if track.phase == "stopped" and track.stopped_by_hir and self._retry_hir(track):
                return
            track.stopped_by_hir = False
            if track.phase == "stopped":
                self._instruct(
                    track, pb.INSTRUCTION_KIND_RESUME, pb.REPLAN_CAUSE_FAILED_RETRY, "resume"
                )
            track.phase = "idle"
            track.plan_nodes = []
            track.pending_cause = pb.REPLAN_CAUSE_FAILED_RETRY
        if track.phase == "idle" and track.assignment is not None and not track.plan_nodes:
            if track.activity == pb.HUMAN_ACTIVITY_DWELLING:
                return
            self._begin(track, track.pending_cause, None)
            return
        if track.phase == "following":
            if (
                track.activity == pb.HUMAN_ACTIVITY_IDLE
                and track.assignment is not None
                and (self._here(track) == track.goal)
            ):
                track.assignment = None  # done: the next assignment comes from the simulator
            elif (
                track.activity == pb.HUMAN_ACTIVITY_WAITING
                and track.stepping_back
                and self.now_ms - track.followed_at_ms > 2 * self.period_ms
            ):
                # Stepped back: wait there (backing off) while the released robot leaves,
                # rather than walking straight back towards it.
                track.stepping_back, track.plan_nodes = False, []
                track.phase, track.retry_at_ms = "waiting", self.now_ms + self._backoff(track)
                return
            elif (
                track.activity == pb.HUMAN_ACTIVITY_WAITING
                and track.assignment is not None
                and self.now_ms - track.followed_at_ms > 2 * self.period_ms
            ):
                # The worker stands without a plan: they finished one that did not lead to
                # their task (a deviation's) or dropped it. Plan the task again.
                track.phase, track.plan_nodes = "idle", []
                track.pending_cause = pb.REPLAN_CAUSE_HUMAN_PLAN
                return
            if self.now_ms - track.windows_at_ms >= config.refresh_ms:
                self._send_windows(track)

    def _retry_hir(self, track: HumanTrack) -> bool:
        """A worker stopped because of a deviation: if HIR still sees them deviate (a report
        this cycle or the last) with a usable prediction, plan that again while they stand,
        rather than letting them walk on towards robots planned around the wrong path."""
        report, config = track.last_report, self.config
        if report is None or self.now_ms - track.last_report_ms > 2 * self.period_ms:
            return False
        if track.hir_retries >= config.hir_retries:
            track.hir_retries = 0
            return False
        path = self._hir_path(track, report)
        if path is None:
            return False
        track.hir_retries += 1
        track.last_hir_ms = self.now_ms
        self._begin(track, pb.REPLAN_CAUSE_HIR, path)
        return True

    def _begin(self, track: HumanTrack, cause: int, path: list[str] | None) -> None:
        """Interrupt the robots, then (once they stopped) plan ``path`` or a new one. A
        worker never seen in the workers' states (an assignment for nobody) is not planned:
        it would stop every robot for someone who is not there."""
        if track.id not in self._seen:
            return
        config = self.config
        if config.interrupt == "all":
            request = pb.InterruptRobots(all=True, reason=f"plan for {track.id}")
        else:
            request = pb.InterruptRobots(
                robot_ids=self._robots_near(track, path), reason=f"plan for {track.id}"
            )
        reply = self._call(pb.FleetRequest(interrupt=request))
        if reply is None:
            self._cannot_plan(track, cause)
            return
        # Robots still held by an attempt that never got to release them (the fleet did not
        # answer a later request) stay on the list: the fleet holds a robot until told.
        track.interrupted = list(dict.fromkeys([*track.interrupted, *reply.robot_ids]))
        track.pending_cause = cause
        track.pending_path = list(path) if path else []
        track.phase = "stopping"
        track.stop_deadline_ms = self.now_ms + config.stop_timeout_ms

    def _plan(self, track: HumanTrack) -> None:
        cause, fixed = track.pending_cause, track.pending_path
        here = self._here(track)
        robot_points = [(r.pose.x, r.pose.y) for r in self.robots.values()]
        blocked = self.geometry.human_nodes_near(robot_points, self.layout.safety.region2) - {here}
        if fixed:
            start, goal = fixed[0], fixed[-1]
            path = self.geometry.path(start, goal, blocked, allowed=set(fixed))
            if path is None:
                self._evade_for_segment(track, start, goal, set(fixed), cause)
                return
        else:
            path = self.geometry.path(here, track.goal, blocked) if track.goal else None
        if path is not None:
            windows = self._windows(track, path)
            if (
                self._call(
                    pb.FleetRequest(
                        human_windows=pb.HumanWindows(human_id=track.id, windows=windows)
                    )
                )
                is None
            ):
                return self._cannot_plan(track, cause)
            self._release_robots(track)
            self._follow(track, path, cause, "planned around the stopped robots")
            return
        # The evasive manoeuvre: the worker's path ignoring robots, robots out of its way.
        path = self.geometry.path(here, track.goal) if track.goal else None
        if path is None:
            self._hold_spot(track)
            self._release_robots(track)
            if self._step_back(track):
                return
            self._instruct(
                track,
                pb.INSTRUCTION_KIND_WAIT,
                pb.REPLAN_CAUSE_FAILED_RETRY,
                "no walking path to the task",
            )
            track.phase, track.retry_at_ms = "waiting", self.now_ms + self._backoff(track)
            return
        evaded = self._evade(track, here, path)
        if evaded is None:
            return self._cannot_plan(track, cause)
        reply, path, around = evaded
        if reply.ok:
            self._release_robots(track)
            detail = f"robots moved aside: {', '.join(reply.robot_ids) or 'none'}"
            if around:
                detail += f"; around {', '.join(around)}"
            self._follow(track, path, pb.REPLAN_CAUSE_EVASION, detail)
            return
        self._hold_spot(track)  # the failed evasion took the worker's windows with it
        self._release_robots(track)
        if self._step_back(track):
            return
        self._instruct(
            track,
            pb.INSTRUCTION_KIND_WAIT,
            pb.REPLAN_CAUSE_FAILED_RETRY,
            f"evasion failed for {', '.join(reply.failed)}",
        )
        track.phase, track.retry_at_ms = "waiting", self.now_ms + self._backoff(track)

    def _evade(
        self, track: HumanTrack, here: str, path: list[str]
    ) -> tuple[pb.FleetReply, list[str], list[str]] | None:
        """The evasive manoeuvre for ``path``: returns the fleet's last reply, the path it
        was for and the robots that path goes around (None: the fleet does not answer).

        The paper's evasion (``evasion="all"``) is one all-or-nothing request: when one robot
        finds no refuge, nobody moves and the worker waits. That was 90-97 % of the workers'
        waiting time (docs/experiment at 10b7b13), and most robots named could not move
        because they carried a rack or stood on a lane, often far from the worker. With
        ``evasion="partial"`` the worker is planned around the robots that could not move
        (no node within safety region 2 of them) and the evasion is asked again for that
        path, up to ``evasion_rounds`` requests, each around every robot that failed so far.
        Every request is still all or nothing on the fleet's side, so a robot never moves
        for a path the worker is not given. The last request (the only one, with ``"all"``)
        asks the fleet to stop at the first robot without a refuge: its failures are not
        planned around, and a robot tried costs the fleet up to a dozen searches."""
        region2 = self.layout.safety.region2
        around: set[str] = set()
        rounds = self.config.evasion_rounds if self.config.evasion == "partial" else 1
        for attempt in range(rounds):
            windows = self._windows(track, path)
            last = attempt == rounds - 1  # its failures are not planned around
            reply = self._call(
                pb.FleetRequest(
                    evade=pb.EvadeHuman(human_id=track.id, windows=windows, first_failure_only=last)
                )
            )
            if reply is None:
                return None
            if reply.ok or last:
                break
            failed = set(reply.failed) - around
            if not failed:
                break  # the robots that failed are ones the path already keeps away from
            around |= failed
            points = [(r.pose.x, r.pose.y) for i in around if (r := self.robots.get(i))]
            blocked = self.geometry.human_nodes_near(points, region2) - {here}
            detour = self.geometry.path(here, track.goal, blocked)
            if detour is None:
                break
            path = detour
        return reply, path, sorted(around) if reply.ok else []

    def _step_back(self, track: HumanTrack) -> bool:
        """Break a standoff: robots that the worker's own presence holds in their safety stop
        cannot make way, so a worker told to wait for them would wait for ever (found in the
        hour-long soak: a worker waited 48 minutes beside a stopped robot). Walk the worker
        to the nearest walkway node clear of safety region 2 of those robots, their windows
        sent as usual; there the worker waits (backing off, see :meth:`_progress`) while the
        released robots drive on, then the task is planned again. Only after a first failed
        attempt (a standoff often resolves itself: the worker sways out of region 1 and the
        robot leaves), since stepping back and returning past the robot adds approaches.
        False when no robot is held by the worker or there is nowhere to step back to."""
        if track.failures < 1:
            return False  # a first failure: wait once, the standoff may resolve itself
        safety = self.layout.safety
        reach = safety.region1 + SAFETY_RELEASE_MARGIN_M
        holding = sorted(
            r.id
            for r in self.robots.values()
            if r.motion == pb.MOTION_STATE_SAFETY_STOP
            and math.hypot(r.pose.x - track.x, r.pose.y - track.y) < reach
        )
        if not holding:
            return False
        points = [(self.robots[r].pose.x, self.robots[r].pose.y) for r in holding]
        crowded = self.geometry.human_nodes_near(points, safety.region2) | {self._here(track)}
        path = self.geometry.path_out_of(self._here(track), crowded)
        if path is None:
            return False
        windows = self._windows(track, path)
        request = pb.HumanWindows(human_id=track.id, windows=windows)
        if self._call(pb.FleetRequest(human_windows=request)) is None:
            self._cannot_plan(track, pb.REPLAN_CAUSE_FAILED_RETRY)
            return True
        failures = track.failures
        self._follow(
            track,
            path,
            pb.REPLAN_CAUSE_FAILED_RETRY,
            f"step back: {', '.join(holding)} cannot move while you are this close",
        )
        track.failures = failures  # still failing at the task: the back-off keeps growing
        track.stepping_back = True
        return True

    def _evade_for_segment(
        self, track: HumanTrack, start: str, goal: str, allowed: set[str], cause: int
    ) -> None:
        """Stopped robots stand on the predicted segment: the worker is going there anyway,
        so move the robots off it (the evasive manoeuvre); if that fails, stop the worker."""
        path = self.geometry.path(start, goal, allowed=allowed)
        reply = None
        if path is not None:
            reply = self._call(
                pb.FleetRequest(
                    evade=pb.EvadeHuman(human_id=track.id, windows=self._windows(track, path))
                )
            )
            if reply is None:
                return self._cannot_plan(track, cause)
        if not (path is not None and reply is not None and reply.ok):
            self._hold_spot(track)  # the worker stops here; a failed evasion took the windows
        self._release_robots(track)
        if path is not None and reply is not None and reply.ok:
            moved = ", ".join(reply.robot_ids) or "none"
            self._follow(track, path, cause, f"robots moved off the predicted path: {moved}")
            return
        self._instruct(
            track,
            pb.INSTRUCTION_KIND_STOP,
            cause,
            "the predicted segment is blocked",
            deviated=True,
        )
        track.phase, track.retry_at_ms = "stopped", self.now_ms + self.config.retry_ms
        track.stopped_by_hir = True

    def _backoff(self, track: HumanTrack) -> int:
        """How long a worker whose planning failed waits before the next attempt: the retry
        time, doubled with every failure in a row up to ``max_retry_ms``. Every attempt
        interrupts the robots, so retrying a hopeless plan every few seconds would keep the
        whole fleet standing; backing off lets the robots move on (and often clear the way)."""
        track.failures += 1
        config = self.config
        return min(config.retry_ms * 2 ** (track.failures - 1), config.max_retry_ms)

    def _follow(self, track: HumanTrack, path: list[str], cause: int, detail: str) -> None:
        self._plans += 1
        track.plan_id = f"{track.id}-hap-{self._plans}"
        track.plan_nodes = list(path)
        track.phase = "following"
        track.replans += 1
        assignment = track.assignment
        plan = pb.HumanPlan(
            plan_id=track.plan_id,
            human_id=track.id,
            nodes=path,
            assignment_id=assignment.id if assignment else "",
            dwell_s=assignment.dwell_s if assignment else 0.0,
            created_ms=self.now_ms,
        )
        plan.windows.extend(self._windows(track, path))
        if track.activity == pb.HUMAN_ACTIVITY_STOPPED:
            # A worker who ignores the plan (deviating elsewhere) must not stay frozen.
            self._instruct(track, pb.INSTRUCTION_KIND_RESUME, cause, "go on")
        track.stopped_by_hir, track.hir_retries, track.failures = False, 0, 0
        track.stepping_back = False
        track.followed_at_ms = self.now_ms
        self._instruct(
            track,
            pb.INSTRUCTION_KIND_FOLLOW,
            cause,
            detail,
            plan=plan,
            deviated=cause == pb.REPLAN_CAUSE_HIR,
        )
        track.windows_at_ms = self.now_ms

    def _send_windows(self, track: HumanTrack) -> None:
        remaining = self._remaining(track)
        windows = self._windows(track, remaining)
        if (
            self._call(
                pb.FleetRequest(human_windows=pb.HumanWindows(human_id=track.id, windows=windows))
            )
            is not None
        ):
            track.windows_at_ms = self.now_ms

    def _hold_spot(self, track: HumanTrack) -> None:
        """A worker told to wait or to stop keeps the robot resources within safety region 1
        (plus :data:`SAFETY_RELEASE_MARGIN_M`) of where they stand for the horizon (refreshed
        while they wait), so robots released or replanned meanwhile go round them. Without it
        a failed evasion had taken the worker's windows with it, and the released robots drove
        up to the waiting worker: "waiting / moving" was 13 of a run's encounters with three
        workers (NHIR, docs/experiment at ea75cc2). Region 1, not 2 as for a worker who
        stands while following a plan: a robot standing in region 2 (the one the worker
        waits for, often) could not plan its way out of a held region 2, so it stood there,
        and every retry's evasion failed for it: a worker waited 630 s of a 750 s run. For
        the same reason the resources robots stand on are left out, and the node a robot on
        a lane drives towards (it cannot turn back on the lane): such a robot can still
        drive away (found: a robot 1.0 m from a waiting worker, heading for a held node,
        stood without a plan for 500 s, and the worker waited for it)."""
        radius = self.layout.safety.region1 + SAFETY_RELEASE_MARGIN_M
        start, end = self.now_ms, self.now_ms + self.config.horizon_ms
        taken = {r.node for r in self.robots.values()}
        taken |= {r.heading_to for r in self.robots.values() if r.heading_to}
        windows = [
            pb.PlanStep(resource=r, enter_ms=start, exit_ms=end)
            for r in sorted(self.geometry.resources_near(track.x, track.y, radius))
            if r not in taken
        ]
        request = pb.HumanWindows(human_id=track.id, windows=windows)
        self._call(pb.FleetRequest(human_windows=request))
        track.windows_at_ms = self.now_ms  # tried: a fleet that does not answer is retried later

    def _remaining(self, track: HumanTrack) -> list[str]:
        """The part of the worker's plan still ahead (from the plan node nearest to them)."""
        nodes = track.plan_nodes
        if not nodes or track.activity != pb.HUMAN_ACTIVITY_WALKING:
            return []
        xy = np.array([(self.layout.nodes[n].x, self.layout.nodes[n].y) for n in nodes])
        nearest = int(np.argmin(np.hypot(xy[:, 0] - track.x, xy[:, 1] - track.y)))
        return nodes[nearest:]

    def _windows(self, track: HumanTrack, path: Sequence[str]) -> list[pb.PlanStep]:
        human = self.layout.human
        return velocity_windows(
            self.geometry,
            path,
            track.x,
            track.y,
            self.now_ms,
            human.min_speed,
            human.max_speed,
            self.config.horizon_ms,
        )

    def _release_robots(self, track: HumanTrack) -> None:
        """Tell the fleet to replan the robots interrupted for this worker. A request that
        times out is not sent again: the fleet is slow, not gone (it answers requests in
        order), and a second release would plan every robot twice, adding to its load."""
        if track.interrupted:
            request = pb.ReplanRobots(robot_ids=track.interrupted, cause=pb.REPLAN_CAUSE_HUMAN_PLAN)
            self._call(pb.FleetRequest(replan=request))
        track.interrupted = []

    def _robots_near(self, track: HumanTrack, path: Sequence[str] | None) -> list[str]:
        points = [(track.x, track.y)]
        if self.config.interrupt == "local":
            pass  # the worker's surroundings only
        elif path:
            points += [(self.layout.nodes[n].x, self.layout.nodes[n].y) for n in path]
        elif track.goal:
            goal = self.layout.nodes[track.goal]
            points += [
                (track.x + (goal.x - track.x) * f, track.y + (goal.y - track.y) * f)
                for f in (0.25, 0.5, 0.75, 1.0)
            ]
        radius = self.config.near_radius_m
        robots = list(self.robots.values())
        if not robots:
            return []
        # Candidates by numpy over every robot and point, a hair wider than the radius; each
        # is then kept by the exact test (math.hypot), so the result does not depend on
        # numpy's rounding.
        robot_xy = np.array([(r.pose.x, r.pose.y) for r in robots])
        point_xy = np.array(points)
        gap = np.full(len(robots), np.inf)
        for chunk in range(0, len(point_xy), 64):
            part = point_xy[chunk : chunk + 64]
            dist = np.hypot(
                robot_xy[:, None, 0] - part[None, :, 0], robot_xy[:, None, 1] - part[None, :, 1]
            )
            gap = np.minimum(gap, dist.min(axis=1))
        return sorted(
            r.id
            for r in (robots[i] for i in np.flatnonzero(gap < radius + 1e-6))
            if min(math.hypot(r.pose.x - x, r.pose.y - y) for x, y in points) < radius
        )

    def _here(self, track: HumanTrack) -> str:
        return self.geometry.nearest_human_node(track.x, track.y)

    def _cannot_plan(self, track: HumanTrack, cause: int) -> None:
        """The fleet does not answer: say so and keep the worker safe (stop, retry later)."""
        self._instruct(
            track, pb.INSTRUCTION_KIND_STOP, cause, "the fleet manager does not answer: cannot plan"
        )
        track.phase, track.retry_at_ms = "stopped", self.now_ms + self.config.retry_ms

    def _call(self, request: pb.FleetRequest) -> pb.FleetReply | None:
        self._requests += 1
        request.request_id = f"hap-{self._requests}"
        request.sim_ms = self.now_ms  # answered after the fleet's work for this tick
        try:
            return self.fleet.request(request)
        except Exception as exc:  # the fleet is gone or slow: reported, never guessed
            self.fleet_failures += 1
            log.warning(
                "fleet request failed",
                extra={"kind": request.WhichOneof("kind"), "detail": str(exc)[:200]},
            )
            return None

    def _instruct(
        self,
        track: HumanTrack,
        kind: int,
        cause: int,
        detail: str,
        *,
        plan: pb.HumanPlan | None = None,
        deviated: bool = False,
    ) -> None:
        instruction = pb.HumanInstruction(
            human_id=track.id,
            kind=kind,
            reason=detail,
            deviated=deviated,  # type: ignore[arg-type]
            seq=len(self._out.instructions) + 1,
            sim_ms=self.now_ms,
        )
        if plan is not None:
            instruction.plan.CopyFrom(plan)
        self._out.instructions.append(instruction)
        self._events += 1
        self._out.events.append(
            pb.Event(
                seq=self._events,
                sim_ms=self.now_ms,
                human_replan=(
                    pb.HumanReplan(
                        human_id=track.id,
                        cause=cause,
                        instruction=kind,  # type: ignore[arg-type]
                        plan_id=plan.plan_id if plan else "",
                        detail=detail,
                        mode=self.mode,
                    )
                ),
            )
        )

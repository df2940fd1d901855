"""Robots executing timed plans with realistic kinematics (pure: no zenoh).

A plan is a sequence of steps ``(resource, [enter, exit))`` alternating nodes and lanes:
``n0, n0|n1, n1, n1|n2, n2 ...``. The plan defines a *schedule* s*(t) along the path: a node
step holds the robot at that node's position, a lane step moves it linearly from one end to
the other between the lane's enter time and the next node's enter time.

Execution rules (the choices where "follow the plan" needs making precise):

* **Never early.** The robot's arc position never exceeds s*(t): it is never on a resource
  before the plan's enter time, and never arrives at a node before that node's enter time.
* **Kinematics.** Speed changes are limited by ``accel``/``decel`` (0.5 m/s² by default) up to
  ``max_speed`` (1.5 m/s), or the region-3 slow speed near a human. The robot brakes in time
  to stop at every *hold point*: a node where the plan makes it wait (a node step longer than
  two cycles, an action, or the end of the plan). The one exception to the acceleration limit
  is the schedule itself: if the plan crosses a lane slower than the robot is going, the robot
  is held to the schedule at once (the planner's traversal times make this rare).
* **Actions.** ``LIFT`` and ``SET_DOWN`` steps take ``lift_time_s`` (3 s) once the robot stands
  on the node; the robot leaves only after both the action is done and the step's exit time.
* **Stops.** A safety stop (a human in region 1) or a blocked next node stops the robot at
  once. The plan's clock runs on: the robot falls behind and reports its delay.
* **Fail safe.** Without a valid plan (none yet, finished, rejected, or the fleet manager
  gone) the robot stands still.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph, is_lane, lane_id

HOLD_MIN_MS = 1  # a node step at least this long (beyond passing through) is a stop


class PlanError(ValueError):
    """A plan the robot cannot execute: the message names the plan and the problem."""


@dataclass(frozen=True, slots=True)
class Step:
    """One validated plan step."""

    resource: str
    enter_ms: int
    exit_ms: int
    action: int


@dataclass(slots=True)
class ActivePlan:
    """A validated plan with its path geometry: node waypoints and arc positions."""

    plan_id: str
    job_id: str
    steps: list[Step]
    node_steps: list[int]  # index into steps of each node step, in path order
    node_ids: list[str]
    node_s: list[float]  # arc position of each node along the path
    xy: list[tuple[float, float]]
    hold: list[bool]  # whether the robot must stop at each path node
    lanes: list[str] = field(init=False)
    """The lane leaving each path node (``lanes[k]`` joins ``node_ids[k]`` and ``[k + 1]``):
    :attr:`Robot.resource` is asked for many times a cycle."""
    next_hold: list[int] = field(init=False)
    """For each path node, the first hold point at or after it (``len(node_ids)``: none).
    :meth:`Robot.advance` looks for the next hold every cycle; walking ``hold`` to it took
    half its time on long plans."""
    node_enter: list[int] = field(init=False)
    """The enter time of each path node's step."""
    lane_enter: list[int] = field(init=False)
    """The enter time of the lane leaving each path node (one fewer than the nodes)."""

    def __post_init__(self) -> None:
        self.lanes = [lane_id(a, b) for a, b in itertools.pairwise(self.node_ids)]
        following = len(self.node_ids)
        self.next_hold = [following] * following
        for j in range(following - 1, -1, -1):
            if self.hold[j]:
                following = j
            self.next_hold[j] = following
        self.node_enter = [self.steps[i].enter_ms for i in self.node_steps]
        self.lane_enter = [self.steps[i + 1].enter_ms for i in self.node_steps[:-1]]

    def schedule(self, t_ms: float) -> float:
        """s*(t): the furthest arc position the plan allows at time ``t_ms``."""
        steps = self.steps
        # Find the last node whose enter time has passed.
        enters = [steps[i].enter_ms for i in self.node_steps]
        k = bisect.bisect_right(enters, t_ms) - 1
        if k < 0:
            return self.node_s[0]
        if k >= len(self.node_ids) - 1:
            return self.node_s[-1]
        node_step = steps[self.node_steps[k]]
        lane_step = steps[self.node_steps[k] + 1]
        next_enter = steps[self.node_steps[k + 1]].enter_ms
        start = max(lane_step.enter_ms, node_step.enter_ms)
        if t_ms <= start:
            return self.node_s[k]
        span = next_enter - start
        frac = 1.0 if span <= 0 else min(1.0, (t_ms - start) / span)
        return self.node_s[k] + frac * (self.node_s[k + 1] - self.node_s[k])


def validate_plan(
    plan: pb.TimedPlan,
    graph: ResourceGraph,
    current: str,
    heading_to: str | None,
    driven: Sequence[Step] = (),
    now_ms: int | None = None,
) -> ActivePlan:
    """Check ``plan`` against the resource graph and where the robot is; build its geometry.

    ``current`` is the resource the robot occupies; ``heading_to`` the node it is driving to
    when ``current`` is a lane. ``driven``: the steps of the robot's current plan it has left,
    in order. A plan may begin with steps the robot has driven since it was made (a fleet
    manager in real time keeps them, see ``services.fleet.manager``): if it does not start
    where the robot is, but its first steps are on the resources the robot has just left, in
    the order it left them, and the next one is where it is, they are skipped, provided the
    robot is not early there (at ``now_ms``, by more than ``DRIVEN_EARLY_TOLERANCE_MS``: its
    reservation there would not have begun). Raises PlanError naming the first problem.
    """
    name = f"plan {plan.plan_id!r} for {plan.robot_id!r}"
    if not plan.steps:
        raise PlanError(f"{name}: no steps")
    steps = [Step(s.resource, int(s.enter_ms), int(s.exit_ms), int(s.action)) for s in plan.steps]
    for i, step in enumerate(steps):
        if step.resource not in graph:
            raise PlanError(f"{name}: step {i} names unknown resource {step.resource!r}")
        if step.exit_ms < step.enter_ms:
            raise PlanError(f"{name}: step {i} ({step.resource}) exits before it enters")
        if i and step.enter_ms < steps[i - 1].enter_ms:
            raise PlanError(f"{name}: step {i} ({step.resource}) goes backwards in time")
        if i and step.enter_ms > steps[i - 1].exit_ms:
            raise PlanError(f"{name}: gap before step {i} ({step.resource})")
    if not _starts_here(steps, 0, current, heading_to):
        skip = _driven_prefix(steps, current, heading_to, driven)
        if (
            skip
            and now_ms is not None
            and steps[skip].enter_ms > now_ms + DRIVEN_EARLY_TOLERANCE_MS
        ):
            raise PlanError(
                f"{name}: the robot has driven on to {current!r}, "
                f"{steps[skip].enter_ms - now_ms} ms before the plan enters it"
            )
        steps = steps[skip:]
    if steps[0].resource != current:
        raise PlanError(f"{name}: starts at {steps[0].resource!r} but the robot is on {current!r}")
    # Expand into a strict node/lane alternation starting and ending at a node.
    if is_lane(steps[0].resource) and (
        heading_to is None or len(steps) < 2 or steps[1].resource != heading_to
    ):
        raise PlanError(f"{name}: starts on lane {current!r} but not towards {heading_to!r}")
    node_steps: list[int] = []
    node_ids: list[str] = []
    previous_node: str | None = None
    expect_lane = False
    first_lane_origin: str | None = None
    for i, step in enumerate(steps):
        if is_lane(step.resource):
            if not expect_lane and not (i == 0):
                raise PlanError(f"{name}: step {i} ({step.resource}) is a lane after a lane")
            ends = graph.ends[step.resource]
            if previous_node is None:
                # The plan starts mid-lane: the origin is the end we are driving away from.
                assert heading_to is not None
                first_lane_origin = ends[0] if ends[1] == heading_to else ends[1]
            elif previous_node not in ends:
                raise PlanError(f"{name}: lane {step.resource!r} does not leave {previous_node!r}")
            expect_lane = False
        else:
            if expect_lane:
                raise PlanError(f"{name}: step {i} ({step.resource}) is a node after a node")
            if previous_node is not None or first_lane_origin is not None:
                origin = previous_node if previous_node is not None else first_lane_origin
                assert origin is not None
                if steps[i - 1].resource != lane_id(origin, step.resource):
                    raise PlanError(
                        f"{name}: step {i} ({step.resource}) is not the end of the lane before it"
                    )
            node_steps.append(i)
            node_ids.append(step.resource)
            previous_node = step.resource
            expect_lane = True
    if is_lane(steps[-1].resource):
        raise PlanError(f"{name}: ends on a lane")
    if first_lane_origin is not None:
        # Insert a virtual waypoint at the lane origin so geometry starts there.
        node_ids.insert(0, first_lane_origin)
    nodes = graph.layout.nodes
    xy = [(nodes[n].x, nodes[n].y) for n in node_ids]
    node_s = [0.0]
    for (x0, y0), (x1, y1) in itertools.pairwise(xy):
        node_s.append(node_s[-1] + math.hypot(x1 - x0, y1 - y0))
    if first_lane_origin is not None:
        # The virtual origin shares the lane step's timing: treat it as a zero-length hold.
        node_steps.insert(0, 0)
        steps = [Step(first_lane_origin, steps[0].enter_ms, steps[0].enter_ms, 0), *steps]
        node_steps = [0] + [i + 1 for i in node_steps[1:]]
    hold = []
    for k, i in enumerate(node_steps):
        step = steps[i]
        passing = step.exit_ms - step.enter_ms <= HOLD_MIN_MS
        stops = step.action in (pb.STEP_ACTION_LIFT, pb.STEP_ACTION_SET_DOWN, pb.STEP_ACTION_HOLD)
        hold.append(k == len(node_steps) - 1 or not passing or stops)
    return ActivePlan(plan.plan_id, plan.job_id, steps, node_steps, node_ids, node_s, xy, hold)


DRIVEN_EARLY_TOLERANCE_MS = 500
"""How early a robot may be on the step it has driven on to (see :func:`validate_plan`):
half of the planner's clearance margin, which follows every reservation."""


def _starts_here(steps: Sequence[Step], j: int, current: str, heading_to: str | None) -> bool:
    """Whether ``steps[j:]`` starts where the robot is (on a lane: driving the same way)."""
    if steps[j].resource != current:
        return False
    return not is_lane(current) or (j + 1 < len(steps) and steps[j + 1].resource == heading_to)


def _driven_prefix(
    steps: Sequence[Step], current: str, heading_to: str | None, driven: Sequence[Step]
) -> int:
    """How many leading ``steps`` the robot has driven already (see :func:`validate_plan`):
    the least ``j`` with ``steps[j:]`` starting where the robot is and the resources of
    ``steps[:j]`` those of the last ``j`` steps of ``driven``, or 0. Their times do not
    matter: the robot has left them (a fleet manager may keep them timed as the robot
    drove them, late, rather than as they were planned)."""
    for j in range(1, min(len(steps), len(driven) + 1)):
        if _starts_here(steps, j, current, heading_to) and all(
            a.resource == b.resource
            for a, b in zip(steps[:j], driven[len(driven) - j :], strict=True)
        ):
            return j
    return 0


@dataclass(slots=True)
class Robot:
    """A simulated robot: where it is, how fast it goes, what it carries and does."""

    id: str
    node: str  # the node it stands on, or the node it left when on a lane
    x: float
    y: float
    heading: float = 0.0
    speed: float = 0.0
    carried_rack: str = ""
    plan: ActivePlan | None = None
    s: float = 0.0  # arc position along the plan path
    k: int = 0  # index of the last path node reached (plan.node_ids[k])
    motion: int = pb.MOTION_STATE_STOPPED
    mode: int = pb.ROBOT_MODE_IDLE
    action_left_ms: int = 0  # time left of a lift / set down in progress
    action_done: set[int] = field(default_factory=set)  # node-step indices whose action is done
    delay_ms: int = 0
    reported_delay_ms: int = 0
    safety_stopped: bool = False
    slowed: bool = False
    halted: bool = False  # plan dropped while on a lane: braking / standing on it

    @property
    def resource(self) -> str:
        """The resource the robot occupies now: its node, or the lane it is on."""
        plan = self.plan
        if plan is not None:
            k = self.k
            if k + 1 < len(plan.node_ids) and self.s > plan.node_s[k] + _EPS:
                return plan.lanes[k]
        return self.node

    @property
    def heading_to(self) -> str | None:
        """The node the robot is driving to while on a lane, else None."""
        if self.plan is not None and is_lane(self.resource):
            return self.plan.node_ids[self.k + 1]
        return None

    def driven(self) -> Sequence[Step]:
        """The steps of the plan being executed that the robot has left, in order."""
        plan = self.plan
        if plan is None or self.halted:
            return ()
        here = plan.node_steps[self.k]
        if is_lane(self.resource):
            here += 1
        return plan.steps[:here]

    def adopt(self, plan: ActivePlan) -> None:
        """Start executing a validated plan from where the robot is (node or mid-lane)."""
        travelled = 0.0
        if self.plan is not None and is_lane(self.resource):
            travelled = self.s - self.plan.node_s[self.k]
        self.plan, self.k, self.s = plan, 0, travelled
        self.halted = False
        self.action_done = set()
        self.action_left_ms = 0
        self.delay_ms = 0
        self.reported_delay_ms = 0

    def drop_plan(self) -> None:
        """Forget the plan and stop (fail safe). Mid-lane the robot brakes to a stop on the
        lane, short of the next node, and keeps the lane's geometry to know where it is."""
        if self.plan is not None and is_lane(self.resource):
            self.halted = True
        else:
            self.plan = None
            self.halted = False
            self.speed = 0.0
        self.motion = pb.MOTION_STATE_STOPPED

    @property
    def has_plan(self) -> bool:
        """Whether the robot is executing a plan (not standing, nor halted on a lane)."""
        return self.plan is not None and not self.halted

    @property
    def plan_id(self) -> str:
        """The id of the plan being executed, or empty."""
        return self.plan.plan_id if self.plan is not None and not self.halted else ""

    def pending_action(self, now_ms: int) -> Step | None:
        """The action step (lift / set down) due at the node the robot stands on, if any."""
        plan = self.plan
        if plan is None or self.halted or self.s > plan.node_s[self.k] + _EPS:
            return None
        i = plan.node_steps[self.k]
        step = plan.steps[i]
        if step.action in (pb.STEP_ACTION_LIFT, pb.STEP_ACTION_SET_DOWN) and i not in (
            self.action_done
        ):
            return step if step.enter_ms <= now_ms else None
        return None

    def lateness_ms(self, t_ms: int) -> int:
        """How late the robot is: time since it should have reached the next node of its plan."""
        plan = self.plan
        if plan is None or self.halted or self.k + 1 >= len(plan.node_ids):
            return 0
        return max(0, t_ms - plan.node_enter[self.k + 1])

    def next_node(self) -> str | None:
        """The next node on the plan path, or None at the end of it."""
        plan = self.plan
        if plan is None or self.k + 1 >= len(plan.node_ids):
            return None
        return plan.node_ids[self.k + 1]

    def finished(self, now_ms: int) -> bool:
        """Whether the robot stands at the end of its plan and the last step has ended."""
        plan = self.plan
        return plan is None or (
            self.k == len(plan.node_ids) - 1 and now_ms >= plan.steps[-1].exit_ms
        )

    def advance(
        self,
        now_ms: int,
        dt_ms: int,
        vmax: float,
        accel: float,
        decel: float,
        blocked: int | None = None,
    ) -> list[str]:
        """Move along the plan for one cycle ending at ``now_ms + dt_ms``; returns nodes reached.

        ``blocked`` is the index on the plan path of a node the robot must not drive into (an
        obstacle there): it stops at the node before, or on the lane if already past it.
        Safety stops and actions are handled by the caller.
        """
        plan = self.plan
        if plan is None:
            self.speed = 0.0
            self.motion = pb.MOTION_STATE_STOPPED
            return []
        dt = dt_ms / 1000.0
        t1 = now_ms + dt_ms
        if self.halted:
            self.speed = max(0.0, self.speed - decel * dt)
            limit = plan.node_s[self.k + 1] - 1e-6
            self.s = min(self.s + self.speed * dt, limit)
            self.speed = self.speed if self.s < limit else 0.0
            self._place()
            self.motion = pb.MOTION_STATE_MOVING if self.speed > 0 else pb.MOTION_STATE_STOPPED
            return []
        speed = self.speed
        v_new = min(speed + accel * dt, vmax)
        # Stop at the next hold point (a planned stop, an action, the end of the path).
        node_s, count = plan.node_s, len(plan.node_ids)
        stop_cap = node_s[-1]
        if self.k + 1 < count and (j := plan.next_hold[self.k + 1]) < count:
            v_new = min(v_new, _stop_speed(node_s[j] - self.s, decel, dt, self.speed))
            stop_cap = node_s[j]
        if blocked is not None:
            before = plan.node_s[blocked - 1]
            stop_at = before if self.s <= before + _EPS else plan.node_s[blocked] - _EPS
            v_new = min(v_new, _stop_speed(stop_at - self.s, decel, dt, self.speed))
            stop_cap = min(stop_cap, stop_at)
        # Never early: wherever the plan enters a resource after this cycle, the robot must
        # still be able to be short of it then (a node: not reached; a lane: still on the node
        # the lane leaves). A resource entered during this cycle may be passed by no more than
        # the distance driven since its enter time.
        soft_caps: list[tuple[float, int]] = []
        node_enter, lane_enter = plan.node_enter, plan.lane_enter
        for j in range(self.k, count):
            to_node = node_s[j] - self.s
            if to_node > _LOOKAHEAD_M:
                break
            if j > self.k:  # the node j itself
                enter = node_enter[j]
                if enter > t1:
                    v_new = min(v_new, _speed_limit(to_node - _EPS, enter - t1, decel, dt, speed))
                    stop_cap = min(stop_cap, node_s[j] - _EPS)
                elif enter > now_ms:
                    soft_caps.append((node_s[j] - _EPS, t1 - enter))
            if j + 1 < count:  # the lane leaving node j
                enter = lane_enter[j]
                if enter > t1:
                    v_new = min(
                        v_new, _speed_limit(to_node + _HALF_EPS, enter - t1, decel, dt, speed)
                    )
                    stop_cap = min(stop_cap, node_s[j] + _HALF_EPS)
                elif enter > now_ms:
                    soft_caps.append((node_s[j] + _HALF_EPS, t1 - enter))
        v_new = max(0.0, v_new)
        s_new = self.s + (self.speed + v_new) * dt / 2.0
        if s_new >= stop_cap:  # the hard limit: brake harder than ``decel`` rather than be early
            s_new, v_new = max(self.s, stop_cap), 0.0
        for boundary, since_ms in soft_caps:
            limit = boundary + v_new * since_ms / 1000.0
            if s_new > limit:
                s_new = max(self.s, limit)
                # Held back this cycle: it gains only the speed it could gain since then.
                v_new = min(v_new, max(self.speed, accel * since_ms / 1000.0))
        self.speed = v_new
        self.s = s_new
        reached: list[str] = []
        while self.k + 1 < len(plan.node_ids) and self.s >= plan.node_s[self.k + 1] - _EPS / 4:
            self.k += 1
            self.s = max(self.s, plan.node_s[self.k])
            self.node = plan.node_ids[self.k]
            reached.append(self.node)
        if reached and plan.hold[self.k]:
            self.speed = 0.0  # arrived at a hold point: standing there
        self._place()
        self.delay_ms = self.lateness_ms(t1)
        if self.speed > 0:
            self.motion = pb.MOTION_STATE_MOVING
        elif blocked is not None and not self.finished(t1):
            self.motion = pb.MOTION_STATE_BLOCKED
        elif self.finished(t1):
            self.motion = pb.MOTION_STATE_STOPPED
        else:
            self.motion = pb.MOTION_STATE_WAITING
        return reached

    def _place(self) -> None:
        plan = self.plan
        assert plan is not None
        x0, y0 = plan.xy[self.k]
        if self.k + 1 < len(plan.node_ids):
            x1, y1 = plan.xy[self.k + 1]
            length = plan.node_s[self.k + 1] - plan.node_s[self.k]
            frac = 0.0 if length <= 0 else (self.s - plan.node_s[self.k]) / length
            self.x, self.y = x0 + frac * (x1 - x0), y0 + frac * (y1 - y0)
            if frac > 0 or self.speed > 0:
                self.heading = math.atan2(y1 - y0, x1 - x0)
        else:
            self.x, self.y = x0, y0


_EPS = 1e-6  # metres: how far short of a boundary counts as not there yet
_HALF_EPS = _EPS / 2
_LOOKAHEAD_M = 3.0  # beyond braking distance at top speed (1.5² / (2 · 0.5) = 2.25 m)


def _stop_speed(distance: float, decel: float, dt: float, v_old: float) -> float:
    """The highest speed at the end of the next cycle that still allows stopping within
    ``distance``: the cycle covers ``(v_old + v) dt / 2``, braking then ``v² / 2d``."""
    room = distance - v_old * dt / 2.0
    if room <= 0:
        return 0.0
    half = dt / 2.0
    return decel * (-half + math.sqrt(half * half + 2.0 * room / decel))


def _speed_limit(distance: float, tau_ms: float, decel: float, dt: float, v_old: float) -> float:
    """The highest speed at the end of the next cycle such that, ``tau_ms`` after it, the robot
    can still be no further than ``distance`` ahead.

    Braking at ``decel`` after the cycle, the robot covers at least ``v²/2d`` (if it stops
    within ``tau``) or ``v·tau - d·tau²/2``; both grow with ``v``, so the limit is the root.
    """
    if distance <= 0:
        return 0.0
    tau = tau_ms / 1000.0
    v_stop = _stop_speed(distance, decel, dt, v_old)
    if v_stop <= decel * tau:
        return v_stop
    room = distance - v_old * dt / 2.0 + decel * tau * tau / 2.0
    return max(0.0, room / (dt / 2.0 + tau))

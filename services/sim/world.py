"""The simulated warehouse: robots, racks, stations, humans, safety and the judge (pure).

:class:`World` advances in fixed cycles (:meth:`World.step`). Everything that reaches it from
outside (plans, robot commands, human instructions) goes through ``apply_*`` methods between
cycles; everything it produces (states, events, orders and assignments due) comes back as
protobuf messages. It never reads a clock and draws every random number from the scenario's
seed, so the same scenario and the same inputs give the same run, byte for byte.

What it judges (the counters of every experiment):

* **Robot delivery**: a rack stood at its station for the station's picking time.
* **Human delivery**: a worker finished the dwell of an assignment.
* **Encounter**: a robot came within safety region 1 of a worker (counted once per approach,
  per robot and worker; the pair must leave region 1 + 0.25 m before it counts again). The
  robot's safety system stops it at once and keeps it stopped while the worker is inside.
* **Collision**: two robots occupied conflicting resources at the same time (see
  :mod:`services.common.resources`); counted once per pair and start of the overlap.
* **Rack violation**: a plan drove a loaded robot at a node holding a rack. The robot refuses
  (it would hit the rack), reports it and waits.

A robot given a plan it cannot follow (it does not start where the robot is, names unknown
places, ...) rejects it and stops where it is (fail safe), rather than driving on along its
old plan: the fleet manager has handed that plan's reservations to the new one.

Robots carry obstacle sensors, as real ones do: a robot does not drive into a node ahead on
its path where another robot stands or which another robot's lane leads into (it stops and
reports itself blocked). The sensors watch only the robot's own path, so conflicts through
geometry (a node beside the path closer than the footprint, a robot leaving a node another
is approaching) are left to the planner and counted by the judge.

Robots keep to their reservations: a robot more than ``late_stop_ms`` late on its plan (held
up by a worker, an obstacle, a plan that came late) goes no further than the next node and
waits there, reporting itself blocked, until the fleet manager plans it again. Its plan's
places beyond were reserved only until then; robots that drove on late were how most
collisions at 800 robots came about (an overloaded fleet replans late robots late).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from services.common.layout import Layout
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import ResourceGraph, is_lane
from services.common.routes import HumanRoutes
from services.sim.humans import Assignment, Deviation, Human
from services.sim.robots import PlanError, Robot, validate_plan
from services.sim.scenario import Scenario, rack_front

log = logging.getLogger("aisle.sim")


def _nearest(*indices: int | None) -> int | None:
    """The nearest of the path indices given (None: no limit)."""
    given = [i for i in indices if i is not None]
    return min(given) if given else None


ENCOUNTER_HYSTERESIS_M = 0.25
_BLOCK_LOOKAHEAD_M = 3.0  # beyond braking distance at top speed


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Knobs of the simulated world (defaults: RAWSim-O robots, 10 Hz)."""

    period_ms: int = 100
    region3_speed: float = 0.5  # m/s inside safety region 3
    delay_report_ms: int = 1000  # report a delay each time it grows by this much
    human_plans: str = "self"  # "self": the sim plans its workers; "hap": wait for hap
    late_stop_ms: int = 800
    """A robot this late on its plan drives no further than the next node until it gets a new
    plan: a step is reserved only the planner's clearance margin (1 s) past its exit, so
    later it would take places given to other robots. The margin less two cycles: the judge
    takes a cycle's resources at once. 0: robots drive on however late they are."""


@dataclass(slots=True)
class StepOutput:
    """What one cycle produced besides the states."""

    events: list[pb.Event] = field(default_factory=list)
    orders: list[pb.Order] = field(default_factory=list)
    assignments: list[pb.HumanAssignment] = field(default_factory=list)


class World:
    """The warehouse world of one scenario."""

    def __init__(self, layout: Layout, scenario: Scenario, config: SimConfig | None = None):
        self.layout = layout
        self.scenario = scenario
        self.config = config or SimConfig()
        self.graph = ResourceGraph.from_layout(layout)
        self.routes = HumanRoutes(layout)
        self.rng = np.random.default_rng(scenario.seed)
        self.t_ms = 0
        self.tick = 0
        self.seq = 0
        self.counters = pb.WorldCounters()
        self.robots: dict[str, Robot] = {}
        for spec in sorted(scenario.robots, key=lambda r: r.id):
            node = layout.nodes[spec.node]
            self.robots[spec.id] = Robot(id=spec.id, node=spec.node, x=node.x, y=node.y)
        self.rack_at: dict[str, str] = {rack.node: rack.id for rack in layout.racks.values()}
        self.rack_node: dict[str, str] = {rack.id: rack.node for rack in layout.racks.values()}
        # The snapshot's racks, kept between snapshots (see :meth:`snapshot`): built once, in
        # rack id order, and each rack that moved since the last snapshot written again.
        self._racks: pb.WorldSnapshot | None = None
        self._rack_index: dict[str, int] = {}
        self._racks_moved: set[str] = set()
        self.station_at = {st.node: st for st in layout.stations.values()}
        self.humans: dict[str, Human] = {}
        deviations: dict[str, list[Deviation]] = defaultdict(list)
        for d in sorted(scenario.deviations, key=lambda d: (d.at_s, d.human)):
            deviations[d.human].append(
                Deviation(
                    at_ms=int(d.at_s * 1000),
                    targets=list(d.targets),
                    change_after_ms=int(d.change_after_s * 1000),
                    linger_ms=int(d.linger_s * 1000),
                )
            )
        for spec in sorted(scenario.humans, key=lambda h: h.id):
            node = layout.nodes[spec.start]
            human = Human(
                id=spec.id,
                x=node.x,
                y=node.y,
                rng=np.random.default_rng([scenario.seed, len(self.humans)]),
                min_speed=layout.human.min_speed,
                max_speed=layout.human.max_speed,
            )
            human.queue = [
                Assignment(
                    id=a.id,
                    kind=pb.ASSIGNMENT_KIND_PICK
                    if a.kind == "pick"
                    else (pb.ASSIGNMENT_KIND_MAINTENANCE),
                    target=a.target,
                    node=rack_front(layout, a.target) if a.target in layout.racks else a.target,
                    dwell_s=a.dwell_s,
                )
                for a in spec.assignments
            ]
            human.deviations = deviations.get(spec.id, [])
            self.humans[spec.id] = human
        self._assignment_ids = {a.id for h in self.humans.values() for a in h.queue}
        self._orders = sorted(scenario.orders, key=lambda o: (o.at_s, o.id))
        self._next_order = 0
        self._inside_r1: set[tuple[str, str]] = set()
        self._colliding: set[tuple[str, str]] = set()
        self._picks: dict[str, int] = {}  # robot -> pick time left at its station
        self._violations: set[tuple[str, str, str]] = set()
        self._out = StepOutput()
        self._plan_counter = 0

    # inputs -----------------------------------------------------------------------------
    def apply_plan(self, plan: pb.TimedPlan) -> bool:
        """Adopt ``plan`` for its robot, or reject it with a PlanRejected event."""
        robot = self.robots.get(plan.robot_id)
        if robot is None:
            self._reject(plan, f"unknown robot {plan.robot_id!r}")
            return False
        try:
            active = validate_plan(
                plan, self.graph, robot.resource, robot.heading_to, robot.driven(), self.t_ms
            )
        except PlanError as exc:
            self._reject(plan, str(exc))
            # Fail safe: the fleet manager gave the old plan's reservations to this one, so
            # driving on along the old plan would drive where nothing is reserved for it.
            robot.drop_plan()
            robot.mode = pb.ROBOT_MODE_INTERRUPTED
            return False
        robot.adopt(active)
        robot.mode = pb.ROBOT_MODE_BUSY if plan.job_id else pb.ROBOT_MODE_FREE
        self._picks.pop(robot.id, None)
        return True

    def _reject(self, plan: pb.TimedPlan, reason: str) -> None:
        self.counters.plans_rejected += 1
        self._event(
            plan_rejected=pb.PlanRejected(
                plan_id=plan.plan_id, robot_id=plan.robot_id, reason=reason
            )
        )

    def apply_command(self, command: pb.RobotCommand) -> None:
        """Stop, interrupt, decommission or recommission a robot."""
        robot = self.robots.get(command.robot_id)
        if robot is None:
            return
        if command.kind in (pb.ROBOT_COMMAND_KIND_STOP, pb.ROBOT_COMMAND_KIND_INTERRUPT):
            robot.drop_plan()
            robot.mode = pb.ROBOT_MODE_INTERRUPTED
        elif command.kind == pb.ROBOT_COMMAND_KIND_DECOMMISSION:
            robot.drop_plan()
            robot.mode = pb.ROBOT_MODE_DECOMMISSIONED
        elif command.kind == pb.ROBOT_COMMAND_KIND_RECOMMISSION:
            robot.mode = pb.ROBOT_MODE_IDLE

    def stop_all_humans(self, reason: str) -> None:
        """Tell every worker to stop where they are (the human-aware planner is gone)."""
        for human_id in self.humans:
            self.apply_instruction(
                pb.HumanInstruction(human_id=human_id, kind=pb.INSTRUCTION_KIND_STOP, reason=reason)
            )

    def stop_all_robots(self) -> None:
        """Fail safe: every robot drops its plan and stands still (the fleet manager is gone)."""
        for robot in self.robots.values():
            robot.drop_plan()

    def add_assignment(self, assignment: pb.HumanAssignment) -> bool:
        """Queue a task given from outside (the gateway) after the worker's current ones.

        False (and nothing queued) for an unknown worker, a target that is neither a rack nor
        a walkable node, or an id already known (the simulator hears its own assignments).
        """
        human = self.humans.get(assignment.human_id)
        target = assignment.target
        if human is None or assignment.id in self._assignment_ids:
            return False
        if target in self.layout.racks:
            node = rack_front(self.layout, target)
        elif target in self.routes.index:
            node = target
        else:
            return False
        self._assignment_ids.add(assignment.id)
        human.queue.append(
            Assignment(
                id=assignment.id,
                kind=int(assignment.kind) or pb.ASSIGNMENT_KIND_PICK,
                target=target,
                node=node,
                dwell_s=max(0.0, float(assignment.dwell_s)),
            )
        )
        return True

    def apply_instruction(self, instruction: pb.HumanInstruction) -> None:
        """What a worker does with an instruction from the human-aware planner."""
        human = self.humans.get(instruction.human_id)
        if human is None:
            return
        kind = instruction.kind
        if kind == pb.INSTRUCTION_KIND_STOP:
            if human.activity != pb.HUMAN_ACTIVITY_STOPPED:
                human.stopped_from = human.activity
            human.activity = pb.HUMAN_ACTIVITY_STOPPED
            human.stand()
        elif kind == pb.INSTRUCTION_KIND_RESUME:
            if human.activity == pb.HUMAN_ACTIVITY_STOPPED:
                human.activity = human.stopped_from
        elif kind == pb.INSTRUCTION_KIND_WAIT:
            if not human.deviating:
                human.plan_nodes, human.plan_id, human.route, human.route_nodes = [], "", [], []
                human.activity = pb.HUMAN_ACTIVITY_WAITING
                human.stand()
        elif kind == pb.INSTRUCTION_KIND_FOLLOW:
            nodes = [n for n in instruction.plan.nodes if n in self.routes.index]
            if not nodes or len(nodes) != len(instruction.plan.nodes):
                return
            if human.deviating and nodes[-1] != human.deviation_target:
                human.ignored_instructions += 1
                return
            if human.deviating:
                self._end_deviation(human)
            self._follow(human, instruction.plan.plan_id, nodes)

    # the cycle --------------------------------------------------------------------------
    def step(self) -> StepOutput:
        """Advance the world by one cycle; returns the events and messages it produced."""
        dt = self.config.period_ms
        self._release_orders()
        for human in self.humans.values():
            self._step_human(human, dt)
        self._safety()
        touched = self._step_robots(dt)
        self._monitor(touched)
        self.t_ms += dt
        self.tick += 1
        out, self._out = self._out, StepOutput()
        return out

    def _release_orders(self) -> None:
        while (
            self._next_order < len(self._orders)
            and self._orders[self._next_order].at_s * 1000 <= self.t_ms
        ):
            spec = self._orders[self._next_order]
            self._out.orders.append(
                pb.Order(
                    id=spec.id,
                    rack=spec.rack,
                    sku=spec.sku,
                    quantity=spec.quantity,
                    station=spec.station,
                    created_ms=self.t_ms,
                )
            )
            self._next_order += 1

    # humans -------------------------------------------------------------------------------
    def _step_human(self, human: Human, dt: int) -> None:
        if human.activity == pb.HUMAN_ACTIVITY_STOPPED:
            human.stand()
            return
        self._maybe_deviate(human)
        if human.deviating:
            self._step_deviation(human, dt)
            return
        if human.activity == pb.HUMAN_ACTIVITY_WALKING:
            for node in human.walk(dt / 1000):
                self._passed(human, node)
            if not human.route:
                self._plan_end(human)
        elif human.activity == pb.HUMAN_ACTIVITY_DWELLING:
            human.stand()
            human.dwell_left_ms -= dt
            if human.dwell_left_ms <= 0:
                assert human.assignment is not None
                self.counters.human_deliveries += 1
                self._event(
                    human_task_done=pb.HumanTaskDone(
                        human_id=human.id,
                        assignment_id=human.assignment.id,
                        node=human.assignment.node,
                    )
                )
                human.assignment = None
                human.plan_nodes, human.plan_id = [], ""
                human.activity = pb.HUMAN_ACTIVITY_IDLE
        if human.activity == pb.HUMAN_ACTIVITY_IDLE and human.assignment is None and human.queue:
            human.assignment = human.queue.pop(0)
            self._out.assignments.append(
                pb.HumanAssignment(
                    id=human.assignment.id,
                    human_id=human.id,
                    kind=human.assignment.kind,  # type: ignore[arg-type]
                    target=human.assignment.target,
                    dwell_s=human.assignment.dwell_s,
                    created_ms=self.t_ms,
                )
            )
            self._need_plan(human)
        elif human.activity in (pb.HUMAN_ACTIVITY_IDLE, pb.HUMAN_ACTIVITY_WAITING):
            human.stand()

    def _need_plan(self, human: Human) -> None:
        """The worker has an assignment but no plan leading to it."""
        assert human.assignment is not None
        here = self.routes.nearest(human.base_x, human.base_y)
        if here == human.assignment.node and not human.plan_nodes:
            self._start_dwell(human)
        elif self.config.human_plans == "self":
            self._plan_counter += 1
            nodes = self.routes.path(here, human.assignment.node)
            self._follow(human, f"{human.id}-self-{self._plan_counter}", nodes)
        else:
            human.activity = pb.HUMAN_ACTIVITY_WAITING
            human.stand()

    def _follow(self, human: Human, plan_id: str, nodes: list[str]) -> None:
        human.plan_id, human.plan_nodes, human.plan_index = plan_id, list(nodes), 0
        points = [(self.layout.nodes[n].x, self.layout.nodes[n].y) for n in nodes]
        # The worker walks from where they are to the plan's second node (the first is where
        # the plan starts, i.e. about where they stand).
        human.start_walk(points[1:], nodes[1:])
        if len(nodes) == 1:
            self._plan_end(human)

    def _passed(self, human: Human, node: str) -> None:
        nodes = human.plan_nodes
        for i in range(human.plan_index + 1, len(nodes)):
            if nodes[i] == node:
                human.plan_index = i
                return

    def _plan_end(self, human: Human) -> None:
        if (
            human.assignment is not None
            and human.plan_nodes
            and (human.plan_nodes[-1] == human.assignment.node)
        ):
            self._start_dwell(human)
        elif human.assignment is not None:
            human.plan_nodes, human.plan_id = [], ""
            self._need_plan(human)
        else:
            human.activity = pb.HUMAN_ACTIVITY_IDLE
            human.stand()

    def _start_dwell(self, human: Human) -> None:
        assert human.assignment is not None
        human.activity = pb.HUMAN_ACTIVITY_DWELLING
        human.dwell_left_ms = int(human.assignment.dwell_s * 1000)
        human.stand()

    def _maybe_deviate(self, human: Human) -> None:
        if human.deviating or not human.deviations:
            return
        if human.deviations[0].at_ms > self.t_ms or human.activity != pb.HUMAN_ACTIVITY_WALKING:
            return  # a deviation waits until the worker walks
        deviation = human.deviations.pop(0)
        target = deviation.targets[0]
        here = self.routes.nearest(human.base_x, human.base_y)
        human.deviating, human.deviation, human.deviation_target = True, deviation, target
        human.deviation_started_ms, human.changed_mind = self.t_ms, False
        self._walk_to(human, here, target)

    def _walk_to(self, human: Human, here: str, target: str) -> None:
        nodes = self.routes.path(here, target)
        if len(nodes) > 1 and self._behind(human, nodes[0], nodes[1]):
            nodes = nodes[1:]
        points = [(self.layout.nodes[n].x, self.layout.nodes[n].y) for n in nodes]
        human.start_walk(points, nodes)

    def _behind(self, human: Human, first: str, second: str) -> bool:
        """Whether going to ``first`` means turning back on the way to ``second``."""
        a, b = self.layout.nodes[first], self.layout.nodes[second]
        to_first = (a.x - human.base_x, a.y - human.base_y)
        along = (b.x - a.x, b.y - a.y)
        return to_first[0] * along[0] + to_first[1] * along[1] < 0

    def _step_deviation(self, human: Human, dt: int) -> None:
        deviation = human.deviation
        assert deviation is not None
        if (
            not human.changed_mind
            and len(deviation.targets) > 1
            and self.t_ms - human.deviation_started_ms >= deviation.change_after_ms
        ):
            human.changed_mind = True
            human.deviation_target = deviation.targets[1]
            human.linger_left_ms = 0
            self._walk_to(
                human, self.routes.nearest(human.base_x, human.base_y), human.deviation_target
            )
        if human.linger_left_ms > 0:
            human.stand()
            human.linger_left_ms -= dt
            if human.linger_left_ms <= 0:
                self._end_deviation(human)
            return
        human.walk(dt / 1000)
        if not human.route:
            human.linger_left_ms = max(deviation.linger_ms, 1)
            human.stand()

    def _end_deviation(self, human: Human) -> None:
        human.deviating, human.deviation, human.linger_left_ms = False, None, 0
        here = self.routes.nearest(human.base_x, human.base_y)
        ahead = human.plan_nodes[human.plan_index + 1 :] if human.plan_nodes else []
        if not ahead:
            if human.assignment is not None:
                if human.plan_nodes and human.plan_nodes[-1] == here == human.assignment.node:
                    self._start_dwell(human)
                else:
                    human.plan_nodes, human.plan_id = [], ""
                    self._need_plan(human)
            else:
                human.activity = pb.HUMAN_ACTIVITY_IDLE
            return
        # Rejoin the plan at the node ahead that is the shortest walk away, then go on.
        best = min(range(len(ahead)), key=lambda i: (self.routes.distance(here, ahead[i]), i))
        back = self.routes.path(here, ahead[best])
        nodes = back + ahead[best + 1 :]
        human.plan_index = human.plan_index + best  # the plan node before the rejoin point
        points = [(self.layout.nodes[n].x, self.layout.nodes[n].y) for n in nodes]
        human.start_walk(points, nodes)

    # robots -------------------------------------------------------------------------------
    def _safety(self) -> None:
        """Region 1 stops robots (an encounter), region 3 slows them."""
        robots = list(self.robots.values())
        if not robots:
            return
        humans = [h for h in self.humans.values()]
        r1, r3 = self.layout.safety.region1, self.layout.safety.region3
        if not humans:
            for robot in robots:
                robot.safety_stopped = robot.slowed = False
            return
        rxy = np.array([(r.x, r.y) for r in robots])
        hxy = np.array([(h.x, h.y) for h in humans])
        dist = np.hypot(rxy[:, None, 0] - hxy[None, :, 0], rxy[:, None, 1] - hxy[None, :, 1])
        near = np.argwhere(dist < r3 + ENCOUNTER_HYSTERESIS_M)
        inside: dict[int, list[int]] = defaultdict(list)
        slowed: set[int] = set()
        for i, j in near:
            if dist[i, j] < r3:
                slowed.add(int(i))
            inside[int(i)].append(int(j))
        now_inside: set[tuple[str, str]] = set()
        for i, robot in enumerate(robots):
            stopped_by = ""
            for j in inside.get(i, ()):
                pair = (robot.id, humans[j].id)
                d = float(dist[i, j])
                if d < r1 or (pair in self._inside_r1 and d < r1 + ENCOUNTER_HYSTERESIS_M):
                    now_inside.add(pair)
                    if pair not in self._inside_r1:
                        self.counters.encounters += 1
                        self._event(
                            encounter=pb.Encounter(
                                robot_id=robot.id, human_id=humans[j].id, distance=round(d, 3)
                            )
                        )
                    if d < r1 and not stopped_by:
                        stopped_by = humans[j].id
            if stopped_by and not robot.safety_stopped:
                self.counters.safety_stops += 1
                self._event(safety_stop=pb.SafetyStop(robot_id=robot.id, human_id=stopped_by))
            elif robot.safety_stopped and not stopped_by:
                self._event(safety_stop=pb.SafetyStop(robot_id=robot.id, released=True))
            robot.safety_stopped = bool(stopped_by)
            robot.slowed = i in slowed
        self._inside_r1 = now_inside

    def _step_robots(self, dt: int) -> dict[str, set[str]]:
        """Move every robot; returns the resources each one touched this cycle."""
        limits = self.layout.robot
        # Nodes a robot's sensors see taken: where a robot stands, and both ends of a lane a
        # robot is on (it is close to one of them).
        occupied: dict[str, set[str]] = defaultdict(set)
        robots = list(self.robots.values())
        # A robot's step changes no other robot, so each one's resource before its own step
        # is the one it has now.
        befores = [r.resource for r in robots]
        ends = self.graph.ends  # a lane's two nodes; a node is not in it
        for r, before in zip(robots, befores, strict=True):
            for node in ends.get(before) or (before,):
                occupied[node].add(r.id)
        touched: dict[str, set[str]] = {}
        t_ms, picks, station_at = self.t_ms, self._picks, self.station_at
        report_step = self.config.delay_report_ms
        for robot, before in zip(robots, befores, strict=True):
            rid = robot.id
            for node in ends.get(before) or (before,):
                occupied[node].discard(rid)
            reached: list[str] = []
            if robot.safety_stopped:
                robot.speed = 0.0
                robot.motion = pb.MOTION_STATE_SAFETY_STOP
                self._update_delay(robot)
            elif robot.plan is None:  # what ``advance`` does without a plan
                robot.speed = 0.0
                robot.motion = pb.MOTION_STATE_STOPPED
            elif (step := robot.pending_action(t_ms)) is not None:
                self._do_action(robot, step.action, dt)
            else:
                vmax = (
                    min(limits.max_speed, self.config.region3_speed)
                    if robot.slowed
                    else (limits.max_speed)
                )
                reached = robot.advance(
                    t_ms,
                    dt,
                    vmax,
                    limits.accel,
                    limits.decel,
                    _nearest(self._blocked_ahead(robot, occupied), self._late_stop(robot)),
                )
            after = robot.resource
            if robot.node in station_at:
                self._at_station(robot, after, dt)
            elif rid in picks:  # what ``_at_station`` does away from a station
                del picks[rid]
            for node in ends.get(after) or (after,):
                occupied[node].add(rid)
            touched[rid] = {before, after, *reached}
            delay = robot.delay_ms
            if delay >= robot.reported_delay_ms + report_step:
                self._report_delay(robot)
            elif delay == 0:  # the rest of ``_report_delay``
                robot.reported_delay_ms = 0
        return touched

    def _blocked_ahead(self, robot: Robot, occupied: dict[str, set[str]]) -> int | None:
        """Index (on the plan path) of the first node ahead the robot must not drive into:
        another robot stands there or drives on a lane into it (the robot's obstacle sensor),
        or the robot is loaded and a rack stands there."""
        plan = robot.plan
        if plan is None or robot.halted:
            return None
        for j in range(robot.k + 1, len(plan.node_ids)):
            if plan.node_s[j] - robot.s > _BLOCK_LOOKAHEAD_M:
                return None
            node = plan.node_ids[j]
            if occupied.get(node):
                return j
            if robot.carried_rack and node in self.rack_at:
                key = (robot.id, node, plan.plan_id)
                if key not in self._violations:
                    self._violations.add(key)
                    self.counters.rack_violations += 1
                    self._event(
                        rack_violation=pb.RackViolation(
                            robot_id=robot.id, rack=self.rack_at[node], node=node
                        )
                    )
                return j
        return None

    def _late_stop(self, robot: Robot) -> int | None:
        """Index (on the plan path) of the node a robot more than ``late_stop_ms`` late must
        not drive into: the next one when it stands on a node, the one after when it is on a
        lane (it gets off the lane, at the node ahead, and stops there)."""
        plan, limit = robot.plan, self.config.late_stop_ms
        if plan is None or limit <= 0 or robot.lateness_ms(self.t_ms) <= limit:
            return None
        k = robot.k
        if robot.s <= plan.node_s[k] + 1e-6:
            return k + 1
        return k + 2 if k + 2 < len(plan.node_ids) else None

    def _do_action(self, robot: Robot, action: int, dt: int) -> None:
        plan = robot.plan
        assert plan is not None
        index = plan.node_steps[robot.k]
        node = robot.node
        if robot.action_left_ms <= 0:
            problem = ""
            if action == pb.STEP_ACTION_LIFT and (robot.carried_rack or node not in self.rack_at):
                problem = "already loaded" if robot.carried_rack else f"no rack on {node!r}"
            if action == pb.STEP_ACTION_SET_DOWN and (
                not robot.carried_rack or node in self.rack_at
            ):
                problem = "not loaded" if not robot.carried_rack else f"{node!r} holds a rack"
            if problem:
                self._reject(
                    pb.TimedPlan(plan_id=plan.plan_id, robot_id=robot.id),
                    f"cannot {pb.StepAction.Name(action)} at {node!r}: {problem}",
                )
                robot.drop_plan()
                return
            robot.action_left_ms = int(self.layout.robot.lift_time_s * 1000)
        robot.speed = 0.0
        robot.motion = (
            pb.MOTION_STATE_LIFTING
            if action == pb.STEP_ACTION_LIFT
            else pb.MOTION_STATE_SETTING_DOWN
        )
        robot.action_left_ms -= dt
        if robot.action_left_ms <= 0:
            robot.action_done.add(index)
            robot.action_left_ms = 0
            if action == pb.STEP_ACTION_LIFT:
                rack = self.rack_at.pop(node)
                robot.carried_rack = rack
                self.rack_node[rack] = ""
            else:
                rack = robot.carried_rack
                self.rack_at[node] = rack
                self.rack_node[rack] = node
                robot.carried_rack = ""
            self._racks_moved.add(rack)
        self._update_delay(robot)

    def _update_delay(self, robot: Robot) -> None:
        robot.delay_ms = robot.lateness_ms(self.t_ms + self.config.period_ms)

    def _report_delay(self, robot: Robot) -> None:
        step = self.config.delay_report_ms
        if robot.delay_ms >= robot.reported_delay_ms + step:
            robot.reported_delay_ms = robot.delay_ms - robot.delay_ms % step
            reason = {
                pb.MOTION_STATE_SAFETY_STOP: "safety stop",
                pb.MOTION_STATE_BLOCKED: "blocked",
                pb.MOTION_STATE_LIFTING: "lifting",
                pb.MOTION_STATE_SETTING_DOWN: "setting down",
            }.get(robot.motion, "behind schedule")
            self._event(
                robot_delay=pb.RobotDelay(
                    robot_id=robot.id,
                    plan_id=robot.plan_id,
                    delay_ms=robot.delay_ms,
                    reason=reason,
                )
            )
        elif robot.delay_ms == 0:
            robot.reported_delay_ms = 0

    def _at_station(self, robot: Robot, resource: str, dt: int) -> None:
        station = self.station_at.get(robot.node)
        if station is None or not robot.carried_rack or is_lane(resource):
            self._picks.pop(robot.id, None)
            return
        if robot.id not in self._picks:
            self._picks[robot.id] = int(station.pick_time_s * 1000)
        left = self._picks[robot.id]
        if left <= 0:
            return  # this rack is done here; waiting to be taken back
        left -= dt
        self._picks[robot.id] = left
        if left <= 0:
            self.counters.robot_deliveries += 1
            self._event(
                rack_delivered=pb.RackDelivered(
                    robot_id=robot.id,
                    rack=robot.carried_rack,
                    station=station.id,
                    order_id=robot.plan.job_id if robot.plan else "",
                )
            )

    def _monitor(self, touched: dict[str, set[str]]) -> None:
        """Count robots in conflicting resources at the same time."""
        by_resource: dict[str, list[str]] = defaultdict(list)
        for rid, resources in touched.items():
            for res in resources:
                by_resource[res].append(rid)
        pairs: dict[tuple[str, str], tuple[str, str]] = {}
        conflicts = self.graph.conflicts
        in_use = by_resource.keys()
        no_conflicts: frozenset[str] = frozenset()
        for rid, resources in touched.items():
            for res in resources:
                # Nearly every robot is alone on its resources and nothing conflicting is in
                # use: a set test in C skips the pair loop below, which finds nothing then.
                near = conflicts.get(res, no_conflicts)
                if len(by_resource[res]) == 1 and in_use.isdisjoint(near):
                    continue
                for other_res in (res, *near):
                    for other in by_resource.get(other_res, ()):
                        if other > rid and (rid, other) not in pairs:
                            pairs[(rid, other)] = (res, other_res)
        for pair in sorted(pairs):
            if pair not in self._colliding:
                self.counters.collisions += 1
                res_a, res_b = pairs[pair]
                log.warning(
                    "collision",
                    extra={
                        "sim_ms": self.t_ms,
                        "resources": [res_a, res_b],
                        "robots": [self._describe(self.robots[rid]) for rid in pair],
                    },
                )
                self._event(
                    collision=pb.Collision(
                        robot_a=pair[0], robot_b=pair[1], resource_a=res_a, resource_b=res_b
                    )
                )
        self._colliding = set(pairs)

    def _describe(self, robot: Robot) -> dict[str, object]:
        """What an operator needs to tell why a robot is where it is (for the collision log)."""
        plan = robot.plan
        return {
            "id": robot.id,
            "resource": robot.resource,
            "motion": pb.MotionState.Name(robot.motion),
            "plan": plan.plan_id if plan else "",
            "next": plan.node_ids[robot.k + 1] if plan and robot.k + 1 < len(plan.node_ids) else "",
            "due": next(
                (st.resource for st in plan.steps if st.enter_ms <= self.t_ms < st.exit_ms), ""
            )
            if plan
            else "",
            "delay_ms": robot.delay_ms,
            "halted": robot.halted,
        }

    # outputs ------------------------------------------------------------------------------
    def counter_values(self) -> dict[str, int]:
        """The judge's counters as a plain dict."""
        return {
            f.name: int(getattr(self.counters, f.name)) for f in self.counters.DESCRIPTOR.fields
        }

    def _event(self, **kind: object) -> None:
        self.seq += 1
        self._out.events.append(pb.Event(seq=self.seq, sim_ms=self.t_ms, **kind))  # type: ignore[arg-type]

    def robot_states(self) -> pb.RobotStates:
        """Every robot's state now."""
        # Built from plain dicts in one constructor call, each robot's resource computed
        # once: the cheapest way to fill the message (it is built every cycle).
        tick, t_ms = self.tick, self.t_ms
        states = []
        for robot in self.robots.values():
            plan, halted = robot.plan, robot.halted
            resource = robot.resource
            states.append(
                {
                    "id": robot.id,
                    "pose": {"x": robot.x, "y": robot.y, "theta": robot.heading},
                    "speed": robot.speed,
                    "mode": robot.mode,
                    "motion": robot.motion,
                    "node": resource,
                    "heading_to": (
                        plan.node_ids[robot.k + 1] if plan is not None and is_lane(resource) else ""
                    ),
                    "carried_rack": robot.carried_rack,
                    "plan_id": plan.plan_id if plan is not None and not halted else "",
                    "plan_step": plan.node_steps[robot.k] if plan else 0,
                    "delay_ms": robot.delay_ms,
                    "seq": tick,
                    "sim_ms": t_ms,
                }
            )
        return pb.RobotStates(seq=tick, sim_ms=t_ms, robots=states)  # type: ignore[arg-type]

    def human_states(self) -> pb.HumanStates:
        """Every worker's state now (never their deviation schedule)."""
        msg = pb.HumanStates(seq=self.tick, sim_ms=self.t_ms)
        for human in self.humans.values():
            msg.humans.append(
                pb.HumanState(
                    id=human.id,
                    pose=pb.Pose2D(x=human.x, y=human.y, theta=human.heading),
                    speed=human.speed,
                    activity=human.activity,  # type: ignore[arg-type]
                    plan_id=human.plan_id,
                    assignment_id=human.assignment.id if human.assignment else "",
                    current_node=human.current_node,
                    next_node=human.next_node,
                    seq=self.tick,
                    sim_ms=self.t_ms,
                )
            )
        return msg

    def snapshot(self) -> pb.WorldSnapshot:
        """The whole world now, for late joiners.

        The racks are kept between snapshots and only those that moved since the last one are
        written again: building all 16,000 took the simulator 40 ms, under its lock, and on
        the large map some rack moves between two of the gateway's polls (every 2 s), so a
        cache of the whole list was rebuilt nearly every time (13 % of the simulator's busy
        time at 800 robots)."""
        if self._racks is None:
            carriers = {r.carried_rack: r.id for r in self.robots.values() if r.carried_rack}
            racks = [
                pb.RackState(
                    id=rack_id, node=node, carried_by=carriers.get(rack_id, "") if not node else ""
                )
                for rack_id, node in sorted(self.rack_node.items())
            ]
            self._racks = pb.WorldSnapshot(racks=racks)
            self._rack_index = {rack.id: i for i, rack in enumerate(racks)}
            self._racks_moved.clear()
        elif self._racks_moved:
            carriers = {r.carried_rack: r.id for r in self.robots.values() if r.carried_rack}
            entries = self._racks.racks
            for rack_id in self._racks_moved:
                entry, node = entries[self._rack_index[rack_id]], self.rack_node[rack_id]
                entry.node = node
                entry.carried_by = carriers.get(rack_id, "") if not node else ""
            self._racks_moved.clear()
        assignments = [
            pb.HumanAssignment(
                id=h.assignment.id,
                human_id=h.id,
                kind=h.assignment.kind,  # type: ignore[arg-type]
                target=h.assignment.target,
                dwell_s=h.assignment.dwell_s,
            )
            for h in self.humans.values()
            if h.assignment is not None
        ]
        snapshot = pb.WorldSnapshot(
            assignments=assignments,
            robots=self.robot_states(),
            humans=self.human_states(),
            counters=self.counters,
            sim_ms=self.t_ms,
            tick=self.tick,
            layout_name=self.layout.name,
        )
        # Merging the racks-only message whole is done in C; merging its repeated field, rack
        # by rack, took ten times as long (20 against 2 ms for 16,000).
        snapshot.MergeFrom(self._racks)
        return snapshot

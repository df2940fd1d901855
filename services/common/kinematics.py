"""Robot motion timing shared by the simulator and the planner (pure: no zenoh).

A robot accelerates from rest at ``accel`` up to ``max_speed`` and brakes at ``decel`` to stop
at the next *hold* (a node where it must stand: the start and end of a path, and every node
with an action). Between two holds it drives one trapezoidal (or triangular, when the run is
too short to reach full speed) speed profile, passing the nodes in between without stopping.
:func:`run_times` gives the time at which such a run passes each node; :func:`timed_plan`
turns a node path into a TimedPlan with those times, the way the simulator's robots drive it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

from services.common.layout import Layout, RobotLimits
from services.common.pb.aisle.v1 import aisle_pb2 as pb
from services.common.resources import lane_id


def time_to_cover(d: float, total: float, limits: RobotLimits, vmax: float | None = None) -> float:
    """Seconds to reach arc position ``d`` of a rest-to-rest run of length ``total``."""
    v = limits.max_speed if vmax is None else vmax
    a, b = limits.accel, limits.decel
    if total <= 0 or d <= 0:
        return 0.0
    d = min(d, total)
    d_acc, d_dec = v * v / (2 * a), v * v / (2 * b)
    if d_acc + d_dec > total:  # triangular: peak speed below v
        v = math.sqrt(2 * total * a * b / (a + b))
        if v == 0.0:  # a run below float resolution (a subnormal length): no time at all
            return 0.0
        d_acc, d_dec = v * v / (2 * a), v * v / (2 * b)
    if d <= d_acc:
        return math.sqrt(2 * d / a)
    t_acc = v / a
    if d <= total - d_dec:
        return t_acc + (d - d_acc) / v
    cruise = (total - d_acc - d_dec) / v
    rest = total - d  # distance still to brake: solve rest = v_end^2 / (2b)
    t_dec_total = v / b
    t_left = math.sqrt(2 * rest / b)
    return t_acc + cruise + (t_dec_total - t_left)


def run_times(arc: Sequence[float], limits: RobotLimits, vmax: float | None = None) -> list[float]:
    """Seconds from the start of a rest-to-rest run at which it passes each arc position."""
    total = arc[-1] - arc[0]
    return [time_to_cover(s - arc[0], total, limits, vmax) for s in arc]


def timed_plan(
    layout: Layout,
    nodes: Sequence[str],
    start_ms: int,
    *,
    robot_id: str,
    plan_id: str,
    job_id: str = "",
    actions: dict[int, int] | None = None,
    hold_end_ms: int = 0,
    margin_ms: int = 0,
) -> pb.TimedPlan:
    """A plan driving ``nodes`` from ``start_ms`` as fast as the kinematics allow.

    ``actions`` maps path indices to a StepAction (lift / set down, ``lift_time_s`` each; such
    nodes are holds). The last node is held for ``hold_end_ms``. ``margin_ms`` is added to every
    step's exit (a clearance the planner may want; 0 for exactly the robot's own timing).
    """
    actions = actions or {}
    nodes = list(nodes)
    xy = [(layout.nodes[n].x, layout.nodes[n].y) for n in nodes]
    arc = [0.0]
    for (x0, y0), (x1, y1) in itertools.pairwise(xy):
        arc.append(arc[-1] + math.hypot(x1 - x0, y1 - y0))
    holds = sorted({0, len(nodes) - 1, *actions})
    action_ms = math.ceil(layout.robot.lift_time_s * 1000)
    arrive = [0] * len(nodes)
    depart = [0] * len(nodes)
    t = start_ms
    for h0, h1 in itertools.pairwise(holds):
        arrive[h0] = arrive[h0] if h0 else t
        depart[h0] = arrive[h0] + (action_ms if h0 in actions else 0)
        times = run_times(arc[h0 : h1 + 1], layout.robot)
        for offset, seconds in enumerate(times[1:], start=1):
            i = h0 + offset
            arrive[i] = depart[h0] + math.ceil(seconds * 1000)
            depart[i] = arrive[i]
        t = arrive[h1]
    last = len(nodes) - 1
    if last == 0:
        arrive[0] = start_ms
    depart[last] = arrive[last] + (action_ms if last in actions else 0) + hold_end_ms
    plan = pb.TimedPlan(plan_id=plan_id, robot_id=robot_id, job_id=job_id, created_ms=start_ms)
    for i, node in enumerate(nodes):
        plan.steps.add(
            resource=node,
            enter_ms=arrive[i],
            exit_ms=depart[i] + (margin_ms if i == last or depart[i] > arrive[i] else 0),
            action=actions.get(i, pb.STEP_ACTION_HOLD if i in holds else pb.STEP_ACTION_MOVE),
        )
        if i < last:
            plan.steps.add(
                resource=lane_id(node, nodes[i + 1]),
                enter_ms=depart[i],
                exit_ms=arrive[i + 1] + margin_ms,
                action=pb.STEP_ACTION_MOVE,
            )
    return plan

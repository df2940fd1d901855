"""Human workers walking in continuous 2D (pure: no zenoh).

Walking model (the choices, written down):

* A worker walks towards the next node of their route at a speed drawn uniformly between the
  layout's minimum and maximum walking speed, once per walk (per plan or deviation leg).
* **Sway**: people do not walk straight lines. The reported position is the position on the
  route plus a lateral offset ``A sin(2π f d)`` of the distance walked ``d`` (one sway cycle
  per two steps: ``f = 1 / 1.3 m``), with the amplitude ``A`` drawn per walk in
  [0.03, 0.10] m. It stays well inside the deviation ellipse of HIR (0.25 m).
* A node is *reached* when the worker is within 0.05 m of it on their route (sway aside); they
  then turn towards the next node.
* **Plans** come from the human-aware planner (``hap``) as a node list, or, when the simulator
  plans for its workers itself (``human_plans = "self"``), as the shortest path on the human
  walkable graph. At the last node the worker dwells for the assignment's time; a finished
  dwell is a *human delivery*.
* **Deviations** are part of the scenario, never published: at the scheduled time a walking
  worker leaves the plan for a location nobody else knows (another goal zone, a rack front, a
  corner), walking the shortest human-graph path to it; they may change their mind once for a
  second location; there they linger, then walk back to the nearest node of their plan still
  ahead and carry on.
* **Instructions**: ``STOP`` stops at once; ``RESUME`` goes on with whatever the worker was
  doing; ``WAIT`` drops the plan and waits for one; ``FOLLOW`` adopts the new plan, except
  while deviating towards a location the plan does not lead to: a worker who knows where they
  are going ignores a screen that sends them elsewhere (HIR then sees them deviate again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.common.pb.aisle.v1 import aisle_pb2 as pb

SWAY_WAVELENGTH_M = 1.3
REACHED_M = 0.05


@dataclass(slots=True)
class Assignment:
    """A task for a worker: walk to ``node`` and work there for ``dwell_s``."""

    id: str
    kind: int
    target: str  # the node or rack named by the order of work
    node: str  # the human-graph node to walk to
    dwell_s: float


@dataclass(slots=True)
class Deviation:
    """A scheduled deviation (scenario only; never on the bus)."""

    at_ms: int
    targets: list[str]
    change_after_ms: int = 0
    linger_ms: int = 5000


@dataclass(slots=True)
class Human:
    """A simulated worker."""

    id: str
    x: float
    y: float
    rng: np.random.Generator
    min_speed: float
    max_speed: float
    heading: float = 0.0
    speed: float = 0.0
    walk_speed: float = 1.0
    activity: int = pb.HUMAN_ACTIVITY_IDLE
    stopped_from: int = pb.HUMAN_ACTIVITY_IDLE
    plan_id: str = ""
    plan_nodes: list[str] = field(default_factory=list)
    plan_index: int = 0  # index of the plan's current node
    route: list[tuple[float, float]] = field(default_factory=list)  # points still to walk
    route_nodes: list[str] = field(default_factory=list)
    base_x: float = 0.0
    base_y: float = 0.0
    walked_m: float = 0.0
    sway_amp: float = 0.05
    assignment: Assignment | None = None
    queue: list[Assignment] = field(default_factory=list)
    dwell_left_ms: int = 0
    deviations: list[Deviation] = field(default_factory=list)
    deviating: bool = False
    deviation_target: str = ""
    deviation: Deviation | None = None
    deviation_started_ms: int = 0
    changed_mind: bool = False
    linger_left_ms: int = 0
    ignored_instructions: int = 0

    def __post_init__(self) -> None:
        self.base_x, self.base_y = self.x, self.y

    # walking -----------------------------------------------------------------------------
    def start_walk(self, points: list[tuple[float, float]], nodes: list[str]) -> None:
        """Walk through ``points`` (the nodes ``nodes``) from where the worker is."""
        self.route = list(points)
        self.route_nodes = list(nodes)
        self.walk_speed = float(self.rng.uniform(self.min_speed, self.max_speed))
        self.sway_amp = float(self.rng.uniform(0.03, 0.10))
        self.activity = pb.HUMAN_ACTIVITY_WALKING

    def walk(self, dt_s: float) -> list[str]:
        """Walk for ``dt_s`` seconds along the route; returns the nodes reached."""
        reached: list[str] = []
        budget = self.walk_speed * dt_s
        while self.route and budget > 0:
            tx, ty = self.route[0]
            dx, dy = tx - self.base_x, ty - self.base_y
            dist = math.hypot(dx, dy)
            if dist > 1e-9:
                self.heading = math.atan2(dy, dx)
            if dist <= budget or dist <= REACHED_M:
                step = min(dist, budget)
                self.base_x, self.base_y = tx, ty
                self.walked_m += step
                budget -= step
                self.route.pop(0)
                reached.append(self.route_nodes.pop(0))
            else:
                self.base_x += dx / dist * budget
                self.base_y += dy / dist * budget
                self.walked_m += budget
                budget = 0.0
        moved = self.walk_speed * dt_s - budget
        self.speed = moved / dt_s if dt_s > 0 else 0.0
        offset = self.sway_amp * math.sin(2 * math.pi * self.walked_m / SWAY_WAVELENGTH_M)
        self.x = self.base_x - math.sin(self.heading) * offset
        self.y = self.base_y + math.cos(self.heading) * offset
        return reached

    def stand(self) -> None:
        """Stand still where the worker is (sway settles)."""
        self.speed = 0.0
        self.x, self.y = self.base_x, self.base_y

    # plans ---------------------------------------------------------------------------------
    @property
    def current_node(self) -> str:
        """The plan's current node (HIR's "current node"), or empty without a plan."""
        return self.plan_nodes[self.plan_index] if self.plan_nodes else ""

    @property
    def next_node(self) -> str:
        """The plan's next node, or empty at the end of the plan."""
        if self.plan_nodes and self.plan_index + 1 < len(self.plan_nodes):
            return self.plan_nodes[self.plan_index + 1]
        return ""

"""Scenarios: what happens in a simulated run (pure: no zenoh). Format in docs/scenario-format.md.

A scenario names the layout, the robot fleet and its start nodes, the order arrivals, the
human workers with their assignment lists, and the deviation schedule, plus the seed of the
run's random draws (walking speeds, sway). The deviation schedule is known only to the
simulator: it is never published.

:func:`generate_scenario` makes a scenario from a seed; :func:`generate_job_sets` makes N
different scenarios (unique job sets) from one base seed, as the paper's ten 750 s runs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.common.errors import AisleError
from services.common.layout import Layout, load_layout

FORMAT = "aisle-scenario/1"


class ScenarioError(AisleError, ValueError):
    """An invalid scenario; the message names the offending item."""


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """A robot of the fleet and the node it starts on."""

    id: str
    node: str


@dataclass(frozen=True, slots=True)
class OrderSpec:
    """An order arriving at ``at_s``: a rack or a SKU, optionally a station."""

    at_s: float
    id: str
    rack: str = ""
    sku: str = ""
    station: str = ""
    quantity: int = 1


@dataclass(frozen=True, slots=True)
class AssignmentSpec:
    """A task of a worker: ``pick`` or ``maintenance`` at a node or rack, ``dwell_s`` long."""

    id: str
    kind: str
    target: str
    dwell_s: float


@dataclass(frozen=True, slots=True)
class HumanSpec:
    """A worker, where they enter and their assignments in order."""

    id: str
    start: str
    assignments: tuple[AssignmentSpec, ...]


@dataclass(frozen=True, slots=True)
class DeviationSpec:
    """At ``at_s`` the worker leaves the plan for ``targets[0]``; maybe later ``targets[1]``."""

    human: str
    at_s: float
    targets: tuple[str, ...]
    change_after_s: float = 0.0
    linger_s: float = 5.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """Everything that defines a run, apart from the services' own decisions."""

    name: str
    seed: int
    layout: str
    duration_s: float
    robots: tuple[RobotSpec, ...]
    orders: tuple[OrderSpec, ...] = ()
    humans: tuple[HumanSpec, ...] = ()
    deviations: tuple[DeviationSpec, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The JSON-ready form of a scenario."""
    data = asdict(scenario)
    data = {"format": FORMAT, **data}
    return data


def scenario_from_dict(data: dict[str, Any], layout: Layout | None = None) -> Scenario:
    """Parse and (with ``layout``) validate a scenario; raises ScenarioError."""
    if data.get("format") != FORMAT:
        raise ScenarioError(f"format must be {FORMAT!r}, got {data.get('format')!r}")
    try:
        scenario = Scenario(
            name=str(data.get("name", "scenario")),
            seed=int(data["seed"]),
            layout=str(data.get("layout", "default")),
            duration_s=float(data["duration_s"]),
            robots=tuple(RobotSpec(**r) for r in data["robots"]),
            orders=tuple(OrderSpec(**o) for o in data.get("orders", [])),
            humans=tuple(
                HumanSpec(
                    id=h["id"],
                    start=h["start"],
                    assignments=tuple(AssignmentSpec(**a) for a in h.get("assignments", [])),
                )
                for h in data.get("humans", [])
            ),
            deviations=tuple(
                DeviationSpec(**{**d, "targets": tuple(d["targets"])})
                for d in data.get("deviations", [])
            ),
            meta=dict(data.get("meta", {})),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioError(f"invalid scenario: {type(exc).__name__}: {exc}") from exc
    if layout is not None:
        validate_scenario(scenario, layout)
    return scenario


def validate_scenario(scenario: Scenario, layout: Layout) -> None:
    """Check every reference of ``scenario`` against ``layout``; raises ScenarioError."""
    problems: list[str] = []
    if scenario.duration_s <= 0:
        problems.append(f"duration_s must be positive, got {scenario.duration_s}")
    seen_nodes: dict[str, str] = {}
    for robot in scenario.robots:
        if robot.node not in layout.nodes:
            problems.append(f"robot {robot.id!r}: unknown start node {robot.node!r}")
        elif robot.node in seen_nodes:
            problems.append(
                f"robot {robot.id!r}: start node {robot.node!r} already holds "
                f"robot {seen_nodes[robot.node]!r}"
            )
        seen_nodes[robot.node] = robot.id
    if len({r.id for r in scenario.robots}) != len(scenario.robots):
        problems.append("robot ids are not unique")
    for order in scenario.orders:
        if bool(order.rack) == bool(order.sku):
            problems.append(f"order {order.id!r}: give exactly one of rack or sku")
        if order.rack and order.rack not in layout.racks:
            problems.append(f"order {order.id!r}: unknown rack {order.rack!r}")
        if order.sku and order.sku not in layout.sku_index():
            problems.append(f"order {order.id!r}: unknown sku {order.sku!r}")
        if order.station and order.station not in layout.stations:
            problems.append(f"order {order.id!r}: unknown station {order.station!r}")
    human_nodes = set(layout.human_nodes)
    human_ids = {h.id for h in scenario.humans}
    for human in scenario.humans:
        if human.start not in human_nodes:
            problems.append(f"human {human.id!r}: start {human.start!r} is not a human-graph node")
        for a in human.assignments:
            if a.kind not in ("pick", "maintenance"):
                problems.append(f"assignment {a.id!r}: kind must be pick or maintenance")
            if a.target not in human_nodes and a.target not in layout.racks:
                problems.append(f"assignment {a.id!r}: unknown target {a.target!r}")
            if a.dwell_s < 0:
                problems.append(f"assignment {a.id!r}: dwell_s must be >= 0")
    for d in scenario.deviations:
        if d.human not in human_ids:
            problems.append(f"deviation at {d.at_s}s: unknown human {d.human!r}")
        if not 1 <= len(d.targets) <= 2:
            problems.append(f"deviation at {d.at_s}s: give one or two targets")
        for t in d.targets:
            if t not in human_nodes:
                problems.append(f"deviation at {d.at_s}s: target {t!r} is not a human-graph node")
    if problems:
        raise ScenarioError("; ".join(problems[:10]))


def load_scenario(path: str | Path) -> tuple[Scenario, Layout]:
    """Load a scenario file and its layout; both validated."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ScenarioError(f"{path}: {exc}") from exc
    layout = load_layout(data.get("layout", "default"))
    return scenario_from_dict(data, layout), layout


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` as JSON."""
    path = Path(path)
    path.write_text(json.dumps(scenario_to_dict(scenario), indent=1) + "\n")
    return path


def rack_front(layout: Layout, rack_id: str) -> str:
    """The human-graph node nearest to a rack: where a worker picks from it."""
    node = layout.nodes[layout.racks[rack_id].node]
    return layout.nearest_node(node.x, node.y, graph="human")


def generate_scenario(
    layout: Layout,
    seed: int,
    *,
    robots: int = 20,
    humans: int = 1,
    duration_s: float = 750.0,
    order_interval_s: float = 6.0,
    assignments_per_human: int = 30,
    deviation_interval_s: float = 60.0,
    layout_ref: str = "default",
    name: str | None = None,
) -> Scenario:
    """A reproducible scenario drawn from ``seed``.

    Robots start on chargers; orders arrive as a Poisson stream (mean interval
    ``order_interval_s``) for random racks; each worker gets a list of pick (rack fronts) and
    maintenance (human goal zones) assignments with 10-30 s dwell times, and deviations at
    exponential intervals (mean ``deviation_interval_s``) towards a goal zone, rack front or
    corner, a third of them with a change of mind.
    """
    if robots > len(layout.chargers):
        raise ScenarioError(f"{robots} robots but only {len(layout.chargers)} chargers")
    rng = np.random.default_rng(seed)
    robot_specs = tuple(
        RobotSpec(id=f"r{i + 1:03d}", node=node)
        for i, node in enumerate(sorted(layout.chargers)[:robots])
    )
    rack_ids = sorted(layout.racks)
    orders: list[OrderSpec] = []
    t = float(rng.exponential(order_interval_s / 2))
    while t < duration_s:
        orders.append(
            OrderSpec(
                at_s=round(t, 3),
                id=f"o{seed}-{len(orders) + 1:04d}",
                rack=str(rng.choice(rack_ids)),
            )
        )
        t += float(rng.exponential(order_interval_s))
    goals = list(layout.human_goals)
    entries = list(layout.entries) or [layout.human_nodes[0]]
    human_nodes = sorted(layout.human_nodes)
    human_specs = []
    deviations: list[DeviationSpec] = []
    for h in range(humans):
        hid = f"h{h + 1}"
        assignments = []
        for a in range(assignments_per_human):
            if rng.random() < 0.7:
                target, kind = str(rng.choice(rack_ids)), "pick"
            else:
                target, kind = str(rng.choice(goals)), "maintenance"
            dwell = round(float(rng.uniform(10.0, 30.0)), 1)
            assignments.append(
                AssignmentSpec(id=f"{hid}-a{a + 1:03d}", kind=kind, target=target, dwell_s=dwell)
            )
        human_specs.append(
            HumanSpec(id=hid, start=entries[h % len(entries)], assignments=tuple(assignments))
        )
        t = float(rng.uniform(10.0, deviation_interval_s))
        while t < duration_s - 30:
            pool = goals + [str(rng.choice(human_nodes)) for _ in range(2)]
            first = str(rng.choice(pool))
            if rng.random() < 1 / 3:
                second = str(rng.choice([g for g in pool if g != first] or pool))
                targets: tuple[str, ...] = (first, second)
                change = round(float(rng.uniform(3.0, 8.0)), 1)
            else:
                targets, change = (first,), 0.0
            deviations.append(
                DeviationSpec(
                    human=hid,
                    at_s=round(t, 1),
                    targets=targets,
                    change_after_s=change,
                    linger_s=round(float(rng.uniform(2.0, 8.0)), 1),
                )
            )
            t += float(rng.exponential(deviation_interval_s)) + 20.0
    return Scenario(
        name=name or f"generated-s{seed}-r{robots}-h{humans}",
        seed=seed,
        layout=layout_ref,
        duration_s=duration_s,
        robots=robot_specs,
        orders=tuple(orders),
        humans=tuple(human_specs),
        deviations=tuple(sorted(deviations, key=lambda d: (d.at_s, d.human))),
        meta={"generator": "aisle generate_scenario", "robots": robots, "humans": humans},
    )


def generate_job_sets(layout: Layout, base_seed: int, count: int, **kwargs: Any) -> list[Scenario]:
    """``count`` scenarios with unique job sets: seeds ``base_seed*1000 + i``."""
    return [generate_scenario(layout, base_seed * 1000 + i, **kwargs) for i in range(count)]

"""A tiny hand-built layout for precise simulator tests.

Robot corridor ``a0 .. a9`` along y = 0 (1 m apart): ``a0`` and ``a1`` are chargers, ``a5`` a
storage node holding rack ``R1``, ``a9`` station ``S1`` (2 s picks). A side lane ``a3 - b3``
(y = 1) gives a second way onto ``a3``; ``c7`` (reached from ``a6``) lies 0.6 m from ``a7``,
closer than the robot footprint, so the two conflict. Human walkway ``h0 .. h9`` along
y = ``human_y``.
"""

from __future__ import annotations

from services.common.layout import (
    HumanLimits,
    Lane,
    Layout,
    Node,
    NodeKind,
    Rack,
    RobotLimits,
    SafetyRadii,
    Station,
)
from services.sim.scenario import DeviationSpec, HumanSpec, RobotSpec, Scenario


def corridor(human_y: float = 4.0, pick_time_s: float = 2.0) -> Layout:
    """The corridor layout (not validated: it is deliberately minimal)."""
    nodes: dict[str, Node] = {}
    kinds = {0: NodeKind.CHARGER, 1: NodeKind.CHARGER, 5: NodeKind.STORAGE, 9: NodeKind.STATION}
    for i in range(10):
        nodes[f"a{i}"] = Node(f"a{i}", float(i), 0.0, kinds.get(i, NodeKind.ROAD))
        nodes[f"h{i}"] = Node(f"h{i}", float(i), human_y, NodeKind.ROAD)
    nodes["b3"] = Node("b3", 3.0, 1.0, NodeKind.ROAD)
    nodes["c7"] = Node("c7", 7.0, -0.6, NodeKind.ROAD)  # closer to a7 than the footprint
    lanes = (
        *tuple(Lane(f"a{i}", f"a{i + 1}") for i in range(9)),
        Lane("a3", "b3"),
        Lane("a6", "c7"),
    )
    return Layout(
        name="corridor",
        nodes=nodes,
        lanes=lanes,
        racks={"R1": Rack("R1", "a5", ("SKU-1",))},
        stations={"S1": Station("S1", "a9", (), pick_time_s)},
        chargers=("a0", "a1"),
        entries=(),
        human_nodes=tuple(f"h{i}" for i in range(10)),
        human_edges=tuple((f"h{i}", f"h{i + 1}") for i in range(9)),
        human_goals=("h0", "h9"),
        safety=SafetyRadii(1.0, 2.0, 3.0),
        robot=RobotLimits(),
        human=HumanLimits(0.8, 1.4),
    )


def scenario(
    robots: dict[str, str] | None = None,
    humans: tuple[HumanSpec, ...] = (),
    deviations: tuple[DeviationSpec, ...] = (),
    seed: int = 1,
) -> Scenario:
    """A scenario on the corridor: robots by id -> start node."""
    robots = robots if robots is not None else {"r1": "a0"}
    return Scenario(
        name="corridor-test",
        seed=seed,
        layout="corridor",
        duration_s=600,
        robots=tuple(RobotSpec(rid, node) for rid, node in robots.items()),
        humans=humans,
        deviations=deviations,
    )

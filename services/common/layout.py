"""The warehouse layout: nodes, robot lanes, racks, stations, chargers and the human graph.

A :class:`Layout` is an immutable description of one warehouse floor, in metres:

* **nodes** (:class:`Node`) of a kind (:class:`NodeKind`): ``road``, ``storage`` (a rack may
  stand there; unloaded robots drive under racks), ``station``, ``queue``, ``charger``,
  ``entry`` (where human workers come in);
* **lanes** (:class:`Lane`): undirected robot edges; the robot graph spans every node;
* **racks** (:class:`Rack`) on storage nodes, with the SKUs they hold;
* **stations** (:class:`Station`) with their queue chains;
* the **human graph**: a subset of the nodes (aisles and open areas, never under racks or
  through stations) with its own edges, plus the auxiliary human goal nodes;
* safety radii and robot / human kinematic limits.

The module is pure (no zenoh): it loads and saves the ``aisle-layout/1`` JSON format
(``docs/layout-format.md``), validates layouts (:func:`validate` raises :class:`LayoutError`
naming the offending item) and generates the shipped default layout (:func:`default_layout`).
``python -m services.common.layout --write-default`` rewrites ``layouts/default.json``;
``python -m services.common.layout FILE`` validates a file and prints its counts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from services.common.errors import AisleError

if TYPE_CHECKING:
    import networkx as nx

FORMAT = "aisle-layout/1"
"""The value of the ``format`` field of every layout file this module reads and writes."""

LAYOUT_DIR = Path(__file__).resolve().with_name("layouts")
"""Folder of the shipped layouts; :func:`load_layout` resolves bare names here."""

DEFAULT_LAYOUT_PATH = LAYOUT_DIR / "default.json"
"""The shipped default layout, written from :func:`default_layout`."""

DEFAULT_PICK_TIME_S = 10.0
"""Pick time of the stations the generators create, in seconds."""

_ID = re.compile(r"[A-Za-z0-9_.\-]+")
_MAX_REPORTED = 20


class LayoutError(AisleError, ValueError):
    """An invalid layout or layout file; the message names the offending item."""


class NodeKind(StrEnum):
    """What a node is used for."""

    ROAD = "road"
    STORAGE = "storage"
    STATION = "station"
    QUEUE = "queue"
    CHARGER = "charger"
    ENTRY = "entry"


_KINDS = frozenset(k.value for k in NodeKind)
_HUMAN_KINDS = frozenset({NodeKind.ROAD.value, NodeKind.ENTRY.value})


@dataclass(frozen=True, slots=True)
class Node:
    """A node of the floor graph; ``x`` and ``y`` in metres."""

    id: str
    x: float
    y: float
    kind: NodeKind


@dataclass(frozen=True, slots=True)
class Lane:
    """An undirected robot lane between nodes ``a`` and ``b``; its length is their distance."""

    a: str
    b: str


@dataclass(frozen=True, slots=True)
class Rack:
    """A rack, the storage node it starts on and the SKUs it holds."""

    id: str
    node: str
    skus: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Station:
    """A picking station on node ``node`` (kind ``station``).

    ``queue`` lists its queue nodes (kind ``queue``) from the queue entry to the node just before
    the station; consecutive queue nodes are joined by lanes and the last one is adjacent to the
    station node. An empty queue is allowed. ``pick_time_s`` is the time a pick takes.
    """

    id: str
    node: str
    queue: tuple[str, ...]
    pick_time_s: float


@dataclass(frozen=True, slots=True)
class SafetyRadii:
    """Safety regions around a human, in metres (region1 < region2 < region3).

    Region 1: the robot stops. Region 2: never planned into. Region 3: the robot slows down.
    """

    region1: float = 1.0
    region2: float = 2.0
    region3: float = 3.0


@dataclass(frozen=True, slots=True)
class RobotLimits:
    """Robot kinematics (RAWSim-O values): m/s, m/s², seconds, metres."""

    max_speed: float = 1.5
    accel: float = 0.5
    decel: float = 0.5
    lift_time_s: float = 3.0
    radius: float = 0.35


@dataclass(frozen=True, slots=True)
class HumanLimits:
    """Walking speed range of human workers, in m/s."""

    min_speed: float = 0.8
    max_speed: float = 1.4


@dataclass(frozen=True)
class Layout:
    """A warehouse layout. Build it, then call :func:`validate` (the loaders do).

    The dict and tuple fields must not be mutated: the helpers below cache derived data
    (adjacency, positions, indices) on first use.
    """

    name: str
    nodes: dict[str, Node]
    lanes: tuple[Lane, ...]
    racks: dict[str, Rack]
    stations: dict[str, Station]
    chargers: tuple[str, ...]
    entries: tuple[str, ...]
    human_nodes: tuple[str, ...]
    human_edges: tuple[tuple[str, str], ...]
    human_goals: tuple[str, ...]
    safety: SafetyRadii = field(default_factory=SafetyRadii)
    robot: RobotLimits = field(default_factory=RobotLimits)
    human: HumanLimits = field(default_factory=HumanLimits)

    @cached_property
    def node_index(self) -> dict[str, int]:
        """Row of each node in :meth:`positions` (the order of ``nodes``); do not mutate."""
        return {node_id: i for i, node_id in enumerate(self.nodes)}

    @cached_property
    def _node_ids(self) -> tuple[str, ...]:
        return tuple(self.nodes)

    @cached_property
    def _positions(self) -> np.ndarray:
        pos = np.array([(n.x, n.y) for n in self.nodes.values()], dtype=float).reshape(-1, 2)
        pos.flags.writeable = False
        return pos

    @cached_property
    def _adjacency(self) -> dict[str, tuple[str, ...]]:
        return _adjacency(self.nodes, ((lane.a, lane.b) for lane in self.lanes))

    @cached_property
    def _human_adjacency(self) -> dict[str, tuple[str, ...]]:
        return _adjacency(self.human_nodes, self.human_edges)

    @cached_property
    def _lane_lengths(self) -> dict[tuple[str, str], float]:
        lengths: dict[tuple[str, str], float] = {}
        for lane in self.lanes:
            length = self._distance(lane.a, lane.b)
            lengths[lane.a, lane.b] = length
            lengths[lane.b, lane.a] = length
        return lengths

    @cached_property
    def _human_positions(self) -> np.ndarray:
        rows = np.array([self.node_index[n] for n in self.human_nodes], dtype=np.intp)
        return self._positions[rows]

    @cached_property
    def _sku_index(self) -> dict[str, tuple[str, ...]]:
        index: dict[str, list[str]] = {}
        for rack in self.racks.values():
            for sku in rack.skus:
                index.setdefault(sku, []).append(rack.id)
        return {sku: tuple(index[sku]) for sku in sorted(index)}

    def _distance(self, a: str, b: str) -> float:
        na, nb = self.nodes[a], self.nodes[b]
        return math.hypot(na.x - nb.x, na.y - nb.y)

    def positions(self) -> np.ndarray:
        """Read-only ``(N, 2)`` array of node coordinates, rows ordered by :attr:`node_index`."""
        return self._positions

    def neighbors(self, node_id: str) -> tuple[str, ...]:
        """Nodes joined to ``node_id`` by a robot lane (precomputed; KeyError if unknown)."""
        return self._adjacency[node_id]

    def human_neighbors(self, node_id: str) -> tuple[str, ...]:
        """Nodes joined to ``node_id`` by a human edge (precomputed; KeyError if not human)."""
        return self._human_adjacency[node_id]

    def lane_length(self, a: str, b: str) -> float:
        """Length in metres of the lane between ``a`` and ``b`` (KeyError if there is none)."""
        return self._lane_lengths[a, b]

    def sku_index(self) -> dict[str, tuple[str, ...]]:
        """Map each SKU to the ids of the racks holding it (shared cache; do not mutate)."""
        return self._sku_index

    def robot_graph(self) -> nx.Graph:
        """A new networkx graph of all nodes and lanes.

        Nodes carry ``x``, ``y`` and ``kind``; edges carry ``length`` in metres. The caller owns
        the graph and may modify it.
        """
        import networkx as nx  # only here: the services never need it, and it is slow to import

        graph = nx.Graph()
        graph.add_nodes_from(
            (n.id, {"x": n.x, "y": n.y, "kind": n.kind}) for n in self.nodes.values()
        )
        graph.add_edges_from(
            (lane.a, lane.b, {"length": self._lane_lengths[lane.a, lane.b]}) for lane in self.lanes
        )
        return graph

    def human_graph(self) -> nx.Graph:
        """A new networkx graph of the human walkable nodes and edges (``length`` in metres)."""
        import networkx as nx  # see robot_graph

        graph = nx.Graph()
        for node_id in self.human_nodes:
            n = self.nodes[node_id]
            graph.add_node(node_id, x=n.x, y=n.y, kind=n.kind)
        graph.add_edges_from((a, b, {"length": self._distance(a, b)}) for a, b in self.human_edges)
        return graph

    def nearest_node(self, x: float, y: float, graph: Literal["robot", "human"] = "robot") -> str:
        """Id of the node of ``graph`` closest to ``(x, y)``; ties go to the earlier node."""
        if graph == "robot":
            pos, ids = self._positions, self._node_ids
        elif graph == "human":
            pos, ids = self._human_positions, self.human_nodes
        else:
            raise ValueError(f"graph must be 'robot' or 'human', not {graph!r}")
        if len(ids) == 0:
            raise LayoutError(f"layout {self.name!r}: the {graph} graph has no nodes")
        return ids[int(np.argmin((pos[:, 0] - x) ** 2 + (pos[:, 1] - y) ** 2))]

    def summary(self) -> dict[str, int]:
        """Counts of the main elements, for logs and reports."""
        return {
            "nodes": len(self.nodes),
            "lanes": len(self.lanes),
            "racks": len(self.racks),
            "stations": len(self.stations),
            "queue_nodes": sum(len(s.queue) for s in self.stations.values()),
            "chargers": len(self.chargers),
            "entries": len(self.entries),
            "human_nodes": len(self.human_nodes),
            "human_edges": len(self.human_edges),
            "human_goals": len(self.human_goals),
            "skus": len(self._sku_index),
        }


def _adjacency(
    nodes: Iterable[str], edges: Iterable[tuple[str, str]]
) -> dict[str, tuple[str, ...]]:
    adj: dict[str, list[str]] = {n: [] for n in nodes}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    return {n: tuple(nbrs) for n, nbrs in adj.items()}


# --------------------------------------------------------------------------- validation


def validate(layout: Layout) -> None:
    """Check every rule of ``docs/layout-format.md``; raise :class:`LayoutError` listing problems.

    Structural checks (ids, references, kinds, values) run first; the graph checks
    (connectivity, queue chains) only run on a structurally sound layout.
    """
    problems = _structure_problems(layout)
    if not problems:
        problems = _graph_problems(layout)
    if problems:
        shown = problems[:_MAX_REPORTED]
        if len(problems) > _MAX_REPORTED:
            shown.append(f"... and {len(problems) - _MAX_REPORTED} more problems")
        raise LayoutError("\n".join(shown))


def _bad_id(value: object) -> bool:
    return not isinstance(value, str) or _ID.fullmatch(value) is None


def _structure_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    if not isinstance(layout.name, str) or not layout.name:
        p.append("layout name must be a non-empty string")
    p += _node_problems(layout)
    p += _lane_problems(layout)
    p += _rack_problems(layout)
    p += _station_problems(layout)
    p += _listed_kind_problems(layout.nodes, layout.chargers, "charger", NodeKind.CHARGER)
    p += _listed_kind_problems(layout.nodes, layout.entries, "entry", NodeKind.ENTRY)
    p += _human_problems(layout)
    p += _limit_problems(layout)
    return p


def _node_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    seen_at: dict[tuple[float, float], str] = {}
    for key, node in layout.nodes.items():
        if node.id != key:
            p.append(f"node {key!r}: its id field is {node.id!r}")
        if _bad_id(key):
            p.append(f"node {key!r}: ids may only hold letters, digits, '_', '-' and '.'")
        if node.kind not in _KINDS:
            p.append(f"node {key!r}: unknown kind {node.kind!r}")
        if not (_finite(node.x) and _finite(node.y)):
            p.append(f"node {key!r}: coordinates ({node.x!r}, {node.y!r}) are not finite numbers")
            continue
        other = seen_at.setdefault((node.x, node.y), key)
        if other != key:
            p.append(f"nodes {other!r} and {key!r} share position ({node.x}, {node.y})")
    return p


def _lane_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    seen: set[frozenset[str]] = set()
    for lane in layout.lanes:
        where = f"lane {lane.a!r}->{lane.b!r}"
        unknown = [n for n in (lane.a, lane.b) if n not in layout.nodes]
        if unknown:
            p.append(f"{where}: unknown node {unknown[0]!r}")
            continue
        if lane.a == lane.b:
            p.append(f"{where}: a lane must join two different nodes")
            continue
        pair = frozenset((lane.a, lane.b))
        if pair in seen:
            p.append(f"{where}: duplicate lane")
        seen.add(pair)
    return p


def _rack_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    on_node: dict[str, str] = {}
    for key, rack in layout.racks.items():
        where = f"rack {key!r}"
        if rack.id != key:
            p.append(f"{where}: its id field is {rack.id!r}")
        if _bad_id(key):
            p.append(f"{where}: ids may only hold letters, digits, '_', '-' and '.'")
        bad = [s for s in rack.skus if _bad_id(s)]
        if bad:
            p.append(f"{where}: invalid SKU id {bad[0]!r}")
        if len(set(rack.skus)) != len(rack.skus):
            p.append(f"{where}: lists an SKU twice")
        node = layout.nodes.get(rack.node)
        if node is None:
            p.append(f"{where}: unknown node {rack.node!r}")
            continue
        if node.kind != NodeKind.STORAGE:
            p.append(
                f"{where} sits on node {rack.node!r} of kind {str(node.kind)!r}; "
                "racks must start on 'storage' nodes"
            )
        other = on_node.setdefault(rack.node, key)
        if other != key:
            p.append(f"racks {other!r} and {key!r} both start on node {rack.node!r}")
    return p


def _station_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    station_of: dict[str, str] = {}
    queue_of: dict[str, str] = {}
    for key, st in layout.stations.items():
        where = f"station {key!r}"
        if st.id != key:
            p.append(f"{where}: its id field is {st.id!r}")
        if _bad_id(key):
            p.append(f"{where}: ids may only hold letters, digits, '_', '-' and '.'")
        p += _kind_problem(layout.nodes, st.node, f"{where}: node", NodeKind.STATION)
        other = station_of.setdefault(st.node, key)
        if other != key:
            p.append(f"stations {other!r} and {key!r} share node {st.node!r}")
        if len(set(st.queue)) != len(st.queue):
            dup = next(q for q in st.queue if st.queue.count(q) > 1)
            p.append(f"{where}: queue node {dup!r} appears twice")
        for q in dict.fromkeys(st.queue):
            p += _kind_problem(layout.nodes, q, f"{where}: queue node", NodeKind.QUEUE)
            other = queue_of.setdefault(q, key)
            if other != key:
                p.append(f"queue node {q!r} is in the queues of stations {other!r} and {key!r}")
        if not (_finite(st.pick_time_s) and st.pick_time_s > 0):
            p.append(f"{where}: pick_time_s must be a positive number, got {st.pick_time_s!r}")
    for node in layout.nodes.values():
        if node.kind == NodeKind.STATION and node.id not in station_of:
            p.append(f"node {node.id!r} has kind 'station' but no station uses it")
        if node.kind == NodeKind.QUEUE and node.id not in queue_of:
            p.append(f"node {node.id!r} has kind 'queue' but is in no station queue")
    return p


def _kind_problem(nodes: Mapping[str, Node], node_id: str, what: str, kind: NodeKind) -> list[str]:
    node = nodes.get(node_id)
    if node is None:
        return [f"{what} {node_id!r} is unknown"]
    if node.kind != kind:
        return [f"{what} {node_id!r} has kind {str(node.kind)!r}, expected {kind.value!r}"]
    return []


def _listed_kind_problems(
    nodes: Mapping[str, Node], listed: Sequence[str], what: str, kind: NodeKind
) -> list[str]:
    p: list[str] = []
    for node_id in listed:
        p += _kind_problem(nodes, node_id, what, kind)
    if len(set(listed)) != len(listed):
        dup = next(n for n in listed if listed.count(n) > 1)
        p.append(f"{what} {dup!r} is listed twice")
    listed_set = set(listed)
    for node in nodes.values():
        if node.kind == kind and node.id not in listed_set:
            p.append(f"node {node.id!r} has kind {kind.value!r} but is not listed as a {what}")
    return p


def _human_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    human = set(layout.human_nodes)
    if len(human) != len(layout.human_nodes):
        dup = next(n for n in layout.human_nodes if layout.human_nodes.count(n) > 1)
        p.append(f"human node {dup!r} is listed twice")
    for node_id in layout.human_nodes:
        node = layout.nodes.get(node_id)
        if node is None:
            p.append(f"human node {node_id!r} is unknown")
        elif node.kind not in _HUMAN_KINDS:
            p.append(
                f"human node {node_id!r} has kind {str(node.kind)!r}; "
                "humans walk only on 'road' and 'entry' nodes"
            )
    seen: set[frozenset[str]] = set()
    for a, b in layout.human_edges:
        where = f"human edge {a!r}->{b!r}"
        missing = [n for n in (a, b) if n not in human]
        if missing:
            p.append(f"{where}: node {missing[0]!r} is not a human node")
            continue
        if a == b:
            p.append(f"{where}: an edge must join two different nodes")
            continue
        pair = frozenset((a, b))
        if pair in seen:
            p.append(f"{where}: duplicate human edge")
        seen.add(pair)
    for goal in layout.human_goals:
        if goal not in human:
            p.append(f"human goal {goal!r} is not in the human graph")
    if len(set(layout.human_goals)) != len(layout.human_goals):
        p.append("a human goal is listed twice")
    for entry in layout.entries:
        if entry not in human:
            p.append(f"entry {entry!r} is not in the human graph")
    return p


def _limit_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    s = layout.safety
    radii = (s.region1, s.region2, s.region3)
    if not all(_finite(r) and r > 0 for r in radii):
        p.append(f"safety: radii must be positive numbers, got {radii}")
    elif not s.region1 < s.region2 < s.region3:
        p.append(f"safety: radii must grow, region1 < region2 < region3, got {radii}")
    r = layout.robot
    for name in ("max_speed", "accel", "decel", "radius"):
        value = getattr(r, name)
        if not (_finite(value) and value > 0):
            p.append(f"robot.{name} must be a positive number, got {value!r}")
    if not (_finite(r.lift_time_s) and r.lift_time_s >= 0):
        p.append(f"robot.lift_time_s must be a non-negative number, got {r.lift_time_s!r}")
    h = layout.human
    for name in ("min_speed", "max_speed"):
        value = getattr(h, name)
        if not (_finite(value) and value > 0):
            p.append(f"human.{name} must be a positive number, got {value!r}")
    if _finite(h.min_speed) and _finite(h.max_speed) and h.min_speed > h.max_speed:
        p.append(f"human.min_speed {h.min_speed} exceeds human.max_speed {h.max_speed}")
    return p


def _graph_problems(layout: Layout) -> list[str]:
    p: list[str] = []
    comps = _components(layout.nodes, layout._adjacency)
    if len(comps) > 1:
        p.append(
            f"robot graph is disconnected: {len(comps)} components; "
            f"node {comps[0][0]!r} cannot reach node {comps[1][0]!r}"
        )
    adj = layout._adjacency
    for st in layout.stations.values():
        for a, b in pairwise(st.queue):
            if b not in adj[a]:
                p.append(
                    f"station {st.id!r}: queue nodes {a!r} and {b!r} are not joined by a lane; "
                    "the queue must be a chain from its entry to the station"
                )
        if st.queue and st.node not in adj[st.queue[-1]]:
            p.append(
                f"station {st.id!r}: last queue node {st.queue[-1]!r} is not adjacent to "
                f"station node {st.node!r}"
            )
    comps = _components(layout.human_nodes, layout._human_adjacency)
    if len(comps) > 1:
        p.append(
            f"human graph is disconnected: {len(comps)} components; "
            f"node {comps[0][0]!r} cannot reach node {comps[1][0]!r}"
        )
    return p


def _components(nodes: Iterable[str], adj: Mapping[str, Sequence[str]]) -> list[list[str]]:
    """Connected components, each listed from its first node in ``nodes`` order."""
    seen: set[str] = set()
    comps: list[list[str]] = []
    for start in nodes:
        if start in seen:
            continue
        seen.add(start)
        comp = [start]
        stack = [start]
        while stack:
            for nxt in adj[stack.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    comp.append(nxt)
                    stack.append(nxt)
        comps.append(comp)
    return comps


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


# --------------------------------------------------------------------------- JSON


def layout_to_dict(layout: Layout) -> dict[str, Any]:
    """The ``aisle-layout/1`` JSON object of ``layout`` (plain lists, dicts, str and float)."""
    return {
        "format": FORMAT,
        "name": layout.name,
        "safety": _fields(layout.safety),
        "robot": _fields(layout.robot),
        "human": _fields(layout.human),
        "nodes": [
            {"id": n.id, "x": float(n.x), "y": float(n.y), "kind": str(n.kind)}
            for n in layout.nodes.values()
        ],
        "lanes": [[lane.a, lane.b] for lane in layout.lanes],
        "racks": [
            {"id": r.id, "node": r.node, "skus": list(r.skus)} for r in layout.racks.values()
        ],
        "stations": [
            {
                "id": s.id,
                "node": s.node,
                "queue": list(s.queue),
                "pick_time_s": float(s.pick_time_s),
            }
            for s in layout.stations.values()
        ],
        "chargers": list(layout.chargers),
        "entries": list(layout.entries),
        "human_nodes": list(layout.human_nodes),
        "human_edges": [[a, b] for a, b in layout.human_edges],
        "human_goals": list(layout.human_goals),
    }


def _fields(obj: SafetyRadii | RobotLimits | HumanLimits) -> dict[str, float]:
    return {f.name: float(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


_TOP_REQUIRED = ("format", "name", "nodes", "lanes")
_TOP_OPTIONAL = (
    "safety",
    "robot",
    "human",
    "racks",
    "stations",
    "chargers",
    "entries",
    "human_nodes",
    "human_edges",
    "human_goals",
)


def layout_from_dict(data: Mapping[str, Any]) -> Layout:
    """Build a layout from its JSON object and :func:`validate` it.

    Raises :class:`LayoutError` naming the field at fault (``nodes[3]: missing field 'kind'``),
    for wrong formats, unknown fields, duplicate ids and every :func:`validate` rule.
    """
    _check_keys(data, "layout", _TOP_REQUIRED, _TOP_OPTIONAL)
    if data["format"] != FORMAT:
        raise LayoutError(f"unsupported format {data['format']!r}; expected {FORMAT!r}")
    nodes: dict[str, Node] = {}
    for i, item in enumerate(_list(data, "nodes")):
        where = f"nodes[{i}]"
        _check_keys(item, where, ("id", "x", "y", "kind"))
        node_id = _str(item["id"], f"{where}.id")
        kind = _str(item["kind"], f"{where}.kind")
        if kind not in _KINDS:
            raise LayoutError(
                f"{where} ({node_id!r}): unknown kind {kind!r}; expected one of "
                + ", ".join(k.value for k in NodeKind)
            )
        if node_id in nodes:
            raise LayoutError(f"{where}: duplicate node id {node_id!r}")
        x, y = _num(item["x"], f"{where}.x"), _num(item["y"], f"{where}.y")
        nodes[node_id] = Node(node_id, x, y, NodeKind(kind))
    lanes = tuple(Lane(*_pair(v, f"lanes[{i}]")) for i, v in enumerate(_list(data, "lanes")))
    racks: dict[str, Rack] = {}
    for i, item in enumerate(_list(data, "racks")):
        where = f"racks[{i}]"
        _check_keys(item, where, ("id", "node", "skus"))
        rack_id = _str(item["id"], f"{where}.id")
        if rack_id in racks:
            raise LayoutError(f"{where}: duplicate rack id {rack_id!r}")
        skus = _str_tuple(item["skus"], f"{where}.skus")
        racks[rack_id] = Rack(rack_id, _str(item["node"], f"{where}.node"), skus)
    stations: dict[str, Station] = {}
    for i, item in enumerate(_list(data, "stations")):
        where = f"stations[{i}]"
        _check_keys(item, where, ("id", "node", "queue", "pick_time_s"))
        st_id = _str(item["id"], f"{where}.id")
        if st_id in stations:
            raise LayoutError(f"{where}: duplicate station id {st_id!r}")
        stations[st_id] = Station(
            st_id,
            _str(item["node"], f"{where}.node"),
            _str_tuple(item["queue"], f"{where}.queue"),
            _num(item["pick_time_s"], f"{where}.pick_time_s"),
        )
    layout = Layout(
        name=_str(data["name"], "name"),
        nodes=nodes,
        lanes=lanes,
        racks=racks,
        stations=stations,
        chargers=_str_tuple(data.get("chargers", []), "chargers"),
        entries=_str_tuple(data.get("entries", []), "entries"),
        human_nodes=_str_tuple(data.get("human_nodes", []), "human_nodes"),
        human_edges=tuple(
            _pair(v, f"human_edges[{i}]") for i, v in enumerate(_list(data, "human_edges"))
        ),
        human_goals=_str_tuple(data.get("human_goals", []), "human_goals"),
        safety=SafetyRadii(**_params(data, "safety", SafetyRadii)),
        robot=RobotLimits(**_params(data, "robot", RobotLimits)),
        human=HumanLimits(**_params(data, "human", HumanLimits)),
    )
    validate(layout)
    return layout


def _check_keys(
    obj: object, where: str, required: Sequence[str], optional: Sequence[str] = ()
) -> None:
    if not isinstance(obj, Mapping):
        raise LayoutError(f"{where}: expected an object, got {type(obj).__name__}")
    for key in required:
        if key not in obj:
            raise LayoutError(f"{where}: missing field {key!r}")
    for key in obj:
        if key not in required and key not in optional:
            allowed = ", ".join((*required, *optional))
            raise LayoutError(f"{where}: unknown field {key!r} (allowed: {allowed})")


def _list(data: Mapping[str, Any], key: str) -> list[Any]:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise LayoutError(f"{key}: expected a list, got {type(value).__name__}")
    return value


def _str(value: object, where: str) -> str:
    if not isinstance(value, str):
        raise LayoutError(f"{where}: expected a string, got {value!r}")
    return value


def _num(value: object, where: str) -> float:
    if not _finite(value):
        raise LayoutError(f"{where}: expected a finite number, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def _str_tuple(value: object, where: str) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise LayoutError(f"{where}: expected a list of strings, got {type(value).__name__}")
    return tuple(_str(v, f"{where}[{i}]") for i, v in enumerate(value))


def _pair(value: object, where: str) -> tuple[str, str]:
    if not isinstance(value, list) or len(value) != 2:
        raise LayoutError(f"{where}: expected a pair of node ids, got {value!r}")
    return _str(value[0], f"{where}[0]"), _str(value[1], f"{where}[1]")


def _params(data: Mapping[str, Any], key: str, cls: type) -> dict[str, float]:
    obj = data.get(key, {})
    _check_keys(obj, key, (), [f.name for f in dataclasses.fields(cls)])
    return {name: _num(value, f"{key}.{name}") for name, value in obj.items()}


def _dumps(data: Mapping[str, Any]) -> str:
    """JSON text with one list element per line (readable, diff friendly)."""
    parts = []
    for key, value in data.items():
        if isinstance(value, list) and value:
            items = ",\n".join("    " + json.dumps(v) for v in value)
            parts.append(f"  {json.dumps(key)}: [\n{items}\n  ]")
        else:
            parts.append(f"  {json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def save_layout(layout: Layout, path: str | Path) -> Path:
    """Validate ``layout`` and write it to ``path`` as ``aisle-layout/1`` JSON; return the path."""
    validate(layout)
    path = Path(path)
    path.write_text(_dumps(layout_to_dict(layout)), encoding="utf-8")
    return path


def load_layout(path_or_name: str | Path) -> Layout:
    """Load and validate a layout file, or a shipped layout by name (``"default"``).

    A bare name without suffix or folder resolves to ``layouts/<name>.json`` when that exists.
    Errors are :class:`LayoutError` prefixed with the file (and line and column for bad JSON).
    """
    path = Path(path_or_name)
    shipped = LAYOUT_DIR / f"{path_or_name}.json"
    bare = isinstance(path_or_name, str) and path.name == path_or_name and not path.suffix
    if bare and shipped.is_file():
        path = shipped
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LayoutError(f"{path}: cannot read layout file: {exc.strerror or exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LayoutError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from exc
    try:
        return layout_from_dict(data)
    except LayoutError as exc:
        raise LayoutError(f"{path}: {exc}") from exc


# --------------------------------------------------------------------------- generators


def random_skus(n_racks: int, *, n_skus: int | None = None, seed: int = 7) -> list[tuple[str, ...]]:
    """Deterministic SKU sets for ``n_racks`` racks: 3–6 distinct SKUs each, sorted.

    ``n_skus`` (default 80 % of ``n_racks``, at most ``n_racks``) SKUs named ``SKU-0042``: rack
    ``i`` holds SKU code ``i mod n_skus``, so every SKU is in some rack, plus 2–5 more codes at a
    random stride; codes are mapped through a random permutation. Vectorised with numpy.
    """
    n = max(1, round(0.8 * n_racks)) if n_skus is None else n_skus
    if n_racks > 0 and not 1 <= n <= n_racks:
        raise ValueError(f"n_skus must be between 1 and n_racks={n_racks}, got {n}")
    rng = np.random.default_rng(seed)
    counts = np.minimum(rng.integers(3, 7, size=n_racks), n)
    steps = rng.integers(1, max(1, (n - 1) // 5) + 1, size=n_racks)
    codes = (np.arange(n_racks)[:, None] + np.arange(6)[None, :] * steps[:, None]) % n
    labels = rng.permutation(n)[codes]
    width = max(4, len(str(n - 1)))
    names = [f"SKU-{c:0{width}d}" for c in range(n)]
    return [
        tuple(sorted(names[c] for c in row[:k]))
        for row, k in zip(labels.tolist(), counts.tolist(), strict=True)
    ]


# Default layout geometry (1 m grid, x east, y north, origin at the south-west corner).
_STATIONS = 5  # picking stations on the west side
_QUEUE = 4  # queue nodes per station
_STATION_ROW0 = 5  # y of the first station row; stations every 2 rows
_AREA_X0, _AREA_Y0 = 6, 2  # south-west corner of the storage area
_BLOCK_W, _BLOCK_H = 9, 2  # storage block size (racks along x, 2 deep)
_BLOCK_COLS, _BLOCK_ROWS = 2, 4
_CROSS_AISLE, _MAIN_AISLE = 1, 2  # widths of the north-south and east-west aisles
_AREA_W = _BLOCK_COLS * (_BLOCK_W + _CROSS_AISLE) + _CROSS_AISLE  # 21
_AREA_H = _BLOCK_ROWS * (_BLOCK_H + _MAIN_AISLE) + _MAIN_AISLE  # 18


def _nid(x: int, y: int) -> str:
    return f"n{x}_{y}"


def default_layout() -> Layout:
    """The shipped default layout, a small Kiva-style warehouse on a 1 m grid.

    * Storage area (21 x 18 m): 2 x 4 blocks of 9 x 2 storage nodes, one rack each (144 racks),
      separated by 2 m wide east-west aisles and 1 m north-south aisles; robot lanes are
      4-connected over aisles and storage nodes (unloaded robots drive under racks).
    * West: 5 picking stations. Station ``Pk`` sits at x = 0 with 4 queue nodes east of it;
      robots enter the queue from a robot-only road column at x = 5 and leave the station north
      into a return row back to that column. Queue nodes only have lanes along their chain.
    * 59 chargers along the south, north and east walls, each at the end of a 1 m bay off the
      aisle, so parked robots stay 2 m from the walkways.
    * One human entry in the middle of the south wall.
    * Human graph: every aisle node of the storage area plus the entry (235 nodes, 342 edges,
      4-connected); human goals are the four corner aisle nodes (SW, SE, NW, NE).
    * SKUs from :func:`random_skus` with seed 7.
    """
    kinds: dict[tuple[int, int], NodeKind] = {}
    lanes: list[tuple[tuple[int, int], tuple[int, int]]] = []
    x_east, y_north = _AREA_X0 + _AREA_W, _AREA_Y0 + _AREA_H  # first cells beyond the area
    for x in range(_AREA_X0, x_east):
        for y in range(_AREA_Y0, y_north):
            rx, ry = x - _AREA_X0, y - _AREA_Y0
            in_block = (
                rx % (_BLOCK_W + _CROSS_AISLE) >= _CROSS_AISLE
                and ry % (_BLOCK_H + _MAIN_AISLE) >= _MAIN_AISLE
            )
            kinds[x, y] = NodeKind.STORAGE if in_block else NodeKind.ROAD
    connector_x = _AREA_X0 - 1
    for y in range(_AREA_Y0, y_north):
        kinds[connector_x, y] = NodeKind.ROAD
    station_cells: list[tuple[tuple[int, int], list[tuple[int, int]]]] = []
    for k in range(_STATIONS):
        y = _STATION_ROW0 + 2 * k
        queue = [(x, y) for x in range(_QUEUE, 0, -1)]  # from the entry (east) to the station
        kinds[0, y] = NodeKind.STATION
        kinds.update(dict.fromkeys(queue, NodeKind.QUEUE))
        kinds.update({(x, y + 1): NodeKind.ROAD for x in range(connector_x)})  # return row
        chain = [(connector_x, y), *queue, (0, y), (0, y + 1)]
        lanes += pairwise(chain)
        station_cells.append(((0, y), queue))
    entry = (_AREA_X0 + _AREA_W // 2, _AREA_Y0 - 1)
    kinds[entry] = NodeKind.ENTRY
    lanes.append((entry, (entry[0], _AREA_Y0)))
    # Chargers sit 2 m from the walkways, at the end of a 1 m bay: a parked robot is never
    # within safety region 1 (1 m) of a worker walking, even with sway.
    chargers = []
    for x in range(_AREA_X0, x_east):
        if (x, _AREA_Y0 - 1) != entry:
            chargers.append(((x, _AREA_Y0 - 2), (x, _AREA_Y0 - 1), (x, _AREA_Y0)))
        chargers.append(((x, y_north + 1), (x, y_north), (x, y_north - 1)))
    for y in range(_AREA_Y0, y_north):
        chargers.append(((x_east + 1, y), (x_east, y), (x_east - 1, y)))
    for charger, bay, inward in chargers:
        kinds[charger] = NodeKind.CHARGER
        kinds[bay] = NodeKind.ROAD
        lanes += [(charger, bay), (bay, inward)]
    grid_kinds = (NodeKind.ROAD, NodeKind.STORAGE)
    bays = {bay for _, bay, _ in chargers}  # spurs: only their own two lanes
    for (x, y), kind in kinds.items():
        if kind in grid_kinds and (x, y) not in bays:
            lanes += [
                ((x, y), nb)
                for nb in ((x + 1, y), (x, y + 1))
                if kinds.get(nb) in grid_kinds and nb not in bays
            ]

    def in_area(c: tuple[int, int]) -> bool:
        return _AREA_X0 <= c[0] < x_east and _AREA_Y0 <= c[1] < y_north

    order = sorted(kinds, key=lambda c: (c[1], c[0]))
    human = [c for c in order if (kinds[c] == NodeKind.ROAD and in_area(c)) or c == entry]
    human_set = set(human)
    human_edges = [
        (c, nb) for c in human for nb in ((c[0] + 1, c[1]), (c[0], c[1] + 1)) if nb in human_set
    ]
    storage = [c for c in order if kinds[c] == NodeKind.STORAGE]
    skus = random_skus(len(storage), seed=7)
    racks = {
        f"R{i + 1:03d}": Rack(f"R{i + 1:03d}", _nid(*c), s)
        for i, (c, s) in enumerate(zip(storage, skus, strict=True))
    }
    stations = {
        f"P{k + 1}": Station(
            f"P{k + 1}", _nid(*st), tuple(_nid(*q) for q in queue), DEFAULT_PICK_TIME_S
        )
        for k, (st, queue) in enumerate(station_cells)
    }
    corners = [
        (_AREA_X0, _AREA_Y0),
        (x_east - 1, _AREA_Y0),
        (_AREA_X0, y_north - 1),
        (x_east - 1, y_north - 1),
    ]
    lane_order = sorted(
        (tuple(sorted((a, b), key=lambda c: (c[1], c[0]))) for a, b in lanes),
        key=lambda ab: (ab[0][1], ab[0][0], ab[1][1], ab[1][0]),
    )
    layout = Layout(
        name="default",
        nodes={_nid(*c): Node(_nid(*c), float(c[0]), float(c[1]), kinds[c]) for c in order},
        lanes=tuple(Lane(_nid(*a), _nid(*b)) for a, b in lane_order),
        racks=racks,
        stations=stations,
        chargers=tuple(
            _nid(*c) for c in sorted((c for c, _, _ in chargers), key=lambda c: (c[1], c[0]))
        ),
        entries=(_nid(*entry),),
        human_nodes=tuple(_nid(*c) for c in human),
        human_edges=tuple((_nid(*a), _nid(*b)) for a, b in human_edges),
        human_goals=tuple(_nid(*c) for c in corners),
    )
    validate(layout)
    return layout


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--write-default [--out PATH]``, or validate FILEs and print their counts."""
    parser = argparse.ArgumentParser(prog="python -m services.common.layout", description=__doc__)
    parser.add_argument("files", nargs="*", help="layout files (or shipped names) to validate")
    parser.add_argument("--write-default", action="store_true", help="write the default layout")
    parser.add_argument("--out", type=Path, default=DEFAULT_LAYOUT_PATH, help="target file")
    args = parser.parse_args(argv)
    if args.write_default:
        print(f"wrote {save_layout(default_layout(), args.out)}")
    status = 0
    for name in args.files:
        try:
            print(f"{name}: ok {load_layout(name).summary()}")
        except LayoutError as exc:
            print(f"error: {exc}")
            status = 1
    if not args.write_default and not args.files:
        parser.print_usage()
        return 2
    return status


if __name__ == "__main__":
    raise SystemExit(main())

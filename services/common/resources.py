"""The resource graph shared by the simulator and the planner (pure: no zenoh).

Resources are the layout's nodes and lanes. A lane's id is ``"a|b"`` with its two node ids in
sorted order, so both directions name the same resource (a lane is one physical strip of
floor, and a swap of two robots on it is a conflict).

Geometry and occupancy (the model the simulator judges and the planner plans against):

* A robot *occupies* the node it stands on, or the lane it travels along (from leaving the
  centre of one node until reaching the centre of the next).
* Two resources *conflict* when their shapes (a node is a point, a lane a segment) come closer
  than the robot footprint (two robot radii): two robots on conflicting resources could
  touch. This covers nodes closer than the footprint, crossing lanes, a lane and its end
  nodes, and two lanes meeting at a node. On a 1 m grid it is exactly "same node, a node and
  a lane into it, or two lanes sharing a node", and no two robots on non-conflicting resources
  can ever be closer than the footprint.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from services.common.layout import Layout

LANE_SEP = "|"


def lane_id(a: str, b: str) -> str:
    """The resource id of the lane between nodes ``a`` and ``b`` (order-independent)."""
    return f"{a}{LANE_SEP}{b}" if a < b else f"{b}{LANE_SEP}{a}"


def is_lane(resource: str) -> bool:
    """Whether ``resource`` names a lane (``"a|b"``) rather than a node."""
    return LANE_SEP in resource


def _segment_distance(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> float:
    """Minimum distance between segments pq and rs (points when p == q)."""

    def point_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        denom = float(ab @ ab)
        t = 0.0 if denom == 0.0 else min(1.0, max(0.0, float((x - a) @ ab) / denom))
        return float(np.hypot(*(a + t * ab - x)))

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    if not (np.array_equal(p, q) or np.array_equal(r, s)):
        d1, d2 = cross(r, s, p), cross(r, s, q)
        d3, d4 = cross(p, q, r), cross(p, q, s)
        if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 < 0 and d3 * d4 < 0:
            return 0.0  # proper crossing
    return min(
        point_segment(p, r, s),
        point_segment(q, r, s),
        point_segment(r, p, q),
        point_segment(s, p, q),
    )


@dataclass(slots=True)
class ResourceGraph:
    """Nodes and lanes of a layout as resources, with lengths and conflict sets."""

    layout: Layout
    footprint: float
    ends: dict[str, tuple[str, str]] = field(default_factory=dict)
    """For each lane resource, its two node ids (sorted)."""
    lengths: dict[str, float] = field(default_factory=dict)
    """Length of each resource in metres (0 for nodes)."""
    conflicts: dict[str, frozenset[str]] = field(default_factory=dict)
    """For each resource, the other resources it conflicts with (never itself)."""
    lanes_at: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """For each node, the lanes that end at it."""

    @classmethod
    def from_layout(cls, layout: Layout, footprint: float | None = None) -> ResourceGraph:
        """Build the resource graph; ``footprint`` defaults to two robot radii."""
        graph = cls(layout, footprint if footprint is not None else 2 * layout.robot.radius)
        lanes_at: dict[str, list[str]] = defaultdict(list)
        for node_id in layout.nodes:
            graph.lengths[node_id] = 0.0
        for lane in layout.lanes:
            rid = lane_id(lane.a, lane.b)
            graph.ends[rid] = (lane.a, lane.b) if lane.a < lane.b else (lane.b, lane.a)
            graph.lengths[rid] = layout.lane_length(lane.a, lane.b)
            lanes_at[lane.a].append(rid)
            lanes_at[lane.b].append(rid)
        graph.lanes_at = {n: tuple(sorted(lanes_at.get(n, ()))) for n in layout.nodes}
        graph.conflicts = graph._compute_conflicts()
        return graph

    def shape(self, resource: str) -> tuple[np.ndarray, np.ndarray]:
        """The segment (two end points; equal for a node) a resource covers."""
        nodes = self.layout.nodes
        if resource in self.ends:
            a, b = self.ends[resource]
            return (np.array([nodes[a].x, nodes[a].y]), np.array([nodes[b].x, nodes[b].y]))
        node = nodes[resource]
        point = np.array([node.x, node.y])
        return point, point

    def __contains__(self, resource: object) -> bool:
        return resource in self.lengths

    def _compute_conflicts(self) -> dict[str, frozenset[str]]:
        # Spatial hashing by bounding box keeps this near-linear on large imported maps.
        cell = max(self.footprint, 1e-6)
        buckets: dict[tuple[int, int], list[str]] = defaultdict(list)
        boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for rid in self.lengths:
            p, q = self.shape(rid)
            boxes[rid] = (p, q)
            lo, hi = np.minimum(p, q), np.maximum(p, q)
            for i in range(math.floor(lo[0] / cell), math.floor(hi[0] / cell) + 1):
                for j in range(math.floor(lo[1] / cell), math.floor(hi[1] / cell) + 1):
                    buckets[(i, j)].append(rid)
        found: dict[str, set[str]] = {rid: set() for rid in self.lengths}
        checked: set[tuple[str, str]] = set()
        for (i, j), members in buckets.items():
            near = [
                other
                for di in (-1, 0, 1)
                for dj in (-1, 0, 1)
                for other in buckets.get((i + di, j + dj), ())
            ]
            for a in members:
                pa, qa = boxes[a]
                for b in near:
                    if a >= b or (a, b) in checked:
                        continue
                    checked.add((a, b))
                    pb, qb = boxes[b]
                    if _segment_distance(pa, qa, pb, qb) < self.footprint - 1e-9:
                        found[a].add(b)
                        found[b].add(a)
        return {rid: frozenset(others) for rid, others in found.items()}

    def in_conflict(self, a: str, b: str) -> bool:
        """Whether two robots on ``a`` and ``b`` could touch (true for ``a == b``)."""
        return a == b or b in self.conflicts.get(a, ())

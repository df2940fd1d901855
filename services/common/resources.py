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

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from services.common.layout import Layout

LANE_SEP = "|"


def lane_id(a: str, b: str) -> str:
    """The resource id of the lane between nodes ``a`` and ``b`` (order-independent)."""
    return f"{a}{LANE_SEP}{b}" if a < b else f"{b}{LANE_SEP}{a}"


def is_lane(resource: str) -> bool:
    """Whether ``resource`` names a lane (``"a|b"``) rather than a node."""
    return LANE_SEP in resource


def _segment_distances(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row-wise minimum distance between segments ``p[i] q[i]`` and ``r[i] s[i]``.

    All arguments are ``(n, 2)`` arrays; a segment whose ends are equal is a point. Two
    segments that properly cross are 0 apart; otherwise the distance is the least of the four
    end-point-to-segment distances.
    """
    crossing = ~(np.all(p == q, axis=1) | np.all(r == s, axis=1))
    d1, d2 = _cross(r, s, p), _cross(r, s, q)
    d3, d4 = _cross(p, q, r), _cross(p, q, s)
    crossing &= ((d1 > 0) != (d2 > 0)) & ((d3 > 0) != (d4 > 0)) & (d1 * d2 < 0) & (d3 * d4 < 0)
    nearest = np.minimum(
        np.minimum(_point_segment(p, r, s), _point_segment(q, r, s)),
        np.minimum(_point_segment(r, p, q), _point_segment(s, p, q)),
    )
    return np.where(crossing, 0.0, nearest)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise z component of ``(a - o) x (b - o)``."""
    return (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])


def _point_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise distance from point ``x`` to segment ``ab`` (a point when ``a == b``)."""
    ab = b - a
    ax = x - a
    denom = ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1]
    dot = ax[:, 0] * ab[:, 0] + ax[:, 1] * ab[:, 1]
    degenerate = denom == 0.0
    t = np.clip(dot / np.where(degenerate, 1.0, denom), 0.0, 1.0)
    t[degenerate] = 0.0
    return np.hypot(a[:, 0] + t * ab[:, 0] - x[:, 0], a[:, 1] + t * ab[:, 1] - x[:, 1])


def _candidate_pairs(p: np.ndarray, q: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``i < j`` of segments ``p q`` that may come closer than ``reach``.

    A superset of the close pairs, found in two passes. Every segment is cut into pieces no
    longer than ``piece``, and two segments are candidates when the centres of some of their
    pieces are within ``reach + piece`` (the closest points lie on pieces at most ``piece / 2``
    from their centres); the piece length follows the typical segment length, so the usual
    short lanes stay whole. Then pairs whose bounding boxes are ``reach`` or more apart go.
    """
    n = len(p)
    length = np.hypot(*(q - p).T)
    lanes = length[length > 0]
    piece = max(reach, float(np.median(lanes)) if len(lanes) else 0.0, 1e-3)
    count = np.maximum(1, np.ceil(length / piece).astype(np.int64))
    owner = np.repeat(np.arange(n), count)
    first = np.cumsum(count) - count
    fraction = (np.arange(len(owner)) - first[owner] + 0.5) / count[owner]
    centres = p[owner] + fraction[:, None] * (q - p)[owner]
    radius = (reach + piece) * (1 + 1e-9) + 1e-9
    pairs = cKDTree(centres).query_pairs(radius, output_type="ndarray")
    i, j = owner[pairs[:, 0]], owner[pairs[:, 1]]
    keys = np.sort(np.minimum(i, j) * n + np.maximum(i, j))
    keys = keys[(keys // n != keys % n) & np.r_[True, keys[1:] != keys[:-1]]]
    i, j = keys // n, keys % n
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    gap = np.maximum(0.0, np.maximum(lo[i] - hi[j], lo[j] - hi[i]))
    near = np.hypot(gap[:, 0], gap[:, 1]) < reach
    return i[near], j[near]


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
        """Every resource's conflict set, as pairs closer than the footprint (see the module).

        Vectorised: a k-d tree proposes the candidate pairs, :func:`_segment_distances` decides
        them all at once. Near-linear, so the largest imported maps take a second or two.
        """
        ids = list(self.lengths)
        nodes = self.layout.nodes
        xy = {n: (node.x, node.y) for n, node in nodes.items()}
        p = np.array([xy[self.ends[r][0]] if r in self.ends else xy[r] for r in ids], float)
        q = np.array([xy[self.ends[r][1]] if r in self.ends else xy[r] for r in ids], float)
        p, q = p.reshape(-1, 2), q.reshape(-1, 2)
        a, b = _candidate_pairs(p, q, self.footprint)
        close = _segment_distances(p[a], q[a], p[b], q[b]) < self.footprint - 1e-9
        a, b = a[close], b[close]
        src, dst = np.concatenate([a, b]), np.concatenate([b, a])
        order = np.argsort(src, kind="stable")
        bounds = np.searchsorted(src[order], np.arange(len(ids) + 1)).tolist()
        others = [ids[k] for k in dst[order].tolist()]
        return {rid: frozenset(others[bounds[k] : bounds[k + 1]]) for k, rid in enumerate(ids)}

    def in_conflict(self, a: str, b: str) -> bool:
        """Whether two robots on ``a`` and ``b`` could touch (true for ``a == b``)."""
        return a == b or b in self.conflicts.get(a, ())
